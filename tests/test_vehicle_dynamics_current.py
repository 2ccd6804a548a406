"""The VD source's water-current block (``estimate_current = true``) and its settling phase (``settle_s``).

Independent truths: finite differences of the source's own residual and one-step propagation (not its Jacobian
code), the structure ``v_r = R̂ᵀ(v̂ − E ĉ)`` (the model sees only v − c), and Monte Carlo NEES against the truth.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from navbench import testing
from navbench.config import load_toml
from navbench.errors import ConfigError
from navbench.plugins import load_registry
from navbench.protocols import NavState, StepContext
from navbench.rng import RunStreams
from navbench.simulation.navigation import NavigationSystem
from navbench.simulation.pipeline import get_truth
from navbench.simulation.scenario import resolve_scenario
from navbench.simulation.strategy import strategy_from_mapping

REGISTRY = load_registry()
VD = REGISTRY.get("aiding", "vehicle_dynamics").obj
E_H = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # horizontal current (n, e) into e
PARAMS = {"level": 1, "estimate_current": True}


def _current_scenario() -> dict:
    """The paper's scenario cut to 12 s, with a 0.3 m/s current from 110° acting from 2 s (no outage)."""
    raw = copy.deepcopy(load_toml(testing.DEFAULT_SCENARIO_FILE))
    raw.pop("matrix", None)
    raw["scenario"]["duration_s"] = 12.0
    raw["truth"]["current"] = {"speed_mps": 0.3, "from_deg": 110.0, "start_s": 2.0, "end_s": 12.0}
    raw["sensors"]["usbl"]["outages_s"] = []
    return raw


@pytest.fixture(scope="module")
def kit():
    return testing.make_context(_current_scenario(), n_runs=3, seed=1, duration_s=12.0, registry=REGISTRY)


@pytest.mark.parametrize("time_s", [1.0, 6.0])
def test_current_block_sees_only_water_relative_velocity(kit, time_s):
    """v and c enter the model only as v − c: H[current] = −H[vel] E and F[omega, current] = −F[omega, vel] E."""
    pr = testing.probe(VD, kit, PARAMS, time_s)
    H = pr.result.H
    assert np.allclose(H["current"], -H["vel"] @ E_H, rtol=0, atol=1e-15)
    F = testing._clone(pr.before).propagate(kit.step_context(pr.k, pr.layout)).F
    assert np.allclose(F[("omega", "current")], -F[("omega", "vel")] @ E_H, rtol=0, atol=1e-15)


@pytest.mark.parametrize("time_s", [1.0, 6.0, 9.0])
def test_current_jacobian_matches_finite_differences(kit, time_s):
    """H[current] against central differences through the whole chain (correct → propagate → residual)."""
    pr = testing.probe(VD, kit, PARAMS, time_s)
    J = pr.jacobian("current", 1e-4)
    # The plant Jacobians are analytic and the residual is smooth in ĉ: central differences with a 1e-4 m/s step on
    # a 2 m/s water speed are exact to ~(1e-4/2)² relative; 1e-5 leaves margin, a sign error gives 2.
    err = np.linalg.norm(J - pr.result.H["current"], axis=-1)
    assert np.all(err <= 1e-5 * np.linalg.norm(J, axis=-1) + 1e-9), (J[0], pr.result.H["current"][0])
    assert np.linalg.norm(J[:, 3:]) > 1e-3  # z_v does depend on the current (not a vacuous comparison)


def _omega_after_step(pr, kit, ctx, extra=None, nav_block=None, d=None):
    """ω̂ error after the step's propagate, with the previous a-posteriori point moved by d (nav or extra block)."""
    src = testing._clone(pr.before)
    prev = pr.prev
    if nav_block is not None:
        nav, imu = testing.perturb_state(prev.nav, prev.imu, nav_block, d)
        prev = StepContext(prev.k, prev.time_s, nav, imu, prev.sensors, prev.layout)
    dx = {name: np.zeros((kit.n_runs, size)) for name, size in src.extra_states}
    if extra is not None:
        dx[extra] = -d  # correct() applies estimate − dx
    src.correct(dx, prev)
    src.propagate(ctx)
    return src.error_against_truth(kit.truth, kit.truth_index(pr.k))["omega"]


