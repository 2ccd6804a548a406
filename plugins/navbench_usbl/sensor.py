"""Inverted ultrashort-baseline (USBL) array: ranges, range differences of arrival and bearing (§III-A, §V-A).

The vehicle carries ``M = 4`` receivers at ``b_i`` (body frame, m) and interrogates a transponder fixed at ``s``
(``e`` frame). Each sample gives, with the noise-free geometry of :mod:`navbench_usbl.geometry` (eq. 8),

- ``range_m`` (N, T_s, M): ``|s − p − R b_i| + v_r,i``;
- ``rdoa_m`` (N, T_s, P = 6): ``range_i − range_j + v_d,ij`` for pairs (0,1), (0,2), (0,3), (1,2), (1,3), (2,3);
- ``bearing_rad`` (N, T_s, 2): [elevation, azimuth] of the transponder seen from the receivers' centroid, in ``b``
  (definition in :mod:`navbench_usbl.geometry`), plus independent noise of 1σ ``bearing_sd_deg``; the azimuth is
  wrapped to [−π, π). For a loosely-coupled baseline; the paper's filter uses ranges and RDOAs only.

Noise models (``noise_model``), both generated as ``v = L n`` with ``n ~ N(0, I)`` and ``L`` =
:attr:`UsblSensor.noise_matrix`, so :meth:`UsblSensor.measurement_covariance` ``= L Lᵀ`` is exactly the generating
covariance of ``[range, rdoa]``:

``"independent"`` (default, the paper §V-A): independent white noise on each of the ``M + P`` values, 1σ
    ``range_sd_m`` on ranges and ``rdoa_sd_m`` on RDOAs; ``R = diag`` (10, 10). Streams ``usbl.range_noise``
    (T_s, M), ``usbl.rdoa_noise`` (T_s, P).
``"arrival_times"`` (physical): all ten values come from ``M + 1`` times — the reply's emission (a timing error
    common to every range: turnaround, clock, sound speed) and its ``M`` arrivals — so
    ``v_r,i = σ_c n_0 + σ_a n_i`` and ``v_d,ij = σ_a (n_i − n_j)`` with ``σ_a = rdoa_sd_m / √2`` and
    ``σ_c = √(range_sd_m² − σ_a²)``, keeping the marginal 1σ of Table II. ``R`` is then rank ``M``: the RDOAs are
    exactly the differences of the measured ranges, and a filter must use ``M`` independent rows (e.g. one range and
    the ``M − 1`` RDOAs against it, the paper's alternative in §III-A). Stream ``usbl.arrival_noise`` (T_s, M + 1).

Sampling and outages: samples at t = 1/rate_hz, 2/rate_hz, … (t = 1, 2, … s) on the truth grid, so they fall on
filter steps. ``valid`` is False for samples inside an outage window, ends included (the paper's closed intervals
[90, 110] s, [160, 180] s), and their values are NaN so that a consumer that ignores ``valid`` fails loudly. Noise is
drawn for every sample, outage or not, so the outage windows do not shift any other sample's noise.

Acoustic travel time: the geometry is taken at the reception instant, the model the filter uses (eq. 8). The reply
travels from a fixed transponder to where the receivers are when it arrives, so reception-time geometry is exact for
the reply leg and for the RDOAs (the array moves < 1 mm during the ~0.2 ms spread of arrivals across it). What it
ignores is the interrogation leg of a round-trip range: at 200 m the one-way delay is ~0.13 s, i.e. ≤ ~0.27 m of
vehicle motion at 2 m/s, and a two-way range is biased by half the radial displacement over the round trip
(≤ ~0.27 m, typically much less because it scales with the radial velocity) — below the 0.3 m range noise, and the
paper does not model it either.
"""

from __future__ import annotations

import math

import numpy as np

from navbench.config import Field, check_array, check_value
from navbench.errors import ConfigError
from navbench.protocols import SensorData, Truth
from navbench.rng import RunStreams
from navbench.simulation.sampling import sample_indices
from navbench.units import DEG
from navbench_usbl import geometry

NOISE_MODELS: tuple[str, ...] = ("independent", "arrival_times")

#: Outage window ends are widened by this much (s) so that a sample time off by rounding is still inside.
_OUTAGE_EPS_S = 1e-9


