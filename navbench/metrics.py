"""Per-run summary metrics and Monte Carlo statistics (pure numpy; arrays ``(N, T, ...)`` with a time vector).

Definitions (documented in docs/results.md, used by ``runs.parquet`` and the reports):

* ``pos_rms_m``: per run, sqrt of the time mean of ``|δp|²`` (3-D) over ``t >= settle_s`` (30 s by default).
* ``drift_outage<i>_m``: growth of the horizontal position error over the i-th USBL outage
  ``|δp_NE(t_end)| − |δp_NE(t_start)|``, at the output samples nearest the window ends.
* ``roll/pitch/yaw_rms_deg``: per run, sqrt of the time mean of the squared Euler-angle error over ``t >= settle_s``.
* :func:`rms_over_runs`: the paper's figures — at each time, sqrt of the mean over runs of the squared error.
* :func:`nees_bounds`: two-sided chi-square bounds of the N-run average NEES of an n-dimensional error
  (Bar-Shalom, Li, Kirubarajan 2001, §5.4).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2
from scipy.stats import t as student_t

RAD_TO_DEG = 180.0 / np.pi


def time_mask(time_s: np.ndarray, start_s: float, end_s: float = np.inf) -> np.ndarray:
    return (time_s >= start_s) & (time_s <= end_s)


def run_rms(err: np.ndarray, time_s: np.ndarray, settle_s: float = 30.0) -> np.ndarray:
    """Per-run RMS over time after ``settle_s`` of the norm of ``err`` (N, T, k) → (N,) (or (N, T) → (N,))."""
    mask = time_mask(time_s, settle_s)
    sq = err[:, mask].astype(float) ** 2
    if sq.ndim == 3:
        sq = sq.sum(axis=2)
    return np.sqrt(np.nanmean(sq, axis=1))


def outage_drift(pos_err: np.ndarray, time_s: np.ndarray, window_s: tuple[float, float]) -> np.ndarray:
    """Growth of the horizontal error over a window: ``|δp_NE(t1)| − |δp_NE(t0)|`` per run. (N, T, 3) → (N,)."""
    i0 = int(np.argmin(np.abs(time_s - window_s[0])))
    i1 = int(np.argmin(np.abs(time_s - window_s[1])))
    horizontal = np.linalg.norm(pos_err[:, :, :2].astype(float), axis=2)
    return horizontal[:, i1] - horizontal[:, i0]


def rms_over_runs(err: np.ndarray, exclude: np.ndarray | None = None) -> np.ndarray:
    """RMS over runs at each time: (N, T, ...) → (T, ...); runs flagged in ``exclude`` (N,) are left out."""
    data = err.astype(float)
    if exclude is not None:
        data = data[~exclude]
    return np.sqrt(np.nanmean(data**2, axis=0))


def nees_bounds(dof: int, n_runs: int, probability: float = 0.95) -> tuple[float, float]:
    """Bounds of the N-run average NEES (or NIS) of ``dof`` dimensions: χ²_{N·dof}(α/2)/N … χ²_{N·dof}(1−α/2)/N."""
    alpha = 1.0 - probability
    total = n_runs * dof
    return chi2.ppf(alpha / 2, total) / n_runs, chi2.ppf(1 - alpha / 2, total) / n_runs


def fraction_within(average: np.ndarray, bounds: tuple[float, float]) -> float:
    """Fraction of finite samples of a run-averaged statistic inside the bounds."""
    finite = np.isfinite(average)
    if not np.any(finite):
        return float("nan")
    inside = (average[finite] >= bounds[0]) & (average[finite] <= bounds[1])
    return float(np.mean(inside))


def paired_difference(a: np.ndarray, b: np.ndarray, probability: float = 0.95) -> tuple[float, float, float]:
    """Mean of the per-run differences ``a − b`` (same noise draws) and its two-sided Student-t confidence interval."""
    diff = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    diff = diff[np.isfinite(diff)]
    n = diff.size
    mean = float(np.mean(diff))
    if n < 2:
        return mean, float("nan"), float("nan")
    half = student_t.ppf(0.5 + probability / 2, n - 1) * np.std(diff, ddof=1) / np.sqrt(n)
    return mean, mean - half, mean + half


def run_summary(ds, outages_s: list[list[float]], settle_s: float = 30.0):
    """One row per run of a cell dataset: the ``runs.parquet`` columns (see module docstring). → pandas.DataFrame."""
    import pandas as pd

    time_s = ds["time"].values
    pos_err = ds["pos_err"].values
    euler = ds["euler_err"].values
    table = {
        "run": ds["run"].values,
        "diverged": ds["diverged"].values.astype(bool),
        "pos_rms_m": run_rms(pos_err, time_s, settle_s),
        "vel_rms_mps": run_rms(ds["vel_err"].values, time_s, settle_s),
    }
    for i in range(2):
        table[f"drift_outage{i + 1}_m"] = (
            outage_drift(pos_err, time_s, tuple(outages_s[i])) if i < len(outages_s) else np.full(len(time_s), np.nan)
        )
    for k, name in enumerate(("roll", "pitch", "yaw")):
        table[f"{name}_rms_deg"] = run_rms(euler[:, :, k], time_s, settle_s) * RAD_TO_DEG
    return pd.DataFrame(table)
