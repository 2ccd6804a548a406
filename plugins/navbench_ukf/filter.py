"""An error-state unscented filter: the INS error's prediction through the nonlinear strapdown error dynamics.

The paper's EKF propagates the error covariance with the first-order model of eq. (3), which drops the products of
errors (the attitude error times the 12 mg accelerometer bias, the quadratic attitude terms): the terms behind the
unaided filter's NEES excess over 30–50 s (``docs/results-morgado2014.md``). This filter predicts with sigma points
instead (van der Merwe's scaled set, ``2n + 1`` points of the error state): every point's base blocks go through
the INS itself (the propagator's ``propagate_errors``: the point's true-state hypothesis ``x̂ ⊖ δx`` and the estimate
integrated with the same raw increments, and the error between them), the extra blocks of the stateful sources
through their own linear rows (the same discrete transition ``Φ`` as the EKF's), and the process noise is added as
the EKF's ``Qd``::

    χ_i = x ± √((n + λ) P) columns,   Y_i = f(χ_i),   x⁻ = Σ Wm_i Y_i,   P⁻ = Σ Wc_i (Y_i − x⁻)(Y_i − x⁻)ᵀ + Qd

The update, the reset, the NEES and the divergence screens are the paper EKF's (:class:`ErrorStateEKF`, which this
class extends): the measurement models are the sources' linear ones, so the correlated update with M (the VD's
Remark 1) is unchanged, and the predicted mean ``x⁻`` (no longer zero: the second-order drift of the error) enters
it and is fed back like any estimate. On a linear model every sigma-point filter is the Kalman filter: the kit's
``check_estimator`` holds this one to the EKF there, and the prediction to filterpy's ``UnscentedKalmanFilter``
with the same points on a nonlinear one (``tests/test_ukf.py``).
"""

from __future__ import annotations

import numpy as np

from navbench.errors import ConfigError
from navbench.estimation.ekf import ErrorStateEKF, UpdateStats, discretize_taylor, merge_models, model_to_dense
from navbench.protocols import BASE_ERROR_BLOCKS, ErrorModel, PropagationStep

#: The planner's cost factor of the UKF with the sigma update (:attr:`UnscentedErrorStateFilter.relative_step_cost`).
SIGMA_UPDATE_STEP_COST = 9.0


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[float, np.ndarray, np.ndarray]:
    """``(n + λ, Wm, Wc)`` of van der Merwe's scaled sigma points (2n + 1 weights each), as filterpy's
    ``MerweScaledSigmaPoints``: ``λ = α²(n + κ) − n``, ``Wm_0 = λ/(n + λ)``, ``Wc_0 = Wm_0 + 1 − α² + β``, the others
    ``1 / (2(n + λ))``."""
    lam = alpha**2 * (n + kappa) - n
    c = n + lam
    wm = np.full(2 * n + 1, 0.5 / c)
    wc = wm.copy()
    wm[0] = lam / c
    wc[0] = lam / c + (1.0 - alpha**2 + beta)
    return c, wm, wc


