#!/usr/bin/env bash
# Set everything up and run the linter and the test suite (what CI runs). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check navbench plugins tests benchmarks examples
.venv/bin/python -m pytest "$@"
