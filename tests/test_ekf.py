"""The batched error-state EKF against independent oracles: filterpy (one filter at a time), Van Loan via scipy's
``expm`` and filterpy's ``van_loan_discretization``, and its own dense reference for the block-sparse path."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import van_loan_discretization
from filterpy.kalman import KalmanFilter
from scipy.spatial.transform import Rotation

import navbench.estimation.ekf as ekf_module
from navbench.estimation.ekf import (
    ErrorStateEKF,
    blocks_to_dense,
    cross_cov_to_dense,
    discretize_taylor,
    jacobian_to_dense,
    merge_models,
    model_to_dense,
    predict_dense,
    update_correlated_dense,
    van_loan,
)
from navbench.estimation.so3 import skew
from navbench.protocols import AidingResult, ErrorLayout, ErrorModel

LAYOUT18 = ErrorLayout().extended((("omega", 3),))
DT = 0.02  # s, the paper's filter interval (50 Hz)

try:
    import numba  # noqa: F401

    BACKENDS = ("numpy", "numba")
except ImportError:  # the package works without numba; its backend's tests are skipped
    BACKENDS = ("numpy",)


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    """Run a test with every filter built on the given backend (through the module default)."""
    monkeypatch.setattr(ekf_module, "DEFAULT_BACKEND", request.param)
    return request.param


def assert_rel(actual, desired, rel, err_msg=""):
    """|actual − desired| ≤ rel · max|desired| per run (norm-wise relative: entries near zero are not singled out)."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    scale = np.abs(desired).reshape(desired.shape[0], -1).max(axis=1)
    err = np.abs(actual - desired).reshape(desired.shape[0], -1).max(axis=1)
    assert np.all(err <= rel * scale), f"{err_msg} worst relative error {np.max(err / scale):.3g} > {rel:g}"


def random_spd(rng, n_runs, n, cond=1e3):
    """SPD matrices with eigenvalues log-spread over ``cond`` (so the tests see realistic conditioning)."""
    q, _ = np.linalg.qr(rng.normal(size=(n_runs, n, n)))
    eig = np.exp(rng.uniform(0, np.log(cond), size=(n_runs, n)))
    return (q * eig[:, None, :]) @ q.transpose(0, 2, 1)


def ins_model(n_runs, seed=0, omega=True):
    """The paper's INS error model (eq. 3) about random attitudes, plus dense ``omega`` rows (embedded VD)."""
    rng = np.random.default_rng(seed)
    mat_eb = Rotation.random(n_runs, random_state=seed).as_matrix()
    f_e = np.einsum("nij,nj->ni", mat_eb, np.array([0.2, -0.1, -9.8]) + rng.normal(0, 0.5, (n_runs, 3)))  # |f| ≈ 10
    eye = np.eye(3)
    F = {
        ("pos", "vel"): eye,
        ("vel", "att"): -skew(f_e),
        ("vel", "bias_acc"): -mat_eb,
        ("att", "bias_gyro"): -mat_eb,
    }
    G = {("vel", "acc"): mat_eb, ("att", "gyro"): mat_eb, ("bias_acc", "acc_rw"): -eye, ("bias_gyro", "gyro_rw"): -eye}
    psd = {"acc": np.full(3, 1e-3**2), "gyro": np.full((n_runs, 3), 1e-4**2), "acc_rw": np.full(3, 1e-8),
           "gyro_rw": np.full(3, 1e-10)}
    if omega:
        # Angular-rate dynamics of a damped vehicle: |∂ω̇/∂ω| ~ 2 /s, couplings to v, λ, b_ω of order 0.3-1.
        F[("omega", "vel")] = rng.normal(0, 0.3, (n_runs, 3, 3))
        F[("omega", "att")] = rng.normal(0, 0.3, (n_runs, 3, 3))
        F[("omega", "bias_gyro")] = rng.normal(0, 1.0, (n_runs, 3, 3))
        F[("omega", "omega")] = rng.normal(0, 0.3, (n_runs, 3, 3)) - 2 * eye
        G[("omega", "vd")] = eye
        G[("omega", "gyro")] = rng.normal(0, 1.0, (n_runs, 3, 3))  # a noise that drives two row blocks
        psd["vd"] = np.full(3, 1e-4)
    return ErrorModel(F, G, psd)


def ins_P0(n_runs, seed=1):
    std = np.array([5, 5, 5, 0.5, 0.5, 0.5, 0.02, 0.02, 0.02, 0.1, 0.1, 0.1, 0.08, 0.08, 0.08, 0.05, 0.05, 0.05])
    rng = np.random.default_rng(seed)
    corr = random_spd(rng, n_runs, 18, cond=30)
    d = 1 / np.sqrt(np.diagonal(corr, axis1=1, axis2=2))
    return corr * (d[:, :, None] * d[:, None, :]) * np.outer(std, std)


def aiding_result(n_runs, m, seed=2, blocks=("vel", "att", "bias_acc", "bias_gyro", "omega"), cross=("vel", "att"),
                  cross_scale=1e-3, valid=None):
    """A random residual of ``m`` rows with a consistent noise model: v = B w + v0, so M = Q_w Bᵀ, R = B Q_w Bᵀ + R0."""
    rng = np.random.default_rng(seed)
    H = {name: rng.normal(0, 1, (n_runs, m, 3)) for name in blocks}
    B = rng.normal(0, 1, (n_runs, m, 3 * len(cross)))
    q_w = cross_scale**2
    M = {name: q_w * B[:, :, 3 * i : 3 * i + 3].transpose(0, 2, 1) for i, name in enumerate(cross)}
    R = random_spd(rng, n_runs, m, cond=100) * 0.1 + q_w * B @ B.transpose(0, 2, 1)
    z = rng.normal(0, 1, (n_runs, m))
    valid = np.ones(n_runs, bool) if valid is None else valid
    return AidingResult(z=z, H=H, R=R, valid=valid, cross_cov=M)


# ---------------------------------------------------------------------------------------------------------------
# Dense predict / update against filterpy, one filter at a time
# ---------------------------------------------------------------------------------------------------------------


