"""Simulation: what one strategy sees and does over a batch of runs.

:mod:`~navbench.simulation.scenario` (the validated scenario), :mod:`~navbench.simulation.strategy` (strategies as
data), :mod:`~navbench.simulation.truth` (the truth integrator and the water current),
:mod:`~navbench.simulation.sampling` (sensor sample grids), :mod:`~navbench.simulation.navigation` (the lockstep
time loop), :mod:`~navbench.simulation.pipeline` (the truth cache, ``run_strategy``),
:mod:`~navbench.simulation.summary` (what a scenario simulates, in numbers). Builds on :mod:`navbench.estimation`;
knows nothing of matrices, stores or reports.
"""
