"""navbench.plugins: entry-point loading through real (fake) distributions, register(), errors, env switches, cache.

The fake distributions live in tests/fake_plugins/ (see its docstring); first-party plugins are blocked in every
test, so nothing here depends on what they register or whether they import.
"""

from __future__ import annotations

import functools
import os
import sys
import types

import fake_plugins
import pytest

from navbench import hookimpl
from navbench.errors import PluginError
from navbench.plugins import (
    PluginInfo,
    PluginManager,
    autoload_enabled,
    blocked_plugins,
    clear_registry_cache,
    create_plugin_manager,
    load_registry,
)
from navbench.registry import Registry


@pytest.fixture
def fake_site(monkeypatch):
    """``fake_site("good", ...)`` puts those fake distributions on sys.path and blocks every other entry point."""
    yield functools.partial(fake_plugins.isolate, monkeypatch)
    fake_plugins.forget_modules()


def _module_plugin(name: str, **functions) -> types.ModuleType:
    """A throw-away module object with the given attributes, as a programmatic plugin."""
    module = types.ModuleType(name)
    vars(module).update(functions)
    return module


class InlinePlugin:
    """A class-instance plugin (pluggy accepts any object with hook-marked attributes)."""

    @staticmethod
    @hookimpl
    def navbench_register(registry):
        registry.add("metric", "fake-cep", dict, description="circular error probable")


# ---------------------------------------------------------------------------------------------------------------
# Loading and provenance
# ---------------------------------------------------------------------------------------------------------------


def test_entry_point_plugin_is_loaded_with_its_distribution(fake_site):
    fake_site("good")
    pm = create_plugin_manager()
    assert pm.plugins == (PluginInfo("fake_good", "navbench_fake_good", "navbench-fake-good", "1.2.3"),)
    registry = pm.build_registry()

    import navbench_fake_good  # imported by the entry point: the component is that module's class, not a copy

    plant = registry.get("plant", "fake-plant")
    assert plant.obj is navbench_fake_good.FakePlant
    assert (plant.plugin, plant.distribution, plant.version) == ("navbench_fake_good", "navbench-fake-good", "1.2.3")
    assert plant.description == "Fake plant that does nothing (plugin-loading tests)."
    assert registry.get("sensor", "fake-depth").description == "explicit description wins over the docstring"
    assert len(registry) == 2
    # current_plugin is only set around each hook call
    assert registry.current_plugin == Registry.current_plugin


def test_register_object_and_module_name(fake_site):
    fake_site("explicit")
    pm = PluginManager(blocked=())
    assert pm.register(InlinePlugin(), name="inline") == "inline"
    assert pm.register("navbench_fake_explicit") == "navbench_fake_explicit"
    registry = pm.build_registry()

    cep = registry.get("metric", "fake-cep")
    assert (cep.plugin, cep.distribution, cep.version) == (f"{__name__}:InlinePlugin", "", "")
    assert cep.description == "circular error probable"
    dvl = registry.get("aiding", "fake-dvl")
    assert (dvl.plugin, dvl.distribution, dvl.version) == ("navbench_fake_explicit", "", "")
    assert [p.name for p in pm.plugins] == ["inline", "navbench_fake_explicit"]


def test_register_same_object_twice_is_a_no_op_but_a_taken_name_is_an_error():
    pm = PluginManager(blocked=())
    plugin = InlinePlugin()
    assert pm.register(plugin, name="inline") == "inline"
    assert pm.register(plugin) == "inline"  # same object, whatever name: nothing shadowed, nothing added
    assert len(pm.build_registry()) == 1

    other = _module_plugin("other_plugin")
    with pytest.raises(PluginError, match=r"plugin 'inline' \(module other_plugin.*taken by plugin 'inline' "
                                          rf"\(module {__name__}:InlinePlugin"):
        pm.register(other, name="inline")


def test_hooks_are_called_in_registration_order():
    calls = []

    def plugin(tag):
        @hookimpl
        def navbench_register(registry):
            calls.append((tag, registry.current_plugin[0]))

        return _module_plugin(f"order_{tag}", navbench_register=navbench_register)

    pm = PluginManager(blocked=())
    for tag in "cab":
        pm.register(plugin(tag))
    pm.build_registry()
    # one call per plugin, each seeing its own provenance (pluggy alone would call all of them at once, LIFO)
    assert calls == [("c", "order_c"), ("a", "order_a"), ("b", "order_b")]


# ---------------------------------------------------------------------------------------------------------------
# Errors: one PluginError naming the plugin, its module and distribution, and the cause
# ---------------------------------------------------------------------------------------------------------------


def test_import_error_names_entry_point_module_distribution_and_cause(fake_site):
    fake_site("good", "broken_import")
    with pytest.raises(PluginError) as info:
        create_plugin_manager()
    message = str(info.value)
    for part in ("plugin 'fake_broken'", "module navbench_fake_broken", "distribution navbench-fake-broken 0.0.1",
                 "failed to import", "No module named 'navbench_fake_missing_dependency'", "NAVBENCH_BLOCK_PLUGINS"):
        assert part in message
    assert isinstance(info.value.__cause__, ModuleNotFoundError)


def test_hook_error_names_plugin_and_cause(fake_site):
    fake_site("good", "hook_raises")
    pm = create_plugin_manager()  # importing is fine; the hook fails when called
    with pytest.raises(PluginError) as info:
        pm.build_registry()
    message = str(info.value)
    for part in ("plugin 'fake_raises'", "module navbench_fake_raises", "distribution navbench-fake-raises 0.0.2",
                 "failed in navbench_register", "RuntimeError: calibration table missing"):
        assert part in message
    assert isinstance(info.value.__cause__, RuntimeError)