def test_predict_dense_matches_filterpy():
    rng = np.random.default_rng(10)
    n_runs, n = 7, 11
    x, P = rng.normal(size=(n_runs, n)), random_spd(rng, n_runs, n)
    Phi = np.eye(n) + 0.1 * rng.normal(size=(n_runs, n, n))
    Qd = random_spd(rng, n_runs, n) * 1e-3
    x_new, P_new = predict_dense(x, P, Phi, Qd)
    for run in range(n_runs):
        kf = KalmanFilter(dim_x=n, dim_z=1)
        kf.x, kf.P = x[run][:, None].copy(), P[run].copy()
        kf.predict(F=Phi[run], Q=Qd[run])
        # 1e-10 relative: a few hundred ulps of a triple product of well-scaled 11x11 matrices.
        assert_rel(x_new[run : run + 1], kf.x[:, 0][None], 1e-10)
        assert_rel(P_new[run : run + 1], kf.P[None], 1e-10)


@pytest.mark.parametrize("correlated", [True, False])
def test_update_dense_matches_filterpy(correlated):
    rng = np.random.default_rng(11)
    n_runs, n, m = 8, 12, 5
    x, P = rng.normal(size=(n_runs, n)), random_spd(rng, n_runs, n)
    H = rng.normal(size=(n_runs, m, n))
    R = random_spd(rng, n_runs, m, cond=10)
    M = 0.05 * rng.normal(size=(n_runs, n, m)) if correlated else None  # small enough that S stays SPD
    z = rng.normal(size=(n_runs, m))
    x_new, P_new, stats = update_correlated_dense(x, P, z, H, R, M)
    assert stats.applied.all()
    for run in range(n_runs):
        kf = KalmanFilter(dim_x=n, dim_z=m)
        kf.x, kf.P = x[run][:, None].copy(), P[run].copy()
        if correlated:
            kf.M = M[run]
            kf.update_correlated(z[run][:, None], R=R[run], H=H[run])
        else:
            kf.update(z[run][:, None], R=R[run], H=H[run])
        # 1e-10 relative: S has condition ≤ ~1e4 here, so a few hundred ulps after the solve.
        assert_rel(x_new[run : run + 1], kf.x[:, 0][None], 1e-10)
        assert_rel(P_new[run : run + 1], kf.P[None], 1e-10)
        assert_rel(stats.S[run : run + 1], kf.S[None], 1e-10)
        assert_rel(stats.innovation[run : run + 1], kf.y[:, 0][None], 1e-10)
        nis = kf.y[:, 0] @ np.linalg.solve(kf.S, kf.y[:, 0])
        assert abs(stats.nis[run] - nis) <= 1e-10 * nis


@pytest.mark.usefixtures("backend")
def test_block_update_matches_filterpy_correlated():
    """The filter's block-form update (H, M as blocks; m = 9 rows) equals filterpy's dense update_correlated."""
    n_runs, m = 6, 9
    result = aiding_result(n_runs, m)
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs))
    ekf.x[:] = np.random.default_rng(3).normal(0, 0.01, ekf.x.shape)  # as after a previous source's update
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    stats = ekf.update(result)
    H = jacobian_to_dense(result.H, LAYOUT18, m, n_runs)
    M = cross_cov_to_dense(result.cross_cov, LAYOUT18, m, n_runs)
    for run in range(n_runs):
        kf = KalmanFilter(dim_x=18, dim_z=m)
        kf.x, kf.P, kf.M = x0[run][:, None].copy(), P0[run].copy(), M[run]
        kf.update_correlated(result.z[run][:, None], R=result.R[run], H=H[run])
        # 1e-10 relative; P spans 25 m² to 1e-4 rad², the norm-wise criterion is set by the largest entries.
        assert_rel(ekf.x[run : run + 1], kf.x[:, 0][None], 1e-10)
        assert_rel(ekf.P[run : run + 1], kf.P[None], 1e-10)
        assert_rel(stats.S[run : run + 1], kf.S[None], 1e-10)
    # Symmetric to rounding after an update (the next predict symmetrises exactly).
    assert np.abs(ekf.P - ekf.P.transpose(0, 2, 1)).max() <= 1e-15 * np.abs(ekf.P).max()


# ---------------------------------------------------------------------------------------------------------------
# Discretisation
# ---------------------------------------------------------------------------------------------------------------


def _filterpy_van_loan(F, Qc, dt):
    """filterpy's Van Loan, one run at a time. It takes G with the noise scaling inside (unit white noise): G Gᵀ =
    Qc; Qc is only PSD, so G comes from its eigen-decomposition rather than a Cholesky factor."""
    out = []
    for F_run, Qc_run in zip(F, Qc):
        eig, vec = np.linalg.eigh(Qc_run)
        out.append(van_loan_discretization(F_run, vec * np.sqrt(np.clip(eig, 0, None)), dt))
    return np.stack([phi for phi, _ in out]), np.stack([qd for _, qd in out])


def test_van_loan_matches_filterpy():
    n_runs = 4
    F, Qc = model_to_dense(ins_model(n_runs), LAYOUT18, n_runs)
    phi, qd = van_loan(F, Qc, DT)
    phi_fp, qd_fp = _filterpy_van_loan(F, Qc, DT)
    # ~1e-12: both call scipy's expm on the same 36x36 block matrix (up to a sign convention); the Qd entries span
    # 1e-17..1e-6, hence the norm-wise relative criterion.
    assert_rel(phi, phi_fp, 1e-12)
    assert_rel(qd, qd_fp, 1e-12)


