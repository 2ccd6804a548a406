"""Cost of the INFANTE surrogate plant per run-step: accelerations, accelerations + Jacobians, the VD filter step.

A run-step is one plant call for one Monte Carlo run (one parameter set). Columns, in µs per run-step:

* ``acc``: :meth:`InfantePlant.accelerations`;
* ``acc+jac``: :meth:`InfantePlant.accelerations_and_jacobians` (f and ∂f/∂(v, ω, δλ), what the VD aiding needs);
* ``plant_jacobians``: ``navbench_vehicle_dynamics.aiding.plant_jacobians`` (the analytic path when the plant has
  it, else 1 + 18 central-difference plant calls);
* ``vd_step``: what the VD aiding spends in the plant per filter step: ``plant_jacobians`` + 8 ``accelerations``
  (its RK4 of ω̂ and of the diagnostic VD velocity).

``--backend numba numpy`` times each backend of the current plant (``InfanteDynamics.backend``: the compiled kernel
of ``navbench_infante._kernels`` and the numpy reference), interleaved per N. ``--vd N`` also times the VD aiding's
``propagate`` per filter step (RK4 of ω̂ + linearisation, plant and the rest) at N runs on the paper scenario
(``navbench.testing.make_context``), per backend. Times are CPU time of this thread (``time.thread_time``; run
with ``OPENBLAS_NUM_THREADS=1``), the least of ``--repeat`` passes.

``--baseline REV`` also times the plant as it was at git revision REV (default: the commit that introduced it, with
batched central-difference Jacobians), in the same process and interleaved with the current one, so that both see
the same machine load. Inputs: random states near the 2 m/s cruise, level-2 perturbed parameter sets.

    .venv/bin/python benchmarks/bench_plant.py                      # --runs 1 10 100 300 1000
    .venv/bin/python benchmarks/bench_plant.py --baseline fe13e5f --profile 300
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_plant.py --runs 1 150 1000 --backend numba numpy --vd 150
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import platform
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from navbench.estimation.so3 import exp_so3
from navbench.rng import RunStreams
from navbench_infante import InfantePlant
from navbench_infante.perturb import perturbed_parameters
from navbench_vehicle_dynamics.aiding import plant_jacobians

ROOT = Path(__file__).resolve().parents[1]
MODEL_PATH = "plugins/navbench_infante/model.py"
RK4_CALLS = 8  # VehicleDynamicsAiding._rk4: two accelerations() calls per stage


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_baseline_plant(rev: str):
    """``InfantePlant`` class of ``model.py`` at git revision ``rev``, imported as a separate module."""
    source = subprocess.run(["git", "show", f"{rev}:{MODEL_PATH}"], cwd=ROOT, check=True, capture_output=True,
                            text=True).stdout
    path = Path(tempfile.mkdtemp()) / "navbench_infante_model_baseline.py"
    path.write_text(source.replace("Path(__file__).with_name(", f"Path({str(ROOT / MODEL_PATH)!r}).with_name("))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module.InfantePlant


def inputs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    vel = np.array([2.0, 0.0, 0.0]) + np.array([0.1, 0.1, 0.05]) * rng.standard_normal((n, 3))
    omega = 0.05 * rng.standard_normal((n, 3))
    mat = exp_so3(0.3 * rng.standard_normal((n, 3)))
    fctrl = np.array([0.0, 0.0, 0.0, 0.0, 166.7]) + np.array([0.05, 0.05, 0.02, 0.05, 5.0]) * rng.standard_normal(
        (n, 5))
    return vel, omega, mat, fctrl


def best_seconds(fun, repeat: int, budget_s: float = 0.02) -> float:
    """Least over ``repeat`` passes of the mean CPU time (this thread) of one call (each pass ~``budget_s``)."""
    fun()
    t0 = time.thread_time()
    fun()
    calls = max(1, int(budget_s / max(time.thread_time() - t0, 1e-7)))
    best = np.inf
    for _ in range(repeat):
        t0 = time.thread_time()
        for _ in range(calls):
            fun()
        best = min(best, (time.thread_time() - t0) / calls)
    return best


def vd_propagate_seconds(n: int, backends, repeat: int, steps: int = 200) -> dict[str, float]:
    """CPU seconds per ``VehicleDynamicsAiding.propagate`` (paper scenario, level 1, N runs), least of ``repeat``
    passes of ``steps`` steps each, per backend (interleaved)."""
    from navbench.testing import _layout, make_context
    from navbench_vehicle_dynamics.aiding import VehicleDynamicsAiding

    filter_rate_hz = 50.0  # benchmarks/morgado2014.toml
    ctx = make_context(n_runs=n, duration_s=steps / filter_rate_hz + 0.2)
    sources = {}
    for backend in backends:
        source = VehicleDynamicsAiding(ctx.setup(), level=1)
        source.plant.backend = backend
        sources[backend] = source
    layout = _layout(next(iter(sources.values())))
    contexts = [ctx.step_context(k, layout) for k in range(1, steps + 1)]
    best = dict.fromkeys(sources, np.inf)
    for _ in range(repeat):
        for backend, source in sources.items():
            source.initial_covariance(ctx.nav_at(0))
            source._jac = None
            source.propagate(contexts[0])  # the first step also linearises at the start point
            t0 = time.thread_time()
            for c in contexts:
                source.propagate(c)
            best[backend] = min(best[backend], (time.thread_time() - t0) / steps)
    return best


def measure(plant, point, repeat: int) -> dict[str, float]:
    out = {"acc": best_seconds(lambda: plant.accelerations(*point), repeat)}
    if hasattr(plant, "accelerations_and_jacobians"):
        out["acc+jac"] = best_seconds(lambda: plant.accelerations_and_jacobians(*point), repeat)
    out["plant_jacobians"] = best_seconds(lambda: plant_jacobians(plant, *point), repeat)
    out["vd_step"] = out["plant_jacobians"] + RK4_CALLS * out["acc"]
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, nargs="+", default=[1, 10, 100, 300, 1000])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--baseline", metavar="REV", nargs="?", const="fe13e5f", default=None)
    parser.add_argument("--profile", type=int, metavar="N", help="cProfile accelerations_and_jacobians at N runs")
    parser.add_argument("--backend", nargs="+", choices=("numba", "numpy"), default=None,
                        help="backends of the current plant to time (default: its default backend)")
    parser.add_argument("--vd", type=int, metavar="N", help="also time the VD aiding's propagate per step at N runs")
    args = parser.parse_args(argv)

    print(f"machine: {_cpu_model()}, Python {platform.python_version()}, numpy {np.__version__}")
    baseline_cls = load_baseline_plant(args.baseline) if args.baseline else None
    keys = ("acc", "acc+jac", "plant_jacobians", "vd_step")
    header = "| N runs | version | " + " | ".join(f"{k} µs/run-step" for k in keys) + " |"
    print(header)
    print("|" + "---:|" * (header.count("|") - 1))
    for n in args.runs:
        params = perturbed_parameters(2, RunStreams(master_seed=1, runs=tuple(range(n))))
        point = inputs(n)
        versions = []
        for backend in args.backend or [None]:
            plant = InfantePlant(params)
            if backend is not None:
                plant.backend = backend
            versions.append((f"current ({plant.backend})", plant))
        if baseline_cls is not None:
            versions.append((f"{args.baseline}", baseline_cls(params)))
        results = {name: measure(plant, point, args.repeat) for name, plant in versions}
        for name, res in results.items():
            cells = [f"{res[k] / n * 1e6:.2f}" if k in res else "—" for k in keys]
            print(f"| {n} | {name} | " + " | ".join(cells) + " |")

    if args.vd:
        per_step = vd_propagate_seconds(args.vd, args.backend or ["numba"], args.repeat)
        print(f"\nVD propagate per filter step at N = {args.vd}: " + ", ".join(
            f"{backend} {seconds * 1e6:.0f} µs ({seconds / args.vd * 1e6:.2f} µs/run)"
            for backend, seconds in per_step.items()))

    if args.profile:
        plant, point = InfantePlant(perturbed_parameters(2, RunStreams(1, tuple(range(args.profile))))), inputs(
            args.profile)
        profiler = cProfile.Profile()
        profiler.enable()
        for _ in range(200):
            plant.accelerations_and_jacobians(*point)
        profiler.disable()
        pstats.Stats(profiler).sort_stats("tottime").print_stats(12)


if __name__ == "__main__":
    main()
