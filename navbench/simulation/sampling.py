"""Sample grids of sensors on the truth's time grid."""

from __future__ import annotations

import numpy as np

from navbench.errors import ConfigError


def sample_indices(time_s, rate_hz: float, key: str, first_period: int = 0) -> np.ndarray:
    """Truth-grid indices ``k · s`` for ``k >= first_period``, every ``s = truth rate / rate_hz`` truth steps.

    An integer step (not ``round(t · rate)``) keeps every sample time bit-identical to a truth (and filter) time.
    """
    time_s = np.asarray(time_s, dtype=float)
    if time_s.ndim != 1 or time_s.size < 2:
        raise ValueError(f"truth.time_s must be a 1-D grid of at least 2 samples, got shape {time_s.shape}")
    dt_s = (time_s[-1] - time_s[0]) / (time_s.size - 1)
    # A uniform grid built as k·dt deviates from k·dt by rounding only (~1e-16 relative).
    if np.max(np.abs(np.diff(time_s) - dt_s)) > 1e-9 * dt_s:
        raise ValueError("truth.time_s must be a uniform grid")
    step = 1.0 / (rate_hz * dt_s)
    if abs(step - round(step)) > 1e-6 or round(step) < 1:
        raise ConfigError(f"{key} = {rate_hz!r}: must divide the truth rate ({1.0 / dt_s:g} Hz) into a whole number "
                          f"of truth steps")
    return np.arange(first_period * round(step), time_s.size, round(step))


__all__ = ["sample_indices"]
