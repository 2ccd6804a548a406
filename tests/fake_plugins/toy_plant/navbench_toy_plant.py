"""A second vehicle without touching the core: a constant-velocity body with its own mission (tests only).

The body moves in a straight line at constant speed, depth and heading, level; nothing acts on it, so its truth is
closed-form (no integration) and its dynamics are zero accelerations. It has no control inputs (``fctrl`` (T, 0)).
A ``perturbation`` builds one "parameter set" per run (a per-run drag-free mass that changes nothing), so the
conformance kit's plant checks apply to it like to any plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navbench import hookimpl
from navbench.errors import ConfigError
from navbench.protocols import Truth
from navbench.units import DEG, GRAVITY_LISBON


@dataclass(frozen=True)
class CruiseMission:
    """Straight cruise: ``speed_mps`` over ground along ``heading_deg`` (from north, clockwise) at ``depth_m``."""

    duration_s: float = 60.0
    speed_mps: float = 1.5
    heading_deg: float = 30.0
    depth_m: float = 10.0
    start_north_m: float = 0.0
    start_east_m: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.speed_mps <= 10.0:
            raise ConfigError(f"truth.mission.speed_mps = {self.speed_mps!r}: must be in [0, 10]")


class ToyPlant:
    """Constant-velocity body (a second-vehicle test plant): zero accelerations, closed-form truth."""

    def __init__(self, params=None, *, perturbation=None, streams=None) -> None:
        n = streams.n_runs if streams is not None else 1
        self.mass_kg = (np.full(n, 100.0) if streams is None or not perturbation
                        else 100.0 * (1.0 + 0.01 * streams.normal("toy.mass", (1,))[:, 0]))

    @staticmethod
    def mission_type():
        return CruiseMission

    @staticmethod
    def fly(mission: CruiseMission, current, imu_rate_hz: float, integrator_rate_hz: float) -> Truth:
        dt = 1.0 / imu_rate_hz
        n = int(round(mission.duration_s * imu_rate_hz)) + 1
        time_s = np.arange(n) * dt
        psi = mission.heading_deg * DEG
        c, s = np.cos(psi), np.sin(psi)
        vel = np.array([mission.speed_mps * c, mission.speed_mps * s, 0.0])
        start = np.array([mission.start_north_m, mission.start_east_m, mission.depth_m])
        mat = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # body x along the heading, level
        f_b = mat.T @ np.array([0.0, 0.0, -GRAVITY_LISBON])  # a = 0: the accelerometer reads −g
        return Truth(
            time_s=time_s,
            pos_e=start + time_s[:, None] * vel,
            vel_e=np.tile(vel, (n, 1)),
            vel_b=np.tile(mat.T @ vel, (n, 1)),
            mat_eb=np.tile(mat, (n, 1, 1)),
            omega_b=np.zeros((n, 3)),
            acc_b=np.zeros((n, 3)),
            specific_force_b=np.tile(f_b, (n, 1)),
            fctrl=np.zeros((n, 0)),
            current_e=np.zeros((n, 3)),
            dtheta_b=np.zeros((n - 1, 3)),
            dvel_b=np.tile(f_b * dt, (n - 1, 1)),
            attrs={"plant": "toy", "imu_rate_hz": imu_rate_hz, "gravity_mps2": GRAVITY_LISBON},
        )

    def accelerations(self, vel_b, omega_b, mat_eb, fctrl):
        zeros = np.zeros(np.broadcast_shapes(np.shape(vel_b), (len(self.mass_kg), 3)))
        return zeros, zeros.copy()


@hookimpl
def navbench_register(registry):
    registry.add_plant("toy", ToyPlant, description="constant-velocity body (test plant)")
