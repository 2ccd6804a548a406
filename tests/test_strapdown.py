"""The strapdown INS plugin against analytic truth, closed forms, scipy's Rotation and finite differences.

Truth trajectories are closed-form (attitude, rate, position, velocity, acceleration); the "exact" IMU increments are
their body-frame rate and specific force integrated over each 10 ms interval by 8-node Gauss–Legendre quadrature
(error ~ (Ω h)^16 / 16!, far below float64 rounding for every motion here). Run with ``-s`` to see the errors.
"""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from navbench.errors import ConfigError
from navbench.estimation.so3 import exp_so3, log_so3, skew
from navbench.protocols import ErrorLayout, NavState, Propagator
from navbench.registry import Registry
from navbench.units import DEG, DEG_PER_S, GRAVITY_LISBON, MG
from navbench_strapdown import StrapdownINS, cycle_integrals, navbench_register, psd_from_sample_std
from navbench_strapdown.ins import _bilinear_coefficients

G_E = np.array([0.0, 0.0, GRAVITY_LISBON])
LAYOUT = ErrorLayout()


# ---------------------------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------------------------


def gl_increments(motion, t_end, h, nodes=8):
    """Exact increments ∫ω dt, ∫f dt over each interval [k h, (k+1) h] of [0, t_end]: (n, 3) each."""
    n = int(round(t_end / h))
    x, w = np.polynomial.legendre.leggauss(nodes)
    t = (np.arange(n)[:, None] + 0.5 * (x + 1.0)) * h
    _, _, _, omega_b, force_b = motion(t)
    weights = (0.5 * h * w)[None, :, None]
    return (weights * omega_b).sum(axis=1), (weights * force_b).sum(axis=1)


def truth_nav(motion, t):
    """NavState of the truth at times t (n,) (zero biases)."""
    pos, vel, mat, _, _ = motion(np.asarray(t, dtype=float))
    n = len(pos)
    return NavState(pos, vel, mat, np.zeros((n, 3)), np.zeros((n, 3)))


