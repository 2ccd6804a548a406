"""``navbench report``: a report built from a tiny matrix, its numbers recomputed from the raw cell datasets, and
its ``index.html`` rendered in headless Chromium (every figure loads, the page logs nothing)."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from navbench.plugins import load_registry
from navbench.study.executors import SerialExecutor, run_matrix
from navbench.study.matrix import resolve_matrix
from navbench.study.results import open_cell
from navbench.study.store import ResultStore, read_manifest

# A 12 s version of the paper's mission: two outages and a current window, all strategies of the headline table.
TINY = textwrap.dedent("""
    [scenario]
    name = "tiny-report"
    duration_s = 12.0
    imu_rate_hz = 100.0
    filter_rate_hz = 50.0
    [truth]
    plant = "infante"
    [truth.current]
    speed_mps = 0.1
    from_deg = 110.0
    start_s = 6.0
    end_s = 11.0
    [sensors.imu]
    [sensors.magnetometer]
    [sensors.usbl]
    transponder_e_m = [0.0, 200.0, 0.0]
    outages_s = [[3.0, 5.0], [7.0, 9.0]]
    [sensors.actuators]
    [matrix]
    strategies = ["unaided", "vd-l1", "vd-l3"]
    runs = 4
    seed = 5
    settle_s = 2.0
    """)
SETTLE_S = 2.0
OUTAGES_S = [(3.0, 5.0), (7.0, 9.0)]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """The tiny matrix's result store (computed once for the module, truth cached outside the user's home)."""
    import tomllib

    base = tmp_path_factory.mktemp("report")
    env = pytest.MonkeyPatch()
    env.setenv("NAVBENCH_CACHE_DIR", str(base / "cache"))  # the report subprocesses inherit it
    registry = load_registry()
    (base / "tiny.toml").write_text(TINY)
    plan = resolve_matrix(tomllib.loads(TINY), registry, str(base / "tiny.toml"))
    out = base / "results"
    with SerialExecutor(registry) as executor:
        store = ResultStore.open(out, plan, registry, session={"argv": ["matrix", "tiny.toml"], "executor": "serial"})
        outcome = run_matrix(plan, store, executor, registry)
    assert not outcome.failed
    yield out
    env.undo()


@pytest.fixture(scope="module")
def report_dir(store):
    """The report, written by the CLI exactly as a user runs it."""
    out = store.parent / "report"
    done = subprocess.run([sys.executable, "-m", "navbench.cli", "report", str(store), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "numeric paper results differ" in done.stdout and "divergence checks hold" in done.stdout
    return out


def headline(report_dir) -> pd.DataFrame:
    return pd.read_csv(report_dir / "headline.csv")


def row(table: pd.DataFrame, metric: str, cell: str) -> pd.Series:
    rows = table[(table["metric"] == metric) & (table["cell"] == cell)]
    assert len(rows) == 1, (metric, cell)
    return rows.iloc[0]


def test_writes_every_file_and_the_headline_columns(report_dir):
    for name in ("index.html", "summary.md", "headline.csv", "windows.csv", "paired.csv", "cells.csv",
                 "consistency.csv", "cost.csv", "sessions.csv", "provenance.json"):
        assert (report_dir / name).stat().st_size > 0, name
    for fig in ("mission", "pos_err_rms", "vel_err_rms", "euler_err_rms", "vd_vel_err_rms", "vd_acc_err_rms",
                "vd_omega_err_rms", "nees", "nis", "forest"):
        assert (report_dir / "figures" / f"{fig}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", fig
    table = headline(report_dir)
    assert list(table.columns[:4]) == ["metric", "strategy", "navbench", "paper"]
    # The paper's numbers where it gives one, empty where it does not.
    assert row(table, "position RMS ratio unaided/VD", "vd-l1")["paper"] == 2.5
    assert row(table, "position RMS ratio unaided/VD", "vd-l3")["paper"] == 1.5
    assert row(table, "outage 2 y drift", "unaided")["paper"] == 17.62
    assert row(table, "outage 1 drift ratio unaided/VD", "vd-l3")["paper"] == 9.0
    assert np.isnan(row(table, "outage 1 drift ratio unaided/VD", "vd-l1")["paper"])
    assert np.isnan(row(table, "outage 1 horizontal drift", "unaided")["paper"])
    raw = (report_dir / "headline.csv").read_text().splitlines()
    assert any(line.startswith("outage 1 horizontal drift,unaided,") and ",," in line for line in raw)


def test_headline_numbers_recomputed_from_the_cell_datasets(store, report_dir):
    table = headline(report_dir)
    cells = {c: open_cell(store, c) for c in ("unaided", "vd-l1", "vd-l3")}

    def pooled_pos_rms(ds):  # RMS of |δp| over every run and every sample with t >= settle_s
        err = ds["pos_err"].sel(time=slice(SETTLE_S, None)).values.astype(float)
        return np.sqrt(np.mean(np.sum(err**2, axis=2)))

    def y_drift(ds, window):  # RMS over runs of the east-error change over the window
        ends = ds["pos_err"].sel(axis_ned="e").sel(time=list(window), method="nearest").values.astype(float)
        return np.sqrt(np.mean((ends[:, 1] - ends[:, 0]) ** 2))

    def yaw_rms(ds):
        yaw = ds["euler_err"].sel(axis_rpy="yaw", time=slice(SETTLE_S, None)).values.astype(float)
        return np.degrees(np.sqrt(np.mean(yaw**2)))

    # float32 datasets, float64 sums in both: agreement to 1e-6 relative.
    for vd in ("vd-l1", "vd-l3"):
        expected = pooled_pos_rms(cells["unaided"]) / pooled_pos_rms(cells[vd])
        got = row(table, "position RMS ratio unaided/VD", vd)
        assert got["navbench"] == pytest.approx(expected, rel=1e-6)
        assert got["ci_low"] <= got["navbench"] <= got["ci_high"]
        assert row(table, "outage 2 y drift ratio unaided/VD", vd)["navbench"] == pytest.approx(
            y_drift(cells["unaided"], OUTAGES_S[1]) / y_drift(cells[vd], OUTAGES_S[1]), rel=1e-6)
    for cell, ds in cells.items():
        assert row(table, "outage 2 y drift", cell)["navbench"] == pytest.approx(y_drift(ds, OUTAGES_S[1]), rel=1e-6)
        assert row(table, "yaw RMS", cell)["navbench"] == pytest.approx(yaw_rms(ds), rel=1e-8)
        assert row(table, "diverged runs", cell)["navbench"] == int(ds["diverged"].sum())


def test_window_ratios_recomputed_from_the_cell_datasets(store, report_dir):
    """The per-phase ratios (TINY: the current starts at 6 s, settle 2 s) from the raw datasets, by hand."""
    windows = pd.read_csv(report_dir / "windows.csv")
    cells = {c: open_cell(store, c) for c in ("unaided", "vd-l1", "vd-l3")}
    assert set(windows["window"]) == {"before_current", "current_on"}

    def pooled(ds, t0, t1, variable="pos_err"):
        err = ds[variable].sel(time=slice(t0, t1)).values.astype(float)
        return np.sqrt(np.mean(np.sum(err**2, axis=2)))

    for vd in ("vd-l1", "vd-l3"):
        for window, (t0, t1) in {"before_current": (SETTLE_S, 6.0), "current_on": (6.0, 12.0)}.items():
            got = windows[(windows["cell"] == vd) & (windows["window"] == window)].set_index("metric")
            assert got.loc["position RMS", "ratio"] == pytest.approx(
                pooled(cells["unaided"], t0, t1) / pooled(cells[vd], t0, t1), rel=1e-6)
            assert got.loc["attitude RMS", "ratio"] == pytest.approx(
                pooled(cells["unaided"], t0, t1, "att_err") / pooled(cells[vd], t0, t1, "att_err"), rel=1e-6)
            assert got.loc["position RMS", "ci_low"] <= got.loc["position RMS", "ratio"] <= got.loc[
                "position RMS", "ci_high"]
    # The per-window columns of runs.parquet are there for every cell.
    runs = pd.read_parquet(store / "runs.parquet")
    assert runs["pos_rms_before_current_m"].notna().all() and runs["yaw_rms_current_on_deg"].notna().all()
    assert "Where the VD helps" in (report_dir / "summary.md").read_text("utf-8")


def test_divergence_checks_are_counted_apart(report_dir):
    """The verdict counts numeric results and the 'no run diverged' checks separately."""
    table = headline(report_dir)
    numeric = table[table["paper"].notna() & (table["paper"] != 0)]
    checks = table[table["metric"] == "diverged runs"]
    summary = (report_dir / "summary.md").read_text("utf-8")
    differ = int(numeric["differs"].sum())
    assert (f"Of the {len(numeric)} numeric results the paper states" in summary
            and f"{len(numeric) - differ} are within 30 % of navbench's and {differ} differ by more" in summary)
    assert f"{len(checks) - int(checks['differs'].sum())} of the {len(checks)} divergence checks hold" in summary


def test_differs_flag_is_the_30_percent_rule(report_dir):
    table = headline(report_dir)
    stated = table[table["paper"].notna() & (table["paper"] != 0)]
    assert len(stated) >= 10
    expected = (stated["navbench"] / stated["paper"] - 1).abs() > 0.30
    assert (stated["differs"].astype(bool) == expected).all()
    html = (report_dir / "index.html").read_text()
    # Said plainly next to the number, as many times as there are flagged rows.
    assert html.count('<span class="differs">') == int(table["differs"].sum())


def test_paired_comparisons_match_scipy_on_the_runs(store, report_dir):
    paired = pd.read_csv(report_dir / "paired.csv")
    runs = pd.read_parquet(store / "runs.parquet")
    for cell in ("vd-l1", "vd-l3"):
        got = paired[(paired["cell"] == cell) & (paired["column"] == "pos_rms_m")].iloc[0]
        a = runs[runs["cell"] == cell].sort_values("run")["pos_rms_m"].to_numpy()
        b = runs[runs["cell"] == "unaided"].sort_values("run")["pos_rms_m"].to_numpy()
        ci = stats.ttest_rel(a, b).confidence_interval(0.95)
        # The CSV keeps 10 significant digits.
        assert got["mean_difference"] == pytest.approx(np.mean(a - b), rel=1e-8)
        assert (got["ci_low"], got["ci_high"]) == pytest.approx((ci.low, ci.high), rel=1e-8)
        assert got["baseline"] == "unaided" and got["runs"] == 4


def test_consistency_and_cost_tables(store, report_dir):
    consistency = pd.read_csv(report_dir / "consistency.csv")
    assert set(consistency["statistic"]) >= {"nees", "nis_usbl_tight", "nis_magnetometer", "nis_vehicle_dynamics"}
    assert consistency[["in_band_all", "in_band_after_settle"]].apply(lambda c: c.between(0, 1)).all().all()
    cost = pd.read_csv(report_dir / "cost.csv")
    manifest = read_manifest(store)
    for entry in cost.itertuples():
        compute = manifest["cells"][entry.cell]["compute_s"]
        # 12 s at 50 Hz = 600 filter steps per run, 4 runs; the CSV keeps 10 significant digits.
        assert entry.steps_per_run == 600
        assert entry.per_run_step_us == pytest.approx(1e6 * compute / (4 * 600), rel=1e-8)


def test_the_observability_section_reads_the_phases(report_dir):
    """Run 0 of every cell, per mission phase (settling, the fixes, the two outages): in an outage no strategy learns
    anything about position (the magnetometer has no position term, nor has the VD residual: exactly 1), with fixes
    every position axis is determined better than its prior; the VD filters observe the velocity in the outages, the
    baseline does not. Both tables and the section are written."""
    table = pd.read_csv(report_dir / "observability.csv")
    assert set(table["cell"]) == {"unaided", "vd-l1", "vd-l3"}
    phases = table.drop_duplicates(["t0_s", "t1_s", "phase"])[["t0_s", "t1_s", "phase"]].values.tolist()
    assert phases == [[0.0, 2.0, "settling"], [2.0, 3.0, "aided"], [3.0, 5.0, "outage"], [5.0, 7.0, "aided"],
                      [7.0, 9.0, "outage"], [9.0, 12.0, "aided"]]
    assert ((table["sd_ratio"] > 0) & (table["sd_ratio"] <= 1.0 + 1e-12)).all()
    pos = table[table["axis"].str.startswith("pos.")]
    np.testing.assert_allclose(pos[pos["phase"] == "outage"]["sd_ratio"], 1.0, atol=1e-12)
    assert (pos[(pos["phase"] == "aided") & (pos["t0_s"] == 5.0)]["sd_ratio"] < 1.0).all()
    vel = table[table["axis"].str.startswith("vel.") & (table["phase"] == "outage")]
    assert vel[vel["cell"] == "unaided"]["sd_ratio"].min() > 0.999
    # 2 s outages inside the first 10 s: the VD residual informs every velocity axis (the least informed one keeps
    # 0.6-0.8 of its prior here), where the baseline learns nothing.
    assert vel[vel["cell"] == "vd-l1"]["sd_ratio"].max() < 0.9
    directions = pd.read_csv(report_dir / "observability_directions.csv")
    assert len(directions) == 3 * 6 and directions["direction"].str.len().min() > 0
    summary = (report_dir / "summary.md").read_text()
    assert "## What the aiding makes observable" in summary and "### vd-l3" in summary


def test_index_html_is_self_contained_with_provenance(store, report_dir):
    html = (report_dir / "index.html").read_text()
    assert "<script" not in html and "<link" not in html and "url(" not in html
    # Nothing is fetched: every src is a data URI (a plain <a href> to the web would still be allowed).
    sources = re.findall(r'\bsrc="([^"]*)"', html)
    assert len(sources) == 11  # Figs. 3-9, NEES, NIS, the forest plot and the observability heat map
    for src in sources:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    manifest = read_manifest(store)
    assert manifest["config_hash"] in html
    assert f"master seed</td><td>{manifest['seed']}" in html
    for module, meta in manifest["plugins"].items():
        assert f"<td>{module}</td><td>{meta['distribution']}</td><td>{meta['version']}</td>" in html
    assert "navbench matrix tiny.toml" in html
    provenance = json.loads((report_dir / "provenance.json").read_text())
    assert provenance["config_hash"] == manifest["config_hash"] and provenance["runs"] == 4


def test_differences_are_explained_with_this_reports_numbers(report_dir):
    """The 'why it differs' section quotes this report's own baseline drift, in both the page and the summary."""
    table = headline(report_dir)
    drift = float(row(table, "outage 2 y drift", "unaided")["navbench"])
    summary = (report_dir / "summary.md").read_text(encoding="utf-8")
    section = summary.split("### Why navbench differs from the paper where it does", 1)[1].split("## Figures", 1)[0]
    assert f"'unaided' {drift:.4g} m, where the paper reports 17.62 m" in section
    assert "surrogate" in section
    assert "Why navbench differs from the paper where it does" in (report_dir / "index.html").read_text("utf-8")


