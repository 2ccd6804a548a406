"""Moved to :mod:`navbench.simulation.strategy` (the layers are folders); this name keeps working for plugins
written against it. New code imports from :mod:`navbench.simulation.strategy`."""

from navbench.simulation.strategy import *  # noqa: F403
from navbench.simulation.strategy import __all__  # noqa: F401
