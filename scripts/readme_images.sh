#!/usr/bin/env bash
# Regenerates the images shown in README.md (the only generated files that are committed).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=bootstrap.sh
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
mkdir -p docs/images
export MPLBACKEND=Agg
drake-stableinv demo --quiet --plot docs/images/demo.png --json /dev/null
drake-stableinv run flexible-joint --quiet --plot docs/images/flexible_joint.png --json /dev/null
drake-stableinv run two-link --quiet --plot docs/images/two_link.png --json /dev/null
