"""navbench plugin ``usbl``: the inverted ultrashort-baseline array (paper §III-A, §V-A, eq. 8), its tightly- and
loosely-coupled aiding sources, and the loosely-coupled strategies."""

from navbench import hookimpl
from navbench_usbl.aiding import UsblTightAiding
from navbench_usbl.loose import UsblLooseAiding
from navbench_usbl.sensor import UsblSensor

__all__ = ["UsblLooseAiding", "UsblSensor", "UsblTightAiding"]


@hookimpl
def navbench_register(registry):
    """Register the ``usbl`` sensor, the ``usbl_tight`` and ``usbl_loose`` aiding sources, and the strategies of
    ``strategies.toml`` (``unaided-lc``, ``vd-l1-lc``)."""
    registry.add_sensor("usbl", UsblSensor)
    registry.add_aiding("usbl_tight", UsblTightAiding)
    registry.add_aiding("usbl_loose", UsblLooseAiding)
    registry.add_strategies(__name__)  # strategies.toml: the strategies, as data
