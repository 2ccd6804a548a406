"""A plugin that is importable but not installed (no dist-info): loaded with register() or ``navbench -p``."""

from navbench import hookimpl


class FakeDvl:
    """Fake DVL aiding source (plugin-loading tests)."""

    def residual(self, ctx):  # navbench.protocols.AidingSource, checked when the source is registered
        return None


@hookimpl
def navbench_register(registry):
    registry.add("aiding", "fake-dvl", FakeDvl)
