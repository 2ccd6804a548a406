"""navbench plugin: embedded vehicle-dynamics aiding (Morgado et al. 2014 §IV) and the paper's strategies."""

import tomllib
from importlib.resources import files

from navbench import hookimpl
from navbench_vehicle_dynamics.aiding import VehicleDynamicsAiding


@hookimpl
def navbench_register(registry):
    registry.add("aiding", "vehicle_dynamics", VehicleDynamicsAiding)
    strategies = tomllib.loads(files(__name__).joinpath("strategies.toml").read_text(encoding="utf-8"))
    for strategy_id, data in strategies.items():
        registry.add("strategy", strategy_id, data, description=data["description"])
