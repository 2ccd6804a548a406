"""The observability view against closed forms: the Gramian of a static range and of a constant-velocity track, and
on the real components, the magnetometer's blind rotation about the field and the USBL outages' blind position."""

from __future__ import annotations

import numpy as np
import pytest
from short_scenarios import paper_scenario

from navbench.simulation.strategy import strategy_from_mapping
from navbench.study.observability import (
    describe_direction,
    information_matrix,
    record_linearization,
    window_information,
)


def test_a_static_range_informs_its_line_of_sight_only():
    """K ranges from a fixed point, no motion (Φ = I): I = K u uᵀ / σ², so two zero eigenvalues (the tangential plane)
    and K/σ² along u."""
    u = np.array([1.0, 2.0, 2.0]) / 3.0
    K, sigma = 50, 0.3
    phi = np.broadcast_to(np.eye(3), (K, 3, 3))
    updates = [(k, u[None, :], np.array([[sigma**2]])) for k in range(K)]
    info = information_matrix(phi, updates, 0, K)
    np.testing.assert_allclose(info, K * np.outer(u, u) / sigma**2, rtol=1e-12, atol=1e-12)
    values, vectors = np.linalg.eigh(info)
    np.testing.assert_allclose(values[:2], 0.0, atol=1e-9)
    assert abs(abs(vectors[:, 2] @ u) - 1.0) < 1e-12


def test_a_constant_velocity_track_matches_its_closed_form():
    """State (p, v), Φ = [[1, dt], [0, 1]], a position fix at every step k = 1 … K: about the state before step 1,
    H Φ(t_k) = [1, k dt], so I = Σ [1, k dt]ᵀ [1, k dt] / σ². A window that starts later is about the later state."""
    dt, K, sigma = 0.1, 40, 2.0
    phi = np.broadcast_to(np.array([[1.0, dt], [0.0, 1.0]]), (K, 2, 2))
    updates = [(k, np.array([[1.0, 0.0]]), np.array([[sigma**2]])) for k in range(K)]
    k = np.arange(1, K + 1)
    expected = np.array([[K, dt * k.sum()], [dt * k.sum(), dt**2 * (k**2).sum()]]) / sigma**2
    np.testing.assert_allclose(information_matrix(phi, updates, 0, K), expected, rtol=1e-12)
    k = np.arange(1, K - 10 + 1)
    later = np.array([[len(k), dt * k.sum()], [dt * k.sum(), dt**2 * (k**2).sum()]]) / sigma**2
    np.testing.assert_allclose(information_matrix(phi, updates, 10, K), later, rtol=1e-12)


def test_describe_direction_names_the_largest_components():
    labels = ["att.n", "att.e", "att.d"]
    assert describe_direction(np.array([0.0, -0.6, -0.8]), labels) == "0.80 att.d + 0.60 att.e"
    assert describe_direction(np.array([0.6, 0.0, -0.8]), labels, keep=0.5) == "0.80 att.d"


@pytest.fixture(scope="module")
def mission():
    scenario, registry = paper_scenario(duration_s=12.0, name="observability-test")
    return scenario, registry


def test_the_magnetometer_cannot_see_a_rotation_about_the_field(mission):
    """A magnetometer alone: H_att = −[m_e×] (and the flat-earth INS keeps δλ's own dynamics zero), so the rotation
    error about the field direction m̂_e carries no information in any window, exactly, while the two rotations
    across the field are well determined; and nothing is learnt about position."""
    scenario, registry = mission
    strategy = strategy_from_mapping("mag-only", {"aiding": [{"id": "magnetometer"}]}, registry)
    lin = record_linearization(scenario, strategy, registry, seed=3)
    field = np.asarray(scenario.data["sensors"]["magnetometer"]["field_e_nt"], float)
    along = field / np.linalg.norm(field)
    across = np.cross(along, [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    att = lin.layout.slice("att")
    for window in window_information(lin, [(0.0, 4.0), (4.0, 12.0)]):
        v_along, v_across = np.zeros(lin.layout.size), np.zeros(lin.layout.size)
        v_along[att], v_across[att] = along, across
        scale = window.eigenvalues[-1]
        assert v_along @ window.scaled @ v_along < 1e-12 * scale  # blind (rounding only)
        assert v_across @ window.scaled @ v_across > 1e3  # a thousand prior variances
        np.testing.assert_allclose(window.sd_ratio[lin.layout.slice("pos")], 1.0, atol=1e-12)


def test_usbl_outages_leave_position_unobserved_and_fixes_observe_it(mission):
    """The paper's unaided filter with an outage window: in it, the magnetometer alone, so position keeps exactly its
    prior (ratio 1); over the fixes around it, every position axis is determined to better than half its prior."""
    _, registry = mission
    outage_scenario, _ = paper_scenario(duration_s=12.0, name="observability-test", usbl__outages_s=[[5.5, 9.5]])
    strategy = strategy_from_mapping("u", {"aiding": [{"id": "usbl_tight"}, {"id": "magnetometer"}]}, registry)
    lin = record_linearization(outage_scenario, strategy, registry, seed=3)
    fixes, outage = window_information(lin, [(0.0, 5.0), (5.6, 9.4)])
    pos = lin.layout.slice("pos")
    assert (fixes.sd_ratio[pos] < 0.5).all(), fixes.sd_ratio[pos]
    np.testing.assert_allclose(outage.sd_ratio[pos], 1.0, atol=1e-12)


def test_an_estimator_that_propagates_itself_is_recorded_too(mission):
    """The recorder passes the loop's nonlinear prediction through (the UKF's) and still keeps the filter's
    linearisation: one Φ per step and the same applied updates as under the EKF, on the same run."""
    scenario, registry = mission
    aiding = [{"id": "usbl_tight"}, {"id": "magnetometer"}]
    ekf = record_linearization(scenario, strategy_from_mapping("e", {"aiding": aiding}, registry), registry, seed=3)
    ukf = record_linearization(scenario, strategy_from_mapping("u", {"aiding": aiding, "estimator": {"id": "ukf"}},
                                                               registry), registry, seed=3)
    assert ukf.phi.shape == ekf.phi.shape == (600, 15, 15)
    assert [k for k, _, _ in ukf.updates] == [k for k, _, _ in ekf.updates]