def test_duplicate_component_id_names_both_plugins(fake_site):
    fake_site("good", "duplicate")
    with pytest.raises(PluginError) as info:
        load_registry()
    message = str(info.value)
    assert "duplicate plant id 'fake-plant'" in message
    for part in ("navbench_fake_good", "navbench-fake-good", "navbench_fake_twin", "navbench-fake-twin"):
        assert part in message
    assert info.value.__cause__ is None  # Registry.add's own error, not re-wrapped


def test_same_entry_point_name_in_two_distributions_is_an_error(fake_site):
    fake_site("good", "same_name")
    with pytest.raises(PluginError, match="declared twice") as info:
        create_plugin_manager()
    for part in ("navbench_fake_good", "navbench-fake-good 1.2.3", "navbench_fake_impostor",
                 "navbench-fake-impostor 0.1"):
        assert part in str(info.value)


def test_hook_without_marker_is_an_error():
    def navbench_register(registry):  # forgot @hookimpl: pluggy alone would ignore it silently
        registry.add("metric", "never", dict)

    with pytest.raises(PluginError, match=r"plugin 'unmarked'.*navbench_register\(\) without the @navbench.hookimpl"):
        PluginManager(blocked=()).register(_module_plugin("unmarked", navbench_register=navbench_register))


def test_misspelt_hook_is_an_error_listing_the_hooks():
    @hookimpl
    def navbench_regster(registry):
        pass

    pm = PluginManager(blocked=())
    pm.register(_module_plugin("typo", navbench_regster=navbench_regster))
    with pytest.raises(PluginError, match=r"plugin 'typo' \(module typo.*unknown hook 'navbench_regster'.*"
                                          r"navbench_register"):
        pm.build_registry()


def test_hook_with_wrong_arguments_is_an_error():
    @hookimpl
    def navbench_register(registry, scenario):
        pass

    with pytest.raises(PluginError, match=r"plugin 'bad_args'.*invalid hook.*scenario"):
        PluginManager(blocked=()).register(_module_plugin("bad_args", navbench_register=navbench_register))


def test_unimportable_module_name_is_an_error():
    with pytest.raises(PluginError, match=r"plugin 'navbench_fake_nowhere' .*no distribution.*failed to import: "
                                          r"ModuleNotFoundError"):
        PluginManager(blocked=()).register("navbench_fake_nowhere")


# ---------------------------------------------------------------------------------------------------------------
# Environment switches
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("value", "enabled"), [(None, True), ("", True), ("0", True), ("false", True),
                                                ("1", False), ("yes", False), ("TRUE", False)])
def test_autoload_enabled_reads_the_environment_variable(value, enabled):
    environ = {} if value is None else {"NAVBENCH_DISABLE_PLUGIN_AUTOLOAD": value}
    assert autoload_enabled(environ) is enabled


def test_blocked_plugins_parses_a_comma_list():
    assert blocked_plugins({"NAVBENCH_BLOCK_PLUGINS": " b, a,,b ,"}) == ("a", "b")
    assert blocked_plugins({}) == ()


def test_disable_autoload_loads_no_entry_point_but_explicit_plugins_still_work(fake_site, monkeypatch):
    fake_site("good", "broken_import", "explicit")  # broken_import proves nothing is even imported
    monkeypatch.setenv("NAVBENCH_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert len(load_registry()) == 0
    assert "navbench_fake_good" not in sys.modules and "navbench_fake_broken" not in sys.modules
    assert load_registry(extra_plugins=["navbench_fake_explicit"]).ids("aiding") == ["fake-dvl"]
    # autoload=True overrides the environment
    with pytest.raises(PluginError, match="fake_broken"):
        load_registry(autoload=True)


def test_block_plugins_skips_the_named_entry_points_without_importing_them(fake_site):
    fake_site("good", "broken_import", "hook_raises", block=("fake_broken", "fake_raises"))
    registry = load_registry()
    assert [(c.kind, c.id) for c in registry] == [("plant", "fake-plant"), ("sensor", "fake-depth")]
    assert "navbench_fake_broken" not in sys.modules and "navbench_fake_raises" not in sys.modules


def test_blocked_name_is_not_registered_explicitly_either():
    pm = PluginManager(blocked=["inline"])
    assert pm.register(InlinePlugin(), name="inline") is None
    assert pm.is_blocked("inline") and pm.plugins == ()


# ---------------------------------------------------------------------------------------------------------------
# load_registry cache
# ---------------------------------------------------------------------------------------------------------------


def test_load_registry_is_cached_per_settings_and_can_be_cleared(fake_site, monkeypatch):
    fake_site("good", "explicit")
    first = load_registry()
    assert load_registry() is first
    assert load_registry(extra_plugins=["navbench_fake_explicit"]) is not first  # explicit plugins: never cached

    blocked = os.environ["NAVBENCH_BLOCK_PLUGINS"]
    monkeypatch.setenv("NAVBENCH_BLOCK_PLUGINS", blocked + ",fake_good")  # other settings, other cache entry
    assert len(load_registry()) == 0
    monkeypatch.setenv("NAVBENCH_BLOCK_PLUGINS", blocked)
    assert load_registry() is first

    clear_registry_cache()
    again = load_registry()
    assert again is not first and again.ids("plant") == ["fake-plant"]