def test_taylor_discretisation_accuracy_and_order():
    """The fast series is within its stated bounds of filterpy's Van Loan at dt = 0.02 s, and its error falls as
    dt⁴."""
    n_runs = 16
    F, Qc = model_to_dense(ins_model(n_runs), LAYOUT18, n_runs)
    errors = {}
    for dt in (DT, DT / 2):
        phi_ex, qd_ex = _filterpy_van_loan(F, Qc, dt)
        phi, qd = discretize_taylor(F, Qc, dt)
        a = np.linalg.norm(F * dt, ord=2, axis=(1, 2))
        err_phi = np.linalg.norm(phi - phi_ex, ord=2, axis=(1, 2))
        err_qd = np.linalg.norm(qd - qd_ex, ord=2, axis=(1, 2))
        q = np.linalg.norm(Qc, ord=2, axis=(1, 2))
        # The module docstring's bounds (spectral norm is sub-multiplicative).
        assert np.all(err_phi <= a**4 * np.exp(a) / 24)
        assert np.all(err_qd <= q * dt * a**3 * np.exp(2 * a))
        errors[dt] = err_phi, err_qd
        if dt == DT:
            # Realistic F at 50 Hz (‖F dt‖ ≈ 0.2): Φ within 1e-5, Qd within 1e-4 of its own size.
            assert np.all(err_phi < 1e-5)
            assert np.all(err_qd < 1e-4 * np.linalg.norm(qd_ex, ord=2, axis=(1, 2)))
    # Order: the local error of a series exact through dt³ shrinks 2⁴ = 16x when dt halves (a missing A³ term or a
    # wrong dt³ noise term would give 8x). Allow 12..20 for the higher-order terms at these step sizes.
    for coarse, fine in zip(errors[DT], errors[DT / 2]):
        ratio = coarse / fine
        assert np.all((ratio > 12) & (ratio < 20)), ratio


def test_discretisation_of_nilpotent_ins_block_is_exact_in_phi():
    """Without ``omega`` the strapdown F is nilpotent (A⁴ = 0): the third-order Φ is exact."""
    n_runs = 5
    layout = ErrorLayout()
    F, Qc = model_to_dense(ins_model(n_runs, omega=False), layout, n_runs)
    phi_ex, _ = van_loan(F, Qc, DT)
    phi, _ = discretize_taylor(F, Qc, DT)
    assert_rel(phi, phi_ex, 1e-13)  # only rounding (expm's Padé is exact to ~1e-15 here)


# ---------------------------------------------------------------------------------------------------------------
# The block-sparse filter against its dense reference
# ---------------------------------------------------------------------------------------------------------------


def _dense_predict_reference(ekf, model, dt):
    F, Qc = model_to_dense(model, ekf.layout, ekf.n_runs)
    return predict_dense(ekf.x, ekf.P, *discretize_taylor(F, Qc, dt))


@pytest.mark.usefixtures("backend")
def test_block_predict_equals_dense_predict_ins():
    n_runs = 9
    model = ins_model(n_runs)
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs))
    ekf.x[:] = np.random.default_rng(4).normal(0, 0.1, ekf.x.shape)
    x_ref, P_ref = _dense_predict_reference(ekf, model, DT)
    ekf.predict(model, DT)
    assert_rel(ekf.x, x_ref, 1e-12)  # 1e-12: the same series, summed in another order
    assert_rel(ekf.P, P_ref, 1e-12)
    assert np.array_equal(ekf.P, ekf.P.transpose(0, 2, 1))  # exactly symmetric by construction


@pytest.mark.usefixtures("backend")
def test_block_predict_equals_dense_predict_mixed_block_sizes():
    """Blocks of sizes 1, 2, 4, 3, with F columns and G rows that are not contiguous, split noises, unbatched and
    batched blocks, and a model given as two parts (propagator rows + an aiding source's extra rows)."""
    layout = ErrorLayout((("a", 2), ("b", 1), ("c", 4), ("d", 3), ("e", 2)))
    rng = np.random.default_rng(5)
    n_runs = 6
    base = ErrorModel(
        F={("a", "b"): rng.normal(size=(2, 1)), ("b", "d"): rng.normal(size=(n_runs, 1, 3)),
           ("d", "a"): rng.normal(size=(n_runs, 3, 2)), ("a", "a"): rng.normal(size=(n_runs, 2, 2))},
        G={("b", "w1"): rng.normal(size=(1, 2)), ("d", "w2"): rng.normal(size=(n_runs, 3, 3))},
        psd={"w1": np.array([0.3, 0.1]), "w2": rng.uniform(0.1, 1, (n_runs, 3))},
    )
    extra = ErrorModel(
        F={("e", "e"): rng.normal(size=(n_runs, 2, 2)), ("e", "a"): rng.normal(size=(n_runs, 2, 2))},
        G={("e", "w1"): rng.normal(size=(n_runs, 2, 2))},
        psd={"w1": base.psd["w1"]},
    )
    P0 = random_spd(rng, n_runs, layout.size)
    ekf = ErrorStateEKF(layout, P0)
    ekf.x[:] = rng.normal(size=ekf.x.shape)
    x_ref, P_ref = _dense_predict_reference(ekf, merge_models([base, extra]), 0.1)
    ekf.predict([base, extra], 0.1)
    assert_rel(ekf.x, x_ref, 1e-12)
    assert_rel(ekf.P, P_ref, 1e-12)
    assert not ekf.diverged.any()


@pytest.mark.usefixtures("backend")
def test_random_walk_only_and_noise_free_models():
    """Closed forms: with F = 0, P grows by exactly Qc dt; with no noise, P ← ΦPΦᵀ."""
    layout = ErrorLayout((("a", 2), ("b", 3)))
    rng = np.random.default_rng(6)
    P0 = random_spd(rng, 3, 5)
    walk = ErrorModel(F={}, G={("b", "w"): np.eye(3)}, psd={"w": np.array([1.0, 2.0, 3.0])})
    ekf = ErrorStateEKF(layout, P0)
    ekf.predict(walk, 0.5)
    expected = P0.copy()
    expected[:, 2:, 2:] += np.diag([0.5, 1.0, 1.5])
    assert_rel(ekf.P, expected, 1e-15)  # one rounding per entry
    still = ErrorModel(F={("a", "b"): rng.normal(size=(2, 3))}, G={}, psd={})
    ekf = ErrorStateEKF(layout, P0)
    ekf.predict(still, 0.5)
    phi = np.eye(5)
    phi[:2, 2:] = still.F["a", "b"] * 0.5  # A² = 0 here, so the series is exact
    assert_rel(ekf.P, phi @ P0 @ phi.T, 1e-14)


def test_merge_models_rejects_conflicts():
    a = ErrorModel(F={("pos", "vel"): np.eye(3)}, G={}, psd={"w": np.ones(3)})
    with pytest.raises(ValueError, match="more than one model"):
        merge_models([a, a])
    b = ErrorModel(F={}, G={}, psd={"w": 2 * np.ones(3)})
    with pytest.raises(ValueError, match="two different PSDs"):
        merge_models([a, b])


