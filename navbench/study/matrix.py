"""Matrix files: the ``[matrix]`` table of a scenario file, validated and expanded into cells and work units.

Schema (every key optional except ``strategies``)::

    [matrix]
    strategies = ["unaided", "vd-l1"]   # registered ids or inline [strategies.<id>] tables; non-empty, unique
    runs = 300                          # Monte Carlo runs per cell (global run indices 0 … runs-1)
    seed = 2014                         # master seed
    output_rate_hz = 10.0               # recorded output rate (must divide scenario.filter_rate_hz)
    chunk_runs = "auto"                 # runs per work unit (parallelism, resuming): "auto" or a number
    settle_s = 30.0                     # the runs table's RMS metrics average over t >= settle_s (paper: 30 s)

    [[matrix.sweep]]                    # zero or more; cells = strategies x product of all sweeps
    param = "sensors.usbl.range_sd_m"   # a scenario leaf (scenario/truth/initial_error/sensors …), or
                                        # "aiding.<source>.<parameter>" / "propagator.<parameter>" of the strategies
    values = [0.3, 0.6]                 # non-empty list (numbers, booleans, strings, or lists, e.g. outage windows)
    name = "range_sd"                   # optional short name: cell ids and the runs.parquet column (default: param)
    labels = ["0.3", "0.6"]             # optional, one per value: how each value appears in cell ids

A strategy sweep applies only to the strategies that have that aiding source (``unaided`` is not multiplied by a
sweep of ``aiding.vehicle_dynamics.level``). Cell ids are ``<strategy>`` followed by ``__<name>=<label>`` per sweep,
restricted to ``[A-Za-z0-9._=+-]`` so they are safe file names. Every cell's scenario and strategy are resolved, and
the swept parameters checked against the components' factories, in :func:`resolve_matrix` — before anything runs or
is written — so a typo is one :class:`~navbench.errors.ConfigError` naming the key, the value and what is allowed.

Each cell has a content hash of everything that determines its numbers (resolved scenario, strategy, seed, output
rate, the versions of navbench and of the plugins that provide its components) but not of ``runs`` or
``chunk_runs``: run ``i`` of a cell gives the same numbers in any batch (see :mod:`navbench.rng`).

Unit size (``chunk_runs = "auto"``, the default). A filter step costs ``a + b·N`` for N runs stepped together
(``benchmarks/bench_cost.py``: ``a`` ≈ 0.3–0.7 ms of Python per step, ``b`` ≈ 5–10 µs per run-step), so the fixed
cost is paid once per unit and step: few, large units are cheapest, as long as every worker has one. Cells differ
in cost (a VD step about twice an unaided one): each cell carries a structural estimate of its cost per run-step
(:attr:`Cell.cost`, :func:`navbench.simulation.navigation.relative_step_cost`), the units are handed out longest
first, and :func:`auto_chunk_runs` picks the size that minimises the wall time of that schedule for the cells and
workers at hand (the paper matrix on 2 workers: one unit of 300 runs per cell; 1 cell on 16 workers: 16 units of
19; 24 cells on 2 workers: one unit per cell), within half this machine's free memory. A resumed store keeps the
unit size it was written with (no computed unit is thrown away because the worker count changed); a number fixes
the size. Neither the size nor the order changes a number.
"""

from __future__ import annotations

import copy
import dataclasses
import heapq
import inspect
import itertools
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navbench.config import Field, check_factory_table, check_table, check_value, content_hash, load_toml
from navbench.errors import ConfigError, NavbenchError
from navbench.simulation.scenario import Scenario, outage_windows, resolve_scenario, scenario_file
from navbench.simulation.strategy import ComponentSpec, Strategy, resolve_strategy

