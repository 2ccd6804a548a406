"""The INFANTE surrogate plant: added mass, signs, rest, steady speed, stability, Jacobians, batching, perturbations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import chi2

from navbench.estimation.so3 import exp_so3, mat_from_euler, skew
from navbench.registry import Registry
from navbench.rng import RunStreams
from navbench.units import DEG
from navbench_infante import InfantePlant, navbench_register
from navbench_infante.model import (
    ellipsoid_added_mass,
    nominal_parameters,
    roll_plane_derivative,
)
from navbench_infante.perturb import perturbation_names, perturbed_parameters, relative_sigma

NOMINAL = nominal_parameters()
K_SPEED = float(NOMINAL.hydro["speed_per_rate_m"][0])  # m/rad: steady u = k n
N_CRUISE = 2.0 / K_SPEED


def _one(x) -> np.ndarray:
    return np.asarray(x, dtype=float)[None]


def _simulate(plant: InfantePlant, vel0, omega0, mat0, fctrl, t_end: float, t_eval=None):
    """Integrate (v, ω, R) with scipy's RK45 (an integrator independent of navbench.simulation.truth), no current."""

    def rhs(_, y):
        v, w, mat = y[0:3], y[3:6], y[6:].reshape(3, 3)
        f_v, f_w = plant.accelerations(v[None], w[None], mat[None], fctrl[None])
        return np.concatenate([f_v[0], f_w[0], (mat @ skew(w)).ravel()])

    y0 = np.concatenate([vel0, omega0, np.asarray(mat0).ravel()])
    return solve_ivp(rhs, (0.0, t_end), y0, rtol=1e-9, atol=1e-11, t_eval=t_eval)


# -------------------------------------------------------------------------------------------------------------------
# Added mass, derived coefficients
# -------------------------------------------------------------------------------------------------------------------


def test_ellipsoid_added_mass_matches_lamb_prolate_spheroid():
    """The triaxial (Carlson-integral) formulas reduce to Lamb's closed-form k1, k2, k' for a prolate spheroid."""
    a, b, rho = 2.1, 0.4, 1000.0
    e = np.sqrt(1.0 - (b / a) ** 2)
    log = np.log((1.0 + e) / (1.0 - e))
    alpha0 = 2.0 * (1.0 - e**2) / e**3 * (0.5 * log - e)
    beta0 = 1.0 / e**2 - (1.0 - e**2) / (2.0 * e**3) * log
    k1, k2 = alpha0 / (2.0 - alpha0), beta0 / (2.0 - beta0)
    k_rot = e**4 * (beta0 - alpha0) / ((2.0 - e**2) * (2.0 * e**2 - (2.0 - e**2) * (beta0 - alpha0)))
    mass = 4.0 / 3.0 * np.pi * rho * a * b * b
    inertia = mass * (a**2 + b**2) / 5.0  # displaced fluid about a transverse axis
    expected = [k1 * mass, k2 * mass, k2 * mass, 0.0, k_rot * inertia, k_rot * inertia]
    # Both sides are closed forms evaluated in float64; 1e-10 relative covers the log/elliptic-integral rounding.
    np.testing.assert_allclose(ellipsoid_added_mass((a, b, b), rho), expected, rtol=1e-10, atol=1e-9)
    # A sphere: half the displaced mass in translation, nothing in rotation (exact up to rounding).
    sphere = ellipsoid_added_mass((0.5, 0.5, 0.5), rho)
    np.testing.assert_allclose(sphere, [0.5 * 4 / 3 * np.pi * rho * 0.125] * 3 + [0.0] * 3, rtol=1e-12, atol=1e-9)


def test_surrogate_added_mass_has_the_expected_magnitudes():
    """Reference file: X_u̇ ~ 1e2, Y_v̇ ~ 1e3, Z_ẇ ~ 3–4e3 kg, K_ṗ ~ 1e2, M_q̇ ~ 3e3, N_ṙ ~ 1e3 kg m² (magnitudes)."""
    added = InfantePlant(NOMINAL).added_mass[0]
    lower = [50, 500, 3000, 20, 1500, 400]
    upper = [300, 2000, 4000, 300, 4500, 2000]
    assert np.all((added > lower) & (added < upper)), added


