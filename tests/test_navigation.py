"""The navigation system end to end: batch independence, direct-feedback correction, divergence isolation."""

from __future__ import annotations

import numpy as np
import pytest
from short_scenarios import paper_scenario

from navbench.estimation import so3
from navbench.protocols import NavState
from navbench.rng import RunStreams
from navbench.simulation.navigation import NavigationSystem
from navbench.simulation.pipeline import get_truth, run_strategy
from navbench.simulation.strategy import resolve_strategy
from navbench_strapdown import StrapdownINS


@pytest.fixture(scope="module")
def short():
    return paper_scenario(duration_s=8.0, name="short-test")


@pytest.mark.parametrize("strategy_id", ["unaided", "vd-l1"])
def test_run_alone_equals_run_in_a_batch(short, strategy_id):
    """Run 5 computed alone and inside a batch of 9 gives identical outputs (float32 bit-for-bit)."""
    scenario, registry = short
    strategy = resolve_strategy(strategy_id, registry)
    alone = run_strategy(scenario, strategy, registry, (5,), master_seed=11)
    batch = run_strategy(scenario, strategy, registry, tuple(range(9)), master_seed=11)
    for name, values in alone.arrays.items():
        # The float64 states agree to ~1e-15 relative (batched BLAS may round differently); after the float32 cast
        # of the outputs they are equal, or at most one float32 ulp apart where a value sits on a rounding boundary.
        np.testing.assert_allclose(values[0], batch.arrays[name][5], rtol=2e-7, atol=1e-12, err_msg=name)
    for source, values in alone.nis.items():
        np.testing.assert_allclose(values[0], batch.nis[source][5], rtol=2e-7, atol=1e-12, err_msg=source)


def test_strategies_share_noise_draws(short):
    """Two strategies of one scenario see the same sensor noise: identical errors at t = 0 (before any update)."""
    scenario, registry = short
    a = run_strategy(scenario, resolve_strategy("unaided", registry), registry, (0, 1), master_seed=3)
    b = run_strategy(scenario, resolve_strategy("vd-l0", registry), registry, (0, 1), master_seed=3)
    np.testing.assert_array_equal(a.arrays["pos_err"][:, 0], b.arrays["pos_err"][:, 0])
    c = run_strategy(scenario, resolve_strategy("unaided", registry), registry, (0, 1), master_seed=4)
    assert not np.array_equal(a.arrays["pos_err"][:, 0], c.arrays["pos_err"][:, 0])


def test_initial_errors_follow_table_iii(short):
    """Initial estimate errors have the Table III 1σ (chi-square check on 400 runs x 3 axes)."""
    scenario, registry = short
    truth = get_truth(scenario, registry)
    from navbench.simulation.navigation import initial_nav_state

    nav, sd = initial_nav_state(scenario, truth, RunStreams(0, tuple(range(400)), scenario.name))
    d_pos = (nav.pos_e - truth.pos_e[0]).ravel() / 5.0
    d_att = so3.log_so3(nav.mat_eb @ truth.mat_eb[0].T).ravel() / np.deg2rad(1.0)
    # Sample variance of 1200 unit normals: sd of the estimate ≈ sqrt(2/1200) ≈ 0.041; 5σ ≈ 0.2.
    assert abs(np.var(d_pos) - 1.0) < 0.2
    assert abs(np.var(d_att) - 1.0) < 0.2
    np.testing.assert_allclose(sd[:9], [5.0] * 3 + [0.5] * 3 + [np.deg2rad(1.0)] * 3)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_strapdown_correct_is_eq7(backend):
    """R̂⁺ = R̃ᵀ(δλ) R̂⁻: correcting a state whose attitude error is exactly δλ recovers the truth."""
    rng = np.random.default_rng(1)
    truth_mat = so3.exp_so3(rng.normal(size=(5, 3)))
    d_att = 0.01 * rng.normal(size=(5, 3))
    nav = NavState(
        pos_e=rng.normal(size=(5, 3)), vel_e=rng.normal(size=(5, 3)), mat_eb=so3.exp_so3(d_att) @ truth_mat,
        bias_acc_b=rng.normal(size=(5, 3)), bias_gyro_b=rng.normal(size=(5, 3)),
    )
    before = nav.copy()
    dx = {"pos": before.pos_e - 1.0, "vel": before.vel_e * 0.5, "att": d_att,
          "bias_acc": before.bias_acc_b, "bias_gyro": before.bias_gyro_b * 2}
    StrapdownINS(backend=backend).correct(nav, dx)
    np.testing.assert_allclose(nav.mat_eb, truth_mat, atol=1e-14)
    np.testing.assert_allclose(nav.pos_e, 1.0, atol=1e-14)
    np.testing.assert_allclose(nav.vel_e, before.vel_e * 0.5, atol=1e-14)
    np.testing.assert_allclose(nav.bias_acc_b, 0.0, atol=1e-14)
    np.testing.assert_allclose(nav.bias_gyro_b, -before.bias_gyro_b, atol=1e-14)


