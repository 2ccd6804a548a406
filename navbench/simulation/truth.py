"""Truth trajectory generator: RK4 over any :class:`~navbench.protocols.Plant` flown by any controller.

The state integrated by RK4 is ``[p_e, quat_eb (scalar last), v_r, ω_b, f_ctrl, ∫ω dt, ∫f_b dt]``:

* kinematics ``ṗ_e = R v_r + v_c``, ``q̇ = ½ q ⊗ [ω, 0]`` (the quaternion is renormalised after every step);
* dynamics from the plant, with the water-relative body velocity ``v_r = v_b − Rᵀ v_c`` (paper eq. 21) and the
  current ``v_c`` (e frame) a known function of time;
* the actuators: a first-order lag towards the saturated command, ``ḟ = (sat(f_cmd) − f) / τ`` — saturation and lag
  are part of the truth state, so the actuator state never leaves its limits;
* the IMU increments as two extra states reset at each IMU sample, so ``dtheta_b = ∫ω dt`` and ``dvel_b = ∫f_b dt``
  are consistent with the kinematics to RK4 accuracy. The specific force at the IMU (the body origin) is
  ``f_b = v̇_b + ω × v_b − Rᵀ g_e = f_v(v_r) + ω × v_r + Rᵀ (v̇_c − g_e)``.

The controller is sampled once per IMU interval (zero-order hold): it sees the true state at ``t_k`` and its command
holds over ``[t_k, t_k+1)``, so the right-hand side is smooth inside each interval and RK4 keeps its order; the
integrator takes ``integrator_rate_hz / imu_rate_hz`` steps per interval.

Default rate: one RK4 step per 100 Hz IMU interval. ``tests/test_truth.py`` shows that a 4x finer integration
(400 Hz) changes a 60 s mission segment (rise, weave, pitch-down, current pulse) by 3e-8 m in position, 8e-10 rad in
attitude, 4e-10 rad / 2e-9 m/s in the increments (the fastest mode, the 0.1 s fin lag, has ``|h λ| = 0.1``, where
RK4's per-step relative error is ``(h λ)⁵/120 ≈ 1e-7``) — far below every sensor noise — while 400 Hz costs 4x the
time (a 200 s truth takes ~7 s at 100 Hz on one core, dominated by the plant call).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any, Protocol

import numpy as np

from navbench.protocols import Plant, Truth
from navbench.units import DEG, GRAVITY_LISBON

#: ``Truth.attrs`` key of the actuator model (limits, time constants) a truth was flown with.
ACTUATOR_LIMITS = "actuator_model"


@dataclass(frozen=True)
class Current:
    """A horizontal, spatially uniform (irrotational) water current, switched on and off with a smooth ramp.

    ``from_direction_deg`` is where the current comes *from*, clockwise from north (the paper: "flowing ... from a
    direction of 110 deg"), so the water moves towards ``from + 180°``. Full speed during
    ``[start_s + ramp_s, end_s − ramp_s]``, zero outside ``[start_s, end_s]``, raised-cosine ramps in between (C¹, so
    the over-ground acceleration — and the accelerometer — see a finite ``v̇_c``).
    """

    speed_mps: float = 0.0
    from_direction_deg: float = 0.0
    start_s: float = -math.inf
    end_s: float = math.inf
    ramp_s: float = 1.0

    def _gain(self, t: float) -> tuple[float, float]:
        """Ramp factor in [0, 1] and its time derivative (1/s)."""
        if t <= self.start_s or t >= self.end_s or self.speed_mps == 0.0:
            return 0.0, 0.0
        if self.ramp_s <= 0.0:
            return 1.0, 0.0
        rise, fall = t - self.start_s, self.end_s - t
        if rise < self.ramp_s:
            x = math.pi * rise / self.ramp_s
            return 0.5 * (1.0 - math.cos(x)), 0.5 * math.pi / self.ramp_s * math.sin(x)
        if fall < self.ramp_s:
            x = math.pi * fall / self.ramp_s
            return 0.5 * (1.0 - math.cos(x)), -0.5 * math.pi / self.ramp_s * math.sin(x)
        return 1.0, 0.0

    @cached_property
    def direction_e(self) -> np.ndarray:
        """Unit vector (e frame) the water flows towards."""
        to = (self.from_direction_deg + 180.0) * DEG
        return np.array([math.cos(to), math.sin(to), 0.0])

    def velocity_e(self, t: float) -> np.ndarray:
        """Water velocity over ground (3,) m/s, e frame."""
        return self._gain(t)[0] * self.speed_mps * self.direction_e

    def acceleration_e(self, t: float) -> np.ndarray:
        """Time derivative of :meth:`velocity_e` (3,) m/s²."""
        return self._gain(t)[1] * self.speed_mps * self.direction_e


@dataclass(frozen=True)
class ActuatorModel:
    """First-order lag and saturation of each plant input (m inputs): ``ḟ = (clip(f_cmd, lower, upper) − f) / τ``."""

    time_constant_s: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def saturate(self, command: np.ndarray) -> np.ndarray:
        return np.clip(command, self.lower, self.upper)


@dataclass
class VehicleState:
    """What a controller sees at one control sample (true values, no run axis).

    time_s · pos_e (3,) m · vel_b (3,) over ground · vel_water_b (3,) relative to the water · mat_eb (3, 3) ·
    omega_b (3,) rad/s · fctrl (m,) actuator state · current_e (3,) m/s.
    """

    time_s: float
    pos_e: np.ndarray
    vel_b: np.ndarray
    mat_eb: np.ndarray
    omega_b: np.ndarray
    fctrl: np.ndarray
    vel_water_b: np.ndarray | None = None
    current_e: np.ndarray = field(default_factory=lambda: np.zeros(3))


class Controller(Protocol):
    """Guidance + autopilot: the commanded inputs (m,) from the state at ``t_k``, held over ``[t_k, t_k+1)``.

    Called once per IMU interval, in time order, so it may keep internal state (integrators, filters).
    """

    def __call__(self, state: VehicleState) -> np.ndarray: ...


def _quat_from_mat(mat: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method: largest-pivot branch)."""
    m = np.asarray(mat, dtype=float)
    trace = np.trace(m)
    diag = np.diag(m)
    k = int(np.argmax([trace, *diag]))
    if k == 0:
        w = 0.5 * math.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w), w]
    else:
        i = k - 1
        j, l = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[l, l])
        q = [0.0, 0.0, 0.0, (m[l, j] - m[j, l]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[l] = (m[l, i] + m[i, l]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def _mat_from_quat(qx: float, qy: float, qz: float, qw: float) -> list[list[float]]:
    """Rotation matrix rows of a unit quaternion (x, y, z, w), with plain floats (this runs 4x per RK4 step)."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz, wx, wy, wz = qx * qy, qx * qz, qy * qz, qw * qx, qw * qy, qw * qz
    return [
        [1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)],
        [2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)],
        [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)],
    ]


class _Dynamics:
    """The RK4 right-hand side for one trajectory; the state layout is in the module docstring."""

    def __init__(self, plant: Plant, actuators: ActuatorModel, current: Current, gravity_mps2: float) -> None:
        self.plant, self.current, self.gravity = plant, current, gravity_mps2
        self.n_in = len(actuators.time_constant_s)
        self.inv_tau = 1.0 / np.asarray(actuators.time_constant_s, dtype=float)
        self.i_act = slice(13, 13 + self.n_in)
        self.size = 13 + self.n_in + 6

    def __call__(self, t: float, y: np.ndarray, cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ẏ, f_b, v̇_b)``: the state derivative, the specific force and the over-ground body acceleration."""
        qx, qy, qz, qw, ur, vr, wr, p, q, r = y[3:13].tolist()
        rows = _mat_from_quat(qx, qy, qz, qw)
        mat = np.array(rows)
        act = y[self.i_act]
        f_v, f_w = self.plant.accelerations(y[None, 7:10], y[None, 10:13], mat[None], act[None])
        fvx, fvy, fvz = f_v[0].tolist()
        cx, cy, cz = self.current.velocity_e(t).tolist()
        ax, ay, az = self.current.acceleration_e(t).tolist()
        az -= self.gravity
        # Rᵀ v_c and Rᵀ (v̇_c − g): columns of R dotted with e-frame vectors.
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rows
        rt_a = (r00 * ax + r10 * ay + r20 * az, r01 * ax + r11 * ay + r21 * az, r02 * ax + r12 * ay + r22 * az)
        rt_c = (r00 * cx + r10 * cy + r20 * cz, r01 * cx + r11 * cy + r21 * cz, r02 * cx + r12 * cy + r22 * cz)
        w_x_vr = (q * wr - r * vr, r * ur - p * wr, p * vr - q * ur)
        spec = (fvx + w_x_vr[0] + rt_a[0], fvy + w_x_vr[1] + rt_a[1], fvz + w_x_vr[2] + rt_a[2])
        # v̇_b = f_v − ω × (Rᵀ v_c) + Rᵀ v̇_c, with Rᵀ v̇_c = Rᵀ (v̇_c − g) + g Rᵀ e_z
        g = self.gravity
        w_x_c = (q * rt_c[2] - r * rt_c[1], r * rt_c[0] - p * rt_c[2], p * rt_c[1] - q * rt_c[0])
        acc = (fvx - w_x_c[0] + rt_a[0] + g * r20, fvy - w_x_c[1] + rt_a[1] + g * r21,
               fvz - w_x_c[2] + rt_a[2] + g * r22)
        dy = np.empty(self.size)
        dy[0:3] = (r00 * ur + r01 * vr + r02 * wr + cx, r10 * ur + r11 * vr + r12 * wr + cy,
                   r20 * ur + r21 * vr + r22 * wr + cz)
        dy[3:7] = (0.5 * (qw * p + qy * r - qz * q), 0.5 * (qw * q + qz * p - qx * r),
                   0.5 * (qw * r + qx * q - qy * p), -0.5 * (qx * p + qy * q + qz * r))
        dy[7:10] = f_v[0]
        dy[10:13] = f_w[0]
        dy[self.i_act] = (cmd - act) * self.inv_tau
        dy[-6:-3] = (p, q, r)
        dy[-3:] = spec
        return dy, np.array(spec), np.array(acc)


def generate_truth(
    plant: Plant,
    controller: Controller | Callable[[VehicleState], np.ndarray],
    initial_state: VehicleState,
    duration_s: float,
    *,
    actuators: ActuatorModel,
    imu_rate_hz: float = 100.0,
    integrator_rate_hz: float | None = None,
    current: Current | None = None,
    gravity_mps2: float = GRAVITY_LISBON,
    attrs: dict[str, Any] | None = None,
) -> Truth:
    """Fly ``plant`` (a batch of one parameter set) under ``controller`` for ``duration_s`` and sample the truth.

    initial_state: pos_e, vel_b (over ground), mat_eb, omega_b, fctrl at t = 0 (``time_s`` and ``vel_water_b`` are
    ignored) · actuators: lag/saturation of the m plant inputs · imu_rate_hz: the sample grid of the returned
    :class:`~navbench.protocols.Truth` · integrator_rate_hz: RK4 rate, an integer multiple of the IMU rate (default:
    the IMU rate, see the module docstring) · current: water current (default none) · attrs: extra provenance merged
    into ``Truth.attrs`` (plant id, mission parameters, ...).
    """
    current = current or Current()
    integrator_rate_hz = imu_rate_hz if integrator_rate_hz is None else integrator_rate_hz
    substeps = integrator_rate_hz / imu_rate_hz
    if substeps < 1.0 or abs(substeps - round(substeps)) > 1e-9:
        raise ValueError(f"integrator rate {integrator_rate_hz} Hz must be an integer multiple of {imu_rate_hz} Hz")
    substeps = int(round(substeps))
    n_samples = int(round(duration_s * imu_rate_hz)) + 1
    dt_imu = 1.0 / imu_rate_hz
    h = dt_imu / substeps
    dyn = _Dynamics(plant, actuators, current, gravity_mps2)
    n_in = dyn.n_in

    mat0 = np.asarray(initial_state.mat_eb, dtype=float)
    y = np.zeros(dyn.size)
    y[0:3] = initial_state.pos_e
    y[3:7] = _quat_from_mat(mat0)
    y[7:10] = np.asarray(initial_state.vel_b, dtype=float) - mat0.T @ current.velocity_e(0.0)
    y[10:13] = initial_state.omega_b
    y[dyn.i_act] = actuators.saturate(np.asarray(initial_state.fctrl, dtype=float))

    time_s = np.arange(n_samples) * dt_imu
    out = {name: np.empty((n_samples, 3)) for name in
           ("pos_e", "vel_e", "vel_b", "omega_b", "acc_b", "specific_force_b", "current_e")}
    out["mat_eb"] = np.empty((n_samples, 3, 3))
    out["fctrl"] = np.empty((n_samples, n_in))
    dtheta, dvel = np.empty((n_samples - 1, 3)), np.empty((n_samples - 1, 3))

    for k in range(n_samples):
        t = float(time_s[k])
        mat = np.array(_mat_from_quat(*y[3:7].tolist()))
        vc = current.velocity_e(t)
        vel_b = y[7:10] + mat.T @ vc
        state = VehicleState(t, y[0:3].copy(), vel_b, mat, y[10:13].copy(), y[dyn.i_act].copy(),
                             vel_water_b=y[7:10].copy(), current_e=vc)
        cmd = actuators.saturate(np.asarray(controller(state), dtype=float))
        dy, spec, acc = dyn(t, y, cmd)
        out["pos_e"][k], out["vel_e"][k], out["vel_b"][k] = y[0:3], mat @ vel_b, vel_b
        out["mat_eb"][k], out["omega_b"][k], out["fctrl"][k] = mat, y[10:13], y[dyn.i_act]
        out["acc_b"][k], out["specific_force_b"][k], out["current_e"][k] = acc, spec, vc
        if k == n_samples - 1:
            break
        y[-6:] = 0.0  # the increments restart at every IMU sample
        for j in range(substeps):
            t0 = t + j * h
            k1 = dy if j == 0 else dyn(t0, y, cmd)[0]
            k2 = dyn(t0 + 0.5 * h, y + 0.5 * h * k1, cmd)[0]
            k3 = dyn(t0 + 0.5 * h, y + 0.5 * h * k2, cmd)[0]
            k4 = dyn(t0 + h, y + h * k3, cmd)[0]
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            y[3:7] /= math.sqrt(float(y[3:7] @ y[3:7]))
        dtheta[k], dvel[k] = y[-6:-3], y[-3:]
        if not np.all(np.isfinite(y)):
            raise FloatingPointError(f"truth integration diverged at t = {t:.3f} s (state {y})")

    info = {
        "plant": getattr(plant, "id", type(plant).__name__),
        "imu_rate_hz": imu_rate_hz,
        "integrator_rate_hz": integrator_rate_hz,
        "duration_s": duration_s,
        "gravity_mps2": gravity_mps2,
        "current": asdict(current),
        ACTUATOR_LIMITS: asdict(actuators),
    }
    info.update(attrs or {})
    return Truth(time_s=time_s, dtheta_b=dtheta, dvel_b=dvel, attrs=info, **out)
