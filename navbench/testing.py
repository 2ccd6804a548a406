"""Conformance kit for aiding sources, sensors, plants and estimators (like scikit-learn's ``check_estimator``).

Run every check on your source's factory (the callable you register with ``registry.add("aiding", ...)``)::

    from navbench.testing import check_aiding_source
    check_aiding_source(MyAiding, params={"sensor": "dvl"})      # raises AssertionError naming the failed checks

The kit builds a small context once per (scenario, n_runs, seed, duration): the paper scenario
(``benchmarks/morgado2014.toml``) cut to ``duration_s`` (default 10 s; outages and the current beyond it dropped),
its truth (``pipeline.get_truth``), every sensor measured for the batch, and a nav state per run equal to
the truth plus a small fixed random error (:data:`STATE_ERROR_SD`). Sources are built as
``factory(setup=RunSetup(...), **params)`` and stepped the way the navigation loop steps them: for each filter
step ``propagate(ctx)`` (stateful sources), ``residual(ctx)``, then ``correct`` with a zero estimate. A stateful
source starts one step before a check time, with its extra estimates set to truth + a small error through its own
``correct``. Checks (each also a function; :func:`all_checks` lists them):

``check_result_shapes``          AidingResult shapes and dtypes, H/cross_cov on known layout blocks, R symmetric PSD,
                                 finite z/H/R on valid runs.
``check_jacobian``               ``H`` against central finite differences of ``z`` (below).
``check_batch_independence``     run i alone (a batch of one built from run i's streams) equals run i in the batch.
``check_invalid_measurements``   NaN or missing samples of any non-IMU sensor give ``valid = False`` for that run (or
                                 leave it untouched when the source does not read that sensor), never NaN passed on.
``check_extra_states``           declared ``extra_states`` vs the blocks returned; stateful methods' shapes and the
                                 direct-feedback convention of ``correct`` (estimate − error).

Sign convention of the Jacobian check. ``z = measured − predicted(x̂)`` and ``z ≈ H δx`` with ``δx = x̂ − x``
(:class:`~navbench.protocols.AidingResult`), so moving the *estimate* by ``d`` (``p̂ + d``, ``R̂ → exp(d) R̂``, ``b̂ + d``,
extra estimates through ``correct(−d)``) moves the error by ``d`` and the residual by ``+H d``. E.g. a USBL range:
``p̂ + d`` shortens ``ρ̂ = s − p̂`` by ``uᵀd``, so ``z`` grows by ``uᵀd = H_pos d``.
Bias perturbations also change what the INS handed over: ``ImuStep.omega_b`` and ``specific_force_b`` are bias
*compensated* (``Σ(Δθ − h b̂)/T``), so they move by ``−d`` (:func:`perturb_state`).
An extra-state perturbation is applied before the step's ``propagate`` (so cached per-step quantities see it) and its
value at residual time is read back through ``error_against_truth``; the extra-block Jacobian is ``ΔZ ΔE⁻¹``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from navbench.config import content_hash, load_toml
from navbench.estimation import so3
from navbench.protocols import (
    BASE_ERROR_BLOCKS,
    AidingResult,
    ErrorLayout,
    ErrorModel,
    ImuStep,
    NavState,
    RunSetup,
    SensorData,
    StatefulAidingSource,
    StepContext,
    Truth,
)
from navbench.rng import RunStreams


def _paper_scenario_file() -> Path:
    """The paper's scenario file, package data of the ``navbench_morgado2014`` plugin (found without importing it),
    so the kit's default works from an installed wheel as from the source tree."""
    import importlib.util

    spec = importlib.util.find_spec("navbench_morgado2014")
    if spec is None or spec.origin is None:  # the plugin is not installed: make_context says "no such file"
        return Path("navbench_morgado2014 (not installed)") / "scenarios" / "morgado2014.toml"
    return Path(spec.origin).parent / "scenarios" / "morgado2014.toml"


#: The paper's scenario file (the kit's default scenario): the named scenario ``morgado2014``'s file.
DEFAULT_SCENARIO_FILE = _paper_scenario_file()

#: 1σ of the kit's nav-state error from truth, per base block (SI; att in rad). Small, so that Jacobians linearised
#: at the truth rather than at the estimate (e.g. the magnetometer's −[m_e×], eq. 9) agree with the estimate's
#: derivative to ~|δλ| ≈ 1e-3 relative, inside the default rtol; large enough to be a generic point.
STATE_ERROR_SD: dict[str, float] = {"pos": 1.0, "vel": 0.05, "att": 1e-3, "bias_acc": 1e-3, "bias_gyro": 1e-4}
#: 1σ of the error of a stateful source's extra estimates (block units).
EXTRA_ERROR_SD = 1e-3
#: Finite-difference steps per block: typical small errors (SI; att in rad). Central differences are exact for
#: quadratics; for the cubic term the relative error is ~(step / scale)², e.g. (0.05 m / 200 m)² for a USBL range.
FD_STEPS: dict[str, float] = {"pos": 0.05, "vel": 0.01, "att": 1e-3, "bias_acc": 1e-3, "bias_gyro": 1e-4}
EXTRA_FD_STEP = 1e-4

#: Default relative tolerance of the Jacobian check, per (run, residual row, state block) vector. A sign error gives
#: a relative error of 2, a factor error O(1); 1e-2 leaves room for a Jacobian taken at the truth rather than the
#: estimate (error ~ |x̂ − x| / scale ≈ 2e-3 at STATE_ERROR_SD) and for finite-difference model Jacobians inside a
#: source (~1e-8).
JACOBIAN_RTOL = 1e-2
#: Rounding floor of the Jacobian check, relative to the largest residual response of the run (response units):
#: residuals are differences of terms ≤ ~1e3 × the response, so rounding is ≲ 1e3·eps ≈ 2e-13 of it.
JACOBIAN_FLOOR = 1e-9
#: Batch independence: run i alone vs in the batch, relative to each array's magnitude (batched BLAS may round in a
#: different order, ~10 eps).
BATCH_RTOL = 1e-12

IMU_SENSOR = "imu"

__all__ = [
    "DEFAULT_SCENARIO_FILE",
    "KitContext",
    "Probe",
    "all_checks",
    "check_aiding_source",
    "ESTIMATOR_LAYOUT",
    "check_batch_independence",
    "check_estimator",
    "check_extra_states",
    "check_plant",
    "check_plant_batch_independence",
    "check_sensor",
    "check_sensor_batch_independence",
    "check_invalid_measurements",
    "check_jacobian",
    "check_result_shapes",
    "imu_step",
    "make_context",
    "perturb_state",
    "probe",
]


# ----------------------------------------------------------------------------------------------------------------
# The context
# ----------------------------------------------------------------------------------------------------------------