def run(ins, nav, dtheta, dvel):
    """Propagate one run over all cycles; dtheta, dvel (n, 3) with n a multiple of K."""
    k = ins.steps_per_update
    for m in range(len(dtheta) // k):
        nav, _ = ins.propagate(nav, dtheta[None, m * k : (m + 1) * k], dvel[None, m * k : (m + 1) * k])
    return nav


def nav_errors(nav, truth):
    """(attitude angle rad via scipy, |δv| m/s, |δp| m) per run."""
    att = Rotation.from_matrix(nav.mat_eb @ np.swapaxes(truth.mat_eb, -1, -2)).magnitude()
    return att, np.linalg.norm(nav.vel_e - truth.vel_e, axis=-1), np.linalg.norm(nav.pos_e - truth.pos_e, axis=-1)


def specific_force(mat, acc_e, gravity_e):
    return np.einsum("...ji,...j->...i", mat, acc_e - gravity_e)


# ---------------------------------------------------------------------------------------------------------------
# Closed-form motions: t (...) -> pos_e, vel_e, mat_eb, omega_b, specific_force_b
# ---------------------------------------------------------------------------------------------------------------

MAT_BASE = Rotation.from_euler("ZYX", [0.7, 0.3, -0.2]).as_matrix()  # tilts the coning axis off the vertical


def coning(t, half_angle=2.0 * DEG, rate=2.0 * np.pi * 2.0):
    """Classic coning at rest: rotation by ``half_angle`` about an axis spinning at ``rate`` in the body xy plane."""
    t = np.asarray(t, dtype=float)
    axis = np.stack([np.cos(rate * t), np.sin(rate * t), np.zeros_like(t)], axis=-1)
    mat = MAT_BASE @ Rotation.from_rotvec((half_angle * axis).reshape(-1, 3)).as_matrix().reshape(t.shape + (3, 3))
    s, c = np.sin(half_angle), np.cos(half_angle)
    omega = rate * np.stack([-s * np.sin(rate * t), s * np.cos(rate * t), np.full_like(t, c - 1.0)], axis=-1)
    zero = np.zeros(t.shape + (3,))
    return zero, zero, mat, omega, specific_force(mat, zero, G_E)


def sculling(t, angle=1.0 * DEG, rate=2.0 * np.pi * 2.0, acc=1.0, gravity_e=G_E):
    """Classic sculling: roll oscillation ``angle sin(Ω t)`` with an in-phase linear acceleration along body y."""
    t = np.asarray(t, dtype=float)
    roll = angle * np.sin(rate * t)
    mat = MAT_BASE @ Rotation.from_euler("X", roll.reshape(-1, 1)).as_matrix().reshape(t.shape + (3, 3))
    omega = np.multiply.outer(angle * rate * np.cos(rate * t), [1.0, 0.0, 0.0])
    y_e = MAT_BASE[:, 1]
    pos = np.multiply.outer(-acc / rate**2 * np.sin(rate * t), y_e)
    vel = np.multiply.outer(-acc / rate * np.cos(rate * t), y_e)
    acc_e = np.multiply.outer(acc * np.sin(rate * t), y_e)
    return pos, vel, mat, omega, specific_force(mat, acc_e, gravity_e)


def sculling_no_gravity(t):
    return sculling(t, gravity_e=np.zeros(3))


# AUV-like manoeuvre: velocity = sums of sinusoids (amplitude m/s, period s, phase rad) around 1.8 m/s north;
# heading follows the horizontal velocity (weaving ±50°), pitch and roll oscillate (up to 0.25 Hz and 0.43 Hz).
_VEL_TERMS = ([(0.3, 50.0, 0.0), (0.8, 37.0, 2.0)], [(1.0, 40.0, 0.0), (0.4, 17.0, 1.0)], [(0.15, 60.0, 0.0),
              (0.05, 9.0, 0.0)])
_ROLL_TERMS = [(0.05, 11.0, 0.0), (0.02, 2.3, 0.5)]
_PITCH_TERMS = [(0.08, 25.0, 0.2), (0.03, 4.1, 0.0)]


def _sines(terms, t, derivative=0):
    """Σ a sin(w t + φ) (derivative 0), its derivative (1), or its integral from 0 (−1)."""
    out = np.zeros_like(t)
    for amp, period, phase in terms:
        w = 2.0 * np.pi / period
        if derivative == -1:
            out += amp / w * (np.cos(phase) - np.cos(w * t + phase))
        else:
            out += amp * w**derivative * np.sin(w * t + phase + derivative * np.pi / 2)
    return out


def manoeuvre(t):
    t = np.asarray(t, dtype=float)
    vel = np.stack([_sines(terms, t) for terms in _VEL_TERMS], axis=-1) + [1.8, 0.0, 0.0]
    acc = np.stack([_sines(terms, t, 1) for terms in _VEL_TERMS], axis=-1)
    pos = np.stack([_sines(terms, t, -1) for terms in _VEL_TERMS], axis=-1) + np.multiply.outer(t, [1.8, 0, 0])
    pos = pos + [0.0, 0.0, 10.0]
    yaw = np.arctan2(vel[..., 1], vel[..., 0])
    yaw_rate = (vel[..., 0] * acc[..., 1] - vel[..., 1] * acc[..., 0]) / (vel[..., 0] ** 2 + vel[..., 1] ** 2)
    roll, roll_rate = _sines(_ROLL_TERMS, t), _sines(_ROLL_TERMS, t, 1)
    pitch, pitch_rate = _sines(_PITCH_TERMS, t), _sines(_PITCH_TERMS, t, 1)
    euler = np.stack([yaw, pitch, roll], axis=-1)
    mat = Rotation.from_euler("ZYX", euler.reshape(-1, 3)).as_matrix().reshape(t.shape + (3, 3))
    # Body rates from ZYX Euler rates: p = φ̇ − ψ̇ sin θ, q = θ̇ cos φ + ψ̇ cos θ sin φ, r = −θ̇ sin φ + ψ̇ cos θ cos φ.
    omega = np.stack(
        [
            roll_rate - yaw_rate * np.sin(pitch),
            pitch_rate * np.cos(roll) + yaw_rate * np.cos(pitch) * np.sin(roll),
            -pitch_rate * np.sin(roll) + yaw_rate * np.cos(pitch) * np.cos(roll),
        ],
        axis=-1,
    )
    return pos, vel, mat, omega, specific_force(mat, acc, G_E)


@pytest.mark.parametrize("motion", [coning, sculling, manoeuvre])
def test_truth_motions_are_self_consistent(motion):
    """The closed-form ω, v, f agree with central differences of the closed-form R, p, v (the truth is the truth)."""
    t = np.array([0.37, 13.7, 101.3])
    eps = 1e-5
    pos_m, vel_m, mat_m, _, _ = motion(t - eps)
    pos_p, vel_p, mat_p, _, _ = motion(t + eps)
    _, vel, mat, omega, force = motion(t)
    skew_fd = np.swapaxes(mat, -1, -2) @ (mat_p - mat_m) / (2 * eps)
    omega_fd = np.stack([skew_fd[:, 2, 1], skew_fd[:, 0, 2], skew_fd[:, 1, 0]], axis=-1)
    force_fd = specific_force(mat, (vel_p - vel_m) / (2 * eps), G_E)
    # Central differences with eps = 1e-5 err by ~ eps² |d³x/dt³| (< 1e-7 here) plus rounding 1e-16/eps = 1e-11.
    np.testing.assert_allclose(omega_fd, omega, rtol=0, atol=1e-7)
    np.testing.assert_allclose((pos_p - pos_m) / (2 * eps), vel, rtol=0, atol=1e-7)
    np.testing.assert_allclose(force_fd, force, rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------------------------------------------
# Plugin surface
# ---------------------------------------------------------------------------------------------------------------


def test_registered_as_propagator_and_satisfies_protocol():
    registry = Registry()
    navbench_register(registry)
    ins = registry.create("propagator", "strapdown", imu_rate_hz=100, update_rate_hz=50)
    assert isinstance(ins, StrapdownINS) and isinstance(ins, Propagator)
    assert ins.steps_per_update == 2 and ins.dt_high == pytest.approx(0.01) and ins.dt == pytest.approx(0.02)


def test_configuration_errors():
    with pytest.raises(ConfigError, match="integer"):
        StrapdownINS(imu_rate_hz=100, update_rate_hz=30)
    with pytest.raises(ConfigError, match="acc_noise"):
        StrapdownINS(acc_noise_psd=-1.0)
    ins = StrapdownINS()
    nav = truth_nav(coning, [0.0])
    with pytest.raises(ValueError, match=r"\(n_runs, K, 3\)"):
        ins.propagate(nav, np.zeros((1, 3, 3)), np.zeros((1, 3, 3)))


def test_psd_from_table_ii_sample_std():
    # σ² dt: 0.6 mg = 5.884e-3 m/s² and 0.05 deg/s = 8.727e-4 rad/s per 100 Hz reading.
    assert psd_from_sample_std(0.6 * MG, 100.0) == pytest.approx((0.6e-3 * 9.80665) ** 2 / 100.0, rel=1e-12)
    assert psd_from_sample_std(0.05 * DEG_PER_S, 100.0) == pytest.approx((0.05 * np.pi / 180) ** 2 / 100, rel=1e-12)
    np.testing.assert_allclose(psd_from_sample_std(np.array([1.0, 2.0, 3.0]), 50.0), [0.02, 0.08, 0.18])
    ins = StrapdownINS()
    np.testing.assert_allclose(ins.psd["acc_noise"], psd_from_sample_std(0.6 * MG, 100.0))
    np.testing.assert_allclose(ins.psd["gyro_noise"], psd_from_sample_std(0.05 * DEG_PER_S, 100.0))


# ---------------------------------------------------------------------------------------------------------------
# High-speed recursions
# ---------------------------------------------------------------------------------------------------------------

RNG = np.random.default_rng(20140301)


def test_two_increment_recursions_are_the_classic_two_sample_algorithms():
    """K = 2: β = ⅔ Δα₁ × Δα₂ and Δv_scl = ⅔ (Δα₁ × Δυ₂ + Δυ₁ × Δα₂) (Miller 1983; Ignagni 1996)."""
    dalpha, dups = RNG.normal(size=(2, 20, 2, 3)) * 0.01
    cyc = cycle_integrals(dalpha, dups, 0.01)
    a1, a2, u1, u2 = dalpha[:, 0], dalpha[:, 1], dups[:, 0], dups[:, 1]
    # Both sides are a handful of products of O(1e-2) numbers: agreement to a few ulps of O(1e-4) results.
    np.testing.assert_allclose(cyc.beta, 2.0 / 3.0 * np.cross(a1, a2), rtol=0, atol=1e-18)
    np.testing.assert_allclose(cyc.scul, 2.0 / 3.0 * (np.cross(a1, u2) + np.cross(u1, a2)), rtol=0, atol=1e-18)


@pytest.mark.parametrize("n_steps", [2, 4])
def test_recursions_are_exact_for_linear_rate_and_specific_force(n_steps):
    """With ω(t), f(t) linear over the cycle, β, Δv_scl, S_α, S_υ and the second-order position integral equal
    their defining integrals (evaluated by Gauss–Legendre quadrature, exact for these polynomials)."""
    h, n_runs = 0.01, 5
    big_t = n_steps * h
    w0, w1, f0, f1 = RNG.normal(size=(4, n_runs, 1, 3)) * np.array([0.5, 5.0, 3.0, 20.0])[:, None, None, None]
    x, wq = np.polynomial.legendre.leggauss(10)
    # Increments of each interval, and integrals over [0, T] of α, υ with α(t) = w0 t + w1 t²/2 etc.
    edges = np.arange(n_steps + 1) * h
    dalpha = w0 * np.diff(edges)[None, :, None] + w1 * np.diff(edges**2 / 2)[None, :, None]
    dups = f0 * np.diff(edges)[None, :, None] + f1 * np.diff(edges**2 / 2)[None, :, None]
    t = 0.5 * big_t * (x + 1.0)[None, :, None]
    wt = (0.5 * big_t * wq)[None, :, None]
    alpha, ups = w0 * t + w1 * t**2 / 2, f0 * t + f1 * t**2 / 2
    omega, force = w0 + w1 * t, f0 + f1 * t
    beta = 0.5 * (wt * np.cross(alpha, omega)).sum(axis=1)
    scul = 0.5 * (wt * (np.cross(alpha, force) + np.cross(ups, omega))).sum(axis=1)
    s_alpha, s_ups = (wt * alpha).sum(axis=1), (wt * ups).sum(axis=1)
    # ΔR_SF to second order = ∫₀ᵀ ∫₀ᵗ (f + α × f) dτ dt = S_υ + ∫₀ᵀ (T − τ) α × f dτ.
    pos2 = s_ups + (wt * (big_t - t) * np.cross(alpha, force)).sum(axis=1)

    cyc = cycle_integrals(dalpha, dups, h)
    pos2_alg = cyc.s_ups + (np.cross(cyc.s_alpha, cyc.ups) + np.cross(cyc.alpha, cyc.s_ups)) / 6.0 + cyc.scrl
    # Results are O(1e-4)..O(1e-6); a few ulps of the O(1e-2) partial sums they are built from is ~1e-18.
    for got, want in [(cyc.beta, beta), (cyc.scul, scul), (cyc.s_alpha, s_alpha), (cyc.s_ups, s_ups), (pos2_alg,
                                                                                                      pos2)]:
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-19)


@pytest.mark.parametrize("n_steps", [1, 2, 3, 4])
@pytest.mark.parametrize("corrections", [True, False])
def test_bilinear_coefficients_reproduce_the_recursion(n_steps, corrections):
    """The production path (K x K coefficient matrices) equals the readable loop over intervals, any K."""
    h = 0.01
    dalpha, dups = RNG.normal(size=(2, 30, n_steps, 3)) * [[[[0.01]]], [[[0.1]]]]
    cyc = cycle_integrals(dalpha, dups, h, corrections)
    coef = _bilinear_coefficients(n_steps, h, corrections)
    cross = np.cross(dalpha[:, :, None, :], dups[:, None, :, :])  # Δα_a × Δυ_b  (N, K, K, 3)
    beta = np.einsum("ab,nabi->ni", coef.coning, np.cross(dalpha[:, :, None, :], dalpha[:, None, :, :]))
    rot = (np.cross(cyc.s_alpha, cyc.ups) + np.cross(cyc.alpha, cyc.s_ups)) / 6.0
    # Same arithmetic regrouped: agreement to rounding of O(1e-3) quantities.
    np.testing.assert_allclose(beta, cyc.beta, rtol=0, atol=1e-17)
    np.testing.assert_allclose(np.einsum("ab,nabi->ni", coef.sculling, cross), cyc.scul, rtol=0, atol=1e-17)
    np.testing.assert_allclose(np.einsum("ab,nabi->ni", coef.position, cross), cyc.scrl + rot, rtol=0, atol=1e-18)
    np.testing.assert_allclose(np.einsum("a,nai->ni", coef.s_weights, dups), cyc.s_ups, rtol=0, atol=1e-17)


# ---------------------------------------------------------------------------------------------------------------
# Against analytic truth
# ---------------------------------------------------------------------------------------------------------------


def test_constant_rate_and_specific_force_are_exact():
    """Constant ω and f: the closed-form attitude, ΔvRot and ΔRRot make the INS exact (truth by quadrature of
    p = p₀ + v₀ t + ½ g t² + ∫ (t − τ) R₀ R(ωτ) f dτ with scipy's Rotation)."""
    omega, force = np.array([0.3, -0.5, 0.8]), np.array([1.0, -2.0, -9.0])
    mat0 = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
    vel0, pos0, t_end = np.array([1.0, 2.0, 0.5]), np.array([10.0, -5.0, 3.0]), 1.0
    x, wq = np.polynomial.legendre.leggauss(60)
    tau, wq = 0.5 * t_end * (x + 1.0), 0.5 * t_end * wq
    force_e = mat0 @ Rotation.from_rotvec(np.outer(tau, omega)).as_matrix() @ force
    mat_true = mat0 @ Rotation.from_rotvec(omega * t_end).as_matrix()
    vel_true = vel0 + wq @ force_e + G_E * t_end
    pos_true = pos0 + vel0 * t_end + 0.5 * G_E * t_end**2 + (wq * (t_end - tau)) @ force_e
    truth = NavState(pos_true[None], vel_true[None], mat_true[None], np.zeros((1, 3)), np.zeros((1, 3)))
    for exact in (True, False):
        ins = StrapdownINS(exact_rotation=exact)
        nav = NavState(pos0[None], vel0[None], mat0[None], np.zeros((1, 3)), np.zeros((1, 3)))
        n = int(round(t_end / ins.dt_high))
        nav = run(ins, nav, np.tile(omega * ins.dt_high, (n, 1)), np.tile(force * ins.dt_high, (n, 1)))
        att, vel, pos = (e[0] for e in nav_errors(nav, truth))
        print(f"\nconstant rate, exact_rotation={exact}: att {att:.2e} rad, vel {vel:.2e} m/s, pos {pos:.2e} m")
        if exact:
            # 50 cycles, each a few roundings of O(10) numbers: 1e-12 is ~100x the rounding accumulation.
            assert att < 1e-12 and vel < 1e-12 and pos < 1e-12
        else:
            # ½ α × υ drops α × (α × υ)/6 ≈ (0.02 |ω|)² |f| 0.02 / 6 ≈ 3e-7 m/s per cycle, 50 cycles: ≈ 1e-5 m/s.
            assert vel > 1e-5


def test_coning_motion():
    """Classic coning, 2° half angle at 2 Hz, 20 s at rest. The two-sample algorithm's known residual drift is
    ε̇ = Ω θ² (Ω T)⁴ / 960 (Miller 1983); plain integration (α only) drifts by Ω θ² (Ω T)² / 12."""
    ins, plain = StrapdownINS(), StrapdownINS(corrections=False)
    t_end, half_angle, rate = 20.0, 2.0 * DEG, 2.0 * np.pi * 2.0
    dtheta, dvel = gl_increments(coning, t_end, ins.dt_high)
    nav0, truth = truth_nav(coning, [0.0]), truth_nav(coning, [t_end])
    att, vel, pos = (e[0] for e in nav_errors(run(ins, nav0, dtheta, dvel), truth))
    att_p, vel_p, pos_p = (e[0] for e in nav_errors(run(plain, nav0, dtheta, dvel), truth))
    print(f"\nconing  corrected: att {att:.3e} rad, vel {vel:.3e} m/s, pos {pos:.3e} m")
    print(f"coning  plain:     att {att_p:.3e} rad, vel {vel_p:.3e} m/s, pos {pos_p:.3e} m")
    omega_t = rate * ins.dt
    drift = rate * half_angle**2 * omega_t**4 / 960.0  # rad/s
    # The residual drift is the leading term; the next is smaller by (Ω T)² ≈ 0.06: 10 % covers it.
    assert att == pytest.approx(drift * t_end, rel=0.1)
    assert att_p == pytest.approx(rate * half_angle**2 * omega_t**2 / 12.0 * t_end, rel=0.1)
    assert att_p / att > 1000  # theory: 80 / (Ω T)² ≈ 1270
    # Tilt error δλ(t) ≤ ε̇ t (10 % margin as above) feeds |δv̇| ≤ g |δλ|: |δv| ≤ g ε̇ t²/2, |δp| ≤ g ε̇ t³/6.
    assert vel < 1.1 * GRAVITY_LISBON * drift * t_end**2 / 2
    assert pos < 1.1 * GRAVITY_LISBON * drift * t_end**3 / 6
    assert vel_p / vel > 300 and pos_p / pos > 300


def test_sculling_motion():
    """Classic sculling (no gravity, so the motion is pure sculling), 1° roll and 1 m/s² at 2 Hz, 20 s.

    By the coning/sculling duality (Ignagni 1998) the two-sample sculling residual is θ A (Ω T)⁴ / 960 m/s² and
    plain integration misses θ A (Ω T)² / 12 m/s²; the rotation axis is fixed, so the attitude is exact."""
    ins = StrapdownINS(gravity_e=np.zeros(3))
    plain = StrapdownINS(gravity_e=np.zeros(3), corrections=False)
    t_end, angle, rate, acc = 20.0, 1.0 * DEG, 2.0 * np.pi * 2.0, 1.0
    dtheta, dvel = gl_increments(sculling_no_gravity, t_end, ins.dt_high)
    nav0, truth = truth_nav(sculling_no_gravity, [0.0]), truth_nav(sculling_no_gravity, [t_end])
    att, vel, pos = (e[0] for e in nav_errors(run(ins, nav0, dtheta, dvel), truth))
    att_p, vel_p, pos_p = (e[0] for e in nav_errors(run(plain, nav0, dtheta, dvel), truth))
    print(f"\nsculling corrected: att {att:.3e} rad, vel {vel:.3e} m/s, pos {pos:.3e} m")
    print(f"sculling plain:     att {att_p:.3e} rad, vel {vel_p:.3e} m/s, pos {pos_p:.3e} m")
    omega_t = rate * ins.dt
    rectified = angle * acc * omega_t**4 / 960.0  # m/s², the residual velocity drift rate
    assert att < 1e-12  # fixed axis: 1000 exact rotations, rounding only
    # Leading-order terms; the next ones are smaller by (Ω T)² ≈ 0.06, hence 10 %.
    assert vel == pytest.approx(rectified * t_end, rel=0.1)
    assert pos == pytest.approx(rectified * t_end**2 / 2, rel=0.1)
    assert vel_p == pytest.approx(angle * acc * omega_t**2 / 12.0 * t_end, rel=0.1)
    assert vel_p / vel > 1000 and pos_p / pos > 1000  # theory: 80 / (Ω T)² ≈ 1270


def test_scrolling_reduces_local_position_error():
    """One cycle from the truth, for every cycle of 20 s of sculling with gravity (the cycles are the batch).

    Dropping ΔR_scr (linear in it: δp without = δp with − R̂_{m−1} ΔR_scr) must raise the local position error."""
    ins = StrapdownINS()
    dtheta, dvel = gl_increments(sculling, 20.0, ins.dt_high)
    n = len(dtheta) // 2
    t = np.arange(n + 1) * ins.dt
    start, end = truth_nav(sculling, t[:-1]), truth_nav(sculling, t[1:])
    nav, _ = ins.propagate(start, dtheta.reshape(n, 2, 3), dvel.reshape(n, 2, 3))
    err = nav.pos_e - end.pos_e
    scrl = cycle_integrals(dtheta.reshape(n, 2, 3), dvel.reshape(n, 2, 3), ins.dt_high).scrl
    err_no_scroll = err - np.einsum("nij,nj->ni", start.mat_eb, scrl)
    worst, worst_no = np.abs(err).max(), np.abs(err_no_scroll).max()
    print(f"\nlocal position error per cycle: with scrolling {worst:.2e} m, without {worst_no:.2e} m")
    # Scrolling is the last second-order term; with it the local error is higher order, so the gain is at least
    # the order gain 1/(Ω T)² ≈ 16 (observed ≈ 200: the residual also has a small constant): assert 50.
    assert worst_no / worst > 50


def test_manoeuvre_200_s():
    """AUV-like 200 s manoeuvre with error-free increments: the INS follows the truth.

    The mechanisation is exact for constant rates and its truncation is fourth order in Ω T (tests above); here
    Ω T ≤ 0.29 with small amplitudes, so the errors stay at the µm level. The bounds (1e-9 rad, 1e-6 m/s, 1e-4 m)
    are far below anything navigation-relevant (the IMU of Table II drifts by metres in this time) and are each
    exceeded by plain integration and by the second-order rotation compensation on this same trajectory, so a
    missing or wrong term fails the test."""
    t_end = 200.0
    ins = StrapdownINS()
    dtheta, dvel = gl_increments(manoeuvre, t_end, ins.dt_high)
    n_cycles = len(dtheta) // ins.steps_per_update
    t_check = np.arange(1, n_cycles + 1, 50) * ins.dt
    results = {}
    for name, model in [
        ("corrected", ins),
        ("plain", StrapdownINS(corrections=False)),
        ("first-order rotation", StrapdownINS(exact_rotation=False)),
    ]:
        nav, worst = truth_nav(manoeuvre, [0.0]), np.zeros(3)
        done = 0
        for t in t_check:
            upto = int(round(t / model.dt_high))
            nav = run(model, nav, dtheta[done:upto], dvel[done:upto])
            done = upto
            worst = np.maximum(worst, [e[0] for e in nav_errors(nav, truth_nav(manoeuvre, [t]))])
        results[name] = worst
        print(f"\nmanoeuvre {name:>20}: max att {worst[0]:.2e} rad, vel {worst[1]:.2e} m/s, pos {worst[2]:.2e} m")
    bounds = np.array([1e-9, 1e-6, 1e-4])
    assert np.all(results["corrected"] < bounds)
    assert np.any(results["plain"] > 100 * bounds)
    assert np.any(results["first-order rotation"] > 100 * bounds)
    speed = np.linalg.norm(manoeuvre(t_check)[1], axis=-1)
    assert 1.0 < speed.min() and speed.max() < 3.2  # AUV-like speeds, m/s


# ---------------------------------------------------------------------------------------------------------------
# Batching
# ---------------------------------------------------------------------------------------------------------------


def random_batch(n_runs, n_cycles, ins, seed):
    rng = np.random.default_rng(seed)
    nav = NavState(
        rng.normal(0, 50, (n_runs, 3)),
        rng.normal(0, 1, (n_runs, 3)),
        Rotation.random(n_runs, random_state=seed).as_matrix().reshape(n_runs, 3, 3),
        rng.normal(0, 0.1, (n_runs, 3)),
        rng.normal(0, 0.05, (n_runs, 3)),
    )
    k, h = ins.steps_per_update, ins.dt_high
    dtheta = rng.normal(0, 0.5, (n_runs, n_cycles, k, 3)) * h
    dvel = (rng.normal(0, 2, (n_runs, n_cycles, k, 3)) + [0, 0, -9.8]) * h
    # One run at ~5 rad/s (0.1 rad per cycle) so the closed-form (non-series) coefficient branch runs too.
    dtheta[-1] *= 10.0
    return nav, dtheta, dvel


def test_batch_independence():
    """Run 0 alone and inside a batch of 64 runs with different data: identical results."""
    ins = StrapdownINS()
    nav, dtheta, dvel = random_batch(64, 20, ins, seed=7)
    alone = nav.take(np.array([0]))
    for m in range(dtheta.shape[1]):
        nav, imu = ins.propagate(nav, dtheta[:, m], dvel[:, m])
        alone, imu_alone = ins.propagate(alone, dtheta[:1, m], dvel[:1, m])
    for name in ("pos_e", "vel_e", "mat_eb"):
        np.testing.assert_allclose(getattr(nav, name)[:1], getattr(alone, name), rtol=0, atol=1e-12)
    model, model_alone = ins.error_model(nav, imu), ins.error_model(alone, imu_alone)
    for key, block in model.F.items():
        np.testing.assert_allclose(np.broadcast_to(block, (64, 3, 3))[:1], np.broadcast_to(model_alone.F[key],
                                                                                           (1, 3, 3)), atol=1e-12)


def test_propagate_leaves_input_alone_and_reports_mean_compensated_imu():
    ins = StrapdownINS()
    nav, dtheta, dvel = random_batch(5, 1, ins, seed=3)
    before = nav.copy()
    new, imu = ins.propagate(nav, dtheta[:, 0], dvel[:, 0])
    for name in ("pos_e", "vel_e", "mat_eb", "bias_acc_b", "bias_gyro_b"):
        assert np.array_equal(getattr(nav, name), getattr(before, name))
    assert new.bias_gyro_b is not nav.bias_gyro_b
    np.testing.assert_allclose(imu.omega_b, dtheta[:, 0].mean(axis=1) / ins.dt_high - nav.bias_gyro_b, atol=1e-13)
    np.testing.assert_allclose(imu.specific_force_b, dvel[:, 0].mean(axis=1) / ins.dt_high - nav.bias_acc_b,
                               atol=1e-13)
    assert imu.dt == ins.dt and np.array_equal(imu.dtheta_b, dtheta[:, 0])
    # Re-orthonormalised: RᵀR = I to rounding even after the large-rotation run.
    gram = np.swapaxes(new.mat_eb, -1, -2) @ new.mat_eb
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-14)


