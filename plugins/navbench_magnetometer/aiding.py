"""Magnetometer vector aiding ``magnetometer`` (paper §III-B, eq. 9 and the line after it).

The magnetometer reads ``m_b = Rᵀ m_e + n_m``. The residual compares the reading rotated by the a-priori attitude with
the known field, ``z = R̂ m_b − m_e = (R̂Rᵀ − I) m_e + R̂ n_m ≈ [δλ×] m_e + R̂ n_m = −[m_e×] δλ + R̂ n_m``, so
``H_att = −[m_e×]`` and, for isotropic noise σ², ``R = R̂ σ² I R̂ᵀ = σ² I``.

Residuals are formed in nanotesla: the field is ~4·10⁴ nT and the noise 6 nT, which keeps S well scaled next to
the other sources (scaling z, H and R together changes neither the update nor the NIS).
"""

from __future__ import annotations

import numpy as np

from navbench import so3
from navbench.protocols import AidingResult, RunSetup, StepContext

TESLA_TO_NT = 1e9


class MagnetometerAiding:
    """Earth-field vector observation: 3 residual rows on the attitude error at every magnetometer sample."""

    extra_states: tuple[tuple[str, int], ...] = ()

    def __init__(self, setup: RunSetup, sensor: str = "magnetometer", name: str = "magnetometer"):
        mag = setup.sensor(sensor, needed_by="aiding magnetometer")
        self.name = name
        self.sensor_id = sensor
        self.field_e_nt = np.asarray(mag.field_e_t, dtype=float) * TESLA_TO_NT
        sigma_nt = float(mag.noise_sd_t) * TESLA_TO_NT
        self.R = sigma_nt**2 * np.eye(3)
        self.H_att = -so3.skew(self.field_e_nt)

    def residual(self, ctx: StepContext) -> AidingResult | None:
        data = ctx.sensors[self.sensor_id]
        s = data.sample_at(ctx.time_s)
        if s is None:
            return None
        mag_b_nt = data.values["mag_b"][:, s] * TESLA_TO_NT
        z = np.einsum("nij,nj->ni", ctx.nav.mat_eb, mag_b_nt) - self.field_e_nt
        valid = data.valid[:, s] & np.all(np.isfinite(z), axis=1)
        n = z.shape[0]
        return AidingResult(
            z=np.where(valid[:, None], z, 0.0),
            H={"att": np.broadcast_to(self.H_att, (n, 3, 3))},
            R=np.broadcast_to(self.R, (n, 3, 3)),
            valid=valid,
        )
