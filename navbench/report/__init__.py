"""Comparison reports of a result store (``navbench report RESULTS_DIR``): figures, tables, provenance.

:func:`build_report` reads a store written by ``navbench matrix`` (``docs/results.md``) and writes, into one folder::

    index.html        self-contained page: every figure embedded as base64 PNG, no script, no network
    summary.md        the same tables in Markdown, figures linked from figures/
    headline.csv      the paper's headline numbers next to navbench's: metric, strategy, navbench, paper, ...
    paired.csv        per-run differences cell − baseline on identical noise draws, mean and 95 % t-interval
    cells.csv         per-cell pooled metrics (RMS, drifts, divergences, gated residuals)
    consistency.csv   fraction of time the run-averaged NEES / NIS lie in their chi-square band
    cost.csv          compute time per cell, per run and per run-step; sessions.csv: wall time, executor
    provenance.json   config hash, seed, runs, plugins with versions, git commit, command lines
    sweep.csv         (matrices with sweeps) each chosen metric per cell against the swept value, mean and t-interval
    figures/*.png     paper Figs. 3–9, NEES, NIS; sweep_<name>_<metric>.png and sweep_<name>_time.png with sweeps

Each cell is loaded, reduced over runs (:func:`summarize_cell`) and released before the next is read, so a
300-run matrix needs one cell's dataset in memory at a time. Definitions of every number are in
``docs/report.md``. The paper is not in this module: the reference study a store is compared with (its numbers, each
with the sentence it comes from, which cells are its filters, what its levels are) is a ``report_section`` a plugin
registers (:func:`select_reference`; the paper's is ``navbench_morgado2014``).

Drifts use each cell's own USBL outages (the base scenario with the cell's scenario-sweep values applied,
:func:`cell_scenario`), so under an outage sweep every cell is measured over its own windows. The paper's headline
table and Figs. 4–9 show only the cells at the paper's configuration (:func:`in_paper_configuration`); the Sweeps
section (:func:`sweep_table`) shows every cell against its swept value.
"""

from __future__ import annotations

import base64
import copy
import datetime as _dt
import html
import json
import math
import numbers
import shlex
import sys
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navbench.errors import ConfigError, NavbenchError
from navbench.study import metrics
from navbench.study.matrix import STRATEGY_SWEEP_ROOTS
from navbench.study.store import list_cells, open_cell, read_manifest, read_runs

#: Relative difference from the paper above which a number is flagged "differs" (issue 6).
DIFFERS_THRESHOLD = 0.30
#: Strategy the VD cells are compared with (the paper's "VD unaided" filter).
DEFAULT_BASELINE = "unaided"
#: Confidence of every interval and chi-square band in the report.
PROBABILITY = 0.95
@dataclass(frozen=True)
class PaperClaim:
    """One number (or statement) of the paper: value per VD level (None: the baseline), the sentence, where."""

    values: Mapping[int | None, float]
    says: str
    where: str


class NoReference:
    """The reference study of a store no registered study applies to: no claims, no levels, no reference filter
    (the report then has no paper comparison, every other table and figure is there)."""

    id = ""
    title = ""
    claims: Mapping[str, PaperClaim] = {}
    levels: tuple[int, ...] = ()
    level_param = ""
    level_sigmas: Mapping[int, float] = {}
    note = ""

    def applies(self, config: Mapping[str, Any]) -> bool:
        return False

    def strategy_level(self, strategy_config: Mapping[str, Any]) -> int | float | None:
        return None

    def is_reference_filter(self, strategy_config: Mapping[str, Any]) -> bool:
        return False

    def paper_level(self, level: int | float | None) -> int | None:
        return None

    def level_sigma(self, level: int | float) -> float:
        return float("nan")

    def level_axis_title(self) -> str:
        return ""

    def explanations(self, report: Report) -> list[str]:
        return []


NO_REFERENCE = NoReference()


def select_reference(config: Mapping[str, Any], registry=None):
    """The reference study (a :class:`navbench.protocols.ReportSection` that a plugin registered with
    ``registry.add_report_section``) whose ``applies(config)`` holds for a store's manifest ``config``, else
    :data:`NO_REFERENCE`. Two that both apply are an error (which one the numbers are compared with would be a
    guess)."""
    if registry is None:
        from navbench.plugins import load_registry

        registry = load_registry()
    applying = []
    for component in registry:
        if component.kind == "report_section":
            section = registry.create("report_section", component.id)
            if section.applies(config):
                applying.append(section)
    if len(applying) > 1:
        raise ConfigError(f"report sections {', '.join(s.id for s in applying)} all apply to this store; block one "
                          "(NAVBENCH_BLOCK_PLUGINS) to choose the study it is compared with")
    return applying[0] if applying else NO_REFERENCE


# -- one cell, reduced over runs -------------------------------------------------------------------------------------

@dataclass
class CellSummary:
    """What the report needs of one cell, reduced over its runs (diverged runs left out of every curve).

    rms: variable → (T, 3) RMS over runs, SI (``pos_err`` m, ``vel_err`` m/s, ``euler_err`` rad, ``vd_*`` b frame) ·
    nees (T,) run-averaged, with the band of ``nees_dof`` states over ``n_used`` runs · nis: source → (average,
    lower, upper), each (T,), NaN where no run updated · per_run: one row per run, the drift columns of
    :func:`window_drifts` · consistency: statistic → {"all", "after_settle"} fraction of samples in the band.
    """

    id: str
    strategy: str
    level: int | float | None  #: the VD aiding's ``level`` as configured (int level or float relative 1σ)
    is_vd: bool
    n_runs: int
    n_diverged: int
    time_s: np.ndarray
    rms: dict[str, np.ndarray]
    nees: np.ndarray
    nees_dof: int
    nees_band: tuple[float, float]
    nis: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    nis_dof: dict[str, int]
    gated: dict[str, int]
    per_run: Any  # pandas.DataFrame
    consistency: dict[str, dict[str, float]] = field(default_factory=dict)
    #: one of the reference study's filters (``ReportSection.is_reference_filter``): only these get its numbers
    paper_filter: bool = True
    #: the reference study's level this cell's VD model corresponds to (``ReportSection.paper_level``), None if none
    paper_level: int | None = None

    @property
    def n_used(self) -> int:
        return self.n_runs - self.n_diverged

    @property
    def label(self) -> str:
        return self.id


def window_drifts(pos_err: np.ndarray, time_s: np.ndarray, outages_s: Sequence[Sequence[float]],
                  named: Mapping[str, Sequence[float]] | None = None):
    """Per-run drift over each outage window i (1-based): a DataFrame with, per window,

    ``drift_ne_outage<i>_m`` = |Δδp_NE| (horizontal drift vector's length) and ``drift_e_outage<i>_m`` = |Δδp_E|
    (the paper's "drift in y"), Δ = change over the window (``metrics.window_change``). (N, T, 3) → N rows.
    ``named``: more windows ``key → [t0, t1]`` (s), giving ``drift_ne_<key>_m`` and ``drift_e_<key>_m`` (a window with
    t0 = t1 gives exactly 0: a zero-length outage has no drift).
    """
    import pandas as pd

    windows = {f"outage{i}": w for i, w in enumerate(outages_s, start=1)}
    windows.update(named or {})
    columns = {}
    for key, window in windows.items():
        change = metrics.window_change(pos_err, time_s, tuple(window))
        columns[f"drift_ne_{key}_m"] = np.linalg.norm(change[:, :2], axis=1)
        columns[f"drift_e_{key}_m"] = np.abs(change[:, 1])
    return pd.DataFrame(columns, index=pd.RangeIndex(pos_err.shape[0]))


def summarize_cell(ds, settle_s: float, outages_s: Sequence[Sequence[float]],
                   probability: float = PROBABILITY,
                   named_windows: Mapping[str, Sequence[float]] | None = None,
                   phases: Mapping[str, Sequence[float]] | None = None, reference=NO_REFERENCE) -> CellSummary:
    """Reduce one cell dataset (``navbench.study.store.open_cell``) to a :class:`CellSummary`.

    outages_s: the cell's own USBL outages ``[[t0, t1], ...]`` (s; :func:`cell_outages`), over which the per-run
    drifts are taken · named_windows: more drift windows (see :func:`window_drifts`), e.g. a swept outage ·
    phases: the mission phases ``name → (t0, t1)`` (:func:`navbench.study.metrics.scenario_windows`) over which the
    run-count-free consistency figures are taken too · reference: the study the cell is compared with
    (:func:`select_reference`), which says whether the cell is one of its filters and at which of its levels.
    """
    time_s = ds["time"].values
    diverged = ds["diverged"].values.astype(bool)
    settled = time_s >= settle_s
    with warnings.catch_warnings():
        # The VD model errors are NaN before the model's first step (t = 0): an all-NaN column is expected there.
        warnings.simplefilter("ignore", RuntimeWarning)
        rms = {name: metrics.rms_over_runs(ds[name].values, exclude=diverged)
               for name in ("pos_err", "vel_err", "euler_err", "vd_vel_err", "vd_acc_err", "vd_omega_err")
               if name in ds}
    n_used = int((~diverged).sum())
    nees_dof = int(ds.attrs.get("nees_dof", 0))
    nees = (np.nanmean(ds["nees"].values[~diverged].astype(float), axis=0) if n_used
            else np.full(time_s.shape, np.nan))
    nees_band = metrics.nees_bounds(nees_dof, max(n_used, 1), probability)
    windows = {"after_settle": (settle_s, np.inf), **dict(phases or {})}

    def run_count_free(stat, dof) -> dict[str, Any]:
        """ANEES/dof (or ANIS/dof) with its interval, and the sample coverage, per window (issue #12)."""
        out = {}
        for name, (t0, t1) in windows.items():
            if np.ndim(dof) == 0:
                out[f"average:{name}"] = metrics.average_nees(stat, dof, time_s, t0, t1, diverged, probability)
            else:
                out[f"average:{name}"] = metrics.average_nis(stat, dof, time_s, t0, t1, diverged, probability)
            out[f"coverage:{name}"] = metrics.sample_coverage(stat, dof, time_s, t0, t1, diverged, probability)
        return out

    consistency = {"nees": {
        "all": metrics.fraction_within(nees, nees_band),
        "after_settle": metrics.fraction_within(nees[settled], nees_band),
        **(run_count_free(ds["nees"].values, nees_dof) if nees_dof else {}),
    }}
    nis, nis_dof, gated = {}, {}, {}
    for name in ds.data_vars:
        if not name.startswith("nis_") or name.startswith("nis_dof_"):
            continue
        source = name[len("nis_"):]
        dof = ds[f"nis_dof_{source}"].values
        avg, lo, hi = metrics.run_average_nis(ds[name].values, dof, exclude=diverged, probability=probability)
        nis[source] = (avg, lo, hi)
        positive = dof[dof > 0]
        nis_dof[source] = int(np.median(positive)) if positive.size else 0
        consistency[f"nis_{source}"] = {
            "all": metrics.fraction_within_band(avg, lo, hi),
            "after_settle": metrics.fraction_within_band(avg[settled], lo[settled], hi[settled]),
            **run_count_free(ds[name].values, dof),
        }
        if f"gated_{source}" in ds:
            gated[source] = int(ds[f"gated_{source}"].values.sum())
    per_run = window_drifts(ds["pos_err"].values, time_s, outages_s, named_windows)
    per_run.insert(0, "run", ds["run"].values)
    config = json.loads(ds.attrs.get("strategy_config", "{}") or "{}")
    level = reference.strategy_level(config)
    return CellSummary(
        id=str(ds.attrs.get("cell", "")), strategy=str(ds.attrs.get("strategy", "")), level=level,
        is_vd="vd_vel_err" in ds, n_runs=int(diverged.size), n_diverged=int(diverged.sum()), time_s=time_s,
        rms=rms, nees=nees, nees_dof=nees_dof, nees_band=(float(nees_band[0]), float(nees_band[1])), nis=nis,
        nis_dof=nis_dof, gated=gated, per_run=per_run, consistency=consistency,
        paper_filter=reference.is_reference_filter(config), paper_level=reference.paper_level(level),
    )


# -- tables ----------------------------------------------------------------------------------------------------------

