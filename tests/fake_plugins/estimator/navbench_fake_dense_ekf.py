"""A test plugin that adds an estimator without touching the core: a dense, textbook error-state EKF.

It is what a plugin author would write first: one ``(N, n, n)`` covariance, the model and the residual made dense
with navbench's public helpers (``model_to_dense``, ``jacobian_to_dense``, ``cross_cov_to_dense``), the prediction
by the same third-order series as the paper's filter (``discretize_taylor``, or ``discretization = "van_loan"``:
the exact one), and the correlated update of Simon (2006) §7.1 (``update_correlated_dense``). No block sparsity, no
lanes, no chunks: a reference next to the core's EKF, and the fourth estimator of the estimator-kind tests.
"""

from __future__ import annotations

import numpy as np

from navbench import hookimpl
from navbench.estimation.ekf import (
    cross_cov_to_dense,
    discretize_taylor,
    jacobian_to_dense,
    merge_models,
    model_to_dense,
    predict_dense,
    update_correlated_dense,
    van_loan,
)
from navbench.protocols import ErrorModel


class DenseEKF:
    """Dense error-state EKF of ``N`` runs (numpy, one array per quantity); direct feedback."""

    def __init__(self, layout, P0, *, discretization: str = "taylor"):
        if discretization not in ("taylor", "van_loan"):
            raise ValueError(f"discretization = {discretization!r}: expected 'taylor' or 'van_loan'")
        self.layout = layout
        self.discretization = discretization
        P0 = np.asarray(P0, float)
        self.P = np.array(P0 if P0.ndim == 3 else P0[None], float)
        n_runs = self.P.shape[0]
        self.x = np.zeros((n_runs, layout.size))
        self.diverged = ~np.isfinite(self.P).reshape(n_runs, -1).all(axis=1)

    def _keep(self, x, P) -> None:
        """Take the new (x, P) of the runs that stay finite; flag the others diverged and leave them as they were."""
        n_runs = len(self.x)
        ok = ~self.diverged & np.isfinite(P).reshape(n_runs, -1).all(axis=1) & np.isfinite(x).all(axis=1)
        self.diverged |= ~ok
        self.x[ok], self.P[ok] = x[ok], P[ok]

    def predict(self, model, dt: float) -> None:
        model = model if isinstance(model, ErrorModel) else merge_models(model)
        F, Qc = model_to_dense(model, self.layout, len(self.x))
        discretize = discretize_taylor if self.discretization == "taylor" else van_loan
        with np.errstate(invalid="ignore", over="ignore"):
            Phi, Qd = discretize(F, Qc, dt)
            self._keep(*predict_dense(self.x, self.P, Phi, Qd))

    def update(self, result):
        n_runs, m = np.shape(result.z)
        H = jacobian_to_dense(result.H, self.layout, m, n_runs)
        M = cross_cov_to_dense(result.cross_cov, self.layout, m, n_runs) if result.cross_cov else None
        R = np.broadcast_to(result.R, (n_runs, m, m))
        active = np.asarray(result.valid, bool) & ~self.diverged
        with np.errstate(invalid="ignore", over="ignore"):
            x, P, stats = update_correlated_dense(self.x, self.P, result.z, H, R, M, valid=active)
            if np.isfinite(result.gate):  # chi-square gate: the runs above it are not updated
                keep = ~(stats.nis > result.gate)
                x, P, stats = update_correlated_dense(self.x, self.P, result.z, H, R, M, valid=active & keep)
                stats = type(stats)(stats.innovation, stats.S, stats.nis, stats.applied, active & ~keep)
            self._keep(np.where(stats.applied[:, None], x, self.x), np.where(stats.applied[:, None, None], P, self.P))
        return stats

    def reset(self) -> dict[str, np.ndarray]:
        dx = np.where(self.diverged[:, None], 0.0, self.x)
        self.x[~self.diverged] = 0.0
        return {name: dx[:, self.layout.slice(name)] for name in self.layout.names}

    def nees(self, dx: np.ndarray) -> np.ndarray:
        out = np.full(len(dx), np.nan)
        ok = ~self.diverged
        out[ok] = np.einsum("ni,ni->n", dx[ok], np.linalg.solve(self.P[ok], dx[ok][..., None])[..., 0])
        return out

    def variances(self) -> np.ndarray:
        return np.diagonal(self.P, axis1=1, axis2=2).copy()


@hookimpl
def navbench_register(registry):
    registry.add_estimator("dense_ekf", DenseEKF, description="a dense textbook error-state EKF (test plugin)")
