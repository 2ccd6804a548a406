"""Batched error-state EKF for direct-feedback INS aiding (paper §II, Fig. 1, Remark 1).

The filter estimates the INS error ``δx`` (blocks of an :class:`~navbench.protocols.ErrorLayout`) for ``N`` Monte Carlo
runs at once. Every array is batch-first: ``x (N, n)``, ``P (N, n, n)``. One filter step is

1. :meth:`ErrorStateEKF.predict` with the continuous error model ``δẋ = F δx + G w`` in block form (the propagator's
   rows plus the rows of any extra blocks, e.g. the embedded vehicle dynamics' ``omega``);
2. :meth:`ErrorStateEKF.update` once per aiding source (blocked, sources applied one after the other), with the
   correlated-noise form of Simon (2006, §7.1) when the source gives ``M = E[w_{k-1} v_kᵀ]`` (paper Remark 1):
   ``S = HPHᵀ + HM + MᵀHᵀ + R``, ``K = (PHᵀ + M) S⁻¹``, ``x ← x + K(z − Hx)``, ``P ← P − K(HP + Mᵀ)``;
3. :meth:`ErrorStateEKF.reset`: hand the estimate to the caller, which corrects the INS (paper eq. 7), and zero ``x``.

Discretisation (``A = F dt``, ``Qc = G diag(psd) Gᵀ``). The time loop uses a series that agrees with the exact
(Van Loan) result through third order in ``dt``::

    Φ  = I + Ψ,   Ψ = A + A²/2 + A³/6
    Qd = Qc dt + [(Ψ/3 + A/6) Qc dt + transpose] + Ψ Qc Ψᵀ dt/3

(the exact Qd = ∫₀^dt Φ(s) Qc Φ(s)ᵀ ds = Qc dt + [(A/2 + A²/6) Qc + transpose] dt + A Qc Aᵀ dt/3 + O(dt⁴); this
grouping lets the filter fold Qd into the products it needs for ΦPΦᵀ anyway). The errors are bounded by
``‖Φ − e^A‖ ≤ ‖A‖⁴ e^‖A‖ / 24`` and ``‖Qd − Qd_exact‖ ≤ ‖Qc‖ dt ‖A‖³ e^{2‖A‖}`` (any sub-multiplicative norm), and
both shrink as dt⁴. For the INS error model at the paper's 50 Hz (dt = 0.02 s, |f| ≈ 10 m/s², ‖A‖ ≈ 0.2) they are
below 1e-5 (Φ) and 1e-4 of ‖Qd‖; the strapdown F alone is nilpotent (A⁴ = 0), so Φ is exact there and the error
comes from blocks with dynamics of their own (``omega``). :func:`van_loan` is the exact dense reference,
:func:`discretize_taylor` the same series on dense matrices.

Sparsity. Φ is never formed: every product contracts only over the columns ``c`` that F reads (the INS + ``omega``
layout's F never reads ``pos``), writes a whole contiguous array, and P's prediction needs six such products
(:meth:`_PredictPlan.run`). Measured against the dense series (two 18x18 triple products plus the Qd terms), the
block form is 1.3-3x faster at N ≥ 100 runs (``benchmarks/ekf.md``).

Update. ``S = LLᵀ`` by LAPACK's batched Cholesky; with ``W = L⁻¹(PHᵀ + M)ᵀ`` the gain step is
``x += Wᵀ(L⁻¹ν)``, ``P −= WᵀW``, ``NIS = |L⁻¹ν|²``: S⁻¹ is never formed and the decrement is PSD.

Backends. ``ErrorStateEKF(..., backend="numba")`` (the default when numba imports) runs predict and update as two
compiled kernels (``_ekf_kernels``) that work through the runs in groups of up to 100, runs-last inside
a group so that every operation is one SIMD loop over runs, on element-level sparsity patterns worked out once per
block structure (sparse matrices stored compactly on their patterns; the packs and scratch of all of a filter's
kernel calls share one buffer, :class:`_KernelArena`). P is kept in that layout between steps,
``(n_groups, n, n, lanes)``: :attr:`ErrorStateEKF.P` is a runs-first copy made when read (cached until the next
predict or update) and copied back in before the next one once read or assigned, so writes into it still take
effect. ``backend="numpy"`` is the reference path described above, which the tests hold the kernels to (1e-12
relative). Both share the plans, the screens and the divergence rules; the periodic Cholesky test of P is numpy in
both. ``benchmarks/ekf.md`` has the timings and the kernels' compile (first call) cost.

Divergence. A run whose ``x`` or ``P`` would become non-finite or lose a variance (checked on every predict and
update before anything is written, cheap), whose innovation covariance ``S`` is not positive definite, or whose
``P`` fails a Cholesky test of its correlation matrix (every ``pd_check_every`` predicts, default 50 = 1 s at
50 Hz: the test costs about half a predict) is flagged in :attr:`ErrorStateEKF.diverged` and frozen at its last good
``x, P``; the rest of the batch goes on. Nothing raises because one run diverged. A chi-square gate rejects a run
only for a well-defined NIS (finite ν, S positive definite) above it; an ill-defined one is a divergence, as without
a gate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

from navbench.protocols import AidingResult, ErrorLayout, ErrorModel

LayoutLike = ErrorLayout | Sequence[tuple[str, int]]

#: Added to the diagonal of P's correlation matrix in the periodic Cholesky test. Rounding leaves eigenvalues of a
#: PSD 18x18 correlation matrix above about −n·eps·n ≈ −1e-13; a real loss of definiteness is far below −1e-10.
PD_JITTER = 1e-10


# ----------------------------------------------------------------------------------------------------------------
# Block <-> dense helpers
# ----------------------------------------------------------------------------------------------------------------


def _blocks_of(layout: LayoutLike) -> tuple[tuple[str, int], ...]:
    return layout.blocks if isinstance(layout, ErrorLayout) else tuple(layout)


def _block_slices(layout: LayoutLike) -> tuple[dict[str, slice], int]:
    """``{block: slice into the stacked vector}`` and the total size."""
    slices, start = {}, 0
    for name, size in _blocks_of(layout):
        slices[name] = slice(start, start + size)
        start += size
    return slices, start


def _runs_of(arrays, n_runs: int | None) -> int:
    """The run count: ``n_runs`` if given, else the leading axis of the first batched (3-D) block, else 1."""
    if n_runs is not None:
        return n_runs
    for arr in arrays:
        if np.ndim(arr) == 3:
            return np.shape(arr)[0]
    return 1


def blocks_to_dense(
    blocks: Mapping[tuple[str, str], np.ndarray],
    layout_rows: LayoutLike,
    layout_cols: LayoutLike,
    n_runs: int | None = None,
) -> np.ndarray:
    """Dense ``(N, n_rows, n_cols)`` matrix from ``{(row_block, col_block): (N, r, c) | (r, c)}``; missing = 0."""
    rows, n_r = _block_slices(layout_rows)
    cols, n_c = _block_slices(layout_cols)
    n = _runs_of(blocks.values(), n_runs)
    out = np.zeros((n, n_r, n_c))
    for (row, col), blk in blocks.items():
        out[:, rows[row], cols[col]] = blk
    return out


def jacobian_to_dense(H: Mapping[str, np.ndarray], layout: LayoutLike, m: int, n_runs: int | None = None):
    """Dense ``(N, m, n)`` measurement Jacobian from ``{state_block: (N, m, size)}``."""
    return blocks_to_dense({("z", k): v for k, v in H.items()}, (("z", m),), layout, n_runs)


def cross_cov_to_dense(M: Mapping[str, np.ndarray], layout: LayoutLike, m: int, n_runs: int | None = None):
    """Dense ``(N, n, m)`` process/measurement noise cross-covariance from ``{state_block: (N, size, m)}``."""
    return blocks_to_dense({(k, "z"): v for k, v in M.items()}, layout, (("z", m),), n_runs)


def noise_to_dense(
    G: Mapping[tuple[str, str], np.ndarray],
    psd: Mapping[str, np.ndarray],
    layout: LayoutLike,
    n_runs: int | None = None,
) -> np.ndarray:
    """Continuous process-noise PSD ``Qc = G diag(psd) Gᵀ`` ``(N, n, n)`` (state units² / s)."""
    noises = {name: np.shape(p)[-1] for name, p in psd.items()}
    n = _runs_of(list(G.values()) + [p[:, None] for p in psd.values() if np.ndim(p) == 2], n_runs)
    G_dense = blocks_to_dense(G, layout, tuple(noises.items()), n)
    psd_all = np.concatenate([np.broadcast_to(psd[name], (n, size)) for name, size in noises.items()], axis=-1)
    return (G_dense * psd_all[:, None, :]) @ G_dense.transpose(0, 2, 1)


def model_to_dense(model: ErrorModel, layout: LayoutLike, n_runs: int | None = None):
    """``(F, Qc)`` dense ``(N, n, n)`` each, from a block-form :class:`~navbench.protocols.ErrorModel`."""
    n = _runs_of(list(model.F.values()) + list(model.G.values()), n_runs)
    return blocks_to_dense(model.F, layout, layout, n), noise_to_dense(model.G, model.psd, layout, n)


def merge_models(models: Sequence[ErrorModel]) -> ErrorModel:
    """One model from the propagator's and the aiding sources' rows. A noise name is one process: it may drive rows
    of several models, but every model that names it must give the same PSD; an ``F`` or ``G`` key may appear once."""
    F, G, psd = {}, {}, {}
    for model in models:
        for name, value in model.psd.items():
            known = psd.setdefault(name, value)
            if known is not value and not np.array_equal(known, value):
                raise ValueError(f"noise {name!r} is given two different PSDs by the merged error models")
        for target, part in ((F, model.F), (G, model.G)):
            clash = target.keys() & part.keys()
            if clash:
                raise ValueError(f"error-model blocks {sorted(clash)} are given by more than one model")
            target.update(part)
    return ErrorModel(F=F, G=G, psd=psd)


# ----------------------------------------------------------------------------------------------------------------
# Discretisation (dense references)
# ----------------------------------------------------------------------------------------------------------------


def van_loan(F: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``(Φ, Qd)`` of ``δẋ = Fδx + w``, ``E[wwᵀ] = Qc δ(t−s)``, over ``dt`` (Van Loan 1978). Batched.

    F, Qc (N, n, n) → Φ = e^{F dt} (N, n, n), Qd = ∫₀^dt e^{Fs} Qc e^{Fᵀs} ds (N, n, n), symmetrised.
    """
    F, Qc = np.broadcast_arrays(np.asarray(F, float), np.asarray(Qc, float))
    n = F.shape[-1]
    block = np.zeros(F.shape[:-2] + (2 * n, 2 * n))
    block[..., :n, :n] = -F * dt
    block[..., :n, n:] = Qc * dt
    block[..., n:, n:] = np.swapaxes(F, -1, -2) * dt
    expm = scipy.linalg.expm(block)
    phi = np.swapaxes(expm[..., n:, n:], -1, -2)
    qd = phi @ expm[..., :n, n:]
    return phi, 0.5 * (qd + np.swapaxes(qd, -1, -2))


