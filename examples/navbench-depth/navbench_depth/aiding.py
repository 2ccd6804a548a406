"""Depth aiding ``depth``: one residual row on the down position error at every depth-gauge sample.

The gauge reads ``d = p_d + v`` (``v ~ N(0, σ_d²)``, see :mod:`navbench_depth.sensor`). With navbench's error
convention ``δp = p̂ − p`` (:data:`navbench.protocols.BASE_ERROR_BLOCKS`) the residual ``z = measured − predicted``
is

    z = d − p̂_d = p_d + v − (p_d + δp_d) = −δp_d + v,

so ``H = {"pos": [[0, 0, −1]]}`` (1 × 3, e frame) and ``R = σ_d²`` (m²). The model is exactly linear: the conformance
kit's finite differences agree to rounding. :class:`DepthAiding` does not model a gauge bias (``bias_sd_m > 0``
makes it inconsistent by design: a mismatch experiment).

:class:`DepthBiasAiding` (``depth_bias``) estimates it as an extra error state ``depth_bias`` (1, m) with
``δb = b̂ − b``: ``z = d − p̂_d − b̂ = −δp_d − δb + v``, so ``H = {"pos": [[0, 0, −1]], "depth_bias": [[−1]]}``, and
``ḃ = n_b`` (a random walk of PSD ``bias_walk_psd``, m²/s; 0: a constant). The bias is observable only through what
else fixes the depth (the USBL's line-of-sight elevation), so it converges slowly: the point is the mechanics.
"""

from __future__ import annotations

import numpy as np
from navbench.errors import ConfigError
from navbench.protocols import AidingResult, ErrorModel, NavState, RunSetup, StepContext, Truth

#: d(z)/d(δp): the residual falls by 1 m when the down-position estimate rises by 1 m (z = d − p̂_d).
H_POS = np.array([[0.0, 0.0, -1.0]])


class DepthAiding:
    """Pressure-depth observation of the down position (1 residual row per depth sample)."""

    extra_states: tuple[tuple[str, int], ...] = ()  # stateless: only the base INS error blocks

    def __init__(self, setup: RunSetup, sensor: str = "depth", name: str = "depth"):
        gauge = setup.sensor(sensor, needed_by="aiding depth")
        self.name = name
        self.sensor_id = sensor
        self.R = np.array([[gauge.noise_sd_m**2]])  # (1, 1) m², matched to the simulated gauge
        # Samples that fall between filter steps would never be used (residual looks samples up by filter time).
        filter_rate_hz = setup.scenario["scenario"]["filter_rate_hz"]
        ratio = filter_rate_hz / gauge.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(f"sensors.{sensor}.rate_hz = {gauge.rate_hz!r}: aiding depth needs a rate that divides "
                              f"scenario.filter_rate_hz ({filter_rate_hz!r}) so every sample falls on a filter step")

    def residual(self, ctx: StepContext) -> AidingResult | None:
        """``z`` (N, 1) m, ``H`` {"pos": (N, 1, 3)}, ``R`` (N, 1, 1) m²; ``None`` between depth samples."""
        data = ctx.sensors[self.sensor_id]
        s = data.sample_at(ctx.time_s)
        if s is None:
            return None
        z = data.values["depth_m"][:, s, None] - ctx.nav.pos_e[:, 2:3]  # (N, 1)
        valid = data.valid[:, s] & np.isfinite(z[:, 0])  # outages and NaN samples skip the run, never feed NaN
        if not np.any(valid):
            return None
        n = z.shape[0]
        return AidingResult(
            z=np.where(valid[:, None], z, 0.0),
            H={"pos": np.broadcast_to(H_POS, (n, 1, 3))},
            R=np.broadcast_to(self.R, (n, 1, 1)),
            valid=valid,
        )


class DepthBiasAiding(DepthAiding):
    """Depth observation that also estimates the gauge's bias (extra error state ``depth_bias``, 1, m)."""

    extra_states = (("depth_bias", 1),)  # appended to the filter's error state after the base blocks

    def __init__(self, setup: RunSetup, initial_bias_sd_m: float = 0.5, bias_walk_psd: float = 0.0,
                 sensor: str = "depth", name: str = "depth_bias"):
        super().__init__(setup, sensor=sensor, name=name)
        if not initial_bias_sd_m > 0.0:  # the bias block of P₀ must be positive definite (NEES solves with P)
            raise ConfigError(f"aiding.depth_bias.initial_bias_sd_m = {initial_bias_sd_m!r}: must be > 0")
        if not bias_walk_psd >= 0.0:
            raise ConfigError(f"aiding.depth_bias.bias_walk_psd = {bias_walk_psd!r}: must be >= 0")
        self.initial_bias_var = initial_bias_sd_m**2  # m²
        self.bias_walk_psd = bias_walk_psd  # m²/s
        self.bias_est_m = np.zeros((setup.n_runs, 1))  # b̂(0) = 0, (N, 1) m
        # Truth for the NEES only (never used by the filter): the gauge re-draws each run's bias from its stream.
        self.bias_true_m = setup.sensor(sensor, needed_by="aiding depth_bias").bias_m(setup.streams)[:, None]

    def initial_covariance(self, nav: NavState) -> dict[tuple[str, str], np.ndarray]:
        return {("depth_bias", "depth_bias"): np.full((nav.n_runs, 1, 1), self.initial_bias_var)}

    def propagate(self, ctx: StepContext) -> ErrorModel:
        # δḃ = n_b: no F rows (a missing block is zero), one noise input of PSD bias_walk_psd.
        return ErrorModel(F={}, G={("depth_bias", "depth_bias_walk"): np.eye(1)},
                          psd={"depth_bias_walk": np.full(1, self.bias_walk_psd)})

    def residual(self, ctx: StepContext) -> AidingResult | None:
        result = super().residual(ctx)  # z = d − p̂_d
        if result is None:
            return None
        n = result.z.shape[0]
        result.z = np.where(result.valid[:, None], result.z - self.bias_est_m, 0.0)
        result.H = {**result.H, "depth_bias": np.broadcast_to(-np.eye(1), (n, 1, 1))}
        return result

    def correct(self, dx: dict[str, np.ndarray], ctx: StepContext) -> None:
        self.bias_est_m = self.bias_est_m - dx["depth_bias"]  # direct feedback: estimate − estimated error

    def error_against_truth(self, truth: Truth, index: int) -> dict[str, np.ndarray]:
        return {"depth_bias": self.bias_est_m - self.bias_true_m}  # constant truth: index is not needed


__all__ = ["H_POS", "DepthAiding", "DepthBiasAiding"]
