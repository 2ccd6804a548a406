"""Per-run summary metrics and Monte Carlo statistics (pure numpy; arrays ``(N, T, ...)`` with a time vector).

Definitions (documented in docs/results.md, used by ``runs.parquet`` and the reports):

* ``pos_rms_m``: per run, sqrt of the time mean of ``|δp|²`` (3-D) over ``t >= settle_s`` (30 s by default).
* ``drift_outage<i>_m``: growth of the horizontal position error over the i-th USBL outage
  ``|δp_NE(t_end)| − |δp_NE(t_start)|``, at the output samples nearest the window ends.
* ``roll/pitch/yaw_rms_deg``: per run, sqrt of the time mean of the squared Euler-angle error over ``t >= settle_s``.
* Per-window columns, one set per window ``w`` of :func:`scenario_windows` (the scenario's phases: before the water
  current and from its onset to the end): ``pos_rms_<w>_m``, ``vel_rms_<w>_mps``, ``att_rms_<w>_deg`` (norm of the
  attitude-error vector δλ), ``roll/pitch/yaw_rms_<w>_deg`` and ``nees_mean_<w>``, the same definitions as above over
  the samples with ``t0 <= t <= t1``.
* ``nees_coverage``: per run, the share of its NEES samples after settling inside the single-sample χ²(dof) 95 %
  band (≈ 0.95 for a consistent filter, whatever the run count); ``nis_mean_<source>`` (Σ NIS / Σ dof over the run's
  updates after settling, ≈ 1 if consistent) and ``nis_coverage_<source>`` likewise for each aiding source.
* ``nees_mean``: per run, the time mean of its NEES over ``t >= settle_s``; ``lost``: a run not flagged diverged
  whose ``nees_mean`` exceeds :data:`LOST_NEES_FACTOR` times the number of states — errors of ~10σ on average while
  P stays finite (a filter that has lost track without going numerically bad, which the divergence screen cannot
  see). A consistent run's ``nees_mean`` is about the number of states.
* :func:`rms_over_runs`: the paper's figures — at each time, sqrt of the mean over runs of the squared error.
* :func:`nees_bounds`: two-sided chi-square bounds of the N-run average NEES of an n-dimensional error
  (Bar-Shalom, Li, Kirubarajan 2001, §5.4).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.stats import chi2
from scipy.stats import t as student_t

RAD_TO_DEG = 180.0 / np.pi
#: A run is ``lost`` when its time-mean NEES after settling exceeds this many times the number of states. The margin
#: is wide on purpose: the per-run time mean of a consistent filter's NEES stays within a few times the state count
#: even for strongly time-correlated errors, so only a filter that is confidently wrong crosses it.
LOST_NEES_FACTOR = 100.0


def time_mask(time_s: np.ndarray, start_s: float, end_s: float = np.inf) -> np.ndarray:
    return (time_s >= start_s) & (time_s <= end_s)


def run_rms(err: np.ndarray, time_s: np.ndarray, settle_s: float = 30.0, end_s: float = np.inf) -> np.ndarray:
    """Per-run RMS over ``settle_s <= t <= end_s`` of the norm of ``err`` (N, T, k) → (N,) (or (N, T) → (N,))."""
    mask = time_mask(time_s, settle_s, end_s)
    sq = err[:, mask].astype(float) ** 2
    if sq.ndim == 3:
        sq = sq.sum(axis=2)
    if sq.shape[1] == 0:
        return np.full(sq.shape[0], np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows (a run diverged before the window): NaN
        return np.sqrt(np.nanmean(sq, axis=1))


#: Names of the scenario phases of :func:`scenario_windows`.
WINDOW_BEFORE_CURRENT = "before_current"
WINDOW_CURRENT_ON = "current_on"


def scenario_windows(scenario: dict, settle_s: float = 30.0) -> dict[str, tuple[float, float]]:
    """The scenario's phases as metric windows ``name → (t0, t1)`` (s), for the per-window columns.

    With a water current (``truth.current.speed_mps > 0``): ``before_current`` = [settle_s, current start] and
    ``current_on`` = [current start, duration]. The second runs to the end, not to the current's end, because the
    current's effect on a filter whose model ignores it outlasts the current (the paper's Figs. 4–5 and its second
    outage end at 180 s, after the current starts). A scenario without a current, or whose current starts before
    ``settle_s``, has no windows.
    """
    current = scenario.get("truth", {}).get("current", {}) or {}
    duration = float(scenario["scenario"]["duration_s"])
    if not float(current.get("speed_mps", 0.0)) > 0.0:
        return {}
    start = float(current.get("start_s", 0.0))
    if not settle_s < start < duration:
        return {}
    return {WINDOW_BEFORE_CURRENT: (float(settle_s), start), WINDOW_CURRENT_ON: (start, duration)}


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


def _time_mean(values: np.ndarray, time_s: np.ndarray, t0: float, t1: float = np.inf) -> np.ndarray:
    """Per-run time mean of (N, T) over ``t0 <= t <= t1``, NaN samples left out (NaN for an all-NaN run)."""
    sub = values[:, time_mask(time_s, t0, t1)].astype(float)
    if sub.shape[1] == 0:
        return np.full(values.shape[0], np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: diverged at once, no sample in the window
        return np.nanmean(sub, axis=1)


def _inside_band(stat: np.ndarray, dof: np.ndarray, probability: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Which samples (dof > 0, finite) lie inside their single-sample χ²(dof) band: ``(inside, used)``, both bool."""
    stat = np.asarray(stat, dtype=float)
    dof = np.broadcast_to(np.asarray(dof, dtype=float), stat.shape)
    used = (dof > 0) & np.isfinite(stat) & np.isfinite(dof)
    safe = np.where(used, dof, 1.0)
    alpha = 1.0 - probability
    # The χ² quantiles of the few distinct dof values (0–3 rows per source, the state size for the NEES), mapped back:
    # the same numbers as chi2.ppf over the whole (N, T) array, which cost ~0.4 s per 150-run chunk.
    values, where = np.unique(safe, return_inverse=True)
    lo, hi = chi2.ppf(alpha / 2, values)[where], chi2.ppf(1 - alpha / 2, values)[where]
    inside = used & (stat >= lo.reshape(stat.shape)) & (stat <= hi.reshape(stat.shape))
    return inside, used


