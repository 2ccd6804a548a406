"""The registered plant ``infante``: the surrogate's dynamics with its mission and its perturbed parameter sets.

The module sits above :mod:`~navbench_infante.model` (the dynamics), :mod:`~navbench_infante.mission` (the paper's
mission, flown by the dynamics) and :mod:`~navbench_infante.perturb` (the levels), so none of those imports another
back (no import cycle).
"""

from __future__ import annotations

from navbench_infante.mission import MissionParameters, fly_mission
from navbench_infante.model import InfanteDynamics, InfanteParameters, nominal_parameters
from navbench_infante.perturb import perturbed_parameters

__all__ = ["InfantePlant"]


class InfantePlant(InfanteDynamics):
    """INFANTE AUV surrogate (:class:`navbench.protocols.Plant`): the dynamics of
    :class:`~navbench_infante.model.InfanteDynamics`, built from ``params`` (a batch of parameter sets; default one
    nominal set), or from ``perturbation`` (level 0–3, or a float relative σ) with ``streams``
    (:class:`navbench.rng.RunStreams`): one perturbed set per run."""

    # -- truth generation (the core's simulation layer calls these two; see navbench.simulation.pipeline) -------------
    @staticmethod
    def mission_type():
        """The type of ``[truth.mission]``: :class:`navbench_infante.mission.MissionParameters`."""
        return MissionParameters

    @staticmethod
    def fly(mission, current, imu_rate_hz: float, integrator_rate_hz: float):
        """The truth of ``mission`` flown by the nominal surrogate (:func:`navbench_infante.mission.fly_mission`)."""
        return fly_mission(mission, current=current, imu_rate_hz=imu_rate_hz, integrator_rate_hz=integrator_rate_hz)

    def __init__(self, params: InfanteParameters | None = None, *, perturbation=None, streams=None) -> None:
        if params is None:
            if perturbation is None or streams is None:
                params = nominal_parameters(1 if streams is None else streams.n_runs)
            else:
                params = perturbed_parameters(perturbation, streams)
        super().__init__(params)
