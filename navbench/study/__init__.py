"""The study: many strategies on many runs, on identical noise draws, stored and reduced to numbers.

:mod:`~navbench.study.matrix` (matrix files, sweeps, cells, work units), :mod:`~navbench.study.executors` (serial,
process and Dask executors), :mod:`~navbench.study.store` (the resumable, checksummed result store),
:mod:`~navbench.study.results` (batch results as labelled datasets), :mod:`~navbench.study.metrics` (per-run and
over-runs statistics). Builds on :mod:`navbench.simulation`; knows nothing of reports.
"""
