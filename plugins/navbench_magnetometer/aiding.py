"""Magnetometer vector aiding ``magnetometer`` (paper §III-B, eq. 9 and the line after it).

The magnetometer reads ``m_b = Rᵀ m_e + n_m``. The residual compares the reading rotated by the a-priori attitude with
the known field, ``z = R̂ m_b − m_e = (R̂Rᵀ − I) m_e + R̂ n_m ≈ [δλ×] m_e + R̂ n_m = −[m_e×] δλ + R̂ n_m``, so
``H_att = −[m_e×]`` and, for isotropic noise σ², ``R = R̂ σ² I R̂ᵀ = σ² I``.

Residuals are formed in nanotesla: the field is ~4·10⁴ nT and the noise 6 nT, which keeps S well scaled next to
the other sources (scaling z, H and R together changes neither the update nor the NIS). The sample lookup and the
invalid runs' masking are :class:`navbench.aiding.SampledAidingSource`'s.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from navbench.aiding import SampledAidingSource
from navbench.estimation import so3
from navbench.protocols import RunSetup, StepContext

TESLA_TO_NT = 1e9
_F64 = np.dtype(np.float64)


def _compiled_residual():
    """:func:`navbench_magnetometer._kernels.residual`, or None without numba (then einsum: the same bits on the
    development machine, to rounding wherever einsum sums in another order; the kernel's docstring)."""
    try:
        from navbench_magnetometer._kernels import residual
    except ImportError:
        return None
    return residual


class MagnetometerAiding(SampledAidingSource):
    """Earth-field vector observation: 3 residual rows on the attitude error at every magnetometer sample."""

    #: A sample at every filter step, so subclasses have read ``super().residual(ctx)`` without a ``None`` check:
    #: a sample with no valid run still gives a result (all runs invalid).
    none_when_all_invalid = False

    def __init__(self, setup: RunSetup, sensor: str = "magnetometer", name: str = "magnetometer"):
        super().__init__(sensor, name, n_rows=3)
        mag = setup.sensor(sensor, needed_by="aiding magnetometer")
        self.field_e_nt = np.asarray(mag.field_e_t, dtype=float) * TESLA_TO_NT
        sigma_nt = float(mag.noise_sd_t) * TESLA_TO_NT
        self.R = sigma_nt**2 * np.eye(3)
        self.H_att = -so3.skew(self.field_e_nt)
        # Read-only constants: SampledAidingSource checks and broadcasts them once, not at every step.
        self.R.setflags(write=False)
        self.H_att.setflags(write=False)
        self._kernel = _compiled_residual()

    def measurement(self, ctx: StepContext, values: Mapping[str, np.ndarray]) -> tuple:
        """``z = R̂ m_b − m_e`` (N, 3) nT, ``H`` {"att": −[m_e×]}, ``R = σ² I`` nT²."""
        mat_eb, mag_b = ctx.nav.mat_eb, values["mag_b"]
        if (self._kernel is not None and type(mag_b) is np.ndarray and type(mat_eb) is np.ndarray
                and mag_b.dtype is _F64 and mat_eb.dtype is _F64 and mag_b.ndim == 2 and mag_b.shape[1] == 3
                and mat_eb.shape == (mag_b.shape[0], 3, 3)):  # (the kernel does not check bounds)
            z = np.empty((mag_b.shape[0], 3))
            # The numpy line below in one call, in the order einsum summed it here (the kernel's docstring).
            self._kernel(mat_eb, mag_b, TESLA_TO_NT, self.field_e_nt, z)
        else:
            z = np.einsum("nij,nj->ni", mat_eb, mag_b * TESLA_TO_NT) - self.field_e_nt
        return z, {"att": self.H_att}, self.R

    def residual_at(self, ctx: StepContext, values: Mapping[str, np.ndarray], nav) -> np.ndarray:
        """The residual for a truth ``nav``, in the explicit form of the model: ``z = R̂ (m_b − Rᵀ m_e)`` with R̂
        the a-priori estimate's attitude (``ctx.nav``, the residual's frame, the same for every sample) and R the
        sample's: ``R̂ m_b − m_e`` at R = R̂, and to first order ``z − H δλ`` with this source's ``H = −[m_e×]``.
        (Rotating the reading by each sample's R instead would put the reading's noise into the model's dependence on
        the attitude: an unscented update with it was overconfident, ``reports/estimators/``.)"""
        mag_b_nt = values["mag_b"] * TESLA_TO_NT
        predicted_b = np.einsum("nji,j->ni", nav.mat_eb, self.field_e_nt)  # Rᵀ m_e
        return np.einsum("nij,nj->ni", ctx.nav.mat_eb, mag_b_nt - predicted_b)
