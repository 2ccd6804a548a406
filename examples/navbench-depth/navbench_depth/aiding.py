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

Both subclass :class:`navbench.aiding.SampledAidingSource`, which finds this step's depth sample, returns ``None``
between samples or when no run has a valid one, makes runs with a NaN sample invalid and masks them: the sources
write only their measurement model, :meth:`DepthAiding.measurement`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from navbench.aiding import SampledAidingSource
from navbench.errors import ConfigError
from navbench.protocols import ErrorModel, NavState, RunSetup, StepContext, Truth

#: d(z)/d(δp): the residual falls by 1 m when the down-position estimate rises by 1 m (z = d − p̂_d).
H_POS = np.array([[0.0, 0.0, -1.0]])


class DepthAiding(SampledAidingSource):
    """Pressure-depth observation of the down position (1 residual row per depth sample)."""

    def __init__(self, setup: RunSetup, sensor: str = "depth", name: str = "depth"):
        super().__init__(sensor, name, n_rows=1)  # reads sensor `sensor`'s sample; 1 residual row
        gauge = setup.sensor(sensor, needed_by="aiding depth")
        self.R = np.array([[gauge.noise_sd_m**2]])  # (1, 1) m², matched to the simulated gauge
        # Samples that fall between filter steps would never be used (residual looks samples up by filter time).
        filter_rate_hz = setup.scenario["scenario"]["filter_rate_hz"]
        ratio = filter_rate_hz / gauge.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(f"sensors.{sensor}.rate_hz = {gauge.rate_hz!r}: aiding depth needs a rate that divides "
                              f"scenario.filter_rate_hz ({filter_rate_hz!r}) so every sample falls on a filter step")

    def measurement(self, ctx: StepContext, values: Mapping[str, np.ndarray]) -> tuple:
        """``z`` (N, 1) m, ``H`` {"pos": (1, 3)}, ``R`` (1, 1) m² at this step's depth sample ``values``."""
        z = values["depth_m"][:, None] - ctx.nav.pos_e[:, 2:3]  # (N, 1): d − p̂_d
        return z, {"pos": H_POS}, self.R  # H and R without the run axis: shared by every run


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

    def measurement(self, ctx: StepContext, values: Mapping[str, np.ndarray]) -> tuple:
        z, H, R = super().measurement(ctx, values)  # z = d − p̂_d
        return z - self.bias_est_m, {**H, "depth_bias": -np.eye(1)}, R  # z = d − p̂_d − b̂, H_bias = −1

    def correct(self, dx: dict[str, np.ndarray], ctx: StepContext) -> None:
        self.bias_est_m = self.bias_est_m - dx["depth_bias"]  # direct feedback: estimate − estimated error

    def error_against_truth(self, truth: Truth, index: int) -> dict[str, np.ndarray]:
        return {"depth_bias": self.bias_est_m - self.bias_true_m}  # constant truth: index is not needed


__all__ = ["H_POS", "DepthAiding", "DepthBiasAiding"]
