"""The magnetometer residual's compiled kernel against its numpy forms."""

from __future__ import annotations

import numpy as np
import pytest

from navbench.testing import make_context, probe
from navbench_magnetometer import MagnetometerAiding

pytest.importorskip("numba")


def _inputs(n: int, seed: int):
    """Random attitudes' worth of matrices, readings ~4e-5 T as a strided view (the filter hands a sample's column of
    the whole record), a field ~4e4 nT."""
    rng = np.random.default_rng(seed)
    mat = rng.standard_normal((n, 3, 3))
    mag_b = (rng.standard_normal((n, 9, 3)) * 4e-5)[:, 4]
    field = rng.standard_normal(3) * 4e4
    return mat, mag_b, field


@pytest.mark.parametrize("n", [1, 7, 150])
def test_the_kernel_sums_in_its_documented_order_bit_for_bit(n):
    """``((p₀ + p₂) + p₁) − m_e`` with ``p_j = R̂_ij (m_b,j 10⁹)``, exactly (an independent numpy formula of the
    order the kernel promises on every machine), and to rounding against numpy's einsum, whose order is its SIMD
    loops' choice (on the development machine the same order: the kernel kept the reproduction's bits there)."""
    from navbench_magnetometer._kernels import residual

    mat, mag_b, field = _inputs(n, n)
    z = np.empty((n, 3))
    residual(mat, mag_b, 1e9, field, z)
    p = mat * (mag_b * 1e9)[:, None, :]
    assert np.array_equal(z, ((p[..., 0] + p[..., 2]) + p[..., 1]) - field)
    einsum = np.einsum("nij,nj->ni", mat, mag_b * 1e9) - field
    # Rounding of 3-term sums of terms ~1e5 nT: a few ulp of 1e5 (2e-11); a wrong term or sign is ~1e4 nT.
    np.testing.assert_allclose(z, einsum, rtol=0, atol=1e-15 * float(np.abs(p).max()) * 8)


def test_a_non_finite_reading_stays_in_its_own_run():
    from navbench_magnetometer._kernels import residual

    mat, mag_b, field = _inputs(5, 3)
    mag_b = mag_b.copy()
    mag_b[2, 1] = np.nan
    z = np.empty((5, 3))
    residual(mat, mag_b, 1e9, field, z)
    assert np.isnan(z[2]).all() and np.isfinite(z[[0, 1, 3, 4]]).all()


def test_the_source_agrees_with_its_numpy_path_and_falls_back_for_other_dtypes():
    """The source's measurement by the kernel against the same source with the kernel off (einsum), on the filter's
    real inputs at two steps; a float32 reading takes the numpy path (float32 arithmetic, as before the kernel)."""
    kit = make_context(n_runs=6, duration_s=4.0)
    for t in (0.5, 3.0):
        pr = probe(MagnetometerAiding, kit, {}, t)
        src, ctx = pr.before, kit.step_context(pr.k, pr.layout)
        data = ctx.sensors[src.sensor_id]
        values = {key: v[:, data.sample_at(ctx.time_s)] for key, v in data.values.items()}
        assert src._kernel is not None
        z_kernel = src.measurement(ctx, values)[0]
        kernel, src._kernel = src._kernel, None
        z_numpy = src.measurement(ctx, values)[0]
        np.testing.assert_allclose(z_kernel, z_numpy, rtol=0, atol=1e-9)  # nT, of a field ~4e4 nT
        src._kernel = kernel
        as_f32 = {"mag_b": values["mag_b"].astype(np.float32)}
        z32 = src.measurement(ctx, as_f32)[0]
        src._kernel = None
        assert np.array_equal(z32, src.measurement(ctx, as_f32)[0])
        src._kernel = kernel
