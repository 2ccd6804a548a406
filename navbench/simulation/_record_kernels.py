"""Compiled helpers of the navigation loop's recording (optional: numba; the numpy path is the reference).

:func:`euler_error` is what a recorded step spends most on at a few runs in numpy (some fifteen small calls).
"""

from __future__ import annotations

import math

from numba import njit

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def euler_error(mat_eb, euler_ref, out):
    """``out = wrap(euler(R̂) − euler_ref)`` (N, 3) for R̂ = mat_eb (N, 3, 3) and a reference (3,) (the truth's): the
    formulas of :func:`navbench.estimation.so3.euler_from_mat` (roll, pitch, yaw of ``Rz(yaw) Ry(pitch) Rx(roll)``)
    and :func:`~navbench.estimation.so3.angle_wrap` (``π − mod(π − a, 2π)``, Python's float modulo as numpy's),
    per run."""
    two_pi = 2.0 * math.pi
    for n in range(mat_eb.shape[0]):
        s = mat_eb[n, 2, 0]
        if s < -1.0:  # np.clip, which keeps a NaN
            s = -1.0
        elif s > 1.0:
            s = 1.0
        euler = (math.atan2(mat_eb[n, 2, 1], mat_eb[n, 2, 2]), -math.asin(s),
                 math.atan2(mat_eb[n, 1, 0], mat_eb[n, 0, 0]))
        for c in range(3):
            out[n, c] = math.pi - (math.pi - (euler[c] - euler_ref[c])) % two_pi
