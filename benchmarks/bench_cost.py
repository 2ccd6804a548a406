"""How the cost of one filter step grows with the number N of runs stepped together: ``cost(N) = a + b·N``.

Run::

    .venv/bin/python benchmarks/bench_cost.py                       # unaided and vd-l1, N = 1, 10, 50, 150, 20 s
    .venv/bin/python benchmarks/bench_cost.py --split               # + where the time of a step goes, at N = 150
    .venv/bin/python benchmarks/bench_cost.py --phases              # + a and b of each component of the step
    .venv/bin/python benchmarks/bench_cost.py --against /tmp/old    # A/B against another checkout of the repository
    .venv/bin/python benchmarks/bench_cost.py --matrix              # + the full paper matrix once (3-5 min)

What it measures: the CPU time of ``navbench.simulation.navigation.NavigationSystem(...).run()`` on the paper's
scenario (``morgado2014``, shortened to ``--duration`` s: the USBL outages that end after it are dropped, a current
window that does not fit is switched off, as the tests shorten it), divided by the number of filter steps, for each
strategy (``--strategies``) and each batch size N (``--runs``): the least of ``--repeats`` runs, each on a freshly
built system (building it measures the sensors; that is not part of a step and is not timed). Time is
``time.thread_time`` (CPU time of the measuring thread: time spent descheduled by other processes on a shared
machine does not count) on one core (``OPENBLAS_NUM_THREADS=1``). Each strategy is run once at each N before timing
(numba compiles or loads its kernels per array layout, and N = 1 has its own; the truth comes from its cache).
A least-squares line over the N gives

* ``a`` (ms): the fixed cost of a step, whatever N: Python and numpy call overhead, paid once per batch;
* ``b`` (µs): the cost per run-step, what one more run adds to a step;

and ``cost(150)/150`` is what a run-step costs in a work unit of the matrix's ``chunk_runs = 150``. A small ``b``
next to a large ``a`` means batching pays: the step is overhead, not arithmetic.

``--split``: cProfile of one ``run()`` at ``--split-runs`` (150) runs, the cumulative time of what the loop calls
grouped by component: INS (the propagator's ``propagate``, ``error_model``, ``correct``), EKF (``ErrorStateEKF``'s
``predict``, ``update``, ``reset``), each aiding source's ``residual`` (and a stateful source's ``propagate`` and
``correct``), recording (``NavigationSystem.run.<locals>.record``), and the rest of the loop. Only calls made by
``run`` itself count (the profile's caller edges), the functions found by their code objects, not by line numbers.
Printed as % of the profiled step and µs per run-step: as profiled, and that share of the unprofiled cost at the
same N (cProfile inflates Python-call-heavy parts, so the shares are indicative).

``--phases``: where ``a`` and ``b`` go. At every N, timers around each component's calls in the loop (the same
components as ``--split``: INS, estimator, each source; ``rest`` is the loop itself and the recording), the run
with the least total of ``--repeats``, and a line ``a + b·N`` fitted to each component. Wall-clock timers
(``perf_counter``) inside the loop, not cProfile: a component's share is measured in place, at the cost of ~0.1 µs
per timed call; the total is ~5 % above the untimed step. Rows ``within: …`` are parts of those components, not
added to ``rest``: the EKF's predict and update kernels, the Python that packs their arguments (its packing kernels
included, and timed apart too), the INFANTE plant's kernels.

``--against DIR [DIR ...]``: the same measurement for other checkouts of the repository (e.g. ``git worktree add
/tmp/old <commit>``, or a clone). Every tree, this one included, is measured in its own worker process
(``bench_cost.py --worker``, ``PYTHONPATH=DIR:DIR/plugins``; a tree with the old module layout, navbench/navigation.py
etc., works too; an installed plugin entry point whose module the tree lacks is blocked with
``NAVBENCH_BLOCK_PLUGINS``), and the trees' measurements are interleaved run by run (A B B A A B ...) so that all
see the same machine load. The table gives a and b per tree and the ratio other / this (> 1: this tree is faster).

``--matrix``: ``navbench matrix morgado2014`` once (all its strategies, 300 runs x 200 s; ``--matrix-runs`` for
fewer), in a fresh truth cache: wall time, and peak memory as benchmarks/bench_matrix.py reports it (``ru_maxrss``
of the driver and of the largest worker; the whole command is at most driver + workers x largest worker).

Reading the output: the header names the machine (CPU, cores, Python, numpy, numba, date, load average); every
figure is of that machine. On a shared machine absolute figures are noisy: compare trees only within one
``--against`` run.
"""

