"""navbench plugin ``strapdown``: the multirate strapdown INS of paper §II (Savage's coning/sculling/scrolling)."""

from navbench import hookimpl
from navbench_strapdown.ins import StrapdownINS, cycle_integrals, psd_from_sample_std

__all__ = ["StrapdownINS", "cycle_integrals", "navbench_register", "psd_from_sample_std"]


@hookimpl
def navbench_register(registry):
    """Register the propagator ``strapdown``, the default INS of a strategy."""
    registry.add_propagator("strapdown", StrapdownINS, default=True)
