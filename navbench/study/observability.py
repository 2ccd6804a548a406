"""What the aiding makes observable: the information a strategy's measurements bring about each error-state direction,
window by window along a mission.

For one run of a cell, the filter's own linearisation is recorded as it steps (the estimator wrapped, nothing else
changed): per filter step ``k`` the discrete transition ``Φ_k`` of the error models (the filter's third-order series,
:func:`navbench.estimation.ekf.discretize_taylor`) and, per applied residual, its ``H`` and ``R``. Over a window
``[t0, t1)`` the information about the error state at ``t0`` is the weighted observability Gramian::

    I = Σ_k Φ(t_k, t0)ᵀ H_kᵀ R_k⁻¹ H_k Φ(t_k, t0),     Φ(t_k, t0) = Φ_k ⋯ Φ_{k0+1}

(no process noise, no cross-covariance M: the information the measurements carry, not the filter's gain). It is
scaled by the filter's prior 1σ, ``Ĩ = D I D`` with ``D = diag(√P₀)``, so that an eigenvalue is information in units
of the prior: ``λ ≪ 1`` is a direction the window's measurements cannot tell from the prior. Per axis, the reading
is the 1σ that the prior and the window's information leave, as a fraction of the prior,
``√diag((1 + Ĩ)⁻¹)``: 1 means nothing learned, 0.1 a tenfold reduction.

The linearisation point is the filter's estimate of that run (within metres and tenths of a degree of the truth
once the filter has settled), i.e. what the filter itself sees.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from navbench.estimation.ekf import discretize_taylor, jacobian_to_dense, merge_models, model_to_dense
from navbench.protocols import ErrorLayout, ErrorModel

#: Axis labels of the blocks whose frame is known (e: north, east, down; b: x, y, z); others are numbered.
AXES = {"pos": ("n", "e", "d"), "vel": ("n", "e", "d"), "att": ("n", "e", "d"), "bias_acc": ("x", "y", "z"),
        "bias_gyro": ("x", "y", "z"), "omega": ("x", "y", "z"), "current": ("n", "e")}


@dataclass
class Linearization:
    """One run's linearisation along its mission: ``time_s (K,)`` the filter steps' end times, ``phi (K, n, n)`` the
    transition over each step, ``updates``: ``(step index, H (m, n), R (m, m))`` for every applied residual, in
    order; ``prior_sd (n,)`` the filter's initial 1σ; ``layout``."""

    layout: ErrorLayout
    time_s: np.ndarray
    phi: np.ndarray
    updates: list[tuple[int, np.ndarray, np.ndarray]]
    prior_sd: np.ndarray

    def labels(self) -> list[str]:
        """``block.axis`` for every entry of the error state (``att.d``: the rotation error about down, ≈ yaw)."""
        out = []
        for name, size in self.layout.blocks:
            axes = AXES.get(name, ())
            out += [f"{name}.{axes[i] if len(axes) == size else i}" for i in range(size)]
        return out


class _Recorder:
    """Wraps a strategy's estimator: passes every call through and keeps run 0's Φ_k and applied (H, R)."""

    def __init__(self, inner, layout: ErrorLayout, dt: float):
        self._inner, self._layout, self._dt = inner, layout, dt
        self.phi: list[np.ndarray] = []
        self.updates: list[tuple[int, np.ndarray, np.ndarray]] = []

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def _record(self, model, dt) -> None:
        merged = model if isinstance(model, ErrorModel) else merge_models(model)
        F, Qc = model_to_dense(merged, self._layout, self._inner.x.shape[0])
        self.phi.append(discretize_taylor(F[:1], Qc[:1], dt)[0][0])

    def predict(self, model, dt):
        self._record(model, dt)
        return self._inner.predict(model, dt)

    def predict_nonlinear(self, model, dt, step):
        # The loop calls this one whenever it exists; an estimator without its own goes on with predict.
        self._record(model, dt)
        inner = getattr(self._inner, "predict_nonlinear", None)
        return inner(model, dt, step) if inner is not None else self._inner.predict(model, dt)

    def update(self, result):
        stats = self._inner.update(result)
        if bool(np.asarray(stats.applied)[0]):
            m = np.shape(result.z)[1]
            H = jacobian_to_dense(result.H, self._layout, m, np.shape(result.z)[0])[0]
            R = np.broadcast_to(result.R, (np.shape(result.z)[0], m, m))[0]
            self.updates.append((len(self.phi) - 1, H.copy(), np.array(R, float)))
        return stats


def record_linearization(scenario, strategy, registry, *, run: int = 0, seed: int = 0) -> Linearization:
    """Step run ``run`` of ``strategy`` on ``scenario`` (master seed ``seed``) alone and record its linearisation."""
    from navbench.rng import RunStreams
    from navbench.simulation.navigation import NavigationSystem
    from navbench.simulation.pipeline import get_truth

    truth = get_truth(scenario, registry)
    system = NavigationSystem(scenario, strategy, truth, RunStreams(seed, (run,), scenario.name), registry)
    prior_sd = np.sqrt(np.clip(system.estimator.variances()[0], 0.0, None))
    recorder = _Recorder(system.estimator, system.layout, system.dt)
    system.estimator = recorder
    system.run()
    time_s = np.arange(1, len(recorder.phi) + 1) * system.dt
    return Linearization(system.layout, time_s, np.array(recorder.phi), recorder.updates, prior_sd)