def test_blocks_to_dense_places_blocks():
    layout = ErrorLayout((("a", 2), ("b", 3)))
    blk = np.arange(6.0).reshape(2, 3)
    dense = blocks_to_dense({("a", "b"): blk}, layout, layout, n_runs=2)
    assert dense.shape == (2, 5, 5)
    assert np.array_equal(dense[:, :2, 2:], np.broadcast_to(blk, (2, 2, 3)))
    assert np.count_nonzero(dense) == 2 * 5  # blk has one zero entry


# ---------------------------------------------------------------------------------------------------------------
# Batch behaviour: independence, validity, divergence
# ---------------------------------------------------------------------------------------------------------------


def _take_model(model, runs):
    """The sub-batch ``runs`` of a model: F, G blocks are batched when 3-D, PSDs when 2-D."""

    def take(blocks, batched_ndim):
        return {k: (v[runs] if np.ndim(v) == batched_ndim else v) for k, v in blocks.items()}

    return ErrorModel(take(model.F, 3), take(model.G, 3), take(model.psd, 2))


def _take_result(result, runs):
    return AidingResult(result.z[runs], {k: v[runs] for k, v in result.H.items()}, result.R[runs],
                        result.valid[runs], {k: v[runs] for k, v in result.cross_cov.items()})


def _cycles(ekf, models, results, n_steps=6):
    """Predict, two sources' updates, reset; returns the corrections and stats of every step."""
    out = []
    for step in range(n_steps):
        ekf.predict(models[step % len(models)], DT)
        stats = [ekf.update(res) for res in results[step % len(results)]]
        out.append((ekf.reset(), stats, ekf.x.copy(), ekf.P.copy()))
    return out


@pytest.mark.usefixtures("backend")
@pytest.mark.parametrize("chunk_runs", [0, 16])
def test_batch_independence(chunk_runs):
    """Run 17 alone equals run 17 inside a batch of 65, stepped whole or in chunks of ~16 runs."""
    n_runs = 65
    models = [ins_model(n_runs, seed=s) for s in (0, 1)]
    results = [[aiding_result(n_runs, 9, seed=10 + s), aiding_result(n_runs, 3, seed=20 + s, blocks=("pos",),
                                                                      cross=())] for s in (0, 1)]
    P0 = ins_P0(n_runs)
    full = _cycles(ErrorStateEKF(LAYOUT18, P0, chunk_runs=chunk_runs), models, results)
    run = [17]
    alone = _cycles(ErrorStateEKF(LAYOUT18, P0[run]), [_take_model(m, run) for m in models],
                    [[_take_result(r, run) for r in rs] for rs in results])
    for (dx_f, st_f, _, P_f), (dx_a, st_a, _, P_a) in zip(full, alone):
        # 1e-12: per-run arithmetic is the same; only reduction order inside vectorised loops may differ.
        assert_rel(P_f[run], P_a, 1e-12)
        for name in dx_f:
            assert_rel(dx_f[name][run], dx_a[name], 1e-12)
        for s_f, s_a in zip(st_f, st_a):
            assert abs(s_f.nis[run[0]] - s_a.nis[0]) <= 1e-12 * s_a.nis[0]


@pytest.mark.usefixtures("backend")
def test_invalid_runs_are_untouched():
    n_runs = 5
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs))
    ekf.predict(ins_model(n_runs), DT)
    valid = np.array([True, False, True, False, True])
    result = aiding_result(n_runs, 9, valid=valid)
    result.z[~valid] = np.nan  # an invalid run's residual must not be read
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    stats = ekf.update(result)
    assert np.array_equal(ekf.P[~valid], P0[~valid]) and np.array_equal(ekf.x[~valid], x0[~valid])
    assert not np.array_equal(ekf.P[valid], P0[valid])
    assert np.isnan(stats.nis[~valid]).all() and np.isfinite(stats.nis[valid]).all()
    assert np.isnan(stats.S[~valid]).all() and np.isnan(stats.innovation[~valid]).all()
    assert np.array_equal(stats.applied, valid) and not ekf.diverged.any()


def _run_with_bad(n_runs, bad_run, corrupt):
    """Cycles of a batch where ``corrupt(result_list, step)`` may spoil run ``bad_run``; returns ekf and history."""
    models = [ins_model(n_runs, seed=s) for s in (0, 1)]
    results = [[aiding_result(n_runs, 9, seed=30 + s)] for s in range(6)]
    for step, rs in enumerate(results):
        corrupt(rs, step)
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs))
    history = []
    for step in range(6):
        ekf.predict(models[step % 2], DT)
        P_predicted = ekf.P.copy()
        ekf.update(results[step][0])
        history.append((ekf.x.copy(), ekf.P.copy(), ekf.diverged.copy(), P_predicted))
        ekf.reset()
    return ekf, history


@pytest.mark.usefixtures("backend")
@pytest.mark.parametrize("kind", ["nan_measurement", "negative_variance"])
def test_divergent_run_is_flagged_frozen_and_isolated(kind):
    n_runs, bad, bad_step = 6, 2, 2

    def corrupt(rs, step):
        if step != bad_step:
            return
        if kind == "nan_measurement":
            rs[0].z[bad, 4] = np.nan  # valid stays True
        else:
            rs[0].R[bad, 3, 3] = -50.0  # a negative measurement variance: S is not positive definite

    ekf, hist = _run_with_bad(n_runs, bad, corrupt)
    _, clean = _run_with_bad(n_runs, bad, lambda rs, step: None)
    assert [bool(h[2][bad]) for h in hist] == [False] * bad_step + [True] * (6 - bad_step)
    assert not ekf.diverged[np.arange(n_runs) != bad].any()
    # Frozen: the failed update is not applied (the run keeps its predicted state of that step, x zero as after the
    # reset), and later predicts and updates leave it bit-identical.
    frozen_P = hist[bad_step][3][bad]
    for x, P, _, P_predicted in hist[bad_step:]:
        assert np.array_equal(P[bad], frozen_P) and np.array_equal(P_predicted[bad], frozen_P)
        assert np.array_equal(x[bad], np.zeros(18))
    # The other runs are exactly what a batch without the incident gives.
    others = np.arange(n_runs) != bad
    for (x, P, _, _), (x_c, P_c, _, _) in zip(hist, clean):
        assert np.array_equal(P[others], P_c[others]) and np.array_equal(x[others], x_c[others])