from __future__ import annotations

import os

# One core, as the costs are stated per core; set before numpy loads OpenBLAS (also for the worker processes, which
# inherit the environment). An explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import datetime  # noqa: E402
import gc  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(__file__).resolve()
ENTRY_POINT_GROUP = "navbench"
DEFAULT_STRATEGIES = ("unaided", "vd-l1")
DEFAULT_RUNS = (1, 10, 50, 150)


# ================================================================================================================
# The worker: one tree's navbench, imported in this process (one navbench per process)
# ================================================================================================================

def _import_first(*names: str):
    """The first of the modules ``names`` that exists (the new layout first, then the old one)."""
    for name in names:
        try:
            return importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is None or not (name == exc.name or name.startswith(exc.name + ".")):
                raise  # the module exists but something it imports is missing: a real error
    raise ModuleNotFoundError(f"none of {', '.join(names)}")


def _code_key(code) -> tuple[str, int, str]:
    """How cProfile/pstats name a function: (file, first line, name)."""
    return code.co_filename, code.co_firstlineno, code.co_name


def _code_of(owner, name: str):
    """The code object of ``owner``'s attribute ``name`` (a method, a static method, a wrapped function), or None."""
    import inspect

    obj = getattr(owner, name, None)
    if obj is None:
        return None
    obj = inspect.unwrap(getattr(obj, "__func__", obj))
    return getattr(obj, "__code__", None)


def _nested_codes(code, skip=None):
    """The code objects defined inside ``code`` (comprehensions, generator expressions, local functions), at any
    depth, leaving out ``skip`` and what is inside it."""
    for const in code.co_consts:
        if hasattr(const, "co_code") and const is not skip:
            yield const
            yield from _nested_codes(const, skip)


def _named_wrapper(fn, label: str):
    """A pass-through to ``fn`` whose code object is named ``label``: two sources sharing one ``residual`` (a base
    class's) get separate rows in the profile."""
    def wrapper(*args, **kwargs):
        return fn(*args, **kwargs)

    changes = {"co_name": label}
    if hasattr(wrapper.__code__, "co_qualname"):
        changes["co_qualname"] = label
    wrapper.__code__ = wrapper.__code__.replace(**changes)
    return wrapper