def discretize_taylor(F: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Φ, Qd)`` by the third-order series the filter uses (module docstring), on dense ``(N, n, n)`` arrays."""
    A = np.asarray(F, float) * dt
    Qc = np.asarray(Qc, float)
    A2 = A @ A
    psi = A + A2 / 2 + A2 @ A / 6
    phi = np.eye(A.shape[-1]) + psi
    cross = (psi / 3 + A / 6) @ Qc * dt
    qd = Qc * dt + cross + np.swapaxes(cross, -1, -2) + psi @ Qc @ np.swapaxes(psi, -1, -2) * (dt / 3)
    return phi, 0.5 * (qd + np.swapaxes(qd, -1, -2))


# ----------------------------------------------------------------------------------------------------------------
# Dense predict / update, and the gain step they share with the filter
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UpdateStats:
    """What one blocked update did, per run. Entries of runs it did not apply to are NaN.

    innovation (N, m) ``z − H x̂`` · S (N, m, m) innovation covariance · nis (N,) ``νᵀ S⁻¹ ν`` ·
    applied (N,) bool: valid, not diverged before, not gated, ``S`` positive definite and a finite,
    variance-keeping result · gated (N,) bool: rejected by the result's chi-square gate (NIS above ``gate``).
    """

    innovation: np.ndarray
    S: np.ndarray
    nis: np.ndarray
    applied: np.ndarray
    gated: np.ndarray


def predict_dense(x: np.ndarray, P: np.ndarray, Phi: np.ndarray, Qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x ← Φx``, ``P ← ΦPΦᵀ + Qd`` (symmetrised). x (N, n), P, Phi, Qd (N, n, n). Returns new arrays."""
    x_new = (Phi @ x[..., None])[..., 0]
    P_new = Phi @ P @ np.swapaxes(Phi, -1, -2)
    return x_new, 0.5 * (P_new + np.swapaxes(P_new, -1, -2)) + Qd


def update_correlated_dense(
    x: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    M: np.ndarray | None = None,
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, UpdateStats]:
    """Correlated-noise Kalman update (Simon 2006 §7.1; filterpy ``update_correlated``), batched. Plain if M is None.

    x (N, n), P (N, n, n), z (N, m), H (N, m, n), R (N, m, m), M (N, n, m) = E[w_{k-1} v_kᵀ], valid (N,) bool.
    Returns new ``(x, P)`` (runs not applied keep their values) and the :class:`UpdateStats`.
    """
    C = P @ np.swapaxes(H, -1, -2)  # PHᵀ
    S = H @ C + R  # HPHᵀ + R
    if M is not None:
        HM = H @ M
        C = C + M
        S = S + HM + np.swapaxes(HM, -1, -2)
    S = 0.5 * (S + np.swapaxes(S, -1, -2))
    nu = z - (H @ x[..., None])[..., 0]
    x, P = np.array(x, float), np.array(P, float)
    active = np.ones(x.shape[0], bool) if valid is None else np.asarray(valid, bool)
    with np.errstate(invalid="ignore", over="ignore"):
        nis, applied, _ = _apply_gain(x, P, C, S, nu, active, _Workspace())
    return x, P, _stats(nu, S, nis, applied)


def _stats(nu, S, nis, applied, gated=None) -> UpdateStats:
    return UpdateStats(
        innovation=np.where(applied[:, None], nu, np.nan),
        S=np.where(applied[:, None, None], S, np.nan),
        nis=np.where(applied, nis, np.nan),
        applied=applied,
        gated=np.zeros_like(applied) if gated is None else gated,
    )


#: A variance counts as lost when it drops below −NEG_VAR_TOL times the size of the terms that formed it: rounding
#: alone leaves it above about −n·eps ≈ −4e-15 of that, so the flag only fires on a real loss.
NEG_VAR_TOL = 1e-9


def _lost_variance(var_new: np.ndarray, var_old: np.ndarray) -> np.ndarray:
    """Runs (N,) with a variance (N, n) that went negative beyond rounding."""
    scale = np.abs(var_old) + np.abs(var_new - var_old)
    return ~(var_new >= -NEG_VAR_TOL * scale).all(axis=1)  # written so that NaN counts as lost


