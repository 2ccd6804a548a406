"""The VD residual's compiled kernel against its numpy reference (``vehicle_dynamics`` ``backend=``)."""

from __future__ import annotations

import numpy as np
import pytest

from navbench.testing import make_context, probe
from navbench_vehicle_dynamics import VehicleDynamicsAiding

pytest.importorskip("numba")


@pytest.mark.parametrize("params", [{}, {"cross_covariance": False}, {"settle_s": 5.0}, {"level": 3}],
                         ids=["paper", "plain-update", "settling", "level-3"])
def test_compiled_residual_equals_the_numpy_reference(params):
    kit = make_context(n_runs=12, duration_s=10.0)
    for t in (1.0, 7.0):
        ref = probe(VehicleDynamicsAiding, kit, {**params, "backend": "numpy"}, t).result
        com = probe(VehicleDynamicsAiding, kit, {**params, "backend": "numba"}, t).result
        np.testing.assert_array_equal(com.valid, ref.valid)
        assert set(com.H) == set(ref.H) and set(com.cross_cov) == set(ref.cross_cov)
        # The same formulas per run, 3x3 sums in index order (numpy: matmul/einsum): rounding of each array's
        # largest term (|z| ~ 1, H entries up to ~10 s⁻¹, R ~ 1e-3); a wrong sign or term is O(1) of an entry.
        for what, c, r in ([("z", com.z, ref.z), ("R", com.R, ref.R)]
                           + [(f"H[{k}]", com.H[k], ref.H[k]) for k in ref.H]
                           + [(f"M[{k}]", com.cross_cov[k], ref.cross_cov[k]) for k in ref.cross_cov]):
            np.testing.assert_allclose(c, r, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(r)))), err_msg=what)


def test_the_current_state_variant_keeps_the_numpy_path():
    kit = make_context(n_runs=3, duration_s=4.0)
    source = VehicleDynamicsAiding(setup=kit.setup(), estimate_current=True)
    assert "current" in probe(VehicleDynamicsAiding, kit, {"estimate_current": True}, 1.0).result.H
    assert source._residual_kernel is not None  # the kernel is there, and the residual still takes numpy


def test_backend_is_checked():
    from navbench.errors import ConfigError

    kit = make_context(n_runs=2, duration_s=4.0)
    with pytest.raises(ConfigError, match=r"^aiding.vehicle_dynamics.backend = 'gpu'"):
        VehicleDynamicsAiding(setup=kit.setup(), backend="gpu")


@pytest.mark.parametrize("params", [{}, {"estimate_current": True}], ids=["paper", "current-state"])
def test_compiled_propagation_equals_the_numpy_reference(params):
    """``propagate`` with the compiled pieces (the plant's one-call RK4, the F-row kernel) against the numpy
    reference (``backend = "numpy"``: four ``accelerations`` calls, batched matmuls), over a few steps from the same
    start: ω̂ and the VD velocity bit for bit (the same plant evaluations in the same order), the F rows to the
    rounding of their 3-term sums (entries up to ~10 s⁻¹·m/s; a wrong term is O(1)); ``correct`` (a non-zero δω̂,
    a strided block as the filter hands it) and the next RK4 start point it keeps, bit for bit."""
    kit = make_context(n_runs=7, duration_s=6.0)
    k0 = 50
    rng = np.random.default_rng(5)
    sources = {b: VehicleDynamicsAiding(setup=kit.setup(), **params, backend=b) for b in ("numpy", "numba")}
    for src in sources.values():
        src.initial_covariance(kit.step_context(k0 - 1, _layout_of(src)).nav)
    for k in range(k0, k0 + 3):
        models = {}
        dx = rng.standard_normal((kit.n_runs, 8)) * 1e-4  # the columns of the extra blocks, as the reset's views
        for b, src in sources.items():
            ctx = kit.step_context(k, _layout_of(src))
            models[b] = src.propagate(ctx)
            src.correct({"omega": dx[:, :3], "current": dx[:, 3:5]}, ctx)
        for got, want in zip(sources["numba"]._point, sources["numpy"]._point):
            np.testing.assert_array_equal(got, want)
        ref, com = models["numpy"], models["numba"]
        np.testing.assert_array_equal(sources["numba"].omega_b, sources["numpy"].omega_b)
        np.testing.assert_array_equal(sources["numba"].vel_vd_b, sources["numpy"].vel_vd_b)
        assert set(com.F) == set(ref.F) and set(com.G) == set(ref.G)
        for key in ref.F:
            r = np.asarray(ref.F[key])
            np.testing.assert_allclose(com.F[key], r, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(r)))),
                                       err_msg=str(key))
        assert np.max(np.abs(ref.F[("omega", "att")])) > 1e-3  # a live test: the rows are not all zero


