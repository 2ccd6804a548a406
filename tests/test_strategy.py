"""Strategies as data: a bad component parameter is one ConfigError naming the key, the value and what is allowed,
raised when the strategy is resolved (before any truth is flown or any worker starts)."""

from __future__ import annotations

import pytest

from navbench.errors import ConfigError
from navbench.plugins import load_registry
from navbench.simulation.strategy import strategy_from_mapping

REGISTRY = load_registry()


def _vd(**params) -> dict:
    return {"aiding": [{"id": "usbl_tight"}, {"id": "magnetometer"}, {"id": "vehicle_dynamics", **params}]}


@pytest.mark.parametrize(("params", "fragments"), [
    ({"settle_s": "20"}, ("strategies.x.aiding[2].settle_s = '20'", "expected a number")),
    ({"settle_s": True}, ("strategies.x.aiding[2].settle_s = True", "expected a number")),
    ({"estimate_current": "yes"}, ("strategies.x.aiding[2].estimate_current = 'yes'", "expected a boolean")),
    ({"levle": 1}, ("strategies.x.aiding[2].levle", "did you mean 'level'?")),
])
def test_bad_aiding_parameter_is_one_line_naming_key_and_value(params, fragments):
    with pytest.raises(ConfigError) as info:
        strategy_from_mapping("x", _vd(**params), REGISTRY)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, message


def test_bad_propagator_parameter_is_caught_too():
    data = {"propagator": {"id": "strapdown", "corrections": "no"}, "aiding": [{"id": "magnetometer"}]}
    with pytest.raises(ConfigError, match=r"strategies.x.propagator.corrections = 'no': expected a boolean"):
        strategy_from_mapping("x", data, REGISTRY)


def test_every_registered_strategy_passes():
    for strategy_id in REGISTRY.ids("strategy"):
        strategy_from_mapping(strategy_id, REGISTRY.get("strategy", strategy_id).obj, REGISTRY)


@pytest.mark.parametrize(("level", "fragment"), [
    (5, "aiding.vehicle_dynamics.level = 5: perturbation level 5 not in 0..3"),
    (0.7, "aiding.vehicle_dynamics.level = 0.7: relative sigma 0.7 not in [0, 0.5]"),
    (-1, "aiding.vehicle_dynamics.level = -1: must be >= 0"),
])
def test_vd_level_out_of_range_names_the_key(level, fragment):
    from navbench import testing

    kit = testing.make_context(n_runs=2, seed=0, duration_s=2.0)
    with pytest.raises(ConfigError) as info:
        REGISTRY.get("aiding", "vehicle_dynamics").obj(setup=kit.setup(), level=level)
    assert fragment in str(info.value)


@pytest.mark.parametrize("source_id", ["usbl_tight", "usbl_loose"])
def test_usbl_source_pointed_at_another_sensor_names_the_key(source_id):
    from navbench import testing

    kit = testing.make_context(n_runs=2, seed=0, duration_s=2.0)
    with pytest.raises(ConfigError, match=rf"aiding.{source_id}.sensor = 'magnetometer': not a USBL sensor"):
        REGISTRY.get("aiding", source_id).obj(setup=kit.setup(), sensor="magnetometer")
