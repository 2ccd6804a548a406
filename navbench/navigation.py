"""Moved to :mod:`navbench.simulation.navigation` (the layers are folders); this name keeps working for plugins
written against it. New code imports from :mod:`navbench.simulation.navigation`."""

from navbench.simulation.navigation import *  # noqa: F403
from navbench.simulation.navigation import __all__  # noqa: F401
