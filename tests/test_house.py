"""The house rules of issue #14: the core names no plugin, the package graph has no import cycle, components are
checked against their protocols when registered and built, and a second vehicle needs no change to the core."""

from __future__ import annotations

import ast
import re
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import navbench
from navbench import cli, hookimpl
from navbench.errors import PluginError
from navbench.plugins import PluginManager, load_registry
from navbench.protocols import SensorData
from navbench.testing import check_plant, check_sensor, check_sensor_batch_independence

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "navbench"
TOY_DIR = Path(__file__).resolve().parent / "fake_plugins" / "toy_plant"
FIRST_PARTY_IDS = ("usbl", "imu", "vehicle_dynamics", "infante", "strapdown", "usbl_tight", "magnetometer",
                   "actuators")


# -- the core names no plugin ----------------------------------------------------------------------------------------

def test_core_names_no_plugin_id():
    """The issue's done-check: no quoted first-party plugin id in navbench/ outside the conformance kit."""
    pattern = re.compile('"(' + "|".join(FIRST_PARTY_IDS) + ')"')
    hits = [f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
            for path in sorted(CORE.rglob("*.py")) if path.name != "testing.py"
            for i, line in enumerate(path.read_text("utf-8").splitlines(), start=1) if pattern.search(line)]
    assert hits == []


def test_the_check_above_can_fail(tmp_path):
    line = 'DEFAULT = "infante"\n'
    assert re.search('"(' + "|".join(FIRST_PARTY_IDS) + ')"', line)


# -- the import graph --------------------------------------------------------------------------------------------------

def _module_name(path: Path, base: Path = ROOT) -> str:
    parts = path.relative_to(base).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str], base: Path = ROOT) -> set[str]:
    """The known ``modules`` that ``path`` imports anywhere (module level and inside functions: a function-local
    import is still an import), except under ``if TYPE_CHECKING:`` (annotations only, never executed).
    ``from package import submodule`` is an edge to the submodule, ``from module import name`` to the module."""
    tree = ast.parse(path.read_text("utf-8"))
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(child) for stmt in node.body for child in ast.walk(stmt))
    this = _module_name(path, base)
    found = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names = [f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in modules else node.module
                     for alias in node.names]
        else:
            continue
        for name in names:
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name and name != this:
                found.add(name)
    return found


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _graph() -> dict[str, set[str]]:
    """The import graph of the core and of every first-party plugin package."""
    files = [(p, ROOT) for p in sorted(CORE.rglob("*.py"))]
    files += [(p, ROOT / "plugins") for p in sorted((ROOT / "plugins").rglob("*.py"))]
    modules = {_module_name(p, base) for p, base in files}
    return {_module_name(p, base): _imports(p, modules, base) for p, base in files}


def test_no_import_cycles_in_the_core_or_the_plugins():
    assert _cycles(_graph()) == []


#: The core's layers, bottom up: a module may import its own layer and those below, never one above.
LAYERS = ("estimation", "simulation", "study", "report", "commands")


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "navbench" or len(parts) < 2:
        return None
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else (len(LAYERS) if parts[1] == "cli" else None)


def test_layers_import_downwards_only():
    graph = _graph()
    upward = [f"{m} -> {d}" for m, deps in sorted(graph.items()) if _layer(m) is not None
              for d in sorted(deps) if _layer(d) is not None and _layer(d) > _layer(m)]
    assert upward == []


def test_the_layer_check_can_fail():
    assert _layer("navbench.simulation.navigation") < _layer("navbench.study.matrix") < _layer("navbench.cli")
    assert _layer("navbench.protocols") is None  # the contracts are below every layer


def test_every_core_module_imports():
    import importlib

    for path in sorted(CORE.rglob("*.py")):
        importlib.import_module(_module_name(path))


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


# -- protocols checked at registration ---------------------------------------------------------------------------------

class _NoMission:
    """A plant without mission_type/fly."""

    def accelerations(self, vel_b, omega_b, mat_eb, fctrl):
        return vel_b, omega_b


def _registry_with(plugin) -> None:
    pm = PluginManager(blocked=())
    pm.register(plugin, name="navbench_half_plant")
    return pm.build_registry()


class HalfPlantPlugin:
    @staticmethod
    @hookimpl
    def navbench_register(registry):
        registry.add("plant", "half", _NoMission)


def _not_a_sensor(**params):
    return object()


class GhostSensorPlugin:
    @staticmethod
    @hookimpl
    def navbench_register(registry):
        registry.add_sensor("ghost", _not_a_sensor)


def test_a_plant_without_its_protocol_is_one_plugin_error():
    with pytest.raises(PluginError) as info:
        _registry_with(HalfPlantPlugin)
    message = str(info.value)
    assert "\n" not in message
    assert "plugin 'test_house:HalfPlantPlugin'" in message and "plant 'half'" in message
    assert message.endswith("does not satisfy navbench.protocols.Plant: missing fly, mission_type")


def test_a_factory_that_builds_a_non_sensor_is_caught_when_built():
    registry = _registry_with(GhostSensorPlugin)
    with pytest.raises(PluginError, match=r"^sensor 'ghost' of plugin 'test_house:GhostSensorPlugin' .*: missing "
                                          r"measure, name$"):
        registry.create("sensor", "ghost")


def test_defaults_come_from_plugins():
    registry = load_registry()
    assert registry.default("plant") == "infante" and registry.default("propagator") == "strapdown"

    class Plugin:
        @staticmethod
        @hookimpl
        def navbench_register(registry):
            registry.add_plant("other", _NoMission, default=True)

    with pytest.raises(PluginError):  # not a plant at all, and the check comes first
        _registry_with(Plugin)


