"""A plugin that imports fine but whose registration hook raises."""

from navbench import hookimpl


def _load_calibration():
    raise RuntimeError("calibration table missing")


@hookimpl
def navbench_register(registry):
    _load_calibration()
