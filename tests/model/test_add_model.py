"""The README's "Add a model" guide, done for real: new file -> make generate -> build -> ranked sensitivities.

Works in a copy of the repository (tracked files plus the existing build products,
so only the new kernel compiles) and checks that no tracked file - in particular
no hand-written runtime code - had to change.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.support import ROOT

MODEL = '''
"""First-order yaw-rate lag: r' = (V delta / L - r) / tau (a deliberately small model)."""

import sympy as sp

from codegen.spec import ModelSpec, Quantity


def build() -> ModelSpec:
    r, delta, V = sp.Symbol("r", real=True), sp.Symbol("delta_f", real=True), sp.Symbol("V", positive=True)
    L, tau = sp.symbols("L tau", positive=True)
    return ModelSpec(
        name="yaw_lag",
        title="Yaw-rate first-order lag",
        description="Kinematic yaw rate V delta / L reached with time constant tau.",
        states=(Quantity(r, "r", "rad/s", "yaw rate"),),
        design_variables=(
            Quantity(L, "L", "m", "wheelbase", 2.66, lower=0.0),
            Quantity(tau, "tau", "s", "yaw-rate time constant", 0.15, lower=0.0),
        ),
        inputs=(Quantity(delta, "delta_f", "rad", "front wheel steer angle"),),
        fixed=(Quantity(V, "V", "m/s", "forward speed", 20.0, lower=0.0, upper=150.0),),
        rhs=((V * delta / L - r) / tau,),
    )
'''

CHECK = '''
import importlib.util, json, sys
import numpy as np
import fwsens
from fwsens.model.inputs import StepSteer

# point fwsens.generated at the copy (the editable install of the test runner maps it to the original tree)
spec = importlib.util.spec_from_file_location("fwsens.generated", sys.argv[1] + "/generated/__init__.py",
                                              submodule_search_locations=[sys.argv[1] + "/generated"])
mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)
sys.modules["fwsens.generated"] = mod

m = fwsens.load_model("yaw_lag")
steer = StepSteer(steering_wheel_deg=60, ratio=15)
out = {"names": list(m.parameter_names), "linear": m.linear}
t = np.linspace(0, 1, 101)
for method in ("exact", "cvodes", "lsoda"):
    res = fwsens.simulate(m, speed_kmh=72, steer=steer, t=t, method=method)
    out[method] = res.sensitivities[:, 0, :].tolist()
    out[method + "_r"] = res.states[:, 0].tolist()
from fwsens.analysis import histories as analysis
res = fwsens.simulate(m, speed_kmh=72, steer=steer, t=t, method="exact")
out["rank"] = [x.parameter for x in analysis.rank(t, res.normalized()[:, 0, :], m.parameter_names, "peak")]
print(json.dumps(out))
'''


def _copy_repo(dst: Path) -> None:
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    built = [p.relative_to(ROOT) for pat in ("fwsens/*.so", "fwsens/*.c", "fwsens/solvers/*.so", "fwsens/solvers/*.c",
                                              "generated/*/*.so") for p in ROOT.glob(pat)]
    for rel in [Path(x) for x in tracked.splitlines()] + built:
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)  # keep mtimes: the existing extensions stay up to date


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=repo,
                          capture_output=True, text=True, check=True).stdout


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="needs the git checkout")
def test_add_model_guide(tmp_path):
    repo = tmp_path / "repo"
    _copy_repo(repo)
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-qm", "base")
    env = dict(os.environ, PYTHONPATH=str(repo))
    # 1. the model file
    (repo / "codegen" / "models" / "yaw_lag.py").write_text(textwrap.dedent(MODEL))
    # 2. make generate (for this model) and 3. make build
    gen = subprocess.run([sys.executable, "-m", "codegen", "generate", "yaw_lag"], cwd=repo, env=env,
                         capture_output=True, text=True)
    assert gen.returncode == 0, gen.stderr
    assert "generate yaw_lag: 6 files" in gen.stdout
    build = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=repo, env=env,
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    # 4. use it: every backend, ranked sensitivities
    run = subprocess.run([sys.executable, "-c", CHECK, str(repo)], cwd=repo, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout)
    assert out["names"] == ["L", "tau"] and out["linear"]

    import numpy as np

    t = np.linspace(0, 1, 101)
    V, delta, L, tau = 20.0, np.deg2rad(4.0), 2.66, 0.15
    r_ss = V * delta / L
    want = np.stack([-r_ss / L * (1 - np.exp(-t / tau)), -r_ss * t / tau**2 * np.exp(-t / tau)], axis=1)
    # exact backend: rounding over 100 steps of the propagator (measured 1.5e-12 relative)
    np.testing.assert_allclose(np.array(out["exact"]), want, rtol=1e-11, atol=1e-14)
    for method in ("cvodes", "lsoda"):
        got = np.array(out[method])
        assert (np.abs(got - want) / (1e-10 + 1e-8 * np.abs(want))).max() < 5, method
    # 0.01 L dr/dL peaks at -0.01 r_ss; 0.01 tau dr/dtau peaks at -0.01 r_ss / e: L dominates
    assert out["rank"] == ["L", "tau"]
    # 5. nothing hand-written changed: only the new model file and its generated folder are new
    status = _git(repo, "status", "--porcelain").splitlines()
    assert sorted(status) == ["?? codegen/models/yaw_lag.py", "?? generated/yaw_lag/"], status
