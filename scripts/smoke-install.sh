#!/usr/bin/env bash
# The package outside the repository: build the sdist, build a wheel from it, install that wheel
# into a fresh virtual environment and use it from a folder that is not the checkout.
#   bash scripts/smoke-install.sh [WORKDIR]    (default: a new temporary folder)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
WORK="${1:-$(mktemp -d)}"
mkdir -p "$WORK"
PY="${PYTHON:-python3}"
echo "smoke-install: sdist -> wheel -> fresh venv in $WORK" >&2
"$PY" -m build --sdist --outdir "$WORK/dist" "$ROOT" >"$WORK/sdist.log" 2>&1 || { tail -20 "$WORK/sdist.log"; exit 1; }
SDIST="$(ls "$WORK"/dist/fwsens-*.tar.gz)"
"$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
"$VPY" -m pip install -q --upgrade pip
"$VPY" -m pip wheel -q --no-deps -w "$WORK/wheel" "$SDIST" >"$WORK/wheel.log" 2>&1 || { tail -20 "$WORK/wheel.log"; exit 1; }
WHEEL="$(ls "$WORK"/wheel/fwsens-*.whl)"
"$VPY" - "$WHEEL" <<'PY'
import sys, zipfile
bad = [n for n in zipfile.ZipFile(sys.argv[1]).namelist() if n.endswith((".pyx", "/_core.c", "/_cvodes.c"))]
sys.exit(f"smoke-install: the wheel ships Cython sources {bad}" if bad else 0)
PY
"$VPY" -m pip install -q "$WHEEL"
mkdir -p "$WORK/elsewhere"
cd "$WORK/elsewhere"
"$VPY" - <<'PY'
import sys
import fwsens
from fwsens.maneuvers import StepSteer

assert "/elsewhere" not in fwsens.__file__ and "site-packages" in fwsens.__file__, fwsens.__file__
res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")
ref = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="cvodes")
err = abs(res.y - ref.y).max() / abs(res.y).max()
assert err < 1e-6, err
print(f"smoke-install: simulate from {fwsens.__file__}: exact vs cvodes {err:.1e}")
PY
"$WORK/venv/bin/fwsens" study --out study-out --quiet
test -f study-out/report.md && test -f study-out/rankings.csv
echo "smoke-install: fwsens study wrote $(ls study-out/figures | wc -l) figures" >&2
