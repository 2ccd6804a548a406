"""Compiled kernels of the embedded vehicle-dynamics source: its residual (the paper's filter, without a current
state), its extra state's F rows (:func:`omega_rows`; the RK4 of ω̂ is the plant's, ``Plant.held_input_rk4``), the
water-relative velocity in the body frame (:func:`relative_to_body`) and the correction with the next RK4 start point
(:func:`correct_point`).

:func:`residual` is :meth:`navbench_vehicle_dynamics.VehicleDynamicsAiding.residual`'s numpy formulas written per
run in scalar code: z, H, R and the cross-covariance M for all runs in one call instead of some forty batched 3x3
operations. The sums run in index order where numpy's matmul / einsum may not, so the two agree to rounding
(``tests/test_vehicle_dynamics_kernel.py`` holds them to 1e-12); a run's bits never depend on its batch.
"""

from __future__ import annotations

import math

from numba import njit

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def residual(mat_eb, vel_e, current_e, omega_imu, force_b, gravity_e, omega_hat, f_v, j_vv, j_vr, j_vw, q_acc,
             q_gyro, dt, model_var, cross_covariance, z, h_vel, h_att, h_bias_acc, h_bias_gyro, h_omega, r, m_vel,
             m_att):
    """The residual rows ``[ω_imu − ω̂ ; f_v − v̂̇_r]`` (N, 6) and their H blocks (N, 6, 3), R (N, 6, 6), M blocks
    ``vel, att`` (N, 3, 6) (zeros without ``cross_covariance``), written into the given arrays. ``j_vv, j_vr, j_vw``:
    the plant's Jacobians w.r.t. v, R, ω, ``(N, 3 or 6, 3)`` (any strides): their rows 0–2 (f_v's). Returns whether
    every entry of z is finite (the common step: the caller then needs no test of its own)."""
    s_a, s_g = q_acc / dt, q_gyro / dt
    z_finite = True
    for n in range(mat_eb.shape[0]):
        rel = (vel_e[n, 0] - current_e[n, 0], vel_e[n, 1] - current_e[n, 1], vel_e[n, 2] - current_e[n, 2])
        # v̂_r = R̂ᵀ(v̂_e − Eĉ), R̂ᵀg
        vb0 = mat_eb[n, 0, 0] * rel[0] + mat_eb[n, 1, 0] * rel[1] + mat_eb[n, 2, 0] * rel[2]
        vb1 = mat_eb[n, 0, 1] * rel[0] + mat_eb[n, 1, 1] * rel[1] + mat_eb[n, 2, 1] * rel[2]
        vb2 = mat_eb[n, 0, 2] * rel[0] + mat_eb[n, 1, 2] * rel[1] + mat_eb[n, 2, 2] * rel[2]
        gb0 = mat_eb[n, 0, 0] * gravity_e[0] + mat_eb[n, 1, 0] * gravity_e[1] + mat_eb[n, 2, 0] * gravity_e[2]
        gb1 = mat_eb[n, 0, 1] * gravity_e[0] + mat_eb[n, 1, 1] * gravity_e[1] + mat_eb[n, 2, 1] * gravity_e[2]
        gb2 = mat_eb[n, 0, 2] * gravity_e[0] + mat_eb[n, 1, 2] * gravity_e[1] + mat_eb[n, 2, 2] * gravity_e[2]
        w0, w1, w2 = omega_imu[n, 0], omega_imu[n, 1], omega_imu[n, 2]
        # v̂̇_r = f̂ − ω × v̂_r + R̂ᵀg
        vd0 = force_b[n, 0] - (w1 * vb2 - w2 * vb1) + gb0
        vd1 = force_b[n, 1] - (w2 * vb0 - w0 * vb2) + gb1
        vd2 = force_b[n, 2] - (w0 * vb1 - w1 * vb0) + gb2
        z[n, 0] = w0 - omega_hat[n, 0]
        z[n, 1] = w1 - omega_hat[n, 1]
        z[n, 2] = w2 - omega_hat[n, 2]
        z[n, 3] = f_v[n, 0] - vd0
        z[n, 4] = f_v[n, 1] - vd1
        z[n, 5] = f_v[n, 2] - vd2
        for i in range(6):
            z_finite = z_finite and math.isfinite(z[n, i])
        sv = ((0.0, -vb2, vb1), (vb2, 0.0, -vb0), (-vb1, vb0, 0.0))  # [v̂_r×]
        sw = ((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0))  # [ω×]
        srel = ((0.0, -rel[2], rel[1]), (rel[2], 0.0, -rel[0]), (-rel[1], rel[0], 0.0))  # [(v̂_e − Eĉ)×]
        sg = ((0.0, -gravity_e[2], gravity_e[1]), (gravity_e[2], 0.0, -gravity_e[0]),
              (-gravity_e[1], gravity_e[0], 0.0))  # [g×]
        for i in range(3):
            for j in range(3):
                # A = J_vv + [ω×]; rows 3..5 of H: vel A R̂ᵀ, att A R̂ᵀ[rel×] + J_vR − R̂ᵀ[g×]
                avt = 0.0
                for k in range(3):
                    avt += (j_vv[n, i, k] + sw[i][k]) * mat_eb[n, j, k]
                h_vel[n, i, j] = 0.0
                h_vel[n, 3 + i, j] = avt
                h_bias_acc[n, i, j] = 0.0
                h_bias_acc[n, 3 + i, j] = 1.0 if i == j else 0.0
                h_bias_gyro[n, i, j] = -1.0 if i == j else 0.0
                h_bias_gyro[n, 3 + i, j] = sv[i][j]
                h_omega[n, i, j] = -1.0 if i == j else 0.0
                h_omega[n, 3 + i, j] = j_vw[n, i, j]
        for i in range(3):
            for j in range(3):
                acc = 0.0
                rtg = 0.0
                for k in range(3):
                    acc += h_vel[n, 3 + i, k] * srel[k][j]
                    rtg += mat_eb[n, k, i] * sg[k][j]
                h_att[n, i, j] = 0.0
                h_att[n, 3 + i, j] = acc + j_vr[n, i, j] - rtg
        for i in range(3):
            for j in range(3):
                svsvt = 0.0
                for k in range(3):
                    svsvt += sv[i][k] * sv[j][k]
                eye = 1.0 if i == j else 0.0
                r[n, i, j] = s_g * eye
                r[n, i, 3 + j] = -s_g * sv[j][i]  # −s_g [v̂×]ᵀ
                r[n, 3 + i, j] = -s_g * sv[i][j]
                r[n, 3 + i, 3 + j] = (s_a + model_var) * eye + s_g * svsvt
                if cross_covariance:
                    rsv = 0.0
                    for k in range(3):
                        rsv += mat_eb[n, i, k] * sv[k][j]
                    m_vel[n, i, j] = 0.0
                    m_vel[n, i, 3 + j] = -q_acc * mat_eb[n, i, j]
                    m_att[n, i, j] = q_gyro * mat_eb[n, i, j]
                    m_att[n, i, 3 + j] = q_gyro * rsv
    return z_finite