class Bench:
    """The scenario, truth and registry of one tree, and the measurements on them."""

    def __init__(self, scenario_name: str, duration_s: float, seed: int):
        t0 = time.perf_counter()
        import navbench

        self.navbench = navbench
        self.tree = Path(navbench.__file__).resolve().parents[1]
        nav_mod = _import_first("navbench.simulation.navigation", "navbench.navigation")
        sc_mod = _import_first("navbench.simulation.scenario", "navbench.scenario")
        pipe_mod = _import_first("navbench.simulation.pipeline", "navbench.pipeline")
        self.strategy_mod = _import_first("navbench.simulation.strategy", "navbench.strategy")
        from navbench.config import load_toml
        from navbench.plugins import load_registry
        from navbench.rng import RunStreams

        for mod in (nav_mod, sc_mod, pipe_mod, self.strategy_mod):
            if not Path(mod.__file__).resolve().is_relative_to(self.tree):
                raise SystemExit(f"bench_cost worker: {mod.__name__} came from {mod.__file__}, not from {self.tree}")
        self.NavigationSystem, self.RunStreams = nav_mod.NavigationSystem, RunStreams
        self.registry = load_registry()
        path = self._scenario_path(scenario_name, sc_mod)
        raw, self.shortening = self._shortened(load_toml(path), duration_s)
        self.scenario = sc_mod.resolve_scenario(raw, self.registry, source=str(path))
        self.scenario_path = path
        t1 = time.perf_counter()
        self.truth = pipe_mod.get_truth(self.scenario, self.registry)
        self.setup_s, self.truth_s = t1 - t0, time.perf_counter() - t1
        self.seed = seed
        self._strategies: dict = {}

    def _scenario_path(self, name: str, sc_mod) -> Path:
        """A path as given; a name through the tree's registry (newer trees), else the tree's own file of it."""
        if Path(name).suffix == ".toml" or Path(name).exists():
            return Path(name).resolve()
        if hasattr(sc_mod, "scenario_file"):
            try:
                return Path(sc_mod.scenario_file(name, self.registry))
            except Exception:  # noqa: BLE001 - not registered in this tree: look for its file below
                pass
        for candidate in (self.tree / "plugins" / "navbench_morgado2014" / "scenarios" / f"{name}.toml",
                          self.tree / "benchmarks" / f"{name}.toml"):
            if candidate.exists():
                return candidate
        raise SystemExit(f"bench_cost worker: no scenario {name!r} in {self.tree}")

    @staticmethod
    def _shortened(raw: dict, duration_s: float) -> tuple[dict, str]:
        """The scenario cut to ``duration_s``: outages that end after it dropped, a current that does not fit off
        (as tests/short_scenarios.py shortens the paper's scenario)."""
        raw = copy.deepcopy(raw)
        raw.pop("matrix", None)
        sc = raw.setdefault("scenario", {})
        full = float(sc.get("duration_s", duration_s))
        sc["duration_s"] = float(duration_s)
        sc["name"] = f"{sc.get('name', 'scenario')}-{duration_s:g}s"
        kept = []
        for sensor_id, table in raw.get("sensors", {}).items():
            if "outages_s" in table:
                table["outages_s"] = [w for w in table["outages_s"] if w[1] <= duration_s]
                kept += [f"{sensor_id} {w[0]:g}-{w[1]:g} s" for w in table["outages_s"]]
        cur = raw.get("truth", {}).get("current")
        current = "none"
        if cur and cur.get("speed_mps", 0.0) > 0:
            if cur.get("end_s", 0.0) > duration_s:
                raw["truth"]["current"] = {"speed_mps": 0.0}
                current = "off (its window ends after the duration)"
            else:
                current = f"{cur['speed_mps']:g} m/s during {cur['start_s']:g}-{cur['end_s']:g} s"
        return raw, (f"{duration_s:g} s of {full:g} s; outages kept: {', '.join(kept) or 'none'}; "
                     f"current: {current}")

    def strategy(self, strategy_id: str):
        if strategy_id not in self._strategies:
            self._strategies[strategy_id] = self.strategy_mod.resolve_strategy(strategy_id, self.registry)
        return self._strategies[strategy_id]

    def system(self, strategy_id: str, n_runs: int):
        streams = self.RunStreams(self.seed, tuple(range(n_runs)), self.scenario.name)
        return self.NavigationSystem(self.scenario, self.strategy(strategy_id), self.truth, streams, self.registry)

    # -- commands -------------------------------------------------------------------------------------------------
    def hello(self) -> dict:
        import numpy

        try:
            import numba
            numba_version = numba.__version__
        except ImportError:
            numba_version = "not installed"
        sc = self.scenario.data["scenario"]
        return {"tree": str(self.tree), "navbench": self.navbench.__file__,
                "version": getattr(self.navbench, "__version__", "?"), "python": platform.python_version(),
                "numpy": numpy.__version__, "numba": numba_version, "scenario": str(self.scenario_path),
                "shortening": self.shortening, "n_steps": int(round(sc["duration_s"] * sc["filter_rate_hz"])),
                "filter_rate_hz": sc["filter_rate_hz"], "setup_s": self.setup_s, "truth_s": self.truth_s,
                "blocked": os.environ.get("NAVBENCH_BLOCK_PLUGINS", "")}

    def warm(self, strategy_id: str, n_runs: int) -> dict:
        t0 = time.perf_counter()
        self.system(strategy_id, n_runs).run()
        return {"seconds": time.perf_counter() - t0}

    def time_run(self, strategy_id: str, n_runs: int) -> dict:
        """CPU seconds of this thread per filter step of one ``run()`` (the system built first, not timed)."""
        system = self.system(strategy_id, n_runs)
        gc.collect()
        t0 = time.thread_time()
        system.run()
        elapsed = time.thread_time() - t0
        return {"per_step_s": elapsed / system.n_steps}

    def split(self, strategy_id: str, n_runs: int) -> dict:
        """cProfile of one ``run()``: the cumulative time of what ``run`` calls, by component (see the docstring)."""
        import cProfile
        import pstats

        system = self.system(strategy_id, n_runs)
        run_code = _code_of(type(system), "run")
        record_code = next((c for c in run_code.co_consts if hasattr(c, "co_code")
                            and getattr(c, "co_qualname", c.co_name).endswith("run.<locals>.record")), None)
        rows: list[tuple[str, str]] = []  # (group, member label)
        keys: dict[tuple, tuple[str, str]] = {}

        def add(group: str, label: str, code) -> None:
            rows.append((group, label))
            if code is not None:
                keys[_code_key(code)] = (group, label)

        prop, ekf = system.propagator, system.ekf
        for name in ("propagate", "error_model", "correct"):
            add("INS", f"{type(prop).__name__}.{name}", _code_of(type(prop), name))
        for name in ("predict", "update", "reset"):
            add("EKF", f"{type(ekf).__name__}.{name}", _code_of(type(ekf), name))
        stateful = {id(s) for s in system.stateful}
        for src in system.sources:
            methods = ("residual", "propagate", "correct") if id(src) in stateful else ("residual",)
            for name in methods:
                label = f"{src.name}.{name}"
                wrapper = _named_wrapper(getattr(src, name), label)
                setattr(src, name, wrapper)  # an instance attribute: what the loop's src.<name>(...) calls
                add(f"source {src.name}", label, wrapper.__code__)
        add("recording", "run.<locals>.record", record_code)

        profiler = cProfile.Profile()
        gc.collect()
        profiler.enable()
        system.run()
        profiler.disable()
        stats = pstats.Stats(profiler).stats
        run_key = _code_key(run_code)
        # The loop's own frames: run and the comprehensions/generator expressions in it (`src.propagate(ctx) for src
        # in ...`), not record, whose calls are the recording's.
        loop = {run_key} | {_code_key(c) for c in _nested_codes(run_code, skip=record_code)}
        total = stats[run_key][3]
        seconds = dict.fromkeys(rows, 0.0)
        found = set()
        for func, (_cc, _nc, _tt, _ct, callers) in stats.items():
            if func not in keys:
                continue
            for caller in loop & set(callers):
                seconds[keys[func]] += callers[caller][3]  # cumulative time of the calls made by the loop itself
                found.add(keys[func])
        return {"total_s": total, "n_steps": system.n_steps, "n_runs": n_runs,
                "rows": [[group, label, seconds[(group, label)], (group, label) in found] for group, label in rows]}


    def phases(self, strategy_id: str, n_runs: int, repeats: int) -> dict:
        """µs per step of each component of the loop at ``n_runs`` runs, by timers around its calls (the run with
        the least total of ``repeats``): the INS's ``propagate``, ``error_model`` and ``correct``, the estimator's
        ``predict``, ``update`` and ``reset``, each source's ``residual`` (and a stateful one's ``propagate`` and
        ``correct``); ``rest``: the loop itself and the recording. Rows ``within: …`` time parts of those calls
        (the EKF's predict and update kernels, the Python that packs their arguments and the packing kernels
        inside it; the INFANTE plant's evaluation and RK4 kernels), where the tree has them: not part of ``rest``'s
        sum."""
        kernels = []  # (module, function name, label) of the compiled kernels timed inside the components
        for module_name, names in (("navbench.estimation._ekf_kernels", (("predict", "EKF predict kernel"),
                                                                          ("update", "EKF update kernel"),
                                                                          ("pack_model", "EKF predict pack kernel"),
                                                                          ("pack_result", "EKF update pack kernel"))),
                                   ("navbench_infante._kernels", (("run", "plant evaluation kernel"),
                                                                  ("run_held_input_rk4", "plant RK4 kernel")))):
            try:
                module = importlib.import_module(module_name)
            except ImportError:
                continue
            kernels += [(module, name, f"within: {label}") for name, label in names if hasattr(module, name)]
        best = None
        for _ in range(repeats):
            system = self.system(strategy_id, n_runs)
            spent: dict[str, float] = {}

            def timed(obj, name: str, label: str, spent: dict = spent) -> None:
                fn = getattr(obj, name)

                def wrapper(*args, **kwargs):
                    t0 = time.perf_counter()
                    try:
                        return fn(*args, **kwargs)
                    finally:
                        spent[label] = spent.get(label, 0.0) + time.perf_counter() - t0
                setattr(obj, name, wrapper)  # an instance attribute: what the loop's obj.<name>(...) calls

            estimator = getattr(system, "estimator", None) or system.ekf
            for name in ("propagate", "error_model", "correct"):
                timed(system.propagator, name, f"INS {name}")
            for name in ("predict", "update", "reset"):
                timed(estimator, name, f"estimator {name}")
            for name, label in (("_predict_args", "EKF predict packing"), ("_update_args", "EKF update packing")):
                if hasattr(estimator, name):  # the numba backend's Python side: the arguments of its kernels
                    timed(estimator, name, f"within: {label}")
            stateful = {id(src) for src in system.stateful}
            for src in system.sources:
                for name in ("residual", "propagate", "correct") if id(src) in stateful else ("residual",):
                    timed(src, name, f"{src.name} {name}")
            originals = [(module, name, getattr(module, name)) for module, name, _ in kernels]
            for module, name, label in kernels:
                timed(module, name, label)
            gc.collect()
            t0 = time.perf_counter()
            try:
                system.run()
            finally:
                for module, name, fn in originals:
                    setattr(module, name, fn)
            total = time.perf_counter() - t0
            if best is None or total < best[0]:
                best = (total, dict(spent), system.n_steps)
        total, spent, n_steps = best
        rows = {label: 1e6 * seconds / n_steps for label, seconds in spent.items()}
        rows["rest (loop, recording)"] = 1e6 * total / n_steps - sum(v for k, v in rows.items()
                                                                     if not k.startswith("within:"))
        return {"total_us": 1e6 * total / n_steps, "rows": rows}


