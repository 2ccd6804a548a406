"""The scenario: what is simulated (truth, sensors, initial errors), validated and resolved with defaults.

A scenario file is TOML with these tables (the paper's is the named scenario ``morgado2014``, shipped by the
``navbench_morgado2014`` plugin; :func:`scenario_file` finds a file by path or by name)::

    [scenario]            name, description, duration_s, imu_rate_hz, filter_rate_hz
    [truth]               plant (component id; default: the plugins' default plant), integrator_rate_hz
    [truth.mission]       the plant plugin's mission parameters (checked against its Mission factory)
    [truth.current]       speed_mps, from_deg, start_s, end_s   (horizontal, irrotational; "from" direction, NED)
    [initial_error]       pos_sd_m, vel_sd_mps, att_sd_deg      (paper Table III, 1σ per axis)
    [sensors.<id>]        one table per sensor component, keys = its factory's keyword parameters
    [matrix]              optional: what ``navbench matrix`` runs (see :mod:`navbench.study.matrix`)

:func:`load_scenario` returns a :class:`Scenario` whose ``data`` is the fully resolved mapping (every default filled
in), and whose ``key`` is its content hash: the truth cache and every per-run random stream are keyed by it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navbench.config import (
    Field,
    check_factory_table,
    check_table,
    check_value,
    check_windows,
    content_hash,
    did_you_mean,
    load_toml,
)
from navbench.errors import ComponentError, ConfigError

SCENARIO_FIELDS = {
    "name": Field(str, "unnamed"),
    "description": Field(str, ""),
    "duration_s": Field(float, 200.0, minimum=0.0, exclusive_minimum=True, maximum=1e5),
    "imu_rate_hz": Field(float, 100.0, minimum=1.0, maximum=10000.0),
    "filter_rate_hz": Field(float, 50.0, minimum=0.1, maximum=10000.0),
}
TRUTH_FIELDS = {
    "plant": Field(str, ""),  # "": the registry's default plant (registered by a plugin, not named here)
    "integrator_rate_hz": Field(float, 100.0, minimum=100.0, maximum=100000.0),
    "mission": Field(dict, {}),
    "current": Field(dict, {}),
}
CURRENT_FIELDS = {
    "speed_mps": Field(float, 0.0, minimum=0.0, maximum=5.0),
    "from_deg": Field(float, 0.0, minimum=-360.0, maximum=360.0),
    "start_s": Field(float, 0.0, minimum=0.0),
    "end_s": Field(float, 0.0, minimum=0.0),
}
INITIAL_ERROR_FIELDS = {
    "pos_sd_m": Field(float, 5.0, minimum=0.0, maximum=1e4),
    "vel_sd_mps": Field(float, 0.5, minimum=0.0, maximum=100.0),
    "att_sd_deg": Field(float, 1.0, minimum=0.0, maximum=90.0),
}
TOP_LEVEL = ("scenario", "truth", "initial_error", "sensors", "matrix", "strategies")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``data``: the resolved mapping; ``key``: its content hash; ``source``: file path."""

    data: Mapping[str, Any]
    key: str
    source: str = ""

    @property
    def name(self) -> str:
        return self.data["scenario"]["name"]

    @property
    def duration_s(self) -> float:
        return self.data["scenario"]["duration_s"]


def resolve_scenario(raw: Mapping[str, Any], registry, source: str = "") -> Scenario:
    """Validate a raw scenario mapping against the schema and the registered components' parameters."""
    unknown = sorted(set(raw) - set(TOP_LEVEL))
    if unknown:
        raise ConfigError(f"unknown table [{unknown[0]}]; allowed top-level tables: {', '.join(TOP_LEVEL)}"
                          f"{did_you_mean(unknown[0], TOP_LEVEL)}")
    scenario = check_table("scenario", raw.get("scenario", {}), SCENARIO_FIELDS)
    ratio = scenario["imu_rate_hz"] / scenario["filter_rate_hz"]
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(
            f"scenario.filter_rate_hz = {scenario['filter_rate_hz']!r}: must divide scenario.imu_rate_hz "
            f"({scenario['imu_rate_hz']!r}) into a whole number of IMU intervals"
        )
    duration = scenario["duration_s"]
    n_steps = duration * scenario["filter_rate_hz"]
    if abs(n_steps - round(n_steps)) > 1e-9 * max(1.0, n_steps):
        # The filter loop runs round(duration · rate) steps and the truth grid has round(duration · imu rate) + 1
        # samples; a fractional step would silently shorten (or overrun) one of them.
        raise ConfigError(
            f"scenario.duration_s = {duration!r}: must be a whole number of filter intervals "
            f"(1 / scenario.filter_rate_hz = {1.0 / scenario['filter_rate_hz']:g} s)"
        )

    truth = check_table("truth", raw.get("truth", {}), TRUTH_FIELDS)
    if not truth["plant"] and registry is not None:
        truth["plant"] = _default(registry, "plant", "truth.plant")
    plant = _component(registry, "plant", truth["plant"], "truth.plant") if registry is not None else None
    mission_type = getattr(plant.obj, "mission_type", None) if plant is not None else None
    if mission_type is None and plant is not None:
        raise ConfigError(f"truth.plant = {truth['plant']!r}: this plant cannot generate a truth trajectory "
                          "(it has no mission_type()/fly())")
    if mission_type is not None:
        mission = check_factory_table("truth.mission", truth["mission"], mission_type())
        if "duration_s" in mission:
            raise ConfigError("truth.mission.duration_s: set the duration in scenario.duration_s")
        mission_type()(**mission)  # the plant's own range checks, now rather than when the truth is flown
        truth["mission"] = mission
    current = check_table("truth.current", truth["current"], CURRENT_FIELDS)
    window_given = {"start_s", "end_s"} & set(truth["current"])
    if (current["speed_mps"] > 0.0 or window_given) and not (0.0 <= current["start_s"] < current["end_s"] <= duration):
        raise ConfigError(
            f"truth.current window = [{current['start_s']}, {current['end_s']}]: need 0 <= start_s < end_s <= "
            f"scenario.duration_s ({duration})"
        )
    truth["current"] = current
    check_value("truth.integrator_rate_hz", truth["integrator_rate_hz"], TRUTH_FIELDS["integrator_rate_hz"])
    ratio = truth["integrator_rate_hz"] / scenario["imu_rate_hz"]
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(
            f"truth.integrator_rate_hz = {truth['integrator_rate_hz']!r}: must be a whole multiple of "
            f"scenario.imu_rate_hz ({scenario['imu_rate_hz']!r})"
        )

    initial_error = check_table("initial_error", raw.get("initial_error", {}), INITIAL_ERROR_FIELDS)

    sensors_raw = raw.get("sensors", {})
    if not isinstance(sensors_raw, Mapping):
        raise ConfigError(f"sensors = {sensors_raw!r}: expected a table of [sensors.<id>] tables")
    sensors = {}
    for sensor_id, table in sensors_raw.items():
        path = f"sensors.{sensor_id}"
        factory = _component(registry, "sensor", sensor_id, f"[{path}]").obj if registry is not None else None
        sensors[sensor_id] = check_factory_table(path, table, factory) if factory is not None else dict(table)
        if "outages_s" in sensors[sensor_id]:
            sensors[sensor_id]["outages_s"] = check_windows(
                f"{path}.outages_s", sensors[sensor_id]["outages_s"], 0.0, duration
            )
        if factory is not None:
            _check_sensor(path, factory, sensors[sensor_id], scenario["imu_rate_hz"], scenario["filter_rate_hz"])

    data = {"scenario": scenario, "truth": truth, "initial_error": initial_error, "sensors": sensors}
    return Scenario(data=data, key=content_hash(data), source=source)


