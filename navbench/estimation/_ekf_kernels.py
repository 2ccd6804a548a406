"""Compiled kernels of the EKF hot path: the ``"numba"`` backend of :class:`navbench.estimation.ekf.ErrorStateEKF`.

Layout. The kernels work through the runs in groups of ``lanes`` (chosen per N by ``ekf._lanes``) laid
out runs-last: P lives persistently as ``P_g (n_groups, n, n, lanes)`` (:func:`runs_to_groups`,
:func:`groups_to_runs` convert), the aiding result is packed into the same layout by :func:`pack_result`, and the
error-model blocks into runs-last packs by :func:`pack_model`; ``x (N, n)`` stays runs-first (small). Every scalar
operation of the filter is then one loop over the lanes that LLVM vectorises (no reduction across lanes). The lane
count must stay a run-time value: with a compile-time trip count LLVM unrolls the lane loops and, numba keeping the
SLP vectoriser off, emits scalar code (3x slower). The per-run alternative (row axpys of length n = 18 inside one
run) was ~1.5x slower: short rows leave the vector units waiting on the accumulator's round trip through memory
(``benchmarks/ekf.md``).

Sparsity. The block structure comes in as index arrays built once per structure by ``navbench.estimation.ekf``: the
element-level patterns of the matrices (CSR rows: row ``i`` reads columns ``idx[ptr[i]:ptr[i + 1]]``), the entry
maps of the packed F, G and PSD blocks, and index programs of the sparse-sparse products (:func:`_pair_product`);
zero blocks cost nothing. Sparse matrices live compactly on their patterns, ``(nnz, lanes)``, not as dense
``(n, n, lanes)`` arrays: the kernels are bound by the traffic between L2 and the vector units (~0.3 vector
multiply-adds per cycle), so bytes moved, not multiply-adds, set their cost (``benchmarks/ekf.md``).

Arithmetic. The numpy path's formulas, so both agree to rounding (summation order differs). No fastmath: the
divergence screens rely on IEEE NaN/inf semantics, and without reassociation or contraction a lane computed in a
vector body or in a scalar remainder loop gets the same bits, so a run's result does not depend on its batch or
lane. Lanes never mix: runs that are frozen, invalid or pad a short last group (a copy of the last run) are
computed on whatever they hold and never written back; a lane whose S is not PD takes unit pivots.
"""

from __future__ import annotations

import numpy as np
from numba import literal_unroll, njit
from numba.core.errors import NumbaError  # noqa: F401 - what the packers raise for a block they cannot take (ekf.py)

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def _pair_product(ws, prog, scale):
    """A sparse product on compact storage, in the rows of ``ws (rows, lanes)`` (the kernel's compact scratch):
    ``out[e] = scale · Σ_q x[ia[q]] y[ib[q]] + add[iadd[e]]`` per lane, ``q`` over the pairs ``ptr[e]:ptr[e + 1]``
    of output entry ``e`` (the structurally non-zero products only), where ``out, x, y, add`` are ``ws`` from the
    rows ``o0, x0, y0, a0`` on. ``prog`` (built by ``navbench.estimation.ekf._pair_program``): ``[n_out, o0, x0, y0, a0,
    ptr (n_out + 1), ia, ib, iadd (n_out)]``. Every entry's pairs are padded to a multiple of three, and a missing
    add term is given, with ``ws``'s last row, which holds zeros (``0·0`` and ``+ 0`` change no bits). So an entry
    of up to three pairs (most of them) is one pass over the lanes, ``(p₁ + p₂ + p₃)·scale + add``; longer ones
    assign, accumulate three terms per pass, and scale in their last pass. (The four operands are separate views:
    with one array LLVM cannot prove the rows apart and does not vectorise.)"""
    n_out = prog[0]
    out, x, y, add = ws[prog[1]:], ws[prog[2]:], ws[prog[3]:], ws[prog[4]:]
    ptr = prog[5:6 + n_out]
    n_pairs = ptr[n_out]
    ia, ib = prog[6 + n_out:6 + n_out + n_pairs], prog[6 + n_out + n_pairs:6 + n_out + 2 * n_pairs]
    iadd = prog[6 + n_out + 2 * n_pairs:]
    nl = ws.shape[1]
    for e in range(n_out):
        q, stop, k = ptr[e], ptr[e + 1], iadd[e]
        a1, a2, a3, b1, b2, b3 = ia[q], ia[q + 1], ia[q + 2], ib[q], ib[q + 1], ib[q + 2]
        if stop - q == 3:
            for lane in range(nl):
                out[e, lane] = (x[a1, lane] * y[b1, lane] + x[a2, lane] * y[b2, lane]
                                + x[a3, lane] * y[b3, lane]) * scale + add[k, lane]  # fmt: skip
            continue
        for lane in range(nl):
            out[e, lane] = x[a1, lane] * y[b1, lane] + x[a2, lane] * y[b2, lane] + x[a3, lane] * y[b3, lane]
        q += 3
        while q + 3 < stop:
            a1, a2, a3, b1, b2, b3 = ia[q], ia[q + 1], ia[q + 2], ib[q], ib[q + 1], ib[q + 2]
            for lane in range(nl):
                out[e, lane] += x[a1, lane] * y[b1, lane] + x[a2, lane] * y[b2, lane] + x[a3, lane] * y[b3, lane]
            q += 3
        a1, a2, a3, b1, b2, b3 = ia[q], ia[q + 1], ia[q + 2], ib[q], ib[q + 1], ib[q + 2]
        for lane in range(nl):
            out[e, lane] = (out[e, lane] + (x[a1, lane] * y[b1, lane] + x[a2, lane] * y[b2, lane]
                                            + x[a3, lane] * y[b3, lane])) * scale + add[k, lane]  # fmt: skip


