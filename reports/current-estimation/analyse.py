"""Tables of reports/current-estimation/README.md from a result directory of benchmarks/current-estimation.toml.

    .venv/bin/python reports/current-estimation/analyse.py /tmp/results/current-estimation

Prints Markdown: accuracy per strategy (means over runs of runs.parquet), consistency (run-averaged NEES and NIS
against their 95 % chi-square bounds, t >= 30 s, as docs/results-morgado2014.md), and the current estimate's error
per time window (the ``vd_current_err_n/e`` diagnostics of the vdc-* cells).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from navbench.metrics import fraction_within, nees_bounds
from navbench.results import open_dataset

SETTLE_S = 30.0
#: Windows of the current-error table: before the current, its onset, the second outage, after it ends.
WINDOWS = [(30, 125), (125, 135), (135, 160), (160, 180), (180, 185), (185, 200)]


def accuracy(results: Path, strategies: list[str]) -> str:
    runs = pd.read_parquet(results / "runs.parquet")
    cols = ["pos_rms_m", "vel_rms_mps", "drift_outage1_m", "drift_outage2_m", "roll_rms_deg", "pitch_rms_deg",
            "yaw_rms_deg"]
    lines = ["| strategy | pos RMS (m) | vel RMS (m/s) | drift outage 1 (m) | drift outage 2 (m) | roll RMS (deg) | "
             "pitch RMS (deg) | yaw RMS (deg) | diverged |", "|---" * 9 + "|"]
    for s in strategies:
        r = runs[runs.strategy == s]
        vals = " | ".join(f"{r[c].mean():.3f}" for c in cols)
        lines.append(f"| {s} | {vals} | {int(r.diverged.sum())} of {len(r)} |")
    return "\n".join(lines)


def paired(results: Path, pairs: list[tuple[str, str]], column: str) -> str:
    """Paired differences b − a of one per-run metric (same noise draws), mean and 95 % t-interval."""
    from scipy import stats

    runs = pd.read_parquet(results / "runs.parquet")
    out = []
    for a, b in pairs:
        da = runs[runs.strategy == a].set_index("run")[column]
        db = runs[runs.strategy == b].set_index("run")[column]
        d = (db - da).dropna().to_numpy()
        half = stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size)
        out.append(f"{b} − {a}: {d.mean():+.3f} [{d.mean() - half:+.3f}, {d.mean() + half:+.3f}]")
    return "; ".join(out)


def consistency(cells: Path, strategies: list[str]) -> str:
    lines = ["| strategy | NEES mean (dof, bounds) | NEES in bounds, t ≥ 30 s | … [30, 125) | … [125, 185) | "
             "… [185, 200] | NIS usbl_tight in bounds | NIS vehicle_dynamics mean (dof), in bounds |",
             "|---" * 8 + "|"]
    for s in strategies:
        ds = open_dataset(cells / f"{s}.nc")
        t, n = ds.time.values, ds.sizes["run"]
        m = t >= SETTLE_S
        avg = np.nanmean(ds.nees.values, axis=0)
        dof = int(ds.attrs["nees_dof"])
        b = nees_bounds(dof, n)
        win = [fraction_within(avg[(t >= a) & (t < z)], b) for a, z in ((30, 125), (125, 185), (185, 200.01))]
        nis = {}
        for src in ("usbl_tight", "vehicle_dynamics"):
            if f"nis_{src}" not in ds:
                nis[src] = "—"
                continue
            vals, dofs = ds[f"nis_{src}"].values[:, m], ds[f"nis_dof_{src}"].values[:, m]
            cols = np.any(dofs > 0, axis=0)
            k = int(dofs.max())
            a = np.nanmean(vals[:, cols], axis=0)
            frac = fraction_within(a, nees_bounds(k, n))
            nis[src] = f"{frac:.0%}" if src == "usbl_tight" else f"{np.nanmean(a):.2f} ({k}), {frac:.0%}"
        lines.append(f"| {s} | {np.nanmean(avg[m]):.2f} ({dof}, {b[0]:.2f}–{b[1]:.2f}) | "
                     f"{fraction_within(avg[m], b):.0%} | {win[0]:.0%} | {win[1]:.0%} | {win[2]:.0%} | "
                     f"{nis['usbl_tight']} | {nis['vehicle_dynamics']} |")
    return "\n".join(lines)


def current_error(cells: Path, strategies: list[str]) -> str:
    head = " | ".join(f"[{a}, {b}) s" for a, b in WINDOWS)
    lines = [f"| strategy | {head} |", "|---" * (len(WINDOWS) + 1) + "|"]
    for s in strategies:
        ds = open_dataset(cells / f"{s}.nc")
        if "vd_current_err_n" not in ds:
            continue
        t = ds.time.values
        err = np.stack([ds.vd_current_err_n.values, ds.vd_current_err_e.values], axis=-1)  # (run, time, 2)
        cells_txt = []
        for a, b in WINDOWS:
            w = (t >= a) & (t < b)
            rms = np.sqrt(np.nanmean(err[:, w] ** 2, axis=(0, 1)))
            cells_txt.append(f"{rms[0]:.3f} / {rms[1]:.3f}")
        lines.append(f"| {s} | " + " | ".join(cells_txt) + " |")
    return "\n".join(lines)


def main(results: str) -> None:
    results = Path(results)
    cells = results / "cells"
    strategies = [p.stem for p in sorted(cells.glob("*.nc"))]
    order = ["unaided", "vd-l0", "vd-l1", "vd-l2", "vd-l3", "vdc-l0", "vdc-l1", "vdc-l2", "vdc-l3"]
    strategies = [s for s in order if s in strategies] + [s for s in strategies if s not in order]
    print("## Accuracy (means over runs; RMS over t ≥ 30 s; drift = growth of the horizontal error over an outage)\n")
    print(accuracy(results, strategies))
    pairs = [(f"vd-l{k}", f"vdc-l{k}") for k in range(4) if f"vdc-l{k}" in strategies]
    print("\nPaired differences, position RMS (m):", paired(results, pairs, "pos_rms_m"))
    print("\nPaired differences, drift over outage 2 (m):", paired(results, pairs, "drift_outage2_m"))
    print("\n## Consistency (run-averaged statistics in their 95 % chi-square bounds)\n")
    print(consistency(cells, strategies))
    print("\n## Current estimate error, RMS over runs and window, north / east (m/s)\n")
    print(current_error(cells, strategies))


if __name__ == "__main__":
    main(sys.argv[1])
