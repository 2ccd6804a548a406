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

from navbench.executors import SerialExecutor, run_matrix
from navbench.matrix import resolve_matrix
from navbench.plugins import load_registry
from navbench.results import open_cell
from navbench.store import ResultStore, read_manifest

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
    assert "paper numbers differ" in done.stdout
    return out


def headline(report_dir) -> pd.DataFrame:
    return pd.read_csv(report_dir / "headline.csv")


def row(table: pd.DataFrame, metric: str, cell: str) -> pd.Series:
    rows = table[(table["metric"] == metric) & (table["cell"] == cell)]
    assert len(rows) == 1, (metric, cell)
    return rows.iloc[0]


def test_writes_every_file_and_the_headline_columns(report_dir):
    for name in ("index.html", "summary.md", "headline.csv", "paired.csv", "cells.csv", "consistency.csv",
                 "cost.csv", "sessions.csv", "provenance.json"):
        assert (report_dir / name).stat().st_size > 0, name
    for fig in ("mission", "pos_err_rms", "vel_err_rms", "euler_err_rms", "vd_vel_err_rms", "vd_acc_err_rms",
                "vd_omega_err_rms", "nees", "nis"):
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


def test_index_html_is_self_contained_with_provenance(store, report_dir):
    html = (report_dir / "index.html").read_text()
    assert "<script" not in html and "<link" not in html and "url(" not in html
    # Nothing is fetched: every src is a data URI (a plain <a href> to the web would still be allowed).
    sources = re.findall(r'\bsrc="([^"]*)"', html)
    assert len(sources) == 9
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
    assert f"drifts {drift:.3g} m in y over the second outage" in section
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
    assert probe["total"] == 9
    assert probe["loaded"] == probe["total"], probe
    assert probe["errors"] == [] and console == []


def test_the_chromium_probe_sees_a_broken_figure(report_dir, tmp_path):
    # The check above can fail: one corrupted figure is reported as not loaded, with an error event.
    page = tmp_path / "broken.html"
    page.write_text(re.sub(r'src="data:image/png;base64,[^"]{64}', 'src="data:image/png;base64,AAAA',
                           (report_dir / "index.html").read_text(), count=1))
    probe, _console = render(page, tmp_path)
    assert probe["total"] == 9 and probe["loaded"] == 8
    assert probe["errors"] == ["IMG"]
