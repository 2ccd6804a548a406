"""What the one-change experiments on the paper's baseline share (``sigma_update_sources.py``, ``iekf_parts.py``):
their command line, the paper's scenario cut short on the matrix's draws, and the figures each configuration prints
(ANEES/dof over 30–50 s, the unaided filter's transient, and the attitude RMS after 30 s)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def arguments(doc: str, argv, runs: int) -> argparse.Namespace:
    """``--runs`` (default ``runs``) and ``--duration`` (default 60 s) of an experiment whose docstring is ``doc``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--runs", type=int, default=runs)
    parser.add_argument("--duration", type=float, default=60.0)
    return parser.parse_args(argv)


def baseline(args: argparse.Namespace):
    """``(scenario, registry, strategy)``: the paper's scenario cut to ``args.duration`` s under its own name (the
    matrix's noise draws) and the ``unaided`` strategy; prints the header."""
    from short_scenarios import paper_scenario

    from navbench.simulation.strategy import resolve_strategy

    scenario, registry = paper_scenario(duration_s=args.duration, name="morgado2014")
    print(f"unaided, {args.runs} runs x {args.duration:g} s of the paper's scenario, seed 2014")
    return scenario, registry, resolve_strategy("unaided", registry)


def run_and_print(label: str, scenario, registry, strategy, estimator: dict, runs: int) -> None:
    """Run ``strategy`` under ``estimator`` on runs 0 … runs − 1 (seed 2014) and print its figures."""
    from navbench.simulation.pipeline import run_strategy
    from navbench.simulation.strategy import strategy_from_mapping

    named = strategy_from_mapping("x", {**strategy.to_dict(), "estimator": estimator}, registry)
    result = run_strategy(scenario, named, registry, tuple(range(runs)), master_seed=2014)
    t, ok = result.time_s, ~result.diverged
    window = (t >= 30) & (t <= 50)
    anees = np.nanmean(result.arrays["nees"][ok][:, window].astype(float)) / result.nees_dof
    att = np.degrees(np.sqrt(np.nanmean(result.arrays["att_err"][ok][:, t >= 30].astype(float) ** 2)))
    print(f"  {label:<50} ANEES/dof 30–50 s {anees:6.3f}   attitude RMS {att:.4f} deg   diverged {(~ok).sum()}")
