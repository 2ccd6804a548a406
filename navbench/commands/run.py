"""``navbench run FILE --strategy ID --runs N [--seed S] --out DIR``: one strategy of a scenario, as a one-cell store.

The run is a one-cell matrix (the strategy on the file's scenario, no sweeps) computed by the machinery of
``navbench matrix`` — :func:`navbench.study.matrix.resolve_matrix`, :func:`navbench.study.executors.run_matrix` and
:class:`navbench.study.store.ResultStore` — so ``DIR`` is a result store (``manifest.json`` with checksums,
``cells/<strategy>.nc``, ``runs.parquet``) that ``navbench report DIR`` and ``open_cell(DIR, ID)``
read, and its numbers are those of ``navbench matrix`` for the same strategy, seed and runs.
"""

from __future__ import annotations

import argparse

from navbench.commands import load_registry
from navbench.errors import EXIT_BUG, NavbenchError


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "run", help="run one strategy of a scenario file over N Monte Carlo runs into a one-cell result store",
        description="Run one strategy over N Monte Carlo runs of a scenario and write a one-cell result store "
                    "(manifest.json, cells/<strategy>.nc, runs.parquet: the layout of 'navbench matrix', read by "
                    "'navbench report'). The cell id is the strategy id; settle_s and chunk_runs come from the "
                    "file's [matrix] table when it has them.",
    )
    parser.add_argument("file", help="scenario (or matrix) TOML file")
    parser.add_argument("--strategy", required=True, help="strategy id (see 'navbench plugins --kind strategy')")
    parser.add_argument("--runs", type=int, default=10, help="number of Monte Carlo runs (default 10)")
    parser.add_argument("--seed", type=int, default=None, help="master seed (default: the file's matrix.seed or 0)")
    parser.add_argument("--out", required=True, help="result store directory (created; new or empty)")
    parser.add_argument("--output-rate", type=float, default=10.0,
                        help="recorded output rate, Hz; must divide the filter rate (default 10)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a result store already in --out, all of its cells (refused otherwise)")
    return parser


