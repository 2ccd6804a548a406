"""The navigation system: one strategy stepped over a batch of Monte Carlo runs, all runs in lockstep.

Per filter step k (moderate rate, e.g. 50 Hz)::

    INS propagate (K raw IMU increments)  →  error models (INS eq. 3 + extra-state rows from stateful sources)
    →  covariance prediction  →  each aiding source in strategy order: residual → (correlated) update
    →  direct-feedback correction (paper eq. 7 and below) of the INS and of the sources' own states  →  reset

The prediction, the updates and the reset are the strategy's estimator's (kind ``estimator``,
:class:`~navbench.protocols.Estimator`; the paper's error-state EKF unless the strategy names another).
Components are composed once, before the loop (hooks never run inside it). Outputs are recorded at
``output_rate_hz`` as float32: errors against the truth, the filter's 1σ, NEES of the full error state, NIS per
aiding source, and each source's own diagnostics.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from navbench.errors import ConfigError
from navbench.estimation import so3
from navbench.protocols import (
    BASE_ERROR_BLOCKS,
    ErrorLayout,
    InertialNoise,
    InertialSensor,
    NavState,
    PropagationStep,
    RunSetup,
    SensorData,
    StatefulAidingSource,
    StepContext,
    Truth,
)
from navbench.rng import RunStreams
from navbench.simulation.scenario import Scenario
from navbench.simulation.strategy import Strategy
from navbench.units import DEG


@dataclass
class BatchResult:
    """Recorded outputs of one batch: arrays ``(N, T_out, ...)`` float32 unless noted.

    time_s (T_out,) · pos_err, vel_err (e frame), att_err (δλ, e frame, rad), euler_err (roll, pitch, yaw, rad) ·
    pos_sd, vel_sd, att_sd (filter 1σ) · nees (N, T_out) · nis {source: (N, T_out)} (NaN where no update) ·
    diagnostics {name: (N, T_out, ...)} from the sources · diverged (N,) bool · diverged_at_s (N,) (NaN if never) ·
    nees_dof (int) · nis_dof {source: (N, T_out)} residual rows used · gated {source: (N,)} residuals rejected by
    the source's chi-square gate.
    """

    time_s: np.ndarray
    runs: tuple[int, ...]
    arrays: dict[str, np.ndarray]
    nis: dict[str, np.ndarray]
    nis_dof: dict[str, np.ndarray]
    diverged: np.ndarray
    diverged_at_s: np.ndarray
    nees_dof: int
    gated: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)


def record_every(filter_rate_hz: float, output_rate_hz: float, key: str = "output_rate_hz") -> int:
    """Filter steps per recorded output; ``output_rate_hz`` must divide ``filter_rate_hz`` (else a ConfigError that
    names ``key``: a rate that does not divide would be silently changed, and the metrics with it)."""
    if not (isinstance(output_rate_hz, (int, float)) and not isinstance(output_rate_hz, bool)
            and np.isfinite(output_rate_hz) and output_rate_hz > 0):
        raise ConfigError(f"{key} = {output_rate_hz!r}: expected a rate in Hz > 0")
    ratio = filter_rate_hz / output_rate_hz
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
        allowed = ", ".join(f"{filter_rate_hz / k:g}" for k in range(1, 7))
        raise ConfigError(f"{key} = {output_rate_hz!r}: must divide scenario.filter_rate_hz = {filter_rate_hz:g} "
                          f"(filter_rate_hz / k for an integer k: {allowed}, …)")
    return int(round(ratio))


def sensor_models(scenario: Scenario, registry) -> dict[str, Any]:
    """The scenario's sensor models ``{id: model}``, built from its ``[sensors.*]`` tables (no data yet)."""
    return {sensor_id: registry.create("sensor", sensor_id, **params)
            for sensor_id, params in scenario.data["sensors"].items()}


def measure_sensors(
    scenario: Scenario, truth: Truth, streams: RunStreams, registry
) -> tuple[dict[str, Any], dict[str, SensorData]]:
    """Every sensor of the scenario (the models, and their data for the batch: noise from each run's own streams)."""
    models = sensor_models(scenario, registry)
    return models, {sensor_id: model.measure(truth, streams) for sensor_id, model in models.items()}


