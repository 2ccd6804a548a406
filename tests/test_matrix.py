"""``navbench matrix``: schema and sweep expansion, executors, the result store, resume, failure isolation.

Tiny scenarios (8 s of the INFANTE surrogate mission, 6–8 runs) keep every test to seconds; bitwise identity is
checked on the files themselves (``cells/<cell>.nc`` bytes) and on ``runs.parquet`` with exact comparison.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from short_scenarios import FAILING_PLUGIN, TINY_SCENARIO

from navbench.errors import ConfigError, NavbenchError
from navbench.plugins import load_registry
from navbench.study.executors import DaskExecutor, ProcessExecutor, Progress, SerialExecutor, run_matrix
from navbench.study.matrix import resolve_matrix
from navbench.study.store import ResultStore, read_manifest

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = TINY_SCENARIO


def matrix_text(strategies=("unaided", "vd-l0"), runs=8, chunk_runs=25, extra=""):
    return SCENARIO + textwrap.dedent(f"""
        [matrix]
        strategies = {json.dumps(list(strategies))}
        runs = {runs}
        seed = 11
        chunk_runs = {chunk_runs}
        settle_s = 2.0
        """) + textwrap.dedent(extra)


@pytest.fixture(autouse=True)
def truth_cache(tmp_path_factory, monkeypatch):
    # One truth cache for the whole module (the truth of "tiny" is generated once), outside the user's home.
    monkeypatch.setenv("NAVBENCH_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "navbench-cache"))


@pytest.fixture(scope="module")
def registry():
    return load_registry()


def parse(text: str):
    import tomllib

    return tomllib.loads(text)


def plan_of(text, registry, **kw):
    return resolve_matrix(parse(text), registry, "test.toml", **kw)


def run_store(plan, registry, out, executor, **open_kw):
    store = ResultStore.open(out, plan, registry, **open_kw)
    return run_matrix(plan, store, executor, registry)


def cli(*args, env_extra=None, **kw):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", "navbench.cli", *args], capture_output=True, text=True, env=env,
                          cwd=kw.pop("cwd", None), timeout=kw.pop("timeout", 120))


def cell_bytes(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "cells").glob("*.nc"))}


# -- schema and expansion --------------------------------------------------------------------------------------------

def test_sweeps_expand_into_cells_with_readable_ids(registry):
    text = matrix_text(("unaided", "vd-l1"), extra="""
        [[matrix.sweep]]
        param = "sensors.usbl.range_sd_m"
        values = [0.3, 0.6]
        [[matrix.sweep]]
        param = "aiding.vehicle_dynamics.level"
        name = "level"
        values = [1, 0.25]
        """)
    plan = plan_of(text, registry)
    ids = [c.id for c in plan.cells]
    # unaided has no vehicle_dynamics source: only the scenario sweep multiplies it (2 cells); vd-l1 gets 2 x 2.
    assert ids == [
        "unaided__sensors.usbl.range_sd_m=0.3", "unaided__sensors.usbl.range_sd_m=0.6",
        "vd-l1__sensors.usbl.range_sd_m=0.3__level=1", "vd-l1__sensors.usbl.range_sd_m=0.3__level=0.25",
        "vd-l1__sensors.usbl.range_sd_m=0.6__level=1", "vd-l1__sensors.usbl.range_sd_m=0.6__level=0.25",
    ]
    cell = plan.cell("vd-l1__sensors.usbl.range_sd_m=0.6__level=0.25")
    assert cell.scenario.data["sensors"]["usbl"]["range_sd_m"] == 0.6
    vd = [s for s in cell.strategy.aiding if s.id == "vehicle_dynamics"][0]
    assert vd.params["level"] == 0.25
    assert cell.scenario.name == "tiny"  # streams are keyed by the name: every cell sees the same draws
    assert len({c.hash for c in plan.cells}) == len(plan.cells)
    # The hash is of what determines the numbers, not of how many runs or how they are chunked.
    other = plan_of(text, registry, runs=3, chunk_runs=1)
    assert [c.hash for c in other.cells] == [c.hash for c in plan.cells]
    assert plan_of(text, registry, seed=12).cells[0].hash != plan.cells[0].hash
    assert plan.chunks() == [tuple(range(8))]
    assert plan_of(text, registry, chunk_runs=3).chunks() == [(0, 1, 2), (3, 4, 5), (6, 7)]


def test_list_values_and_labels_give_safe_ids(registry):
    plan = plan_of(matrix_text(("unaided",), extra="""
        [[matrix.sweep]]
        param = "sensors.usbl.outages_s"
        name = "outages"
        values = [[[3.0, 5.0]], [[2.0, 6.0], [6.5, 7.5]]]
        [[matrix.sweep]]
        param = "truth.current.speed_mps"
        values = [0.0]
        labels = ["no current/ever"]
        """), registry)
    assert [c.id for c in plan.cells] == ["unaided__outages=3.0-5.0__truth.current.speed_mps=no_current_ever",
                                          "unaided__outages=2.0-6.0_6.5-7.5__truth.current.speed_mps=no_current_ever"]
    assert plan.cells[1].outages_s == [[2.0, 6.0], [6.5, 7.5]]


@pytest.mark.parametrize("extra, matrix_over, expect", [
    ("", {"strategies": ["nope"]}, "matrix.strategies[0] = 'nope'"),
    ("", {"strategies": []}, "matrix.strategies = []"),
    ("", {"runs": 0}, "matrix.runs = 0: must be >= 1"),
    ("", {"runs": "8"}, "matrix.runs = '8': expected a integer"),
    ("", {"chunk": 3}, "unknown key matrix.chunk"),
    ("", {"output_rate_hz": 100.0}, "matrix.output_rate_hz = 100.0: must divide scenario.filter_rate_hz = 50"),
    # Issue #13 item 4: 7 Hz does not divide 50 Hz (it was recorded at 7.14 Hz and stored as 7.0).
    ("", {"output_rate_hz": 7.0}, "matrix.output_rate_hz = 7.0: must divide scenario.filter_rate_hz = 50"),
    ("[[matrix.sweep]]\nparam = 'sensors.usbl.range_sd_m'\nvalues = []\n", {}, "matrix.sweep[0].values = []"),
    ("[[matrix.sweep]]\nparam = 'sensors.dvl.rate_hz'\nvalues = [1.0]\n", {}, "no table [sensors.dvl]"),
    ("[[matrix.sweep]]\nparam = 'sensors.usbl.range_sd'\nvalues = [1.0]\n", {}, "unknown key sensors.usbl.range_sd"),
    ("[[matrix.sweep]]\nparam = 'scenario.name'\nvalues = ['a']\n", {}, "cannot be swept"),
    ("[[matrix.sweep]]\nparam = 'usbl.range_sd_m'\nvalues = [1.0]\n", {}, "expected a dotted path"),
    ("[[matrix.sweep]]\nparam = 'aiding.vehicle_dynamics.level'\nvalues = [1]\n", {"strategies": ["unaided"]},
     "no strategy of the matrix has aiding source 'vehicle_dynamics'"),
    ("[[matrix.sweep]]\nparam = 'aiding.vehicle_dynamics.levle'\nvalues = [1]\n", {},
     "unknown parameter 'levle' of aiding 'vehicle_dynamics'"),
    ("[[matrix.sweep]]\nparam = 'aiding.vehicle_dynamics.level'\nvalues = ['high']\n", {}, "expected a number"),
    ("[[matrix.sweep]]\nparam = 'sensors.usbl.range_sd_m'\nvalues = [0.3]\nlabels = ['a', 'b']\n", {},
     "matrix.sweep[0].labels"),
])
def test_malformed_matrix_is_one_config_error(registry, extra, matrix_over, expect):
    raw = parse(matrix_text(extra=extra))
    raw["matrix"].update(matrix_over)
    with pytest.raises(NavbenchError) as info:
        resolve_matrix(raw, registry, "test.toml")
    message = str(info.value)
    assert expect in message
    assert "\n" not in message


def test_cli_bad_matrix_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(matrix_text(("unaided", "vd-l9")))
    out = tmp_path / "out"
    proc = cli("matrix", str(bad), "--out", str(out), "--workers", "1")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("navbench: error: matrix.strategies[1] = 'vd-l9'")
    assert "vd-l1" in lines[0]  # the allowed ids are listed
    assert not out.exists() and proc.stdout == ""
    bad.write_text(matrix_text() + "\n[matrix.sweep\n")  # not TOML
    proc = cli("matrix", str(bad), "--out", str(out))
    assert proc.returncode == 2 and "not valid TOML" in proc.stderr and not out.exists()


# -- identical results across executors and chunkings ----------------------------------------------------------------

def test_executors_and_chunkings_are_bitwise_identical(tmp_path, registry):
    from navbench.simulation.pipeline import run_strategy
    from navbench.study.results import open_cell

    text = matrix_text(("unaided", "vd-l0"), runs=8)
    whole = plan_of(text, registry)  # chunk_runs 25 >= runs: one unit per cell
    seven = plan_of(text, registry, chunk_runs=7)  # units (0-6), (7)
    outs = {}
    for name, plan, executor in [("serial-whole", whole, SerialExecutor(registry)),
                                 ("serial-7", seven, SerialExecutor(registry)),
                                 ("local-7", seven, ProcessExecutor(2)),
                                 ("dask-7", seven, DaskExecutor(workers=2))]:
        outs[name] = tmp_path / name
        outcome = run_store(plan, registry, outs[name], executor)
        assert outcome.ok and outcome.units_computed == len(plan.cells) * len(plan.chunks()), name
    reference = cell_bytes(outs["serial-whole"])
    assert set(reference) == {"unaided.nc", "vd-l0.nc"}
    table = pd.read_parquet(outs["serial-whole"] / "runs.parquet")
    assert len(table) == 16 and np.isfinite(table["pos_rms_m"]).all()
    for name, out in outs.items():
        assert cell_bytes(out) == reference, name  # the netCDF files byte for byte
        pd.testing.assert_frame_equal(pd.read_parquet(out / "runs.parquet"), table, check_exact=True)
    # The store holds what the pipeline computes for all runs in one batch (independent of the store's assembly).
    ds = open_cell(outs["dask-7"], "vd-l0")
    direct = run_strategy(whole.cell("vd-l0").scenario, whole.cell("vd-l0").strategy, registry, tuple(range(8)), 11)
    for key in ("pos_err", "att_sd", "vd_omega_err", "nees"):
        np.testing.assert_array_equal(ds[key].values, direct.arrays[key])
    assert ds["pos_err"].dims == ("run", "time", "axis_ned") and ds["pos_err"].dtype == np.float32
    manifest = read_manifest(outs["local-7"])
    assert manifest["cells"]["vd-l0"]["status"] == "complete" and manifest["status"] == "complete"
    assert manifest["sessions"][-1]["executor"] == "local" and manifest["sessions"][-1]["workers"] == 2
    assert "navbench_vehicle_dynamics" in manifest["plugins"]


@pytest.mark.parametrize("strategy", ["unaided", "vd-l0"])
def test_every_chunk_size_is_bitwise_identical(tmp_path, registry, strategy):
    """Run i gives the same bytes whatever the size of the unit it is computed in, one-run units included (issue
    #13, item 2: ``ImuStep``'s rates were transposed views, which einsum sums in another order than a one-run
    batch's; and the surrogate's products put the runs in BLAS's columns, which it sums in another order for 1-3
    columns than for many)."""
    text = matrix_text((strategy,), runs=8)
    reference = None
    for chunk_runs in (8, 1, 2, 3, 7):
        out = tmp_path / f"chunks-{chunk_runs}"
        outcome = run_store(plan_of(text, registry, chunk_runs=chunk_runs), registry, out, SerialExecutor(registry))
        assert outcome.ok
        if reference is None:
            reference, table = cell_bytes(out), pd.read_parquet(out / "runs.parquet")
            continue
        assert cell_bytes(out) == reference, chunk_runs
        pd.testing.assert_frame_equal(pd.read_parquet(out / "runs.parquet"), table, check_exact=True)


def test_rerun_reuses_and_config_change_recomputes(tmp_path, registry):
    out = tmp_path / "store"
    plan = plan_of(matrix_text(("unaided",), runs=6, chunk_runs=3), registry)
    run_store(plan, registry, out, SerialExecutor(registry))
    first = cell_bytes(out)
    again = run_store(plan, registry, out, SerialExecutor(registry))
    assert again.units_computed == 0 and again.reused == ["unaided"]
    # More runs: the cell is split into the chunks it covers, only the new chunk (6-8) is computed.
    more = run_store(plan_of(matrix_text(("unaided",), runs=9, chunk_runs=3), registry), registry, out,
                     SerialExecutor(registry))
    assert more.units_computed == 1
    nine = read_manifest(out)
    assert nine["sessions"][-1]["units_computed"] == {"unaided": 1}
    # A changed scenario value changes the cell hash: never reused, and the stored cell is not silently replaced
    # (issue #13 item 1): refused with one line, the files untouched, until --overwrite says so.
    changed = plan_of(matrix_text(("unaided",), runs=6, chunk_runs=3).replace("[sensors.magnetometer]",
                                                                              "[sensors.magnetometer]\nrate_hz = 25.0"),
                      registry)
    before = cell_bytes(out)
    with pytest.raises(ConfigError, match=r"holds results this matrix would delete.*unaided \(computed with "
                                          r"another configuration\).*--overwrite") as info:
        run_store(changed, registry, out, SerialExecutor(registry))
    assert "\n" not in str(info.value) and cell_bytes(out) == before
    redo = run_store(changed, registry, out, SerialExecutor(registry), overwrite=True)
    assert redo.units_computed == 2 and cell_bytes(out) != first
    # Fewer runs would drop stored runs: refused too; more runs only add (above).
    fewer = plan_of(matrix_text(("unaided",), runs=3, chunk_runs=3).replace("[sensors.magnetometer]",
                                                                            "[sensors.magnetometer]\nrate_hz = 25.0"),
                    registry)
    with pytest.raises(ConfigError, match=r"unaided \(6 runs stored, 3 asked\)"):
        run_store(fewer, registry, out, SerialExecutor(registry))


def test_cli_refuses_another_scenario_into_an_existing_store(tmp_path):
    """Issue #13 item 1: ``navbench matrix other.toml --out EXISTING`` deleted the old results, exit 0."""
    first, other = tmp_path / "first.toml", tmp_path / "other.toml"
    first.write_text(matrix_text(("unaided",), runs=2))
    other.write_text(matrix_text(("unaided",), runs=2).replace('name = "tiny"', 'name = "other"'))
    out = tmp_path / "store"
    assert cli("matrix", str(first), "--out", str(out), "--workers", "1", "--quiet").returncode == 0
    kept = cell_bytes(out)
    refused = cli("matrix", str(other), "--out", str(out), "--workers", "1", "--quiet")
    assert refused.returncode == 2, refused.stderr
    line = refused.stderr.strip()
    assert "\n" not in line and "scenario 'tiny' stored, 'other' asked" in line and "--overwrite" in line
    assert cell_bytes(out) == kept and read_manifest(out)["config"]["scenario"]["scenario"]["name"] == "tiny"
    replaced = cli("matrix", str(other), "--out", str(out), "--workers", "1", "--quiet", "--overwrite")
    assert replaced.returncode == 0, replaced.stderr
    assert read_manifest(out)["config"]["scenario"]["scenario"]["name"] == "other" and cell_bytes(out) != kept


