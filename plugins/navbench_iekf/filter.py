"""A right-invariant EKF on SE₂(3) with additive biases (Barrau and Bonnabel, IEEE TAC 2017; Hartley et al., IJRR
2020, the "imperfect" IEKF with biases outside the group), carried in the paper's error coordinates.

The invariant error. The INS estimate ``X̂ = (R̂, v̂, p̂)`` against the truth ``X`` is ``η = X̂ X⁻¹`` in SE₂(3), and
its logarithm ``ξ = (ξ_R, ξ_v, ξ_p)``::

    exp(ξ_R) = R̂ Rᵀ,    J(ξ_R) ξ_v = v̂ − R̂Rᵀ v,    J(ξ_R) ξ_p = p̂ − R̂Rᵀ p

(``J`` the left Jacobian of SO(3), positions about the e frame's origin); the biases and the aiding sources' extra
states stay additive. ``ξ_R`` is the paper's attitude error ``δλ`` exactly, and to first order

    δp = ξ_p − [p̂×] ξ_R,   δv = ξ_v − [v̂×] ξ_R:    δx = T(x̂) ξ,   T = I + N(x̂)

with ``N`` non-zero only in the (pos, att) and (vel, att) blocks. For the flat-earth strapdown the group part of
``ξ``'s dynamics is exactly linear and the same for every estimate (``ξ̇_p = ξ_v``, ``ξ̇_v = [g×] ξ_R``,
``ξ̇_R = 0`` without biases); the bias columns carry ``R̂``, ``[v̂×]R̂``, ``[p̂×]R̂`` (the adjoint of ``X̂``).
In the paper's coordinates the EKF's ``(vel, att)`` block ``−[R̂ f̂×]`` depends on the estimate instead.

Why the paper's coordinates. Every Kalman step is covariant under a linear change of variables, so a filter that
keeps ``x = T ξ̂`` and ``P = T P_ξ Tᵀ`` (``T`` at the estimate the step linearises at) *is* the IEKF through its
predictions and updates: with the sources' ``H`` (in ``δx``) the IEKF's ``H_ξ = H T``; with the EKF's ``Φ`` over a
cycle its ``Φ_ξ = T(x̂_{k+1})⁻¹ Φ T(x̂_k)``, whose group block is ``e^{A dt}`` with the estimate-free ``A`` above
(``tests/test_iekf.py`` checks both). So this filter reuses the paper EKF's compiled predict and update unchanged,
at the EKF's cost, and every aiding source works with it. What makes it the IEKF is what happens when the estimate
moves, at the reset (:meth:`InvariantEKF.reset_at`):

1. the retraction: the correction is ``X̂⁺ = exp(−ξ̂) X̂`` on the group (biases and extra states additive), handed to
   the INS as the equivalent correction in its coordinates (``δλ = ξ̂_R``, ``δv = v̂ − v̂⁺``, ``δp = p̂ − p̂⁺``);
2. the transport: ``P_ξ`` is what the correction leaves unchanged (the IEKF's reset, no reset Jacobian), so ``P``,
   its image through ``T``, moves with the estimate: ``P ← A P Aᵀ`` with ``A = T(x̂⁺) T(x̂)⁻¹ = I + [δv×]`` in
   (vel, att) and ``[δp×]`` in (pos, att), for the applied correction ``δp, δv``. The paper's EKF keeps ``P``.

The NEES (:meth:`InvariantEKF.nees_at`) judges the filter's own claim: the true error's exact group logarithm ``ξ``,
as ``T ξ`` against ``P``. The recorded 1σ are ``P``'s diagonal: the paper's coordinates, to first order. The origin
of the positions enters the retraction and the NEES only at third order in the errors (the second-order terms are
``½ ξ_R × δp`` in both), so it is not a parameter. ``reset()`` without the state is the EKF's (additive, ``P`` kept):
what the conformance kit's linear-Gaussian check exercises; the navigation loop always calls :meth:`reset_at`.
"""

from __future__ import annotations

import numpy as np

from navbench.errors import ConfigError
from navbench.estimation.ekf import ErrorStateEKF
from navbench.estimation.so3 import cross, left_jacobian_apply, rotate, skew
from navbench.protocols import BASE_ERROR_BLOCKS, NavState


def _iekf_kernels():
    """:mod:`navbench_iekf._kernels`, imported on first use (the numba backend only)."""
    from navbench_iekf import _kernels

    return _kernels