def _layout_of(src):
    from navbench.protocols import ErrorLayout

    return ErrorLayout().extended(src.extra_states)


def test_a_bad_actuator_sample_holds_the_runs_last_good_one():
    """f_ctrl at a step where run 0's actuator sample is NaN (and, one step later, missing): run 0 keeps its last good
    sample and skips the VD update there (``valid`` False), the other runs take theirs; the step after, run 0 is
    fresh again. (The good-sample mask is computed once per SensorData object; a replaced one is read anew.)"""
    from dataclasses import replace

    kit = make_context(n_runs=3, duration_s=6.0)
    src = VehicleDynamicsAiding(setup=kit.setup())
    layout = _layout_of(src)
    data = kit.sensors["actuators"]
    k0 = 40
    s_nan = data.sample_at(k0 * kit.dt)
    values = data.values["fctrl"].copy()
    values[0, s_nan, 2] = np.nan
    valid = data.valid.copy()
    valid[0, s_nan + 1] = False
    sensors = {**kit.sensors, "actuators": replace(data, values={**data.values, "fctrl": values}, valid=valid)}
    src.initial_covariance(kit.step_context(k0 - 2, layout).nav)
    held = []
    for k in range(k0 - 1, k0 + 3):
        ctx = kit.step_context(k, layout, sensors=sensors)
        src.propagate(ctx)
        held.append((src._fctrl_held.copy(), src._fctrl_fresh.copy(), src.residual(ctx).valid.copy()))
        src.correct({"omega": np.zeros((3, 3))}, ctx)
    s0 = data.sample_at((k0 - 1) * kit.dt)
    assert s_nan == s0 + 1
    for i, (fctrl, fresh, valid_vd) in enumerate(held):
        s = s0 + i
        stale = i in (1, 2)  # the NaN step and the missing one
        np.testing.assert_array_equal(fresh, [not stale, True, True])
        np.testing.assert_array_equal(valid_vd, fresh)
        np.testing.assert_array_equal(fctrl[1:], data.values["fctrl"][1:, s])
        np.testing.assert_array_equal(fctrl[0], data.values["fctrl"][0, s0 if stale else s])


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_run_with_a_non_finite_residual_is_invalid_and_masked(backend):
    """A NaN velocity estimate in one run (the residual's z non-finite there): that run alone is invalid with z = 0,
    the others valid and untouched, on both backends (the compiled path tells "all finite" by one sum first)."""
    from dataclasses import replace

    kit = make_context(n_runs=5, duration_s=4.0)
    src = VehicleDynamicsAiding(setup=kit.setup(), backend=backend)
    layout = _layout_of(src)
    k = 60
    src.initial_covariance(kit.step_context(k - 1, layout).nav)
    ctx = kit.step_context(k, layout)
    src.propagate(ctx)
    clean = src.residual(ctx)
    nav = replace(ctx.nav, vel_e=ctx.nav.vel_e.copy())
    nav.vel_e[2, 1] = np.nan
    result = src.residual(replace(ctx, nav=nav))
    assert clean.valid.all() and result.valid.tolist() == [True, True, False, True, True]
    assert np.all(result.z[2] == 0.0) and np.isfinite(result.z).all()
    np.testing.assert_array_equal(result.z[[0, 1, 3, 4]], clean.z[[0, 1, 3, 4]])