@pytest.mark.usefixtures("backend")
def test_nan_in_error_model_freezes_only_that_run():
    n_runs, bad = 5, 3
    model, clean = ins_model(n_runs), ins_model(n_runs)
    model.F["omega", "att"] = model.F["omega", "att"].copy()
    model.F["omega", "att"][bad, 1, 2] = np.nan  # e.g. the embedded VD model blew up in one run
    ekf, ref = ErrorStateEKF(LAYOUT18, ins_P0(n_runs)), ErrorStateEKF(LAYOUT18, ins_P0(n_runs))
    P_before = ekf.P.copy()
    ekf.predict(model, DT)
    ref.predict(clean, DT)
    assert ekf.diverged.tolist() == [False, False, False, True, False]
    assert np.array_equal(ekf.P[bad], P_before[bad])
    others = np.arange(n_runs) != bad
    assert np.array_equal(ekf.P[others], ref.P[others])
    ekf.predict(clean, DT)  # frozen: a later, healthy model does not move it either
    assert np.array_equal(ekf.P[bad], P_before[bad])


@pytest.mark.usefixtures("backend")
def test_negative_initial_variance_is_flagged_at_construction():
    P0 = ins_P0(3)
    P0[1, 5, 5] = -1.0
    ekf = ErrorStateEKF(LAYOUT18, P0)
    assert ekf.diverged.tolist() == [False, True, False]
    P_bad = ekf.P[1].copy()
    ekf.predict(ins_model(3), DT)
    assert np.array_equal(ekf.P[1], P_bad)


@pytest.mark.usefixtures("backend")
def test_periodic_cholesky_check_flags_indefinite_P():
    """A P with positive variances but a correlation above one is caught by the Cholesky test, not the sign test."""
    n_runs = 4
    P0 = ins_P0(n_runs)
    P0[3, 0, 3] = P0[3, 3, 0] = 1.5 * np.sqrt(P0[3, 0, 0] * P0[3, 3, 3])  # |ρ(pos_n, vel_n)| = 1.5
    ekf = ErrorStateEKF(LAYOUT18, P0, pd_check_every=3)
    assert ekf.diverged[3]  # checked at construction too
    ekf2 = ErrorStateEKF(LAYOUT18, ins_P0(n_runs), pd_check_every=3)
    model = ins_model(n_runs)
    ekf2.P[3, 0, 3] = ekf2.P[3, 3, 0] = 1.5 * np.sqrt(ekf2.P[3, 0, 0] * ekf2.P[3, 3, 3])
    for _ in range(3):
        assert not ekf2.diverged.any()
        ekf2.predict(model, DT)
    assert ekf2.diverged.tolist() == [False, False, False, True]


@pytest.mark.usefixtures("backend")
def test_reset_returns_blocks_and_zeroes_x():
    n_runs = 3
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs))
    ekf.predict(ins_model(n_runs), DT)
    ekf.update(aiding_result(n_runs, 9))
    x = ekf.x.copy()
    dx = ekf.reset()
    assert list(dx) == list(LAYOUT18.names)
    assert np.array_equal(np.concatenate([dx[name] for name in LAYOUT18.names], axis=1), x)
    assert not ekf.x.any()


@pytest.mark.usefixtures("backend")
def test_block_P0_and_all_invalid_update():
    n_runs = 2
    P0 = {"pos": np.eye(3) * 25, "vel": np.eye(3) * 0.25, "att": np.eye(3) * 1e-4, "bias_acc": np.eye(3) * 0.01,
          "bias_gyro": np.eye(3) * 1e-3, "omega": np.broadcast_to(np.eye(3) * 1e-2, (n_runs, 3, 3))}
    ekf = ErrorStateEKF(LAYOUT18, P0)
    assert ekf.P.shape == (n_runs, 18, 18) and ekf.P[1, 17, 17] == 1e-2 and ekf.P[0, 0, 3] == 0
    P_before = ekf.P.copy()
    stats = ekf.update(aiding_result(n_runs, 4, valid=np.zeros(n_runs, bool)))
    assert np.array_equal(ekf.P, P_before) and np.isnan(stats.nis).all() and not stats.applied.any()


@pytest.mark.usefixtures("backend")
def test_chi_square_gate_rejects_only_the_outlier():
    """A gate at the 99.9 % chi-square quantile rejects a 50σ residual and leaves the other runs' update unchanged."""
    from scipy.stats import chi2

    from navbench.estimation.ekf import ErrorStateEKF
    from navbench.protocols import AidingResult, ErrorLayout

    layout = ErrorLayout((("pos", 3),))
    n = 4
    P0 = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    z = np.tile([0.5, -0.2, 0.1], (n, 1))
    z[2] = 50.0  # S = P + R = 2 I: NIS = 3·50²/2, far beyond any sensible gate
    H = {"pos": np.broadcast_to(np.eye(3), (n, 3, 3))}
    R = np.broadcast_to(np.eye(3), (n, 3, 3))
    gate = chi2.ppf(0.999, 3)
    gated_filter = ErrorStateEKF(layout, P0)
    stats = gated_filter.update(AidingResult(z=z, H=H, R=R, valid=np.ones(n, bool), gate=gate))
    plain = ErrorStateEKF(layout, P0)
    plain.update(AidingResult(z=z, H=H, R=R, valid=np.ones(n, bool)))
    assert stats.gated.tolist() == [False, False, True, False]
    assert stats.applied.tolist() == [True, True, False, True]
    np.testing.assert_array_equal(gated_filter.P[2], P0[2])  # the rejected run is untouched
    keep = [0, 1, 3]
    np.testing.assert_allclose(gated_filter.P[keep], plain.P[keep], rtol=0, atol=1e-15)
    np.testing.assert_allclose(gated_filter.x[keep], plain.x[keep], rtol=0, atol=1e-15)