def _only_pythonpath() -> None:
    """Drop the editable install's import hooks (.venv's ``__editable__`` finders): they map ``navbench.*`` to the
    installed checkout, so a module an older tree lacks (``navbench.simulation``) would silently come from there.
    The worker's navbench and plugins are then only what ``PYTHONPATH`` (``DIR:DIR/plugins``) holds."""
    sys.meta_path[:] = [f for f in sys.meta_path
                        if not getattr(f, "__module__", "").startswith("__editable__")
                        and not getattr(type(f), "__module__", "").startswith("__editable__")]
    sys.path_hooks[:] = [h for h in sys.path_hooks if not getattr(h, "__module__", "").startswith("__editable__")]
    sys.path_importer_cache.clear()


def worker_main(args) -> int:
    """Answer JSON commands, one a line on stdin, with one JSON line each on stdout (navbench's own output, if
    any, goes to stderr)."""
    _only_pythonpath()
    reply = sys.stdout
    sys.stdout = sys.stderr
    bench = Bench(args.scenario, args.duration, args.seed)
    handlers = {"hello": lambda _c: bench.hello(), "warm": lambda c: bench.warm(c["strategy"], c["n"]),
                "time": lambda c: bench.time_run(c["strategy"], c["n"]),
                "split": lambda c: bench.split(c["strategy"], c["n"]),
                "phases": lambda c: bench.phases(c["strategy"], c["n"], c["repeats"])}
    for line in sys.stdin:
        command = json.loads(line)
        if command["cmd"] == "quit":
            break
        reply.write(json.dumps(handlers[command["cmd"]](command)) + "\n")
        reply.flush()
    return 0