# ---------------------------------------------------------------------------------------------------------------
# Error model
# ---------------------------------------------------------------------------------------------------------------


def dense(blocks, n_rows, n_cols, row_layout, col_slices):
    out = np.zeros((n_rows, n_cols))
    for (row, col), block in blocks.items():
        out[row_layout.slice(row), col_slices[col]] = np.broadcast_to(block, (1,) + np.shape(block)[-2:])[0]
    return out


def perturbed(nav, dx):
    """The INS state whose error w.r.t. ``nav`` is dx (N, 15): p + δp, v + δv, R(δλ) R, b + δb."""
    return NavState(nav.pos_e + dx[:, 0:3], nav.vel_e + dx[:, 3:6], exp_so3(dx[:, 6:9]) @ nav.mat_eb,
                    nav.bias_acc_b + dx[:, 9:12], nav.bias_gyro_b + dx[:, 12:15])


def error_of(est, ref):
    """Error estimate − reference in the navbench convention (δλ from R̃ = R̂ Rᵀ)."""
    return np.concatenate([est.pos_e - ref.pos_e, est.vel_e - ref.vel_e,
                           log_so3(est.mat_eb @ np.swapaxes(ref.mat_eb, -1, -2)),
                           est.bias_acc_b - ref.bias_acc_b, est.bias_gyro_b - ref.bias_gyro_b], axis=-1)


