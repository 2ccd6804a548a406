"""Truth generator (navbench.simulation.truth) and the Fig. 3 mission flown by the INFANTE surrogate (its mission)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from navbench.estimation.so3 import euler_from_mat, log_so3, mat_from_euler
from navbench.simulation.truth import ActuatorModel, Current, VehicleState, generate_truth
from navbench.units import DEG, GRAVITY_LISBON
from navbench_infante.mission import TRANSPONDER_E_M, MissionParameters, fly_mission, paper_current

FIN_LIMIT = 20 * DEG


@pytest.fixture(scope="module")
def mission_truth():
    """The paper mission at the default integrator rate (one RK4 step per 100 Hz IMU interval), ~7 s."""
    return fly_mission()


# -------------------------------------------------------------------------------------------------------------------
# Plant-agnostic generator against closed forms
# -------------------------------------------------------------------------------------------------------------------


class _FreePlant:
    """A plant with no forces: body velocity and rate stay constant (a closed-form helix in e)."""

    id = "free"

    def accelerations(self, vel_b, omega_b, mat_eb, fctrl):
        return np.zeros_like(vel_b), np.zeros_like(omega_b)


def _free_run(command, duration_s=20.0, **kwargs):
    u, r = 1.5, 0.2
    init = VehicleState(0.0, np.zeros(3), np.array([u, 0.0, 0.0]), np.eye(3), np.array([0.0, 0.0, r]), np.zeros(1))
    act = ActuatorModel(time_constant_s=(0.1,), lower=(-1.0,), upper=(1.0,))
    return generate_truth(_FreePlant(), lambda state: np.array([command]), init, duration_s, actuators=act,
                          **kwargs), u, r


def test_free_plant_flies_the_closed_form_circle():
    truth, u, r = _free_run(0.5)
    t = truth.time_s
    expected = np.stack([u / r * np.sin(r * t), u / r * (1.0 - np.cos(r * t)), 0 * t], axis=-1)
    # RK4 at h = 0.01 s with r h = 2e-3: global error ~ (r h)⁴ u t ~ 1e-10 m; 1e-8 m is the bound.
    np.testing.assert_allclose(truth.pos_e, expected, atol=1e-8)
    np.testing.assert_allclose(euler_from_mat(truth.mat_eb)[:, 2], np.angle(np.exp(1j * r * t)), atol=1e-9)
    # Exact increments: ∫ω dt = ω dt; ∫f dt with f_b = ω × v_b − Rᵀ g = [0, r u, −g] (no current).
    dt = 0.01
    np.testing.assert_allclose(truth.dtheta_b, np.tile([0, 0, r * dt], (t.size - 1, 1)), atol=1e-14)
    np.testing.assert_allclose(truth.dvel_b, np.tile([0, r * u * dt, -GRAVITY_LISBON * dt], (t.size - 1, 1)),
                               atol=1e-13)
    # First-order actuator lag towards the command: A (1 − exp(−t/τ)). RK4's per-step relative error at |hλ| = 0.1
    # is (hλ)⁵/120 = 8.3e-8; accumulated over k steps it is k·8.3e-8·A·e^{−k hλ}, largest (A·8.3e-8/(e·0.1) =
    # 1.5e-7 for A = 0.5) at k = 10. Bound 3e-7.
    np.testing.assert_allclose(truth.fctrl[:, 0], 0.5 * (1.0 - np.exp(-t / 0.1)), atol=3e-7, rtol=0)
    assert truth.attrs["plant"] == "free" and truth.attrs["integrator_rate_hz"] == 100.0


def test_saturated_command_keeps_the_actuator_within_its_limit():
    truth, *_ = _free_run(5.0, duration_s=2.0)
    assert truth.fctrl.max() <= 1.0 and truth.fctrl[-1, 0] == pytest.approx(1.0, abs=1e-6)


def test_integrator_rate_must_be_a_multiple_of_the_imu_rate():
    with pytest.raises(ValueError):
        _free_run(0.0, duration_s=1.0, integrator_rate_hz=150.0)


def test_current_convention_and_ramp():
    """'From 110°' (paper §V-A): the water flows towards 290°, i.e. mostly west (−y) and a little north."""
    current = paper_current()
    full = current.velocity_e(150.0)
    np.testing.assert_allclose(full, 0.1 * np.array([np.cos(290 * DEG), np.sin(290 * DEG), 0.0]), atol=1e-15)
    assert full[1] < 0.0 < full[0]
    for t in (0.0, 124.9, 125.0, 185.0, 190.0):
        np.testing.assert_array_equal(current.velocity_e(t), 0.0)
    # The derivative is the analytic derivative of the ramp (central difference, h = 1e-6 s: error ~h² ~ 1e-12).
    for t in (125.3, 125.9, 184.4):
        fd = (current.velocity_e(t + 1e-6) - current.velocity_e(t - 1e-6)) / 2e-6
        np.testing.assert_allclose(current.acceleration_e(t), fd, atol=1e-8)


# -------------------------------------------------------------------------------------------------------------------
# The mission
# -------------------------------------------------------------------------------------------------------------------


def test_mission_is_finite_and_actuators_within_limits(mission_truth):
    tr = mission_truth
    assert tr.time_s.size == 20001 and tr.dtheta_b.shape == (20000, 3)
    for name in ("pos_e", "vel_e", "vel_b", "mat_eb", "omega_b", "acc_b", "specific_force_b", "fctrl",
                 "dtheta_b", "dvel_b"):
        assert np.all(np.isfinite(getattr(tr, name))), name
    assert np.abs(tr.fctrl[:, :4]).max() <= FIN_LIMIT
    n_max = tr.attrs["actuator_model"]["upper"][4]
    assert tr.fctrl[:, 4].min() >= 0.0 and tr.fctrl[:, 4].max() <= n_max
    assert tr.attrs["plant"] == "infante" and tr.attrs["mission"]["duration_s"] == 200.0
    assert tr.attrs["integrator_rate_hz"] == 100.0


def test_mission_speed_and_depth_profile(mission_truth):
    tr = mission_truth
    t, depth = tr.time_s, tr.pos_e[:, 2]
    speed = np.linalg.norm(tr.vel_b, axis=1)
    assert 1.9 < speed.mean() < 2.1 and speed.min() > 1.8 and speed.max() < 2.2  # "≈ 2 m/s"
    assert depth[0] == 10.0
    # "Goes slightly up": about 2 m, before the dive starts at 40 s.
    rise = depth[(t > 10) & (t < 40)]
    assert 7.5 < rise.min() < 8.6
    # "Dives at a constant rate": linear fit of the depth after the pitch-down transient.
    late = t > 60
    slope, _ = np.polyfit(t[late], depth[late], 1)
    assert slope == pytest.approx(0.2, rel=0.05)
    pitch = euler_from_mat(tr.mat_eb)[:, 1]
    assert pitch[late].mean() < -3 * DEG  # nose down while diving


def test_mission_weaves_and_passes_the_transponder(mission_truth):
    tr = mission_truth
    yaw = np.unwrap(euler_from_mat(tr.mat_eb)[:, 2])
    weave = yaw[tr.time_s > 20]
    assert 20 * DEG < weave.max() < 30 * DEG and -30 * DEG < weave.min() < -20 * DEG  # ±25° command
    yaw_rate_sign_changes = np.count_nonzero(np.diff(np.sign(np.diff(weave))) != 0)
    assert yaw_rate_sign_changes >= 8  # 40 s period over 180 s: ≥ 8 extrema
    distance = np.linalg.norm(tr.pos_e - np.array(TRANSPONDER_E_M), axis=1)
    assert distance.min() < 250.0 and distance.max() < 500.0  # "within a few hundred metres", as in Fig. 3


def test_mission_increments_are_consistent_with_the_kinematics(mission_truth):
    tr = mission_truth
    mat, dth, dv = tr.mat_eb, tr.dtheta_b, tr.dvel_b
    # Attitude: R_kᵀ R_k+1 = exp(dθ) up to the coning term ~|ω||Δω| dt²/12 < 1e-9 rad here.
    att = log_so3(np.swapaxes(mat[:-1], 1, 2) @ mat[1:]) - dth
    assert np.abs(att).max() < 1e-8
    # Velocity: Δv_e = R_k (dv + ½ dθ × dv) + g dt up to sculling/rotation terms of third order (~1e-7 m/s);
    # a missing ω × v, gravity or current-acceleration term would show as ≥ 1e-3 m/s per step.
    comp = dv + 0.5 * np.cross(dth, dv)
    resid = tr.vel_e[1:] - tr.vel_e[:-1] - np.einsum("kij,kj->ki", mat[:-1], comp)
    resid[:, 2] -= GRAVITY_LISBON * 0.01
    assert np.abs(resid).max() < 1e-6
    # Sample-time identities: f_b = v̇_b + ω × v_b − Rᵀ g, and v_e = R v_b (float rounding only).
    gravity_b = GRAVITY_LISBON * mat[:, 2, :]
    expected_f = tr.acc_b + np.cross(tr.omega_b, tr.vel_b) - gravity_b
    np.testing.assert_allclose(tr.specific_force_b, expected_f, atol=1e-12)
    np.testing.assert_allclose(tr.vel_e, np.einsum("kij,kj->ki", mat, tr.vel_b), atol=1e-12)


def test_mission_current_window(mission_truth):
    tr = mission_truth
    on = (tr.time_s > 126) & (tr.time_s < 184)
    np.testing.assert_allclose(np.linalg.norm(tr.current_e[on], axis=1), 0.1, atol=1e-15)
    assert np.all(tr.current_e[(tr.time_s <= 125) | (tr.time_s >= 185)] == 0.0)


def test_current_carries_the_vehicle_and_reaches_the_accelerometer():
    """Eq. (21): the plant sees v_r, so a force-free vehicle keeps v_r and drifts with the water; the IMU feels v̇_c."""
    u = 1.5
    current = Current(speed_mps=0.1, from_direction_deg=110.0, start_s=1.0, end_s=3.0, ramp_s=0.5)
    init = VehicleState(0.0, np.zeros(3), np.array([u, 0.0, 0.0]), np.eye(3), np.zeros(3), np.zeros(1))
    act = ActuatorModel(time_constant_s=(0.1,), lower=(-1.0,), upper=(1.0,))
    tr = generate_truth(_FreePlant(), lambda s: np.zeros(1), init, 4.0, actuators=act, current=current)
    # ∫v_c dt by adaptive quadrature, split at the ramp kinks (the ramps are only C¹), accurate to ~1e-15 m.
    speed_along = lambda s: current.velocity_e(s) @ current.direction_e  # noqa: E731
    kinks = [1.0, 1.5, 2.5, 3.0]
    drift = np.array([quad(speed_along, 0.0, t, points=[k for k in kinks if k < t] or None, epsabs=1e-15,
                           epsrel=1e-13, limit=200)[0] for t in tr.time_s])
    expected = np.stack([u * tr.time_s, 0 * tr.time_s, 0 * tr.time_s], axis=-1) + drift[:, None] * current.direction_e
    # RK4 of this drift is Simpson's rule per step: error ~h⁵ v_c⁽⁴⁾/2880 ~ 1e-12 m per step; bound 1e-9 m.
    np.testing.assert_allclose(tr.pos_e, expected, atol=1e-9)
    np.testing.assert_allclose(tr.vel_e, u * np.array([1.0, 0, 0]) + tr.current_e, atol=1e-14)
    # R = I: ∫f dt = Δv_c − g dt e_z over each interval, exactly (fundamental theorem; RK4 error ~h⁵ v_c⁽⁵⁾).
    dv_expected = np.diff(tr.current_e, axis=0)
    dv_expected[:, 2] -= GRAVITY_LISBON * 0.01
    np.testing.assert_allclose(tr.dvel_b, dv_expected, atol=1e-10)


def test_four_times_finer_integration_agrees():
    """A 60 s mission with the rise, the weave, the pitch-down and a current pulse: 100 Hz RK4 vs 400 Hz."""
    mission = MissionParameters(duration_s=60.0, dive_start_s=30.0)
    current = Current(speed_mps=0.1, from_direction_deg=110.0, start_s=40.0, end_s=50.0, ramp_s=1.0)
    coarse = fly_mission(mission, current=current)
    fine = fly_mission(mission, current=current, integrator_rate_hz=400.0)
    # Measured differences: position 3e-8 m, velocity 6e-9 m/s, attitude 8e-10 rad, dθ 4e-10 rad, dv 2e-9 m/s.
    # Bounds 10x above those: any real integration or hold-timing error is orders of magnitude larger, and all of
    # them are far below the sensor noises (0.6 mg·0.01 s = 6e-5 m/s per increment, USBL 0.3 m).
    bounds = {"pos_e": 3e-7, "vel_e": 6e-8, "omega_b": 1.5e-7, "fctrl": 1e-6, "dtheta_b": 4e-9, "dvel_b": 2e-8}
    for name, bound in bounds.items():
        assert np.abs(getattr(coarse, name) - getattr(fine, name)).max() < bound, name
    att = log_so3(coarse.mat_eb @ np.swapaxes(fine.mat_eb, 1, 2))
    assert np.abs(att).max() < 8e-9
    assert fine.attrs["integrator_rate_hz"] == 400.0


def test_initial_attitude_and_heading():
    """mat_from_euler/Shepperd round trip through the generator's quaternion state at an arbitrary attitude."""
    euler = np.array([10.0, -20.0, 135.0]) * DEG
    init = VehicleState(0.0, np.zeros(3), np.zeros(3), mat_from_euler(euler), np.zeros(3), np.zeros(1))
    act = ActuatorModel(time_constant_s=(0.1,), lower=(-1.0,), upper=(1.0,))
    truth = generate_truth(_FreePlant(), lambda s: np.zeros(1), init, 0.02, actuators=act)
    np.testing.assert_allclose(truth.mat_eb[0], mat_from_euler(euler), atol=1e-14)
