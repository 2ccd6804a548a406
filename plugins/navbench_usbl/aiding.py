"""Tightly-coupled inverted-USBL aiding ``usbl_tight`` (paper §III-A, eq. 8 and the line after it).

Each receiver ``i`` at ``b_i`` (body frame, relative to the IMU) sees the transponder ``s`` (earth frame) along
``ρ_i = s − p − R b_i``. With ``p = p̂ − δp`` and ``R = R̃ᵀ(δλ) R̂ ≈ (I − [δλ×]) R̂``,

    ρ_i ≈ s − p̂ + δp − R̂ b_i − [R̂ b_i ×] δλ,

so the range ``r_i = |ρ_i|`` linearises about ``ρ̂_i = s − p̂ − R̂ b_i`` with the unit vector ``u_i = ρ̂_i / r̂_i`` as

    r_i − r̂_i ≈ u_iᵀ δp − u_iᵀ [R̂ b_i ×] δλ.

The residual is ``z = measured − predicted`` for the four ranges and the six range differences of arrival
``rdoa_ij = r_i − r_j`` (pairs of :func:`navbench_usbl.geometry.receiver_pairs`), whose Jacobian rows are the
differences of the range rows. The measurement covariance is the one the ``usbl`` sensor generates its noise with
(``measurement_covariance()``), so the filter's R is consistent with the data by construction.

``measurements = "ranges"`` uses the four ranges alone (a reading of the paper's "ranges and range differences" where
the differences are not fused; one of the open choices the calibration sweep tries, ``docs/decisions.md``). The
default ``"ranges+rdoa"`` is the paper's.

Optional chi-square innovation gating (off by default): a run whose NIS exceeds the ``gate_probability`` quantile is
skipped at that fix (the filter counts rejections per source and run). The sample lookup, the invalid runs' masking
and the gate are :class:`navbench.aiding.SampledAidingSource`'s; this module holds the measurement model.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from navbench.aiding import SampledAidingSource
from navbench.errors import ConfigError
from navbench.protocols import RunSetup, StepContext
from navbench_usbl import geometry

#: The residual sets ``usbl_tight`` can fuse: the paper's ranges and RDOAs, or the ranges alone.
MEASUREMENTS = ("ranges+rdoa", "ranges")


class UsblTightAiding(SampledAidingSource):
    """Tightly-coupled USBL ranges + RDOA to one transponder (residuals of 10 rows at each 1 Hz fix)."""

    def __init__(self, setup: RunSetup, sensor: str = "usbl", gate_probability: float | None = None,
                 measurements: str = "ranges+rdoa", name: str = "usbl_tight"):
        if measurements not in MEASUREMENTS:
            raise ConfigError(f"aiding.usbl_tight.measurements = {measurements!r}: expected one of "
                              f"{', '.join(repr(m) for m in MEASUREMENTS)}")
        usbl = geometry.require_usbl(setup.sensor(sensor, needed_by="aiding usbl_tight"), sensor, "usbl_tight",
                                     ("transponder_e", "receivers_b", "measurement_covariance", "noise_model"))
        self.transponder_e = usbl.transponder_e
        self.receivers_b = usbl.receivers_b
        self.R = np.asarray(usbl.measurement_covariance(), dtype=float)
        if np.linalg.matrix_rank(self.R) < self.R.shape[0]:
            raise ConfigError(f"sensors.{sensor}.noise_model = {usbl.noise_model!r}: gives a singular covariance; "
                              "aiding usbl_tight supports noise_model = 'independent'")
        # rows of [ranges; rdoa] = D_full @ ranges
        self.rows = np.vstack([np.eye(len(self.receivers_b)), geometry.difference_matrix(len(self.receivers_b))])
        # The fused rows of [ranges; rdoa]: all of them, or the ranges alone.
        self.keep = np.arange(self.rows.shape[0] if measurements == "ranges+rdoa" else len(self.receivers_b))
        self.rows, self.R = self.rows[self.keep], self.R[np.ix_(self.keep, self.keep)]
        super().__init__(sensor, name, n_rows=len(self.keep), gate_probability=gate_probability)

    def measurement(self, ctx: StepContext, values: Mapping[str, np.ndarray]) -> tuple:
        """``z`` (N, m) m: the fused rows of [ranges; rdoa] measured − predicted; ``H`` {"pos", "att"}; ``R``."""
        nav = ctx.nav
        ranges = geometry.ranges(self.transponder_e, nav.pos_e, nav.mat_eb, self.receivers_b)
        h_pos, h_att = geometry.range_jacobians(self.transponder_e, nav.pos_e, nav.mat_eb, self.receivers_b)
        measured = np.concatenate([values["range_m"], values["rdoa_m"]], axis=1)[:, self.keep]
        z = measured - ranges @ self.rows.T
        return z, {"pos": self.rows @ h_pos, "att": self.rows @ h_att}, self.R
