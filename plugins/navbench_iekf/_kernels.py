"""Compiled reset of the invariant EKF (numba): the group retraction and the covariance's transport, one loop over
the runs. The numpy path of :class:`navbench_iekf.filter.InvariantEKF` (``backend="numpy"``) is the reference the
tests hold these to (1e-12). The numpy reset costs ~0.4 ms (20 runs) to ~0.9 ms (300 runs) per step in
small-array calls; with these the whole reset, the EKF's own included, costs ~20 to ~90 µs."""

from __future__ import annotations

import numpy as np
from numba import njit

# Below θ² = 1e-3 the coefficients use 4-term series (first omitted terms < 1e-19 there), as
# navbench.estimation.so3's Jacobians and the strapdown's Rodrigues coefficients.
SERIES_THETA_SQ = 1e-3


@njit(cache=True)
def _coefficients(s):
    """``sin θ/θ``, ``(1 − cos θ)/θ²``, ``(θ − sin θ)/θ³`` from ``θ² = s``."""
    if s < SERIES_THETA_SQ:
        a = 1.0 - s / 6.0 + s * s / 120.0 - s * s * s / 5040.0
        b = 0.5 - s / 24.0 + s * s / 720.0 - s * s * s / 40320.0
        c = 1.0 / 6.0 - s / 120.0 + s * s / 5040.0 - s * s * s / 362880.0
    else:
        t = np.sqrt(s)
        a = np.sin(t) / t
        b = 2.0 * np.sin(0.5 * t) ** 2 / s
        c = (t - np.sin(t)) / (s * t)
    return a, b, c


@njit(cache=True)
def _series(px, py, pz, ux, uy, uz, c1, c2):
    """``u + c1 φ × u + c2 φ × (φ × u)``."""
    wx, wy, wz = py * uz - pz * uy, pz * ux - px * uz, px * uy - py * ux
    qx, qy, qz = py * wz - pz * wy, pz * wx - px * wz, px * wy - py * wx
    return ux + c1 * wx + c2 * qx, uy + c1 * wy + c2 * qy, uz + c1 * wz + c2 * qz


@njit(cache=True)
def retract(pos, vel, d_att, d_vel, d_pos, diverged, out_vel, out_pos):
    """The corrections ``out_vel = v̂ − v̂⁺``, ``out_pos = p̂ − p̂⁺`` (N, 3) of ``X̂⁺ = exp(−ξ̂) X̂`` from the additive
    estimate ``(d_att, d_vel, d_pos)`` (N, 3) and the estimate ``pos, vel`` (N, 3); zero for diverged runs."""
    for r in range(pos.shape[0]):
        if diverged[r]:
            for i in range(3):
                out_vel[r, i] = 0.0
                out_pos[r, i] = 0.0
            continue
        ax, ay, az = d_att[r, 0], d_att[r, 1], d_att[r, 2]  # ξ_R; φ = −ξ_R
        a, b, c = _coefficients(ax * ax + ay * ay + az * az)
        for est, d, out in ((vel, d_vel, out_vel), (pos, d_pos, out_pos)):
            ex, ey, ez = est[r, 0], est[r, 1], est[r, 2]
            # ξ = δ + ê × ξ_R
            xx = d[r, 0] + ey * az - ez * ay
            xy = d[r, 1] + ez * ax - ex * az
            xz = d[r, 2] + ex * ay - ey * ax
            rx, ry, rz = _series(-ax, -ay, -az, ex, ey, ez, a, b)  # exp(φ) ê
            jx, jy, jz = _series(-ax, -ay, -az, xx, xy, xz, b, c)  # J(φ) ξ
            out[r, 0] = ex - (rx - jx)
            out[r, 1] = ey - (ry - jy)
            out[r, 2] = ez - (rz - jz)


@njit(cache=True)
def transport_groups(P_g, d_pos, d_vel, diverged, i_pos, i_vel, i_att):
    """``P ← A P Aᵀ`` in place for every live run, on the EKF kernels' runs-last layout ``P_g (groups, n, n, lanes)``
    (run r at group r // lanes, lane r % lanes); ``A = I + [δp×]`` in (pos, att) and ``[δv×]`` in (vel, att), the
    blocks' first indices ``i_pos, i_vel, i_att``. Rows first (the att rows are unchanged), then the columns."""
    lanes, n = P_g.shape[3], P_g.shape[1]
    for r in range(d_pos.shape[0]):
        if diverged[r]:
            continue
        g, l = r // lanes, r % lanes
        P = P_g[g]
        for start, d in ((i_pos, d_pos), (i_vel, d_vel)):
            dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
            if dx == 0.0 and dy == 0.0 and dz == 0.0:
                continue
            for j in range(n):
                px, py, pz = P[i_att, j, l], P[i_att + 1, j, l], P[i_att + 2, j, l]
                P[start, j, l] += dy * pz - dz * py
                P[start + 1, j, l] += dz * px - dx * pz
                P[start + 2, j, l] += dx * py - dy * px
        for start, d in ((i_pos, d_pos), (i_vel, d_vel)):
            dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
            if dx == 0.0 and dy == 0.0 and dz == 0.0:
                continue
            for i in range(n):
                px, py, pz = P[i, i_att, l], P[i, i_att + 1, l], P[i, i_att + 2, l]
                P[i, start, l] += dy * pz - dz * py
                P[i, start + 1, l] += dz * px - dx * pz
                P[i, start + 2, l] += dx * py - dy * px
