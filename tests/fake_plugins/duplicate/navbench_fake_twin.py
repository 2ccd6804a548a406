"""A plugin that claims the plant id of navbench_fake_good."""

from navbench import hookimpl


class TwinPlant:
    """Another plant under the same id."""


@hookimpl
def navbench_register(registry):
    registry.add("plant", "fake-plant", TwinPlant)
