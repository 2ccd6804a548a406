"""navbench plugin ``depth`` (worked example): a pressure depth gauge, its down-position aiding (with or
without a bias state) and the strategies of ``strategies.toml``.

Registered through the entry point ``depth = "navbench_depth"`` of group ``navbench`` (see ``pyproject.toml``).
"""

import tomllib
from importlib.resources import files

from navbench import hookimpl

from navbench_depth.aiding import DepthAiding, DepthBiasAiding
from navbench_depth.sensor import DepthSensor

__version__ = "0.1.0"
__all__ = ["DepthAiding", "DepthBiasAiding", "DepthSensor"]


@hookimpl
def navbench_register(registry):
    """Register the ``depth`` sensor, the ``depth`` and ``depth_bias`` aiding sources and the strategies of
    ``strategies.toml``."""
    registry.add("sensor", "depth", DepthSensor)
    registry.add("aiding", "depth", DepthAiding)
    registry.add("aiding", "depth_bias", DepthBiasAiding)
    # Strategies are data: first-party sources (usbl_tight, magnetometer, vehicle_dynamics) plus ours, by id.
    strategies = tomllib.loads(files(__name__).joinpath("strategies.toml").read_text(encoding="utf-8"))
    for strategy_id, data in strategies.items():
        registry.add("strategy", strategy_id, data, description=data["description"])
