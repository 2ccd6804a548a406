"""Moved to :mod:`navbench.simulation.sampling` (the layers are folders); this name keeps working for plugins
written against it. New code imports from :mod:`navbench.simulation.sampling`."""

from navbench.simulation.sampling import *  # noqa: F403
from navbench.simulation.sampling import __all__  # noqa: F401
