"""Perturbed parameter sets of the INFANTE surrogate (paper Table I), one per Monte Carlo run.

Level 0 is the nominal set exactly. Levels 1, 2, 3 perturb

* the rigid body by *absolute* 1σ (Table I): mass 10 kg, density 10 kg/m³, buoyancy and weight 10 N each
  (independently: the embedded model may be slightly non-neutral), each diagonal inertia entry 10 kg m², each CG
  and CB coordinate 0.1 mm;
* every hydrodynamic coefficient by a *relative* 1σ of 3 %, 10 %, 30 %: ``c = c₀ (1 + σ z)``. "Hydrodynamic" here is
  every entry of :attr:`InfanteParameters.hydro`: the NPS derivatives, the ellipsoid added mass (``Xudot`` …: an
  added-mass derivative is a hydrodynamic derivative in the SNAME/Fossen sense, and keeping it exact would make the
  embedded model's inertia optimistic), the roll-plane derivative, the cross-flow and propulsion coefficients.
  Zero coefficients (``Kprop``, ``Nprop``) stay zero. The paper's count of 45 refers to Silvestre's unpublished
  model; the surrogate has more terms, all perturbed alike.

A float ``level`` is a relative σ for sweeps (0.0–0.5), with the same rigid-body σ (none at 0.0).
Draws come from ``streams.normal("plant_params", (K,))`` in the fixed order of :func:`perturbation_names`, so run
``i`` gets the same set whatever batch it is in.
"""

from __future__ import annotations

import numbers
from dataclasses import replace
from types import MappingProxyType

from navbench.rng import RunStreams
from navbench_infante.model import InfanteParameters, nominal_parameters, parameter_table

STREAM = "plant_params"
MAX_RELATIVE_SIGMA = 0.5
#: Relative 1σ of the hydrodynamic coefficients at levels 0, 1, 2, 3 (``parameters.toml``, ``[perturbation]``; paper
#: §V-B: nominal, 3 %, 10 %, 30 %): the one place a level is defined (the VD aiding and the paper's report read it).
LEVEL_SIGMAS: tuple[float, ...] = tuple(float(s) for s in parameter_table()["perturbation"]["relative_sigma"])


def relative_sigma(level: int | float) -> float:
    """The relative 1σ of the hydrodynamic coefficients for a level (int 0–3) or a float σ in [0, 0.5]."""
    if isinstance(level, numbers.Integral) and not isinstance(level, bool):
        sigmas = LEVEL_SIGMAS
        if not 0 <= level < len(sigmas):
            raise ValueError(f"perturbation level {level} not in 0..{len(sigmas) - 1}")
        return float(sigmas[level])
    if isinstance(level, numbers.Real) and not isinstance(level, bool):
        if not 0.0 <= float(level) <= MAX_RELATIVE_SIGMA:
            raise ValueError(f"relative sigma {level} not in [0, {MAX_RELATIVE_SIGMA}] (levels are ints 0..3)")
        return float(level)
    raise TypeError(f"perturbation level must be an int level or a float relative sigma, got {level!r}")


def perturbation_names() -> tuple[str, ...]:
    """Every perturbed scalar, in draw order (rigid-body fields split per component, then hydro names sorted)."""
    return tuple(nominal_parameters(1).as_flat())


def perturbed_parameters(level: int | float, streams: RunStreams) -> InfanteParameters:
    """One INFANTE-surrogate parameter set per run of ``streams`` (batch (N, ...)), at ``level`` (see module doc)."""
    nominal = nominal_parameters(streams.n_runs)
    sigma = relative_sigma(level)
    if sigma == 0.0:
        return nominal
    sig_rb = parameter_table()["rigid_body_sigma"]
    flat_nominal = nominal.as_flat()
    z = streams.normal(STREAM, (len(flat_nominal),))  # (N, K), column order = perturbation_names()
    col = {name: j for j, name in enumerate(flat_nominal)}

    rigid = {}
    for field_name in InfanteParameters.RIGID_FIELDS:
        value = getattr(nominal, field_name)
        cols = [col[field_name]] if value.ndim == 1 else [col[f"{field_name}[{i}]"] for i in range(value.shape[1])]
        draw = z[:, cols].reshape(value.shape)
        rigid[field_name] = value + float(sig_rb[field_name]) * draw
    hydro = {name: c0 * (1.0 + sigma * z[:, col[name]]) for name, c0 in nominal.hydro.items()}
    return replace(nominal, **rigid, hydro=MappingProxyType(hydro))
