"""Moved to :mod:`navbench.study.results` (the layers are folders); this name keeps working for plugins
written against it. New code imports from :mod:`navbench.study.results`."""

from navbench.study.results import *  # noqa: F403
from navbench.study.results import __all__  # noqa: F401
