"""Batched SO(3) helpers. Every function broadcasts over leading axes: vectors ``(..., 3)``, matrices ``(..., 3, 3)``.

Rotation vectors ``xi`` map to matrices by paper eq. (7) (Rodrigues):
``R(xi) = I + sin|xi|/|xi| [xi×] + (1 − cos|xi|)/|xi|² [xi×]²``; small angles use Taylor series so the functions are
smooth and exact to machine precision at and near zero. Euler angles are (roll, pitch, yaw), ZYX order, with
``mat_eb = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` — scipy's ``Rotation.from_euler("ZYX", [yaw, pitch, roll])``.
"""

from __future__ import annotations

import numpy as np

# Below this angle (rad) the Rodrigues coefficients switch to their Taylor series. At 1e-4 the series truncation
# (θ^6 terms) is below 1e-25, and the closed form is still accurate to ~1e-8 relative there, so either is exact in
# float64 at the switch point.
_SMALL_ANGLE = 1e-4


def skew(vec: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v×]`` such that ``skew(v) @ u == cross(v, u)``. ``(..., 3) -> (..., 3, 3)``."""
    vec = np.asarray(vec, dtype=float)
    out = np.zeros(vec.shape + (3,), dtype=vec.dtype)
    x, y, z = vec[..., 0], vec[..., 1], vec[..., 2]
    out[..., 0, 1], out[..., 0, 2] = -z, y
    out[..., 1, 0], out[..., 1, 2] = z, -x
    out[..., 2, 0], out[..., 2, 1] = -y, x
    return out


def _rodrigues_coefficients(theta_sq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``a = sin θ / θ`` and ``b = (1 − cos θ) / θ²`` from ``θ²``, series-safe near zero."""
    theta = np.sqrt(theta_sq)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta_sq / 6.0 + theta_sq**2 / 120.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta_sq / 24.0 + theta_sq**2 / 720.0, (1.0 - np.cos(safe)) / safe**2)
    return a, b


def exp_so3(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector, paper eq. (7). ``(..., 3) -> (..., 3, 3)``.

    Assembled as ``(1 − b θ²) I + a [ξ×] + b ξ ξᵀ`` (``[ξ×]² = ξξᵀ − θ² I``): cheaper than 3x3 matrix products.
    """
    rotvec = np.asarray(rotvec, dtype=float)
    theta_sq = np.einsum("...i,...i->...", rotvec, rotvec)
    a, b = _rodrigues_coefficients(theta_sq)
    out = (b[..., None] * rotvec)[..., :, None] * rotvec[..., None, :]
    diag = 1.0 - b * theta_sq
    for i in range(3):
        out[..., i, i] += diag
    ax, ay, az = (a[..., None] * rotvec)[..., 0], (a[..., None] * rotvec)[..., 1], (a[..., None] * rotvec)[..., 2]
    out[..., 0, 1] -= az
    out[..., 0, 2] += ay
    out[..., 1, 0] += az
    out[..., 1, 2] -= ax
    out[..., 2, 0] -= ay
    out[..., 2, 1] += ax
    return out


_VEE_ROW, _VEE_COL = np.array([2, 0, 1]), np.array([1, 2, 0])


def log_so3(mat: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (inverse of :func:`exp_so3`), angle in [0, π]: ``(..., 3, 3) -> (..., 3)``.

    Uses the antisymmetric part (angle by atan2) away from π, and the symmetric part near π where the antisymmetric
    part vanishes.
    """
    mat = np.asarray(mat, dtype=float)
    trace = np.trace(mat, axis1=-2, axis2=-1)
    cos_theta = np.clip(0.5 * (trace - 1.0), -1.0, 1.0)
    # (R₂₁ − R₁₂, R₀₂ − R₂₀, R₁₀ − R₀₁) by two gathers; the norm as np.linalg.norm forms it (√Σx², the same bits)
    # without its argument handling: this runs at every recorded step.
    vee = 0.5 * (mat[..., _VEE_ROW, _VEE_COL] - mat[..., _VEE_COL, _VEE_ROW])  # = sin θ · axis
    sin_theta = np.sqrt(np.add.reduce(vee * vee, axis=-1))
    # atan2 is well conditioned at every angle, unlike arccos near 0 and π.
    theta = np.arctan2(sin_theta, cos_theta)
    small = theta < _SMALL_ANGLE
    # Away from π: axis·θ = vee · θ / sin θ (θ/sin θ → 1 + θ²/6 for small θ).
    scale = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, sin_theta))
    rotvec = vee * scale[..., None]
    near_pi = theta > np.pi - 1e-3
    if near_pi.any():
        # R = I + (1 − cos θ) [n×]² = cos θ I + (1 − cos θ) n nᵀ  (sin θ ≈ 0): take n from the largest diagonal entry.
        sym = (mat[near_pi] + np.swapaxes(mat[near_pi], -1, -2)) / 2.0
        nn = (sym - cos_theta[near_pi][..., None, None] * np.eye(3)) / (1.0 - cos_theta[near_pi])[..., None, None]
        idx = np.argmax(np.diagonal(nn, axis1=-2, axis2=-1), axis=-1)
        col = np.take_along_axis(nn, idx[..., None, None].repeat(3, axis=-1), axis=-2)[..., 0, :]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        # Choose the sign consistent with the (small) antisymmetric part.
        sign = np.where(np.einsum("...i,...i->...", axis, vee[near_pi]) < 0.0, -1.0, 1.0)
        rotvec[near_pi] = axis * (sign * theta[near_pi])[..., None]
    return rotvec