def _row_coverage(stat: np.ndarray, dof: np.ndarray, probability: float = 0.95) -> np.ndarray:
    """Per run, the share of its samples inside the χ²(dof) band: (N, T), (N, T) → (N,), NaN for a run without any."""
    inside, used = _inside_band(stat, dof, probability)
    n = used.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, inside.sum(axis=1) / np.maximum(n, 1), np.nan)


def run_summary(ds, outages_s: list[list[float]], settle_s: float = 30.0,
                windows: dict[str, tuple[float, float]] | None = None):
    """One row per run of a cell dataset: the ``runs.parquet`` columns (see module docstring). → pandas.DataFrame.

    windows: ``name → (t0, t1)`` (s), the per-window columns (:func:`scenario_windows`); none by default.
    """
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
    for i in range(2):  # the paper's two outages; a scenario with fewer gets NaN columns
        table[f"drift_outage{i + 1}_m"] = (
            outage_drift(pos_err, time_s, tuple(outages_s[i])) if i < len(outages_s)
            else np.full(pos_err.shape[0], np.nan)
        )
    for k, name in enumerate(("roll", "pitch", "yaw")):
        table[f"{name}_rms_deg"] = run_rms(euler[:, :, k], time_s, settle_s) * RAD_TO_DEG
    # A dataset from before the NEES was recorded has none: no lost flag can be computed (NaN > x is False).
    nees = ds["nees"].values if "nees" in ds else np.full(pos_err.shape[:2], np.nan)
    table["nees_mean"] = _time_mean(nees, time_s, settle_s)
    dof = float(ds.attrs.get("nees_dof", np.nan))
    table["lost"] = ~table["diverged"] & (table["nees_mean"] > LOST_NEES_FACTOR * dof)
    # Run-count-free consistency per run: the share of its NEES samples in the χ²(dof) band, and per source the
    # ratio Σ NIS / Σ dof and the share of its updates in their band (docs/results.md).
    settled = time_mask(time_s, settle_s)
    table["nees_coverage"] = _row_coverage(nees[:, settled], np.full(nees[:, settled].shape, dof))
    for name in ds.data_vars:
        if name.startswith("nis_") and not name.startswith("nis_dof_") and f"nis_dof_{name[4:]}" in ds:
            source = name[len("nis_"):]
            nis_s = ds[name].values[:, settled].astype(float)
            dof_s = ds[f"nis_dof_{source}"].values[:, settled].astype(float)
            used = (dof_s > 0) & np.isfinite(nis_s)
            total = np.where(used, dof_s, 0.0).sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                table[f"nis_mean_{source}"] = np.where(total > 0, np.where(used, nis_s, 0.0).sum(axis=1) / total,
                                                       np.nan)
            table[f"nis_coverage_{source}"] = _row_coverage(nis_s, dof_s)
    att_err = ds["att_err"].values if "att_err" in ds else None
    for name, (t0, t1) in (windows or {}).items():
        table[f"pos_rms_{name}_m"] = run_rms(pos_err, time_s, t0, t1)
        table[f"vel_rms_{name}_mps"] = run_rms(ds["vel_err"].values, time_s, t0, t1)
        if att_err is not None:
            table[f"att_rms_{name}_deg"] = run_rms(att_err, time_s, t0, t1) * RAD_TO_DEG
        for k, axis in enumerate(("roll", "pitch", "yaw")):
            table[f"{axis}_rms_{name}_deg"] = run_rms(euler[:, :, k], time_s, t0, t1) * RAD_TO_DEG
        table[f"nees_mean_{name}"] = _time_mean(nees, time_s, t0, t1)
    return pd.DataFrame(table)