def matrix_worker_main(argv: list[str]) -> int:
    """Run ``navbench matrix`` in this process; one JSON line: exit code, wall time, peak RSS (self, children)."""
    import resource

    reply = sys.stdout
    sys.stdout = sys.stderr
    from navbench.cli import main as navbench

    start = time.perf_counter()
    code = navbench(argv)
    wall = time.perf_counter() - start
    reply.write(json.dumps({
        "code": code, "wall_s": wall,
        "self_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "child_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
    }) + "\n")
    return 0


# ================================================================================================================
# The driver: one worker per tree, interleaved
# ================================================================================================================

class Worker:
    """A ``--worker`` process on one tree's navbench."""

    def __init__(self, tree: Path, label: str, args):
        self.tree, self.label = tree, label
        env = dict(os.environ)
        env["PYTHONPATH"] = f"{tree}{os.pathsep}{tree / 'plugins'}"
        blocked = [b for b in env.get("NAVBENCH_BLOCK_PLUGINS", "").split(",") if b.strip()]
        blocked += [name for name in missing_plugins(tree) if name not in blocked]
        if blocked:
            env["NAVBENCH_BLOCK_PLUGINS"] = ",".join(blocked)
        command = [sys.executable, str(SCRIPT), "--worker", "--scenario", args.scenario,
                   "--duration", str(args.duration), "--seed", str(args.seed)]
        self.proc = subprocess.Popen(command, cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1)
        self.info = self.ask("hello")
        self.info["git"] = git_state(tree)

    def ask(self, cmd: str, **fields) -> dict:
        self.proc.stdin.write(json.dumps({"cmd": cmd, **fields}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"bench_cost: the worker on {self.tree} stopped (exit {self.proc.wait()}); "
                             "its error is above")
        return json.loads(line)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(json.dumps({"cmd": "quit"}) + "\n")
                self.proc.stdin.close()
            except (BrokenPipeError, OSError):
                pass
            self.proc.wait(timeout=60)


def missing_plugins(tree: Path) -> list[str]:
    """Installed navbench entry points whose module this tree does not have (e.g. a plugin added after it)."""
    import importlib.metadata

    missing = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        top = ep.value.split(":")[0].split(".")[0]
        places = [tree / top, tree / f"{top}.py", tree / "plugins" / top, tree / "plugins" / f"{top}.py"]
        if not any(p.exists() for p in places):
            missing.append(ep.name)
    return sorted(missing)


def git_state(tree: Path) -> str:
    """``<short commit>`` and whether tracked files differ from it (read-only: no index refresh)."""
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        head = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, env=env, timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, env=env, timeout=30).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"
    if not head:
        return "not a git checkout"
    return f"{head} + {len(dirty)} uncommitted modified file(s)" if dirty else f"{head} (clean)"


