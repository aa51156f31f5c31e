"""The set-up's own files agree with each other (a drift here breaks `make setup` on a fresh machine only)."""

from __future__ import annotations

import re
import shlex

from tests.support import ROOT

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib



def test_make_setup_installs_the_build_requirements_of_pyproject():
    """make setup builds without isolation, so it installs [build-system].requires itself: the same list."""
    make = (ROOT / "Makefile").read_text()
    line = re.search(r"^BUILD_REQUIRES\s*=\s*(.*)$", make, re.M)
    assert line, "Makefile: no BUILD_REQUIRES line"
    wanted = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    assert sorted(shlex.split(line.group(1))) == sorted(wanted)
    assert "--no-build-isolation" in make and "$(BUILD_REQUIRES)" in make


def test_every_shipped_folder_is_a_package_and_setuptools_warns_of_none(tmp_path):
    """setuptools warns (and a coming release refuses) when data folders ship as stray files of a parent package:
    every folder of the wheel is in the packages list, the examples and the templates included."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "setup.py", "-q", "build_py", "-d", str(tmp_path / "b")], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "absent from the `packages` configuration" not in proc.stdout + proc.stderr
    built = tmp_path / "b" / "fwsens"
    for rel in ("examples/synth.toml", "codegen/templates/kernel.c.j2", "include/fwsens_kernel.h",
                "data/presets.toml", "model/core.py", "app/cli/main.py", "analysis/frequency.py"):
        assert (built / rel).is_file(), rel
