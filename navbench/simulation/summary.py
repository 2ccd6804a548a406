"""What a scenario simulates, in numbers (``navbench scenario show``; the report's Fig. 3 is drawn from it by
:func:`navbench.report.plotting.plot_summarized_mission`).

The summary is computed from the scenario's truth (cached, see :mod:`navbench.simulation.pipeline`) and from each
sensor sampled once with one run's streams, so the fix count and the fixes lost in outages are exactly what the filter
will see (the sensor's own sampling and outage rules, not a re-implementation of them).
"""

from __future__ import annotations

from typing import Any


def summarize(scenario, truth, registry) -> dict[str, Any]:
    """The numbers ``scenario show`` prints, as a dict (SI except where a key names its unit).

    Keys: name, description, source, key, duration_s, imu_rate_hz, filter_rate_hz, integrator_rate_hz, plant,
    plant_description, speed_mps (min, max) over ground, water_speed_mps (min, max), depth_m, heading_deg, pitch_deg,
    roll_deg (min, max), distance_m (min, max) to the transponder (None without a USBL), sensors {id: (rate_hz or
    None, samples, invalid samples)}, beacon (the first sensor with a ``transponder_e``: a USBL) {id,
    transponder_e_m, outages_s, time_s, valid, fixes, fixes_in_outage} or
    None, current {speed_mps, from_deg, start_s, end_s} or None, fin_max_deg (4,), fin_limit_deg or None,
    prop_rpm (min, max).
    """
    import numpy as np

    from navbench.estimation.so3 import euler_from_mat
    from navbench.rng import RunStreams
    from navbench.simulation.truth import ACTUATOR_LIMITS
    from navbench.units import DEG, RPM

    data = scenario.data
    sc, truth_cfg = data["scenario"], data["truth"]
    plant = registry.get("plant", truth_cfg["plant"])

    def extent(values) -> tuple[float, float]:
        return float(np.min(values)), float(np.max(values))

    euler_deg = euler_from_mat(truth.mat_eb) / DEG
    fin_and_propeller = truth.fctrl.ndim == 2 and truth.fctrl.shape[1] == 5
    out: dict[str, Any] = {
        "name": sc["name"], "description": sc["description"], "source": scenario.source, "key": scenario.key,
        "duration_s": sc["duration_s"], "imu_rate_hz": sc["imu_rate_hz"], "filter_rate_hz": sc["filter_rate_hz"],
        "integrator_rate_hz": truth_cfg["integrator_rate_hz"],
        "plant": truth_cfg["plant"], "plant_description": plant.description,
        "speed_mps": extent(np.linalg.norm(truth.vel_e, axis=1)),
        "water_speed_mps": extent(np.linalg.norm(np.asarray(truth.vel_e) - truth.current_e, axis=1)),
        "depth_m": extent(truth.pos_e[:, 2]),
        "heading_deg": extent(np.unwrap(euler_deg[:, 2], period=360.0)),
        "pitch_deg": extent(euler_deg[:, 1]),
        "roll_deg": extent(euler_deg[:, 0]),
        # Fins and propeller: the five controls of a fin-and-propeller vehicle (INFANTE's [δbc, δsc, δd, δr, n]).
        "fin_max_deg": np.max(np.abs(truth.fctrl[:, :4]), axis=0) / DEG if fin_and_propeller else None,
        "prop_rpm": extent(truth.fctrl[:, 4] / RPM) if fin_and_propeller else None,
        "fin_limit_deg": None,
        "distance_m": None,
        "beacon": None,
        "sensors": {},
    }
    if ACTUATOR_LIMITS in truth.attrs:  # present when the truth was just generated (the disk cache keeps arrays only)
        out["fin_limit_deg"] = float(np.max(np.abs(truth.attrs[ACTUATOR_LIMITS]["upper"][:4]))) / DEG
    current = truth_cfg["current"]
    out["current"] = dict(current) if current["speed_mps"] > 0.0 else None

    # One run's worth of every sensor: the sample grid and the validity mask exactly as a Monte Carlo run gets them.
    streams = RunStreams(0, (0,), scenario.name)
    for sensor_id, params in data["sensors"].items():
        sensor = registry.create("sensor", sensor_id, **params)
        measured = sensor.measure(truth, streams)
        valid = np.asarray(measured.valid[0], dtype=bool)
        out["sensors"][sensor_id] = (getattr(sensor, "rate_hz", None), int(valid.size), int((~valid).sum()))
        transponder = getattr(sensor, "transponder_e", None)
        if transponder is not None and out["beacon"] is None:
            transponder = np.asarray(transponder, dtype=float)
            out["beacon"] = {
                "id": sensor_id,
                "transponder_e_m": transponder,
                "outages_s": [list(w) for w in getattr(sensor, "outages_s", ())],
                "time_s": np.asarray(measured.time_s),
                "valid": valid,
                "fixes": int(valid.size),
                "fixes_in_outage": int((~valid).sum()),
            }
            out["distance_m"] = extent(np.linalg.norm(transponder - truth.pos_e, axis=1))
    return out


