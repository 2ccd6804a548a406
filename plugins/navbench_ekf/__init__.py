"""navbench plugin ``ekf``: the paper's estimator, the first-order error-state EKF in direct feedback (paper §II-C).

The filter itself is core code (:class:`navbench.estimation.ekf.ErrorStateEKF`: block-sparse, batched over runs, a
numba and a numpy backend); this plugin makes it the estimator a strategy gets when it names none, as the
``strapdown`` plugin does for the INS. Strategy parameters: ``backend`` (``"numba"``, ``"numpy"``), ``pd_check_every``
and ``chunk_runs`` (see the class).
"""

from navbench import hookimpl
from navbench.estimation.ekf import ErrorStateEKF

__all__ = ["ErrorStateEKF", "navbench_register"]


@hookimpl
def navbench_register(registry):
    """Register the estimator ``ekf``, the default estimator of a strategy."""
    registry.add_estimator("ekf", ErrorStateEKF, default=True,
                           description="the paper's first-order error-state EKF in direct feedback (block-sparse, "
                                       "batched over runs)")
