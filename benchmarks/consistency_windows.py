"""ANEES/dof and ANIS/dof per cell over chosen time windows, and paired NEES and attitude differences between cells.

    .venv/bin/python benchmarks/consistency_windows.py STORE [--window T0:T1 ...] [--pair A:B ...]

The report's consistency table gives the scenario's own windows (after settling, before the current, current on);
this script gives any others (issue #12 asks for 30–50 s and 50–200 s). ANEES/dof is the time-and-run mean of NEES
over its state count with the Student-t 95 % interval of the per-run time means (metrics.average_nees); the
coverage is the share of (run, time) samples inside the single-sample χ² band (navbench.study.metrics.sample_coverage).
``--pair A:B`` gives, run by run on the same draws, the mean of A − B of the per-run time-mean NEES/dof in each
window and of the per-run attitude RMS after settling (runs.parquet: √(roll² + pitch² + yaw²) of the per-axis RMS),
with their t-intervals. Diverged runs are left out (of both cells, for a pair).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy.stats import t as student_t

from navbench.study import metrics
from navbench.study.store import list_cells, open_cell, read_manifest, read_runs

DEFAULT_WINDOWS = ((30.0, 50.0), (50.0, 200.0), (30.0, 200.0))


def _t_interval(values: np.ndarray, probability: float = 0.95) -> tuple[float, float, float]:
    values = values[np.isfinite(values)]
    mean = float(values.mean())
    half = student_t.ppf(0.5 + probability / 2, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
    return mean, mean - half, mean + half


def _per_run_nees(ds, t0: float, t1: float) -> np.ndarray:
    """Per-run time mean of NEES/dof over the window (N,)."""
    time_s = ds["time"].values
    window = metrics.time_mask(time_s, t0, t1)
    return np.nanmean(ds["nees"].values[:, window].astype(float), axis=1) / float(ds.attrs["nees_dof"])


def window_table(store: str, windows) -> list[dict]:
    """One row per cell and statistic (NEES and each source's NIS): ANEES/dof [interval] and coverage per window."""
    rows = []
    for cell in list_cells(store):
        ds = open_cell(store, cell)
        time_s, diverged = ds["time"].values, ds["diverged"].values.astype(bool)
        stats = [("nees", ds["nees"].values, int(ds.attrs["nees_dof"]))]
        stats += [(name, ds[name].values, ds[f"nis_dof_{name[4:]}"].values)
                  for name in ds.data_vars if name.startswith("nis_") and not name.startswith("nis_dof_")]
        for name, values, dof in stats:
            row = {"cell": cell, "statistic": name, "runs": int((~diverged).sum())}
            for t0, t1 in windows:
                average = metrics.average_nees if np.ndim(dof) == 0 else metrics.average_nis
                row[(t0, t1)] = (average(values, dof, time_s, t0, t1, diverged),
                                 metrics.sample_coverage(values, dof, time_s, t0, t1, diverged))
            rows.append(row)
    return rows


def paired_differences(store: str, a: str, b: str, windows, settle_s: float) -> dict:
    """A − B per run (same draws): time-mean NEES/dof per window and attitude RMS after settling (deg)."""
    ds_a, ds_b = open_cell(store, a), open_cell(store, b)
    keep = ~(ds_a["diverged"].values.astype(bool) | ds_b["diverged"].values.astype(bool))
    out = {}
    for t0, t1 in windows:
        difference = _per_run_nees(ds_a, t0, t1) - _per_run_nees(ds_b, t0, t1)
        out[f"NEES/dof {t0:g}–{t1:g} s"] = _t_interval(difference[keep])
    runs = read_runs(store, [a, b]).set_index(["cell", "run"])
    att = {c: np.sqrt(sum(runs.loc[c][f"{axis}_rms_deg"].to_numpy() ** 2 for axis in ("roll", "pitch", "yaw")))
           for c in (a, b)}
    out[f"attitude RMS (deg), t ≥ {settle_s:g} s"] = _t_interval((att[a] - att[b])[keep])
    return out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("--window", action="append", default=[], help="T0:T1 in s (repeatable)")
    parser.add_argument("--pair", action="append", default=[], help="CELL_A:CELL_B (repeatable)")
    args = parser.parse_args(argv)
    try:
        windows = [tuple(float(v) for v in w.split(":")) for w in args.window] or list(DEFAULT_WINDOWS)
    except ValueError:
        print(f"--window: expected T0:T1 in seconds, got {args.window}", file=sys.stderr)
        return 2
    head = " | ".join(f"{t0:g}–{t1:g} s: ANEES/dof [95 %], coverage" for t0, t1 in windows)
    print(f"| cell | statistic | runs | {head} |")
    print("|---|---|---|" + "---|" * len(windows))
    for row in window_table(args.store, windows):
        cells = []
        for w in windows:
            (mean, lo, hi), coverage = row[w]
            cells.append(f"{mean:.3f} [{lo:.3f}, {hi:.3f}], {100 * coverage:.1f} %")
        print(f"| {row['cell']} | {row['statistic']} | {row['runs']} | " + " | ".join(cells) + " |")
    settle_s = float(read_manifest(args.store).get("settle_s", 30.0))
    for pair in args.pair:
        a, _, b = pair.partition(":")
        print(f"\n{a} − {b}, paired over runs (mean [95 %]):")
        for name, (mean, lo, hi) in paired_differences(args.store, a, b, windows, settle_s).items():
            print(f"  {name}: {mean:+.3e} [{lo:+.3e}, {hi:+.3e}]")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
