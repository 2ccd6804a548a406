"""Analytic Jacobians of the INFANTE surrogate against high-order finite differences, and the VD aiding's fast path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from navbench.estimation.so3 import exp_so3
from navbench.rng import RunStreams
from navbench_infante import InfantePlant
from navbench_infante.model import nominal_parameters
from navbench_infante.perturb import perturbed_parameters
from navbench_vehicle_dynamics.aiding import plant_jacobians

K_SPEED = float(nominal_parameters().hydro["speed_per_rate_m"][0])  # m/rad: steady u = k n


def _plant(n: int, level=2, seed: int = 21) -> InfantePlant:
    return InfantePlant(perturbed_parameters(level, RunStreams(master_seed=seed, runs=tuple(range(n)))))


def _cruise(n: int, seed: int = 4):
    """Random states near the 2 m/s cruise: sideslip, heave, turn rates, fins, rpm all off-trim."""
    rng = np.random.default_rng(seed)
    vel = np.array([2.0, 0.0, 0.0]) + np.array([0.3, 0.2, 0.15]) * rng.standard_normal((n, 3))
    omega = 0.08 * rng.standard_normal((n, 3))
    mat = exp_so3(0.5 * rng.standard_normal((n, 3)))
    fctrl = np.array([0.0, 0.0, 0.0, 0.0, 2.0 / K_SPEED]) + np.array([0.1, 0.1, 0.05, 0.1, 20.0]) * rng.standard_normal(
        (n, 5))
    return vel, omega, mat, fctrl


def _hover(n: int, seed: int = 5):
    """Low speed (0.03–0.3 m/s forward), rpm around the speed's own trim (k n / u in 0.5–2)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.03, 0.3, n)
    vel = np.stack([u, 0.05 * rng.standard_normal(n), 0.05 * rng.standard_normal(n)], axis=-1)
    omega = 0.02 * rng.standard_normal((n, 3))
    mat = exp_so3(0.2 * rng.standard_normal((n, 3)))
    fctrl = np.concatenate([0.1 * rng.standard_normal((n, 4)), (u * rng.uniform(0.5, 2.0, n) / K_SPEED)[:, None]], -1)
    return vel, omega, mat, fctrl


def _difference_jacobians(plant, vel, omega, mat, fctrl, h=1e-3, h_rate=0.1, stencil="central"):
    """``{"vel", "omega", "att", "fctrl"}`` (N, 6, ·) by 6th-order central (or 4th-order forward) differences.

    Central: (−f₋₃ + 9f₋₂ − 45f₋₁ + 45f₁ − 9f₂ + f₃)/(60h), truncation h⁶ f⁽⁷⁾/140 (zero on the degree-≤4
    polynomial terms), rounding ~2 eps |q̇|/h ~ 1e-13 at h = 1e-3. Forward: (−25f₀ + 48f₁ − 36f₂ + 16f₃ − 3f₄)/(12h),
    truncation h⁴ f⁽⁵⁾/5, for one-sided derivatives at a branch point.
    """
    if stencil == "central":
        offsets, weights, denom = (-3, -2, -1, 1, 2, 3), (-1, 9, -45, 45, -9, 1), 60.0
    else:
        offsets, weights, denom = (0, 1, 2, 3, 4), (-25, 48, -36, 16, -3), 12.0

    def column(name, i, step):
        total = 0.0
        for k, wgt in zip(offsets, weights):
            args = {"vel": vel.copy(), "omega": omega.copy(), "fctrl": fctrl.copy()}
            rot = mat
            if name == "att":
                e = np.zeros(3)
                e[i] = k * step
                rot = exp_so3(e) @ mat  # left perturbation, δλ in e
            else:
                args[name][:, i] += k * step
            total = total + wgt * plant.q_dot(args["vel"], args["omega"], rot, args["fctrl"])
        return total / (denom * step)

    sizes = {"vel": 3, "omega": 3, "att": 3, "fctrl": 5}
    return {name: np.stack([column(name, i, h_rate if (name, i) == ("fctrl", 4) else h) for i in range(size)], -1)
            for name, size in sizes.items()}


def _assert_jacobians_close(jac, expected, rtol, names=("vel", "omega", "att", "fctrl")):
    for name in names:
        # Relative to each row's largest entry in the block (f_v and f_ω rows differ by orders of magnitude). Rows that
        # are ~0 (∂f_v/∂δλ of a neutral vehicle, ∂f/∂yaw) are compared absolutely at rtol·1e-6: the differences'
        # rounding is ~2 eps |q̇|/h ≲ 1e-12 there, so a floor of 1e-6 in the scale keeps 1e-13 of slack.
        scale = np.maximum(np.abs(expected[name]).max(axis=-1, keepdims=True), 1e-6)
        err = np.abs(jac[name] - expected[name]) / scale
        assert err.max() < rtol, (name, float(err.max()), np.unravel_index(err.argmax(), err.shape))


