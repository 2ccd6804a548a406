"""``navbench matrix FILE``: every cell of a matrix file over N Monte Carlo runs, into a resumable result store."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "matrix", help="run a benchmark matrix (strategies x sweeps x runs) into a resumable result store",
        description="Run every cell of a matrix file (its [matrix] table: strategies, runs, seed, sweeps) in work "
                    "units of chunk_runs runs, on local processes or a Dask cluster, into a result store "
                    "(manifest.json, cells/<cell>.nc, runs.parquet). Rerunning resumes: complete cells and chunks "
                    "whose configuration is unchanged are reused and new cells or runs are added; results of "
                    "another configuration are replaced only with --overwrite.",
    )
    parser.add_argument("file", help="matrix TOML file (a scenario with a [matrix] table)")
    parser.add_argument("--runs", type=int, default=None, help="runs per cell (default: matrix.runs)")
    parser.add_argument("--seed", type=int, default=None, help="master seed (default: matrix.seed)")
    parser.add_argument("--chunk-runs", type=int, default=None,
                        help="runs per work unit (default: matrix.chunk_runs, whose default \"auto\" sizes the "
                             "units for the cells and workers, or keeps the unit size of the store being resumed)")
    parser.add_argument("--out", default=None, help="result store directory (default: results/<file stem>)")
    parser.add_argument("--executor", choices=("local", "dask"), default=None,
                        help="local processes (default) or a dask.distributed cluster")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="dask scheduler address (with --executor dask; default: a LocalCluster)")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: all cores; 1 runs in this process)")
    parser.add_argument("--no-resume", action="store_true", help="delete the store's previous results first")
    parser.add_argument("--overwrite", action="store_true",
                        help="allow replacing results of another configuration in --out (refused otherwise: "
                             "another scenario, seed or strategy setting, or fewer runs, would delete them)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    return parser


def run(args: argparse.Namespace) -> int:
    import os
    import sys
    from pathlib import Path

    from navbench.commands import load_registry
    from navbench.study.executors import Progress, make_executor, run_matrix
    from navbench.study.matrix import available_memory_bytes, check_unit_memory, load_matrix
    from navbench.study.store import ResultStore

    # Everything is validated before the store is touched: a bad file writes nothing.
    registry = load_registry(args)
    out = Path(args.out) if args.out else Path("results") / Path(args.file).stem
    # "auto" units are sized for the workers (with a remote scheduler, --workers says how many it has); a resumed
    # store keeps its unit size, so that no computed unit is discarded for another chunking.
    previous = None if args.no_resume else ResultStore.recorded_chunk_runs(out)
    workers = args.workers or os.cpu_count() or 1
    plan = load_matrix(args.file, registry, runs=args.runs, seed=args.seed, chunk_runs=args.chunk_runs,
                       plugin_modules=tuple(getattr(args, "plugin_modules", None) or ()),
                       workers=workers, previous_chunk_runs=previous)
    kind = args.executor or ("dask" if args.scheduler else "local")
    if kind == "local":  # a Dask cluster's memory is its own; locally, units that cannot fit are refused up front
        check_unit_memory(plan, workers, available_memory_bytes())
    executor = make_executor(kind, workers=args.workers, scheduler=args.scheduler, registry=registry)
    store = ResultStore.open(out, plan, registry, resume=not args.no_resume, overwrite=args.overwrite,
                             session={"argv": sys.argv[1:], "executor": executor.name})

    def progress(*counts):
        return Progress(*counts, mode="none" if args.quiet else None)

    outcome = run_matrix(plan, store, executor, registry, progress_factory=progress)

    table = store.runs_table()
    n_units = len(plan.chunks())
    print(f"matrix {plan.scenario.name}: {len(plan.cells)} cells x {plan.runs} runs "
          f"({n_units} unit(s) of <= {plan.chunk_runs} runs per cell) -> {out}")
    width = max(len(c.id) for c in plan.cells)
    for cell in plan.cells:
        if cell.id in outcome.failed:
            print(f"  FAILED   {cell.id:<{width}}  {outcome.failed[cell.id]}")
            continue
        rows = table[table["cell"] == cell.id]
        if rows.empty:
            print(f"  pending  {cell.id:<{width}}")
            continue
        how = "reused" if cell.id in outcome.reused else f"{store.manifest['cells'][cell.id]['compute_s']:.1f} s"
        kept = rows[~rows["diverged"].astype(bool)]  # a diverged run has no meaningful RMS (the report's rule too)
        pos, yaw = ((f"{kept[c].mean():{w}.3f}" if len(kept) else f"{'–':>{w}}")
                    for c, w in (("pos_rms_m", 8), ("yaw_rms_deg", 7)))
        print(f"  complete {cell.id:<{width}}  pos RMS {pos} m  yaw RMS {yaw} deg  "
              f"diverged {int(rows['diverged'].sum()):3d}  lost {_count(rows, 'lost'):3d}  ({how})")
    print(f"computed {outcome.units_computed} unit(s) ({outcome.runs_computed} runs) in {outcome.wall_s:.1f} s "
          f"with {store.manifest['sessions'][-1].get('executor', executor.name)} executor "
          f"({store.manifest['sessions'][-1].get('workers', '?')} worker(s)); reused {len(outcome.reused)} cell(s)")
    if outcome.failed:
        print(f"{len(outcome.failed)} of {len(plan.cells)} cell(s) FAILED; the others are complete. Rerun the same "
              "command to retry the failed cells (complete ones are kept).")
        return 1
    print(f"wrote {out / 'manifest.json'}, {out / 'runs.parquet'} and {len(plan.cells)} cell dataset(s) in "
          f"{out / 'cells'}")
    return 0


def _count(rows, column: str) -> int:
    """True values of a boolean ``runs.parquet`` column (0 when a reused older cell lacks it)."""
    return int(rows[column].fillna(False).astype(bool).sum()) if column in rows else 0