class UsblSensor:
    """Inverted USBL (in-house ISR array; paper §V-A, Table II). Parameters are the keys of ``[sensors.usbl]``."""

    name = "usbl"

    def __init__(
        self,
        rate_hz: float = 1.0,
        range_sd_m: float = 0.3,
        rdoa_sd_m: float = 0.006,
        bearing_sd_deg: float = 0.4,
        transponder_e_m: tuple[float, float, float] = (0.0, 200.0, 0.0),
        receivers_b_m: tuple[tuple[float, float, float], ...] = (
            (0.2, -0.15, 0.0), (0.2, 0.15, 0.0), (0.4, 0.0, 0.15), (0.4, 0.0, -0.15),
        ),
        outages_s: tuple[tuple[float, float], ...] = ((90.0, 110.0), (160.0, 180.0)),
        noise_model: str = "independent",
    ) -> None:
        prefix = f"sensors.{self.name}"
        positive = Field(float, 1.0, minimum=0.0, exclusive_minimum=True)
        non_negative = Field(float, 0.0, minimum=0.0)
        self.rate_hz = check_value(f"{prefix}.rate_hz", rate_hz, positive)
        self.range_sd_m = check_value(f"{prefix}.range_sd_m", range_sd_m, non_negative)
        self.rdoa_sd_m = check_value(f"{prefix}.rdoa_sd_m", rdoa_sd_m, non_negative)
        self.bearing_sd_rad = check_value(f"{prefix}.bearing_sd_deg", bearing_sd_deg, non_negative) * DEG
        self.noise_model = check_value(f"{prefix}.noise_model", noise_model, Field(str, "independent",
                                                                                   choices=NOISE_MODELS))
        self.transponder_e = check_array(f"{prefix}.transponder_e_m", transponder_e_m, (3,),
                                          "a list of 3 numbers (N, E, D)")
        receivers = check_array(f"{prefix}.receivers_b_m", receivers_b_m, None,
                                 "a list of at least 2 [x, y, z] receiver positions")
        if receivers.ndim != 2 or receivers.shape[0] < 2 or receivers.shape[1] != 3:
            raise ConfigError(f"{prefix}.receivers_b_m = {receivers_b_m!r}: expected a list of at least 2 [x, y, z] "
                              f"receiver positions")
        self.receivers_b = receivers  #: (M, 3) m, relative to the IMU
        self.outages_s = _check_outages(f"{prefix}.outages_s", outages_s)
        if self.noise_model == "arrival_times" and self.range_sd_m < self.rdoa_sd_m / math.sqrt(2.0):
            raise ConfigError(
                f"{prefix}.range_sd_m = {range_sd_m!r}: with noise_model = 'arrival_times' it must be >= "
                f"rdoa_sd_m / sqrt(2) = {self.rdoa_sd_m / math.sqrt(2.0):g} (ranges share the arrival-time errors)"
            )

    # -- geometry ----------------------------------------------------------------------------------------------

    @property
    def n_receivers(self) -> int:
        return self.receivers_b.shape[0]

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        """RDOA pairs ``(i, j)``: ``rdoa_ij = range_i − range_j``."""
        return geometry.receiver_pairs(self.n_receivers)

    @property
    def array_center_b(self) -> np.ndarray:
        """(3,) m: the receivers' centroid, the point the bearing is measured from."""
        return self.receivers_b.mean(axis=0)

    @property
    def measurement_names(self) -> tuple[str, ...]:
        """Row names of :meth:`measurement_covariance`: ``range_0 … range_{M−1}``, then ``rdoa_ij`` per pair."""
        return (tuple(f"range_{i}" for i in range(self.n_receivers))
                + tuple(f"rdoa_{i}{j}" for i, j in self.pairs))

    # -- noise -------------------------------------------------------------------------------------------------

    @property
    def noise_matrix(self) -> np.ndarray:
        """``L`` (M + P, k): ``[range, rdoa]`` noise is ``L n``, ``n ~ N(0, I_k)`` (k = M + P or M + 1)."""
        m = self.n_receivers
        n_pairs = len(self.pairs)
        if self.noise_model == "independent":
            return np.diag(np.r_[np.full(m, self.range_sd_m), np.full(n_pairs, self.rdoa_sd_m)])
        arrival_sd = self.rdoa_sd_m / math.sqrt(2.0)
        common_sd = math.sqrt(max(self.range_sd_m**2 - arrival_sd**2, 0.0))
        loading = np.zeros((m + n_pairs, m + 1))
        loading[:m, 0] = common_sd
        loading[:m, 1:] = arrival_sd * np.eye(m)
        loading[m:, 1:] = arrival_sd * geometry.difference_matrix(m)
        return loading

    def measurement_covariance(self) -> np.ndarray:
        """(M + P, M + P) m²: covariance of the ``[range_m, rdoa_m]`` noise, exactly as it is generated."""
        loading = self.noise_matrix
        return loading @ loading.T

    def bearing_covariance(self) -> np.ndarray:
        """(2, 2) rad²: covariance of the ``[elevation, azimuth]`` noise."""
        return self.bearing_sd_rad**2 * np.eye(2)

    # -- sampling ----------------------------------------------------------------------------------------------

    def measure(self, truth: Truth, streams: RunStreams) -> SensorData:
        """``range_m`` (N, T_s, M), ``rdoa_m`` (N, T_s, P), ``bearing_rad`` (N, T_s, 2) at t = 1, 2, … / rate_hz."""
        # The first fix arrives one period after t = 0 (t = 1, 2, … s at 1 Hz).
        idx = sample_indices(truth.time_s, self.rate_hz, f"sensors.{self.name}.rate_hz", first_period=1)
        time_s = np.asarray(truth.time_s, dtype=float)[idx]
        pos_e = np.asarray(truth.pos_e, dtype=float)[idx]
        mat_eb = np.asarray(truth.mat_eb, dtype=float)[idx]
        n_samples, m, n_pairs = idx.size, self.n_receivers, len(self.pairs)

        range_true = geometry.ranges(self.transponder_e, pos_e, mat_eb, self.receivers_b)  # (T_s, M)
        exact = np.concatenate([range_true, geometry.range_differences(range_true)], axis=-1)  # (T_s, M + P)
        if self.noise_model == "independent":
            draws = np.concatenate([streams.normal("usbl.range_noise", (n_samples, m)),
                                    streams.normal("usbl.rdoa_noise", (n_samples, n_pairs))], axis=-1)
        else:
            draws = streams.normal("usbl.arrival_noise", (n_samples, m + 1))
        values = exact + draws @ self.noise_matrix.T  # (N, T_s, M + P)

        bearing_true = geometry.bearing(self.transponder_e, pos_e, mat_eb, self.array_center_b)  # (T_s, 2)
        bearing_rad = bearing_true + self.bearing_sd_rad * streams.normal("usbl.bearing_noise", (n_samples, 2))
        bearing_rad[..., 1] = geometry.wrap_angle(bearing_rad[..., 1])

        in_outage = np.zeros(n_samples, dtype=bool)
        for start_s, end_s in self.outages_s:
            in_outage |= (time_s >= start_s - _OUTAGE_EPS_S) & (time_s <= end_s + _OUTAGE_EPS_S)
        values[:, in_outage] = np.nan
        bearing_rad[:, in_outage] = np.nan
        valid = np.broadcast_to(~in_outage, (streams.n_runs, n_samples)).copy()
        return SensorData(
            time_s=time_s,
            values={"range_m": values[..., :m], "rdoa_m": values[..., m:], "bearing_rad": bearing_rad},
            valid=valid,
            outages_s=self.outages_s,
        )


def _check_outages(key: str, value) -> tuple[tuple[float, float], ...]:
    """A list of ``[start_s, end_s]`` windows with finite ``start_s < end_s``."""
    allowed = "a list of [start_s, end_s] pairs with start_s < end_s"
    try:
        windows = np.asarray(value, dtype=float).reshape(-1, 2) if len(value) else np.empty((0, 2))
    except (TypeError, ValueError):
        raise ConfigError(f"{key} = {value!r}: expected {allowed}") from None
    if windows.shape[0] != len(value) or not np.all(np.isfinite(windows)) or np.any(windows[:, 0] >= windows[:, 1]):
        raise ConfigError(f"{key} = {value!r}: expected {allowed}")
    return tuple((float(a), float(b)) for a, b in windows)


__all__ = ["NOISE_MODELS", "UsblSensor"]
