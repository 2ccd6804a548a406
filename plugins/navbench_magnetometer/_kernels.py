"""Compiled kernel of the magnetometer residual (:meth:`navbench_magnetometer.MagnetometerAiding.measurement`).

One call for ``z = R̂ (m_b · 10⁹) − m_e`` over the runs, where the numpy form is a multiply, an ``einsum`` and a
subtraction, each a generic numpy call (at a few runs, inside the filter loop, the einsum alone cost ~8 µs a step).

Summation order: ``(p₀ + p₂) + p₁`` with ``p_j = R̂_ij (m_b,j · 10⁹)``, the order in which numpy's einsum summed this
contraction on the development machine (AMD EPYC, AVX2; found against the three possible orders). The test
(``tests/test_magnetometer_kernel.py``) holds the kernel to that explicit formula bit for bit and to einsum only to
rounding: einsum's order is its SIMD loops' choice, which navbench does not control and has not checked on other
CPUs. The kernel's order is the same on every machine. A run's bits never depend on its batch.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True)
def residual(mat_eb, mag_b, scale, field_e, z):
    """``z[n] = mat_eb[n] (mag_b[n] · scale) − field_e`` for every run: mat_eb (N, 3, 3), mag_b (N, 3) (any
    strides), scale (a float), field_e (3,), z (N, 3) written."""
    for n in range(mat_eb.shape[0]):
        m0, m1, m2 = mag_b[n, 0] * scale, mag_b[n, 1] * scale, mag_b[n, 2] * scale
        for i in range(3):
            z[n, i] = ((mat_eb[n, i, 0] * m0 + mat_eb[n, i, 2] * m2) + mat_eb[n, i, 1] * m1) - field_e[i]
