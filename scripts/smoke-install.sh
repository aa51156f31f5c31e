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
bad = [n for n in zipfile.ZipFile(sys.argv[1]).namelist() if n.endswith((".pyx", "/_core.c", "/_cvodes.c", "/_rk.c"))]
sys.exit(f"smoke-install: the wheel ships Cython sources {bad}" if bad else 0)
PY
# the wheel a user gets: auditwheel copies SUNDIALS' CVODES (and the OpenMP runtime) into it, with their licences
WHEEL="$(PYTHON="$PY" bash "$ROOT/scripts/wheel.sh" "$WORK/repaired" "$WHEEL")"
"$VPY" - "$WHEEL" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
libs = [n for n in names if n.startswith("fwsens.libs/libsundials_cvodes")]
assert libs and "fwsens.libs/LICENSE-libsundials_cvodes.txt" in names, names
print(f"smoke-install: {sys.argv[1].rsplit('/', 1)[-1]} carries {libs[0]} and its licence")
PY
"$VPY" -m pip install -q "$WHEEL[codegen,fmu]"   # codegen: to build your own model file below; fmu: to export it
# the layer contracts against the installed package, where fwsens.codegen and fwsens.generated exist
"$VPY" -m pip install -q "import-linter>=2.1"
"$VPY" - "$ROOT/pyproject.toml" "$ROOT/scripts/importlinter-installed.toml" "$WORK/importlinter.toml" <<'PY'
import sys
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib
import tomli_w
base, extra, out = sys.argv[1:]
cfg = tomllib.load(open(base, "rb"))["tool"]["importlinter"]
cfg["contracts"] += tomllib.load(open(extra, "rb"))["tool"]["importlinter"]["contracts"]
open(out, "wb").write(tomli_w.dumps({"tool": {"importlinter": cfg}}).encode())
PY
(cd "$WORK" && "$WORK/venv/bin/lint-imports" "$WORK/importlinter.toml" | tail -8)
mkdir -p "$WORK/elsewhere"
cp "$ROOT/docs/guide/models/bicycle_relax.py" "$WORK/elsewhere/"
cd "$WORK/elsewhere"
export FWSENS_CACHE="$WORK/cache"
"$VPY" - <<'PY'
import sys
import fwsens
from fwsens.maneuvers import StepSteer

heavy = sorted(m for m in ("sympy", "jinja2", "matplotlib", "Cython", "codegen") if m in sys.modules)
assert not heavy, f"import fwsens imported {heavy}"

assert "/elsewhere" not in fwsens.__file__ and "site-packages" in fwsens.__file__, fwsens.__file__
res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")
ref = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="cvodes")
err = abs(res.y - ref.y).max() / abs(res.y).max()
assert err < 1e-6, err
rk = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="dop853")  # the wheel's own C integrator
err_rk = abs(res.y - rk.y).max() / abs(res.y).max()
assert err_rk < 1e-6, err_rk
print(f"smoke-install: simulate from {fwsens.__file__}: exact vs cvodes {err:.1e}, vs dop853 {err_rk:.1e}")
PY
# cvodes runs with the bundled library: the one the process maps, also with the system's hidden (a private mount
# namespace, where that can be had)
cat > "$WORK/maps.py" <<'PY'
import fwsens
from fwsens.maneuvers import StepSteer

