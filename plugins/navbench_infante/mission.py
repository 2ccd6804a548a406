"""Guidance and autopilot that fly the paper's mission (Morgado et al. 2014, Fig. 3, §V-A) with the INFANTE surrogate.

Fig. 3: the vehicle "starts moving forward at a depth of about 10 m, and then needs to go slightly up to pitch down
and dive at a constant rate while performing a snake-like trajectory"; 200 s, about 2 m/s; transponder at
``p_t = [0, 200, 0]`` m. The figure's axes are not in the text: the surrogate mission starts at the origin at 10 m
depth heading north (the transponder 200 m abeam to starboard), weaves with a sinusoidal heading command and dives
at a constant rate, so the range to the transponder stays within ~200–450 m.

Autopilot (decoupled loops, gains in :class:`AutopilotGains`, fins within ±20°, lag 0.1 s in the truth):

* depth → pitch: ``θ_ref = −asin(ż_ref / U) + k_z (z − z_ref) + k_zi ∫(z − z_ref)``, limited to ±``max_pitch``;
  stern planes ``δsc = k_θ (θ − θ_ref) + k_q q`` (+δs pitches the nose down); bow planes ``δbc = k_b (z − z_ref)``;
* heading: ``δr = k_ψ wrap(ψ − ψ_ref) + k_r (ψ̇ − ψ̇_ref)`` (+δr yaws to port);
* roll: ``δd = −k_φ φ − k_p p``; speed: ``n = (U + k_u (U − u_r)) / k`` (NPS steady speed u = k n).

The surrogate is open-loop stable in pitch and yaw at 2 m/s (tests/test_infante_plant.py); the loops only track.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from navbench.errors import ConfigError
from navbench.estimation.so3 import angle_wrap, euler_from_mat, mat_from_euler
from navbench.simulation.truth import ActuatorModel, Current, VehicleState, generate_truth
from navbench.units import DEG
from navbench_infante.model import InfanteDynamics, parameter_table

#: Transponder position of the paper (§V-A), e frame, m.
TRANSPONDER_E_M = (0.0, 200.0, 0.0)


@dataclass(frozen=True)
class MissionParameters:
    """The Fig. 3 mission; defaults fly the paper's scenario (surrogate choices where the paper gives no number)."""

    duration_s: float = 200.0
    initial_north_m: float = 0.0
    initial_east_m: float = 0.0
    initial_depth_m: float = 10.0
    mean_heading_deg: float = 0.0
    cruise_speed_mps: float = 2.0
    rise_start_s: float = 10.0  #: "go slightly up": a smooth 2 m rise ...
    rise_height_m: float = 2.0
    rise_duration_s: float = 15.0  #: ... over 15 s
    dive_start_s: float = 40.0  #: then "pitch down and dive at a constant rate"
    dive_rate_mps: float = 0.2  #: ≈ 5.7° flight-path angle at 2 m/s; 32 m deeper at 200 s
    weave_start_s: float = 10.0  #: snake-like heading from here on (observability needs early turns, §V-A)
    weave_amplitude_deg: float = 25.0
    weave_period_s: float = 40.0
    max_pitch_deg: float = 20.0

    #: Allowed ranges ``(minimum, maximum, minimum excluded)``: what the surrogate and its autopilot can fly (the
    #: propeller tops out at 2.6 m/s; the fins saturate beyond ~30° of commanded pitch; a heading weave needs a period).
    RANGES = {
        "initial_north_m": (-1e6, 1e6, False), "initial_east_m": (-1e6, 1e6, False),
        "initial_depth_m": (0.0, 1000.0, False), "cruise_speed_mps": (0.0, 2.6, True),
        "rise_start_s": (0.0, 1e5, False), "rise_height_m": (0.0, 100.0, False),
        "rise_duration_s": (0.0, 1e5, True), "dive_start_s": (0.0, 1e5, False), "dive_rate_mps": (-1.0, 1.0, False),
        "weave_start_s": (0.0, 1e5, False), "weave_amplitude_deg": (0.0, 90.0, False),
        "weave_period_s": (0.0, 1e5, True), "max_pitch_deg": (0.0, 30.0, True),
        "mean_heading_deg": (-360.0, 360.0, False),
    }

    def __post_init__(self):
        for key, (low, high, exclusive) in self.RANGES.items():
            value = getattr(self, key)
            if not (low < value <= high if exclusive else low <= value <= high):
                raise ConfigError(f"truth.mission.{key} = {value!r}: allowed range is "
                                  f"{'(' if exclusive else '['}{low:g}, {high:g}]")
        if self.rise_height_m > self.initial_depth_m:  # the rise would take the vehicle out of the water
            raise ConfigError(f"truth.mission.rise_height_m = {self.rise_height_m!r}: must be <= "
                              f"truth.mission.initial_depth_m ({self.initial_depth_m!r})")

    def depth_reference(self, t: float) -> tuple[float, float]:
        """Depth reference z_ref (m, down) and its rate (m/s) at time t."""
        z0 = self.initial_depth_m
        if t < self.rise_start_s:
            return z0, 0.0
        tr = t - self.rise_start_s
        if tr < self.rise_duration_s:
            x = math.pi * tr / self.rise_duration_s
            return (z0 - 0.5 * self.rise_height_m * (1.0 - math.cos(x)),
                    -0.5 * self.rise_height_m * math.pi / self.rise_duration_s * math.sin(x))
        z1 = z0 - self.rise_height_m
        if t < self.dive_start_s:
            return z1, 0.0
        return z1 + self.dive_rate_mps * (t - self.dive_start_s), self.dive_rate_mps

    def heading_reference(self, t: float) -> tuple[float, float]:
        """Heading reference ψ_ref (rad) and its rate (rad/s) at time t."""
        psi0 = self.mean_heading_deg * DEG
        if t < self.weave_start_s:
            return psi0, 0.0
        omega = 2.0 * math.pi / self.weave_period_s
        amp = self.weave_amplitude_deg * DEG
        phase = omega * (t - self.weave_start_s)
        return psi0 + amp * math.sin(phase), amp * omega * math.cos(phase)


