"""The docs' double-track model (docs/guide/models/double_track_mf.py, issue 28) against a right-hand side written
apart from it in plain numpy (tests/model/double_track_reference.py), against the single-track Magic Formula model
where its extra degrees of freedom are switched off, and its sensitivities against central differences.

The equations are compared as the model file writes them (sympy, lambdified: every design variable free); the
compiled model with four of its 43 design variables (a model file of one's own importing it as a helper), which
keeps the build to seconds: the equations are the same.
"""

from __future__ import annotations

import importlib.util
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

import fwsens
from fwsens.maneuvers import RampSteer
from tests.model import double_track_reference as ref

MODELS = Path(__file__).parents[2] / "docs" / "guide" / "models"
V, RATE, DELTA, T = 20.0, 0.1, 0.06, 3.0  # m/s; front wheel rate rad/s and angle rad; s
KEPT = ("h", "K_sf", "p_ky1_f", "p_dy2_r")


def module(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_doc", MODELS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def dt():
    return module("double_track_mf")


def nominal(mod, spec) -> dict[str, float]:
    return {q.name: q.nominal for q in spec.design_variables} | dict(mod.FIXED)


def lambdified(spec):
    args = [q.symbol for q in spec.states + spec.design_variables + spec.inputs + spec.fixed]
    return sp.lambdify(args, list(spec.rhs), "numpy")


def steer() -> RampSteer:
    return RampSteer(rate_deg_s=math.degrees(RATE), ratio=1.0, max_steering_wheel_deg=math.degrees(DELTA))


def delta_of(t: float) -> float:
    return min(RATE * t, DELTA)


def test_the_model_file(dt):
    spec = dt.build()
    assert (len(spec.states), len(spec.design_variables), len(spec.inputs)) == (11, 43, 1)
    assert spec.second_order is False and dt.build(second_order=True).second_order is True
    assert [q.name for q in dt.build(KEPT, "x").design_variables] == list(KEPT)
    with pytest.raises(ValueError, match="mu_x are not design variables"):
        dt.build(("m", "mu_x"))
    with pytest.raises(ValueError, match="p_zz are not among the fixed coefficients"):
        dt.build(constants={"p_zz": 1.0})


def test_equations_agree_with_an_independent_numpy_right_hand_side(dt):
    """At random states (a hard manoeuvre's range: slip angles to ~0.2 rad, wheel slips to ~10 %, roll 0.2 rad) and
    design variables 20 % off nominal, the load dependence p_dx2, p_dy2 and the roll and pitch switched on."""
    spec = dt.build()
    f = lambdified(spec)
    names = [q.name for q in spec.design_variables]
    base = nominal(dt, spec)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(60):
        p = base | {k: base[k] * rng.uniform(0.8, 1.2) for k in names}  # the fixed coefficients as the file has them
        for k in ("p_dx2_f", "p_dx2_r", "p_dy2_f", "p_dy2_r"):
            p[k] = rng.uniform(-0.2, 0.1)
        speed = rng.uniform(5.0, 40.0)
        x = rng.normal(size=11) * np.r_[2.0, 0.05, 0.4, 0.15, 0.5, 0.02, 0.2, np.full(4, 0.04 * speed / p["R_w"])]
        delta = rng.normal() * 0.05
        want, _ = ref.rhs(x, p, delta, speed)
        got = np.array(f(*x, *(p[n] for n in names), delta, speed), dtype=float)
        scale = np.abs(want) + 1e-9 * np.abs(want).max()
        worst = max(worst, float((np.abs(got - want) / scale).max()))
    assert worst < 1e-11, worst


def test_reduces_to_the_single_track_model(dt):
    """h = 0 and T_f = T_r = 0 (the body neither rolls nor pitches, both wheels of an axle alike), each wheel with half
    the single-track model's wheel inertia, the same tyre at both axles, and p_vx1 = 0 in both (the one tyre term not
    proportional to the load): the double-track equations are the single-track ones, wheel for wheel."""
    st = module("single_track_mf")
    single = st.build(constants={"p_vx1": 0.0})
    double = dt.build(constants={"p_vx1": 0.0})
    sym = {q.name: q.symbol for q in double.all_quantities()}
    at_rest = {sym[n]: sp.S.Zero for n in ("phi", "phi_dot", "theta", "theta_dot", "h")}
    rhs = [sp.sympify(e).xreplace(at_rest) for e in double.rhs]  # phi terms vanish first: K_s T phi / T
    rhs = [e.xreplace({sym["T_f"]: sp.S.Zero, sym["T_r"]: sp.S.Zero}) for e in rhs]
    assert sp.sympify(rhs[3]) == 0 and sp.sympify(rhs[5]) == 0
    s_args = [q.symbol for q in single.states + single.design_variables + single.inputs + single.fixed]
    f_single = sp.lambdify(s_args, list(single.rhs), "numpy")
    d_args = [q.symbol for q in double.states + double.design_variables + double.inputs + double.fixed]
    f_double = sp.lambdify(d_args, rhs, "numpy")
    rng = np.random.default_rng(3)
    single_p = {q.name: q.nominal for q in single.design_variables}
    tyre = [k for k in dt.TYRE if k in single_p]
    assert len(tyre) == 10  # every single-track tyre coefficient has its double-track pair
    worst = 0.0
    for _ in range(40):
        p = {k: v * rng.uniform(0.85, 1.15) for k, v in single_p.items()}
        x = rng.normal(size=5) * np.r_[2.0, 0.05, 0.4, 2.0, 2.0]
        speed, delta = rng.uniform(5.0, 40.0), rng.normal() * 0.05
        want = np.array(f_single(*x, *(p[q.name] for q in single.design_variables), delta, speed), dtype=float)
        dp = {q.name: q.nominal for q in double.design_variables}
        dp |= {n: p[n] for n in ("m", "I_z", "lf", "lr", "R_w")} | {"I_w": p["I_w"] / 2}
        dp |= {f"{k}_{axle}": p[k] for k in tyre for axle in "fr"} | {f"{k}_{axle}": 0.0 for k in ("p_dx2", "p_dy2")
                                                                      for axle in "fr"}
        dv, beta, r, dwf, dwr = x
        xd = [dv, beta, r, 0.0, 0.0, 0.0, 0.0, dwf, dwf, dwr, dwr]
        got = np.array(f_double(*xd, *(dp[q.name] for q in double.design_variables), delta, speed), dtype=float)
        assert got[7] == pytest.approx(got[8], rel=1e-13) and got[9] == pytest.approx(got[10], rel=1e-13)
        mine = got[[0, 1, 2, 7, 9]]
        worst = max(worst, float((np.abs(mine - want) / (np.abs(want) + 1e-12)).max()))
    assert worst < 1e-11, worst


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dt")
    shutil.copy(MODELS / "double_track_mf.py", folder / "_double_track_mf.py")
    (folder / "dt_small.py").write_text(f"from _double_track_mf import build as full\n\n\ndef build():\n"
                                        f"    return full({KEPT!r}, 'dt_small')\n")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FWSENS_CACHE", str(folder / "cache"))
        yield fwsens.load_model(folder / "dt_small.py")


def reference_run(p: dict[str, float], t: np.ndarray) -> np.ndarray:
    """The numpy right-hand side integrated by scipy's DOP853 (split at the ramp's end, its kink)."""
    ramp_end = DELTA / RATE

    def f(s, x):
        return ref.rhs(x, p, delta_of(s), V)[0]

    first = solve_ivp(f, (0.0, ramp_end), np.zeros(11), method="DOP853", rtol=1e-12, atol=1e-13, dense_output=True)
    second = solve_ivp(f, (ramp_end, T), first.y[:, -1], method="DOP853", rtol=1e-12, atol=1e-13,
                       dense_output=True)
    return np.array([first.sol(s) if s <= ramp_end else second.sol(s) for s in t])


def test_compiled_states_agree_with_the_numpy_right_hand_side(dt, small):
    t = np.linspace(0.0, T, 61)
    ours = fwsens.simulate(small, V_mps=V, steer=steer(), t_eval=t, method="cvodes", rtol=1e-11, atol=1e-13)
    theirs = reference_run(nominal(dt, dt.build()), t)
    assert np.abs(theirs[:, 2]).max() > 0.3 and np.abs(theirs[:, 3]).max() > 0.05  # yaw rate, roll: a real turn
    rel = np.abs(ours.states - theirs).max(axis=0) / np.abs(theirs).max(axis=0)
    assert rel.max() < 1e-9, rel


def test_sensitivities_agree_with_central_differences(dt, small):
    """To 1e-6 of each sensitivity's peak, for two of the four variables: central differences of the numpy
    right-hand side's runs, extrapolated (Richardson: (4 D(h) - D(2 h)) / 3 cancels the h^2 term) from steps of 1e-3
    of the value (1e-3 absolute for p_dy2 at 0). A step of 1e-4 without it leaves the runs' own errors (rtol 1e-12)
    over the step: 2e-6 of the front right wheel's sensitivity to h; 1e-3 without it, its truncation: 7e-5."""
    t = np.linspace(0.0, T, 31)
    ours = fwsens.simulate(small, V_mps=V, steer=steer(), t_eval=t, method="cvodes", rtol=1e-11, atol=1e-13)
    base = nominal(dt, dt.build())

    def central(name: str, h: float) -> np.ndarray:
        plus, minus = reference_run(base | {name: base[name] + h}, t), reference_run(base | {name: base[name] - h}, t)
        return (plus - minus) / (2 * h)

    for name in ("h", "p_dy2_r"):  # the load transfer's lever, the tyre's load dependence (at 0): the runs cost
        j = KEPT.index(name)  # 4 reference runs a variable
        h = 1e-3 * (abs(base[name]) or 1.0)
        fd = (4 * central(name, h) - central(name, 2 * h)) / 3
        peak = np.abs(fd).max(axis=0)
        peak = np.where(peak > 1e-9 * peak.max(), peak, peak.max())  # a state this variable does not move
        rel = np.abs(ours.sensitivities[:, :, j] - fd) / peak
        assert rel.max() < 1e-6, (name, rel.max(axis=0))


def test_second_order_kernels_are_left_out_and_their_users_say_so(small, tmp_path):
    assert "jac" not in small.kernel_functions and "A" in small.kernel_functions
    with pytest.raises(ValueError, match=r"nonlinear='newton'.*needs the kernel function jac, which its model "
                                         r"file leaves out \(ModelSpec\(second_order=False\)"):
        fwsens.simulate(small, V_mps=V, steer=steer(), t=1.0, method="cvodes", nonlinear="newton")
    with pytest.raises(ValueError, match="kernel_function\\('jac'\\) needs the kernel function jac"):
        small.jac(0.0, np.zeros(small.n_y), V_mps=V)
    pytest.importorskip("fmpy")
    from fwsens.export import fmu

    with pytest.raises(ValueError, match="an FMU .* needs the kernel functions jac, rhs_u, out_sens_y, out_sens_u"):
        fmu(small, tmp_path / "dt.fmu")
    assert not (tmp_path / "dt.fmu").exists()
    newton = fwsens.simulate(small, V_mps=V, steer=steer(), t=1.0, method="cvodes-sens", nonlinear="newton")
    lsoda = fwsens.simulate(small, V_mps=V, steer=steer(), t=1.0, method="lsoda")  # its stiff steps difference
    np.testing.assert_allclose(lsoda.coupled[-1], newton.coupled[-1], rtol=1e-5,
                               atol=1e-6 * np.abs(newton.coupled[-1]).max())