def machine() -> list[str]:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    extra = []
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=30).stdout
        info = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
        info = {k.strip(): v.strip() for k, v in info.items()}
        model = model or info.get("Model name", "")
        for key in ("CPU family", "Model", "Hypervisor vendor"):
            if key in info:
                extra.append(f"{key.lower()} {info[key]}")
    except (OSError, subprocess.SubprocessError, ValueError):
        pass
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    return [f"machine: CPU {model or platform.processor() or '?'}" + (f" ({', '.join(extra)})" if extra else "")
            + f", {os.cpu_count()} logical cores, {platform.platform()}",
            f"date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}; load average {load}"]


def fit_line(xs: list[float], ys: list[float]) -> tuple[float, float, float]:
    """Least squares ``y = a + b x``: (a, b, rms residual)."""
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if sxx > 0 else 0.0
    a = my - b * mx
    rms = (sum((a + b * x - y) ** 2 for x, y in zip(xs, ys)) / n) ** 0.5
    return a, b, rms


def measure(workers: list[Worker], strategies, runs, repeats: int) -> dict:
    """``{(strategy, tree label, N): [per-step seconds of each repeat]}``, the trees interleaved A B B A ..."""
    out: dict = {}
    for strategy in strategies:
        for w in workers:  # one run at each N: numba compiles (or loads) per array layout, and N = 1 has its own
            warm = [w.ask("warm", strategy=strategy, n=n)["seconds"] for n in runs]
            print(f"  warm-up {strategy} on {w.label}: {' + '.join(f'{t:.1f}' for t in warm)} s", file=sys.stderr)
        block = 0
        for repeat in range(repeats):
            for n in runs:
                order = workers if block % 2 == 0 else workers[::-1]
                block += 1
                for w in order:
                    per_step = w.ask("time", strategy=strategy, n=n)["per_step_s"]
                    out.setdefault((strategy, w.label, n), []).append(per_step)
                print(f"  {strategy} repeat {repeat + 1}/{repeats} N={n}: "
                      + ", ".join(f"{w.label} {out[(strategy, w.label, n)][-1] * 1e3:.3f} ms/step" for w in workers),
                      file=sys.stderr)
    return out


def print_costs(workers: list[Worker], strategies, runs, times: dict, repeats: int) -> dict:
    fits = {}
    labels = [w.label for w in workers]
    for strategy in strategies:
        print(f"\n### {strategy}: least of {repeats} runs, per filter step")
        head = f"{'N':>5}" + "".join(f" | {lb + ' ms/step':>16} {lb + ' µs/run-step':>18}" for lb in labels)
        if len(workers) > 1:
            head += "".join(f" | {lb + '/' + labels[0]:>8}" for lb in labels[1:])
        print(head)
        for n in runs:
            best = {lb: min(times[(strategy, lb, n)]) for lb in labels}
            line = f"{n:>5}" + "".join(f" | {best[lb] * 1e3:16.3f} {best[lb] * 1e6 / n:18.1f}" for lb in labels)
            line += "".join(f" | {best[lb] / best[labels[0]]:8.2f}" for lb in labels[1:])
            print(line)
        print(f"fit cost(N) = a + b·N over N = {', '.join(map(str, runs))}:")
        n_ref = max(runs)
        for lb in labels:
            ys = [min(times[(strategy, lb, n)]) for n in runs]
            a, b, rms = fit_line([float(n) for n in runs], ys)
            fits[(strategy, lb)] = (a, b, ys[runs.index(n_ref)] / n_ref)
            print(f"  {lb:>2}: a = {a * 1e3:7.3f} ms   b = {b * 1e6:6.2f} µs   "
                  f"cost per run-step at N = {n_ref}: {ys[runs.index(n_ref)] * 1e6 / n_ref:6.1f} µs measured, "
                  f"{(a + b * n_ref) * 1e6 / n_ref:6.1f} µs fitted   (fit rms {rms * 1e3:.3f} ms)")
        for lb in labels[1:]:
            (a0, b0, c0), (a1, b1, c1) = fits[(strategy, labels[0])], fits[(strategy, lb)]
            print(f"  {lb}/{labels[0]}: a x{a1 / a0:.2f}, b x{b1 / b0 if b0 else float('nan'):.2f}, "
                  f"cost per run-step at N = {n_ref} x{c1 / c0:.2f}  (> 1: {labels[0]} is faster)")
    return fits