@pytest.mark.parametrize("time_s", [1.0, 6.0])
@pytest.mark.parametrize(("block", "size", "step"), [("current", 2, 1e-4), ("vel", 3, 1e-4), ("att", 3, 1e-5),
                                                     ("omega", 3, 1e-5)])
def test_omega_rows_of_F_match_one_step_propagation(kit, time_s, block, size, step):
    """The ω̂ rows of F against central differences of the source's own RK4 step: Φ = I·[block is omega] + F dt
    + F_ωω F dt²/2."""
    pr = testing.probe(VD, kit, PARAMS, time_s)
    ctx = kit.step_context(pr.k, pr.layout)
    F = testing._clone(pr.before).propagate(ctx).F
    J = np.zeros((kit.n_runs, 3, size))
    for j in range(size):
        d = np.zeros((kit.n_runs, size))
        d[:, j] = step
        kw = {"extra": block} if block in ("current", "omega") else {"nav_block": block}
        J[:, :, j] = (_omega_after_step(pr, kit, ctx, d=d, **kw) - _omega_after_step(pr, kit, ctx, d=-d, **kw)) / (
            2 * step)
    dt, F_ww, F_b = kit.dt, F[("omega", "omega")], F[("omega", block)]
    phi = F_b * dt + F_ww @ F_b * dt**2 / 2 + (np.eye(3) if block == "omega" else 0.0)
    # The series is exact to O((‖F_ωω‖ dt)²/6) ≈ 1e-4 relative, and the rows are linearised at the previous
    # a-priori point rather than the a-posteriori one (module docstring), measured ≲ 6e-3 relative here; 2e-2
    # leaves margin while a sign error (2) or a missing block (1) fails.
    rel = np.linalg.norm(J - phi, axis=(1, 2)) / np.linalg.norm(phi, axis=(1, 2))
    assert np.all(rel < 2e-2), rel


def test_current_diagnostics_are_estimate_minus_truth(kit):
    pr = testing.probe(VD, kit, PARAMS, 6.0)
    src = testing._clone(pr.before)
    ctx = kit.step_context(pr.k, pr.layout)
    src.propagate(ctx)
    src.residual(ctx)
    index = kit.truth_index(pr.k)
    diag = src.diagnostics(kit.truth, index)
    expected = src.current_e[:, :2] - kit.truth.current_e[index, :2]
    assert np.abs(kit.truth.current_e[index, :2]).max() > 0.25  # the 0.3 m/s current acts here
    assert np.array_equal(diag["vd_current_err_n"], expected[:, 0])
    assert np.array_equal(diag["vd_current_err_e"], expected[:, 1])
    assert np.array_equal(src.error_against_truth(kit.truth, index)["current"], expected)


def test_settling_phase_loosens_r_and_q_then_returns_to_the_steady_tuning(kit):
    steady = {**PARAMS, "accel_model_sd_mps2": 0.02, "omega_model_psd": 1e-6}
    settling = {**steady, "settle_s": 3.0, "settle_accel_sd_mps2": 0.5, "settle_omega_psd": 1e-3}

    def r_and_psd(params, time_s):
        pr = testing.probe(VD, kit, params, time_s)
        src = testing._clone(pr.before)
        ctx = kit.step_context(pr.k, pr.layout)
        psd = src.propagate(ctx).psd["vd_omega_model"]
        return src.residual(ctx).R, psd

    for time_s, extra_var, omega_psd in ((2.0, 0.5**2 - 0.02**2, 1e-3), (4.0, 0.0, 1e-6)):
        (R_settle, psd_settle), (R_steady, psd_steady) = r_and_psd(settling, time_s), r_and_psd(steady, time_s)
        assert np.all(psd_settle == omega_psd) and np.all(psd_steady == 1e-6)
        # Only the model-error variance of z_v changes (the same state, so every other term of R is identical).
        expected = np.zeros((6, 6))
        expected[3:, 3:] = extra_var * np.eye(3)
        assert np.allclose(R_settle - R_steady, expected, rtol=0, atol=1e-15)
    # A settle value below the steady one never tightens the filter (the larger of the two is used).
    src = VD(setup=kit.setup(), **{**settling, "settle_accel_sd_mps2": 0.0, "settle_omega_psd": 0.0})
    assert src.settle_accel_var == 0.02**2 and src.settle_omega_psd == 1e-6


