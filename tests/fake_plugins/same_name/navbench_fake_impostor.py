"""A plugin whose distribution declares the entry-point name of navbench-fake-good."""

from navbench import hookimpl


@hookimpl
def navbench_register(registry):
    registry.add("metric", "fake-impostor", dict)
