#!/usr/bin/env bash
# `pip install ARGS` into $PYTHON's environment (default python3), through uv when it can be had: the ~100 wheels
# of `make setup` install in ~3 s where pip took ~31 s here (parallel downloads, no byte-compiling of every
# module of every package). pip when uv cannot be installed, when uv fails (said on stderr), or with
# FWSENS_INSTALLER=pip.
#   PYTHON=python3 bash scripts/pip-install.sh --no-build-isolation -e ".[test,codegen]"
set -euo pipefail
PY="${PYTHON:-python3}"
pip_install() {
    "$PY" -m pip install --progress-bar on --no-compile "$@"
}
if [ "${FWSENS_INSTALLER:-uv}" != uv ]; then
    pip_install "$@"
    exit
fi
if ! "$PY" -m uv --version >/dev/null 2>&1 && ! "$PY" -m pip install -q --progress-bar off uv >/dev/null 2>&1; then
    echo "pip-install: uv could not be installed; using pip" >&2
    pip_install "$@"
    exit
fi
"$PY" -m uv pip install --python "$PY" "$@" && exit
echo "pip-install: uv pip install failed (above); trying pip" >&2
pip_install "$@"