def _outages(scenario: Mapping[str, Any]) -> list[list[float]]:
    """The outage windows ``[[t0, t1], ...]`` (s) of a resolved scenario (``scenario.outage_windows``)."""
    from navbench.simulation.scenario import outage_windows

    return outage_windows(scenario)


def _windows(config: Mapping[str, Any]) -> dict[str, Any]:
    """The USBL outages and the current window of the matrix's base scenario (for shading the time figures)."""
    scenario = config["scenario"]
    current = dict(scenario.get("truth", {}).get("current", {}))
    return {"outages_s": _outages(scenario), "current": current if current.get("speed_mps", 0.0) > 0.0 else None}


def _get_leaf(data: Mapping[str, Any], dotted: str) -> Any:
    node: Any = data
    for key in dotted.split("."):
        if not isinstance(node, Mapping) or key not in node:
            return None
        node = node[key]
    return node


def cell_scenario(config: Mapping[str, Any], cell_entry: Mapping[str, Any]) -> dict[str, Any]:
    """A cell's scenario: the manifest's base scenario with the cell's scenario-sweep values set (its leaves only).

    config: the manifest's ``config`` · cell_entry: its ``cells.<id>`` (``params``: sweep name → value). Strategy
    sweeps do not change the scenario.
    """
    data = copy.deepcopy(dict(config["scenario"]))
    params = cell_entry.get("params", {})
    for sweep in config.get("sweeps", []):
        if sweep["name"] not in params or sweep["param"].split(".", 1)[0] in STRATEGY_SWEEP_ROOTS:
            continue
        *parents, leaf = sweep["param"].split(".")
        node = data
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = copy.deepcopy(params[sweep["name"]])
    return data


def cell_outages(config: Mapping[str, Any], cell_entry: Mapping[str, Any]) -> list[list[float]]:
    """A cell's own USBL outage windows (s): the base scenario's, or the swept value under an outage sweep."""
    return _outages(cell_scenario(config, cell_entry))


def _strategy_param(strategy: Mapping[str, Any], param: str) -> Any:
    """The value of a strategy-sweep parameter (``aiding.<source>.<key>`` / ``propagator.<key>``) in a strategy."""
    root, *rest = param.split(".")
    if root == "propagator":
        return strategy.get("propagator", {}).get(rest[0])
    for aiding in strategy.get("aiding", []):
        if aiding.get("id") == rest[0]:
            return aiding.get(rest[1])
    return None


def in_paper_configuration(config: Mapping[str, Any], cell_entry: Mapping[str, Any], reference=NO_REFERENCE) -> bool:
    """Whether a cell is at the paper's configuration, so that the paper's numbers apply to it.

    A cell no sweep applies to is. A scenario sweep must take the base scenario's value (the matrix file's own
    tables are the paper's scenario); the reference study's level sweep (``reference.level_param``) a value that is
    one of its levels (an int, or its relative σ, ``reference.paper_level``); any other strategy sweep the
    strategy's own (un-swept) value.
    """
    params = cell_entry.get("params", {})
    strategy = config.get("strategies", {}).get(cell_entry.get("strategy"), {})
    for sweep in config.get("sweeps", []):
        if sweep["name"] not in params:
            continue
        value, param = params[sweep["name"]], sweep["param"]
        if reference.level_param and param == reference.level_param:
            if reference.paper_level(value) not in reference.levels:
                return False
        elif param.split(".", 1)[0] in STRATEGY_SWEEP_ROOTS:
            if value != _strategy_param(strategy, param):
                return False
        elif value != _get_leaf(config["scenario"], param):
            return False
    return True


# -- sweeps ----------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepAxis:
    """How one ``[[matrix.sweep]]`` is drawn: each value's position ``x`` on the figures' horizontal axis.

    numeric: x is the value itself (numbers; the VD level as its relative 1σ), the swept outage's length (an outage
    sweep, see :func:`swept_outage_windows`) or the label read as a number; otherwise the values are categories at
    x = 0, 1, … with their labels as ticks · windows: per value, the swept outage ``(t0, t1)`` (s), else empty ·
    marks: ``(x, text)`` of the paper's configuration on the axis.
    """

    name: str
    param: str
    values: tuple[Any, ...]
    labels: tuple[str, ...]
    x: tuple[float, ...]
    numeric: bool
    title: str
    windows: tuple[tuple[float, float], ...] = ()
    marks: tuple[tuple[float, str], ...] = ()

    @property
    def on_strategy(self) -> bool:
        return self.param.split(".", 1)[0] in STRATEGY_SWEEP_ROOTS

    def index(self, value: Any) -> int:
        return self.values.index(value)

    @property
    def drift_key(self) -> str | None:
        """Window key of the swept outage's drift columns (``drift_ne_<key>_m``), None if it is not an outage sweep."""
        return f"sweep_{self.name}" if self.windows else None

    def cell_window(self, cell_entry: Mapping[str, Any]) -> tuple[float, float] | None:
        """The swept outage of a cell (s), or None (not an outage sweep, or the sweep does not apply to it)."""
        params = cell_entry.get("params", {})
        if not self.windows or self.name not in params:
            return None
        return self.windows[self.index(params[self.name])]


def swept_outage_windows(values: Sequence[Any]) -> tuple[tuple[float, float], ...] | None:
    """The swept window of each value of an outage sweep, or None where the values do not sweep one window.

    Each value is a list of windows ``[[t0, t1], ...]``. The windows every value has are fixed; each value may add at
    most one more, and all added windows must start at the same t0: that window, of length L = t1 − t0, is the swept
    outage. A value without it (L = 0: a window needs t0 < t1, so "no outage" is written by leaving it out) gets the
    zero-length window (t0, t0), over which the drift is exactly 0.
    """
    try:
        sets = [[(float(w[0]), float(w[1])) for w in v] for v in values]
    except (TypeError, ValueError, IndexError):
        return None
    common = set.intersection(*(set(s) for s in sets)) if sets else set()
    extras = [[w for w in s if w not in common] for s in sets]
    if any(len(e) > 1 for e in extras) or not any(extras):
        return None
    starts = {e[0][0] for e in extras if e}
    if len(starts) != 1:
        return None
    t0 = starts.pop()
    return tuple(e[0] if e else (t0, t0) for e in extras)


def _as_number(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def sweep_axes(config: Mapping[str, Any], reference=NO_REFERENCE) -> list[SweepAxis]:
    """One :class:`SweepAxis` per sweep of the manifest's ``config`` (in file order); the reference study's level
    sweep is drawn against each level's relative σ, its levels marked."""
    axes = []
    for sweep in config.get("sweeps", []):
        param, name = sweep["param"], sweep["name"]
        values, labels = tuple(sweep["values"]), tuple(sweep["labels"])
        windows: tuple[tuple[float, float], ...] = ()
        marks: list[tuple[float, str]] = []
        is_number = all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in values)
        if reference.level_param and param == reference.level_param and is_number:
            # One axis for int levels and float σ alike: an int level sits at its σ (level 1 at 0.03).
            x = tuple(reference.level_sigma(v) for v in values)
            numeric = all(math.isfinite(v) for v in x)
            title = reference.level_axis_title()
            sigmas = reference.level_sigmas
            marks = [(sigmas[k], f"level {k}") for k in reference.levels if min(x) <= sigmas[k] <= max(x)]
        elif is_number:
            x, numeric, title = tuple(float(v) for v in values), True, f"{name} ({param})"
        elif param.endswith("outages_s") and (found := swept_outage_windows(values)) is not None:
            windows = found
            x, numeric = tuple(t1 - t0 for t0, t1 in windows), True
            title = f"length L (s) of the swept USBL outage [{windows[0][0]:g}, {windows[0][0]:g} + L] s"
        elif all(_as_number(label) is not None for label in labels):
            x, numeric, title = tuple(_as_number(label) for label in labels), True, f"{name} ({param})"
        else:
            x, numeric, title = tuple(float(i) for i in range(len(values))), False, f"{name} ({param})"
        if not numeric:
            x = tuple(float(i) for i in range(len(values)))
        if param.split(".", 1)[0] not in STRATEGY_SWEEP_ROOTS:
            base = _get_leaf(config["scenario"], param)
            marks += [(x[j], "paper (base scenario)") for j, v in enumerate(values) if v == base]
        axes.append(SweepAxis(name, param, values, labels, x, numeric, title, windows, tuple(marks)))
    return axes


def sweep_metrics(axis: SweepAxis) -> list[tuple[str, str, str]]:
    """The metrics drawn against a sweep: (runs-table column, label, unit). The outage sweep adds its drift."""
    chosen = [("pos_rms_m", "position RMS", "m")]
    if axis.drift_key:
        chosen.append((f"drift_ne_{axis.drift_key}_m", "horizontal drift over the swept outage |Δδp_NE|", "m"))
    chosen.append(("yaw_rms_deg", "yaw RMS", "deg"))
    return chosen


