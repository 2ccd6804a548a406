"""Sensor plugins: imu, magnetometer, usbl, actuators (noise statistics, geometry, sampling, reproducibility, config).

The truth is a closed-form steady level turn (constant surge speed and yaw rate at constant depth), for which every
Truth field, including the exact IMU increments, is known analytically. Statistical tests use fixed seeds; their
bounds are set so a correct implementation fails with probability ~1e-6 for *any* seed, while a wrong scale (e.g.
σ·√dt instead of σ·dt, mg taken as 1e-3 m/s², a missing √2) fails by orders of magnitude.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from navbench.errors import ConfigError
from navbench.protocols import Truth
from navbench.registry import Registry
from navbench.rng import RunStreams
from navbench_actuators import ActuatorSensor
from navbench_imu import ImuSensor, random_walk_psd, white_noise_psd
from navbench_magnetometer import MagnetometerSensor
from navbench_usbl import UsblSensor, geometry

SEED = 20140101
G = 9.8006
SPEED_MPS = 1.5
YAW_RATE_RPS = 0.05
DEPTH_M = 10.0
# Two-sided false-alarm probability of every chi-square bound, and the matching normal quantile for means.
P_FALSE = 1e-6
Z_FALSE = 5.0  # P(|N(0,1)| > 5) = 5.7e-7 ≈ P_FALSE
PAIRS = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]  # the documented RDOA order, written out independently


def level_turn_truth(duration_s: float, dt_s: float = 0.01) -> Truth:
    """Steady level turn: yaw ψ = r t, body velocity [V, 0, 0], radius V / r, depth 10 m, closed form."""
    n = int(round(duration_s / dt_s)) + 1
    t = np.arange(n) * dt_s
    yaw = YAW_RATE_RPS * t
    radius = SPEED_MPS / YAW_RATE_RPS
    pos_e = np.stack([radius * np.sin(yaw), radius * (1.0 - np.cos(yaw)), np.full(n, DEPTH_M)], axis=-1)
    vel_e = np.stack([SPEED_MPS * np.cos(yaw), SPEED_MPS * np.sin(yaw), np.zeros(n)], axis=-1)
    mat_eb = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    omega_b = np.tile([0.0, 0.0, YAW_RATE_RPS], (n, 1))
    # f = dv/dt + ω × v − g in b: the centripetal ω × v = [0, rV, 0] and gravity [0, 0, g] (NED, z down).
    specific_force_b = np.tile([0.0, YAW_RATE_RPS * SPEED_MPS, -G], (n, 1))
    fctrl = np.stack([0.1 * np.sin(0.3 * t), -0.05 * np.cos(0.2 * t), 0.02 * np.sin(t), 0.15 * np.sin(0.1 * t),
                      100.0 + 5.0 * np.sin(0.05 * t)], axis=-1)
    return Truth(
        time_s=t, pos_e=pos_e, vel_e=vel_e, vel_b=np.tile([SPEED_MPS, 0.0, 0.0], (n, 1)), mat_eb=mat_eb,
        omega_b=omega_b, acc_b=np.zeros((n, 3)), specific_force_b=specific_force_b, fctrl=fctrl,
        current_e=np.zeros((n, 3)),
        # ω_b and f_b are constant in b, so the exact increments are ω dt and f dt.
        dtheta_b=omega_b[1:] * dt_s, dvel_b=specific_force_b[1:] * dt_s,
    )


@pytest.fixture(scope="module")
def truth_200s() -> Truth:
    return level_turn_truth(200.0)


@pytest.fixture(scope="module")
def truth_10s() -> Truth:
    return level_turn_truth(10.0)


def streams(n_runs: int, seed: int = SEED) -> RunStreams:
    return RunStreams(seed, tuple(range(n_runs)), scenario_key="test_sensors")


def assert_sd(samples: np.ndarray, sd: float) -> None:
    """Zero-mean samples have 1σ ``sd``: Σx²/σ² ~ χ²_n inside its two-sided 1 − P_FALSE interval, |mean| < 5σ/√n."""
    x = np.ravel(samples) / sd
    n = x.size
    stat = float(x @ x)
    lo, hi = chi2.ppf(P_FALSE / 2, n), chi2.ppf(1 - P_FALSE / 2, n)
    assert lo < stat < hi, f"sample sd {sd * math.sqrt(stat / n):.4g} vs {sd:.4g} (n = {n}): χ² ∉ [{lo:.0f}, {hi:.0f}]"
    assert abs(x.mean()) < Z_FALSE / math.sqrt(n), f"sample mean {x.mean() * sd:.3g} (1σ of the mean {sd / n**0.5:.3g})"


def assert_uncorrelated(a: np.ndarray, b: np.ndarray) -> None:
    """Sample correlation of independent zero-mean series: ~N(0, 1/n), so |ρ̂| < 5/√n."""
    a, b = np.ravel(a), np.ravel(b)
    rho = float(a @ b) / math.sqrt(float(a @ a) * float(b @ b))
    assert abs(rho) < Z_FALSE / math.sqrt(a.size), f"correlation {rho:.4f} with n = {a.size}"


def assert_covariance(samples: np.ndarray, cov: np.ndarray) -> None:
    """Sample covariance ``(1/n) Σ x xᵀ`` of zero-mean Gaussian ``samples`` (n, m) vs ``cov`` (m, m), entrywise.

    Each entry's estimator has variance ``(C_ii C_jj + C_ij²) / n``; a 5σ bound per entry keeps the family-wise false
    alarm over m² = 100 entries below 1e-4.
    """
    n = samples.shape[0]
    sample_cov = samples.T @ samples / n
    sd = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / n)
    excess = np.abs(sample_cov - cov) / sd
    worst = np.unravel_index(excess.argmax(), excess.shape)
    assert np.all(excess < Z_FALSE), f"worst entry {worst}: {excess.max():.1f}σ"


# ------------------------------------------------------------------------------------------------------------------
# Registration
# ------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("module", "sensor_id", "cls"), [
    ("navbench_imu", "imu", ImuSensor), ("navbench_magnetometer", "magnetometer", MagnetometerSensor),
    ("navbench_usbl", "usbl", UsblSensor), ("navbench_actuators", "actuators", ActuatorSensor),
])
def test_plugins_register_their_sensor(module, sensor_id, cls):
    registry = Registry()
    __import__(module).navbench_register(registry)
    assert registry.get("sensor", sensor_id).obj is cls
    assert cls.name == sensor_id


# ------------------------------------------------------------------------------------------------------------------
# IMU
# ------------------------------------------------------------------------------------------------------------------


def test_imu_noise_params_in_si():
    noise = ImuSensor().noise
    # Table II in SI, converted here by hand: 1 mg = 9.80665e-3 m/s², 1 deg/s = π/180 rad/s.
    assert noise.acc_noise_sd == pytest.approx(0.6 * 9.80665e-3, rel=1e-15)
    assert noise.acc_bias_sd == pytest.approx(12.0 * 9.80665e-3, rel=1e-15)
    assert noise.gyro_noise_sd == pytest.approx(0.05 * math.pi / 180.0, rel=1e-15)
    assert noise.gyro_bias_sd == pytest.approx(5.0 * math.pi / 180.0, rel=1e-15)
    assert noise.acc_bias_walk_sd == pytest.approx(0.01 * 9.80665e-3, rel=1e-15)
    assert noise.gyro_bias_walk_sd == pytest.approx(0.001 * math.pi / 180.0, rel=1e-15)
    assert noise.acc_noise_psd(0.01) == pytest.approx(noise.acc_noise_sd**2 * 0.01, rel=1e-15)
    psd = noise.psd(0.01)
    np.testing.assert_allclose(psd["gyro_noise"], np.full(3, white_noise_psd(noise.gyro_noise_sd, 0.01)), rtol=1e-15)
    np.testing.assert_allclose(psd["acc_bias_walk"], np.full(3, random_walk_psd(noise.acc_bias_walk_sd)), rtol=1e-15)


def test_imu_without_errors_reproduces_the_truth_increments(truth_10s):
    data = ImuSensor(acc_bias_sd_mg=0.0, acc_noise_sd_mg=0.0, gyro_bias_sd_dps=0.0, gyro_noise_sd_dps=0.0,
                     acc_bias_walk_mg_per_sqrt_s=0.0, gyro_bias_walk_dps_per_sqrt_s=0.0).measure(truth_10s, streams(3))
    assert data.values["dvel_b"].shape == (3, truth_10s.time_s.size - 1, 3)
    np.testing.assert_array_equal(data.values["dvel_b"],
                                  np.broadcast_to(truth_10s.dvel_b, (3, *truth_10s.dvel_b.shape)))
    np.testing.assert_array_equal(data.values["dtheta_b"],
                                  np.broadcast_to(truth_10s.dtheta_b, (3, *truth_10s.dtheta_b.shape)))
    np.testing.assert_array_equal(data.time_s, truth_10s.time_s[1:])  # an increment is stamped at its interval's end
    assert data.valid.all()


def imu_residual_noise(data, truth, key, bias_key, dt_s):
    """The white rate noise the IMU added: (Δ − Δ_true) / dt − b (N, T − 1, 3)."""
    return (data.values[key] - getattr(truth, key)) / dt_s - data.truth[bias_key]


def test_imu_white_noise_matches_table_ii(truth_10s):
    sensor = ImuSensor()
    dt_s = 0.01
    data = sensor.measure(truth_10s, streams(20))  # 20 runs x 1000 intervals x 3 axes = 60000 samples per sensor
    acc = imu_residual_noise(data, truth_10s, "dvel_b", "bias_acc_b", dt_s)
    gyro = imu_residual_noise(data, truth_10s, "dtheta_b", "bias_gyro_b", dt_s)
    assert_sd(acc, 0.6e-3 * 9.80665)  # 0.6 mg per sample
    assert_sd(gyro, 0.05 * math.pi / 180.0)  # 0.05 deg/s per sample
    # White: uncorrelated between consecutive samples, and accelerometer vs gyro.
    assert_uncorrelated(acc[:, 1:], acc[:, :-1])
    assert_uncorrelated(gyro[:, 1:], gyro[:, :-1])
    assert_uncorrelated(acc, gyro)
    # The PSD helper is what a filter integrating the noise needs: K summed increment noises (dt · n each) have
    # variance PSD · K dt. 10 windows of 100 samples per run and axis = 600 window sums.
    vel_walk = (acc * dt_s).reshape(20, 10, 100, 3).sum(axis=2)
    assert_sd(vel_walk, math.sqrt(sensor.noise.acc_noise_psd(dt_s) * 100 * dt_s))


def test_imu_turn_on_bias_matches_table_ii():
    truth = level_turn_truth(1.0)
    data = ImuSensor().measure(truth, streams(400))  # 400 runs x 3 axes = 1200 turn-on biases per sensor
    assert data.truth["bias_acc_b"].shape == (400, 100, 3)
    assert_sd(data.truth["bias_acc_b"][:, 0], 12e-3 * 9.80665)
    assert_sd(data.truth["bias_gyro_b"][:, 0], 5.0 * math.pi / 180.0)
    assert_uncorrelated(data.truth["bias_acc_b"][:, 0], data.truth["bias_gyro_b"][:, 0])


def test_imu_bias_random_walk(truth_10s):
    sensor = ImuSensor(acc_bias_walk_mg_per_sqrt_s=0.02, gyro_bias_walk_dps_per_sqrt_s=0.003)
    data = sensor.measure(truth_10s, streams(100))
    dt_s = 0.01
    for key, walk_sd in (("bias_acc_b", 0.02e-3 * 9.80665), ("bias_gyro_b", 0.003 * math.pi / 180.0)):
        bias = data.truth[key]
        # Steps of σ_w √dt (100 runs x 999 steps x 3 axes) ...
        assert_sd(np.diff(bias, axis=1), walk_sd * math.sqrt(dt_s))
        # ... that accumulate: the drift over (T − 2) dt = 9.98 s has 1σ σ_w √9.98 (300 samples).
        assert_sd(bias[:, -1] - bias[:, 0], walk_sd * math.sqrt(9.98))


# ------------------------------------------------------------------------------------------------------------------
# Magnetometer
# ------------------------------------------------------------------------------------------------------------------


def test_magnetometer_samples_on_the_50hz_grid_and_noise_free_field(truth_200s):
    data = MagnetometerSensor(noise_sd_ugauss=0.0).measure(truth_200s, streams(2))
    np.testing.assert_array_equal(data.time_s, truth_200s.time_s[::2])
    np.testing.assert_allclose(data.time_s, np.arange(10001) * 0.02, rtol=0.0, atol=1e-12)  # = k·0.02 up to rounding
    field_e_t = np.array([26351.0, -1394.0, 34908.0]) * 1e-9
    expected_b = Rotation.from_matrix(truth_200s.mat_eb[::2]).inv().apply(field_e_t)
    # |m| = 4.4e-5 T, so float64 rounding is ~1e-20 T.
    np.testing.assert_allclose(data.values["mag_b"], np.broadcast_to(expected_b, (2, *expected_b.shape)),
                               rtol=0.0, atol=1e-18)


def test_magnetometer_noise_matches_table_ii(truth_200s):
    sensor = MagnetometerSensor()
    data = sensor.measure(truth_200s, streams(10))  # 10 runs x 10001 samples x 3 axes
    field_b = Rotation.from_matrix(truth_200s.mat_eb[::2]).inv().apply(np.array([26351.0, -1394.0, 34908.0]) * 1e-9)
    noise = data.values["mag_b"] - field_b
    assert_sd(noise, 60.0 * 1e-10)  # 60 µGauss = 6 nT
    assert_uncorrelated(noise[..., 0], noise[..., 1])
    np.testing.assert_allclose(sensor.measurement_covariance(), (6e-9) ** 2 * np.eye(3), rtol=1e-12)


# ------------------------------------------------------------------------------------------------------------------
# USBL
# ------------------------------------------------------------------------------------------------------------------

RECEIVERS_B = np.array([[0.2, -0.15, 0.0], [0.2, 0.15, 0.0], [0.4, 0.0, 0.15], [0.4, 0.0, -0.15]])
TRANSPONDER_E = np.array([0.0, 200.0, 0.0])


def ranges_by_hand(pos_e, mat_eb):
    """|s − p − R b_i| per sample and receiver, with scipy rotating each receiver (independent of geometry.py)."""
    rot = Rotation.from_matrix(mat_eb)
    return np.stack([np.linalg.norm(TRANSPONDER_E - pos_e - rot.apply(b), axis=-1) for b in RECEIVERS_B], axis=-1)


def usbl_noise_free(**kwargs) -> UsblSensor:
    return UsblSensor(range_sd_m=0.0, rdoa_sd_m=0.0, bearing_sd_deg=0.0, **kwargs)


def test_usbl_noise_free_equals_geometry_and_outages(truth_200s):
    data = usbl_noise_free().measure(truth_200s, streams(3))
    np.testing.assert_array_equal(data.time_s, truth_200s.time_s[100::100])
    np.testing.assert_allclose(data.time_s, np.arange(1, 201), rtol=0.0, atol=1e-12)
    # Closed outage windows [90, 110] and [160, 180] s: 21 + 21 missing fixes out of 200.
    t = np.round(data.time_s)
    expected_valid = ~(((t >= 90) & (t <= 110)) | ((t >= 160) & (t <= 180)))
    assert expected_valid.sum() == 200 - 42
    np.testing.assert_array_equal(data.valid, np.broadcast_to(expected_valid, (3, 200)))
    assert np.isnan(data.values["range_m"][:, ~expected_valid]).all()
    assert np.isnan(data.values["rdoa_m"][:, ~expected_valid]).all()
    assert np.isnan(data.values["bearing_rad"][:, ~expected_valid]).all()

    pos_e, mat_eb = truth_200s.pos_e[100::100], truth_200s.mat_eb[100::100]
    rng = data.values["range_m"][:, expected_valid]
    # Exactly the geometry functions (zero noise adds exact zeros) ...
    exact = geometry.ranges(TRANSPONDER_E, pos_e, mat_eb, RECEIVERS_B)[expected_valid]
    np.testing.assert_array_equal(rng, np.broadcast_to(exact, rng.shape))
    # ... which are eq. (8): ranges ~200 m, so 1e-12 m is float64 rounding.
    np.testing.assert_allclose(exact, ranges_by_hand(pos_e, mat_eb)[expected_valid], rtol=0.0, atol=1e-12)
    rdoa = data.values["rdoa_m"][:, expected_valid]
    assert rdoa.shape == (3, 158, 6)
    for col, (i, j) in enumerate(PAIRS):
        np.testing.assert_array_equal(rdoa[..., col], rng[..., i] - rng[..., j])


def test_usbl_bearing_definition_and_noise(truth_200s):
    data = usbl_noise_free(outages_s=[]).measure(truth_200s, streams(1))
    pos_e, mat_eb = truth_200s.pos_e[100::100], truth_200s.mat_eb[100::100]
    elevation, azimuth = data.values["bearing_rad"][0].T
    # Pointing the body x axis by yaw = azimuth, pitch = elevation (ZYX) gives the direction of the transponder seen
    # from the receivers' centroid [0.3, 0, 0].
    d_b = Rotation.from_matrix(mat_eb).inv().apply(TRANSPONDER_E - pos_e) - np.array([0.3, 0.0, 0.0])
    pointed_b = Rotation.from_euler("ZYX", np.stack([azimuth, elevation, np.zeros_like(azimuth)], axis=-1)).apply(
        [1.0, 0.0, 0.0])
    np.testing.assert_allclose(pointed_b, d_b / np.linalg.norm(d_b, axis=-1, keepdims=True), rtol=0.0, atol=1e-12)
    assert np.all(elevation > 0.0)  # the transponder at the surface is above a vehicle at 10 m depth

    noisy = UsblSensor(outages_s=[]).measure(truth_200s, streams(50))  # 50 runs x 200 fixes per angle
    err = noisy.values["bearing_rad"] - data.values["bearing_rad"]
    err[..., 1] = geometry.wrap_angle(err[..., 1])
    assert_sd(err, 0.4 * math.pi / 180.0)
    assert np.all(np.abs(noisy.values["bearing_rad"][..., 1]) <= math.pi)


@pytest.mark.parametrize("noise_model", ["independent", "arrival_times"])
def test_usbl_noise_covariance_matches_measurement_covariance(truth_200s, noise_model):
    sensor = UsblSensor(outages_s=[], noise_model=noise_model)
    data = sensor.measure(truth_200s, streams(50))
    pos_e, mat_eb = truth_200s.pos_e[100::100], truth_200s.mat_eb[100::100]
    exact = geometry.ranges(TRANSPONDER_E, pos_e, mat_eb, RECEIVERS_B)
    exact = np.concatenate([exact, exact[:, [i for i, _ in PAIRS]] - exact[:, [j for _, j in PAIRS]]], axis=-1)
    noise = np.concatenate([data.values["range_m"], data.values["rdoa_m"]], axis=-1) - exact
    cov = sensor.measurement_covariance()
    assert cov.shape == (10, 10)
    # Table II marginals in both models.
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [0.3] * 4 + [0.006] * 6, rtol=1e-12)
    assert_covariance(noise.reshape(-1, 10), cov)  # 50 runs x 200 fixes = 10000 draws
    if noise_model == "independent":
        np.testing.assert_array_equal(cov, np.diag(np.diag(cov)))
    else:
        # Physically, every value is a difference of 5 times: the RDOAs are the measured ranges' differences.
        rng = data.values["range_m"]
        for col, (i, j) in enumerate(PAIRS):
            np.testing.assert_allclose(data.values["rdoa_m"][..., col], rng[..., i] - rng[..., j], rtol=0, atol=1e-12)
        assert np.linalg.matrix_rank(cov) == 4


def test_usbl_range_jacobians_match_finite_differences():
    """H_pos, H_att of geometry.range_jacobians vs central differences in δp = p̂ − p and δλ (R̃(δλ) = R̂Rᵀ)."""
    rng = np.random.default_rng(7)
    n = 16
    pos_hat = rng.normal(0.0, 50.0, (n, 3)) + [0.0, 0.0, 10.0]
    mat_hat = Rotation.random(n, random_state=rng).as_matrix()
    h_pos, h_att = geometry.range_jacobians(TRANSPONDER_E, pos_hat, mat_hat, RECEIVERS_B)
    assert h_pos.shape == h_att.shape == (n, 4, 3)

    def range_of_error(d_pos, d_att):
        # The truth for an error (δp, δλ): p = p̂ − δp, R = R̃ᵀ R̂ with R̃ = exp(δλ).
        mat = np.swapaxes(Rotation.from_rotvec(d_att).as_matrix(), -1, -2) @ mat_hat
        return geometry.ranges(TRANSPONDER_E, pos_hat - d_pos, mat, RECEIVERS_B)

    step = 1e-5
    zero = np.zeros((n, 3))
    for axis in range(3):
        e = np.zeros((n, 3))
        e[:, axis] = step
        num_pos = (range_of_error(e, zero) - range_of_error(-e, zero)) / (2 * step)
        num_att = (range_of_error(zero, e) - range_of_error(zero, -e)) / (2 * step)
        # Truncation ~ step² |b|/|ρ| < 1e-11 and rounding ~ 1e-16 · 300 m / step = 3e-9: 1e-7 holds with margin.
        np.testing.assert_allclose(num_pos, h_pos[..., axis], rtol=0.0, atol=1e-7)
        np.testing.assert_allclose(num_att, h_att[..., axis], rtol=0.0, atol=1e-7)
    np.testing.assert_array_equal(geometry.difference_matrix(4) @ np.arange(4.0), [-1, -2, -3, -1, -2, -1])


# ------------------------------------------------------------------------------------------------------------------
# Actuators
# ------------------------------------------------------------------------------------------------------------------


def test_actuators_sample_the_truth_and_add_the_configured_noise(truth_200s):
    clean = ActuatorSensor().measure(truth_200s, streams(2))
    np.testing.assert_array_equal(clean.time_s, truth_200s.time_s[::2])
    np.testing.assert_array_equal(clean.values["fctrl"], np.broadcast_to(truth_200s.fctrl[::2], (2, 10001, 5)))

    noise_sd = [0.01, 0.02, 0.005, 0.03, 2.0]
    noisy = ActuatorSensor(noise_sd=noise_sd).measure(truth_200s, streams(5))  # 5 runs x 10001 samples per input
    err = noisy.values["fctrl"] - truth_200s.fctrl[::2]
    for col, sd in enumerate(noise_sd):
        assert_sd(err[..., col], sd)


# ------------------------------------------------------------------------------------------------------------------
# Reproducibility and configuration
# ------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("sensor", [
    ImuSensor(), MagnetometerSensor(), UsblSensor(), UsblSensor(noise_model="arrival_times"),
    ActuatorSensor(noise_sd=[0.01, 0.01, 0.01, 0.01, 1.0]),
], ids=["imu", "magnetometer", "usbl", "usbl-arrival", "actuators"])
def test_run_draws_do_not_depend_on_the_batch(sensor):
    truth = level_turn_truth(120.0 if isinstance(sensor, UsblSensor) else 2.0)  # the USBL to cover an outage
    alone = sensor.measure(truth, RunStreams(SEED, (7,), "test_sensors"))
    batch = sensor.measure(truth, RunStreams(SEED, tuple(range(50)), "test_sensors"))
    for key, values in batch.values.items():
        np.testing.assert_array_equal(alone.values[key][0], values[7], err_msg=key)  # NaNs (outages) compare equal
        assert not np.array_equal(values[7], values[8], equal_nan=True), f"{key}: runs 7 and 8 drew the same noise"
    for key, values in batch.truth.items():
        np.testing.assert_array_equal(alone.truth[key][0], values[7], err_msg=key)
    np.testing.assert_array_equal(alone.valid[0], batch.valid[7])


@pytest.mark.parametrize(("factory", "kwargs", "key", "value_text"), [
    (ImuSensor, {"acc_noise_sd_mg": -1.0}, "sensors.imu.acc_noise_sd_mg", "-1.0"),
    (ImuSensor, {"gyro_bias_walk_dps_per_sqrt_s": float("nan")}, "sensors.imu.gyro_bias_walk_dps_per_sqrt_s", "nan"),
    (ImuSensor, {"gyro_bias_sd_dps": "5"}, "sensors.imu.gyro_bias_sd_dps", "'5'"),
    (MagnetometerSensor, {"rate_hz": 0.0}, "sensors.magnetometer.rate_hz", "0.0"),
    (MagnetometerSensor, {"field_e_nt": [1.0, 2.0]}, "sensors.magnetometer.field_e_nt", "[1.0, 2.0]"),
    (UsblSensor, {"range_sd_m": -1}, "sensors.usbl.range_sd_m", "-1"),
    (UsblSensor, {"receivers_b_m": [[0.2, 0.0, 0.0]]}, "sensors.usbl.receivers_b_m", "[[0.2, 0.0, 0.0]]"),
    (UsblSensor, {"transponder_e_m": [0.0, "x", 0.0]}, "sensors.usbl.transponder_e_m", "[0.0, 'x', 0.0]"),
    (UsblSensor, {"outages_s": [[110.0, 90.0]]}, "sensors.usbl.outages_s", "[[110.0, 90.0]]"),
    (UsblSensor, {"outages_s": [90.0, 110.0]}, "sensors.usbl.outages_s", "[90.0, 110.0]"),
    (UsblSensor, {"noise_model": "tdoa"}, "sensors.usbl.noise_model", "'tdoa'"),
    (UsblSensor, {"noise_model": "arrival_times", "range_sd_m": 0.001}, "sensors.usbl.range_sd_m", "0.001"),
    (ActuatorSensor, {"noise_sd": [0.0, 0.0, 0.0, 0.0]}, "sensors.actuators.noise_sd", "[0.0, 0.0, 0.0, 0.0]"),
    (ActuatorSensor, {"noise_sd": [0.0, 0.0, -0.1, 0.0, 0.0]}, "sensors.actuators.noise_sd", "-0.1"),
])
def test_bad_parameters_raise_config_error_naming_key_and_value(factory, kwargs, key, value_text):
    with pytest.raises(ConfigError) as info:
        factory(**kwargs)
    message = str(info.value)
    assert message.startswith(f"{key} = "), message
    assert value_text in message, message


@pytest.mark.parametrize("rate_hz", [30.0, 200.0])
def test_sample_rate_must_divide_the_truth_rate(truth_10s, rate_hz):
    for factory, key in ((MagnetometerSensor, "sensors.magnetometer.rate_hz"), (UsblSensor, "sensors.usbl.rate_hz"),
                         (ActuatorSensor, "sensors.actuators.rate_hz")):
        with pytest.raises(ConfigError, match=rf"^{key} = {rate_hz}: must divide the truth rate \(100 Hz\)"):
            factory(rate_hz=rate_hz).measure(truth_10s, streams(1))