# -- report statistics (navbench report) -----------------------------------------------------------------------------

def pooled_rms(per_run_rms: np.ndarray) -> float:
    """RMS over all runs and samples from per-run RMS values (N,) → float: ``sqrt(mean(r²))``.

    Every run of a cell has the same time grid, so this is exactly the RMS of all (run, time) samples pooled; NaN
    runs (none expected) are left out. No finite run (every run diverged): NaN, quietly.
    """
    r = np.asarray(per_run_rms, dtype=float)
    r = r[np.isfinite(r)]
    return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")


def window_change(err: np.ndarray, time_s: np.ndarray, window_s: tuple[float, float]) -> np.ndarray:
    """Per-run change of an error over a window, ``err(t1) − err(t0)`` at the samples nearest the window ends.

    (N, T, k) → (N, k) (or (N, T) → (N,)). Unlike :func:`outage_drift` (growth of the horizontal *norm*), this is
    the drift vector, so the y (east) drift of the paper's second outage is ``window_change(...)[:, 1]``.
    """
    i0 = int(np.argmin(np.abs(time_s - window_s[0])))
    i1 = int(np.argmin(np.abs(time_s - window_s[1])))
    return err[:, i1].astype(float) - err[:, i0].astype(float)


def chi2_average_bounds(total_dof, n_terms, probability: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided bounds of the average of ``n_terms`` independent chi-square terms of ``total_dof`` dof in all.

    ``Σ NIS ~ χ²(Σ dof)``, so the average lies in ``χ²_{Σdof}(α/2)/n … χ²_{Σdof}(1−α/2)/n`` with probability
    ``probability``. Broadcasts over arrays (one band per time sample); NaN where ``n_terms`` or ``total_dof`` is 0.
    With ``total_dof = N·n`` and ``n_terms = N`` this is :func:`nees_bounds`.
    """
    total = np.asarray(total_dof, dtype=float)
    n = np.asarray(n_terms, dtype=float)
    alpha = 1.0 - probability
    ok = (total > 0) & (n > 0)
    safe_total, safe_n = np.where(ok, total, 1.0), np.where(ok, n, 1.0)
    lo = np.where(ok, chi2.ppf(alpha / 2, safe_total) / safe_n, np.nan)
    hi = np.where(ok, chi2.ppf(1 - alpha / 2, safe_total) / safe_n, np.nan)
    return lo, hi


def run_average_nis(nis: np.ndarray, dof: np.ndarray, exclude: np.ndarray | None = None,
                    probability: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-averaged NIS of one aiding source and its chi-square band at each time. (N, T), (N, T) → 3 × (T,).

    Only runs that updated at a sample count there (``dof > 0``; runs flagged in ``exclude`` (N,) are left out);
    samples where no run updated are NaN. Returns ``(average, lower, upper)``.
    """
    nis = np.asarray(nis, dtype=float)
    dof = np.asarray(dof, dtype=float)
    if exclude is not None:
        nis, dof = nis[~exclude], dof[~exclude]
    used = (dof > 0) & np.isfinite(nis)
    n_used = used.sum(axis=0)
    total = np.where(used, nis, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        average = np.where(n_used > 0, total / np.maximum(n_used, 1), np.nan)
    lo, hi = chi2_average_bounds(np.where(used, dof, 0.0).sum(axis=0), n_used, probability)
    return average, lo, hi


def fraction_within_band(average: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Fraction of the samples where ``average`` and its band are finite that lie inside ``[lower, upper]``."""
    average, lower, upper = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (average, lower, upper)))
    finite = np.isfinite(average) & np.isfinite(lower) & np.isfinite(upper)
    if not np.any(finite):
        return float("nan")
    return float(np.mean((average[finite] >= lower[finite]) & (average[finite] <= upper[finite])))


def paired_rms_ratio(a: np.ndarray, b: np.ndarray, probability: float = 0.95, n_boot: int = 4000,
                     seed: int = 0) -> tuple[float, float, float]:
    """``pooled_rms(a) / pooled_rms(b)`` of per-run RMS values on the same draws, with a paired bootstrap interval.

    a, b: (N,) per-run RMS of two strategies, run i of both on the same noise draws. The interval resamples run
    indices (the same ones for a and b, which keeps the pairing) ``n_boot`` times and takes the percentile interval
    of the ratio; ``seed`` fixes it, so a report is reproducible. NaN bounds for fewer than 2 runs.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    ratio = pooled_rms(a) / pooled_rms(b)
    if a.size < 2:
        return ratio, float("nan"), float("nan")
    idx = np.random.default_rng(seed).integers(0, a.size, size=(n_boot, a.size))
    boot = np.sqrt(np.mean(a[idx] ** 2, axis=1) / np.mean(b[idx] ** 2, axis=1))
    alpha = 1.0 - probability
    lo, hi = np.quantile(boot, [alpha / 2, 1 - alpha / 2])
    return ratio, float(lo), float(hi)


# -- consistency figures that do not depend on the run count (issue #12) -----------------------------------------------

def average_nees(nees: np.ndarray, dof: int, time_s: np.ndarray, t0: float, t1: float = np.inf,
                 exclude: np.ndarray | None = None, probability: float = 0.95) -> tuple[float, float, float]:
    """ANEES/dof over ``t0 <= t <= t1``: the time-and-run mean of NEES over its state count, and its interval.

    nees: (N, T). Each run's time mean is one sample (runs are independent; samples within a run are not), so the
    interval is the Student-t interval of the N per-run means, divided by ``dof``. A consistent filter gives 1, and
    more runs narrow the interval around the same value (unlike the share of time in the run-average band, whose
    band narrows as runs grow). Returns ``(mean, low, high)``; NaN bounds for fewer than 2 runs.
    """
    keep = np.ones(nees.shape[0], bool) if exclude is None else ~np.asarray(exclude, bool)
    per_run = _time_mean(np.asarray(nees, dtype=float)[keep], time_s, t0, t1) / float(dof)
    per_run = per_run[np.isfinite(per_run)]
    if per_run.size == 0:
        return float("nan"), float("nan"), float("nan")
    mean = float(np.mean(per_run))
    if per_run.size < 2:
        return mean, float("nan"), float("nan")
    half = student_t.ppf(0.5 + probability / 2, per_run.size - 1) * np.std(per_run, ddof=1) / np.sqrt(per_run.size)
    return mean, mean - half, mean + half


def sample_coverage(stat: np.ndarray, dof, time_s: np.ndarray, t0: float, t1: float = np.inf,
                    exclude: np.ndarray | None = None, probability: float = 0.95) -> float:
    """Share of the (run, time) samples of a NEES or NIS that lie in the single-sample χ²(dof) band.

    stat: (N, T); dof: an int (NEES) or an (N, T) array (NIS: 0 where the source did not update, left out). Each
    sample of a consistent filter is χ²(dof), so the share is ≈ ``probability`` whatever the run count and however
    correlated the samples are in time. (The per-run time average has no usable χ² band: its samples are correlated
    over tens of seconds, so a band built as if they were independent is far too narrow.)
    """
    stat = np.asarray(stat, dtype=float)
    dof = np.broadcast_to(np.asarray(dof, dtype=float), stat.shape)
    keep = np.ones(stat.shape[0], bool) if exclude is None else ~np.asarray(exclude, bool)
    window = time_mask(time_s, t0, t1)
    inside, used = _inside_band(stat[keep][:, window], dof[keep][:, window], probability)
    return float(inside.sum() / used.sum()) if np.any(used) else float("nan")


def average_nis(nis: np.ndarray, dof: np.ndarray, time_s: np.ndarray, t0: float, t1: float = np.inf,
                exclude: np.ndarray | None = None, probability: float = 0.95) -> tuple[float, float, float]:
    """ANIS/dof over ``t0 <= t <= t1``: Σ NIS / Σ dof over the updates, with the t-interval of the per-run ratios.

    nis, dof: (N, T), dof 0 where the source did not update. Returns ``(mean, low, high)`` (NaN without updates).
    """
    nis = np.asarray(nis, dtype=float)
    dof = np.asarray(dof, dtype=float)
    keep = np.ones(nis.shape[0], bool) if exclude is None else ~np.asarray(exclude, bool)
    window = time_mask(time_s, t0, t1)
    s, d = nis[keep][:, window], dof[keep][:, window]
    used = (d > 0) & np.isfinite(s)
    total_dof = np.where(used, d, 0.0).sum(axis=1)
    if not np.any(total_dof > 0):
        return float("nan"), float("nan"), float("nan")
    mean = float(np.where(used, s, 0.0).sum() / total_dof.sum())
    ratios = np.where(used, s, 0.0).sum(axis=1)[total_dof > 0] / total_dof[total_dof > 0]
    if ratios.size < 2:
        return mean, float("nan"), float("nan")
    half = student_t.ppf(0.5 + probability / 2, ratios.size - 1) * np.std(ratios, ddof=1) / np.sqrt(ratios.size)
    return mean, mean - half, mean + half
