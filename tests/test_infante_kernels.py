"""The INFANTE surrogate's compiled kernel (``backend="numba"``) against the numpy reference path.

Tolerance. The kernel performs the numpy path's operations, except that it sums the sparse tables' entries, the
cross-flow strips and the ``M⁻¹`` products left to right where numpy hands them to BLAS/einsum (another order, and
FMA): an output entry then differs by a few ulp of the *terms* it sums, ~1e-16 of their magnitude. Where the terms
cancel (the surge force near trim, a Jacobian entry that is a difference of large contributions) the entry's own
relative error is larger by the cancellation ratio, so each entry is held to ``RTOL`` of itself with a floor of
``RTOL`` times the largest magnitude of that entry (same output row and column) over the batch: at states drawn
around one operating point that bounds the size of the cancelling terms. Measured on these draws: 7.5e-14 of the entry
at worst (so the floor is not yet needed), 5e-15 of the floor's scale; exact zeros (the yaw column) stay exact.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from navbench.estimation.so3 import exp_so3
from navbench.rng import RunStreams
from navbench_infante import InfantePlant, perturbed_parameters
from navbench_infante import model as infante_model
from navbench_infante.model import nominal_parameters

pytest.importorskip("numba")

RTOL = 1e-12
K_SPEED = float(nominal_parameters().hydro["speed_per_rate_m"][0])  # m/rad: steady u = k n
FIN_LIMIT_RAD = np.deg2rad(20.0)


def _plants(n: int, level: int, seed: int = 3) -> tuple[InfantePlant, InfantePlant]:
    params = perturbed_parameters(level, RunStreams(master_seed=seed, runs=tuple(range(n))))
    compiled, reference = InfantePlant(params), InfantePlant(params)
    compiled.backend, reference.backend = "numba", "numpy"
    return compiled, reference


def _states(n: int, seed: int, lead: tuple[int, ...] = ()):
    """Random states near the paper's operating point: u 1–2.5 m/s, small v, w, rates ~0.1 rad/s, fins within
    ±20°, propeller around the trim rate of the drawn u, any attitude."""
    rng = np.random.default_rng(seed)
    shape = (*lead, n)
    u = rng.uniform(1.0, 2.5, shape)
    vel = np.stack([u, 0.1 * rng.standard_normal(shape), 0.1 * rng.standard_normal(shape)], axis=-1)
    omega = 0.1 * rng.standard_normal((*shape, 3))
    mat = exp_so3(rng.standard_normal((*shape, 3)).reshape(-1, 3)).reshape(*shape, 3, 3)
    fins = rng.uniform(-FIN_LIMIT_RAD, FIN_LIMIT_RAD, (*shape, 4))
    rate = u / K_SPEED * rng.uniform(0.8, 1.25, shape)
    return vel, omega, mat, np.concatenate([fins, rate[..., None]], axis=-1)


def _assert_close(actual: np.ndarray, expected: np.ndarray, what: str) -> None:
    assert actual.shape == expected.shape, what
    run_axis = expected.ndim - 3 if expected.ndim >= 3 and what.startswith("jac") else expected.ndim - 2
    scale = np.max(np.abs(expected), axis=tuple(range(run_axis + 1)), keepdims=True)
    err = np.abs(actual - expected)
    bound = RTOL * np.maximum(np.abs(expected), scale)
    assert np.all(err <= bound), f"{what}: worst error/bound {np.max(err / np.where(bound > 0, bound, 1.0)):.3g}"


@pytest.mark.parametrize("n", [1, 3, 8, 150])
@pytest.mark.parametrize("level", [0, 1, 2, 3])
def test_kernel_matches_the_numpy_path(n, level):
    compiled, reference = _plants(n, level)
    point = _states(n, seed=10 * n + level)
    for got, want, name in zip(compiled.accelerations(*point), reference.accelerations(*point), ("f_v", "f_w")):
        _assert_close(got, want, name)
    _assert_close(compiled.generalized_force(*point), reference.generalized_force(*point), "tau")
    for wrt_fctrl in (False, True):
        got = compiled.accelerations_and_jacobians(*point, wrt_fctrl=wrt_fctrl)
        want = reference.accelerations_and_jacobians(*point, wrt_fctrl=wrt_fctrl)
        _assert_close(got[0], want[0], "f_v (with jacobians)")
        _assert_close(got[1], want[1], "f_w (with jacobians)")
        assert got[2].keys() == want[2].keys()
        for key in want[2]:
            _assert_close(got[2][key], want[2][key], f"jac {key} (wrt_fctrl={wrt_fctrl})")


def test_kernel_matches_with_leading_axes_and_shared_inputs():
    """The VD aiding's stacked RK4 call (2, N, ·) with one R and f_ctrl per run; FD-style (S, N, ·) inputs."""
    compiled, reference = _plants(37, level=2)
    vel, omega, mat, fctrl = _states(37, seed=5, lead=(2,))
    shared = (vel, omega, mat[0], fctrl[0])
    for got, want in zip(compiled.accelerations(*shared), reference.accelerations(*shared)):
        assert got.shape == (2, 37, 3)
        _assert_close(got, want, "stacked f")
    full = (vel, omega, mat, fctrl)
    got = compiled.accelerations_and_jacobians(*full, wrt_fctrl=True)[2]
    want = reference.accelerations_and_jacobians(*full, wrt_fctrl=True)[2]
    for key in want:
        assert got[key].shape == want[key].shape == (2, 37, 6, 5 if key == "fctrl" else 3)
        _assert_close(got[key], want[key], f"jac {key} (2, N)")
    got, want = compiled.finite_difference_jacobians(*_states(37, 6)), reference.finite_difference_jacobians(
        *_states(37, 6))
    for key in want:  # differences of nearly equal q̇: compared with the floor of the difference quotient's rounding
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=1e-9 * np.max(np.abs(want[key])))


