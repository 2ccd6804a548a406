"""Reproducible per-run random streams.

Run ``i`` of a cell draws each named stream from a generator seeded only by (master seed, scenario key, run index,
stream name) through :class:`numpy.random.SeedSequence` — never by batch size, worker count or executor — so
splitting 300 runs over 1, 2 or 50 workers gives the same numbers, and two strategies of one scenario see the same
noise draws.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np


def _key_words(text: str) -> tuple[int, int]:
    """Two 32-bit words from a string (stable across processes and Python versions, unlike ``hash``)."""
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return int.from_bytes(digest[:4], "little"), int.from_bytes(digest[4:8], "little")


def run_generator(master_seed: int, run_index: int, stream: str, scenario_key: str = "") -> np.random.Generator:
    """The generator of one run's named stream."""
    if master_seed < 0 or run_index < 0:
        raise ValueError(f"master_seed and run_index must be >= 0, got {master_seed}, {run_index}")
    spawn_key = (*_key_words(scenario_key), int(run_index), *_key_words(stream))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(master_seed), spawn_key=spawn_key)))


@dataclass(frozen=True)
class RunStreams:
    """The random streams of a batch of runs: ``runs`` are global run indices within the cell (not positions)."""

    master_seed: int
    runs: tuple[int, ...]
    scenario_key: str = ""

    @property
    def n_runs(self) -> int:
        return len(self.runs)

    def generators(self, stream: str) -> list[np.random.Generator]:
        """One generator per run of the batch, in batch order."""
        return [run_generator(self.master_seed, run, stream, self.scenario_key) for run in self.runs]

    def normal(self, stream: str, shape: tuple[int, ...]) -> np.ndarray:
        """Standard normal draws ``(N, *shape)``: run ``i`` gets the same numbers whatever batch it is in."""
        out = np.empty((self.n_runs, *shape))
        for pos, gen in enumerate(self.generators(stream)):
            gen.standard_normal(shape, out=out[pos])  # in place: the same draws, no temporary and copy per run
        return out

    def subset(self, positions) -> RunStreams:
        return RunStreams(self.master_seed, tuple(self.runs[p] for p in positions), self.scenario_key)