@pytest.mark.usefixtures("backend")
@pytest.mark.parametrize("n_runs", [100, 300])
def test_the_gate_holds_for_every_run_count(n_runs):
    """The probe of issue #14: gate 10, z = 100 in every run. Every run is gated, at 100 runs (one numpy chunk) and
    at 300 (three chunks of the numpy backend, whose chunk results once lost the gate)."""
    from navbench.estimation.ekf import ErrorStateEKF
    from navbench.protocols import AidingResult, ErrorLayout

    layout = ErrorLayout((("pos", 3),))
    P0 = np.broadcast_to(np.eye(3), (n_runs, 3, 3)).copy()
    H = {"pos": np.broadcast_to(np.eye(3), (n_runs, 3, 3))}
    R = np.broadcast_to(np.eye(3), (n_runs, 3, 3))
    ekf = ErrorStateEKF(layout, P0)
    stats = ekf.update(AidingResult(z=np.full((n_runs, 3), 100.0), H=H, R=R, valid=np.ones(n_runs, bool), gate=10.0))
    assert stats.gated.all() and not stats.applied.any()
    np.testing.assert_array_equal(ekf.P, P0)


# ---------------------------------------------------------------------------------------------------------------
# Backends: the numba kernels against the numpy reference path
# ---------------------------------------------------------------------------------------------------------------

needs_numba = pytest.mark.skipif("numba" not in BACKENDS, reason="numba is not installed")
MIXED = ErrorLayout((("a", 1), ("b", 2), ("c", 3), ("d", 4), ("e", 3)))


def _mixed_models(n_runs, seed):
    """Two random models on blocks of sizes 1-4 (batched and unbatched blocks and PSDs, a noise driving two row
    blocks), one given as two parts, plus a copy of the first with a NaN in run 3 (a blown-up error model)."""
    rng = np.random.default_rng(seed)
    sizes = dict(MIXED.blocks)

    def blk(row, col, batched, scale=0.5):
        shape = (sizes[row], sizes.get(col, 0) or col)
        return rng.normal(0, scale, ((n_runs,) if batched else ()) + shape)

    models = []
    for _ in range(2):
        base = ErrorModel(
            F={("a", "b"): blk("a", "b", False), ("b", "d"): blk("b", "d", True), ("d", "a"): blk("d", "a", True),
               ("c", "c"): blk("c", "c", True), ("c", "e"): blk("c", "e", False), ("e", "d"): blk("e", "d", True)},
            G={("b", "w1"): blk("b", 2, False), ("d", "w2"): blk("d", 3, True), ("c", "w2"): blk("c", 3, True)},
            psd={"w1": rng.uniform(0.1, 1, 2), "w2": rng.uniform(0.1, 1, (n_runs, 3))},
        )
        extra = ErrorModel(F={("e", "e"): blk("e", "e", True) - np.eye(3)}, G={("e", "w3"): blk("e", 1, False)},
                           psd={"w3": np.array([0.2])})
        models.append([base, extra])
    bad = merge_models(models[0])
    bad.F["e", "d"] = bad.F["e", "d"].copy()
    bad.F["e", "d"][3, 1, 2] = np.nan
    return models + [bad]


def _mixed_results(n_runs, seed):
    """Three sources: correlated (m = 7, H on four blocks, M on two, one shared), plain (m = 1 on the size-1 block)
    and gated (m = 4; runs 2 and 9 are 1e6σ outliers far above the 99.9 % gate, the others far below it)."""
    from scipy.stats import chi2

    rng = np.random.default_rng(seed)
    sizes = dict(MIXED.blocks)
    valid = rng.uniform(size=n_runs) > 0.2
    corr = AidingResult(
        z=rng.normal(0, 1, (n_runs, 7)), H={k: rng.normal(0, 1, (n_runs, 7, sizes[k])) for k in ("a", "c", "d", "e")},
        R=random_spd(rng, n_runs, 7, cond=100) + np.eye(7),
        valid=valid, cross_cov={k: 0.05 * rng.normal(0, 1, (n_runs, sizes[k], 7)) for k in ("b", "d")},
    )
    plain = AidingResult(z=rng.normal(0, 1, (n_runs, 1)), H={"a": rng.normal(0, 1, (n_runs, 1, 1))},
                         R=np.full((n_runs, 1, 1), 0.5), valid=np.ones(n_runs, bool))
    z = 1e-3 * rng.normal(0, 1, (n_runs, 4))
    z[[2, 9]] = 1e6
    gated = AidingResult(z=z, H={"b": rng.normal(0, 1, (n_runs, 4, 2)), "d": rng.normal(0, 1, (n_runs, 4, 4))},
                         R=random_spd(rng, n_runs, 4, cond=10), valid=~valid | (np.arange(n_runs) % 3 == 0),
                         gate=chi2.ppf(0.999, 4))
    return [corr, plain, gated]


def _drive(backend, n_runs=23, n_steps=6, seed=40):
    """Cycles of predict (alternating models; the NaN model at step 2), three updates and a reset; at step 4 the
    correlated source gets a negative variance in run 5 (S not PD) and a NaN residual in a valid run 7."""
    models = _mixed_models(n_runs, seed)
    rng = np.random.default_rng(seed + 1)
    ekf = ErrorStateEKF(MIXED, random_spd(rng, n_runs, MIXED.size, cond=1e3), backend=backend, pd_check_every=4)
    ekf.x[:] = rng.normal(0, 0.1, ekf.x.shape)  # a non-zero x before the first predict: Φx is exercised
    history = []
    for step in range(n_steps):
        ekf.predict(models[2] if step == 2 else models[step % 2], 0.05)
        history.append(("predict", ekf.x.copy(), ekf.P.copy(), ekf.diverged.copy(), None))
        results = _mixed_results(n_runs, seed + 10 * step)
        if step == 4:
            results[0].R[5, 2, 2] = -50.0
            results[0].valid[7] = True
            results[0].z[7, 1] = np.nan
        for res in results:
            stats = ekf.update(res)
            history.append(("update", ekf.x.copy(), ekf.P.copy(), ekf.diverged.copy(), stats))
        dx = ekf.reset()
        history.append(("reset", np.concatenate(list(dx.values()), axis=1), ekf.P.copy(), ekf.diverged.copy(), None))
    return history


