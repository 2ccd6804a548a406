"""``navbench run`` writes a one-cell result store: the layout of ``navbench matrix``, read by ``navbench report`` and
``open_cell``, with the numbers ``navbench matrix`` gives for the same strategy, seed and runs. Before, it wrote its
own ``<id>.nc`` and ``<id>.runs.csv``, which ``navbench report`` could not read."""

from __future__ import annotations

import os
import shutil
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from short_scenarios import FAILING_PLUGIN, TINY_SCENARIO

from navbench.cli import main
from navbench.errors import ConfigError
from navbench.study.results import open_cell
from navbench.study.store import read_manifest, read_runs

#: The tiny scenario with a [matrix] table: its seed and settle_s are what ``navbench run`` takes from it.
MATRIX = TINY_SCENARIO + textwrap.dedent("""
    [matrix]
    strategies = ["unaided"]
    runs = 3
    seed = 7
    settle_s = 2.0
    chunk_runs = 2
""")


def cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones too) → its bytes."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """``navbench run … --runs 3`` and ``navbench matrix`` (the same strategy, seed and runs) on the tiny scenario."""
    root = tmp_path_factory.mktemp("run-store")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NAVBENCH_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "navbench-cache"))
        (root / "tiny.toml").write_text(MATRIX)
        code = main(["run", str(root / "tiny.toml"), "--strategy", "unaided", "--runs", "3", "--out",
                     str(root / "run")])
        assert code == 0
        code = main(["matrix", str(root / "tiny.toml"), "--out", str(root / "matrix"), "--workers", "1", "--quiet"])
        assert code == 0
        yield root


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("NAVBENCH_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "navbench-cache"))


def test_navbench_report_reads_what_navbench_run_wrote(stores, capsys):
    report = stores / "report"
    code, out, err = cli(capsys, "report", str(stores / "run"), "--out", str(report), "--no-mission")
    assert code == 0, err
    assert (report / "index.html").is_file() and (report / "summary.md").is_file()
    assert "1 cell(s)" in out


def test_run_store_is_a_one_cell_store_named_by_the_strategy(stores):
    run = stores / "run"
    manifest = read_manifest(run)
    assert list(manifest["cells"]) == ["unaided"] and manifest["cells"]["unaided"]["status"] == "complete"
    assert manifest["status"] == "complete" and manifest["runs"] == 3 and manifest["seed"] == 7
    assert set(manifest["checksums"]) == {"cells/unaided.nc", "cells/unaided.runs.parquet", "runs.parquet"}
    assert manifest["sessions"][-1]["argv"][:4] == ["run", str(stores / "tiny.toml"), "--strategy", "unaided"]
    assert not list(run.glob("*.runs.csv")) and not list(run.glob("*.nc"))  # the old layout is gone
    ds = open_cell(run, "unaided")
    assert ds.sizes["run"] == 3 and list(ds["run"].values) == [0, 1, 2]
    assert len(read_runs(run)) == 3


def test_run_gives_the_numbers_of_a_one_cell_matrix(stores):
    """Same strategy, seed (the file's matrix.seed) and runs: the same cell hash, dataset and runs table."""
    a, b = open_cell(stores / "run", "unaided"), open_cell(stores / "matrix", "unaided")
    assert a.attrs["cell_hash"] == b.attrs["cell_hash"]
    assert set(a.data_vars) == set(b.data_vars) and set(a.coords) == set(b.coords)
    for name in [*a.data_vars, *a.coords]:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    pd.testing.assert_frame_equal(read_runs(stores / "run"), read_runs(stores / "matrix"))
    assert read_manifest(stores / "run")["cells"]["unaided"]["hash"] == \
        read_manifest(stores / "matrix")["cells"]["unaided"]["hash"]


def test_a_second_run_is_refused_unless_overwrite(stores, capsys, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(stores / "run", out)
    before = snapshot(out)
    code, _, err = cli(capsys, "run", str(stores / "tiny.toml"), "--strategy", "unaided", "--runs", "2", "--out",
                       str(out))
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert lines[0] == (f"navbench: error: --out {out}: holds an earlier result store (cells: unaided); add "
                        "--overwrite to replace it, or choose another --out")
    assert snapshot(out) == before
    code, stdout, err = cli(capsys, "run", str(stores / "tiny.toml"), "--strategy", "unaided", "--runs", "2",
                            "--out", str(out), "--overwrite")
    assert code == 0, err
    assert open_cell(out, "unaided").sizes["run"] == 2 and len(read_runs(out)) == 2
    assert read_manifest(out)["runs"] == 2
    assert "unaided: 2 runs in" in stdout and "position RMS (t >= 2 s)" in stdout and "lost 0" in stdout
    assert f"wrote result store {out} (cell 'unaided')" in stdout


def test_overwrite_replaces_every_cell_of_an_earlier_store(stores, capsys, tmp_path):
    """A matrix store of other cells: --overwrite replaces the whole store, not only the cell of this strategy."""
    out = tmp_path / "out"
    shutil.copytree(stores / "matrix", out)
    (out / "cells" / "vd-l1.nc").write_bytes(b"an older cell")
    code, _, err = cli(capsys, "run", str(stores / "tiny.toml"), "--strategy", "unaided", "--runs", "2", "--out",
                       str(out), "--overwrite")
    assert code == 0, err
    assert list(read_manifest(out)["cells"]) == ["unaided"] and not (out / "cells" / "vd-l1.nc").exists()


def test_a_damaged_run_store_names_the_run_command_that_recomputes_it(stores, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(stores / "run", out)
    data = bytearray((out / "runs.parquet").read_bytes())
    data[len(data) // 2] ^= 0x01
    (out / "runs.parquet").write_bytes(bytes(data))
    with pytest.raises(ConfigError, match=r"rerun 'navbench run .*--strategy unaided --runs 3 --seed 7 .*--overwrite'"):
        read_runs(out)


def test_bad_input_writes_nothing(stores, capsys, tmp_path):
    out = tmp_path / "out"
    code, _, err = cli(capsys, "run", str(stores / "tiny.toml"), "--strategy", "vd-l9", "--runs", "2", "--out",
                       str(out))
    assert code == 2 and len(err.strip().splitlines()) == 1 and "unknown strategy 'vd-l9'" in err
    assert not out.exists()
    old = tmp_path / "old"  # the layout of navbench run before the store: not a store, not replaced
    old.mkdir()
    (old / "unaided.nc").write_bytes(b"keep me")
    code, _, err = cli(capsys, "run", str(stores / "tiny.toml"), "--strategy", "unaided", "--runs", "2", "--out",
                       str(old), "--overwrite")
    assert code == 2 and "is not a navbench result store" in err
    assert snapshot(old) == {"unaided.nc": b"keep me"}


def test_a_strategy_that_raises_is_one_line_with_the_code_for_bugs(stores, tmp_path):
    import subprocess

    (tmp_path / "navbench_test_run_exploding.py").write_text(FAILING_PLUGIN)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "navbench.cli", "-p", "navbench_test_run_exploding", "run",
                           str(stores / "tiny.toml"), "--strategy", "boom", "--runs", "2", "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=180)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert "cell 'boom' runs 0-1: plugin 'navbench_test_run_exploding'" in lines[0]
    assert "RuntimeError: the exploding aiding source exploded" in lines[0] and "traceback" in lines[0]
    assert read_manifest(out)["cells"]["boom"]["status"] == "failed"