def information_matrix(phi: np.ndarray, updates: Sequence[tuple[int, np.ndarray, np.ndarray]], start: int,
                       stop: int) -> np.ndarray:
    """``Σ Φ(t_k, t_start)ᵀ Hᵀ R⁻¹ H Φ(t_k, t_start)`` over the updates of steps ``start ≤ k < stop`` (step indices into
    ``phi (K, n, n)``; the transition to step k includes ``phi[k]``), about the error state before step ``start``."""
    n = phi.shape[1]
    info = np.zeros((n, n))
    transition = np.eye(n)
    by_step: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for k, H, R in updates:
        if start <= k < stop:
            by_step.setdefault(k, []).append((H, R))
    for k in range(start, stop):
        transition = phi[k] @ transition
        for H, R in by_step.get(k, ()):
            HT = H @ transition
            info += HT.T @ np.linalg.solve(R, HT)
    return 0.5 * (info + info.T)


@dataclass
class WindowInformation:
    """One window's information, scaled by the prior: ``scaled (n, n)`` (``Ĩ = D I D``), its eigenvalues (ascending)
    and eigenvectors (columns), and ``sd_ratio (n,)``, ``√diag((1 + Ĩ)⁻¹)`` per axis."""

    window_s: tuple[float, float]
    scaled: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    sd_ratio: np.ndarray


def window_information(lin: Linearization, windows_s: Sequence[tuple[float, float]]) -> list[WindowInformation]:
    """The scaled information of each window ``(t0, t1)`` s of the recorded mission (steps ending in ``(t0, t1]``)."""
    out = []
    D = np.where(lin.prior_sd > 0, lin.prior_sd, 1.0)
    n = lin.phi.shape[1]
    for t0, t1 in windows_s:
        start = int(np.searchsorted(lin.time_s, t0 + 1e-9))
        stop = int(np.searchsorted(lin.time_s, t1 + 1e-9))
        scaled = D[:, None] * information_matrix(lin.phi, lin.updates, start, stop) * D[None, :]
        values, vectors = np.linalg.eigh(scaled)
        sd_ratio = np.sqrt(np.diag(np.linalg.inv(np.eye(n) + scaled)))
        out.append(WindowInformation((float(t0), float(t1)), scaled, values, vectors, sd_ratio))
    return out


def mission_phases(duration_s: float, settle_s: float, outages_s) -> list[tuple[str, tuple[float, float]]]:
    """The mission cut at the settling time and at the sensors' outage windows: ``[(phase, (t0, t1)), ...]`` with
    phase ``"settling"`` (before ``settle_s``), ``"outage"`` (inside a declared outage) or ``"aided"``."""
    bounds = {0.0, float(duration_s)}
    if 0.0 < settle_s < duration_s:
        bounds.add(float(settle_s))
    for t0, t1 in outages_s:
        bounds.update(float(t) for t in (t0, t1) if 0.0 < t < duration_s)
    edges = sorted(bounds)
    out = []
    for t0, t1 in zip(edges[:-1], edges[1:]):
        mid = 0.5 * (t0 + t1)
        phase = ("outage" if any(a <= mid <= b for a, b in outages_s) else
                 "settling" if t1 <= settle_s else "aided")
        out.append((phase, (t0, t1)))
    return out


def phase_rows(lin: Linearization, phases: Sequence[tuple[str, tuple[float, float]]], *,
               extra_axes: Mapping[str, np.ndarray] | None = None, n_directions: int = 1
               ) -> tuple[list[dict], list[dict]]:
    """The tables of one recorded run over named mission phases ``[(phase, (t0, t1)), ...]``: per phase and axis the
    1σ left as a fraction of the prior (``{"phase", "t0_s", "t1_s", "axis", "sd_ratio"}``), plus, per
    ``extra_axes`` entry ``{label: direction (n,)}``, that of a direction (unit vector in the scaled error state,
    e.g. the rotation about the geomagnetic field); and per phase its ``n_directions`` weakest directions
    (``{"phase", "t0_s", "t1_s", "rank", "eigenvalue", "direction"}``, :func:`describe_direction`)."""
    labels = lin.labels()
    n = lin.layout.size
    rows, directions = [], []
    for (phase, _), info in zip(phases, window_information(lin, [w for _, w in phases])):
        t0, t1 = info.window_s
        values = dict(zip(labels, info.sd_ratio.tolist()))
        if extra_axes:
            posterior = np.linalg.inv(np.eye(n) + info.scaled)
            values.update({label: float(np.sqrt(vec @ posterior @ vec)) for label, vec in extra_axes.items()})
        rows += [{"phase": phase, "t0_s": t0, "t1_s": t1, "axis": label, "sd_ratio": float(value)}
                 for label, value in values.items()]
        directions += [{"phase": phase, "t0_s": t0, "t1_s": t1, "rank": rank + 1,
                        "eigenvalue": float(info.eigenvalues[rank]),
                        "direction": describe_direction(info.eigenvectors[:, rank], labels)}
                       for rank in range(min(n_directions, n))]
    return rows, directions


def describe_direction(vector: np.ndarray, labels: Sequence[str], keep: float = 0.9) -> str:
    """The largest components of a unit direction, enough to hold ``keep`` of its squared length:
    ``"0.71 att.d − 0.70 bias_gyro.z"``."""
    order = np.argsort(-np.abs(vector))
    vector = vector * np.sign(vector[order[0]])  # the largest component positive: one sign for a direction
    parts, held = [], 0.0
    for i in order:
        parts.append((vector[i], labels[i]))
        held += vector[i] ** 2
        if held >= keep:
            break
    text = " ".join(f"{'−' if v < 0 else '+'} {abs(v):.2f} {label}" for v, label in parts)
    return text[2:] if text.startswith("+ ") else text


__all__ = ["AXES", "Linearization", "WindowInformation", "describe_direction", "information_matrix",
           "mission_phases", "phase_rows", "record_linearization", "window_information"]