def left_jacobian_so3(rotvec: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3), ``J(ξ) = I + (1 − cos θ)/θ² [ξ×] + (θ − sin θ)/θ³ [ξ×]²`` (θ = |ξ|):
    ``exp(ξ + δ) = exp(J(ξ) δ) exp(ξ) + O(δ²)``, and the translation part of SE₂(3)'s exponential. ``(..., 3) ->
    (..., 3, 3)``."""
    return _jacobian(rotvec, inverse=False)


def left_jacobian_inv_so3(rotvec: np.ndarray) -> np.ndarray:
    """Inverse of :func:`left_jacobian_so3`, ``I − ½[ξ×] + (1 − (θ/2) cot(θ/2))/θ² [ξ×]²`` (θ < 2π).
    ``(..., 3) -> (..., 3, 3)``."""
    return _jacobian(rotvec, inverse=True)


# The Jacobians' coefficients cancel (θ − sin θ against θ³) more than Rodrigues'; below θ² = 1e-3 they use 4-term
# series, whose first omitted terms are below 1e-19 there, and above it the closed forms lose at most ~1e-12 relative.
_JACOBIAN_SERIES_THETA_SQ = 1e-3


def _jacobian_coefficients(theta_sq: np.ndarray, inverse: bool) -> tuple[np.ndarray, np.ndarray]:
    """The coefficients of ``[ξ×]`` and ``[ξ×]²`` in the left Jacobian (or its inverse) from ``θ²``."""
    s = theta_sq
    small = s < _JACOBIAN_SERIES_THETA_SQ
    t = np.sqrt(np.where(small, 1.0, s))  # a safe θ where the series is used
    half_sin = np.sin(0.5 * t)
    if inverse:
        first = np.full_like(s, -0.5)
        second = np.where(small, 1.0 / 12.0 + s / 720.0 + s**2 / 30240.0 + s**3 / 1209600.0,
                          (1.0 - 0.5 * t * np.cos(0.5 * t) / half_sin) / t**2)
    else:
        first = np.where(small, 0.5 - s / 24.0 + s**2 / 720.0 - s**3 / 40320.0, 2.0 * half_sin**2 / t**2)
        second = np.where(small, 1.0 / 6.0 - s / 120.0 + s**2 / 5040.0 - s**3 / 362880.0, (t - np.sin(t)) / t**3)
    return first, second


def _jacobian(rotvec: np.ndarray, inverse: bool) -> np.ndarray:
    rotvec = np.asarray(rotvec, dtype=float)
    first, second = _jacobian_coefficients(np.einsum("...i,...i->...", rotvec, rotvec), inverse)
    k = skew(rotvec)
    return np.eye(3) + first[..., None, None] * k + second[..., None, None] * (k @ k)


def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``u × v`` of ``(..., 3)`` vectors, written out (np.cross costs several times more on small batches)."""
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    out[..., 0] = u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1]
    out[..., 1] = u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2]
    out[..., 2] = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    return out


