"""Pooled roll, pitch and yaw RMS per cell of a result store, and the roll : pitch ratio (for the field sweep).

    .venv/bin/python benchmarks/attitude_table.py results/field-sweep

The paper's unaided roll : pitch RMS ratio is ≈ 25 (§V-C, Fig. 6); docs/results-morgado2014.md reads this table.
Pooled RMS = sqrt(mean over runs of the per-run RMS²) of runs.parquet (t >= settle_s), diverged runs left out.
"""

from __future__ import annotations

import sys

import numpy as np

from navbench.metrics import pooled_rms
from navbench.store import read_runs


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


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    table = attitude_table(argv[0])
    print("| cell | runs | roll RMS (deg) | pitch RMS (deg) | yaw RMS (deg) | roll : pitch |")
    print("|---|---|---|---|---|---|")
    for r in table.itertuples(index=False):
        print(f"| {r.cell} | {r.runs} | {r.roll_rms_deg:.3f} | {r.pitch_rms_deg:.3f} | {r.yaw_rms_deg:.3f} | "
              f"{r.roll_to_pitch:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