def is_inertial(model: Any) -> bool:
    """Whether a sensor model is an inertial sensor (:class:`~navbench.protocols.InertialSensor`, its ``noise`` an
    :class:`~navbench.protocols.InertialNoise`): the one the INS integrates."""
    return isinstance(model, InertialSensor) and isinstance(model.noise, InertialNoise)


def inertial_sensor_id(models: Mapping[str, Any], registry=None) -> str:
    """The id of the scenario's one inertial sensor among its sensor ``models``, or a ConfigError."""
    found = [sensor_id for sensor_id, model in models.items() if is_inertial(model)]
    if len(found) == 1:
        return found[0]
    if found:
        raise ConfigError(f"sensors: {', '.join(found)} are all inertial sensors; a scenario has exactly one (the INS "
                          "integrates one IMU)")
    known = ""
    if registry is not None:
        inertial = [c.id for c in registry if c.kind == "sensor" and isinstance(c.obj, type)
                    and hasattr(c.obj, "noise")]
        known = f" (registered inertial sensors: {', '.join(inertial) or 'none'})"
    raise ConfigError(f"sensors: no inertial sensor among [{', '.join(models) or 'none'}]; every strategy needs one"
                      f"{known}")


def compose(scenario: Scenario, strategy: Strategy, streams: RunStreams, registry, models: Mapping[str, Any]):
    """The strategy's propagator and aiding sources for a batch, ``(propagator, sources, setup)``: what the loop
    steps. The propagator's rates come from the scenario and its noise model from the simulated inertial sensor
    unless the strategy sets them. Needs no truth, so :func:`check_composes` can run it before anything is
    computed."""
    sc = scenario.data["scenario"]
    inertial = models[inertial_sensor_id(models, registry)]
    prop_params = dict(strategy.propagator.params)
    prop_params.setdefault("imu_rate_hz", sc["imu_rate_hz"])
    prop_params.setdefault("update_rate_hz", sc["filter_rate_hz"])
    noise = inertial.noise  # the filter's noise model is matched to the simulated inertial sensor unless overridden
    dt_imu = 1.0 / sc["imu_rate_hz"]
    prop_params.setdefault("acc_noise_psd", noise.acc_noise_psd(dt_imu))
    prop_params.setdefault("gyro_noise_psd", noise.gyro_noise_psd(dt_imu))
    prop_params.setdefault("acc_bias_walk_psd", noise.acc_bias_walk_psd)
    prop_params.setdefault("gyro_bias_walk_psd", noise.gyro_bias_walk_psd)
    propagator = registry.create("propagator", strategy.propagator.id, **prop_params)
    setup = RunSetup(streams.n_runs, streams, scenario.data, registry, propagator, models)
    sources = [registry.create("aiding", spec.id, setup=setup, **spec.params) for spec in strategy.aiding]
    return propagator, sources, setup


def error_layout(sources) -> ErrorLayout:
    """The error state of a strategy: the INS base blocks, then each aiding source's extra blocks in order."""
    return ErrorLayout(BASE_ERROR_BLOCKS).extended(tuple(block for src in sources
                                                         for block in getattr(src, "extra_states", ())))


def check_composes(scenario: Scenario, strategy: Strategy, registry, where: str):
    """Build the strategy's components for one run (no truth, nothing computed), the estimator included, so that a
    parameter a component refuses (a range, a missing sensor) is a ConfigError naming ``where`` before any work, not
    when its cell starts. Returns what :func:`compose` built and the estimator, ``(propagator, sources, setup,
    estimator)``, each for one run."""
    from navbench.errors import NavbenchError

    try:
        composed = compose(scenario, strategy, RunStreams(0, (0,), scenario.name), registry,
                           sensor_models(scenario, registry))
        layout = error_layout(composed[1])
        estimator = build_estimator(strategy, registry, layout, np.eye(layout.size)[None])
    except NavbenchError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return (*composed, estimator)


