"""Tests of the navbench-depth plugin: the conformance kit on the aiding source, and the sensor against its model.

Run with ``python -m pytest examples/navbench-depth/tests`` once the plugin is installed (or importable: the
registry below also registers the module explicitly, which is a no-op when the entry point already did).
"""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest
from navbench.config import load_toml
from navbench.errors import ConfigError
from navbench.plugins import load_registry
from navbench.protocols import RunSetup
from navbench.rng import RunStreams, run_generator
from navbench.simulation.strategy import resolve_strategy
from navbench.testing import DEFAULT_SCENARIO_FILE, check_aiding_source, make_context

import navbench_depth
from navbench_depth import DepthAiding, DepthBiasAiding, DepthSensor


@pytest.fixture(scope="module", autouse=True)
def truth_cache(tmp_path_factory):
    # The kit caches the truth on disk: keep it out of the user's home unless the caller chose a place.
    if not os.environ.get("NAVBENCH_CACHE_DIR"):
        os.environ["NAVBENCH_CACHE_DIR"] = str(tmp_path_factory.mktemp("navbench-cache"))


@pytest.fixture(scope="module")
def registry():
    return load_registry(extra_plugins=[navbench_depth])


def paper_with_depth(**depth) -> dict:
    """The paper's scenario (the kit's default) plus a ``[sensors.depth]`` table."""
    raw = copy.deepcopy(load_toml(DEFAULT_SCENARIO_FILE))
    raw["sensors"]["depth"] = depth
    return raw


def test_depth_aiding_conforms(registry):
    # Every check of the kit: shapes, H against finite differences (sign convention), batch independence, NaN and
    # missing samples. Depth outages inside the kit's 10 s make the invalid-sample path real, not only injected.
    check_aiding_source(DepthAiding, scenario=paper_with_depth(outages_s=[[3.0, 4.0]]), registry=registry)


def test_depth_bias_aiding_conforms(registry):
    # The stateful variant: the kit also checks extra_states, initial_covariance, propagate's rows, the depth_bias
    # column of H (through correct() and error_against_truth()) and that correct(dx) moves the estimate by −dx.
    check_aiding_source(DepthBiasAiding, scenario=paper_with_depth(bias_sd_m=0.5, outages_s=[[3.0, 4.0]]),
                        registry=registry, params={"initial_bias_sd_m": 0.5, "bias_walk_psd": 1e-4})


def test_depth_bias_truth_is_the_gauges_bias(registry):
    # The source's truth bookkeeping (for NEES) must be the bias the gauge actually added to its samples.
    raw = paper_with_depth(bias_sd_m=0.5)
    kit = make_context(raw, n_runs=4, registry=registry)
    source = DepthBiasAiding(kit.setup())
    measured = kit.sensors["depth"].truth["bias_m"]
    assert np.all(measured != 0.0)
    np.testing.assert_array_equal(source.error_against_truth(kit.truth, 0)["depth_bias"][:, 0], -measured)


def test_sensor_draws_from_its_own_streams(registry):
    # Independent truth: rebuild run 3's draws from the documented streams by hand (navbench.rng), whatever batch.
    kit = make_context(paper_with_depth(), n_runs=4, registry=registry)
    sensor = DepthSensor(rate_hz=5.0, noise_sd_m=0.1, bias_sd_m=0.5)
    data = sensor.measure(kit.truth, kit.streams)
    alone = sensor.measure(kit.truth, kit.streams.subset([3]))
    idx = np.flatnonzero(np.isin(kit.truth.time_s, data.time_s))
    assert data.time_s[0] == pytest.approx(0.2) and idx.size == 50  # t = 0.2, 0.4, … 10 s
    seed, key = kit.streams.master_seed, kit.streams.scenario_key
    bias = 0.5 * run_generator(seed, 3, "depth.bias", key).standard_normal(1)[0]
    noise = 0.1 * run_generator(seed, 3, "depth.noise", key).standard_normal(idx.size)
    expected = kit.truth.pos_e[idx, 2] + bias + noise
    np.testing.assert_allclose(data.values["depth_m"][3], expected, rtol=0, atol=1e-12)  # same float ops
    np.testing.assert_array_equal(alone.values["depth_m"][0], data.values["depth_m"][3])
    assert data.truth["bias_m"][3] == pytest.approx(bias, abs=1e-15)