def one_cycle_case():
    """A state and one cycle of linearly varying ω (|ω| ≈ 0.9 rad/s, ω̇ ≈ 2.7 rad/s²) and f (≈ g, ḟ ≈ 3.7 m/s³)."""
    ins = StrapdownINS()
    h = ins.dt_high
    mat0 = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix()
    nav = NavState(np.array([[1.0, 2, 3]]), np.array([[1.5, 0.3, -0.1]]), mat0[None],
                   np.array([[0.05, -0.1, 0.08]]), np.array([[0.01, -0.02, 0.03]]))
    t_mid = ((np.arange(2) + 0.5) * h - h)[:, None]
    dtheta = ((np.array([0.4, -0.6, 0.5]) + np.array([2.0, 1.0, -1.5]) * t_mid) * h)[None]
    dvel = ((np.array([0.5, 0.8, -9.8]) + np.array([3.0, -2.0, 1.0]) * t_mid) * h)[None]
    return ins, nav, dtheta, dvel


def test_error_model_matches_finite_differences():
    """Φ = expm(F T) against central differences of the INS itself over one cycle (perturb the start state by ±ε
    along each error axis, propagate with the same increments, difference the errors of the end states)."""
    ins, nav, dtheta, dvel = one_cycle_case()
    nominal, imu = ins.propagate(nav, dtheta, dvel)
    eps, n_x = 1e-6, LAYOUT.size
    dx = np.concatenate([np.eye(n_x), -np.eye(n_x)]) * eps
    batch = nav.take(np.zeros(2 * n_x, dtype=int))
    ends, _ = ins.propagate(perturbed(batch, dx), np.repeat(dtheta, 2 * n_x, 0), np.repeat(dvel, 2 * n_x, 0))
    err = error_of(ends, nominal.take(np.zeros(2 * n_x, dtype=int)))
    phi_fd = (err[:n_x] - err[n_x:]).T / (2 * eps)

    model = ins.error_model(nominal, imu)
    cols = {name: LAYOUT.slice(name) for name in LAYOUT.names}
    phi = expm(dense(model.F, n_x, n_x, LAYOUT, cols) * ins.dt)
    mismatch = np.abs(phi_fd - phi).max()
    # A constant F over the cycle (midpoint) misses the variation of R̂ f̂ inside it in the T²-order blocks
    # (vel, bias_gyro), (pos, att): ≤ T²/2 · |d(R̂ f̂)/dt| T ≈ 2e-4 · (|ω| g + |ḟ|) · 0.02 ≈ 5e-5. Finite-difference
    # truncation (ε² ~ 1e-12) and rounding (1e-16/ε = 1e-10) are negligible. Sign errors give O(0.1..1) mismatches.
    tol = 0.5 * ins.dt**2 * (0.9 * GRAVITY_LISBON + 3.7) * ins.dt
    print(f"\nmax |Φ_fd − expm(F T)| = {mismatch:.2e} (tolerance {tol:.1e})")
    assert mismatch < tol
    # The end-of-cycle linearisation (R̂_m, and f̂ resolved with R̂_m) would fail this test: the midpoint matters.
    end = dict(model.F)
    end[("vel", "att")] = -skew(np.einsum("nij,nj->ni", nominal.mat_eb, imu.specific_force_b))
    end[("vel", "bias_acc")] = end[("att", "bias_gyro")] = -nominal.mat_eb
    assert np.abs(phi_fd - expm(dense(end, n_x, n_x, LAYOUT, cols) * ins.dt)).max() > 10 * tol


