"""What importing fwsens and running the study load of scipy, each in a fresh interpreter.

scipy's subpackages cost 0.35-0.75 s of CPU each to import, on the critical path of ``fwsens study``:
the study's modules import none, and the study itself loads only what it calls (scipy.linalg).
"""

from __future__ import annotations

import subprocess
import sys

import pytest


def scipy_loaded(code: str) -> list[str]:
    """The scipy modules in ``sys.modules`` after ``code`` ran in a fresh interpreter."""
    probe = f"import sys\n{code}\nprint(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    return eval(out.strip().splitlines()[-1])


def test_the_study_modules_import_no_scipy():
    assert scipy_loaded("import fwsens, fwsens.study, fwsens.report, fwsens.cli, fwsens.simulation") == []


@pytest.mark.parametrize("module", ["fwsens.analysis.histories", "fwsens.analysis.metrics", "fwsens.analysis.dynamics", "fwsens.analysis.standards",
                                    "fwsens.analysis.dense", "fwsens.solvers", "fwsens.app.study.claims", "fwsens.analysis.equilibrium",
                                    "fwsens.app.products.tables", "fwsens.analysis.roots"])
def test_no_study_module_imports_scipy(module):
    assert scipy_loaded(f"import {module}") == []


@pytest.mark.parametrize("method", ["lsoda", "vode-adams"])
def test_a_scipy_backend_imports_scipy_when_it_runs(method):
    loaded = scipy_loaded("import fwsens\nfrom fwsens.maneuvers import StepSteer\n"
                          f"fwsens.simulate('bicycle_fws', speed_kmh=80, steer=StepSteer(), method={method!r})")
    assert "scipy.integrate" in loaded


def test_the_study_loads_only_scipy_linalg():
    """A derived run, a replay and the comparison with the paper (the study's steps, at two speeds): of scipy's
    subpackages only linalg, for the matrix exponential of the events' exact samples (fwsens.dense) and the
    eigenvectors of the dynamics summary (fwsens.dynamics), whose last bits the outputs depend on."""
    loaded = scipy_loaded("from fwsens import study\n"
                          "study.run(replays=['A.5'], speeds=(40.0, 80.0), sweep_step_kmh=10.0)")
    public = {m.split(".")[1] for m in loaded if m.count(".") >= 1 and not m.split(".")[1].startswith("_")}
    assert public - {"version"} <= {"linalg"}
