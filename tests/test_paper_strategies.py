"""The paper strategies' configuration against its documented derivation (docs/decisions.md): the VD model-error
noise of ``vd-l0`` … ``vd-l3`` (one setting for every level, the rule of benchmarks/vd-noise-rule.toml), the
inflated variants, and the declared calibration of the baseline (its one changed value reaches the filter's P₀)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from short_scenarios import paper_scenario

from navbench.plugins import load_registry
from navbench.rng import RunStreams
from navbench.simulation.navigation import NavigationSystem
from navbench.simulation.pipeline import get_truth
from navbench.simulation.strategy import resolve_strategy
from navbench.units import MG
from navbench_vehicle_dynamics import aiding as vd

ROOT = Path(__file__).resolve().parents[1]
REGISTRY = load_registry()


def _vd_params(strategy_id: str) -> dict:
    strategy = resolve_strategy(strategy_id, REGISTRY)
    (spec,) = [s for s in strategy.aiding if s.id == "vehicle_dynamics"]
    return dict(spec.params)


def test_the_noise_family_ties_the_omega_psd_to_the_accel_sd():
    assert vd.PAPER_OMEGA_MODEL_PSD == pytest.approx(vd.OMEGA_PSD_PER_ACCEL_VAR * vd.PAPER_ACCEL_MODEL_SD_MPS2**2)
    assert vd.INFLATED_OMEGA_MODEL_PSD == pytest.approx(
        vd.OMEGA_PSD_PER_ACCEL_VAR * vd.INFLATED_ACCEL_MODEL_SD_MPS2**2)
    # The inflated tuning is the one docs/decisions.md derives for the current: ≈ 1 m/s² and ≈ 1e-2 (rad/s²)²/Hz.
    assert vd.INFLATED_ACCEL_MODEL_SD_MPS2 == 1.0 and vd.INFLATED_OMEGA_MODEL_PSD == pytest.approx(1e-2)


@pytest.mark.parametrize("level", [0, 1, 2, 3])
def test_paper_vd_strategies_use_one_setting_for_every_level(level):
    params = _vd_params(f"vd-l{level}")
    assert params["level"] == level
    assert params["accel_model_sd_mps2"] == pytest.approx(vd.PAPER_ACCEL_MODEL_SD_MPS2, rel=1e-12)
    assert params["omega_model_psd"] == pytest.approx(vd.PAPER_OMEGA_MODEL_PSD, rel=1e-12)
    # Nothing beyond the paper: no settling phase, no current estimation, the correlated update on.
    assert not {"settle_s", "estimate_current", "cross_covariance"} & set(params)
    inflated = _vd_params(f"vd-l{level}-inflated")
    assert inflated["level"] == level
    assert inflated["accel_model_sd_mps2"] == pytest.approx(vd.INFLATED_ACCEL_MODEL_SD_MPS2, rel=1e-12)
    assert inflated["omega_model_psd"] == pytest.approx(vd.INFLATED_OMEGA_MODEL_PSD, rel=1e-12)


def test_the_source_defaults_are_the_papers_filter():
    """A plain ``{ id = "vehicle_dynamics", level = 1 }`` is the paper's filter (the settling phase keeps the
    inflated values as its looser default)."""
    import inspect

    defaults = {k: p.default for k, p in inspect.signature(vd.VehicleDynamicsAiding).parameters.items()}
    assert defaults["accel_model_sd_mps2"] == vd.PAPER_ACCEL_MODEL_SD_MPS2
    assert defaults["omega_model_psd"] == vd.PAPER_OMEGA_MODEL_PSD
    assert defaults["settle_s"] == 0.0
    assert defaults["settle_accel_sd_mps2"] == vd.INFLATED_ACCEL_MODEL_SD_MPS2


def test_the_rule_picks_the_smallest_grid_value_with_no_lost_run():
    """The committed rule benchmark (reports/vd-noise-rule, 100 runs per cell): at the chosen s no run of any level
    is lost, and at the next smaller value of the grid some level loses one."""
    cells = pd.read_csv(ROOT / "reports" / "vd-noise-rule" / "cells.csv")
    vd_cells = cells[cells["strategy"].str.startswith("vd-s")].copy()
    vd_cells["s"] = vd_cells["strategy"].str.removeprefix("vd-s").str.replace("p", ".").astype(float)
    lost_by_s = vd_cells.groupby("s")["lost"].sum()
    assert len(vd_cells) == 3 * len(lost_by_s)  # every grid value at the three levels
    grid = sorted(lost_by_s.index)
    chosen = grid.index(min(s for s in grid if abs(s - vd.PAPER_ACCEL_MODEL_SD_MPS2) < 1e-9))
    assert lost_by_s[grid[chosen]] == 0
    assert chosen > 0 and lost_by_s[grid[chosen - 1]] > 0
    # The values above it: none lost either (the rule is a threshold, not a lucky point).
    assert all(lost_by_s[s] == 0 for s in grid[chosen:])


def test_the_decisions_doc_states_the_values():
    text = (ROOT / "docs" / "decisions.md").read_text("utf-8")
    section = text.split("### The paper's VD noise", 1)[1].split("\n## ", 1)[0]
    assert f"s = {vd.PAPER_ACCEL_MODEL_SD_MPS2:g} m/s²" in section
    assert "benchmarks/vd-noise-rule.toml" in section
    calibration = text.split("### Calibrated baseline", 1)[1].split("\n## ", 1)[0]
    assert "0.6 mg" in calibration and "17.62 m" in calibration


def test_the_calibrated_baseline_changes_only_the_accelerometer_bias_prior():
    calibrated = resolve_strategy("unaided-calibrated", REGISTRY)
    matched = resolve_strategy("unaided", REGISTRY)
    assert calibrated.aiding == matched.aiding
    assert dict(calibrated.propagator.params) == {"acc_bias_prior_sd_mg": 0.6}
    # 0.6 mg is the accelerometer's Table II "1σ STD" value, as the paper file gives it.
    import tomllib

    paper = tomllib.loads((ROOT / "benchmarks" / "morgado2014.toml").read_text("utf-8"))
    assert paper["sensors"]["imu"]["acc_noise_sd_mg"] == 0.6
    assert "unaided-calibrated" in paper["matrix"]["strategies"]


def test_the_bias_prior_reaches_the_filters_initial_covariance():
    """P₀ of δb_a is (0.6 mg)² with the calibration and the simulated 12 mg turn-on bias without; δb_ω unchanged."""
    scenario, registry = paper_scenario(duration_s=2.0, name="bias-prior-test")
    truth = get_truth(scenario, registry)
    streams = RunStreams(0, (0, 1), scenario.name)
    p0 = {sid: NavigationSystem(scenario, resolve_strategy(sid, registry), truth, streams, registry).ekf.P
          for sid in ("unaided", "unaided-calibrated")}
    np.testing.assert_allclose(np.diagonal(p0["unaided-calibrated"], axis1=1, axis2=2)[:, 9:12], (0.6 * MG) ** 2,
                               rtol=1e-12)
    np.testing.assert_allclose(np.diagonal(p0["unaided"], axis1=1, axis2=2)[:, 9:12], (12.0 * MG) ** 2, rtol=1e-12)
    np.testing.assert_array_equal(p0["unaided"][:, 12:15, 12:15], p0["unaided-calibrated"][:, 12:15, 12:15])
    np.testing.assert_array_equal(p0["unaided"][:, :9, :9], p0["unaided-calibrated"][:, :9, :9])


@pytest.mark.parametrize("value", [-1.0, "0.6", True, float("inf")])
def test_a_bad_bias_prior_is_one_line(value):
    from navbench.errors import ConfigError
    from navbench.simulation.strategy import strategy_from_mapping

    data = {"propagator": {"id": "strapdown", "acc_bias_prior_sd_mg": value}, "aiding": [{"id": "magnetometer"}]}
    scenario, registry = paper_scenario(duration_s=2.0, name="bias-prior-test")
    with pytest.raises(ConfigError) as info:
        strategy = strategy_from_mapping("x", data, registry)
        NavigationSystem(scenario, strategy, get_truth(scenario, registry), RunStreams(0, (0,), scenario.name),
                         registry)
    assert "acc_bias_prior_sd_mg" in str(info.value) and "\n" not in str(info.value)