def _component(registry, kind: str, id: str, key: str):
    """The registered component, or a ConfigError naming the scenario key, the id and the registered ids."""
    try:
        return registry.get(kind, id)
    except ComponentError:
        known = registry.ids(kind)
        raise ConfigError(f"{key}: unknown {kind} id {id!r}; registered {kind} ids: {', '.join(known) or 'none'}"
                          f"{did_you_mean(id, known)}") from None


def outage_windows(data: Mapping[str, Any]) -> list[list[float]]:
    """The outage windows ``[[t0, t1], ...]`` (s) of a resolved scenario mapping: those its first sensor that
    declares any (an ``outages_s`` parameter, defaults filled in) declares, in ``[sensors.*]`` order. The drift
    metrics are taken over them and the figures shade them; which sensor it is, the core does not know."""
    for params in data.get("sensors", {}).values():
        if isinstance(params, Mapping) and params.get("outages_s"):
            return [[float(t) for t in window] for window in params["outages_s"]]
    return []


def _default(registry, kind: str, key: str) -> str:
    """The id a plugin registered as the default ``kind``, or a ConfigError asking for ``key``."""
    try:
        return registry.default(kind)
    except ComponentError as exc:
        raise ConfigError(f"{key}: not set, and {exc}") from None


def scenario_file(name_or_path: str | Path, registry) -> Path:
    """The scenario (or matrix) file a command names: a path, or the id of a scenario a plugin registered
    (:meth:`navbench.registry.Registry.add_scenario`; ``navbench scenario list``). An existing path wins."""
    path = Path(name_or_path)
    name = str(name_or_path)
    # A path (a folder part or a .toml suffix) is a file; only a bare word can be a registered scenario's id.
    if path.exists() or registry is None or path.suffix == ".toml" or len(path.parts) > 1:
        return path
    if ("scenario", name) in {(c.kind, c.id) for c in registry}:
        return Path(str(registry.get("scenario", name).obj))
    known = registry.ids("scenario")
    raise ConfigError(f"{name}: no such file, and no registered scenario {name!r}; registered scenarios: "
                      f"{', '.join(known) or 'none'}{did_you_mean(name, known)}")


def _check_sensor(path: str, factory, params: Mapping[str, Any], imu_rate_hz: float, filter_rate_hz: float) -> None:
    """Build the sensor once, so that its own range checks run now rather than after the truth is computed, and
    check that its sample rate divides the truth (IMU) grid and, for a sensor no faster than the filter, the filter
    rate: the filter reads a sample at a filter step only, so one between steps would be lost without a word."""
    try:
        sensor = factory(**params)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[{path}]: {exc}") from None
    rate_hz = getattr(sensor, "rate_hz", None)
    if rate_hz is not None:
        ratio = imu_rate_hz / rate_hz
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(f"{path}.rate_hz = {rate_hz!r}: must divide scenario.imu_rate_hz ({imu_rate_hz!r}) "
                              "into a whole number of IMU intervals (sensors sample the truth grid)")
        steps = filter_rate_hz / rate_hz
        if rate_hz <= filter_rate_hz and abs(steps - round(steps)) > 1e-9 * steps:
            raise ConfigError(f"{path}.rate_hz = {rate_hz!r}: must divide scenario.filter_rate_hz "
                              f"({filter_rate_hz!r}): the filter reads samples at its steps only, and the samples "
                              "between them would be lost")


def load_scenario(path: str | Path, registry) -> tuple[Scenario, dict[str, Any]]:
    """Load and validate a scenario file (a path or a registered scenario's id, :func:`scenario_file`); returns the
    scenario and the raw mapping (for the matrix tables)."""
    path = scenario_file(path, registry)
    raw = load_toml(path)
    return resolve_scenario(raw, registry, source=str(path)), raw
