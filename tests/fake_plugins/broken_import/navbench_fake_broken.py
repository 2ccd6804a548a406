"""A plugin whose import fails: it needs a package that is not installed."""

import navbench_fake_missing_dependency  # noqa: F401

from navbench import hookimpl


@hookimpl
def navbench_register(registry):
    raise AssertionError("never reached: the import above fails")
