"""navbench plugin ``actuators``: measured control inputs f_ctrl for the embedded vehicle model (paper §IV)."""

from navbench import hookimpl
from navbench_actuators.sensor import ActuatorSensor

__all__ = ["ActuatorSensor"]


@hookimpl
def navbench_register(registry):
    """Register the ``actuators`` sensor."""
    registry.add_sensor("actuators", ActuatorSensor)
