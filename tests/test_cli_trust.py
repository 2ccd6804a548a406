"""Trust in the CLI (issue #13): bad input is one line with exit code 2 and writes nothing, an environment problem is
one line with exit code 3, and an earlier output is never silently replaced. Each test names the defect it pins; each
fails on the commit before its fix."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from short_scenarios import TINY_SCENARIO

from navbench.study.store import read_runs

SCENARIO = TINY_SCENARIO


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("NAVBENCH_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "navbench-cache"))


def cli(*args):
    return subprocess.run([sys.executable, "-m", "navbench.cli", *args], capture_output=True, text=True,
                          env=dict(os.environ), timeout=180)


def scenario_file(tmp_path: Path, matrix: str = "") -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(SCENARIO + textwrap.dedent(matrix))
    return path


def one_line_error(result, code: int) -> str:
    assert result.returncode == code, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("navbench: error: ") and "Traceback" not in result.stderr
    return lines[0]


def test_run_refuses_an_output_rate_that_does_not_divide_the_filter_rate(tmp_path):
    """Item 4: 7 Hz was silently recorded at 7.14 Hz and stored as 7.0."""
    out = tmp_path / "out"
    line = one_line_error(cli("run", str(scenario_file(tmp_path, "[matrix]\nsettle_s = 2.0\n")), "--strategy",
                              "unaided", "--runs", "2", "--out", str(out), "--output-rate", "7"), 2)
    assert "--output-rate = 7.0: must divide scenario.filter_rate_hz = 50" in line
    assert not out.exists()


def test_run_uses_the_files_settle_s_and_refuses_one_past_the_mission(tmp_path):
    """Item 5: ``navbench run`` ignored ``matrix.settle_s`` (always 30 s), and on a mission shorter than that printed
    NaN with a warning and exit 0."""
    out = tmp_path / "out"
    ok = cli("run", str(scenario_file(tmp_path, "[matrix]\nsettle_s = 2.0\n")), "--strategy", "unaided", "--runs",
             "2", "--out", str(out))
    assert ok.returncode == 0, ok.stderr
    assert "position RMS (t >= 2 s)" in ok.stdout and "Warning" not in ok.stderr
    table = read_runs(out)
    assert table["pos_rms_m"].notna().all()
    short = tmp_path / "short"
    short.mkdir()
    line = one_line_error(cli("run", str(scenario_file(short)), "--strategy", "unaided", "--runs", "2", "--out",
                              str(short / "out")), 2)
    assert "matrix.settle_s = 30.0: must be >= 0 and < scenario.duration_s (8 s)" in line
    assert not (short / "out").exists()


def test_run_never_replaces_an_earlier_output_silently(tmp_path):
    """Item 5: a second ``navbench run`` into the same --out overwrote the first without a word. (Its output is now
    a one-cell result store: tests/test_run_store.py.)"""
    matrix = scenario_file(tmp_path, "[matrix]\nsettle_s = 2.0\n")
    out = tmp_path / "out"
    assert cli("run", str(matrix), "--strategy", "unaided", "--runs", "2", "--out", str(out)).returncode == 0
    kept = (out / "cells" / "unaided.nc").read_bytes()
    line = one_line_error(cli("run", str(matrix), "--strategy", "unaided", "--runs", "3", "--out", str(out)), 2)
    assert "holds an earlier result store (cells: unaided)" in line and "--overwrite" in line
    assert (out / "cells" / "unaided.nc").read_bytes() == kept
    again = cli("run", str(matrix), "--strategy", "unaided", "--runs", "3", "--out", str(out), "--overwrite")
    assert again.returncode == 0, again.stderr
    assert len(read_runs(out)) == 3


def test_an_out_that_is_a_file_is_bad_input(tmp_path):
    """Item 7: ``--out`` naming a file gave a raw system message with exit code 1."""
    target = tmp_path / "a-file"
    target.write_text("keep me")
    line = one_line_error(cli("run", str(scenario_file(tmp_path, "[matrix]\nsettle_s = 2.0\n")), "--strategy",
                              "unaided", "--runs", "2", "--out", str(target)), 2)
    assert f"--out {target}: exists and is not a directory" in line
    assert target.read_text() == "keep me"


@pytest.mark.skipif(sys.platform != "linux" or not Path("/sys").is_dir(),
                    reason="needs a directory nobody may create entries in (Linux /sys)")
def test_an_environment_problem_is_exit_code_3(tmp_path):
    """Item 7: a directory that cannot be created (read-only file system, permissions) gave exit code 1, the code
    for bugs, with the raw system message. /sys refuses mkdir even to root (CI runs as root)."""
    matrix = scenario_file(tmp_path, "[matrix]\nstrategies = [\"unaided\"]\nruns = 2\nsettle_s = 2.0\n")
    result = cli("matrix", str(matrix), "--out", "/sys/navbench-test-store", "--workers", "1", "--quiet")
    line = one_line_error(result, 3)
    assert "/sys/navbench-test-store" in line and "environment problem" in line


def test_the_exit_codes_are_in_the_help():
    result = cli("--help")
    assert result.returncode == 0
    assert "3 an environment problem" in " ".join(result.stdout.split())


def test_strategy_show_lists_components_parameters_and_origins(tmp_path):
    """Issue #13: no CLI command showed what a strategy is made of."""
    import json

    shown = cli("strategy", "show", "vd-l1", "--json")
    assert shown.returncode == 0, shown.stderr
    info = json.loads(shown.stdout)
    assert info["plugin"] == "navbench_vehicle_dynamics"
    assert [c["id"] for c in info["components"]] == ["strapdown", "usbl_tight", "magnetometer", "vehicle_dynamics"]
    vd = {p["name"]: p for p in info["components"][-1]["parameters"]}
    assert vd["level"] == {"name": "level", "value": 1, "set": True}
    assert vd["cross_covariance"]["set"] is False and vd["cross_covariance"]["value"] is True
    matrix = tmp_path / "m.toml"
    matrix.write_text('[strategies.mine]\ndescription = "inline"\naiding = [{ id = "magnetometer" }]\n')
    inline = cli("strategy", "show", "mine", "--file", str(matrix))
    assert inline.returncode == 0 and f"defined in {matrix}" in inline.stdout and "magnetometer" in inline.stdout
    assert "unknown strategy 'nope'" in one_line_error(cli("strategy", "show", "nope"), 2)