@pytest.mark.parametrize(("key", "value"), [("settle_s", -1.0), ("settle_accel_sd_mps2", -0.1),
                                            ("settle_omega_psd", float("nan")), ("current_walk_psd", -1e-4)])
def test_bad_settle_or_current_parameters_name_the_key(kit, key, value):
    with pytest.raises(ConfigError, match=rf"aiding\.vehicle_dynamics\.{key} = .*must be >= 0"):
        VD(setup=kit.setup(), **{**PARAMS, key: value})


def test_water_acceleration_of_a_current_ramp_appears_in_z_v():
    """The physics behind the current terms of R and M: at the truth (every estimate exact, noise-free IMU), z_v is
    −R̂ᵀ Δc/dt over a step where the current ramps up — the accelerometer reads the water's acceleration — and ~0
    where the current is steady. Independent truth: the truth generator's current ramp and exact IMU increments."""
    raw = _current_scenario()
    kit = testing.make_context(raw, n_runs=1, seed=1, duration_s=12.0, registry=REGISTRY)
    truth, K, dt = kit.truth, kit.steps_per_update, kit.dt
    zero = np.zeros((1, 3))
    for t_s, ramping in ((2.5, True), (8.0, False)):  # the 1 s raised-cosine ramp starts at 2 s
        k = int(round(t_s / dt))
        src = VD(setup=kit.setup(), level=0, estimate_current=True)
        i0, i1 = (k - 1) * K, k * K
        nav0 = NavState(truth.pos_e[i0][None], truth.vel_e[i0][None], truth.mat_eb[i0][None], zero.copy(), zero.copy())
        nav1 = NavState(truth.pos_e[i1][None], truth.vel_e[i1][None], truth.mat_eb[i1][None], zero.copy(), zero.copy())
        src.initial_covariance(nav0)
        src.omega_b = truth.omega_b[i0][None].copy()
        src.current_e = truth.current_e[i0][None].copy()
        imu0 = testing.imu_step(truth.dtheta_b[None, i0 - K:i0], truth.dvel_b[None, i0 - K:i0], zero, zero, dt)
        src.correct({"omega": np.zeros((1, 3)), "current": np.zeros((1, 2))},
                    StepContext(k - 1, (k - 1) * dt, nav0, imu0, kit.sensors, None))
        imu1 = testing.imu_step(truth.dtheta_b[None, i0:i1], truth.dvel_b[None, i0:i1], zero, zero, dt)
        ctx = StepContext(k, k * dt, nav1, imu1, kit.sensors, None)
        src.propagate(ctx)
        z_v = src.residual(ctx).z[0, 3:]
        water_acc_b = truth.mat_eb[i1].T @ (truth.current_e[i1] - truth.current_e[i0]) / dt
        if ramping:
            assert np.linalg.norm(water_acc_b) > 0.2  # 0.3 m/s in 1 s: a real signal, not rounding
            # What remains is the level-0 model's discretisation floor (≲ 3e-3 m/s², measured along the mission)
            # plus the step-start current used for v̂_r (|Δc| ≈ 0.01 m/s × damping 0.6 s⁻¹): 1e-2 absolute.
            assert np.allclose(z_v, -water_acc_b, atol=1e-2), (z_v, -water_acc_b)
        else:
            assert np.linalg.norm(water_acc_b) < 1e-12 and np.linalg.norm(z_v) < 3e-3


