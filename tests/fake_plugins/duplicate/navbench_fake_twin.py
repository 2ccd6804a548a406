"""A plugin that claims the plant id of navbench_fake_good."""

from navbench import hookimpl


class TwinPlant:
    """Another plant under the same id."""

    # The members of navbench.protocols.Plant (checked when a plant is registered); never called here.
    @staticmethod
    def mission_type():
        return dict

    @staticmethod
    def fly(mission, current, imu_rate_hz, integrator_rate_hz):
        raise NotImplementedError

    def accelerations(self, vel_b, omega_b, mat_eb, fctrl):
        raise NotImplementedError


@hookimpl
def navbench_register(registry):
    registry.add("plant", "fake-plant", TwinPlant)
