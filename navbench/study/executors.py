"""Running a matrix's work units: in-process, on local processes, or on a Dask cluster; progress; the driver.

A work unit (:class:`navbench.study.matrix.WorkUnit`) is one cell's strategy over a chunk of runs. :func:`compute_unit`
runs one anywhere — it needs only the unit (picklable: scenario, strategy, runs, seed, the ``-p`` plugin modules) and
builds the plugin registry itself — and returns the chunk's dataset to the driver, which alone writes the store (no
shared file system needed, no two writers). Every executor hands the same units to the same function, and run ``i``
draws the same numbers in any chunk, so the results are bitwise identical whatever the executor, the worker count
or the chunk size.

An exception inside a unit never escapes it: it becomes a :class:`UnitResult` whose ``error`` names the cell, the
run chunk and the plugin the failing code belongs to (the innermost traceback frame in a plugin's module); the
driver fails that cell, cancels its remaining units, and lets the other cells finish.
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from navbench.errors import ConfigError, EnvironmentProblem
from navbench.study.matrix import MatrixPlan, WorkUnit

EXECUTORS = ("local", "dask")


@dataclass
class UnitResult:
    """What a unit gives back: its dataset (``error`` is None) or a one-line error and the traceback."""

    cell_id: str
    runs: tuple[int, ...]
    dataset: Any = None
    compute_s: float = 0.0
    error: str | None = None
    details: str = ""
    worker: str = ""
    peak_rss_mb: float | None = None  #: the worker process's peak resident memory so far (its high-water mark)


# -- one unit --------------------------------------------------------------------------------------------------------

_REGISTRIES: dict[tuple[str, ...], Any] = {}


def worker_registry(plugin_modules: tuple[str, ...]):
    """The registry of this process for the given ``-p`` modules (built once per process)."""
    if plugin_modules not in _REGISTRIES:
        from navbench.plugins import load_registry

        _REGISTRIES[plugin_modules] = load_registry(extra_plugins=plugin_modules)
    return _REGISTRIES[plugin_modules]


def describe_failure(exc: BaseException, unit: WorkUnit, registry) -> str:
    """``cell 'c' runs 0-24: plugin 'p' (aiding 'x', distribution d 1.0) raised Type: message [at file:line in f]``."""
    frames = []
    tb = exc.__traceback__
    while tb is not None:
        frames.append((tb.tb_frame.f_globals.get("__name__", ""), tb.tb_frame.f_code, tb.tb_lineno))
        tb = tb.tb_next
    components = list(registry) if registry is not None else []
    plugin_modules = {c.plugin.split(":")[0]: c for c in components if not c.plugin.startswith("navbench.")}
    used = {("plant", unit.scenario.data["truth"]["plant"]), ("propagator", unit.strategy.propagator.id),
            *(("sensor", s) for s in unit.scenario.data["sensors"]), *(("aiding", a) for a in unit.strategy.aiding_ids)}
    where = ""
    culprit = None
    for module, code, line in reversed(frames):  # innermost first: the plugin whose code raised
        match = next((m for m in plugin_modules if module == m or module.startswith(m + ".")), None)
        if match is not None:
            culprit = match
            where = f" [at {os.path.basename(code.co_filename)}:{line} in {code.co_name}]"
            break
    message = "; ".join(s.strip() for s in str(exc).splitlines() if s.strip())
    reason = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
    if culprit is None:
        module, code, line = frames[-1] if frames else ("?", None, 0)
        at = f" [at {module}:{line}]" if code is not None else ""
        return (f"{unit.label}: strategy {unit.strategy.id!r} failed outside any plugin module{at}: {reason}")
    mine = [c for c in components if c.plugin.split(":")[0] == culprit and (c.kind, c.id) in used]
    first = (mine or [plugin_modules[culprit]])[0]
    named = ", ".join(f"{c.kind} {c.id!r}" for c in mine) or "no component of this cell"
    dist = f"distribution {first.distribution} {first.version}".rstrip() if first.distribution else "no distribution"
    return f"{unit.label}: plugin {culprit!r} ({named}; {dist}) raised {reason}{where}"


def compute_unit(unit: WorkUnit, registry=None) -> UnitResult:
    """Run one work unit and return its chunk dataset (or its failure). Safe to call in any process."""
    start = time.perf_counter()
    worker = f"{os.uname().nodename}:{os.getpid()}"
    try:
        registry = registry if registry is not None else worker_registry(unit.plugin_modules)
        from navbench.simulation.pipeline import run_strategy
        from navbench.study.results import batch_to_dataset

        result = run_strategy(unit.scenario, unit.strategy, registry, unit.runs, unit.seed, unit.output_rate_hz)
        ds = batch_to_dataset(result, {
            "cell": unit.cell_id, "cell_hash": unit.cell_hash, "scenario": unit.scenario.name,
            "scenario_key": unit.scenario.key, "seed": unit.seed, "output_rate_hz": unit.output_rate_hz,
            "strategy_config": json.dumps(unit.strategy.to_dict(), sort_keys=True),
        })
        return UnitResult(unit.cell_id, unit.runs, ds, time.perf_counter() - start, worker=worker,
                          peak_rss_mb=_peak_rss_mb())
    except Exception as exc:  # isolate: a failing plugin fails its cell only
        return UnitResult(unit.cell_id, unit.runs, None, time.perf_counter() - start,
                          error=describe_failure(exc, unit, registry), details=traceback.format_exc(), worker=worker)


def _peak_rss_mb() -> float | None:
    """This process's peak resident set size in MB (``ru_maxrss``: KiB on Linux), or None where unavailable."""
    try:
        import resource
    except ImportError:  # not on this platform
        return None
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- executors -------------------------------------------------------------------------------------------------------

