"""Finite-difference Jacobians of every residual of usbl_tight, magnetometer and vehicle_dynamics (z_ω and z_v),
w.r.t. δp, δv, δλ, δb_a, δb_ω and the VD extra state δω, at several random states.

Differences are central, through :class:`navbench.testing.Probe` (which rebuilds the ImuStep with the perturbed
biases, and perturbs δω before the step's propagate): ``z(x̂ + d) − z(x̂) ≈ +H d`` since ``z ≈ H δx``, ``δx = x̂ − x``.
"""

from __future__ import annotations

import numpy as np
import pytest

from navbench import testing
from navbench.estimation import so3
from navbench.plugins import load_registry

BLOCKS = ("pos", "vel", "att", "bias_acc", "bias_gyro")
#: Small steps: the central-difference error is ~(step/scale)² f''' — ≲ 1e-8 relative with these — and rounding
#: (eps × terms ≤ 1e5 / step) stays ≲ 1e-9 of the smallest non-zero entries checked.
STEPS = {"pos": 1e-3, "vel": 1e-4, "att": 1e-5, "bias_acc": 1e-4, "bias_gyro": 1e-5, "omega": 1e-5}
STATES = [(0, 1.0), (1, 4.0), (2, 7.0)]  # (seed of the nav errors and plant draws, time s): three random states


def _probe(source_id, seed, time_s, params=None, n_runs=3):
    registry = load_registry()
    kit = testing.make_context(n_runs=n_runs, seed=seed, duration_s=10.0, registry=registry)
    return testing.probe(registry.get("aiding", source_id).obj, kit, params, time_s)


def _assert_close(J, H, rtol, atol, what):
    """Per (run, row): ‖J − H‖ ≤ rtol ‖J‖ + atol."""
    err = np.linalg.norm(J - H, axis=-1)
    ok = err <= rtol * np.linalg.norm(J, axis=-1) + atol
    assert ok.all(), f"{what}: worst error {err.max():.3g}, J[0] = {J[0]}, H[0] = {H[0]}"


@pytest.mark.parametrize(("seed", "time_s"), STATES)
def test_usbl_tight_jacobians(seed, time_s):
    pr = _probe("usbl_tight", seed, time_s)
    res = pr.result
    assert res.z.shape[1] == 10  # 4 ranges + 6 RDOAs
    for block in BLOCKS:
        J = pr.jacobian(block, STEPS[block])
        H = res.H.get(block, np.zeros_like(J))
        # H is the exact derivative at the estimate: central differences of a range at ≥ 10 m with 1 mm / 10 µrad
        # steps are exact to (1e-3/10)² ≈ 1e-8 relative; 1e-6 leaves margin, a sign error gives 2.
        _assert_close(J, H, 1e-6, 1e-10, f"usbl_tight {block}")
    # The RDOA rows are differences of the range rows (independent of the implementation's D matrix).
    H_pos = res.H["pos"]
    assert np.allclose(H_pos[:, 4], H_pos[:, 0] - H_pos[:, 1], atol=1e-15)
    assert np.allclose(H_pos[:, 9], H_pos[:, 2] - H_pos[:, 3], atol=1e-15)


