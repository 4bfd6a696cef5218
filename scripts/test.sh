#!/usr/bin/env bash
# The test suite: sets up .venv if needed, then runs pytest (slow tests excluded; pass -m slow or
# other pytest arguments to change that).  Fails when a test fails or when no test ran.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=bootstrap.sh
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
# headless Chromium for the Meshcat rendering test (skipped with a reason when it cannot be had)
bash "$ROOT/scripts/install_chromium.sh" >&2 || true
export DRAKE_DEPRECATION_RUNTIME_SEVERITY=error
export STABLEINV_SHORT=1 MPLBACKEND=Agg
set +e
python -m pytest -m "not slow" -n 2 "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "error: pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