class InvariantEKF(ErrorStateEKF):
    """Right-invariant EKF of ``N`` runs in the paper's error coordinates (module docstring): the paper EKF's predict
    and update, the group retraction and the covariance's transport at :meth:`reset_at`, the NEES of the group error
    at :meth:`nees_at`. Parameters as :class:`ErrorStateEKF` (``backend``, ``pd_check_every``, ``chunk_runs``). The
    error state must start with the INS base blocks (:data:`navbench.protocols.BASE_ERROR_BLOCKS`)."""

    def __init__(self, layout, P0, n_runs: int | None = None, *, pd_check_every: int = 50, chunk_runs: int = 128,
                 backend: str | None = None):
        base = tuple(name for name, _ in BASE_ERROR_BLOCKS)
        if layout.names[:len(base)] != base:
            raise ConfigError(f"estimator iekf: the error state must start with the base blocks {base}; "
                              f"got {layout.names}")
        super().__init__(layout, P0, n_runs, pd_check_every=pd_check_every, chunk_runs=chunk_runs, backend=backend)
        self._pos, self._vel, self._att = (layout.slice(name) for name in ("pos", "vel", "att"))

    def reset_at(self, nav: NavState) -> dict[str, np.ndarray]:
        """The correction of ``nav`` (the INS estimate the step's residuals were linearised at, N runs; not modified)
        by the group retraction ``X̂⁺ = exp(−ξ̂) X̂``, in the propagator's coordinates ``{block: (N, size)}``; ``x ← 0``
        and ``P`` transported with the estimate (module docstring). Diverged runs: a zero correction, ``P`` kept."""
        dx = self.reset()  # the additive estimate T ξ̂; zero for diverged runs
        if self._P_g is not None:  # numba backend: the same formulas compiled, on the kernels' layout of P
            kernels = _iekf_kernels()
            f64 = np.ascontiguousarray
            d_vel, d_pos = np.empty((self.n_runs, 3)), np.empty((self.n_runs, 3))
            kernels.retract(f64(nav.pos_e, float), f64(nav.vel_e, float), f64(dx["att"]), f64(dx["vel"]),
                            f64(dx["pos"]), self.diverged, d_vel, d_pos)
            kernels.transport_groups(self._kernel_P(), d_pos, d_vel, self.diverged, self._pos.start,
                                     self._vel.start, self._att.start)
            return dict(dx, vel=d_vel, pos=d_pos)
        att = dx["att"]
        xi_vel = dx["vel"] + cross(nav.vel_e, att)  # ξ̂ = T⁻¹ x: ξ_v = δv + [v̂×] ξ_R
        xi_pos = dx["pos"] + cross(nav.pos_e, att)
        # exp(−ξ̂) X̂, with exp(−ξ̂) = (exp(−ξ_R), −J(−ξ_R) ξ_v, −J(−ξ_R) ξ_p)
        vel_new = rotate(-att, nav.vel_e) - left_jacobian_apply(-att, xi_vel)
        pos_new = rotate(-att, nav.pos_e) - left_jacobian_apply(-att, xi_pos)
        dx = dict(dx, vel=nav.vel_e - vel_new, pos=nav.pos_e - pos_new)
        if not self.diverged.all():
            self._transport(~self.diverged, dx["pos"], dx["vel"])
        return dx

    def _transport(self, runs: np.ndarray, d_pos: np.ndarray, d_vel: np.ndarray) -> None:
        """``P ← A P Aᵀ`` for the runs ``runs`` (N,) bool, ``A = I + [δp×]`` in (pos, att), ``[δv×]`` in (vel, att)
        (``d_pos, d_vel`` (N, 3)): the rows first (``A P``; the att rows are unchanged), then the columns of the
        result. Frozen runs are left alone (their P may hold the NaN that froze them)."""
        P_all = self.P  # the filter's array: writes into it take effect (both backends)
        every = runs.all()
        P = P_all if every else P_all[runs]
        att, pos, vel = self._att, self._pos, self._vel
        cross_pos, cross_vel = skew(d_pos if every else d_pos[runs]), skew(d_vel if every else d_vel[runs])
        rows = P[:, att, :].copy()
        P[:, pos, :] += cross_pos @ rows
        P[:, vel, :] += cross_vel @ rows
        cols = P[:, :, att].copy()
        P[:, :, pos] += cols @ np.swapaxes(cross_pos, 1, 2)
        P[:, :, vel] += cols @ np.swapaxes(cross_vel, 1, 2)
        if not every:
            P_all[runs] = P

    def invariant_error(self, nav: NavState, dx: np.ndarray) -> np.ndarray:
        """A true error ``dx (N, n)`` (estimate − truth, the propagator's coordinates, layout order) of the estimate
        ``nav`` as this filter's ``P`` describes it: the group logarithm ``ξ`` of ``X̂X⁻¹`` exactly, mapped by ``T``
        (``T ξ``; equal to ``dx`` to first order)."""
        dx = np.asarray(dx, float)
        att = dx[:, self._att]
        out = dx.copy()
        for block, est in ((self._vel, nav.vel_e), (self._pos, nav.pos_e)):
            eta = est - rotate(att, est - dx[:, block])  # v̂ − R̂Rᵀ v (likewise p), R̂Rᵀ = exp(δλ)
            out[:, block] = left_jacobian_apply(att, eta, inverse=True) - cross(est, att)  # T ξ: ξ_v − [v̂×] ξ_R
        return out

    def nees_at(self, nav: NavState, dx: np.ndarray) -> np.ndarray:
        """The NEES of a true error ``dx (N, n)`` of the estimate ``nav`` in this filter's own error: the group
        error :meth:`invariant_error` against ``P`` (N,); NaN for diverged runs."""
        return self.nees(self.invariant_error(nav, dx))


__all__ = ["InvariantEKF"]
