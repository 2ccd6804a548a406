"""Strapdown IMU model: integrated rate-gyro and accelerometer increments with bias and white noise.

Paper eqs. (1)–(2), Table II. Over each truth interval ``[t_k, t_k+1]`` (``dt_k``, the 100 Hz grid) the IMU outputs

    Δθ_k = Δθ_true,k + b_ω,k · dt_k + σ_ω · dt_k · n_ω,k        (rad)
    Δv_k = Δv_true,k + b_a,k · dt_k + σ_a · dt_k · n_a,k        (m/s)

with ``n ~ N(0, I₃)`` independent per sample and axis, so ``σ`` is the 1σ of the *rate* noise per sample at the IMU
rate (Table II: 0.6 mg, 0.05 deg/s). As a continuous white noise its two-sided PSD is ``σ² · dt`` (what a filter
that integrates over time needs: a sum of ``K`` increment noises has variance ``σ² dt · K dt``).

The bias is ``b_k = b_0 + Σ_{j<k} σ_w √dt_j · n_b,j``: a per-run constant turn-on bias ``b_0 ~ N(0, σ_b² I₃)``
plus a random walk ``ḃ = n_b`` with PSD ``σ_w²`` (the paper names the model but gives no value; the defaults below
are documented in ``docs/sensors.md``). The bias is held constant over each interval (its change within one 10 ms
interval contributes a variance ``σ_w² dt³/3``, ~1e-9 of the white noise's ``σ² dt²``).

Random streams (one per noise source, so run ``i`` draws the same numbers in any batch, and a longer scenario
extends the same sequence): ``imu.acc_bias0``, ``imu.gyro_bias0`` (3,), ``imu.acc_bias_walk``,
``imu.gyro_bias_walk`` (T − 2, 3), ``imu.acc_noise``, ``imu.gyro_noise`` (T − 1, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navbench.config import Field, check_value
from navbench.protocols import SensorData, Truth
from navbench.rng import RunStreams
from navbench.units import DEG_PER_S, MG

_NON_NEGATIVE = Field(float, 0.0, minimum=0.0)


def white_noise_psd(sd_per_sample: float, dt_s: float) -> float:
    """Two-sided PSD (unit² · s) of a white rate noise of 1σ ``sd_per_sample`` per sample at interval ``dt_s``."""
    return sd_per_sample**2 * dt_s


def random_walk_psd(sd_per_sqrt_s: float) -> float:
    """PSD (unit² / s) of the driving noise of a random walk that grows by 1σ ``sd_per_sqrt_s`` · √t."""
    return sd_per_sqrt_s**2


@dataclass(frozen=True)
class ImuNoise:
    """The IMU error parameters in SI, identical on the three axes (what the filter is configured with).

    acc_noise_sd (m/s²), gyro_noise_sd (rad/s): 1σ rate noise per sample · acc_bias_sd (m/s²), gyro_bias_sd (rad/s):
    1σ turn-on bias · acc_bias_walk_sd (m/s²/√s), gyro_bias_walk_sd (rad/s/√s): bias random-walk 1σ after 1 s.
    """

    acc_noise_sd: float
    gyro_noise_sd: float
    acc_bias_sd: float
    gyro_bias_sd: float
    acc_bias_walk_sd: float
    gyro_bias_walk_sd: float

    def acc_noise_psd(self, dt_s: float) -> float:
        """(m/s²)² · s: PSD of the accelerometer white noise sampled at interval ``dt_s``."""
        return white_noise_psd(self.acc_noise_sd, dt_s)

    def gyro_noise_psd(self, dt_s: float) -> float:
        """(rad/s)² · s: PSD of the rate-gyro white noise sampled at interval ``dt_s``."""
        return white_noise_psd(self.gyro_noise_sd, dt_s)

    @property
    def acc_bias_walk_psd(self) -> float:
        """(m/s²)² / s: PSD of ``n_ba`` in ``ḃ_a = n_ba``."""
        return random_walk_psd(self.acc_bias_walk_sd)

    @property
    def gyro_bias_walk_psd(self) -> float:
        """(rad/s)² / s: PSD of ``n_bω`` in ``ḃ_ω = n_bω``."""
        return random_walk_psd(self.gyro_bias_walk_sd)

    def psd(self, dt_s: float) -> dict[str, np.ndarray]:
        """The four noise PSDs as per-axis ``(3,)`` arrays (the diagonal of eq. 3's process noise)."""
        return {
            "acc_noise": np.full(3, self.acc_noise_psd(dt_s)),
            "gyro_noise": np.full(3, self.gyro_noise_psd(dt_s)),
            "acc_bias_walk": np.full(3, self.acc_bias_walk_psd),
            "gyro_bias_walk": np.full(3, self.gyro_bias_walk_psd),
        }


class ImuSensor:
    """Strapdown IMU (Crossbow CXL02TG3 accelerometers, Silicon Sensing CRS03 rate gyros; paper Table II).

    Parameters are the keys of ``[sensors.imu]``; defaults from Table II, bias walks chosen in ``docs/sensors.md``.
    """

    name = "imu"

    def __init__(
        self,
        acc_bias_sd_mg: float = 12.0,
        acc_noise_sd_mg: float = 0.6,
        gyro_bias_sd_dps: float = 5.0,
        gyro_noise_sd_dps: float = 0.05,
        acc_bias_walk_mg_per_sqrt_s: float = 0.01,
        gyro_bias_walk_dps_per_sqrt_s: float = 0.001,
    ) -> None:
        def sd(key: str, value: float) -> float:
            return check_value(f"sensors.{self.name}.{key}", value, _NON_NEGATIVE)

        self._noise = ImuNoise(
            acc_noise_sd=sd("acc_noise_sd_mg", acc_noise_sd_mg) * MG,
            gyro_noise_sd=sd("gyro_noise_sd_dps", gyro_noise_sd_dps) * DEG_PER_S,
            acc_bias_sd=sd("acc_bias_sd_mg", acc_bias_sd_mg) * MG,
            gyro_bias_sd=sd("gyro_bias_sd_dps", gyro_bias_sd_dps) * DEG_PER_S,
            acc_bias_walk_sd=sd("acc_bias_walk_mg_per_sqrt_s", acc_bias_walk_mg_per_sqrt_s) * MG,
            gyro_bias_walk_sd=sd("gyro_bias_walk_dps_per_sqrt_s", gyro_bias_walk_dps_per_sqrt_s) * DEG_PER_S,
        )

    @property
    def noise(self) -> ImuNoise:
        """Noise PSDs and bias sigmas in SI, for configuring the filter consistently with this sensor."""
        return self._noise

    def measure(self, truth: Truth, streams: RunStreams) -> SensorData:
        """Raw increments ``dtheta_b`` (rad), ``dvel_b`` (m/s) ``(N, T − 1, 3)`` over each truth interval.

        ``time_s`` (T − 1,) is the end of each interval (when the increment is available); ``truth`` holds the bias
        over each interval, ``bias_acc_b`` (m/s²) and ``bias_gyro_b`` (rad/s) ``(N, T − 1, 3)``.
        """
        time_s = np.asarray(truth.time_s, dtype=float)
        if time_s.ndim != 1 or time_s.size < 2:
            raise ValueError(f"truth.time_s must be a 1-D grid of at least 2 samples, got shape {time_s.shape}")
        dt_s = np.diff(time_s)
        if np.any(dt_s <= 0.0):
            raise ValueError("truth.time_s must be strictly increasing")
        noise = self._noise
        bias_acc_b = _bias_path(streams, "imu.acc_bias0", "imu.acc_bias_walk", noise.acc_bias_sd,
                                noise.acc_bias_walk_sd, dt_s)
        bias_gyro_b = _bias_path(streams, "imu.gyro_bias0", "imu.gyro_bias_walk", noise.gyro_bias_sd,
                                 noise.gyro_bias_walk_sd, dt_s)
        n_int = dt_s.size
        dvel_b = _increments(truth.dvel_b, bias_acc_b, streams.normal("imu.acc_noise", (n_int, 3)),
                             noise.acc_noise_sd, dt_s)
        dtheta_b = _increments(truth.dtheta_b, bias_gyro_b, streams.normal("imu.gyro_noise", (n_int, 3)),
                               noise.gyro_noise_sd, dt_s)
        return SensorData(
            time_s=time_s[1:].copy(),
            values={"dtheta_b": dtheta_b, "dvel_b": dvel_b},
            valid=np.ones(dvel_b.shape[:2], dtype=bool),
            truth={"bias_acc_b": bias_acc_b, "bias_gyro_b": bias_gyro_b},
        )


def _bias_path(streams: RunStreams, bias_stream: str, walk_stream: str, bias_sd: float, walk_sd: float,
               dt_s: np.ndarray) -> np.ndarray:
    """``b_k = b_0 + Σ_{j<k} σ_w √dt_j n_j`` over the ``len(dt_s)`` intervals: ``(N, T − 1, 3)``."""
    n_int = dt_s.size
    bias = np.empty((streams.n_runs, n_int, 3))
    bias[:, 0] = 0.0
    steps = streams.normal(walk_stream, (n_int - 1, 3))
    steps *= walk_sd * np.sqrt(dt_s[:-1])[:, None]
    np.cumsum(steps, axis=1, out=bias[:, 1:])
    bias += bias_sd * streams.normal(bias_stream, (3,))[:, None, :]
    return bias


def _increments(true_inc: np.ndarray, bias: np.ndarray, draws: np.ndarray, noise_sd: float,
                dt_s: np.ndarray) -> np.ndarray:
    """``Δ_true + (b + σ n) · dt`` ``(N, T − 1, 3)``, computed in ``draws``' buffer."""
    true_inc = np.asarray(true_inc, dtype=float)
    if true_inc.shape != draws.shape[1:]:
        raise ValueError(f"truth increments have shape {true_inc.shape}, expected {draws.shape[1:]} (T − 1, 3)")
    draws *= noise_sd
    draws += bias
    draws *= dt_s[:, None]
    draws += true_inc
    return draws


__all__ = ["ImuNoise", "ImuSensor", "random_walk_psd", "white_noise_psd"]
