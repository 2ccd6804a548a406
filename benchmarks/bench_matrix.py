"""Benchmark of ``navbench matrix`` on the paper's matrix: wall time, peak memory, a profile of one work unit.

Full scale (issue 5's target: <= 60 s and <= 4 GB on 2 cores)::

    .venv/bin/python benchmarks/bench_matrix.py                      # 4 strategies x 300 runs x 200 s

Scaled down (what benchmarks/matrix.md records, with extrapolated figures labelled as such)::

    .venv/bin/python benchmarks/bench_matrix.py --runs 25 --duration 20 --profile

``--duration`` below 200 s scales every time window of the scenario (USBL outages, the current) by duration/200 so
the mission keeps its structure. Peak memory is ``ru_maxrss`` of this process and of the largest worker process
(``RUSAGE_CHILDREN`` reports the largest single child), so the peak of the whole command is at most
``self + workers x largest child``. Not a timed test: run it by hand, on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import platform
import pstats
import resource
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "benchmarks" / "morgado2014.toml"


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def dump_toml(data: dict, prefix: str = "") -> str:
    """A minimal TOML writer for the paper file's tables (scalars, lists, nested tables)."""
    lines, tables = [], []
    for key, value in data.items():
        (tables if isinstance(value, dict) else lines).append((key, value))
    out = [f"[{prefix}]"] if prefix and (lines or not tables) else []
    out += [f"{k} = {toml_value(v)}" for k, v in lines]
    for key, value in tables:
        out.append(dump_toml(value, f"{prefix}.{key}" if prefix else key))
    return "\n".join(out) + "\n"


def scaled_matrix(duration_s: float) -> str:
    raw = tomllib.loads(PAPER.read_text())
    scale = duration_s / raw["scenario"]["duration_s"]
    raw["scenario"]["duration_s"] = duration_s
    usbl = raw["sensors"]["usbl"]
    usbl["outages_s"] = [[round(a * scale, 2), round(b * scale, 2)] for a, b in usbl["outages_s"]]
    current = raw["truth"]["current"]
    current["start_s"], current["end_s"] = round(current["start_s"] * scale, 2), round(current["end_s"] * scale, 2)
    raw["matrix"]["settle_s"] = min(30.0, 0.15 * duration_s)
    return dump_toml(raw)


def profile_one_unit(matrix_path: Path, strategy: str, runs: int) -> str:
    """cProfile of one work unit (``runs`` runs of ``strategy``) in this process, top functions by own time."""
    from navbench.plugins import load_registry
    from navbench.simulation.pipeline import get_truth
    from navbench.study.executors import compute_unit
    from navbench.study.matrix import load_matrix

    registry = load_registry()
    plan = load_matrix(matrix_path, registry)
    cell = plan.cell(strategy)
    get_truth(cell.scenario, registry)  # the truth is cached before the units run; not part of a unit
    unit = plan.unit(cell, tuple(range(runs)))
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    result = compute_unit(unit, registry)
    profiler.disable()
    wall = time.perf_counter() - start
    assert result.error is None, result.error
    text = io.StringIO()
    stats = pstats.Stats(profiler, stream=text)
    stats.sort_stats("tottime").print_stats(18)
    return f"one unit: {strategy}, {runs} runs, {wall:.2f} s wall under cProfile\n" + text.getvalue()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=300)
    parser.add_argument("--duration", type=float, default=200.0, help="scenario duration, s (default 200)")
    parser.add_argument("--workers", type=int, default=None, help="default: all cores")
    parser.add_argument("--chunk-runs", type=int, default=None)
    parser.add_argument("--out", default=None, help="result store (default: a temporary directory)")
    parser.add_argument("--profile", action="store_true", help="also profile one unit of vd-l1")
    args = parser.parse_args(argv)

    from navbench import __version__
    from navbench.cli import main as navbench

    tmp = Path(tempfile.mkdtemp(prefix="bench-matrix-"))
    matrix = tmp / "matrix.toml"
    matrix.write_text(scaled_matrix(args.duration))
    out = Path(args.out) if args.out else tmp / "store"
    os.environ.setdefault("NAVBENCH_CACHE_DIR", str(tmp / "cache"))
    command = ["matrix", str(matrix), "--runs", str(args.runs), "--out", str(out), "--no-resume", "--quiet"]
    if args.workers:
        command += ["--workers", str(args.workers)]
    if args.chunk_runs:
        command += ["--chunk-runs", str(args.chunk_runs)]

    start = time.perf_counter()
    code = navbench(command)
    wall = time.perf_counter() - start
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    workers = args.workers or os.cpu_count()
    print(f"\nnavbench {__version__}, Python {platform.python_version()}, {platform.machine()}, "
          f"{os.cpu_count()} cores, {platform.platform()}")
    print(f"command: navbench {' '.join(command)}  (exit {code})")
    print(f"scale: 4 strategies x {args.runs} runs x {args.duration:g} s; workers {workers}")
    print(f"wall time: {wall:.1f} s")
    print(f"peak RSS: driver {self_mb:.0f} MB, largest worker {child_mb:.0f} MB "
          f"(whole command <= {self_mb + workers * child_mb:.0f} MB)")
    from navbench.study.store import read_manifest

    manifest = read_manifest(out)
    cells, chunk = manifest["cells"], manifest["chunk_runs"]
    # The cost of a unit is (filter steps) x (per-step cost of a batch of chunk_runs runs): per-step Python overhead
    # does not shrink with fewer runs, so extrapolate by units of the same size and by duration, not by runs.
    units_here, units_full = -(-args.runs // chunk), -(-300 // chunk)
    factor = (units_full / units_here) * (200.0 / args.duration)
    total = 0.0
    for cell_id, entry in cells.items():
        total += entry["compute_s"]
        print(f"  {cell_id:8s} compute {entry['compute_s']:7.1f} s in {units_here} unit(s) of <= {chunk} runs;"
              f"  EXTRAPOLATED to 300 runs x 200 s: {entry['compute_s'] * factor:7.0f} s of one core")
    print(f"EXTRAPOLATED full matrix ({units_full} units of {chunk} runs per strategy, {workers} workers): "
          f"~{total * factor / workers:.0f} s wall")
    if args.profile:
        print()
        print(profile_one_unit(matrix, "vd-l1", min(args.runs, chunk)))
    return code


if __name__ == "__main__":
    sys.exit(main())