MATRIX_FIELDS = {
    "strategies": Field(list, None),
    "runs": Field(int, 300, minimum=1, maximum=1_000_000),  # planning stays under a second (1M runs: 0.1 s)
    "seed": Field(int, 0, minimum=0, maximum=2**63 - 1),
    "output_rate_hz": Field(float, 10.0, minimum=0.0, exclusive_minimum=True),
    "chunk_runs": Field((int, str), "auto", minimum=1, maximum=100_000),
    "settle_s": Field(float, 30.0, minimum=0.0),
    "sweep": Field(list, []),
}
SWEEP_FIELDS = {
    "param": Field(str, None),
    "values": Field(list, None),
    "name": Field(str, ""),
    "labels": Field(list, []),
}
#: Scenario tables a sweep may reach into (``scenario.name`` is excluded: it keys the random streams).
SCENARIO_SWEEP_ROOTS = ("scenario", "truth", "initial_error", "sensors")
STRATEGY_SWEEP_ROOTS = ("aiding", "propagator")
_UNSAFE = re.compile(r"[^A-Za-z0-9._=+-]+")


@dataclass(frozen=True)
class Sweep:
    """One ``[[matrix.sweep]]`` entry: ``param`` over ``values``; ``labels`` are the values as they appear in ids."""

    param: str
    values: tuple[Any, ...]
    name: str
    labels: tuple[str, ...]

    @property
    def on_strategy(self) -> bool:
        return self.param.split(".", 1)[0] in STRATEGY_SWEEP_ROOTS


@dataclass(frozen=True)
class Cell:
    """One benchmark cell: a strategy on a scenario, with the swept parameter values that made it."""

    id: str
    strategy: Strategy
    scenario: Scenario
    params: Mapping[str, Any]  #: sweep name → value (only the sweeps applied to this cell)
    labels: Mapping[str, str]  #: sweep name → label
    hash: str  #: content hash of everything that determines the cell's numbers (not runs, not chunking)
    #: Estimated cost of one run-step, relative to the other cells
    #: (:func:`navbench.simulation.navigation.relative_step_cost`): orders and sizes the work units, nothing else.
    cost: float = 1.0

    @property
    def outages_s(self) -> list[list[float]]:
        return outage_windows(self.scenario.data)


@dataclass(frozen=True)
class WorkUnit:
    """One piece of work: a cell's strategy over a contiguous chunk of global run indices (picklable)."""

    cell_id: str
    cell_hash: str
    scenario: Scenario
    strategy: Strategy
    runs: tuple[int, ...]
    seed: int
    output_rate_hz: float
    plugin_modules: tuple[str, ...] = ()  #: the CLI's ``-p`` modules, so workers build the same registry

    @property
    def label(self) -> str:
        return f"cell {self.cell_id!r} runs {self.runs[0]}-{self.runs[-1]}"


@dataclass(frozen=True)
class MatrixPlan:
    """A validated, expanded matrix: what ``navbench matrix`` computes."""

    source: str
    scenario: Scenario  #: the base scenario (before scenario sweeps)
    cells: tuple[Cell, ...]
    sweeps: tuple[Sweep, ...]
    runs: int
    seed: int
    output_rate_hz: float
    chunk_runs: int  #: runs per work unit (resolved: ``"auto"`` is a number here)
    settle_s: float
    config: Mapping[str, Any]  #: the resolved configuration (JSON-able), as recorded in the manifest
    config_hash: str
    plugin_modules: tuple[str, ...] = ()
    chunk_runs_auto: bool = False  #: the file (or the default) asked for ``"auto"``

    def chunks(self) -> list[tuple[int, ...]]:
        """The run chunks of every cell, in run order: ``(0 … chunk_runs-1), (chunk_runs …), …``."""
        return [tuple(range(i, min(i + self.chunk_runs, self.runs))) for i in range(0, self.runs, self.chunk_runs)]

    def cell(self, cell_id: str) -> Cell:
        for cell in self.cells:
            if cell.id == cell_id:
                return cell
        raise KeyError(cell_id)

    def unit(self, cell: Cell, runs: tuple[int, ...]) -> WorkUnit:
        return WorkUnit(cell.id, cell.hash, cell.scenario, cell.strategy, tuple(runs), self.seed,
                        self.output_rate_hz, self.plugin_modules)

    @property
    def n_units(self) -> int:
        return len(self.cells) * len(self.chunks())

    def unit_cost(self, cell: Cell, runs: Sequence[int]) -> float:
        """The modelled cost of a work unit of ``runs`` of ``cell`` (arbitrary units): ``cell.cost · (FIXED_COST_RUNS
        + len(runs))``. The matrix hands units out in decreasing order of it (longest first)."""
        return cell.cost * (FIXED_COST_RUNS + len(runs))