def print_split(worker: Worker, strategy: str, result: dict, unprofiled_step_s: float | None) -> None:
    total, steps, n = result["total_s"], result["n_steps"], result["n_runs"]
    per_run_step = 1e6 / (steps * n)
    scale = (unprofiled_step_s * steps / total) if unprofiled_step_s else None
    print(f"\n### split, {strategy} on {worker.label}: cProfile of one run() at N = {n} ({steps} steps, "
          f"{total:.2f} s profiled" + (f", {unprofiled_step_s * steps:.2f} s unprofiled" if scale else "") + ")")
    print(f"{'component':<44} {'%':>6} {'µs/run-step':>12} {'≈ unprofiled':>13}")
    groups: dict[str, list] = {}
    for group, label, seconds, found in result["rows"]:
        groups.setdefault(group, []).append((label, seconds, found))
    accounted = 0.0

    def row(name: str, seconds: float, note: str = "") -> None:
        unprof = f"{seconds * scale * per_run_step:13.1f}" if scale else f"{'':>13}"
        print(f"{name:<44} {100 * seconds / total:6.1f} {seconds * per_run_step:12.1f} {unprof}{note}")

    for group, members in groups.items():
        seconds = sum(s for _, s, _ in members)
        accounted += seconds
        row(group, seconds)
        if len(members) > 1 or group in ("INS", "EKF"):
            for label, s, found in members:
                row(f"    {label}", s, "" if found else "  (not called from run)")
    row("loop overhead (rest of run)", total - accounted)
    row("total (run)", total)


def print_phases(worker: Worker, strategy: str, runs, results: dict) -> None:
    """The per-component table of ``--phases``: µs per step at each N and the fit ``a + b·N`` of each."""
    print(f"\n### phases, {strategy} on {worker.label}: µs per filter step by component (timers in the loop, least "
          f"total of the repeats), and each one's fit a + b·N")
    labels = sorted(results[runs[0]]["rows"], key=lambda k: (k.startswith("within:"), -results[runs[0]]["rows"][k]))
    print(f"  {'component':34s}" + "".join(f"{f'N={n}':>9s}" for n in runs) + f"{'a µs':>9s}{'b µs':>8s}")
    for label in ["total", *labels]:
        ys = [results[n]["total_us"] if label == "total" else results[n]["rows"].get(label, 0.0) for n in runs]
        a, b, _ = fit_line([float(n) for n in runs], ys)
        print(f"  {label:34s}" + "".join(f"{y:9.1f}" for y in ys) + f"{a:9.1f}{b:8.2f}")