def build_estimator(strategy: Strategy, registry, layout: ErrorLayout, P0: np.ndarray):
    """The strategy's estimator for an error layout and its initial covariance ``P0 (N, n, n)``
    (:class:`~navbench.protocols.Estimator`; the registry's default when the strategy names none). A parameter the
    estimator refuses (a ValueError or TypeError when it is built) is a ConfigError naming the strategy's key."""
    spec = strategy.estimator_spec(registry)
    try:
        return registry.create("estimator", spec.id, layout=layout, P0=P0, **spec.params)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"strategies.{strategy.id}.estimator: {spec.id!r} refused {dict(spec.params)!r}: "
                          f"{exc}") from None


def relative_step_cost(sources, estimator=None) -> float:
    """A structural estimate of what one run-step of a strategy costs, relative to other strategies: ``n² (1 + s)``
    for an error state of ``n`` entries (the base blocks and the sources' extra states) and ``s`` aiding sources (the
    covariance prediction and one update per source each touch the n x n covariance), times the estimator's own
    ``relative_step_cost`` attribute where it declares one (its cost per run-step against the paper's EKF's; the
    ``ukf`` declares 6, 9 with its sigma update). For planning only (the order and size of a matrix's work units):
    it never changes a number. Measured against it (``benchmarks/matrix.md``): the paper's ``vd-l*`` cells cost 2.2x
    an ``unaided`` cell per run-step, the estimate says 1.9x."""
    n = error_layout(sources).size
    factor = float(getattr(estimator, "relative_step_cost", 1.0))
    return float(n * n * (1 + len(sources))) * factor


def initial_nav_state(scenario: Scenario, truth: Truth, streams: RunStreams) -> tuple[NavState, np.ndarray]:
    """The filter's initial estimate: truth at t = 0 plus Table III errors (stream ``init``); biases start at zero.

    Returns the nav state and the 1σ of the base error blocks' initial errors (15,) — the biases' 1σ is filled in by
    the caller from the IMU's specification.
    """
    spec = scenario.data["initial_error"]
    n = streams.n_runs
    draws = streams.normal("init", (9,))
    pos_sd, vel_sd, att_sd = spec["pos_sd_m"], spec["vel_sd_mps"], spec["att_sd_deg"] * DEG
    d_pos = pos_sd * draws[:, 0:3]
    d_vel = vel_sd * draws[:, 3:6]
    d_att = att_sd * draws[:, 6:9]
    nav = NavState(
        pos_e=truth.pos_e[0] + d_pos,
        vel_e=truth.vel_e[0] + d_vel,
        # R̂ = R̃(δλ) R  (paper eq. 6)
        mat_eb=so3.exp_so3(d_att) @ truth.mat_eb[0],
        bias_acc_b=np.zeros((n, 3)),
        bias_gyro_b=np.zeros((n, 3)),
    )
    sd = np.concatenate([np.full(3, pos_sd), np.full(3, vel_sd), np.full(3, att_sd), np.zeros(6)])
    return nav, sd


