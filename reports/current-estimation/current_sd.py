"""The current estimate's error next to the filter's own 1σ, which the result datasets do not record.

    NAVBENCH_CACHE_DIR=/tmp/nbcache .venv/bin/python reports/current-estimation/current_sd.py \
        benchmarks/current-estimation.toml vdc-l0 vdc-l1 vdc-l2 vdc-l3 [--runs 100]

Reruns each strategy exactly as ``navbench matrix`` does (same scenario, seed and runs, hence the same numbers), with
a hook after every correction that reads the ``current`` block of P every 0.5 s. Prints, per window, the RMS error
of ĉ and the RMS of its 1σ (north / east, m/s) and the normalised squared error (err/σ)² averaged over runs and the
window (1 for a consistent filter).
"""

from __future__ import annotations

import argparse

import numpy as np

from navbench.navigation import NavigationSystem
from navbench.pipeline import get_truth
from navbench.plugins import load_registry
from navbench.rng import RunStreams
from navbench.scenario import load_scenario
from navbench.strategy import resolve_strategy

WINDOWS = [(30, 125), (125, 135), (135, 160), (160, 180), (180, 185), (185, 200)]
EVERY_S = 0.5


def current_error_and_sd(matrix_file: str, strategy_id: str, runs: int | None = None):
    """(time (T,), error (N, T, 2), 1σ (N, T, 2)) of the current estimate, sampled every EVERY_S."""
    registry = load_registry()
    scenario, raw = load_scenario(matrix_file, registry)
    table = raw.get("matrix", {})
    n_runs = runs or table.get("runs", 100)
    strategy = resolve_strategy(strategy_id, registry, raw.get("strategies"))
    truth = get_truth(scenario, registry)
    streams = RunStreams(table.get("seed", 2014), tuple(range(n_runs)), scenario.name)
    system = NavigationSystem(scenario, strategy, truth, streams, registry,
                              output_rate_hz=table.get("output_rate_hz", 10.0))
    vd = next(s for s in system.stateful if "current" in dict(s.extra_states))
    cur = system.layout.slice("current")
    every = int(round(EVERY_S / system.dt))
    times, errs, sds = [], [], []
    correct = vd.correct

    def hooked(dx, ctx):  # after the step's correction: the a-posteriori error and P
        correct(dx, ctx)
        if ctx.k % every == 0:
            times.append(ctx.time_s)
            errs.append(vd.error_against_truth(truth, ctx.k * system.steps_per_update)["current"])
            sds.append(np.sqrt(np.diagonal(system.ekf.P[:, cur, cur], axis1=1, axis2=2)))

    vd.correct = hooked
    system.run()
    return np.array(times), np.stack(errs, axis=1), np.stack(sds, axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("matrix_file")
    parser.add_argument("strategies", nargs="+")
    parser.add_argument("--runs", type=int, default=None)
    args = parser.parse_args()
    head = " | ".join(f"[{a}, {b}) s" for a, b in WINDOWS)
    print(f"| strategy | quantity (n / e) | {head} |")
    print("|---" * (len(WINDOWS) + 2) + "|")
    for strategy_id in args.strategies:
        t, err, sd = current_error_and_sd(args.matrix_file, strategy_id, args.runs)
        rows = {"RMS error (m/s)": [], "RMS 1σ (m/s)": [], "(err/σ)²": []}
        for a, b in WINDOWS:
            w = (t >= a) & (t < b)
            e, s = err[:, w], sd[:, w]
            rows["RMS error (m/s)"].append(np.sqrt(np.mean(e**2, axis=(0, 1))))
            rows["RMS 1σ (m/s)"].append(np.sqrt(np.mean(s**2, axis=(0, 1))))
            rows["(err/σ)²"].append(np.mean((e / s) ** 2, axis=(0, 1)))
        for name, values in rows.items():
            fmt = "{:.2f} / {:.2f}" if name.startswith("(") else "{:.3f} / {:.3f}"
            print(f"| {strategy_id} | {name} | " + " | ".join(fmt.format(*v) for v in values) + " |")


if __name__ == "__main__":
    main()
