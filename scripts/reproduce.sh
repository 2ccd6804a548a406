#!/usr/bin/env bash
# Set everything up and run the paper reproduction: the Morgado et al. (2014) Monte Carlo comparison.
# Results go to results/morgado2014/ (override with OUT=...). Extra arguments go to the run command.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-results/morgado2014}
RUNS=${RUNS:-300}
for strategy in unaided vd-l1 vd-l2 vd-l3; do
  .venv/bin/navbench run benchmarks/morgado2014.toml --strategy "$strategy" --runs "$RUNS" --out "$OUT" "$@"
done
