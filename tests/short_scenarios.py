"""Shared helpers of the navigation-level tests: short variants of the paper scenario, and a failing plugin."""

from __future__ import annotations

import copy
from pathlib import Path

from navbench.config import load_toml
from navbench.plugins import load_registry
from navbench.simulation.scenario import resolve_scenario

PAPER_TOML = Path(__file__).resolve().parent.parent / "benchmarks" / "morgado2014.toml"

#: An 8 s scenario with every paper sensor and two short USBL outages: the harness and CLI tests' matrix base.
TINY_SCENARIO = """
[scenario]
name = "tiny"
duration_s = 8.0
imu_rate_hz = 100.0
filter_rate_hz = 50.0
[truth]
plant = "infante"
[sensors.imu]
[sensors.magnetometer]
[sensors.usbl]
transponder_e_m = [0.0, 200.0, 0.0]
outages_s = [[3.0, 5.0], [6.0, 7.0]]
[sensors.actuators]
"""


def paper_scenario(duration_s: float | None = None, name: str | None = None, **sensor_overrides):
    """The paper's scenario, optionally shortened (outages and current windows clipped to fit)."""
    raw = copy.deepcopy(load_toml(PAPER_TOML))
    raw.pop("matrix", None)
    if duration_s is not None:
        raw["scenario"]["duration_s"] = float(duration_s)
        usbl = raw["sensors"]["usbl"]
        usbl["outages_s"] = [w for w in usbl["outages_s"] if w[1] <= duration_s]
        cur = raw["truth"]["current"]
        if cur["end_s"] > duration_s:
            raw["truth"]["current"] = {"speed_mps": 0.0}
    if name is not None:
        raw["scenario"]["name"] = name
    for path, value in sensor_overrides.items():
        sensor, key = path.split("__")
        raw["sensors"][sensor][key] = value
    registry = load_registry()
    return resolve_scenario(raw, registry), registry


#: A plugin module (write it to a file on sys.path) whose aiding source raises on its first residual, with the
#: strategy ``boom`` that uses it: the failure-isolation tests of ``navbench matrix`` and ``navbench run``.
FAILING_PLUGIN = '''
"""A test plugin whose aiding source raises on its first residual."""
from navbench import hookimpl


class ExplodingAiding:
    """Aiding source that raises (failure-isolation test)."""

    extra_states = ()

    def __init__(self, setup, name="exploding"):
        self.name = name

    def residual(self, ctx):
        raise RuntimeError("the exploding aiding source exploded")


@hookimpl
def navbench_register(registry):
    registry.add("aiding", "exploding", ExplodingAiding)
    registry.add("strategy", "boom", {"description": "fails", "aiding": [{"id": "usbl_tight"}, {"id": "exploding"}]})
'''
