"""Result datasets: one ``xarray.Dataset`` per cell (strategy x scenario x runs), written atomically as netCDF.

Dims ``(run, time, axis)``; ``axis`` is ``n e d`` for e-frame vectors, ``x y z`` for body-frame ones and
``roll pitch yaw`` for Euler angles (each variable's ``frame`` attribute says which). Variables are float32, units
and frames in attributes, and every variable of :class:`navbench.simulation.navigation.BatchResult` is kept.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from navbench.simulation.navigation import BatchResult

VARIABLE_ATTRS: dict[str, dict[str, str]] = {
    "pos_err": {"units": "m", "frame": "e (NED)", "long_name": "position error, estimate - truth"},
    "vel_err": {"units": "m/s", "frame": "e (NED)", "long_name": "velocity error, estimate - truth"},
    "att_err": {"units": "rad", "frame": "e (NED)", "long_name": "attitude error rotation vector dλ, R(dλ) = R̂ Rᵀ"},
    "euler_err": {"units": "rad", "frame": "roll pitch yaw", "long_name": "Euler angle error, estimate - truth"},
    "pos_sd": {"units": "m", "frame": "e (NED)", "long_name": "filter 1-sigma of the position error"},
    "vel_sd": {"units": "m/s", "frame": "e (NED)", "long_name": "filter 1-sigma of the velocity error"},
    "att_sd": {"units": "rad", "frame": "e (NED)", "long_name": "filter 1-sigma of the attitude error"},
    "nees": {"units": "1", "long_name": "normalised estimation error squared of the full error state"},
    "vd_vel_err": {"units": "m/s", "frame": "b", "long_name": "VD model integrated linear velocity error (Fig. 7)"},
    "vd_acc_err": {"units": "m/s2", "frame": "b", "long_name": "VD model linear acceleration error (Fig. 8)"},
    "vd_omega_err": {"units": "rad/s", "frame": "b", "long_name": "VD model angular velocity error (Fig. 9)"},
}
AXIS_LABELS = {"e (NED)": ["n", "e", "d"], "b": ["x", "y", "z"], "roll pitch yaw": ["roll", "pitch", "yaw"]}


def batch_to_dataset(result: BatchResult, attrs: Mapping[str, Any] | None = None):
    """The dataset of one batch (or of a whole cell, after :func:`concat_batches`)."""
    import xarray as xr

    data_vars = {}
    for name, values in result.arrays.items():
        meta = dict(VARIABLE_ATTRS.get(name, {}))
        if values.ndim == 3:
            axis_dim = "axis_" + {"e (NED)": "ned", "b": "xyz", "roll pitch yaw": "rpy"}.get(meta.get("frame"), "xyz")
            data_vars[name] = (("run", "time", axis_dim), values.astype(np.float32), meta)
        else:
            data_vars[name] = (("run", "time"), values.astype(np.float32), meta)
    for source, values in result.nis.items():
        data_vars[f"nis_{source}"] = (("run", "time"), values.astype(np.float32),
                                      {"units": "1", "long_name": f"normalised innovation squared of {source}"})
        data_vars[f"nis_dof_{source}"] = (("run", "time"), result.nis_dof[source].astype(np.int16),
                                          {"units": "1", "long_name": f"residual rows of {source} (0: no update)"})
    for source, counts in result.gated.items():
        data_vars[f"gated_{source}"] = (("run",), counts.astype(np.int32),
                                        {"long_name": f"residuals of {source} rejected by its chi-square gate"})
    data_vars["diverged"] = (("run",), result.diverged.astype(np.int8), {"long_name": "1 if the filter diverged"})
    data_vars["diverged_at_s"] = (("run",), result.diverged_at_s, {"units": "s"})
    coords = {
        "run": np.asarray(result.runs, dtype=np.int64),
        "time": ("time", result.time_s, {"units": "s"}),
        "axis_ned": ["n", "e", "d"],
        "axis_xyz": ["x", "y", "z"],
        "axis_rpy": ["roll", "pitch", "yaw"],
    }
    ds = xr.Dataset(data_vars, coords=coords)
    ds.attrs.update({"nees_dof": int(result.nees_dof), **{k: str(v) for k, v in result.attrs.items()}})
    if attrs:
        ds.attrs.update({k: (v if isinstance(v, (int, float, str)) else str(v)) for k, v in attrs.items()})
    return ds


# Re-exported: navbench.study.results.open_cell(results_dir, cell) and the dataset I/O, which the store owns.
from navbench.study.store import open_cell, open_dataset, write_atomic  # noqa: E402, F401

__all__ = ["AXIS_LABELS", "batch_to_dataset", "open_cell", "open_dataset", "write_atomic"]
