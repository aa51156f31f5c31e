"""The docs' single-track Magic Formula model (docs/guide/models/single_track_mf.py, issue 28) against CommonRoad's
single-track drift model (the same equations and parameters, integrated by scipy), and its sensitivities against
central differences. Built with two of its sixteen design variables (a model file of one's own importing it as a
helper), which keeps the build to seconds: the equations are the same."""

from __future__ import annotations

import importlib.util
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import fwsens
from fwsens.maneuvers import RampSteer

MODEL = Path(__file__).parents[2] / "docs" / "guide" / "models" / "single_track_mf.py"
V, RATE, DELTA, T = 20.0, 0.1, 0.06, 3.0  # m/s; front wheel rate rad/s and angle rad; s
KEPT = ("m", "p_ky1")


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mf")
    shutil.copy(MODEL, folder / "_single_track_mf.py")
    (folder / "mf_small.py").write_text(f"from _single_track_mf import build as full\n\n\ndef build():\n"
                                        f"    return full({KEPT!r}, 'mf_small')\n")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FWSENS_CACHE", str(folder / "cache"))
        yield fwsens.load_model(folder / "mf_small.py")


def steer() -> RampSteer:
    return RampSteer(rate_deg_s=math.degrees(RATE), ratio=1.0, max_steering_wheel_deg=math.degrees(DELTA))


def test_the_model_file_keeps_what_it_is_asked_to():
    spec = importlib.util.spec_from_file_location("single_track_mf_doc", MODEL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert len(module.build().design_variables) == 16
    assert [q.name for q in module.build(KEPT, "x").design_variables] == list(KEPT)
    with pytest.raises(ValueError, match="mu_x are not design variables"):
        module.build(("m", "mu_x"))


def test_states_agree_with_commonroads_single_track_drift_model(small):
    """Same tyres (Pacejka's pure and combined slip), loads, wheel spin and parameters (CommonRoad's vehicle 2);
    CommonRoad integrates its steer from a steering rate, here the ramp's rate and then 0."""
    pytest.importorskip("vehiclemodels")
    from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
    from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

    t = np.linspace(0.0, T, 151)
    ours = fwsens.simulate(small, V_mps=V, steer=steer(), t_eval=t, method="cvodes", rtol=1e-11, atol=1e-13)
    p = parameters_vehicle2()
    ramp_end = DELTA / RATE
    x0 = [0.0, 0.0, 0.0, V, 0.0, 0.0, 0.0, V / p.R_w, V / p.R_w]
    first = solve_ivp(lambda _, x: vehicle_dynamics_std(list(x), [RATE, 0.0], p), (0, ramp_end), x0,
                      method="DOP853", rtol=1e-12, atol=1e-13, dense_output=True)
    second = solve_ivp(lambda _, x: vehicle_dynamics_std(list(x), [0.0, 0.0], p), (ramp_end, T), first.y[:, -1],
                       method="DOP853", rtol=1e-12, atol=1e-13, dense_output=True)
    X = np.array([first.sol(s) if s <= ramp_end else second.sol(s) for s in t])
    theirs = np.column_stack([X[:, 3], X[:, 6], X[:, 5], X[:, 7], X[:, 8]])  # v, beta, r, w_f, w_r
    mine = ours.states + np.array([V, 0.0, 0.0, V / p.R_w, V / p.R_w])
    assert np.abs(theirs[:, 2]).max() > 0.3  # a real manoeuvre: 0.45 rad/s of yaw rate
    rel = np.abs(mine - theirs).max(axis=0) / np.abs(theirs).max(axis=0)
    assert rel.max() < 1e-6, rel


def test_sensitivities_agree_with_central_differences(small):
    """To 1e-6 of each sensitivity's peak. The difference quotient's own error: its truncation (step 1e-4 of the
    value: ~1e-8 here) and the runs' integration errors over the step (rtol 1e-13 / 1e-4: ~1e-9)."""
    t = np.linspace(0.0, T, 61)
    tight = {"method": "cvodes", "rtol": 1e-13, "atol": 1e-15, "t_eval": t, "V_mps": V, "steer": steer()}
    base = fwsens.simulate(small, **tight)
    for j, name in enumerate(KEPT):
        h = 1e-4 * abs(small.nominal[name])
        up = fwsens.simulate(small, {name: small.nominal[name] + h}, **tight).states
        down = fwsens.simulate(small, {name: small.nominal[name] - h}, **tight).states
        fd = (up - down) / (2 * h)
        ddm = base.sensitivities[:, :, j]
        assert np.abs(ddm).max() > 0
        rel = np.abs(ddm - fd).max(axis=0) / np.maximum(np.abs(fd).max(axis=0), 1e-300)
        assert rel.max() < 1e-6, (name, rel)