def test_a_misspelt_blocked_plugin_name_is_an_error():
    """Issue #13 item 9: a misspelt NAVBENCH_BLOCK_PLUGINS name was accepted silently (and blocked nothing)."""
    env = dict(os.environ, NAVBENCH_BLOCK_PLUGINS="infnate")
    result = subprocess.run([sys.executable, "-m", "navbench.cli", "plugins"], capture_output=True, text=True,
                            env=env, timeout=120)
    line = one_line_error(result, 2)
    assert "NAVBENCH_BLOCK_PLUGINS: no installed plugin is named 'infnate'; did you mean 'infante'?" in line
    env["NAVBENCH_BLOCK_PLUGINS"] = "usbl"  # a real name still blocks, quietly
    ok = subprocess.run([sys.executable, "-m", "navbench.cli", "plugins"], capture_output=True, text=True, env=env,
                        timeout=120)
    assert ok.returncode == 0, ok.stderr


def test_scenario_show_checks_the_matrix_table(tmp_path):
    """Issue #13 item 9: ``navbench scenario show`` did not check ``[matrix]``, so an unknown key there passed until
    ``navbench matrix``."""
    line = one_line_error(cli("scenario", "show", str(scenario_file(tmp_path, "[matrix]\nchunk = 3\n"))), 2)
    assert "unknown key matrix.chunk" in line


def test_a_report_out_that_is_a_file_is_bad_input(tmp_path):
    """Item 7: ``navbench report --out FILE`` gave the raw system message (exit 1, then 3)."""
    target = tmp_path / "a-file"
    target.write_text("keep me")
    (tmp_path / "store").mkdir()
    line = one_line_error(cli("report", str(tmp_path / "store"), "--no-mission", "--out", str(target)), 2)
    assert f"--out {target}: exists and is not a directory" in line and target.read_text() == "keep me"


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="the table's environment cases use Linux paths (/sys)")
def test_every_bad_input_and_fault_of_the_reliability_table_behaves_as_documented():
    """benchmarks/reliability.py: every case of docs/reliability.md (≈ 3.5 min) — exit code, one line, nothing lost."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "reliability.py"
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=1200)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]


def test_a_huge_run_count_is_refused_at_once(tmp_path):
    """Issue #13 item 9: ``--runs 10000000`` spent 40 s and 3 GB planning before anything happened."""
    matrix = scenario_file(tmp_path, "[matrix]\nstrategies = [\"unaided\"]\nsettle_s = 2.0\n")
    line = one_line_error(cli("matrix", str(matrix), "--runs", "10000000", "--out", str(tmp_path / "o")), 2)
    assert "--runs = 10000000: must be <= 1000000" in line and not (tmp_path / "o").exists()


def test_a_report_never_replaces_another_matrixs_report_silently(tmp_path):
    """Item 1 for ``report``: a report written over another matrix's report (or into a foreign directory) replaced
    its files without a word."""
    first, other = scenario_file(tmp_path, "[matrix]\nstrategies = [\"unaided\"]\nruns = 2\nsettle_s = 2.0\n"), None
    other_dir = tmp_path / "other"
    other_dir.mkdir()
    other = scenario_file(other_dir, "[matrix]\nstrategies = [\"unaided\"]\nruns = 2\nsettle_s = 3.0\n")
    for matrix, store in ((first, tmp_path / "s1"), (other, tmp_path / "s2")):
        assert cli("matrix", str(matrix), "--out", str(store), "--workers", "1", "--quiet").returncode == 0
    report = tmp_path / "report"
    assert cli("report", str(tmp_path / "s1"), "--no-mission", "--out", str(report)).returncode == 0
    kept = (report / "summary.md").read_bytes()
    again = cli("report", str(tmp_path / "s1"), "--no-mission", "--out", str(report))  # the same matrix: allowed
    assert again.returncode == 0, again.stderr
    line = one_line_error(cli("report", str(tmp_path / "s2"), "--no-mission", "--out", str(report)), 2)
    assert "holds the report of another matrix" in line and "--overwrite" in line
    assert (report / "summary.md").read_bytes() == kept
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("mine")
    line = one_line_error(cli("report", str(tmp_path / "s1"), "--no-mission", "--out", str(foreign)), 2)
    assert "holds no navbench report" in line and (foreign / "mine.txt").read_text() == "mine"
    replaced = cli("report", str(tmp_path / "s2"), "--no-mission", "--out", str(report), "--overwrite")
    assert replaced.returncode == 0, replaced.stderr