def run(args: argparse.Namespace) -> int:
    import shlex
    from collections.abc import Mapping
    from pathlib import Path

    from navbench.config import check_value
    from navbench.errors import ConfigError
    from navbench.simulation.navigation import record_every
    from navbench.simulation.scenario import load_scenario
    from navbench.simulation.strategy import resolve_strategy
    from navbench.study.executors import Progress, make_executor, run_matrix
    from navbench.study.matrix import MATRIX_FIELDS, available_memory_bytes, check_unit_memory, resolve_matrix
    from navbench.study.store import MANIFEST, ResultStore

    # Everything is validated before --out is touched: bad input writes nothing.
    if args.runs < 1:
        raise ConfigError(f"--runs = {args.runs}: must be >= 1")
    if args.output_rate <= 0:
        raise ConfigError(f"--output-rate = {args.output_rate}: must be > 0")
    registry = load_registry(args)
    scenario, raw = load_scenario(args.file, registry)
    file_matrix = raw.get("matrix", {})
    if not isinstance(file_matrix, Mapping):
        raise ConfigError(f"matrix = {file_matrix!r}: expected a [matrix] table")
    strategy = resolve_strategy(args.strategy, registry, raw.get("strategies"))
    seed = args.seed if args.seed is not None else check_value("matrix.seed", file_matrix.get("seed", 0),
                                                               MATRIX_FIELDS["seed"])
    if seed < 0:
        raise ConfigError(f"--seed = {seed}: must be >= 0")
    record_every(scenario.data["scenario"]["filter_rate_hz"], args.output_rate, "--output-rate")
    # The metrics average over t >= settle_s, the file's matrix.settle_s as in 'navbench matrix' (default 30 s).
    settle_s = check_value("matrix.settle_s", file_matrix.get("settle_s", 30.0), MATRIX_FIELDS["settle_s"])
    if not 0.0 <= settle_s < scenario.duration_s:
        raise ConfigError(f"matrix.settle_s = {settle_s!r}: must be >= 0 and < scenario.duration_s "
                          f"({scenario.duration_s:g} s), or the metrics have no sample to average")
    chunk_runs = check_value("matrix.chunk_runs", file_matrix.get("chunk_runs", MATRIX_FIELDS["chunk_runs"].default),
                             MATRIX_FIELDS["chunk_runs"])

    # The one-cell matrix: this strategy on the file's scenario, no sweeps; the file's own [matrix] is not used
    # beyond seed, settle_s and chunk_runs (its strategies and sweeps are 'navbench matrix''s business).
    one_cell = {k: v for k, v in raw.items() if k != "matrix"}
    one_cell["matrix"] = {"strategies": [args.strategy], "runs": args.runs, "seed": seed,
                          "output_rate_hz": float(args.output_rate), "chunk_runs": chunk_runs, "settle_s": settle_s}
    plugin_modules = tuple(getattr(args, "plugin_modules", None) or ())
    plan = resolve_matrix(one_cell, registry, scenario.source or str(args.file), runs=args.runs, seed=seed,
                          plugin_modules=plugin_modules, workers=1)  # one process: "auto" is one unit (memory allowing)
    (cell,) = plan.cells  # its id is the strategy id (matrix.safe_id of it)
    check_unit_memory(plan, 1, available_memory_bytes())

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    if (out / MANIFEST).exists() and not args.overwrite:
        raise ConfigError(f"--out {out}: holds an earlier result store ({_cells_of(out) or MANIFEST}); add "
                          "--overwrite to replace it, or choose another --out")
    # What reproduces this store (recorded as the session's command; also the recompute hint of a damaged file).
    command = [a for m in plugin_modules for a in ("-p", m)] + [
        "run", str(args.file), "--strategy", args.strategy, "--runs", str(args.runs), "--seed", str(seed),
        "--output-rate", repr(args.output_rate), "--out", str(out)]
    executor = make_executor("local", workers=1, registry=registry)  # in this process, as before the store
    # --overwrite: the earlier store's files are deleted (resume=False), the new one is written from scratch.
    store = ResultStore.open(out, plan, registry, resume=not args.overwrite, overwrite=args.overwrite,
                             session={"argv": command + (["--overwrite"] if args.overwrite else []),
                                      "executor": executor.name})
    store.manifest["recompute"] = "navbench " + shlex.join(command + ["--overwrite"])
    store.write_manifest()
    outcome = run_matrix(plan, store, executor, registry, progress_factory=lambda *c: Progress(*c, mode="none"))
    if cell.id in outcome.failed:
        raise _CellFailed(f"{outcome.failed[cell.id]} (the traceback is in {out / MANIFEST}, "
                          f"cells.{cell.id}.traceback)")

    table = store.runs_table()
    n_div = int(table["diverged"].astype(bool).sum())
    n_lost = int(table["lost"].astype(bool).sum()) if "lost" in table else 0
    print(f"{strategy.id}: {args.runs} runs in {outcome.wall_s:.1f} s; position RMS (t >= {settle_s:g} s) mean "
          f"{table['pos_rms_m'].mean():.3f} m; yaw RMS {table['yaw_rms_deg'].mean():.3f} deg; diverged {n_div}; "
          f"lost {n_lost}")
    print(f"wrote result store {out} (cell {cell.id!r}): {out / MANIFEST}, {out / 'runs.parquet'} and "
          f"{store.cell_path(cell.id)}")
    return 0


class _CellFailed(NavbenchError):
    """The strategy raised inside its runs: a bug (exit code 1), in navbench or in the plugin the message names."""

    exit_code = EXIT_BUG


def _cells_of(out) -> str:
    """``cells: a, b`` of the store in ``out`` for the refusal message ('' when its manifest cannot be read)."""
    from navbench.study.store import read_manifest

    try:
        cells = read_manifest(out).get("cells") or {}
    except (NavbenchError, OSError):
        return ""
    return f"cells: {', '.join(map(str, cells))}" if isinstance(cells, dict) and cells else ""
