#!/usr/bin/env bash
# The main job. Runs the verification suite at the given level and writes the report.
set -euo pipefail
cd "$(dirname "$0")/.."
level="${1:-quick}"
if .venv/bin/python -c "import verification.runner" 2>/dev/null; then
    exec .venv/bin/python -m verification run all --level "$level"
fi
# Until the suite exists: fit the bundled example data and plot it.
mkdir -p reports
.venv/bin/dlsm fit examples/triaxial_rockfill_synthetic.csv -o reports/example_params.json --plot reports/example_fit.png