@dataclass(frozen=True)
class AutopilotGains:
    """Loop gains (SI: rad per m, rad per rad, rad per rad/s, ...); tuned on the nominal surrogate at 2 m/s."""

    depth_to_pitch: float = 0.15  #: k_z, rad/m
    depth_integral: float = 0.005  #: k_zi, rad/(m s)
    pitch: float = 2.0  #: k_θ
    pitch_rate: float = 3.0  #: k_q, s
    bow_depth: float = 0.1  #: k_b, rad/m
    heading: float = 1.5  #: k_ψ
    yaw_rate: float = 4.0  #: k_r, s
    roll: float = 1.0  #: k_φ
    roll_rate: float = 1.0  #: k_p, s
    speed: float = 0.5  #: k_u


def infante_actuators(max_rate_rad_s: float | None = None) -> ActuatorModel:
    """Fins ±20° with a 0.1 s lag, propeller 0 … n_max with its lag, from ``parameters.toml`` [actuators]."""
    table = parameter_table()
    act = table["actuators"]
    fin, tau_fin = act["fin_limit_deg"] * DEG, act["fin_time_constant_s"]
    n_max = table["propulsion"]["max_rate_rad_s"] if max_rate_rad_s is None else max_rate_rad_s
    return ActuatorModel(
        time_constant_s=(tau_fin, tau_fin, tau_fin, tau_fin, act["propeller_time_constant_s"]),
        lower=(-fin, -fin, -fin, -fin, 0.0),
        upper=(fin, fin, fin, fin, n_max),
    )


