"""Composition: a scenario's truth (computed once, cached by content), and one strategy run over a batch of runs.

The truth depends only on the ``[scenario]`` rates and duration and the ``[truth]`` table, so it is keyed by the hash
of exactly those (plus the plant plugin's version): every run and strategy of a scenario shares it, within a process
(memory) and across processes (``$NAVBENCH_CACHE_DIR``, default ``~/.cache/navbench``, one ``.npz`` per key, written
atomically).
"""

from __future__ import annotations

import json
import os
from dataclasses import fields
from pathlib import Path

import numpy as np

from navbench.atomic import write_atomically
from navbench.config import content_hash
from navbench.protocols import Truth
from navbench.rng import RunStreams
from navbench.simulation.navigation import BatchResult, NavigationSystem
from navbench.simulation.scenario import Scenario
from navbench.simulation.strategy import Strategy

_MEMORY: dict[str, Truth] = {}


def cache_dir() -> Path:
    return Path(os.environ.get("NAVBENCH_CACHE_DIR") or Path.home() / ".cache" / "navbench")


def truth_key(scenario: Scenario, registry) -> str:
    plant = registry.get("plant", scenario.data["truth"]["plant"])
    sc = scenario.data["scenario"]
    return content_hash({
        "truth": scenario.data["truth"],
        "duration_s": sc["duration_s"],
        "imu_rate_hz": sc["imu_rate_hz"],
        "plant": [plant.plugin, plant.version],
    })


def _generate(scenario: Scenario, registry) -> Truth:
    from navbench.simulation.truth import Current

    truth_cfg, sc = scenario.data["truth"], scenario.data["scenario"]
    plant_cls = registry.get("plant", truth_cfg["plant"]).obj
    mission = plant_cls.mission_type()(duration_s=sc["duration_s"], **truth_cfg["mission"])
    cur = truth_cfg["current"]
    current = Current(speed_mps=cur["speed_mps"], from_direction_deg=cur["from_deg"],
                      start_s=cur["start_s"], end_s=cur["end_s"]) if cur["speed_mps"] > 0 else Current()
    return plant_cls.fly(mission, current, sc["imu_rate_hz"], truth_cfg["integrator_rate_hz"])


def _save(truth: Truth, path: Path) -> None:
    arrays = {f.name: getattr(truth, f.name) for f in fields(truth) if f.name != "attrs"}
    arrays["attrs_json"] = np.array(json.dumps(truth.attrs, default=str))
    write_atomically(path, lambda tmp: np.savez(tmp, **arrays), suffix=".npz")


def _load(path: Path) -> Truth:
    with np.load(path) as data:
        attrs = json.loads(str(data["attrs_json"])) if "attrs_json" in data.files else {}
        arrays = {name: data[name] for name in data.files if name != "attrs_json"}
    return Truth(**arrays, attrs={**attrs, "cache": str(path)})


def get_truth(scenario: Scenario, registry, use_disk: bool = True) -> Truth:
    """The scenario's truth: from memory, else from the disk cache, else generated (and cached)."""
    key = truth_key(scenario, registry)
    if key in _MEMORY:
        return _MEMORY[key]
    path = cache_dir() / "truth" / f"{key}.npz"
    truth = None
    if use_disk and path.exists():
        try:
            truth = _load(path)
        except (OSError, ValueError, KeyError):
            truth = None  # a damaged cache entry is regenerated, never trusted
    if truth is None:
        truth = _generate(scenario, registry)
        if use_disk:
            try:
                _save(truth, path)
            except OSError:
                pass  # a read-only home is no reason to fail a run
    _MEMORY[key] = truth
    return truth


def run_strategy(
    scenario: Scenario,
    strategy: Strategy,
    registry,
    runs: tuple[int, ...],
    master_seed: int,
    output_rate_hz: float = 10.0,
) -> BatchResult:
    """Run one strategy over the given global run indices as one lockstep batch."""
    truth = get_truth(scenario, registry)
    # Streams are keyed by the scenario *name*, not its content: a sweep over a noise level or a window reuses the
    # same standard-normal draws (common random numbers), so cells differ only by what was swept.
    streams = RunStreams(master_seed, tuple(runs), scenario.name)
    system = NavigationSystem(scenario, strategy, truth, streams, registry, output_rate_hz=output_rate_hz)
    return system.run()