# -- the conformance kit on sensors and plants ----------------------------------------------------------------

@pytest.mark.parametrize("sensor_id", ["imu", "magnetometer", "usbl", "actuators"])
def test_first_party_sensors_pass_the_kit(sensor_id):
    registry = load_registry()
    from navbench.testing import make_context

    kit = make_context(n_runs=3, duration_s=4.0)
    params = kit.scenario.data["sensors"][sensor_id]
    check_sensor(registry.get("sensor", sensor_id).obj, n_runs=3, duration_s=4.0, params=params)


class _BatchNoise:
    """A sensor whose noise comes from one generator for the whole batch: run i depends on the batch."""

    name = "batchy"

    def measure(self, truth, streams):
        rng = np.random.default_rng(0)
        t = truth.time_s[::10]
        values = {"x_m": rng.normal(size=(streams.n_runs, t.size))}
        return SensorData(time_s=t, values=values, valid=np.ones((streams.n_runs, t.size), bool))


def test_the_sensor_check_catches_batch_dependent_noise():
    from navbench.testing import make_context

    with pytest.raises(AssertionError, match=r"run 1 alone vs in the batch of 3: values\['x_m'\]"):
        check_sensor_batch_independence(_BatchNoise, make_context(n_runs=3, duration_s=4.0))


def test_infante_passes_the_plant_check():
    from navbench_infante import InfantePlant

    check_plant(InfantePlant, n_runs=3, duration_s=4.0)


def _toy():
    sys.path.insert(0, str(TOY_DIR))
    try:
        import navbench_toy_plant
    finally:
        sys.path.remove(str(TOY_DIR))
    return navbench_toy_plant


class _BatchPerturbed:
    """A plant whose perturbed parameters come from one generator for the whole batch."""

    mission_type = staticmethod(lambda: None)
    fly = staticmethod(lambda *a: None)

    def __init__(self, params=None, *, perturbation=None, streams=None):
        n = streams.n_runs if streams is not None else 1
        self.gain = np.random.default_rng(1).normal(size=(n, 1)) if perturbation else np.ones((1, 1))

    def accelerations(self, vel_b, omega_b, mat_eb, fctrl):
        return -self.gain * vel_b, -self.gain * omega_b


def test_the_plant_check_catches_batch_dependent_parameters():
    with pytest.raises(AssertionError, match=r"run 1 alone vs in the batch of 3"):
        check_plant(_BatchPerturbed, n_runs=3, duration_s=4.0)


# -- a second vehicle, without touching the core ---------------------------------------------------------------------

TOY_SCENARIO = textwrap.dedent("""
    [scenario]
    name = "toy-cruise"
    duration_s = 20.0
    [truth]
    plant = "toy"
    [truth.mission]
    speed_mps = 1.2
    heading_deg = 60.0
    [sensors.imu]
    [sensors.magnetometer]
    [sensors.usbl]
    transponder_e_m = [0.0, 50.0, 0.0]
    outages_s = [[8.0, 12.0]]
    [matrix]
    strategies = ["unaided"]
    runs = 4
    settle_s = 5.0
""")


def test_a_toy_plant_runs_unaided_through_navbench_matrix(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(TOY_DIR))
    path = tmp_path / "toy.toml"
    path.write_text(TOY_SCENARIO)
    out = tmp_path / "store"
    assert cli.main(["-p", "navbench_toy_plant", "matrix", str(path), "--out", str(out)]) == 0, capsys.readouterr()
    from navbench.study.store import open_cell, read_runs

    runs = read_runs(out)
    assert len(runs) == 4 and not runs["diverged"].any()
    ds = open_cell(out, "unaided")
    # The USBL and the magnetometer keep the INS on a straight cruise: metres, not hundreds of metres.
    assert float(np.nanmax(np.abs(ds["pos_err"].values[:, -1]))) < 20.0
    # The outage travelled from the USBL's data into the results and into the drift metric.
    assert np.isfinite(runs["drift_outage1_m"]).all()
    assert cli.main(["-p", "navbench_toy_plant", "report", str(out), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "summary.md").read_text()
    assert "No reference study applies" in text  # the paper's numbers are not quoted for another vehicle


def test_the_toy_plant_passes_the_plant_check(tmp_path):
    toy = _toy()
    check_plant(toy.ToyPlant, scenario=_toy_raw(), n_runs=3, duration_s=4.0,
                registry=load_registry(extra_plugins=(toy,)))


def _toy_raw():
    import tomllib

    raw = tomllib.loads(TOY_SCENARIO)
    raw.pop("matrix")
    return raw


# -- the paper as a plugin ---------------------------------------------------------------------------------------------

def test_the_paper_is_a_named_scenario(capsys):
    assert cli.main(["scenario", "list"]) == 0
    listed = capsys.readouterr().out
    assert "morgado2014" in listed and "morgado2014-calibrated" in listed
    from navbench.study.matrix import load_matrix

    plan = load_matrix("morgado2014", load_registry(), runs=2)
    assert plan.scenario.name == "morgado2014" and len(plan.cells) == 5
    assert cli.main(["matrix", "morgado2015", "--runs", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no registered scenario 'morgado2015'" in err and "did you mean" in err


def test_the_report_section_applies_to_the_paper_only():
    from navbench.report import NO_REFERENCE, select_reference
    from navbench_morgado2014 import Morgado2014

    registry = load_registry()
    assert isinstance(select_reference({"scenario": {"truth": {"plant": "infante"}}}, registry), Morgado2014)
    assert select_reference({"scenario": {"truth": {"plant": "toy"}}}, registry) is NO_REFERENCE


def test_package_version_is_the_distributions():
    import importlib.metadata

    assert importlib.metadata.version("navbench") == navbench.__version__