def test_roll_plane_derivative_from_fin_lift():
    # K'δd = (y_fin / L) (2 |Z'δb/2| + |Z'δs|) with the toml values y_fin = 0.5 m, L = 4.2 m, NPS −0.013, −0.073.
    hydro = {"Zdb2": -1.3e-2, "Zds": -7.3e-2}
    assert roll_plane_derivative(hydro, 0.5, 4.2) == pytest.approx(0.5 / 4.2 * 0.099, rel=1e-12)
    assert NOMINAL.hydro["Kdd"][0] == pytest.approx(0.5 / 4.2 * 0.099, rel=1e-12)


# -------------------------------------------------------------------------------------------------------------------
# Forces: restoring, control signs
# -------------------------------------------------------------------------------------------------------------------


def test_restoring_moment_at_rest_is_the_closed_form():
    """At rest, rolled by φ (no hydrodynamic force at zero velocity): ṗ = −BG·B sin φ / (I_xx + A_44), no force."""
    plant = InfantePlant(NOMINAL)
    for axis, angle in ((0, 20 * DEG), (1, -15 * DEG)):
        euler = np.zeros(3)
        euler[axis] = angle
        f_v, f_w = plant.accelerations(np.zeros((1, 3)), np.zeros((1, 3)), mat_from_euler(euler)[None],
                                       np.zeros((1, 5)))
        moment = -0.041 * 21898.0 * np.sin(angle)
        inertia = [700.0, 1700.0][axis] + plant.added_mass[0, 3 + axis]
        # Neutral buoyancy and CG at the origin make the force exactly 0 and the moment pure; float rounding only.
        np.testing.assert_allclose(f_v, 0.0, atol=1e-13)
        assert f_w[0, axis] == pytest.approx(moment / inertia, rel=1e-12)


@pytest.mark.parametrize(
    "index, dof, sign",
    [
        (1, 4, -1.0),  # +δs (trailing edge down) pitches the nose down: q̇ < 0
        (3, 5, -1.0),  # +δr: N < 0 (the NPS sign)
        (3, 1, +1.0),  # +δr: Y > 0
        (2, 3, +1.0),  # +δd (port planes down): positive roll moment
        (0, 2, -1.0),  # +δbc: bow planes lift the vehicle (Z < 0)
    ],
)
def test_control_signs_at_cruise(index, dof, sign):
    plant = InfantePlant(NOMINAL)
    fctrl = np.array([[0, 0, 0, 0, N_CRUISE]], dtype=float)
    args = (_one([2.0, 0, 0]), np.zeros((1, 3)), np.eye(3)[None])
    tau0 = plant.generalized_force(*args, fctrl)
    fctrl[0, index] = 5 * DEG
    assert np.sign(plant.generalized_force(*args, fctrl)[0, dof] - tau0[0, dof]) == sign


# -------------------------------------------------------------------------------------------------------------------
# Motion: rest, steady speed, stability
# -------------------------------------------------------------------------------------------------------------------


def test_pure_surge_decay_matches_the_quadratic_drag_closed_form():
    """n = 0, straight: (m + A11) u̇ = −r2 Cd0 u|u|, so u(t) = u0 / (1 + c u0 t / m') — a coast to rest."""
    plant = InfantePlant(NOMINAL)
    u0, times = 1.5, np.array([0.0, 50.0, 200.0, 600.0])
    sol = _simulate(plant, np.array([u0, 0, 0]), np.zeros(3), np.eye(3), np.zeros(5), 600.0, t_eval=times)
    drag = 0.5 * 1030.0 * 4.2**2 * 0.00385
    m_eff = 2234.5 + plant.added_mass[0, 0]
    # rtol 1e-6: RK45 at rtol 1e-9 over 600 s; the closed form is exact for this model (other terms vanish at v=w=0).
    np.testing.assert_allclose(sol.y[0], u0 / (1.0 + drag / m_eff * u0 * times), rtol=1e-6)
    np.testing.assert_allclose(sol.y[1:6], 0.0, atol=1e-12)


