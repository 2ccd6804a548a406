"""Triaxial magnetometer: the earth field resolved in body axes plus white noise (paper §III-B, Table II).

    m_b,k = R_kᵀ m_e + σ_m n_k,   n_k ~ N(0, I₃)     (tesla)

``m_e`` is known and constant (Lisbon IGRF 2013 by default); the sensor is assumed calibrated for bias, scale factor
and non-orthogonality, as in the paper. Samples are taken on the truth grid every ``1 / rate_hz`` (an integer number
of truth steps): t = 0, 0.02, … s at 50 Hz, so they fall exactly on the 50 Hz filter steps. Random stream:
``magnetometer.noise`` (T_s, 3).
"""

from __future__ import annotations

import numpy as np

from navbench.config import Field, check_array, check_value
from navbench.protocols import SensorData, Truth
from navbench.rng import RunStreams
from navbench.simulation.sampling import sample_indices
from navbench.units import MICROGAUSS, NANOTESLA


class MagnetometerSensor:
    """Triaxial magnetometer (Crossbow CXM113; paper Table II). Parameters: the keys of ``[sensors.magnetometer]``."""

    name = "magnetometer"

    def __init__(
        self,
        rate_hz: float = 50.0,
        noise_sd_ugauss: float = 60.0,
        field_e_nt: tuple[float, float, float] = (26351.0, -1394.0, 34908.0),
    ) -> None:
        prefix = f"sensors.{self.name}"
        positive = Field(float, 50.0, minimum=0.0, exclusive_minimum=True)
        self.rate_hz = check_value(f"{prefix}.rate_hz", rate_hz, positive)
        noise_sd_ugauss = check_value(f"{prefix}.noise_sd_ugauss", noise_sd_ugauss, Field(float, 60.0, minimum=0.0))
        self.noise_sd_t = noise_sd_ugauss * MICROGAUSS  #: 1σ per axis, T
        self.field_e_t = NANOTESLA * check_array(f"{prefix}.field_e_nt", field_e_nt, (3,),
                                                  "a list of 3 numbers (N, E, D)")  #: m_e (3,) T

    def measurement_covariance(self) -> np.ndarray:
        """(3, 3) T²: covariance of ``n_m`` in ``m_b = Rᵀ m_e + n_m`` (isotropic)."""
        return self.noise_sd_t**2 * np.eye(3)

    def measure(self, truth: Truth, streams: RunStreams) -> SensorData:
        """``mag_b`` (N, T_s, 3) tesla at ``time_s`` (T_s,) = 0, 1/rate_hz, … on the truth grid."""
        idx = sample_indices(truth.time_s, self.rate_hz, f"sensors.{self.name}.rate_hz")
        # m_b = Rᵀ m_e: contract m_e with the columns' first index of mat_eb.
        field_b = np.einsum("tji,j->ti", np.asarray(truth.mat_eb, dtype=float)[idx], self.field_e_t)
        mag_b = streams.normal("magnetometer.noise", (idx.size, 3))
        mag_b *= self.noise_sd_t
        mag_b += field_b
        return SensorData(
            time_s=np.asarray(truth.time_s, dtype=float)[idx],
            values={"mag_b": mag_b},
            valid=np.ones(mag_b.shape[:2], dtype=bool),
        )


__all__ = ["MagnetometerSensor"]