class InfanteAutopilot:
    """Guidance + autopilot for the mission: ``__call__(state) -> f_ctrl command (5,)`` (see module docstring).

    Sampled once per IMU interval (it integrates the depth error with that interval, ``dt_s``).
    """

    def __init__(self, mission: MissionParameters, speed_per_rate_m: float, gains: AutopilotGains | None = None,
                 dt_s: float = 0.01) -> None:
        self.mission, self.gains = mission, gains or AutopilotGains()
        self.speed_per_rate_m, self.dt_s = speed_per_rate_m, dt_s
        self._depth_integral = 0.0

    def __call__(self, state: VehicleState) -> np.ndarray:
        m, g, t = self.mission, self.gains, state.time_s
        roll, pitch, yaw = euler_from_mat(state.mat_eb).tolist()
        p, q, r = state.omega_b.tolist()
        u_r = float(state.vel_water_b[0]) if state.vel_water_b is not None else float(state.vel_b[0])
        speed = max(float(np.linalg.norm(state.vel_b)), 0.5)  # floor: the feed-forward needs a speed scale

        z_ref, z_rate = m.depth_reference(t)
        z_err = float(state.pos_e[2]) - z_ref
        self._depth_integral += z_err * self.dt_s
        max_pitch = m.max_pitch_deg * DEG
        pitch_ref = -math.asin(max(-1.0, min(1.0, z_rate / speed)))
        pitch_ref += g.depth_to_pitch * z_err + g.depth_integral * self._depth_integral
        pitch_ref = max(-max_pitch, min(max_pitch, pitch_ref))
        delta_sc = g.pitch * (pitch - pitch_ref) + g.pitch_rate * q
        delta_bc = g.bow_depth * z_err

        psi_ref, psi_rate_ref = m.heading_reference(t)
        psi_rate = (q * math.sin(roll) + r * math.cos(roll)) / math.cos(pitch)
        delta_r = g.heading * float(angle_wrap(yaw - psi_ref)) + g.yaw_rate * (psi_rate - psi_rate_ref)

        delta_d = -g.roll * roll - g.roll_rate * p
        u_ref = m.cruise_speed_mps
        n = (u_ref + g.speed * (u_ref - u_r)) / self.speed_per_rate_m
        return np.array([delta_bc, delta_sc, delta_d, delta_r, n])


def initial_state(mission: MissionParameters, speed_per_rate_m: float) -> VehicleState:
    """Level, at cruise speed on the mean heading, propeller at its steady rate, fins neutral."""
    return VehicleState(
        time_s=0.0,
        pos_e=np.array([mission.initial_north_m, mission.initial_east_m, mission.initial_depth_m]),
        vel_b=np.array([mission.cruise_speed_mps, 0.0, 0.0]),
        mat_eb=mat_from_euler(np.array([0.0, 0.0, mission.mean_heading_deg * DEG])),
        omega_b=np.zeros(3),
        fctrl=np.array([0.0, 0.0, 0.0, 0.0, mission.cruise_speed_mps / speed_per_rate_m]),
    )


def paper_current() -> Current:
    """§V-A: 0.1 m/s, horizontal, from 110°, during [125, 185] s (1 s raised-cosine ramps: a surrogate choice)."""
    return Current(speed_mps=0.1, from_direction_deg=110.0, start_s=125.0, end_s=185.0, ramp_s=1.0)


def fly_mission(
    mission: MissionParameters | None = None,
    *,
    plant: InfanteDynamics | None = None,
    current: Current | None = None,
    gains: AutopilotGains | None = None,
    imu_rate_hz: float = 100.0,
    integrator_rate_hz: float | None = None,
):
    """The truth of the paper's mission flown by the nominal INFANTE surrogate (:class:`navbench.protocols.Truth`).

    current: default :func:`paper_current`; pass ``Current()`` for none.
    """
    mission = mission or MissionParameters()
    plant = plant or InfanteDynamics()
    if plant.n_runs != 1:
        raise ValueError(f"the truth flies one parameter set, got a plant of {plant.n_runs}")
    current = paper_current() if current is None else current
    k = float(plant.params.hydro["speed_per_rate_m"][0])
    autopilot = InfanteAutopilot(mission, k, gains, dt_s=1.0 / imu_rate_hz)
    return generate_truth(
        plant, autopilot, initial_state(mission, k), mission.duration_s,
        actuators=infante_actuators(plant.max_rate_rad_s),
        imu_rate_hz=imu_rate_hz, integrator_rate_hz=integrator_rate_hz, current=current,
        attrs={"mission": asdict(mission), "autopilot_gains": asdict(autopilot.gains),
               "transponder_e_m": TRANSPONDER_E_M},
    )