def test_sigkill_then_resume_finishes_identically(tmp_path, registry):
    text = matrix_text(("unaided", "vd-l0", "vd-l1"), runs=6, chunk_runs=3)
    matrix = tmp_path / "m.toml"
    matrix.write_text(text)
    out, fresh = tmp_path / "killed", tmp_path / "fresh"
    # Units go out longest first: vd-l0's two, vd-l1's, then unaided's (the cheapest cell). Killed once vd-l0 is
    # assembled, the cheapest cell is still to do.
    proc = subprocess.Popen([sys.executable, "-m", "navbench.cli", "matrix", str(matrix), "--out", str(out),
                             "--workers", "1", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not (out / "cells" / "vd-l0.nc").exists():
        assert proc.poll() is None, proc.communicate()[1].decode()
        assert time.monotonic() < deadline, "the first cell never appeared"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL  # it was killed, not finished
    killed = read_manifest(out)
    assert killed["status"] == "running"  # nothing recorded an end: it really died mid-matrix
    assert killed["cells"]["unaided"]["status"] != "complete"
    mtime = (out / "cells" / "vd-l0.nc").stat().st_mtime_ns

    resumed = cli("matrix", str(matrix), "--out", str(out), "--workers", "1", "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    manifest = read_manifest(out)
    computed = manifest["sessions"][-1]["units_computed"]
    assert "vd-l0" not in computed and manifest["cells"]["vd-l0"]["reused"] is True
    assert sum(computed.values()) <= 4  # at most the 2 unfinished cells x 2 chunks
    assert (out / "cells" / "vd-l0.nc").stat().st_mtime_ns == mtime
    assert len(manifest["sessions"]) == 2 and manifest["status"] == "complete"

    assert run_store(plan_of(text, registry), registry, fresh, SerialExecutor(registry)).ok  # uninterrupted
    assert cell_bytes(out) == cell_bytes(fresh)
    pd.testing.assert_frame_equal(pd.read_parquet(out / "runs.parquet"), pd.read_parquet(fresh / "runs.parquet"),
                                  check_exact=True)
    assert not list((out / "cells").glob("*/chunk-*"))  # assembled cells leave no chunk files behind


# -- failure isolation -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("workers", ["1", "2"])
def test_failing_plugin_fails_its_cell_only(tmp_path, workers):
    (tmp_path / "navbench_test_exploding.py").write_text(FAILING_PLUGIN)
    matrix = tmp_path / "m.toml"
    matrix.write_text(matrix_text(("unaided", "boom"), runs=4, chunk_runs=2))
    out = tmp_path / "out"
    env = {"PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    proc = cli("-p", "navbench_test_exploding", "matrix", str(matrix), "--out", str(out), "--workers", workers,
               env_extra=env)
    assert proc.returncode == 1, proc.stderr
    failed = [line for line in proc.stdout.splitlines() if "FAILED" in line and "boom" in line][0]
    for part in ("cell 'boom' runs 0-1", "plugin 'navbench_test_exploding'", "aiding 'exploding'",
                 "RuntimeError: the exploding aiding source exploded", "navbench_test_exploding.py"):
        assert part in failed
    assert "1 of 2 cell(s) FAILED" in proc.stdout
    manifest = read_manifest(out)
    assert manifest["cells"]["unaided"]["status"] == "complete"
    assert manifest["cells"]["boom"]["status"] == "failed" and "Traceback" in manifest["cells"]["boom"]["traceback"]
    assert manifest["status"] == "failed"
    assert set(pd.read_parquet(out / "runs.parquet")["cell"]) == {"unaided"}
    assert not (out / "cells" / "boom.nc").exists()


# -- store and progress details --------------------------------------------------------------------------------------

def test_store_refuses_foreign_directory_and_second_writer(tmp_path, registry):
    plan = plan_of(matrix_text(("unaided",), runs=2), registry)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("keep me")
    with pytest.raises(ConfigError, match="not a navbench result store"):
        ResultStore.open(foreign, plan, registry)
    store = ResultStore.open(tmp_path / "s", plan, registry)
    with pytest.raises(ConfigError, match="another navbench matrix is writing"):
        ResultStore.open(tmp_path / "s", plan, registry)
    store.close("interrupted")
    from navbench.study.results import open_cell

    with pytest.raises(ConfigError, match="no complete cell 'unaided'"):
        open_cell(tmp_path / "s", "unaided")


def test_progress_log_lines_and_quiet():
    import io

    stream = io.StringIO()
    progress = Progress(total_runs=100, total_cells=4, done_runs=25, done_cells=1, mode="log", stream=stream,
                        every_s=0.0)
    progress.advance(25)
    progress.cell_done()
    progress.close()
    lines = stream.getvalue().splitlines()
    assert lines[-1].startswith("navbench matrix: 50/100 runs (50%), cells 2/4 done")
    assert "ETA" in lines[-1]
    quiet = io.StringIO()
    silent = Progress(100, 4, mode="none", stream=quiet)
    silent.advance(10)
    silent.message("FAILED x")
    assert quiet.getvalue() == ""


def _flip_a_bit(path: Path, offset_from_end: int = 100) -> None:
    data = bytearray(path.read_bytes())
    data[-offset_from_end] ^= 0x01
    path.write_bytes(bytes(data))


def test_checksums_catch_a_flipped_bit_and_resume_recomputes_it(tmp_path, registry):
    """Issue #13 item 3: one flipped bit in runs.parquet went unnoticed (the report exited 0 with a blank baseline);
    the manifest's sha256 of every file now catches it, in a reader and in a resumed matrix alike."""
    from navbench.study.store import open_cell, read_runs

    out = tmp_path / "store"
    plan = plan_of(matrix_text(("unaided",), runs=4, chunk_runs=4), registry)
    run_store(plan, registry, out, SerialExecutor(registry))
    manifest = read_manifest(out)
    assert set(manifest["checksums"]) == {"cells/unaided.nc", "cells/unaided.runs.parquet", "runs.parquet"}
    original = cell_bytes(out)
    _flip_a_bit(out / "runs.parquet")
    with pytest.raises(ConfigError, match=r"runs\.parquet: changed or damaged since it was written.*navbench "
                                          r"matrix test\.toml --out"):
        read_runs(out)
    _flip_a_bit(out / "cells" / "unaided.nc")  # in the data, not the header: the cell hash still reads right
    with pytest.raises(ConfigError, match=r"unaided\.nc: changed or damaged") as info:
        open_cell(out, "unaided")
    assert "\n" not in str(info.value)
    again = run_store(plan, registry, out, SerialExecutor(registry))  # resume: the damaged cell is recomputed
    assert again.units_computed == 1 and cell_bytes(out) == original
    read_runs(out)  # and runs.parquet rewritten with its new checksum


def test_a_cell_reused_whole_keeps_its_cost_record(tmp_path, registry):
    """A resumed matrix with a cell added reuses the complete cells; their compute time, times and peak memory are
    those measured when they were computed (the report's cost table read zeros for them before), and the added
    cell's are its own."""
    out = tmp_path / "store"
    run_store(plan_of(matrix_text(("unaided",), runs=2, chunk_runs=2), registry), registry, out,
              SerialExecutor(registry))
    first = read_manifest(out)["cells"]["unaided"]
    assert first["compute_s"] > 0 and first["finished_at"]
    again = run_store(plan_of(matrix_text(("unaided", "vd-l1"), runs=2, chunk_runs=2), registry), registry, out,
                      SerialExecutor(registry))
    assert again.units_computed == 1
    cells = read_manifest(out)["cells"]
    kept = {key: cells["unaided"].get(key) for key in ("compute_s", "started_at", "finished_at", "peak_rss_mb")}
    assert kept == {key: first.get(key) for key in kept} and cells["unaided"]["reused"] is True
    assert cells["vd-l1"]["compute_s"] > 0 and cells["vd-l1"]["reused"] is False


def test_damaged_store_files_are_one_line_naming_the_file(tmp_path, registry):
    """Issue #13 item 6: a truncated cell netCDF gave ``ValueError: cannot reshape…`` and a truncated manifest a bare
    ``JSONDecodeError``, neither naming the file."""
    import json as json_module

    from navbench.study.store import open_cell

    out = tmp_path / "store"
    run_store(plan_of(matrix_text(("unaided",), runs=2), registry), registry, out, SerialExecutor(registry))
    cell = out / "cells" / "unaided.nc"
    cell.write_bytes(cell.read_bytes()[: cell.stat().st_size // 2])
    manifest = json_module.loads((out / "manifest.json").read_text())
    manifest["checksums"].pop("cells/unaided.nc")  # as a store written before checksums: the read itself must say
    (out / "manifest.json").write_text(json_module.dumps(manifest))
    with pytest.raises(ConfigError, match=r"unaided\.nc: cannot be read as a cell dataset") as info:
        open_cell(out, "unaided")
    assert "\n" not in str(info.value) and "navbench matrix" in str(info.value)
    text = (out / "manifest.json").read_text()
    (out / "manifest.json").write_text(text[: len(text) // 2])
    result = cli("report", str(out), "--no-mission", "--out", str(tmp_path / "report"))
    assert result.returncode == 2, result.stderr
    line = result.stderr.strip()
    assert "\n" not in line and "manifest.json: damaged" in line and "Traceback" not in result.stderr


def test_a_component_value_it_refuses_fails_the_plan_before_any_work(tmp_path, registry):
    """Issue #13 item 9: an aiding source's parameter error (here a VD level the surrogate has no table for) appeared
    only when its cell started, after the other cells were computed."""
    text = matrix_text(("unaided", "vd-bad"), extra="""
        [strategies.vd-bad]
        aiding = [{ id = "usbl_tight" }, { id = "magnetometer" }, { id = "vehicle_dynamics", level = 7 }]
        """)
    with pytest.raises(ConfigError, match=r"cell 'vd-bad': .*level") as info:
        plan_of(text, registry)
    assert "\n" not in str(info.value)
    matrix = tmp_path / "m.toml"
    matrix.write_text(text)
    result = cli("matrix", str(matrix), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet")
    assert result.returncode == 2 and "cell 'vd-bad'" in result.stderr
    assert not (tmp_path / "out").exists()  # nothing computed, nothing written


def test_a_chunk_that_cannot_fit_in_memory_is_refused_with_one_that_does(registry):
    """Issue #13 item 9: one 100 000-run chunk failed every cell with MemoryError, without an estimate beforehand."""
    from navbench.study.matrix import UNIT_BASE_BYTES, check_unit_memory, unit_memory_bytes

    plan = plan_of(matrix_text(("unaided",), runs=100_000, chunk_runs=100_000), registry)
    per_run = unit_memory_bytes(plan, 1) - UNIT_BASE_BYTES  # 8 s at 100 Hz: 800 samples x 240 B
    assert per_run == pytest.approx(800 * 240.0)
    available = 8e9
    with pytest.raises(ConfigError, match=r"matrix.chunk_runs = 100000: 1 work unit\(s\) at once need about 19\.5 GB "
                                          r".*more than the 8\.0 GB this machine has free; use --chunk-runs "
                                          r"(\d+) or fewer") as info:
        check_unit_memory(plan, workers=4, available_bytes=available)  # 1 unit per cell: 1 at a time
    fit = int(re.search(r"--chunk-runs (\d+)", str(info.value)).group(1))
    assert unit_memory_bytes(plan, fit) <= available < unit_memory_bytes(plan, fit + 1)
    check_unit_memory(plan_of(matrix_text(("unaided",), runs=100_000, chunk_runs=fit), registry), 1, available)
    check_unit_memory(plan, workers=2, available_bytes=None)  # unknown: not checked


# -- unit size: "auto" ------------------------------------------------------------------------------------------------

PAPER_COSTS = (675.0, 675.0, 1296.0, 1296.0, 1296.0)  # unaided, unaided-calibrated, vd-l1..3: 15² x 3, 18² x 4


@pytest.mark.parametrize(("cells", "runs", "workers", "size"), [
    (5, 300, 2, 150),  # five like cells on two cores: two units per cell, five rounds
    (PAPER_COSTS, 300, 2, 300),  # the paper matrix: VD, VD | VD, unaided, unaided balances with one unit per cell
    (PAPER_COSTS, 300, 16, 75),
    (1, 300, 16, 19),  # fewer cells than workers: 16 units of <= 19 runs fill the 16 workers in one round
    (24, 300, 2, 300),  # many cells: one unit per cell, the step's fixed cost paid once per cell
    (5, 300, 1, 300),
    ((10.0, 1.0, 1.0), 300, 2, 150),  # one heavy cell: split, so that the light ones fill the other worker
    (1, 7, 4, 2),
    (3, 1, 8, 1),
])
def test_auto_unit_size_minimises_the_modelled_wall_time(cells, runs, workers, size):
    """``auto_chunk_runs`` against a brute force over every unit size, of the model it states: units of ``n`` runs
    (the last one what is left), each costing ``w (FIXED_COST_RUNS + n_u)`` for its cell's cost ``w``, handed out
    longest first to the least loaded worker (simulated here step by step); the optimum with the fewest units."""
    from navbench.study.matrix import FIXED_COST_RUNS, auto_chunk_runs

    sc = {"duration_s": 200.0, "imu_rate_hz": 100.0}
    got = auto_chunk_runs(runs, cells, workers, sc, None)
    assert got == size
    weights = [1.0] * cells if isinstance(cells, int) else list(cells)

    def wall(n):
        costs = sorted((w * (FIXED_COST_RUNS + min(n, runs - start)) for w in weights for start in range(0, runs, n)),
                       reverse=True)
        loads = [0.0] * workers
        for cost in costs:
            loads[loads.index(min(loads))] += cost
        return max(loads)

    walls = {n: wall(n) for n in range(1, runs + 1)}
    best = min(walls.values())
    assert walls[got] == pytest.approx(best, rel=1e-12)
    fewest = min(-(-runs // n) for n, w in walls.items() if w <= best * (1 + 1e-12))
    assert -(-runs // got) == fewest


def test_the_modelled_wall_is_the_longest_first_schedule():
    """:func:`modelled_wall` by hand: 5, 4, 3, 3, 3 on 2 workers longest first is 5+3 | 4+3+3 (10); on 3 workers
    5 | 4+3 | 3+3 (7); more workers than units: the longest unit."""
    from navbench.study.matrix import modelled_wall

    assert modelled_wall([3, 5, 3, 4, 3], 2) == 10
    assert modelled_wall([3, 5, 3, 4, 3], 3) == 7
    assert modelled_wall([3, 5], 8) == 5


def test_units_go_out_longest_first(registry):
    """The cells' cost is the structural estimate (``n² (1 + sources)``); the matrix submits the units in decreasing
    order of it, cells of like cost in file order."""
    from navbench.study.executors import run_matrix

    plan = plan_of(matrix_text(("unaided", "vd-l0", "vd-l1"), runs=6, chunk_runs=4), registry)
    assert {c.id: c.cost for c in plan.cells} == {"unaided": 15 * 15 * 3, "vd-l0": 18 * 18 * 4, "vd-l1": 18 * 18 * 4}
    assert plan.unit_cost(plan.cells[1], range(4)) > plan.unit_cost(plan.cells[1], range(2)) > plan.unit_cost(
        plan.cells[0], range(4))

    class Recorder:  # an executor that records what it is handed and computes nothing
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return None

        def describe(self):
            return {"executor": "recorder"}

        def run(self, units):
            self.order = [(u.cell_id, u.runs) for u in units]
            return iter(())

    class Store:
        manifest = {"cells": {c.id: {"status": "pending", "runs_done": 0} for c in plan.cells}, "sessions": [{}]}

        def pending(self):
            return [(cell, runs) for cell in plan.cells for runs in plan.chunks()]

        def close(self, status):
            self.status = status

    recorder = Recorder()
    run_matrix(plan, Store(), recorder, registry)
    # An estimator declares its own cost factor: the UKF's cell weighs 6x its EKF twin's, 9x with the sigma update
    # (an instance's declaration, from its parameters).
    ukf = plan_of(matrix_text(("unaided", "u-ukf", "u-ukf-sigma"), runs=2, extra="""
        [strategies.u-ukf]
        estimator = { id = "ukf" }
        aiding = [{ id = "usbl_tight" }, { id = "magnetometer" }]
        [strategies.u-ukf-sigma]
        estimator = { id = "ukf", update = "sigma" }
        aiding = [{ id = "usbl_tight" }, { id = "magnetometer" }]
        """), registry)
    assert ukf.cell("u-ukf").cost == 6.0 * ukf.cell("unaided").cost
    assert ukf.cell("u-ukf-sigma").cost == 9.0 * ukf.cell("unaided").cost
    assert recorder.order == [("vd-l0", (0, 1, 2, 3)), ("vd-l1", (0, 1, 2, 3)), ("vd-l0", (4, 5)), ("vd-l1", (4, 5)),
                              ("unaided", (0, 1, 2, 3)), ("unaided", (4, 5))]


def test_auto_unit_size_fits_in_half_the_free_memory():
    from navbench.study.matrix import _unit_memory, auto_chunk_runs

    sc = {"duration_s": 200.0, "imu_rate_hz": 100.0}  # 4.8 MB per run
    free = 2e9  # two units at once in 1 GB: at most 41 runs each (0.3 GB + 41 x 4.8 MB)
    size = auto_chunk_runs(300, 5, 2, sc, free)
    assert 2 * _unit_memory(sc, size) <= 0.5 * free and 30 <= size <= 41
    assert auto_chunk_runs(300, 5, 2, sc, None) == 150
    assert 2 * _unit_memory(sc, auto_chunk_runs(300, PAPER_COSTS, 2, sc, free)) <= 0.5 * free
    assert auto_chunk_runs(300, 5, 2, sc, 1e3) == 1  # nothing fits: one run per unit, never zero


def test_a_plan_sizes_auto_units_for_its_workers_and_keeps_a_stores(tmp_path, registry):
    """No ``chunk_runs`` in the file is ``"auto"``; the plan's size is the rule's for its cells and workers, a resumed
    store's when one is given; a number is kept; anything else is one ConfigError naming the key."""
    text = matrix_text(("unaided", "vd-l0"), runs=8).replace("chunk_runs = 25\n", "")
    assert "chunk_runs" not in text
    for workers, size in ((1, 8), (2, 8), (4, 4), (16, 1)):  # two cells: one unit each fills two workers
        plan = resolve_matrix(parse(text), registry, "m.toml", workers=workers)
        assert plan.chunk_runs_auto and plan.chunk_runs == size, workers
    assert resolve_matrix(parse(text), registry, "m.toml", workers=4, previous_chunk_runs=3).chunk_runs == 3
    fixed = resolve_matrix(parse(matrix_text(chunk_runs=5)), registry, "m.toml", workers=4, previous_chunk_runs=3)
    assert (fixed.chunk_runs, fixed.chunk_runs_auto) == (5, False)
    with pytest.raises(ConfigError, match=r"^matrix.chunk_runs = 'fast': expected \"auto\" or an integer from 1 to "
                                          r"100000$"):
        resolve_matrix(parse(matrix_text(chunk_runs='"fast"')), registry, "m.toml")


def test_a_resumed_store_keeps_its_unit_size_whatever_the_workers(tmp_path):
    """Written with 2 workers (auto: units of 4 of the 8 runs), rerun with 1 (auto alone would be one unit of 8):
    the store's unit size is kept (the plan's rule for it, with partial chunks, is in the test above) and the
    complete cell is reused."""
    matrix = tmp_path / "m.toml"
    matrix.write_text(matrix_text(("unaided",), runs=8).replace("chunk_runs = 25\n", ""))
    out = tmp_path / "store"
    first = cli("matrix", str(matrix), "--out", str(out), "--workers", "2", "--quiet")
    assert first.returncode == 0, first.stderr
    assert read_manifest(out)["chunk_runs"] == 4 and ResultStore.recorded_chunk_runs(out) == 4
    again = cli("matrix", str(matrix), "--out", str(out), "--workers", "1", "--quiet")
    assert again.returncode == 0, again.stderr
    manifest = read_manifest(out)
    assert manifest["chunk_runs"] == 4 and manifest["cells"]["unaided"]["reused"] is True
    assert manifest["sessions"][-1]["units_computed"] == {}
    assert ResultStore.recorded_chunk_runs(tmp_path / "nowhere") is None
