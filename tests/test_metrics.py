"""Metrics against hand-computed values on tiny synthetic datasets, and against scipy where an oracle exists."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from navbench.study import metrics


def test_rms_over_runs_by_hand_and_exclusion():
    # Two runs, two times, one component: at t0 the errors are 3 and 4, at t1 1 and 7.
    err = np.array([[[3.0], [1.0]], [[4.0], [7.0]]])
    rms = metrics.rms_over_runs(err)
    np.testing.assert_allclose(rms[:, 0], [np.sqrt((9 + 16) / 2), np.sqrt((1 + 49) / 2)], rtol=1e-15)
    # Leaving run 1 out leaves run 0's absolute error.
    np.testing.assert_allclose(metrics.rms_over_runs(err, exclude=np.array([False, True]))[:, 0], [3.0, 1.0])


def test_run_rms_uses_only_samples_after_settle():
    time_s = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    # A huge error before settle_s = 30 s must not count; after it the 3-D errors have norms 3 and 5 ([0,0,3], [3,4,0]).
    err = np.zeros((1, 5, 3))
    err[0, :3] = 1e6
    err[0, 3] = [0.0, 0.0, 3.0]
    err[0, 4] = [3.0, 4.0, 0.0]
    np.testing.assert_allclose(metrics.run_rms(err, time_s, 30.0), [np.sqrt((9 + 25) / 2)], rtol=1e-15)
    assert metrics.pooled_rms(np.array([3.0, 4.0])) == pytest.approx(np.sqrt(12.5), rel=1e-15)


def test_drift_over_a_window_by_hand():
    time_s = np.arange(0.0, 10.01, 0.5)
    # δp = [0.1 t, −0.2 t, 0] + a per-run offset: the change over [2, 6] s is [0.4, −0.8, 0] whatever the offset.
    offsets = np.array([[5.0, 0.0, 1.0], [-3.0, 2.0, 0.0]])
    pos_err = offsets[:, None, :] + np.stack([0.1 * time_s, -0.2 * time_s, 0 * time_s], axis=1)[None]
    change = metrics.window_change(pos_err, time_s, (2.0, 6.0))
    np.testing.assert_allclose(change, [[0.4, -0.8, 0.0]] * 2, atol=1e-12)
    # Window ends between samples take the nearest ones: 2.1 → 2.0, 5.8 → 6.0.
    np.testing.assert_allclose(metrics.window_change(pos_err, time_s, (2.1, 5.8)), change, atol=1e-12)
    # outage_drift is the growth of the horizontal norm: run 0 goes from |[5.2, −0.4]| to |[5.6, −1.2]|.
    expected = np.hypot(5.6, -1.2) - np.hypot(5.2, -0.4)
    assert metrics.outage_drift(pos_err, time_s, (2.0, 6.0))[0] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("dof, n_runs, expected", [(18, 100, (16.84, 19.19)), (3, 100, (2.54, 3.50))])
def test_nees_bounds_match_the_design_numbers(dof, n_runs, expected):
    # DESIGN.md quotes the bounds to 2 decimals: agreement within half a unit of the last digit.
    lo, hi = metrics.nees_bounds(dof, n_runs)
    assert lo == pytest.approx(expected[0], abs=0.005)
    assert hi == pytest.approx(expected[1], abs=0.005)
    # The general band gives the same numbers for N terms of `dof` each.
    lo2, hi2 = metrics.chi2_average_bounds(n_runs * dof, n_runs)
    assert (float(lo2), float(hi2)) == pytest.approx((lo, hi), rel=1e-12)


def test_nees_band_covers_95_percent_of_simulated_averages():
    # 20 000 averages of N = 100 chi-square(3) draws: the band must hold 95 % of them; the binomial sd of the
    # fraction is sqrt(.95·.05/20000) = 0.0015, so ±0.006 is 4 sd.
    rng = np.random.default_rng(3)
    averages = rng.chisquare(3, size=(20_000, 100)).mean(axis=1)
    inside = metrics.fraction_within(averages, metrics.nees_bounds(3, 100))
    assert inside == pytest.approx(0.95, abs=0.006)


def test_run_average_nis_by_hand():
    # Run 0 updates at t0 (2 dof) and t2 (3 dof); run 1 at t0 (2 dof) and t1 (1 dof); nobody at t3.
    nis = np.array([[2.0, 0.0, 5.0, 0.0], [4.0, 1.0, 0.0, 0.0]])
    dof = np.array([[2, 0, 3, 0], [2, 1, 0, 0]])
    avg, lo, hi = metrics.run_average_nis(nis, dof)
    np.testing.assert_allclose(avg[:3], [3.0, 1.0, 5.0])
    assert np.isnan(avg[3]) and np.isnan(lo[3]) and np.isnan(hi[3])
    # t0: the sum of 2 terms is χ²(4), the average's band χ²₄(q)/2; t1 and t2 one term each.
    np.testing.assert_allclose(lo[:3], [stats.chi2.ppf(0.025, 4) / 2, stats.chi2.ppf(0.025, 1),
                                        stats.chi2.ppf(0.025, 3)], rtol=1e-12)
    np.testing.assert_allclose(hi[:3], [stats.chi2.ppf(0.975, 4) / 2, stats.chi2.ppf(0.975, 1),
                                        stats.chi2.ppf(0.975, 3)], rtol=1e-12)
    # Excluding run 1 leaves run 0 alone: t1 has no update.
    avg_x, _, _ = metrics.run_average_nis(nis, dof, exclude=np.array([False, True]))
    np.testing.assert_allclose(avg_x[[0, 2]], [2.0, 5.0])
    assert np.isnan(avg_x[1])
    assert metrics.fraction_within_band(np.array([1.0, 5.0, np.nan]), np.array([0.0, 0.0, 0.0]),
                                        np.array([2.0, 2.0, 2.0])) == 0.5


def test_paired_difference_by_hand_and_against_scipy():
    a = np.array([3.0, 5.0, 4.0, 8.0])
    b = np.array([2.0, 3.0, 1.0, 4.0])  # differences 1, 2, 3, 4
    mean, lo, hi = metrics.paired_difference(a, b)
    half = stats.t.ppf(0.975, 3) * np.std([1, 2, 3, 4], ddof=1) / 2.0  # 3.1824 · 1.2910 / √4 = 2.0542
    assert mean == 2.5
    assert (lo, hi) == pytest.approx((2.5 - half, 2.5 + half), rel=1e-12)
    assert half == pytest.approx(2.0542, abs=1e-4)
    ci = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert (lo, hi) == pytest.approx((ci.low, ci.high), rel=1e-12)


def test_paired_difference_interval_covers_95_percent():
    # 2000 pairs of 10 runs with a common run effect (large) and a true difference 0.3: the t-interval must cover
    # 0.3 in 95 % of the trials; binomial sd 0.0049, tolerance 3 sd.
    rng = np.random.default_rng(7)
    common = rng.normal(0.0, 5.0, size=(2000, 10))
    a = common + 0.3 + rng.normal(0.0, 1.0, size=(2000, 10))
    b = common + rng.normal(0.0, 1.0, size=(2000, 10))
    covered = [lo <= 0.3 <= hi for _m, lo, hi in (metrics.paired_difference(x, y) for x, y in zip(a, b))]
    assert np.mean(covered) == pytest.approx(0.95, abs=0.015)


def test_paired_rms_ratio():
    rng = np.random.default_rng(0)
    b = rng.uniform(0.5, 2.0, size=40)
    # Exactly proportional runs: every resample has the same ratio, so the interval collapses onto it.
    ratio, lo, hi = metrics.paired_rms_ratio(2.5 * b, b)
    assert ratio == pytest.approx(2.5, rel=1e-12) and lo == pytest.approx(2.5) and hi == pytest.approx(2.5)
    a = 2.0 * b * rng.uniform(0.7, 1.3, size=40)
    ratio, lo, hi = metrics.paired_rms_ratio(a, b)
    assert ratio == pytest.approx(np.sqrt(np.mean(a**2) / np.mean(b**2)), rel=1e-12)
    assert lo < ratio < hi and hi - lo < 0.5  # per-run ratios spread ±30 % over 40 runs: a ±0.2-ish interval
    assert metrics.paired_rms_ratio(a, b) == (ratio, lo, hi)  # the fixed seed makes it reproducible


def test_run_summary_with_fewer_outages_than_columns():
    """A scenario with one USBL outage still gives one row per run; the second drift column is NaN."""
    import xarray as xr

    from navbench.study.metrics import run_summary

    n_runs, time_s = 3, np.arange(0.0, 100.0, 1.0)
    zeros = np.zeros((n_runs, time_s.size, 3))
    pos = zeros.copy()
    pos[:, :, 1] = np.linspace(0.0, 9.9, time_s.size)  # east error grows 0.1 m/s
    ds = xr.Dataset(
        {"pos_err": (("run", "time", "a"), pos), "vel_err": (("run", "time", "a"), zeros),
         "euler_err": (("run", "time", "a"), zeros), "diverged": (("run",), np.zeros(n_runs, bool)),
         "nees": (("run", "time"), np.full((n_runs, time_s.size), 15.0))},
        coords={"run": np.arange(n_runs), "time": time_s}, attrs={"nees_dof": 15},
    )
    table = run_summary(ds, [[50.0, 70.0]])
    assert len(table) == n_runs
    np.testing.assert_allclose(table["drift_outage1_m"], 2.0, atol=1e-12)  # 0.1 m/s x 20 s
    assert table["drift_outage2_m"].isna().all()


def test_lost_runs_are_those_confidently_wrong_but_not_diverged():
    """``nees_mean`` is the time mean after settle_s; ``lost`` = not diverged and nees_mean > 100 x dof."""
    import xarray as xr

    from navbench.study.metrics import LOST_NEES_FACTOR, run_summary

    time_s = np.arange(0.0, 100.0, 1.0)
    nees = np.full((4, time_s.size), 15.0)
    nees[1, time_s >= 30.0] = 15.0 * LOST_NEES_FACTOR * 1.01  # lost after settling
    nees[2, time_s < 30.0] = 1e9  # a bad start only: settled, not lost
    nees[3, :] = 1e9  # numerically diverged: flagged as diverged, not as lost
    zeros = np.zeros((4, time_s.size, 3))
    ds = xr.Dataset(
        {"pos_err": (("run", "time", "a"), zeros), "vel_err": (("run", "time", "a"), zeros),
         "euler_err": (("run", "time", "a"), zeros), "nees": (("run", "time"), nees),
         "diverged": (("run",), np.array([False, False, False, True]))},
        coords={"run": np.arange(4), "time": time_s}, attrs={"nees_dof": 15},
    )
    table = run_summary(ds, [], settle_s=30.0)
    np.testing.assert_allclose(table["nees_mean"][:3], [15.0, 15.0 * LOST_NEES_FACTOR * 1.01, 15.0])
    assert table["lost"].tolist() == [False, True, False, False]


def test_scenario_windows_follow_the_current():
    scenario = {"scenario": {"duration_s": 200.0},
                "truth": {"current": {"speed_mps": 0.1, "start_s": 125.0, "end_s": 185.0}}}
    assert metrics.scenario_windows(scenario, 30.0) == {"before_current": (30.0, 125.0),
                                                         "current_on": (125.0, 200.0)}
    # No current, or a current that starts before the metrics do: no phases to compare.
    assert metrics.scenario_windows({"scenario": {"duration_s": 200.0}, "truth": {}}, 30.0) == {}
    still = {"scenario": {"duration_s": 200.0}, "truth": {"current": {"speed_mps": 0.0, "start_s": 125.0}}}
    assert metrics.scenario_windows(still, 30.0) == {}
    early = {"scenario": {"duration_s": 200.0}, "truth": {"current": {"speed_mps": 0.1, "start_s": 10.0}}}
    assert metrics.scenario_windows(early, 30.0) == {}


def test_per_window_columns_by_hand():
    """Per-window RMS and NEES means over t0 <= t <= t1 only, against values worked out by hand."""
    import xarray as xr

    from navbench.study.metrics import run_summary

    time_s = np.arange(0.0, 11.0, 1.0)  # 0, 1, …, 10 s
    pos = np.zeros((2, time_s.size, 3))
    # Window a = [2, 5] (samples 2, 3, 4, 5), window b = [5, 10] (samples 5 … 10; t = 5 belongs to both).
    pos[0, 2:6] = [3.0, 4.0, 0.0]  # norm 5 on all of a
    pos[0, 6:] = [0.0, 0.0, 1.0]  # norm 1 after a; sample 5 (norm 5) is in b too
    pos[1, [2, 4]] = [0.0, 2.0, 0.0]  # norms 2, 0, 2, 0 on a
    pos[:, :2] = 1e6  # outside both windows: must not count
    euler = np.zeros((2, time_s.size, 3))
    euler[:, :, 2] = np.deg2rad(0.5)  # yaw error 0.5 deg everywhere
    att = euler.copy()
    nees = np.tile(np.arange(time_s.size, dtype=float), (2, 1))  # NEES = t
    ds = xr.Dataset(
        {"pos_err": (("run", "time", "a"), pos), "vel_err": (("run", "time", "a"), 2.0 * pos),
         "euler_err": (("run", "time", "a"), euler), "att_err": (("run", "time", "a"), att),
         "nees": (("run", "time"), nees), "diverged": (("run",), np.zeros(2, bool))},
        coords={"run": [0, 1], "time": time_s}, attrs={"nees_dof": 15},
    )
    table = run_summary(ds, [], settle_s=0.0, windows={"a": (2.0, 5.0), "b": (5.0, 10.0)})
    np.testing.assert_allclose(table["pos_rms_a_m"], [5.0, np.sqrt((4 + 0 + 4 + 0) / 4)], rtol=1e-12)
    np.testing.assert_allclose(table["pos_rms_b_m"], [np.sqrt((25 + 5 * 1) / 6), 0.0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(table["vel_rms_a_mps"], 2.0 * table["pos_rms_a_m"], rtol=1e-12)
    np.testing.assert_allclose(table["yaw_rms_a_deg"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(table["att_rms_b_deg"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(table["roll_rms_a_deg"], 0.0, atol=0)
    np.testing.assert_allclose(table["nees_mean_a"], (2 + 3 + 4 + 5) / 4, rtol=1e-12)
    np.testing.assert_allclose(table["nees_mean_b"], np.mean([5, 6, 7, 8, 9, 10]), rtol=1e-12)
    # Without windows there are no per-window columns (a scenario without phases).
    assert not any("_a_" in c or c.endswith("_a") for c in run_summary(ds, [], settle_s=0.0).columns)


def _kalman_nees(n_runs: int, n_steps: int, r_filter_scale: float, seed: int):
    """NEES and NIS of a batched 2-state constant-velocity Kalman filter on its own model (positions measured).

    ``r_filter_scale`` = 1: the filter's R is the truth's (consistent); < 1: the filter trusts the measurements too
    much (overconfident). Returns nees (N, T), nis (N, T), time (T,).
    """
    rng = np.random.default_rng(seed)
    dt, q, r = 0.1, 0.05, 0.5
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    H = np.array([[1.0, 0.0]])
    P0 = np.diag([1.0, 0.1])
    x = rng.multivariate_normal(np.zeros(2), P0, size=n_runs)  # truth; the estimate starts at 0 with P0
    xh = np.zeros((n_runs, 2))
    P = P0.copy()
    chol_q = np.linalg.cholesky(Q)
    nees, nis = np.empty((n_runs, n_steps)), np.empty((n_runs, n_steps))
    for k in range(n_steps):
        x = x @ F.T + rng.normal(size=(n_runs, 2)) @ chol_q.T
        z = x[:, :1] + np.sqrt(r) * rng.normal(size=(n_runs, 1))
        xh = xh @ F.T
        P = F @ P @ F.T + Q
        S = H @ P @ H.T + r * r_filter_scale
        K = P @ H.T / S
        innov = z - xh @ H.T
        nis[:, k] = innov[:, 0] ** 2 / S[0, 0]
        xh = xh + innov @ K.T
        P = (np.eye(2) - K @ H) @ P
        e = xh - x
        nees[:, k] = np.einsum("ni,ij,nj->n", e, np.linalg.inv(P), e)
    return nees, nis, np.arange(n_steps) * dt


def test_anees_and_coverage_of_a_consistent_filter():
    """A filter fed its own model: ANEES/dof → 1 inside its interval and sample coverage → 95 %, at 50 and 300 runs
    alike (the figures mean the same whatever the run count)."""
    for n_runs, seed in ((50, 1), (300, 2)):
        nees, nis, time_s = _kalman_nees(n_runs, 400, 1.0, seed)
        mean, lo, hi = metrics.average_nees(nees, 2, time_s, 5.0)
        assert lo <= 1.0 <= hi and abs(mean - 1.0) < 0.1, (n_runs, mean, lo, hi)
        # 400 x n_runs samples: the share's sampling error is well under 1 % even with time correlation.
        assert abs(metrics.sample_coverage(nees, 2, time_s, 5.0) - 0.95) < 0.015
        dof = np.ones_like(nis)
        mean, lo, hi = metrics.average_nis(nis, dof, time_s, 5.0)
        assert lo <= 1.0 <= hi
        assert abs(metrics.sample_coverage(nis, dof, time_s, 5.0) - 0.95) < 0.015


def test_anees_and_coverage_see_an_overconfident_filter():
    """R 10x too small: ANEES/dof well above 1 with an interval excluding 1, and coverage well below 95 %."""
    nees, nis, time_s = _kalman_nees(100, 400, 0.1, 3)
    mean, lo, hi = metrics.average_nees(nees, 2, time_s, 5.0)
    assert lo > 1.5 and mean > 2.0
    assert metrics.sample_coverage(nees, 2, time_s, 5.0) < 0.85
    dof = np.ones_like(nis)
    assert metrics.average_nis(nis, dof, time_s, 5.0)[1] > 2.0
    assert metrics.sample_coverage(nis, dof, time_s, 5.0) < 0.7
    # Runs left out and windows: only the kept runs and the samples inside [t0, t1] count.
    exclude = np.zeros(100, bool)
    exclude[:50] = True
    half = metrics.average_nees(nees, 2, time_s, 5.0, 20.0, exclude=exclude)[0]
    assert half == pytest.approx(np.mean(nees[50:, (time_s >= 5.0) & (time_s <= 20.0)]) / 2, rel=1e-12)


def test_pooled_rms_of_a_cell_whose_runs_all_diverged_is_nan_without_a_warning():
    """Issue #13 item 9: the report printed numpy's "Mean of empty slice" for such a cell."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(metrics.pooled_rms(np.full(3, np.nan)))
        assert metrics.pooled_rms(np.array([3.0, np.nan, 4.0])) == pytest.approx(np.sqrt(12.5))


