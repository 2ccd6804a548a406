"""Compiled kernels of the EKF hot path: the ``"numba"`` backend of :class:`navbench.ekf.ErrorStateEKF`.

Layout. The kernels work through the runs in groups of ``lanes`` (chosen per N by ``navbench.ekf._lanes``) laid
out runs-last: P lives persistently as ``P_g (n_groups, n, n, lanes)`` (:func:`runs_to_groups`,
:func:`groups_to_runs` convert), the aiding result is packed into the same layout by :func:`pack_result`, and the
error-model blocks into runs-last packs by :func:`pack_model`; ``x (N, n)`` stays runs-first (small). Every scalar
operation of the filter is then one loop over the lanes that LLVM vectorises (no reduction across lanes). The lane
count must stay a run-time value: with a compile-time trip count LLVM unrolls the lane loops and, numba keeping the
SLP vectoriser off, emits scalar code (3x slower). The per-run alternative (row axpys of length n = 18 inside one
run) was ~1.5x slower: short rows leave the vector units waiting on the accumulator's round trip through memory
(``benchmarks/ekf.md``).

Sparsity. The block structure comes in as index arrays built once per structure by ``navbench.ekf``: the
element-level patterns of the matrices read (CSR rows: row ``i`` reads columns ``idx[ptr[i]:ptr[i + 1]]``) and the
entry maps of the packed F, G and PSD blocks; zero blocks cost nothing.

Arithmetic. The numpy path's formulas, so both agree to rounding (summation order differs). No fastmath: the
divergence screens rely on IEEE NaN/inf semantics, and without reassociation or contraction a lane computed in a
vector body or in a scalar remainder loop gets the same bits, so a run's result does not depend on its batch or
lane. Lanes never mix: runs that are frozen, invalid or pad a short last group (a copy of the last run) are
computed on whatever they hold and never written back; a lane whose S is not PD takes unit pivots.
"""

from __future__ import annotations

import numpy as np
from numba import literal_unroll, njit

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def _csr_matmul(out, val, ptr, idx, src, lo, hi, scale, add, lower=False):
    """``out = scale · (val src) + add`` per lane, all ``(rows, cols, lanes)``: ``val`` is read on its CSR pattern
    only and row ``k`` of ``src`` on its non-zero columns ``lo[k]:hi[k]`` only. ``lower``: the lower triangle only
    (columns ``j ≤ i``; the rest of ``out`` is left as it was).

    Whole matrices per call: passing arrays costs reference-count updates, so it is never called per row.
    """
    n_rows, n_cols, nl = out.shape
    for i in range(n_rows):
        n = i + 1 if lower else n_cols
        for j in range(n):
            for lane in range(nl):
                out[i, j, lane] = 0.0
        p, stop = ptr[i], ptr[i + 1]
        while p + 2 < stop:  # three terms per pass: a third of the accumulator loads and stores (~1.3x faster)
            k1, k2, k3 = idx[p], idx[p + 1], idx[p + 2]
            for j in range(min(lo[k1], lo[k2], lo[k3]), min(n, max(hi[k1], hi[k2], hi[k3]))):
                for lane in range(nl):
                    out[i, j, lane] += (val[i, k1, lane] * src[k1, j, lane] + val[i, k2, lane] * src[k2, j, lane]
                                        + val[i, k3, lane] * src[k3, j, lane])  # fmt: skip
            p += 3
        while p < stop:
            k = idx[p]
            for j in range(lo[k], min(n, hi[k])):
                for lane in range(nl):
                    out[i, j, lane] += val[i, k, lane] * src[k, j, lane]
            p += 1
        if add is not None:
            for j in range(n):
                for lane in range(nl):
                    out[i, j, lane] = out[i, j, lane] * scale + add[i, j, lane]
        elif scale != 1.0:
            for j in range(n):
                for lane in range(nl):
                    out[i, j, lane] *= scale


