#!/usr/bin/env bash
# System packages fwsens builds against (Debian/Ubuntu). Idempotent: installs only what is missing.
#   libsundials-dev  SUNDIALS CVODES for the `cvodes` backend
#   build-essential  C compiler (with OpenMP) for the generated kernels
#   python3-dev      Python headers for the Cython extensions
#   chromium         headless Chromium: tests/test_report_html.py checks the self-contained report.html in a real
#                    browser; ~410 MB, so only with FWSENS_REQUIRE_BROWSER=1 (as CI sets it, the test then must run)
set -euo pipefail
need=()
[ -f /usr/include/cvodes/cvodes.h ] || [ -n "${SUNDIALS_DIR:-}" ] || need+=(libsundials-dev)
command -v cc >/dev/null || need+=(build-essential)
command -v make >/dev/null || need+=(make)
"${PYTHON:-python3}" -c 'import sysconfig, os, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' \
    || need+=(python3-dev)
[ "${FWSENS_REQUIRE_BROWSER:-}" != 1 ] || command -v chromium >/dev/null || command -v chromium-browser >/dev/null \
    || command -v google-chrome >/dev/null || need+=(chromium)
[ ${#need[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
    echo "install with your package manager: ${need[*]} (SUNDIALS >= 6: set SUNDIALS_DIR to its prefix)" >&2
    exit 1
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
echo "installing ${need[*]}" >&2
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
