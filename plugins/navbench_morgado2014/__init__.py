"""navbench plugin ``morgado2014``: the paper as a plugin — its scenario and matrix files, and its report section.

Registers the named scenarios ``morgado2014`` (the paper's scenario and 300-run matrix), ``morgado2014-calibrated``
(the declared calibration in every filter) and ``morgado2014-nocurrent`` (the one-change experiment without the
current), shipped as package data so that ``navbench matrix morgado2014`` works from an installed wheel, and the
report section ``morgado2014`` (:class:`~navbench_morgado2014.study.Morgado2014`: the paper's numbers, which cells are
its filters, what a VD level is).
"""

from importlib.resources import files

from navbench import hookimpl
from navbench_morgado2014.study import PAPER_CLAIMS, Morgado2014

__all__ = ["PAPER_CLAIMS", "SCENARIOS", "Morgado2014", "navbench_register"]

#: Named scenario id → (package-data file, description).
SCENARIOS = {
    "morgado2014": ("morgado2014.toml", "the paper's scenario and Monte Carlo matrix (300 runs, levels 0-3)"),
    "morgado2014-calibrated": ("morgado2014-calibrated.toml",
                               "the paper's matrix with the declared calibration in every filter"),
    "morgado2014-nocurrent": ("morgado2014-nocurrent.toml", "the paper's matrix without the water current"),
}


@hookimpl
def navbench_register(registry):
    """The paper's named scenarios and its report section."""
    for scenario_id, (filename, description) in SCENARIOS.items():
        registry.add_scenario(scenario_id, files(__name__) / "scenarios" / filename, description=description)
    registry.add_report_section("morgado2014", Morgado2014)
