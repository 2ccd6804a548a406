"""Cost of the INFANTE surrogate plant per run-step: accelerations, accelerations + Jacobians, the VD filter step.

A run-step is one plant call for one Monte Carlo run (one parameter set). Columns, in µs per run-step:

* ``acc``: :meth:`InfantePlant.accelerations`;
* ``acc+jac``: :meth:`InfantePlant.accelerations_and_jacobians` (f and ∂f/∂(v, ω, δλ), what the VD aiding needs);
* ``plant_jacobians``: ``navbench_vehicle_dynamics.aiding.plant_jacobians`` (the analytic path when the plant has
  it, else 1 + 18 central-difference plant calls);
* ``vd_step``: what the VD aiding spends in the plant per filter step: ``plant_jacobians`` + 8 ``accelerations``
  (its RK4 of ω̂ and of the diagnostic VD velocity).

``--baseline REV`` also times the plant as it was at git revision REV (default: the commit that introduced it, with
batched central-difference Jacobians), in the same process and interleaved with the current one, so that both see
the same machine load. Inputs: random states near the 2 m/s cruise, level-2 perturbed parameter sets.

    .venv/bin/python benchmarks/bench_plant.py                      # --runs 1 10 100 300 1000
    .venv/bin/python benchmarks/bench_plant.py --baseline fe13e5f --profile 300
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
    """Best over ``repeat`` passes of the mean time of one call (each pass ~``budget_s``)."""
    fun()
    t0 = time.perf_counter()
    fun()
    calls = max(1, int(budget_s / max(time.perf_counter() - t0, 1e-7)))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fun()
        best = min(best, (time.perf_counter() - t0) / calls)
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
    args = parser.parse_args(argv)

    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"numpy {np.__version__}")
    baseline_cls = load_baseline_plant(args.baseline) if args.baseline else None
    keys = ("acc", "acc+jac", "plant_jacobians", "vd_step")
    header = "| N runs | version | " + " | ".join(f"{k} µs/run-step" for k in keys) + " |"
    print(header)
    print("|" + "---:|" * (header.count("|") - 1))
    for n in args.runs:
        params = perturbed_parameters(2, RunStreams(master_seed=1, runs=tuple(range(n))))
        point = inputs(n)
        versions = [("current", InfantePlant(params))]
        if baseline_cls is not None:
            versions.append((f"{args.baseline}", baseline_cls(params)))
        results = {name: measure(plant, point, args.repeat) for name, plant in versions}
        for name, res in results.items():
            cells = [f"{res[k] / n * 1e6:.2f}" if k in res else "—" for k in keys]
            print(f"| {n} | {name} | " + " | ".join(cells) + " |")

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
