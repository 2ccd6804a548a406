"""Actuator readings: the control inputs ``f_ctrl = [δbc, δsc, δd, δr, n]`` the embedded vehicle model needs (§IV).

    f_ctrl,meas,k = f_ctrl(t_k) + diag(σ) n_k,   n_k ~ N(0, I₅)

Units rad, rad, rad, rad, rad/s. The paper feeds the filter the actuator state without modelling its error
(``δf_ctrl`` in eqs. 14–17 is only suggested as a robustness term), so the default noise is zero; a non-zero
``noise_sd`` gives the "small stochastic uncertainties" of §IV. Samples at t = 0, 1/rate_hz, … on the truth grid.
Random stream: ``actuators.noise`` (T_s, 5), drawn even when the noise is zero so that switching it on changes no
other stream.
"""

from __future__ import annotations

import numpy as np

from navbench.config import Field, check_value
from navbench.errors import ConfigError
from navbench.protocols import SensorData, Truth
from navbench.rng import RunStreams
from navbench.simulation.sampling import sample_indices

#: Names and units of the five control inputs, in f_ctrl order.
FCTRL_NAMES: tuple[str, ...] = ("delta_bc_rad", "delta_sc_rad", "delta_d_rad", "delta_r_rad", "n_radps")


class ActuatorSensor:
    """Measured fin deflections and propeller speed. Parameters are the keys of ``[sensors.actuators]``."""

    name = "actuators"

    def __init__(self, rate_hz: float = 50.0, noise_sd: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)) -> None:
        prefix = f"sensors.{self.name}"
        positive = Field(float, 50.0, minimum=0.0, exclusive_minimum=True)
        self.rate_hz = check_value(f"{prefix}.rate_hz", rate_hz, positive)
        allowed = "a list of 5 numbers >= 0 (rad, rad, rad, rad, rad/s)"
        try:
            noise = np.asarray(noise_sd, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{prefix}.noise_sd = {noise_sd!r}: expected {allowed}") from None
        if noise.shape != (len(FCTRL_NAMES),) or not np.all(np.isfinite(noise)) or np.any(noise < 0.0):
            raise ConfigError(f"{prefix}.noise_sd = {noise_sd!r}: expected {allowed}")
        self.noise_sd = noise  #: (5,) 1σ per input, SI

    def measurement_covariance(self) -> np.ndarray:
        """(5, 5): covariance of the reading error (diagonal, SI)."""
        return np.diag(self.noise_sd**2)

    def measure(self, truth: Truth, streams: RunStreams) -> SensorData:
        """``fctrl`` (N, T_s, 5) at ``time_s`` (T_s,) = 0, 1/rate_hz, … on the truth grid."""
        idx = sample_indices(truth.time_s, self.rate_hz, f"sensors.{self.name}.rate_hz")
        fctrl_true = np.asarray(truth.fctrl, dtype=float)[idx]
        if fctrl_true.shape != (idx.size, len(FCTRL_NAMES)):
            raise ValueError(f"truth.fctrl must be (T, {len(FCTRL_NAMES)}), got {np.shape(truth.fctrl)}")
        fctrl = streams.normal("actuators.noise", fctrl_true.shape)
        fctrl *= self.noise_sd
        fctrl += fctrl_true
        return SensorData(
            time_s=np.asarray(truth.time_s, dtype=float)[idx],
            values={"fctrl": fctrl},
            valid=np.ones(fctrl.shape[:2], dtype=bool),
        )


__all__ = ["FCTRL_NAMES", "ActuatorSensor"]
