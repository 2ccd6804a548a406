"""The strapdown cycle's compiled kernel against the numpy reference (``StrapdownINS(backend=...)``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from navbench.protocols import NavState
from navbench_strapdown import StrapdownINS

pytest.importorskip("numba")


def _inputs(n: int, k: int, seed: int, rate_scale: float):
    """Random cycle inputs: rates up to ``rate_scale`` rad/s (large ones take the closed-form coefficients), specific
    forces around 1 g, biases at the IMU's turn-on scale, attitudes uniform on SO(3)."""
    rng = np.random.default_rng(seed)
    h = 0.01
    dtheta = rate_scale * h * rng.normal(size=(n, k, 3))
    dvel = h * (np.array([0.0, 0.0, -9.8]) + rng.normal(size=(n, k, 3)))
    nav = NavState(pos_e=100.0 * rng.normal(size=(n, 3)), vel_e=rng.normal(size=(n, 3)),
                   mat_eb=Rotation.random(n, random_state=seed).as_matrix(),
                   bias_acc_b=0.1 * rng.normal(size=(n, 3)), bias_gyro_b=1e-3 * rng.normal(size=(n, 3)))
    return nav, dtheta, dvel


@pytest.mark.parametrize("k", [1, 2, 4])
@pytest.mark.parametrize("rate_scale", [0.1, 30.0])  # θ² per cycle below and above the series limit (1e-3)
@pytest.mark.parametrize(("corrections", "exact_rotation"), [(True, True), (False, True), (True, False)])
def test_kernel_equals_the_numpy_reference(k, rate_scale, corrections, exact_rotation):
    kw = {"imu_rate_hz": 100.0, "update_rate_hz": 100.0 / k, "corrections": corrections,
          "exact_rotation": exact_rotation}
    compiled, reference = StrapdownINS(**kw, backend="numba"), StrapdownINS(**kw, backend="numpy")
    assert (compiled.backend, reference.backend) == ("numba", "numpy")
    for n in (1, 3, 150):
        nav, dtheta, dvel = _inputs(n, k, seed=n + 7 * k, rate_scale=rate_scale)
        new_c, imu_c = compiled.propagate(nav, dtheta, dvel)
        new_r, imu_r = reference.propagate(nav, dtheta, dvel)
        # The same formulas, sums in another order: rounding of the largest terms (|p| ~ 300 m, |R| = 1), 1e-12 of
        # each array's scale (a wrong term or sign would be O(h²) ≈ 1e-4 relative or more).
        for what, c, r in (("pos", new_c.pos_e, new_r.pos_e), ("vel", new_c.vel_e, new_r.vel_e),
                           ("mat", new_c.mat_eb, new_r.mat_eb), ("omega", imu_c.omega_b, imu_r.omega_b),
                           ("force", imu_c.specific_force_b, imu_r.specific_force_b)):
            scale = max(1.0, float(np.max(np.abs(r))))
            np.testing.assert_allclose(c, r, rtol=0, atol=1e-12 * scale, err_msg=what)
        assert imu_c.omega_b.flags.c_contiguous and imu_c.specific_force_b.flags.c_contiguous
        np.testing.assert_array_equal(new_c.bias_acc_b, nav.bias_acc_b)


def test_kernel_runs_are_batch_independent():
    ins = StrapdownINS(backend="numba")
    nav, dtheta, dvel = _inputs(20, 2, seed=3, rate_scale=5.0)
    batch, imu = ins.propagate(nav, dtheta, dvel)
    for run in (0, 7, 19):
        alone, imu1 = ins.propagate(nav.take([run]), dtheta[run:run + 1], dvel[run:run + 1])
        np.testing.assert_array_equal(alone.mat_eb[0], batch.mat_eb[run])  # scalar code per run: the same bits
        np.testing.assert_array_equal(alone.pos_e[0], batch.pos_e[run])
        np.testing.assert_array_equal(imu1.omega_b[0], imu.omega_b[run])


def test_strided_inputs_give_the_bits_of_contiguous_ones():
    """The kernels take the increments and the correction's blocks as they come: a step's slice of a longer record
    (what the navigation loop hands ``propagate``) and column slices of one (N, 15) array (what the filter's reset
    hands ``correct``), not contiguous. Oracle: the same values copied contiguous; bit for bit."""
    ins = StrapdownINS(backend="numba")
    nav, dtheta, dvel = _inputs(9, 6, seed=4, rate_scale=2.0)
    step = slice(2, 4)  # two high-rate samples of six: a (9, 2, 3) view with the record's strides
    strided, contiguous = (dtheta[:, step], dvel[:, step]), (dtheta[:, step].copy(), dvel[:, step].copy())
    assert not strided[0].flags.c_contiguous
    (new_s, imu_s), (new_c, imu_c) = (ins.propagate(nav, *inputs) for inputs in (strided, contiguous))
    for name in ("pos_e", "vel_e", "mat_eb"):
        np.testing.assert_array_equal(getattr(new_s, name), getattr(new_c, name))
    np.testing.assert_array_equal(imu_s.omega_b, imu_c.omega_b)
    x = 1e-2 * np.random.default_rng(5).normal(size=(9, 15))
    blocks = ("pos", "vel", "att", "bias_acc", "bias_gyro")
    views = {b: x[:, 3 * i:3 * i + 3] for i, b in enumerate(blocks)}
    assert not views["att"].flags.c_contiguous
    by_view, by_copy = nav.copy(), nav.copy()
    ins.correct(by_view, views)
    ins.correct(by_copy, {b: v.copy() for b, v in views.items()})
    for name in ("pos_e", "vel_e", "mat_eb", "bias_acc_b", "bias_gyro_b"):
        np.testing.assert_array_equal(getattr(by_view, name), getattr(by_copy, name))