def test_the_one_point_per_run_fast_path_is_the_general_path():
    """``_evaluate_compiled``'s shortcut for (N, ·) float64 C-contiguous inputs against the general path (taken by a
    non-contiguous copy of the same inputs), bit for bit, for each order; and the shortcut is taken."""
    compiled, _ = _plants(9, level=1)
    point = _states(9, seed=21)
    strided = tuple(np.asfortranarray(x) if x.ndim > 1 else x for x in point)  # same values, general path
    assert not all(x.flags.c_contiguous for x in strided)
    for order in (0, 1, 2):
        fast = compiled._evaluate_compiled(*point, order=order)
        general = compiled._evaluate_compiled(*strided, order=order)
        assert fast.shape == general.shape and np.array_equal(fast, general), order
    calls = []
    original = infante_model._KERNELS[0].run
    try:
        infante_model._KERNELS[0].run = lambda *args: (calls.append(args[3].shape), original(*args))
        compiled._evaluate_compiled(*point, order=1)
    finally:
        infante_model._KERNELS[0].run = original
    assert calls == [(9, 3)]  # the shortcut hands (N, 3) over (the one-point entry); the general path (L, N, 3)


@pytest.mark.parametrize("level", [1, 3])
def test_a_run_alone_equals_the_run_in_its_batch(level):
    """Bit for bit: lanes never mix and no fastmath, so neither the group, the lane nor the batch size matters."""
    n = 150
    params = perturbed_parameters(level, RunStreams(master_seed=8, runs=tuple(range(n))))
    batch = InfantePlant(params)
    batch.backend = "numba"
    point = _states(n, seed=21)
    f_batch = batch.accelerations(*point)
    j_batch = batch.accelerations_and_jacobians(*point, wrt_fctrl=True)
    for runs in ([0], [51], [149], [3, 52, 104, 148], list(range(17, 30))):
        alone = InfantePlant(params.take(runs))
        alone.backend = "numba"
        sub = tuple(x[runs] for x in point)
        for got, want in zip(alone.accelerations(*sub), f_batch):
            np.testing.assert_array_equal(got, want[runs])
        got = alone.accelerations_and_jacobians(*sub, wrt_fctrl=True)
        np.testing.assert_array_equal(got[0], j_batch[0][runs])
        np.testing.assert_array_equal(got[1], j_batch[1][runs])
        for key in got[2]:
            np.testing.assert_array_equal(got[2][key], j_batch[2][key][runs])


def test_backend_switch():
    plant = InfantePlant()
    assert plant.backend == "numba"  # the default when numba imports
    assert infante_model.InfanteDynamics(nominal_parameters(2), backend="numpy").backend == "numpy"
    with pytest.raises(ValueError, match="backend"):
        infante_model.InfanteDynamics(backend="fortran")
    with pytest.raises(ValueError, match="backend"):
        plant.backend = "fortran"
    point = _states(1, seed=1)
    value = plant.accelerations(*point)
    clone = copy.copy(plant)  # as navbench.testing clones a source's plant: the packed tables are shared
    for got, want in zip(clone.accelerations(*point), value):
        np.testing.assert_array_equal(got, want)
    plant.backend = "numpy"
    for got, want in zip(plant.accelerations(*point), value):
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.max(np.abs(want)))