class SerialExecutor:
    """Units one after the other in this process (``--workers 1``; the reference the others must match)."""

    name = "serial"

    def __init__(self, registry=None):
        self.registry = registry
        self.workers = 1
        self._cancelled: set[str] = set()

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def describe(self) -> dict[str, Any]:
        return {"executor": self.name, "workers": 1}

    def run(self, units: Sequence[WorkUnit]) -> Iterator[UnitResult]:
        for unit in units:
            if unit.cell_id not in self._cancelled:
                yield compute_unit(unit, self.registry)

    def cancel_cell(self, cell_id: str) -> None:
        self._cancelled.add(cell_id)


class ProcessExecutor:
    """Units on a pool of local worker processes (``concurrent.futures``, forkserver/spawn: no inherited state)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1
        self._pool = None
        self._futures: dict[Any, WorkUnit] = {}

    def __enter__(self) -> ProcessExecutor:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # forkserver: workers fork from a clean server process (fast, and no threads or locks of the driver are
        # inherited); spawn where it does not exist. Each worker imports navbench and builds its own registry.
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context(method))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def describe(self) -> dict[str, Any]:
        return {"executor": self.name, "workers": self.workers}

    def run(self, units: Sequence[WorkUnit]) -> Iterator[UnitResult]:
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool

        self._futures = {self._pool.submit(compute_unit, unit): unit for unit in units}
        for future in as_completed(self._futures):
            unit = self._futures[future]
            if future.cancelled():
                continue
            try:
                yield future.result()
            except BrokenProcessPool as exc:  # a worker died (killed, out of memory, a crash in C code)
                yield UnitResult(unit.cell_id, unit.runs, error=f"{unit.label}: a worker process died ({exc}); "
                                 "it was killed, ran out of memory, or crashed", details=repr(exc))

    def cancel_cell(self, cell_id: str) -> None:
        for future, unit in self._futures.items():
            if unit.cell_id == cell_id:
                future.cancel()  # only units not started yet; running ones finish and are kept for a resume


class DaskExecutor:
    """Units on a ``dask.distributed`` cluster: ``address`` of a scheduler, or a fresh ``LocalCluster``."""

    name = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None):
        self.address = address
        self.workers = workers or os.cpu_count() or 1
        self._client = self._cluster = None
        self._futures: dict[Any, WorkUnit] = {}

    def __enter__(self) -> DaskExecutor:
        import logging

        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:
            raise ConfigError(f"--executor dask needs dask[distributed] installed ({exc})") from None
        if self.address:
            try:
                self._client = Client(self.address, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise EnvironmentProblem(f"--scheduler {self.address}: cannot connect ({exc}); check the address and "
                                         "that the scheduler is running") from None
        else:
            # One single-threaded worker process per core: the units are numpy-bound and hold the GIL.
            self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self._client = Client(self._cluster)
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def describe(self) -> dict[str, Any]:
        info = self._client.scheduler_info() if self._client is not None else {}
        return {"executor": self.name, "scheduler": self.address or "LocalCluster",
                "workers": len(info.get("workers", {})) or self.workers}

    def run(self, units: Sequence[WorkUnit]) -> Iterator[UnitResult]:
        import uuid

        from dask.distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        self._futures = {
            self._client.submit(compute_unit, unit, pure=False,
                                key=f"navbench-{unit.cell_id}-{unit.runs[0]}-{unit.runs[-1]}-{tag}"): unit
            for unit in units
        }
        for future in as_completed(list(self._futures)):
            unit = self._futures[future]
            if future.cancelled():
                continue
            try:
                yield future.result()
            except Exception as exc:  # the worker died or could not unpickle the unit (a missing plugin there)
                yield UnitResult(unit.cell_id, unit.runs, error=f"{unit.label}: the dask task failed: "
                                 f"{type(exc).__name__}: {exc}", details=traceback.format_exc())

    def cancel_cell(self, cell_id: str) -> None:
        for future, unit in self._futures.items():
            if unit.cell_id == cell_id and not future.done():
                future.cancel()


def make_executor(kind: str = "local", workers: int | None = None, scheduler: str | None = None, registry=None):
    """``local`` with 1 worker → :class:`SerialExecutor`; ``local`` → :class:`ProcessExecutor`; ``dask``."""
    if kind not in EXECUTORS:
        raise ConfigError(f"--executor {kind!r}: allowed values are {', '.join(EXECUTORS)}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be >= 1")
    if scheduler and kind != "dask":
        raise ConfigError("--scheduler needs --executor dask")
    if kind == "dask":
        return DaskExecutor(scheduler, workers)
    if (workers or os.cpu_count() or 1) == 1:
        return SerialExecutor(registry)
    return ProcessExecutor(workers)


# -- progress --------------------------------------------------------------------------------------------------------

def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s" if m else f"{s}s"


class Progress:
    """Runs done, cells done, ETA: a tqdm bar (``mode='bar'``), log lines every ``every_s`` (``'log'``), or nothing.

    ``mode=None`` picks ``bar`` when ``stream`` is a terminal, else ``log``. The ETA uses this session's rate only
    (reused cells cost nothing and would make it optimistic).
    """

    def __init__(self, total_runs: int, total_cells: int, done_runs: int = 0, done_cells: int = 0,
                 mode: str | None = None, stream=None, every_s: float = 10.0):
        self.stream = stream if stream is not None else sys.stderr
        if mode is None:
            mode = "bar" if getattr(self.stream, "isatty", lambda: False)() else "log"
        self.mode, self.every_s = mode, every_s
        self.total_runs, self.total_cells = total_runs, total_cells
        self.runs, self.cells, self.failed = done_runs, done_cells, 0
        self._start_runs = done_runs
        self._t0 = self._last = time.monotonic()
        self._bar = None
        if mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=total_runs, initial=done_runs, unit="run", desc="matrix", file=self.stream,
                             dynamic_ncols=True, smoothing=0.1)
            self._postfix()

    def _postfix(self) -> None:
        text = f"cells {self.cells}/{self.total_cells}" + (f", {self.failed} failed" if self.failed else "")
        self._bar.set_postfix_str(text, refresh=True)

    def line(self) -> str:
        elapsed = time.monotonic() - self._t0
        done_now = self.runs - self._start_runs
        left = self.total_runs - self.runs
        eta = _clock(elapsed / done_now * left) if done_now > 0 and left > 0 else "-" if left else "0s"
        pct = 100.0 * self.runs / self.total_runs if self.total_runs else 100.0
        failed = f", {self.failed} failed" if self.failed else ""
        return (f"navbench matrix: {self.runs}/{self.total_runs} runs ({pct:.0f}%), cells {self.cells}/"
                f"{self.total_cells} done{failed}, elapsed {_clock(elapsed)}, ETA {eta}")

    def _log(self, force: bool = False) -> None:
        now = time.monotonic()
        if self.mode == "log" and (force or now - self._last >= self.every_s):
            print(self.line(), file=self.stream, flush=True)
            self._last = now

    def advance(self, runs: int) -> None:
        self.runs += runs
        if self._bar is not None:
            self._bar.update(runs)
        self._log()

    def cell_done(self, failed: bool = False) -> None:
        if failed:
            self.failed += 1
        else:
            self.cells += 1
        if self._bar is not None:
            self._postfix()
        self._log(force=True)

    def message(self, text: str) -> None:
        """A line that must be seen (a failed cell), whatever the mode but ``none``."""
        if self.mode == "none":
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


# -- the driver ------------------------------------------------------------------------------------------------------

@dataclass
class MatrixOutcome:
    """What one ``navbench matrix`` session did."""

    complete: list[str] = field(default_factory=list)  #: cells complete at the end (reused or computed)
    reused: list[str] = field(default_factory=list)  #: cells that were complete before this session
    failed: dict[str, str] = field(default_factory=dict)  #: cell → error message
    units_computed: int = 0
    runs_computed: int = 0
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed


def run_matrix(plan: MatrixPlan, store, executor, registry, progress: Progress | None = None,
               progress_factory=None) -> MatrixOutcome:
    """Compute every pending unit of ``plan`` with ``executor`` into the opened ``store``; close the store.

    ``progress_factory(total_runs, total_cells, done_runs, done_cells)`` builds the progress reporter once the
    store knows what is already done (or pass a ready ``progress``).
    """
    from navbench.simulation.pipeline import get_truth

    start = time.perf_counter()
    outcome = MatrixOutcome()
    status = "interrupted"
    try:
        pending = store.pending()
        by_cell = {cell.id: cell for cell in plan.cells}
        outcome.reused = [c.id for c in plan.cells if store.manifest["cells"][c.id]["status"] == "complete"]
        # Cells whose chunks were all on disk (interrupted between the last chunk and assembly): assemble now.
        pending_cells = {cell.id for cell, _ in pending}
        for cell in plan.cells:
            if cell.id not in outcome.reused and cell.id not in pending_cells:
                store.finish_cell(cell)
        done_runs = sum(store.manifest["cells"][c.id]["runs_done"] for c in plan.cells)
        done_cells = sum(store.manifest["cells"][c.id]["status"] == "complete" for c in plan.cells)
        if progress is None:
            factory = progress_factory or (lambda *a: Progress(*a, mode="none"))
            progress = factory(plan.runs * len(plan.cells), len(plan.cells), done_runs, done_cells)
        # Longest first (the modelled cost of each unit): with cells of unlike cost, a long unit started last would
        # keep one worker busy while the others idle (the paper matrix: 56 s instead of 64 s on 2 workers).
        units = [plan.unit(cell, runs) for cell, runs in sorted(pending, key=lambda cr: -plan.unit_cost(*cr))]
        # Generate each scenario's truth once here, into the disk cache the workers read, not once per worker.
        for scenario in {c.scenario.key: c.scenario for c, _ in pending}.values():
            get_truth(scenario, registry)
        left = {cell_id: sum(1 for c, _ in pending if c.id == cell_id) for cell_id in pending_cells}
        with executor:
            store.manifest["sessions"][-1].update(executor.describe())
            for result in executor.run(units):
                cell = by_cell[result.cell_id]
                left[cell.id] -= 1
                if result.error is not None:
                    if cell.id not in outcome.failed:
                        outcome.failed[cell.id] = result.error
                        store.fail_cell(cell, result.error, result.details)
                        executor.cancel_cell(cell.id)
                        progress.cell_done(failed=True)
                        progress.message(f"navbench matrix: FAILED {result.error}")
                    continue
                store.write_chunk(cell, result.runs, result.dataset, result.compute_s, result.peak_rss_mb)
                outcome.units_computed += 1
                outcome.runs_computed += len(result.runs)
                progress.advance(len(result.runs))
                if cell.id not in outcome.failed and left[cell.id] == 0 and store.cell_ready(cell):
                    store.finish_cell(cell)
                    progress.cell_done()
        status = "failed" if outcome.failed else "complete"
    finally:
        if progress is not None:
            progress.close()
        outcome.wall_s = time.perf_counter() - start
        outcome.complete = [c.id for c in plan.cells if store.manifest["cells"][c.id]["status"] == "complete"]
        store.close(status)
    return outcome


__all__ = ["DaskExecutor", "EXECUTORS", "MatrixOutcome", "ProcessExecutor", "Progress", "SerialExecutor",
           "UnitResult", "compute_unit", "describe_failure", "make_executor", "run_matrix", "worker_registry"]
