#!/usr/bin/env bash
# A wheel that runs anywhere its manylinux tag runs: build it, then let auditwheel copy the shared libraries it
# links beyond the manylinux policy (SUNDIALS' CVODES, the OpenMP runtime) into fwsens.libs/ and point the
# extensions at them; the licences of the copied libraries go beside them (from the system that provided them).
#   bash scripts/wheel.sh [OUTDIR] [WHEEL_OR_SOURCE]   (default: dist/, a wheel built from this checkout)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
OUT="${1:-$ROOT/dist}"
SRC="${2:-$ROOT}"
PY="${PYTHON:-python3}"
# auditwheel runs patchelf (the PyPI package's binary): where this Python's scripts go, for a user install too
PATH="$("$PY" -c 'import sysconfig; print(sysconfig.get_path("scripts"))'):$("$PY" -c 'import sysconfig; print(sysconfig.get_path("scripts", sysconfig.get_preferred_scheme("user")))'):$PATH"
export PATH
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$OUT"
if [[ "$SRC" == *.whl ]]; then
    mkdir -p "$TMP/raw" && cp "$SRC" "$TMP/raw/"
else  # the build requirements are installed already (make setup): no isolated copy of them
    "$PY" -m pip wheel -q --no-deps --no-build-isolation -w "$TMP/raw" "$SRC" >"$TMP/build.log" 2>&1 \
        || { tail -20 "$TMP/build.log"; exit 1; }
fi
"$PY" -m auditwheel repair -w "$TMP/repaired" "$TMP"/raw/fwsens-*.whl >"$TMP/repair.log" 2>&1 \
    || { tail -20 "$TMP/repair.log"; exit 1; }
"$PY" -m wheel unpack -d "$TMP/unpacked" "$TMP"/repaired/fwsens-*.whl >/dev/null
DIR="$(ls -d "$TMP"/unpacked/fwsens-*)"
# each copied library's licence: the copyright file of the package that installed the original
for lib in "$DIR"/fwsens.libs/*.so*; do
    base="$(basename "$lib")"; stem="${base%%-*}"          # libsundials_cvodes-8f5683b8.so.6.4.1 -> libsundials_cvodes
    orig="$("$PY" - "$stem" <<'PY'
import ctypes.util, glob, sys
stem = sys.argv[1]
hits = sorted(glob.glob(f"/usr/lib/*/{stem}.so*") + glob.glob(f"/usr/lib/{stem}.so*") + glob.glob(f"/lib/*/{stem}.so*"))
print(hits[0] if hits else "")
PY
)"
    pkg="$( [ -n "$orig" ] && dpkg -S "$(readlink -f "$orig")" 2>/dev/null | head -1 | cut -d: -f1 || true)"
    copyright="/usr/share/doc/$pkg/copyright"
    if [ -z "$pkg" ] || [ ! -f "$copyright" ]; then
        echo "wheel: no licence found for the bundled $base (from ${orig:-?}); refusing to ship it without one" >&2
        exit 1
    fi
    cp "$copyright" "$DIR/fwsens.libs/LICENSE-$stem.txt"
done
"$PY" -m wheel pack -d "$OUT" "$DIR" >/dev/null
ls "$OUT"/fwsens-*manylinux*.whl
