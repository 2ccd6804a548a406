"""Compiled helpers of the core's hot path (optional: numba; each has its numpy form beside its caller).

:func:`all_finite` tells whether an array holds no NaN or inf: what an aiding source's residual asks at every sample.
In numpy it is a reduction (``math.isfinite(a.sum())``, ~1.5 µs alone at a few runs, more among the filter loop's
other calls, where the ufunc machinery's code has left the caches); compiled, one small call.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def all_finite(a):
    """Whether every entry of ``a`` (any shape, any strides, a float or int dtype) is finite. Exact: no sum, so
    finite entries whose sum would overflow are finite."""
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True
