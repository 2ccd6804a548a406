"""The base class of aiding sources that read one sensor's sample at a filter step: :class:`SampledAidingSource`.

Every such source starts its ``residual`` the same way. It finds this step's sample of its sensor, returns ``None``
when there is none or no run has a valid sample, forms the residual, makes the runs with an unusable sample invalid
and masks their rows so that nothing non-finite reaches the filter, and attaches the chi-square gate of its
``gate_probability``. :class:`SampledAidingSource` does all of that once. A subclass writes only its measurement model
for one sample, :meth:`~SampledAidingSource.measurement`::

    class DepthAiding(SampledAidingSource):
        def __init__(self, setup, sensor="depth", name="depth"):
            super().__init__(sensor, name, n_rows=1)
            self.R = np.array([[setup.sensor(sensor, needed_by="aiding depth").noise_sd_m**2]])

        def measurement(self, ctx, values):
            return values["depth_m"][:, None] - ctx.nav.pos_e[:, 2:3], {"pos": H_POS}, self.R

The base class satisfies :class:`navbench.protocols.AidingSource` (the protocol stays the contract the core reads).
A source with no sensor sample (the embedded vehicle dynamics) implements the protocol directly.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.stats import chi2

from navbench.errors import ConfigError
from navbench.protocols import AidingResult, StepContext, Truth

__all__ = ["SampledAidingSource", "chi_square_gate"]


def chi_square_gate(key: str, gate_probability: Any, n_rows: int) -> float:
    """The NIS gate of ``gate_probability``: ``chi2.ppf(gate_probability, n_rows)``; ``inf`` (no gating) for ``None``.

    ``key`` is the dotted name of the setting (``"aiding.usbl_tight.gate_probability"``); any value other than
    ``None`` or a number strictly between 0 and 1 (a boolean, a string, 0, 1, NaN) raises a one-line
    :class:`~navbench.errors.ConfigError` that names it.
    """
    if gate_probability is None:
        return math.inf
    if (isinstance(gate_probability, bool) or not isinstance(gate_probability, (int, float))
            or not 0.0 < gate_probability < 1.0):
        raise ConfigError(f"{key} = {gate_probability!r}: must be a probability strictly between 0 and 1 (a run's "
                          "residual is rejected when its NIS exceeds that chi-square quantile); leave the key out "
                          "for no gating")
    return float(chi2.ppf(gate_probability, n_rows))


def _run_axis(a: Any, n: int) -> np.ndarray:
    """``a`` with the run axis: an ``(r, c)`` matrix shared by every run broadcast to ``(n, r, c)`` (a view)."""
    a = np.asarray(a)
    return np.broadcast_to(a, (n, *a.shape)) if a.ndim == 2 else a


_F64 = np.dtype(np.float64)
_ALL_FINITE: list = []  # [navbench._kernels.all_finite or None] once the numba import has been tried


def _all_finite(a: np.ndarray) -> bool:
    """Whether the array ``a`` is all finite, the common step's answer, in one compiled call for a float64 array
    (:func:`navbench._kernels.all_finite`); otherwise, or without numba, by its sum: a NaN or inf entry makes the sum
    non-finite, and finite entries whose sum overflows (numpy then warns) answer ``False`` too, so a caller takes
    its per-run test then."""
    if not _ALL_FINITE:
        try:
            from navbench._kernels import all_finite
        except ImportError:
            all_finite = None
        _ALL_FINITE.append(all_finite)
    if _ALL_FINITE[0] is not None and type(a) is np.ndarray and a.dtype is _F64:
        return _ALL_FINITE[0](a)
    return math.isfinite(a.sum())


def _finite_runs(a: np.ndarray) -> np.ndarray:
    """(N,) bool (a new array): the runs whose ``(N, ...)`` entries are all finite. An array that is all finite
    (the common step) is told by :func:`_all_finite`; otherwise the per-run test."""
    if _all_finite(a):
        return np.ones(a.shape[0], bool)
    return np.isfinite(a).reshape(a.shape[0], -1).all(axis=1)


_MAX_CONSTANTS = 32  # shared constants a source's cache keeps (a source has a few)


def _is_constant(a: Any) -> bool:
    """Whether ``a`` is an array that cannot change: read-only and owning its memory (a read-only *view* may see
    its base change)."""
    return type(a) is np.ndarray and not a.flags.writeable and a.base is None


class SampledAidingSource(ABC):
    """An aiding source that reads one sensor's sample at the filter step (subclass it; write :meth:`measurement`).

    ``sensor`` is the id of the sensor whose :class:`~navbench.protocols.SensorData` the step's ``ctx.sensors``
    holds; ``name`` keys the recorded NIS (``nis_<name>``); ``n_rows`` is the number ``m`` of residual rows (the
    chi-square gate's degrees of freedom; :meth:`residual` checks it); ``gate_probability``: ``None`` (no gating) or
    a probability in (0, 1), parsed by :func:`chi_square_gate`; ``key``: the dotted prefix of the source's parameters
    in error messages (default ``aiding.<name>``).

    Attributes: ``name``, ``sensor_id``, ``n_rows``, ``gate`` (the NIS threshold, ``inf`` for no gating),
    ``extra_states`` (``()``; a stateful subclass declares its blocks and the
    :class:`~navbench.protocols.StatefulAidingSource` methods).
    """

    extra_states: tuple[tuple[str, int], ...] = ()
    #: ``False``: at a sample with no valid run, :meth:`residual` returns a result whose runs are all invalid instead
    #: of ``None`` (the filter does the same with both). For sources whose subclasses may read
    #: ``super().residual(ctx)`` without a ``None`` check because they never got one (``MagnetometerAiding``).
    none_when_all_invalid: bool = True

    def __init__(self, sensor: str, name: str, *, n_rows: int, gate_probability: float | None = None,
                 key: str | None = None) -> None:
        if isinstance(n_rows, bool) or not isinstance(n_rows, int) or n_rows < 1:
            raise ValueError(f"{type(self).__name__}: n_rows = {n_rows!r}, expected a positive int (residual rows)")
        self.name = name
        self.sensor_id = sensor
        self.n_rows = n_rows
        self.gate = chi_square_gate(f"{f'aiding.{name}' if key is None else key}.gate_probability", gate_probability,
                                    n_rows)

    @abstractmethod
    def measurement(self, ctx: StepContext, values: Mapping[str, np.ndarray]) -> tuple:
        """The measurement model at this step's sample, for every run: ``(z, H, R)`` or ``(z, H, R, cross_cov)``.

        ``values``: ``{name: (N, ...)}`` this sample of each of the sensor's value arrays (``SensorData.values``
        at the sample's index; NaN where a run has no sample). Returns ``z`` (N, m) measured − predicted,
        ``H`` ``{block: (N, m, size) | (m, size)}``, ``R`` (N, m, m) or (m, m), and optionally ``cross_cov``
        ``{block: (N, size, m) | (size, m)}``; an array without the run axis is shared by every run. Compute them for
        every run: NaN rows are fine, :meth:`residual` makes those runs invalid and masks them.
        """

    def residual(self, ctx: StepContext) -> AidingResult | None:
        """The :class:`~navbench.protocols.AidingResult` of this step's sample, or ``None``.

        ``None`` when the sensor has no sample at ``ctx.time_s`` (:meth:`~navbench.protocols.SensorData.sample_at`)
        or no run is valid (but see :attr:`none_when_all_invalid`). A run is valid when its sample is
        (``SensorData.valid``) and its ``z``, ``H``, ``R`` and ``cross_cov`` from :meth:`measurement` are finite.
        Invalid runs get ``z = 0`` and, when some run is invalid, ``H = 0``, ``R = I`` and ``cross_cov = 0``; valid
        runs get exactly what :meth:`measurement` gave.
        """
        data = ctx.sensors[self.sensor_id]
        s = data.sample_at(ctx.time_s)
        if s is None:
            return None
        valid = data.valid[:, s]
        # (count_nonzero, not .any()/.all(): a third of their µs on a few runs, at every step of every source)
        if self.none_when_all_invalid and not np.count_nonzero(valid):
            return None
        sample = {key: values[:, s] for key, values in data.values.items()}
        z, H, R, *rest = self.measurement(ctx, sample)
        n, m = z.shape
        if m != self.n_rows:
            raise ValueError(f"{type(self).__name__}.measurement gave {m} residual rows; the source declared "
                             f"n_rows = {self.n_rows}")
        cross_cov = rest[0] if rest else {}
        # Finiteness per run; an array shared by every run (no run axis) is checked once, before it is broadcast.
        # (One call tells the common, all-finite step, as in _finite_runs; else the per-run test.)
        valid = valid.copy() if _all_finite(z) else valid & np.isfinite(z).all(axis=1)
        R, valid = self._checked(R, n, valid)
        H, cross_cov = dict(H), dict(cross_cov)
        for blocks in (H, cross_cov):
            for block, arr in blocks.items():
                blocks[block], valid = self._checked(arr, n, valid)
        n_valid = np.count_nonzero(valid)
        all_valid = n_valid == n
        if self.none_when_all_invalid and not n_valid:
            return None
        measure = self._measure_function(ctx, sample) if not self.extra_states else None
        if all_valid:  # the common step: nothing to mask, the measurement's arrays go on as they are
            return AidingResult(z=z, H=H, R=R, valid=valid, cross_cov=cross_cov, gate=self.gate, measure=measure)
        z = np.where(valid[:, None], z, 0.0)
        mask = valid[:, None, None]
        H = {block: np.where(mask, h, 0.0) for block, h in H.items()}
        R = np.where(mask, R, np.eye(m))
        cross_cov = {block: np.where(mask, c, 0.0) for block, c in cross_cov.items()}
        return AidingResult(z=z, H=H, R=R, valid=valid, cross_cov=cross_cov, gate=self.gate, measure=measure)

    def _checked(self, a: Any, n: int, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``a`` with the run axis (a shared ``(r, c)`` matrix broadcast to ``(n, r, c)``, a view), and ``valid``
        (N,) less the runs where ``a`` is not finite (every run, for a shared matrix that is not). A shared constant
        (read-only and owning its memory: ``H = np.eye(3); H.setflags(write=False)``) is checked and broadcast once
        for the source's life, not at every step: at a few runs those numpy calls were a sizeable part of a filter
        step (``benchmarks/matrix.md``)."""
        if _is_constant(a) and a.ndim == 2:
            constants = self.__dict__.setdefault("_constants", {})
            hit = constants.get(id(a))
            if hit is None or hit[0] is not a or hit[1].shape[0] != n:  # (the entry keeps `a` alive: ids stay unique)
                if len(constants) >= _MAX_CONSTANTS:  # a source that makes new constants at every step: no growth
                    constants.clear()
                hit = constants[id(a)] = (a, np.broadcast_to(a, (n, *a.shape)), bool(np.isfinite(a).all()))
            return hit[1], valid if hit[2] else valid & False
        a = np.asarray(a)
        if a.ndim == 2:
            return _run_axis(a, n), valid & bool(np.isfinite(a).all())
        return a, valid & _finite_runs(a)

    def residual_at(self, ctx: StepContext, values: Mapping[str, np.ndarray], nav) -> np.ndarray:
        """The residual ``z (N', m)`` this step's sample ``values`` (tiled to N' runs) would give if the truth were
        ``nav`` (N' states): what :attr:`~navbench.protocols.AidingResult.measure` evaluates at error samples. By
        default :meth:`measurement` at ``nav``, right where the residual is ``measured − h(nav)``. A source whose
        residual transforms the measurement by the estimate (the magnetometer rotates m_b by R̂) overrides it, so
        that the measurement's own noise does not enter the model's dependence on the state."""
        return self.measurement(replace(ctx, nav=nav), values)[0]

    def _measure_function(self, ctx: StepContext, sample: Mapping[str, np.ndarray]):
        """:attr:`AidingResult.measure` of this step: :meth:`residual_at` at the states ``ctx.nav ⊖ dx`` (the
        propagator's ``correct``), S samples per run at once (a batch of N·S runs, run-major); None without a
        propagator in the context. Invalid runs give whatever the measurement gives: the filter skips them."""
        propagator = getattr(ctx, "propagator", None)
        if propagator is None:
            return None

        def measure(dx: Mapping[str, np.ndarray]) -> np.ndarray:
            n_runs, n_samples = next(iter(dx.values())).shape[:2]
            index = np.repeat(np.arange(n_runs), n_samples)  # sample s of run r at r·S + s
            prior = ctx.nav.take(index)  # the a-priori estimate, tiled (take copies: prior stays as it is)
            truth = ctx.nav.take(index)
            propagator.correct(truth, {block: np.asarray(d, float).reshape(n_runs * n_samples, -1)
                                       for block, d in dx.items()})
            values = {key: np.repeat(v, n_samples, axis=0) for key, v in sample.items()}
            z = self.residual_at(replace(ctx, nav=prior), values, truth)
            return np.asarray(z, float).reshape(n_runs, n_samples, -1)

        return measure

    def diagnostics(self, truth: Truth, index: int) -> dict[str, np.ndarray]:
        """The source's own variables ``{name: (N, ...)}`` at truth sample ``index``, recorded with the filter's
        output (``nis_<name>`` is recorded anyway). None by default; override to add some."""
        return {}
