"""navbench plugin ``infante``: a *surrogate* of the INFANTE AUV (plant ``infante``) and the paper's mission.

INFANTE's own rigid-body data (Morgado et al. 2014, Table I) with NPS AUV II hydrodynamic derivatives, ellipsoid
added mass and a sized propeller model — not Silvestre's (unpublished) INFANTE model. See
``docs/infante-surrogate.md``.

The plant factory accepts ``params`` (an :class:`~navbench_infante.model.InfanteParameters` batch), or
``perturbation`` (level 0–3 or a float relative σ) with ``streams`` for one perturbed set per run.
"""

from navbench import hookimpl
from navbench_infante.model import InfanteDynamics, InfanteParameters, nominal_parameters
from navbench_infante.perturb import perturbed_parameters
from navbench_infante.plant import InfantePlant

__all__ = ["InfanteDynamics", "InfanteParameters", "InfantePlant", "nominal_parameters", "perturbed_parameters"]


@hookimpl
def navbench_register(registry):
    """Registers plant ``infante`` (the INFANTE AUV surrogate), the default plant of a scenario."""
    registry.add_plant(
        "infante", InfantePlant, default=True,
        description="INFANTE AUV surrogate (Table I rigid body + NPS AUV II hydrodynamics), batched over runs",
    )