def test_report_of_a_directory_that_is_not_a_store(tmp_path):
    done = subprocess.run([sys.executable, "-m", "navbench.cli", "report", str(tmp_path)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode != 0
    assert "not a navbench result store" in done.stderr
    assert not (tmp_path / "report").exists()


# -- rendering in headless Chromium ----------------------------------------------------------------------------------

# Injected into a copy of the page (the report itself has no script): after the load event it writes the number of
# images and of decoded ones (naturalWidth > 0) into the DOM, and every error event (a broken image fires one).
PROBE_HEAD = ("<script>window.__nbErrors=[];window.addEventListener('error',function(e){window.__nbErrors.push("
              "String(e.message||(e.target&&e.target.tagName)))},true);</script>")
PROBE_BODY = ("<script>window.addEventListener('load',function(){var im=[].slice.call(document.images);"
              "var p=document.createElement('pre');p.id='nb-probe';p.textContent=JSON.stringify({total:im.length,"
              "loaded:im.filter(function(i){return i.complete&&i.naturalWidth>0}).length,errors:window.__nbErrors});"
              "document.body.appendChild(p);});</script>")


def chromium() -> str:
    path = shutil.which("chromium")
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed in CI: .ci/run must install Debian's chromium package")
        pytest.skip("chromium is not installed (apt-get install -y chromium); CI installs it and runs this test")
    return path


def render(page: Path, tmp_path: Path) -> tuple[dict, list[str]]:
    """Load ``page`` (with the probe) in headless Chromium: (probe result, console lines of the page)."""
    probed = tmp_path / "probed.html"
    text = page.read_text()
    probed.write_text(text.replace("</head>", PROBE_HEAD + "</head>", 1).replace("</body>", PROBE_BODY + "</body>", 1))
    done = subprocess.run(
        [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
         "--virtual-time-budget=10000",  # run the page's timers and the load event before dumping
         "--dump-dom", probed.as_uri()],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    found = re.search(r'<pre id="nb-probe">(.*?)</pre>', done.stdout, re.S)
    assert found, "the probe did not run: " + done.stdout[-500:]
    # Chromium logs every console message of a page as "CONSOLE"; the report has no script and the probe logs
    # nothing, so any such line is an error of the page (dbus noise of a container is not about the page).
    console = [line for line in done.stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]
    return json.loads(found.group(1).replace("&quot;", '"')), console


def test_index_html_renders_in_chromium_with_every_figure(report_dir, tmp_path):
    probe, console = render(report_dir / "index.html", tmp_path)
    assert probe["total"] == 11  # Figs. 3-9, NEES, NIS, the forest plot and the observability heat map
    assert probe["loaded"] == probe["total"], probe
    assert probe["errors"] == [] and console == []


def test_the_chromium_probe_sees_a_broken_figure(report_dir, tmp_path):
    # The check above can fail: one corrupted figure is reported as not loaded, with an error event.
    page = tmp_path / "broken.html"
    page.write_text(re.sub(r'src="data:image/png;base64,[^"]{64}', 'src="data:image/png;base64,AAAA',
                           (report_dir / "index.html").read_text(), count=1))
    probe, _console = render(page, tmp_path)
    assert probe["total"] == 11 and probe["loaded"] == 10
    assert probe["errors"] == ["IMG"]


# -- sweeps ----------------------------------------------------------------------------------------------------------

# A 10 s mission with two sweeps: the second outage's length L = 0 (left out), 1, 2 s (the base scenario has L = 2)
# and the VD model's relative 1σ (0.03 is the paper's level 1; 0.2 is no paper level). unaided has no VD source, so
# the σ sweep does not apply to it: 3 unaided cells + 3 × 2 vd-l1 cells.
SWEEP_TINY = textwrap.dedent("""
    [scenario]
    name = "tiny-sweep"
    duration_s = 10.0
    imu_rate_hz = 100.0
    filter_rate_hz = 50.0
    [truth]
    plant = "infante"
    [truth.current]
    speed_mps = 0.1
    from_deg = 110.0
    start_s = 5.0
    end_s = 9.5
    [sensors.imu]
    [sensors.magnetometer]
    [sensors.usbl]
    transponder_e_m = [0.0, 200.0, 0.0]
    outages_s = [[2.0, 4.0], [6.0, 8.0]]
    [sensors.actuators]
    [matrix]
    strategies = ["unaided", "vd-l1"]
    runs = 4
    seed = 3
    settle_s = 1.0
    [[matrix.sweep]]
    param = "sensors.usbl.outages_s"
    name = "outage2"
    values = [[[2.0, 4.0]], [[2.0, 4.0], [6.0, 7.0]], [[2.0, 4.0], [6.0, 8.0]]]
    labels = ["0", "1", "2"]
    [[matrix.sweep]]
    param = "aiding.vehicle_dynamics.level"
    name = "sigma"
    values = [0.03, 0.2]
    """)
SWEEP_SETTLE_S = 1.0
SWEPT_WINDOW_S = {"0": (6.0, 6.0), "1": (6.0, 7.0), "2": (6.0, 8.0)}  # L = 0: the zero-length window


@pytest.fixture(scope="module")
def sweep_store(tmp_path_factory):
    import tomllib

    base = tmp_path_factory.mktemp("sweep")
    env = pytest.MonkeyPatch()
    env.setenv("NAVBENCH_CACHE_DIR", str(base / "cache"))
    registry = load_registry()
    plan = resolve_matrix(tomllib.loads(SWEEP_TINY), registry, str(base / "sweep.toml"))
    assert len(plan.cells) == 9
    out = base / "results"
    with SerialExecutor(registry) as executor:
        store = ResultStore.open(out, plan, registry, session={"argv": ["matrix", "sweep.toml"], "executor": "serial"})
        assert not run_matrix(plan, store, executor, registry).failed
    yield out
    env.undo()


@pytest.fixture(scope="module")
def sweep_report(sweep_store):
    from navbench.report import build_report

    return build_report(sweep_store, sweep_store.parent / "report", mission=False)


def _horizontal_change(ds, window) -> np.ndarray:
    """Per-run |Δδp_NE| over a window, straight from the cell dataset (nearest output samples to its ends)."""
    ends = ds["pos_err"].sel(time=list(window), method="nearest").values.astype(float)  # (N, 2, 3)
    return np.linalg.norm(ends[:, 1, :2] - ends[:, 0, :2], axis=1)


def test_drifts_use_each_cells_own_outage_windows(sweep_store, sweep_report):
    """Under an outage sweep each cell's drift is over its own windows, not the base scenario's (the old defect)."""
    cells = pd.read_csv(sweep_report.out_dir / "cells.csv").set_index("cell")
    runs = pd.read_parquet(sweep_store / "runs.parquet").set_index(["cell", "run"])
    for strategy in ("unaided", "vd-l1__outage2=1__sigma=0.03"):
        cell = strategy if "__" in strategy else "unaided__outage2=1"
        ds = open_cell(sweep_store, cell)
        own = _horizontal_change(ds, (6.0, 7.0))
        base = _horizontal_change(ds, (6.0, 8.0))
        # The test can fail: over the base window the drift is measurably different (> 5 %).
        assert abs(np.sqrt(np.mean(base**2)) / np.sqrt(np.mean(own**2)) - 1) > 0.05
        # CSV: 10 significant digits; float32 data summed in float64 in both.
        assert cells.loc[cell, "drift_ne_outage2_m"] == pytest.approx(np.sqrt(np.mean(own**2)), rel=1e-8)
        # runs.parquet (written by the matrix workers): growth of the horizontal norm over the cell's [6, 7] s.
        norm = np.linalg.norm(ds["pos_err"].sel(time=[6.0, 7.0], method="nearest").values[:, :, :2].astype(float),
                              axis=2)
        np.testing.assert_allclose(runs.loc[cell, "drift_outage2_m"].to_numpy(), norm[:, 1] - norm[:, 0],
                                   rtol=1e-10)
    # No second outage at L = 0: no drift column value, rather than the base window's.
    assert np.isnan(cells.loc["unaided__outage2=0", "drift_ne_outage2_m"])
    assert runs.loc["unaided__outage2=0", "drift_outage2_m"].isna().all()


def test_sweep_table_means_and_intervals_match_scipy(sweep_store, sweep_report):
    table = pd.read_csv(sweep_report.out_dir / "sweep.csv", dtype={"label": str, "group": str})
    assert set(table["sweep"]) == {"outage2", "sigma"}
    for row in table.itertuples():
        ds = open_cell(sweep_store, row.cell)
        assert not ds["diverged"].values.any()  # else the expected values below would have to leave runs out
        if row.column == "pos_rms_m":
            err = ds["pos_err"].sel(time=slice(SWEEP_SETTLE_S, None)).values.astype(float)
            per_run = np.sqrt(np.mean(np.sum(err**2, axis=2), axis=1))
        elif row.column == "yaw_rms_deg":
            yaw = ds["euler_err"].sel(axis_rpy="yaw", time=slice(SWEEP_SETTLE_S, None)).values.astype(float)
            per_run = np.degrees(np.sqrt(np.mean(yaw**2, axis=1)))
        else:
            assert row.column == "drift_ne_sweep_outage2_m" and row.sweep == "outage2"
            per_run = _horizontal_change(ds, SWEPT_WINDOW_S[row.label])
        n = per_run.size
        sem = stats.sem(per_run)
        lo, hi = stats.t.interval(0.95, n - 1, loc=per_run.mean(), scale=sem) if sem > 0 else (per_run.mean(),) * 2
        # CSV: 10 significant digits; the same float32 samples summed in float64 in both.
        assert row.runs == n == 4
        assert row.mean == pytest.approx(per_run.mean(), rel=1e-8, abs=1e-12)
        assert (row.ci_low, row.ci_high) == pytest.approx((lo, hi), rel=1e-8, abs=1e-12)
        assert row.half_width == pytest.approx((hi - lo) / 2, rel=1e-8, abs=1e-12)
    drift = table[table["column"] == "drift_ne_sweep_outage2_m"]
    assert (drift[drift["label"] == "0"]["mean"] == 0).all()  # L = 0: no outage, no drift
    assert sorted(drift["x"].unique()) == [0.0, 1.0, 2.0]  # the outage length (s) is the numeric axis
    sigma = table[table["sweep"] == "sigma"]
    assert sorted(sigma[sigma["applies"]]["x"].unique()) == [0.03, 0.2]
    # unaided has no VD source: one reference row per outage value, not on the σ axis.
    ref = sigma[sigma["strategy"] == "unaided"]
    assert not ref["applies"].any() and ref["x"].isna().all() and len(ref) == 3 * 2


def test_sweep_paired_difference_is_against_the_same_swept_value(sweep_store, sweep_report):
    table = sweep_report.sweep
    row = table[(table["cell"] == "vd-l1__outage2=1__sigma=0.2") & (table["column"] == "pos_rms_m")
                & (table["sweep"] == "outage2")].iloc[0]
    assert row["baseline"] == "unaided__outage2=1"
    runs = pd.read_parquet(sweep_store / "runs.parquet")
    a = runs[runs["cell"] == row["cell"]].sort_values("run")["pos_rms_m"].to_numpy()
    b = runs[runs["cell"] == "unaided__outage2=1"].sort_values("run")["pos_rms_m"].to_numpy()
    ci = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert row["diff_mean"] == pytest.approx(np.mean(a - b), rel=1e-12)
    assert (row["diff_ci_low"], row["diff_ci_high"]) == pytest.approx((ci.low, ci.high), rel=1e-10)


def test_sweep_section_figures_and_paper_cells(sweep_report):
    out = sweep_report.out_dir
    for name in ("sweep_outage2_pos_rms", "sweep_outage2_drift", "sweep_outage2_yaw_rms", "sweep_outage2_time",
                 "sweep_sigma_pos_rms", "sweep_sigma_yaw_rms", "sweep_sigma_time"):
        assert (out / "figures" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not (out / "figures" / "sweep_sigma_drift.png").exists()  # the σ sweep has no swept outage
    html = (out / "index.html").read_text("utf-8")
    assert '<h2 id="sweeps">Sweeps</h2>' in html and 'href="#sweeps"' in html
    # Every figure embedded: the forest plot, 8 time figures/NEES/NIS (no mission) + 7 sweep figures.
    assert len(re.findall(r'src="data:image/png;base64,', html)) == len(sweep_report.figures) == 16
    summary = (out / "summary.md").read_text("utf-8")
    assert "## Sweeps" in summary and "#### horizontal drift over the swept outage" in summary
    assert "unaided [outage2=1] (not swept)" in summary
    # The paper's numbers only for the cells at its configuration: the base outages and a paper level (0.03 = 1).
    assert sweep_report.paper_cells == ["unaided__outage2=2", "vd-l1__outage2=2__sigma=0.03"]
    headline = pd.read_csv(out / "headline.csv")
    assert set(headline["cell"]) == set(sweep_report.paper_cells)
    assert row(headline, "position RMS ratio unaided/VD", "vd-l1__outage2=2__sigma=0.03")["paper"] == 2.5
    assert sweep_report.baseline_cell == "unaided__outage2=2"


def test_swept_outage_windows_and_paper_levels():
    from navbench.report import in_paper_configuration, sweep_axes, swept_outage_windows
    from navbench_morgado2014 import Morgado2014

    paper = Morgado2014()
    paper_level = paper.paper_level

    assert swept_outage_windows([[[90, 110]], [[90, 110], [160, 170]]]) == ((160.0, 160.0), (160.0, 170.0))
    assert swept_outage_windows([[[90, 110]], [[100, 120]]]) is None  # two windows differ, neither fixed start
    assert swept_outage_windows([[[1, 2]], [[1, 2]]]) is None  # nothing swept
    assert [paper_level(v) for v in (1, 0.03, 0.1, 0.3, 0.0, 0.2, None)] == [1, 1, 2, 3, 0, None, None]
    config = {"scenario": {"sensors": {"usbl": {"outages_s": [[1.0, 2.0]]}}},
              "sweeps": [{"param": "aiding.vehicle_dynamics.level", "name": "s", "values": [1, 0.05, 0.3],
                          "labels": ["1", "0.05", "0.3"]}],
              "strategies": {"vd": {"aiding": [{"id": "vehicle_dynamics", "level": 1}]}}}
    (axis,) = sweep_axes(config, paper)
    assert axis.numeric and axis.x == (0.03, 0.05, 0.3)  # an int level sits at its relative σ
    assert [in_paper_configuration(config, {"strategy": "vd", "params": {"s": v}}, paper) for v in axis.values] == [
        True, False, True]
    assert in_paper_configuration(config, {"strategy": "unaided", "params": {}}, paper)


def test_sweep_report_renders_in_chromium(sweep_report, tmp_path):
    probe, console = render(sweep_report.out_dir / "index.html", tmp_path)
    assert probe["total"] == len(sweep_report.figures) == 16  # the forest plot + 15
    assert probe["loaded"] == probe["total"], probe
    assert probe["errors"] == [] and console == []


@pytest.mark.parametrize(("aiding", "expected"), [
    ([{"id": "usbl_tight"}, {"id": "magnetometer"}], True),
    ([{"id": "magnetometer"}, {"id": "usbl_tight"}, {"id": "vehicle_dynamics", "level": 2, "omega_model_psd": 1.0}],
     True),
    ([{"id": "usbl_loose"}, {"id": "magnetometer"}], False),  # a loosely-coupled variant is not the paper's filter
    ([{"id": "usbl_tight"}, {"id": "magnetometer"}, {"id": "depth"}], False),  # nor one with an extra source
    ([{"id": "usbl_tight"}, {"id": "magnetometer"}, {"id": "vehicle_dynamics", "estimate_current": True}], False),
    # The plain update (M = 0) and a settling phase are navbench's departures, not the paper's filter.
    ([{"id": "usbl_tight"}, {"id": "magnetometer"}, {"id": "vehicle_dynamics", "cross_covariance": False}], False),
    ([{"id": "usbl_tight"}, {"id": "magnetometer"}, {"id": "vehicle_dynamics", "cross_covariance": True}], True),
    ([{"id": "usbl_tight"}, {"id": "magnetometer"}, {"id": "vehicle_dynamics", "settle_s": 10.0}], False),
    ([{"id": "usbl_tight"}, {"id": "magnetometer"}, {"id": "vehicle_dynamics", "settle_s": 0.0}], True),
])
def test_only_the_papers_filters_get_paper_numbers(aiding, expected):
    from navbench_morgado2014 import Morgado2014

    is_paper_filter = Morgado2014().is_reference_filter

    assert is_paper_filter({"propagator": {"id": "strapdown"}, "aiding": aiding}) is expected


@pytest.mark.parametrize(("propagator", "expected"), [
    ({"id": "strapdown", "acc_bias_prior_sd_mg": 0.6}, True),  # a tuning choice (the calibrated baseline)
    ({"id": "strapdown", "second_order": ["attitude"]}, False),  # INS diagnostics are not the paper's filter
    ({"id": "strapdown", "second_order": []}, True),
    ({"id": "strapdown", "linearize_at": "truth"}, False),
])
def test_ins_diagnostics_get_no_paper_numbers(propagator, expected):
    from navbench_morgado2014 import Morgado2014

    is_paper_filter = Morgado2014().is_reference_filter

    aiding = [{"id": "usbl_tight"}, {"id": "magnetometer"}]
    assert is_paper_filter({"propagator": propagator, "aiding": aiding}) is expected


def test_a_missing_number_is_never_an_agreement():
    """Issue #13 item 3: a NaN navbench value (a damaged or empty table) was reported as "agrees (equal)"."""
    from navbench.report import _verdict, differs

    assert differs(float("nan"), 2.5) and differs(float("nan"), 0.0)
    assert not differs(2.4, 2.5) and differs(4.0, 2.5)
    text, html = _verdict({"paper": 2.5, "navbench": float("nan"), "differs": True, "vs_paper": float("nan")})
    assert text.startswith("MISSING") and "agrees" not in html


def test_report_figures_are_palette_pngs_that_look_the_same(tmp_path):
    """save_figure stores PNGs with a 256-colour palette (a 20-cell sweep report embedded every figure at 6-10 MB):
    the same picture as matplotlib's RGBA file up to the palette's rounding, and smaller."""
    import numpy as np
    from PIL import Image

    from navbench.report.plotting import new_figure, save_figure

    fig = new_figure(6.0, 3.0)
    ax = fig.add_subplot()
    t = np.linspace(0.0, 200.0, 2001)
    for k in range(8):
        ax.plot(t, np.sin(t / (10 + k)) + k, label=f"cell {k}")
    ax.axvspan(90, 110, color="tab:orange", alpha=0.2)
    ax.legend()
    plain = tmp_path / "plain.png"
    fig.savefig(plain, dpi=130)
    palette = save_figure(fig, tmp_path / "palette.png")
    with Image.open(palette) as a, Image.open(plain) as b:
        assert a.mode == "P" and a.size == b.size
        diff = np.abs(np.asarray(a.convert("RGB"), float) - np.asarray(b.convert("RGB"), float))
    # Median cut over a few hundred colours of anti-aliased lines: a typical pixel is off by a grey level or two;
    # a wrong palette, a lost alpha composite or a shifted image would be off by tens on many pixels.
    assert np.mean(diff) < 1.0 and np.percentile(diff, 99.5) < 24
    assert palette.stat().st_size < 0.7 * plain.stat().st_size
