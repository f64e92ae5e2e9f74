#!/usr/bin/env bash
# The main job: the verification suite at the given level (default quick); it writes results/
# and the report under reports/.
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m verification run all --level "${1:-quick}"