def test_a_diverging_run_is_flagged_and_the_others_go_on(short, monkeypatch):
    """A NaN residual (marked valid) in one run freezes that run's filter; the rest equals a clean batch."""
    scenario, registry = short
    strategy = resolve_strategy("unaided", registry)
    truth = get_truth(scenario, registry)
    streams = RunStreams(2, (0, 1, 2), scenario.name)
    clean = NavigationSystem(scenario, strategy, truth, streams, registry).run()
    broken = NavigationSystem(scenario, strategy, truth, streams, registry)
    # The USBL source masks non-finite residuals itself; leak a NaN past it (valid) at the t = 3 s fix of run 1 to
    # exercise the filter's own divergence guard.
    source = broken.sources[0]
    original = source.residual

    def leaky(ctx):
        result = original(ctx)
        if result is not None and ctx.k == 150:
            result.z[1, 0] = np.nan
        return result

    monkeypatch.setattr(source, "residual", leaky)
    out = broken.run()
    assert out.diverged.tolist() == [False, True, False]
    assert out.diverged_at_s[1] == pytest.approx(3.0)
    for name in ("pos_err", "vel_err", "att_err"):
        np.testing.assert_array_equal(out.arrays[name][[0, 2]], clean.arrays[name][[0, 2]])


# -- diagnostics outside the paper's filter (issue #12): second-order mean terms, the ideal EKF ---------------------


def _diagnostic_system(propagator: dict, duration_s: float = 4.0, runs=(0, 1, 2)):
    from navbench.simulation.strategy import strategy_from_mapping

    scenario, registry = paper_scenario(duration_s=duration_s, name="diagnostic-test")
    strategy = strategy_from_mapping("diag", {"propagator": {"id": "strapdown", **propagator},
                                              "aiding": [{"id": "usbl_tight"}, {"id": "magnetometer"}]}, registry)
    truth = get_truth(scenario, registry)
    return NavigationSystem(scenario, strategy, truth, RunStreams(7, runs, scenario.name), registry), truth