def test_sensor_noise_statistics(registry):
    # 64 runs x 50 samples: the sample 1σ of (depth − truth − bias) is within 5 % of noise_sd_m (its relative
    # standard error is 1/sqrt(2·3200) = 1.3 %, so 5 % is a 4σ bound); the mean within 4σ/sqrt(3200) of 0.
    kit = make_context(paper_with_depth(), n_runs=64, registry=registry)
    data = DepthSensor(noise_sd_m=0.05, bias_sd_m=1.0).measure(kit.truth, kit.streams)
    idx = np.flatnonzero(np.isin(kit.truth.time_s, data.time_s))
    residual = data.values["depth_m"] - kit.truth.pos_e[idx, 2] - data.truth["bias_m"][:, None]
    assert residual.std() == pytest.approx(0.05, rel=0.05)
    assert abs(residual.mean()) < 4 * 0.05 / np.sqrt(residual.size)
    assert data.truth["bias_m"].std() == pytest.approx(1.0, rel=0.4)  # 64 runs: rel. SE 9 %, 0.4 > 4σ


def test_outages_are_nan_and_invalid(registry):
    kit = make_context(paper_with_depth(), n_runs=2, registry=registry)
    data = DepthSensor(rate_hz=5.0, outages_s=[[2.0, 3.0]]).measure(kit.truth, kit.streams)
    inside = (data.time_s >= 2.0 - 1e-9) & (data.time_s <= 3.0 + 1e-9)  # closed window: 2.0 and 3.0 included
    assert inside.sum() == 6
    assert not data.valid[:, inside].any() and np.isnan(data.values["depth_m"][:, inside]).all()
    assert data.valid[:, ~inside].all() and np.isfinite(data.values["depth_m"][:, ~inside]).all()


@pytest.mark.parametrize(("params", "key"), [
    ({"rate_hz": 0.0}, "sensors.depth.rate_hz"),
    ({"noise_sd_m": -0.1}, "sensors.depth.noise_sd_m"),
    ({"bias_sd_m": -1.0}, "sensors.depth.bias_sd_m"),
    ({"outages_s": [[3.0, 2.0]]}, "sensors.depth.outages_s"),
])
def test_bad_sensor_config_names_the_key(params, key):
    with pytest.raises(ConfigError, match=rf"^{key}"):
        DepthSensor(**params)


def test_rate_off_the_filter_grid_is_rejected(registry):
    # 20 Hz divides the 100 Hz truth grid but not the 50 Hz filter: every other sample would be silently unused.
    scenario = {"scenario": {"filter_rate_hz": 50.0}, "sensors": {"depth": {"rate_hz": 20.0}}}
    setup = RunSetup(1, RunStreams(0, (0,)), scenario, registry)
    with pytest.raises(ConfigError, match=r"^sensors\.depth\.rate_hz = 20\.0: .*filter_rate_hz"):
        DepthAiding(setup)


def test_strategies_are_registered(registry):
    pairs = (("unaided+depth", "unaided"), ("vd-l1+depth", "vd-l1"), ("unaided+depth_bias", "unaided"))
    for strategy_id, base in pairs:
        strategy = resolve_strategy(strategy_id, registry)
        first_party = resolve_strategy(base, registry)
        assert strategy.aiding == (*first_party.aiding, strategy.aiding[-1])  # the first-party list, then depth
        assert strategy.aiding_ids[-1] == strategy_id.split("+")[1]
        assert registry.get("strategy", strategy_id).plugin == "navbench_depth"


@pytest.mark.parametrize(("params", "key"), [
    ({"initial_bias_sd_m": 0.0}, "aiding.depth_bias.initial_bias_sd_m"),
    ({"bias_walk_psd": -1.0}, "aiding.depth_bias.bias_walk_psd"),
])
def test_bad_depth_bias_config_names_the_key(registry, params, key):
    kit = make_context(paper_with_depth(), n_runs=2, registry=registry)
    with pytest.raises(ConfigError, match=rf"^{key} = "):
        DepthBiasAiding(kit.setup(), **params)