@njit(**_JIT)
def _csr_matmul_nt_lower(out, val, ptr, idx, src):
    """``out[i, j] = Σ_k val[i, k] src[j, k]`` (``val srcᵀ``) on the lower triangle ``j ≤ i``, per lane, ``val``
    read on its CSR pattern; three terms per pass as in :func:`_csr_matmul`."""
    n_rows, nl = out.shape[0], out.shape[2]
    for i in range(n_rows):
        for j in range(i + 1):
            for lane in range(nl):
                out[i, j, lane] = 0.0
        p, stop = ptr[i], ptr[i + 1]
        while p + 2 < stop:
            k1, k2, k3 = idx[p], idx[p + 1], idx[p + 2]
            for j in range(i + 1):
                for lane in range(nl):
                    out[i, j, lane] += (val[i, k1, lane] * src[j, k1, lane] + val[i, k2, lane] * src[j, k2, lane]
                                        + val[i, k3, lane] * src[j, k3, lane])  # fmt: skip
            p += 3
        while p < stop:
            k = idx[p]
            for j in range(i + 1):
                for lane in range(nl):
                    out[i, j, lane] += val[i, k, lane] * src[j, k, lane]
            p += 1


@njit(**_JIT)
def predict(x, P_g, diverged, f_pack, f_row, f_col, f_src, g_pack, g_row, g_col, g_src, psd_pack,
            a_ptr, a_idx, psi_ptr, psi_idx, gh_ptr, gh_idx, spans, dt, neg_var_tol, ws_nn, ws_gh, ws_ght):  # fmt: skip
    """``x ← Φx``, ``P ← ΦPΦᵀ + Qd`` in place for every run not ``diverged`` (the numpy path's series).

    x (N, n) · P_g (n_groups, n, n, lanes): P of run ``g·lanes + lane`` at ``P_g[g, :, :, lane]`` (the filter's
    persistent runs-last layout, :func:`runs_to_groups`) · diverged (N,) bool, set for runs whose result would be
    non-finite or lose a variance (those keep their ``x, P``). F enters packed runs-last, ``f_pack (nF, N_pad)``
    with ``N_pad ≥ N`` a multiple of the group size (zero padding): ``A[f_row[p], f_col[p]] = f_pack[f_src[p], run]
    · dt``; G and the PSDs likewise:
    ``Gh[g_row[p], g_col[p]] = g_pack[g_src[p], run] · sqrt(psd_pack[g_col[p], run] · dt/3)``.
    Patterns (CSR): A's, Ψ's (A's with the fill-in of A², A³) and Gh's; ``spans (5, 2, n)``: the non-zero column
    range ``[lo, hi)`` of every row of A, T, Ghᵀ, Qt and a dense matrix (in that order). Scratch, reused from call
    to call (A's, Gh's entries off the pattern must be zero; the group size is ``lanes``): ``ws_nn (7, n, n, lanes)``,
    ``ws_gh (n, n_noise, lanes)``, ``ws_ght (n_noise, n, lanes)``. With ``Qt = Gh Ghᵀ = Qc dt/3``,
    ``P̃ = P + Qt``, ``U = ΨP̃``, ``E = ½P̃ + Qt + U + ½ A Qt``::

        P ← E + Eᵀ + Ψ Uᵀ    (ΨUᵀ = ΨP̃Ψᵀ: its lower triangle only, mirrored, so P is exactly symmetric).
    """
    n_runs, n = x.shape
    n_noise = psd_pack.shape[0]
    nl = ws_nn.shape[3]
    if P_g.shape[3] != nl or P_g.shape[0] * nl < n_runs:
        raise ValueError("P_g and the scratch arrays disagree on the group size")
    A, T, Psi, Qt, Pt, U, AQ = ws_nn[0], ws_nn[1], ws_nn[2], ws_nn[3], ws_nn[4], ws_nn[5], ws_nn[6]
    P_new = T  # T is dead once Ψ is formed: it takes Ψ P̃ Ψᵀ, then (in place, entry by entry) the new P
    Gh, GhT = ws_gh, ws_ght
    amp = np.empty((n_noise, nl))
    xc, dx = np.empty((n, nl)), np.empty((n, nl))
    live, x_nonzero, ok = np.empty(nl, np.bool_), np.empty(nl, np.bool_), np.empty(nl, np.bool_)
    src = np.empty(nl, np.intp)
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
        # Gather x runs-last (P is already so). Every lane is computed (lanes never mix): dead lanes (frozen runs,
        # and the pad of a short last group: the last run's x and whatever P it was last copied in with) are simply
        # not written back.
        for lane in range(nl):
            src[lane] = min(r0 + lane, n_runs - 1)
            x_nonzero[lane] = False
            for i in range(n):
                if x[src[lane], i] != 0.0:
                    x_nonzero[lane] = True
        for p in range(f_src.size):  # the packs are runs-last too: contiguous loads and stores
            q = f_src[p]
            for lane in range(nl):
                A[f_row[p], f_col[p], lane] = f_pack[q, r0 + lane] * dt
        for w in range(n_noise):
            for lane in range(nl):
                amp[w, lane] = np.sqrt(psd_pack[w, r0 + lane] * third)
        for p in range(g_src.size):
            q, row, col = g_src[p], g_row[p], g_col[p]
            for lane in range(nl):
                v = g_pack[q, r0 + lane] * amp[col, lane]
                Gh[row, col, lane] = v
                GhT[col, row, lane] = v
        for i in range(n):
            for lane in range(nl):
                xc[i, lane] = x[src[lane], i]
        # T = A + A²/3, Ψ = A + ½ A T  (= A + A²/2 + A³/6); Qt = Gh Ghᵀ; P̃ = P + Qt.
        _csr_matmul(T, A, a_ptr, a_idx, A, spans[0, 0], spans[0, 1], 1.0 / 3.0, A)
        _csr_matmul(Psi, A, a_ptr, a_idx, T, spans[1, 0], spans[1, 1], 0.5, A)
        _csr_matmul(Qt, Gh, gh_ptr, gh_idx, GhT, spans[2, 0], spans[2, 1], 1.0, None)
        for i in range(n):
            for j in range(n):
                for lane in range(nl):
                    Pt[i, j, lane] = Pg[i, j, lane] + Qt[i, j, lane]
        _csr_matmul(U, Psi, psi_ptr, psi_idx, Pt, spans[4, 0], spans[4, 1], 1.0, None)  # Ψ P̃
        _csr_matmul(AQ, A, a_ptr, a_idx, Qt, spans[3, 0], spans[3, 1], 1.0, None)  # A Qt
        # Ψ P̃ Ψᵀ = Ψ Uᵀ: its lower triangle, read off U directly (no transposed copy); mirrored on write-back.
        _csr_matmul_nt_lower(P_new, Psi, psi_ptr, psi_idx, U)
        for lane in range(nl):
            total[lane] = 0.0
        for i in range(n):
            for j in range(i + 1):
                for lane in range(nl):  # E_ij, E_ji formed on the fly (not stored: one pass less)
                    e_ij = 0.5 * Pt[i, j, lane] + Qt[i, j, lane] + U[i, j, lane] + 0.5 * AQ[i, j, lane]
                    e_ji = 0.5 * Pt[j, i, lane] + Qt[j, i, lane] + U[j, i, lane] + 0.5 * AQ[j, i, lane]
                    P_new[i, j, lane] = e_ij + e_ji + P_new[i, j, lane]
                    total[lane] += P_new[i, j, lane]
        for i in range(n):
            for lane in range(nl):
                dx[i, lane] = 0.0
            for p in range(psi_ptr[i], psi_ptr[i + 1]):
                k = psi_idx[p]
                for lane in range(nl):
                    dx[i, lane] += Psi[i, k, lane] * xc[k, lane]
        for lane in range(nl):
            dx_total[lane] = 0.0
        for i in range(n):
            for lane in range(nl):
                dx_total[lane] += dx[i, lane]
        # Screen lane-wise, then write back.
        for lane in range(nl):
            ok[lane] = live[lane] and np.isfinite(total[lane])
            if x_nonzero[lane]:  # x is zero after every reset: Φx = x, nothing to add
                ok[lane] = ok[lane] and np.isfinite(dx_total[lane])
        for i in range(n):
            for lane in range(nl):
                var_old, var_new = Pg[i, i, lane], P_new[i, i, lane]
                scale = abs(var_old) + abs(var_new - var_old)
                if not var_new >= -neg_var_tol * scale:  # written so that NaN counts as lost
                    ok[lane] = False
        for lane in range(nl):
            if live[lane] and not ok[lane]:
                diverged[r0 + lane] = True
        # Write back as selects over the lanes (vectorised; a lane not ok keeps its P bit for bit).
        for i in range(n):
            for j in range(i + 1):
                for lane in range(nl):
                    v = P_new[i, j, lane]
                    Pg[i, j, lane] = v if ok[lane] else Pg[i, j, lane]
                    Pg[j, i, lane] = v if ok[lane] else Pg[j, i, lane]
        for lane in range(nl):
            if ok[lane] and x_nonzero[lane]:
                r = r0 + lane
                for i in range(n):
                    x[r, i] += dx[i, lane]