@dataclass
class KitContext:
    """Truth, sensors and per-run nav errors of one small scenario, shared by every check.

    errors {base block: (N, 3)} nav estimate − truth (att: δλ, e frame) · sensors {id: SensorData} for the batch.
    """

    scenario: Any  # navbench.simulation.scenario.Scenario
    registry: Any
    truth: Truth
    streams: RunStreams
    sensors: dict[str, SensorData]
    propagator: Any
    errors: dict[str, np.ndarray]
    steps_per_update: int
    dt: float  #: s, filter (moderate-speed) interval
    _extra_cache: dict[tuple, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def n_runs(self) -> int:
        return self.streams.n_runs

    @property
    def n_steps(self) -> int:
        return (self.truth.time_s.size - 1) // self.steps_per_update

    def setup(self) -> RunSetup:
        return RunSetup(self.n_runs, self.streams, self.scenario.data, self.registry, self.propagator)

    def subset(self, runs: Iterable[int]) -> KitContext:
        """The same context restricted to the given run positions (streams of those runs only)."""
        runs = list(runs)
        sensors = {
            sid: replace(
                data,
                values={k: v[runs] for k, v in data.values.items()},
                valid=data.valid[runs],
                truth={k: v[runs] for k, v in data.truth.items()},
            )
            for sid, data in self.sensors.items()
        }
        return replace(
            self,
            streams=self.streams.subset(runs),
            sensors=sensors,
            errors={k: v[runs] for k, v in self.errors.items()},
            _extra_cache={},
        )

    def extra_errors(self, extra_states: tuple[tuple[str, int], ...]) -> dict[str, np.ndarray]:
        """Per-run errors {extra block: (N, size)} of a stateful source's estimates (run i's draws: batch-free)."""
        key = tuple(extra_states)
        if key not in self._extra_cache:
            total = sum(size for _, size in extra_states)
            draws = EXTRA_ERROR_SD * self.streams.normal("conformance.extra", (max(total, 1),))
            out, start = {}, 0
            for name, size in extra_states:
                out[name] = draws[:, start:start + size]
                start += size
            self._extra_cache[key] = out
        return self._extra_cache[key]

    def truth_index(self, k: int) -> int:
        return k * self.steps_per_update

    def nav_at(self, k: int) -> NavState:
        """Truth at filter step k plus the fixed per-run errors; bias estimates = true biases + errors."""
        i, t, e = self.truth_index(k), self.truth, self.errors
        imu_truth = self.sensors[IMU_SENSOR].truth
        j = max(i - 1, 0)  # bias of the interval that ends at sample i (as navigation.py compares)
        return NavState(
            pos_e=t.pos_e[i] + e["pos"],
            vel_e=t.vel_e[i] + e["vel"],
            mat_eb=so3.exp_so3(e["att"]) @ t.mat_eb[i],  # R̂ = R̃(δλ) R
            bias_acc_b=imu_truth["bias_acc_b"][:, j] + e["bias_acc"],
            bias_gyro_b=imu_truth["bias_gyro_b"][:, j] + e["bias_gyro"],
        )

    def imu_at(self, k: int, nav: NavState) -> ImuStep:
        """What the INS hands over for the interval ending at step k, bias-compensated with ``nav``'s biases."""
        K = self.steps_per_update
        vals = self.sensors[IMU_SENSOR].values
        return imu_step(vals["dtheta_b"][:, (k - 1) * K:k * K], vals["dvel_b"][:, (k - 1) * K:k * K],
                        nav.bias_acc_b, nav.bias_gyro_b, self.dt)

    def step_context(self, k: int, layout: ErrorLayout, nav: NavState | None = None, imu: ImuStep | None = None,
                     sensors: Mapping[str, SensorData] | None = None) -> StepContext:
        nav = self.nav_at(k) if nav is None else nav
        imu = self.imu_at(k, nav) if imu is None else imu
        return StepContext(k, k * self.dt, nav, imu, self.sensors if sensors is None else sensors, layout)


def imu_step(dtheta_b: np.ndarray, dvel_b: np.ndarray, bias_acc_b: np.ndarray, bias_gyro_b: np.ndarray,
             dt: float) -> ImuStep:
    """The :class:`ImuStep` a strapdown INS hands over: raw increments (N, K, 3) and the mean bias-compensated rate
    and specific force ``Σ(Δ − h b̂)/T = ΣΔ/T − b̂`` (N, 3) (rad/s, m/s²) over the interval ``T = dt``."""
    return ImuStep(dtheta_b, dvel_b, dtheta_b.sum(axis=1) / dt - bias_gyro_b, dvel_b.sum(axis=1) / dt - bias_acc_b, dt)


_CONTEXTS: dict[tuple, KitContext] = {}


def _short_scenario(raw: Mapping[str, Any], duration_s: float) -> dict[str, Any]:
    """A copy of a raw scenario mapping cut to ``duration_s``: windows beyond it dropped or clipped."""
    data = copy.deepcopy({k: v for k, v in raw.items() if k not in ("matrix", "strategies")})
    data.setdefault("scenario", {})["duration_s"] = float(duration_s)
    current = data.get("truth", {}).get("current")
    if current and "start_s" in current:
        if current["start_s"] >= duration_s:
            data["truth"]["current"] = {"speed_mps": 0.0}
        else:
            current["end_s"] = min(float(current.get("end_s", duration_s)), duration_s)
    for table in data.get("sensors", {}).values():
        if isinstance(table, dict) and "outages_s" in table:
            table["outages_s"] = [[t0, min(t1, duration_s)] for t0, t1 in table["outages_s"] if t0 < duration_s]
    return data


def make_context(scenario: Any = None, n_runs: int = 4, seed: int = 0, duration_s: float = 10.0,
                 registry=None, propagator: str = "strapdown") -> KitContext:
    """The kit's context (cached per arguments): ``scenario`` is a path, a raw TOML mapping, a resolved
    :class:`~navbench.simulation.scenario.Scenario` or ``None`` (the paper's scenario)."""
    from navbench.plugins import load_registry
    from navbench.simulation.pipeline import get_truth
    from navbench.simulation.scenario import Scenario, resolve_scenario

    registry = load_registry() if registry is None else registry
    if scenario is None:
        scenario = DEFAULT_SCENARIO_FILE
    raw = (load_toml(scenario) if isinstance(scenario, (str, Path))
           else dict(scenario.data) if isinstance(scenario, Scenario) else scenario)
    data = _short_scenario(raw, duration_s)
    key = (content_hash(data), n_runs, seed, id(registry), propagator)
    if key in _CONTEXTS:
        return _CONTEXTS[key]
    resolved = resolve_scenario(data, registry, source="navbench.testing")
    if IMU_SENSOR not in resolved.data["sensors"]:
        raise ValueError("the kit's scenario needs a [sensors.imu] table (the INS every source is stepped with)")
    truth = get_truth(resolved, registry)
    streams = RunStreams(seed, tuple(range(n_runs)), resolved.name)
    sensors = {sid: registry.create("sensor", sid, **params).measure(truth, streams)
               for sid, params in resolved.data["sensors"].items()}
    sc = resolved.data["scenario"]
    imu_spec = registry.create("sensor", IMU_SENSOR, **resolved.data["sensors"][IMU_SENSOR])
    dt_imu = 1.0 / sc["imu_rate_hz"]
    noise = imu_spec.noise  # the same filter noise model as navigation.py composes
    prop = registry.create("propagator", propagator, imu_rate_hz=sc["imu_rate_hz"],
                           update_rate_hz=sc["filter_rate_hz"], acc_noise_psd=noise.acc_noise_psd(dt_imu),
                           gyro_noise_psd=noise.gyro_noise_psd(dt_imu))
    draws = streams.normal("conformance.nav", (15,))
    errors = {name: STATE_ERROR_SD[name] * draws[:, 3 * b:3 * b + 3] for b, (name, _) in enumerate(BASE_ERROR_BLOCKS)}
    ctx = KitContext(resolved, registry, truth, streams, sensors, prop, errors,
                     int(round(sc["imu_rate_hz"] / sc["filter_rate_hz"])), 1.0 / sc["filter_rate_hz"])
    _CONTEXTS[key] = ctx
    return ctx


# ----------------------------------------------------------------------------------------------------------------
# Stepping a source
# ----------------------------------------------------------------------------------------------------------------


def _is_stateful(source) -> bool:
    return bool(getattr(source, "extra_states", ())) and isinstance(source, StatefulAidingSource)


def _layout(source) -> ErrorLayout:
    return ErrorLayout(BASE_ERROR_BLOCKS).extended(tuple(getattr(source, "extra_states", ())))


def _copy_state(value):
    """Arrays copied, containers rebuilt, anything else shared (treated as immutable configuration: a plant model)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, dict):
        return {k: _copy_state(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_copy_state(v) for v in value) if not hasattr(value, "_fields") else value
    return value


def _clone(source):
    """A copy of a source's state to replay a step from: ``copy.deepcopy``, or, when that fails (e.g. a plant that
    holds a mappingproxy), a shallow copy whose array and container attributes are copied (:func:`_copy_state`)."""
    try:
        return copy.deepcopy(source)
    except Exception:  # noqa: BLE001 (any failure: fall back to copying the mutable state only)
        clone = copy.copy(source)
        for key, value in vars(source).items():
            setattr(clone, key, _copy_state(value))
        return clone


def _name(source) -> str:
    return str(getattr(source, "name", type(source).__name__))


def perturb_state(nav: NavState, imu: ImuStep, block: str, delta: np.ndarray) -> tuple[NavState, ImuStep]:
    """Move the estimate so that the error of base ``block`` grows by ``delta`` (N, 3) (see the module doc).

    pos/vel: ``+delta`` · att: ``R̂ → exp(delta) R̂`` · biases: ``b̂ + delta`` and the compensated ImuStep ``−delta``.
    """
    nav = nav.copy()
    if block == "pos":
        nav.pos_e = nav.pos_e + delta
    elif block == "vel":
        nav.vel_e = nav.vel_e + delta
    elif block == "att":
        nav.mat_eb = so3.exp_so3(delta) @ nav.mat_eb
    elif block == "bias_acc":
        nav.bias_acc_b = nav.bias_acc_b + delta
        imu = replace(imu, specific_force_b=imu.specific_force_b - delta)
    elif block == "bias_gyro":
        nav.bias_gyro_b = nav.bias_gyro_b + delta
        imu = replace(imu, omega_b=imu.omega_b - delta)
    else:
        raise KeyError(f"{block!r} is not a base error block")
    return nav, imu


@dataclass
class Probe:
    """A source stopped just before filter step ``k``, where its residual has at least one valid run.

    ``before``: the source's state before the step (cloned for every trial) · ``prev``: the previous step's context
    (the one its last ``correct`` saw) · ``result``: the clean residual · ``extra_err``: its extra errors at step k.
    """

    kit: KitContext
    before: Any
    k: int
    prev: StepContext | None
    layout: ErrorLayout
    result: AidingResult
    extra_err: dict[str, np.ndarray]

    @property
    def stateful(self) -> bool:
        return _is_stateful(self.before)

    def evaluate(self, nav: NavState | None = None, imu: ImuStep | None = None,
                 sensors: Mapping[str, SensorData] | None = None,
                 extra_delta: Mapping[str, np.ndarray] | None = None) -> tuple[AidingResult | None, dict]:
        """Replay step k from :attr:`before` with a modified nav state / ImuStep / sensor data, and extra estimates
        moved by ``extra_delta`` {block: (N, size)} before the step. Returns the residual and the extra errors."""
        src = _clone(self.before)
        if extra_delta:
            dx = {name: -np.asarray(extra_delta.get(name, np.zeros((self.kit.n_runs, size))), float)
                  for name, size in src.extra_states}
            src.correct(dx, self.prev)  # correct applies estimate − dx
        ctx = self.kit.step_context(self.k, self.layout, nav, imu, sensors)
        if self.stateful:
            src.propagate(ctx)
        result = src.residual(ctx)
        err = src.error_against_truth(self.kit.truth, self.kit.truth_index(self.k)) if self.stateful else {}
        return result, err

    def jacobian(self, block: str, step: float | None = None) -> np.ndarray:
        """Central-difference ``∂z/∂δx_block`` (N, m, size) at step k (NaN rows where a trial is invalid).

        Extra blocks are perturbed through the source's own ``correct`` one step earlier, so the step's propagation
        may carry a perturbation of one extra block into another (the current into ω̂): the Jacobian is solved
        jointly over all extra blocks, ``ΔZ = J ΔE`` with ``ΔE`` read back from ``error_against_truth``, and the
        columns of ``block`` are returned.
        """
        kit = self.kit
        base = block in dict(BASE_ERROR_BLOCKS)
        if base:
            step = FD_STEPS[block] if step is None else step
            nav0 = kit.nav_at(self.k)
            imu0 = kit.imu_at(self.k, nav0)
            size = dict(self.layout.blocks)[block]
            return np.stack([self._difference(lambda d: self.evaluate(*perturb_state(nav0, imu0, block, d))[0],
                                              size, j, step)[0] for j in range(size)], axis=2) / step
        step = EXTRA_FD_STEP if step is None else step
        extras = [(name, size) for name, size in self.layout.blocks if name not in dict(BASE_ERROR_BLOCKS)]
        columns, dz, de = {}, [], []
        for name, size in extras:
            columns[name] = slice(len(dz), len(dz) + size)
            for j in range(size):
                z_diff, e_diff = self._difference(lambda d, name=name: self.evaluate(extra_delta={name: d}),
                                                  size, j, step, extras)
                dz.append(z_diff)
                de.append(e_diff)
        dz, de = np.stack(dz, axis=2), np.stack(de, axis=2)  # (N, m, E), (N, E, E)
        try:  # ΔZ = J ΔE  →  J = ΔZ ΔE⁻¹ (ΔE ≈ Φ step: how the step's own propagation carried the perturbation)
            jac = np.linalg.solve(np.swapaxes(de, 1, 2), np.swapaxes(dz, 1, 2)).swapaxes(1, 2)
        except np.linalg.LinAlgError:
            raise AssertionError(f"perturbing extra block {block!r} through correct() did not move "
                                 "error_against_truth() independently in every component") from None
        return jac[:, :, columns[block]]

    def _difference(self, evaluate, size: int, j: int, step: float, extras=None):
        """Half the difference of the residual (and, for extra blocks, of every extra error) at ±step on column j."""
        n = self.kit.n_runs
        sides = []
        for sign in (1.0, -1.0):
            delta = np.zeros((n, size))
            delta[:, j] = sign * step
            out = evaluate(delta)
            res, err = out if extras is not None else (out, None)
            if res is None:
                raise AssertionError(f"step {self.k}: residual() returned None after a perturbation by "
                                     f"{sign * step:g} (it had a result before)")
            z = np.where(res.valid[:, None], res.z, np.nan)
            e = np.concatenate([err[name] for name, _ in extras], axis=1) if extras is not None else None
            sides.append((z, e))
        z_diff = 0.5 * (sides[0][0] - sides[1][0])
        e_diff = 0.5 * (sides[0][1] - sides[1][1]) if extras is not None else None
        return z_diff, e_diff


def probe(factory: Callable[..., Any], kit: KitContext, params: Mapping[str, Any] | None = None,
          time_s: float = 1.0, max_search_s: float = 2.0, source=None, at_step: int | None = None) -> Probe:
    """Build the source (or use ``source``, freshly built), step it to the first filter step at or after ``time_s``
    where it returns a residual with a valid run, and stop there. ``at_step``: stop at exactly that filter step
    instead, whatever the residual (``Probe.result`` may then be None or have no valid run)."""
    src = factory(setup=kit.setup(), **dict(params or {})) if source is None else source
    stateful = _is_stateful(src)
    layout = _layout(src)
    k = max(int(round(time_s / kit.dt)), 2)
    last = min(k + int(round(max_search_s / kit.dt)), kit.n_steps) if at_step is None else at_step
    prev = None
    if stateful:
        prev = kit.step_context(k - 1, layout)
        src.initial_covariance(prev.nav)
        target = kit.extra_errors(src.extra_states)
        err = src.error_against_truth(kit.truth, kit.truth_index(k - 1))
        src.correct({name: err[name] - target[name] for name, _ in src.extra_states}, prev)
    for step in range(k, last + 1):
        before = _clone(src) if stateful else src
        ctx = kit.step_context(step, layout)
        if stateful:
            src.propagate(ctx)
        result = src.residual(ctx)
        if result is not None and not isinstance(result, AidingResult):
            raise AssertionError(f"residual() returned {type(result).__name__}, expected AidingResult or None")
        if (result is not None and np.any(np.asarray(result.valid))) or step == at_step:
            err = src.error_against_truth(kit.truth, kit.truth_index(step)) if stateful else {}
            return Probe(kit, before, step, prev, layout, result, err)
        if stateful:
            src.correct({name: np.zeros((kit.n_runs, size)) for name, size in src.extra_states}, ctx)
            prev = ctx
    raise AssertionError(f"no residual with a valid run in [{time_s}, {last * kit.dt:g}] s of the kit's scenario")


# ----------------------------------------------------------------------------------------------------------------
# Checks
# ----------------------------------------------------------------------------------------------------------------


def _fail(check: str, source, message: str) -> AssertionError:
    return AssertionError(f"{check}: aiding source {_name(source)!r}: {message}")


def _probes(factory, kit, params, times_s) -> list[Probe]:
    return [probe(factory, kit, params, t) for t in times_s]


def _kit(kit, scenario, n_runs, seed) -> KitContext:
    return make_context(scenario, n_runs, seed) if kit is None else kit


def _result_problems(result: AidingResult, layout: ErrorLayout, n: int) -> list[str]:
    """Shape, dtype and value problems of one AidingResult (empty when it conforms)."""
    out = []
    z, valid = result.z, result.valid
    if not isinstance(z, np.ndarray) or z.ndim != 2 or z.shape[0] != n or z.shape[1] < 1:
        return [f"z must be a (N={n}, m) array, got {getattr(z, 'shape', type(z))}"]
    m = z.shape[1]
    if z.dtype != np.float64:
        out.append(f"z dtype {z.dtype}, expected float64")
    if not isinstance(valid, np.ndarray) or valid.dtype != bool or valid.shape != (n,):
        out.append(f"valid must be a (N={n},) bool array, got {getattr(valid, 'dtype', type(valid))} "
                   f"{getattr(valid, 'shape', '')}")
        return out
    sizes = dict(layout.blocks)
    if not result.H:
        out.append("H has no blocks")
    for name, blocks, shape_of in (("H", result.H, lambda s: (n, m, s)), ("cross_cov", result.cross_cov,
                                                                           lambda s: (n, s, m))):
        for block, arr in blocks.items():
            if block not in sizes:
                out.append(f"{name}[{block!r}]: not a block of the layout {list(layout.names)} "
                           "(undeclared extra state?)")
                continue
            arr = np.asarray(arr)
            if arr.shape != shape_of(sizes[block]):
                out.append(f"{name}[{block!r}] shape {arr.shape}, expected {shape_of(sizes[block])}")
            elif arr.dtype != np.float64:
                out.append(f"{name}[{block!r}] dtype {arr.dtype}, expected float64")
            elif not np.all(np.isfinite(arr[valid])):
                out.append(f"{name}[{block!r}] has non-finite values on valid runs")
    R = np.asarray(result.R)
    if R.shape != (n, m, m):
        out.append(f"R shape {R.shape}, expected {(n, m, m)}")
    elif R.dtype != np.float64:
        out.append(f"R dtype {R.dtype}, expected float64")
    elif not np.all(np.isfinite(R[valid])):
        out.append("R has non-finite values on valid runs")
    else:
        Rv = R[valid]
        scale = np.max(np.abs(Rv)) if Rv.size else 0.0
        if np.max(np.abs(Rv - np.swapaxes(Rv, 1, 2)), initial=0.0) > 1e-12 * scale:
            out.append("R is not symmetric (beyond 1e-12 relative)")
        elif Rv.size and np.min(np.linalg.eigvalsh(Rv)) < -1e-12 * scale:  # rounding of a PSD matrix: ~m·eps·|R|
            out.append(f"R is not positive semi-definite (min eigenvalue {np.min(np.linalg.eigvalsh(Rv)):.3g})")
    if not np.all(np.isfinite(z[valid])):
        out.append("z has NaN/inf on runs marked valid")
    gate = result.gate
    if not (isinstance(gate, (float, int, np.floating)) and gate > 0):
        out.append(f"gate = {gate!r}: must be a positive float (inf: no gating)")
    return out


def check_result_shapes(factory, kit: KitContext | None = None, params=None, *, times_s=(1.0, 7.0),
                        scenario=None, n_runs: int = 4, seed: int = 0) -> None:
    """AidingResult layout: z (N, m) float64, H {layout block: (N, m, size)}, R (N, m, m) symmetric PSD,
    valid (N,) bool, cross_cov {layout block: (N, size, m)}, finite on valid runs."""
    kit = _kit(kit, scenario, n_runs, seed)
    for pr in _probes(factory, kit, params, times_s):
        problems = _result_problems(pr.result, pr.layout, kit.n_runs)
        if problems:
            raise _fail("check_result_shapes", pr.before, f"at t = {pr.k * kit.dt:g} s: " + "; ".join(problems))


def check_jacobian(factory, kit: KitContext | None = None, params=None, *, times_s=(1.0, 7.0),
                   rtol: float = JACOBIAN_RTOL, scenario=None, n_runs: int = 4, seed: int = 0) -> None:
    """``H`` against central finite differences of ``z`` for every layout block, at the kit's random states.

    Per run, residual row and block, with ``J`` the difference quotient at the block's step and ``J₂`` at twice it:
    ``‖J − H‖ ≤ rtol·max(‖J‖, ‖H‖) + ‖J − J₂‖ + floor``. ``‖J − J₂‖`` ≈ 3× the truncation error of ``J`` (central
    differences: error ∝ step²), so a curved residual is not blamed on H; ``floor`` is :data:`JACOBIAN_FLOOR` times
    the run's largest response (rounding). A block missing from ``H`` counts as zero, except the blocks a source lists
    in its optional ``neglected_blocks`` attribute (a dependence its model omits on purpose): those are not compared
    and must be absent from ``H``.
    """
    kit = _kit(kit, scenario, n_runs, seed)
    for pr in _probes(factory, kit, params, times_s):
        valid = pr.result.valid
        n, m = pr.result.z.shape
        quotients = {}
        for block, _size in pr.layout.blocks:
            step = FD_STEPS.get(block, EXTRA_FD_STEP)
            quotients[block] = (step, pr.jacobian(block, step), pr.jacobian(block, 2.0 * step))
        largest = np.max([np.nan_to_num(np.linalg.norm(J, axis=2) * step)
                          for step, J, _ in quotients.values()], axis=(0, 2))  # (N,) response units
        neglected = tuple(getattr(pr.before, "neglected_blocks", ()))
        for block, (step, J, J2) in quotients.items():
            if block in neglected:  # omitted from H on purpose (e.g. a loosely-coupled fix's attitude): must be absent
                if block in pr.result.H:
                    raise _fail("check_jacobian", pr.before, f"declares block {block!r} in neglected_blocks but "
                                "its H has that block")
                continue
            H = np.asarray(pr.result.H.get(block, np.zeros((n, m, J.shape[2]))))
            err = np.linalg.norm(J - H, axis=2)
            allowed = (rtol * np.maximum(np.linalg.norm(J, axis=2), np.linalg.norm(H, axis=2))
                       + np.linalg.norm(J - J2, axis=2) + JACOBIAN_FLOOR * largest[:, None] / step)
            bad = valid[:, None] & ~(err <= allowed)  # NaN (a trial turned invalid) fails too
            if np.any(bad):
                r, i = np.argwhere(bad)[0]
                raise _fail("check_jacobian", pr.before,
                            f"at t = {pr.k * kit.dt:g} s, run {r}, residual row {i}, block {block!r}: "
                            f"H = {np.array2string(H[r, i], precision=6)}, finite differences give "
                            f"{np.array2string(J[r, i], precision=6)} (|error| {err[r, i]:.3g} > allowed "
                            f"{allowed[r, i]:.3g}; convention: z(x̂ + d) − z(x̂) ≈ +H d)")


def _compare(a, b, what: str) -> str | None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return f"{what}: shape {b.shape} alone vs {a.shape} in the batch"
    scale = max(1.0, float(np.max(np.abs(a), initial=0.0)))
    diff = np.abs(a - b)
    if not np.all((diff <= BATCH_RTOL * scale) | (np.isnan(a) & np.isnan(b))):
        return f"{what}: differs by {np.nanmax(diff):.3g} (scale {scale:.3g})"
    return None


def _result_diff(batch: AidingResult, alone: AidingResult, run: int, only_run=False) -> list[str]:
    """Differences between run ``run`` of ``batch`` and run 0 of ``alone`` (or run ``run`` of both)."""
    j = run if only_run else 0
    out = []
    if not np.array_equal(batch.valid[run], alone.valid[j]):
        out.append(f"valid {bool(batch.valid[run])} in the batch vs {bool(alone.valid[j])}")
    for what, x, y in (("H", batch.H, alone.H), ("cross_cov", batch.cross_cov, alone.cross_cov)):
        if set(x) != set(y):
            out.append(f"{what} blocks {sorted(x)} in the batch vs {sorted(y)}")
            continue
        out += [p for key in x if (p := _compare(np.asarray(x[key])[run], np.asarray(y[key])[j],
                                                 f"{what}[{key!r}]"))]
    out += [p for what, x, y in (("z", batch.z, alone.z), ("R", batch.R, alone.R))
            if (p := _compare(np.asarray(x)[run], np.asarray(y)[j], what))]
    return out


def check_batch_independence(factory, kit: KitContext | None = None, params=None, *, times_s=(1.0,),
                             runs: Iterable[int] | None = None, scenario=None, n_runs: int = 4, seed: int = 0) -> None:
    """Run i's residual from a batch of one (its own streams, sensors and nav state) equals run i's residual in the
    batch to :data:`BATCH_RTOL` (z, H, R, cross_cov, valid), at the step where the batch first has a valid run. A
    run may be invalid there (a source whose validity differs per run, e.g. random bottom-lock dropouts): then it
    must be invalid alone too, and nothing else is compared."""
    kit = _kit(kit, scenario, n_runs, seed)
    for t in times_s:
        batch = probe(factory, kit, params, t)
        for run in range(kit.n_runs) if runs is None else runs:
            sub = kit.subset([run])
            alone = probe(factory, sub, params, t, at_step=batch.k)
            valid_in_batch = bool(np.asarray(batch.result.valid)[run])
            valid_alone = alone.result is not None and bool(np.asarray(alone.result.valid)[0])
            if valid_in_batch != valid_alone:
                raise _fail("check_batch_independence", batch.before,
                            f"at t = {batch.k * kit.dt:g} s, run {run} is {'valid' if valid_alone else 'invalid'} "
                            f"alone and {'valid' if valid_in_batch else 'invalid'} in the batch of {kit.n_runs}")
            if not valid_in_batch:
                continue
            problems = _result_diff(batch.result, alone.result, run)
            if problems:
                raise _fail("check_batch_independence", batch.before,
                            f"at t = {batch.k * kit.dt:g} s, run {run} alone vs in the batch of {kit.n_runs}: "
                            + "; ".join(problems))


def _inject(sensors: Mapping[str, SensorData], sensor_id: str, runs, missing: bool) -> dict[str, SensorData]:
    """A copy of the sensor data with NaN values for ``runs`` of ``sensor_id`` (and ``valid = False`` if missing)."""
    data = sensors[sensor_id]
    values = {}
    for key, arr in data.values.items():
        arr = np.array(arr, copy=True)
        if np.issubdtype(arr.dtype, np.floating):
            arr[runs] = np.nan
        values[key] = arr
    valid = data.valid.copy()
    if missing:
        valid[runs] = False
    return {**sensors, sensor_id: replace(data, values=values, valid=valid)}


def check_invalid_measurements(factory, kit: KitContext | None = None, params=None, *, times_s=(1.0,),
                               scenario=None, n_runs: int = 4, seed: int = 0) -> None:
    """For every non-IMU sensor, NaN values (``valid`` untouched) and missing samples (``valid = False``, values NaN)
    of one run: that run becomes ``valid = False`` or is unchanged (the source does not read that sensor), the
    other runs are unchanged, and nothing non-finite reaches a valid run. With every run missing, ``residual`` returns
    ``None`` or no valid run."""
    kit = _kit(kit, scenario, n_runs, seed)
    check = "check_invalid_measurements"
    for t in times_s:
        pr = probe(factory, kit, params, t)
        clean = pr.result
        run = int(np.flatnonzero(clean.valid)[-1])
        others = [r for r in range(kit.n_runs) if r != run]
        for sensor_id in kit.sensors:
            if sensor_id == IMU_SENSOR:  # the INS's input: a NaN there is the propagator's and the filter's concern
                continue
            for missing in (False, True):
                how = f"{'missing' if missing else 'NaN'} {sensor_id!r} data of run {run}"
                res, _ = pr.evaluate(sensors=_inject(kit.sensors, sensor_id, [run], missing))
                if res is None:
                    if others and np.any(clean.valid[others]):
                        raise _fail(check, pr.before, f"{how}: residual() returned None, dropping the other runs")
                    continue
                problems = _result_problems(res, pr.layout, kit.n_runs)
                if problems:
                    raise _fail(check, pr.before, f"{how}: " + "; ".join(problems))
                if res.valid[run] and _result_diff(clean, res, run, only_run=True):
                    raise _fail(check, pr.before, f"{how}: the run stays valid but its residual changed: "
                                + "; ".join(_result_diff(clean, res, run, only_run=True)))
                for r in others:
                    diff = _result_diff(clean, res, r, only_run=True)
                    if diff:
                        raise _fail(check, pr.before, f"{how}: run {r} changed: " + "; ".join(diff))
            res, _ = pr.evaluate(sensors=_inject(kit.sensors, sensor_id, slice(None), True))
            if res is not None:
                problems = _result_problems(res, pr.layout, kit.n_runs)
                if problems:
                    raise _fail(check, pr.before, f"every run missing {sensor_id!r}: " + "; ".join(problems))


def _model_problems(model: ErrorModel, extra: dict[str, int], layout: ErrorLayout, n: int) -> list[str]:
    out = []
    sizes = dict(layout.blocks)
    if not isinstance(model, ErrorModel):
        return [f"propagate() returned {type(model).__name__}, expected ErrorModel"]
    for (row, col), arr in model.F.items():
        if row not in extra:
            out.append(f"F[({row!r}, {col!r})]: rows of a block the source does not own")
        elif col not in sizes:
            out.append(f"F[({row!r}, {col!r})]: column block not in the layout")
        elif np.shape(arr)[-2:] != (extra[row], sizes[col]) or np.ndim(arr) not in (2, 3) or (
                np.ndim(arr) == 3 and np.shape(arr)[0] != n):
            out.append(f"F[({row!r}, {col!r})] shape {np.shape(arr)}, expected (N={n}, {extra[row]}, {sizes[col]})")
        elif not np.all(np.isfinite(arr)):
            out.append(f"F[({row!r}, {col!r})] is not finite")
    for (row, noise), arr in model.G.items():
        if row not in extra:
            out.append(f"G[({row!r}, {noise!r})]: rows of a block the source does not own")
        elif noise not in model.psd:
            out.append(f"G[({row!r}, {noise!r})]: noise without a psd entry")
        elif np.shape(arr)[-2:] != (extra[row], np.shape(model.psd[noise])[-1]):
            out.append(f"G[({row!r}, {noise!r})] shape {np.shape(arr)} does not match psd {np.shape(model.psd[noise])}")
    for noise, psd in model.psd.items():
        if not (np.all(np.isfinite(psd)) and np.all(np.asarray(psd) >= 0)):
            out.append(f"psd[{noise!r}] must be finite and >= 0")
    return out


def check_extra_states(factory, kit: KitContext | None = None, params=None, *, times_s=(1.0,),
                       scenario=None, n_runs: int = 4, seed: int = 0) -> None:
    """``extra_states`` well formed and consistent with the blocks returned; for stateful sources the shapes of
    ``initial_covariance``, ``propagate`` (rows of its own blocks only), ``error_against_truth``, and that
    ``correct(dx)`` moves the estimates by ``−dx`` (direct feedback: estimate − error)."""
    kit = _kit(kit, scenario, n_runs, seed)
    check = "check_extra_states"
    src = factory(setup=kit.setup(), **dict(params or {}))
    extra_states = getattr(src, "extra_states", None)
    if not isinstance(extra_states, tuple) or not all(
            isinstance(b, tuple) and len(b) == 2 and isinstance(b[0], str) and isinstance(b[1], int) and b[1] > 0
            for b in extra_states):
        raise _fail(check, src, f"extra_states = {extra_states!r}: must be a tuple of (name, size > 0) pairs")
    try:
        layout = _layout(src)
    except ValueError as exc:
        raise _fail(check, src, f"extra_states clash with the base blocks: {exc}") from None
    extra = dict(extra_states)
    n = kit.n_runs
    if extra and not isinstance(src, StatefulAidingSource):
        raise _fail(check, src, f"declares extra states {list(extra)} but lacks StatefulAidingSource methods "
                    "(initial_covariance, propagate, correct, error_against_truth)")
    for t in times_s:
        pr = probe(factory, kit, params, t)
        used = set(pr.result.H) | set(pr.result.cross_cov)
        unknown = used - set(layout.names)
        if unknown:
            raise _fail(check, src, f"the residual uses blocks {sorted(unknown)} that neither the base layout nor "
                        "extra_states declares")
        if not extra:
            continue
        fresh = factory(setup=kit.setup(), **dict(params or {}))
        cov = fresh.initial_covariance(kit.nav_at(pr.k - 1))
        for (row, col), arr in cov.items():
            if row not in extra or col not in layout.names:
                raise _fail(check, src, f"initial_covariance key ({row!r}, {col!r}): row must be an extra block")
            if np.shape(arr) != (n, extra[row], dict(layout.blocks)[col]):
                raise _fail(check, src, f"initial_covariance[({row!r}, {col!r})] shape {np.shape(arr)}, expected "
                            f"{(n, extra[row], dict(layout.blocks)[col])}")
        for name, _size in extra_states:
            block = cov.get((name, name))
            if block is None:
                raise _fail(check, src, f"initial_covariance has no ({name!r}, {name!r}) block")
            if (np.max(np.abs(block - np.swapaxes(block, 1, 2))) > 1e-12 * np.max(np.abs(block), initial=1e-300)
                    or np.min(np.linalg.eigvalsh(block)) < -1e-12 * np.max(np.abs(block))):
                raise _fail(check, src, f"initial_covariance[({name!r}, {name!r})] is not symmetric PSD")
        live = _clone(pr.before)
        ctx = kit.step_context(pr.k, layout)
        problems = _model_problems(live.propagate(ctx), extra, layout, n)
        if problems:
            raise _fail(check, src, "propagate(): " + "; ".join(problems))
        live.residual(ctx)
        index = kit.truth_index(pr.k)
        err = live.error_against_truth(kit.truth, index)
        if set(err) != set(extra) or any(np.shape(err[b]) != (n, s) for b, s in extra_states):
            raise _fail(check, src, f"error_against_truth() gave {({b: np.shape(v) for b, v in err.items()})}, "
                        f"expected {({b: (n, s) for b, s in extra_states})}")
        rng = np.random.default_rng(0)
        dx = {b: EXTRA_ERROR_SD * rng.standard_normal((n, s)) for b, s in extra_states}
        live.correct(dx, ctx)
        after = live.error_against_truth(kit.truth, index)
        for b, _ in extra_states:
            # estimate − dx: the error moves by exactly −dx, up to rounding of the estimate (~eps·|x̂|).
            if not np.allclose(after[b] - err[b], -dx[b], rtol=1e-9, atol=1e-12):
                raise _fail(check, src, f"correct({{{b!r}: dx}}) changed error_against_truth by "
                            f"{np.array2string((after[b] - err[b])[0], precision=4)} for run 0, expected −dx = "
                            f"{np.array2string(-dx[b][0], precision=4)} (direct feedback: estimate − dx)")


def all_checks() -> list[Callable[..., None]]:
    """Every check of the kit, in the order :func:`check_aiding_source` runs them."""
    return [check_result_shapes, check_extra_states, check_jacobian, check_batch_independence,
            check_invalid_measurements]


def check_aiding_source(factory: Callable[..., Any], scenario: Any = None, n_runs: int = 4, seed: int = 0,
                        params: Mapping[str, Any] | None = None, *, duration_s: float = 10.0, registry=None,
                        checks: Iterable[Callable[..., None]] | None = None) -> None:
    """Run every check (or ``checks``) on ``factory``; raise one AssertionError listing each failed check.

    ``scenario``: a path, a raw TOML mapping or a Scenario (default: the paper's), cut to ``duration_s``.
    ``params``: keyword parameters for the factory, as a strategy's ``aiding`` entry would give them.
    """
    kit = make_context(scenario, n_runs, seed, duration_s, registry)
    failures = []
    for check in all_checks() if checks is None else checks:
        try:
            check(factory, kit, params)
        except AssertionError as exc:
            failures.append(str(exc))
    if failures:
        raise AssertionError(f"{len(failures)} conformance check(s) failed:\n" + "\n".join(failures))


# ----------------------------------------------------------------------------------------------------------------
# Sensors and plants
# ----------------------------------------------------------------------------------------------------------------


def _data_diff(batch: SensorData, alone: SensorData, run: int) -> list[str]:
    """Differences between run ``run`` of a batch's sensor data and run 0 of the same run measured alone."""
    out = []
    if not np.array_equal(batch.time_s, alone.time_s):
        out.append("time_s differs")
    if not np.array_equal(np.asarray(batch.valid)[run], np.asarray(alone.valid)[0]):
        out.append("valid differs")
    for what, x, y in (("values", batch.values, alone.values), ("truth", batch.truth, alone.truth)):
        if set(x) != set(y):
            out.append(f"{what} keys {sorted(x)} in the batch vs {sorted(y)}")
            continue
        out += [p for key in x if (p := _compare(np.asarray(x[key])[run], np.asarray(y[key])[0],
                                                 f"{what}[{key!r}]"))]
    if tuple(map(tuple, batch.outages_s)) != tuple(map(tuple, alone.outages_s)):
        out.append("outages_s differ")
    return out


def check_sensor_batch_independence(factory: Callable[..., Any], kit: KitContext | None = None, params=None, *,
                                    runs: Iterable[int] | None = None, scenario=None, n_runs: int = 4,
                                    seed: int = 0) -> None:
    """A sensor's data for run i measured alone (a batch of one from run i's streams) equals run i's in the batch
    (values, valid, truth, outages), and its arrays have the run axis first: ``(N, T_s, ...)``."""
    kit = _kit(kit, scenario, n_runs, seed)
    sensor = factory(**dict(params or {}))
    batch = sensor.measure(kit.truth, kit.streams)
    name = getattr(sensor, "name", type(sensor).__name__)
    n, n_samples = kit.n_runs, len(batch.time_s)
    shapes = {f"values[{k!r}]": np.shape(v) for k, v in batch.values.items()}
    shapes.update({f"truth[{k!r}]": np.shape(v) for k, v in batch.truth.items()})
    shapes["valid"] = np.shape(batch.valid)
    bad = [f"{what} {shape}" for what, shape in shapes.items() if tuple(shape[:2]) != (n, n_samples)
           and not (what.startswith("truth") and shape[:1] == (n,))]
    if bad:
        raise AssertionError(f"check_sensor_batch_independence failed for sensor {name!r}: arrays must be "
                             f"(N = {n}, T_s = {n_samples}, ...): " + ", ".join(bad))
    for run in range(n) if runs is None else runs:
        alone = sensor.measure(kit.truth, RunStreams(kit.streams.master_seed, (kit.streams.runs[run],),
                                                     kit.streams.scenario_key))
        problems = _data_diff(batch, alone, run)
        if problems:
            raise AssertionError(f"check_sensor_batch_independence failed for sensor {name!r}: run {run} alone vs "
                                 f"in the batch of {n}: " + "; ".join(problems))


def check_sensor(factory: Callable[..., Any], scenario: Any = None, n_runs: int = 4, seed: int = 0,
                 params: Mapping[str, Any] | None = None, *, duration_s: float = 10.0, registry=None) -> None:
    """The kit's sensor checks: the protocol's members (:class:`~navbench.protocols.Sensor`) and run-batch
    independence, on the kit's truth (default: the paper's scenario)."""
    from navbench.protocols import Sensor
    from navbench.registry import missing_members

    kit = make_context(scenario, n_runs, seed, duration_s, registry)
    missing = missing_members(factory(**dict(params or {})), Sensor, built=True)
    if missing:
        raise AssertionError(f"check_sensor failed: the built sensor lacks {', '.join(missing)} "
                             "(navbench.protocols.Sensor)")
    check_sensor_batch_independence(factory, kit, params)


def _plant_states(kit: KitContext, index: int):
    """The truth's (vel_b − current, ω, R, f_ctrl) at sample ``index``, per run with a small random offset."""
    draws = kit.streams.normal("conformance.plant", (6,))
    current_b = kit.truth.mat_eb[index].T @ kit.truth.current_e[index]
    vel_b = kit.truth.vel_b[index] - current_b + 0.01 * draws[:, :3]
    omega_b = kit.truth.omega_b[index] + 1e-3 * draws[:, 3:]
    n = kit.n_runs
    mat_eb = np.broadcast_to(kit.truth.mat_eb[index], (n, 3, 3)).copy()
    fctrl = np.broadcast_to(kit.truth.fctrl[index], (n,) + kit.truth.fctrl.shape[1:]).copy()
    return vel_b, omega_b, mat_eb, fctrl


def check_plant_batch_independence(factory: Callable[..., Any], kit: KitContext | None = None, *,
                                   perturbation: Any = 1, times_s=(1.0, 3.0), runs: Iterable[int] | None = None,
                                   scenario=None, n_runs: int = 4, seed: int = 0) -> None:
    """A perturbed plant (``factory(perturbation=…, streams=…)``, one parameter set per run) gives run i the same
    accelerations alone (built from run i's streams) as in the batch, shaped ``(N, 3)``; the nominal plant
    (``factory()``) broadcasts over any batch of states."""
    kit = _kit(kit, scenario, n_runs, seed)
    batch_plant = factory(perturbation=perturbation, streams=kit.streams)
    nominal = factory()
    name = _qualname(factory)
    for t in times_s:
        index = int(round(t * kit.steps_per_update / kit.dt))
        if index >= len(kit.truth.time_s):
            raise ValueError(f"times_s: {t:g} s is beyond the kit's truth ({kit.truth.time_s[-1]:g} s)")
        vel_b, omega_b, mat_eb, fctrl = _plant_states(kit, index)
        f_v, f_w = batch_plant.accelerations(vel_b, omega_b, mat_eb, fctrl)
        for what, arr in (("f_v", f_v), ("f_omega", f_w)):
            if np.shape(arr) != (kit.n_runs, 3) or not np.all(np.isfinite(arr)):
                raise AssertionError(f"check_plant_batch_independence failed for plant {name}: {what} has shape "
                                     f"{np.shape(arr)} (finite: {bool(np.all(np.isfinite(arr)))}), expected finite "
                                     f"(N = {kit.n_runs}, 3) at t = {t:g} s")
        n_v, n_w = nominal.accelerations(vel_b, omega_b, mat_eb, fctrl)
        if np.shape(n_v) != (kit.n_runs, 3) or np.shape(n_w) != (kit.n_runs, 3):
            raise AssertionError(f"check_plant_batch_independence failed for plant {name}: the nominal plant gives "
                                 f"shapes {np.shape(n_v)}, {np.shape(n_w)} for {kit.n_runs} states, expected (N, 3)")
        for run in range(kit.n_runs) if runs is None else runs:
            streams = RunStreams(kit.streams.master_seed, (kit.streams.runs[run],), kit.streams.scenario_key)
            alone = factory(perturbation=perturbation, streams=streams)
            a_v, a_w = alone.accelerations(vel_b[run:run + 1], omega_b[run:run + 1], mat_eb[run:run + 1],
                                           fctrl[run:run + 1])
            problems = [p for p in (_compare(f_v[run], np.asarray(a_v)[0], "f_v"),
                                    _compare(f_w[run], np.asarray(a_w)[0], "f_omega")) if p]
            if problems:
                raise AssertionError(f"check_plant_batch_independence failed for plant {name}: run {run} alone vs "
                                     f"in the batch of {kit.n_runs} at t = {t:g} s: " + "; ".join(problems))


def check_plant(factory: Callable[..., Any], scenario: Any = None, n_runs: int = 4, seed: int = 0, *,
                perturbation: Any = 1, duration_s: float = 10.0, registry=None) -> None:
    """The kit's plant checks: the protocol's members (:class:`~navbench.protocols.Plant`, on the factory and on a
    built plant) and run-batch independence of a perturbed plant, on the kit's truth (default: the paper's
    scenario; pass a scenario that flies this plant)."""
    from navbench.protocols import Plant
    from navbench.registry import missing_members

    kit = make_context(scenario, n_runs, seed, duration_s, registry)
    missing = sorted(set(missing_members(factory, Plant, built=False)) | set(missing_members(factory(), Plant,
                                                                                             built=True)))
    if missing:
        raise AssertionError(f"check_plant failed: the plant lacks {', '.join(missing)} (navbench.protocols.Plant)")
    check_plant_batch_independence(factory, kit, perturbation=perturbation)


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', type(obj).__name__)}"


# ----------------------------------------------------------------------------------------------------------------
# Estimators
# ----------------------------------------------------------------------------------------------------------------

#: The kit's estimator layout: the base blocks and one extra block, as a stateful source adds (n = 18).
ESTIMATOR_LAYOUT = ErrorLayout(BASE_ERROR_BLOCKS).extended((("omega", 3),))


def _estimator_problem(n_runs: int, seed: int):
    """A random linear-Gaussian step of the kit's layout: P₀, two error models (base rows, batched, and extra rows,
    partly unbatched, sharing no block), a plain residual on (pos, att) and a correlated one on (vel, att, omega,
    bias_gyro) with M on (vel, att), one run invalid in each (H blocks shared by every run are broadcast, as
    :class:`~navbench.aiding.SampledAidingSource` hands them over). Scaled like the paper's filter (dt = 0.02 s)."""
    rng = np.random.default_rng(seed)
    layout, n = ESTIMATOR_LAYOUT, ESTIMATOR_LAYOUT.size
    L = rng.normal(size=(n_runs, n, n)) * 0.3 + np.eye(n) * 1.5
    P0 = L @ np.swapaxes(L, 1, 2)

    def blk(*shape, scale=0.5):
        return rng.normal(size=shape) * scale

    base = ErrorModel(
        F={("pos", "vel"): np.broadcast_to(np.eye(3), (n_runs, 3, 3)).copy(), ("vel", "att"): blk(n_runs, 3, 3),
           ("vel", "bias_acc"): blk(n_runs, 3, 3), ("att", "bias_gyro"): blk(n_runs, 3, 3)},
        G={("vel", "acc_noise"): blk(n_runs, 3, 3), ("att", "gyro_noise"): blk(n_runs, 3, 3),
           ("bias_acc", "acc_walk"): np.eye(3), ("bias_gyro", "gyro_walk"): np.eye(3)},
        psd={"acc_noise": np.full(3, 0.2), "gyro_noise": np.full(3, 0.1), "acc_walk": np.full(3, 1e-3),
             "gyro_walk": np.full(3, 1e-3)},
    )
    extra = ErrorModel(F={("omega", "omega"): blk(3, 3), ("omega", "vel"): blk(n_runs, 3, 3)},
                       G={("omega", "omega_model"): np.eye(3)}, psd={"omega_model": np.full(3, 0.05)})
    valid = np.ones(n_runs, bool)
    valid[-1] = False
    plain = AidingResult(z=blk(n_runs, 4, scale=1.0), H={"pos": blk(n_runs, 4, 3, scale=1.0),
                                                                   "att": np.broadcast_to(blk(4, 3), (n_runs, 4, 3))},
                         R=np.broadcast_to(np.eye(4) * 0.5, (n_runs, 4, 4)).copy(), valid=valid)
    valid2 = np.ones(n_runs, bool)
    valid2[0] = False
    A = blk(n_runs, 6, 6)
    correlated = AidingResult(
        z=blk(n_runs, 6, scale=1.0),
        H={"vel": blk(n_runs, 6, 3, scale=1.0), "att": blk(n_runs, 6, 3), "omega": blk(n_runs, 6, 3),
           "bias_gyro": np.broadcast_to(blk(6, 3), (n_runs, 6, 3))},
        R=A @ np.swapaxes(A, 1, 2) + np.eye(6), valid=valid2,
        cross_cov={"vel": blk(n_runs, 3, 6, scale=0.1), "att": blk(n_runs, 3, 6, scale=0.1)})
    return layout, P0, [base, extra], [plain, correlated]


def _check_state_capabilities(factory, params: dict, name: str, seed: int) -> None:
    """An estimator's optional ``reset_at(nav)`` and ``nees_at(nav, dx)`` (:class:`~navbench.protocols.Estimator`)
    must agree with ``reset()`` and ``nees(dx)`` to first order: scaling the estimate (the error) by ε = 1e-2 and
    1e-3, the corrections' difference relative to ε (the NEES' relative difference) must shrink at least 3x (a
    second-order difference shrinks 10x; a first-order one, a different error convention, not at all)."""
    from navbench.estimation import so3
    from navbench.protocols import NavState

    layout, P0, models, results = _estimator_problem(5, seed)
    rng = np.random.default_rng(seed + 2)
    nav = NavState(rng.normal(size=(5, 3)) * 100.0, rng.normal(size=(5, 3)) * 2.0, so3.exp_so3(rng.normal(size=(5, 3))),
                   rng.normal(size=(5, 3)) * 0.1, rng.normal(size=(5, 3)) * 0.01)

    def stepped():
        est = factory(layout=layout, P0=P0.copy(), **params)
        est.predict(models, 0.02)
        for result in results:
            est.update(result)
        return est

    probe = stepped()
    has_reset_at, has_nees_at = hasattr(probe, "reset_at"), hasattr(probe, "nees_at")
    x0 = np.array(probe.x, float)
    x0 = x0 / np.abs(x0).max()
    dx_probe = np.random.default_rng(seed + 3).normal(size=x0.shape)
    gaps: dict[str, list[float]] = {"reset_at": [], "nees_at": []}
    for eps in (1e-2, 1e-3):
        if has_reset_at:
            a, b = stepped(), stepped()
            a.x[...] = eps * x0
            b.x[...] = eps * x0
            want, got = a.reset(), b.reset_at(nav)
            gaps["reset_at"].append(max(np.abs(np.asarray(got[k]) - want[k]).max() for k in layout.names) / eps)
            if np.any(np.asarray(b.x) != 0.0):
                raise AssertionError(f"check_estimator failed for {name}: x is not zero after reset_at(nav)")
        if has_nees_at:
            want, got = probe.nees(eps * dx_probe), probe.nees_at(nav, eps * dx_probe)
            gaps["nees_at"].append(float(np.nanmax(np.abs(got - want) / want)))
    for what, (g1, g2) in ((k, v) for k, v in gaps.items() if v):
        if not (g2 <= g1 / 3.0 or g2 <= 1e-12):
            raise AssertionError(f"check_estimator failed for {name}: {what} does not agree with "
                                 f"{what.removesuffix('_at')} to first order (relative gap {g1:.3g} at an error "
                                 f"scale 1e-2, {g2:.3g} at 1e-3)")


def check_estimator(factory: Callable[..., Any], params: Mapping[str, Any] | None = None, *, n_runs: int = 5,
                    seed: int = 0, rtol: float = 1e-6) -> None:
    """The kit's estimator check: on a linear-Gaussian step every correct filter is the Kalman filter, so the
    estimator (built as the core builds it, ``factory(layout=…, P0=…, **params)``) must match the paper's EKF
    (:class:`navbench.estimation.ekf.ErrorStateEKF`, numpy backend) through ``predict`` (two merged models),
    two ``update`` calls (a plain one and one with a cross-covariance M, each with an invalid run), ``reset`` and a
    second ``predict``: the returned corrections, ``variances()``, ``nees``, the NIS and ``applied``, to ``rtol``
    (relative to each quantity's scale; 1e-6 leaves room for another discretisation of the continuous model at
    dt = 0.02 s: the reference's third-order series differs from the exact one by ~(F dt)⁴/24 ~ 1e-9). Also the
    protocol's members (:class:`~navbench.protocols.Estimator`), ``x = 0`` after ``reset``, and a diverged run
    (P with a NaN) flagged and given a zero correction, never an exception. Raises one AssertionError naming what
    differs."""
    from navbench.estimation.ekf import ErrorStateEKF
    from navbench.protocols import Estimator
    from navbench.registry import missing_members

    layout, P0, models, results = _estimator_problem(n_runs, seed)
    name = _qualname(factory)
    est = factory(layout=layout, P0=P0.copy(), **dict(params or {}))
    missing = missing_members(est, Estimator, built=True)
    if missing:
        raise AssertionError(f"check_estimator failed for {name}: it lacks {', '.join(missing)} "
                             "(navbench.protocols.Estimator)")
    ref = ErrorStateEKF(layout, P0.copy(), backend="numpy")
    dt = 0.02
    problems: list[str] = []

    def compare(what: str, got, want) -> None:
        got, want = np.asarray(got, float), np.asarray(want, float)
        if got.shape != want.shape:
            problems.append(f"{what}: shape {got.shape}, expected {want.shape}")
            return
        scale = (np.nanmax(np.abs(want)) if np.isfinite(want).any() else 0.0) or 1.0
        diff = np.nanmax(np.abs(got - want), initial=0.0)
        if not np.array_equal(np.isnan(got), np.isnan(want)) or diff > rtol * scale:
            problems.append(f"{what}: largest difference {diff:.3g} against a scale of {scale:.3g} (rtol {rtol:g})")

    dx_probe = np.random.default_rng(seed + 1).normal(size=(n_runs, layout.size))
    for filt in (est, ref):
        filt.predict(models, dt)
    for i, result in enumerate(results):
        got, want = est.update(result), ref.update(result)
        compare(f"update {i + 1}: nis", got.nis, want.nis)
        if not np.array_equal(np.asarray(got.applied, bool), want.applied):
            problems.append(f"update {i + 1}: applied {np.asarray(got.applied).tolist()}, expected "
                            f"{want.applied.tolist()}")
    compare("nees before reset", est.nees(dx_probe), ref.nees(dx_probe))
    got_dx, want_dx = est.reset(), ref.reset()
    for block in layout.names:
        compare(f"reset()[{block!r}]", got_dx.get(block, np.full_like(want_dx[block], np.nan)), want_dx[block])
    if np.any(np.asarray(est.x) != 0.0):
        problems.append("x is not zero after reset()")
    compare("variances() after the updates", est.variances(), ref.variances())
    for filt in (est, ref):
        filt.predict(models, dt)
    compare("variances() after a second predict", est.variances(), ref.variances())
    if problems:
        raise AssertionError(f"check_estimator failed for {name} against the Kalman filter (ErrorStateEKF): "
                             + "; ".join(problems))

    if hasattr(est, "reset_at") or hasattr(est, "nees_at"):
        _check_state_capabilities(factory, dict(params or {}), name, seed)
    bad = P0.copy()
    bad[1, 0, 0] = np.nan  # run 1 starts with a broken covariance: frozen, flagged, a zero correction
    est = factory(layout=layout, P0=bad, **dict(params or {}))
    try:
        est.predict(models, dt)
        for result in results:
            est.update(result)
        dx = est.reset()
    except Exception as exc:  # noqa: BLE001 - the point is that it must not raise
        raise AssertionError(f"check_estimator failed for {name}: a run with a NaN in P0 raised "
                             f"{type(exc).__name__}: {exc} (flag it diverged instead)") from None
    diverged = np.asarray(est.diverged, bool)
    if not diverged[1] or diverged[[0, 2]].any():
        raise AssertionError(f"check_estimator failed for {name}: diverged = {diverged.tolist()} for a NaN in run "
                             "1's P0 (expected run 1 alone)")
    if any(np.any(dx[b][1] != 0.0) for b in layout.names):
        raise AssertionError(f"check_estimator failed for {name}: the diverged run got a non-zero correction")
