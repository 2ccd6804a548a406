"""Cost of the strapdown INS per run-step (one moderate step = K high-speed increments + the error model).

Usage: ``.venv/bin/python benchmarks/bench_ins.py [--runs 1 10 100 1000] [--steps 400] [--profile N]``.
Prints the machine (CPU model, cores, numpy version) and, for each batch size N, the best-of-``--repeat`` wall time
of ``--steps`` steps (propagate + error_model) divided by N x steps. ``--profile N`` prints a cProfile of N runs.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import platform
import pstats
import time

import numpy as np
from scipy.spatial.transform import Rotation

from navbench.protocols import NavState
from navbench_strapdown import StrapdownINS


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def make_batch(n_runs: int, n_steps: int, ins: StrapdownINS, seed: int = 0):
    """A random initial state and AUV-like increments (N, steps, K, 3): ~0.3 rad/s rates, gravity + 1 m/s²."""
    rng = np.random.default_rng(seed)
    nav = NavState(
        pos_e=rng.normal(0.0, 100.0, (n_runs, 3)),
        vel_e=rng.normal(0.0, 1.0, (n_runs, 3)),
        mat_eb=Rotation.random(n_runs, random_state=seed).as_matrix().reshape(n_runs, 3, 3),
        bias_acc_b=rng.normal(0.0, 0.1, (n_runs, 3)),
        bias_gyro_b=rng.normal(0.0, 0.05, (n_runs, 3)),
    )
    k, h = ins.steps_per_update, ins.dt_high
    dtheta = rng.normal(0.0, 0.3, (n_runs, n_steps, k, 3)) * h
    dvel = (rng.normal(0.0, 1.0, (n_runs, n_steps, k, 3)) + [0.0, 0.0, -9.8]) * h
    return nav, dtheta, dvel


def run_steps(ins: StrapdownINS, nav: NavState, dtheta: np.ndarray, dvel: np.ndarray) -> NavState:
    for step in range(dtheta.shape[1]):
        nav, imu = ins.propagate(nav, dtheta[:, step], dvel[:, step])
        ins.error_model(nav, imu)
    return nav


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, nargs="+", default=[1, 10, 100, 1000])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile one pass with N runs")
    args = parser.parse_args()

    ins = StrapdownINS()
    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical cores visible); Python {platform.python_version()}; "
          f"numpy {np.__version__}")
    print(f"{ins!r}: K = {ins.steps_per_update} increments per step, {args.steps} steps, best of {args.repeat}")
    print(f"{'N':>6} {'ms/step':>9} {'us/run-step':>12} {'of which error_model':>21}")
    for n_runs in args.runs:
        nav, dtheta, dvel = make_batch(n_runs, args.steps, ins)
        run_steps(ins, nav, dtheta[:, :5], dvel[:, :5])  # warm-up
        _, imu = ins.propagate(nav, dtheta[:, 0], dvel[:, 0])
        best = best_model = np.inf
        for _ in range(args.repeat):
            start = time.perf_counter()
            run_steps(ins, nav, dtheta, dvel)
            best = min(best, time.perf_counter() - start)
            start = time.perf_counter()
            for _ in range(args.steps):
                ins.error_model(nav, imu)
            best_model = min(best_model, time.perf_counter() - start)
        per = 1e6 / (args.steps * n_runs)
        print(f"{n_runs:>6} {1e3 * best / args.steps:>9.3f} {best * per:>12.3f} {best_model * per:>21.3f}")

    if args.profile:
        nav, dtheta, dvel = make_batch(args.profile, args.steps, ins)
        profiler = cProfile.Profile()
        profiler.runcall(run_steps, ins, nav, dtheta, dvel)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()