@pytest.mark.parametrize("scale", [1e-6, 0.05, 2.0])  # below and above the small-angle series switch (1e-4 rad)
def test_compiled_correction_equals_the_numpy_reference(scale):
    rng = np.random.default_rng(11)
    nav, _, _ = _inputs(150, 2, seed=5, rate_scale=1.0)
    dx = {"pos": rng.normal(size=(150, 3)), "vel": rng.normal(size=(150, 3)), "att": scale * rng.normal(size=(150, 3)),
          "bias_acc": 1e-3 * rng.normal(size=(150, 3)), "bias_gyro": 1e-4 * rng.normal(size=(150, 3))}
    compiled, reference = nav.copy(), nav.copy()
    StrapdownINS(backend="numba").correct(compiled, dx)
    StrapdownINS(backend="numpy").correct(reference, dx)
    for name in ("pos_e", "vel_e", "bias_acc_b", "bias_gyro_b"):  # one subtraction each: the same bits
        np.testing.assert_array_equal(getattr(compiled, name), getattr(reference, name))
    # exp(−δλ) R: a 3x3 product summed in another order than BLAS's, rounding of |R| = 1.
    np.testing.assert_allclose(compiled.mat_eb, reference.mat_eb, rtol=0, atol=1e-15 * 8)


@pytest.mark.parametrize("rate_scale", [0.1, 30.0])
def test_compiled_error_model_equals_the_numpy_reference(rate_scale):
    """The error model's blocks (R̂ at mid-cycle, −R̂, −[(R̂f̂)×]) from the kernel against the numpy formulas: 3-term
    sums in another order than matmul/einsum, rounding of |R| = 1 and |f| ~ 10 m/s² (a wrong sign or term is O(1));
    the shared identity blocks and the PSDs are the same objects' values."""
    compiled, reference = StrapdownINS(backend="numba"), StrapdownINS(backend="numpy")
    nav, dtheta, dvel = _inputs(150, 2, seed=3, rate_scale=rate_scale)
    nav_c, imu = compiled.propagate(nav, dtheta, dvel)
    got, want = compiled.error_model(nav_c, imu), reference.error_model(nav_c, imu)
    assert set(got.F) == set(want.F) and set(got.G) == set(want.G) and set(got.psd) == set(want.psd)
    for blocks_c, blocks_r in ((got.F, want.F), (got.G, want.G)):
        for key in blocks_r:
            scale = max(1.0, float(np.max(np.abs(blocks_r[key]))))
            np.testing.assert_allclose(blocks_c[key], blocks_r[key], rtol=0, atol=4e-16 * 3 * scale, err_msg=key)
    assert np.max(np.abs(want.F[("vel", "att")])) > 5.0  # a live test: the specific force is there
    for key in want.psd:
        np.testing.assert_array_equal(got.psd[key], want.psd[key])


def test_backend_is_checked():
    from navbench.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^propagator.strapdown.backend = 'gpu': expected 'numba' or 'numpy'"):
        StrapdownINS(backend="gpu")


@pytest.mark.parametrize("angle", [1e-6, 0.05, 2.0, np.pi - 1e-4])  # series, moderate, large, numpy's near-π branch
def test_compiled_true_error_equals_the_numpy_reference(angle):
    """The error against the truth from the kernel and from numpy (``log_so3``): the differences bit for bit, δλ to
    the rounding of its 3x3 product and atan2 (|δλ| ≤ π); near π the kernel hands over to numpy's branch; a run
    whose state is NaN gets a NaN error either way."""
    from types import SimpleNamespace

    from navbench.protocols import SensorData

    rng = np.random.default_rng(3)
    n, index = 40, 7
    nav, _, _ = _inputs(n, 1, seed=2, rate_scale=1.0)
    axis = rng.normal(size=(n, 3))
    err_rot = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis, axis=1, keepdims=True))
    mats = Rotation.random(10, random_state=4).as_matrix()
    truth = SimpleNamespace(pos_e=rng.normal(size=(10, 3)), vel_e=rng.normal(size=(10, 3)), mat_eb=mats)
    nav.mat_eb = err_rot.as_matrix() @ mats[index]  # R̂ = exp(δλ) R
    nav.pos_e[5] = np.nan
    nav.mat_eb[6, 0, 0] = np.nan
    inertial = SensorData(time_s=np.arange(10.0), values={}, valid=np.ones((n, 10), bool),
                          truth={"bias_acc_b": rng.normal(size=(n, 10, 3)), "bias_gyro_b": rng.normal(size=(n, 10, 3))})
    got = StrapdownINS(backend="numba").true_error(nav, truth, index, inertial)
    want = StrapdownINS(backend="numpy").true_error(nav, truth, index, inertial)
    assert got.keys() == want.keys()
    for block in ("pos", "vel", "bias_acc", "bias_gyro"):
        np.testing.assert_array_equal(got[block], want[block])
    np.testing.assert_allclose(got["att"], want["att"], rtol=0, atol=1e-14, equal_nan=True)
    assert np.isnan(got["att"][6]).all() and np.isnan(got["pos"][5]).all()
    ok = np.ones(n, bool)
    ok[6] = False
    np.testing.assert_allclose(got["att"][ok], err_rot.as_rotvec()[ok], rtol=0, atol=1e-9)  # the error put in
