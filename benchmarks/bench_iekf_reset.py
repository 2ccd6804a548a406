"""What the invariant EKF's reset costs per filter step, next to the paper EKF's (``benchmarks/estimators.md``).

Run::

    .venv/bin/python benchmarks/bench_iekf_reset.py [--runs 20 300] [--steps 300]

For each batch size N, on the paper's 18-entry layout (the base blocks and the VD's ``omega``) with a random P and
estimate at a random INS state: the least of 3 timings (``time.perf_counter``, one core) per call of the EKF's
``reset()`` and of the IEKF's ``reset_at(nav)`` (the retraction and the covariance's transport) with the numba backend
(compiled, on the kernels' runs-last P) and the numpy one (the reference). The header names the machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from bench_cost import machine  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", type=int, default=[20, 300])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args(argv)

    from navbench.estimation import so3
    from navbench.estimation.ekf import ErrorStateEKF
    from navbench.protocols import BASE_ERROR_BLOCKS, ErrorLayout, NavState
    from navbench_iekf import InvariantEKF

    print("\n".join(machine()))
    layout = ErrorLayout(BASE_ERROR_BLOCKS).extended((("omega", 3),))
    print(f"{'N':>5}  {'ekf reset':>12}  {'iekf reset_at numba':>20}  {'iekf reset_at numpy':>20}   (µs per call)")
    for n in args.runs:
        rng = np.random.default_rng(n)
        L = rng.normal(size=(n, layout.size, layout.size)) * 0.1 + np.eye(layout.size)
        P0 = L @ np.swapaxes(L, 1, 2)
        nav = NavState(rng.normal(size=(n, 3)) * 100.0, rng.normal(size=(n, 3)), so3.exp_so3(rng.normal(size=(n, 3))),
                       np.zeros((n, 3)), np.zeros((n, 3)))
        x = rng.normal(size=(n, layout.size)) * 1e-3
        timings = []
        filters = (ErrorStateEKF(layout, P0), InvariantEKF(layout, P0, backend="numba"),
                   InvariantEKF(layout, P0, backend="numpy"))
        for filt in filters:
            call = filt.reset if type(filt) is ErrorStateEKF else (lambda f=filt, at=nav: f.reset_at(at))
            filt.x[...] = x
            call()  # compile / warm up
            best = np.inf
            for _ in range(3):
                start = time.perf_counter()
                for _ in range(args.steps):
                    filt.x[...] = x
                    call()
                best = min(best, (time.perf_counter() - start) / args.steps)
            timings.append(best * 1e6)
        print(f"{n:5d}  {timings[0]:12.1f}  {timings[1]:20.1f}  {timings[2]:20.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
