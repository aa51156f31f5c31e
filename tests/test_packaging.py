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
