#!/usr/bin/env bash
# Installs Debian's `chromium` package (headless Chromium for tests/test_visualization.py, which
# screenshots the static Meshcat HTML) when /usr/bin/chromium is missing.  Tolerant of failure:
# always exits 0 and says what it did; the test skips, with a reason, when chromium is absent.
# Usage (CI calls this before the test suite): bash scripts/install_chromium.sh
set -u

CHROMIUM=/usr/bin/chromium
say() { echo "[install_chromium] $*"; }

if [ -x "$CHROMIUM" ]; then
    say "found $CHROMIUM ($("$CHROMIUM" --version 2>/dev/null || echo 'version unknown')); nothing to do"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    say "apt-get not available; not installing chromium (the Meshcat screenshot test will skip)"
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true >/dev/null 2>&1; then
        SUDO="sudo -n"
    else
        say "not root and no password-less sudo; not installing chromium (the test will skip)"
        exit 0
    fi
fi
say "installing Debian's chromium package with apt-get"
export DEBIAN_FRONTEND=noninteractive
if ! $SUDO apt-get update -qq; then
    say "apt-get update failed; trying the install with the current package lists"
fi
if $SUDO apt-get install -y -qq --no-install-recommends chromium >/tmp/install_chromium.log 2>&1; then
    if [ -x "$CHROMIUM" ]; then
        say "installed $CHROMIUM ($("$CHROMIUM" --version 2>/dev/null || echo 'version unknown'))"
    else
        say "apt-get succeeded but $CHROMIUM is missing (the test will skip)"
    fi
else
    say "apt-get install chromium failed (last lines of /tmp/install_chromium.log below);" \
        "the Meshcat screenshot test will skip"
    tail -n 5 /tmp/install_chromium.log 2>/dev/null | sed 's/^/[install_chromium]   /'
fi
exit 0
