"""Scenario validation: the shipped paper scenario loads; every kind of bad value is one ConfigError that names the
key, the value and what is allowed; through the CLI it is one stderr line, a non-zero exit, and nothing is written.

No truth is generated here (validation happens before it), so the whole module runs in about a second.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from navbench import cli
from navbench.errors import ConfigError
from navbench.plugins import load_registry
from navbench.simulation.scenario import load_scenario, resolve_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "benchmarks" / "morgado2014.toml"


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@pytest.fixture(scope="module")
def paper_raw(registry):
    _scenario, raw = load_scenario(PAPER, registry)
    return raw


def test_paper_scenario_loads_with_the_papers_numbers(registry):
    scenario, raw = load_scenario(PAPER, registry)
    data = scenario.data
    # §V-A: 200 s, 100 Hz high-speed / 50 Hz moderate-speed INS, outages [90, 110] and [160, 180] s, transponder
    # [0, 200, 0] m; §V-B current 0.1 m/s from 110° during [125, 185] s; Table III initial errors.
    assert (data["scenario"]["duration_s"], data["scenario"]["imu_rate_hz"], data["scenario"]["filter_rate_hz"]) == (
        200.0, 100.0, 50.0)
    assert data["sensors"]["usbl"]["outages_s"] == [[90.0, 110.0], [160.0, 180.0]]
    assert data["sensors"]["usbl"]["transponder_e_m"] == [0.0, 200.0, 0.0]
    assert data["truth"]["current"] == {"speed_mps": 0.1, "from_deg": 110.0, "start_s": 125.0, "end_s": 185.0}
    assert data["initial_error"] == {"pos_sd_m": 5.0, "vel_sd_mps": 0.5, "att_sd_deg": 1.0}
    assert set(data["sensors"]) == {"imu", "magnetometer", "usbl", "actuators"}
    # The content key is a pure function of the resolved data: re-resolving the raw mapping gives the same key, and
    # changing one value changes it (the truth cache and the random streams depend on this).
    assert resolve_scenario(raw, registry).key == scenario.key
    changed = copy.deepcopy(raw)
    changed["truth"]["current"]["speed_mps"] = 0.2
    assert resolve_scenario(changed, registry).key != scenario.key


def test_defaults_fill_an_empty_scenario(registry):
    scenario = resolve_scenario({}, registry)
    assert scenario.data["scenario"] == {"name": "unnamed", "description": "", "duration_s": 200.0,
                                         "imu_rate_hz": 100.0, "filter_rate_hz": 50.0}
    assert scenario.data["truth"]["plant"] == "infante"
    assert scenario.data["sensors"] == {}


_MISSING = object()


def _set(raw: dict, path: tuple[str, ...], value) -> dict:
    """A deep copy of ``raw`` with ``raw[path] = value`` (intermediate tables created; ``_MISSING`` deletes)."""
    out = copy.deepcopy(raw)
    table = out
    for key in path[:-1]:
        table = table.setdefault(key, {})
    if value is _MISSING:
        del table[path[-1]]
    else:
        table[path[-1]] = value
    return out


# (case id, key path, new value, fragments the message must contain: the key with its value, and what is allowed)
BAD = [
    # unknown keys / tables, with the closest allowed name suggested
    ("unknown-key", ("scenario", "durration_s"), 200.0,
     ("unknown key scenario.durration_s = 200.0", "allowed keys in [scenario]: description, duration_s",
      "did you mean 'duration_s'?")),
    ("unknown-table", ("senors",), {"imu": {}},
     ("unknown table [senors]", "allowed top-level tables: scenario, truth", "did you mean 'sensors'?")),
    ("unknown-current-key", ("truth", "current", "direction_deg"), 110.0,
     ("unknown key truth.current.direction_deg = 110.0", "allowed keys in [truth.current]: end_s, from_deg")),
    ("misspelt-sensor-key", ("sensors", "usbl", "range_sd"), 0.3,
     ("unknown key sensors.usbl.range_sd = 0.3", "allowed keys in [sensors.usbl]:", "did you mean 'range_sd_m'?")),
    ("misspelt-mission-key", ("truth", "mission", "cruise_speed"), 2.0,
     ("unknown key truth.mission.cruise_speed = 2.0", "cruise_speed_mps")),
    # wrong types
    ("wrong-type-string", ("scenario", "duration_s"), "200",
     ("scenario.duration_s = '200'", "expected a number, got str")),
    ("wrong-type-bool", ("truth", "current", "speed_mps"), True,
     ("truth.current.speed_mps = True", "expected a number, got a boolean")),
    ("wrong-type-table", ("truth", "current"), 0.1, ("truth.current = 0.1", "expected a table")),
    ("wrong-type-sensor", ("sensors", "usbl", "range_sd_m"), "0.3",
     ("sensors.usbl.range_sd_m = '0.3'", "expected a number")),
    ("wrong-type-sensor-list", ("sensors", "usbl", "transponder_e_m"), 200.0,
     ("sensors.usbl.transponder_e_m = 200.0", "expected a list")),
    ("wrong-shape-sensor-list", ("sensors", "usbl", "transponder_e_m"), [0.0, 200.0],
     ("sensors.usbl.transponder_e_m = [0.0, 200.0]", "expected a list of 3 numbers")),
    ("wrong-choice", ("sensors", "usbl", "noise_model"), "gaussian",
     ("sensors.usbl.noise_model = 'gaussian'", "allowed values are 'independent', 'arrival_times'")),
    # out of range (the sensor's own checks run at load time, not after the truth)
    ("duration-not-positive", ("scenario", "duration_s"), -5.0, ("scenario.duration_s = -5.0", "must be > 0.0")),
    ("current-too-fast", ("truth", "current", "speed_mps"), 7.0, ("truth.current.speed_mps = 7.0", "must be <= 5.0")),
    ("integrator-too-slow", ("truth", "integrator_rate_hz"), 50.0,
     ("truth.integrator_rate_hz = 50.0", "must be >= 100.0")),
    ("attitude-sd-too-big", ("initial_error", "att_sd_deg"), 120.0,
     ("initial_error.att_sd_deg = 120.0", "must be <= 90.0")),
    ("sensor-sd-negative", ("sensors", "usbl", "range_sd_m"), -0.3,
     ("sensors.usbl.range_sd_m = -0.3", "must be >= 0.0")),
    ("sensor-rate-zero", ("sensors", "magnetometer", "rate_hz"), 0.0,
     ("sensors.magnetometer.rate_hz = 0.0", "must be > 0.0")),
    ("not-finite", ("truth", "current", "from_deg"), float("nan"), ("truth.current.from_deg = nan", "finite")),
    # inconsistent windows
    ("outage-past-end", ("sensors", "usbl", "outages_s"), [[90.0, 110.0], [190.0, 210.0]],
     ("sensors.usbl.outages_s[1] = [190.0, 210.0]", "need 0.0 <= start_s < end_s <= 200.0")),
    ("outage-overlapping", ("sensors", "usbl", "outages_s"), [[90.0, 110.0], [100.0, 120.0]],
     ("sensors.usbl.outages_s[1] = [100.0, 120.0]", "must be sorted and must not overlap")),
    ("outage-unsorted", ("sensors", "usbl", "outages_s"), [[160.0, 180.0], [90.0, 110.0]],
     ("sensors.usbl.outages_s[1] = [90.0, 110.0]", "must be sorted and must not overlap")),
    ("outage-reversed", ("sensors", "usbl", "outages_s"), [[110.0, 90.0]],
     ("sensors.usbl.outages_s[0] = [110.0, 90.0]", "need 0.0 <= start_s < end_s")),
    ("outage-not-a-pair", ("sensors", "usbl", "outages_s"), [[90.0, 100.0, 110.0]],
     ("sensors.usbl.outages_s[0] = [90.0, 100.0, 110.0]", "expected a [start_s, end_s] pair")),
    ("current-end-before-start", ("truth", "current", "end_s"), 120.0,
     ("truth.current window = [125.0, 120.0]", "need 0 <= start_s < end_s <= scenario.duration_s (200.0)")),
    ("current-past-end", ("truth", "current", "end_s"), 250.0,
     ("truth.current window = [125.0, 250.0]", "<= scenario.duration_s (200.0)")),
    # unknown component ids
    ("unknown-plant", ("truth", "plant"), "infant",
     ("truth.plant: unknown plant id 'infant'", "registered plant ids: infante", "did you mean 'infante'?")),
    ("unknown-sensor", ("sensors", "usbll"), {"rate_hz": 1.0},
     ("[sensors.usbll]: unknown sensor id 'usbll'", "registered sensor ids: actuators, imu, magnetometer, usbl",
      "did you mean 'usbl'?")),
    # mission parameters out of what the surrogate can fly (checked by the plant's mission type at load time)
    ("mission-too-fast", ("truth", "mission", "cruise_speed_mps"), 3.0,
     ("truth.mission.cruise_speed_mps = 3.0", "allowed range is (0, 2.6]")),
    ("mission-negative-period", ("truth", "mission", "weave_period_s"), -40.0,
     ("truth.mission.weave_period_s = -40.0", "allowed range is (0, 100000]")),
    ("mission-rise-out-of-the-water", ("truth", "mission", "rise_height_m"), 12.0,
     ("truth.mission.rise_height_m = 12.0", "must be <= truth.mission.initial_depth_m (10.0)")),
    # rate ratios that are not whole numbers
    ("filter-rate-ratio", ("scenario", "filter_rate_hz"), 30.0,
     ("scenario.filter_rate_hz = 30.0", "must divide scenario.imu_rate_hz (100.0) into a whole number")),
    ("filter-faster-than-imu", ("scenario", "filter_rate_hz"), 200.0, ("scenario.filter_rate_hz = 200.0",
                                                                       "whole number of IMU intervals")),
    ("integrator-rate-ratio", ("truth", "integrator_rate_hz"), 150.0,
     ("truth.integrator_rate_hz = 150.0", "must be a whole multiple of scenario.imu_rate_hz (100.0)")),
    ("sensor-rate-ratio", ("sensors", "usbl", "rate_hz"), 3.0,
     ("sensors.usbl.rate_hz = 3.0", "must divide scenario.imu_rate_hz (100.0) into a whole number")),
    # issue #13: 20 Hz divides the 100 Hz truth grid but not the 50 Hz filter: every other sample was lost unsaid
    ("sensor-rate-not-dividing-the-filter", ("sensors", "magnetometer", "rate_hz"), 20.0,
     ("sensors.magnetometer.rate_hz = 20.0", "must divide scenario.filter_rate_hz (50.0)", "would be lost")),
    ("duration-fractional-step", ("scenario", "duration_s"), 200.01,
     ("scenario.duration_s = 200.01", "whole number of filter intervals (1 / scenario.filter_rate_hz = 0.02 s)")),
]


@pytest.mark.parametrize(("path", "value", "fragments"), [case[1:] for case in BAD], ids=[case[0] for case in BAD])
def test_bad_value_is_one_config_error_naming_key_value_and_allowed(registry, paper_raw, path, value, fragments):
    raw = _set(paper_raw, path, value)
    with pytest.raises(ConfigError) as info:
        resolve_scenario(raw, registry)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def test_current_window_is_checked_even_with_zero_speed(registry, paper_raw):
    # A window written out is a statement of intent: a reversed one is an error even while the speed is 0.
    raw = _set(_set(paper_raw, ("truth", "current", "speed_mps"), 0.0), ("truth", "current", "start_s"), 190.0)
    with pytest.raises(ConfigError, match=r"^truth\.current window = \[190\.0, 185\.0\]"):
        resolve_scenario(raw, registry)
    # No window keys and no speed: no current, nothing to check.
    raw = _set(paper_raw, ("truth", "current"), {})
    assert resolve_scenario(raw, registry).data["truth"]["current"]["speed_mps"] == 0.0


def test_outage_windows_on_the_boundaries_are_allowed(registry, paper_raw):
    # Closed windows may touch each other and the scenario's ends (the check is start < end, no overlap).
    raw = _set(paper_raw, ("sensors", "usbl", "outages_s"), [[0, 90], [90, 110], [180, 200]])
    assert resolve_scenario(raw, registry).data["sensors"]["usbl"]["outages_s"] == [
        [0.0, 90.0], [90.0, 110.0], [180.0, 200.0]]


# -- through the command line ---------------------------------------------------------------------------------------

# (case id, text in the paper file, its replacement, fragment of the error line)
CLI_BAD = [
    ("unknown-key", "duration_s = 200.0", "durration_s = 200.0", "unknown key scenario.durration_s = 200.0"),
    ("out-of-range", "att_sd_deg = 1.0", "att_sd_deg = 120.0", "initial_error.att_sd_deg = 120.0: must be <= 90.0"),
    ("outage-past-end", "[160.0, 180.0]]", "[190.0, 210.0]]", "sensors.usbl.outages_s[1] = [190.0, 210.0]"),
    ("unknown-sensor", "[sensors.actuators]", "[sensors.actuatorz]", "[sensors.actuatorz]: unknown sensor id"),
    ("wrong-type", "speed_mps = 0.1", 'speed_mps = "fast"', "truth.current.speed_mps = 'fast'"),
    ("rate-ratio", "filter_rate_hz = 50.0", "filter_rate_hz = 30.0", "scenario.filter_rate_hz = 30.0: must divide"),
]


@pytest.fixture
def isolated_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("NAVBENCH_CACHE_DIR", str(cache))
    return cache


@pytest.mark.parametrize(("old", "new", "fragment"), [c[1:] for c in CLI_BAD], ids=[c[0] for c in CLI_BAD])
def test_cli_error_is_one_line_nonzero_exit_and_no_file(tmp_path, isolated_cache, capsys, old, new, fragment):
    text = PAPER.read_text()
    assert text.count(old) == 1
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new))
    figure = tmp_path / "out" / "mission.png"

    code = cli.main(["scenario", "show", str(bad), "--plot", str(figure)])
    out, err = capsys.readouterr()
    assert code == 2  # ConfigError.exit_code
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("navbench: error: ")
    assert fragment in err
    assert not figure.exists() and not figure.parent.exists()
    assert not isolated_cache.exists()  # the truth was not computed, so not cached either


@pytest.mark.parametrize(("argv_tail", "fragment"), [
    (["--plot", "{tmp}/mission.jpg"], "--plot = '{tmp}/mission.jpg': unsupported figure format '.jpg'; "
                                      "allowed extensions: .png, .svg, .pdf"),
    (["--plot", "{tmp}/mission"], "unsupported figure format '(no extension)'"),
])
def test_cli_rejects_a_bad_plot_path_before_any_work(tmp_path, isolated_cache, capsys, argv_tail, fragment):
    argv = ["scenario", "show", str(PAPER)] + [a.format(tmp=tmp_path) for a in argv_tail]
    code = cli.main(argv)
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and err.count("\n") == 1
    assert fragment.format(tmp=tmp_path) in err
    assert list(tmp_path.iterdir()) == []  # neither the figure nor the truth cache


def test_cli_reports_missing_and_malformed_files(tmp_path, isolated_cache, capsys):
    missing = tmp_path / "nope.toml"
    assert cli.main(["scenario", "show", str(missing)]) == 2
    assert capsys.readouterr().err == f"navbench: error: {missing}: no such file\n"
    broken = tmp_path / "broken.toml"
    broken.write_text("[scenario\nname = 1\n")
    assert cli.main(["scenario", "show", str(broken)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"navbench: error: {broken}: not valid TOML") and err.count("\n") == 1
    assert not isolated_cache.exists()


def test_cli_show_needs_an_action(capsys):
    # `navbench scenario` alone is a usage error (argparse exit 2), not a traceback.
    assert cli.main(["scenario"]) == 2
    assert "ACTION" in capsys.readouterr().err


def test_docs_list_every_key(registry):
    """docs/scenario.md documents every key of the core schema, the mission and each first-party sensor."""
    import inspect

    from navbench.simulation import scenario as schema

    text = (ROOT / "docs" / "scenario.md").read_text()
    tables = {
        "scenario": schema.SCENARIO_FIELDS, "truth": schema.TRUTH_FIELDS, "truth.current": schema.CURRENT_FIELDS,
        "initial_error": schema.INITIAL_ERROR_FIELDS,
        "truth.mission": inspect.signature(registry.get("plant", "infante").obj.mission_type()).parameters,
    }
    tables.update({f"sensors.{sid}": inspect.signature(registry.get("sensor", sid).obj).parameters
                   for sid in ("imu", "magnetometer", "usbl", "actuators")})
    for table, keys in tables.items():
        assert f"[{table}]" in text, table
        for key in keys:
            if (table, key) in {("truth", "mission"), ("truth", "current"), ("truth.mission", "duration_s")}:
                continue  # sub-tables have their own section; the mission's duration is scenario.duration_s
            assert f"`{key}`" in text, f"[{table}] {key} is not documented"
