"""What a call costs inside the navigation loop, against the same call repeated on its own.

Run::

    .venv/bin/python benchmarks/call_costs.py                          # vd-l1, one run, 20 s of the paper's scenario
    .venv/bin/python benchmarks/call_costs.py --strategy unaided --runs 10

First the untimed step: the least of 3 runs with Python's garbage collector and of 3 without (``gc.disable()``),
whether collections are part of the fixed cost. Then one ``NavigationSystem.run()`` of ``--strategy`` at ``--runs``
runs (the scenario shortened as ``bench_cost.py`` shortens it) with ``perf_counter`` timers around each call listed
below, in place: the mean µs per call over the run; and each call again, on its own, with the arguments of its last
call in the loop: ``timeit``, the least of 5 repeats of 2000 calls. The ratio says how much more a call costs when
the ~300 other calls of a filter step ran between two of its calls (their code and data push its own out of the
caches): why a step's fixed cost is more than the sum of its calls timed alone, and why trimming one call saves
more in the loop than alone.

The calls: the record's ``NavigationSystem._true_error`` (the INS's and the stateful sources' errors against the
truth), the estimator's ``variances`` and ``nees``, each source's ``residual`` and ``diagnostics``. They only read
state, so repeating one alone changes nothing, with one exception, marked in the table: ``variances`` copies P out
of the kernels' runs-last layout after a kernel has written it, in the loop; alone, after the first call, it finds P
already copied. A call that returned None at some steps (a source without a sample then) gets no "alone" figure:
its loop mean is mostly the early return. Everything runs once without timers first (numba compiles or loads its
kernels), on one core (``OPENBLAS_NUM_THREADS=1``). The header names the machine: compare only figures of one run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_cost  # noqa: E402


def timed_run(system, calls: list[tuple[object, str, str]]) -> dict[str, list]:
    """Run ``system`` with timers around ``calls`` ``(object, method name, label)``: ``{label: [seconds, calls,
    (args, kwargs) of the last call, calls that returned None]}``. The timers are instance attributes, removed
    afterwards."""
    spent: dict[str, list] = {}
    for obj, name, label in calls:
        fn = getattr(obj, name)

        def wrapper(*args, _fn=fn, _label=label, **kwargs):
            t0 = time.perf_counter()
            out = _fn(*args, **kwargs)
            seconds = time.perf_counter() - t0
            entry = spent.setdefault(_label, [0.0, 0, None, 0])
            entry[0] += seconds
            entry[1] += 1
            entry[2] = (args, kwargs)
            entry[3] += out is None
            return out
        setattr(obj, name, wrapper)
    try:
        system.run()
    finally:
        for obj, name, _ in calls:
            delattr(obj, name)
    return {label: tuple(entry) for label, entry in spent.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--strategy", default="vd-l1", help="strategy id (default vd-l1)")
    parser.add_argument("--runs", type=int, default=1, help="runs stepped together (default 1)")
    parser.add_argument("--duration", type=float, default=20.0, help="scenario duration, s (default 20)")
    parser.add_argument("--seed", type=int, default=2014, help="master seed of the runs' noise (default 2014)")
    args = parser.parse_args(argv)

    print("\n".join(bench_cost.machine()))
    bench = bench_cost.Bench("morgado2014", args.duration, args.seed)
    bench.system(args.strategy, args.runs).run()  # compile or load the kernels
    # Untimed, with and without Python's garbage collector (the least of 3 each): whether collections are a part
    # of the step's fixed cost.
    step_ms = {"on": [], "off": []}
    for _ in range(3):
        for state in ("on", "off"):
            system = bench.system(args.strategy, args.runs)
            gc.collect()
            if state == "off":
                gc.disable()
            t0 = time.thread_time()
            try:
                system.run()
            finally:
                gc.enable()
            step_ms[state].append(1e3 * (time.thread_time() - t0) / system.n_steps)
    print(f"untimed step, least of 3: {min(step_ms['on']):.3f} ms with the garbage collector, "
          f"{min(step_ms['off']):.3f} ms without")
    system = bench.system(args.strategy, args.runs)
    estimator = system.estimator
    calls = [(system, "_true_error", "record: _true_error"), (estimator, "variances", "record: variances (*)"),
             (estimator, "nees", "record: nees")]
    for src in system.sources:
        calls += [(src, "residual", f"{src.name} residual"), (src, "diagnostics", f"{src.name} diagnostics")]
    in_loop = timed_run(system, calls)

    print(f"\n### {args.strategy}, N = {args.runs}, {system.n_steps} filter steps: µs per call")
    print(f"  {'call':36s} {'calls/step':>10s} {'in the loop':>12s} {'alone':>8s} {'ratio':>6s}")
    for obj, name, label in calls:
        if label not in in_loop:
            continue
        seconds, n_calls, (call_args, call_kwargs), n_none = in_loop[label]
        if n_none:  # (a source without a sample at most steps: its mean is mostly the early return)
            print(f"  {label:36s} {n_calls / system.n_steps:10.2f} {1e6 * seconds / n_calls:12.1f} "
                  f"{'-':>8s} {'-':>6s}  (None at {n_none} of its calls: not comparable)")
            continue
        fn = getattr(obj, name)
        alone = min(timeit.repeat(lambda fn=fn, a=call_args, k=call_kwargs: fn(*a, **k), number=2000,
                                  repeat=5)) / 2000
        loop_us, alone_us = 1e6 * seconds / n_calls, 1e6 * alone
        print(f"  {label:36s} {n_calls / system.n_steps:10.2f} {loop_us:12.1f} {alone_us:8.1f} "
              f"{loop_us / alone_us:6.1f}")
    print("  (*) in the loop it copies P out of the kernels' layout; alone P is already copied")
    return 0


if __name__ == "__main__":
    sys.exit(main())