def mean_interval(values: np.ndarray, probability: float = PROBABILITY) -> tuple[int, float, float, float, float]:
    """(n, mean, sample sd, ci_low, ci_high) of the finite values: two-sided Student-t interval of the mean.

    ``mean ± t_{n−1}((1+p)/2) · sd / √n``; NaN interval for n < 2, everything NaN for n = 0.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return 0, float("nan"), float("nan"), float("nan"), float("nan")
    mean = float(np.mean(v))
    if n < 2:
        return n, mean, float("nan"), float("nan"), float("nan")
    sd = float(np.std(v, ddof=1))
    from scipy.stats import t as student_t

    half = float(student_t.ppf(0.5 + probability / 2, n - 1)) * sd / math.sqrt(n)
    return n, mean, sd, mean - half, mean + half


def _paired(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """:func:`navbench.study.metrics.paired_difference`, NaN where no run has both values (e.g. a missing outage)."""
    ok = np.isfinite(np.asarray(a, dtype=float)) & np.isfinite(np.asarray(b, dtype=float))
    if not ok.any():
        return float("nan"), float("nan"), float("nan")
    return metrics.paired_difference(np.asarray(a)[ok], np.asarray(b)[ok], PROBABILITY)


def sweep_table(runs, summaries: Mapping[str, CellSummary], cells: Mapping[str, Mapping[str, Any]],
                axes: Sequence[SweepAxis], baseline: str = DEFAULT_BASELINE):
    """Each chosen metric of every cell against each sweep: mean over runs, t-interval, paired difference. → DataFrame.

    runs: ``runs.parquet`` joined with the drift columns (one row per cell and run) · cells: the manifest's cells.
    One row per (sweep, metric, cell), diverged runs left out. Columns: sweep, param, metric, column, unit, cell,
    strategy, group (the cell's other sweeps, ``name=label``), applies (False: the sweep does not apply to the
    strategy, drawn as a reference line), label, x, runs, mean, sd, ci_low, ci_high, half_width (the 95 %
    t-interval of the mean over runs), baseline (the paired cell), diff_runs, diff_mean, diff_ci_low, diff_ci_high
    (per-run cell − baseline on the same draws, runs diverged in either left out), diff_excludes_0.
    """
    import pandas as pd

    by_name = {a.name: a for a in axes}
    rows = []
    for axis in axes:
        for column, label, unit in sweep_metrics(axis):
            if column not in runs:
                continue
            for cid, cell in summaries.items():
                params = cells[cid].get("params", {})
                applies = axis.name in params
                j = axis.index(params[axis.name]) if applies else None
                group = ", ".join(f"{k}={by_name[k].labels[by_name[k].index(v)]}" for k, v in params.items()
                                  if k != axis.name and k in by_name)
                kept = runs[(runs["cell"] == cid) & ~runs["diverged"].astype(bool)]
                n, mean, sd, lo, hi = mean_interval(kept[column].to_numpy(), PROBABILITY)
                base = match_baseline(cid, cells, baseline)
                diff, dlo, dhi, dn = np.nan, np.nan, np.nan, 0
                if base is not None and base != cid and base in summaries:
                    a, b = _both_kept(runs, cid, base, [column])
                    dn = int((np.isfinite(a[column].to_numpy()) & np.isfinite(b[column].to_numpy())).sum())
                    diff, dlo, dhi = _paired(a[column].to_numpy(), b[column].to_numpy())
                rows.append({
                    "sweep": axis.name, "param": axis.param, "metric": label, "column": column, "unit": unit,
                    "cell": cid, "strategy": cell.strategy, "group": group, "applies": applies,
                    "label": axis.labels[j] if applies else "", "x": axis.x[j] if applies else np.nan,
                    "runs": n, "mean": mean, "sd": sd, "ci_low": lo, "ci_high": hi,
                    "half_width": (hi - lo) / 2 if np.isfinite(lo) else np.nan,
                    "baseline": base if base != cid else "", "diff_runs": dn, "diff_mean": diff,
                    "diff_ci_low": dlo, "diff_ci_high": dhi,
                    "diff_excludes_0": bool(np.isfinite(dlo) and (dlo > 0 or dhi < 0)),
                })
    return pd.DataFrame(rows)


def match_baseline(cell_id: str, cells: Mapping[str, Mapping[str, Any]], baseline: str) -> str | None:
    """The baseline cell to pair ``cell_id`` with: a cell of strategy ``baseline`` whose sweep values agree.

    Sweeps the baseline does not have (a strategy sweep of an aiding source it lacks) are ignored; among matches the
    one sharing most sweep values wins. None if the matrix has no baseline cell.
    """
    params = cells[cell_id].get("params", {})
    best, best_shared = None, -1
    for cid, entry in cells.items():
        if entry.get("strategy") != baseline:
            continue
        theirs = entry.get("params", {})
        shared = [k for k in theirs if k in params]
        if any(theirs[k] != params[k] for k in shared):
            continue
        if len(shared) > best_shared:
            best, best_shared = cid, len(shared)
    return best


def relative_difference(navbench_value: float, paper_value: float) -> float:
    """``navbench / paper − 1`` (NaN where the paper gives no number or 0)."""
    if not np.isfinite(paper_value) or paper_value == 0.0 or not np.isfinite(navbench_value):
        return float("nan")
    return navbench_value / paper_value - 1.0


def differs(navbench_value: float, paper_value: float, threshold: float = DIFFERS_THRESHOLD) -> bool:
    """True where navbench is more than ``threshold`` (relative) from the paper; for a paper 0, where it is not 0.

    A missing navbench value (NaN: no run to compute it from, or a damaged table) is never an agreement: True.
    """
    if not np.isfinite(paper_value):
        return False
    if not np.isfinite(navbench_value):
        return True
    if paper_value == 0.0:
        return bool(navbench_value != 0.0)
    return bool(abs(navbench_value / paper_value - 1.0) > threshold)


def _both_kept(runs, cell: str, base: str, columns: Sequence[str]):
    """Per-run values of ``columns`` of two cells, aligned on the run index, runs diverged in either left out."""
    a = runs[runs["cell"] == cell].set_index("run")
    b = runs[runs["cell"] == base].set_index("run")
    common = a.index.intersection(b.index)
    keep = common[~(a.loc[common, "diverged"].to_numpy(bool) | b.loc[common, "diverged"].to_numpy(bool))]
    return a.loc[keep, list(columns)], b.loc[keep, list(columns)]


def baseline_strategies(summaries: Mapping[str, CellSummary], baseline: str = DEFAULT_BASELINE) -> list[str]:
    """The strategies the VD cells are compared with: ``baseline`` first, then every other paper filter without the
    VD aiding (a declared calibration of the baseline, e.g. ``unaided-calibrated``), in matrix order."""
    found = [baseline]
    for cell in summaries.values():
        if cell.paper_filter and not cell.is_vd and cell.strategy not in found:
            found.append(cell.strategy)
    return found


def headline_table(runs, summaries: Mapping[str, CellSummary], cells: Mapping[str, Mapping[str, Any]],
                   baseline: str = DEFAULT_BASELINE, baselines: Sequence[str] | None = None,
                   claims: Mapping[str, PaperClaim] | None = None):
    """The paper's headline numbers next to navbench's, one row per (metric, cell, baseline). → pandas.DataFrame.

    runs: ``runs.parquet`` joined with the drift columns of :func:`window_drifts` (one row per cell and run).
    baselines: the strategies the ratios are taken against (default :func:`baseline_strategies`); each gets the
    paper's "VD unaided" numbers. Columns: metric, strategy, navbench, paper (NaN where the paper gives no number),
    unit, ci_low, ci_high (95 %, paired bootstrap over runs for ratios), vs_paper (navbench/paper − 1), differs,
    paper_says, paper_where, cell, baseline, runs. claims: the reference study's (``ReportSection.claims``; none:
    every paper column empty).
    """
    import pandas as pd

    rows: list[dict[str, Any]] = []
    baselines = list(baselines) if baselines is not None else baseline_strategies(summaries, baseline)

    def add(metric: str, cell: CellSummary, value: float, unit: str, ci=(np.nan, np.nan), base: str | None = None,
            n: int | None = None, claim_key: str | None = None):
        claim = (claims or {}).get(claim_key or metric)
        is_base = cell.strategy in baselines
        key = None if is_base else cell.paper_level
        paper = float(claim.values.get(key, np.nan)) if claim else np.nan
        if claim and (not cell.paper_filter or (not is_base and (not cell.is_vd or key is None))):
            paper = np.nan  # not a paper filter, a non-VD strategy, or a VD level the paper has no number for
        rows.append({
            "metric": metric, "strategy": cell.strategy, "navbench": float(value), "paper": paper, "unit": unit,
            "ci_low": float(ci[0]), "ci_high": float(ci[1]), "vs_paper": relative_difference(value, paper),
            # A cell that is not one of the paper's filters (a DVL, a current state) is not quoted the paper's claims.
            "differs": differs(value, paper), "paper_says": claim.says if claim and cell.paper_filter else "",
            "paper_where": claim.where if claim and cell.paper_filter else "", "cell": cell.id, "baseline": base or "",
            "runs": n if n is not None else cell.n_used,
        })

    ordered = list(summaries.values())
    ratio_metrics = [
        ("position RMS ratio unaided/VD", "pos_rms_m"),
        ("roll RMS ratio unaided/VD", "roll_rms_deg"),
        ("pitch RMS ratio unaided/VD", "pitch_rms_deg"),
        ("yaw RMS ratio unaided/VD", "yaw_rms_deg"),
        ("outage 1 drift ratio unaided/VD", "drift_ne_outage1_m"),
        ("outage 2 y drift ratio unaided/VD", "drift_e_outage2_m"),
    ]
    for metric, column in ratio_metrics:
        for strategy in baselines:
            for cell in ordered:
                base = match_baseline(cell.id, cells, strategy)
                if cell.strategy in baselines or base is None or column not in runs:
                    continue
                a, b = _both_kept(runs, cell.id, base, [column])
                if a.empty:
                    continue
                ratio, lo, hi = metrics.paired_rms_ratio(b[column].to_numpy(), a[column].to_numpy(), PROBABILITY)
                add(metric, cell, ratio, "1", (lo, hi), base, len(a))
    for metric, column, unit in (("yaw RMS", "yaw_rms_deg", "deg"),
                                 ("outage 1 horizontal drift", "drift_ne_outage1_m", "m"),
                                 ("outage 2 y drift", "drift_e_outage2_m", "m")):
        if column not in runs:
            continue
        for cell in ordered:
            rows_c = runs[(runs["cell"] == cell.id) & ~runs["diverged"].astype(bool)]
            add(metric, cell, metrics.pooled_rms(rows_c[column].to_numpy()), unit)
    for cell in ordered:
        if cell.strategy not in baselines:
            continue
        rows_c = runs[(runs["cell"] == cell.id) & ~runs["diverged"].astype(bool)]
        add("roll/pitch RMS ratio", cell, metrics.pooled_rms(rows_c["roll_rms_deg"].to_numpy())
            / metrics.pooled_rms(rows_c["pitch_rms_deg"].to_numpy()), "1")
    for cell in ordered:
        add("diverged runs", cell, cell.n_diverged, f"of {cell.n_runs}", n=cell.n_runs)
    return pd.DataFrame(rows)


#: The columns of :func:`paired_table` and :func:`level_table`.
PAIRED_COLUMNS = ("cell", "strategy", "baseline", "metric", "column", "unit", "runs", "mean_cell", "mean_baseline",
                  "mean_difference", "ci_low", "ci_high", "significant")
#: Per-run metrics compared on identical draws: column → (label, unit).
PAIRED_METRICS: Mapping[str, tuple[str, str]] = {
    "pos_rms_m": ("position RMS", "m"),
    "vel_rms_mps": ("velocity RMS", "m/s"),
    "roll_rms_deg": ("roll RMS", "deg"),
    "pitch_rms_deg": ("pitch RMS", "deg"),
    "yaw_rms_deg": ("yaw RMS", "deg"),
    "drift_ne_outage1_m": ("outage 1 horizontal drift |Δδp_NE|", "m"),
    "drift_ne_outage2_m": ("outage 2 horizontal drift |Δδp_NE|", "m"),
    "drift_e_outage2_m": ("outage 2 y drift |Δδp_E|", "m"),
}


def _paired_rows_of(runs, cell: CellSummary, base: str, columns: Mapping[str, tuple[str, str]]) -> list[dict]:
    """Per-run differences cell − ``base`` (a cell id) of ``columns`` (column → (label, unit)) present in ``runs``."""
    present = [c for c in columns if c in runs]
    a, b = _both_kept(runs, cell.id, base, present)
    rows = []
    for column in present:
        mean, lo, hi = _paired(a[column].to_numpy(), b[column].to_numpy())
        label, unit = columns[column]
        rows.append({"cell": cell.id, "strategy": cell.strategy, "baseline": base, "metric": label,
                     "column": column, "unit": unit, "runs": len(a), "mean_cell": float(a[column].mean()),
                     "mean_baseline": float(b[column].mean()), "mean_difference": mean, "ci_low": lo,
                     "ci_high": hi, "significant": bool(np.isfinite(lo) and (lo > 0 or hi < 0))})
    return rows


def paired_table(runs, summaries: Mapping[str, CellSummary], cells: Mapping[str, Mapping[str, Any]],
                 baseline: str = DEFAULT_BASELINE):
    """Per-run differences cell − baseline on the same draws: mean, 95 % t-interval, and both means. → DataFrame.

    Columns: cell, strategy, baseline, metric, column, unit, runs, mean_cell, mean_baseline, mean_difference,
    ci_low, ci_high, significant (the interval excludes 0). Runs diverged in either cell are left out.
    """
    import pandas as pd

    rows = []
    for cell in summaries.values():
        base = match_baseline(cell.id, cells, baseline)
        if base is None or base == cell.id:
            continue
        rows += _paired_rows_of(runs, cell, base, PAIRED_METRICS)
    return pd.DataFrame(rows)


def level_table(runs, summaries: Mapping[str, CellSummary], cells: Mapping[str, Mapping[str, Any]],
                windows: Sequence[str] = ()):
    """The paper's level ordering on identical draws: each paper VD cell of level 2 or 3 minus the level-1 cell.

    The paper: levels 1–2 give 2.5x, level 3 1.5x (§VI), so level 3 should be worse than level 1. Columns as
    :func:`paired_table` (``baseline`` is the level-1 cell), over the position and yaw RMS of the whole mission and of
    each window in ``windows`` (phase names of :func:`navbench.study.metrics.scenario_windows`). Empty without a level-1
    cell.
    """
    import pandas as pd

    columns = {"pos_rms_m": ("position RMS", "m"), "yaw_rms_deg": ("yaw RMS", "deg")}
    for name in windows:
        columns[f"pos_rms_{name}_m"] = (f"position RMS, {name}", "m")
        columns[f"yaw_rms_{name}_deg"] = (f"yaw RMS, {name}", "deg")
    vd = [c for c in summaries.values() if c.is_vd and c.paper_filter and c.paper_level is not None]
    rows = []
    for reference in dict.fromkeys(c.strategy for c in vd if c.paper_level == 1):
        for cell in vd:
            base = match_baseline(cell.id, cells, reference)
            if cell.paper_level in (2, 3) and base is not None:
                rows += _paired_rows_of(runs, cell, base, columns)
    return pd.DataFrame(rows, columns=list(PAIRED_COLUMNS))


#: The per-window ratios of :func:`window_table`: runs-table column (``{w}``: the window's name) → (label, unit).
WINDOW_METRICS: Mapping[str, tuple[str, str]] = {
    "pos_rms_{w}_m": ("position RMS", "m"),
    "att_rms_{w}_deg": ("attitude RMS", "deg"),
    "yaw_rms_{w}_deg": ("yaw RMS", "deg"),
}


def window_table(runs, summaries: Mapping[str, CellSummary], cells: Mapping[str, Mapping[str, Any]],
                 baselines: Sequence[str], windows: Mapping[str, Sequence[float]]):
    """Where a strategy helps: RMS ratio baseline/cell per window of the mission, on identical draws. → DataFrame.

    windows: ``name → (t0, t1)`` (s), :func:`navbench.study.metrics.scenario_windows` (the per-window columns of
    ``runs.parquet``). One row per (cell, baseline, window, metric): the pooled RMS of both, their ratio and its
    95 % paired bootstrap interval (:func:`~navbench.study.metrics.paired_rms_ratio`); runs diverged in either cell out.
    """
    import pandas as pd

    rows = []
    for strategy in baselines:
        for cell in summaries.values():
            base = match_baseline(cell.id, cells, strategy)
            if cell.strategy in baselines or base is None:
                continue
            for name, (t0, t1) in windows.items():
                for pattern, (label, unit) in WINDOW_METRICS.items():
                    column = pattern.format(w=name)
                    if column not in runs:
                        continue
                    a, b = _both_kept(runs, cell.id, base, [column])
                    if a.empty:
                        continue
                    ratio, lo, hi = metrics.paired_rms_ratio(b[column].to_numpy(), a[column].to_numpy(),
                                                             PROBABILITY)
                    rows.append({"cell": cell.id, "strategy": cell.strategy, "baseline": base, "window": name,
                                 "t0_s": float(t0), "t1_s": float(t1), "metric": label, "column": column,
                                 "unit": unit, "rms_baseline": metrics.pooled_rms(b[column].to_numpy()),
                                 "rms_cell": metrics.pooled_rms(a[column].to_numpy()), "ratio": ratio,
                                 "ci_low": lo, "ci_high": hi, "runs": len(a)})
    return pd.DataFrame(rows, columns=["cell", "strategy", "baseline", "window", "t0_s", "t1_s", "metric", "column",
                                       "unit", "rms_baseline", "rms_cell", "ratio", "ci_low", "ci_high", "runs"])


def cells_table(runs, summaries: Mapping[str, CellSummary]):
    """Per-cell pooled metrics (RMS over runs and t >= settle_s; drifts RMS over runs). → DataFrame."""
    import pandas as pd

    rows = []
    for cell in summaries.values():
        rows_c = runs[(runs["cell"] == cell.id) & ~runs["diverged"].astype(bool)]
        row = {"cell": cell.id, "strategy": cell.strategy, "level": "" if cell.level is None else f"{cell.level:g}",
               "runs": cell.n_runs, "diverged": cell.n_diverged,
               # lost: finite but confidently wrong (metrics.LOST_NEES_FACTOR); kept in every statistic, flagged here
               "lost": int(runs.loc[runs["cell"] == cell.id, "lost"].fillna(False).astype(bool).sum())
               if "lost" in runs else 0}
        for column in ("pos_rms_m", "vel_rms_mps", "roll_rms_deg", "pitch_rms_deg", "yaw_rms_deg",
                       *(c for c in runs.columns if c.startswith(("drift_ne_", "drift_e_")))):
            values = rows_c[column].to_numpy(dtype=float) if column in rows_c else np.empty(0)
            # All NaN: the cell has no such window (e.g. no second outage under an outage sweep).
            row[column] = metrics.pooled_rms(values) if np.isfinite(values).any() else np.nan
        for source, count in cell.gated.items():
            row[f"gated_{source}"] = count
        rows.append(row)
    return pd.DataFrame(rows)


def consistency_table(summaries: Mapping[str, CellSummary], settle_s: float):
    """Fraction of samples the run-averaged NEES / NIS lie in their 95 % band (about 0.95 if consistent).

    Columns: cell, statistic (``nees`` or ``nis_<source>``), dof, runs, band, mean_after_settle (time mean of the
    run average over t >= settle_s; ≈ dof if consistent), in_band_all, in_band_after_settle, gated (residuals the
    source's chi-square gate rejected, all runs).
    """
    import pandas as pd

    rows = []
    for cell in summaries.values():
        for stat, fractions in cell.consistency.items():
            if stat == "nees":
                values, dof, band = cell.nees, cell.nees_dof, f"[{cell.nees_band[0]:.3g}, {cell.nees_band[1]:.3g}]"
            else:
                source = stat[len("nis_"):]
                values, dof = cell.nis[source][0], cell.nis_dof[source]
                lo, hi = cell.nis[source][1], cell.nis[source][2]
                band = f"[{np.nanmedian(lo):.3g}, {np.nanmedian(hi):.3g}] (median)" if np.any(np.isfinite(lo)) \
                    else "-"
            after = (cell.time_s >= settle_s) & np.isfinite(values)
            row = {"cell": cell.id, "statistic": stat, "dof": dof, "runs": cell.n_used, "band": band,
                   "mean_after_settle": float(np.mean(values[after])) if np.any(after) else np.nan,
                   "in_band_all": fractions["all"], "in_band_after_settle": fractions["after_settle"],
                   "gated": cell.gated.get(stat[len("nis_"):], 0) if stat != "nees" else 0}
            for key, value in fractions.items():  # the run-count-free figures, per window
                kind, _, window = key.partition(":")
                if kind == "average":
                    row[f"avg_dof_{window}"], row[f"avg_dof_{window}_low"], row[f"avg_dof_{window}_high"] = value
                elif kind == "coverage":
                    row[f"coverage_{window}"] = value
            rows.append(row)
    return pd.DataFrame(rows)


def _duration_s(start: str | None, end: str | None) -> float:
    try:
        return (_dt.datetime.fromisoformat(end) - _dt.datetime.fromisoformat(start)).total_seconds()
    except (TypeError, ValueError):
        return float("nan")


#: Manifest keys under which a peak memory may be recorded (the harness records ``peak_rss_mb`` per cell: the largest
#: worker high-water mark while computing it).
PEAK_MEMORY_KEYS = ("peak_rss_mb", "peak_memory_mb", "max_rss_mb")


def _peak_memory(entry: Mapping[str, Any]) -> float:
    for key in PEAK_MEMORY_KEYS:
        if entry.get(key) is not None:
            return float(entry[key])
    return float("nan")


def cost_tables(manifest: Mapping[str, Any]):
    """Compute cost from the manifest: per cell (time per run and per run-step) and per session. → 2 DataFrames."""
    import pandas as pd

    scenario = manifest["config"]["scenario"]["scenario"]
    steps = int(round(scenario["duration_s"] * scenario["filter_rate_hz"]))
    rows = []
    for cid, entry in manifest["cells"].items():
        runs = int(entry.get("runs_done") or 0)
        compute = float(entry.get("compute_s") or 0.0)
        rows.append({"cell": cid, "strategy": entry.get("strategy"), "status": entry.get("status"), "runs": runs,
                     "steps_per_run": steps, "compute_s": compute,
                     "per_run_s": compute / runs if runs else np.nan,
                     "per_run_step_us": 1e6 * compute / (runs * steps) if runs and steps else np.nan,
                     "reused": bool(entry.get("reused", False)), "peak_memory_mb": _peak_memory(entry)})
    sessions = []
    for i, s in enumerate(manifest.get("sessions", [])):
        sessions.append({"session": i, "command": "navbench " + shlex.join(map(str, s.get("argv", []))),
                         "executor": s.get("executor"), "workers": s.get("workers"), "status": s.get("status"),
                         "started_at": s.get("started_at"), "finished_at": s.get("finished_at"),
                         "wall_s": _duration_s(s.get("started_at"), s.get("finished_at")),
                         "units_computed": sum((s.get("units_computed") or {}).values()),
                         "peak_memory_mb": _peak_memory(s)})
    return pd.DataFrame(rows), pd.DataFrame(sessions)


def provenance(manifest: Mapping[str, Any], results_dir: Path) -> dict[str, Any]:
    """Everything needed to recompute the store: config hash, seed, runs, versions, git, command lines."""
    cfg = manifest["config"]
    return {
        "results_dir": str(results_dir),
        "matrix_file": manifest.get("matrix_file"),
        "scenario": cfg["scenario"]["scenario"]["name"],
        "config_hash": manifest.get("config_hash"),
        "seed": manifest.get("seed"),
        "runs": manifest.get("runs"),
        "streams": (f"run i draws from streams keyed by (seed {manifest.get('seed')}, scenario "
                    f"{cfg['scenario']['scenario']['name']!r}, run i, stream name); runs 0 … "
                    f"{int(manifest.get('runs', 0)) - 1}, the same in every cell"),
        "chunk_runs": manifest.get("chunk_runs"),
        "output_rate_hz": manifest.get("output_rate_hz"),
        "settle_s": cfg["matrix"].get("settle_s"),
        "navbench_version": manifest.get("navbench_version"),
        "git": manifest.get("git"),
        "plugins": manifest.get("plugins", {}),
        "status": manifest.get("status"),
        "created_at": manifest.get("created_at"),
        "finished_at": manifest.get("finished_at"),
        "commands": ["navbench " + shlex.join(map(str, s.get("argv", []))) for s in manifest.get("sessions", [])],
        "cell_hashes": {cid: e.get("hash") for cid, e in manifest["cells"].items()},
        "report_command": "navbench " + shlex.join(sys.argv[1:]) if Path(sys.argv[0]).name == "navbench" else None,
    }


# -- the report ------------------------------------------------------------------------------------------------------

#: At most this many cells get the observability section (each is one run of its strategy stepped again).
OBSERVABILITY_MAX_CELLS = 8
#: The axes the observability tables show (every axis is in observability.csv).
OBSERVABILITY_AXES = ("pos.n", "pos.e", "pos.d", "vel.n", "vel.e", "vel.d", "att.n", "att.e", "att.d",
                      "bias_acc.x", "bias_acc.y", "bias_acc.z")
OBSERVABILITY_INTRO = ("For run 0 of each unswept cell (the matrix's seed): the information each mission phase's "
                       "measurements bring about the error state at the phase's "
                       "start, through the filter's own linearisation (navbench.study.observability), scaled by "
                       "the filter's prior 1σ. Each entry is the 1σ that the prior and the phase's information "
                       "leave, as a fraction of the prior: 1.000 = nothing learnt, 0.010 = a hundredfold "
                       "reduction. att.n, att.e, att.d: the rotation errors about north, east, down; the weakest "
                       "direction is the eigenvector of the smallest scaled information (λ, in prior variances).")


def observability_table(config: Mapping[str, Any], cells: Mapping[str, Mapping[str, Any]], cell_ids: Sequence[str],
                        registry, settle_s: float, seed: int, max_cells: int = OBSERVABILITY_MAX_CELLS):
    """``(table, directions)``: per cell, mission phase and error-state axis the 1σ left as a fraction of the prior
    (``sd_ratio``), and per cell and phase the weakest direction. Cells with swept parameters are left out (their
    strategy is not the file's), and at most ``max_cells`` cells are analysed."""
    import pandas as pd

    from navbench.config import content_hash
    from navbench.simulation.scenario import Scenario
    from navbench.simulation.strategy import strategy_from_mapping
    from navbench.study.observability import mission_phases, phase_rows, record_linearization

    rows, directions = [], []
    chosen = [cid for cid in cell_ids if not cells[cid].get("params")][:max_cells]
    for cid in chosen:
        entry = cells[cid]
        data = cell_scenario(config, entry)
        scenario = Scenario(data=data, key=content_hash(data), source="")
        strategy = strategy_from_mapping(entry["strategy"], config["strategies"][entry["strategy"]], registry)
        lin = record_linearization(scenario, strategy, registry, run=0, seed=seed)
        phases = mission_phases(float(data["scenario"]["duration_s"]), settle_s, cell_outages(config, entry))
        cell_rows, cell_directions = phase_rows(lin, phases)
        rows += [{"cell": cid, **row} for row in cell_rows]
        directions += [{"cell": cid, **row} for row in cell_directions]
    columns = ["cell", "t0_s", "t1_s", "phase", "axis", "sd_ratio"]
    return (pd.DataFrame(rows, columns=columns),
            pd.DataFrame(directions, columns=["cell", "t0_s", "t1_s", "phase", "eigenvalue", "direction"]))


def _observability_blocks(table, directions) -> list[dict[str, Any]]:
    """Per cell: the headers and rows of its table (phases x shown axes) and its weakest directions."""
    blocks = []
    for cid in dict.fromkeys(table["cell"]):
        sub = table[table["cell"] == cid]
        shown = [a for a in OBSERVABILITY_AXES if a in set(sub["axis"])]
        rows = []
        for (t0, t1, phase), group in sub.groupby(["t0_s", "t1_s", "phase"], sort=False):
            value = dict(zip(group["axis"], group["sd_ratio"]))
            weakest = directions[(directions["cell"] == cid) & (directions["t0_s"] == t0)].iloc[0]
            rows.append([f"{t0:g}–{t1:g}", phase] + [f"{value[a]:.3f}" for a in shown]
                        + [f"λ = {weakest['eigenvalue']:.3g}: {weakest['direction']}"])
        blocks.append({"cell": cid, "headers": ["window (s)", "phase", *shown, "weakest direction"], "rows": rows})
    return blocks


@dataclass
class Report:
    """What :func:`build_report` wrote and computed."""

    out_dir: Path
    files: list[Path]
    figures: dict[str, Path]
    headline: Any
    paired: Any
    cells: Any
    consistency: Any
    cost: Any
    sessions: Any
    provenance: dict[str, Any]
    notes: list[str]
    baseline_cell: str | None = None  #: the cell of the baseline strategy (None when absent)
    sweep: Any = None  #: :func:`sweep_table` (None for a matrix without sweeps)
    sweep_axes: list[SweepAxis] = field(default_factory=list)
    paper_cells: list[str] = field(default_factory=list)  #: the cells at the paper's configuration
    baseline: str = DEFAULT_BASELINE  #: the baseline strategy
    baselines: list[str] = field(default_factory=list)  #: every strategy the ratios are taken against
    windows: Any = None  #: :func:`window_table` (per-window ratios; empty without scenario phases)
    levels: Any = None  #: :func:`level_table` (levels 2, 3 minus level 1 on the same draws)
    #: the reference study the store is compared with (:func:`select_reference`; :data:`NO_REFERENCE`: none)
    reference: Any = NO_REFERENCE
    observability: Any = None  #: :func:`observability_table` ``(table, directions)``; None when not computed

    @property
    def n_differs(self) -> int:
        """Numeric paper results more than 30 % off (the divergence checks are counted apart: :meth:`counts`)."""
        return self.counts()["numeric_differ"]

    def counts(self) -> dict[str, int]:
        """How the headline compares with the paper, numeric results and divergence checks apart.

        ``numeric``: rows with a non-zero paper number, ``numeric_agree`` of them within 30 %; ``checks``: the
        paper's "no run diverged" rows, ``checks_hold`` of them with no diverged run.
        """
        h = self.headline
        if not len(h):
            return dict.fromkeys(("numeric", "numeric_agree", "numeric_differ", "checks", "checks_hold"), 0)
        paper = h["paper"].astype(float)
        numeric = h[np.isfinite(paper) & (paper != 0.0)]
        checks = h[np.isfinite(paper) & (paper == 0.0)]
        differ = int(numeric["differs"].sum())
        return {"numeric": len(numeric), "numeric_agree": len(numeric) - differ, "numeric_differ": differ,
                "checks": len(checks), "checks_hold": len(checks) - int(checks["differs"].sum())}


def check_report_out(out: Path, manifest: Mapping[str, Any], overwrite: bool = False) -> None:
    """Refuse to write a report over another matrix's report, or into a non-empty directory that holds no report,
    unless ``overwrite`` (rewriting the report of the same matrix configuration is the normal, allowed case)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    if overwrite or not out.is_dir() or not any(out.iterdir()):
        return
    provenance = out / "provenance.json"
    if not provenance.exists():
        raise ConfigError(f"--out {out}: the directory is not empty and holds no navbench report (no "
                          f"provenance.json); add --overwrite to write into it, or choose another --out")
    try:
        stored = json.loads(provenance.read_text()).get("config_hash")
    except (OSError, ValueError):
        stored = None
    if stored != manifest.get("config_hash"):
        raise ConfigError(f"--out {out}: holds the report of another matrix (config {stored} there, "
                          f"{manifest.get('config_hash')} here); add --overwrite to replace it, or choose another "
                          "--out")


def build_report(results_dir: str | Path, out_dir: str | Path | None = None, *, registry=None,
                 baseline: str = DEFAULT_BASELINE, mission: bool = True, overwrite: bool = False,
                 observability: bool | None = None) -> Report:
    """Read the store at ``results_dir`` and write the report into ``out_dir`` (default ``results_dir/report``).

    registry: components (for the mission figure's truth and sensors; default: the installed plugins) ·
    baseline: strategy the others are compared with · mission: draw Fig. 3 (needs the plant plugin; the truth
    comes from the cache, else it is recomputed) · observability: the section of what the aiding makes observable
    (run 0 of each unswept cell stepped again; None: as ``mission``) · overwrite: see :func:`check_report_out`.
    Raises ConfigError if the store has no complete cell.
    """
    import pandas as pd

    from navbench.report import figures as rf

    results_dir = Path(results_dir)
    manifest = read_manifest(results_dir)
    out = Path(out_dir) if out_dir is not None else results_dir / "report"
    check_report_out(out, manifest, overwrite)
    complete = list_cells(results_dir)
    if not complete:
        raise ConfigError(f"{results_dir}: no complete cell to report on (status {manifest.get('status')!r}); run "
                          f"'navbench matrix' to completion first")
    notes: list[str] = []
    if manifest.get("status") != "complete":
        notes.append(f"The store's status is {manifest.get('status')!r}, not 'complete': the report covers the "
                     f"{len(complete)} complete cell(s) only.")
    missing = [cid for cid in manifest["cells"] if cid not in complete]
    if missing:
        notes.append(f"Cells not complete and left out: {', '.join(missing)}.")
    config = manifest["config"]
    settle_s = float(config["matrix"].get("settle_s", 30.0))
    windows = _windows(config)
    reference = select_reference(config, registry)
    axes = sweep_axes(config, reference)

    summaries: dict[str, CellSummary] = {}
    for cid in complete:
        ds = open_cell(results_dir, cid)
        entry = manifest["cells"][cid]
        # Each cell's own outages (an outage sweep changes them), plus the swept outage of each outage sweep.
        named = {a.drift_key: a.cell_window(entry) for a in axes if a.cell_window(entry) is not None}
        summaries[cid] = summarize_cell(ds, settle_s, cell_outages(config, entry), named_windows=named,
                                        phases=metrics.scenario_windows(cell_scenario(config, entry), settle_s),
                                        reference=reference)
        del ds  # one cell's dataset in memory at a time
    if not any(c.strategy == baseline for c in summaries.values()):
        notes.append(f"No complete {baseline!r} cell: no ratios or paired comparisons against it.")

    runs = read_runs(results_dir, complete)
    drifts = pd.concat([s.per_run.assign(cell=cid) for cid, s in summaries.items()], ignore_index=True)
    runs = runs.drop(columns=[c for c in drifts.columns if c not in ("cell", "run") and c in runs.columns])
    runs = runs.merge(drifts, on=["cell", "run"], how="left")

    # The paper's numbers apply only to the cells at its configuration (all of them without sweeps).
    paper_cells = {cid: s for cid, s in summaries.items()
                   if in_paper_configuration(config, manifest["cells"][cid], reference)}
    if axes:
        notes.append(f"The matrix has {len(axes)} sweep(s): the paper comparison and Figs. 4–9 show only the "
                     f"{len(paper_cells)} cell(s) at the paper's configuration ({', '.join(paper_cells) or 'none'}); "
                     "the Sweeps section shows every cell against its swept value.")
    baselines = baseline_strategies(paper_cells or summaries, baseline)
    headline = headline_table(runs, paper_cells, manifest["cells"], baseline, baselines, reference.claims)
    paired = paired_table(runs, summaries, manifest["cells"], baseline)
    phase_windows = metrics.scenario_windows(config["scenario"], settle_s)
    by_window = window_table(runs, paper_cells or summaries, manifest["cells"], baselines, phase_windows)
    levels = level_table(runs, paper_cells, manifest["cells"], list(phase_windows))
    cells = cells_table(runs, summaries)
    lost = {row["cell"]: int(row["lost"]) for _, row in cells.iterrows() if row.get("lost", 0)}
    if lost:
        notes.append("Runs that lost track (not diverged: P stayed finite, but the time-mean NEES after settling is "
                     f"over {metrics.LOST_NEES_FACTOR:g}× the number of states): "
                     + ", ".join(f"{cell} {count} of {summaries[cell].n_runs}" for cell, count in lost.items())
                     + ". They stay in every statistic; the column 'lost' of the per-cell table counts them.")
    consistency = consistency_table(summaries, settle_s)
    cost, sessions = cost_tables(manifest)
    prov = provenance(manifest, results_dir)
    sweep = sweep_table(runs, summaries, manifest["cells"], axes, baseline) if axes else None
    observed = None
    if mission if observability is None else observability:
        try:
            observed = observability_table(config, manifest["cells"], list(paper_cells) or list(summaries),
                                           registry or _installed_registry(), settle_s, int(manifest["seed"]))
        except NavbenchError as exc:  # a report without the section is still a report; say why it is missing
            notes.append(f"Observability section not computed: {exc}")

    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    baseline_cell = next((c.id for c in paper_cells.values() if c.strategy == baseline),
                         next((c.id for c in summaries.values() if c.strategy == baseline), None))
    colors = rf.cell_colors(list(summaries), baseline_cell)
    # Figs. 4–9, NEES and NIS: the paper's configuration (a sweep's every cell would be unreadable there).
    ordered = list(paper_cells.values()) or list(summaries.values())
    figures: dict[str, Path] = {}
    if len(headline) and (np.isfinite(headline["paper"].astype(float)) & (headline["paper"] != 0.0)).any():
        figures["forest"] = rf.plot_forest(headline, fig_dir / "forest.png", DIFFERS_THRESHOLD, PROBABILITY)
    if mission:
        try:
            figures["mission"] = _mission_figure(config, manifest.get("matrix_file") or "", fig_dir / "mission.png",
                                                 registry)
        except Exception as exc:  # a report without Fig. 3 is still a report; say why it is missing
            notes.append(f"Mission figure (Fig. 3) not drawn: {type(exc).__name__}: {exc}")
    for variable in ("pos_err", "vel_err", "euler_err", "vd_vel_err", "vd_acc_err", "vd_omega_err"):
        having = [c for c in ordered if variable in c.rms]
        if having:
            figures[variable] = rf.plot_error_rms(having, variable, fig_dir / f"{variable}_rms.png", windows,
                                                  colors, settle_s=settle_s)
    figures["nees"] = rf.plot_nees(ordered, fig_dir / "nees.png", windows, colors, PROBABILITY)
    if any(c.nis for c in ordered):
        figures["nis"] = rf.plot_nis(ordered, fig_dir / "nis.png", windows, colors, PROBABILITY)
    strategies = list(dict.fromkeys(c.strategy for c in summaries.values()))
    strategy_colors = rf.cell_colors(strategies, baseline if baseline in strategies else None)
    for axis in axes:
        for column, _label, _unit in sweep_metrics(axis):
            rows = sweep[(sweep["sweep"] == axis.name) & (sweep["column"] == column)]
            if len(rows):
                figures[f"sweep:{axis.name}:{column}"] = rf.plot_sweep(
                    rows, axis, fig_dir / f"sweep_{axis.name}_{_short(column)}.png", strategy_colors, baseline,
                    PROBABILITY)
        entries = {cid: manifest["cells"][cid] for cid in summaries}
        if any(axis.name in entries[cid].get("params", {}) for cid in summaries):  # none complete yet: no figure
            figures[f"sweep:{axis.name}:time"] = rf.plot_sweep_time(
                list(summaries.values()), entries, axis, fig_dir / f"sweep_{axis.name}_time.png", windows, baseline)

    files = []
    tables = [("headline", headline), ("windows", by_window), ("levels", levels), ("paired", paired), ("cells", cells),
              ("consistency", consistency),
              ("cost", cost), ("sessions", sessions)] + ([("sweep", sweep)] if sweep is not None else [])
    if observed is not None and len(observed[0]):
        tables += [("observability", observed[0]), ("observability_directions", observed[1])]
        figures["observability"] = rf.plot_observability(observed[0], fig_dir / "observability.png",
                                                         OBSERVABILITY_AXES)
    for name, table in tables:
        path = out / f"{name}.csv"
        table.to_csv(path, index=False, float_format="%.10g")
        files.append(path)
    (out / "provenance.json").write_text(json.dumps(prov, indent=1, default=str) + "\n")
    files.append(out / "provenance.json")
    report = Report(out, files, figures, headline, paired, cells, consistency, cost, sessions, prov, notes,
                    baseline_cell, sweep, axes, list(paper_cells), baseline, baselines, by_window, levels, reference,
                    observed if observed is not None and len(observed[0]) else None)
    (out / "summary.md").write_text(render_markdown(report, manifest, windows, settle_s))
    (out / "index.html").write_text(render_html(report, manifest, windows, settle_s))
    files += [out / "summary.md", out / "index.html"]
    return report


def _installed_registry():
    from navbench.plugins import load_registry

    return load_registry()


def _short(column: str) -> str:
    """A runs-table column as a figure-file suffix: ``pos_rms_m`` → ``pos_rms``, a swept drift → ``drift``."""
    if column.startswith("drift_ne_sweep_"):
        return "drift"
    return column.rsplit("_", 1)[0]


def _mission_figure(config: Mapping[str, Any], source: str, path: Path, registry) -> Path:
    """Fig. 3 of the matrix's base scenario, exactly as ``navbench scenario show --plot`` draws it."""
    from navbench.config import content_hash
    from navbench.report.plotting import plot_summarized_mission
    from navbench.simulation.pipeline import get_truth
    from navbench.simulation.scenario import Scenario
    from navbench.simulation.summary import summarize

    if registry is None:
        from navbench.plugins import load_registry

        registry = load_registry()
    data = config["scenario"]
    scenario = Scenario(data=data, key=content_hash(data), source=source)
    truth = get_truth(scenario, registry)
    return plot_summarized_mission(truth, scenario, summarize(scenario, truth, registry), path)


# -- rendering -------------------------------------------------------------------------------------------------------

def fmt(value: Any, digits: int = 3) -> str:
    """A number for a table: ``digits`` significant digits (no exponent from 0.001 to 10⁶), '–' for NaN/None."""
    if value is None or (isinstance(value, (float, np.floating)) and not math.isfinite(value)):
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if v == 0.0:
            return "0"
        if 1e-3 <= abs(v) < 1e6:
            return f"{v:#.{digits}g}".rstrip(".") if abs(v) < 10 ** digits else f"{v:.0f}"
        return f"{v:.{digits - 1}e}"
    return str(value)


def _percent(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:+.0%}"


def embed_png(path: str | Path) -> str:
    """A ``data:`` URI of a PNG file (the page needs no other file)."""
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


#: Figures in page order: key → (title, caption).
#: The forest plot that opens the report (not repeated among the figures).
FOREST_TEXT = ("The headline at a glance", "Each numeric result the paper states, as navbench's value divided by the "
               "paper's, on a log axis: the point is navbench's value, the bar its 95 % interval (ratios: paired "
               "bootstrap over runs), the grey band ±30 % of the paper. One colour per baseline the ratio is taken "
               "against. The divergence checks (the paper: none) are counted apart, in the sentence above.")

FIGURE_TEXT: Mapping[str, tuple[str, str]] = {
    "mission": ("Mission (paper Fig. 3)", "The truth trajectory of the matrix's base scenario, the transponder, the "
                "USBL fixes kept and lost in the outages, the current window."),
    "pos_err": ("Position error (paper Fig. 4)", "RMS over runs of each NED component of the position error."),
    "vel_err": ("Velocity error (paper Fig. 5)", "RMS over runs of each NED component of the velocity error."),
    "euler_err": ("Attitude error (paper Fig. 6)", "RMS over runs of the roll, pitch and yaw errors."),
    "vd_vel_err": ("VD model velocity error (paper Fig. 7)", "Linear velocity of the embedded (perturbed) model "
                   "integrated on its own, minus the truth, body frame; the filter does not use it (as in the "
                   "paper)."),
    "vd_acc_err": ("VD model acceleration error (paper Fig. 8)", "Linear acceleration the embedded model gives, "
                   "minus the truth, body frame: what enters the z_v residual."),
    "vd_omega_err": ("VD model angular velocity error (paper Fig. 9)", "The VD's integrated angular velocity minus "
                     "the truth, body frame: what enters the z_ω residual."),
    "nees": ("NEES", "Run-averaged NEES of the full error state; grey: the two-sided 95 % chi-square band for the "
             "number of runs (Bar-Shalom et al. 2001, §5.4). Above the band: the filter is overconfident."),
    "nis": ("NIS", "Run-averaged NIS of each aiding source at the samples where it updated, with its 95 % band."),
}

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1240px;
padding:0 18px 40px;color:#1b1b1b;line-height:1.45}
h1{font-size:1.6em;margin:18px 0 4px}h2{border-bottom:2px solid #ddd;padding-bottom:3px;margin-top:34px}
h3{margin:20px 0 6px}
table{border-collapse:collapse;font-size:13px;margin:8px 0 14px}th,td{border:1px solid #d6d6d6;padding:3px 7px;
vertical-align:top}th{background:#f2f2f2;text-align:left}td.num{text-align:right;font-variant-numeric:tabular-nums;
white-space:nowrap}tr:nth-child(even) td{background:#fafafa}
.differs{color:#fff;background:#b3261e;border-radius:3px;padding:1px 5px;font-weight:600;white-space:nowrap}
.agrees{color:#1e6b2e;font-weight:600;white-space:nowrap}.muted{color:#666}.small{font-size:12px}
.note{background:#fff4ce;border-left:4px solid #e0a800;padding:6px 10px;margin:8px 0}
.verdict{background:#eef4fb;border-left:4px solid #2f6db5;padding:8px 12px;margin:10px 0}
figure{margin:16px 0 26px}figure img{max-width:100%;height:auto;border:1px solid #e2e2e2}
.scroll{overflow-x:auto;max-width:100%}
figcaption{font-size:13px;color:#444;margin-top:4px}nav a{margin-right:12px}code{background:#f4f4f4;padding:0 3px}
"""


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _html_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], numeric: Sequence[bool] | None = None,
                raw: bool = False) -> str:
    """An HTML table; cells are escaped unless ``raw`` (then they are HTML already)."""
    numeric = numeric or [False] * len(headers)
    head = "".join(f"<th>{_esc(h)}</th>" for h in headers)
    body = []
    num = ' class="num"'
    for row in rows:
        cells = "".join(f"<td{num if numeric[k] else ''}>{cell if raw else _esc(cell)}</td>"
                        for k, cell in enumerate(row))
        body.append(f"<tr>{cells}</tr>")
    # A wide table scrolls inside its own box instead of widening the page.
    return (f"<div class=\"scroll\"><table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            "</div>")


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def clean(cell: Any) -> str:
        return str(cell).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(map(clean, headers)) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(map(clean, row)) + " |" for row in rows]
    return "\n".join(lines)


def _verdict(row: Mapping[str, Any]) -> tuple[str, str]:
    """(plain text, HTML) of a headline row's comparison with the paper."""
    if not np.isfinite(row["paper"]):
        return "no paper number", '<span class="muted">no paper number</span>'
    if not np.isfinite(row["navbench"]):
        return "MISSING (no navbench value)", '<span class="differs">missing (no navbench value)</span>'
    if row["paper"] == 0.0:
        text = "agrees (none)" if not row["differs"] else f"DIFFERS ({fmt(row['navbench'])}, paper none)"
        tag = ('<span class="agrees">agrees (none)</span>' if not row["differs"]
               else f'<span class="differs">differs ({_esc(fmt(row["navbench"]))}, paper none)</span>')
        return text, tag
    if row["differs"]:
        how = _percent(row["vs_paper"]) if np.isfinite(row["vs_paper"]) else f"paper {fmt(row['paper'])}"
        return f"DIFFERS ({how})", f'<span class="differs">differs ({_esc(how)})</span>'
    how = _percent(row["vs_paper"]) if np.isfinite(row["vs_paper"]) else "equal"
    return f"agrees ({how})", f'<span class="agrees">within 30 % ({_esc(how)})</span>'


def _headline_rows(headline) -> list[dict[str, Any]]:
    rows = []
    for row in headline.to_dict("records"):
        ci = (f"[{fmt(row['ci_low'])}, {fmt(row['ci_high'])}]" if np.isfinite(row["ci_low"]) else "")
        text, tag = _verdict(row)
        value = int(row["navbench"]) if row["metric"] == "diverged runs" else row["navbench"]
        rows.append({"metric": row["metric"], "cell": row["cell"], "navbench": fmt(value), "ci": ci,
                     "unit": row["unit"], "paper": fmt(row["paper"]), "text": text, "tag": tag,
                     "says": row["paper_says"], "where": row["paper_where"], "baseline": row["baseline"],
                     "runs": row["runs"]})
    return rows


WINDOW_HEADERS = ("cell", "baseline", "window", "metric", "unit", "baseline RMS", "cell RMS", "ratio baseline/cell",
                  "95 % interval", "runs")


def _window_rows(table) -> list[list[str]]:
    if table is None or not len(table):
        return []
    return [[r["cell"], r["baseline"], f"{r['window']} [{r['t0_s']:g}, {r['t1_s']:g}] s", r["metric"], r["unit"],
             fmt(r["rms_baseline"]), fmt(r["rms_cell"]), fmt(r["ratio"]), f"[{fmt(r['ci_low'])}, {fmt(r['ci_high'])}]",
             str(r["runs"])] for r in table.to_dict("records")]


WINDOW_INTRO = ("The same ratios over the scenario's phases (navbench.study.metrics.scenario_windows): before the "
                "water current, where the VD model is right up to its parameter errors, and from the current's onset "
                "to the end, where the model, which knows no current, pulls the filter. Pooled RMS over the window's "
                "samples and the runs, ratio with its 95 % paired bootstrap interval; windows.csv has every row.")


LEVEL_INTRO = ("The paper: levels 1–2 give 2.5x lower position errors than the baseline, level 3 1.5x (§VI), so level "
               "3 should be worse than level 1. Per-run difference level k − level 1 on the same draws, mean and 95 % "
               "t-interval; levels.csv has every row.")


def _paired_rows(paired) -> list[list[str]]:
    return [[r["cell"], r["baseline"], r["metric"], r["unit"], fmt(r["mean_baseline"]), fmt(r["mean_cell"]),
             fmt(r["mean_difference"]), f"[{fmt(r['ci_low'])}, {fmt(r['ci_high'])}]",
             "yes" if r["significant"] else "no", r["runs"]] for r in paired.to_dict("records")]


PAIRED_HEADERS = ("cell", "baseline", "metric", "unit", "baseline mean", "cell mean", "mean difference",
                  "95 % t-interval", "interval excludes 0", "runs")


def _cells_rows(cells) -> tuple[list[str], list[list[str]]]:
    headers = [c for c in cells.columns]
    return headers, [[fmt(v) if not isinstance(v, str) else v for v in row] for row in cells.itertuples(index=False)]


def _consistency_windows(consistency) -> list[str]:
    """The windows of the run-count-free columns (``avg_dof_<w>``), ``after_settle`` first."""
    return [c[len("avg_dof_"):] for c in consistency.columns
            if c.startswith("avg_dof_") and not c.endswith(("_low", "_high"))]


def _consistency_headers(consistency) -> tuple[str, ...]:
    extra = []
    for w in _consistency_windows(consistency):
        label = "t ≥ settle" if w == "after_settle" else w
        extra += [f"ANEES or ANIS / dof [95 %], {label}", f"sample coverage, {label}"]
    return ("cell", "statistic", "dof", "runs", *extra, "run average in its band (t ≥ settle)", "gated residuals")


def _consistency_rows(consistency) -> list[list[str]]:
    rows = []
    for r in consistency.to_dict("records"):
        extra = []
        for w in _consistency_windows(consistency):
            mean, lo, hi = r.get(f"avg_dof_{w}"), r.get(f"avg_dof_{w}_low"), r.get(f"avg_dof_{w}_high")
            extra += [_interval_text(mean, lo, hi) if mean is not None else "–",
                      fmt(r.get(f"coverage_{w}"), 2)]
        rows.append([r["cell"], r["statistic"], r["dof"], r["runs"], *extra, fmt(r["in_band_after_settle"], 2),
                     r["gated"]])
    return rows


CONSISTENCY_INTRO = (
    "Figures that mean the same at 50 and 300 runs (docs/results.md): ANEES/dof is the time-and-run mean of the NEES "
    "over its state count (ANIS/dof: Σ NIS / Σ dof), ≈ 1 if consistent, with the t-interval over runs; the sample "
    "coverage is the share of (run, time) samples inside the single-sample 95 % χ² band, ≈ 0.95 if consistent. "
    "Kept for comparison: the share of time the run-averaged statistic lies in its band for this run count, whose "
    "band narrows as runs grow.")


def _cost_rows(cost) -> list[list[str]]:
    return [[r["cell"], r["status"], r["runs"], r["steps_per_run"], fmt(r["compute_s"]), fmt(r["per_run_s"]),
             fmt(r["per_run_step_us"]), "yes" if r["reused"] else "no",
             fmt(r["peak_memory_mb"]) if np.isfinite(r["peak_memory_mb"]) else "not recorded"]
            for r in cost.to_dict("records")]


COST_HEADERS = ("cell", "status", "runs", "filter steps per run", "compute (s)", "per run (s)",
                "per run-step (µs)", "reused", "peak memory (MB)")


def _session_rows(sessions) -> list[list[str]]:
    return [[r["session"], r["command"], r["executor"], r["workers"], r["status"], fmt(r["wall_s"]),
             r["units_computed"], r["started_at"]] for r in sessions.to_dict("records")]


SESSION_HEADERS = ("session", "command", "executor", "workers", "status", "wall time (s)", "units computed",
                   "started")

DEFINITIONS = [
    "RMS metrics: per run, the RMS over t ≥ settle_s of the error (3-D norm for position and velocity, each Euler "
    "angle for attitude); a cell's value pools all its runs, sqrt(mean over runs of the per-run RMS²), so it is the "
    "RMS over every (run, time) sample after settle_s.",
    "Ratio unaided/VD: the pooled RMS of the baseline over the VD cell's, on the same runs (runs diverged in either "
    "are left out); 95 % interval: paired bootstrap over runs (4000 resamples, fixed seed).",
    "Drift over an outage: per run, the change of the position error over the window, Δδp = δp(t1) − δp(t0) at the "
    "output samples nearest the window ends; 'horizontal' is |Δδp_NE|, 'y drift' is |Δδp_E| (y = east in NED, the "
    "paper's y); a cell's value is the RMS over runs, the size of the drift a typical run sees.",
    "Paired comparisons: per-run difference cell − baseline (same noise draws and initial errors), mean and "
    "two-sided 95 % Student-t interval; 'interval excludes 0' marks a difference the runs resolve.",
    "Consistency: the NEES (NIS) averaged over the non-diverged runs at each output time against the two-sided 95 % "
    "band χ²_{Σdof}(0.025)/n … χ²_{Σdof}(0.975)/n; a consistent filter is in the band about 95 % of the time.",
    "'differs': navbench is more than 30 % from the paper's number (relative), or not 0 where the paper says none.",
]


def _prov_rows(prov: Mapping[str, Any]) -> list[tuple[str, str]]:
    git = prov.get("git") or {}
    git_text = f"{git.get('commit', '?')}{' (dirty working tree)' if git.get('dirty') else ''}" if git else "unknown"
    rows = [("matrix file", prov.get("matrix_file")), ("scenario", prov.get("scenario")),
            ("config hash", prov.get("config_hash")), ("master seed", prov.get("seed")),
            ("runs per cell", prov.get("runs")), ("random streams", prov.get("streams")),
            ("chunk runs", prov.get("chunk_runs")), ("output rate", f"{prov.get('output_rate_hz')} Hz"),
            ("settle_s", f"{prov.get('settle_s')} s"), ("navbench", prov.get("navbench_version")),
            ("git commit", git_text), ("store status", prov.get("status")),
            ("created / finished", f"{prov.get('created_at')} / {prov.get('finished_at')}")]
    rows += [(f"command {i}", cmd) for i, cmd in enumerate(prov.get("commands", []))]
    if prov.get("report_command"):
        rows.append(("report command", prov["report_command"]))
    return [(k, "–" if v is None else str(v)) for k, v in rows]


def _title(manifest: Mapping[str, Any]) -> tuple[str, str]:
    sc = manifest["config"]["scenario"]["scenario"]
    cells = manifest["cells"]
    return (f"navbench report: {sc['name']}",
            f"{len(cells)} cell(s) × {manifest.get('runs')} Monte Carlo runs, {sc['duration_s']:g} s missions, "
            f"matrix file {manifest.get('matrix_file')}, seed {manifest.get('seed')}")


def _summary_sentence(report: Report) -> str:
    if not report.reference.claims:
        return "No reference study applies to this store (no report section of a plugin does): no paper numbers."
    c = report.counts()
    against = " and ".join(f"'{b}'" for b in report.baselines) or f"'{report.baseline}'"
    return (f"Of the {c['numeric']} numeric results the paper states (ratios against {against}), {c['numeric_agree']} "
            f"are within 30 % of navbench's and {c['numeric_differ']} differ by more (flagged 'differs' below). "
            f"Apart from those, {c['checks_hold']} of the {c['checks']} divergence checks hold (the paper: no run "
            f"diverged). {report.reference.note}").rstrip()


def _interval_text(mean: float, lo: float, hi: float) -> str:
    return f"{fmt(mean)} [{fmt(lo)}, {fmt(hi)}]" if np.isfinite(lo) else fmt(mean)


def _sweep_intro(axis: SweepAxis, report: Report, settle_s: float) -> str:
    """What one sweep's figures and tables show, in words."""
    values = ", ".join(axis.labels)
    applies = sorted(set(report.sweep[(report.sweep["sweep"] == axis.name) & report.sweep["applies"]]["strategy"]))
    text = (f"{axis.param} swept over {values} (axis: {axis.title}), applied to {', '.join(applies)}. Each point is "
            f"the mean over the non-diverged runs of the per-run metric (RMS over t ≥ {settle_s:g} s for position "
            f"and yaw), with the two-sided {PROBABILITY:.0%} Student-t interval of that mean; the lower panel and "
            f"the Δ columns are the paired difference with the matching '{report.baseline}' cell (the same "
            "values of the sweeps it has; same runs, same draws), with its t-interval (*: excludes 0).")
    if axis.windows:
        t0 = axis.windows[0][0]
        text += (f" The drift over the swept outage is, per run, |Δδp_NE| = |δp_NE(t0 + L) − δp_NE(t0)| over the "
                 f"cell's own swept window [{t0:g}, {t0:g} + L] s (at the output samples nearest its ends); for "
                 "L = 0 (no such outage) it is 0 by definition.")
    return text + (" The mean of per-run RMS values is not the pooled RMS of the other tables (√ of the mean of "
                   "squares), so the two differ slightly.")


def _sweep_pivot(report: Report, axis: SweepAxis, column: str) -> tuple[list[str], list[list[str]], list[str]]:
    """One (sweep, metric) as a table: a row per swept value, per strategy its mean and the paired Δ vs baseline.

    Returns (headers, rows, reference sentences for the strategies the sweep does not apply to).
    """
    table = report.sweep[(report.sweep["sweep"] == axis.name) & (report.sweep["column"] == column)]
    unit = table["unit"].iloc[0]
    swept = [(k, part) for k, part in table[table["applies"]].groupby(["strategy", "group"], sort=False)]
    headers = [f"{axis.name}"]
    for (strategy, group), part in swept:
        name = strategy + (f" [{group}]" if group else "")
        headers.append(f"{name} ({unit})")
        if np.isfinite(part["diff_mean"].to_numpy(dtype=float)).any():
            headers.append(f"{name} − {part['baseline'].iloc[0].split('__')[0]} ({unit})")
    rows = []
    for label in axis.labels:
        row = [label]
        for (_key, part) in swept:
            hit = part[part["label"] == label]
            r = hit.iloc[0] if len(hit) else None
            row.append(_interval_text(r["mean"], r["ci_low"], r["ci_high"]) if r is not None else "–")
            if np.isfinite(part["diff_mean"].to_numpy(dtype=float)).any():
                row.append("–" if r is None or not np.isfinite(r["diff_mean"]) else
                           _interval_text(r["diff_mean"], r["diff_ci_low"], r["diff_ci_high"])
                           + (" *" if r["diff_excludes_0"] else ""))
        rows.append(row)
    refs = [f"{r['strategy']}{f' [{r.group}]' if r['group'] else ''} (not swept): "
            f"{_interval_text(r['mean'], r['ci_low'], r['ci_high'])} {unit}"
            for _i, r in table[~table["applies"]].iterrows()]
    return headers, rows, refs


def _sweep_blocks(report: Report, settle_s: float) -> list[dict[str, Any]]:
    """The Sweeps section as data, rendered by both the page and the Markdown: per sweep, its intro, figures and
    one table per metric."""
    blocks = []
    for axis in report.sweep_axes:
        figures, tables = [], []
        for column, label, _unit in sweep_metrics(axis):
            key = f"sweep:{axis.name}:{column}"
            if key in report.figures:
                figures.append((f"{label} against {axis.name}", report.figures[key]))
                tables.append((label, *_sweep_pivot(report, axis, column)))
        if f"sweep:{axis.name}:time" in report.figures:
            figures.append((f"Horizontal position RMS against time, per value of {axis.name}",
                            report.figures[f"sweep:{axis.name}:time"]))
        blocks.append({"axis": axis, "intro": _sweep_intro(axis, report, settle_s), "figures": figures,
                       "tables": tables})
    return blocks


def render_html(report: Report, manifest: Mapping[str, Any], windows: Mapping[str, Any], settle_s: float) -> str:
    """The self-contained ``index.html``: figures as base64 PNG, inline CSS, no script and no external resource."""
    title, subtitle = _title(manifest)
    generated = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    parts = [f"<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{_esc(title)}</title>"
             f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><style>{_CSS}</style>"
             f"</head><body><h1>{_esc(title)}</h1><p class=\"muted\">{_esc(subtitle)}. "
             + (f"Compared with {_esc(report.reference.title)}. " if report.reference.title else "")
             + f"Generated {generated} by navbench "
             f"{_esc(manifest.get('navbench_version'))}.</p>",
             "<nav><a href=\"#headline\">Paper vs navbench</a><a href=\"#figures\">Figures</a>"
             + ("<a href=\"#sweeps\">Sweeps</a>" if report.sweep_axes else "") + "<a href=\"#cells\">"
             "Cells</a><a href=\"#paired\">Paired comparisons</a><a href=\"#consistency\">Consistency</a>"
             + ("<a href=\"#observability\">Observability</a>" if report.observability is not None else "")
             + "<a href=\"#cost\">Compute cost</a><a href=\"#provenance\">Provenance</a><a href=\"#definitions\">"
             "Definitions</a></nav>"]
    parts += [f"<p class=\"note\">{_esc(n)}</p>" for n in report.notes]
    parts.append(f"<p class=\"verdict\">{_esc(_summary_sentence(report))}</p>")
    if "forest" in report.figures:
        parts.append(f"<figure id=\"fig-forest\"><img src=\"{embed_png(report.figures['forest'])}\" alt=\""
                     f"{_esc(FOREST_TEXT[0])}\"><figcaption><b>{_esc(FOREST_TEXT[0])}.</b> {_esc(FOREST_TEXT[1])}"
                     "</figcaption></figure>")

    parts.append("<h2 id=\"headline\">The paper's headline results next to navbench's</h2>")
    rows = [[_esc(r["metric"]), _esc(r["cell"]), _esc(r["baseline"]), f"<b>{_esc(r['navbench'])}</b>",
             _esc(r["ci"]), _esc(r["unit"]), _esc(r["paper"]), r["tag"],
             f"{_esc(r['says'])} <span class=\"muted small\">({_esc(r['where'])})</span>" if r["says"] else "",
             _esc(r["runs"])] for r in _headline_rows(report.headline)]
    parts.append(_html_table(("metric", "cell", "vs baseline", "navbench", "95 % interval", "unit", "paper",
                              "vs paper", "the paper says", "runs"), rows,
                             (False, False, False, True, True, False, True, False, False, True), raw=True))
    parts.append("<p class=\"small muted\">Ratios are baseline ÷ VD cell on the same runs (larger: VD better). "
                 "Drifts are RMS over runs of the per-run drift over the outage. Definitions at the end.</p>")
    parts.append("<h3 id=\"why\">Why navbench differs from the paper where it does</h3><ul>"
                 + "".join(f"<li>{_esc(s)}</li>" for s in report.reference.explanations(report)) + "</ul>")

    window_rows = _window_rows(report.windows)
    if window_rows:
        parts.append("<h2 id=\"windows\">Where the VD helps: ratios per mission phase</h2>"
                     f"<p class=\"small\">{_esc(WINDOW_INTRO)}</p>")
        parts.append(_html_table(WINDOW_HEADERS, window_rows, (False,) * 5 + (True,) * 5))
    if report.levels is not None and len(report.levels):
        parts.append(f"<h2 id=\"levels\">The paper's level ordering</h2><p class=\"small\">{_esc(LEVEL_INTRO)}</p>")
        parts.append(_html_table(PAIRED_HEADERS, _paired_rows(report.levels), [False] * 4 + [True] * 4 + [False, True]))
    parts.append("<h2 id=\"figures\">Figures</h2>")
    window_text = ", ".join(f"[{a:g}, {b:g}] s" for a, b in windows.get("outages_s", [])) or "none"
    current = windows.get("current")
    parts.append(f"<p class=\"small\">Shaded: USBL outages {_esc(window_text)} (orange, hatched)"
                 + (f"; current {current['speed_mps']:g} m/s from {current['from_deg']:g}° during "
                    f"[{current['start_s']:g}, {current['end_s']:g}] s (blue)" if current else "")
                 + f". RMS curves leave diverged runs out; dotted line: settle_s = {settle_s:g} s.</p>")
    for key, (fig_title, caption) in FIGURE_TEXT.items():
        if key not in report.figures:
            continue
        parts.append(f"<figure id=\"fig-{key}\"><h3>{_esc(fig_title)}</h3><img src=\"{embed_png(report.figures[key])}\""
                     f" alt=\"{_esc(fig_title)}\"><figcaption>{_esc(caption)}</figcaption></figure>")

    if report.sweep_axes:
        parts.append("<h2 id=\"sweeps\">Sweeps</h2>")
        for block in _sweep_blocks(report, settle_s):
            axis = block["axis"]
            parts.append(f"<h3 id=\"sweep-{_esc(axis.name)}\">{_esc(axis.name)}</h3><p class=\"small\">"
                         f"{_esc(block['intro'])}</p>")
            for fig_title, path in block["figures"]:
                parts.append(f"<figure><img src=\"{embed_png(path)}\" alt=\"{_esc(fig_title)}\"><figcaption>"
                             f"{_esc(fig_title)}</figcaption></figure>")
            for label, headers, rows, refs in block["tables"]:
                parts.append(f"<h4>{_esc(label)}: mean [95 % t-interval]</h4>")
                parts.append(_html_table(headers, rows, [False] + [True] * (len(headers) - 1)))
                parts += [f"<p class=\"small muted\">{_esc(r)}</p>" for r in refs]

    parts.append("<h2 id=\"cells\">Per-cell metrics</h2><p class=\"small muted\">Pooled over the non-diverged runs "
                 "and t ≥ settle_s (RMS); drifts RMS over runs; gated: residuals rejected by the source's "
                 "chi-square gate, all runs.</p>")
    headers, rows = _cells_rows(report.cells)
    parts.append(_html_table(headers, rows, [h not in ("cell", "strategy") for h in headers]))

    parts.append("<h2 id=\"paired\">Paired comparisons on identical noise draws</h2><p class=\"small muted\">Run i "
                 "of every cell uses the same noise, biases and initial errors, so the per-run difference removes "
                 "the run-to-run spread: a difference smaller than either cell's scatter is still resolved.</p>")
    parts.append(_html_table(PAIRED_HEADERS, _paired_rows(report.paired), [False] * 4 + [True] * 4 + [False, True]))

    parts.append("<h2 id=\"consistency\">Consistency (NEES, NIS)</h2><p class=\"small muted\">Fraction of output "
                 "samples at which the run-averaged statistic lies inside its two-sided 95 % chi-square band "
                 "(about 0.95 for a consistent filter).</p>")
    headers = _consistency_headers(report.consistency)
    parts.append(f"<p class=\"small\">{_esc(CONSISTENCY_INTRO)}</p>")
    parts.append(_html_table(headers, _consistency_rows(report.consistency),
                             (False, False) + (True,) * (len(headers) - 2)))

    if report.observability is not None:
        parts.append(f"<h2 id=\"observability\">What the aiding makes observable</h2><p class=\"small\">"
                     f"{_esc(OBSERVABILITY_INTRO)}</p>")
        for block in _observability_blocks(*report.observability):
            parts.append(f"<h3>{_esc(block['cell'])}</h3>")
            parts.append(_html_table(block["headers"], block["rows"],
                                     [False, False] + [True] * (len(block["headers"]) - 3) + [False]))
        if "observability" in report.figures:
            parts.append(f"<figure><img src=\"{embed_png(report.figures['observability'])}\" alt=\"1σ left per "
                         "axis and phase\"><figcaption>The 1σ each phase's measurements leave, as a fraction of the "
                         "prior (log scale; yellow: nothing learnt).</figcaption></figure>")

    parts.append("<h2 id=\"cost\">Compute cost</h2><p class=\"small muted\">Compute time is the sum of the work "
                 "units' time (all workers); wall time is per session. Peak memory is shown where the store "
                 "records it.</p>")
    parts.append(_html_table(COST_HEADERS, _cost_rows(report.cost), (False, False) + (True,) * 5 + (False, True)))
    parts.append(_html_table(SESSION_HEADERS, _session_rows(report.sessions),
                             (True, False, False, True, False, True, True, False)))

    parts.append("<h2 id=\"provenance\">Provenance</h2>")
    prov = report.provenance
    parts.append(_html_table(("item", "value"), _prov_rows(prov)))
    parts.append("<h3>Plugins</h3>")
    parts.append(_html_table(("plugin module", "distribution", "version"),
                             [(m, p.get("distribution"), p.get("version")) for m, p in prov["plugins"].items()]))
    parts.append("<h3>Cell hashes</h3>")
    parts.append(_html_table(("cell", "hash"), list(prov["cell_hashes"].items())))

    parts.append("<h2 id=\"definitions\">Definitions</h2><ul>"
                 + "".join(f"<li>{_esc(d)}</li>" for d in DEFINITIONS) + "</ul></body></html>\n")
    return "".join(parts)


def render_markdown(report: Report, manifest: Mapping[str, Any], windows: Mapping[str, Any], settle_s: float) -> str:
    """``summary.md``: the tables in Markdown, figures linked from ``figures/``."""
    title, subtitle = _title(manifest)
    lines = [f"# {title}", "", subtitle + ".", ""]
    lines += [f"> **Note.** {n}" for n in report.notes]
    lines += ["", _summary_sentence(report), ""]
    if "forest" in report.figures:
        rel = Path(report.figures["forest"]).relative_to(report.out_dir).as_posix()
        lines += [f"![{FOREST_TEXT[0]}]({rel})", f"*{FOREST_TEXT[0]}.* {FOREST_TEXT[1]}", ""]
    lines += ["## The paper's headline results next to navbench's", ""]
    rows = [[r["metric"], r["cell"], r["baseline"], r["navbench"], r["ci"], r["unit"], r["paper"], r["text"],
             f"{r['says']} ({r['where']})" if r["says"] else ""] for r in _headline_rows(report.headline)]
    lines += [_md_table(("metric", "cell", "vs baseline", "navbench", "95 % interval", "unit", "paper", "vs paper",
                         "the paper says"), rows), ""]
    lines += ["### Why navbench differs from the paper where it does", ""]
    lines += [f"- {s}" for s in report.reference.explanations(report)] + [""]
    window_rows = _window_rows(report.windows)
    if window_rows:
        lines += ["## Where the VD helps: ratios per mission phase", "", WINDOW_INTRO, "",
                  _md_table(WINDOW_HEADERS, window_rows), ""]
    if report.levels is not None and len(report.levels):
        lines += ["## The paper's level ordering", "", LEVEL_INTRO, "",
                  _md_table(PAIRED_HEADERS, _paired_rows(report.levels)), ""]
    lines += ["## Figures", ""]
    for key, (fig_title, caption) in FIGURE_TEXT.items():
        if key in report.figures:
            rel = Path(report.figures[key]).relative_to(report.out_dir).as_posix()
            lines += [f"![{fig_title}]({rel})", f"*{fig_title}.* {caption}", ""]
    if report.sweep_axes:
        lines += ["## Sweeps", ""]
        for block in _sweep_blocks(report, settle_s):
            lines += [f"### {block['axis'].name}", "", block["intro"], ""]
            for fig_title, path in block["figures"]:
                rel = Path(path).relative_to(report.out_dir).as_posix()
                lines += [f"![{fig_title}]({rel})", ""]
            for label, headers, rows, refs in block["tables"]:
                lines += [f"#### {label}: mean [95 % t-interval]", "", _md_table(headers, rows), ""]
                lines += [f"{r}  " for r in refs] + ([""] if refs else [])
        lines += ["The same numbers, one row per (sweep, metric, cell): `sweep.csv`.", ""]
    headers, rows = _cells_rows(report.cells)
    lines += ["## Per-cell metrics", "", _md_table(headers, rows), ""]
    lines += ["## Paired comparisons on identical noise draws", "", _md_table(PAIRED_HEADERS,
                                                                              _paired_rows(report.paired)), ""]
    lines += ["## Consistency (NEES, NIS)", "", CONSISTENCY_INTRO, "",
              _md_table(_consistency_headers(report.consistency), _consistency_rows(report.consistency)), ""]
    if report.observability is not None:
        lines += ["## What the aiding makes observable", "", OBSERVABILITY_INTRO, ""]
        for block in _observability_blocks(*report.observability):
            lines += [f"### {block['cell']}", "", _md_table(block["headers"], block["rows"]), ""]
        lines += ["![observability](figures/observability.png)", "",
                  "Every axis: `observability.csv`; the weakest directions: `observability_directions.csv`.", ""]
    lines += ["## Compute cost", "", _md_table(COST_HEADERS, _cost_rows(report.cost)), "",
              _md_table(SESSION_HEADERS, _session_rows(report.sessions)), ""]
    prov = report.provenance
    lines += ["## Provenance", "", _md_table(("item", "value"), _prov_rows(prov)), "",
              _md_table(("plugin module", "distribution", "version"),
                        [(m, p.get("distribution"), p.get("version")) for m, p in prov["plugins"].items()]), ""]
    lines += ["## Definitions", ""] + [f"- {d}" for d in DEFINITIONS] + [""]
    return "\n".join(lines)


__all__ = [
    "DEFAULT_BASELINE", "DIFFERS_THRESHOLD", "NO_REFERENCE", "PROBABILITY", "CellSummary", "NoReference", "PaperClaim",
    "Report", "build_report", "cells_table", "consistency_table", "cost_tables", "differs", "embed_png", "fmt",
    "headline_table", "match_baseline", "observability_table", "paired_table", "provenance", "relative_difference",
    "render_html",
    "render_markdown", "select_reference", "summarize_cell", "window_drifts",
]
