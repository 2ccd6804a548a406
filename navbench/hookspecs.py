"""The hooks a navbench plugin may implement. Every hook is prefixed ``navbench_``; all act at composition time.

A plugin is a module (usually a package's ``__init__``) with functions decorated by :data:`navbench.hookimpl`,
registered through the entry-point group ``navbench`` (or :meth:`navbench.plugins.PluginManager.register`). The
time loop never calls hooks: it calls the components the hooks registered.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from navbench.registry import Registry

PROJECT_NAME = "navbench"
hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)

# -------------------------------------------------------------------------------------------------------------------
# Registration
# -------------------------------------------------------------------------------------------------------------------


@hookspec
def navbench_register(registry: Registry) -> None:
    """Add this plugin's components to ``registry`` with :meth:`navbench.registry.Registry.add`.

    Called once per plugin manager, after every plugin is loaded. Kinds: ``plant``, ``sensor``, ``propagator``,
    ``aiding``, ``estimator``, ``strategy``, ``metric``, ``report_section``, ``scenario``. Ids are short, unique
    within their kind, and a duplicate is an error naming both plugins — nothing is silently shadowed.
    """
