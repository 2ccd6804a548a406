"""The ``estimator`` component kind: the paper's EKF registered by a plugin as the default, a fourth estimator added
by a test plugin without touching the core, the conformance kit's estimator check (and that it fails on wrong
filters), and the strategy key ``estimator`` (validated up front; a strategy without it keeps its cell hash)."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from short_scenarios import TINY_SCENARIO, paper_scenario

from navbench.errors import ConfigError
from navbench.estimation.ekf import ErrorStateEKF
from navbench.plugins import load_registry
from navbench.simulation.pipeline import run_strategy
from navbench.simulation.strategy import resolve_strategy, strategy_from_mapping
from navbench.study.matrix import load_matrix
from navbench.testing import check_estimator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fake_plugins" / "estimator"))
import navbench_fake_dense_ekf  # noqa: E402  (the test plugin: a dense EKF)


@pytest.fixture(scope="module")
def registry():
    return load_registry(extra_plugins=[navbench_fake_dense_ekf])


def test_the_paper_ekf_is_the_default_estimator_and_navbench_plugins_lists_it():
    first_party = load_registry()
    assert first_party.ids("estimator") == ["ekf", "iekf", "ukf"] and first_party.default("estimator") == "ekf"
    component = first_party.get("estimator", "ekf")
    assert component.obj is ErrorStateEKF and component.plugin == "navbench_ekf"
    listed = subprocess.run([sys.executable, "-m", "navbench.cli", "plugins", "--json"], capture_output=True,
                            text=True, timeout=120, check=True)
    rows = [row for row in json.loads(listed.stdout) if row["kind"] == "estimator"]
    assert [(row["id"], row["module"]) for row in rows] == [("ekf", "navbench_ekf"), ("iekf", "navbench_iekf"),
                                                        ("ukf", "navbench_ukf")]


def test_a_plugin_adds_an_estimator_without_touching_the_core(registry):
    """The test plugin's dense EKF is registered, passes the kit's check, and, named by a strategy, steps the
    paper's VD filter like the core's EKF: the same maths (the same third-order discretisation, the correlated
    update of Simon §7.1) in another arithmetic order, so the recorded errors agree to float32 rounding (≤ 1e-6
    relative over 4 s) — and both differ from the unaided filter's by far more."""
    assert registry.ids("estimator") == ["dense_ekf", "ekf", "iekf", "ukf"]
    check_estimator(navbench_fake_dense_ekf.DenseEKF)
    scenario, _ = paper_scenario(duration_s=4.0, name="estimators-test")
    base = resolve_strategy("vd-l1", registry)
    dense = strategy_from_mapping("vd-l1-dense", {**base.to_dict(), "estimator": {"id": "dense_ekf"}}, registry)
    runs = (0, 1, 2)
    ref = run_strategy(scenario, base, registry, runs, master_seed=5)
    got = run_strategy(scenario, dense, registry, runs, master_seed=5)
    assert got.attrs["estimator"] == "dense_ekf" and ref.attrs["estimator"] == "ekf"
    for name in ("pos_err", "vel_err", "att_err", "pos_sd", "att_sd", "nees"):
        np.testing.assert_allclose(got.arrays[name], ref.arrays[name], rtol=1e-6, atol=1e-9, err_msg=name)
    for source in ref.nis:
        np.testing.assert_allclose(got.nis[source], ref.nis[source], rtol=1e-6, atol=1e-9, err_msg=source)
    unaided = run_strategy(scenario, resolve_strategy("unaided", registry), registry, runs, master_seed=5)
    assert np.abs(unaided.arrays["vel_err"] - ref.arrays["vel_err"]).max() > 1e-3


class _NoCrossCovariance(ErrorStateEKF):
    """Wrong: drops the residuals' cross-covariance M (a plain update where the correlated one is due)."""

    def update(self, result):
        return super().update(dataclasses.replace(result, cross_cov={}))


class _LongerStep(ErrorStateEKF):
    """Wrong: predicts over 1 % more than dt."""

    def predict(self, model, dt):
        super().predict(model, 1.01 * dt)


class _RaisesOnNaN(navbench_fake_dense_ekf.DenseEKF):
    """Wrong: refuses a broken covariance with an exception instead of freezing the run."""

    def predict(self, model, dt):
        if not np.isfinite(self.P).all():
            raise FloatingPointError("NaN in P")
        super().predict(model, dt)


@pytest.mark.parametrize(("factory", "message"), [
    (_NoCrossCovariance, r"update 2: nis: largest difference"),
    (_LongerStep, r"variances\(\) after the updates"),
    (_RaisesOnNaN, r"a run with a NaN in P0 raised FloatingPointError"),
])
def test_the_kit_check_fails_on_a_wrong_estimator(factory, message):
    with pytest.raises(AssertionError, match=message):
        check_estimator(factory)


