"""The error-state unscented filter (plugin ``navbench_ukf``) against independent references: filterpy's
``UnscentedKalmanFilter`` with the same sigma points on a nonlinear error map, the Kalman filter on a linear step
(the kit), and the strapdown's exact error propagation against its own first-order model."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from short_scenarios import paper_scenario

from navbench.errors import ConfigError
from navbench.estimation.ekf import discretize_taylor, model_to_dense
from navbench.protocols import BASE_ERROR_BLOCKS, ErrorLayout, ErrorModel, PropagationStep
from navbench.simulation.pipeline import run_strategy
from navbench.simulation.strategy import resolve_strategy, strategy_from_mapping
from navbench.testing import check_estimator
from navbench_ukf import UnscentedErrorStateFilter, merwe_weights

LAYOUT = ErrorLayout(BASE_ERROR_BLOCKS).extended((("omega", 3),))
BASE = [name for name, _ in BASE_ERROR_BLOCKS]


def _base_map(v: np.ndarray, A: np.ndarray, c: float) -> np.ndarray:
    """A nonlinear error map of the 15 base entries (..., 15): linear part A, plus products of entries (bilinear, as
    the strapdown's δλ × δb_a) and a quadratic one."""
    out = v @ A.T
    out[..., 3:6] += c * np.cross(v[..., 6:9], v[..., 9:12])
    out[..., 6:9] += c * v[..., 6:9] * v[..., 12:15]
    out[..., 0] += c * v[..., 3] ** 2
    return out


class _ToyPropagator:
    """Only what the filter reads of a propagator: ``propagate_errors`` (the map above on the sigma points)."""

    def __init__(self, A, c):
        self.A, self.c = A, c

    def propagate_errors(self, nav, dtheta_b, dvel_b, dx):
        v = np.concatenate([dx[name] for name in BASE], axis=-1)
        out = _base_map(v, self.A, self.c)
        return {name: out[..., 3 * i:3 * i + 3] for i, name in enumerate(BASE)}


def test_the_merwe_weights_are_filterpys():
    for n, alpha, beta, kappa in ((18, 1.0, 2.0, 0.0), (7, 0.3, 2.0, 1.0), (3, 1e-3, 0.0, 0.0)):
        points = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
        scale, wm, wc = merwe_weights(n, alpha, beta, kappa)
        np.testing.assert_allclose(wm, points.Wm, rtol=1e-12)
        np.testing.assert_allclose(wc, points.Wc, rtol=1e-12)
        assert scale == pytest.approx(points.alpha**2 * (n + kappa), rel=1e-12)


@pytest.mark.parametrize(("alpha", "beta", "kappa"), [(1.0, 2.0, 0.0), (0.5, 2.0, 1.0)])
def test_the_prediction_is_filterpys_unscented_transform(alpha, beta, kappa):
    """Three runs with their own P and a non-zero prior mean: each run's predicted mean and covariance equal
    filterpy's UKF ``predict`` (fx: the nonlinear base map and the extra block's linear rows of Φ; Q: the model's Qd)
    on that run alone, to 1e-10."""
    rng = np.random.default_rng(4)
    n_runs, n, dt = 3, LAYOUT.size, 0.02
    A = np.eye(15) + 0.05 * rng.normal(size=(15, 15))
    c = 0.8
    L = 0.3 * rng.normal(size=(n_runs, n, n)) + np.eye(n)
    P0 = L @ np.swapaxes(L, 1, 2)
    model = ErrorModel(F={("omega", "omega"): -0.5 * np.eye(3), ("omega", "vel"): rng.normal(size=(n_runs, 3, 3)),
                          ("pos", "vel"): np.eye(3)},
                       G={("omega", "w"): np.eye(3), ("vel", "a"): np.eye(3)},
                       psd={"w": np.full(3, 0.2), "a": np.full(3, 0.05)})
    F, Qc = model_to_dense(model, LAYOUT, n_runs)
    Phi, Qd = discretize_taylor(F, Qc, dt)
    x0 = 0.2 * rng.normal(size=(n_runs, n))

    ukf = UnscentedErrorStateFilter(LAYOUT, P0, alpha=alpha, beta=beta, kappa=kappa, backend="numpy")
    ukf.x[...] = x0
    ukf.predict_nonlinear([model], dt, PropagationStep(None, None, None, _ToyPropagator(A, c)))

    for r in range(n_runs):
        def fx(v, _dt, r=r):
            return np.concatenate([_base_map(v[:15], A, c), Phi[r, 15:] @ v])

        ref = UnscentedKalmanFilter(dim_x=n, dim_z=1, dt=dt, hx=lambda v: v[:1], fx=fx,
                                    points=MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa))
        ref.x, ref.P, ref.Q = x0[r].copy(), P0[r].copy(), Qd[r]
        ref.predict()
        np.testing.assert_allclose(ukf.x[r], ref.x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ukf.P[r], 0.5 * (ref.P + ref.P.T), rtol=1e-10, atol=1e-12)
    # The same filter without the products (c = 0) is the linear prediction Φ x, Φ P Φᵀ + Qd on the base rows.
    lin = UnscentedErrorStateFilter(LAYOUT, P0, backend="numpy")
    lin.x[...] = x0
    lin.predict_nonlinear([model], dt, PropagationStep(None, None, None, _ToyPropagator(A, 0.0)))
    Phi_full = Phi.copy()
    Phi_full[:, :15, :] = 0.0
    Phi_full[:, :15, :15] = A
    np.testing.assert_allclose(lin.x, np.einsum("nij,nj->ni", Phi_full, x0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lin.P, Phi_full @ P0 @ np.swapaxes(Phi_full, 1, 2) + Qd, rtol=1e-9, atol=1e-12)


def test_on_a_linear_step_it_is_the_kalman_filter():
    check_estimator(UnscentedErrorStateFilter)


@pytest.fixture(scope="module")
def short():
    return paper_scenario(duration_s=6.0, name="ukf-test")


def test_the_strapdown_error_propagation_is_exact_at_zero_and_linearises_to_eq3(short):
    """``propagate_errors`` of the paper's INS: zero error in, exactly zero out; its central-difference Jacobian at
    zero is the discrete transition of the first-order model (eq. 3, the filter's Φ over the cycle) to 1e-5 of each
    row's scale (measured 2e-6: the model's midpoint attitude and the series' truncation)."""
    from navbench.rng import RunStreams
    from navbench.simulation.navigation import NavigationSystem
    from navbench.simulation.pipeline import get_truth

    scenario, registry = short
    system = NavigationSystem(scenario, resolve_strategy("unaided", registry), get_truth(scenario, registry),
                              RunStreams(1, (0, 1, 2), scenario.name), registry)
    ins, nav = system.propagator, system.nav
    k = ins.steps_per_update
    dtheta, dvel = system.imu.values["dtheta_b"][:, 40 * k:41 * k], system.imu.values["dvel_b"][:, 40 * k:41 * k]
    zero = {name: np.zeros((3, 2, 3)) for name in BASE}
    assert all(np.array_equal(v, np.zeros((3, 2, 3))) for v in ins.propagate_errors(nav, dtheta, dvel, zero).values())
    nav1, imu = ins.propagate(nav, dtheta, dvel)
    F, Qc = model_to_dense(ins.error_model(nav1, imu), ErrorLayout(), 3)
    Phi, _ = discretize_taylor(F, Qc, imu.dt)
    steps = np.repeat([1e-2, 1e-3, 1e-5, 1e-5, 1e-6], 3)  # central differences, truncation ~h² f''' ≪ 1e-5
    J = np.empty((3, 15, 15))
    for j in range(15):
        d = np.zeros((3, 2, 15))
        d[:, 0, j], d[:, 1, j] = steps[j], -steps[j]
        out = ins.propagate_errors(nav, dtheta, dvel, {name: d[:, :, 3 * i:3 * i + 3] for i, name in enumerate(BASE)})
        out = np.concatenate([out[name] for name in BASE], axis=2)
        J[:, :, j] = (out[:, 0] - out[:, 1]) / (2 * steps[j])
    row_scale = np.abs(Phi).max(axis=2, keepdims=True)
    assert (np.abs(J - Phi) / row_scale).max() < 1e-5


def test_bad_parameters_and_a_propagator_without_error_propagation_are_config_errors():
    with pytest.raises(ConfigError, match=r"^estimator ukf: alpha = 0: expected 0 < alpha <= 1$"):
        UnscentedErrorStateFilter(LAYOUT, np.eye(LAYOUT.size)[None], alpha=0)
    with pytest.raises(ConfigError, match=r"^estimator ukf: kappa = -18: expected kappa > -18"):
        UnscentedErrorStateFilter(LAYOUT, np.eye(LAYOUT.size)[None], kappa=-18)
    ukf = UnscentedErrorStateFilter(LAYOUT, np.eye(LAYOUT.size)[None])
    with pytest.raises(ConfigError, match=r"^estimator ukf needs a propagator with propagate_errors; object has none"):
        ukf.predict_nonlinear([], 0.02, PropagationStep(None, None, None, object()))


def _linear_measure(z, H_dense):
    """``measure`` of a linear model: the residual at error sample χ is ``z − H χ`` (base blocks only)."""
    def measure(dx):
        chi = np.concatenate([dx[name] for name in BASE], axis=-1)  # (N, S, 15)
        return z[:, None, :] - np.einsum("nmk,nsk->nsm", H_dense[:, :, :15], chi)
    return measure


def _problem(seed=6, n_runs=3, m=4):
    from navbench.protocols import AidingResult

    rng = np.random.default_rng(seed)
    n = LAYOUT.size
    L = 0.3 * rng.normal(size=(n_runs, n, n)) + np.eye(n)
    P0 = L @ np.swapaxes(L, 1, 2)
    x0 = 0.1 * rng.normal(size=(n_runs, n))
    H = {"pos": rng.normal(size=(n_runs, m, 3)), "att": rng.normal(size=(n_runs, m, 3))}
    H_dense = np.zeros((n_runs, m, n))
    H_dense[:, :, 0:3], H_dense[:, :, 6:9] = H["pos"], H["att"]
    z = rng.normal(size=(n_runs, m))
    A = rng.normal(size=(n_runs, m, m))
    R = A @ np.swapaxes(A, 1, 2) + np.eye(m)
    valid = np.array([True, False, True])
    result = AidingResult(z=z, H=H, R=R, valid=valid, measure=_linear_measure(z, H_dense))
    return P0, x0, result, H_dense


def test_the_sigma_update_of_a_linear_model_is_the_kalman_update():
    """``update = "sigma"`` on a residual whose measurement model is linear gives the EKF's update (x, P, NIS,
    applied; the invalid run untouched), to 1e-10."""
    P0, x0, result, _ = _problem()
    sigma = UnscentedErrorStateFilter(LAYOUT, P0, update="sigma", backend="numpy")
    ekf = UnscentedErrorStateFilter(LAYOUT, P0, backend="numpy")
    for f in (sigma, ekf):
        f.x[...] = x0
    got, want = sigma.update(result), ekf.update(result)
    np.testing.assert_array_equal(got.applied, want.applied)
    np.testing.assert_allclose(got.nis, want.nis, rtol=1e-10)
    np.testing.assert_allclose(sigma.x, ekf.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sigma.P, ekf.P, rtol=1e-9, atol=1e-11)
    np.testing.assert_array_equal(sigma.x[1], x0[1])


def test_the_sigma_update_is_filterpys_on_a_nonlinear_range():
    """A range to a point from the position ``p̂ − δp`` (its residual ``y − |s − (p̂ − δp)|`` per error sample): run
    by run the same as filterpy's UKF ``update`` with the same points (its ``hx``: the predicted range), to 1e-9."""
    from navbench.protocols import AidingResult

    rng = np.random.default_rng(8)
    n_runs, n = 2, LAYOUT.size
    L = 0.2 * rng.normal(size=(n_runs, n, n)) + np.eye(n)
    P0 = 4.0 * L @ np.swapaxes(L, 1, 2)  # metres: the range's curvature matters at these errors
    x0 = rng.normal(size=(n_runs, n))
    p_hat, s = rng.normal(size=(n_runs, 3)) * 3.0, np.array([10.0, 5.0, -2.0])
    y = np.linalg.norm(s - p_hat, axis=1)[:, None] + 0.3 * rng.normal(size=(n_runs, 1))
    R = np.full((n_runs, 1, 1), 0.09)

    def h(pos_err, r):  # the predicted range of the state whose position error is pos_err
        return np.linalg.norm(s - (p_hat[r] - pos_err), axis=-1)

    def measure(dx):
        return np.stack([y[r, 0] - h(dx["pos"][r], r) for r in range(n_runs)])[..., None]

    u = (s - p_hat) / np.linalg.norm(s - p_hat, axis=1)[:, None]
    result = AidingResult(z=y - np.linalg.norm(s - p_hat, axis=1)[:, None], H={"pos": u[:, None, :]}, R=R,
                          valid=np.ones(n_runs, bool), measure=measure)
    ukf = UnscentedErrorStateFilter(LAYOUT, P0, update="sigma", backend="numpy")
    ukf.x[...] = x0
    ukf.update(result)
    for r in range(n_runs):
        points = MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=0.0)
        ref = UnscentedKalmanFilter(dim_x=n, dim_z=1, dt=0.02, hx=lambda chi, r=r: np.atleast_1d(h(chi[0:3], r)),
                                    fx=lambda v, _dt: v, points=points)
        ref.x, ref.P = x0[r].copy(), P0[r].copy()
        ref.sigmas_f = points.sigma_points(ref.x, ref.P)
        ref.update(y[r], R=R[r])
        np.testing.assert_allclose(ukf.x[r], ref.x, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(ukf.P[r], 0.5 * (ref.P + ref.P.T), rtol=1e-9, atol=1e-11)
    # and the linear update differs there: the curvature is seen
    lin = UnscentedErrorStateFilter(LAYOUT, P0, backend="numpy")
    lin.x[...] = x0
    lin.update(result)
    assert np.abs(lin.x - ukf.x).max() > 1e-3


def test_the_sources_measure_their_residual_at_error_samples(short):
    """The base class's ``measure``: at zero error the residual itself (to rounding: the magnetometer's explicit form
    R̂(m_b − R̂ᵀm_e)), and to first order ``z − H χ`` with each source's own H (second-order differences only)."""
    from navbench.protocols import StepContext
    from navbench.rng import RunStreams
    from navbench.simulation.navigation import NavigationSystem
    from navbench.simulation.pipeline import get_truth

    scenario, registry = short
    system = NavigationSystem(scenario, resolve_strategy("unaided", registry), get_truth(scenario, registry),
                              RunStreams(2, (0, 1, 2), scenario.name), registry)
    k = system.propagator.steps_per_update
    nav, imu = system.propagator.propagate(system.nav, system.imu.values["dtheta_b"][:, :k],
                                           system.imu.values["dvel_b"][:, :k])
    ctx = StepContext(50, 1.0, nav, imu, system.sensors, system.layout, system.propagator)
    rng = np.random.default_rng(1)
    for src in system.sources:
        result = src.residual(ctx)
        zero = result.measure({name: np.zeros((3, 2, 3)) for name in BASE})
        np.testing.assert_allclose(zero, np.stack([result.z, result.z], axis=1), rtol=1e-12, atol=1e-9)
        for h in (1e-3, 1e-4):
            chi = {name: h * rng.normal(size=(3, 1, 3)) * sd for name, sd in
                   zip(BASE, (1.0, 1.0, 1e-2, 1e-1, 1e-3))}
            got = result.measure(chi)[:, 0]
            linear = result.z - sum(np.einsum("nmk,nk->nm", result.H[b], chi[b][:, 0]) for b in result.H)
            step = np.abs(got - result.z).max()
            # first order: what the linear model misses is second order, ≪ the step itself
            assert np.abs(got - linear).max() < 1e-2 * step, (src.name, h)
    assert StepContext(0, 0.0, nav, imu, system.sensors, system.layout).propagator is None


def test_the_sigma_update_steps_the_paper_baseline(short):
    """``estimator = { id = "ukf", update = "sigma" }``: the USBL and magnetometer residuals through their own
    models at the sigma points; no run lost, close to the EKF, not equal."""
    scenario, registry = short
    base = resolve_strategy("unaided", registry)
    sigma = strategy_from_mapping("u-sigma", {**base.to_dict(), "estimator": {"id": "ukf", "update": "sigma"}},
                                  registry)
    a = run_strategy(scenario, base, registry, (0, 1, 2), master_seed=7)
    b = run_strategy(scenario, sigma, registry, (0, 1, 2), master_seed=7)
    assert not b.diverged.any()
    rms_a, rms_b = (np.sqrt(np.mean(r.arrays["pos_err"][:, 1:].astype(float) ** 2)) for r in (a, b))
    assert abs(rms_b / rms_a - 1.0) < 0.05 and not np.array_equal(a.arrays["pos_err"], b.arrays["pos_err"])
