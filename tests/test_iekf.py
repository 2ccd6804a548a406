"""The invariant EKF (plugin ``navbench_iekf``) against independent references: scipy's matrix exponential and
logarithm on SE₂(3) (5x5 matrices) for the retraction and the group error, finite differences of that logarithm for
the covariance's transport, a single-run right-invariant EKF written natively in ξ (the analytic estimate-free error
dynamics, Van Loan's discretisation, the group update) for the whole filter, the Kalman filter on a linear step (the
kit), and its compiled reset against the numpy one. In the loop: ``tests/test_estimators.py``."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from navbench.errors import ConfigError
from navbench.estimation import so3
from navbench.estimation.ekf import discretize_taylor, model_to_dense, van_loan
from navbench.protocols import BASE_ERROR_BLOCKS, AidingResult, ErrorLayout, NavState
from navbench.testing import check_estimator
from navbench_iekf import InvariantEKF
from navbench_strapdown import StrapdownINS

BASE = ErrorLayout(BASE_ERROR_BLOCKS)
LAYOUT = BASE.extended((("omega", 3),))
RNG = np.random.default_rng(2017)


def _nav(n: int, rng=RNG, pos_scale: float = 100.0) -> NavState:
    return NavState(rng.normal(size=(n, 3)) * pos_scale, rng.normal(size=(n, 3)) * 2.0,
                    so3.exp_so3(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)) * 0.1,
                    rng.normal(size=(n, 3)) * 0.05)


def _group(R, v, p) -> np.ndarray:
    """The SE₂(3) element (5, 5) of one state."""
    X = np.eye(5)
    X[:3, :3], X[:3, 3], X[:3, 4] = R, v, p
    return X


def _algebra(xi_R, xi_v, xi_p) -> np.ndarray:
    A = np.zeros((5, 5))
    A[:3, :3], A[:3, 3], A[:3, 4] = so3.skew(xi_R), xi_v, xi_p
    return A


def _T(nav: NavState, r: int, n: int) -> np.ndarray:
    """δx = T ξ to first order (the module docstring's definition): I, with −[p̂×] in (pos, att), −[v̂×] in
    (vel, att)."""
    T = np.eye(n)
    T[0:3, 6:9] = -so3.skew(nav.pos_e[r])
    T[3:6, 6:9] = -so3.skew(nav.vel_e[r])
    return T


def _spd(n_runs: int, n: int, rng=RNG) -> np.ndarray:
    L = rng.normal(size=(n_runs, n, n)) * 0.05 + np.eye(n) * 0.3
    return L @ np.swapaxes(L, 1, 2)


def test_on_a_linear_step_it_is_the_kalman_filter():
    """The kit: through predict and update it is the paper EKF's machinery; its reset_at and nees_at agree with
    reset and nees to first order."""
    check_estimator(InvariantEKF)


class _FirstOrderReset(InvariantEKF):
    """A reset_at in another error convention (the velocity correction rotated by the attitude estimate: a
    first-order difference)."""

    def reset_at(self, nav):
        dx = super().reset_at(nav)
        return dict(dx, vel=dx["vel"] + np.cross(dx["att"], nav.vel_e))


class _FirstOrderNees(InvariantEKF):
    def invariant_error(self, nav, dx):
        out = super().invariant_error(nav, dx)
        out[:, 0:3] += np.cross(nav.pos_e, dx[:, 6:9])  # ξ_p, not T ξ_p
        return out


@pytest.mark.parametrize(("cls", "what"), [(_FirstOrderReset, "reset_at"), (_FirstOrderNees, "nees_at")])
def test_the_kit_refuses_a_reset_at_or_nees_at_that_differs_at_first_order(cls, what):
    with pytest.raises(AssertionError, match=rf"{what} does not agree with {what[:-3]} to first order"):
        check_estimator(cls)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_retraction_is_the_group_exponential(backend):
    """After ``reset_at``, the strapdown's correction leaves the estimate at ``exp(−ξ̂) X̂`` (scipy's expm of the
    5x5 algebra element, ξ̂ = T⁻¹ x), the biases and extra states corrected additively, a diverged run untouched.
    The estimates are large (0.3 rad) so that the retraction differs from the additive correction by ~1e-1."""
    n = 4
    nav = _nav(n)
    est = InvariantEKF(LAYOUT, _spd(n, LAYOUT.size), backend=backend)
    x = RNG.normal(size=(n, LAYOUT.size)) * np.r_[np.full(3, 2.0), np.full(3, 0.5), np.full(3, 0.3), np.full(9, 0.1)]
    est.x[...] = x
    est.diverged[2] = True
    before = nav.copy()
    dx = est.reset_at(nav)
    assert np.array_equal(nav.pos_e, before.pos_e)  # reset_at does not modify the state
    StrapdownINS().correct(nav, dx)
    for r in range(n):
        if r == 2:
            assert all(np.all(dx[b][r] == 0.0) for b in LAYOUT.names)
            continue
        xi = np.linalg.solve(_T(before, r, LAYOUT.size), x[r])
        want = scipy.linalg.expm(-_algebra(xi[6:9], xi[3:6], xi[0:3])) @ _group(before.mat_eb[r], before.vel_e[r],
                                                                               before.pos_e[r])
        got = _group(nav.mat_eb[r], nav.vel_e[r], nav.pos_e[r])
        np.testing.assert_allclose(got, want, atol=1e-12 * 100)
        np.testing.assert_allclose(nav.bias_acc_b[r], before.bias_acc_b[r] - x[r, 9:12], atol=1e-15)
        np.testing.assert_allclose(dx["omega"][r], x[r, 15:18], atol=0)
        assert np.abs(dx["vel"][r] - x[r, 3:6]).max() > 1e-2  # not the additive correction
    assert np.all(est.x[[0, 1, 3]] == 0.0)  # a diverged run keeps its frozen estimate, as the EKF's


def test_the_group_error_is_scipys_logarithm_and_first_order_the_paper_error():
    """``invariant_error`` is ``T log(X̂X⁻¹)`` (scipy's logm of the 5x5 matrices); for small errors it is the paper
    error itself to second order (the difference shrinks as the square of the error's scale)."""
    n = 3
    nav = _nav(n)
    est = InvariantEKF(BASE, np.eye(15)[None].repeat(n, 0))
    dx = RNG.normal(size=(n, 15)) * np.r_[np.full(3, 3.0), np.full(3, 0.5), np.full(3, 0.2), np.full(6, 0.01)]
    got = est.invariant_error(nav, dx)
    for r in range(n):
        R_true = so3.exp_so3(-dx[r, 6:9]) @ nav.mat_eb[r]  # R̂Rᵀ = exp(δλ)
        X_hat = _group(nav.mat_eb[r], nav.vel_e[r], nav.pos_e[r])
        X = _group(R_true, nav.vel_e[r] - dx[r, 3:6], nav.pos_e[r] - dx[r, 0:3])
        L = np.real(scipy.linalg.logm(X_hat @ np.linalg.inv(X)))
        xi = np.r_[L[:3, 4], L[:3, 3], L[2, 1], L[0, 2], L[1, 0], dx[r, 9:15]]
        np.testing.assert_allclose(got[r], _T(nav, r, 15) @ xi, atol=1e-9)
    small = [np.abs(est.invariant_error(nav, s * dx) - s * dx).max() for s in (1e-2, 1e-3)]
    assert small[1] < 0.02 * small[0], small  # second order: x100 smaller for a x10 smaller error


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_reset_leaves_the_group_errors_covariance_unchanged(backend):
    """The IEKF's reset keeps P_ξ: the covariance of the group error before the correction (about X̂) and after it
    (about X̂⁺) is the same, each computed from P with the Jacobian of scipy's logarithm of X̂X⁻¹ by central
    differences (h = 1e-6: error ~1e-11). The paper EKF's reset keeps P instead, which this filter does not."""
    n, size = 2, 15
    nav = _nav(n)
    P = _spd(n, size)
    est = InvariantEKF(BASE, P.copy(), backend=backend)
    est.x[...] = RNG.normal(size=(n, size)) * np.r_[np.full(3, 2.0), np.full(3, 0.5), np.full(3, 0.05), np.zeros(6)]
    before = nav.copy()
    StrapdownINS().correct(nav, est.reset_at(nav))

    def jac_log(state: NavState, r: int) -> np.ndarray:
        def xi_of(d):
            X_hat = _group(state.mat_eb[r], state.vel_e[r], state.pos_e[r])
            X = _group(so3.exp_so3(-d[6:9]) @ state.mat_eb[r], state.vel_e[r] - d[3:6], state.pos_e[r] - d[0:3])
            L = np.real(scipy.linalg.logm(X_hat @ np.linalg.inv(X)))
            return np.r_[L[:3, 4], L[:3, 3], L[2, 1], L[0, 2], L[1, 0], d[9:15]]

        h, J = 1e-6, np.empty((size, size))
        for j in range(size):
            e = np.zeros(size)
            e[j] = h
            J[:, j] = (xi_of(e) - xi_of(-e)) / (2 * h)
        return J

    P_after = est.P
    for r in range(n):
        J0, J1 = jac_log(before, r), jac_log(nav, r)
        P_xi_before, P_xi_after = J0 @ P[r] @ J0.T, J1 @ P_after[r] @ J1.T
        np.testing.assert_allclose(P_xi_after, P_xi_before, atol=1e-7 * np.abs(P_xi_before).max())
        assert np.abs(P_after[r] - P[r]).max() > 1e-3  # P itself moved with the estimate


def test_the_compiled_reset_is_the_numpy_one():
    """The numba reset (retraction and transport on the kernels' runs-last P) against the numpy path on random
    batched inputs with an extra block and two frozen runs (one flagged, one whose P0 holds a NaN), to 1e-12 of each
    quantity's scale; the frozen runs' P stays as it was, bit for bit."""
    n = 37  # not a multiple of the kernels' lanes
    nav = _nav(n)
    P0 = _spd(n, LAYOUT.size)
    P0[7, 6, 0] = P0[7, 0, 6] = np.nan  # in the att rows the transport reads: a 0 · NaN would spread it
    x = RNG.normal(size=(n, LAYOUT.size)) * 0.2
    out = []
    for backend in ("numpy", "numba"):
        est = InvariantEKF(LAYOUT, P0.copy(), backend=backend)
        est.diverged[5] = True
        est.x[...] = x
        dx = est.reset_at(nav)
        out.append((dx, est.P.copy()))
    (dx_a, P_a), (dx_b, P_b) = out
    for block in LAYOUT.names:
        np.testing.assert_allclose(dx_b[block], dx_a[block], rtol=0, atol=1e-12 * np.abs(dx_a[block]).max())
    np.testing.assert_allclose(P_b, P_a, rtol=0, atol=1e-12 * np.nanmax(np.abs(P_a)))  # NaN where NaN alike
    for r in (5, 7):
        assert np.array_equal(P_a[r], P0[r], equal_nan=True) and np.array_equal(P_b[r], P0[r], equal_nan=True)


def test_in_the_group_error_the_strapdown_transition_does_not_depend_on_the_estimate():
    """The log-linear property behind the IEKF: over one INS cycle, the paper EKF's Φ mapped into the group error,
    ``T(x̂_{k+1})⁻¹ Φ T(x̂_k)``, has the estimate-free group block ``e^{A dt}`` (``(pos, vel) = I``,
    ``(vel, att) = [g×]``) for any estimate, while Φ's own (vel, att) block ``−[R̂f̂×] dt`` does not. Tolerance
    1e-5: Φ takes R̂ at mid-cycle for the position's double integral too, whose weight sits at a third of the cycle
    (|ω| ≤ 0.3 rad/s, |f| ≈ 10 m/s²: a (pos, att) difference up to ~|ω||f|dt³/12 ≈ 2e-6; measured 1.5e-6)."""
    ins = StrapdownINS()
    g = ins.gravity_e
    A = np.zeros((9, 9))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 6:9] = so3.skew(g)
    want = scipy.linalg.expm(A * ins.dt)
    blocks = []
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        nav = _nav(3, rng)
        omega, force = rng.uniform(-0.3, 0.3, size=(3, 3)), rng.normal(size=(3, 3)) + [0.0, 0.0, -9.8]
        k = ins.steps_per_update
        dtheta = np.repeat((omega * ins.dt_high)[:, None], k, 1)
        dvel = np.repeat((force * ins.dt_high)[:, None], k, 1)
        nav1, imu = ins.propagate(nav, dtheta, dvel)
        F, Qc = model_to_dense(ins.error_model(nav1, imu), BASE, 3)
        Phi, _ = discretize_taylor(F, Qc, ins.dt)
        for r in range(3):
            Phi_xi = np.linalg.solve(_T(nav1, r, 15), Phi[r] @ _T(nav, r, 15))
            np.testing.assert_allclose(Phi_xi[:9, :9], want, atol=1e-5)
            blocks.append(Phi[r, 3:6, 6:9])
    assert np.abs(blocks[0] - blocks[3]).max() > 1e-2  # the EKF's own block moves with the estimate


class _NativeIEKF:
    """One run's right-invariant EKF written in ξ (Barrau and Bonnabel 2017, with additive biases), the independent
    reference: ``ξ̇ = A ξ − Ad_X̂ [δb_ω; δb_a] + Ad_X̂ noise`` with the estimate-free group part ``A``, discretised by
    Van Loan (scipy's expm) with the bias columns at mid-cycle; the update of a body-frame vector to a known point,
    ``y = Rᵀ(p_T − p)``, with its invariant ``H_ξ = R̂ᵀ [I, 0, −[p_T×]]``; the retraction ``X̂ ← exp(−ξ̂) X̂``
    by scipy's expm; P_ξ kept at the reset."""

    def __init__(self, ins: StrapdownINS, P_xi: np.ndarray):
        self.ins, self.P = ins, P_xi.copy()

    def predict(self, nav0: NavState, nav1: NavState, omega_b: np.ndarray) -> None:
        dt, g = self.ins.dt, self.ins.gravity_e
        R = nav1.mat_eb[0] @ (np.eye(3) - 0.5 * so3.skew(omega_b * dt))  # mid-cycle, as the EKF's model
        v, p = 0.5 * (nav0.vel_e[0] + nav1.vel_e[0]), 0.5 * (nav0.pos_e[0] + nav1.pos_e[0])
        F = np.zeros((15, 15))
        F[0:3, 3:6] = np.eye(3)
        F[3:6, 6:9] = so3.skew(g)
        F[6:9, 12:15], F[3:6, 9:12] = -R, -R
        F[3:6, 12:15], F[0:3, 12:15] = -so3.skew(v) @ R, -so3.skew(p) @ R
        G = np.zeros((15, 12))
        G[6:9, 3:6], G[3:6, 0:3] = R, R
        G[3:6, 3:6], G[0:3, 3:6] = so3.skew(v) @ R, so3.skew(p) @ R
        G[9:12, 6:9], G[12:15, 9:12] = -np.eye(3), -np.eye(3)
        psd = np.concatenate([self.ins.psd[k] for k in ("acc_noise", "gyro_noise", "acc_bias_walk", "gyro_bias_walk")])
        Phi, Qd = van_loan(F, G @ np.diag(psd) @ G.T, dt)
        self.P = Phi @ self.P @ Phi.T + Qd

    def update_and_reset(self, nav: NavState, y: np.ndarray, target: np.ndarray, R_noise: np.ndarray) -> None:
        R, p = nav.mat_eb[0], nav.pos_e[0]
        H = np.zeros((3, 15))
        H[:, 0:3], H[:, 6:9] = R.T, -R.T @ so3.skew(target)
        z = y - R.T @ (target - p)
        S = H @ self.P @ H.T + R_noise
        K = self.P @ H.T @ np.linalg.inv(S)
        xi = K @ z
        self.P = self.P - K @ S @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        X = scipy.linalg.expm(-_algebra(xi[6:9], xi[3:6], xi[0:3])) @ _group(R, nav.vel_e[0], p)
        nav.mat_eb[0], nav.vel_e[0], nav.pos_e[0] = X[:3, :3], X[:3, 3], X[:3, 4]
        nav.bias_acc_b[0] -= xi[9:12]
        nav.bias_gyro_b[0] -= xi[12:15]


def _landmark_result(nav: NavState, y: np.ndarray, target: np.ndarray, R_noise: np.ndarray) -> AidingResult:
    """The same measurement for the batched filter, linearised in the paper's error: ``z ≈ R̂ᵀ δp −
    R̂ᵀ[(p_T − p̂)×] δλ``."""
    Rt = np.swapaxes(nav.mat_eb, 1, 2)
    rel = target - nav.pos_e
    z = y - np.einsum("nij,nj->ni", Rt, rel)
    return AidingResult(z=z, H={"pos": Rt, "att": -Rt @ so3.skew(rel)}, R=np.broadcast_to(R_noise, (1, 3, 3)).copy(),
                        valid=np.ones(1, bool))


def _fly(filter_rate_hz: float, backend: str, seconds: float = 4.0):
    """The batched IEKF and the native reference on the same data: a constant body rate and specific force (the INS
    is then exact), constant IMU biases, a body-frame vector to a transponder every 0.1 s with fixed pseudo-random
    noise. Returns the largest difference of the estimates' positions (m) and of the covariances of ξ (relative)."""
    ins = StrapdownINS(imu_rate_hz=2 * filter_rate_hz, update_rate_hz=filter_rate_hz,
                       acc_bias_walk_psd=1e-6, gyro_bias_walk_psd=1e-8)
    rng = np.random.default_rng(11)
    omega, force = np.array([0.05, -0.1, 0.2]), np.array([0.3, 0.2, -9.7])
    b_gyro, b_acc = np.array([0.01, -0.02, 0.015]), np.array([0.05, -0.1, 0.08])
    truth = NavState(np.array([[30.0, -20.0, 5.0]]), np.array([[1.5, 0.2, 0.1]]),
                     so3.exp_so3(np.array([[0.1, -0.2, 1.0]])), np.zeros((1, 3)), np.zeros((1, 3)))
    target, R_noise = np.array([0.0, 200.0, 10.0]), np.eye(3) * 0.3**2
    d0 = np.r_[2.0, -1.5, 1.0, 0.3, -0.2, 0.1, 0.02, -0.015, 0.03, np.zeros(6)]
    nav = truth.copy()
    StrapdownINS().correct(nav, {b: d0[None, 3 * i:3 * i + 3] for i, b in enumerate(BASE.names)})
    sd0 = np.r_[np.full(3, 2.0), np.full(3, 0.3), np.full(3, 0.03), np.full(3, 0.1), np.full(3, 0.03)]
    P_xi0 = np.diag(sd0**2)
    T0 = _T(nav, 0, 15)
    batched = InvariantEKF(BASE, (T0 @ P_xi0 @ T0.T)[None], backend=backend)
    native, nav_ref = _NativeIEKF(ins, P_xi0), nav.copy()
    k = ins.steps_per_update
    dtheta = np.repeat(((omega + b_gyro) * ins.dt_high)[None, None], k, 1)
    dvel = np.repeat(((force + b_acc) * ins.dt_high)[None, None], k, 1)
    true_dtheta = np.repeat((omega * ins.dt_high)[None, None], k, 1)
    true_dvel = np.repeat((force * ins.dt_high)[None, None], k, 1)
    every = int(round(0.1 * filter_rate_hz))
    worst_pos = worst_P = 0.0
    for step in range(1, int(round(seconds * filter_rate_hz)) + 1):
        truth, _ = ins.propagate(truth, true_dtheta, true_dvel)
        nav1, imu = ins.propagate(nav, dtheta, dvel)
        ref1, imu_ref = ins.propagate(nav_ref, dtheta, dvel)
        batched.predict(ins.error_model(nav1, imu), ins.dt)
        native.predict(nav_ref, ref1, imu_ref.omega_b[0])
        if step % every == 0:
            y = truth.mat_eb[0].T @ (target - truth.pos_e[0]) + rng.normal(size=3) * 0.3
            batched.update(_landmark_result(nav1, y[None], target, R_noise))
            native.update_and_reset(ref1, y, target, R_noise)
        ins.correct(nav1, batched.reset_at(nav1))
        nav, nav_ref = nav1, ref1
        T = _T(nav, 0, 15)
        P_xi = np.linalg.solve(T, np.linalg.solve(T, batched.P[0]).T)
        worst_pos = max(worst_pos, np.abs(nav.pos_e[0] - nav_ref.pos_e[0]).max())
        worst_P = max(worst_P, np.abs(P_xi - native.P).max() / np.abs(native.P).max())
    err = nav.pos_e[0] - truth.pos_e[0]  # the filter works: within 3σ of its P, and smaller than the initial 2.7 m
    assert np.all(np.abs(err) < 3.0 * np.sqrt(np.diagonal(batched.P[0])[:3])) and np.linalg.norm(err) < 2.0, err
    return worst_pos, worst_P


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_it_is_the_native_single_run_invariant_ekf(backend):
    """Over 4 s with a body-frame transponder vector every 0.1 s the batched filter (the paper EKF's Φ in δx, mapped
    by T; the retraction and transport at the reset) follows the native ξ-coordinates filter (Van Loan on the
    analytic invariant dynamics). The two discretise the same continuous model differently (mid-cycle Jacobians
    and a third-order series against the exact exponential, bias columns at mid-cycle), so they differ by O(dt²)
    globally: measured 4.7e-6 m and 1.4e-6 of P at 50 Hz, 4.0x less at 100 Hz; halving dt must shrink both by ≥ 3x
    (second order gives 4x), which an error in either filter's equations would not do."""
    pos_50, P_50 = _fly(50.0, backend)
    pos_100, P_100 = _fly(100.0, backend)
    assert pos_50 < 1e-4 and P_50 < 1e-4, (pos_50, P_50)
    assert pos_100 < pos_50 / 3.0 and P_100 < P_50 / 3.0, (pos_50, pos_100, P_50, P_100)


def test_a_non_base_layout_is_a_config_error():
    with pytest.raises(ConfigError, match=r"^estimator iekf: the error state must start with the base blocks"):
        InvariantEKF(ErrorLayout((("omega", 3),)), np.eye(3)[None])