def test_the_ideal_ekf_linearises_at_the_true_state_and_readings():
    system, truth = _diagnostic_system({"linearize_at": "truth"})
    K, h = system.steps_per_update, system.propagator.dt_high
    raw = system.imu.values
    _, imu_step = system.propagator.propagate(system.nav, raw["dtheta_b"][:, :K], raw["dvel_b"][:, :K])
    point, true_imu = system._linearization_point(K), system._true_imu_step(K, imu_step)
    for run in range(3):
        np.testing.assert_array_equal(point.mat_eb[run], truth.mat_eb[K])
        np.testing.assert_array_equal(point.vel_e[run], truth.vel_e[K])
    bias_acc, bias_gyro = system.imu.truth["bias_acc_b"][:, K - 1], system.imu.truth["bias_gyro_b"][:, K - 1]
    np.testing.assert_array_equal(point.bias_acc_b, bias_acc)
    # The mean reading over the cycle minus the true bias (the estimate's bias is zero at the start).
    np.testing.assert_allclose(true_imu.specific_force_b, raw["dvel_b"][:, :K].mean(axis=1) / h - bias_acc,
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(true_imu.omega_b, raw["dtheta_b"][:, :K].mean(axis=1) / h - bias_gyro,
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("propagator", [{"second_order": ["attitude", "bias_acc", "bias_gyro"]},
                                        {"linearize_at": "truth"}])
def test_the_diagnostics_reach_the_filter(propagator):
    """Each diagnostic changes the estimates (it is wired in), by much less than the errors themselves (it is a
    correction of the linear model, not a different filter), and keeps every run finite."""
    plain, _ = _diagnostic_system({})
    diag, _ = _diagnostic_system(propagator)
    a, b = plain.run(), diag.run()
    assert not b.diverged.any() and np.isfinite(b.arrays["nees"]).all()
    change = np.abs(a.arrays["pos_err"] - b.arrays["pos_err"]).max()
    assert 0.0 < change < 0.1 * np.abs(a.arrays["pos_err"]).max()


def test_the_record_columns_kernel_equals_the_numpy_reference():
    """The record's compiled column writer against ``write_columns_numpy`` (the errors as they are, the Euler
    angles' ``angle_wrap(euler_from_mat(R̂) − euler_ref)``, ``sqrt(max(var, 0))``, all rounded to float32): uniform
    attitudes, pitch at ±90° (the clip), references that put the difference across ±π (the wrap), NaN runs,
    negative, −0 and NaN variances. The same float32 bits, except that an Euler error may be one float32 step away
    (the C library's atan2/asin against numpy's, ~1e-16 in float64) or 2π apart where it lands on ±π itself."""
    pytest.importorskip("numba")
    from scipy.spatial.transform import Rotation

    from navbench.simulation._record_kernels import write_columns
    from navbench.simulation.navigation import COLUMN_ARRAYS, write_columns_numpy

    n, n_out, j = 500, 4, 2
    rng = np.random.default_rng(8)
    mats = Rotation.random(n, random_state=8).as_matrix()
    mats[:2] = Rotation.from_euler("ZYX", [[0.3, np.pi / 2, 0.1], [-2.0, -np.pi / 2, 1.0]]).as_matrix()
    mats[2, 2, 0] = 1.0 + 1e-12  # a pitch sine just outside [−1, 1]: clipped
    mats[3, 0, 0] = np.nan
    err = {name: rng.normal(0, 10.0 ** rng.uniform(-6, 2), (n, 3)) for name in ("pos", "vel", "att")}
    err["vel"][5, 1] = np.nan
    var = 10.0 ** rng.uniform(-12, 3, (n, 18))
    var[6, [0, 4, 8]] = [-1e-9, -0.0, np.nan]  # clipped, −0 (+0 after np.maximum), NaN kept
    for ref in (np.zeros(3), np.array([3.1, -3.1, 3.14159]), np.array([-np.pi, np.pi / 2, np.pi])):
        got, want = ({name: np.full((n, n_out, 3), np.nan, np.float32) for name in COLUMN_ARRAYS} for _ in range(2))
        write_columns(j, mats, ref, err["pos"], err["vel"], err["att"], var, *(got[name] for name in COLUMN_ARRAYS))
        write_columns_numpy(want, j, mats, ref, err, var)
        for name in COLUMN_ARRAYS:
            a, b = got[name], want[name]
            assert np.array_equal(np.isnan(a), np.isnan(b)), name
            if name != "euler_err":
                assert np.array_equal(a.view(np.uint32), b.view(np.uint32)), name  # bits, the sign of zero too
                continue
            a, b = a[:, j].astype(float), b[:, j].astype(float)
            ok = ~np.isnan(b)
            step = np.abs(a - b) <= np.spacing(np.abs(b).astype(np.float32)).astype(float)
            wrapped = np.abs(np.abs(a - b) - 2 * np.pi) <= 1e-6
            assert np.all((step | wrapped)[ok]), name
            assert np.all((a[ok] > -np.pi - 1e-6) & (a[ok] <= np.pi + 1e-6))
    assert got["pos_sd"][6, j, 0] == 0.0 and not np.signbit(got["vel_sd"][6, j, 1]) and np.isnan(got["att_sd"][6, j, 2])
    records = [got[name] for name in COLUMN_ARRAYS]
    with pytest.raises(ValueError, match="variances"):  # the kernel does not check bounds: shapes are checked first
        write_columns(j, mats, ref, err["pos"], err["vel"], err["att"], var[:, :8], *records)
    with pytest.raises(ValueError, match="column j"):
        write_columns(n_out, mats, ref, err["pos"], err["vel"], err["att"], var, *records)