def run_matrix(args) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench-cost-matrix-"))
    argv = ["matrix", "morgado2014", "--out", str(tmp / "store"), "--quiet", "--no-resume"]
    if args.matrix_runs:
        argv += ["--runs", str(args.matrix_runs)]
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'plugins'}",
           "NAVBENCH_CACHE_DIR": str(tmp / "cache")}
    print(f"\n### matrix: navbench {' '.join(argv)}  (fresh truth cache: the truth is computed, as in a first run)")
    sys.stdout.flush()
    proc = subprocess.run([sys.executable, str(SCRIPT), "--matrix-worker", *argv], env=env, cwd=ROOT,
                          stdout=subprocess.PIPE, text=True)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode or not lines:
        print(f"matrix: failed (exit {proc.returncode})")
        return
    res = json.loads(lines[-1])
    workers = os.cpu_count()
    print(f"{'FAILED, ' if res['code'] else ''}exit {res['code']}; wall time {res['wall_s']:.1f} s; "
          f"peak RSS: driver {res['self_mb']:.0f} MB, largest "
          f"worker {res['child_mb']:.0f} MB (whole command <= {res['self_mb'] + workers * res['child_mb']:.0f} MB "
          f"with {workers} workers)")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--matrix-worker"]:
        return matrix_worker_main(argv[1:])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--strategies", nargs="+", default=list(DEFAULT_STRATEGIES),
                        help=f"registered strategy ids (default: {' '.join(DEFAULT_STRATEGIES)})")
    parser.add_argument("--runs", nargs="+", type=int, default=list(DEFAULT_RUNS),
                        help=f"batch sizes N (default: {' '.join(map(str, DEFAULT_RUNS))})")
    parser.add_argument("--duration", type=float, default=20.0, help="scenario duration, s (default 20)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per N; the least counts (default 3)")
    parser.add_argument("--seed", type=int, default=2014, help="master seed of the runs' noise (default 2014)")
    parser.add_argument("--scenario", default="morgado2014",
                        help="a named scenario or a scenario file (default: morgado2014)")
    parser.add_argument("--split", action="store_true", help="cProfile split of one run() by component")
    parser.add_argument("--split-runs", type=int, default=150, help="N of the --split profile (default 150)")
    parser.add_argument("--phases", action="store_true",
                        help="+ µs per step of each loop component at every N, and each one's a and b")
    parser.add_argument("--against", nargs="+", type=Path, default=[], metavar="DIR",
                        help="other checkouts of the repository to compare with (A/B, interleaved)")
    parser.add_argument("--matrix", action="store_true", help="also run navbench matrix morgado2014 once")
    parser.add_argument("--matrix-runs", type=int, default=None,
                        help="runs per cell of --matrix (default: the matrix's 300); for a quick check")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker_main(args)
    runs = sorted(set(args.runs))
    if len(runs) < 2:
        parser.error("--runs: at least two batch sizes to fit a line")

    trees = [ROOT] + [d.resolve() for d in args.against]
    for tree in trees[1:]:
        if not (tree / "navbench" / "__init__.py").exists():
            parser.error(f"--against {tree}: no navbench/ package there")
    print("## bench_cost: cost of one NavigationSystem filter step vs runs stepped together")
    print(f"command: {Path(sys.executable).name} benchmarks/bench_cost.py {' '.join(argv)}")
    for line in machine():
        print(line)
    print(f"timing: time.thread_time of run(), least of {args.repeats}, OPENBLAS_NUM_THREADS="
          f"{os.environ['OPENBLAS_NUM_THREADS']}; strategies {', '.join(args.strategies)}; N = "
          f"{', '.join(map(str, runs))}")
    workers: list[Worker] = []
    try:
        for i, tree in enumerate(trees):
            label = "A" if i == 0 else chr(ord("A") + i)
            print(f"  starting worker {label} on {tree} ...", file=sys.stderr)
            workers.append(Worker(tree, label, args))
        for w in workers:
            info = w.info
            print(f"tree {w.label}: {w.tree}{' (this tree)' if w.tree == ROOT else ''}, git {info['git']}; "
                  f"navbench {info['version']} from {info['navbench']}"
                  + (f"; NAVBENCH_BLOCK_PLUGINS={info['blocked']}" if info["blocked"] else ""))
            print(f"  Python {info['python']}, numpy {info['numpy']}, numba {info['numba']}; scenario "
                  f"{info['scenario']}, {info['shortening']}; {info['n_steps']} filter steps at "
                  f"{info['filter_rate_hz']:g} Hz; worker setup {info['setup_s']:.1f} s, truth {info['truth_s']:.1f} s")
        sys.stdout.flush()
        times = measure(workers, args.strategies, runs, args.repeats)
        print_costs(workers, args.strategies, runs, times, args.repeats)
        if args.split:
            for strategy in args.strategies:
                for w in workers:
                    result = w.ask("split", strategy=strategy, n=args.split_runs)
                    ref = times.get((strategy, w.label, args.split_runs))
                    print_split(w, strategy, result, min(ref) if ref else None)
        if args.phases:
            for strategy in args.strategies:
                for w in workers:
                    results = {n: w.ask("phases", strategy=strategy, n=n, repeats=args.repeats) for n in runs}
                    print_phases(w, strategy, runs, results)
    finally:
        for w in workers:
            w.close()
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.matrix:
        run_matrix(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
