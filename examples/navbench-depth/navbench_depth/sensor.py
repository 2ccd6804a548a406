"""Pressure depth gauge ``depth``: the vehicle's depth (down position) plus a per-run bias and white noise.

    d_k = p_d(t_k) + b + σ_d n_k,   b ~ N(0, σ_b²) once per run,   n_k ~ N(0, 1)     (m, positive down)

``p_d`` is the down component of the truth position ``pos_e`` (NED, so depth is positive down, and the reference
depth d = 0 is the e-frame origin's horizontal plane, the sea surface in the paper's scenario). The gauge is assumed
converted from pressure to metres with the right water density; ``bias_sd_m`` models what that conversion and the
surface-pressure reference leave over. Samples are taken on the truth grid at t = 1/rate_hz, 2/rate_hz, …; inside an
outage window (closed interval) ``valid`` is False and the value is NaN, so that a consumer ignoring ``valid`` fails
loudly. Random streams, drawn whatever the 1σ (switching one noise on changes no other draw): ``depth.bias`` (1,),
``depth.noise`` (T_s,).
"""

from __future__ import annotations

import math

import numpy as np
from navbench.config import Field, check_value, check_windows
from navbench.errors import ConfigError
from navbench.protocols import SensorData, Truth
from navbench.rng import RunStreams
from navbench.simulation.sampling import sample_indices

#: Outage window ends are widened by this much (s) so that a sample time off by rounding is still inside.
_OUTAGE_EPS_S = 1e-9


class DepthSensor:
    """Pressure depth gauge (strain-gauge grade). Parameters: the keys of ``[sensors.depth]``."""

    name = "depth"

    def __init__(
        self,
        rate_hz: float = 5.0,
        noise_sd_m: float = 0.05,
        bias_sd_m: float = 0.0,
        outages_s: tuple[tuple[float, float], ...] = (),
    ) -> None:
        # Defaults: a 100 m full-scale gauge with 0.05 % FS noise, read at 5 Hz; no bias (a calibrated gauge).
        prefix = f"sensors.{self.name}"
        self.rate_hz = check_value(f"{prefix}.rate_hz", rate_hz, Field(float, 5.0, minimum=0.0,
                                                                       exclusive_minimum=True))
        self.noise_sd_m = check_value(f"{prefix}.noise_sd_m", noise_sd_m, Field(float, 0.05, minimum=0.0))
        self.bias_sd_m = check_value(f"{prefix}.bias_sd_m", bias_sd_m, Field(float, 0.0, minimum=0.0))
        if not isinstance(outages_s, (list, tuple)):
            raise ConfigError(f"{prefix}.outages_s = {outages_s!r}: expected a list of [start_s, end_s] pairs")
        windows = [list(w) if isinstance(w, tuple) else w for w in outages_s]
        self.outages_s = check_windows(f"{prefix}.outages_s", windows, 0.0, math.inf)  #: [[start_s, end_s], ...]

    def bias_m(self, streams: RunStreams) -> np.ndarray:
        """(N,) m: each run's constant bias ``b`` (stream ``depth.bias``), the same whenever it is asked for."""
        return self.bias_sd_m * streams.normal("depth.bias", (1,))[:, 0]

    def measure(self, truth: Truth, streams: RunStreams) -> SensorData:
        """``depth_m`` (N, T_s) m at ``time_s`` (T_s,) = 1, 2, … / rate_hz; ``truth["bias_m"]`` (N,) per run."""
        idx = sample_indices(truth.time_s, self.rate_hz, f"sensors.{self.name}.rate_hz", first_period=1)
        time_s = np.asarray(truth.time_s, dtype=float)[idx]
        depth_true_m = np.asarray(truth.pos_e, dtype=float)[idx, 2]  # (T_s,) the down component
        bias_m = self.bias_m(streams)
        depth_m = depth_true_m + bias_m[:, None] + self.noise_sd_m * streams.normal("depth.noise", (idx.size,))

        in_outage = np.zeros(idx.size, dtype=bool)
        for start_s, end_s in self.outages_s:
            in_outage |= (time_s >= start_s - _OUTAGE_EPS_S) & (time_s <= end_s + _OUTAGE_EPS_S)
        depth_m[:, in_outage] = np.nan
        return SensorData(
            time_s=time_s,
            values={"depth_m": depth_m},
            valid=np.broadcast_to(~in_outage, depth_m.shape).copy(),
            truth={"bias_m": bias_m},
        )


__all__ = ["DepthSensor"]