def test_error_model_structure():
    ins, nav, dtheta, dvel = one_cycle_case()
    nominal, imu = ins.propagate(nav, dtheta, dvel)
    model = ins.error_model(nominal, imu)
    assert set(model.F) == {("pos", "vel"), ("vel", "att"), ("vel", "bias_acc"), ("att", "bias_gyro")}
    assert set(model.G) == {("vel", "acc_noise"), ("att", "gyro_noise"), ("bias_acc", "acc_bias_walk"),
                            ("bias_gyro", "gyro_bias_walk")}
    assert set(model.psd) == {"acc_noise", "gyro_noise", "acc_bias_walk", "gyro_bias_walk"}
    np.testing.assert_array_equal(model.G[("bias_acc", "acc_bias_walk")], -np.eye(3))
    np.testing.assert_array_equal(model.F[("pos", "vel")], np.eye(3))
    # The noise blocks are the mid-cycle attitude (orthonormal to first order in α ≈ 0.02 rad: RᵀR − I ~ α²/4).
    mat_mid = model.G[("vel", "acc_noise")][0]
    np.testing.assert_allclose(mat_mid.T @ mat_mid, np.eye(3), atol=1e-3)
    np.testing.assert_array_equal(model.F[("att", "bias_gyro")], -model.G[("att", "gyro_noise")])


