"""The component registry that ``navbench_register`` hooks fill: components by kind and short id.

A component is a *factory* (a class or function; the core calls it with keyword parameters when a cell is composed)
or, for kind ``strategy``, plain data (a mapping: :mod:`navbench.simulation.strategy`), for kind ``scenario`` a
scenario or matrix TOML file shipped as package data (:meth:`Registry.add_scenario`).

Each kind has one typed method (:meth:`Registry.add_plant`, :meth:`~Registry.add_sensor`, …) that checks the
component against its protocol of :mod:`navbench.protocols` (:data:`PROTOCOLS`): a class must define the protocol's
methods when it is registered, and whatever a factory builds must have the protocol's members when it is built
(:meth:`Registry.create`); a mismatch is one :class:`~navbench.errors.PluginError` naming the plugin, the component
and what is missing. :meth:`Registry.add` (``add(kind, id, obj)``) dispatches to them and keeps working.

Defaults are registered by plugins, not written in the core: ``add_plant(..., default=True)`` makes a plant the one a
scenario without ``truth.plant`` flies, ``add_propagator(..., default=True)`` the INS of a strategy without
``propagator`` (:meth:`Registry.default`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from navbench.errors import ComponentError, PluginError

if TYPE_CHECKING:  # pragma: no cover (the CLI imports this module and must start without numpy)
    from navbench import protocols

KINDS: tuple[str, ...] = ("plant", "sensor", "propagator", "aiding", "estimator", "strategy", "metric",
                          "report_section", "scenario")
#: The protocol (a class of :mod:`navbench.protocols`) each component kind's built objects satisfy (kinds not listed
#: are data, or called freely).
PROTOCOLS: Mapping[str, str] = {
    "plant": "Plant",
    "sensor": "Sensor",
    "propagator": "Propagator",
    "aiding": "AidingSource",
    "estimator": "Estimator",
    "report_section": "ReportSection",
}


def protocol_of(kind: str) -> type | None:
    """The protocol class of a component kind (:data:`PROTOCOLS`), or None for a kind without one."""
    if kind not in PROTOCOLS:
        return None
    from navbench import protocols  # lazily: numpy

    return getattr(protocols, PROTOCOLS[kind])
#: Kinds a plugin may name a default of (:meth:`Registry.default`).
DEFAULT_KINDS: tuple[str, ...] = ("plant", "propagator", "estimator")


def protocol_members(protocol: type) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(methods, attributes)`` a protocol class declares (its own and its protocol bases'), public names only."""
    methods: set[str] = set()
    attributes: set[str] = set()
    for base in protocol.__mro__:
        if not getattr(base, "_is_protocol", False) or base.__module__ == "typing":
            continue
        attributes.update(name for name in getattr(base, "__annotations__", {}) if not name.startswith("_"))
        for name, value in vars(base).items():
            if not name.startswith("_") and (callable(value) or isinstance(value, (staticmethod, classmethod,
                                                                                   property))):
                methods.add(name)
    return tuple(sorted(methods)), tuple(sorted(attributes - methods))


