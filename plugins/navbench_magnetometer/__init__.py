"""navbench plugin ``magnetometer``: the triaxial magnetometer sensor and its vector aiding (paper §III-B)."""

from navbench import hookimpl
from navbench_magnetometer.aiding import MagnetometerAiding
from navbench_magnetometer.sensor import MagnetometerSensor

__all__ = ["MagnetometerAiding", "MagnetometerSensor"]


@hookimpl
def navbench_register(registry):
    """Register the ``magnetometer`` sensor and the ``magnetometer`` aiding source."""
    registry.add_sensor("magnetometer", MagnetometerSensor)
    registry.add_aiding("magnetometer", MagnetometerAiding)