class NavigationSystem:
    """One strategy composed for one batch of runs. Build it, then :meth:`run`."""

    def __init__(
        self,
        scenario: Scenario,
        strategy: Strategy,
        truth: Truth,
        streams: RunStreams,
        registry,
        output_rate_hz: float = 10.0,
    ):
        self.scenario, self.strategy, self.truth, self.streams = scenario, strategy, truth, streams
        sc = scenario.data["scenario"]
        self.steps_per_update = int(round(sc["imu_rate_hz"] / sc["filter_rate_hz"]))
        self.dt = 1.0 / sc["filter_rate_hz"]
        self.n_steps = int(round(sc["duration_s"] * sc["filter_rate_hz"]))
        self.record_every = record_every(sc["filter_rate_hz"], output_rate_hz)

        models, self.sensors = measure_sensors(scenario, truth, streams, registry)
        inertial_id = inertial_sensor_id(models, registry)
        self.imu = self.sensors[inertial_id]
        noise = models[inertial_id].noise
        self.propagator, self.sources, _setup = compose(scenario, strategy, streams, registry, models)
        self.layout = error_layout(self.sources)
        self.stateful = [s for s in self.sources if isinstance(s, StatefulAidingSource) and s.extra_states]

        self.nav, base_sd = initial_nav_state(scenario, truth, streams)
        # Bias P₀ matched to the simulated IMU unless the propagator declares its own prior (a filter-side choice).
        prior = getattr(self.propagator, "bias_prior_sd", {})
        base_sd[9:12] = prior.get("bias_acc", noise.acc_bias_sd)
        base_sd[12:15] = prior.get("bias_gyro", noise.gyro_bias_sd)
        n, size = streams.n_runs, self.layout.size
        P0 = np.zeros((n, size, size))
        P0[:, :15, :15] = np.diag(base_sd**2)
        for src in self.stateful:
            for (row, col), cov in src.initial_covariance(self.nav).items():
                rs, cs = self.layout.slice(row), self.layout.slice(col)
                P0[:, rs, cs] = cov
                P0[:, cs, rs] = np.swapaxes(cov, -1, -2)
        #: The strategy's filter (kind ``estimator``; the paper's EKF unless the strategy names another).
        self.estimator = build_estimator(strategy, registry, self.layout, P0)
        self.estimator_id = strategy.estimator_spec(registry).id

    @property
    def ekf(self):
        """:attr:`estimator`, by its name from before the estimator kind (scripts and benchmarks read it)."""
        return self.estimator

    # ---------------------------------------------------------------------------------------------------------------
    def _true_error(self, i_imu: int) -> dict[str, np.ndarray]:
        """Estimate − truth at IMU sample index ``i_imu`` (a filter step's end), per error block: the propagator's
        error definition for the base blocks, each stateful source's for its own."""
        err = self.propagator.true_error(self.nav, self.truth, i_imu, self.imu)
        truth = self.truth
        for src in self.stateful:
            err.update(src.error_against_truth(truth, i_imu))
        return err

    def _linearization_point(self, i_imu: int) -> NavState:
        """Diagnostic (``linearize_at = "truth"``): the true nav state at IMU index ``i_imu``, (N runs)."""
        truth, n = self.truth, self.streams.n_runs
        return NavState(
            pos_e=np.broadcast_to(truth.pos_e[i_imu], (n, 3)).copy(),
            vel_e=np.broadcast_to(truth.vel_e[i_imu], (n, 3)).copy(),
            mat_eb=np.broadcast_to(truth.mat_eb[i_imu], (n, 3, 3)).copy(),
            bias_acc_b=self.imu.truth["bias_acc_b"][:, i_imu - 1].copy(),
            bias_gyro_b=self.imu.truth["bias_gyro_b"][:, i_imu - 1].copy(),
        )

    def _true_imu_step(self, i_imu: int, imu_step):
        """Diagnostic: ``imu_step`` with the readings compensated by the true biases instead of the estimated ones
        (``f_raw − b = f̂ + δb``; the sensor noise stays in, as in the model)."""
        from dataclasses import replace

        return replace(imu_step,
                       omega_b=imu_step.omega_b + self.nav.bias_gyro_b - self.imu.truth["bias_gyro_b"][:, i_imu - 1],
                       specific_force_b=imu_step.specific_force_b + self.nav.bias_acc_b
                       - self.imu.truth["bias_acc_b"][:, i_imu - 1])

    def _add_second_order_mean(self, imu_step) -> None:
        """Diagnostic (a propagator with ``second_order`` terms): the expected second-order error rates over this
        step, from the predicted P, added to the predicted error mean (a truncated second-order filter); the updates
        and the reset then carry it into the INS like any error estimate. Diverged runs stay frozen."""
        drift = self.propagator.second_order_drift(self.nav, imu_step, self.estimator.P[:, :15, :15])
        ok, dt, layout = ~self.estimator.diverged, self.dt, self.layout
        x = self.estimator.x
        x[ok, layout.slice("pos")] += (0.5 * dt * dt) * drift["vel"][ok]
        x[ok, layout.slice("vel")] += dt * drift["vel"][ok]
        x[ok, layout.slice("att")] += dt * drift["att"][ok]

    def run(self) -> BatchResult:
        n, layout, truth = self.streams.n_runs, self.layout, self.truth
        n_out = self.n_steps // self.record_every + 1
        time_out = np.arange(n_out) * self.record_every * self.dt
        arrays = {
            name: np.full((n, n_out, 3), np.nan, dtype=np.float32)
            for name in ("pos_err", "vel_err", "att_err", "euler_err", "pos_sd", "vel_sd", "att_sd")
        }
        arrays["nees"] = np.full((n, n_out), np.nan, dtype=np.float32)
        nis = {src.name: np.full((n, n_out), np.nan, dtype=np.float32) for src in self.sources}
        nis_dof = {src.name: np.zeros((n, n_out), dtype=np.int16) for src in self.sources}
        gated = {src.name: np.zeros(n, dtype=np.int32) for src in self.sources}
        diagnostics: dict[str, np.ndarray] = {}
        diverged_at = np.full(n, np.nan)
        # Optional estimator capabilities (Estimator's docstring): an error defined on the state (the invariant EKF's)
        # needs the INS estimate to turn its estimate into a correction and to judge a true error.
        reset_at = getattr(self.estimator, "reset_at", None)
        nees_at = getattr(self.estimator, "nees_at", None)

        # The truth's Euler angles at every recorded step, in one call (the same for every run; per record they were
        # a sizeable part of its cost at a few runs).
        truth_euler = so3.euler_from_mat(truth.mat_eb[np.arange(n_out) * (self.record_every * self.steps_per_update)])
        write_columns = _column_writer(arrays)

        def record(j: int, k: int) -> None:
            i_imu = k * self.steps_per_update
            err = self._true_error(i_imu)
            write_columns(j, self.nav.mat_eb, truth_euler[j], err, self.estimator.variances())
            full = np.concatenate([err[name] for name in layout.names], axis=1)
            arrays["nees"][:, j] = nees_at(self.nav, full) if nees_at is not None else self.estimator.nees(full)
            for src in self.sources:
                for name, value in getattr(src, "diagnostics", lambda _t, _i: {})(truth, i_imu).items():
                    if name not in diagnostics:
                        diagnostics[name] = np.full((n, n_out) + value.shape[1:], np.nan, dtype=np.float32)
                    diagnostics[name][:, j] = value

        record(0, 0)
        imu_vals = self.imu.values
        dtheta_all, dvel_all = imu_vals["dtheta_b"], imu_vals["dvel_b"]
        K, dt, record_every = self.steps_per_update, self.dt, self.record_every
        sensors, stateful = self.sensors, self.stateful
        propagator, estimator = self.propagator, self.estimator
        second_order = bool(getattr(propagator, "second_order", ()))
        at_truth = getattr(propagator, "linearize_at", "estimate") == "truth"
        nonlinear = getattr(estimator, "predict_nonlinear", None)  # an estimator that propagates errors itself
        # (The step's calls bound once: ~30 attribute lookups a step fewer, where a step is ~300 small calls.)
        propagate, error_model, correct = propagator.propagate, propagator.error_model, propagator.correct
        predict, update, reset = estimator.predict, estimator.update, estimator.reset
        for k in range(1, self.n_steps + 1):
            i0, i1 = (k - 1) * K, k * K
            nav_before = self.nav  # propagate returns a new state; this one stays the step's a-posteriori start
            self.nav, imu_step = propagate(nav_before, dtheta_all[:, i0:i1], dvel_all[:, i0:i1])
            nav = self.nav
            ctx = StepContext(k, k * dt, nav, imu_step, sensors, layout, propagator)
            if at_truth:  # diagnostic ideal EKF: the INS Jacobians at the true state
                models = [error_model(self._linearization_point(i1), self._true_imu_step(i1, imu_step))]
            else:
                models = [error_model(nav, imu_step)]
            if stateful:
                models += [src.propagate(ctx) for src in stateful]
            if nonlinear is not None:
                nonlinear(models, dt, PropagationStep(nav_before, dtheta_all[:, i0:i1], dvel_all[:, i0:i1],
                                                      propagator))
            else:
                predict(models, dt)
            if second_order:
                self._add_second_order_mean(imu_step)
            j = k // record_every if k % record_every == 0 else -1
            for src in self.sources:
                result = src.residual(ctx)
                if result is None:
                    continue
                stats = update(result)
                # count_nonzero, not .any(): a third of its µs on a few runs, where a step is ~300 numpy calls of
                # ~1 µs (also below and in the sources' valid tests); cheaper than the int += bool it saves.
                if np.count_nonzero(stats.gated):
                    gated[src.name] += stats.gated
                if j >= 0:
                    nis[src.name][:, j] = stats.nis
                    nis_dof[src.name][:, j] = np.where(stats.applied, result.z.shape[1], 0)
            dx = reset_at(nav) if reset_at is not None else reset()
            correct(nav, dx)
            for src in stateful:
                src.correct({b: dx[b] for b, _ in src.extra_states}, ctx)
            if np.count_nonzero(estimator.diverged):  # (one test at the common step: no run has diverged)
                newly = estimator.diverged & np.isnan(diverged_at)
                diverged_at[newly] = k * dt
            if j >= 0:
                record(j, k)

        arrays.update(diagnostics)
        return BatchResult(
            time_s=time_out,
            runs=self.streams.runs,
            arrays=arrays,
            nis=nis,
            nis_dof=nis_dof,
            diverged=self.estimator.diverged.copy(),
            diverged_at_s=diverged_at,
            nees_dof=layout.size,
            gated=gated,
            attrs={"strategy": self.strategy.id, "layout": list(layout.blocks),
                   "estimator": self.estimator_id,
                   # The sensors' declared outages travel with the results (JSON: {sensor id: [[t0, t1], ...]}).
                   "outages_s": json.dumps({sid: [list(w) for w in data.outages_s]
                                            for sid, data in self.sensors.items() if data.outages_s})},
        )