def missing_members(obj: Any, protocol: type, *, built: bool) -> list[str]:
    """The protocol members ``obj`` lacks: methods only for a class (its attributes are set when it is built),
    methods and attributes for a built object."""
    methods, attributes = protocol_members(protocol)
    names = methods + attributes if built else methods
    return [name for name in names if not hasattr(obj, name)]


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
    """Components keyed by (kind, id). Filled by the typed ``add_<kind>`` methods (or :meth:`add`) during
    ``navbench_register``."""

    _components: dict[tuple[str, str], Component] = field(default_factory=dict)
    #: Set by the plugin manager around each plugin's hook call so the ``add_*`` methods know who is registering.
    current_plugin: tuple[str, str, str] = ("<unknown>", "", "")
    _defaults: dict[str, tuple[str, str]] = field(default_factory=dict)  #: kind → (id, registering plugin)

    def _where(self) -> str:
        plugin, dist, _version = self.current_plugin
        return f"plugin {plugin!r} ({dist or 'no distribution'})"

    def add(self, kind: str, id: str, obj: Any, *, description: str = "") -> None:
        """Register ``obj`` as component ``id`` of ``kind`` through that kind's typed method (``add_<kind>``).

        Raises :class:`~navbench.errors.PluginError` for an unknown kind, an id that another plugin already took, or
        a component that does not satisfy its kind's protocol.
        """
        if kind not in KINDS:
            raise PluginError(f"{self._where()} registered kind {kind!r}; allowed kinds: {', '.join(KINDS)}")
        getattr(self, f"add_{kind}")(id, obj, description=description)

    def add_plant(self, id: str, factory: Callable[..., protocols.Plant], *, description: str = "",
                  default: bool = False) -> None:
        """A vehicle (:class:`navbench.protocols.Plant`); ``default``: the plant of a scenario without
        ``truth.plant``."""
        self._add("plant", id, factory, description, default)

    def add_sensor(self, id: str, factory: Callable[..., protocols.Sensor], *, description: str = "") -> None:
        """A sensor (:class:`navbench.protocols.Sensor`); an inertial one also satisfies
        :class:`~navbench.protocols.InertialSensor`."""
        self._add("sensor", id, factory, description)

    def add_propagator(self, id: str, factory: Callable[..., protocols.Propagator], *, description: str = "",
                       default: bool = False) -> None:
        """An INS (:class:`navbench.protocols.Propagator`); ``default``: the INS of a strategy without
        ``propagator``."""
        self._add("propagator", id, factory, description, default)

    def add_aiding(self, id: str, factory: Callable[..., protocols.AidingSource], *, description: str = "") -> None:
        """An aiding source (:class:`navbench.protocols.AidingSource`), built with ``setup=RunSetup(...)``."""
        self._add("aiding", id, factory, description)

    def add_estimator(self, id: str, factory: Callable[..., protocols.Estimator], *, description: str = "",
                      default: bool = False) -> None:
        """A filter (:class:`navbench.protocols.Estimator`), built with ``layout=ErrorLayout``, ``P0=(N, n, n)`` and
        the strategy's ``estimator`` parameters; ``default``: the estimator of a strategy without ``estimator``."""
        self._add("estimator", id, factory, description, default)

    def add_strategy(self, id: str, data: Mapping[str, Any], *, description: str = "") -> None:
        """A strategy, as data (a mapping with ``description``, ``propagator``, ``aiding``; the strategy layer
        validates it when it is resolved)."""
        if not isinstance(data, Mapping):
            raise PluginError(f"{self._where()} registered strategy {id!r} as {type(data).__name__}; a strategy is a "
                              "mapping (a TOML table: description, propagator, aiding)")
        self._add("strategy", id, data, description or str(data.get("description", "")))

    def add_metric(self, id: str, factory: Any, *, description: str = "") -> None:
        """A metric (reserved: the core does not call metrics yet)."""
        self._add("metric", id, factory, description)

    def add_report_section(self, id: str, factory: Callable[[], protocols.ReportSection], *,
                           description: str = "") -> None:
        """A published study the report compares a store with (:class:`navbench.protocols.ReportSection`): the
        factory is called without arguments."""
        self._add("report_section", id, factory, description)

    def add_scenario(self, id: str, resource: Any, *, description: str = "") -> None:
        """A named scenario or matrix file: ``resource`` is a path or an :mod:`importlib.resources` traversable
        (``files(__name__) / "scenarios" / "x.toml"``), so ``navbench matrix ID`` works from an installed wheel."""
        if not (hasattr(resource, "read_text") or isinstance(resource, str)):
            raise PluginError(f"{self._where()} registered scenario {id!r} as {type(resource).__name__}; expected a "
                              "path or an importlib.resources file")
        self._add("scenario", id, resource, description)

    def _add(self, kind: str, id: str, obj: Any, description: str, default: bool = False) -> None:
        plugin, dist, version = self.current_plugin
        if not isinstance(id, str) or not id or any(c.isspace() for c in id):
            raise PluginError(f"plugin {plugin!r} registered an invalid {kind} id {id!r}: a non-empty word is required")
        previous = self._components.get((kind, id))
        if previous is not None:
            raise PluginError(
                f"duplicate {kind} id {id!r}: registered by plugin {previous.plugin!r} "
                f"({previous.distribution or 'no distribution'}) and by plugin {plugin!r} ({dist or 'no distribution'})"
            )
        protocol = protocol_of(kind)
        if protocol is not None:
            if not callable(obj):
                raise PluginError(f"{self._where()} registered {kind} {id!r} as {type(obj).__name__}, which is not "
                                  f"callable; expected a factory of a navbench.protocols.{protocol.__name__}")
            missing = missing_members(obj, protocol, built=False) if isinstance(obj, type) else []
            if missing:
                raise PluginError(f"{self._where()} registered {kind} {id!r} ({_qualname(obj)}), which does not "
                                  f"satisfy navbench.protocols.{protocol.__name__}: missing {', '.join(missing)}")
        if default:
            if kind not in DEFAULT_KINDS:
                raise PluginError(f"{self._where()} made {kind} {id!r} a default; only {', '.join(DEFAULT_KINDS)} "
                                  "have defaults")
            earlier = self._defaults.get(kind)
            if earlier is not None:
                raise PluginError(f"two default {kind}s: {earlier[0]!r} (plugin {earlier[1]!r}) and {id!r} "
                                  f"(plugin {plugin!r}); a default must be unique")
            self._defaults[kind] = (id, plugin)
        if not description:
            doc = getattr(obj, "__doc__", None) if not isinstance(obj, Mapping) else None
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
            self.add_strategy(strategy_id, data, description=data.get("description", ""))
        return list(strategies)

    def default(self, kind: str) -> str:
        """The id a plugin registered as the default ``kind`` (``default=True``), or a ComponentError."""
        if kind in self._defaults:
            return self._defaults[kind][0]
        known = ", ".join(self.ids(kind)) or "none"
        raise ComponentError(f"no default {kind} is registered (registered {kind} ids: {known}); name one explicitly")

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
        built = factory(**params)
        protocol = protocol_of(kind)
        if protocol is not None:
            missing = missing_members(built, protocol, built=True)
            if missing:
                where = f"plugin {component.plugin!r} ({component.distribution or 'no distribution'})"
                raise PluginError(f"{kind} {id!r} of {where} built a {type(built).__name__} that does not satisfy "
                                  f"navbench.protocols.{protocol.__name__}: missing {', '.join(missing)}")
        return built

    def ids(self, kind: str) -> list[str]:
        return sorted(c.id for c in self if c.kind == kind)

    def __iter__(self) -> Iterator[Component]:
        return iter(sorted(self._components.values(), key=lambda c: (KINDS.index(c.kind), c.id)))

    def __len__(self) -> int:
        return len(self._components)


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', type(obj).__name__)}"
