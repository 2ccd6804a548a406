"""The interfaces plugins implement, and the batched data records that flow between them.

Everything is batch-first (see :mod:`navbench`): ``N`` below is the number of Monte Carlo runs stepped together.
The core never imports a plugin; it only talks to these protocols.

Block-sparse matrices
    Error-state matrices are handed over as *blocks* keyed by state-block names, never as dense arrays, so the filter
    can skip the zeros (the strapdown F has 5 non-zero 3x3 blocks out of 25). ``BlockDict`` maps
    ``(row_block, col_block)`` to an array of shape ``(N, r, c)`` or ``(r, c)`` (broadcast over runs); a missing key
    is a zero block. Measurement Jacobians are ``{state_block: (N, m, size)}``; noise-input matrices are
    ``{(state_block, noise_name): (N, size, s)}`` with a diagonal power spectral density
    ``{noise_name: (N, s) | (s,)}``.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover (annotations only: protocols imports nothing of navbench at run time)
    from navbench.registry import Registry
    from navbench.rng import RunStreams

BlockDict = dict[tuple[str, str], np.ndarray]

#: The INS error-state blocks every navigation system has, in order (paper eq. 3): δp, δv, δλ, δb_a, δb_ω.
BASE_ERROR_BLOCKS: tuple[tuple[str, int], ...] = (
    ("pos", 3),  # δp = p̂ − p, e frame, m
    ("vel", 3),  # δv = v̂ − v, e frame, m/s
    ("att", 3),  # δλ with R̃(δλ) = R̂ Rᵀ, e frame, rad
    ("bias_acc", 3),  # δb_a = b̂_a − b_a, b frame, m/s²
    ("bias_gyro", 3),  # δb_ω = b̂_ω − b_ω, b frame, rad/s
)


@dataclass(frozen=True)
class ErrorLayout:
    """Ordered named blocks of the error state; the base INS blocks first, then extras declared by aiding sources."""

    blocks: tuple[tuple[str, int], ...] = BASE_ERROR_BLOCKS

    def __post_init__(self) -> None:
        names = [name for name, _ in self.blocks]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate error-state block names in {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.blocks)

    @property
    def size(self) -> int:
        return sum(size for _, size in self.blocks)

    def slice(self, name: str) -> slice:
        start = 0
        for block, size in self.blocks:
            if block == name:
                return slice(start, start + size)
            start += size
        raise KeyError(f"no error-state block {name!r}; the layout has {list(self.names)}")

    def extended(self, extra: tuple[tuple[str, int], ...]) -> ErrorLayout:
        return ErrorLayout(self.blocks + tuple(extra))


@dataclass
class NavState:
    """The INS solution of ``N`` runs (estimates, not truth).

    pos_e (N, 3) m · vel_e (N, 3) m/s · mat_eb (N, 3, 3) · bias_acc_b (N, 3) m/s² · bias_gyro_b (N, 3) rad/s
    """

    pos_e: np.ndarray
    vel_e: np.ndarray
    mat_eb: np.ndarray
    bias_acc_b: np.ndarray
    bias_gyro_b: np.ndarray

    @property
    def n_runs(self) -> int:
        return self.pos_e.shape[0]

    def copy(self) -> NavState:
        return replace(self, **{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def take(self, runs: np.ndarray) -> NavState:
        """The sub-batch of the given run positions (index or boolean mask)."""
        return replace(self, **{f.name: getattr(self, f.name)[runs] for f in fields(self)})


@dataclass
class Truth:
    """The truth trajectory of one scenario, shared by every run and strategy (no run axis).

    Samples are on the high-speed grid ``time_s`` (T,) = 0, dt, 2dt, ... (dt = 1/imu rate).
    pos_e, vel_e (T, 3) · vel_b (T, 3) body velocity over ground · mat_eb (T, 3, 3) · omega_b (T, 3) rad/s ·
    acc_b (T, 3) = d(vel_b)/dt · specific_force_b (T, 3) m/s² (what an ideal accelerometer reads) ·
    fctrl (T, n_ctrl) the plant's control inputs (its plugin documents them and their units; ``(T, 0)`` for a plant
    without any) · current_e (T, 3) m/s.
    dtheta_b, dvel_b (T - 1, 3): exact IMU increments ∫ω dt and ∫f dt over each interval [t_k, t_k+1].
    ``attrs`` holds provenance (plant id, parameters hash, integrator rate).
    """

    time_s: np.ndarray
    pos_e: np.ndarray
    vel_e: np.ndarray
    vel_b: np.ndarray
    mat_eb: np.ndarray
    omega_b: np.ndarray
    acc_b: np.ndarray
    specific_force_b: np.ndarray
    fctrl: np.ndarray
    current_e: np.ndarray
    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    attrs: dict[str, Any] = field(default_factory=dict)


@dataclass
class SensorData:
    """One sensor stream for ``N`` runs.

    time_s (T_s,) sample times · values: named arrays ``(N, T_s, ...)`` · valid (N, T_s) bool (False in outages or
    for dropped samples) · truth: optional named arrays of the error sources (biases) for consistency checks ·
    outages_s: the sensor's declared outage windows ``((t0, t1), ...)`` (s), which travel into the results (the
    drift metrics are taken over them).
    """

    time_s: np.ndarray
    values: dict[str, np.ndarray]
    valid: np.ndarray
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    outages_s: tuple[tuple[float, float], ...] = ()

    def sample_at(self, time_s: float, tol_s: float = 1e-6) -> int | None:
        """Index of the sample taken at ``time_s`` (within ``tol_s``), or ``None`` when there is none.

        The first sample at or after ``time_s − tol_s`` (``np.searchsorted``'s left side), when it is within
        ``tol_s``. Every source asks at every filter step: a float64 ``time_s`` is searched as a list of Python
        floats (``bisect``, ~0.3 µs, where ``np.searchsorted`` and numpy scalars cost ~3 µs), made on the first call
        and remade whenever ``time_s`` is another array; ``time_s`` is not to be changed in place after that."""
        times = self.__dict__.get("_time_list")
        if times is None or times[0] is not self.time_s:
            if not (type(self.time_s) is np.ndarray and self.time_s.dtype == np.float64 and self.time_s.ndim == 1):
                i = int(np.searchsorted(self.time_s, time_s - tol_s))  # other types: their own arithmetic
                return i if i < len(self.time_s) and abs(self.time_s[i] - time_s) <= tol_s else None
            times = self.__dict__["_time_list"] = (self.time_s, self.time_s.tolist())
        times = times[1]
        i = bisect.bisect_left(times, time_s - tol_s)
        if i < len(times) and abs(times[i] - time_s) <= tol_s:
            return i
        return None


@dataclass
class ImuStep:
    """What the propagator saw over one moderate-speed interval, handed to aiding sources.

    dtheta_b, dvel_b (N, K, 3) raw increments (bias *not* removed) · omega_b (N, 3) mean bias-compensated rate ·
    specific_force_b (N, 3) mean bias-compensated specific force · dt (s) moderate-speed interval.
    """

    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    omega_b: np.ndarray
    specific_force_b: np.ndarray
    dt: float


@dataclass
class ErrorModel:
    """Continuous-time linear error dynamics ``δẋ = F δx + G w``, ``E[w wᵀ] = diag(psd) δ(t − s)`` (block form)."""

    F: BlockDict
    G: BlockDict
    psd: dict[str, np.ndarray]


@dataclass
class PropagationStep:
    """What a filter step's INS propagation started from, for an estimator that propagates the error itself
    (:meth:`Estimator.predict_nonlinear <navbench.protocols.Estimator>`): ``nav`` the a-posteriori estimate at the
    step's start (N runs; not to be modified), ``dtheta_b, dvel_b`` (N, K, 3) the raw IMU increments of the step,
    ``propagator`` the batch's INS (its optional ``propagate_errors(nav, dtheta_b, dvel_b, dx)``)."""

    nav: NavState
    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    propagator: Any


@dataclass
class AidingResult:
    """One aiding source's contribution at one filter step, for ``N`` runs and ``m`` residual rows.

    z (N, m) residual (measured − predicted, so that ``z ≈ H δx + v``) · H {block: (N, m, size)} · R (N, m, m) ·
    cross_cov {block: (N, size, m)}: ``M = E[w_{k-1} v_kᵀ]`` between the process noise of the interval that ended
    at this step and this residual's noise (paper Remark 1; empty when uncorrelated) · valid (N,) bool: runs with
    no usable measurement are skipped, never fed NaN · gate: NIS threshold above which a run's residual is rejected
    (``inf``: no gating) · measure: optional, the residual as a function of the error, for estimators that evaluate
    the measurement model at samples of the error (a sigma-point update): ``measure(dx)`` with ``dx {base block:
    (N, S, 3)}`` error samples (estimate − truth) gives ``(N, S, m)``, the residual the source would form if the
    truth were the a-priori estimate minus that error (``z`` itself at ``dx = 0``). None: only ``H`` (the linear
    model) is known; :class:`navbench.aiding.SampledAidingSource` sets it for sources without extra states.
    """

    z: np.ndarray
    H: dict[str, np.ndarray]
    R: np.ndarray
    valid: np.ndarray
    cross_cov: dict[str, np.ndarray] = field(default_factory=dict)
    gate: float = float("inf")
    measure: Any = None


@dataclass
class StepContext:
    """Everything an aiding source may read at filter step ``k`` (after the INS propagated to ``time_s``);
    ``propagator``: the batch's INS (its ``correct`` forms the state of a given error: what
    :attr:`AidingResult.measure` needs), None where a caller builds a context without one."""

    k: int
    time_s: float
    nav: NavState
    imu: ImuStep
    sensors: Mapping[str, SensorData]
    layout: ErrorLayout
    propagator: Any = None


@runtime_checkable
class Plant(Protocol):
    """Vehicle dynamics ``q̇ = f(q, R, f_ctrl; Θ)`` (paper eqs. 10–13), batched over runs' parameter sets.

    ``vel_b`` is the water-relative body velocity (eq. 21); every argument has a leading run axis ``N`` that matches
    the plant's parameter batch (or broadcasts against it).

    The registered factory (usually the class) is called three ways: ``factory()`` (the nominal plant),
    ``factory(perturbation=level, streams=streams)`` (one perturbed parameter set per run of ``streams``, what an
    embedded-model aiding source builds; a level the plant does not know raises ``ValueError``), and, on the
    factory itself, :meth:`mission_type` and :meth:`fly`, which generate the scenario's truth.

    Optional, for speed (nothing requires them; a plain-numpy plant works everywhere): ``accelerations_and_jacobians``
    (analytic Jacobians; the VD source takes central differences otherwise) and ``held_input_rk4``, a callable or
    None: one RK4 step ``(omega_b, vel_free_b, vel_held_b, mat_eb, fctrl, dt) -> (omega_b, vel_free_b)`` of
    ``ω̇ = f_ω(v_held, ω)``, ``v̇_free = f_v(v_free, ω)`` with R and f_ctrl held, in one compiled call, equal to the
    VD source's numpy RK4 on :meth:`accelerations` (``navbench_infante`` offers both).
    """

    @staticmethod
    def mission_type() -> Any:
        """The mission factory: called with the scenario's ``[truth.mission]`` keys (and ``duration_s``), it checks
        them and returns the mission :meth:`fly` takes."""
        ...

    @staticmethod
    def fly(mission: Any, current: Any, imu_rate_hz: float, integrator_rate_hz: float) -> Truth:
        """The truth of ``mission`` in the water ``current`` (:class:`navbench.simulation.truth.Current`), sampled at
        ``imu_rate_hz`` and integrated at ``integrator_rate_hz``."""
        ...

    def accelerations(
        self, vel_b: np.ndarray, omega_b: np.ndarray, mat_eb: np.ndarray, fctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(f_v, f_ω)``: d(vel_b)/dt (N, 3) m/s² and d(omega_b)/dt (N, 3) rad/s², eqs. (12)–(13)."""
        ...


@runtime_checkable
class Sensor(Protocol):
    """Turns the shared truth into noisy measurements, each run from its own random streams."""

    name: str

    def measure(self, truth: Truth, streams: RunStreams) -> SensorData:
        """Measurements for every run in ``streams`` (N runs), arrays ``(N, T_s, ...)``."""
        ...


@runtime_checkable
class InertialNoise(Protocol):
    """The noise model an inertial sensor hands the filter (paper eqs. 1–2, Table II), SI units."""

    acc_bias_sd: float  #: m/s², 1σ of the accelerometer turn-on bias (the filter's P₀ unless the propagator says)
    gyro_bias_sd: float  #: rad/s, 1σ of the gyro turn-on bias
    acc_bias_walk_psd: float  #: (m/s²)²/s, PSD of the accelerometer bias random walk
    gyro_bias_walk_psd: float  #: (rad/s)²/s, PSD of the gyro bias random walk

    def acc_noise_psd(self, dt: float) -> float:
        """(m/s²)²·s, white accelerometer noise PSD for increments over ``dt``."""
        ...

    def gyro_noise_psd(self, dt: float) -> float:
        """(rad/s)²·s, white gyro noise PSD for increments over ``dt``."""
        ...


@runtime_checkable
class InertialSensor(Sensor, Protocol):
    """The sensor the INS integrates: its data has ``values`` ``dtheta_b``, ``dvel_b`` (N, T − 1, 3) (increments over
    each truth interval) and ``truth`` ``bias_acc_b``, ``bias_gyro_b`` (N, T − 1, 3); ``noise`` is the model the
    filter is matched to unless the strategy overrides it. A scenario has exactly one inertial sensor."""

    @property
    def noise(self) -> InertialNoise:
        ...


@runtime_checkable
class Propagator(Protocol):
    """A strapdown INS: advances the nav state over one moderate-speed interval, and owns the error definition (the
    linear model, how an error estimate corrects the state, and the true error of an estimate), pyins-style.

    The factory is called with ``imu_rate_hz``, ``update_rate_hz`` and the inertial sensor's noise PSDs
    (``acc_noise_psd``, ``gyro_noise_psd``, ``acc_bias_walk_psd``, ``gyro_bias_walk_psd``) unless the strategy sets
    them. Optional, read by the navigation loop with ``getattr`` (the strapdown plugin has them): ``bias_prior_sd``
    ``{"bias_acc" | "bias_gyro": 1σ}`` (the filter's own bias P₀), and two diagnostics outside the paper's filter,
    ``second_order`` (terms whose expected value :meth:`second_order_drift(nav, imu, P_base)
    <navbench_strapdown.StrapdownINS.second_order_drift>` adds to the predicted error mean) and ``linearize_at``
    (``"truth"``: :meth:`error_model` evaluated at the true state, an ideal EKF).
    """

    dt_high: float  #: s, high-speed (IMU increment) interval
    steps_per_update: int  #: high-speed intervals per moderate-speed step (filter step)
    psd: dict[str, np.ndarray]  #: the white-noise PSDs of :meth:`error_model`'s noise inputs, by noise name
    gravity_e: np.ndarray  #: (3,) m/s², the gravity the INS integrates, e frame

    def propagate(self, nav: NavState, dtheta_b: np.ndarray, dvel_b: np.ndarray) -> tuple[NavState, ImuStep]:
        """Advance ``nav`` by ``K = steps_per_update`` raw IMU increments ``(N, K, 3)``; biases are removed inside."""
        ...

    def error_model(self, nav: NavState, imu: ImuStep) -> ErrorModel:
        """Eq. (3) about the current estimate, over the base blocks of :data:`BASE_ERROR_BLOCKS`."""
        ...

    def correct(self, nav: NavState, dx: Mapping[str, np.ndarray]) -> None:
        """Direct feedback: remove the error estimate ``{base block: (N, 3)}`` from ``nav`` (in place)."""
        ...

    # Optional (read with getattr; the strapdown plugin has it): ``propagate_errors(nav, dtheta_b, dvel_b, dx)``, the
    # exact noise-free error dynamics over one cycle for S error samples per run, ``dx {base block: (N, S, 3)}`` →
    # the same shape: the propagated estimate's error against each sample's propagated true-state hypothesis
    # ``nav ⊖ dx`` (what a sigma-point estimator needs; see navbench_strapdown.StrapdownINS.propagate_errors).

    def true_error(self, nav: NavState, truth: Truth, index: int, inertial: SensorData) -> dict[str, np.ndarray]:
        """``{base block: (N, 3)}``, the error of ``nav`` against truth sample ``index`` (the inertial sensor's
        ``truth`` gives the biases), in the definition :meth:`error_model` linearises."""
        ...


@runtime_checkable
class AidingSource(Protocol):
    """An aiding measurement (or embedded model) that contributes residuals, and optionally extra error states."""

    name: str
    #: Extra error-state blocks this source adds (e.g. ``(("omega", 3),)`` for the embedded vehicle dynamics).
    extra_states: tuple[tuple[str, int], ...]

    def residual(self, ctx: StepContext) -> AidingResult | None:
        """The residual at step ``ctx.k``, or ``None`` when this source has no sample at this step for any run."""
        ...


@runtime_checkable
class Estimator(Protocol):
    """The filter of a strategy (kind ``estimator``): it fuses the error models and the aiding residuals into an
    estimate of the error state, for ``N`` runs at once. The paper's first-order error-state EKF,
    :class:`navbench.estimation.ekf.ErrorStateEKF`, is the default (``ekf``, plugin ``navbench_ekf``).

    The core builds one per batch with ``factory(layout=ErrorLayout, P0=(N, n, n), **params)`` (``params``: the
    strategy's ``estimator`` table less ``id``) and, per filter step, calls :meth:`predict` with the propagator's and
    the stateful sources' error models, :meth:`update` once per aiding source that has a residual (in the strategy's
    order), then :meth:`reset` (direct feedback: the INS and the sources remove the returned error estimate). The
    recording reads :meth:`nees`, :meth:`variances` and ``diverged``. Every aiding source works with every estimator:
    the contract is the source's (residual, Jacobian, noise, correlation M) of :class:`AidingResult`.

    ``x`` (N, n) and ``P`` (N, n, n) are the error estimate and its covariance in the layout's order (read by
    diagnostics, and written by the truncated second-order diagnostic of a propagator with ``second_order`` terms);
    ``diverged`` (N,) bool flags runs the estimator froze (non-finite or lost variance): they are recorded as
    diverged, never crash the batch.

    Optional: ``predict_nonlinear(models, dt, step)``. An estimator that has it is called with it instead of
    :meth:`predict`, with the :class:`PropagationStep` the INS started from (a sigma-point filter propagates its
    samples of the error through the INS itself, with the propagator's optional ``propagate_errors``); ``models``
    still give the extra states' rows and every process noise.

    Optional: ``reset_at(nav)`` and ``nees_at(nav, dx)``, for an estimator whose error is defined on the state (the
    invariant EKF's group error, ``navbench_iekf``). The loop calls ``reset_at`` instead of :meth:`reset` with the
    INS estimate the correction applies to (the step's propagated state, before the correction; not to be
    modified): its returned correction is in the propagator's coordinates, as :meth:`reset`'s. It calls ``nees_at``
    instead of :meth:`nees` with the estimate whose true error ``dx`` is (after the correction). Both must agree
    with :meth:`reset` and :meth:`nees` to first order in the error (the kit checks it).
    """

    layout: ErrorLayout
    x: np.ndarray
    P: np.ndarray
    diverged: np.ndarray

    def predict(self, model: ErrorModel | Sequence[ErrorModel], dt: float) -> None:
        """Propagate the estimate and its covariance over ``dt`` s with the continuous model(s) (merged when
        several: the propagator's base rows and each stateful source's extra rows)."""
        ...

    def update(self, result: AidingResult) -> Any:
        """One aiding source's residual; returns the update's statistics per run, an object with ``nis (N,)``,
        ``applied (N,)`` and ``gated (N,)`` (:class:`navbench.estimation.ekf.UpdateStats`)."""
        ...

    def reset(self) -> dict[str, np.ndarray]:
        """The error estimate per block ``{block: (N, size)}`` for the direct-feedback correction, and ``x ← 0``
        (diverged runs: a zero correction)."""
        ...

    def nees(self, dx: np.ndarray) -> np.ndarray:
        """``dxᵀ P⁻¹ dx`` per run ``(N,)`` for a true error ``dx (N, n)`` (layout order); NaN for diverged runs."""
        ...

    def variances(self) -> np.ndarray:
        """The diagonal of P ``(N, n)``."""
        ...


@runtime_checkable
class ReportSection(Protocol):
    """A published study that ``navbench report`` compares a store with (kind ``report_section``; the factory is
    called without arguments). The core report knows no study: it asks the one whose :meth:`applies` holds.

    ``claims``: metric → claim (``values`` {level | None (the baseline): number}, ``says``, ``where``; see
    :class:`navbench.report.PaperClaim`) · ``levels``: the model-error levels the study reports · ``level_param``:
    the strategy-sweep parameter whose value is a level (``""``: none) · ``level_sigmas``: level → relative 1σ ·
    ``note``: a sentence the report adds after its count of agreeing numbers.
    """

    id: str
    title: str
    claims: Mapping[str, Any]
    levels: tuple[int, ...]
    level_param: str
    level_sigmas: Mapping[int, float]
    note: str

    def applies(self, config: Mapping[str, Any]) -> bool:
        """Whether this study's numbers can apply to a store (its manifest ``config``: scenario, strategies)."""
        ...

    def strategy_level(self, strategy_config: Mapping[str, Any]) -> int | float | None:
        """The level a strategy is configured at (as configured: an int level or a relative σ), or None."""
        ...

    def paper_level(self, level: int | float | None) -> int | None:
        """The study's level a configured level corresponds to, None when the study has no number for it."""
        ...

    def level_sigma(self, level: int | float) -> float:
        """The relative 1σ of a configured level (where a level sweep's figures place it)."""
        ...

    def level_axis_title(self) -> str:
        """The horizontal-axis title of a level sweep's figures."""
        ...

    def is_reference_filter(self, strategy_config: Mapping[str, Any]) -> bool:
        """Whether a strategy is one of the study's own filters (only those are given its numbers)."""
        ...

    def explanations(self, report: Any) -> list[str]:
        """Sentences on why navbench's numbers differ from the study's, from the report's own tables."""
        ...


@dataclass
class RunSetup:
    """What a component factory receives when a cell's batch of runs is composed (never inside the time loop).

    n_runs · streams: the batch's per-run random streams (:class:`navbench.rng.RunStreams`) · scenario: the validated
    scenario mapping · registry: to build other components (the VD source builds the run's perturbed plant) ·
    propagator: the batch's INS · sensor_models: the scenario's sensor objects already built for the batch
    ({id: model}; :meth:`sensor` builds any that are missing).
    """

    n_runs: int
    streams: RunStreams
    scenario: Mapping[str, Any]
    registry: Registry
    propagator: Propagator | None = None
    sensor_models: dict[str, Any] = field(default_factory=dict)

    def sensor(self, sensor_id: str, needed_by: str) -> Any:
        """The scenario's sensor model ``sensor_id``; a :class:`~navbench.errors.MissingSensorError` (a ConfigError)
        naming ``needed_by`` when it has no such table."""
        if sensor_id not in self.sensor_models:
            params = self.scenario["sensors"].get(sensor_id)
            if params is None:
                from navbench.errors import MissingSensorError

                raise MissingSensorError(f"sensors.{sensor_id}: missing; {needed_by} needs a [sensors.{sensor_id}] "
                                         "table")
            self.sensor_models[sensor_id] = self.registry.create("sensor", sensor_id, **params)
        return self.sensor_models[sensor_id]


@runtime_checkable
class StatefulAidingSource(AidingSource, Protocol):
    """An aiding source that carries its own estimate of extra error states (``extra_states`` non-empty).

    The core calls, per filter step: ``propagate`` (after the INS, before the covariance prediction), then
    ``residual``, then ``correct`` with this source's slice of the error estimate (direct feedback, then reset).
    """

    def initial_covariance(self, nav: NavState) -> dict[tuple[str, str], np.ndarray]:
        """Initial error covariance blocks ``{(extra_block, any_block): (N, a, b)}``; the transpose is implied."""
        ...

    def propagate(self, ctx: StepContext) -> ErrorModel:
        """Advance this source's own estimates over the step just taken; return the error-dynamics rows of its extra
        blocks (``F`` keys ``(extra_block, any_block)``, ``G`` keys ``(extra_block, noise)``, their ``psd``)."""
        ...

    def correct(self, dx: dict[str, np.ndarray], ctx: StepContext) -> None:
        """Apply the filter's estimate ``{extra_block: (N, size)}`` to this source's estimates (estimate − error)."""
        ...

    def error_against_truth(self, truth: Truth, index: int) -> dict[str, np.ndarray]:
        """``{extra_block: (N, size)}`` estimate − truth at truth sample ``index`` (for NEES)."""
        ...
