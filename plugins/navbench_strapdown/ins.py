"""Multirate strapdown INS (paper §II; Savage, *Strapdown Analytics* 2nd ed. §7.1–7.3), flat earth, constant gravity.

One call of :meth:`StrapdownINS.propagate` is one *moderate-speed* cycle ``m`` = ``[t_{m-1}, t_m]`` of length
``T = K h``; it consumes the ``K`` *high-speed* IMU increments ``Δα_l = ∫ω dt``, ``Δυ_l = ∫f dt`` (l = 1..K, each
over ``h``; bias-compensated here: ``Δα_l = Δθ_l − b̂_ω h``, ``Δυ_l = Δv_l − b̂_a h``, paper eqs. 1–2).

High-speed integrals, in the body frame ``B(m-1)`` of the cycle start (Savage's notation; ``α(t)``, ``υ(t)`` are
the partial sums since ``t_{m-1}`` and ``S_α = ∫α dt``, ``S_υ = ∫υ dt``)::

    coning     β_l      = β_{l-1}      + ½ (α_{l-1} + Δα_{l-1}/6) × Δα_l                      (Savage 7.1.1.1)
    sculling   Δv_scl,l = Δv_scl,l-1   + ½ [(α_{l-1} + Δα_{l-1}/6) × Δυ_l + (υ_{l-1} + Δυ_{l-1}/6) × Δα_l]
    scrolling  ΔR_scr,l = ΔR_scr,l-1   + ∫_l [Δv_scl + (α × υ − S_α × f + S_υ × ω)/6] dt      (Savage 7.3.3)

The "previous increment" terms come from modelling ω and f as linear in time over each pair of successive
intervals; the integral in the scrolling recursion is evaluated exactly under that same model (coefficients derived
symbolically; see :func:`cycle_integrals`, which is the readable loop over ``l``). The recursions are bilinear in
the increments, so :class:`StrapdownINS` runs that loop once, on unit increments, to get K x K coefficient matrices
(``β = Σ_ab B_ab Δα_a × Δα_b`` etc.) and then costs one stacked cross product per cycle for all runs.

Stateless by design: the previous increment of the first interval of a cycle would be the last one of the previous
cycle in a real-time system; here it is the one the linear-rate model implies, ``2 Δα_1 − Δα_2`` (``Δα_1`` when
``K = 1``: constant rate). For ``K = 2`` this makes the recursions equal to the classic two-sample forms
``β = ⅔ Δα_1 × Δα_2`` and ``Δv_scl = ⅔ (Δα_1 × Δυ_2 + Δυ_1 × Δα_2)`` (Miller 1983; Ignagni 1996), exact for a
linear rate and specific force. Keeping no state means ``propagate`` is a pure function of its arguments: sub-batches,
re-propagation and finite-difference checks all just work.

Moderate-speed update (closed form; ``φ = α + β``, ``θ = |α|``, ``R = mat_eb``)::

    R_m = R_{m-1} R(φ)                                                                   paper eq. (7)
    v_m = v_{m-1} + R_{m-1} Δv_SF + g T,    Δv_SF = υ + ΔvRot + Δv_scl
    p_m = p_{m-1} + v_{m-1} T + ½ g T² + R_{m-1} ΔR_SF,    ΔR_SF = S_υ + ΔRRot + ΔR_scr
    ΔvRot = (1 − cos θ)/θ² α × υ + (1 − sin θ/θ)/θ² α × (α × υ)                          (Savage 7.2.2.2)
    ΔRRot = (S_α × υ + α × S_υ)/6 + T [(θ − sin θ)/θ³ − 1/6] α × υ + T [(½ − (1 − cos θ)/θ²)/θ²] α × (α × υ)

``ΔvRot`` and ``ΔRRot`` are exact when ω and f are constant over the cycle (``∫ R(ω t) f dt`` in closed form); their
second-order parts are ``½ α × υ`` and ``(S_α × υ + α × S_υ)/6``, and the coning/sculling/scrolling terms carry the
second-order effect of ω and f varying inside the cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navbench.errors import ConfigError
from navbench.estimation.so3 import _SMALL_ANGLE as _SO3_SMALL_ANGLE
from navbench.estimation.so3 import exp_so3, log_so3, skew
from navbench.protocols import ErrorModel, ImuStep, NavState, SensorData, Truth
from navbench.units import DEG_PER_S, GRAVITY_LISBON, MG

__all__ = ["SECOND_ORDER_TERMS", "CycleIntegrals", "StrapdownINS", "cycle_integrals", "psd_from_sample_std"]

#: The second-order terms of the INS error dynamics that eq. (3) drops (:meth:`StrapdownINS.second_order_drift`):
#: ``attitude`` −½[δλ×]² R̂f̂ and ``bias_acc`` [δλ×] R̂ δb_a in δv̇, ``bias_gyro`` ½[δλ×] R̂ δb_ω in δλ̇.
SECOND_ORDER_TERMS = ("attitude", "bias_acc", "bias_gyro")

# Below θ² = 1e-3 (θ ≈ 0.032 rad) the coefficient functions use 4-term Taylor series: the first omitted term of
# sin θ/θ is θ⁸/9! ≈ 3e-18 there (the other series converge faster). Above it the cancelling closed forms
# (1 − sin θ/θ)/θ² and (½ − (1 − cos θ)/θ²)/θ² lose at most ~12 eps/θ² ≈ 3e-12 relative, on terms that are
# themselves O(θ²) corrections.
_SERIES_THETA_SQ = 1e-3


def psd_from_sample_std(sigma: float | np.ndarray, rate_hz: float) -> float | np.ndarray:
    """White-noise PSD of a sensor whose individual readings at ``rate_hz`` have standard deviation ``sigma``.

    A reading ``y = x + n`` sampled every ``dt = 1/rate_hz`` with ``std(n) = sigma`` integrates to increments with
    variance ``sigma² dt²``, which continuous white noise of PSD ``q`` gives over ``dt`` when ``q = sigma² dt``.
    Units: ``sigma`` in m/s² gives (m/s²)²/Hz; in rad/s gives (rad/s)²/Hz. Table II: 0.6 mg and 0.05 deg/s at 100 Hz.
    """
    psd = np.square(np.asarray(sigma, dtype=float)) / float(rate_hz)
    return psd if psd.ndim else float(psd)


def _rotation_coefficients(theta_sq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``sin θ/θ``, ``(1 − cos θ)/θ²``, ``(1 − sin θ/θ)/θ²``, ``(½ − (1 − cos θ)/θ²)/θ²`` from ``θ²`` (N,).

    Elementwise, so a run's coefficients never depend on the other runs of the batch.
    """
    s = theta_sq
    a = 1.0 - s / 6.0 * (1.0 - s / 20.0 * (1.0 - s / 42.0))
    b = 0.5 - s / 24.0 * (1.0 - s / 30.0 * (1.0 - s / 56.0))
    c = 1.0 / 6.0 - s / 120.0 * (1.0 - s / 42.0 * (1.0 - s / 72.0))
    e = 1.0 / 24.0 - s / 720.0 * (1.0 - s / 56.0 * (1.0 - s / 90.0))
    large = s >= _SERIES_THETA_SQ
    if np.any(large):
        theta = np.sqrt(s[large])
        sin_c = np.sin(theta) / theta
        one_minus_cos = 2.0 * np.sin(0.5 * theta) ** 2 / s[large]  # no cancellation, unlike 1 − cos θ
        a[large] = sin_c
        b[large] = one_minus_cos
        c[large] = (1.0 - sin_c) / s[large]
        e[large] = (0.5 - one_minus_cos) / s[large]
    return a, b, c, e


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross product of component-first arrays ``(3, ...)`` (broadcasting): one call for a whole stack of products."""
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    np.multiply(u[1], v[2], out=out[0])
    out[0] -= u[2] * v[1]
    np.multiply(u[2], v[0], out=out[1])
    out[1] -= u[0] * v[2]
    np.multiply(u[0], v[1], out=out[2])
    out[2] -= u[1] * v[0]
    return out


@dataclass
class CycleIntegrals:
    """The high-speed integrals of one moderate cycle (N, 3), in the cycle-start body frame ``B(m-1)``.

    alpha ``Σ Δα`` rad · beta coning rad · ups ``Σ Δυ`` m/s · scul sculling m/s · s_alpha ``∫α dt`` rad·s ·
    s_ups ``∫υ dt`` m · scrl scrolling m.
    """

    alpha: np.ndarray
    beta: np.ndarray
    ups: np.ndarray
    scul: np.ndarray
    s_alpha: np.ndarray
    s_ups: np.ndarray
    scrl: np.ndarray


def cycle_integrals(dalpha: np.ndarray, dups: np.ndarray, dt_high: float, corrections: bool = True) -> CycleIntegrals:
    """Savage's high-speed recursions over one cycle, written as the loop over the K intervals (reference form).

    dalpha, dups: bias-compensated increments (N, K, 3), rad and m/s; dt_high: ``h`` (s). ``corrections=False``
    gives plain integration: no coning, sculling or scrolling, trapezoidal ``S_α``, ``S_υ``.

    Per interval ``l`` (``α, υ, S_α, S_υ, Δv_scl`` are the values at the interval start; ``p`` marks the previous
    increment), with ω and f linear over the intervals ``l − 1, l``, the increments are exact (derived
    symbolically)::

        Δβ     = ½ (α + Δα_p/6) × Δα
        ΔΔv_scl = ½ [(α + Δα_p/6) × Δυ + (υ + Δυ_p/6) × Δα]
        ΔS_α   = h (α + 5/12 Δα + 1/12 Δα_p)                          (likewise ΔS_υ)
        ΔR_scr = h Δv_scl + h/6 α × υ − 1/6 S_α × Δυ + 1/6 S_υ × Δα
                 + h (13/72 α × Δυ + 5/72 α × Δυ_p + 17/72 υ × Δα + 1/72 υ × Δα_p)
                 + h (−7/720 Δα × Δυ − 13/720 Δα × Δυ_p + 17/720 Δα_p × Δυ + 1/240 Δα_p × Δυ_p)

    :class:`StrapdownINS` does not call this per step: the recursions are bilinear in the increments, so it evaluates
    them once on unit increments and applies the resulting K x K coefficient matrices (:func:`_bilinear_coefficients`).
    """
    h = dt_high
    n_runs, n_steps, _ = dalpha.shape
    alpha, ups, beta, scul, s_alpha, s_ups, scrl = (np.zeros((n_runs, 3)) for _ in range(7))
    if n_steps >= 2:  # the previous increment the linear-rate model implies for the first interval
        da_p, du_p = 2.0 * dalpha[:, 0] - dalpha[:, 1], 2.0 * dups[:, 0] - dups[:, 1]
    else:  # one increment per cycle: no rate-change information, assume a constant rate
        da_p, du_p = dalpha[:, 0], dups[:, 0]
    for l in range(n_steps):
        da, du = dalpha[:, l], dups[:, l]
        if corrections:
            scrl += (
                h * scul
                + h / 6.0 * np.cross(alpha, ups)
                - np.cross(s_alpha, du) / 6.0
                + np.cross(s_ups, da) / 6.0
                + h * np.cross(alpha, 13.0 / 72.0 * du + 5.0 / 72.0 * du_p)
                + h * np.cross(ups, 17.0 / 72.0 * da + 1.0 / 72.0 * da_p)
                + h * np.cross(da, -7.0 / 720.0 * du - 13.0 / 720.0 * du_p)
                + h * np.cross(da_p, 17.0 / 720.0 * du + 1.0 / 240.0 * du_p)
            )
            beta += 0.5 * np.cross(alpha + da_p / 6.0, da)
            scul += 0.5 * (np.cross(alpha + da_p / 6.0, du) + np.cross(ups + du_p / 6.0, da))
            s_alpha += h * (alpha + 5.0 / 12.0 * da + 1.0 / 12.0 * da_p)
            s_ups += h * (ups + 5.0 / 12.0 * du + 1.0 / 12.0 * du_p)
        else:
            s_alpha += h * (alpha + 0.5 * da)
            s_ups += h * (ups + 0.5 * du)
        alpha += da
        ups += du
        da_p, du_p = da, du
    return CycleIntegrals(alpha, beta, ups, scul, s_alpha, s_ups, scrl)


@dataclass(frozen=True)
class _BilinearCycle:
    """The cycle integrals as bilinear forms of the K increments (coefficients K x K, (K,)).

    ``β = Σ_ab coning_ab Δα_a × Δα_b``, ``Δv_scl = Σ_ab sculling_ab Δα_a × Δυ_b``,
    ``ΔR_scr + (S_α × υ + α × S_υ)/6 = Σ_ab position_ab Δα_a × Δυ_b``, ``S_υ = Σ_a s_weights_a Δυ_a``.
    """

    coning: np.ndarray
    sculling: np.ndarray
    position: np.ndarray
    s_weights: np.ndarray


def _bilinear_coefficients(n_steps: int, dt_high: float, corrections: bool) -> _BilinearCycle:
    """Evaluate :func:`cycle_integrals` on unit increments (x̂ in interval a, ŷ in interval b; x̂ × ŷ = ẑ)."""
    a_idx, b_idx = (idx.ravel() for idx in np.meshgrid(range(n_steps), range(n_steps), indexing="ij"))
    runs = np.arange(n_steps * n_steps)
    unit_x, unit_y = np.zeros((runs.size, n_steps, 3)), np.zeros((runs.size, n_steps, 3))
    unit_x[runs, a_idx, 0] = 1.0
    unit_y[runs, b_idx, 1] = 1.0
    # Δα = x̂ e_a + ŷ e_b: the coning quadratic form Σ_{i<j} B_ij Δα_i × Δα_j gives ẑ B_ab (a < b), −ẑ B_ba (a > b)
    # and 0 (a = b); that antisymmetric matrix counts each pair twice, hence the ½.
    both = unit_x + unit_y
    coning = 0.5 * cycle_integrals(both, np.zeros_like(both), dt_high, corrections).beta[:, 2]
    mixed = cycle_integrals(unit_x, unit_y, dt_high, corrections)
    rot = (np.cross(mixed.s_alpha, mixed.ups) + np.cross(mixed.alpha, mixed.s_ups)) / 6.0
    s_weights = cycle_integrals(unit_y[:n_steps], unit_y[:n_steps], dt_high, corrections).s_ups[:, 1]
    shape = (n_steps, n_steps)
    return _BilinearCycle(
        coning=coning.reshape(shape),
        sculling=mixed.scul[:, 2].reshape(shape),
        position=(mixed.scrl + rot)[:, 2].reshape(shape),
        s_weights=s_weights,
    )


def _compiled(name: str):
    """The compiled kernel ``name`` of :mod:`navbench_strapdown._kernels` (``propagate``: the cycle, ``correct``,
    ``error_model_blocks``, ``true_error``), or None without numba."""
    try:
        from navbench_strapdown import _kernels
    except ImportError:
        return None
    return getattr(_kernels, name)


_F64 = np.dtype(np.float64)


def _writable_f64(a) -> bool:
    """Whether ``a`` is a C-contiguous, writable float64 ndarray."""
    if type(a) is not np.ndarray or a.dtype is not _F64:  # (`is`: numpy's float64 dtype is a singleton)
        return False
    flags = a.flags
    return flags.c_contiguous and flags.writeable


def _in_place_ok(nav: NavState) -> bool:
    """The compiled correction writes the state's arrays in place: they must be C-contiguous float64 and writable.
    (Five calls in a row, not a generator over them: this runs at every filter step.)"""
    return (_writable_f64(nav.pos_e) and _writable_f64(nav.vel_e) and _writable_f64(nav.mat_eb)
            and _writable_f64(nav.bias_acc_b) and _writable_f64(nav.bias_gyro_b))


def _exp_so3_rows(phi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eq. (7) for run-major ``phi`` (N, 3) with its Rodrigues coefficients ``a, b`` (N,): ``(N, 3, 3)``.

    ``I + a [φ×] + b [φ×]² = (1 − b θ²) I + a [φ×] + b φ φᵀ``, assembled entrywise (cheaper than two batched
    matrix products for 3x3 stacks).
    """
    out = (b[:, None] * phi)[:, :, None] * phi[:, None, :]
    out.reshape(-1, 9)[:, ::4] += (1.0 - b * np.einsum("ni,ni->n", phi, phi))[:, None]
    ax, ay, az = (a[:, None] * phi).T
    out[:, 0, 1] -= az
    out[:, 0, 2] += ay
    out[:, 1, 0] += az
    out[:, 1, 2] -= ax
    out[:, 2, 0] -= ay
    out[:, 2, 1] += ax
    return out