# -- values and ids --------------------------------------------------------------------------------------------------

def format_value(value: Any) -> str:
    """A sweep value as it appears in cell ids: shortest float repr, ``true``/``false``, lists joined by ``_``/``-``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return "_".join(format_value(v) if not isinstance(v, list) else "-".join(map(format_value, v)) for v in value)
    return str(value)


def safe_id(text: str) -> str:
    """``text`` with every run of characters outside ``[A-Za-z0-9._=+-]`` replaced by ``_`` (a safe file name)."""
    out = _UNSAFE.sub("_", text).strip("._")
    return out or "_"


def _set_path(raw: dict, resolved: Mapping[str, Any], path: str, value: Any, where: str) -> None:
    """Set a dotted leaf in the raw scenario tables; its parent tables must exist in the resolved scenario.

    The raw tables (not the resolved ones) are overridden, so the sweep is validated exactly as if the value had
    been written in the file; a parent table the file omits but the scenario has (e.g. ``[truth.current]``) is
    created.
    """
    *parents, leaf = path.split(".")
    node, res = raw, resolved
    for depth, key in enumerate(parents):
        child = res.get(key) if isinstance(res, Mapping) else None
        if not isinstance(child, Mapping):
            prefix = ".".join(parents[: depth + 1])
            have = ", ".join(sorted(res)) if isinstance(res, Mapping) else "none (not a table)"
            raise ConfigError(f"{where}: param = {path!r}: there is no table [{prefix}] in the scenario; "
                              f"tables here: {have}")
        res = child
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{where}: param = {path!r}: [{'.'.join(parents[: depth + 1])}] is not a table")
    node[leaf] = copy.deepcopy(value)


# -- validation ------------------------------------------------------------------------------------------------------

def _check_sweeps(entries: list[Any]) -> tuple[Sweep, ...]:
    sweeps: list[Sweep] = []
    for i, entry in enumerate(entries):
        where = f"matrix.sweep[{i}]"
        table = check_table(where, entry, SWEEP_FIELDS)
        for key in ("param", "values"):
            if table[key] is None:
                raise ConfigError(f"{where}.{key} is missing: a sweep needs param (a dotted path) and values (a list)")
        param, values = table["param"], table["values"]
        segments = param.split(".")
        roots = SCENARIO_SWEEP_ROOTS + STRATEGY_SWEEP_ROOTS
        if len(segments) < 2 or not all(segments) or segments[0] not in roots:
            raise ConfigError(f"{where}.param = {param!r}: expected a dotted path starting with one of "
                              f"{', '.join(roots)} (e.g. 'sensors.usbl.range_sd_m', 'aiding.vehicle_dynamics.level')")
        if param in ("scenario.name", "scenario.description"):
            raise ConfigError(f"{where}.param = {param!r}: cannot be swept (the scenario name keys the random "
                              "streams, which every cell of a matrix shares)")
        if segments[0] == "aiding" and len(segments) != 3:
            raise ConfigError(f"{where}.param = {param!r}: expected 'aiding.<source id>.<parameter>'")
        if segments[0] == "propagator" and len(segments) != 2:
            raise ConfigError(f"{where}.param = {param!r}: expected 'propagator.<parameter>'")
        if not values:
            raise ConfigError(f"{where}.values = []: expected a non-empty list of values for {param}")
        for j, value in enumerate(values):
            if isinstance(value, dict):
                raise ConfigError(f"{where}.values[{j}] = {value!r}: expected a number, boolean, string or list")
        labels = table["labels"]
        if labels:
            if len(labels) != len(values) or not all(isinstance(s, str) and s for s in labels):
                raise ConfigError(f"{where}.labels = {labels!r}: expected {len(values)} non-empty strings, one per "
                                  "value")
        else:
            labels = [format_value(v) for v in values]
        labels = [safe_id(s) for s in labels]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"{where}.values = {values!r}: two values give the same cell label ({labels!r}); "
                              "set labels")
        name = table["name"] or param
        if safe_id(name) != name:
            raise ConfigError(f"{where}.name = {name!r}: allowed characters are letters, digits and . _ = + -")
        if any(s.name == name for s in sweeps):
            raise ConfigError(f"{where}.name = {name!r}: another sweep already uses this name (or param)")
        sweeps.append(Sweep(param, tuple(values), name, tuple(labels)))
    return tuple(sweeps)


def _component_versions(registry, scenario: Scenario, strategy: Strategy) -> dict[str, str]:
    """``kind:id`` → ``plugin version`` of every component a cell uses: an upgraded plugin invalidates the cell."""
    used = [("plant", scenario.data["truth"]["plant"]), ("propagator", strategy.propagator.id)]
    used += [("sensor", s) for s in scenario.data["sensors"]] + [("aiding", a) for a in strategy.aiding_ids]
    if strategy.estimator is not None:  # the default one is core code (navbench's version is in the hash already)
        used.append(("estimator", strategy.estimator.id))
    out = {}
    for kind, cid in used:
        comp = registry.get(kind, cid)
        out[f"{kind}:{cid}"] = f"{comp.plugin} {comp.distribution} {comp.version}".strip()
    return out


def _strategy_with(strategy: Strategy, param: str, value: Any) -> Strategy:
    root, *rest = param.split(".")
    if root == "propagator":
        spec = strategy.propagator
        return dataclasses.replace(strategy, propagator=ComponentSpec(spec.id, {**spec.params, rest[0]: value}))
    source, key = rest
    aiding = tuple(ComponentSpec(s.id, {**s.params, key: value}) if s.id == source else s for s in strategy.aiding)
    return dataclasses.replace(strategy, aiding=aiding)


def _check_component_param(registry, kind: str, cid: str, key: str, value: Any, where: str) -> None:
    factory = registry.get(kind, cid).obj
    params = inspect.signature(factory).parameters
    if key in ("setup", "name") or key not in params:
        allowed = sorted(p for p in params if p not in ("self", "setup", "name"))
        raise ConfigError(f"{where}: unknown parameter {key!r} of {kind} {cid!r}; allowed: {', '.join(allowed)}")
    try:
        check_factory_table(f"{kind}.{cid}", {key: value}, factory)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def resolve_matrix(
    raw: Mapping[str, Any],
    registry,
    source: str = "",
    *,
    runs: int | None = None,
    seed: int | None = None,
    chunk_runs: int | None = None,
    plugin_modules: Sequence[str] = (),
    workers: int | None = None,
    previous_chunk_runs: int | None = None,
) -> MatrixPlan:
    """Validate a raw matrix file (scenario tables + ``[matrix]`` + optional ``[strategies]``) and expand it.

    ``runs``, ``seed`` and ``chunk_runs`` override the file (the CLI's ``--runs``, ``--seed``, ``--chunk-runs``).
    ``chunk_runs = "auto"`` is sized for ``workers`` (default: this machine's cores), or is ``previous_chunk_runs``
    when given (the unit size of the store being resumed).
    Raises :class:`~navbench.errors.ConfigError` (or ComponentError for an unknown id) before anything is computed.
    """
    base = resolve_scenario(raw, registry, source)
    if "matrix" not in raw:
        raise ConfigError(f"{source or 'the file'}: no [matrix] table; a matrix needs at least matrix.strategies")
    table = check_table("matrix", raw["matrix"], MATRIX_FIELDS)
    for key, value in (("runs", runs), ("seed", seed), ("chunk_runs", chunk_runs)):
        if value is not None:
            table[key] = check_value(f"--{key.replace('_', '-')}", value, MATRIX_FIELDS[key])
    if isinstance(table["chunk_runs"], str) and table["chunk_runs"] != AUTO:
        raise ConfigError(f"matrix.chunk_runs = {table['chunk_runs']!r}: expected \"auto\" or an integer from 1 to "
                          f"{MATRIX_FIELDS['chunk_runs'].maximum}")
    ids = table["strategies"]
    if ids is None:
        raise ConfigError("matrix.strategies is missing: expected a non-empty list of strategy ids")
    if not ids or not all(isinstance(s, str) and s for s in ids):
        raise ConfigError(f"matrix.strategies = {ids!r}: expected a non-empty list of strategy ids (strings)")
    if len(set(ids)) != len(ids):
        raise ConfigError(f"matrix.strategies = {ids!r}: a strategy may appear only once")
    inline = raw.get("strategies") or {}
    if not isinstance(inline, Mapping):
        raise ConfigError(f"strategies = {inline!r}: expected [strategies.<id>] tables")
    strategies = []
    for i, sid in enumerate(ids):
        try:
            strategies.append(resolve_strategy(sid, registry, inline))
        except NavbenchError as exc:
            known = sorted(set(registry.ids("strategy")) | set(inline))
            raise ConfigError(f"matrix.strategies[{i}] = {sid!r}: {exc}"
                              + ("" if "registered" in str(exc) else f"; known strategies: {', '.join(known)}")
                              ) from None
    from navbench.simulation.navigation import record_every

    record_every(base.data["scenario"]["filter_rate_hz"], table["output_rate_hz"], "matrix.output_rate_hz")
    sweeps = _check_sweeps(table["sweep"])

    # Scenario sweeps: every combination resolved (and so validated) once, shared by all strategies.
    base_tables = {k: v for k, v in raw.items() if k != "strategies"}
    scenario_sweeps = [s for s in sweeps if not s.on_strategy]
    scenario_combos: list[tuple[Scenario, list[tuple[Sweep, int]]]] = []
    for combo in itertools.product(*(range(len(s.values)) for s in scenario_sweeps)):
        tables = copy.deepcopy(base_tables)
        picks = list(zip(scenario_sweeps, combo))
        for sweep, j in picks:
            where = f"matrix.sweep[{sweeps.index(sweep)}]"
            _set_path(tables, base.data, sweep.param, sweep.values[j], where)
        try:
            scenario = resolve_scenario(tables, registry, source) if picks else base
        except ConfigError as exc:
            swept = ", ".join(f"{s.param} = {s.values[j]!r}" for s, j in picks)
            raise ConfigError(f"matrix.sweep ({swept}): {exc}") from None
        scenario_combos.append((scenario, picks))

    strategy_sweeps = [s for s in sweeps if s.on_strategy]
    for sweep in strategy_sweeps:
        where = f"matrix.sweep[{sweeps.index(sweep)}]"
        root, *rest = sweep.param.split(".")
        if root == "aiding":
            users = [st for st in strategies if rest[0] in st.aiding_ids]
            if not users:
                listing = "; ".join(f"{st.id}: {', '.join(st.aiding_ids) or 'none'}" for st in strategies)
                raise ConfigError(f"{where}.param = {sweep.param!r}: no strategy of the matrix has aiding source "
                                  f"{rest[0]!r} (aiding sources: {listing})")
            for value in sweep.values:
                _check_component_param(registry, "aiding", rest[0], rest[1], value, f"{where}.param = {sweep.param!r}")
        else:
            for st in strategies:
                for value in sweep.values:
                    _check_component_param(registry, "propagator", st.propagator.id, rest[0], value,
                                           f"{where}.param = {sweep.param!r}")

    if table["settle_s"] >= base.duration_s:
        raise ConfigError(f"matrix.settle_s = {table['settle_s']!r}: must be < scenario.duration_s "
                          f"({base.duration_s!r}), or every RMS metric is empty")
    common = {"seed": table["seed"], "output_rate_hz": table["output_rate_hz"], "settle_s": table["settle_s"]}
    from navbench import __version__

    cells: list[Cell] = []
    for strategy in strategies:
        applicable = [s for s in strategy_sweeps
                      if s.param.split(".")[0] == "propagator" or s.param.split(".")[1] in strategy.aiding_ids]
        for scenario, scen_picks in scenario_combos:
            for combo in itertools.product(*(range(len(s.values)) for s in applicable)):
                picks = scen_picks + list(zip(applicable, combo))
                picks.sort(key=lambda p: sweeps.index(p[0]))  # ids list sweeps in file order
                cell_strategy = strategy
                for sweep, j in zip(applicable, combo):
                    cell_strategy = _strategy_with(cell_strategy, sweep.param, sweep.values[j])
                cell_id = safe_id(strategy.id) + "".join(f"__{s.name}={s.labels[j]}" for s, j in picks)
                identity = {
                    "scenario": scenario.data, "strategy": cell_strategy.to_dict(), **common,
                    "navbench": __version__, "components": _component_versions(registry, scenario, cell_strategy),
                }
                cells.append(Cell(cell_id, cell_strategy, scenario, {s.name: s.values[j] for s, j in picks},
                                  {s.name: s.labels[j] for s, j in picks}, content_hash(identity)))
    seen: dict[str, Cell] = {}
    for cell in cells:
        if cell.id in seen:
            raise ConfigError(f"two cells have the id {cell.id!r}; give the strategies or sweeps distinct names/labels")
        seen[cell.id] = cell
    # Every cell's components built once for one run (no truth, nothing computed): a value a component refuses is
    # an error now, not when its cell starts after others were computed.
    from navbench.simulation.navigation import check_composes, relative_step_cost

    for i, cell in enumerate(cells):
        _, sources, _, estimator = check_composes(cell.scenario, cell.strategy, registry, f"cell {cell.id!r}")
        cells[i] = dataclasses.replace(cell, cost=relative_step_cost(sources, estimator))

    config = {
        "matrix": {k: v for k, v in table.items() if k != "sweep"},
        "sweeps": [{"param": s.param, "name": s.name, "values": list(s.values), "labels": list(s.labels)}
                   for s in sweeps],
        "scenario": base.data,
        "strategies": {st.id: st.to_dict() for st in strategies},
        "cells": {c.id: {"strategy": c.strategy.id, "params": dict(c.params), "hash": c.hash} for c in cells},
    }
    auto = table["chunk_runs"] == AUTO
    if not auto:
        unit_runs = table["chunk_runs"]
    elif previous_chunk_runs is not None:  # a resumed store keeps its units
        unit_runs = int(previous_chunk_runs)
    else:
        unit_runs = auto_chunk_runs(table["runs"], [c.cost for c in cells], workers or os.cpu_count() or 1,
                                    base.data["scenario"], available_memory_bytes())
    return MatrixPlan(
        source=source, scenario=base, cells=tuple(cells), sweeps=sweeps, runs=table["runs"], seed=table["seed"],
        output_rate_hz=table["output_rate_hz"], chunk_runs=unit_runs,
        settle_s=table["settle_s"], config=config,
        config_hash=content_hash(config), plugin_modules=tuple(plugin_modules), chunk_runs_auto=auto,
    )


#: ``matrix.chunk_runs`` value that sizes the units by the cost model (the default).
AUTO = "auto"
#: The fixed cost of one filter step in run-steps: ``a / b`` of the step's cost ``a + b·N`` for N runs stepped
#: together (``benchmarks/bench_cost.py`` on the 2-core development VM: a ≈ 0.3–0.7 ms, b ≈ 5–10 µs, a/b ≈ 60–70).
FIXED_COST_RUNS = 64.0


def auto_chunk_runs(runs: int, cells: int | Sequence[float], workers: int, scenario: Mapping[str, Any],
                    available_bytes: float | None) -> int:
    """The ``"auto"`` unit size: the one that minimises the matrix's modelled wall time.

    ``cells``: the cells' relative costs per run-step (:attr:`Cell.cost`), or their number (all alike). With k units
    per cell of ``n = ceil(runs / k)`` runs (the last one what is left), a unit of ``n_u`` runs of a cell of cost
    ``w`` costs ``w · (FIXED_COST_RUNS + n_u)`` (the step's fixed cost and its per-run cost), and the units are
    handed to ``workers`` workers longest first, each to the least loaded one (:func:`modelled_wall`): few, large
    units, but enough to keep every worker busy (the paper matrix on 2 workers: one unit per cell, 300 runs, as
    its three VD cells cost about twice its two unaided ones; 5 like cells on 2 workers: 150; 1 cell on 16
    workers: 16 units of 19; 24 cells on 2 workers: one unit per cell). ``n`` is capped so that ``workers`` units
    fit in half of ``available_bytes`` (None: not capped). Ties go to fewer units.
    """
    weights = [1.0] * cells if isinstance(cells, int) else [float(w) for w in cells]
    workers = max(1, workers)
    cap = MATRIX_FIELDS["chunk_runs"].maximum
    if available_bytes is not None:
        per_run = _unit_memory(scenario, 1) - UNIT_BASE_BYTES
        cap = min(cap, max(1, int((0.5 * available_bytes / workers - UNIT_BASE_BYTES) // per_run)))
    k_min = -(-runs // cap)
    best: tuple[float, int] | None = None
    for k in range(k_min, max(k_min, workers) + 1):  # more units per cell than workers never shortens the wall
        n = -(-runs // k)
        sizes = [min(n, runs - start) for start in range(0, runs, n)]
        wall = modelled_wall([w * (FIXED_COST_RUNS + size) for w in weights for size in sizes], workers)
        if best is None or wall < best[0] * (1 - 1e-12):  # a tie (to rounding) keeps the fewer, larger units
            best = (wall, n)
    return best[1]


def modelled_wall(unit_costs: Sequence[float], workers: int) -> float:
    """The wall time of ``unit_costs`` on ``workers`` workers handed out longest first, each unit to the worker that
    frees first (what the executors do with the units :func:`navbench.study.executors.run_matrix` submits in that
    order): the largest worker load."""
    loads = [0.0] * max(1, min(workers, len(unit_costs)))
    for cost in sorted(unit_costs, reverse=True):
        heapq.heapreplace(loads, loads[0] + cost)
    return max(loads)


#: Working memory of one run in a work unit, per IMU sample of the mission (bytes): the IMU increments and the other
#: sensors' data (~48 B per sample) about five times over, measured as the worker's peak RSS (paper mission, 200 s at
#: 100 Hz: ≈ 4.5 MB per run at 100-150 runs per unit, plus ≈ 200 MB of interpreter and libraries).
UNIT_BYTES_PER_RUN_SAMPLE = 240.0
UNIT_BASE_BYTES = 300e6


def unit_memory_bytes(plan: MatrixPlan, runs: int | None = None) -> float:
    """Estimated peak memory of one work unit of ``runs`` runs (default ``plan.chunk_runs``), bytes."""
    return _unit_memory(plan.scenario.data["scenario"], plan.chunk_runs if runs is None else runs)


def _unit_memory(scenario: Mapping[str, Any], runs: int) -> float:
    samples = scenario["duration_s"] * scenario["imu_rate_hz"]
    return UNIT_BASE_BYTES + runs * UNIT_BYTES_PER_RUN_SAMPLE * samples


def check_unit_memory(plan: MatrixPlan, workers: int, available_bytes: float | None) -> None:
    """Refuse a chunk size whose units, ``workers`` at a time, would not fit in ``available_bytes`` (None: unknown,
    not checked), with the largest ``chunk_runs`` that would."""
    if available_bytes is None:
        return
    workers = max(1, min(workers, plan.n_units))
    need = workers * unit_memory_bytes(plan)
    if need <= available_bytes:
        return
    per_run = unit_memory_bytes(plan, 1) - UNIT_BASE_BYTES
    fit = int((available_bytes / workers - UNIT_BASE_BYTES) // per_run)
    advice = f"use --chunk-runs {fit} or fewer" if fit >= 1 else "use fewer --workers"
    free_gb = available_bytes / 1e9
    raise ConfigError(f"matrix.chunk_runs = {plan.chunk_runs}: {workers} work unit(s) at once need about "
                      f"{need / 1e9:.1f} GB ({per_run / 1e6:.2f} MB per run), more than the {free_gb:.1f} GB this "
                      f"machine has free; {advice}")


def available_memory_bytes() -> float | None:
    """Free physical memory of this machine (bytes), or None where the OS does not say."""
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def load_matrix(path: str | Path, registry, **overrides: Any) -> MatrixPlan:
    """Load, validate and expand a matrix file, a path or a registered scenario's id
    (:func:`navbench.simulation.scenario.scenario_file`; see :func:`resolve_matrix` for ``overrides``)."""
    path = scenario_file(path, registry)
    return resolve_matrix(load_toml(path), registry, str(path), **overrides)


__all__ = ["AUTO", "Cell", "MatrixPlan", "Sweep", "WorkUnit", "auto_chunk_runs", "available_memory_bytes",
           "check_unit_memory", "format_value", "load_matrix", "modelled_wall", "resolve_matrix", "safe_id",
           "unit_memory_bytes"]