@njit(**_JIT)
def omega_rows(j_v, j_r, mat_eb, rel_e, f_wv, f_watt):
    """The extra state's F rows (eq. 17) into ``f_wv, f_watt`` (N, 3, 3): ``F_ωv = J_ωv R̂ᵀ`` and ``F_ωλ = F_ωv
    [rel_e×] + J_ωR``, with J_ωv, J_ωR rows 3–5 of the plant's row-stacked ``[f_v; f_ω]`` Jacobians ``j_v, j_r``
    (N, 6, 3) (any strides), R̂ = mat_eb (N, 3, 3), rel_e = v̂_e − Eĉ (N, 3); the products in the numpy formula's
    grouping ``(J_ωv R̂ᵀ)[rel×]``, each 3-term sum in index order."""
    for n in range(mat_eb.shape[0]):
        sr = ((0.0, -rel_e[n, 2], rel_e[n, 1]), (rel_e[n, 2], 0.0, -rel_e[n, 0]),
              (-rel_e[n, 1], rel_e[n, 0], 0.0))  # fmt: skip
        for i in range(3):
            for j in range(3):
                f_wv[n, i, j] = j_v[n, 3 + i, 0] * mat_eb[n, j, 0] + j_v[n, 3 + i, 1] * mat_eb[n, j, 1] \
                    + j_v[n, 3 + i, 2] * mat_eb[n, j, 2]
        for i in range(3):
            for j in range(3):
                f_watt[n, i, j] = (f_wv[n, i, 0] * sr[0][j] + f_wv[n, i, 1] * sr[1][j] + f_wv[n, i, 2] * sr[2][j]
                                   + j_r[n, 3 + i, j])  # fmt: skip


@njit(**_JIT)
def relative_to_body(mat_eb, vel_e, current_e, out):
    """``out = R̂ᵀ(v̂_e − Eĉ)`` (N, 3) for R̂ = mat_eb (N, 3, 3), v̂_e = vel_e and Eĉ = current_e (N, 3):
    ``np.einsum("nji,nj->ni", R̂, v̂_e − Eĉ)`` in one call, with its bits (the subtraction as numpy's, the 3-term sums
    in index order, as einsum sums this contraction; ``tests/test_vehicle_dynamics_kernel.py`` holds the two equal)."""
    for n in range(mat_eb.shape[0]):
        r0, r1, r2 = vel_e[n, 0] - current_e[n, 0], vel_e[n, 1] - current_e[n, 1], vel_e[n, 2] - current_e[n, 2]
        for i in range(3):
            out[n, i] = mat_eb[n, 0, i] * r0 + mat_eb[n, 1, i] * r1 + mat_eb[n, 2, i] * r2


@njit(**_JIT)
def correct_point(omega_b, d_omega, vel_e, current_e, mat_eb, omega_out, vel_r_out, rel_out, mat_out):
    """The source's correction and its next RK4 start point in one call: ``ω̂ − δω̂`` into ``omega_out``,
    ``v̂_e − Eĉ`` into ``rel_out``, ``R̂ᵀ(v̂_e − Eĉ)`` into ``vel_r_out`` (as :func:`relative_to_body`) and a copy of
    R̂ into ``mat_out``; (N, 3) each, R̂ (N, 3, 3); ``d_omega`` any strides (a column block of the filter's reset)."""
    for n in range(mat_eb.shape[0]):
        for i in range(3):
            omega_out[n, i] = omega_b[n, i] - d_omega[n, i]
            rel_out[n, i] = vel_e[n, i] - current_e[n, i]
            for j in range(3):
                mat_out[n, i, j] = mat_eb[n, i, j]
        r0, r1, r2 = rel_out[n, 0], rel_out[n, 1], rel_out[n, 2]
        for i in range(3):
            vel_r_out[n, i] = mat_eb[n, 0, i] * r0 + mat_eb[n, 1, i] * r1 + mat_eb[n, 2, i] * r2