def test_a_strategy_without_an_estimator_keeps_its_cell_hash():
    """Registered strategies name no estimator, so their recorded form and the cell hashes are those from before the
    estimator kind: the committed paper report's hashes are the plan's (a regenerated report would be needed if
    not). Naming the default explicitly is a different cell (recorded with the key), with the same numbers."""
    registry = load_registry()
    plan = load_matrix("morgado2014", registry, workers=2)
    provenance = json.loads((ROOT / "reports" / "morgado2014" / "provenance.json").read_text())
    assert {c.id: c.hash for c in plan.cells} == provenance["cell_hashes"]
    assert all("estimator" not in c.strategy.to_dict() for c in plan.cells)

    base = resolve_strategy("unaided", registry)
    named = strategy_from_mapping("unaided", {**base.to_dict(), "estimator": {"id": "ekf"}}, registry)
    assert named.to_dict()["estimator"] == {"id": "ekf"} and base.estimator is None
    scenario, _ = paper_scenario(duration_s=2.0, name="estimators-hash")
    a = run_strategy(scenario, base, registry, (0, 1), master_seed=2)
    b = run_strategy(scenario, named, registry, (0, 1), master_seed=2)
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)


MATRIX = TINY_SCENARIO + """
[matrix]
strategies = ["unaided", "mine"]
runs = 2
settle_s = 1.0
[strategies.mine]
aiding = [{ id = "usbl_tight" }, { id = "magnetometer" }]
"""


@pytest.mark.parametrize(("estimator", "error"), [
    ('{ id = "pf" }', r"'mine': unknown estimator 'pf'; registered estimator ids: dense_ekf, ekf, iekf, ukf$"),
    ('{ id = "ekf", layout = 3 }', r"'mine': strategies\.mine\.estimator\.layout = 3: set by navbench itself "
                                   r"\(layout, P0, n_runs are not strategy parameters\)"),
    ('{ id = "ekf", lanes = 3 }', r"'mine': unknown key strategies\.mine\.estimator\.lanes = 3; allowed keys in "
                                  r"\[strategies\.mine\.estimator\]: backend, chunk_runs, pd_check_every;"),
    ('{ id = "ekf", backend = "fortran" }', r"^cell 'mine': strategies\.mine\.estimator: 'ekf' refused "
                                            r"\{'backend': 'fortran'\}: unknown EKF backend 'fortran'"),
    ('{ id = "dense_ekf", discretization = "euler" }', r"^cell 'mine': strategies\.mine\.estimator: 'dense_ekf' "
                                                       r"refused .*expected 'taylor' or 'van_loan'$"),
    ('"dense_ekf"', None),
])
def test_a_bad_estimator_is_one_config_error_before_anything_runs(registry, estimator, error):
    from navbench.study.matrix import resolve_matrix

    raw = tomllib.loads(MATRIX.replace('aiding = [', f'estimator = {estimator}\naiding = ['))
    if error is None:
        plan = resolve_matrix(raw, registry, "m.toml")
        assert plan.cell("mine").strategy.estimator.id == "dense_ekf"
        return
    with pytest.raises(ConfigError) as info:
        resolve_matrix(raw, registry, "m.toml")
    assert re.search(error, str(info.value)), str(info.value)
    assert "\n" not in str(info.value)  # one line


@pytest.fixture(scope="module")
def short_paper():
    return paper_scenario(duration_s=6.0, name="estimators-test")


@pytest.mark.parametrize("estimator", ["ukf", "iekf"])
def test_the_first_party_estimators_step_the_paper_filters(short_paper, estimator):
    """Named by a strategy, the UKF (its prediction through the strapdown's propagate_errors) and the IEKF (its
    reset_at and nees_at) run the paper's baseline and VD filter through the loop without losing a run, with a
    finite NEES, close to the EKF (the same data and updates: they differ at second order, < 5 % in position RMS
    over 6 s) but not equal to it."""
    scenario, registry = short_paper
    for sid in ("unaided", "vd-l1"):
        base = resolve_strategy(sid, registry)
        other = strategy_from_mapping(f"{sid}-{estimator}", {**base.to_dict(), "estimator": {"id": estimator}},
                                      registry)
        a = run_strategy(scenario, base, registry, (0, 1, 2), master_seed=7)
        b = run_strategy(scenario, other, registry, (0, 1, 2), master_seed=7)
        assert not b.diverged.any() and b.attrs["estimator"] == estimator
        assert np.isfinite(b.arrays["nees"]).all()
        rms_a, rms_b = (np.sqrt(np.mean(r.arrays["pos_err"][:, 1:].astype(float) ** 2)) for r in (a, b))
        assert abs(rms_b / rms_a - 1.0) < 0.05, (sid, rms_a, rms_b)
        assert not np.array_equal(a.arrays["pos_err"], b.arrays["pos_err"])
