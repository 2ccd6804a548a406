"""navbench — compare inertial-navigation aiding strategies on identical Monte Carlo noise draws.

Conventions (they hold everywhere in navbench and its first-party plugins; third-party plugins should keep them):

Frames
    ``e``  earth frame, local North-East-Down (x north, y east, z down), flat earth, constant gravity.
    ``b``  body frame, x forward, y starboard, z down, origin at the IMU.

Names carry the frame of a vector and the direction of a rotation matrix, the way pyins does:
``pos_e``, ``vel_e`` (position, velocity of the IMU in ``e``), ``vel_b`` (the same velocity resolved in ``b``),
``omega_b`` (angular velocity of ``b`` w.r.t. ``e``, resolved in ``b``), ``mat_eb`` (rotates ``b`` vectors into ``e``:
``x_e = mat_eb @ x_b``), ``lever_b``.

Units
    SI and radians inside. Degrees, mg, deg/s, µGauss appear only at the edges (configuration files, reports),
    converted through the named constants of :mod:`navbench.units`.

Shapes
    Batch-first: every per-run array has the Monte Carlo run axis first, ``(n_runs, ...)``; core dimensions come
    last as in ``numpy.linalg`` (``(..., M, M)``) and ``scipy.spatial.transform.Rotation`` (``(..., 3)``).
    Time series add a time axis after the run axis: ``(n_runs, n_time, ...)``; quantities shared by every run
    (the truth trajectory) have no run axis: ``(n_time, ...)``.

Errors (paper eqs. 4–6)
    Linear errors are estimate − truth: ``δp = p̂ − p``, ``δv = v̂ − v``, ``δb = b̂ − b``.
    The attitude error rotation vector ``δλ`` is defined by ``R̃(δλ) = R̂ Rᵀ`` (``R = mat_eb``); it is expressed in
    ``e``. Direct-feedback correction (paper eq. 7 and below): ``R̂⁺ = R̃ᵀ(δλ̂) R̂⁻``, ``p̂⁺ = p̂⁻ − δp̂`` etc.

Quaternions, where they appear, say their scalar position (scipy's convention: scalar last).
"""

__version__ = "0.1.0"

from navbench.hookspecs import hookimpl  # noqa: E402  (the marker plugins decorate their hooks with)

__all__ = ["__version__", "hookimpl"]
