#!/usr/bin/env bash
# The main job: sets up .venv if needed, then reproduces the thesis Ch. 5 result and writes
# out/report.json and out/figure.png (pass other CLI arguments to override).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=bootstrap.sh
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
mkdir -p out
export MPLBACKEND=Agg
exec drake-stableinv run flexible-joint --json out/report.json --plot out/figure.png "$@"
