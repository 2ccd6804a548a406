"""A well-behaved third-party plugin, installed as distribution navbench-fake-good 1.2.3."""

from navbench import hookimpl


class FakePlant:
    """Fake plant that does nothing (plugin-loading tests)."""

    # The members of navbench.protocols.Plant (checked when a plant is registered); never called here.
    @staticmethod
    def mission_type():
        return dict

    @staticmethod
    def fly(mission, current, imu_rate_hz, integrator_rate_hz):
        raise NotImplementedError

    def accelerations(self, vel_b, omega_b, mat_eb, fctrl):
        raise NotImplementedError


def fake_depth(**params):
    """Fake depth sensor factory (plugin-loading tests)."""
    return params


@hookimpl
def navbench_register(registry):
    registry.add("plant", "fake-plant", FakePlant)
    registry.add("sensor", "fake-depth", fake_depth, description="explicit description wins over the docstring")