def test_chi_square_band_per_sample_by_its_own_dof():
    """``_inside_band`` (quantiles of the distinct dof values, mapped back) against scipy's χ² quantiles evaluated
    sample by sample, on a mix of dof (0: not used, 1–3, the 18-state NEES) with NaN statistics and dof; and a
    sample just inside/outside the band by construction (the 95 % band of χ²(2) is [0.0506, 7.38])."""
    from scipy.stats import chi2

    from navbench.study.metrics import _inside_band

    rng = np.random.default_rng(4)
    dof = rng.choice([0.0, 1.0, 2.0, 3.0, 18.0], size=(7, 40))
    stat = rng.chisquare(np.maximum(dof, 1.0))
    dof[0, 0], stat[1, 1] = np.nan, np.nan
    inside, used = _inside_band(stat, dof)
    for (r, t), d in np.ndenumerate(dof):
        ok = d > 0 and np.isfinite(d) and np.isfinite(stat[r, t])
        assert used[r, t] == ok
        assert inside[r, t] == (ok and chi2.ppf(0.025, d) <= stat[r, t] <= chi2.ppf(0.975, d)), (r, t)
    edge, _ = _inside_band(np.array([[0.0507, 0.0505, 7.37, 7.39]]), np.full((1, 4), 2.0))
    assert edge.tolist() == [[True, False, True, False]]