fwsens.simulate("bicycle_nonlinear", speed_kmh=60, steer=StepSteer(20, 15), method="cvodes")
mapped = sorted({line.split()[-1] for line in open("/proc/self/maps") if "libsundials_cvodes" in line})
assert mapped and all("fwsens.libs/" in m for m in mapped), mapped
print("smoke-install: cvodes maps", mapped[0].rsplit("/", 2)[-2] + "/" + mapped[0].rsplit("/", 1)[-1])
PY
"$VPY" "$WORK/maps.py"
SYSLIB="$("$PY" -c 'import glob; print((sorted(glob.glob("/usr/lib/*/libsundials_cvodes.so.*.*")) or [""])[-1])')"
if [ -n "$SYSLIB" ] && unshare -m true 2>/dev/null; then
    unshare -m sh -c "mount --bind /dev/null '$SYSLIB' && '$VPY' '$WORK/maps.py'"
    echo "smoke-install: ... and with the system's $SYSLIB hidden" >&2
fi
"$WORK/venv/bin/fwsens" study --out study-out --quiet
test -f study-out/report.md && test -f study-out/rankings.csv
echo "smoke-install: fwsens study wrote $(ls study-out/figures | wc -l) figures" >&2
# your own model, no checkout: build the docs' model file, then run a configuration naming it
"$WORK/venv/bin/fwsens" build bicycle_relax.py --quiet
cat > relax.toml <<'TOML'
model = "bicycle_relax.py"
[vehicle]
sigma_f = 0.3
[maneuver]
kind = "step"
steering_wheel_deg = 60
ratio = 15
[run]
speeds_kmh = [40, 80]
t_end = 2.0
n_out = 21
method = "exact"
[output]
formats = ["csv"]
TOML
"$WORK/venv/bin/fwsens" run relax.toml --out relax-out --quiet
test -f relax-out/sensitivities.csv
echo "smoke-install: fwsens build + fwsens run of a model file outside the checkout" >&2
# ... and its FMU, from the installed templates, validated by FMPy
"$WORK/venv/bin/fwsens" export-fmu bicycle_relax.py --fmi 3 --out relax.fmu --quiet
"$VPY" -c 'from fmpy.validation import validate_fmu; p = validate_fmu("relax.fmu"); assert p == [], p'
echo "smoke-install: fwsens export-fmu of the model file: fmpy validate finds no problem" >&2

# without SUNDIALS: the same sdist built with the CVODES wrapper left out, in a second venv
"$PY" -m venv "$WORK/venv-nocvodes"
NPY="$WORK/venv-nocvodes/bin/python"
"$NPY" -m pip install -q --upgrade pip
FWSENS_WITHOUT_CVODES=1 "$NPY" -m pip wheel -q --no-deps -w "$WORK/wheel-nocvodes" "$SDIST" >"$WORK/wheel-nocvodes.log" 2>&1 \
    || { tail -20 "$WORK/wheel-nocvodes.log"; exit 1; }
"$NPY" -m pip install -q "$(ls "$WORK"/wheel-nocvodes/fwsens-*.whl)[codegen]"
# the whole output first: `fwsens info | grep -q` races (grep exits at the first match, fwsens then writes into a
# closed pipe and pipefail fails the script, as it once did in CI)
info=$("$WORK/venv-nocvodes/bin/fwsens" info)
grep -q "NOT BUILT" <<<"$info" || { echo "smoke-install: fwsens info does not say cvodes is missing" >&2; exit 1; }
"$WORK/venv-nocvodes/bin/fwsens" study --out study-nocvodes --quiet 2>study-nocvodes.err
test -f study-nocvodes/report.md
test "$(grep -c 'cvodes is not available' study-nocvodes.err)" = 1 || { cat study-nocvodes.err; exit 1; }
"$WORK/venv-nocvodes/bin/fwsens" run relax.toml --out relax-nocvodes --quiet
"$NPY" - <<'PY'
import contextlib, io
import fwsens
from fwsens.maneuvers import StepSteer

err = io.StringIO()
with contextlib.redirect_stderr(err):
    for _ in range(2):
        res = fwsens.simulate("bicycle_nonlinear", speed_kmh=60, steer=StepSteer(steering_wheel_deg=20, ratio=15))
assert res.method == "lsoda", res.method
assert err.getvalue().count("cvodes is not available") == 1, err.getvalue()
print("smoke-install: without CVODES: auto picks", res.method, "and says so once")
PY
echo "smoke-install: without CVODES, fwsens info, study, run and simulate work" >&2