class StrapdownINS:
    """Multirate strapdown INS (module docstring), batched over runs; implements :class:`navbench.protocols.Propagator`.

    Parameters
    ----------
    imu_rate_hz, update_rate_hz
        High-speed (IMU increment) and moderate-speed (filter) rates, Hz; their ratio ``K`` must be an integer.
    gravity_e
        Constant gravity in ``e`` (NED, so positive down), m/s².
    acc_noise_psd, gyro_noise_psd
        Accelerometer / gyro white-noise PSD, (m/s²)²/Hz and (rad/s)²/Hz; scalar or per axis (3,). Default: Table II
        (0.6 mg and 0.05 deg/s per 100 Hz reading) through :func:`psd_from_sample_std`.
    acc_bias_walk_psd, gyro_bias_walk_psd
        PSD of the bias random-walk drivers ``ḃ = n_b``, (m/s³)²/Hz and (rad/s²)²/Hz (the paper gives no value;
        0 = constant biases).
    acc_bias_prior_sd_mg, gyro_bias_prior_sd_dps
        The filter's prior 1σ of the bias errors per axis (mg, deg/s), its P₀ of ``δb_a``, ``δb_ω``. ``None``
        (default): matched to the simulated IMU's turn-on bias (Table II's "Bias" column). The paper gives no P₀ for
        the biases (Table III lists position, velocity and attitude only); the calibrated baseline sets it
        (``docs/decisions.md``, "Calibrated baseline").
    corrections
        ``False``: plain integration, without coning, sculling and scrolling (for comparisons).
    exact_rotation
        ``False``: second-order rotation compensation ``½ α × υ`` and ``(S_α × υ + α × S_υ)/6`` instead of the exact
        closed forms (for comparisons).
    second_order
        Diagnostic, outside the paper's filter: the second-order terms of the error dynamics whose expected value
        (given the filter's P) is added to the predicted error mean every step, a truncated second-order filter
        (Gelb, *Applied Optimal Estimation*, §6.1). Any of :data:`SECOND_ORDER_TERMS`; see :meth:`second_order_drift`.
    linearize_at
        ``"estimate"`` (the EKF, the paper's filter) or ``"truth"``: diagnostic, the error model's Jacobians taken
        at the true state and the truly bias-compensated readings (an "ideal EKF", which only a simulation can
        run). It separates the dynamics' linearisation error from every other cause of inconsistency.
    backend
        How :meth:`propagate` computes, not what: ``"numba"`` (a compiled kernel, :mod:`navbench_strapdown._kernels`)
        or ``"numpy"`` (the reference the tests hold the kernel to, 1e-12); ``None``: numba when it imports. The
        two agree to rounding (sums in another order).
    """

    def __init__(
        self,
        imu_rate_hz: float = 100.0,
        update_rate_hz: float = 50.0,
        gravity_e: tuple[float, float, float] | np.ndarray = (0.0, 0.0, GRAVITY_LISBON),
        acc_noise_psd: float | np.ndarray | None = None,
        gyro_noise_psd: float | np.ndarray | None = None,
        acc_bias_walk_psd: float | np.ndarray = 0.0,
        gyro_bias_walk_psd: float | np.ndarray = 0.0,
        acc_bias_prior_sd_mg: float | None = None,
        gyro_bias_prior_sd_dps: float | None = None,
        corrections: bool = True,
        exact_rotation: bool = True,
        second_order: tuple[str, ...] | list[str] = (),
        linearize_at: str = "estimate",
        backend: str | None = None,
    ) -> None:
        if imu_rate_hz <= 0 or update_rate_hz <= 0:
            raise ConfigError(f"imu_rate_hz and update_rate_hz must be > 0, got {imu_rate_hz}, {update_rate_hz}")
        ratio = imu_rate_hz / update_rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"imu_rate_hz / update_rate_hz must be a positive integer, got {imu_rate_hz} / {update_rate_hz}"
            )
        self.imu_rate_hz = float(imu_rate_hz)
        self.update_rate_hz = float(update_rate_hz)
        self.steps_per_update = int(round(ratio))
        self.dt_high = 1.0 / self.imu_rate_hz
        self.dt = self.steps_per_update * self.dt_high  #: s, moderate-speed interval T
        self.gravity_e = np.asarray(gravity_e, dtype=float).reshape(3)
        if acc_noise_psd is None:
            acc_noise_psd = psd_from_sample_std(0.6 * MG, 100.0)
        if gyro_noise_psd is None:
            gyro_noise_psd = psd_from_sample_std(0.05 * DEG_PER_S, 100.0)
        self.psd = {
            name: np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
            for name, value in (
                ("acc_noise", acc_noise_psd),
                ("gyro_noise", gyro_noise_psd),
                ("acc_bias_walk", acc_bias_walk_psd),
                ("gyro_bias_walk", gyro_bias_walk_psd),
            )
        }
        for name, value in self.psd.items():
            if np.any(value < 0) or not np.all(np.isfinite(value)):
                raise ConfigError(f"{name} PSD must be finite and >= 0, got {value}")
            value.flags.writeable = False
        for key, value in (("acc_bias_prior_sd_mg", acc_bias_prior_sd_mg),
                           ("gyro_bias_prior_sd_dps", gyro_bias_prior_sd_dps)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not 0.0 <= value < np.inf):
                raise ConfigError(f"propagator.strapdown.{key} = {value!r}: expected a finite number >= 0 (or leave "
                                  "it out to match the simulated IMU)")
        #: P₀ 1σ of the bias error blocks (m/s², rad/s); a block left out is matched to the simulated IMU.
        self.bias_prior_sd = {}
        if acc_bias_prior_sd_mg is not None:
            self.bias_prior_sd["bias_acc"] = float(acc_bias_prior_sd_mg) * MG
        if gyro_bias_prior_sd_dps is not None:
            self.bias_prior_sd["bias_gyro"] = float(gyro_bias_prior_sd_dps) * DEG_PER_S
        self.corrections = bool(corrections)
        self.exact_rotation = bool(exact_rotation)
        if isinstance(second_order, str) or not all(isinstance(t, str) for t in second_order):
            raise ConfigError(f"propagator.strapdown.second_order = {second_order!r}: expected a list of terms, any of "
                              f"{list(SECOND_ORDER_TERMS)}")
        unknown = [t for t in second_order if t not in SECOND_ORDER_TERMS]
        if unknown:
            raise ConfigError(f"propagator.strapdown.second_order: unknown term {unknown[0]!r}; expected any of "
                              f"{list(SECOND_ORDER_TERMS)}")
        if linearize_at not in ("estimate", "truth"):
            raise ConfigError(f"propagator.strapdown.linearize_at = {linearize_at!r}: expected 'estimate' (the EKF) "
                              "or 'truth' (the diagnostic ideal EKF)")
        #: Where the navigation loop evaluates :meth:`error_model`: "estimate" (EKF) or "truth" (diagnostic).
        self.linearize_at = linearize_at
        #: The second-order terms whose expected value enters the predicted error mean (diagnostic; empty: off).
        self.second_order = tuple(t for t in SECOND_ORDER_TERMS if t in second_order)
        self._cycle = _bilinear_coefficients(self.steps_per_update, self.dt_high, self.corrections)
        if backend not in (None, "numba", "numpy"):
            raise ConfigError(f"propagator.strapdown.backend = {backend!r}: expected 'numba' or 'numpy' (or leave it "
                              "out: numba when it imports)")
        self._kernel = _compiled("propagate") if backend in (None, "numba") else None
        self._correct_kernel = _compiled("correct") if self._kernel is not None else None
        self._error_model_kernel = _compiled("error_model_blocks") if self._kernel is not None else None
        self._true_error_kernel = _compiled("true_error") if self._kernel is not None else None
        if backend == "numba" and self._kernel is None:
            raise ConfigError("propagator.strapdown.backend = 'numba': numba does not import here; use 'numpy'")
        #: "numba" or "numpy": how :meth:`propagate` computes.
        self.backend = "numba" if self._kernel is not None else "numpy"
        self._identity = np.eye(3)
        self._identity.flags.writeable = False
        self._neg_identity = -np.eye(3)
        self._neg_identity.flags.writeable = False

    def __repr__(self) -> str:
        return (
            f"StrapdownINS(imu_rate_hz={self.imu_rate_hz:g}, update_rate_hz={self.update_rate_hz:g}, "
            f"corrections={self.corrections}, exact_rotation={self.exact_rotation})"
        )

    # -- propagation ---------------------------------------------------------------------------------------------

    def propagate(self, nav: NavState, dtheta_b: np.ndarray, dvel_b: np.ndarray) -> tuple[NavState, ImuStep]:
        """Advance ``nav`` (N runs) over one moderate cycle; returns the new state and what the INS saw.

        dtheta_b (N, K, 3) rad, dvel_b (N, K, 3) m/s: raw increments (bias not removed), K = ``steps_per_update``.
        ``nav`` is not modified. The returned :class:`ImuStep` has the mean bias-compensated rate ``α/T`` and specific
        force ``υ/T`` (N, 3).
        """
        n_runs, n_steps = nav.n_runs, self.steps_per_update
        dtheta_b = np.asarray(dtheta_b, dtype=float)
        dvel_b = np.asarray(dvel_b, dtype=float)
        if dtheta_b.shape != (n_runs, n_steps, 3) or dvel_b.shape != (n_runs, n_steps, 3):
            raise ValueError(
                f"increments must have shape (n_runs, K, 3) = {(n_runs, n_steps, 3)}; "
                f"got dtheta_b {dtheta_b.shape}, dvel_b {dvel_b.shape}"
            )
        h, T = self.dt_high, self.dt
        if self._kernel is not None:
            return self._propagate_compiled(nav, dtheta_b, dvel_b)
        # Bias compensation (paper eqs. 1–2) into one component-first (2, 3, K, N) array [Δα, Δυ], so that every
        # vector operation below runs on contiguous rows.
        inc = np.empty((2, 3, n_steps, n_runs))
        np.subtract(dtheta_b.transpose(2, 1, 0), (h * nav.bias_gyro_b).T[:, None, :], out=inc[0])
        np.subtract(dvel_b.transpose(2, 1, 0), (h * nav.bias_acc_b).T[:, None, :], out=inc[1])
        dalpha, dups = inc
        alpha, ups = inc.sum(axis=2)

        # All cross products of the cycle in one call: Δα_a × (Σ_b C_ab Δ·_b) for the coning, sculling and position
        # forms of _BilinearCycle, and Δα_a × υ, summed over a.
        cyc = self._cycle
        right = np.empty((3, 4, n_steps, n_runs))
        np.matmul(cyc.coning, dalpha, out=right[:, 0])
        np.matmul(cyc.sculling, dups, out=right[:, 1])
        np.matmul(cyc.position, dups, out=right[:, 2])
        right[:, 3] = ups[:, None, :]
        beta, scul, r_bilinear, a_x_u = _cross(dalpha[:, None], right).sum(axis=2).transpose(1, 0, 2)
        s_ups = cyc.s_weights @ dups
        phi = alpha + beta

        # Rodrigues coefficients of φ (eq. 7) and rotation-compensation coefficients of θ = |α|, in one call.
        theta_sq = np.stack((np.einsum("in,in->n", phi, phi), np.einsum("in,in->n", alpha, alpha)))
        coef_a, coef_b, coef_c, coef_e = _rotation_coefficients(theta_sq)
        if self.exact_rotation:
            a_x_a_x_u = alpha * np.einsum("in,in->n", alpha, ups) - ups * theta_sq[1]  # α × (α × υ)
            dv_sf = ups + coef_b[1] * a_x_u + coef_c[1] * a_x_a_x_u + scul
            dr_sf = s_ups + r_bilinear + T * ((coef_c[1] - 1.0 / 6.0) * a_x_u + coef_e[1] * a_x_a_x_u)
        else:
            dv_sf = ups + 0.5 * a_x_u + scul
            dr_sf = s_ups + r_bilinear

        # Into e with the cycle-start attitude: one batched product for both vectors, (N, 3, 3) @ (N, 3, 2).
        mat0 = nav.mat_eb
        both_e = mat0 @ np.stack((dv_sf, dr_sf), axis=-1).transpose(1, 0, 2)
        vel_e = nav.vel_e + both_e[..., 0] + self.gravity_e * T
        pos_e = nav.pos_e + nav.vel_e * T + (0.5 * T * T) * self.gravity_e + both_e[..., 1]

        mat = mat0 @ _exp_so3_rows(phi.T, coef_a[0], coef_b[0])
        # One Newton–Schulz step R (3I − RᵀR)/2 every cycle keeps RᵀR − I at rounding level (it squares the error).
        mat = mat @ (1.5 * self._identity - 0.5 * (mat.transpose(0, 2, 1) @ mat))

        new = NavState(pos_e, vel_e, mat, nav.bias_acc_b.copy(), nav.bias_gyro_b.copy())
        # Run-major and C-contiguous: ``alpha.T / T`` would inherit the transposed layout, and numpy's contractions
        # (einsum) take another summation path on such views than on a one-run batch, so a run's result would
        # depend on the size of its batch (by ~1e-16 per step, 1e-11 after a mission).
        imu = ImuStep(dtheta_b, dvel_b, np.ascontiguousarray(alpha.T) / T, np.ascontiguousarray(ups.T) / T, T)
        return new, imu

    def _propagate_compiled(self, nav: NavState, dtheta_b: np.ndarray, dvel_b: np.ndarray) -> tuple[NavState, ImuStep]:
        """:meth:`propagate` by the compiled kernel (the same formulas, one loop over the runs)."""
        n_runs, cyc = nav.n_runs, self._cycle
        empty, shape = np.empty, (n_runs, 3)  # (four calls: a generator of them cost 60 % more)
        pos, vel, omega, force, mat = empty(shape), empty(shape), empty(shape), empty(shape), empty((n_runs, 3, 3))
        f64 = np.ascontiguousarray
        # (The increments as they are, float arrays since propagate: the loop hands a step's slice of the whole
        # record, not contiguous at N > 1; the kernel reads it strided instead of two copies per step.)
        self._kernel(dtheta_b, dvel_b, f64(nav.bias_gyro_b, float), f64(nav.bias_acc_b, float),
                     f64(nav.pos_e, float), f64(nav.vel_e, float), f64(nav.mat_eb, float), cyc.coning, cyc.sculling,
                     cyc.position, cyc.s_weights, self.dt_high, self.dt, self.gravity_e, self.exact_rotation,
                     _SERIES_THETA_SQ, pos, vel, mat, omega, force)
        new = NavState(pos, vel, mat, nav.bias_acc_b.copy(), nav.bias_gyro_b.copy())
        return new, ImuStep(dtheta_b, dvel_b, omega, force, self.dt)

    # -- error model ---------------------------------------------------------------------------------------------

    def correct(self, nav: NavState, dx) -> None:
        """Direct feedback, paper eq. (7) and below: R̂⁺ = R̃ᵀ(δλ̂) R̂⁻, p̂⁺ = p̂⁻ − δp̂, … (in place); ``dx`` maps the
        base blocks to (N, 3). The numba backend does it in one compiled call on the same formulas."""
        if self._correct_kernel is not None and _in_place_ok(nav):
            # (The blocks as they are, float64: the filter's reset hands over column slices of one (N, n) array,
            # not contiguous at N > 1; the kernel reads them strided instead of five copies per step.)
            as_is = np.asarray
            self._correct_kernel(nav.pos_e, nav.vel_e, nav.mat_eb, nav.bias_acc_b, nav.bias_gyro_b,
                                 as_is(dx["pos"], float), as_is(dx["vel"], float), as_is(dx["att"], float),
                                 as_is(dx["bias_acc"], float), as_is(dx["bias_gyro"], float), _SO3_SMALL_ANGLE)
            return
        nav.pos_e -= dx["pos"]
        nav.vel_e -= dx["vel"]
        nav.mat_eb = exp_so3(-dx["att"]) @ nav.mat_eb  # R̃ᵀ(δλ) = R̃(−δλ)
        nav.bias_acc_b -= dx["bias_acc"]
        nav.bias_gyro_b -= dx["bias_gyro"]

    def true_error(self, nav: NavState, truth: Truth, index: int, inertial: SensorData) -> dict[str, np.ndarray]:
        """The error of ``nav`` against truth sample ``index`` in the paper's definition (eq. 3): δp = p̂ − p,
        δv = v̂ − v, δλ with R̃(δλ) = R̂ Rᵀ, δb = b̂ − b (the inertial sensor's true biases over the interval that
        ended at ``index``); {block: (N, 3)}. The numba backend forms them in one compiled call (the same formulas;
        δλ agrees with :func:`~navbench.estimation.so3.log_so3` to rounding), numpy with ``log_so3``."""
        bias_index = max(index - 1, 0)
        if self._true_error_kernel is not None and nav.mat_eb.dtype == np.float64:
            err = {block: np.empty((nav.n_runs, 3)) for block in ("pos", "vel", "att", "bias_acc", "bias_gyro")}
            near_pi = self._true_error_kernel(
                nav.pos_e, nav.vel_e, nav.mat_eb, nav.bias_acc_b, nav.bias_gyro_b, truth.pos_e[index],
                truth.vel_e[index], truth.mat_eb[index], inertial.truth["bias_acc_b"][:, bias_index],
                inertial.truth["bias_gyro_b"][:, bias_index], _SO3_SMALL_ANGLE, err["pos"], err["vel"], err["att"],
                err["bias_acc"], err["bias_gyro"])
            if not near_pi:
                return err
        return {
            "pos": nav.pos_e - truth.pos_e[index],
            "vel": nav.vel_e - truth.vel_e[index],
            "att": log_so3(nav.mat_eb @ truth.mat_eb[index].T),
            "bias_acc": nav.bias_acc_b - inertial.truth["bias_acc_b"][:, bias_index],
            "bias_gyro": nav.bias_gyro_b - inertial.truth["bias_gyro_b"][:, bias_index],
        }

    def error_model(self, nav: NavState, imu: ImuStep) -> ErrorModel:
        """Continuous-time error dynamics, paper eq. (3), in block form over the base error blocks.

        ``nav`` is the estimate at the *end* of the cycle ``imu`` describes (what :meth:`propagate` returned).
        R̂ and the specific force are taken at mid-cycle, ``R̂(t_m − T/2) ≈ R̂_m (I − ½[α×])`` with ``α = ω̄ T``, so
        that ``Φ = expm(F T)`` is second-order accurate (midpoint rule) rather than first-order.

        Derivation (errors estimate − truth; ``R̃ = R̂ Rᵀ ≈ I + [δλ×]``; compensated readings ``f̂ = f_raw − b̂_a =
        f − δb_a + n_a``, ``ω̂ = ω − δb_ω + n_ω`` with ``f_raw = f + b_a + n_a``; truth ``ṗ = v``, ``v̇ = R f + g``,
        ``Ṙ = R [ω×]``, ``ḃ = n_b``; the INS integrates the same equations with hats)::

            δṗ = v̂ − v = δv
            δv̇ = R̂ f̂ − R f = (I + [δλ×]) R (f − δb_a + n_a) − R f ≈ [δλ×] R̂ f̂ − R̂ δb_a + R̂ n_a
               = −[(R̂ f̂)×] δλ − R̂ δb_a + R̂ n_a
            R̃̇ = R̂ [ω̂×] Rᵀ − R̂ [ω×] Rᵀ = R̂ [(ω̂ − ω)×] R̂ᵀ R̃ = [R̂ (−δb_ω + n_ω) ×] R̃
               ⇒ δλ̇ = −R̂ δb_ω + R̂ n_ω
            δḃ = 0 − ḃ = −n_b

        Returns F blocks ``(pos, vel) = I``, ``(vel, att) = −[(R̂ f̂)×]``, ``(vel, bias_acc) = (att, bias_gyro) = −R̂``;
        G blocks ``(vel, acc_noise) = (att, gyro_noise) = R̂``, ``(bias_*, *_bias_walk) = −I``; ``psd`` per noise (3,).
        Arrays are read-only and may be shared between blocks.
        """
        if self._error_model_kernel is not None:
            n = nav.mat_eb.shape[0]
            mat_mid, neg_mat, neg_force_x = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 3))
            f64 = np.ascontiguousarray
            self._error_model_kernel(f64(nav.mat_eb, float), f64(imu.omega_b, float), f64(imu.specific_force_b, float),
                                     float(imu.dt), mat_mid, neg_mat, neg_force_x)
        else:
            alpha = imu.omega_b * imu.dt
            mat_mid = nav.mat_eb - 0.5 * (nav.mat_eb @ skew(alpha))
            force_e = np.einsum("nij,nj->ni", mat_mid, imu.specific_force_b)
            neg_mat = -mat_mid
            neg_force_x = -skew(force_e)
        for arr in (mat_mid, neg_mat, neg_force_x):
            arr.flags.writeable = False
        F = {
            ("pos", "vel"): self._identity,
            ("vel", "att"): neg_force_x,
            ("vel", "bias_acc"): neg_mat,
            ("att", "bias_gyro"): neg_mat,
        }
        G = {
            ("vel", "acc_noise"): mat_mid,
            ("att", "gyro_noise"): mat_mid,
            ("bias_acc", "acc_bias_walk"): self._neg_identity,
            ("bias_gyro", "gyro_bias_walk"): self._neg_identity,
        }
        return ErrorModel(F=F, G=G, psd=dict(self.psd))

    def propagate_errors(self, nav: NavState, dtheta_b: np.ndarray, dvel_b: np.ndarray,
                         dx: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The exact (nonlinear, noise-free) error dynamics over one cycle, for ``S`` error samples per run: what a
        sigma-point filter propagates (optional :class:`~navbench.protocols.Propagator` capability).

        ``nav`` (N runs) is the estimate at the cycle's start, ``dtheta_b, dvel_b`` (N, K, 3) the cycle's raw
        increments, ``dx`` ``{base block: (N, S, 3)}`` errors (estimate − truth). Each sample's true-state hypothesis
        is ``x = nav ⊖ dx`` (:meth:`correct`: the state whose error is dx); it and the estimate are propagated with
        the same raw increments, each removing its own biases (a hypothesis's bias is the true bias), and the result
        is the error of the propagated estimate against each propagated hypothesis, in :meth:`true_error`'s
        definition: ``{block: (N, S, 3)}``. A zero dx gives exactly zero.
        """
        n_runs = nav.n_runs
        n_samples = next(iter(dx.values())).shape[1]
        index = np.repeat(np.arange(n_runs), n_samples)  # the hypotheses as one batch, sample s of run r at r·S + s
        hyp = nav.take(index)  # a copy: corrected in place below
        self.correct(hyp, {block: np.asarray(dx[block], float).reshape(n_runs * n_samples, 3)
                           for block in ("pos", "vel", "att", "bias_acc", "bias_gyro")})
        hyp_next, _ = self.propagate(hyp, np.repeat(dtheta_b, n_samples, axis=0), np.repeat(dvel_b, n_samples, axis=0))
        est = self.propagate(nav, dtheta_b, dvel_b)[0].take(index)
        err = {
            "pos": est.pos_e - hyp_next.pos_e,
            "vel": est.vel_e - hyp_next.vel_e,
            "att": log_so3(est.mat_eb @ np.swapaxes(hyp_next.mat_eb, 1, 2)),
            "bias_acc": est.bias_acc_b - hyp_next.bias_acc_b,
            "bias_gyro": est.bias_gyro_b - hyp_next.bias_gyro_b,
        }
        return {block: value.reshape(n_runs, n_samples, 3) for block, value in err.items()}

    def second_order_drift(self, nav: NavState, imu: ImuStep, P_base: np.ndarray) -> dict[str, np.ndarray]:
        """Expected value of the second-order error dynamics eq. (3) drops, ``{"vel": (N, 3), "att": (N, 3)}``.

        Diagnostic (``second_order``): the truncated second-order filter adds these rates, times the step, to the
        predicted error mean. ``P_base`` (N, 15, 15) is the filter's covariance of the base error blocks.

        Exact error dynamics (notation of :meth:`error_model`, noise left out, ``R̃ = exp([δλ×])``, ``û = R̂ f̂``)::

            δv̇ = R̂ f̂ − R f = (I − R̃ᵀ) û − R̃ᵀ R̂ δb_a
               = [δλ×] û − R̂ δb_a  −  ½ [δλ×]² û  +  [δλ×] R̂ δb_a  +  O(δ³)
            δλ̇ = J_l(δλ)⁻¹ (−R̂ δb_ω) = −R̂ δb_ω  +  ½ [δλ×] R̂ δb_ω  +  O(δ³)

        (``J_l`` the left Jacobian of SO(3); R̃̇ R̃ᵀ = [−R̂ δb_ω ×] exactly.) Given the data (û and R̂ known) and a
        zero-mean Gaussian error with covariance P, the expected second-order parts are
        ``E[[δλ×]²] û = (P_λλ − tr(P_λλ) I) û`` and ``E[δλ × w]_i = ε_ijk E[δλ_j w_k]`` with
        ``E[δλ wᵀ] = P_λ,b R̂ᵀ`` for ``w = R̂ δb``. ``tests/test_strapdown.py`` checks both against Monte Carlo
        samples of the exact expressions.
        """
        n = P_base.shape[0]
        mat_mid = nav.mat_eb - 0.5 * (nav.mat_eb @ skew(imu.omega_b * imu.dt))
        drift = {"vel": np.zeros((n, 3)), "att": np.zeros((n, 3))}
        p_att = P_base[:, 6:9, 6:9]
        if "attitude" in self.second_order:
            force_e = np.einsum("nij,nj->ni", mat_mid, imu.specific_force_b)
            trace = np.trace(p_att, axis1=1, axis2=2)
            drift["vel"] -= 0.5 * (np.einsum("nij,nj->ni", p_att, force_e) - trace[:, None] * force_e)
        for term, cols, block, gain in (("bias_acc", slice(9, 12), "vel", 1.0),
                                        ("bias_gyro", slice(12, 15), "att", 0.5)):
            if term in self.second_order:
                cross = P_base[:, 6:9, cols] @ mat_mid.transpose(0, 2, 1)  # E[δλ wᵀ], w = R̂ δb
                drift[block] += gain * np.stack((cross[:, 1, 2] - cross[:, 2, 1], cross[:, 2, 0] - cross[:, 0, 2],
                                                 cross[:, 0, 1] - cross[:, 1, 0]), axis=1)
        return drift
