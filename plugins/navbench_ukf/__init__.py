"""navbench plugin ``ukf``: an error-state unscented filter, the INS error predicted through the nonlinear strapdown
error dynamics (beyond the paper: issue #16's first new estimator; see :mod:`navbench_ukf.filter`)."""

from navbench import hookimpl
from navbench_ukf.filter import UnscentedErrorStateFilter, merwe_weights

__all__ = ["UnscentedErrorStateFilter", "merwe_weights", "navbench_register"]


@hookimpl
def navbench_register(registry):
    """Register the estimator ``ukf``."""
    registry.add_estimator("ukf", UnscentedErrorStateFilter,
                           description="error-state unscented filter: sigma points through the nonlinear INS error "
                                       "dynamics, the paper EKF's update")
