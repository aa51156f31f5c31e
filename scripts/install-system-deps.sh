#!/usr/bin/env bash
# SUNDIALS CVODES for the `cvodes` backend (Debian/Ubuntu: libsundials-dev). Idempotent.
set -euo pipefail
if [ -f /usr/include/cvodes/cvodes.h ] || [ -n "${SUNDIALS_DIR:-}" ]; then
    exit 0
fi
if ! command -v apt-get >/dev/null; then
    echo "install SUNDIALS (CVODES) >= 6 with your package manager and set SUNDIALS_DIR to its prefix" >&2
    exit 1
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends libsundials-dev >/dev/null