class UnscentedErrorStateFilter(ErrorStateEKF):
    """Error-state unscented filter of ``N`` runs: the sigma-point prediction above, the paper EKF's update.

    alpha, beta, kappa: the scaled sigma points' parameters (default 1, 2, 0: the points at ±√n σ, a zero-weight
    centre for the mean and weight 2 for the covariance, the Gaussian-optimal β). update: ``"linear"`` (the paper
    EKF's update with the sources' H, the default) or ``"sigma"``: where a residual carries its measurement model
    (:attr:`navbench.protocols.AidingResult.measure`) and no cross-covariance, the unscented update on sigma points
    of the error (:meth:`_sigma_update`), the linear one elsewhere. Other parameters as :class:`ErrorStateEKF`
    (``backend`` is the linear update's; the prediction and the sigma update are numpy).
    """

    #: Cost per run-step against the paper's EKF, for the matrix planner (``benchmarks/estimators.md``, 300-run
    #: cells of the paper's mission: 9.3x without the VD source, 4.5x with it; their geometric mean ~6.5). With
    #: ``update = "sigma"`` the instance declares :data:`SIGMA_UPDATE_STEP_COST` instead (12.8x and 6.7x: ~9.3).
    relative_step_cost = 6.0

    def __init__(self, layout, P0, n_runs: int | None = None, *, alpha: float = 1.0, beta: float = 2.0,
                 kappa: float = 0.0, update: str = "linear", pd_check_every: int = 50, chunk_runs: int = 128,
                 backend: str | None = None):
        n = layout.size
        if update not in ("linear", "sigma"):
            raise ConfigError(f"estimator ukf: update = {update!r}: expected 'linear' or 'sigma'")
        if not (isinstance(alpha, (int, float)) and 0.0 < alpha <= 1.0):
            raise ConfigError(f"estimator ukf: alpha = {alpha!r}: expected 0 < alpha <= 1")
        if not (isinstance(kappa, (int, float)) and n + kappa > 0):
            raise ConfigError(f"estimator ukf: kappa = {kappa!r}: expected kappa > -{n} (the state has {n} entries)")
        if not (isinstance(beta, (int, float)) and beta >= 0.0):
            raise ConfigError(f"estimator ukf: beta = {beta!r}: expected beta >= 0")
        super().__init__(layout, P0, n_runs, pd_check_every=pd_check_every, chunk_runs=chunk_runs, backend=backend)
        self.alpha, self.beta, self.kappa = float(alpha), float(beta), float(kappa)
        self.update_mode = update
        if update == "sigma":
            self.relative_step_cost = SIGMA_UPDATE_STEP_COST
        self._scale, self.wm, self.wc = merwe_weights(n, self.alpha, self.beta, self.kappa)
        names = layout.names
        base = tuple(name for name, _ in BASE_ERROR_BLOCKS)
        if names[:len(base)] != base:
            raise ConfigError(f"estimator ukf: the error state must start with the base blocks {base}; got {names}")
        self._base = sum(size for _, size in BASE_ERROR_BLOCKS)

    def update(self, result):
        if self.update_mode == "sigma" and getattr(result, "measure", None) is not None and not result.cross_cov:
            return self._sigma_update(result)
        return super().update(result)

    def _sigma_update(self, result):
        """The unscented update of one residual: sigma points ``χ_i`` of the error about ``x``, the residual each
        would give, ``z_i = measure(χ_i)`` (the measurement model at the state ``x̂ ⊖ χ_i``), and, with ``z̄ = Σ Wm z_i``
        (the innovation: the measured minus the predicted measurement), ``P_zz = Σ Wc (z_i − z̄)(z_i − z̄)ᵀ + R``,
        ``P_xz = −Σ Wc (χ_i − x)(z_i − z̄)ᵀ`` (the predicted measurement is ``y − z_i``), ``K = P_xz P_zz⁻¹``,
        ``x ← x + K z̄``, ``P ← P − K P_zz Kᵀ``. On a linear model ``z_i = z − H χ_i``: the Kalman update. The
        result's chi-square gate applies to this NIS; a run whose samples give a non-finite residual is left as it
        was (not applied), one whose P_zz is not positive definite or whose result is non-finite or has a
        non-positive variance is flagged diverged and left as it was."""
        n_runs, m = np.shape(result.z)
        P, x = self._read_P(), self.x
        live = ~self.diverged & np.asarray(result.valid, bool)
        offsets, pd = _sigma_offsets(self._scale, P, live)
        points = x[:, None, :] + offsets
        blocks = {name: points[:, :, self.layout.slice(name)] for name, _ in BASE_ERROR_BLOCKS}
        R = np.broadcast_to(result.R, (n_runs, m, m))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            Z = np.asarray(result.measure(blocks), float)  # (N, S, m)
            z_bar = self.wm @ Z
            dz = Z - z_bar[:, None, :]
            Pzz = np.swapaxes(dz * self.wc[:, None], 1, 2) @ dz + R
            Pzz = 0.5 * (Pzz + np.swapaxes(Pzz, 1, 2))
            Pxz = -(np.swapaxes(offsets * self.wc[:, None], 1, 2) @ dz)  # χ_i − x = the offsets
            finite = np.isfinite(Z).reshape(n_runs, -1).all(axis=1)
            ok = live & pd & finite
            Pzz_safe = np.where(ok[:, None, None], Pzz, np.eye(m))
            try:
                L = np.linalg.cholesky(Pzz_safe)
                spd = np.ones(n_runs, bool)
            except np.linalg.LinAlgError:
                L, spd = _cholesky_runs(Pzz_safe)
            ok &= spd
            w = np.linalg.solve(L, np.where(ok[:, None], z_bar, 0.0)[..., None])[..., 0]
            nis = np.where(ok, np.einsum("ni,ni->n", w, w), np.nan)
            gated = ok & np.isfinite(result.gate) & (nis > result.gate)
            ok &= ~gated
            K = np.swapaxes(np.linalg.solve(Pzz_safe, np.swapaxes(Pxz, 1, 2)), 1, 2)  # Pxz Pzz⁻¹
            x_new = x + np.einsum("nij,nj->ni", K, z_bar)
            P_new = P - K @ Pzz_safe @ np.swapaxes(K, 1, 2)
            P_new = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
            ok &= np.isfinite(x_new).all(axis=1) & np.isfinite(P_new).reshape(n_runs, -1).all(axis=1)
            ok &= (np.diagonal(P_new, axis1=1, axis2=2) > 0).all(axis=1)
        failed = live & pd & finite & spd & ~gated & ~ok
        self.diverged |= failed
        self.P = np.where(ok[:, None, None], P_new, P)
        self.x[...] = np.where(ok[:, None], x_new, x)
        return UpdateStats(innovation=z_bar, S=Pzz, nis=np.where(ok, nis, np.nan), applied=ok, gated=gated)

    def predict_nonlinear(self, model, dt: float, step: PropagationStep) -> None:
        """The sigma-point prediction over ``dt`` s from the INS step ``step`` (see the module docstring)."""
        propagate_errors = getattr(step.propagator, "propagate_errors", None)
        if propagate_errors is None:
            raise ConfigError(f"estimator ukf needs a propagator with propagate_errors; "
                              f"{type(step.propagator).__name__} has none")
        merged = model if isinstance(model, ErrorModel) else merge_models(model)
        n_runs, n, nb = self.n_runs, self.layout.size, self._base
        F, Qc = model_to_dense(merged, self.layout, n_runs)
        Phi, Qd = discretize_taylor(F, Qc, dt)
        P, x = self._read_P(), self.x
        live = ~self.diverged
        with np.errstate(invalid="ignore", over="ignore"):
            offsets, pd = _sigma_offsets(self._scale, P, live)
            points = x[:, None, :] + offsets
            blocks = {name: points[:, :, self.layout.slice(name)] for name, _ in BASE_ERROR_BLOCKS}
            moved = propagate_errors(step.nav, step.dtheta_b, step.dvel_b, blocks)
            Y = np.empty_like(points)
            for name, _ in BASE_ERROR_BLOCKS:
                Y[:, :, self.layout.slice(name)] = moved[name]
            if n > nb:  # the stateful sources' extra blocks: their own linear rows of Φ
                Y[:, :, nb:] = points @ np.swapaxes(Phi[:, nb:, :], 1, 2)
            mean = self.wm @ Y  # (N, n): Σ Wm_s Y_s
            dev = Y - mean[:, None, :]
            P_new = np.swapaxes(dev * self.wc[:, None], 1, 2) @ dev + Qd  # Σ Wc_s dev_s dev_sᵀ, one batched product
            P_new = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
            ok = live & pd & np.isfinite(mean).all(axis=1) & np.isfinite(P_new).reshape(n_runs, -1).all(axis=1)
            ok &= (np.diagonal(P_new, axis1=1, axis2=2) > 0).all(axis=1)
        self.diverged |= live & ~ok
        P_keep = np.where(ok[:, None, None], P_new, P)
        x_keep = np.where(ok[:, None], mean, x)
        self.P = P_keep
        self.x[...] = x_keep
        self._n_predicts += 1
        if self.pd_check_every and self._n_predicts % self.pd_check_every == 0:
            self._check_pd()


def _sigma_offsets(scale: float, P: np.ndarray, live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points' offsets ``(N, 2n + 1, n)`` (0, the columns of √(scale·P), their negatives) and which runs' P was
    positive definite (the others get the identity's, and are not to be used)."""
    n = P.shape[1]
    scaled = scale * np.where(live[:, None, None], P, np.eye(n))
    try:
        root, pd = np.linalg.cholesky(scaled), np.ones(len(P), bool)
    except np.linalg.LinAlgError:
        root, pd = _cholesky_runs(scaled)
    cols = np.swapaxes(root, 1, 2)
    return np.concatenate([np.zeros((len(P), 1, n)), cols, -cols], axis=1), pd


def _cholesky_runs(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-run Cholesky of ``A (N, n, n)``: the factor (identity where a run's A is not positive definite) and which
    runs were."""
    out = np.empty_like(A)
    pd = np.ones(A.shape[0], bool)
    for r in range(A.shape[0]):
        try:
            out[r] = np.linalg.cholesky(A[r])
        except np.linalg.LinAlgError:
            out[r] = np.eye(A.shape[1])
            pd[r] = False
    return out, pd


__all__ = ["SIGMA_UPDATE_STEP_COST", "UnscentedErrorStateFilter", "merwe_weights"]