@pytest.mark.parametrize(("seed", "time_s"), STATES)
def test_magnetometer_jacobians(seed, time_s):
    pr = _probe("magnetometer", seed, time_s)
    res = pr.result
    for block in ("pos", "vel", "bias_acc", "bias_gyro"):
        assert np.all(pr.jacobian(block, STEPS[block]) == 0.0), block  # z = R̂ m_b − m_e reads the attitude only
    J = pr.jacobian("att", STEPS["att"])
    # Exact derivative at the estimate: z(exp(d)R̂) = exp(d) R̂ m_b − m_e → −[R̂ m_b ×] = −[(m_e + z)×] = H − [z×].
    # Central differences of a rotation with a 1e-5 rad step: relative error ~1e-10/6; 1e-8 is ample.
    _assert_close(J, res.H["att"] - so3.skew(res.z), 1e-8, 1e-9, "magnetometer att (exact form)")
    # H = −[m_e×] (paper eq. 9) is linearised at the truth: it differs from J by [z×], i.e. by |z|/|m_e| relative
    # (noise 6 nT and 1 mrad of attitude error: ≲ 3e-3 of the 4.4e4 nT field).
    rel = np.linalg.norm(J - res.H["att"], axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    bound = np.linalg.norm(so3.skew(res.z), axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    assert np.all(rel <= bound * (1 + 1e-6)) and np.all(bound < 5e-3)


@pytest.mark.parametrize(("seed", "time_s"), STATES[:2])
def test_vehicle_dynamics_jacobians(seed, time_s):
    pr = _probe("vehicle_dynamics", seed, time_s, params={"level": 1}, n_runs=2)
    res = pr.result
    assert res.z.shape[1] == 6  # rows 0–2: z_ω (eq. 18), rows 3–5: z_v (eqs. 19–20)
    for block in (*BLOCKS, "omega"):
        J = pr.jacobian(block, STEPS[block])
        H = res.H.get(block, np.zeros_like(J))
        for rows, name in ((slice(0, 3), "z_omega"), (slice(3, 6), "z_v")):
            # The source's plant Jacobians are central differences with h ~ 1e-4..1e-5 (≲ 1e-7 relative), ours
            # the same order: 1e-5 relative. atol: rounding of f_v (terms ~10 m/s², eps·10/1e-5 ≈ 2e-10).
            _assert_close(J[:, rows], H[:, rows], 1e-5, 1e-8, f"vehicle_dynamics {name} / {block}")


def test_vehicle_dynamics_closed_form_blocks():
    """The blocks with closed forms in eq. (20): z_ω = −δω − δb_ω, z_v ∋ +δb_a and +[v̂_b×] δb_ω."""
    pr = _probe("vehicle_dynamics", 0, 2.0, params={"level": 1}, n_runs=2)
    eye = np.broadcast_to(np.eye(3), (2, 3, 3))
    vel_b = np.einsum("nji,nj->ni", pr.kit.nav_at(pr.k).mat_eb, pr.kit.nav_at(pr.k).vel_e)
    J_bg, J_ba = pr.jacobian("bias_gyro", 1e-5), pr.jacobian("bias_acc", 1e-4)
    assert np.allclose(J_bg[:, :3], -eye, atol=1e-9)  # linear in the bias: exact up to rounding
    assert np.allclose(J_bg[:, 3:], so3.skew(vel_b), atol=1e-9)
    assert np.allclose(J_ba[:, 3:], eye, atol=1e-9) and np.all(J_ba[:, :3] == 0.0)
    assert np.allclose(pr.jacobian("omega", 1e-5)[:, :3], -eye, atol=1e-8)


def test_kit_imu_step_matches_the_strapdown_propagator():
    """The kit's bias-perturbed ImuStep is what the INS itself would hand over with those bias estimates."""
    kit = testing.make_context(n_runs=3, seed=0, duration_s=10.0)
    k = 20
    nav_prev = kit.nav_at(k - 1)
    nav_prev.bias_gyro_b = nav_prev.bias_gyro_b + 1e-3
    nav_prev.bias_acc_b = nav_prev.bias_acc_b - 2e-3
    K = kit.steps_per_update
    vals = kit.sensors["imu"].values
    window = slice((k - 1) * K, k * K)
    _, imu = kit.propagator.propagate(nav_prev, vals["dtheta_b"][:, window], vals["dvel_b"][:, window])
    ours = kit.imu_at(k, nav_prev)
    # Same arithmetic up to summation order: 1e-12 relative of rates ~0.1 rad/s and forces ~10 m/s².
    assert np.allclose(ours.omega_b, imu.omega_b, rtol=0, atol=1e-12)
    assert np.allclose(ours.specific_force_b, imu.specific_force_b, rtol=0, atol=1e-11)
