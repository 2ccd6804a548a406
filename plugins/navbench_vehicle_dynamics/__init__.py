"""navbench plugin: embedded vehicle-dynamics aiding (Morgado et al. 2014 §IV) and the paper's strategies."""

from navbench import hookimpl
from navbench_vehicle_dynamics.aiding import VehicleDynamicsAiding


@hookimpl
def navbench_register(registry):
    registry.add_aiding("vehicle_dynamics", VehicleDynamicsAiding)
    registry.add_strategies(__name__)  # strategies.toml: the strategies, as data
