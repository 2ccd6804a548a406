"""The VD residual's compiled kernel against its numpy reference (``vehicle_dynamics`` ``backend=``)."""

from __future__ import annotations

import numpy as np
import pytest

from navbench.testing import make_context, probe
from navbench_vehicle_dynamics import VehicleDynamicsAiding

pytest.importorskip("numba")


@pytest.mark.parametrize("params", [{}, {"cross_covariance": False}, {"settle_s": 5.0}, {"level": 3}],
                         ids=["paper", "plain-update", "settling", "level-3"])
def test_compiled_residual_equals_the_numpy_reference(params):
    kit = make_context(n_runs=12, duration_s=10.0)
    for t in (1.0, 7.0):
        ref = probe(VehicleDynamicsAiding, kit, {**params, "backend": "numpy"}, t).result
        com = probe(VehicleDynamicsAiding, kit, {**params, "backend": "numba"}, t).result
        np.testing.assert_array_equal(com.valid, ref.valid)
        assert set(com.H) == set(ref.H) and set(com.cross_cov) == set(ref.cross_cov)
        # The same formulas per run, 3x3 sums in index order (numpy: matmul/einsum): rounding of each array's
        # largest term (|z| ~ 1, H entries up to ~10 s⁻¹, R ~ 1e-3); a wrong sign or term is O(1) of an entry.
        for what, c, r in ([("z", com.z, ref.z), ("R", com.R, ref.R)]
                           + [(f"H[{k}]", com.H[k], ref.H[k]) for k in ref.H]
                           + [(f"M[{k}]", com.cross_cov[k], ref.cross_cov[k]) for k in ref.cross_cov]):
            np.testing.assert_allclose(c, r, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(r)))), err_msg=what)


def test_the_current_state_variant_keeps_the_numpy_path():
    kit = make_context(n_runs=3, duration_s=4.0)
    source = VehicleDynamicsAiding(setup=kit.setup(), estimate_current=True)
    assert "current" in probe(VehicleDynamicsAiding, kit, {"estimate_current": True}, 1.0).result.H
    assert source._residual_kernel is not None  # the kernel is there, and the residual still takes numpy


def test_backend_is_checked():
    from navbench.errors import ConfigError

    kit = make_context(n_runs=2, duration_s=4.0)
    with pytest.raises(ConfigError, match=r"^aiding.vehicle_dynamics.backend = 'gpu'"):
        VehicleDynamicsAiding(setup=kit.setup(), backend="gpu")