def test_noise_covariance_matches_monte_carlo():
    """Readings with per-sample white noise (σ per axis at 100 Hz, as in Table II) give one-cycle error covariances
    equal to the Van Loan discretisation of (F, G, psd) — checks psd_from_sample_std, G and the psd units."""
    sigma_acc, sigma_gyro = np.array([0.6, 1.2, 2.0]) * MG, np.array([0.05, 0.1, 0.02]) * DEG_PER_S
    ins = StrapdownINS(acc_noise_psd=psd_from_sample_std(sigma_acc, 100.0),
                       gyro_noise_psd=psd_from_sample_std(sigma_gyro, 100.0))
    _, nav, dtheta, dvel = one_cycle_case()
    n_runs = 20000
    rng = np.random.default_rng(11)
    h = ins.dt_high
    noisy_theta = dtheta + rng.normal(size=(n_runs, 2, 3)) * sigma_gyro * h
    noisy_vel = dvel + rng.normal(size=(n_runs, 2, 3)) * sigma_acc * h
    nominal, imu = ins.propagate(nav, dtheta, dvel)
    ends, _ = ins.propagate(nav.take(np.zeros(n_runs, dtype=int)), noisy_theta, noisy_vel)
    err = error_of(ends, nominal.take(np.zeros(n_runs, dtype=int)))[:, :9]  # pos, vel, att
    cov_mc = np.cov(err, rowvar=False)

    model = ins.error_model(nominal, imu)
    noise_cols, start = {}, 0
    for name in ("acc_noise", "gyro_noise", "acc_bias_walk", "gyro_bias_walk"):
        noise_cols[name], start = slice(start, start + 3), start + 3
    n_x = LAYOUT.size
    F = dense(model.F, n_x, n_x, LAYOUT, {name: LAYOUT.slice(name) for name in LAYOUT.names})
    G = dense(model.G, n_x, start, LAYOUT, noise_cols)
    Q = np.diag(np.concatenate([np.broadcast_to(model.psd[name], (3,)) for name in noise_cols]))
    # Van Loan: expm([[−F, G Q Gᵀ], [0, Fᵀ]] T) = [[·, Φ⁻¹ Q_d], [0, Φᵀ]].
    van_loan = expm(np.block([[-F, G @ Q @ G.T], [np.zeros((n_x, n_x)), F.T]]) * ins.dt)
    phi = van_loan[n_x:, n_x:].T
    q_d = (phi @ van_loan[:n_x, n_x:])[:9, :9]
    # Sample variances of N = 20000 draws have relative std √(2/N) = 1 %: 5 % is a 5σ bound. The held-sample
    # noise is not white inside the cycle; over the whole cycle (what matters) the increment variances agree
    # exactly, and the pos/att terms it shapes are O(T) smaller.
    scale = np.sqrt(np.outer(np.diag(q_d), np.diag(q_d)))
    vel_att = np.r_[3:9]
    assert np.all(np.abs(np.diag(cov_mc)[vel_att] / np.diag(q_d)[vel_att] - 1) < 0.05)
    assert np.all(np.abs(cov_mc - q_d)[np.ix_(vel_att, vel_att)] < 0.05 * scale[np.ix_(vel_att, vel_att)])