def _series_apply(rotvec, vec, first, second) -> np.ndarray:
    """``u + c₁ ξ × u + c₂ ξ × (ξ × u)``: a function of ``[ξ×]`` applied to vectors without forming matrices."""
    xu = cross(rotvec, vec)
    return vec + first[..., None] * xu + second[..., None] * cross(rotvec, xu)


def rotate(rotvec: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """``exp_so3(rotvec) @ vec`` for ``(..., 3)`` rotation vectors and vectors, without the matrices."""
    rotvec, vec = np.asarray(rotvec, dtype=float), np.asarray(vec, dtype=float)
    return _series_apply(rotvec, vec, *_rodrigues_coefficients(np.einsum("...i,...i->...", rotvec, rotvec)))


def left_jacobian_apply(rotvec: np.ndarray, vec: np.ndarray, inverse: bool = False) -> np.ndarray:
    """``left_jacobian_so3(rotvec) @ vec`` (its inverse's with ``inverse=True``) for ``(..., 3)`` arrays."""
    rotvec, vec = np.asarray(rotvec, dtype=float), np.asarray(vec, dtype=float)
    theta_sq = np.einsum("...i,...i->...", rotvec, rotvec)
    return _series_apply(rotvec, vec, *_jacobian_coefficients(theta_sq, inverse))


def orthonormalize(mat: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (polar decomposition) of a nearly orthonormal ``(..., 3, 3)`` matrix.

    One Newton–Schulz step ``R (3I − RᵀR) / 2`` squares the orthogonality error, which is what a strapdown
    mechanisation needs after each closed-form update (errors ~1e-15 stay ~1e-15). Matrices far from orthonormal
    (error > 1e-3) go through the SVD instead; the choice is made per matrix, so a batch's results never depend on
    its other members.
    """
    mat = np.asarray(mat, dtype=float)
    gram = np.swapaxes(mat, -1, -2) @ mat
    out = 0.5 * mat @ (3.0 * np.eye(3) - gram)
    far = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1)) >= 1e-3
    if np.any(far):
        u, _, vt = np.linalg.svd(mat[far])
        det = np.linalg.det(u @ vt)
        u[..., :, 2] *= np.sign(det)[..., None]
        out[far] = u @ vt
    return out


def euler_from_mat(mat_eb: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in rad of ``mat_eb = Rz(yaw) Ry(pitch) Rx(roll)``. ``(..., 3, 3) -> (..., 3)``.

    Yaw and roll in ``(−π, π]``, pitch in ``[−π/2, π/2]``.
    """
    mat_eb = np.asarray(mat_eb, dtype=float)
    roll = np.arctan2(mat_eb[..., 2, 1], mat_eb[..., 2, 2])
    pitch = -np.arcsin(np.clip(mat_eb[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(mat_eb[..., 1, 0], mat_eb[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def mat_from_euler(euler: np.ndarray) -> np.ndarray:
    """``mat_eb = Rz(yaw) Ry(pitch) Rx(roll)`` from (roll, pitch, yaw) in rad. ``(..., 3) -> (..., 3, 3)``."""
    euler = np.asarray(euler, dtype=float)
    cr, sr = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    cp, sp = np.cos(euler[..., 1]), np.sin(euler[..., 1])
    cy, sy = np.cos(euler[..., 2]), np.sin(euler[..., 2])
    out = np.empty(euler.shape[:-1] + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def angle_wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to ``(−π, π]``."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
