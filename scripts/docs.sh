#!/usr/bin/env bash
# Builds the documentation site into docs/_build/html (git-ignored): the chapter pages, the CLI
# reference, the benchmarks, the API reference generated from the numpydoc docstrings, and the
# notebooks executed in their short mode with their outputs and figures.  Always a full build
# (-E: every notebook runs again, every warning is seen); warnings are errors.  Sets up .venv if
# needed (the dev extra includes the docs extra).  Extra arguments go to sphinx-build.
# Usage: bash scripts/docs.sh [sphinx-build options]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=bootstrap.sh
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
export DRAKE_DEPRECATION_RUNTIME_SEVERITY=error
exec python -m sphinx -b html -E -W --keep-going -j 2 -d docs/_build/doctrees "$@" docs docs/_build/html
