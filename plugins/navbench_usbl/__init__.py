"""navbench plugin ``usbl``: the inverted ultrashort-baseline array (paper §III-A, §V-A, eq. 8)."""

from navbench import hookimpl
from navbench_usbl.aiding import UsblTightAiding
from navbench_usbl.sensor import UsblSensor

__all__ = ["UsblSensor", "UsblTightAiding"]


@hookimpl
def navbench_register(registry):
    """Register the ``usbl`` sensor and the ``usbl_tight`` aiding source."""
    registry.add("sensor", "usbl", UsblSensor)
    registry.add("aiding", "usbl_tight", UsblTightAiding)
