"""The component registry that ``navbench_register`` hooks fill: components by kind and short id.

A component is a *factory* (a class or function; the core calls it with keyword parameters when a cell is composed)
or, for kind ``strategy``, plain data (a mapping, see :mod:`navbench.strategy`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from navbench.errors import ComponentError, PluginError

KINDS: tuple[str, ...] = ("plant", "sensor", "propagator", "aiding", "strategy", "metric", "report_section")


@dataclass(frozen=True)
class Component:
    """One registered component: what it is, where it came from."""

    kind: str
    id: str
    obj: Any
    plugin: str  #: the plugin (module) name that registered it
    distribution: str  #: the installed distribution that ships the plugin ("" when not installed, e.g. tests)
    version: str  #: that distribution's version ("" when unknown)
    description: str = ""


@dataclass
class Registry:
    """Components keyed by (kind, id). Filled through :meth:`add` during ``navbench_register``."""

    _components: dict[tuple[str, str], Component] = field(default_factory=dict)
    #: Set by the plugin manager around each plugin's hook call so :meth:`add` knows who is registering.
    current_plugin: tuple[str, str, str] = ("<unknown>", "", "")

    def add(self, kind: str, id: str, obj: Any, *, description: str = "") -> None:
        """Register ``obj`` as component ``id`` of ``kind``.

        Raises :class:`~navbench.errors.PluginError` for an unknown kind or an id that another plugin already took.
        """
        plugin, dist, version = self.current_plugin
        if kind not in KINDS:
            raise PluginError(f"plugin {plugin!r} ({dist or 'no distribution'}) registered kind {kind!r}; "
                              f"allowed kinds: {', '.join(KINDS)}")
        if not isinstance(id, str) or not id or any(c.isspace() for c in id):
            raise PluginError(f"plugin {plugin!r} registered an invalid {kind} id {id!r}: a non-empty word is required")
        previous = self._components.get((kind, id))
        if previous is not None:
            raise PluginError(
                f"duplicate {kind} id {id!r}: registered by plugin {previous.plugin!r} "
                f"({previous.distribution or 'no distribution'}) and by plugin {plugin!r} ({dist or 'no distribution'})"
            )
        if not description:
            doc = getattr(obj, "__doc__", None) if not isinstance(obj, dict) else obj.get("description")
            description = (doc or "").strip().splitlines()[0] if doc else ""
        self._components[(kind, id)] = Component(kind, id, obj, plugin, dist, version, description)

    def add_strategies(self, package: str, resource: str = "strategies.toml") -> list[str]:
        """Register every table of the TOML file ``resource`` shipped in ``package`` (a module name: pass the
        plugin's ``__name__``) as a ``strategy`` (id = the table name, description = its ``description`` key), and
        return the ids. The file must be package data (setuptools ``package-data``) of the plugin's distribution."""
        import tomllib
        from importlib.resources import files

        strategies = tomllib.loads(files(package).joinpath(resource).read_text(encoding="utf-8"))
        for strategy_id, data in strategies.items():
            self.add("strategy", strategy_id, data, description=data.get("description", ""))
        return list(strategies)

    def get(self, kind: str, id: str) -> Component:
        """The component, or a :class:`~navbench.errors.ComponentError` listing the ids that exist."""
        try:
            return self._components[(kind, id)]
        except KeyError:
            known = sorted(c.id for c in self if c.kind == kind)
            listing = ", ".join(known) or "none"
            raise ComponentError(f"unknown {kind} {id!r}; registered {kind} ids: {listing}") from None

    def create(self, kind: str, id: str, **params: Any) -> Any:
        """Call the factory of component ``(kind, id)`` with ``params``."""
        component = self.get(kind, id)
        factory: Callable[..., Any] = component.obj
        return factory(**params)

    def ids(self, kind: str) -> list[str]:
        return sorted(c.id for c in self if c.kind == kind)

    def __iter__(self) -> Iterator[Component]:
        return iter(sorted(self._components.values(), key=lambda c: (KINDS.index(c.kind), c.id)))

    def __len__(self) -> int:
        return len(self._components)