def test_current_noise_terms_of_r_and_m_match_a_simulated_random_walk(kit):
    """R's water-acceleration term and M[current] against a Monte Carlo of the filter's own current model: a random
    walk of PSD q simulated at 20 sub-steps per filter step; z_v's share is −R̂ᵀE (mean ċ over the step)."""
    q = 4e-4
    base = {**PARAMS, "accel_model_sd_mps2": 0.0, "current_walk_psd": 0.0}
    pr0 = testing.probe(VD, kit, base, 6.0)
    pr = testing.probe(VD, kit, {**base, "current_walk_psd": q}, 6.0)
    dt = kit.dt
    R_added = pr.result.R[:, 3:, 3:] - pr0.result.R[:, 3:, 3:]
    M = pr.result.cross_cov["current"][:, :, 3:]  # (N, 2, 3) against z_v
    assert np.all(pr.result.cross_cov["current"][:, :, :3] == 0.0)  # z_ω does not see the water
    rng = np.random.default_rng(7)
    n_draws, sub = 200_000, 20
    increments = rng.standard_normal((n_draws, sub, 2)) * np.sqrt(q * dt / sub)
    delta_c = increments.sum(axis=1)  # the true current's change over the step
    w = -delta_c  # the error δc = ĉ − c moves by −Δc (ĉ is held): the process noise behind the predict's Qd
    mat_be_h = np.swapaxes(kit.nav_at(pr.k).mat_eb, 1, 2)[0] @ E_H  # R̂ᵀE of run 0
    v = -(delta_c / dt) @ mat_be_h.T  # z_v's share: −R̂ᵀE (Δc/dt)
    # Sample (co)variances of 2e5 draws: relative standard error ≈ √(2/2e5) ≈ 3e-3; 2e-2 is > 6σ.
    assert np.allclose(R_added[0], v.T @ v / n_draws, rtol=0, atol=2e-2 * q / dt)
    assert np.allclose(M[0], w.T @ v / n_draws, rtol=0, atol=2e-2 * q)


# ------------------------------------------------------------------------------------------------------------------
# The initial-transient lock-in (docs/results-morgado2014.md, "Beyond the paper")
# ------------------------------------------------------------------------------------------------------------------

def _nees_after(settle_s: float, n_runs: int = 20, duration_s: float = 40.0) -> float:
    """Run-averaged NEES over t ∈ [30, 40] s of a tightly tuned vdc-l0 (current-free 40 s of the paper's mission,
    Table III initial errors), with the given settling phase."""
    raw = copy.deepcopy(load_toml(testing.DEFAULT_SCENARIO_FILE))
    raw.pop("matrix", None)
    raw["scenario"]["duration_s"] = duration_s
    raw["truth"]["current"] = {"speed_mps": 0.0}
    raw["sensors"]["usbl"]["outages_s"] = []
    scenario = resolve_scenario(raw, REGISTRY)
    aid = [{"id": "usbl_tight"}, {"id": "magnetometer"},
           {"id": "vehicle_dynamics", "level": 0, "estimate_current": True, "accel_model_sd_mps2": 0.01,
            "omega_model_psd": 1e-6, "current_walk_psd": 1e-4, "settle_s": settle_s}]
    strategy = strategy_from_mapping("vdc-l0-test", {"aiding": aid}, REGISTRY)
    truth = get_truth(scenario, REGISTRY)
    result = NavigationSystem(scenario, strategy, truth, RunStreams(2014, tuple(range(n_runs)), scenario.name),
                              REGISTRY, output_rate_hz=2.0).run()
    window = result.time_s >= 30.0
    return float(np.nanmean(result.arrays["nees"][:, window]))


@pytest.mark.slow
def test_settling_phase_prevents_the_initial_transient_lock_in():
    """The symptom of the tight vdc-l0 tuning: at the paper's initial errors, without a settling phase the filter's
    P collapses in the first seconds around wrong estimates (run-averaged NEES ~1200 for 20 states at 30–40 s,
    measured); with the loose VD for the first 20 s it is consistent to conservative (15.4, measured)."""
    dof = 20
    # 20 runs (seed 2014: they include the runs with 2.8σ initial velocity errors that lock in). Bounds of a
    # 20-run, 20-state average NEES at one instant are [17.4, 22.9] (95 %); the 10 s window is correlated, so the
    # test only asks for "not overconfident" (< 1.5 dof) and "not absurdly conservative" (> 0.5 dof).
    assert 0.5 * dof < _nees_after(settle_s=20.0) < 1.5 * dof
    assert _nees_after(settle_s=0.0) > 5 * dof  # the lock-in this phase exists for (the test can fail)