@needs_numba
def test_backends_agree_on_random_mixed_problems():
    """Blocks of sizes 1-4, masks, gating, divergence (NaN model, S not PD, NaN residual): the numba kernels give
    the numpy path's x, P, statistics and flags."""
    ref, fast = _drive("numpy"), _drive("numba")
    assert ref[-1][3].sum() >= 3  # runs 3, 5, 7 diverged along the way: the freeze paths ran
    gated_any = False
    for (what, x_r, P_r, div_r, st_r), (_, x_f, P_f, div_f, st_f) in zip(ref, fast):
        assert np.array_equal(div_r, div_f), what
        # 1e-12 relative: the same formulas summed in another order (and LAPACK's Cholesky against the kernel's);
        # P's condition ≤ ~1e4 here, so the differences stay at a few hundred ulps.
        assert_rel(x_f + 1.0, x_r + 1.0, 1e-12, what)  # + 1: x is often exactly zero (after a reset)
        assert_rel(P_f, P_r, 1e-12, what)
        if st_r is not None:
            assert np.array_equal(st_r.applied, st_f.applied) and np.array_equal(st_r.gated, st_f.gated)
            gated_any |= st_r.gated.any()
            for field in ("innovation", "S", "nis"):
                a, b = getattr(st_f, field), getattr(st_r, field)
                assert np.array_equal(np.isnan(a), np.isnan(b)), field
                ok = ~np.isnan(b)
                np.testing.assert_allclose(a[ok], b[ok], rtol=1e-12, atol=1e-12 * np.abs(b[ok]).max(), err_msg=field)
    assert gated_any


@needs_numba
@pytest.mark.parametrize("n_runs", [1, 37, 130])
def test_backends_agree_on_ins_layout(n_runs):
    """The 18-state INS + omega problem at run counts that leave a short last group of lanes (and N = 1)."""
    models = [ins_model(n_runs, seed=s) for s in (0, 1)]
    results = [aiding_result(n_runs, 9, seed=50 + s, valid=np.arange(n_runs) % 4 != 1) for s in range(4)]
    out = {}
    for backend in ("numpy", "numba"):
        ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs), backend=backend)
        hist = []
        for step in range(4):
            ekf.predict(models[step % 2], DT)
            stats = ekf.update(results[step])
            hist.append((ekf.x.copy(), ekf.P.copy(), stats.nis))
            ekf.reset()
        out[backend] = hist
    for (x_r, P_r, nis_r), (x_f, P_f, nis_f) in zip(out["numpy"], out["numba"]):
        assert_rel(P_f, P_r, 1e-12)  # 1e-12: as above; P spans 25 m² to 1e-6 rad²/s², norm-wise per run
        assert_rel(x_f, x_r, 1e-12)
        np.testing.assert_allclose(nis_f, nis_r, rtol=1e-12)  # NaN where not applied, in both


def test_backend_choice():
    assert ErrorStateEKF(LAYOUT18, ins_P0(2), backend="numpy").backend == "numpy"
    with pytest.raises(ValueError, match="unknown EKF backend"):
        ErrorStateEKF(LAYOUT18, ins_P0(2), backend="cuda")
    default = ErrorStateEKF(LAYOUT18, ins_P0(2)).backend
    assert default == ("numba" if "numba" in BACKENDS else "numpy")


@needs_numba
def test_numba_backend_rejects_wrongly_shaped_blocks():
    """The kernels do not check bounds: shapes are checked before they run."""
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(3), backend="numba")
    model = ins_model(3)
    model.F["omega", "att"] = model.F["omega", "att"][:, :, :2]
    with pytest.raises(ValueError, match="shape"):
        ekf.predict(model, DT)
    with pytest.raises(ValueError):
        ekf.update(aiding_result(4, 9))  # 4 runs for a filter of 3


@pytest.mark.usefixtures("backend")
def test_writes_into_P_and_x_take_effect():
    """``.P`` is one array: in-place writes and assignments reach the next predict (numba: the lazily synchronised
    runs-last copy), and the array holds the new P when read after it. Oracle: the dense predict on the edited P."""
    n_runs = 37
    model = ins_model(n_runs)
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs))
    P = ekf.P
    assert ekf.P is P
    P[3] *= 2.0  # in place, through the array that .P returned
    ekf.x[5] = 0.01
    F, Qc = model_to_dense(model, LAYOUT18, n_runs)
    x_ref, P_ref = predict_dense(ekf.x, ekf.P, *discretize_taylor(F, Qc, DT))
    ekf.predict(model, DT)
    assert ekf.P is P
    assert_rel(ekf.P, P_ref, 1e-12)  # 1e-12: the same series summed in another order (as the tests above)
    assert_rel(ekf.x + 1.0, x_ref + 1.0, 1e-12)  # + 1: x is zero in most runs
    ekf.P = ins_P0(n_runs, seed=9)  # assignment copies into the filter's array
    x_ref, P_ref = predict_dense(ekf.x, ekf.P, *discretize_taylor(F, Qc, DT))
    ekf.predict(model, DT)
    assert_rel(ekf.P, P_ref, 1e-12)
    assert_rel(ekf.x + 1.0, x_ref + 1.0, 1e-12)


@needs_numba
def test_numba_backend_rejects_wrongly_shaped_aiding_blocks():
    """The update kernel does not check bounds: the packer checks H, M and R shapes before it runs."""
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(3), backend="numba")
    for field, key in (("H", "att"), ("cross_cov", "vel")):
        result = aiding_result(3, 9)
        getattr(result, field)[key] = getattr(result, field)[key][:, :2]
        with pytest.raises(ValueError, match="shape"):
            ekf.update(result)
    result = aiding_result(3, 9)
    with pytest.raises(ValueError, match="shape"):
        ekf.update(AidingResult(z=result.z, H=result.H, R=result.R[:, :8, :8], valid=result.valid,
                                cross_cov=result.cross_cov))
    assert not ekf.diverged.any()


def _three_cycles(model, result, n_runs):
    """A numba-backend filter through three predict, update, reset cycles of ``model`` and ``result``: the filter
    and, per cycle, the correction, P, the NIS and S."""
    ekf = ErrorStateEKF(LAYOUT18, ins_P0(n_runs), backend="numba")
    hist = []
    for _ in range(3):
        ekf.predict(model, DT)
        stats = ekf.update(result)
        hist.append((np.concatenate(list(ekf.reset().values()), axis=1), ekf.P.copy(), stats.nis, stats.S))
    return ekf, hist


