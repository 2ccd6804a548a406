"""navbench plugin ``depth`` (worked example): a pressure depth gauge, its down-position aiding (with or
without a bias state) and the strategies of ``strategies.toml``.

Registered through the entry point ``depth = "navbench_depth"`` of group ``navbench`` (see ``pyproject.toml``).
"""

from navbench import hookimpl

from navbench_depth.aiding import DepthAiding, DepthBiasAiding
from navbench_depth.sensor import DepthSensor

__version__ = "0.1.0"
__all__ = ["DepthAiding", "DepthBiasAiding", "DepthSensor"]


@hookimpl
def navbench_register(registry):
    """Register the ``depth`` sensor, the ``depth`` and ``depth_bias`` aiding sources and the strategies of
    ``strategies.toml``."""
    registry.add_sensor("depth", DepthSensor)
    registry.add_aiding("depth", DepthAiding)
    registry.add_aiding("depth_bias", DepthBiasAiding)
    registry.add_strategies(__name__)  # strategies.toml: the strategies, as data