# ---------------------------------------------------------------------------------------------------------------
# Closed-form pieces
# ---------------------------------------------------------------------------------------------------------------


def test_rotation_coefficients_are_continuous_at_the_series_switch():
    from navbench_strapdown.ins import _SERIES_THETA_SQ, _rotation_coefficients

    theta_sq = _SERIES_THETA_SQ * np.array([1.0 - 1e-9, 1.0 + 1e-9, 0.5, 4.0])
    theta = np.sqrt(theta_sq)
    a, b, c, e = _rotation_coefficients(theta_sq.copy())
    exact_b = 2.0 * np.sin(theta / 2) ** 2 / theta_sq
    # Direct float closed forms, accurate to ~12 eps/θ² ≈ 3e-12 relative at these angles: 1e-10 is the bound.
    for got, want in [(a, np.sin(theta) / theta), (b, exact_b), (c, (1 - np.sin(theta) / theta) / theta_sq),
                      (e, (0.5 - exact_b) / theta_sq)]:
        np.testing.assert_allclose(got, want, rtol=1e-10)


@pytest.mark.parametrize("max_angle", [np.pi - 1e-3, 0.05, 1e-6])
def test_exp_rows_match_scipy(max_angle):
    from navbench_strapdown.ins import _exp_so3_rows, _rotation_coefficients

    axes = RNG.normal(size=(50, 3))
    rotvec = axes / np.linalg.norm(axes, axis=1, keepdims=True) * RNG.uniform(0, max_angle, (50, 1))
    a, b, _, _ = _rotation_coefficients(np.einsum("ni,ni->n", rotvec, rotvec))
    # Entries of magnitude <= 1 from correctly rounded coefficients: a few ulps.
    np.testing.assert_allclose(_exp_so3_rows(rotvec, a, b), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-14)


