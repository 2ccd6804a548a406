"""Pooled roll, pitch and yaw RMS per cell of a result store, and the roll : pitch ratio (for the field sweep).

    .venv/bin/python benchmarks/attitude_table.py results/field-sweep [--window T0:T1]

The paper's unaided roll : pitch RMS ratio is ≈ 25 (§V-C, Fig. 6); docs/results-morgado2014.md reads this table.
Pooled RMS = sqrt(mean over runs of the per-run RMS²) of runs.parquet (t >= settle_s), diverged runs left out; with
``--window`` the same over T0 <= t <= T1 from the cell datasets' Euler-angle errors.
"""

from __future__ import annotations

import sys

import numpy as np

from navbench.study.metrics import pooled_rms
from navbench.study.store import read_runs


def attitude_table(results_dir: str):
    """One row per cell: runs, pooled roll / pitch / yaw RMS (deg), roll : pitch. → pandas.DataFrame."""
    import pandas as pd

    runs = read_runs(results_dir)
    rows = []
    for cell, part in runs.groupby("cell", sort=False):
        kept = part[~part["diverged"].astype(bool)]
        roll, pitch, yaw = (pooled_rms(kept[f"{a}_rms_deg"].to_numpy()) for a in ("roll", "pitch", "yaw"))
        rows.append({"cell": cell, "runs": len(kept), "roll_rms_deg": roll, "pitch_rms_deg": pitch,
                     "yaw_rms_deg": yaw, "roll_to_pitch": roll / pitch if pitch > 0 else np.nan})
    return pd.DataFrame(rows)


def window_table(results_dir: str, t0: float, t1: float):
    """The same over ``t0 <= t <= t1`` (s), from each cell's ``euler_err`` (pooled over runs and samples)."""
    import pandas as pd

    from navbench.study.metrics import time_mask
    from navbench.study.store import list_cells, open_cell

    rows = []
    for cell in list_cells(results_dir):
        ds = open_cell(results_dir, cell)
        keep = ~ds["diverged"].values.astype(bool)
        err = ds["euler_err"].values[keep][:, time_mask(ds["time"].values, t0, t1)].astype(float)
        roll, pitch, yaw = np.degrees(np.sqrt(np.nanmean(err**2, axis=(0, 1))))
        rows.append({"cell": cell, "runs": int(keep.sum()), "roll_rms_deg": roll, "pitch_rms_deg": pitch,
                     "yaw_rms_deg": yaw, "roll_to_pitch": roll / pitch if pitch > 0 else np.nan})
    return pd.DataFrame(rows)


def main(argv: list[str]) -> int:
    window = None
    if len(argv) == 3 and argv[1] == "--window":
        try:
            window = tuple(float(v) for v in argv[2].split(":"))
        except ValueError:
            window = None
        if window is None or len(window) != 2:
            print(f"--window: expected T0:T1 in seconds, got {argv[2]!r}", file=sys.stderr)
            return 2
        argv = argv[:1]
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    table = attitude_table(argv[0]) if window is None else window_table(argv[0], *window)
    print("| cell | runs | roll RMS (deg) | pitch RMS (deg) | yaw RMS (deg) | roll : pitch |")
    print("|---|---|---|---|---|---|")
    for r in table.itertuples(index=False):
        print(f"| {r.cell} | {r.runs} | {r.roll_rms_deg:.3f} | {r.pitch_rms_deg:.3f} | {r.yaw_rms_deg:.3f} | "
              f"{r.roll_to_pitch:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
