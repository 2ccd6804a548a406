"""Batched SO(3) helpers against scipy's Rotation (an independent implementation)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from navbench.estimation import so3

RNG = np.random.default_rng(20140101)


def random_rotvecs(n, max_angle=np.pi):
    axes = RNG.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * RNG.uniform(0.0, max_angle, size=(n, 1))


def test_skew_is_cross_product():
    a, b = RNG.normal(size=(2, 50, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", so3.skew(a), b), np.cross(a, b), rtol=0, atol=1e-15)


@pytest.mark.parametrize("max_angle", [np.pi - 1e-6, 1e-3, 1e-6, 1e-9])
def test_exp_matches_scipy_including_small_angles(max_angle):
    rotvec = random_rotvecs(200, max_angle)
    # 1e-14: a few ulps of entries of magnitude <= 1; both sides are correctly rounded closed forms or series.
    np.testing.assert_allclose(so3.exp_so3(rotvec), Rotation.from_rotvec(rotvec).as_matrix(), rtol=0, atol=1e-14)


def test_exp_of_zero_is_identity_and_broadcasts():
    assert np.array_equal(so3.exp_so3(np.zeros(3)), np.eye(3))
    assert so3.exp_so3(np.zeros((4, 5, 3))).shape == (4, 5, 3, 3)


@pytest.mark.parametrize("max_angle", [np.pi - 1e-2, 1e-5])
def test_log_inverts_exp(max_angle):
    rotvec = random_rotvecs(200, max_angle)
    # Near zero the log is exact to ~1e-16 absolute; elsewhere arccos-based angle loses up to ~1e-8 relative only
    # when sin θ ≈ 0, which these angles avoid, so 1e-12 is generous and still fails on any formula error.
    np.testing.assert_allclose(so3.log_so3(so3.exp_so3(rotvec)), rotvec, rtol=0, atol=1e-12)


def test_log_near_pi_matches_scipy_up_to_sign():
    rotvec = random_rotvecs(100, 1.0) / np.linalg.norm(random_rotvecs(100, 1.0), axis=1, keepdims=True)
    rotvec = rotvec / np.linalg.norm(rotvec, axis=1, keepdims=True) * (np.pi - 1e-5)
    mats = Rotation.from_rotvec(rotvec).as_matrix()
    out = so3.log_so3(mats)
    # At θ → π the vector is defined up to sign; exp of the result must reproduce the matrix (θ near π: the axis is
    # recovered from the symmetric part, accurate to ~sqrt(eps)·, hence 1e-7).
    np.testing.assert_allclose(so3.exp_so3(out), mats, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.pi - 1e-5, atol=1e-7)


def test_orthonormalize_projects_onto_so3():
    mats = Rotation.from_rotvec(random_rotvecs(100)).as_matrix()
    noisy = mats + 1e-6 * RNG.normal(size=mats.shape)
    out = so3.orthonormalize(noisy)
    gram = np.swapaxes(out, 1, 2) @ out
    # The noise makes an orthogonality error e ≲ 1e-5; one Newton–Schulz step leaves O(e²) ≈ 1e-10.
    assert np.max(np.abs(gram - np.eye(3))) < 1e-9
    assert np.max(np.abs(out - mats)) < 1e-5  # stays at the nearest rotation, within the noise size
    far = mats * 1.5  # far from orthonormal: SVD path
    np.testing.assert_allclose(so3.orthonormalize(far), mats, atol=1e-12)
    # The path is chosen per matrix: a far-off member does not change the others' results.
    mixed = noisy.copy()
    mixed[0] = far[0]
    np.testing.assert_array_equal(so3.orthonormalize(mixed)[1:], out[1:])


def test_euler_round_trip_and_scipy_convention():
    euler = np.column_stack(
        [RNG.uniform(-np.pi, np.pi, 300), RNG.uniform(-1.5, 1.5, 300), RNG.uniform(-np.pi, np.pi, 300)]
    )
    mats = so3.mat_from_euler(euler)
    expected = Rotation.from_euler("ZYX", euler[:, ::-1]).as_matrix()
    np.testing.assert_allclose(mats, expected, atol=1e-14)
    np.testing.assert_allclose(so3.euler_from_mat(mats), euler, atol=1e-12)


def test_angle_wrap():
    np.testing.assert_allclose(so3.angle_wrap(np.array([3 * np.pi, -3 * np.pi / 2, 0.1])), [np.pi, np.pi / 2, 0.1])


@pytest.mark.parametrize("max_angle", [1e-6, 0.03, 0.04, 3.0])
def test_left_jacobian_against_finite_differences_of_exp(max_angle):
    # J(ξ) is defined by exp(ξ + δ) exp(ξ)ᵀ = exp(J(ξ) δ) + O(δ²): central differences of log(exp(ξ ± h e_i) exp(ξ)ᵀ)
    # give its columns with an O(h²) ≈ 1e-12 error (h = 1e-6), far below the 1e-8 tolerance; the angles straddle the
    # series switch (θ² = 1e-3, θ ≈ 0.032).
    xi = random_rotvecs(20, max_angle)
    h = 1e-6
    num = np.empty((20, 3, 3))
    for i in range(3):
        step = np.zeros(3)
        step[i] = h
        plus = so3.log_so3(so3.exp_so3(xi + step) @ np.swapaxes(so3.exp_so3(xi), 1, 2))
        minus = so3.log_so3(so3.exp_so3(xi - step) @ np.swapaxes(so3.exp_so3(xi), 1, 2))
        num[:, :, i] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(so3.left_jacobian_so3(xi), num, atol=1e-8)
    np.testing.assert_allclose(so3.left_jacobian_inv_so3(xi) @ so3.left_jacobian_so3(xi),
                               np.broadcast_to(np.eye(3), (20, 3, 3)), atol=1e-13)


def test_left_jacobian_is_the_translation_part_of_the_se23_exponential():
    # SE₂(3): exp of the 5x5 algebra element [[ξ_R×, ξ_v, ξ_p], 0, 0] is [[exp(ξ_R), J ξ_v, J ξ_p], [0, 1, 0], ...]:
    # scipy's expm is the independent reference (Padé, ~1e-15).
    import scipy.linalg

    xi = random_rotvecs(5, 2.0)
    u, w = RNG.normal(size=(5, 3)), RNG.normal(size=(5, 3))
    for r in range(5):
        alg = np.zeros((5, 5))
        alg[:3, :3], alg[:3, 3], alg[:3, 4] = so3.skew(xi[r]), u[r], w[r]
        group = scipy.linalg.expm(alg)
        J = so3.left_jacobian_so3(xi[r])
        np.testing.assert_allclose(group[:3, :3], so3.exp_so3(xi[r]), atol=1e-13)
        np.testing.assert_allclose(group[:3, 3], J @ u[r], atol=1e-13)
        np.testing.assert_allclose(group[:3, 4], J @ w[r], atol=1e-13)


def test_the_matrix_free_forms_are_the_matrices_applied():
    xi = np.concatenate([random_rotvecs(10, 1e-5), random_rotvecs(10, 3.0)])
    u = RNG.normal(size=(20, 3))
    np.testing.assert_allclose(so3.rotate(xi, u), np.einsum("nij,nj->ni", so3.exp_so3(xi), u), atol=1e-14)
    np.testing.assert_allclose(so3.left_jacobian_apply(xi, u),
                               np.einsum("nij,nj->ni", so3.left_jacobian_so3(xi), u), atol=1e-14)
    np.testing.assert_allclose(so3.left_jacobian_apply(xi, u, inverse=True),
                               np.einsum("nij,nj->ni", so3.left_jacobian_inv_so3(xi), u), atol=1e-13)
    np.testing.assert_array_equal(so3.cross(xi, u), np.cross(xi, u))