#: The recorded float32 ``(N, n_out, 3)`` arrays that one call of :func:`_column_writer`'s function fills, in order.
COLUMN_ARRAYS = ("pos_err", "vel_err", "att_err", "euler_err", "pos_sd", "vel_sd", "att_sd")


def write_columns_numpy(arrays: dict[str, np.ndarray], j: int, mat_eb: np.ndarray, euler_ref: np.ndarray,
                        err: dict[str, np.ndarray], var: np.ndarray) -> None:
    """Column ``j`` of the :data:`COLUMN_ARRAYS`: the errors ``err["pos"|"vel"|"att"]`` (N, 3); the Euler angles'
    error ``angle_wrap(euler_from_mat(mat_eb) − euler_ref)``; the standard deviations ``sqrt(max(var, 0))`` of
    the variances' first nine entries (``var (N, ≥ 9)``, the layout's pos, vel, att). The reference of the compiled
    :func:`navbench.simulation._record_kernels.write_columns` (the same float32 bits; the Euler errors to the
    rounding of the C library's atan2 and asin against numpy's)."""
    arrays["pos_err"][:, j] = err["pos"]
    arrays["vel_err"][:, j] = err["vel"]
    arrays["att_err"][:, j] = err["att"]
    arrays["euler_err"][:, j] = so3.angle_wrap(so3.euler_from_mat(mat_eb) - euler_ref)
    diag = np.sqrt(np.maximum(var[:, :9], 0.0))  # (clip's bits, a third of its µs)
    arrays["pos_sd"][:, j] = diag[:, 0:3]
    arrays["vel_sd"][:, j] = diag[:, 3:6]
    arrays["att_sd"][:, j] = diag[:, 6:9]


def _column_writer(arrays: dict[str, np.ndarray]):
    """``write(j, mat_eb, euler_ref, err, var)``: :func:`write_columns_numpy` into ``arrays``, by the compiled kernel
    (one call instead of ten assignments and their numpy calls, at every recorded step) where numba imports."""
    try:
        from navbench.simulation._record_kernels import write_columns as kernel
    except ImportError:
        return lambda j, mat_eb, euler_ref, err, var: write_columns_numpy(arrays, j, mat_eb, euler_ref, err, var)
    out = tuple(arrays[name] for name in COLUMN_ARRAYS)

    def write(j: int, mat_eb: np.ndarray, euler_ref: np.ndarray, err: dict[str, np.ndarray], var: np.ndarray) -> None:
        kernel(j, mat_eb, euler_ref, err["pos"], err["vel"], err["att"], var, *out)

    return write


__all__ = ["BatchResult", "NavigationSystem", "build_estimator", "check_composes", "compose", "error_layout",
           "inertial_sensor_id", "initial_nav_state", "is_inertial", "measure_sensors", "record_every",
           "relative_step_cost", "sensor_models"]
