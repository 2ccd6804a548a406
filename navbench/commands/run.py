"""``navbench run FILE --strategy ID --runs N [--seed S] --out DIR``: one strategy of a scenario, one batch."""

from __future__ import annotations

import argparse

from navbench.commands import load_registry


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "run", help="run one strategy of a scenario file over N Monte Carlo runs",
        description="Run one strategy over N Monte Carlo runs of a scenario and write its dataset and run table.",
    )
    parser.add_argument("file", help="scenario (or matrix) TOML file")
    parser.add_argument("--strategy", required=True, help="strategy id (see 'navbench plugins --kind strategy')")
    parser.add_argument("--runs", type=int, default=10, help="number of Monte Carlo runs (default 10)")
    parser.add_argument("--seed", type=int, default=None, help="master seed (default: the file's matrix.seed or 0)")
    parser.add_argument("--out", required=True, help="output directory (created)")
    parser.add_argument("--output-rate", type=float, default=10.0,
                        help="recorded output rate, Hz; must divide the filter rate (default 10)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an earlier output of the same strategy in --out (refused otherwise)")
    return parser


def run(args: argparse.Namespace) -> int:
    import json
    import time
    from pathlib import Path

    from navbench.errors import ConfigError
    from navbench.metrics import run_summary, scenario_windows
    from navbench.navigation import record_every
    from navbench.pipeline import run_strategy
    from navbench.results import batch_to_dataset, write_atomic
    from navbench.scenario import load_scenario
    from navbench.strategy import resolve_strategy

    if args.runs < 1:
        raise ConfigError(f"--runs = {args.runs}: must be >= 1")
    if args.output_rate <= 0:
        raise ConfigError(f"--output-rate = {args.output_rate}: must be > 0")
    registry = load_registry(args)
    scenario, raw = load_scenario(args.file, registry)
    strategy = resolve_strategy(args.strategy, registry, raw.get("strategies"))
    seed = args.seed if args.seed is not None else int(raw.get("matrix", {}).get("seed", 0))
    if seed < 0:
        raise ConfigError(f"--seed = {seed}: must be >= 0")
    record_every(scenario.data["scenario"]["filter_rate_hz"], args.output_rate, "--output-rate")
    # The metrics average over t >= settle_s, the file's matrix.settle_s as in 'navbench matrix' (default 30 s).
    settle_s = float(raw.get("matrix", {}).get("settle_s", 30.0))
    if not 0.0 <= settle_s < scenario.duration_s:
        raise ConfigError(f"matrix.settle_s = {settle_s!r}: must be >= 0 and < scenario.duration_s "
                          f"({scenario.duration_s:g} s), or the metrics have no sample to average")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    earlier = [p for p in (out / f"{strategy.id}.nc", out / f"{strategy.id}.runs.csv") if p.exists()]
    if earlier and not args.overwrite:
        raise ConfigError(f"--out {out}: holds an earlier output of {strategy.id!r} ({earlier[0].name}); add "
                          "--overwrite to replace it, or choose another --out")

    start = time.perf_counter()
    result = run_strategy(scenario, strategy, registry, tuple(range(args.runs)), seed, args.output_rate)
    wall_s = time.perf_counter() - start
    ds = batch_to_dataset(result, {"scenario": scenario.name, "scenario_key": scenario.key, "seed": seed,
                                   "strategy_config": json.dumps(strategy.to_dict())})
    write_atomic(ds, out / f"{strategy.id}.nc")
    outages = scenario.data["sensors"].get("usbl", {}).get("outages_s", [])
    table = run_summary(ds, outages, settle_s, windows=scenario_windows(scenario.data, settle_s))
    table.insert(0, "strategy", strategy.id)
    tmp = out / f".{strategy.id}.runs.csv.tmp"
    table.to_csv(tmp, index=False)
    tmp.replace(out / f"{strategy.id}.runs.csv")
    n_div, n_lost = int(table["diverged"].sum()), int(table["lost"].sum())
    print(f"{strategy.id}: {args.runs} runs in {wall_s:.1f} s; position RMS (t >= {settle_s:g} s) mean "
          f"{table['pos_rms_m'].mean():.3f} m; yaw RMS {table['yaw_rms_deg'].mean():.3f} deg; diverged {n_div}; "
          f"lost {n_lost}")
    print(f"wrote {out / (strategy.id + '.nc')} and {out / (strategy.id + '.runs.csv')}")
    return 0
