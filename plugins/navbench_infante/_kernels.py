"""Compiled kernel of the INFANTE surrogate: the ``"numba"`` backend of ``navbench_infante.model.InfanteDynamics``.

One kernel, :func:`evaluate`, does what ``InfanteDynamics._evaluate`` does with numpy: the augmented rows and the
propeller terms, the monomials, the sparse value and derivative tables of ``_SparsePolynomial``, the chain rule
through u·ε(u, n) and the propeller term, the attitude columns, the strip-theory cross-flow drag and its Jacobian,
and ``M⁻¹`` — in one pass, with no temporaries. It reads the *same* tables the numpy path builds (:func:`pack` copies
them runs-last), so the model is defined once, in ``model.py``; this module only knows the layout of the 16
augmented rows (checked by :func:`pack`).

Layout. Inputs ``(L, N, ·)`` with ``L`` leading evaluations (an input of one leading evaluation, ``(1, N, ·)``, is
broadcast over ``L`` without a copy). The runs are taken in groups of ``lanes`` runs, laid out runs-last in the
scratch arrays (``(rows, lanes)``): every operation is one loop over the lanes that LLVM vectorises, and the
coefficient tables are stored ``(entries, N)`` so that a group reads a contiguous slice of each. The lane count is
a run-time value (a compile-time trip count makes LLVM unroll the lane loops into scalar code; see
``navbench/estimation/_ekf_kernels.py``).

Arithmetic. The numpy path's formulas, operation by operation, except where numpy hands a sum to BLAS or einsum:
those are summed here left to right in the tables' entry order, so both backends agree to rounding (~1e-16 of the
summed terms' magnitudes), not bit for bit:

* τ and ∂τ/∂a: numpy sums the table entries by a 0/1 matrix product (BLAS, blocked, FMA); here ``Σ_e`` in entry
  order (sorted by dof, then monomial row, as ``_SparsePolynomial`` stores them), one multiply and one add each;
* the cross-flow local flows ``a = v + x r``, ``b = w − x q`` (numpy: a BLAS product with ``[1, ±x]``) and the
  strip sums ``Σ_s x_sᵏ (…)`` (numpy: a BLAS product with ``[1, x, x²]``): here strip by strip, in order;
* ``M⁻¹ (τ, ∂τ)``: numpy's matmul/einsum, here ``Σ_j M⁻¹_ij pre_j`` for j = 0…5 in order.

Everything else (the monomials ``((f₀ f₁) f₂) f₃``, the propeller's u·ε and its derivatives, the strip drag
``((a² c_y + b² c_z)/s)``, its gradient, the chain rule and the attitude sums over the three g_b components) is
the same sequence of IEEE operations as numpy's and gives the same bits. No fastmath (no reassociation or FMA
contraction) and no reduction across lanes: a run's result does not depend on its batch, its group or its lane.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

# The augmented rows, as model.py numbers them (pack() checks): 1, u v w, p q r, δb2 δs δd δr, uε, prop, g_b.
_ONE, _U, _P, _DB2, _UEPS, _PROP, _GX = 0, 1, 4, 7, 11, 12, 13
_N_AUG = 16
N_COLS = (1, 10, 15)  # output columns per order (0: q̇ or τ only; 1: + ∂/∂(v, ω, δλ); 2: + ∂/∂f_ctrl)
#: Largest group of runs; see :func:`lanes_for`.
MAX_LANES = 64


class PlantTables(NamedTuple):
    """The numpy path's tables of one parameter batch (N runs), built by :func:`pack`. The per-run ones are
    group-major, ``(G, …, lanes)``: runs ``g·lanes … g·lanes + lanes − 1`` at ``[g, …, :]`` (the last group padded
    with copies of the last run), so that a group's coefficients are contiguous rows."""

    mono_factors: np.ndarray  # (M, 4) intp: augmented rows of monomial m (row 16 + m), padded with ONE
    mono_degree: np.ndarray  # (M,) intp: 2, 3 or 4
    n_value_monos: int  # the first monomials are those τ needs; the rest only the derivatives
    val_row: np.ndarray  # (E,) intp: evaluation row of entry e
    val_dof: np.ndarray  # (E,) intp
    val_coef: np.ndarray  # (G, E, lanes)
    jac_row: np.ndarray  # (J,) intp: state-variable entries first, then the fins'
    jac_dof: np.ndarray  # (J,) intp
    jac_var: np.ndarray  # (J,) intp: 0-7 = u v w p q r uε prop, 8-11 = δb2 δs δd δr
    jac_coef: np.ndarray  # (G, J, lanes)
    n_state_entries: int
    dtau_dg: np.ndarray  # (G, 3, 6, lanes): ∂τ_rest/∂g_b
    speed_per_rate: np.ndarray  # (G, lanes) k
    ct1: float
    eps_den: float
    strip_powers: np.ndarray  # (3, S): x_sᵏ
    c_cross: np.ndarray  # (G, 2, lanes): ½ρ C_d h dx of the y and z strip drag
    plan_col: np.ndarray  # (P,) intp: cross-flow sums into pre[dof, col] (value entries first)
    plan_dof: np.ndarray
    plan_src: np.ndarray  # index 3 c + k of sum Σ_s x_sᵏ stack_c
    plan_sign: np.ndarray  # (P,)
    n_value_plan: int
    minv: np.ndarray  # (G, 6, 6, lanes): (M_RB + M_A)⁻¹


