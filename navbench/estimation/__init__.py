"""Estimation: the filter maths, independent of any vehicle or sensor.

:mod:`~navbench.estimation.so3` (batched rotations: skew, exp, log, Euler angles), :mod:`~navbench.estimation.ekf`
(the batched error-state EKF: block-sparse prediction, correlated update, divergence flags; its numba kernels in
:mod:`~navbench.estimation._ekf_kernels`). Imports nothing above it.
"""
