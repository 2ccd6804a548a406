"""Are two result stores the same numbers? ``runs.parquet`` column by column (relative to max(1, |value|)) and every
variable of every cell dataset (absolute), e.g. the paper matrix before and after a refactoring.

Run:  .venv/bin/python benchmarks/compare_stores.py STORE_A STORE_B [--tol 1e-9]

Exits 1 when a runs-table column differs by more than ``--tol``, a NaN pattern differs, or a column or variable is in
one store only. Issue #14 (the house): the 300-run paper matrix at the commit before and after, both from clean
clones, gave 0.0 everywhere (bitwise equal).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("a", type=Path)
parser.add_argument("b", type=Path)
parser.add_argument("--tol", type=float, default=1e-9, help="largest relative difference allowed (default 1e-9)")
args = parser.parse_args()
a, b = args.a, args.b
failed = False
ta, tb = pd.read_parquet(a / "runs.parquet"), pd.read_parquet(b / "runs.parquet")
ta = ta.sort_values(["cell", "run"]).reset_index(drop=True)
tb = tb.sort_values(["cell", "run"]).reset_index(drop=True)
print("rows", len(ta), len(tb), "columns only in one:", sorted(set(ta) ^ set(tb)))
failed |= len(ta) != len(tb) or bool(set(ta) ^ set(tb))
worst = 0.0
for c in ta.columns:
    if c not in tb:
        continue
    x, y = ta[c].to_numpy(), tb[c].to_numpy()
    if x.dtype.kind in "fc":
        d = np.abs(x - y) / np.maximum(1.0, np.abs(x))
        d = np.nanmax(np.where(np.isnan(x) & np.isnan(y), 0, d))
        worst = max(worst, d)
        if d > args.tol:
            print("DIFF", c, d)
            failed = True
    elif not (x == y).all():
        print("DIFF", c)
        failed = True
print("runs.parquet: largest relative difference", worst)
for f in sorted((a / "cells").glob("*.nc")):
    da, db = xr.open_dataset(f, engine="scipy"), xr.open_dataset(b / "cells" / f.name, engine="scipy")
    m = 0.0
    for v in da.data_vars:
        x, y = da[v].values.astype(float), db[v].values.astype(float)
        m = max(m, float(np.nanmax(np.abs(x - y), initial=0.0)))
        if not np.array_equal(np.isnan(x), np.isnan(y)):
            print("NaN pattern differs", f.name, v)
            failed = True
    only = sorted(set(da.data_vars) ^ set(db.data_vars))
    failed |= bool(only)
    print(f.name, "largest absolute difference over every variable", m, "variables only in one:", only)
sys.exit(1 if failed else 0)