def _cholesky(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower Cholesky factors of a batch ``(N, m, m)`` and which runs are positive definite (N,).

    ``np.linalg.cholesky`` raises for the whole batch if one matrix is not PD; that is rare (a diverging run), so
    only then are the runs factorised one by one to find the culprits (whose factor is returned as the identity).
    NaN matrices do not raise; their factor is NaN, which the caller's finiteness screen catches.
    """
    try:
        return np.linalg.cholesky(S), np.ones(S.shape[0], bool)
    except np.linalg.LinAlgError:
        L = np.broadcast_to(np.eye(S.shape[-1]), S.shape).copy()
        ok = np.zeros(S.shape[0], bool)
        for run in range(S.shape[0]):  # exceptional path only
            try:
                L[run] = np.linalg.cholesky(S[run])
                ok[run] = True
            except np.linalg.LinAlgError:
                pass
        return L, ok


def _tril_inv(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(L⁻¹, L⁻ᵀ)`` of lower-triangular ``(N, m, m)`` factors, by forward substitution one row at a time.

    numpy has no batched triangular solve (``np.linalg.solve``/``inv`` cost ~2 µs per 9x9 matrix, scipy's batched
    ``solve_triangular`` loops over the batch in Python); the row loop works on a runs-last copy, so each of its
    ``m − 1`` steps is one vectorised op over all runs.
    """
    m = L.shape[-1]
    Lt = np.ascontiguousarray(L.transpose(1, 2, 0))  # (m, m, N)
    diag = np.arange(m)
    inv_diag = 1.0 / Lt[diag, diag]  # (m, N)
    X = np.zeros_like(Lt)
    X[diag, diag] = inv_diag
    for i in range(1, m):
        # Row i of L⁻¹: X[i, :i] = −(Σ_k L[i, k] X[k, :i]) / L[i, i]  (k < i; X is lower triangular).
        row = np.einsum("kn,kjn->jn", Lt[i, :i], X[:i, :i], out=X[i, :i])
        row *= -inv_diag[i]
    return np.ascontiguousarray(X.transpose(2, 0, 1)), np.ascontiguousarray(X.transpose(2, 1, 0))


def _apply_gain(x, P, C, S, nu, active, ws: _Workspace):
    """Apply the update in place, once ``C = PHᵀ + M`` (N, n, m), ``S`` (N, m, m), ``ν`` (N, m) are known.

    With ``S = LLᵀ`` and ``W = L⁻¹Cᵀ``: ``K = C S⁻¹ = Wᵀ L⁻¹``, so ``Kν = Wᵀ(L⁻¹ν)``, ``K(HP + Mᵀ) = K Cᵀ = WᵀW``
    and ``νᵀS⁻¹ν = |L⁻¹ν|²``: S⁻¹ is never formed and the decrement ``WᵀW`` is PSD by construction (symmetric to
    rounding; the next predict symmetrises P exactly). Runs that are inactive, whose S is not PD, or whose result
    would be non-finite or lose a variance get a zero increment, so their ``x, P`` stay bit-identical.
    Returns ``nis (N,)``, ``applied (N,)`` and ``failed (N,)`` (active runs not applied: to be flagged diverged).
    """
    n_runs, n, m = C.shape
    if not active.all():
        # Inactive runs may carry NaN (or be frozen): give them a harmless S and a zero gain.
        S = np.where(active[:, None, None], S, np.eye(m))
        C = np.where(active[:, None, None], C, 0.0)
        nu = np.where(active[:, None], nu, 0.0)
    L, pd = _cholesky(S)
    if not pd.all():
        C = np.where(pd[:, None, None], C, 0.0)
        nu = np.where(pd[:, None], nu, 0.0)
    L_inv, L_inv_t = _tril_inv(L)
    Wt = np.matmul(C, L_inv_t, out=ws("Wt", (n_runs, n, m)))  # Wᵀ = C L⁻ᵀ
    W = ws("W", (n_runs, m, n))
    np.copyto(W, Wt.transpose(0, 2, 1))  # contiguous operands: OpenBLAS' small-matrix path is 2x faster than NT
    X = np.matmul(Wt, W, out=ws("X", (n_runs, n, n)))  # K Cᵀ
    w_nu = np.einsum("nij,nj->ni", L_inv, nu)
    dx = np.einsum("nij,nj->ni", Wt, w_nu)  # K ν
    nis = np.einsum("ni,ni->n", w_nu, w_nu)
    # X_ii = Σ_k W_ki² holds every entry of W, so a non-finite W shows on X's diagonal: no pass over X needed.
    var_old = P.diagonal(0, 1, 2)
    ok = ~_lost_variance(var_old - X.diagonal(0, 1, 2), var_old) & np.isfinite(dx.sum(axis=1))
    applied = active & pd & ok
    if not ok.all():
        X[~ok] = 0.0
        dx[~ok] = 0.0
    P -= X
    x += dx
    return nis, applied, active & ~applied


# ----------------------------------------------------------------------------------------------------------------
# Block-sparse plans (built once per distinct block structure, reused every step)
# ----------------------------------------------------------------------------------------------------------------


class _Subset:
    """Sorted indices into a state vector; ``sel`` is a slice when they are contiguous (indexing is then a view).

    ``segments`` lists the contiguous runs as ``(local slice, global slice)`` pairs, so scatter-adds into a subset
    are a few in-place slice ops instead of a fancy-indexed gather + scatter.
    """

    __slots__ = ("idx", "sel", "size", "segments")

    def __init__(self, idx):
        self.idx = np.asarray(sorted(int(i) for i in idx), dtype=np.intp)
        self.size = self.idx.size
        breaks = np.flatnonzero(np.diff(self.idx) != 1) + 1
        starts, stops = np.r_[0, breaks], np.r_[breaks, self.size]
        self.segments = [
            (slice(int(a), int(b)), slice(int(self.idx[a]), int(self.idx[b - 1]) + 1))
            for a, b in zip(starts, stops)
            if b > a
        ]
        if len(self.segments) <= 1:
            self.sel = self.segments[0][1] if self.segments else slice(0, 0)
        else:
            self.sel = self.idx

    def positions_in(self, other: _Subset) -> _Subset:
        """Where this subset's indices sit inside ``other`` (which must contain them)."""
        return _Subset(np.searchsorted(other.idx, self.idx))

    def __and__(self, other: _Subset) -> _Subset:
        return _Subset(np.intersect1d(self.idx, other.idx))


def _block_range(layout_slices: dict[str, slice], names) -> _Subset:
    return _Subset(sorted({i for name in names for i in range(layout_slices[name].start, layout_slices[name].stop)}))


def _local(subset: _Subset, sl: slice) -> slice:
    """The slice of the whole block ``sl`` inside ``subset`` (a union of whole blocks, so it is contiguous)."""
    start = int(np.searchsorted(subset.idx, sl.start))
    return slice(start, start + sl.stop - sl.start)


class _Workspace:
    """Scratch arrays reused from step to step: temporaries cost no allocation (and no page faults) in the loop."""

    def __init__(self):
        self._arrays: dict[tuple, np.ndarray] = {}

    def __call__(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        key = (name, shape)  # by shape too: the last chunk of runs may be shorter
        arr = self._arrays.get(key)
        if arr is None:
            arr = self._arrays[key] = np.zeros(shape)
        return arr


def _rows(arr: np.ndarray, sub: _Subset) -> np.ndarray:
    return arr[:, sub.sel]


def _cols(arr: np.ndarray, sub: _Subset) -> np.ndarray:
    return arr[:, :, sub.sel]


class _PredictPlan:
    """Index bookkeeping and scratch space of one block structure of (F, G): the columns ``c`` that F reads."""

    def __init__(self, layout: ErrorLayout, model: ErrorModel):
        self.slices, self.n = _block_slices(layout)
        self.c = _block_range(self.slices, [col for _, col in model.F])
        self.f_slots = [(key, self.slices[key[0]], _local(self.c, self.slices[key[1]])) for key in model.F]
        self.noise_slices, start = {}, 0
        for name, value in model.psd.items():
            self.noise_slices[name] = slice(start, start + np.shape(value)[-1])
            start += np.shape(value)[-1]
        self.n_noise = start
        self.g_slots = [(key, self.slices[key[0]], self.noise_slices[key[1]]) for key in model.G]
        self.ws = _Workspace()

    def assemble(self, model: ErrorModel, n_runs: int, dt: float):
        """``A = F dt`` on the columns c ``(N, n, nc)``, ``Gh = G sqrt(psd dt/3)`` ``(N, n, n_noise)`` and ``Ghᵀ``.

        The buffers are zeroed once; every step rewrites the same block slots, so the rest stays zero.
        """
        A = self.ws("A", (n_runs, self.n, self.c.size))
        for key, rows, cols in self.f_slots:
            np.multiply(model.F[key], dt, out=A[:, rows, cols])
        Gh = self.ws("Gh", (n_runs, self.n, self.n_noise))
        Gh_t = self.ws("Gh_t", (n_runs, self.n_noise, self.n))  # written too: NN products are 2x faster than NT
        amp = {name: np.sqrt(np.multiply(value, dt / 3)) for name, value in model.psd.items()}
        for (row, noise), rows, cols in self.g_slots:
            a = amp[noise]
            blk = np.multiply(model.G[row, noise], a[:, None, :] if a.ndim == 2 else a, out=Gh[:, rows, cols])
            np.copyto(Gh_t[:, cols, rows], blk.transpose(0, 2, 1))
        return A, Gh, Gh_t

    def run(self, x: np.ndarray, P: np.ndarray, model: ErrorModel, dt: float):
        """``D`` (N, n, n) with ``ΦPΦᵀ + Qd = D + Dᵀ``, and ``Φx − x`` (N, n) (None when x is zero).

        The series of the module docstring without forming Φ: every product contracts over the columns c that F
        reads (15 of 18 for the INS + ``omega`` layout) and writes a whole contiguous array, so the sums between
        products are single fast passes (numpy ufuncs on small strided views cost ~10x more per element).
        With ``A = F dt`` (N, n, nc), ``Ψ = Φ − I = A + ½A(A + ⅓A²)`` and ``Qt = Qc dt/3``::

            ΦPΦᵀ + Qd = P + 3Qt + Sym(Ψ P̃[c, :] + ½ A Qt[c, :]) + Ψ P̃_cc Ψᵀ,   P̃ = P + Qt,

        i.e. ``D = ½P̃ + Qt + Ψ P̃[c, :] + ½ A Qt[c, :] + ½ Ψ P̃_cc Ψᵀ``; ``D + Dᵀ`` is exactly symmetric.
        ``D`` is a scratch array, overwritten by the next call.
        """
        n_runs, n = x.shape
        ws, c = self.ws, self.c.sel
        A, Gh, Gh_t = self.assemble(model, n_runs, dt)
        nc = A.shape[2]

        T = np.matmul(A, A[:, c], out=ws("T", (n_runs, n, nc)))  # A²
        T *= 1.0 / 3.0
        T += A
        psi = np.matmul(A, T[:, c], out=ws("psi", (n_runs, n, nc)))  # A² + A³/3
        psi *= 0.5
        psi += A
        psi_t = ws("psi_t", (n_runs, nc, n))
        np.multiply(psi.transpose(0, 2, 1), 0.5, out=psi_t)  # ½Ψᵀ, contiguous: OpenBLAS' NN path is 2x the NT one

        Qt = np.matmul(Gh, Gh_t, out=ws("Qt", (n_runs, n, n)))  # Qc dt/3
        Pt = np.add(P, Qt, out=ws("Pt", (n_runs, n, n)))  # P̃
        U = np.matmul(psi, Pt[:, c], out=ws("U", (n_runs, n, n)))  # Ψ P̃[c, :]
        V = np.matmul(U[:, :, c], psi_t, out=ws("V", (n_runs, n, n)))  # ½ Ψ P̃_cc Ψᵀ
        W = np.matmul(A, Qt[:, c], out=ws("W", (n_runs, n, n)))  # A Qt[c, :]

        D = np.multiply(Pt, 0.5, out=ws("D", (n_runs, n, n)))
        D += Qt
        D += U
        D += V
        W *= 0.5
        D += W

        if not x.any():  # x is zero after every reset: no product needed
            return D, None
        return D, np.einsum("nij,nj->ni", psi, x[:, c])


class _KernelArena:
    """One scratch buffer for all of a filter's kernel calls (numba backend). Everything a kernel call reads or
    writes besides ``x, P`` and the caller's arrays (the runs-last packs of the model or aiding result, and the
    kernel's scratch) is rewritten by that call before it is read, so the predict's and every update's arrays can
    be views of the same memory: the step's working set is then ``P`` plus the larger of the two, not their sum
    (N = 100, 18 states, 9 rows: P 0.26 MB + 0.70 MB instead of + 0.70 + 0.42 MB, next to the caller's 0.29 MB).

    ``views(shapes)``: consecutive C-contiguous views from offset 0; the buffer grows when a call needs more, which
    bumps ``generation`` (callers cache their views per generation)."""

    def __init__(self):
        self.buf = np.zeros(0)
        self.generation = 0

    def views(self, shapes) -> tuple[np.ndarray, ...]:
        sizes = [int(np.prod(s)) for s in shapes]
        if sum(sizes) > self.buf.size:
            self.buf = np.zeros(sum(sizes))
            self.generation += 1
        out, start = [], 0
        for shape, size in zip(shapes, sizes):
            out.append(self.buf[start:start + size].reshape(shape))
            start += size
        return tuple(out)


class _UpdatePlan:
    """Index bookkeeping and scratch space of one aiding structure: Jacobian columns h, cross-covariance rows g."""

    def __init__(self, layout: ErrorLayout, H_keys, M_keys, arena: _KernelArena | None = None):
        sl, _ = _block_slices(layout)
        self.h = _block_range(sl, H_keys)
        self.g = _block_range(sl, M_keys)
        self.h_slots = [(key, _local(self.h, sl[key])) for key in H_keys]
        self.g_slots = [(key, _local(self.g, sl[key])) for key in M_keys]
        hg = self.h & self.g
        self.hg_in_h, self.hg_in_g = hg.positions_in(self.h), hg.positions_in(self.g)
        self.ws = _Workspace()
        # For the numba packer: (start, size) of each block within h, g, in the order of H_keys, M_keys.
        self._arena = arena  # numba backend: the packs and the kernel's scratch, views cached per (shape, generation)
        self._kernel_buffers: dict[tuple, tuple] = {}
        self._convert = False  # True once the packer refused a block as it came: convert them all from then on
        self._h_pack, self._g_pack = (np.array([(sl.start, sl.stop - sl.start) for _, sl in slots], np.intp)
                                      .reshape(-1, 2) for slots in (self.h_slots, self.g_slots))  # fmt: skip

    def innovation_terms(self, x: np.ndarray, P: np.ndarray, result: AidingResult):
        """``C = PHᵀ + M`` (N, n, m), ``S = HPHᵀ + HM + MᵀHᵀ + R`` (N, m, m, symmetrised), ``ν = z − Hx`` (N, m).

        ``C`` is a scratch array (overwritten by the next call); ``S`` and ``ν`` are new.
        """
        z = np.asarray(result.z, float)
        n_runs, m = z.shape
        ws, h, g = self.ws, self.h, self.g
        Hs = ws("H", (n_runs, m, h.size))  # zeroed once; the same slots are rewritten every step
        Hs_t = ws("H_t", (n_runs, h.size, m))  # written too: NN products are 2x faster than NT
        for name, cols in self.h_slots:
            blk = result.H[name]
            Hs[:, :, cols] = blk
            np.copyto(Hs_t[:, cols, :], blk.transpose(0, 2, 1))
        C = np.matmul(_cols(P, h), Hs_t, out=ws("C", (n_runs, P.shape[1], m)))  # PHᵀ
        S = np.matmul(Hs, _rows(C, h))  # HPHᵀ, before M joins C
        if self.g_slots:
            Ms = ws("M", (n_runs, g.size, m))
            for name, rows in self.g_slots:
                Ms[:, rows, :] = result.cross_cov[name]
            for loc, glob in g.segments:
                C[:, glob, :] += Ms[:, loc, :]
            HM = np.matmul(_cols(Hs, self.hg_in_h), _rows(Ms, self.hg_in_g), out=ws("HM", (n_runs, m, m)))
            S += HM
            S += HM.transpose(0, 2, 1)
        S += result.R
        S = np.add(S, S.transpose(0, 2, 1))
        S *= 0.5
        nu = z - np.einsum("nmk,nk->nm", Hs, x[:, h.sel]) if x.any() else z.copy()
        return C, S, nu

    def kernel_args(self, x, P_g, diverged, result: AidingResult) -> tuple[tuple, UpdateStats]:
        """The numba backend's update: H and M packed onto the indices h, g; the arguments of the update kernel
        (:func:`navbench.estimation._ekf_kernels.update`) and the statistics it will fill in."""
        z = _c_array(result.z, np.float64, 2)
        n_runs, m = z.shape
        if n_runs != len(x):  # the kernel does not check bounds
            raise ValueError(f"aiding result of {n_runs} runs for a filter of {len(x)}")
        valid = _c_array(result.valid, np.bool_, 1, (n_runs,))
        key = (P_g.shape, m, self._arena.generation)
        buffers = self._kernel_buffers.get(key)
        if buffers is None:
            n, n_groups, lanes = P_g.shape[1], P_g.shape[0], P_g.shape[3]
            nh, ng = self.h.size, self.g.size
            self._kernel_buffers.clear()
            shapes = [(n_groups, m, lanes), (n_groups, m, nh, lanes), (n_groups, m, m, lanes),
                      (n_groups, ng, m, lanes), (m, m, lanes), (n, m, lanes)]  # fmt: skip
            views = self._arena.views(shapes)
            # (An empty tuple cannot be iterated in numba: no cross-covariance packs one empty (0, m) block.)
            buffers = self._kernel_buffers[P_g.shape, m, self._arena.generation] = (*views[:4], views[4:],
                                                                                    (np.zeros((0, m)),))
        z_g, H_g, R_g, M_g, scratch, no_cross = buffers
        # The blocks as they come, in the dicts' order (the plan's: it is keyed by their key tuples); see _f64.
        H_blocks, M_blocks, R = tuple(result.H.values()), tuple(result.cross_cov.values()) or no_cross, result.R
        if self._convert:
            H_blocks, M_blocks, R = _f64_blocks(H_blocks, n_runs), _f64_blocks(M_blocks, n_runs), _f64(R, n_runs)
        try:
            _kernels().pack_result(z, z_g, H_g, self._h_pack, H_blocks, M_g,
                                   self._g_pack if self.g.size else _EMPTY_SLOT2, M_blocks, R, R_g)
        except _kernels().NumbaError:
            if self._convert:
                raise
            self._convert = True
            return self.kernel_args(x, P_g, diverged, result)
        nu, S, nis = np.empty((n_runs, m)), np.empty((n_runs, m, m)), np.empty(n_runs)
        applied, gated = np.empty(n_runs, bool), np.empty(n_runs, bool)
        args = (x, P_g, diverged, valid, z_g, H_g, self.h.idx, R_g, M_g, self.g.idx, self.hg_in_h.idx,
                self.hg_in_g.idx, float(result.gate), NEG_VAR_TOL, nu, S, nis, applied, gated, *scratch)  # fmt: skip
        # (The frozen dataclass's __init__, five object.__setattr__ calls, costs ~2 µs at every update: its fields are
        # set directly. Still frozen: assigning a field afterwards raises.)
        stats = object.__new__(UpdateStats)
        stats.__dict__.update(innovation=nu, S=S, nis=nis, applied=applied, gated=gated)
        return args, stats


def _nees_numpy(P: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """``dxᵀ P⁻¹ dx`` per run by ``np.linalg.solve`` (P (N, n, n), dx (N, n)); a singular P gives NaN for its run
    (numpy raises for the whole batch: the runs are then solved one by one)."""
    try:
        return np.einsum("ni,ni->n", dx, np.linalg.solve(P, dx[..., None])[..., 0])
    except np.linalg.LinAlgError:
        out = np.full(len(dx), np.nan)
        for r in range(len(dx)):
            try:
                out[r] = dx[r] @ np.linalg.solve(P[r], dx[r])
            except np.linalg.LinAlgError:
                pass
        return out


def _c_array(arr, dtype, ndim: int, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``arr`` as a C-contiguous, writable ``dtype`` array of ``ndim`` dimensions, broadcast to ``shape`` if given:
    one compiled signature per kernel. The common case (already so) is checked first: the general path costs
    ~10 µs per call."""
    if (
        type(arr) is np.ndarray
        and arr.dtype == dtype
        and arr.ndim == ndim
        and arr.flags.c_contiguous
        and arr.flags.writeable
        and (shape is None or arr.shape == shape)
    ):
        return arr
    arr = np.asarray(arr, dtype)
    if shape is not None:
        arr = np.broadcast_to(arr, shape)
    return np.require(arr, dtype, ("C", "W"))


_F64, _BOOL = np.dtype(np.float64), np.dtype(np.bool_)
_EMPTY_BLOCK, _EMPTY_PSD = np.zeros((0, 0)), np.zeros(0)  # no entries: stand-ins for an empty block tuple
_EMPTY_SLOT, _EMPTY_SLOT2 = np.zeros((1, 3), np.intp), np.zeros((1, 2), np.intp)


def _f64(arr, n_runs: int = -1) -> np.ndarray:
    """``arr`` as a C-contiguous float64 array (itself when it is one): few compiled packer signatures. A block of
    ``n_runs`` broadcast over the runs (``np.broadcast_to(R, (N, m, m))``, stride 0 on the run axis) is handed over
    unbatched, ``(r, c)``: the packers then fill the lanes from one copy instead of copying N.

    The packers (``pack_model``, ``pack_result``) first get the error-model and aiding blocks as they
    come. numba's dispatcher types them in C (a few ns a block, where this function's checks cost ~0.2 µs, 20-30
    blocks a step); an array of another dtype or layout (a view, a broadcast or read-only one) compiles its own
    packer once (~3 s, then cached on disk) and packs the same values. Only a block that numba cannot take (not an
    array, say) makes the plan convert every block by this function from then on."""
    if type(arr) is np.ndarray and arr.dtype is _F64 and arr.flags.c_contiguous:  # `is`: 2x faster than ==
        return arr
    if type(arr) is np.ndarray and arr.ndim == 3 and arr.strides[0] == 0 and arr.shape[0] == n_runs:
        arr = arr[0]
        if arr.dtype is _F64 and arr.flags.c_contiguous:
            return arr
    return np.array(arr, float)


def _f64_blocks(blocks: tuple, n_runs: int) -> tuple[np.ndarray, ...]:
    """:func:`_f64` of every block."""
    return tuple([_f64(b, n_runs) for b in blocks])


def _csr(pattern: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row pointers (n + 1,) and column indices (nnz,) of a boolean pattern (n, k)."""
    rows, cols = np.nonzero(pattern)
    ptr = np.zeros(pattern.shape[0] + 1, np.intp)
    np.cumsum(np.bincount(rows, minlength=pattern.shape[0]), out=ptr[1:])
    return ptr, cols.astype(np.intp)


def _positions(pattern: np.ndarray) -> np.ndarray:
    """``(r, c)`` int array: the entry's index in the CSR (row-major) order of a boolean pattern, −1 off it."""
    out = np.full(pattern.shape, -1, np.intp)
    out[pattern] = np.arange(int(pattern.sum()))
    return out


def _pair_program(out, starts, pos_x, pos_y, pos_add, zero: int) -> np.ndarray:
    """The index program of ``out = scale · X Y + Add`` on compact storage
    (:func:`._ekf_kernels._pair_product`): for every entry ``(i, j)`` of the pattern ``out`` (CSR order),
    the pairs ``(X_ik, Y_kj)`` of structurally non-zero factors, padded with the zero row to a multiple of three,
    and Add's entry at ``(i, j)`` (the zero row where none). ``starts``: the first rows of out, X, Y, Add in the
    scratch; ``pos_*``: entry positions within their matrices (:func:`_positions`, −1 off the pattern; ``pos_add``
    None: no add term); ``zero``: the zero row (absolute). Layout:
    ``[n_out, o0, x0, y0, a0, ptr (n_out + 1), ia, ib, iadd (n_out)]``, ``ia, ib, iadd`` relative to their starts."""
    _, x0, y0, a0 = starts
    ptr, ia, ib, iadd = [0], [], [], []
    for i, j in zip(*np.nonzero(out)):
        ks = np.flatnonzero((pos_x[i] >= 0) & (pos_y[:, j] >= 0))
        n_pad = -len(ks) % 3 or (3 if len(ks) == 0 else 0)
        ia.extend(pos_x[i, ks].tolist() + [zero - x0] * n_pad)
        ib.extend(pos_y[ks, j].tolist() + [zero - y0] * n_pad)
        ptr.append(len(ia))
        iadd.append(zero - a0 if pos_add is None or pos_add[i, j] < 0 else int(pos_add[i, j]))
    return np.array([len(iadd), *starts, *ptr, *ia, *ib, *iadd], np.intp)

class _KernelPredictPlan:
    """The numba backend's predict: F, G, psd blocks packed runs-last, plus the element-level patterns.

    Packing is one compiled call for all blocks (unbatched blocks broadcast). Worked out here once per structure:
    the patterns of A = F dt, T = A + A²/3, Ψ = Φ − I (A's plus the fill-in of A², A³), Gh, Qt = Gh Ghᵀ and
    B = Qt + ½ A Qt; where each lives in the kernel's compact scratch (``c_off``, regions shared by matrices that are
    never live together); the index programs of the four sparse-sparse products (:func:`_pair_program`); Ψ's CSR
    for the two dense products; and Qt's entries, where the kernel forms P̃ = P + Qt in place. Zero blocks cost
    nothing. See :func:`navbench.estimation._ekf_kernels.predict`.
    """

    def __init__(self, layout: ErrorLayout, model: ErrorModel, arena: _KernelArena, structure=None):
        slices, n = _block_slices(layout)
        noise, n_noise = {}, 0
        for name, value in model.psd.items():
            noise[name] = slice(n_noise, n_noise + np.shape(value)[-1])
            n_noise += np.shape(value)[-1]
        self.n, self.n_noise = n, n_noise
        self.psd_slots = list(noise.items())
        self.f_slots, (self.f_row, self.f_col, self.f_src), self.f_size = self._pack(model.F, slices, slices)
        self.g_slots, (self.g_row, self.g_col, self.g_src), self.g_size = self._pack(model.G, slices, noise)
        # (0/1/2 = F/G/psd, key, first entry in its pack, block shape) of every block.
        self._pack_slots = [(0, key, off, (nr, nc)) for key, off, nr, nc in self.f_slots]
        self._pack_slots += [(1, key, off, (nr, nc)) for key, off, nr, nc in self.g_slots]
        self._pack_slots += [(2, name, sl.start, (sl.stop - sl.start, 1)) for name, sl in self.psd_slots]
        # The same as arrays for the compiled packer (first entry, rows, columns), in the order of the key tuples.
        self._f_keys, self._g_keys = tuple(k for k, *_ in self.f_slots), tuple(k for k, *_ in self.g_slots)
        self._psd_keys = tuple(name for name, _ in self.psd_slots)
        self._f_slots, self._g_slots = (np.array([(off, nr, nc) for _, off, nr, nc in slots], np.intp).reshape(-1, 3)
                                        for slots in (self.f_slots, self.g_slots))  # fmt: skip
        self._psd_slots = np.array([(sl.start, sl.stop - sl.start, 1) for _, sl in self.psd_slots], np.intp)
        # What kernel_args hands the packer at every step: (the (model, key) of each block, slots, stand-in for no
        # block) of F, G and psd. ``structure``: the key tuples of the models merged into ``model`` (one model
        # when None): each block is read from the model that gives it, without merging their dicts at every step;
        # a noise that several models name is the first's, and the others' PSDs are checked against it per step.
        structure = structure or ((tuple(model.F), tuple(model.G), tuple(model.psd)),)
        owner = [{}, {}, {}]
        for i, keys in enumerate(structure):
            for which in range(3):
                for key in keys[which]:
                    owner[which].setdefault(key, i)
        self._pack_plan = tuple((tuple((owner[which][k], k) for k in keys), slots if len(slots) else _EMPTY_SLOT,
                                 empty) for which, keys, slots, empty in
                                ((0, self._f_keys, self._f_slots, _EMPTY_BLOCK),
                                 (1, self._g_keys, self._g_slots, _EMPTY_BLOCK),
                                 (2, self._psd_keys, self._psd_slots, _EMPTY_PSD)))  # fmt: skip
        self._shared_noise = tuple((name, owner[2][name], tuple(i for i, keys in enumerate(structure)
                                                                 if name in keys[2] and i != owner[2][name]))
                                   for name in owner[2] if sum(name in keys[2] for keys in structure) > 1)
        # No noise named twice: the packs' order is the models' blocks one model after the other (merge_models's
        # order; the models' own key order is the structure's, which keys the plan), read by ``.values()``.
        self._in_model_order = not self._shared_noise
        self._convert = False  # True once the packer refused a block as it came: convert them all from then on
        # Element-level patterns and the compact (CSR-ordered) storage of every sparse matrix the kernel forms.
        a = np.zeros((n, n), bool)
        a[self.f_row, self.f_col] = True
        t = a | (a.astype(int) @ a.astype(int) > 0)
        psi = a | (a.astype(int) @ t.astype(int) > 0)
        gh = np.zeros((n, n_noise), bool)
        gh[self.g_row, self.g_col] = True
        qt = gh.astype(int) @ gh.T.astype(int) > 0
        b = qt | (a.astype(int) @ qt.astype(int) > 0)
        # Compact regions of the kernel's scratch: A · T, then B (T is dead once Ψ is formed) · Ψ · Gh, then the kept
        # entries of P on Qt's pattern (Gh is dead once Qt is formed) · Qt · P's old diagonal · a row of zeros.
        pats = {"a": a, "t": t, "psi": psi, "gh": gh, "qt": qt, "b": b}
        nnz = {name: int(pat.sum()) for name, pat in pats.items()}
        sizes = [nnz["a"], max(nnz["t"], nnz["b"]), nnz["psi"], max(nnz["gh"], nnz["qt"]), nnz["qt"], n, 1]
        self.c_off = np.r_[0, np.cumsum(sizes)].astype(np.intp)
        start = dict(zip(("a", "tb", "psi", "gk", "qt", "var", "zero"), self.c_off.tolist()))
        pos = {name: _positions(pat) for name, pat in pats.items()}
        self.f_pos, self.g_pos = pos["a"][self.f_row, self.f_col], pos["gh"][self.g_row, self.g_col]
        zero = start["zero"]
        s_a, s_tb, s_qt = start["a"], start["tb"], start["qt"]
        self.progs = (
            _pair_program(t, (s_tb, s_a, s_a, s_a), pos["a"], pos["a"], pos["a"], zero),  # T = A + A²/3
            _pair_program(psi, (start["psi"], s_a, s_tb, s_a), pos["a"], pos["t"], pos["a"], zero),  # Ψ = A + ½AT
            _pair_program(qt, (s_qt, start["gk"], start["gk"], s_qt), pos["gh"], pos["gh"].T, None, zero),  # GhGhᵀ
            _pair_program(b, (s_tb, s_a, s_qt, s_qt), pos["a"], pos["qt"], pos["qt"], zero),  # B = Qt + ½ A Qt
        )
        psi_ptr, psi_idx = _csr(psi)
        qt_ij = np.array(np.nonzero(qt), np.intp).reshape(2, -1)
        self.patterns = (psi_ptr, psi_idx, qt_ij, pos["b"], self.c_off)
        self._arena = arena
        self._packs: dict[tuple, tuple] = {}

    @staticmethod
    def _pack(blocks, row_slices, col_slices):
        """Slots ``(key, offset, rows, cols)`` and the entry maps ``(row, col, offset)`` of blocks packed row-major."""
        slots, maps, offset = [], ([], [], []), 0
        for key in blocks:
            rows, cols = row_slices[key[0]], col_slices[key[1]]
            nr, nc = rows.stop - rows.start, cols.stop - cols.start
            slots.append((key, offset, nr, nc))
            ii, jj = np.meshgrid(np.arange(rows.start, rows.stop), np.arange(cols.start, cols.stop), indexing="ij")
            for lst, vals in zip(maps, (ii, jj, offset + np.arange(nr * nc).reshape(nr, nc))):
                lst.extend(vals.ravel().tolist())
            offset += nr * nc
        return slots, tuple(np.asarray(v, np.intp) for v in maps), offset

    def _buffers(self, n_runs: int):
        """Runs-last pack arrays ``(entries, N_pad)`` (N_pad: whole groups of runs; pack_model fills the pad) and the
        kernel's scratch, views into the filter's arena (cached per run count and arena generation)."""
        key = (n_runs, self._arena.generation)
        packs = self._packs.get(key)
        if packs is None:
            n, lanes = self.n, _lanes(n_runs)
            n_pad = -(-n_runs // lanes) * lanes
            self._packs.clear()
            # Kernel scratch: the new P's lower triangle and one row of Y (dense), the sparse matrices compact.
            views = self._arena.views([(self.f_size, n_pad), (self.g_size, n_pad), (self.n_noise, n_pad),
                                       (n + 1, n, lanes), (int(self.c_off[-1]), lanes)])  # fmt: skip
            packs = self._packs[n_runs, self._arena.generation] = (*views[:3], views[3:])
        return packs

    def _raise_shape(self, model: ErrorModel, n_runs: int) -> None:
        """The packer refused a block: name it."""
        for which, key, _, shape in self._pack_slots:
            value = np.asarray((model.F, model.G, model.psd)[which][key])
            if which == 2:  # a PSD (N, s) or (s,): as (N, s, 1) or (s, 1)
                value = value[..., None]
            if value.shape[-2:] != shape or value.ndim not in (2, 3) or (value.ndim == 3 and len(value) != n_runs):
                raise ValueError(f"error-model block {key!r} has shape {value.shape} for {n_runs} runs of {shape}")

    def kernel_args(self, x, P_g, diverged, models: Sequence[ErrorModel], dt: float) -> tuple:
        """The blocks of ``models`` (of this plan's structure) packed runs-last; the arguments of the predict kernel
        (:func:`._ekf_kernels.predict`)."""
        n_runs = x.shape[0]
        f_pack, g_pack, psd_pack, scratch = self._buffers(n_runs)
        for name, first, others in self._shared_noise:  # merge_models's rule: one process, one PSD
            known = models[first].psd[name]
            for i in others:
                if models[i].psd[name] is not known and not np.array_equal(known, models[i].psd[name]):
                    raise ValueError(f"noise {name!r} is given two different PSDs by the merged error models")
        # The blocks as they come (see _f64); an empty tuple cannot be iterated in numba: a model without F
        # (G, psd) blocks packs one empty block.
        (f_src, f_slots, f_empty), (g_src, g_slots, g_empty), (psd_src, psd_slots, psd_empty) = self._pack_plan
        if self._in_model_order:
            f_blocks = tuple([v for m in models for v in m.F.values()]) or (f_empty,)
            g_blocks = tuple([v for m in models for v in m.G.values()]) or (g_empty,)
            psd_blocks = tuple([v for m in models for v in m.psd.values()]) or (psd_empty,)
        else:
            f_blocks = tuple([models[i].F[k] for i, k in f_src]) or (f_empty,)
            g_blocks = tuple([models[i].G[k] for i, k in g_src]) or (g_empty,)
            psd_blocks = tuple([models[i].psd[k] for i, k in psd_src]) or (psd_empty,)
        if self._convert:
            f_blocks, g_blocks, psd_blocks = (_f64_blocks(b, n_runs) for b in (f_blocks, g_blocks, psd_blocks))
        try:
            _kernels().pack_model(n_runs, f_pack, f_slots, f_blocks, g_pack, g_slots, g_blocks, psd_pack, psd_slots,
                                  psd_blocks)  # fmt: skip
        except ValueError:
            self._raise_shape(merge_models(models), len(x))
            raise
        except _kernels().NumbaError:
            if self._convert:
                raise
            self._convert = True
            return self.kernel_args(x, P_g, diverged, models, dt)
        psi_ptr, psi_idx, qt_ij, b_map, c_off = self.patterns
        return (x, P_g, diverged, f_pack, self.f_pos, g_pack, self.g_pos, self.g_col, psd_pack, *self.progs,
                psi_ptr, psi_idx, qt_ij, b_map, c_off, float(dt), NEG_VAR_TOL, *scratch)  # fmt: skip


# ----------------------------------------------------------------------------------------------------------------
# Backend choice
# ----------------------------------------------------------------------------------------------------------------

#: Backend of filters built without ``backend=``: ``"numba"``, ``"numpy"``, or None (numba when it imports).
DEFAULT_BACKEND: str | None = None

# Runs per group in the kernels: a run-time argument (the scratch arrays' last axis) on purpose: with a compile-time
# trip count LLVM unrolls the lane loops fully, and numba keeps the SLP vectorizer (which would then be needed) off.
#: Relative cost per lane of a group of ``lanes`` runs, ``1 + LANE_OVERHEAD / lanes`` (fitted to the measurements
#: in ``benchmarks/ekf.md``): short lane loops pay their loop and alias-check overhead on fewer runs.
LANE_OVERHEAD = 12.0
#: Largest group. With the compact predict the scratch of a 100-lane group is ~0.6 MB (n = 18); 52 and 200 lanes
#: were measured no faster at N = 100 and N = 1000 (``benchmarks/ekf.md``), and 100 leaves N = 100 unpadded.
MAX_LANES = 100


@lru_cache(maxsize=256)
def _lanes(n_runs: int) -> int:
    """The group size that computes ``n_runs`` cheapest, padding included: a multiple of 4 (one AVX2 register), or
    1 or 2 (a batch of one or two runs, which a 4-lane group would compute two to four times; runs never mix, so a
    run's results do not depend on its group size)."""
    return min((1, 2, *range(4, MAX_LANES + 1, 4)), key=lambda lanes: -(-n_runs // lanes) * (lanes + LANE_OVERHEAD))

_KERNELS: list = []  # [module or None] once the numba import has been tried


def _kernels():
    """:mod:`._ekf_kernels`, imported on first use (numba's import costs ~0.3 s), or None without numba."""
    if not _KERNELS:
        try:
            from navbench.estimation import _ekf_kernels
        except ImportError:
            _ekf_kernels = None
        _KERNELS.append(_ekf_kernels)
    return _KERNELS[0]


def _resolve_backend(backend: str | None) -> str:
    backend = backend or DEFAULT_BACKEND or ("numba" if _kernels() is not None else "numpy")
    if backend not in ("numba", "numpy"):
        raise ValueError(f"unknown EKF backend {backend!r}: 'numba' or 'numpy'")
    if backend == "numba" and _kernels() is None:
        raise ImportError("the 'numba' EKF backend needs numba (pip install 'numba>=0.59')")
    return backend


def _model_runs(model: ErrorModel, runs: slice, n_runs: int) -> ErrorModel:
    """The chunk ``runs`` of a model: F, G blocks are batched when 3-D, PSDs when 2-D (views, no copies)."""
    if runs == slice(0, n_runs):
        return model

    def part(blocks, batched_ndim):
        return {k: (v[runs] if np.ndim(v) == batched_ndim else v) for k, v in blocks.items()}

    return ErrorModel(part(model.F, 3), part(model.G, 3), part(model.psd, 2))


def _result_runs(result: AidingResult, runs: slice, n_runs: int) -> AidingResult:
    """The chunk ``runs`` of an aiding result: the batched fields sliced, every other field (``gate``) kept.

    ``dataclasses.replace`` rather than a new AidingResult field by field, so that a field added to the protocol is
    carried into the chunks without this function knowing it (a rebuilt result once dropped ``gate``: above 128 runs
    the numpy backend silently stopped gating).
    """
    if runs == slice(0, n_runs):
        return result
    return dataclasses.replace(
        result,
        z=result.z[runs],
        H={k: v[runs] for k, v in result.H.items()},
        R=np.broadcast_to(result.R, (n_runs,) + np.shape(result.R)[-2:])[runs],
        valid=np.asarray(result.valid)[runs],
        cross_cov={k: v[runs] for k, v in result.cross_cov.items()},
    )


# ----------------------------------------------------------------------------------------------------------------
# The filter
# ----------------------------------------------------------------------------------------------------------------


class ErrorStateEKF:
    """Error-state EKF of ``N`` runs over an :class:`ErrorLayout`, direct feedback (estimate reset after each step).

    P0: ``(N, n, n)`` or ``(n, n)``, or blocks ``{block: (N, size, size)}`` / ``{(row, col): ...}`` (missing = 0).
    x (N, n) error estimate (zero after :meth:`reset`) · P (N, n, n) · diverged (N,) bool (frozen runs).
    ``x`` and ``P`` are updated in place (no allocation per step): copy what you want to keep. ``P`` is one array
    for the filter's life (assigning copies into it); with the numba backend its contents are refreshed when ``.P``
    is read, not by predict/update themselves: re-read ``.P`` after a step rather than holding on to it.
    pd_check_every: predicts between Cholesky tests of P (0: never; the sign and finiteness tests run every step).
    chunk_runs: runs stepped together by the numpy backend (0: all); ~128 keeps one chunk's ~30 kB/run of scratch
    arrays in L2 (the numba kernels work in groups of runs, :func:`_lanes`, and ignore it).
    backend: ``"numba"`` (compiled per-run kernels, :mod:`._ekf_kernels`) or ``"numpy"`` (the reference
    path); ``None`` takes :data:`DEFAULT_BACKEND`, else numba when it imports. Both give the same results to rounding.
    """

    def __init__(
        self,
        layout: ErrorLayout,
        P0,
        n_runs: int | None = None,
        *,
        pd_check_every: int = 50,
        chunk_runs: int = 128,
        backend: str | None = None,
    ):
        self.backend = _resolve_backend(backend)
        self._kernels = _kernels() if self.backend == "numba" else None
        self.layout = layout
        if isinstance(P0, Mapping):
            blocks = {(k, k) if isinstance(k, str) else k: v for k, v in P0.items()}
            P0 = blocks_to_dense(blocks, layout, layout, n_runs)
        P0 = np.asarray(P0, dtype=float)
        n_runs = n_runs or (P0.shape[0] if P0.ndim == 3 else 1)
        P = np.broadcast_to(P0, (n_runs, layout.size, layout.size))
        self._P = 0.5 * (P + P.transpose(0, 2, 1))  # runs-first P: the state (numpy), a lazy view of _P_g (numba)
        # numba: P lives runs-last in groups of the kernels' lane count, (n_groups, n, n, lanes), so that predict
        # and update read and write it in place; ``.P`` copies it out when read (cached until the next predict or
        # update) and a read or assigned ``.P`` (which the caller may write) is copied back in before the next one.
        self._P_g: np.ndarray | None = None
        self._arena = _KernelArena()  # numba: the kernels' packs and scratch, shared by predict and update
        self._P_fresh, self._P_dirty = True, False
        if self._kernels is not None:
            lanes = _lanes(n_runs)
            self._P_g = np.empty((-(-n_runs // lanes), layout.size, layout.size, lanes))
            self._kernels.runs_to_groups(self._P, self._P_g)
        self.x = np.zeros((n_runs, layout.size))
        self.diverged = np.zeros(n_runs, bool)
        self.pd_check_every = pd_check_every
        self.chunk_runs = chunk_runs
        self._chunk_key: tuple[int, int] | None = None
        self._chunk_slices: list[slice] = []
        self._n_predicts = 0
        self._predict_plans: dict = {}
        self._update_plans: dict = {}
        self._slices, _ = _block_slices(layout)
        with np.errstate(invalid="ignore", over="ignore"):
            var = np.diagonal(self._P, axis1=1, axis2=2)
            self.diverged |= ~np.isfinite(self._P.reshape(n_runs, -1).sum(axis=1)) | (var < 0).any(axis=1)
        self._check_pd()

    @property
    def n_runs(self) -> int:
        return self.x.shape[0]

    @property
    def P(self) -> np.ndarray:
        """Covariance ``(N, n, n)``. The same array every time; writes into it take effect at the next predict or
        update. numba backend: a copy out of the kernels' runs-last layout, made when first read after a step."""
        self._P_dirty = self._P_g is not None  # the caller may write it: copy it back in before the next kernel
        return self._read_P()

    @P.setter
    def P(self, value) -> None:
        np.copyto(self._P, value)  # broadcasts; the filter keeps owning one C-contiguous array
        self._P_fresh, self._P_dirty = True, self._P_g is not None

    def variances(self) -> np.ndarray:
        """The diagonal of P ``(N, n)`` (a copy), read without handing P out (no copy back into the kernels' layout)."""
        return np.diagonal(self._read_P(), axis1=1, axis2=2).copy()

    def nees(self, dx: np.ndarray) -> np.ndarray:
        """``dxᵀ P⁻¹ dx`` per run ``(N,)`` for an error ``dx (N, n)`` in the layout's order (estimate − truth): the
        normalised estimation error squared; NaN for diverged runs and for a singular P (never an exception).
        numba backend: one Cholesky per run (:func:`._ekf_kernels.nees`); numpy: ``np.linalg.solve``. They agree
        to rounding."""
        out = np.full(self.n_runs, np.nan)
        ok = ~self.diverged
        if not ok.any():
            return out
        P = self._read_P()
        if self._kernels is not None:
            self._kernels.nees(P, np.ascontiguousarray(dx, dtype=float), ok, out)
        else:
            out[ok] = _nees_numpy(P[ok], dx[ok])
        return out

    def _read_P(self) -> np.ndarray:
        """The runs-first P for reading inside the filter (not marked as handed out)."""
        if not self._P_fresh:
            self._kernels.groups_to_runs(self._P_g, self._P)
            self._P_fresh = True
        return self._P

    def _kernel_P(self) -> np.ndarray:
        """The runs-last P the kernels are about to write: the caller's writes into ``.P`` copied in first."""
        if self._P_dirty:
            self._kernels.runs_to_groups(self._P, self._P_g)
            self._P_dirty = False
        self._P_fresh = False  # valid again only once copied out after this kernel
        return self._P_g

    # -- predict ----------------------------------------------------------------------------------------------
    def predict(self, model: ErrorModel | Sequence[ErrorModel], dt: float) -> None:
        """Propagate ``x, P`` over ``dt`` s with the continuous model(s); several are merged by :func:`merge_models`
        (the numba backend packs them without merging: the same blocks, checked by a merge once per structure)."""
        if self._kernels is not None:
            self._kernels.predict(*self._predict_args(model, dt))
        else:
            if not isinstance(model, ErrorModel):
                model = merge_models(model)
            key = (tuple(model.F), tuple(model.G), tuple(model.psd))
            plan = self._predict_plans.get(key)
            if plan is None:
                plan = self._predict_plans[key] = _PredictPlan(self.layout, model)
            for runs in self._chunks():
                self._predict_chunk(plan, _model_runs(model, runs, self.n_runs), dt, runs)
        self._n_predicts += 1
        if self.pd_check_every and self._n_predicts % self.pd_check_every == 0:
            self._check_pd()

    def _predict_args(self, model: ErrorModel | Sequence[ErrorModel], dt: float) -> tuple:
        models = (model,) if isinstance(model, ErrorModel) else tuple(model)
        key = tuple([(tuple(m.F), tuple(m.G), tuple(m.psd)) for m in models])
        plan = self._predict_plans.get(key)
        if plan is None:  # the merge checks the structure (no block given twice), once per structure
            plan = _KernelPredictPlan(self.layout, merge_models(models), self._arena, key)
            self._predict_plans[key] = plan
        self._own_arrays()
        return plan.kernel_args(self.x, self._kernel_P(), self.diverged, models, dt)

    def _update_args(self, result: AidingResult) -> tuple[tuple, UpdateStats]:
        key = (tuple(result.H), tuple(result.cross_cov))
        plan = self._update_plans.get(key)
        if plan is None:
            plan = self._update_plans[key] = _UpdatePlan(self.layout, *key, arena=self._arena)
        self._own_arrays()
        return plan.kernel_args(self.x, self._kernel_P(), self.diverged, result)

    def _predict_chunk(self, plan: _PredictPlan, model: ErrorModel, dt: float, runs: slice) -> None:
        x, P, diverged = self.x[runs], self._P[runs], self.diverged[runs]  # views
        with np.errstate(invalid="ignore", over="ignore"):  # frozen or diverging runs are screened here
            D, dx = plan.run(x, P, model, dt)
            ok = np.isfinite(D.reshape(D.shape[0], -1).sum(axis=1))
            ok &= ~_lost_variance(2.0 * D.diagonal(0, 1, 2), P.diagonal(0, 1, 2))
            if dx is not None:
                ok &= np.isfinite(dx.sum(axis=1))
        bad = ~ok & ~diverged
        frozen = bad | diverged
        keep = (x[frozen], P[frozen]) if frozen.any() else None  # fancy indexing: copies
        np.add(D, D.transpose(0, 2, 1), out=P)
        if dx is not None:
            x += dx
        if keep is not None:
            x[frozen], P[frozen] = keep
        diverged |= bad

    # -- update -----------------------------------------------------------------------------------------------
    def update(self, result: AidingResult) -> UpdateStats:
        """One source's blocked update (correlated when ``result.cross_cov`` is non-empty). Runs with
        ``valid == False`` or already diverged are untouched; a run whose update fails (S not PD, non-finite
        result, lost variance) is flagged diverged and left as it was.

        ``cross_cov`` is ``M = E[w vᵀ]`` with ``w`` the discrete process noise that the last :meth:`predict` added
        (state units, the noise behind its Qd) and ``v`` this residual's noise.
        """
        if self._kernels is not None:
            args, stats = self._update_args(result)
            self._kernels.update(*args)
            return stats
        key = (tuple(result.H), tuple(result.cross_cov))
        plan = self._update_plans.get(key)
        if plan is None:
            plan = self._update_plans[key] = _UpdatePlan(self.layout, *key)
        parts = [self._update_chunk(plan, _result_runs(result, runs, self.n_runs), runs) for runs in self._chunks()]
        if len(parts) == 1:
            return parts[0]
        return UpdateStats(*(np.concatenate([getattr(p, f) for p in parts]) for f in UpdateStats.__dataclass_fields__))

    def _update_chunk(self, plan: _UpdatePlan, result: AidingResult, runs: slice) -> UpdateStats:
        x, P, diverged = self.x[runs], self._P[runs], self.diverged[runs]  # views
        active = np.asarray(result.valid, bool) & ~diverged
        gated = np.zeros_like(active)
        with np.errstate(invalid="ignore", over="ignore"):
            C, S, nu = plan.innovation_terms(x, P, result)
            if np.isfinite(result.gate) and active.any():
                # Chi-square innovation gate: only paid for when a source asks for it. Only a well-defined NIS
                # (finite ν, S positive definite) above the gate rejects; anything else goes on and fails as a
                # divergence in _apply_gain, as it would without a gate.
                ok = active & np.isfinite(nu).all(axis=1)
                if ok.any():
                    L, pd = _cholesky(S[ok])
                    w_nu = np.einsum("nij,nj->ni", _tril_inv(L)[0], nu[ok])
                    gated[ok] = pd & (np.einsum("ni,ni->n", w_nu, w_nu) > result.gate)
                active = active & ~gated
            if active.any():
                nis, applied, failed = _apply_gain(x, P, C, S, nu, active, plan.ws)
                diverged |= failed
            else:
                nis, applied = np.full(x.shape[0], np.nan), active
        return _stats(nu, S, nis, applied, gated)

    def _own_arrays(self) -> None:
        """The kernels write ``x, diverged`` in place and need them C-contiguous and writable (a caller may have
        rebound one, e.g. ``ekf.x = x.copy()`` of a transposed view): re-own them if not, once."""
        x, diverged = self.x, self.diverged
        x_flags, d_flags = x.flags, diverged.flags
        if (x_flags.c_contiguous and x_flags.writeable and x.dtype is _F64 and d_flags.c_contiguous
                and d_flags.writeable and diverged.dtype is _BOOL):  # the common call: nothing to do, ~0.5 µs
            return
        for name, dtype in (("x", np.float64), ("diverged", np.bool_)):
            arr = getattr(self, name)
            if not (arr.flags.c_contiguous and arr.flags.writeable and arr.dtype == dtype):
                setattr(self, name, np.array(arr, dtype=dtype, order="C"))

    def _chunks(self) -> list[slice]:
        """Runs are stepped in chunks of about ``chunk_runs`` so that one chunk's scratch arrays stay in cache."""
        key = (self.n_runs, self.chunk_runs)
        if self._chunk_key != key:
            n_chunks = max(1, -(-self.n_runs // self.chunk_runs)) if self.chunk_runs else 1
            bounds = np.linspace(0, self.n_runs, n_chunks + 1).round().astype(int)
            self._chunk_slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
            self._chunk_key = key
        return self._chunk_slices

    # -- reset ------------------------------------------------------------------------------------------------
    def reset(self) -> dict[str, np.ndarray]:
        """The error estimate per block ``{block: (N, size)}`` for the INS correction, and ``x ← 0``.

        Diverged runs get a zero correction and keep their frozen ``x``.
        """
        if np.count_nonzero(self.diverged):  # (.any() costs 3x as much on a few runs)
            dx = np.where(self.diverged[:, None], 0.0, self.x)
            self.x[~self.diverged] = 0.0
        else:
            dx = self.x.copy()
            self.x.fill(0.0)
        return {name: dx[:, sl] for name, sl in self._slices.items()}

    def block(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(x[:, block], P[:, block, block])`` views of one block."""
        sl = self._slices[name]
        return self.x[:, sl], self.P[:, sl, sl]

    # -- divergence ---------------------------------------------------------------------------------------------
    def _check_pd(self) -> None:
        """Flag runs whose P is not positive semi-definite: Cholesky of the correlation matrix + PD_JITTER·I, so the
        test is scale-free (variances span 1e-10 rad²/s² to 1e2 m²) and zero-variance states pass."""
        active = ~self.diverged
        if not active.any():
            return
        P = self._read_P()
        P = P[active] if not active.all() else P
        n_runs, n = P.shape[:2]
        var = P.diagonal(0, 1, 2)
        scale = 1.0 / np.sqrt(np.where(var > 0, var, 1.0))
        corr = P * (scale[:, :, None] * scale[:, None, :])
        corr.reshape(n_runs, -1)[:, :: n + 1] += PD_JITTER
        _, pd = _cholesky(corr)
        if not pd.all():
            self.diverged[np.flatnonzero(active)[~pd]] = True
