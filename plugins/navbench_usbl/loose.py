"""Loosely-coupled USBL aiding ``usbl_loose``: a position fix from range and bearing (baseline for ``usbl_tight``).

At each valid USBL sample the source turns the sensor's range and bearing into a position of the vehicle (the IMU
point) in ``e``, the way a USBL box hands a fix to an INS, and feeds the filter ``z = p_fix − p̂``.

Fix. The bearing ``[el, az]`` is the transponder direction from the receivers' centroid ``c_b`` in ``b``
(:mod:`navbench_usbl.geometry`), ``u_b = [cos el cos az, cos el sin az, −sin el]``. The range that goes with it is
the centroid's, recovered *exactly* from the four receiver ranges, ``r = √(mean r_i² − mean |b_i − c_b|²)``
(:func:`~navbench_usbl.geometry.centroid_range`; the plain mean of the ranges would be ~1e-4 m long at 200 m).
With the a-priori attitude ``R̂``,

    p_fix = s − R̂ (r u_b + c_b).

Residual and Jacobian. ``δp = p̂ − p``, ``R̂ = R̃(δλ) R ≈ (I + [δλ×]) R``, so
``p_fix ≈ p + [(R̂ m_b)×] δλ + v`` with ``m_b = r u_b + c_b = R̂ᵀ(s − p_fix)``, and

    z = p_fix − p̂ ≈ −δp + [(s − p_fix)×] δλ + v.

``attitude_jacobian = false`` (default, the classical loosely-coupled baseline): ``H = {"pos": −I}``. The fix is
treated as a position measurement and the attitude used to rotate it as known; its error ``[(s − p_fix)×] δλ``
(≈ 200 m × δλ: 0.5 m for 0.15 deg of yaw error) correlates with the filter's attitude error and is *neglected*, not
inflated into R. The source declares this in :attr:`UsblLooseAiding.neglected_blocks` so that the conformance kit
checks every other block and that ``att`` is really absent. ``attitude_jacobian = true`` adds the exact attitude
block ``H_att = [(s − p_fix)×]``; the fix then carries the same information as a tight range-plus-bearing update.

Covariance (first order, per run, in ``e``): ``R = R̂ J Σ Jᵀ R̂ᵀ`` with ``J = ∂(r u_b)/∂(r, el, az)`` at the
measured values (:func:`~navbench_usbl.geometry.spherical_jacobian`) and ``Σ = blockdiag(σ_r², Σ_bearing)``. ``σ_r²``
is propagated from the sensor's own range covariance ``C`` (``measurement_covariance()``, any ``noise_model``):
``σ_r² = wᵀ C w``, ``w_i = ∂r/∂r_i = r_i / (M r)`` ≈ 1/M, i.e. 0.3 m / 2 = 0.15 m for four independent ranges. The
bearing noise is independent of the range noise (its own stream). The residual is a position difference, so the
azimuth's wrap at ±π never enters it (``u_b`` is periodic in ``az``).

Optional chi-square innovation gating (off by default), as in ``usbl_tight``. The sample lookup, the invalid runs'
masking (``z = 0``, ``H = 0``, ``R = I``) and the gate are :class:`navbench.aiding.SampledAidingSource`'s.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from navbench.aiding import SampledAidingSource
from navbench.errors import ConfigError
from navbench.estimation import so3
from navbench.protocols import RunSetup, StepContext
from navbench_usbl import geometry


class UsblLooseAiding(SampledAidingSource):
    """Loosely-coupled USBL: a position fix from range + elevation/azimuth (3 residual rows at each 1 Hz fix)."""

    def __init__(self, setup: RunSetup, sensor: str = "usbl", attitude_jacobian: bool = False,
                 gate_probability: float | None = None, name: str = "usbl_loose"):
        if not isinstance(attitude_jacobian, bool):
            raise ConfigError(f"aiding.usbl_loose.attitude_jacobian = {attitude_jacobian!r}: must be true or false")
        super().__init__(sensor, name, n_rows=3, gate_probability=gate_probability)
        usbl = geometry.require_usbl(setup.sensor(sensor, needed_by="aiding usbl_loose"), sensor, "usbl_loose",
                                     ("transponder_e", "receivers_b", "array_center_b", "measurement_covariance",
                                      "bearing_covariance"))
        self.attitude_jacobian = attitude_jacobian
        #: Blocks ``z`` depends on that ``H`` omits on purpose (the classical LC's attitude; read by navbench.testing).
        self.neglected_blocks: tuple[str, ...] = () if attitude_jacobian else ("att",)
        self.transponder_e = np.asarray(usbl.transponder_e, dtype=float)
        self.receivers_b = np.asarray(usbl.receivers_b, dtype=float)
        self.center_b = np.asarray(usbl.array_center_b, dtype=float)
        m = self.receivers_b.shape[0]
        self.range_cov = np.asarray(usbl.measurement_covariance(), dtype=float)[:m, :m]  # (M, M) m²
        self.bearing_cov = np.asarray(usbl.bearing_covariance(), dtype=float)  # (2, 2) rad²

    def fix(self, ranges_m: np.ndarray, bearing_rad: np.ndarray, mat_eb: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position fix and its covariance from one sample of ``N`` runs.

        ranges_m (N, M) m · bearing_rad (N, 2) rad · mat_eb (N, 3, 3) the attitude used to rotate the fix.
        Returns ``(pos_fix_e (N, 3) m, cov_e (N, 3, 3) m², to_transponder_e (N, 3) m = s − p_fix)``; NaN rows where
        the sample is NaN.
        """
        m = ranges_m.shape[-1]
        range_m = geometry.centroid_range(ranges_m, self.receivers_b)  # (N,)
        to_transponder_b = range_m[:, None] * geometry.bearing_direction(bearing_rad) + self.center_b  # m_b
        to_transponder_e = np.einsum("nij,nj->ni", mat_eb, to_transponder_b)
        pos_fix_e = self.transponder_e - to_transponder_e

        weights = ranges_m / (m * range_m[:, None])  # ∂r/∂r_i (N, M)
        range_var = np.einsum("ni,ij,nj->n", weights, self.range_cov, weights)
        sigma = np.zeros((range_m.shape[0], 3, 3))
        sigma[:, 0, 0] = range_var
        sigma[:, 1:, 1:] = self.bearing_cov
        jac_e = mat_eb @ geometry.spherical_jacobian(range_m, bearing_rad)  # R̂ J (N, 3, 3)
        cov_e = jac_e @ sigma @ np.swapaxes(jac_e, 1, 2)
        return pos_fix_e, 0.5 * (cov_e + np.swapaxes(cov_e, 1, 2)), to_transponder_e

    def measurement(self, ctx: StepContext, values: Mapping[str, np.ndarray]) -> tuple:
        """``z = p_fix − p̂`` (N, 3) m, ``H`` {"pos": −I[, "att": [(s − p_fix)×]]}, ``R`` the fix's (N, 3, 3) m²."""
        nav = ctx.nav
        pos_fix_e, cov_e, to_transponder_e = self.fix(values["range_m"], values["bearing_rad"], nav.mat_eb)
        H = {"pos": -np.eye(3)}
        if self.attitude_jacobian:
            H["att"] = so3.skew(to_transponder_e)
        return pos_fix_e - nav.pos_e, H, cov_e


__all__ = ["UsblLooseAiding"]