@pytest.mark.parametrize("n", [1, 7, 150])
def test_the_body_frame_kernels_have_the_numpy_lines_bits(n):
    """The rotation kernels against the numpy lines they stand for, bit for bit (the VD source relies on it: its
    results did not change when they came in), on random matrices and vectors spanning six decades:
    ``relative_to_body`` against ``einsum("nji,nj->ni", R̂, v̂_e − Eĉ)``; ``correct_point`` against ``ω̂ − δω̂``
    (δω̂ a strided column block, as the filter's reset hands it), ``v̂_e − Eĉ``, that einsum and a copy of R̂."""
    from navbench_vehicle_dynamics._kernels import correct_point, relative_to_body

    rng = np.random.default_rng(n)

    def spread(*shape):
        return rng.standard_normal(shape) * 10.0 ** rng.integers(-3, 3, shape)

    mat, vel, current, omega = spread(n, 3, 3), spread(n, 3), spread(n, 3), spread(n, 3)
    d_omega = spread(n, 21)[:, 18:]
    out = np.empty((n, 3))
    relative_to_body(mat, vel, current, out)
    body = np.einsum("nji,nj->ni", mat, vel - current)
    assert np.array_equal(out, body)
    outs = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3, 3))
    correct_point(omega, d_omega, vel, current, mat, *outs)
    for got, want in zip(outs, (omega - d_omega, body, vel - current, mat)):
        assert np.array_equal(got, want)


def test_the_extra_states_noise_blocks_are_shared_read_only_constants():
    """G and the PSD are built once (read-only, so the filter and the base class may cache them); the settling
    phase's PSD is the looser one; each step's model gets its own dicts."""
    kit = make_context(n_runs=3, duration_s=6.0)
    src = VehicleDynamicsAiding(setup=kit.setup(), settle_s=1.0)
    src.initial_covariance(kit.step_context(9, _layout_of(src)).nav)
    early, late = (src.propagate(kit.step_context(k, _layout_of(src))) for k in (10, 100))  # t = 0.2 s, 2 s
    assert early.psd["vd_omega_model"].tolist() == [src.settle_omega_psd] * 3
    assert late.psd["vd_omega_model"].tolist() == [src.omega_model_psd] * 3
    assert src.settle_omega_psd > src.omega_model_psd
    assert early.G is not late.G and early.G[("omega", "vd_omega_model")] is late.G[("omega", "vd_omega_model")]
    for block in (*late.G.values(), *late.psd.values()):
        assert not block.flags.writeable
    np.testing.assert_array_equal(late.G[("omega", "vd_omega_model")], np.eye(3))


def test_the_residual_kernel_tells_whether_z_is_all_finite():
    """The kernel's return value (the source skips its own finite test when it is True) against ``np.isfinite`` of
    the z it wrote: True on clean inputs, False when one run's velocity is NaN or its specific force inf."""
    kit = make_context(n_runs=4, duration_s=4.0)
    src = VehicleDynamicsAiding(setup=kit.setup(), backend="numba")
    layout = _layout_of(src)
    src.initial_covariance(kit.step_context(59, layout).nav)
    ctx = kit.step_context(60, layout)
    src.propagate(ctx)
    jac = src._jac
    for bad in (None, ("vel_e", np.nan), ("force", np.inf)):
        vel_e, force = ctx.nav.vel_e.copy(), ctx.imu.specific_force_b.copy()
        if bad is not None:
            (vel_e if bad[0] == "vel_e" else force)[1, 2] = bad[1]
        z, h, r, m = np.empty((4, 6)), np.empty((5, 4, 6, 3)), np.empty((4, 6, 6)), np.empty((2, 4, 3, 6))
        finite = src._residual_kernel(ctx.nav.mat_eb, vel_e, src.current_e, ctx.imu.omega_b, force, src.gravity_e,
                                      src.omega_b, src._f_v, jac["vel"], jac["att"], jac["omega"], src.q_acc,
                                      src.q_gyro, src.dt, src.accel_model_var, True, z, *h, r, *m)
        assert finite is bool(np.isfinite(z).all()) and finite is (bad is None)