def _range(values: tuple[float, float], fmt: str = ".2f") -> str:
    return f"{values[0]:{fmt}} to {values[1]:{fmt}}"


def format_summary(s: dict[str, Any], truth_s: float | None = None) -> str:
    """The summary as aligned ``label: value`` lines (the stdout of ``scenario show``)."""
    steps = s["imu_rate_hz"] / s["filter_rate_hz"]
    lines = [
        ("scenario", f"{s['name']}  ({s['source'] or 'no file'}, content key {s['key']})"),
        ("description", s["description"] or "-"),
        ("plant", f"{s['plant']}: {s['plant_description'] or '-'}"),
        ("duration", f"{s['duration_s']:g} s"),
        ("rates", f"IMU {s['imu_rate_hz']:g} Hz, filter {s['filter_rate_hz']:g} Hz ({steps:.0f} IMU intervals per "
                  f"step), truth RK4 {s['integrator_rate_hz']:g} Hz"),
        ("speed", f"{_range(s['speed_mps'])} m/s over ground, {_range(s['water_speed_mps'])} m/s through the water"),
        ("depth", f"{_range(s['depth_m'])} m"),
        ("heading", f"{_range(s['heading_deg'], '.1f')} deg  (pitch {_range(s['pitch_deg'], '.1f')} deg, "
                    f"roll {_range(s['roll_deg'], '.1f')} deg)"),
    ]
    usbl = s["beacon"]  # the sensor with a transponder (a USBL)
    if usbl is not None:
        tp = ", ".join(f"{v:g}" for v in usbl["transponder_e_m"])
        lines.append(("transponder", f"[{tp}] m (NED); distance {_range(s['distance_m'], '.1f')} m"))
        windows = ", ".join(f"[{a:g}, {b:g}]" for a, b in usbl["outages_s"]) or "none"
        total = sum(b - a for a, b in usbl["outages_s"])
        lines.append((f"{usbl['id']} fixes", f"{usbl['fixes']}, of which {usbl['fixes_in_outage']} fall in outages "
                                             f"({usbl['fixes'] - usbl['fixes_in_outage']} used)"))
        lines.append(("outages", f"{windows} s ({total:g} s in total)"))
    current = s["current"]
    if current is not None:
        lines.append(("current", f"{current['speed_mps']:g} m/s from {current['from_deg']:g} deg "
                                 f"(towards {(current['from_deg'] + 180.0) % 360.0:g} deg), "
                                 f"[{current['start_s']:g}, {current['end_s']:g}] s"))
    else:
        lines.append(("current", "none"))
    if s["fin_max_deg"] is not None:
        fins = ", ".join(f"|{name}| {value:.1f}" for name, value in zip(("δbc", "δsc", "δd", "δr"), s["fin_max_deg"]))
        limit = f" (limit ±{s['fin_limit_deg']:g})" if s["fin_limit_deg"] is not None else ""
        lines.append(("fin maxima", f"{fins} deg{limit}"))
        lines.append(("propeller", f"{_range(s['prop_rpm'], '.0f')} rpm"))
    sensors = "; ".join(
        f"{sid} {'' if rate is None else f'{rate:g} Hz, '}{n} samples" + (f" ({bad} invalid)" if bad else "")
        for sid, (rate, n, bad) in s["sensors"].items()
    )
    lines.append(("sensors", sensors or "none"))
    if truth_s is not None:
        lines.append(("truth", f"ready in {truth_s:.1f} s (cached by content)"))
    width = max(len(label) for label, _ in lines)
    return "\n".join(f"{label + ':':<{width + 1}} {value}" for label, value in lines)