def test_neutral_vehicle_with_zero_inputs_comes_to_rest():
    """A push in every axis from a tilted attitude: velocities die out and the vehicle rights itself (CB above CG)."""
    plant = InfantePlant(NOMINAL)
    vel0, omega0 = np.array([1.0, 0.5, 0.3]), np.array([0.2, 0.1, 0.1])
    sol = _simulate(plant, vel0, omega0, mat_from_euler(np.array([10, 5, 0]) * DEG), np.zeros(5), 1500.0)
    v, w, mat = sol.y[0:3, -1], sol.y[3:6, -1], sol.y[6:, -1].reshape(3, 3)
    speed = np.linalg.norm(sol.y[0:3], axis=0)
    # Drag is quadratic at zero thrust, so the decay is algebraic (~1/t), not exponential: after 1500 s the surge
    # closed form above gives 1/(1 + 0.0149·1500) ≈ 4 % of the initial speed; sway/heave cross-flow decay faster.
    assert np.linalg.norm(v) < 0.05 * np.linalg.norm(vel0)
    assert np.linalg.norm(w) < 1e-3
    assert np.all(np.diff(speed[speed.size // 10 :]) <= 1e-9)  # monotone once the initial transient is over
    # Righted: g_b = Rᵀ e_z back along the body z axis within 0.5°.
    assert np.degrees(np.arccos(min(1.0, mat[2, 2]))) < 0.5


@pytest.mark.parametrize("rate, expected", [(N_CRUISE, 2.0), (NOMINAL.geometry.max_rate_rad_s, 2.6)])
def test_constant_rpm_gives_steady_surge_speed(rate, expected):
    """Straight and level, u → k n: 2 m/s at the cruise rate, never more than 2.6 m/s at the rate limit."""
    plant = InfantePlant(NOMINAL)
    sol = _simulate(plant, np.zeros(3), np.zeros(3), np.eye(3), np.array([0, 0, 0, 0, rate]), 400.0)
    # After 400 s (≥ 20 time constants m'/(2 c u) ≈ 17 s of the quadratic-drag approach) u is within 1e-3 m/s.
    assert sol.y[0, -1] == pytest.approx(expected, abs=1e-3)
    assert sol.y[0].max() <= 2.6 + 1e-3


def _linearisation(plant: InfantePlant, u0: float = 2.0) -> np.ndarray:
    """8-state linearisation [u, v, w, p, q, r, φ, θ] about straight, level flight at u0 heading north."""
    fctrl = _one([0, 0, 0, 0, u0 / K_SPEED])
    jac = plant.jacobians(_one([u0, 0, 0]), np.zeros((1, 3)), np.eye(3)[None], fctrl)
    a = np.zeros((8, 8))
    a[:6, :3], a[:6, 3:6] = jac["vel"][0], jac["omega"][0]
    a[:6, 6:8] = jac["att"][0][:, :2]  # heading north, level: δλ_e = (δφ, δθ, δψ)
    a[6, 3] = a[7, 4] = 1.0  # φ̇ = p, θ̇ = q at level attitude
    return a


def test_open_loop_stable_in_pitch_and_yaw_at_cruise():
    """All eigenvalues of the linearisation (heading excluded: it is neutral) in the left half plane."""
    eig = np.linalg.eigvals(_linearisation(InfantePlant(NOMINAL)))
    # Slowest mode (pitch restoring, BG = 4 cm) is ≈ −0.03 1/s; −0.01 leaves a margin and still fails on instability.
    assert np.all(eig.real < -0.01), eig


def test_trim_at_cruise_is_an_equilibrium():
    plant = InfantePlant(NOMINAL)
    qd = plant.q_dot(_one([2.0, 0, 0]), np.zeros((1, 3)), np.eye(3)[None], _one([0, 0, 0, 0, N_CRUISE]))
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)  # η = 1 zeroes the ε(n) terms and the propeller term exactly


# -------------------------------------------------------------------------------------------------------------------
# Jacobians and batching
# -------------------------------------------------------------------------------------------------------------------


def _generic_point(n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    vel = np.array([1.8, 0.15, -0.1]) + 0.05 * rng.standard_normal((n, 3))
    omega = np.array([0.05, -0.04, 0.08]) + 0.02 * rng.standard_normal((n, 3))
    mat = exp_so3(0.3 * rng.standard_normal((n, 3)))
    fctrl = np.array([0.05, -0.1, 0.03, 0.12, 150.0]) + np.array([0.02, 0.02, 0.02, 0.02, 5]) * rng.standard_normal(
        (n, 5))
    return vel, omega, mat, fctrl


def test_jacobians_match_fourth_order_finite_differences():
    streams = RunStreams(master_seed=11, runs=tuple(range(4)))
    plant = InfantePlant(perturbed_parameters(2, streams))
    vel, omega, mat, fctrl = _generic_point(4)
    jac = plant.jacobians(vel, omega, mat, fctrl)

    def stencil(fun, h):
        # 4th-order central difference (f(-2h) − 8 f(-h) + 8 f(h) − f(2h)) / 12h: truncation ~h⁴ f⁽⁵⁾, independent
        # of the plant's own 2nd-order stencil and steps.
        return (fun(-2 * h) - 8 * fun(-h) + 8 * fun(h) - fun(2 * h)) / (12 * h)

    def column(name, i, h):
        def fun(d):
            args = {"vel": vel, "omega": omega, "fctrl": fctrl}
            if name == "att":
                e = np.zeros(3)
                e[i] = d
                return plant.q_dot(vel, omega, exp_so3(e) @ mat, fctrl)
            x = args[name].copy()
            x[:, i] += d
            args[name] = x
            return plant.q_dot(args["vel"], args["omega"], mat, args["fctrl"])

        return stencil(fun, h)

    for name, size, h in (("vel", 3, 1e-3), ("omega", 3, 1e-3), ("att", 3, 1e-3), ("fctrl", 5, 1e-3)):
        expected = np.stack([column(name, i, h if i < 4 else 0.1) for i in range(size)], axis=-1)
        scale = np.abs(expected).max()
        # The plant's central differences are accurate to ~1e-9 relative; the 4th-order stencil at h = 1e-3 to
        # ~1e-10. 1e-6 of the largest entry leaves room for both and still catches any wrong sign or missing term.
        np.testing.assert_allclose(jac[name], expected, atol=1e-6 * scale, rtol=0, err_msg=name)


def test_batched_plant_equals_single_calls():
    streams = RunStreams(master_seed=5, runs=tuple(range(7)))
    params = perturbed_parameters(3, streams)
    batch = InfantePlant(params)
    vel, omega, mat, fctrl = _generic_point(7, seed=8)
    f_v, f_w = batch.accelerations(vel, omega, mat, fctrl)
    for i in range(7):
        single = InfantePlant(params.take([i]))
        g_v, g_w = single.accelerations(vel[i : i + 1], omega[i : i + 1], mat[i : i + 1], fctrl[i : i + 1])
        # Same arithmetic per run, only the batched matmul's blocking may differ: 1e-12 relative.
        np.testing.assert_allclose(f_v[i], g_v[0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(f_w[i], g_w[0], rtol=1e-12, atol=1e-15)
    # The split methods agree with the joint one.
    np.testing.assert_allclose(batch.linear_acceleration(vel, omega, mat, fctrl), f_v, rtol=1e-14)
    np.testing.assert_allclose(batch.angular_acceleration(vel, omega, mat, fctrl), f_w, rtol=1e-14)


def test_added_mass_coriolis_option_keeps_the_vehicle_stable():
    """The explicit C_A(q_r) q_r option (off by default, see parameters.toml) is implemented and also stable."""
    from dataclasses import replace

    params = replace(NOMINAL, geometry=replace(NOMINAL.geometry, added_mass_coriolis=True))
    plant = InfantePlant(params)
    vel, omega = _one([2.0, 0.1, 0.2]), _one([0.0, 0.0, 0.0])
    # Munk moment of C_A: −(C_A q)_pitch = (A33 − A11) u w at ω = 0 — the extra pitch moment the option adds.
    extra = plant.generalized_force(vel, omega, np.eye(3)[None], np.zeros((1, 5)))
    base = InfantePlant(NOMINAL).generalized_force(vel, omega, np.eye(3)[None], np.zeros((1, 5)))
    a = plant.added_mass[0]
    assert extra[0, 4] - base[0, 4] == pytest.approx((a[2] - a[0]) * 2.0 * 0.2, rel=1e-12)
    assert np.all(np.linalg.eigvals(_linearisation(plant)).real < 0.0)


# -------------------------------------------------------------------------------------------------------------------
# Perturbations and registration
# -------------------------------------------------------------------------------------------------------------------


def test_level_zero_is_nominal_exactly():
    params = perturbed_parameters(0, RunStreams(1, (0, 1, 2)))
    nominal = nominal_parameters(3)
    for name, value in params.as_flat().items():
        np.testing.assert_array_equal(value, nominal.as_flat()[name])
    assert relative_sigma(0.0) == 0.0 and relative_sigma(3) == 0.30


def test_run_draw_is_independent_of_the_batch():
    alone = perturbed_parameters(1, RunStreams(42, (17,)))
    batch = perturbed_parameters(1, RunStreams(42, tuple(range(300))))
    for name, value in alone.as_flat().items():
        assert value[0] == batch.as_flat()[name][17], name  # bit-identical: same generator, same draws


def test_perturbation_spread_matches_the_level():
    """2000 draws at level 2: each coefficient's sample variance passes a two-sided χ² test at 1e-3 (Bonferroni)."""
    n_draws, level = 2000, 2
    params = perturbed_parameters(level, RunStreams(7, tuple(range(n_draws))))
    nominal = nominal_parameters(1)
    table_sigma = {"mass_kg": 10.0, "density_kg_m3": 10.0, "buoyancy_n": 10.0, "weight_n": 10.0,
                   "inertia_diag_kg_m2": 10.0, "cg_b_m": 1e-4, "cb_b_m": 1e-4}
    names = [n for n in perturbation_names() if nominal.as_flat()[n][0] != 0.0 or n.split("[")[0] in table_sigma]
    alpha = 1e-3 / len(names)  # family-wise 1e-3 over every coefficient tested
    lo, hi = chi2.ppf(alpha / 2, n_draws - 1), chi2.ppf(1 - alpha / 2, n_draws - 1)
    for name in names:
        x, x0 = params.as_flat()[name], nominal.as_flat()[name][0]
        base = name.split("[")[0]
        if base in table_sigma:  # absolute 1σ (Table I)
            dev, sigma = x - x0, table_sigma[base]
        else:  # relative 1σ = 10 %
            dev, sigma = x / x0 - 1.0, 0.10
        stat = (n_draws - 1) * dev.var(ddof=1) / sigma**2
        assert lo < stat < hi, (name, np.sqrt(dev.var(ddof=1)), sigma)
        # Mean: |mean| < 4.4 σ/√n is the same 1e-3 family-wise two-sided bound for a normal mean (≈ z at α/2).
        assert abs(dev.mean()) < 4.4 * sigma / np.sqrt(n_draws), name
    # Zero coefficients stay zero under a relative perturbation.
    np.testing.assert_array_equal(params.hydro["Kprop"], 0.0)


def test_float_level_and_invalid_levels():
    streams = RunStreams(3, (0, 1))
    a = perturbed_parameters(0.10, streams)
    b = perturbed_parameters(2, streams)  # level 2 is σ = 10 %: the same draws, the same sets
    np.testing.assert_array_equal(a.hydro["Zw"], b.hydro["Zw"])
    for bad in (4, -1, 0.6, True, "1"):
        with pytest.raises((ValueError, TypeError)):
            perturbed_parameters(bad, streams)


def test_registered_factory_builds_perturbed_plants():
    registry = Registry()
    navbench_register(registry)
    streams = RunStreams(9, (0, 1, 2))
    plant = registry.create("plant", "infante", perturbation=1, streams=streams)
    assert plant.n_runs == 3 and plant.mass_matrix_inv.shape == (3, 6, 6)
    np.testing.assert_array_equal(plant.params.hydro["Zw"], perturbed_parameters(1, streams).hydro["Zw"])
    assert registry.create("plant", "infante").n_runs == 1
    assert "surrogate" in registry.get("plant", "infante").description