@njit(**_JIT)
def predict(x, P_g, diverged, f_pack, f_pos, g_pack, g_pos, g_col, psd_pack, t_prog, psi_prog, qt_prog, b_prog,
            psi_ptr, psi_idx, qt_ij, b_map, c_off, dt, neg_var_tol, ws_nn, ws_c):  # fmt: skip
    """``x ← Φx``, ``P ← ΦPΦᵀ + Qd`` in place for every run not ``diverged`` (the numpy path's series).

    x (N, n) · P_g (n_groups, n, n, lanes): P of run ``g·lanes + lane`` at ``P_g[g, :, :, lane]`` (the filter's
    persistent runs-last layout, :func:`runs_to_groups`) · diverged (N,) bool, set for runs whose result would be
    non-finite or lose a variance (those keep their ``x, P`` bit for bit). F, G and the PSDs enter packed runs-last
    by :func:`pack_model`, ``(entries, N_pad)``, ``N_pad ≥ N`` a multiple of the group size (the pad repeats the
    last run): pack entry ``p`` of F is entry ``f_pos[p]`` of A = F dt on A's pattern,
    ``A[f_pos[p]] = f_pack[p, run] · dt``; of G, ``Gh[g_pos[p]] = g_pack[p, run] · sqrt(psd_pack[g_col[p], run] ·
    dt/3)``.

    With ``Qt = Gh Ghᵀ = Qc dt/3``, ``P̃ = P + Qt``, ``B = Qt + ½ A Qt``::

        T = A + A²/3,  Ψ = A + ½ A T,  Y = ΦP̃ = P̃ + Ψ P̃,   P ← Y + Y Ψᵀ + B + Bᵀ   (= ΦP̃Φᵀ + 2Qt + Sym(½AQt))

    the new P formed on its lower triangle and mirrored, so P stays exactly symmetric.

    Layout of one group (``nl`` lanes). A, T, Ψ, Gh, Qt, B are compact on their patterns: the regions of
    ``ws_c (rows, nl)`` starting at ``c_off`` hold A · T, then B · Ψ · Gh, then P's kept entries · Qt · P's old
    diagonal · a row of zeros (a region's second tenant is written once its first is dead): ~410 lane vectors at
    n = 18 instead of the ~2300 of 7 dense ``(n, n, nl)`` arrays. T, Ψ, Qt and B are :func:`_pair_product` programs
    (``*_prog``); Ψ's CSR (``psi_ptr, psi_idx``) drives the two dense products. P̃ is formed in P itself, on Qt's
    pattern ``qt_ij (2, nnz)`` only: the old entries there are kept, and put back (bit for bit) in every lane that is
    not written back (frozen, diverging or pad). The only other dense array is the new P's lower triangle,
    ``ws_nn[:n]`` of ``ws_nn (n + 1, n, nl)``: P is taken row by row, Y's row ``i`` (``ws_nn[n]``, in L1) and then
    the new P's row ``i``, which needs no other row of Y. ``b_map (n, n)``: B's entry at ``(i, j)`` (−1: zero).
    """
    n_runs, n = x.shape
    n_noise = psd_pack.shape[0]
    nl = ws_nn.shape[2]
    if P_g.shape[3] != nl or P_g.shape[0] * nl < n_runs:
        raise ValueError("P_g and the scratch arrays disagree on the group size")
    Pn, Yr = ws_nn[:n], ws_nn[n]  # the new P (lower triangle), one row of Y = ΦP̃
    n_qt = qt_ij.shape[1]
    Ac, Psc = ws_c[c_off[0]:c_off[1]], ws_c[c_off[2]:c_off[3]]
    Qtc, var_old = ws_c[c_off[4]:c_off[5]], ws_c[c_off[5]:c_off[6]]
    Bc = ws_c[c_off[1]:c_off[1] + b_prog[0]]  # B overwrites T (dead by then)
    Ghc, kept = ws_c[c_off[3]:c_off[3] + g_pos.size], ws_c[c_off[3]:c_off[3] + n_qt]  # kept overwrites Gh
    for lane in range(nl):
        ws_c[c_off[6], lane] = 0.0  # the zero row of the pair programs (the arena's memory is shared)
    amp = np.empty((n_noise, nl))
    xc, dx = np.empty((n, nl)), np.empty((n, nl))
    live, x_nonzero, ok = np.empty(nl, np.bool_), np.empty(nl, np.bool_), np.empty(nl, np.bool_)
    total, dx_total = np.empty(nl), np.empty(nl)
    third = dt / 3.0
    for r0 in range(0, n_runs, nl):
        Pg = P_g[r0 // nl]
        n_live = 0
        for lane in range(nl):
            r = r0 + lane
            live[lane] = r < n_runs and not diverged[r]
            n_live += live[lane]
        if n_live == 0:
            continue
        # Every lane is computed (lanes never mix): dead lanes (frozen runs, and the pad of a short last group: the
        # last run's x and whatever P it was last copied in with) are simply not written back.
        any_x = False
        for lane in range(nl):
            src = min(r0 + lane, n_runs - 1)
            x_nonzero[lane] = False
            for i in range(n):
                if x[src, i] != 0.0:
                    x_nonzero[lane] = True
            any_x = any_x or x_nonzero[lane]
        for p in range(f_pos.size):  # the packs are runs-last too: contiguous loads and stores
            e = f_pos[p]
            for lane in range(nl):
                Ac[e, lane] = f_pack[p, r0 + lane] * dt
        for w in range(n_noise):
            for lane in range(nl):
                amp[w, lane] = np.sqrt(psd_pack[w, r0 + lane] * third)
        for p in range(g_pos.size):
            e, w = g_pos[p], g_col[p]
            for lane in range(nl):
                Ghc[e, lane] = g_pack[p, r0 + lane] * amp[w, lane]
        _pair_product(ws_c, t_prog, 1.0 / 3.0)  # T = A + A²/3
        _pair_product(ws_c, psi_prog, 0.5)  # Ψ = A + ½ A T  (= A + A²/2 + A³/6)
        _pair_product(ws_c, qt_prog, 1.0)  # Qt = Gh Ghᵀ
        _pair_product(ws_c, b_prog, 0.5)  # B = Qt + ½ A Qt (into T's region: T is dead)
        # P̃ = P + Qt in place, on Qt's pattern; the old entries and diagonal kept for the lanes not written back.
        for i in range(n):
            for lane in range(nl):
                var_old[i, lane] = Pg[i, i, lane]
        for e in range(n_qt):
            i, j = qt_ij[0, e], qt_ij[1, e]
            for lane in range(nl):
                kept[e, lane] = Pg[i, j, lane]
                Pg[i, j, lane] += Qtc[e, lane]
        # Row by row: Y_i = P̃_i + (Ψ P̃)_i, then row i of the new P, which needs Y's row i only:
        # Pn_ij = Y_ij + Σ_k Y_ik Ψ_jk + B_ij + B_ji (j ≤ i). Y is never stored whole: its row stays in L1.
        for lane in range(nl):
            total[lane] = 0.0
        for i in range(n):
            p, stop = psi_ptr[i], psi_ptr[i + 1]
            if p == stop:
                Yi = Pg[i]  # Ψ's row is zero: Y_i = P̃_i
            else:
                Yi = Yr  # three terms per pass; the first pass starts from P̃'s row (no zeroing pass)
                k1 = psi_idx[p]
                if stop - p >= 3:
                    k2, k3 = psi_idx[p + 1], psi_idx[p + 2]
                    for j in range(n):
                        for lane in range(nl):
                            Yr[j, lane] = Pg[i, j, lane] + (Psc[p, lane] * Pg[k1, j, lane]
                                                           + Psc[p + 1, lane] * Pg[k2, j, lane]
                                                           + Psc[p + 2, lane] * Pg[k3, j, lane])  # fmt: skip
                    p += 3
                else:
                    for j in range(n):
                        for lane in range(nl):
                            Yr[j, lane] = Pg[i, j, lane] + Psc[p, lane] * Pg[k1, j, lane]
                    p += 1
                while p + 2 < stop:
                    k1, k2, k3 = psi_idx[p], psi_idx[p + 1], psi_idx[p + 2]
                    for j in range(n):
                        for lane in range(nl):
                            Yr[j, lane] += (Psc[p, lane] * Pg[k1, j, lane] + Psc[p + 1, lane] * Pg[k2, j, lane]
                                            + Psc[p + 2, lane] * Pg[k3, j, lane])  # fmt: skip
                    p += 3
                while p < stop:
                    k1 = psi_idx[p]
                    for j in range(n):
                        for lane in range(nl):
                            Yr[j, lane] += Psc[p, lane] * Pg[k1, j, lane]
                    p += 1
            Pni = Pn[i]
            for j in range(i + 1):
                b1, b2 = b_map[i, j], b_map[j, i]
                if b1 >= 0 and b2 >= 0:
                    for lane in range(nl):
                        Pni[j, lane] = Yi[j, lane] + (Bc[b1, lane] + Bc[b2, lane])
                elif b1 >= 0 or b2 >= 0:
                    b = max(b1, b2)
                    for lane in range(nl):
                        Pni[j, lane] = Yi[j, lane] + Bc[b, lane]
                else:
                    for lane in range(nl):
                        Pni[j, lane] = Yi[j, lane]
                p, stop = psi_ptr[j], psi_ptr[j + 1]
                while p + 2 < stop:
                    k1, k2, k3 = psi_idx[p], psi_idx[p + 1], psi_idx[p + 2]
                    for lane in range(nl):
                        Pni[j, lane] += (Yi[k1, lane] * Psc[p, lane] + Yi[k2, lane] * Psc[p + 1, lane]
                                         + Yi[k3, lane] * Psc[p + 2, lane])  # fmt: skip
                    p += 3
                while p < stop:
                    k1 = psi_idx[p]
                    for lane in range(nl):
                        Pni[j, lane] += Yi[k1, lane] * Psc[p, lane]
                    p += 1
            for j in range(i + 1):
                for lane in range(nl):
                    total[lane] += Pni[j, lane]
        if any_x:
            for i in range(n):
                for lane in range(nl):
                    xc[i, lane] = x[min(r0 + lane, n_runs - 1), i]
            for i in range(n):
                for lane in range(nl):
                    dx[i, lane] = 0.0
                for p in range(psi_ptr[i], psi_ptr[i + 1]):
                    k = psi_idx[p]
                    for lane in range(nl):
                        dx[i, lane] += Psc[p, lane] * xc[k, lane]
            for lane in range(nl):
                dx_total[lane] = 0.0
            for i in range(n):
                for lane in range(nl):
                    dx_total[lane] += dx[i, lane]
        # Screen lane-wise, then write back.
        n_bad = 0
        for lane in range(nl):
            ok[lane] = live[lane] and np.isfinite(total[lane])
            if x_nonzero[lane]:  # x is zero after every reset: Φx = x, nothing to add
                ok[lane] = ok[lane] and np.isfinite(dx_total[lane])
        for i in range(n):
            for lane in range(nl):
                v_old, v_new = var_old[i, lane], Pn[i, i, lane]
                scale = abs(v_old) + abs(v_new - v_old)
                if not v_new >= -neg_var_tol * scale:  # written so that NaN counts as lost
                    ok[lane] = False
        for lane in range(nl):
            if live[lane] and not ok[lane]:
                diverged[r0 + lane] = True
            n_bad += not ok[lane]
        # Write back as selects over the lanes (vectorised); a lane not ok gets its old P̃ entries back.
        for i in range(n):
            Pni = Pn[i]
            for j in range(i + 1):
                for lane in range(nl):
                    v = Pni[j, lane]
                    Pg[i, j, lane] = v if ok[lane] else Pg[i, j, lane]
                    Pg[j, i, lane] = v if ok[lane] else Pg[j, i, lane]
        if n_bad:
            for e in range(n_qt):
                i, j = qt_ij[0, e], qt_ij[1, e]
                for lane in range(nl):
                    Pg[i, j, lane] = Pg[i, j, lane] if ok[lane] else kept[e, lane]
        if any_x:
            for lane in range(nl):
                if ok[lane] and x_nonzero[lane]:
                    r = r0 + lane
                    for i in range(n):
                        x[r, i] += dx[i, lane]


@njit(**_JIT)
def update(x, P_g, diverged, valid, z_g, H_g, h_idx, R_g, M_g, g_idx, hg_h, hg_g, gate, neg_var_tol,
           nu_out, S_out, nis_out, applied, gated, ws_s, ws_c):  # fmt: skip
    """The correlated-noise update of every valid, not diverged run, in place (the numpy path's formulas).

    x (N, n) · P_g (n_groups, n, n, lanes), as in :func:`predict` · diverged (N,) bool (set for runs whose
    S is not PD or whose result would be non-finite or lose a variance; they keep ``x, P``) · valid (N,) bool ·
    packed in the group layout by :func:`pack_result`: z_g (n_groups, m, lanes) · H_g (n_groups, m, nh, lanes): H on
    the state indices ``h_idx (nh,)`` · R_g (n_groups, m, m, lanes) · M_g (n_groups, ng, m, lanes): M on
    ``g_idx (ng,)`` · ``hg_h, hg_g``: positions of the indices in both, within h and within g ·
    gate: NIS threshold (inf: none). Outputs: ν (N, m), S (N, m, m), NIS (N,) of
    applied runs (NaN elsewhere), applied (N,), gated (N,).

    ``C = PHᵀ + M``, ``S = HPHᵀ + HM + MᵀHᵀ + R`` (symmetrised), ``S = LLᵀ``, ``W = L⁻¹Cᵀ``: ``x += Wᵀ(L⁻¹ν)``,
    ``P −= WᵀW`` (its lower triangle, mirrored: P stays exactly symmetric if it was), NIS = ``|L⁻¹ν|²``.
    A run is gated when S is PD and its NIS exceeds the gate; a NaN NIS is not gated (it fails the screen).

    Working set: two scratch arrays only, ``ws_s (m, m, lanes)`` (S's lower triangle, then L in place) and
    ``ws_c (n, m, lanes)`` (C, then Wᵀ in place: row j of Wᵀ needs only C's row j and Wᵀ's earlier columns).
    HM is added into S as it is formed, and ``WᵀW`` is never stored: its diagonal decides which lanes are applied,
    then one pass over P's lower triangle forms each entry and writes ``P − WᵀW`` under the lane select. Sums of
    products take three terms per pass, the first pass assigning (no zeroing passes).
    """
    n_runs, n = x.shape
    m = z_g.shape[1]
    nh, ng, nhg = h_idx.size, g_idx.size, hg_h.size
    nl = ws_c.shape[2]
    if P_g.shape[3] != nl or P_g.shape[0] * nl < n_runs:
        raise ValueError("P_g and the scratch arrays disagree on the group size")
    S, C = ws_s, ws_c  # S: then L (lower triangle, in place) · C: then Wᵀ (in place)
    xc, dx, x_diag = np.empty((n, nl)), np.empty((n, nl)), np.empty((n, nl))
    nu, w_nu, inv_diag = np.empty((m, nl)), np.empty((m, nl)), np.empty((m, nl))
    live, pd = np.empty(nl, np.bool_), np.empty(nl, np.bool_)
    ok, gate_lane = np.empty(nl, np.bool_), np.empty(nl, np.bool_)
    nis, dx_total, d, acc = np.empty(nl), np.empty(nl), np.empty(nl), np.empty(nl)
    gating = gate < np.inf
    for r0 in range(0, n_runs, nl):
        Pc, Hc, Mc, Rc, zc = P_g[r0 // nl], H_g[r0 // nl], M_g[r0 // nl], R_g[r0 // nl], z_g[r0 // nl]
        n_live = 0
        for lane in range(nl):
            r = r0 + lane
            live[lane] = r < n_runs and valid[r] and not diverged[r]
            n_live += live[lane]
        if n_live == 0:
            for r in range(r0, min(r0 + nl, n_runs)):
                applied[r] = gated[r] = False
                nis_out[r] = np.nan
                nu_out[r, :] = np.nan
                S_out[r, :, :] = np.nan
            continue
        # Every lane is computed (lanes never mix; a lane's S that is not PD takes unit pivots, below): dead lanes
        # (invalid or frozen runs, the pad of a short last group, which repeats the last run) are not written back.
        any_x = False
        for lane in range(nl):
            r = min(r0 + lane, n_runs - 1)
            for i in range(n):
                xc[i, lane] = x[r, i]
                any_x = any_x or x[r, i] != 0.0
        # C = P[:, h] Hᵀ; S = H C[h, :] + HM + (HM)ᵀ + R (HPHᵀ before M joins C), symmetrised; ν = z − H x[h].
        # (The numpy path forms HPHᵀ in full; P is symmetric, so the two agree to rounding.)
        for i in range(n):
            for s in range(m):
                k = 0
                if nh >= 3:
                    h1, h2, h3 = h_idx[0], h_idx[1], h_idx[2]
                    for lane in range(nl):
                        C[i, s, lane] = (Pc[i, h1, lane] * Hc[s, 0, lane] + Pc[i, h2, lane] * Hc[s, 1, lane]
                                         + Pc[i, h3, lane] * Hc[s, 2, lane])  # fmt: skip
                    k = 3
                else:
                    for lane in range(nl):
                        C[i, s, lane] = 0.0
                while k + 2 < nh:
                    h1, h2, h3 = h_idx[k], h_idx[k + 1], h_idx[k + 2]
                    for lane in range(nl):
                        C[i, s, lane] += (Pc[i, h1, lane] * Hc[s, k, lane] + Pc[i, h2, lane] * Hc[s, k + 1, lane]
                                          + Pc[i, h3, lane] * Hc[s, k + 2, lane])  # fmt: skip
                    k += 3
                while k < nh:
                    for lane in range(nl):
                        C[i, s, lane] += Pc[i, h_idx[k], lane] * Hc[s, k, lane]
                    k += 1
        for s in range(m):
            for t in range(s + 1):  # S is symmetric: its lower triangle
                k = 0
                if nh >= 3:
                    h1, h2, h3 = h_idx[0], h_idx[1], h_idx[2]
                    for lane in range(nl):
                        S[s, t, lane] = (Hc[s, 0, lane] * C[h1, t, lane] + Hc[s, 1, lane] * C[h2, t, lane]
                                         + Hc[s, 2, lane] * C[h3, t, lane])  # fmt: skip
                    k = 3
                else:
                    for lane in range(nl):
                        S[s, t, lane] = 0.0
                while k + 2 < nh:
                    h1, h2, h3 = h_idx[k], h_idx[k + 1], h_idx[k + 2]
                    for lane in range(nl):
                        S[s, t, lane] += (Hc[s, k, lane] * C[h1, t, lane] + Hc[s, k + 1, lane] * C[h2, t, lane]
                                          + Hc[s, k + 2, lane] * C[h3, t, lane])  # fmt: skip
                    k += 3
                while k < nh:
                    for lane in range(nl):
                        S[s, t, lane] += Hc[s, k, lane] * C[h_idx[k], t, lane]
                    k += 1
                q = 0  # + (HM)_st + (HM)_ts, HM = H[:, hg] M[hg, :]
                while q + 2 < nhg:
                    a1, a2, a3, b1, b2, b3 = hg_h[q], hg_h[q + 1], hg_h[q + 2], hg_g[q], hg_g[q + 1], hg_g[q + 2]
                    for lane in range(nl):
                        S[s, t, lane] += ((Hc[s, a1, lane] * Mc[b1, t, lane] + Hc[s, a2, lane] * Mc[b2, t, lane]
                                           + Hc[s, a3, lane] * Mc[b3, t, lane])
                                          + (Hc[t, a1, lane] * Mc[b1, s, lane] + Hc[t, a2, lane] * Mc[b2, s, lane]
                                             + Hc[t, a3, lane] * Mc[b3, s, lane]))  # fmt: skip
                    q += 3
                while q < nhg:
                    a1, b1 = hg_h[q], hg_g[q]
                    for lane in range(nl):
                        S[s, t, lane] += Hc[s, a1, lane] * Mc[b1, t, lane] + Hc[t, a1, lane] * Mc[b1, s, lane]
                    q += 1
                for lane in range(nl):  # S = ½ (S₀ + S₀ᵀ), S₀ = HPHᵀ + HM + (HM)ᵀ + R
                    a = S[s, t, lane]
                    S[s, t, lane] = ((a + Rc[s, t, lane]) + (a + Rc[t, s, lane])) * 0.5
        for k in range(ng):
            gk = g_idx[k]
            for t in range(m):
                for lane in range(nl):
                    C[gk, t, lane] += Mc[k, t, lane]
        for s in range(m):
            if any_x:  # x is zero after every reset: ν = z
                for lane in range(nl):
                    nu[s, lane] = 0.0
                for k in range(nh):
                    hk = h_idx[k]
                    for lane in range(nl):
                        nu[s, lane] += Hc[s, k, lane] * xc[hk, lane]
                for lane in range(nl):
                    nu[s, lane] = zc[s, lane] - nu[s, lane]
            else:
                for lane in range(nl):
                    nu[s, lane] = zc[s, lane]
        n_full = min(nl, n_runs - r0)  # lanes that are runs (not pad)
        for s in range(m):  # S out now (L overwrites it); lanes innermost (strided stores): ~3x faster than runs
            for t in range(s + 1):  # outermost, as in _pack_grouped
                for lane in range(n_full):
                    S_out[r0 + lane, s, t] = S[s, t, lane]
                    S_out[r0 + lane, t, s] = S[s, t, lane]
        # Cholesky S = LLᵀ in place, lane-wise: a pivot that is not > 0 (NaN included) means S is not PD; the lane
        # goes on with a unit pivot (finite, discarded) so that the others stay vectorised.
        for lane in range(nl):
            pd[lane] = live[lane]
        for j in range(m):
            for lane in range(nl):
                d[lane] = S[j, j, lane]
            for k in range(j):
                for lane in range(nl):
                    d[lane] -= S[j, k, lane] * S[j, k, lane]
            for lane in range(nl):
                if not d[lane] > 0.0:
                    pd[lane] = False
                    d[lane] = 1.0
                S[j, j, lane] = np.sqrt(d[lane])
                inv_diag[j, lane] = 1.0 / S[j, j, lane]
            for i in range(j + 1, m):
                for lane in range(nl):
                    d[lane] = S[i, j, lane]
                for k in range(j):
                    for lane in range(nl):
                        d[lane] -= S[i, k, lane] * S[j, k, lane]
                for lane in range(nl):
                    S[i, j, lane] = d[lane] * inv_diag[j, lane]
        # L⁻¹ν, NIS; Wᵀ = C L⁻ᵀ by forward substitution, column s of Wᵀ over C's column s.
        for lane in range(nl):
            nis[lane] = 0.0
        for s in range(m):
            for lane in range(nl):
                w_nu[s, lane] = nu[s, lane]
            for t in range(s):
                for lane in range(nl):
                    w_nu[s, lane] -= S[s, t, lane] * w_nu[t, lane]
            for lane in range(nl):
                w_nu[s, lane] *= inv_diag[s, lane]
                nis[lane] += w_nu[s, lane] * w_nu[s, lane]
        for s in range(m):
            for j in range(n):
                t = 0
                while t + 2 < s:
                    for lane in range(nl):
                        C[j, s, lane] -= (S[s, t, lane] * C[j, t, lane] + S[s, t + 1, lane] * C[j, t + 1, lane]
                                          + S[s, t + 2, lane] * C[j, t + 2, lane])  # fmt: skip
                    t += 3
                while t < s:
                    for lane in range(nl):
                        C[j, s, lane] -= S[s, t, lane] * C[j, t, lane]
                    t += 1
                for lane in range(nl):
                    C[j, s, lane] *= inv_diag[s, lane]
        # Kν = Wᵀ(L⁻¹ν) and the diagonal of WᵀW (Σ_s W_sj², which holds every entry of W: a non-finite W shows
        # there), three terms per pass.
        for lane in range(nl):
            dx_total[lane] = 0.0
        for j in range(n):
            for lane in range(nl):
                dx[j, lane] = 0.0
                x_diag[j, lane] = 0.0
            s = 0
            while s + 2 < m:
                for lane in range(nl):
                    w1, w2, w3 = C[j, s, lane], C[j, s + 1, lane], C[j, s + 2, lane]
                    dx[j, lane] += w1 * w_nu[s, lane] + w2 * w_nu[s + 1, lane] + w3 * w_nu[s + 2, lane]
                    x_diag[j, lane] += w1 * w1 + w2 * w2 + w3 * w3
                s += 3
            while s < m:
                for lane in range(nl):
                    w1 = C[j, s, lane]
                    dx[j, lane] += w1 * w_nu[s, lane]
                    x_diag[j, lane] += w1 * w1
                s += 1
            for lane in range(nl):
                dx_total[lane] += dx[j, lane]
        # Decide lane-wise, then write back. Not applied: NaN statistics, x and P untouched.
        for lane in range(nl):
            ok[lane] = pd[lane] and np.isfinite(dx_total[lane])
            gate_lane[lane] = pd[lane] and gating and nis[lane] > gate
        for i in range(n):
            for lane in range(nl):
                var_old = Pc[i, i, lane]
                var_new = var_old - x_diag[i, lane]
                scale = abs(var_old) + abs(var_new - var_old)
                if not var_new >= -neg_var_tol * scale:
                    ok[lane] = False
        n_ok = 0
        for lane in range(nl):
            ok[lane] = ok[lane] and not gate_lane[lane]
            n_ok += ok[lane]
            if r0 + lane < n_runs:
                r = r0 + lane
                applied[r] = ok[lane]
                gated[r] = live[lane] and gate_lane[lane]
                if live[lane] and not ok[lane] and not gate_lane[lane]:
                    diverged[r] = True  # S not PD, or a non-finite or variance-losing result
                nis_out[r] = nis[lane] if ok[lane] else np.nan
        # P −= WᵀW, entry by entry of the lower triangle (mirrored), as selects over the lanes (vectorised; a lane
        # not applied keeps its P bit for bit).
        if n_ok:
            for i in range(n):
                for j in range(i):
                    s = 0
                    if m >= 3:
                        for lane in range(nl):
                            acc[lane] = (C[i, 0, lane] * C[j, 0, lane] + C[i, 1, lane] * C[j, 1, lane]
                                         + C[i, 2, lane] * C[j, 2, lane])  # fmt: skip
                        s = 3
                    else:
                        for lane in range(nl):
                            acc[lane] = 0.0
                    while s + 2 < m:
                        for lane in range(nl):
                            acc[lane] += (C[i, s, lane] * C[j, s, lane] + C[i, s + 1, lane] * C[j, s + 1, lane]
                                          + C[i, s + 2, lane] * C[j, s + 2, lane])  # fmt: skip
                        s += 3
                    while s < m:
                        for lane in range(nl):
                            acc[lane] += C[i, s, lane] * C[j, s, lane]
                        s += 1
                    for lane in range(nl):
                        v = acc[lane]
                        Pc[i, j, lane] = Pc[i, j, lane] - v if ok[lane] else Pc[i, j, lane]
                        Pc[j, i, lane] = Pc[j, i, lane] - v if ok[lane] else Pc[j, i, lane]
                for lane in range(nl):
                    Pc[i, i, lane] = Pc[i, i, lane] - x_diag[i, lane] if ok[lane] else Pc[i, i, lane]
        for i in range(n):  # lanes innermost, as selects (a lane not applied keeps its x)
            for lane in range(n_full):
                x[r0 + lane, i] = x[r0 + lane, i] + dx[i, lane] if ok[lane] else x[r0 + lane, i]
        for s in range(m):
            for lane in range(n_full):
                nu_out[r0 + lane, s] = nu[s, lane] if ok[lane] else np.nan
        if n_ok < n_full:
            for lane in range(n_full):
                if not ok[lane]:
                    S_out[r0 + lane, :, :] = np.nan


@njit(**_JIT)
def runs_to_groups(P, P_g):
    """``P_g[g, :, :, lane] = P[g·lanes + lane]`` for ``P (N, n, n)``, ``P_g (n_groups, n, n, lanes)``; the pad lanes
    of a short last group repeat the last run (finite values, computed and never written back)."""
    n_runs, n = P.shape[0], P.shape[1]
    n_groups, nl = P_g.shape[0], P_g.shape[3]
    for g in range(n_groups):
        for lane in range(nl):
            r = min(g * nl + lane, n_runs - 1)
            for i in range(n):
                for j in range(n):
                    P_g[g, i, j, lane] = P[r, i, j]


@njit(**_JIT)
def groups_to_runs(P_g, P):
    """``P[g·lanes + lane] = P_g[g, :, :, lane]``: the inverse of :func:`runs_to_groups` (pad lanes dropped)."""
    n_runs, n = P.shape[0], P.shape[1]
    nl = P_g.shape[3]
    for r in range(n_runs):
        g, lane = r // nl, r % nl
        for i in range(n):
            for j in range(n):
                P[r, i, j] = P_g[g, i, j, lane]


@njit(cache=True, nogil=True, error_model="numpy")  # IEEE division: a zero pivot gives inf/NaN, not an exception
def nees(P, dx, ok, out):
    """``out[r] = dx[r]ᵀ P[r]⁻¹ dx[r]`` for the runs with ``ok[r]`` (the others untouched); P (N, n, n), dx (N, n).

    By Cholesky, ``P = L Lᵀ`` and ``NEES = |L⁻¹ dx|²`` (one forward solve: ~n³/6 multiply-adds, a sixth of the
    LU solve ``np.linalg.solve`` does); a P that is not positive definite (a run the periodic PD check has not yet
    flagged) takes the LU solve with partial pivoting instead, which is what the numpy path computes, so that run's
    NEES is the same number to rounding (possibly negative), never a failed Cholesky's NaN; a singular P gives NaN
    or inf.
    """
    n_runs, n = dx.shape
    a = np.empty((n, n))
    y = np.empty(n)
    for r in range(n_runs):
        if not ok[r]:
            continue
        pd = True
        for j in range(n):  # L, column by column, in a's lower triangle
            d = P[r, j, j]
            for k in range(j):
                d -= a[j, k] * a[j, k]
            if not d > 0.0:
                pd = False
                break
            ljj = np.sqrt(d)
            a[j, j] = ljj
            for i in range(j + 1, n):
                t = P[r, i, j]
                for k in range(j):
                    t -= a[i, k] * a[j, k]
                a[i, j] = t / ljj
        if pd:
            q = 0.0
            for i in range(n):  # y = L⁻¹ dx
                t = dx[r, i]
                for k in range(i):
                    t -= a[i, k] * y[k]
                y[i] = t / a[i, i]
                q += y[i] * y[i]
            out[r] = q
            continue
        for i in range(n):  # LU with partial pivoting of P, dx carried along
            y[i] = dx[r, i]
            for j in range(n):
                a[i, j] = P[r, i, j]
        for k in range(n):
            p = k
            for i in range(k + 1, n):
                if abs(a[i, k]) > abs(a[p, k]):
                    p = i
            if p != k:
                for j in range(n):
                    a[k, j], a[p, j] = a[p, j], a[k, j]
                y[k], y[p] = y[p], y[k]
            for i in range(k + 1, n):
                f = a[i, k] / a[k, k]
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]
                y[i] -= f * y[k]
        for i in range(n - 1, -1, -1):  # back substitution: y ← P⁻¹ dx
            t = y[i]
            for j in range(i + 1, n):
                t -= a[i, j] * y[j]
            y[i] = t / a[i, i]
        q = 0.0
        for i in range(n):
            q += dx[r, i] * y[i]
        out[r] = q


@njit(**_JIT)
def _pack_block(pack, start, n_rows, n_cols, n_runs, block, psd):
    """One block into its slot of a runs-last pack, ``pack[start + e, run] = block[run].ravel()[e]`` (an unbatched
    block: the same for every run), its shape checked first: the kernels
    do not check bounds. ``psd``: a PSD ``(s,)`` or ``(N, s)`` (``n_cols == 1``), else ``(r, c)`` or ``(N, r, c)``."""
    if block.ndim == 3:
        if psd or block.shape[0] != n_runs or block.shape[1] != n_rows or block.shape[2] != n_cols:
            raise ValueError("an error-model block has the wrong shape")
        for i in range(n_rows):
            for j in range(n_cols):
                e = start + i * n_cols + j
                for r in range(n_runs):
                    pack[e, r] = block[r, i, j]
                for r in range(n_runs, pack.shape[1]):  # the pad (of a short last group) repeats the last run
                    pack[e, r] = block[n_runs - 1, i, j]
    elif block.ndim == 2:
        if psd:
            if block.shape[0] != n_runs or block.shape[1] != n_rows:
                raise ValueError("an error-model PSD has the wrong shape")
            for i in range(n_rows):
                for r in range(n_runs):
                    pack[start + i, r] = block[r, i]
                for r in range(n_runs, pack.shape[1]):
                    pack[start + i, r] = block[n_runs - 1, i]
        else:
            if block.shape[0] != n_rows or block.shape[1] != n_cols:
                raise ValueError("an error-model block has the wrong shape")
            for i in range(n_rows):
                for j in range(n_cols):
                    e = start + i * n_cols + j
                    v = block[i, j]
                    for r in range(pack.shape[1]):
                        pack[e, r] = v
    else:
        if not psd or block.shape[0] != n_rows:
            raise ValueError("an error-model PSD has the wrong shape")
        for i in range(n_rows):
            v = block[i]
            for r in range(pack.shape[1]):
                pack[start + i, r] = v


@njit(**_JIT)
def pack_model(n_runs, f_pack, f_slots, f_blocks, g_pack, g_slots, g_blocks, psd_pack, psd_slots, psd_blocks):
    """Every F, G and PSD block of a model into its runs-last pack, in one call (the per-block calls cost ~1.5 µs
    each in Python). ``*_slots (n_blocks, 3)``: first entry, rows, columns of each block in ``*_blocks`` (tuples of
    arrays, batched or not: one compiled signature per combination)."""
    k = 0
    for block in literal_unroll(f_blocks):
        _pack_block(f_pack, f_slots[k, 0], f_slots[k, 1], f_slots[k, 2], n_runs, block, False)
        k += 1
    k = 0
    for block in literal_unroll(g_blocks):
        _pack_block(g_pack, g_slots[k, 0], g_slots[k, 1], g_slots[k, 2], n_runs, block, False)
        k += 1
    k = 0
    for block in literal_unroll(psd_blocks):
        _pack_block(psd_pack, psd_slots[k, 0], psd_slots[k, 1], 1, n_runs, block, True)
        k += 1


@njit(**_JIT)
def pack_result(z, z_g, H_g, h_slots, H_blocks, M_g, g_slots, M_blocks, R, R_g):
    """An aiding result into the update kernel's group layout (lanes last; the pad lanes of a short last group repeat
    the last run), in one call: ``z (N, m)`` → ``z_g (n_groups, m, lanes)``; the H blocks ``(N, m, size)`` (or
    unbatched ``(m, size)``) → columns ``start:start + size`` of ``H_g (n_groups, m, nh, lanes)``; the M blocks
    ``(N, size, m)`` (or ``(size, m)``) → rows of ``M_g (n_groups, ng, m, lanes)``; ``R (N, m, m)`` or ``(m, m)`` →
    ``R_g``. ``*_slots (n_blocks, 2)``: start, size. Shapes are checked: the kernel does not check bounds."""
    n_runs, m = z.shape
    n_groups, nl = z_g.shape[0], z_g.shape[2]
    if z_g.shape[1] != m or n_groups * nl < n_runs:
        raise ValueError("an aiding result's z does not fit the filter")
    for g in range(n_groups):
        n_full = min(nl, n_runs - g * nl)
        for s in range(m):
            for lane in range(n_full):
                z_g[g, s, lane] = z[g * nl + lane, s]
            for lane in range(n_full, nl):
                z_g[g, s, lane] = z[n_runs - 1, s]
    k = 0
    for block in literal_unroll(H_blocks):
        start, size = h_slots[k, 0], h_slots[k, 1]
        if block.shape[-2] != m or block.shape[-1] != size or (block.ndim == 3 and block.shape[0] != n_runs):
            raise ValueError("an aiding result's H block has the wrong shape")
        _pack_grouped(H_g, 0, start, block, n_runs)
        k += 1
    k = 0
    for block in literal_unroll(M_blocks):
        start, size = g_slots[k, 0], g_slots[k, 1]
        if block.shape[-2] != size or block.shape[-1] != m or (block.ndim == 3 and block.shape[0] != n_runs):
            raise ValueError("an aiding result's cross-covariance block has the wrong shape")
        _pack_grouped(M_g, start, 0, block, n_runs)
        k += 1
    if R.shape[-2] != m or R.shape[-1] != m or (R.ndim == 3 and R.shape[0] != n_runs):
        raise ValueError("an aiding result's R has the wrong shape")
    _pack_grouped(R_g, 0, 0, R, n_runs)


@njit(**_JIT)
def _pack_grouped(out_g, row0, col0, block, n_runs):
    """``out_g[g, row0 + i, col0 + j, lane] = block[g·lanes + lane, i, j]`` (or ``block[i, j]`` for every run of an
    unbatched block); pad lanes repeat the last run."""
    n_groups, nl = out_g.shape[0], out_g.shape[3]
    n_rows, n_cols = block.shape[-2], block.shape[-1]
    if block.ndim == 3:
        # Lanes innermost (strided reads, contiguous writes): 3x faster than runs outermost for (N, 9, 3) blocks.
        for g in range(n_groups):
            n_full = min(nl, n_runs - g * nl)
            for i in range(n_rows):
                for j in range(n_cols):
                    for lane in range(n_full):
                        out_g[g, row0 + i, col0 + j, lane] = block[g * nl + lane, i, j]
                    for lane in range(n_full, nl):
                        out_g[g, row0 + i, col0 + j, lane] = block[n_runs - 1, i, j]
    else:
        for g in range(n_groups):
            for i in range(n_rows):
                for j in range(n_cols):
                    v = block[i, j]
                    for lane in range(nl):
                        out_g[g, row0 + i, col0 + j, lane] = v