@pytest.mark.parametrize("level", [0, 2])
def test_analytic_jacobians_match_sixth_order_differences_near_cruise(level):
    plant = _plant(6, level=level)
    point = _cruise(6)
    f_v, f_w, jac = plant.accelerations_and_jacobians(*point, wrt_fctrl=True)
    # The differences are accurate to ~1e-11 relative here (see _difference_jacobians); 1e-7 is the task's
    # exactness target and any missing term, wrong sign or wrong chain-rule factor is ≥ 1e-3.
    _assert_jacobians_close(jac, _difference_jacobians(plant, *point), rtol=1e-7)
    # Same arithmetic as accelerations() up to the order of the M⁻¹ products: 1e-14 relative.
    f_v0, f_w0 = plant.accelerations(*point)
    np.testing.assert_allclose(f_v, f_v0, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(f_w, f_w0, rtol=1e-13, atol=1e-14)


def test_analytic_jacobians_match_differences_at_hover_speeds():
    plant = _plant(6, level=1, seed=3)
    point = _hover(6)
    # Steps 10x smaller than near cruise: u ≥ 0.03 m/s must stay > 0 over the ±3h stencil, and the cross-flow and
    # propeller curvatures grow like 1/speed. Rounding ~2 eps/h ~ 1e-12; the 1e-7 target still holds.
    expected = _difference_jacobians(plant, *point, h=1e-4, h_rate=1e-2)
    _assert_jacobians_close(plant.jacobians(*point), expected, rtol=1e-7)


def test_jacobians_with_reversed_propeller_flow():
    """u < 0 with n > 0: radicand u² − C_t1 (k n)² positive (smooth branch) or clipped at 0 (flat root)."""
    plant = _plant(2, level=1, seed=8)
    vel = np.array([[-1.0, 0.1, 0.05], [-0.3, 0.1, 0.05]])  # (k n)² C_t1 = 0.28 m²/s²: 1.0 unclipped, 0.09 clipped
    omega = np.array([[0.02, -0.01, 0.03]] * 2)
    mat = exp_so3(np.array([[0.1, -0.2, 0.3]] * 2))
    fctrl = np.array([[0.05, -0.05, 0.02, 0.1, 2.0 / K_SPEED]] * 2)
    expected = _difference_jacobians(plant, vel, omega, mat, fctrl, h=1e-4, h_rate=1e-2)
    # Same budget as at hover; both points are ≥ 0.19 m²/s² away from the clipping boundary of the radicand.
    _assert_jacobians_close(plant.jacobians(vel, omega, mat, fctrl), expected, rtol=1e-7)


def test_jacobians_at_rest_are_finite_and_one_sided_in_u():
    """At v = ω = 0 the cross-flow speed is 0 (its 0/0 guard) and u = 0 is the propeller branch point.

    The analytic Jacobian is the u ≥ 0 branch: it matches a forward difference in u, central ones elsewhere. Runs:
    propeller spinning ahead (radicand > 0), astern (radicand clipped at 0), and stopped while moving slowly.
    """
    plant = _plant(3, level=1, seed=9)
    vel, omega = np.zeros((3, 3)), np.zeros((3, 3))
    vel[2, 0] = 0.2  # n = 0 at u > 0: sgn n = 0 and u·ε(u, n) = −u + O(n|n|), whose n-derivative is 0
    mat = exp_so3(np.array([[0.0, 0.1, 0.0], [0.2, -0.1, 1.0], [-0.1, 0.0, 0.5]]))
    fctrl = np.array([[0.0, 0.0, 0.0, 0.0, 50.0], [0.1, -0.1, 0.05, 0.0, -30.0], [0.05, 0.0, 0.0, 0.1, 0.0]])
    jac = plant.jacobians(vel, omega, mat, fctrl)
    assert all(np.isfinite(block).all() for block in jac.values())
    # At zero cross-flow the strip force is t|t|-like in the rates (C¹, curvature jump), and n|n| at n = 0: there a
    # symmetric 6th-order stencil errs by 0.6 h·|jump| and the forward one by O(h), ~1e-5 relative at h = 1e-5 here;
    # rounding 2 eps |q̇|/h stays ~1e-11. 1e-4 of the block's largest entry covers it and still catches a wrong
    # propeller branch or sign (≥ 1e-1 relative).
    kw = {"h": 1e-5, "h_rate": 1e-4}
    forward = _difference_jacobians(plant, vel, omega, mat, fctrl, stencil="forward", **kw)
    central = _difference_jacobians(plant, vel, omega, mat, fctrl, **kw)
    np.testing.assert_allclose(jac["vel"][..., 0], forward["vel"][..., 0], rtol=0,
                               atol=1e-4 * np.abs(forward["vel"]).max())
    for name in ("vel", "omega", "att", "fctrl"):
        cols = slice(1, None) if name == "vel" else slice(None)
        np.testing.assert_allclose(jac[name][..., cols], central[name][..., cols], rtol=0,
                                   atol=1e-4 * np.abs(central[name]).max() + 1e-12, err_msg=name)


def test_added_mass_coriolis_option_jacobians():
    """The optional −C_A(q) q terms go through the same tables: check them against differences too."""
    params = nominal_parameters(3)
    plant = InfantePlant(replace(params, geometry=replace(params.geometry, added_mass_coriolis=True)))
    point = _cruise(3, seed=12)
    _assert_jacobians_close(plant.jacobians(*point), _difference_jacobians(plant, *point), rtol=1e-7)


def test_leading_axes_and_batch_independence():
    plant = _plant(5, level=3, seed=2)
    a, b = _cruise(5, seed=1), _cruise(5, seed=2)
    stacked = [np.stack([x, y]) for x, y in zip(a, b)]  # (2, N, ·)
    f_v, f_w, jac = plant.accelerations_and_jacobians(*stacked, wrt_fctrl=True)
    for s, point in enumerate((a, b)):
        g_v, g_w, single = plant.accelerations_and_jacobians(*point, wrt_fctrl=True)
        # Identical elementwise arithmetic per slice; only BLAS blocking of the small products may differ: 1e-13.
        np.testing.assert_allclose(f_v[s], g_v, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(f_w[s], g_w, rtol=1e-13, atol=1e-15)
        for name in single:
            np.testing.assert_allclose(jac[name][s], single[name], rtol=1e-12, atol=1e-15)
    # A run's Jacobian does not depend on the other runs of the batch (sub-batch of two runs).
    sub = InfantePlant(plant.params.take([1, 3]))
    part = sub.jacobians(*[x[[1, 3]] for x in a])
    full = plant.jacobians(*a)
    for name in part:
        np.testing.assert_allclose(part[name], full[name][[1, 3]], rtol=1e-12, atol=1e-15)


class _FiniteDifferenceOnly:
    """The plant seen through the Plant protocol only (no analytic method): plant_jacobians' fallback path."""

    def __init__(self, plant):
        self._plant = plant

    def accelerations(self, *args):
        return self._plant.accelerations(*args)


def test_plant_jacobians_uses_the_analytic_path_and_agrees_with_its_fallback():
    plant = _plant(4, level=2, seed=6)
    vel, omega, mat, fctrl = _cruise(4, seed=6)
    f_v, f_w, fast = plant_jacobians(plant, vel, omega, mat, fctrl)
    g_v, g_w, slow = plant_jacobians(_FiniteDifferenceOnly(plant), vel, omega, mat, fctrl)
    _, _, jac = plant.accelerations_and_jacobians(vel, omega, mat, fctrl)
    np.testing.assert_array_equal(fast["wR"], jac["att"][:, 3:])  # the analytic blocks, not differences
    np.testing.assert_allclose(f_v, g_v, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(f_w, g_w, rtol=1e-13, atol=1e-14)
    assert set(fast) == set(slow) == {"vv", "vw", "vR", "wv", "ww", "wR"}
    for key in slow:
        assert fast[key].shape == (4, 3, 3)
        # Fallback: central differences at h = 1e-4..1e-5, O(h²) truncation ~1e-8 relative plus rounding
        # eps |f|/h ~ 1e-11; 1e-6 of the block's largest entry.
        np.testing.assert_allclose(fast[key], slow[key], rtol=0, atol=1e-6 * np.abs(slow[key]).max() + 1e-12,
                                   err_msg=key)


def test_plant_linearization_is_the_analytic_rows_or_the_stacked_differences():
    """What the VD source keeps: the analytic method's row-stacked arrays themselves (views of its one output, not
    copies), and without one the central-difference blocks of :func:`plant_jacobians` stacked [f_v; f_ω] rows."""
    from navbench_vehicle_dynamics.aiding import plant_linearization

    plant = _plant(3, level=1, seed=8)
    vel, omega, mat, fctrl = _cruise(3, seed=8)
    f_v, rows = plant_linearization(plant, vel, omega, mat, fctrl)
    g_v, _, jac = plant.accelerations_and_jacobians(vel, omega, mat, fctrl)
    assert set(rows) == {"vel", "omega", "att"}
    for key in rows:
        np.testing.assert_array_equal(rows[key], jac[key])
    np.testing.assert_array_equal(f_v, g_v)
    s_v, slow = plant_linearization(_FiniteDifferenceOnly(plant), vel, omega, mat, fctrl)
    _, _, blocks = plant_jacobians(_FiniteDifferenceOnly(plant), vel, omega, mat, fctrl)
    np.testing.assert_allclose(s_v, f_v, rtol=1e-13, atol=1e-14)
    for wrt, key in (("v", "vel"), ("w", "omega"), ("R", "att")):
        assert slow[key].shape == (3, 6, 3)
        np.testing.assert_array_equal(slow[key][:, :3], blocks["v" + wrt])
        np.testing.assert_array_equal(slow[key][:, 3:], blocks["w" + wrt])