def test_default_backend_setting(monkeypatch):
    monkeypatch.setattr(infante_model, "DEFAULT_BACKEND", "numpy")
    assert InfantePlant().backend == "numpy"
    assert infante_model.InfanteDynamics(backend="numba").backend == "numba"


def test_vd_source_propagates_alike_on_both_backends():
    """The VD source's ω̂ RK4 and linearisation over 20 filter steps: the backends agree to rounding."""
    from navbench.testing import _layout, make_context
    from navbench_vehicle_dynamics.aiding import VehicleDynamicsAiding

    ctx = make_context(n_runs=5, duration_s=1.0)
    results = {}
    for backend in ("numba", "numpy"):
        source = VehicleDynamicsAiding(ctx.setup(), level=2)
        source.plant.backend = backend
        layout = _layout(source)
        source.initial_covariance(ctx.nav_at(0))
        for k in range(1, 21):
            model = source.propagate(ctx.step_context(k, layout))
        results[backend] = (source.omega_b, source.vel_vd_b, source._f_v, model.F[("omega", "att")])
    for got, want in zip(results["numba"], results["numpy"]):
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * np.max(np.abs(want)))


@pytest.mark.parametrize("n", [1, 5, 150])
@pytest.mark.parametrize("level", [0, 2])
def test_held_input_rk4_is_the_vd_sources_rk4(n, level):
    """The one-call compiled RK4 step (``held_input_rk4``) against the VD source's numpy RK4 (four stacked
    ``accelerations`` calls): the same bits on the compiled plant (same operations, same order), and within the
    kernel tolerance of the numpy plant. The numpy plant offers none (its users take the numpy RK4)."""
    from types import SimpleNamespace

    from navbench_vehicle_dynamics.aiding import VehicleDynamicsAiding

    compiled, reference = _plants(n, level)
    assert reference.held_input_rk4 is None
    vel_held, omega, mat, fctrl = _states(n, seed=7 * n + level)
    vel_free = vel_held + 0.05 * np.random.default_rng(n).standard_normal((n, 3))
    dt = 0.02
    got = compiled.held_input_rk4(omega, vel_free, vel_held, mat, fctrl, dt)
    same_backend = VehicleDynamicsAiding._rk4(SimpleNamespace(plant=compiled), omega, vel_free, vel_held, mat, fctrl,
                                              dt)
    numpy_backend = VehicleDynamicsAiding._rk4(SimpleNamespace(plant=reference), omega, vel_free, vel_held, mat,
                                               fctrl, dt)
    for g, s, r, name in zip(got, same_backend, numpy_backend, ("omega", "vel_free")):
        np.testing.assert_array_equal(g, s, err_msg=name)
        _assert_close(g, r, name)
        assert not np.allclose(g, {"omega": omega, "vel_free": vel_free}[name], rtol=0, atol=1e-9), "no step taken"


def test_the_flattened_tables_are_the_kernels_parameters_in_order():
    """The kernels' entry points take the tables as two arrays (``flatten``) and hand ``*_unflatten(ints, floats)``
    to ``evaluate`` and ``held_input_rk4`` as their table parameters: PlantTables' fields must be those parameters
    in order (a reordering would pass wrong arrays, or fail to compile), and unflattening must give back every
    table, equal, of its dtype and C-contiguous, for several run counts (group layouts)."""
    import inspect

    from navbench_infante import _kernels

    renamed = {"t_mono_f": "mono_factors", "t_mono_deg": "mono_degree", "t_k": "speed_per_rate",
               "t_pow": "strip_powers"}
    for kernel, n_after in ((_kernels.evaluate, 1), (_kernels.held_input_rk4, 2)):
        params = list(inspect.signature(kernel.py_func).parameters)
        tables = params[params.index("t_mono_f"):len(params) - n_after]
        assert [renamed.get(p, p.removeprefix("t_")) for p in tables] == list(_kernels.PlantTables._fields), kernel
    for n_runs in (1, 5, 70):
        flat = InfantePlant(perturbation=1, streams=RunStreams(3, tuple(range(n_runs)), "t"))._tables()
        back = _kernels._unflatten(flat.ints, flat.floats)
        assert len(back) == len(flat.tables)
        for name, got, want in zip(flat.tables._fields, back, flat.tables):
            if isinstance(want, np.ndarray):
                assert got.dtype == want.dtype and got.flags.c_contiguous and np.array_equal(got, want), name
            else:
                assert got == want, name