def pack(dyn, layout: tuple[int, ...], jacobian_columns: tuple[int, ...]) -> PlantTables:
    """The tables of an ``InfanteDynamics`` instance, copied runs-last for :func:`evaluate`. ``layout`` and
    ``jacobian_columns``: the model's augmented-row numbering and Jacobian column order, checked against the ones
    this kernel is written for (the model passes its own, so this module never imports it back)."""
    assert tuple(layout) == (_ONE, _U, _P, _DB2, _UEPS, _PROP, _GX, _N_AUG), "augmented-row layout changed"
    assert tuple(jacobian_columns) == (1, 2, 3, 4, 5, 6, 11, 12, 7, 8, 9, 10), "Jacobian column order changed"
    poly = dyn._poly
    factors, degree = [], []
    for block in (poly.value_block, poly.jac_block):
        assert block.start == _N_AUG + sum(d.size for d in degree)
        f = np.stack(block.factors, axis=-1).reshape(-1, 4)
        deg = np.full(block.size, 2)
        deg[block.tail3:] = 3
        deg[block.tail4:] = 4
        factors.append(f)
        degree.append(deg)
    factors, degree = np.concatenate(factors), np.concatenate(degree)

    def intp(x):
        return np.ascontiguousarray(x, dtype=np.intp)

    # Jacobian entries: (dof, slot) of the padded (6, W) tables, skipping the padding (an all-zero one-hot column);
    # state slots (before state_width) of every dof first, then the fins'.
    state, fins = [], []
    for dof in range(6):
        for w in range(poly.jac_rows.shape[1]):
            hot = np.flatnonzero(poly.jac_onehot[dof, :, w])
            if hot.size:
                (state if w < poly.state_width else fins).append((dof, w, int(hot[0])))
    entries = state + fins
    jdof, jslot, jvar = (np.array(x) for x in zip(*entries))
    cols, dofs, src, sign = dyn._cross_full_plan
    n_runs = dyn.n_runs
    lanes = lanes_for(n_runs)
    n_groups = -(-n_runs // lanes)
    pad = np.minimum(np.arange(n_groups * lanes), n_runs - 1)  # a short last group repeats the last run

    def groups(x):  # (…, N) -> (G, …, lanes), group-major: group g holds runs g·lanes … g·lanes + lanes − 1
        x = np.asarray(x, dtype=float)[..., pad].reshape(*x.shape[:-1], n_groups, lanes)
        return np.ascontiguousarray(np.moveaxis(x, -2, 0))

    return PlantTables(
        mono_factors=intp(factors),
        mono_degree=intp(degree),
        n_value_monos=poly.value_block.size,
        val_row=intp(poly.value_rows),
        val_dof=intp(np.argmax(poly.value_onehot, axis=0)),
        val_coef=groups(poly.value_coef[:, 0, :]),
        jac_row=intp(poly.jac_rows[jdof, jslot]),
        jac_dof=intp(jdof),
        jac_var=intp(jvar),
        jac_coef=groups(poly.jac_coef[jdof, jslot, 0, :]),
        n_state_entries=len(state),
        dtau_dg=groups(dyn._dtau_dg[:, :, 0, :]),
        speed_per_rate=groups(dyn._speed_per_rate),
        ct1=float(dyn._ct1),
        eps_den=float(dyn._eps_den),
        strip_powers=np.ascontiguousarray(dyn._strip_powers),
        c_cross=groups(dyn._c_cross[:, 0, 0, :]),
        plan_col=intp(cols),
        plan_dof=intp(dofs),
        plan_src=intp(src),
        plan_sign=np.ascontiguousarray(sign[:, 0], dtype=float),
        n_value_plan=len(dyn._cross_value_plan[0]),
        minv=groups(dyn.mass_matrix_inv.transpose(1, 2, 0)),
    )


def lanes_for(n_runs: int) -> int:
    """Group size for ``n_runs``: the multiple of 4 (one AVX2 register) up to :data:`MAX_LANES` that needs the
    fewest groups, the smallest such (least padding of the last group's loops); one or two runs alone are one
    group of their own size (not padded to four: lanes never mix, so a run's bits do not depend on it)."""
    if n_runs <= 2:
        return max(n_runs, 1)
    groups = max(1, -(-n_runs // MAX_LANES))
    per_group = -(-n_runs // groups)
    return max(4, 4 * -(-per_group // 4))


@njit(**_JIT)
def evaluate(order, apply_minv, vel, omega, mat, fctrl, t_mono_f, t_mono_deg, n_value_monos, t_val_row, t_val_dof,
             t_val_coef, t_jac_row, t_jac_dof, t_jac_var, t_jac_coef, n_state_entries, t_dtau_dg, t_k, ct1, eps_den,
             t_pow, t_c_cross, t_plan_col, t_plan_dof, t_plan_src, t_plan_sign, n_value_plan, t_minv,
             out):  # fmt: skip
    """``InfanteDynamics._evaluate`` for every run and leading evaluation, into ``out`` (L, N, 6, X).

    order 0: ``out[..., 0]`` = q̇ (``apply_minv``) or τ − C q; order 1: X = 10 columns q̇, ∂q̇/∂(v_b, ω, δλ); order 2:
    X = 15, also ∂q̇/∂f_ctrl (orders ≥ 1 always apply M⁻¹). vel, omega (Lx, N, 3), mat (Lx, N, 3, 3), fctrl (Lx, N, 5)
    with Lx = L or 1 (broadcast). ``t_*``: the :class:`PlantTables` fields, in order; the per-run ones group-major,
    ``(G, …, lanes)``.

    Every lane loop works on 1-D row views with few operands: LLVM vectorises a loop only when its run-time alias
    checks between the views stay few, and never one that indexes ``n0 + lane`` (numba's negative-index wrap makes
    that address non-affine). Inputs are gathered and outputs scattered run by run (scalar loops).
    """
    n_lead, n_runs = out.shape[0], out.shape[1]
    n_cols = out.shape[3]
    lanes = t_k.shape[1]
    n_strips = t_pow.shape[1]
    n_mono = n_value_monos if order == 0 else t_mono_f.shape[0]
    n_jac = 0 if order == 0 else (n_state_entries if order == 1 else t_jac_row.shape[0])
    n_plan = n_value_plan if order == 0 else t_plan_col.shape[0]
    n_vars = 12 if order == 2 else 8
    n_stack = 2 if order == 0 else 6

    rows = np.empty((_N_AUG + n_mono, lanes))
    pre = np.empty((6, n_cols, lanes))
    jac = np.empty((6, n_vars, lanes))
    dprop = np.empty((4, lanes))
    rmat = np.empty((6, lanes))  # rows 0 and 1 of R, for the attitude columns
    rate = np.empty(lanes)
    sums = np.empty((3 * n_stack, lanes))
    stack = np.empty((n_stack, lanes))
    strip = np.empty((6, lanes))  # a, b, 1/s, D, D_a, D_b of one strip
    res = np.empty((6, n_cols, lanes))
    u, v, w = rows[_U], rows[_U + 1], rows[_U + 2]
    q, r = rows[_P + 1], rows[_P + 2]
    ueps, prop = rows[_UEPS], rows[_PROP]
    sa, sb, inv_s, drag, ga, gb = strip[0], strip[1], strip[2], strip[3], strip[4], strip[5]

    for g in range(t_k.shape[0]):
        n0 = g * lanes
        nl = min(lanes, n_runs - n0)
        val_coef, jac_coef, dtau_dg, kk, c_y, c_z, minv = (t_val_coef[g], t_jac_coef[g], t_dtau_dg[g], t_k[g],
                                                           t_c_cross[g, 0], t_c_cross[g, 1], t_minv[g])  # fmt: skip
        for lead in range(n_lead):
            iv = lead if vel.shape[0] > 1 else 0
            iw = lead if omega.shape[0] > 1 else 0
            im = lead if mat.shape[0] > 1 else 0
            ic = lead if fctrl.shape[0] > 1 else 0
            # -- augmented rows (model._augmented_rows): gathered run by run ---------------------------------------
            for lane in range(nl):
                n = n0 + lane
                rows[_ONE, lane] = 1.0
                for c in range(3):
                    rows[_U + c, lane] = vel[iv, n, c]
                    rows[_P + c, lane] = omega[iw, n, c]
                    rows[_GX + c, lane] = mat[im, n, 2, c]  # g_b = Rᵀ e_z: the third row of R
                    rmat[c, lane] = mat[im, n, 0, c]
                    rmat[3 + c, lane] = mat[im, n, 1, c]
                rows[_DB2, lane] = fctrl[ic, n, 0] * 2.0
                for c in range(1, 4):
                    rows[_DB2 + c, lane] = fctrl[ic, n, c]
                rate[lane] = fctrl[ic, n, 4]
            # -- propeller terms u·ε(u, n), prop and their derivatives -------------------------------------------
            d0, d1, d2, d3 = dprop[0], dprop[1], dprop[2], dprop[3]
            for lane in range(nl):
                uu, k = u[lane], kk[lane]
                k_n = k * rate[lane]
                abs_kn, abs_u = abs(k_n), abs(uu)
                sgn_u = 1.0 if uu >= 0.0 else -1.0
                inner = uu * uu + ct1 * k_n * abs_kn * sgn_u
                root = np.sqrt(inner if not inner < 0.0 else 0.0)
                rt = rate[lane]
                sgn_n = 1.0 if rt > 0.0 else (-1.0 if rt < 0.0 else rt * 0.0)  # np.sign (NaN stays NaN)
                sgn_n_den = sgn_n / eps_den
                ueps[lane] = -uu + sgn_n_den * (root - abs_u)
                prop[lane] = k_n * abs_kn - uu * abs_u
                if order > 0:
                    inv_root = 1.0 / root if inner > 0.0 else 0.0
                    d0[lane] = -1.0 + sgn_n_den * (uu * inv_root - sgn_u)
                    d1[lane] = sgn_n_den * (ct1 * k * abs_kn * sgn_u) * inv_root
                    d2[lane] = -2.0 * abs_u
                    d3[lane] = 2.0 * k * abs_kn
            # -- monomials ----------------------------------------------------------------------------------------
            for m in range(n_mono):
                dst = rows[_N_AUG + m]
                x0, x1, x2, x3 = rows[t_mono_f[m, 0]], rows[t_mono_f[m, 1]], rows[t_mono_f[m, 2]], rows[t_mono_f[m, 3]]
                deg = t_mono_deg[m]
                if deg == 2:
                    for lane in range(nl):
                        dst[lane] = x0[lane] * x1[lane]
                elif deg == 3:
                    for lane in range(nl):
                        dst[lane] = x0[lane] * x1[lane] * x2[lane]
                else:
                    for lane in range(nl):
                        dst[lane] = x0[lane] * x1[lane] * x2[lane] * x3[lane]
            # -- τ and ∂τ/∂a from the sparse tables --------------------------------------------------------------
            pre[:, 0, :nl] = 0.0
            for e in range(t_val_row.shape[0]):
                acc, coef, mono = pre[t_val_dof[e], 0], val_coef[e], rows[t_val_row[e]]
                for lane in range(nl):
                    acc[lane] += coef[lane] * mono[lane]
            if order > 0:
                jac[:, :, :nl] = 0.0
                for e in range(n_jac):
                    acc, coef, mono = jac[t_jac_dof[e], t_jac_var[e]], jac_coef[e], rows[t_jac_row[e]]
                    for lane in range(nl):
                        acc[lane] += coef[lane] * mono[lane]
                # chain rule through uε and prop, attitude columns (model._evaluate)
                for d in range(6):
                    pre[d, 1:7, :nl] = jac[d, :6, :nl]
                    p1, j6, j7 = pre[d, 1], jac[d, 6], jac[d, 7]
                    for lane in range(nl):
                        p1[lane] += j6[lane] * d0[lane] + j7[lane] * d2[lane]
                    p7, t0, t1, t2, m0, m1, m2 = pre[d, 7], dtau_dg[0, d], dtau_dg[1, d], dtau_dg[2, d], rmat[3], \
                        rmat[4], rmat[5]
                    for lane in range(nl):
                        p7[lane] = t0[lane] * m0[lane] + t1[lane] * m1[lane] + t2[lane] * m2[lane]
                    p8, m0, m1, m2 = pre[d, 8], rmat[0], rmat[1], rmat[2]
                    for lane in range(nl):
                        p8[lane] = -(t0[lane] * m0[lane] + t1[lane] * m1[lane] + t2[lane] * m2[lane])
                    pre[d, 9, :nl] = 0.0
                    if order == 2:
                        pre[d, 10:14, :nl] = jac[d, 8:12, :nl]
                        p14 = pre[d, 14]
                        for lane in range(nl):
                            p14[lane] = j6[lane] * d1[lane] + j7[lane] * d3[lane]
            # -- cross-flow strips (model._crossflow) ------------------------------------------------------------
            sums[:, :nl] = 0.0
            for s in range(n_strips):
                x = t_pow[1, s]
                for lane in range(nl):
                    sa[lane] = v[lane] + x * r[lane]  # a = v + x r
                for lane in range(nl):
                    sb[lane] = w[lane] - x * q[lane]  # b = w − x q
                for lane in range(nl):
                    inv_s[lane] = 1.0 / np.sqrt(sa[lane] * sa[lane] + sb[lane] * sb[lane] + 1e-30)
                for lane in range(nl):
                    drag[lane] = (sa[lane] * sa[lane] * c_y[lane] + sb[lane] * sb[lane] * c_z[lane]) * inv_s[lane]
                st = stack[0]
                for lane in range(nl):
                    st[lane] = drag[lane] * sa[lane]
                st = stack[1]
                for lane in range(nl):
                    st[lane] = drag[lane] * sb[lane]
                if order > 0:
                    for lane in range(nl):
                        ga[lane] = (2.0 * c_y[lane] - drag[lane] * inv_s[lane]) * sa[lane] * inv_s[lane]
                    for lane in range(nl):
                        gb[lane] = (2.0 * c_z[lane] - drag[lane] * inv_s[lane]) * sb[lane] * inv_s[lane]
                    st = stack[2]
                    for lane in range(nl):
                        st[lane] = sa[lane] * ga[lane] + drag[lane]
                    st = stack[3]
                    for lane in range(nl):
                        st[lane] = sa[lane] * gb[lane]
                    st = stack[4]
                    for lane in range(nl):
                        st[lane] = sb[lane] * ga[lane]
                    st = stack[5]
                    for lane in range(nl):
                        st[lane] = sb[lane] * gb[lane] + drag[lane]
                for c in range(n_stack):
                    st = stack[c]
                    for kp in range(3):
                        acc, pk = sums[3 * c + kp], t_pow[kp, s]
                        for lane in range(nl):
                            acc[lane] += pk * st[lane]
            for p in range(n_plan):
                acc, src, sg = pre[t_plan_dof[p], t_plan_col[p]], sums[t_plan_src[p]], t_plan_sign[p]
                for lane in range(nl):
                    acc[lane] += sg * src[lane]
            # -- M⁻¹, then the scatter to the runs-first output --------------------------------------------------
            if order == 0 and not apply_minv:
                for lane in range(nl):
                    for d in range(6):
                        out[lead, n0 + lane, d, 0] = pre[d, 0, lane]
                continue
            for i in range(6):
                for col in range(n_cols):
                    acc = res[i, col]
                    a0, a1, a2, a3, a4, a5 = minv[i, 0], minv[i, 1], minv[i, 2], minv[i, 3], minv[i, 4], minv[i, 5]
                    b0, b1, b2, b3, b4, b5 = pre[0, col], pre[1, col], pre[2, col], pre[3, col], pre[4, col], \
                        pre[5, col]
                    for lane in range(nl):
                        acc[lane] = (a0[lane] * b0[lane] + a1[lane] * b1[lane] + a2[lane] * b2[lane]
                                     + a3[lane] * b3[lane] + a4[lane] * b4[lane] + a5[lane] * b5[lane])  # fmt: skip
            for lane in range(nl):
                n = n0 + lane
                for i in range(6):
                    for col in range(n_cols):
                        out[lead, n, i, col] = res[i, col, lane]


class FlatTables(NamedTuple):
    """:class:`PlantTables` in two arrays, what the kernels' entry points take (:func:`flatten`): a compiled call
    costs ~90 ns per array argument to hand over, and the 23 tables were most of the ~30 arguments of each of the
    two plant calls of a filter step. ``ints`` (intp): the sizes M, E, J, P, S, G, lanes, then ``n_value_monos``,
    ``n_state_entries``, ``n_value_plan``, then the integer tables one after the other; ``floats``: ``ct1``,
    ``eps_den``, then the float tables. ``tables``: the PlantTables they came from."""

    ints: np.ndarray
    floats: np.ndarray
    tables: PlantTables


_N_HEADER = 10  # ints[:10]: M, E, J, P, S, G, lanes, n_value_monos, n_state_entries, n_value_plan


def flatten(t: PlantTables) -> FlatTables:
    """The tables in the layout of :func:`_unflatten` (which the kernels' entry points undo without a copy)."""
    n_groups, n_entries, lanes = t.val_coef.shape
    header = [len(t.mono_degree), n_entries, len(t.jac_row), len(t.plan_col), t.strip_powers.shape[1], n_groups,
              lanes, t.n_value_monos, t.n_state_entries, t.n_value_plan]
    ints = np.concatenate([np.array(header, np.intp)] + [np.ravel(a).astype(np.intp) for a in (
        t.mono_factors, t.mono_degree, t.val_row, t.val_dof, t.jac_row, t.jac_dof, t.jac_var, t.plan_col, t.plan_dof,
        t.plan_src)])
    floats = np.concatenate([np.array([t.ct1, t.eps_den])] + [np.ravel(a).astype(float) for a in (
        t.val_coef, t.jac_coef, t.dtau_dg, t.speed_per_rate, t.strip_powers, t.c_cross, t.plan_sign, t.minv)])
    return FlatTables(ints, floats, t)


@njit(**_JIT)
def _unflatten(ints, floats):
    """:class:`PlantTables`' fields, in order, as C-contiguous views of :func:`flatten`'s two arrays."""
    n_mono, n_entries, n_jac, n_plan, n_strips, n_groups, lanes = (ints[0], ints[1], ints[2], ints[3], ints[4],
                                                                  ints[5], ints[6])  # fmt: skip
    i = _N_HEADER
    mono_factors = ints[i:i + 4 * n_mono].reshape((n_mono, 4))
    i += 4 * n_mono
    mono_degree = ints[i:i + n_mono]
    i += n_mono
    val_row, val_dof = ints[i:i + n_entries], ints[i + n_entries:i + 2 * n_entries]
    i += 2 * n_entries
    jac_row, jac_dof, jac_var = ints[i:i + n_jac], ints[i + n_jac:i + 2 * n_jac], ints[i + 2 * n_jac:i + 3 * n_jac]
    i += 3 * n_jac
    plan_col, plan_dof, plan_src = (ints[i:i + n_plan], ints[i + n_plan:i + 2 * n_plan],
                                    ints[i + 2 * n_plan:i + 3 * n_plan])  # fmt: skip
    f = 2
    val_coef = floats[f:f + n_groups * n_entries * lanes].reshape((n_groups, n_entries, lanes))
    f += n_groups * n_entries * lanes
    jac_coef = floats[f:f + n_groups * n_jac * lanes].reshape((n_groups, n_jac, lanes))
    f += n_groups * n_jac * lanes
    dtau_dg = floats[f:f + n_groups * 18 * lanes].reshape((n_groups, 3, 6, lanes))
    f += n_groups * 18 * lanes
    speed_per_rate = floats[f:f + n_groups * lanes].reshape((n_groups, lanes))
    f += n_groups * lanes
    strip_powers = floats[f:f + 3 * n_strips].reshape((3, n_strips))
    f += 3 * n_strips
    c_cross = floats[f:f + n_groups * 2 * lanes].reshape((n_groups, 2, lanes))
    f += n_groups * 2 * lanes
    plan_sign = floats[f:f + n_plan]
    f += n_plan
    minv = floats[f:f + n_groups * 36 * lanes].reshape((n_groups, 6, 6, lanes))
    return (mono_factors, mono_degree, ints[7], val_row, val_dof, val_coef, jac_row, jac_dof, jac_var, jac_coef,
            ints[8], dtau_dg, speed_per_rate, floats[0], floats[1], strip_powers, c_cross, plan_col, plan_dof,
            plan_src, plan_sign, ints[9], minv)


@njit(**_JIT)
def evaluate_flat(order, apply_minv, vel, omega, mat, fctrl, ints, floats, out):
    """:func:`evaluate` on :func:`flatten`'s tables."""
    evaluate(order, apply_minv, vel, omega, mat, fctrl, *_unflatten(ints, floats), out)


@njit(**_JIT)
def evaluate_points_flat(order, apply_minv, vel, omega, mat, fctrl, ints, floats, out):
    """:func:`evaluate_flat` for one point per run: ``vel, omega (N, 3)``, ``mat (N, 3, 3)``, ``fctrl (N, 5)``,
    ``out (N, 6, X)``, C-contiguous (one leading evaluation, as views: the reshapes cost nothing here)."""
    n = vel.shape[0]
    evaluate(order, apply_minv, vel.reshape((1, n, 3)), omega.reshape((1, n, 3)), mat.reshape((1, n, 3, 3)),
             fctrl.reshape((1, n, 5)), *_unflatten(ints, floats), out.reshape((1, n, 6, out.shape[2])))


def run(tables: FlatTables, order: int, apply_minv: bool, vel, omega, mat, fctrl, out) -> None:
    """:func:`evaluate` (inputs as it documents, float64 C-contiguous) on the flattened tables; inputs of one point
    per run, ``(N, ·)`` with ``out (N, 6, X)``, by :func:`evaluate_points_flat`."""
    if out.ndim == 3:
        evaluate_points_flat(order, apply_minv, vel, omega, mat, fctrl, tables.ints, tables.floats, out)
    else:
        evaluate_flat(order, apply_minv, vel, omega, mat, fctrl, tables.ints, tables.floats, out)


@njit(**_JIT)
def held_input_rk4(dt, omega, vel_free, vel_held, mat, fctrl, t_mono_f, t_mono_deg, n_value_monos, t_val_row,
                   t_val_dof, t_val_coef, t_jac_row, t_jac_dof, t_jac_var, t_jac_coef, n_state_entries, t_dtau_dg,
                   t_k, ct1, eps_den, t_pow, t_c_cross, t_plan_col, t_plan_dof, t_plan_src, t_plan_sign,
                   n_value_plan, t_minv, omega_out, vel_out):  # fmt: skip
    """One RK4 step of ``dt`` of ``ω̇ = f_ω(v_held, ω)`` and ``v̇_free = f_v(v_free, ω)`` (R, f_ctrl held), into
    ``omega_out, vel_out`` (N, 3): the four stages' plant evaluations (two leading evaluations each, as the numpy
    reference stacks them) and the RK4 sums in one call.

    omega, vel_free, vel_held (N, 3) · mat (1, N, 3, 3) · fctrl (1, N, 5), float64 C-contiguous. The stage inputs and
    the weighted sum are the reference's operations in its order (``ω + (½dt)·k``, ``(dt/6)·(((k₁ + 2k₂) + 2k₃) +
    k₄)``), and the plant evaluation is :func:`evaluate`'s, so the result has the bits of the reference
    ``navbench_vehicle_dynamics.aiding.VehicleDynamicsAiding._rk4`` on this backend.
    """
    n = omega.shape[0]
    vel2 = np.empty((2, n, 3))  # the stage's (v_held, v_free): the two leading evaluations
    w1 = np.empty((1, n, 3))  # the stage's ω, shared by both (broadcast, as the reference's stacked [ω, ω])
    q = np.empty((2, n, 6, 1))
    k_w = np.empty((4, n, 3))
    k_v = np.empty((4, n, 3))
    for r in range(n):
        for c in range(3):
            vel2[0, r, c] = vel_held[r, c]
            vel2[1, r, c] = vel_free[r, c]
            w1[0, r, c] = omega[r, c]
    half = 0.5 * dt
    for stage in range(4):
        if stage > 0:
            h = dt if stage == 3 else half
            for r in range(n):
                for c in range(3):
                    w1[0, r, c] = omega[r, c] + h * k_w[stage - 1, r, c]
                    vel2[1, r, c] = vel_free[r, c] + h * k_v[stage - 1, r, c]
        evaluate(0, True, vel2, w1, mat, fctrl, t_mono_f, t_mono_deg, n_value_monos, t_val_row, t_val_dof,
                 t_val_coef, t_jac_row, t_jac_dof, t_jac_var, t_jac_coef, n_state_entries, t_dtau_dg, t_k, ct1,
                 eps_den, t_pow, t_c_cross, t_plan_col, t_plan_dof, t_plan_src, t_plan_sign, n_value_plan, t_minv,
                 q)  # fmt: skip
        for r in range(n):
            for c in range(3):
                k_w[stage, r, c] = q[0, r, 3 + c, 0]  # f_ω at (v_held, ω)
                k_v[stage, r, c] = q[1, r, c, 0]  # f_v at (v_free, ω)
    sixth = dt / 6
    for r in range(n):
        for c in range(3):
            omega_out[r, c] = omega[r, c] + sixth * (k_w[0, r, c] + 2 * k_w[1, r, c] + 2 * k_w[2, r, c]
                                                     + k_w[3, r, c])  # fmt: skip
            vel_out[r, c] = vel_free[r, c] + sixth * (k_v[0, r, c] + 2 * k_v[1, r, c] + 2 * k_v[2, r, c]
                                                      + k_v[3, r, c])  # fmt: skip


@njit(**_JIT)
def held_input_rk4_flat(dt, omega, vel_free, vel_held, mat, fctrl, ints, floats, omega_out, vel_out):
    """:func:`held_input_rk4` on :func:`flatten`'s tables, with ``mat (N, 3, 3)`` and ``fctrl (N, 5)`` (C-contiguous:
    its one leading evaluation added here, as views)."""
    n = omega.shape[0]
    held_input_rk4(dt, omega, vel_free, vel_held, mat.reshape((1, n, 3, 3)), fctrl.reshape((1, n, 5)),
                   *_unflatten(ints, floats), omega_out, vel_out)


def run_held_input_rk4(tables: FlatTables, dt: float, omega, vel_free, vel_held, mat, fctrl, omega_out,
                       vel_out) -> None:
    """:func:`held_input_rk4` on the flattened tables (inputs as it documents, but ``mat (N, 3, 3)`` and
    ``fctrl (N, 5)``, float64 C-contiguous)."""
    held_input_rk4_flat(dt, omega, vel_free, vel_held, mat, fctrl, tables.ints, tables.floats, omega_out, vel_out)