# ---------------------------------------------------------------------------------------------------------------
# Second-order terms (diagnostic option)
# ---------------------------------------------------------------------------------------------------------------


def _second_order_case(blocks: tuple[int, int], seed: int):
    """Antithetic start errors ±δ (N pairs) on two error blocks (start columns), correlated, and the INS end errors.

    The INS's own state is the estimate (the formula is evaluated at its R̂ and f̂, as the filter does); each
    truth starts at estimate − δ and integrates the same raw increments with its own bias. Averaging a pair cancels
    every odd order of the exact error propagation, so the mean end error is its second-order part (+ O(δ⁴)); the
    covariance the drift formula gets is the pairs' own second moment, so the Gaussian expectation in the formula
    holds exactly for these samples (no Monte Carlo error to allow for).
    """
    ins, nav, dtheta, dvel = one_cycle_case()
    rng = np.random.default_rng(seed)
    n_pairs = 500
    scale = np.r_[np.full(3, 3.0 * DEG), np.full(3, 10.0 * MG if blocks[1] == 9 else 2.0 * DEG_PER_S)]
    mix = np.eye(6) + 0.6 * rng.normal(size=(6, 6))  # a dense correlation between the two blocks
    draws = (rng.normal(size=(n_pairs, 6)) @ mix.T) * scale / np.sqrt(np.diag(mix @ mix.T))
    dx = np.zeros((2 * n_pairs, 15))
    for j, start in enumerate(blocks):
        dx[:n_pairs, start:start + 3] = draws[:, 3 * j:3 * j + 3]
    dx[n_pairs:] = -dx[:n_pairs]
    nominal, imu = ins.propagate(nav, dtheta, dvel)
    batch = nav.take(np.zeros(2 * n_pairs, dtype=int))
    truths, _ = ins.propagate(perturbed(batch, -dx), np.repeat(dtheta, 2 * n_pairs, 0),
                              np.repeat(dvel, 2 * n_pairs, 0))
    mean_err = error_of(nominal.take(np.zeros(2 * n_pairs, dtype=int)), truths).mean(axis=0)
    P = (dx.T @ dx / (2 * n_pairs))[None]
    return ins, nominal, imu, P, mean_err


def test_second_order_velocity_terms_match_the_exact_ins():
    """The expected −½[δλ×]² R̂f̂ + [δλ×] R̂δb_a over one cycle against the INS propagated from ±δ (δλ, δb_a)."""
    ins, nominal, imu, P, mean_err = _second_order_case((6, 9), seed=3)
    both = StrapdownINS(second_order=["attitude", "bias_acc"])
    drift = both.second_order_drift(nominal, imu, P)
    predicted = drift["vel"][0] * ins.dt
    print(f"\nsecond-order mean δv: |INS − formula| / |formula| = "
          f"{np.linalg.norm(mean_err[3:6] - predicted) / np.linalg.norm(predicted):.1e}")
    # Fourth-order remainder (δλ ≈ 3° ⇒ δλ² ≈ 3e-3 relative) and the rotation of R̂f̂ inside the cycle
    # ((|ω| T)² ≈ 3e-4): 2 % of the second-order mean; the first-order model alone (zero) is 100 % off.
    np.testing.assert_allclose(mean_err[3:6], predicted, rtol=0, atol=0.02 * np.linalg.norm(predicted))
    np.testing.assert_allclose(drift["att"], 0.0)
    # Each term on its own is more than 5 % of the total, so a sign error in either one (a mismatch of twice the
    # term) fails the 2 % bound above.
    for term in ("attitude", "bias_acc"):
        part = StrapdownINS(second_order=[term]).second_order_drift(nominal, imu, P)["vel"][0] * ins.dt
        assert np.linalg.norm(part) > 0.05 * np.linalg.norm(predicted)


def test_second_order_attitude_term_matches_the_exact_ins():
    """The expected ½[δλ×] R̂δb_ω of δλ̇ (J_l(δλ)⁻¹ of the exact R̃̇ R̃ᵀ = [−R̂δb_ω ×]) against the INS from ±δ."""
    ins, nominal, imu, P, mean_err = _second_order_case((6, 12), seed=5)
    drift = StrapdownINS(second_order=["bias_gyro"]).second_order_drift(nominal, imu, P)
    predicted = drift["att"][0] * ins.dt
    print(f"\nsecond-order mean δλ: |INS − formula| / |formula| = "
          f"{np.linalg.norm(mean_err[6:9] - predicted) / np.linalg.norm(predicted):.1e}")
    assert np.linalg.norm(predicted) > 1e-7  # rad over one cycle: well above the test's rounding (1e-12)
    np.testing.assert_allclose(mean_err[6:9], predicted, rtol=0, atol=0.02 * np.linalg.norm(predicted))
    np.testing.assert_allclose(drift["vel"], 0.0)


@pytest.mark.parametrize("value", ["attitude", ["attitude", "quadratic"], [1]])
def test_second_order_bad_terms_are_one_line(value):
    with pytest.raises(ConfigError) as info:
        StrapdownINS(second_order=value)
    assert "second_order" in str(info.value) and "\n" not in str(info.value)
