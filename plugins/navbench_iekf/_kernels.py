"""Compiled reset of the invariant EKF (numba): the group retraction and the covariance's transport, one loop over
the runs. The numpy path of :class:`navbench_iekf.filter.InvariantEKF` (``backend="numpy"``) is the reference the
tests hold these to (1e-12). ``benchmarks/bench_iekf_reset.py``: the whole reset, the EKF's own included, costs
17 µs (20 runs) and 139 µs (300 runs) per step with these, 0.36 ms and 1.1 ms in numpy's small-array calls."""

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
    blocks' first indices ``i_pos, i_vel, i_att``. Rows first (the att rows are unchanged), then the columns. The
    lanes are the inner loop, branch-free (a frozen run's increment is selected away, so its P, NaN included, stays
    as it was): the loops walk contiguous memory and vectorise (a loop over runs outside was 5x slower at 300 runs)."""
    n_runs, lanes, n = d_pos.shape[0], P_g.shape[3], P_g.shape[1]
    cross = np.empty((2, 3, lanes))  # the group's δp, δv per lane
    live = np.empty(lanes, np.bool_)
    for g in range(P_g.shape[0]):
        P = P_g[g]
        first = g * lanes
        n_lanes = min(lanes, n_runs - first)
        for l in range(n_lanes):
            live[l] = not diverged[first + l]
            for c in range(3):
                cross[0, c, l] = d_pos[first + l, c]
                cross[1, c, l] = d_vel[first + l, c]
        for which, start in ((0, i_pos), (1, i_vel)):
            dx, dy, dz = cross[which, 0], cross[which, 1], cross[which, 2]
            for j in range(n):
                ax, ay, az = P[i_att, j], P[i_att + 1, j], P[i_att + 2, j]
                rx, ry, rz = P[start, j], P[start + 1, j], P[start + 2, j]
                for l in range(n_lanes):
                    ok = live[l]
                    px, py, pz = ax[l], ay[l], az[l]
                    rx[l] += (dy[l] * pz - dz[l] * py) if ok else 0.0
                    ry[l] += (dz[l] * px - dx[l] * pz) if ok else 0.0
                    rz[l] += (dx[l] * py - dy[l] * px) if ok else 0.0
        for which, start in ((0, i_pos), (1, i_vel)):
            dx, dy, dz = cross[which, 0], cross[which, 1], cross[which, 2]
            for i in range(n):
                ax, ay, az = P[i, i_att], P[i, i_att + 1], P[i, i_att + 2]
                rx, ry, rz = P[i, start], P[i, start + 1], P[i, start + 2]
                for l in range(n_lanes):
                    ok = live[l]
                    px, py, pz = ax[l], ay[l], az[l]
                    rx[l] += (dy[l] * pz - dz[l] * py) if ok else 0.0
                    ry[l] += (dz[l] * px - dx[l] * pz) if ok else 0.0
                    rz[l] += (dx[l] * py - dy[l] * px) if ok else 0.0
