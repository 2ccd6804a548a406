"""The few numbers of the sweep READMEs that the report does not print: paired differences between two VD levels,
and the horizontal RMS over parts of the mission. Run from the repository root:

    .venv/bin/python reports/sweep-outage/window_numbers.py /tmp/results/sweep-outage /tmp/results/sweep-perturbation
"""

from __future__ import annotations

import sys

import numpy as np
from scipy import stats

from navbench.store import open_cell, read_runs


def paired(a: np.ndarray, b: np.ndarray) -> str:
    """Mean of the per-run differences a − b (same draws) and its two-sided 95 % t-interval."""
    d = np.asarray(a, float) - np.asarray(b, float)
    lo, hi = stats.t.interval(0.95, d.size - 1, loc=d.mean(), scale=stats.sem(d))
    return f"{d.mean():+.3f} [{lo:+.3f}, {hi:+.3f}]"


def window_rms(store: str, cell: str, t0: float, t1: float) -> np.ndarray:
    """Per-run RMS of the horizontal position error over t0 <= t < t1 (s). → (N,) m."""
    ds = open_cell(store, cell)
    keep = (ds.time.values >= t0) & (ds.time.values < t1)
    err = ds.pos_err.values[:, keep, :2].astype(float)
    return np.sqrt((err**2).sum(axis=2).mean(axis=1))


def main(outage_store: str, perturbation_store: str) -> None:
    runs = read_runs(perturbation_store).set_index(["cell", "run"])
    for sigma in ("0.2", "0.3", "0.4", "0.5"):
        print(f"pos_rms_m  vd sigma {sigma} - sigma 0.0:",
              paired(runs.loc[f"vd__vd_sigma={sigma}", "pos_rms_m"], runs.loc["vd__vd_sigma=0.0", "pos_rms_m"]))
    for store, base, cells in ((perturbation_store, "unaided", ("vd__vd_sigma=0.03", "vd__vd_sigma=0.5")),
                               (outage_store, "unaided__outage2_s=0", ("vd-l1__outage2_s=0",))):
        for t0, t1 in ((30.0, 125.0), (125.0, 185.0), (185.0, 200.01)):
            b = window_rms(store, base, t0, t1)
            for cell in cells:
                a = window_rms(store, cell, t0, t1)
                print(f"horizontal RMS [{t0:g}, {t1:g}) s  {cell} {a.mean():.3f} m, {base} {b.mean():.3f} m, "
                      f"paired {paired(a, b)}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
