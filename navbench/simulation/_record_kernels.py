"""Compiled helpers of the navigation loop's recording (optional: numba; the numpy path is the reference).

:func:`write_columns` writes a recorded step's errors, Euler-angle errors and standard deviations in one call: in
numpy, ten assignments into the float32 records, the Euler angles' ~15 small calls and the variances' sqrt.
"""

from __future__ import annotations

import math

from numba import njit

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def _euler_error_run(mat_eb, n, euler_ref, c):
    """Component ``c`` of the Euler angles' error of run ``n``, ``wrap(euler(R̂) − euler_ref)``: the formulas of
    :func:`navbench.estimation.so3.euler_from_mat` (roll, pitch, yaw of ``Rz(yaw) Ry(pitch) Rx(roll)``; the pitch's
    sine clipped to [−1, 1] as np.clip, which keeps a NaN) and :func:`~navbench.estimation.so3.angle_wrap`
    (``π − mod(π − a, 2π)``, Python's float modulo as numpy's)."""
    if c == 0:
        e = math.atan2(mat_eb[n, 2, 1], mat_eb[n, 2, 2])
    elif c == 1:
        s = mat_eb[n, 2, 0]
        if s < -1.0:
            s = -1.0
        elif s > 1.0:
            s = 1.0
        e = -math.asin(s)
    else:
        e = math.atan2(mat_eb[n, 1, 0], mat_eb[n, 0, 0])
    return math.pi - (math.pi - (e - euler_ref[c])) % (2.0 * math.pi)


@njit(**_JIT)
def write_columns(j, mat_eb, euler_ref, err_pos, err_vel, err_att, var, pos_err, vel_err, att_err, euler_err, pos_sd,
                  vel_sd, att_sd):
    """Column ``j`` of the recorded float32 arrays ``(N, n_out, 3)``: ``pos_err, vel_err, att_err`` the errors
    (N, 3); ``euler_err`` the Euler angles' error of ``mat_eb (N, 3, 3)`` against ``euler_ref (3,)``; ``pos_sd,
    vel_sd, att_sd`` ``sqrt(max(var, 0))`` of the variances' first nine entries (``var (N, ≥ 9)``; ``np.maximum``'s
    rule: NaN stays NaN, −0 becomes +0). Each value is rounded to float32 as numpy's assignment rounds it: the bits
    of ``navbench.simulation.navigation.write_columns_numpy``. Shapes are checked first (no bounds checks below)."""
    n_runs = err_pos.shape[0]
    if (err_pos.shape[1] != 3 or err_vel.shape[0] != n_runs or err_vel.shape[1] != 3 or err_att.shape[0] != n_runs
            or err_att.shape[1] != 3 or var.shape[0] != n_runs or var.shape[1] < 9 or mat_eb.shape[0] != n_runs
            or mat_eb.shape[1] != 3 or mat_eb.shape[2] != 3 or euler_ref.shape[0] != 3):
        raise ValueError("write_columns: the errors, variances and attitudes are not (N, 3), (N, >= 9), (N, 3, 3)")
    for rec in (pos_err, vel_err, att_err, euler_err, pos_sd, vel_sd, att_sd):
        if rec.shape[0] != n_runs or not 0 <= j < rec.shape[1] or rec.shape[2] != 3:
            raise ValueError("write_columns: a record is not (N, n_out, 3) with column j in it")
    for n in range(n_runs):
        for c in range(3):
            pos_err[n, j, c] = err_pos[n, c]
            vel_err[n, j, c] = err_vel[n, c]
            att_err[n, j, c] = err_att[n, c]
            euler_err[n, j, c] = _euler_error_run(mat_eb, n, euler_ref, c)
            pos_sd[n, j, c] = _sd(var[n, c])
            vel_sd[n, j, c] = _sd(var[n, 3 + c])
            att_sd[n, j, c] = _sd(var[n, 6 + c])


@njit(**_JIT)
def _sd(v):
    """``sqrt(max(v, 0))`` by ``np.maximum``'s rule (NaN stays NaN, −0 becomes +0)."""
    return math.sqrt(v if v > 0.0 or v != v else 0.0)
