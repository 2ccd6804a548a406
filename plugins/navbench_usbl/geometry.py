"""Noise-free inverted-USBL geometry (paper eq. 8), shared by the USBL sensor and the USBL aiding source.

Every function broadcasts over leading axes: positions ``(..., 3)`` (m, ``e`` frame), attitudes ``mat_eb``
``(..., 3, 3)``; receivers ``receivers_b`` are the array's ``M`` receiver positions in ``b`` ``(M, 3)`` (m, relative
to the IMU). Outputs gain an ``M`` (receivers) or ``P = M(M − 1)/2`` (pairs) axis before the core dimension.

Receiver ``i`` sees the transponder at ``ρ_i = s − p − R b_i`` (eq. 8, ``e`` frame); its range is ``|ρ_i|`` and the
range difference of arrival of pair ``(i, j)`` is ``rdoa_ij = |ρ_i| − |ρ_j|``, pairs in lexicographic order
``(0,1), (0,2), (0,3), (1,2), (1,3), (2,3)`` for four receivers.

Bearing: the transponder direction ``d_b = Rᵀ(s − p) − o_b`` seen from a point ``o_b`` of the array (the USBL
sensor uses the receivers' centroid) is described by azimuth ``az = atan2(d_y, d_x)`` ∈ (−π, π] (from body x
towards starboard) and elevation ``el = atan2(−d_z, √(d_x² + d_y²))`` ∈ [−π/2, π/2] (positive towards body −z,
i.e. above the vehicle when it is level), so that ``d_b / |d_b| = [cos el cos az, cos el sin az, −sin el]`` — the
x axis of ZYX Euler angles (roll 0, pitch el, yaw az): pointing the body x axis at the transponder.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from navbench.errors import ConfigError


def receiver_pairs(n_receivers: int) -> tuple[tuple[int, int], ...]:
    """The RDOA pairs ``(i, j)``, ``i < j``, in lexicographic order (``rdoa_ij = range_i − range_j``)."""
    return tuple(combinations(range(n_receivers), 2))


def difference_matrix(n_receivers: int) -> np.ndarray:
    """``D`` (P, M) with ``rdoa = D @ ranges``: row ``(i, j)`` is ``e_i − e_j``."""
    pairs = receiver_pairs(n_receivers)
    mat = np.zeros((len(pairs), n_receivers))
    rows = np.arange(len(pairs))
    mat[rows, [i for i, _ in pairs]] = 1.0
    mat[rows, [j for _, j in pairs]] = -1.0
    return mat


def lever_arms_e(mat_eb: np.ndarray, receivers_b: np.ndarray) -> np.ndarray:
    """``R b_i`` (..., M, 3) m: the receivers' offsets from the IMU resolved in ``e``."""
    return np.einsum("...jk,mk->...mj", mat_eb, receivers_b)


def relative_positions_e(transponder_e: np.ndarray, pos_e: np.ndarray, mat_eb: np.ndarray,
                         receivers_b: np.ndarray) -> np.ndarray:
    """``ρ_i = s − p − R b_i`` (..., M, 3) m, eq. (8): the transponder relative to each receiver, in ``e``."""
    to_transponder_e = np.asarray(transponder_e, dtype=float) - np.asarray(pos_e, dtype=float)
    return to_transponder_e[..., None, :] - lever_arms_e(mat_eb, receivers_b)


def ranges(transponder_e: np.ndarray, pos_e: np.ndarray, mat_eb: np.ndarray, receivers_b: np.ndarray) -> np.ndarray:
    """``|ρ_i|`` (..., M) m: receiver-to-transponder ranges."""
    return np.linalg.norm(relative_positions_e(transponder_e, pos_e, mat_eb, receivers_b), axis=-1)


def range_differences(ranges_m: np.ndarray) -> np.ndarray:
    """``rdoa_ij = range_i − range_j`` (..., P) m from ranges (..., M), pairs of :func:`receiver_pairs`."""
    pairs = receiver_pairs(ranges_m.shape[-1])
    first = [i for i, _ in pairs]
    second = [j for _, j in pairs]
    return ranges_m[..., first] - ranges_m[..., second]


