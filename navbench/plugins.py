"""Finding, loading and calling navbench plugins (on pluggy).

A plugin is a module or object whose ``navbench_*`` functions are decorated with :data:`navbench.hookimpl`
(specs in :mod:`navbench.hookspecs`). Plugins come from two places:

* entry points of group ``navbench`` of the installed distributions — first-party plugins are found this way too, the
  core imports none of them — unless ``NAVBENCH_DISABLE_PLUGIN_AUTOLOAD`` is set; entry-point names listed in
  ``NAVBENCH_BLOCK_PLUGINS`` (comma-separated) are not loaded;
* :meth:`PluginManager.register` (programmatic plugins, the CLI's ``-p MODULE``).

Every failure is one :class:`~navbench.errors.PluginError` that names the plugin, its module and its distribution:
a plugin that does not import, a hook that raises, a hook that pluggy cannot validate, two plugins claiming the
same name or the same component id. Nothing is skipped or shadowed silently.

Most code wants :func:`load_registry`; use :class:`PluginManager` directly to control what is loaded.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import pluggy

from navbench import hookspecs
from navbench.errors import PluginError
from navbench.registry import Registry

ENTRY_POINT_GROUP = hookspecs.PROJECT_NAME
ENV_DISABLE_AUTOLOAD = "NAVBENCH_DISABLE_PLUGIN_AUTOLOAD"
ENV_BLOCK = "NAVBENCH_BLOCK_PLUGINS"

#: Values of ``NAVBENCH_DISABLE_PLUGIN_AUTOLOAD`` that mean "not set" (anything else disables autoloading).
_FALSE_WORDS = frozenset({"", "0", "false", "no", "off"})

__all__ = [
    "ENTRY_POINT_GROUP",
    "ENV_BLOCK",
    "ENV_DISABLE_AUTOLOAD",
    "PluginInfo",
    "PluginManager",
    "autoload_enabled",
    "blocked_plugins",
    "clear_registry_cache",
    "create_plugin_manager",
    "load_registry",
]


@dataclass(frozen=True)
class PluginInfo:
    """Where a registered plugin came from."""

    name: str  #: pluggy name: the entry-point name, or the name given to :meth:`PluginManager.register`
    module: str  #: ``package.module`` (``package.module:attr`` for an object), what the CLI shows
    distribution: str = ""  #: the installed distribution that declares the entry point ("" for programmatic plugins)
    version: str = ""  #: that distribution's version ("" when unknown)

    def describe(self) -> str:
        """``plugin 'name' (module m, distribution d 1.0)`` — the phrase every plugin error starts with."""
        where = f"distribution {self.distribution} {self.version}".rstrip() if self.distribution else "no distribution"
        return f"plugin {self.name!r} (module {self.module}, {where})"


def autoload_enabled(environ: Mapping[str, str] | None = None) -> bool:
    """False when ``NAVBENCH_DISABLE_PLUGIN_AUTOLOAD`` is anything but unset, ``''``, ``0``, ``false``, ``no``, ``off``.

    ``environ`` defaults to ``os.environ``.
    """
    value = (os.environ if environ is None else environ).get(ENV_DISABLE_AUTOLOAD, "")
    return value.strip().lower() in _FALSE_WORDS


def blocked_plugins(environ: Mapping[str, str] | None = None) -> tuple[str, ...]:
    """Entry-point names listed in ``NAVBENCH_BLOCK_PLUGINS`` (comma-separated, blanks ignored), sorted."""
    value = (os.environ if environ is None else environ).get(ENV_BLOCK, "")
    return tuple(sorted({name.strip() for name in value.split(",") if name.strip()}))


def _module_of(plugin: object) -> str:
    """``package.module`` of a module plugin, ``package.module:QualName`` of a class or instance plugin."""
    if inspect.ismodule(plugin):
        return plugin.__name__
    owner = plugin if inspect.isclass(plugin) else type(plugin)
    return f"{owner.__module__}:{owner.__qualname__}"


def _one_line(exc: BaseException) -> str:
    """The exception's message on one line (pluggy's messages span several)."""
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def _reason(exc: BaseException) -> str:
    """``Type: message``, on one line."""
    message = _one_line(exc)
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__


class PluginManager:
    """A ``pluggy.PluginManager("navbench")`` with the navbench hook specs, plugin provenance and clear errors.

    Typical use::

        pm = PluginManager()
        pm.load_entrypoints()
        pm.register(my_module)
        registry = pm.build_registry()

    Parameters
    ----------
    blocked
        Plugin names not to register (entry-point or explicit). ``None`` reads ``NAVBENCH_BLOCK_PLUGINS``.
    """

    def __init__(self, *, blocked: Iterable[str] | None = None) -> None:
        self._pm = pluggy.PluginManager(hookspecs.PROJECT_NAME)
        self._pm.add_hookspecs(hookspecs)
        self._info: dict[str, PluginInfo] = {}  # insertion order = registration order = hook call order
        for name in blocked_plugins() if blocked is None else blocked:
            self._pm.set_blocked(name)

    # -- what is registered ------------------------------------------------------------------------------------------

    @property
    def hook(self) -> pluggy.HookRelay:
        """The pluggy hook relay (``pm.hook.navbench_register(...)`` calls every plugin at once, LIFO)."""
        return self._pm.hook

    @property
    def plugins(self) -> tuple[PluginInfo, ...]:
        """The registered plugins, in registration order."""
        return tuple(self._info.values())

    def is_blocked(self, name: str) -> bool:
        return self._pm.is_blocked(name)

    def get_plugin(self, name: str) -> Any | None:
        return self._pm.get_plugin(name)

    # -- loading -----------------------------------------------------------------------------------------------------

    def load_entrypoints(self, group: str = ENTRY_POINT_GROUP) -> int:
        """Import and register the plugin of every entry point of ``group``; return how many were registered.

        Blocked names are not imported. Like ``pluggy.PluginManager.load_setuptools_entrypoints``, but an import
        failure names the entry point and its distribution, and two distributions declaring the same entry-point
        name is an error rather than "first one wins".
        """
        # entry_points() already keeps one distribution per name (the first on sys.path, as import does), so an
        # installed package seen twice (an editable install plus its source tree's egg-info) is not a conflict.
        seen: dict[str, PluginInfo] = {}
        count = 0
        for ep in importlib.metadata.entry_points(group=group):
            dist = ep.dist
            info = PluginInfo(ep.name, ep.value, dist.name if dist else "", dist.version if dist else "")
            if ep.name in seen:
                raise PluginError(f"entry point {ep.name!r} of group {group!r} is declared twice: by "
                                  f"{seen[ep.name].describe()} and by {info.describe()}; "
                                  f"uninstall one, or block the name with {ENV_BLOCK}={ep.name}")
            seen[ep.name] = info
            if self._pm.is_blocked(ep.name) or self._pm.has_plugin(ep.name):
                continue
            try:
                plugin = ep.load()
            except Exception as exc:
                raise PluginError(f"{info.describe()} failed to import: {_reason(exc)} "
                                  f"(set {ENV_BLOCK}={ep.name} to skip it)") from exc
            if self._register(plugin, info) is not None:
                count += 1
        return count

    def register(self, plugin: object, name: str | None = None) -> str | None:
        """Register a module or object as a plugin (a ``str`` is imported as a module first); return its name.

        The name defaults to the module's ``__name__``. Registering the same object again is a no-op that returns
        its existing name; a blocked name returns ``None``; a name taken by another plugin is a
        :class:`~navbench.errors.PluginError`.
        """
        if isinstance(plugin, str):
            info = PluginInfo(name or plugin, plugin)
            if self._pm.is_blocked(info.name):
                return None
            try:
                plugin = importlib.import_module(plugin)
            except Exception as exc:
                raise PluginError(f"{info.describe()} failed to import: {_reason(exc)}") from exc
        else:
            info = PluginInfo(name or self._pm.get_canonical_name(plugin), _module_of(plugin))
        return self._register(plugin, info)

    def _register(self, plugin: object, info: PluginInfo) -> str | None:
        if self._pm.is_blocked(info.name):
            return None
        existing = self._pm.get_name(plugin)
        if existing is not None:
            return existing  # the same object twice (e.g. an installed plugin also given with -p): nothing to do
        if self._pm.has_plugin(info.name):
            raise PluginError(f"{info.describe()} cannot be registered: the name is taken by "
                              f"{self._info[info.name].describe()}")
        self._check_markers(plugin, info)
        try:
            name = self._pm.register(plugin, name=info.name)
        except pluggy.PluginValidationError as exc:  # a hook whose signature does not match its spec
            raise PluginError(f"{info.describe()} has an invalid hook: {_one_line(exc)}") from exc
        self._info[info.name] = info
        return name

    def _check_markers(self, plugin: object, info: PluginInfo) -> None:
        """A function named like a hook but missing ``@hookimpl`` would be ignored by pluggy: make that an error."""
        for attr in dir(plugin):
            if not attr.startswith(f"{hookspecs.PROJECT_NAME}_"):
                continue
            hook = getattr(self._pm.hook, attr, None)
            obj = inspect.getattr_static(plugin, attr, None)
            obj = obj.__func__ if isinstance(obj, staticmethod | classmethod) else obj
            if (hook is not None and hook.has_spec() and inspect.isroutine(obj)
                    and self._pm.parse_hookimpl_opts(plugin, attr) is None):
                raise PluginError(f"{info.describe()} defines {attr}() without the @navbench.hookimpl decorator, "
                                  "so it would never be called")

    # -- calling -----------------------------------------------------------------------------------------------------

    def check_pending(self) -> None:
        """Fail on hook implementations that match no hook spec (a misspelt hook name)."""
        try:
            self._pm.check_pending()
        except pluggy.PluginValidationError as exc:
            name = self._pm.get_name(exc.plugin)
            who = self._info[name].describe() if name in self._info else f"plugin {exc.plugin!r}"
            hooks = ", ".join(self._spec_names())
            raise PluginError(f"{who}: {_one_line(exc)} (hooks must be one of: {hooks})") from exc

    def build_registry(self, registry: Registry | None = None) -> Registry:
        """Check the hooks, then call ``navbench_register`` plugin by plugin, in registration order.

        ``registry.current_plugin`` is ``(module, distribution, version)`` of the plugin being called, so each
        component records who registered it. A :class:`~navbench.errors.PluginError` raised by
        :meth:`Registry.add <navbench.registry.Registry.add>` (a duplicate id, an unknown kind) propagates as is;
        any other exception from a hook becomes a PluginError naming the plugin.
        """
        registry = Registry() if registry is None else registry
        self.check_pending()
        hook_name = "navbench_register"
        implementers = {impl.plugin_name for impl in getattr(self._pm.hook, hook_name).get_hookimpls()}
        plugin_objects = dict(self._pm.list_name_plugin())
        try:
            for name, info in self._info.items():
                if name not in implementers:
                    continue
                others = [p for n, p in plugin_objects.items() if n != name and p is not None]
                call_one = self._pm.subset_hook_caller(hook_name, remove_plugins=others)
                registry.current_plugin = (info.module, info.distribution, info.version)
                try:
                    call_one(registry=registry)
                except PluginError:
                    raise
                except Exception as exc:
                    raise PluginError(f"{info.describe()} failed in {hook_name}: {_reason(exc)}") from exc
        finally:
            registry.current_plugin = Registry.current_plugin
        return registry

    @staticmethod
    def _spec_names() -> list[str]:
        return sorted(n for n in vars(hookspecs) if n.startswith(f"{hookspecs.PROJECT_NAME}_"))


def create_plugin_manager(extra_plugins: Iterable[object] = (), autoload: bool | None = None) -> PluginManager:
    """A plugin manager with the entry-point plugins (if ``autoload``; ``None`` reads the environment) and then
    ``extra_plugins`` (modules, objects, or module names) registered; blocked names come from the environment."""
    pm = PluginManager()
    extra_plugins = tuple(extra_plugins)
    if autoload_enabled() if autoload is None else autoload:
        pm.load_entrypoints()
        _check_blocked_names(extra_plugins)
    for plugin in extra_plugins:
        pm.register(plugin)
    return pm


def _check_blocked_names(extra_plugins: tuple[object, ...], group: str = ENTRY_POINT_GROUP) -> None:
    """A ``NAVBENCH_BLOCK_PLUGINS`` name that is no installed entry point (nor an explicit plugin module) is a typo
    that would otherwise block nothing, silently: one line naming it and the names that exist."""
    import difflib

    installed = {ep.name for ep in importlib.metadata.entry_points(group=group)}
    explicit = {p for p in extra_plugins if isinstance(p, str)}
    unknown = [name for name in blocked_plugins() if name not in installed | explicit]
    if unknown:
        close = difflib.get_close_matches(unknown[0], sorted(installed), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise PluginError(f"{ENV_BLOCK}: no installed plugin is named {unknown[0]!r}{hint} (installed entry points: "
                          f"{', '.join(sorted(installed)) or 'none'})")


_REGISTRY_CACHE: dict[tuple[bool, tuple[str, ...]], Registry] = {}


def load_registry(extra_plugins: Iterable[object] = (), autoload: bool | None = None) -> Registry:
    """The registry of every component the plugins register: what the rest of navbench uses.

    Without ``extra_plugins`` the result is cached per process, keyed by the autoload and block settings, so
    plugins are imported and called once; treat it as read-only. :func:`clear_registry_cache` forgets it.
    """
    extra_plugins = tuple(extra_plugins)
    if extra_plugins:
        return create_plugin_manager(extra_plugins, autoload).build_registry()
    key = (autoload_enabled() if autoload is None else bool(autoload), blocked_plugins())
    if key not in _REGISTRY_CACHE:
        _REGISTRY_CACHE[key] = create_plugin_manager((), key[0]).build_registry()
    return _REGISTRY_CACHE[key]


def clear_registry_cache() -> None:
    """Forget the cached registries of :func:`load_registry` (tests, or after installing a plugin in-process)."""
    _REGISTRY_CACHE.clear()
