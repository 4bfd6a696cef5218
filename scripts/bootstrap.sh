#!/usr/bin/env bash
# Creates .venv/ in the repository root (if missing or stale) with a Python >= 3.12 and installs
# the project with its dev extra.  Sourced by scripts/main.sh and scripts/test.sh.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"

_py_ok() {  # $1: interpreter; true when it runs and is >= 3.12
    "$1" -c 'import sys, venv; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1
}

find_python() {
    local c p
    for c in python3.14 python3.13 python3.12 python3 python; do
        p="$(command -v "$c" 2>/dev/null || true)"
        if [ -n "$p" ] && _py_ok "$p"; then echo "$p"; return 0; fi
    done
    for p in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.1[2-9]*/bin/python3 \
             /usr/local/bin/python3.1[2-9] /usr/bin/python3.1[2-9]; do
        if [ -x "$p" ] && _py_ok "$p"; then echo "$p"; return 0; fi
    done
    return 1
}

if [ ! -x "$VENV/bin/python" ] || ! _py_ok "$VENV/bin/python"; then
    PY="$(find_python)" || {
        echo "error: drake-stableinv needs Python >= 3.12 (drake >= 1.58), and none was found on" \
             "PATH or in pyenv's versions. Install one (e.g. 'pyenv install 3.12') and re-run." >&2
        exit 1
    }
    echo "[bootstrap] creating .venv with $PY" >&2
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
fi

STAMP="$VENV/.installed-$(cat "$ROOT/pyproject.toml" | sha1sum | cut -c1-12)"
if [ ! -f "$STAMP" ]; then
    echo "[bootstrap] installing drake-stableinv[dev] into .venv (first run takes a minute)" >&2
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip >&2
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e "$ROOT[dev]" >&2
    rm -f "$VENV"/.installed-*
    touch "$STAMP"
fi
export PATH="$VENV/bin:$PATH"