def range_jacobians(transponder_e: np.ndarray, pos_e: np.ndarray, mat_eb: np.ndarray,
                    receivers_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range sensitivities at the estimate ``(p̂, R̂)`` to the errors ``δp = p̂ − p`` and ``δλ`` (``R̃(δλ) = R̂Rᵀ``).

    With ``u_i = ρ̂_i / |ρ̂_i|`` and ``a_i = R̂ b_i``, the true range is ``|ρ_i| ≈ |ρ̂_i| + u_iᵀ δp + (a_i × u_i)ᵀ δλ``
    (from ``ρ_i ≈ ρ̂_i + δp − [a_i×] δλ``, the linearised eq. 8), so a residual ``z = range_meas − |ρ̂|`` has
    ``H_pos = u_iᵀ`` and ``H_att = (a_i × u_i)ᵀ``. Returns ``(H_pos, H_att)``, each (..., M, 3); the RDOA rows are
    ``difference_matrix(M) @ H``.
    """
    lever_e = lever_arms_e(mat_eb, receivers_b)
    to_transponder_e = np.asarray(transponder_e, dtype=float) - np.asarray(pos_e, dtype=float)
    rho_e = to_transponder_e[..., None, :] - lever_e
    unit_e = rho_e / np.linalg.norm(rho_e, axis=-1, keepdims=True)
    return unit_e, np.cross(lever_e, unit_e)


def transponder_direction_b(transponder_e: np.ndarray, pos_e: np.ndarray, mat_eb: np.ndarray,
                            origin_b: np.ndarray) -> np.ndarray:
    """``d_b = Rᵀ(s − p) − o_b`` (..., 3) m: the transponder seen from the array point ``o_b``, in ``b``."""
    to_transponder_e = np.asarray(transponder_e, dtype=float) - np.asarray(pos_e, dtype=float)
    return np.einsum("...ji,...j->...i", mat_eb, to_transponder_e) - np.asarray(origin_b, dtype=float)


def bearing(transponder_e: np.ndarray, pos_e: np.ndarray, mat_eb: np.ndarray, origin_b: np.ndarray) -> np.ndarray:
    """``[elevation, azimuth]`` (..., 2) rad of the transponder direction in ``b`` (definition in the module doc)."""
    d_b = transponder_direction_b(transponder_e, pos_e, mat_eb, origin_b)
    elevation = np.arctan2(-d_b[..., 2], np.hypot(d_b[..., 0], d_b[..., 1]))
    azimuth = np.arctan2(d_b[..., 1], d_b[..., 0])
    return np.stack([elevation, azimuth], axis=-1)


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped to [−π, π) (for azimuth residuals and noisy azimuths)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def bearing_direction(bearing_rad: np.ndarray) -> np.ndarray:
    """Unit direction ``[cos el cos az, cos el sin az, −sin el]`` (..., 3) from ``[elevation, azimuth]`` (..., 2) rad.

    The inverse of :func:`bearing` up to the range; periodic in the azimuth, so a wrapped azimuth gives the same
    vector.
    """
    el, az = bearing_rad[..., 0], bearing_rad[..., 1]
    cos_el = np.cos(el)
    return np.stack([cos_el * np.cos(az), cos_el * np.sin(az), -np.sin(el)], axis=-1)


def spherical_jacobian(range_m: np.ndarray, bearing_rad: np.ndarray) -> np.ndarray:
    """``∂(r u)/∂(r, el, az)`` (..., 3, 3) of the vector ``r u(el, az)`` (:func:`bearing_direction`); columns r, el, az.

    At ``el = ±π/2`` the azimuth column is zero (the azimuth is then undefined and carries no position).
    """
    el, az = bearing_rad[..., 0], bearing_rad[..., 1]
    r = np.asarray(range_m, dtype=float)
    sin_el, cos_el, sin_az, cos_az = np.sin(el), np.cos(el), np.sin(az), np.cos(az)
    d_range = np.stack([cos_el * cos_az, cos_el * sin_az, -sin_el], axis=-1)
    d_el = r[..., None] * np.stack([-sin_el * cos_az, -sin_el * sin_az, -cos_el], axis=-1)
    d_az = r[..., None] * np.stack([-cos_el * sin_az, cos_el * cos_az, np.zeros_like(el)], axis=-1)
    return np.stack([d_range, d_el, d_az], axis=-1)


def array_spread_m2(receivers_b: np.ndarray, origin_b: np.ndarray) -> float:
    """``mean_i |b_i − o_b|²`` (m²): the receivers' mean squared distance from the array point ``o_b``."""
    offsets = np.asarray(receivers_b, dtype=float) - np.asarray(origin_b, dtype=float)
    return float(np.mean(np.sum(offsets**2, axis=-1)))


def centroid_range(ranges_m: np.ndarray, receivers_b: np.ndarray) -> np.ndarray:
    """Range (..., ) m from the receivers' centroid ``c`` to the transponder, from the receiver ranges (..., M).

    With ``δ_i = b_i − c`` (``Σ δ_i = 0``) and ``d`` the centroid-to-transponder vector in ``b``,
    ``r_i² = |d − δ_i|² = |d|² − 2 dᵀδ_i + |δ_i|²``, so ``|d| = √(mean r_i² − mean |δ_i|²)`` exactly, whatever the
    direction (the plain mean of the ranges is off by ``mean(|δ_i|² − (uᵀδ_i)²)/(2r)``, ~1e-4 m at 200 m). NaN where
    the radicand is not positive (a transponder inside the array, or NaN ranges).
    """
    receivers_b = np.asarray(receivers_b, dtype=float)
    spread = array_spread_m2(receivers_b, receivers_b.mean(axis=0))
    radicand = np.mean(np.square(ranges_m), axis=-1) - spread
    return np.sqrt(np.where(radicand > 0.0, radicand, np.nan))


__all__ = [
    "array_spread_m2",
    "bearing",
    "bearing_direction",
    "centroid_range",
    "difference_matrix",
    "lever_arms_e",
    "range_differences",
    "range_jacobians",
    "ranges",
    "receiver_pairs",
    "relative_positions_e",
    "spherical_jacobian",
    "transponder_direction_b",
    "wrap_angle",
]


def require_usbl(sensor_model, sensor_id: str, source: str, needs: tuple[str, ...]):
    """``sensor_model`` itself if it has the USBL attributes ``needs``; else a one-line ConfigError naming the key
    (``aiding.<source>.sensor``) and the sensor the source was pointed at."""
    missing = [name for name in needs if not hasattr(sensor_model, name)]
    if missing:
        raise ConfigError(f"aiding.{source}.sensor = {sensor_id!r}: not a USBL sensor (it has no "
                          f"{', '.join(missing)}); point it at a [sensors.usbl]-like table")
    return sensor_model
