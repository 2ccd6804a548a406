"""navbench plugin ``iekf``: a right-invariant EKF on SE₂(3) with additive biases, in the paper's error coordinates
(beyond the paper: issue #16's second new estimator; see :mod:`navbench_iekf.filter`)."""

from navbench import hookimpl
from navbench_iekf.filter import InvariantEKF

__all__ = ["InvariantEKF", "navbench_register"]


@hookimpl
def navbench_register(registry):
    """Register the estimator ``iekf``."""
    registry.add_estimator("iekf", InvariantEKF,
                           description="right-invariant EKF on SE2(3) with additive biases: the group retraction "
                                       "and the covariance carried with the estimate, the paper EKF's kernels")
