"""``navbench scenario show FILE [--plot PATH]``: what a scenario simulates, as a summary and a Fig. 3-like figure.

The summary is computed from the scenario's truth (cached, see :mod:`navbench.pipeline`) and from each sensor
sampled once with one run's streams, so the fix count and the fixes lost in outages are exactly what the filter
will see (the sensor's own sampling and outage rules, not a re-implementation of them).
"""

from __future__ import annotations

import argparse
from typing import Any

from navbench.commands import load_registry


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "scenario", help="inspect a scenario file (summary, mission figure)",
        description="Inspect a scenario file: validate it, summarise what it simulates, draw the mission.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = actions.add_parser(
        "show", help="print a summary of the scenario's mission and sensors; --plot draws it",
        description="Validate FILE, compute (or load the cached) truth, and print the mission summary: duration, "
                    "rates, plant, speed/depth/heading/range, USBL fixes and outages, current, fin maxima.",
    )
    show.add_argument("file", help="scenario TOML file")
    show.add_argument("--plot", metavar="PATH", default=None,
                      help="also draw the mission like the paper's Fig. 3 to PATH (.png, .svg or .pdf)")
    return parser


def run(args: argparse.Namespace) -> int:
    import time

    from navbench.pipeline import get_truth
    from navbench.plotting import check_figure_path
    from navbench.scenario import load_scenario

    # Everything that can be wrong in the command line or the file is checked before anything is computed or written.
    plot_path = check_figure_path(args.plot) if args.plot is not None else None
    registry = load_registry(args)
    scenario, raw = load_scenario(args.file, registry)
    if "matrix" in raw:  # a matrix file: its [matrix] and [strategies] tables are checked too, as 'matrix' would
        from navbench.matrix import resolve_matrix

        resolve_matrix(raw, registry, args.file)

    start = time.perf_counter()
    truth = get_truth(scenario, registry)
    truth_s = time.perf_counter() - start
    summary = summarize(scenario, truth, registry)
    print(format_summary(summary, truth_s))
    if plot_path is not None:
        written = plot_summarized_mission(truth, scenario, summary, plot_path)
        print(f"wrote {written}")
    return 0


def plot_summarized_mission(truth, scenario, summary: dict[str, Any], path):
    """The Fig. 3 mission figure of a scenario, annotated from its :func:`summarize` summary. Returns the path."""
    from navbench.plotting import plot_mission

    usbl = summary["usbl"]
    return plot_mission(
        truth, scenario, path,
        transponder_e_m=usbl["transponder_e_m"] if usbl else None,
        outages_s=usbl["outages_s"] if usbl else [],
        usbl_time_s=usbl["time_s"] if usbl else None,
        usbl_valid=usbl["valid"] if usbl else None,
        plant_label=summary["plant_description"] or summary["plant"],
        fin_limit_deg=summary["fin_limit_deg"],
    )


def summarize(scenario, truth, registry) -> dict[str, Any]:
    """The numbers ``scenario show`` prints, as a dict (SI except where a key names its unit).

    Keys: name, description, source, key, duration_s, imu_rate_hz, filter_rate_hz, integrator_rate_hz, plant,
    plant_description, speed_mps (min, max) over ground, water_speed_mps (min, max), depth_m, heading_deg, pitch_deg,
    roll_deg (min, max), distance_m (min, max) to the transponder (None without a USBL), sensors {id: (rate_hz or
    None, samples, invalid samples)}, usbl {transponder_e_m, outages_s, time_s, valid, fixes, fixes_in_outage} or
    None, current {speed_mps, from_deg, start_s, end_s} or None, fin_max_deg (4,), fin_limit_deg or None,
    prop_rpm (min, max).
    """
    import numpy as np

    from navbench.rng import RunStreams
    from navbench.so3 import euler_from_mat
    from navbench.units import DEG, RPM

    data = scenario.data
    sc, truth_cfg = data["scenario"], data["truth"]
    plant = registry.get("plant", truth_cfg["plant"])

    def extent(values) -> tuple[float, float]:
        return float(np.min(values)), float(np.max(values))

    euler_deg = euler_from_mat(truth.mat_eb) / DEG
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
        "fin_max_deg": np.max(np.abs(truth.fctrl[:, :4]), axis=0) / DEG,
        "prop_rpm": extent(truth.fctrl[:, 4] / RPM),
        "fin_limit_deg": None,
        "distance_m": None,
        "usbl": None,
        "sensors": {},
    }
    if "actuators" in truth.attrs:  # present when the truth was just generated (the disk cache keeps arrays only)
        out["fin_limit_deg"] = float(np.max(np.abs(truth.attrs["actuators"]["upper"][:4]))) / DEG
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
        if transponder is not None and out["usbl"] is None:
            transponder = np.asarray(transponder, dtype=float)
            out["usbl"] = {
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
    usbl = s["usbl"]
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
