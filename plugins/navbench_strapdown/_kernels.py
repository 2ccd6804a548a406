"""Compiled kernels of the strapdown INS: the ``"numba"`` backend of :meth:`navbench_strapdown.StrapdownINS.propagate`
(the cycle), ``correct``, the error model's blocks (:func:`error_model_blocks`) and the error against the truth
(:func:`true_error`).

One loop over the runs, scalar code inside a run: the numpy path's formulas (bias compensation, the bilinear
coning / sculling / scrolling forms, the exact rotation compensation, Rodrigues, one Newton–Schulz step), so the two
agree to rounding. The orders of the sums differ (numpy's 3x3 products go through BLAS, the component sums through
its reductions; here every sum runs in index order), which is ~1e-16 relative per cycle. No fastmath: a run's bits
never depend on the other runs of the batch.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def _coefficients(s, series_limit):
    """``sin θ/θ``, ``(1 − cos θ)/θ²``, ``(1 − sin θ/θ)/θ²``, ``(½ − (1 − cos θ)/θ²)/θ²`` of ``θ² = s``."""
    if s >= series_limit:
        theta = math.sqrt(s)
        sin_c = math.sin(theta) / theta
        half = math.sin(0.5 * theta)
        one_minus_cos = 2.0 * half * half / s
        return sin_c, one_minus_cos, (1.0 - sin_c) / s, (0.5 - one_minus_cos) / s
    a = 1.0 - s / 6.0 * (1.0 - s / 20.0 * (1.0 - s / 42.0))
    b = 0.5 - s / 24.0 * (1.0 - s / 30.0 * (1.0 - s / 56.0))
    c = 1.0 / 6.0 - s / 120.0 * (1.0 - s / 42.0 * (1.0 - s / 72.0))
    e = 1.0 / 24.0 - s / 720.0 * (1.0 - s / 56.0 * (1.0 - s / 90.0))
    return a, b, c, e


@njit(**_JIT)
def _rodrigues(rot, x, y, z, s, a, b):
    """``rot ← (1 − b s) I + a [ξ×] + b ξξᵀ`` for ξ = (x, y, z), s = |ξ|² and its coefficients a, b (paper eq. 7,
    assembled as :func:`navbench.estimation.so3.exp_so3` does)."""
    xi = (x, y, z)
    diag = 1.0 - b * s
    for i in range(3):
        for j in range(3):
            rot[i, j] = (b * xi[i]) * xi[j]
        rot[i, i] += diag
    ax, ay, az = a * x, a * y, a * z
    rot[0, 1] -= az
    rot[0, 2] += ay
    rot[1, 0] += az
    rot[1, 2] -= ax
    rot[2, 0] -= ay
    rot[2, 1] += ax


@njit(**_JIT)
def propagate(dtheta, dvel, bias_gyro, bias_acc, pos0, vel0, mat0, coning, sculling, position, s_weights, h, T,
              gravity, exact_rotation, series_limit, pos, vel, mat, omega, force):
    """One moderate cycle for every run: raw increments ``dtheta, dvel (N, K, 3)``, biases (N, 3), the cycle-start
    state ``pos0, vel0 (N, 3), mat0 (N, 3, 3)``; the bilinear forms ``coning, sculling, position (K, K)``,
    ``s_weights (K,)``; writes the cycle-end ``pos, vel, mat`` and the mean compensated rate and specific force
    ``omega, force (N, 3)`` (``α/T``, ``υ/T``)."""
    n_runs, n_steps = dtheta.shape[0], dtheta.shape[1]
    da = np.empty((n_steps, 3))
    du = np.empty((n_steps, 3))
    rc = np.empty((n_steps, 3))
    rs = np.empty((n_steps, 3))
    rp = np.empty((n_steps, 3))
    alpha, ups, beta, scul, r_bil, a_x_u = (np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3),
                                            np.empty(3))
    phi, dv, dr, axaxu = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    rot, tmp, ns = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    for n in range(n_runs):
        for c in range(3):
            alpha[c] = 0.0
            ups[c] = 0.0
            for l in range(n_steps):
                da[l, c] = dtheta[n, l, c] - h * bias_gyro[n, c]
                du[l, c] = dvel[n, l, c] - h * bias_acc[n, c]
                alpha[c] += da[l, c]
                ups[c] += du[l, c]
        for a in range(n_steps):
            for c in range(3):
                sc = 0.0
                ss = 0.0
                sp = 0.0
                for b in range(n_steps):
                    sc += coning[a, b] * da[b, c]
                    ss += sculling[a, b] * du[b, c]
                    sp += position[a, b] * du[b, c]
                rc[a, c], rs[a, c], rp[a, c] = sc, ss, sp
        for c in range(3):
            beta[c] = 0.0
            scul[c] = 0.0
            r_bil[c] = 0.0
            a_x_u[c] = 0.0
        for a in range(n_steps):
            x, y, z = da[a, 0], da[a, 1], da[a, 2]
            beta[0] += y * rc[a, 2] - z * rc[a, 1]
            beta[1] += z * rc[a, 0] - x * rc[a, 2]
            beta[2] += x * rc[a, 1] - y * rc[a, 0]
            scul[0] += y * rs[a, 2] - z * rs[a, 1]
            scul[1] += z * rs[a, 0] - x * rs[a, 2]
            scul[2] += x * rs[a, 1] - y * rs[a, 0]
            r_bil[0] += y * rp[a, 2] - z * rp[a, 1]
            r_bil[1] += z * rp[a, 0] - x * rp[a, 2]
            r_bil[2] += x * rp[a, 1] - y * rp[a, 0]
            a_x_u[0] += y * ups[2] - z * ups[1]
            a_x_u[1] += z * ups[0] - x * ups[2]
            a_x_u[2] += x * ups[1] - y * ups[0]
        phi_sq = 0.0
        alpha_sq = 0.0
        alpha_ups = 0.0
        for c in range(3):
            phi[c] = alpha[c] + beta[c]
            phi_sq += phi[c] * phi[c]
            alpha_sq += alpha[c] * alpha[c]
            alpha_ups += alpha[c] * ups[c]
        ca0, cb0, _, _ = _coefficients(phi_sq, series_limit)
        _, cb1, cc1, ce1 = _coefficients(alpha_sq, series_limit)
        for c in range(3):
            s_ups = 0.0
            for a in range(n_steps):
                s_ups += s_weights[a] * du[a, c]
            if exact_rotation:
                axaxu[c] = alpha[c] * alpha_ups - ups[c] * alpha_sq  # α × (α × υ)
                dv[c] = ups[c] + cb1 * a_x_u[c] + cc1 * axaxu[c] + scul[c]
                dr[c] = s_ups + r_bil[c] + T * ((cc1 - 1.0 / 6.0) * a_x_u[c] + ce1 * axaxu[c])
            else:
                dv[c] = ups[c] + 0.5 * a_x_u[c] + scul[c]
                dr[c] = s_ups + r_bil[c]
        for i in range(3):
            dv_e = 0.0
            dr_e = 0.0
            for k in range(3):
                dv_e += mat0[n, i, k] * dv[k]
                dr_e += mat0[n, i, k] * dr[k]
            vel[n, i] = vel0[n, i] + dv_e + gravity[i] * T
            pos[n, i] = pos0[n, i] + vel0[n, i] * T + (0.5 * T * T) * gravity[i] + dr_e
        _rodrigues(rot, phi[0], phi[1], phi[2], phi_sq, ca0, cb0)
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += mat0[n, i, k] * rot[k, j]
                tmp[i, j] = acc
        # One Newton–Schulz step R (3I − RᵀR)/2.
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += tmp[k, i] * tmp[k, j]
                ns[i, j] = (1.5 if i == j else 0.0) - 0.5 * acc
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += tmp[i, k] * ns[k, j]
                mat[n, i, j] = acc
        for c in range(3):
            omega[n, c] = alpha[c] / T
            force[n, c] = ups[c] / T


@njit(**_JIT)
def correct(pos, vel, mat, bias_acc, bias_gyro, d_pos, d_vel, d_att, d_bias_acc, d_bias_gyro, small_angle):
    """Direct feedback in place (paper eq. 7 and below): ``R ← exp(−δλ) R``, ``p ← p − δp``, … for every run.
    ``exp`` as :func:`navbench.estimation.so3.exp_so3`: ``(1 − b θ²) I + a [ξ×] + b ξξᵀ`` with ξ = −δλ, series
    coefficients below θ = ``small_angle``."""
    rot = np.empty((3, 3))
    out = np.empty((3, 3))
    for n in range(pos.shape[0]):
        for c in range(3):
            pos[n, c] -= d_pos[n, c]
            vel[n, c] -= d_vel[n, c]
            bias_acc[n, c] -= d_bias_acc[n, c]
            bias_gyro[n, c] -= d_bias_gyro[n, c]
        x, y, z = -d_att[n, 0], -d_att[n, 1], -d_att[n, 2]
        s = x * x + y * y + z * z
        theta = math.sqrt(s)
        if theta < small_angle:
            a = 1.0 - s / 6.0 + s * s / 120.0
            b = 0.5 - s / 24.0 + s * s / 720.0
        else:
            a = math.sin(theta) / theta
            b = (1.0 - math.cos(theta)) / (theta * theta)
        _rodrigues(rot, x, y, z, s, a, b)
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += rot[i, k] * mat[n, k, j]
                out[i, j] = acc
        for i in range(3):
            for j in range(3):
                mat[n, i, j] = out[i, j]


@njit(**_JIT)
def error_model_blocks(mat_eb, omega_b, force_b, dt, mat_mid, neg_mat, neg_force_x):
    """The error model's per-run blocks (:meth:`navbench_strapdown.StrapdownINS.error_model`) into ``mat_mid``,
    ``neg_mat``, ``neg_force_x`` (N, 3, 3): ``R̂_mid = R̂ − ½ R̂[α×]`` with ``α = ω̄ dt``, ``−R̂_mid`` and
    ``−[(R̂_mid f̂)×]``; mat_eb (N, 3, 3), omega_b, force_b (N, 3). The numpy formulas, sums in index order."""
    for n in range(mat_eb.shape[0]):
        ax, ay, az = omega_b[n, 0] * dt, omega_b[n, 1] * dt, omega_b[n, 2] * dt
        sa = ((0.0, -az, ay), (az, 0.0, -ax), (-ay, ax, 0.0))
        for i in range(3):
            for j in range(3):
                prod = mat_eb[n, i, 0] * sa[0][j] + mat_eb[n, i, 1] * sa[1][j] + mat_eb[n, i, 2] * sa[2][j]
                m = mat_eb[n, i, j] - 0.5 * prod
                mat_mid[n, i, j] = m
                neg_mat[n, i, j] = -m
        fx = mat_mid[n, 0, 0] * force_b[n, 0] + mat_mid[n, 0, 1] * force_b[n, 1] + mat_mid[n, 0, 2] * force_b[n, 2]
        fy = mat_mid[n, 1, 0] * force_b[n, 0] + mat_mid[n, 1, 1] * force_b[n, 1] + mat_mid[n, 1, 2] * force_b[n, 2]
        fz = mat_mid[n, 2, 0] * force_b[n, 0] + mat_mid[n, 2, 1] * force_b[n, 1] + mat_mid[n, 2, 2] * force_b[n, 2]
        neg_force_x[n, 0, 0], neg_force_x[n, 0, 1], neg_force_x[n, 0, 2] = 0.0, fz, -fy  # −[f×]
        neg_force_x[n, 1, 0], neg_force_x[n, 1, 1], neg_force_x[n, 1, 2] = -fz, 0.0, fx
        neg_force_x[n, 2, 0], neg_force_x[n, 2, 1], neg_force_x[n, 2, 2] = fy, -fx, 0.0


@njit(**_JIT)
def true_error(pos, vel, mat, bias_acc, bias_gyro, pos_true, vel_true, mat_true, bias_acc_true, bias_gyro_true,
               small_angle, d_pos, d_vel, d_att, d_bias_acc, d_bias_gyro):
    """The estimate's error against one truth sample for every run, into ``d_*`` (N, 3): differences of the
    state's (N, 3) arrays and the truth's (3,) (the biases' truth is per run, (N, 3)), and ``δλ = log(R̂ Rᵀ)``
    (R = mat_true (3, 3)) by :func:`navbench.estimation.so3.log_so3`'s formulas away from π: θ = atan2(|v|, cos θ)
    with ``v`` the antisymmetric part, the series below ``small_angle``. Returns whether some run is within 1e-3
    of π (that branch is numpy's: the caller takes the numpy path then)."""
    near_pi = False
    m = np.empty((3, 3))
    for n in range(pos.shape[0]):
        for c in range(3):
            d_pos[n, c] = pos[n, c] - pos_true[c]
            d_vel[n, c] = vel[n, c] - vel_true[c]
            d_bias_acc[n, c] = bias_acc[n, c] - bias_acc_true[n, c]
            d_bias_gyro[n, c] = bias_gyro[n, c] - bias_gyro_true[n, c]
        for i in range(3):
            for j in range(3):
                m[i, j] = mat[n, i, 0] * mat_true[j, 0] + mat[n, i, 1] * mat_true[j, 1] + mat[n, i, 2] * mat_true[j, 2]
        cos_theta = 0.5 * ((m[0, 0] + m[1, 1] + m[2, 2]) - 1.0)
        if cos_theta < -1.0:  # np.clip, which keeps a NaN
            cos_theta = -1.0
        elif cos_theta > 1.0:
            cos_theta = 1.0
        v0, v1, v2 = 0.5 * (m[2, 1] - m[1, 2]), 0.5 * (m[0, 2] - m[2, 0]), 0.5 * (m[1, 0] - m[0, 1])
        sin_theta = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        theta = math.atan2(sin_theta, cos_theta)
        scale = 1.0 + theta * theta / 6.0 if theta < small_angle else theta / sin_theta
        d_att[n, 0], d_att[n, 1], d_att[n, 2] = v0 * scale, v1 * scale, v2 * scale
        near_pi = near_pi or theta > math.pi - 1e-3
    return near_pi