@needs_numba
def test_numba_broadcast_blocks_match_their_copies():
    """A block broadcast over the runs (stride 0: how the USBL and magnetometer sources hand over R, and some H) is
    packed as it is (the packer reads the one copy for every run), or from one copy by the plan's conversion
    (``_f64``). Oracle: the same values materialised per run; the packed numbers are the same, so x, P and the
    statistics must agree bit for bit. A broadcast of the wrong run count is still refused."""
    n_runs = 37  # two groups of lanes, the second short (pad lanes)
    model, res = ins_model(n_runs), aiding_result(n_runs, 9, seed=3)

    def spread(block, copy):
        out = np.broadcast_to(block[0], block.shape)
        return out.copy() if copy else out

    out = []
    for copy in (False, True):
        F = {**model.F, ("omega", "att"): spread(model.F["omega", "att"], copy)}
        mdl = ErrorModel(F, model.G, model.psd)
        result = AidingResult(z=res.z, H={**res.H, "att": spread(res.H["att"], copy)}, R=spread(res.R, copy),
                              valid=res.valid, cross_cov={**res.cross_cov, "vel": spread(res.cross_cov["vel"], copy)})
        ekf, hist = _three_cycles(mdl, result, n_runs)
        out.append(hist)
    for got, want in zip(*out):
        for a, b in zip(got, want):
            assert np.array_equal(a, b)
    assert ekf_module._f64(spread(res.R, False), n_runs).shape == (9, 9)  # the conversion's one-copy path
    wrong = AidingResult(z=res.z, H=res.H, R=np.broadcast_to(res.R[0], (n_runs + 1, 9, 9)), valid=res.valid,
                         cross_cov=res.cross_cov)
    with pytest.raises(ValueError, match="shape"):
        ekf.update(wrong)


@needs_numba
def test_numba_blocks_of_any_dtype_and_layout_are_packed_as_they_come():
    """The packers take the blocks as they come (numba types them; ``_f64``'s docstring): float32, a strided view,
    an F-ordered copy, read-only arrays. Oracle: the same values as C-contiguous float64 arrays (the float32 ones
    rounded to float32 first), so x, P and the statistics must agree bit for bit, without the plan falling back to
    converting. A block numba cannot take (a nested list, a PSD as a list) makes that plan convert every block from
    then on, with the same numbers."""
    n_runs = 37
    model, res = ins_model(n_runs), aiding_result(n_runs, 9, seed=4)
    as32 = {"F": ("omega", "att"), "H": "att"}  # the blocks handed over as float32
    model.F[as32["F"]] = model.F[as32["F"]].astype(np.float32).astype(float)
    res.H[as32["H"]] = res.H[as32["H"]].astype(np.float32).astype(float)

    def strided(a):  # the same values, not contiguous
        out = np.concatenate([a, a], axis=-1)[..., : a.shape[-1]]
        assert not out.flags.c_contiguous
        return out

    def read_only(a):
        a = a.copy()
        a.setflags(write=False)
        return a

    def nested(a):
        return a.tolist()

    def variant(how):
        F, G, psd = dict(model.F), dict(model.G), dict(model.psd)
        H, M, R = dict(res.H), dict(res.cross_cov), res.R
        if how == "as they come":
            F[as32["F"]], F["omega", "vel"] = F[as32["F"]].astype(np.float32), strided(F["omega", "vel"])
            F["omega", "omega"] = np.asfortranarray(F["omega", "omega"])
            G["omega", "gyro"] = read_only(G["omega", "gyro"])
            H[as32["H"]], M["vel"], R = H[as32["H"]].astype(np.float32), strided(M["vel"]), read_only(R)
        elif how == "untypable":
            psd["acc"], H["vel"] = nested(psd["acc"]), nested(H["vel"])
        return ErrorModel(F, G, psd), AidingResult(z=res.z, H=H, R=R, valid=res.valid, cross_cov=M)

    out = {}
    for how in ("C float64", "as they come", "untypable"):
        mdl, result = variant(how)
        ekf, hist = _three_cycles(mdl, result, n_runs)
        plans = (*ekf._predict_plans.values(), *ekf._update_plans.values())
        assert [plan._convert for plan in plans] == [how == "untypable"] * 2, how
        out[how] = hist
    for how in ("as they come", "untypable"):
        for got, want in zip(out[how], out["C float64"]):
            for a, b in zip(got, want):
                assert np.array_equal(a, b), how


def test_nees_against_the_explicit_inverse(backend):
    """``ekf.nees(dx)`` = dxᵀ P⁻¹ dx per run against scipy's inverse of each P (an independent formula), on SPD
    matrices of condition 1e6 (realistic: variances span ~1e-10 to 1e2 in the filter) and on an indefinite and a
    singular P (the numba backend then leaves Cholesky for LU, as np.linalg.solve: the same number, not NaN; the
    singular one is not finite, and no exception). Diverged runs give NaN. Tolerance: the explicit inverse of a
    condition-1e6 matrix is good to ~1e-10 relative. P is read, not changed."""
    from scipy.linalg import inv

    rng = np.random.default_rng(11)
    n_runs, n = 9, LAYOUT18.size
    P = random_spd(rng, n_runs, n, cond=1e6)
    P[1] = P[1] - 1.5 * np.eye(n) * np.linalg.eigvalsh(P[1])[0]  # indefinite: one eigenvalue −0.5·λmin
    flat = np.diag(np.r_[np.ones(n - 1), 0.0])
    P[2] = flat  # singular
    ekf = ErrorStateEKF(LAYOUT18, P.copy(), pd_check_every=0)
    ekf.diverged[:] = False  # the constructor's PD check flags the two on purpose; the NEES must not care
    ekf.diverged[4] = True
    dx = rng.normal(size=(n_runs, n))
    P = ekf.P.copy()  # as the filter holds it (symmetrised)
    got = ekf.nees(dx)
    assert np.isnan(got[4])
    for r in (0, 1, 3, 5, 6, 7, 8):
        want = dx[r] @ inv(P[r]) @ dx[r]
        assert abs(got[r] - want) <= 1e-9 * abs(want), (r, got[r], want)
    assert got[1] < 0.0 or got[1] > 0.0  # the indefinite one: a finite number, whatever its sign
    assert not np.isfinite(got[2])
    np.testing.assert_array_equal(ekf.P, P)  # read only