@njit(**_JIT)
def update(x, P_g, diverged, valid, z_g, H_g, h_idx, R_g, M_g, g_idx, hg_h, hg_g, gate, neg_var_tol,
           nu_out, S_out, nis_out, applied, gated, ws_nn, ws_mm, ws_c, ws_w):  # fmt: skip
    """The correlated-noise update of every valid, not diverged run, in place (the numpy path's formulas).

    x (N, n) · P_g (n_groups, n, n, lanes), as in :func:`predict` · diverged (N,) bool (set for runs whose
    S is not PD or whose result would be non-finite or lose a variance; they keep ``x, P``) · valid (N,) bool ·
    packed in the group layout by :func:`pack_result`: z_g (n_groups, m, lanes) · H_g (n_groups, m, nh, lanes): H on
    the state indices ``h_idx (nh,)`` · R_g (n_groups, m, m, lanes), overwritten (scratch) · M_g (n_groups, ng, m,
    lanes): M on ``g_idx (ng,)`` · ``hg_h, hg_g``: positions of the indices in both, within h and within g ·
    gate: NIS threshold (inf: none). Outputs: ν (N, m), S (N, m, m), NIS (N,) of
    applied runs (NaN elsewhere), applied (N,), gated (N,).

    ``C = PHᵀ + M``, ``S = HPHᵀ + HM + MᵀHᵀ + R`` (symmetrised), ``S = LLᵀ``, ``W = L⁻¹Cᵀ``: ``x += Wᵀ(L⁻¹ν)``,
    ``P −= WᵀW`` (its lower triangle, mirrored: P stays exactly symmetric if it was), NIS = ``|L⁻¹ν|²``.
    A run is gated when S is PD and its NIS exceeds the gate; a NaN NIS is not gated (it fails the screen).
    Scratch (group size ``lanes``): ws_nn (1, n, n, lanes) · ws_mm (3, m, m, lanes) · ws_c (n, m, lanes) ·
    ws_w (m, n, lanes).
    """
    n_runs, n = x.shape
    m = z_g.shape[1]
    nh, ng, nhg = h_idx.size, g_idx.size, hg_h.size
    nl = ws_nn.shape[3]
    if P_g.shape[3] != nl or P_g.shape[0] * nl < n_runs:
        raise ValueError("P_g and the scratch arrays disagree on the group size")
    X = ws_nn[0]
    S, HM, Lc = ws_mm[0], ws_mm[1], ws_mm[2]
    C, W = ws_c, ws_w
    xc, dx = np.empty((n, nl)), np.empty((n, nl))
    nu, w_nu, inv_diag = np.empty((m, nl)), np.empty((m, nl)), np.empty((m, nl))
    live, pd = np.empty(nl, np.bool_), np.empty(nl, np.bool_)
    ok, gate_lane = np.empty(nl, np.bool_), np.empty(nl, np.bool_)
    src = np.empty(nl, np.intp)
    nis, dx_total, d = np.empty(nl), np.empty(nl), np.empty(nl)
    gating = gate < np.inf
    for r0 in range(0, n_runs, nl):
        Pc, Hc, Mc, S0, zc = P_g[r0 // nl], H_g[r0 // nl], M_g[r0 // nl], R_g[r0 // nl], z_g[r0 // nl]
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
        for lane in range(nl):
            src[lane] = min(r0 + lane, n_runs - 1)
        for i in range(n):
            for lane in range(nl):
                xc[i, lane] = x[src[lane], i]
        # C = P[:, h] Hᵀ; S = H C[h, :] + HM + (HM)ᵀ + R (HPHᵀ before M joins C), symmetrised; ν = z − H x[h].
        # (The numpy path forms HPHᵀ in full; P is symmetric, so the two agree to rounding.)
        for i in range(n):
            for s in range(m):
                for lane in range(nl):
                    C[i, s, lane] = 0.0
                k = 0
                while k + 2 < nh:  # three terms per pass, as in _csr_matmul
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
            for t in range(s + 1):  # HPHᵀ is symmetric: its lower triangle, mirrored
                for lane in range(nl):
                    S[s, t, lane] = 0.0
                k = 0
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
            for t in range(s):
                for lane in range(nl):
                    S[t, s, lane] = S[s, t, lane]
        for k in range(ng):
            gk = g_idx[k]
            for t in range(m):
                for lane in range(nl):
                    C[gk, t, lane] += Mc[k, t, lane]
        if nhg:
            for s in range(m):
                for t in range(m):
                    for lane in range(nl):
                        HM[s, t, lane] = 0.0
                    for q in range(nhg):
                        a, b = hg_h[q], hg_g[q]
                        for lane in range(nl):
                            HM[s, t, lane] += Hc[s, a, lane] * Mc[b, t, lane]
            for s in range(m):
                for t in range(m):
                    for lane in range(nl):
                        S[s, t, lane] += HM[s, t, lane] + HM[t, s, lane]
        for s in range(m):
            for t in range(m):
                for lane in range(nl):
                    S0[s, t, lane] += S[s, t, lane]  # S0 (R_g's group) held R
        for s in range(m):
            for t in range(m):
                for lane in range(nl):
                    S[s, t, lane] = (S0[s, t, lane] + S0[t, s, lane]) * 0.5
        for s in range(m):
            for lane in range(nl):
                nu[s, lane] = 0.0
            for k in range(nh):
                hk = h_idx[k]
                for lane in range(nl):
                    nu[s, lane] += Hc[s, k, lane] * xc[hk, lane]
            for lane in range(nl):
                nu[s, lane] = zc[s, lane] - nu[s, lane]
        # Cholesky S = LLᵀ, lane-wise: a pivot that is not > 0 (NaN included) means S is not PD; the lane goes on
        # with a unit pivot (finite, discarded) so that the others stay vectorised.
        for lane in range(nl):
            pd[lane] = live[lane]
        for j in range(m):
            for lane in range(nl):
                d[lane] = S[j, j, lane]
            for k in range(j):
                for lane in range(nl):
                    d[lane] -= Lc[j, k, lane] * Lc[j, k, lane]
            for lane in range(nl):
                if not d[lane] > 0.0:
                    pd[lane] = False
                    d[lane] = 1.0
                Lc[j, j, lane] = np.sqrt(d[lane])
                inv_diag[j, lane] = 1.0 / Lc[j, j, lane]
            for i in range(j + 1, m):
                for lane in range(nl):
                    d[lane] = S[i, j, lane]
                for k in range(j):
                    for lane in range(nl):
                        d[lane] -= Lc[i, k, lane] * Lc[j, k, lane]
                for lane in range(nl):
                    Lc[i, j, lane] = d[lane] * inv_diag[j, lane]
        # L⁻¹ν, NIS; W = L⁻¹Cᵀ by forward substitution.
        for lane in range(nl):
            nis[lane] = 0.0
        for s in range(m):
            for lane in range(nl):
                w_nu[s, lane] = nu[s, lane]
            for t in range(s):
                for lane in range(nl):
                    w_nu[s, lane] -= Lc[s, t, lane] * w_nu[t, lane]
            for lane in range(nl):
                w_nu[s, lane] *= inv_diag[s, lane]
                nis[lane] += w_nu[s, lane] * w_nu[s, lane]
        for s in range(m):
            for j in range(n):
                for lane in range(nl):
                    W[s, j, lane] = C[j, s, lane]
            for t in range(s):
                for j in range(n):
                    for lane in range(nl):
                        W[s, j, lane] -= Lc[s, t, lane] * W[t, j, lane]
            for j in range(n):
                for lane in range(nl):
                    W[s, j, lane] *= inv_diag[s, lane]
        # X = WᵀW (lower triangle), Kν = Wᵀ(L⁻¹ν).
        for i in range(n):
            for j in range(i + 1):
                for lane in range(nl):
                    X[i, j, lane] = 0.0
                s = 0
                while s + 2 < m:
                    for lane in range(nl):
                        X[i, j, lane] += (W[s, i, lane] * W[s, j, lane] + W[s + 1, i, lane] * W[s + 1, j, lane]
                                          + W[s + 2, i, lane] * W[s + 2, j, lane])  # fmt: skip
                    s += 3
                while s < m:
                    for lane in range(nl):
                        X[i, j, lane] += W[s, i, lane] * W[s, j, lane]
                    s += 1
        for lane in range(nl):
            dx_total[lane] = 0.0
        for j in range(n):
            for lane in range(nl):
                dx[j, lane] = 0.0
            for s in range(m):
                for lane in range(nl):
                    dx[j, lane] += W[s, j, lane] * w_nu[s, lane]
            for lane in range(nl):
                dx_total[lane] += dx[j, lane]
        # Decide lane-wise, then write back. Not applied: NaN statistics, x and P untouched.
        for lane in range(nl):
            ok[lane] = pd[lane] and np.isfinite(dx_total[lane])
            gate_lane[lane] = pd[lane] and gating and nis[lane] > gate
        for i in range(n):
            # X_ii = Σ_s W_si² holds every entry of W: a non-finite W shows on X's diagonal.
            for lane in range(nl):
                var_old = Pc[i, i, lane]
                var_new = var_old - X[i, i, lane]
                scale = abs(var_old) + abs(var_new - var_old)
                if not var_new >= -neg_var_tol * scale:
                    ok[lane] = False
        for lane in range(nl):
            ok[lane] = ok[lane] and not gate_lane[lane]
            if r0 + lane < n_runs:
                r = r0 + lane
                applied[r] = ok[lane]
                gated[r] = live[lane] and gate_lane[lane]
                if live[lane] and not ok[lane] and not gate_lane[lane]:
                    diverged[r] = True  # S not PD, or a non-finite or variance-losing result
                nis_out[r] = nis[lane] if ok[lane] else np.nan
        # P −= X as selects over the lanes (vectorised; a lane not applied keeps its P bit for bit).
        for i in range(n):
            for j in range(i):
                for lane in range(nl):
                    v = X[i, j, lane]
                    Pc[i, j, lane] = Pc[i, j, lane] - v if ok[lane] else Pc[i, j, lane]
                    Pc[j, i, lane] = Pc[j, i, lane] - v if ok[lane] else Pc[j, i, lane]
            for lane in range(nl):
                Pc[i, i, lane] = Pc[i, i, lane] - X[i, i, lane] if ok[lane] else Pc[i, i, lane]
        for lane in range(nl):  # runs outermost: each run's x, ν, S are contiguous
            r = r0 + lane
            if r >= n_runs:
                break
            if not ok[lane]:
                nu_out[r, :] = np.nan
                S_out[r, :, :] = np.nan
                continue
            for i in range(n):
                x[r, i] += dx[i, lane]
            for s in range(m):
                nu_out[r, s] = nu[s, lane]
                for t in range(m):
                    S_out[r, s, t] = S[s, t, lane]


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
    elif block.ndim == 2:
        if psd:
            if block.shape[0] != n_runs or block.shape[1] != n_rows:
                raise ValueError("an error-model PSD has the wrong shape")
            for i in range(n_rows):
                for r in range(n_runs):
                    pack[start + i, r] = block[r, i]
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
        for s in range(m):
            for lane in range(nl):
                z_g[g, s, lane] = z[min(g * nl + lane, n_runs - 1), s]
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
        for r in range(n_groups * nl):  # runs outermost: contiguous reads, the writes of a run hit few cache lines
            src, g, lane = min(r, n_runs - 1), r // nl, r % nl
            for i in range(n_rows):
                for j in range(n_cols):
                    out_g[g, row0 + i, col0 + j, lane] = block[src, i, j]
    else:
        for g in range(n_groups):
            for i in range(n_rows):
                for j in range(n_cols):
                    v = block[i, j]
                    for lane in range(nl):
                        out_g[g, row0 + i, col0 + j, lane] = v
