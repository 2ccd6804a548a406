#!/usr/bin/env bash
# Set everything up and run the paper reproduction: the Morgado et al. (2014) Monte Carlo matrix
# (unaided, unaided-calibrated, vd-l1, vd-l2, vd-l3; 300 runs each) on all local cores, then its report.
# Results go to results/morgado2014/ (override with OUT=...). Extra arguments go to 'navbench matrix'
# (e.g. --runs 50, --executor dask). An interrupted run resumes where it stopped; a store of another
# configuration at OUT is refused (nothing is deleted): pass --overwrite to replace it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-results/morgado2014}
.venv/bin/navbench matrix morgado2014 --out "$OUT" "$@"  # the named scenario of the navbench_morgado2014 plugin
if .venv/bin/navbench report --help >/dev/null 2>&1; then
  .venv/bin/navbench report "$OUT"
fi
