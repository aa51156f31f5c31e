"""Raw CVODES wrapper (fwsens.solvers._cvodes.solve) against a tight scipy reference.

The reference is DOP853 at rtol=1e-12, atol=1e-14 driven by the model's numpy-level
coupled RHS, integrated piecewise between input kinks so that it is itself accurate.
Errors are measured per entry in units of the delivered-error target,
e = |y - y_ref| / (atol + rtol |y_ref|). As in fwsens.simulate, the integrator's
local error test runs at LOCAL_SAFETY times the target: local error control does
not bound the global error (at 20 km/h Adams-Moulton with the raw target
delivers up to 28x it, and so does scipy's VODE Adams).
"""

import functools
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fwsens._core import call_kernel

K = pytest.importorskip("fwsens.generated.bicycle_fws._kernel")
C = pytest.importorskip("fwsens.solvers._cvodes")

N_Y = 14

B = np.array([1300.0, 2100.0, 40000.0, 30000.0, 1.01, 1.65])
DELTA = 0.0698  # 4 deg front steer step from t = 0 (the study)
STEP_T, STEP_V = np.array([0.0]), np.array([[DELTA]])
T_OUT = np.linspace(0.0, 3.0, 301)
Y0 = np.zeros(N_Y)
RTOL, ATOL = 1e-8, 1e-10
LOCAL_SAFETY = 0.1  # fwsens.solvers.base.DEFAULT_LOCAL_SAFETY
E_MAX = 5.0
NAMES = json.loads(
    (Path(K.__file__).parent / "model.json").read_text())["coupled_state_names"]


def speed(kmh):
    return np.array([kmh / 3.6])


@functools.cache
def reference(kmh, input_times=(0.0,), input_values=(DELTA,), breakpoints=()):
    """DOP853 solution at T_OUT for a scalar piecewise-linear input, restarted at breakpoints."""
    c = speed(kmh)
    ti, vi = np.array(input_times), np.array(input_values)

    def rhs(t, y):
        return call_kernel(K.capsule(), "rhs", t, y, B, c, [np.interp(t, ti, vi)])

    edges = [T_OUT[0], *breakpoints, T_OUT[-1]]
    rows, y = [Y0[None, :]], Y0
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = T_OUT[(T_OUT > lo) & (T_OUT <= hi)]
        sol = solve_ivp(rhs, (lo, hi), y, method="DOP853", rtol=1e-12, atol=1e-14, t_eval=sel)
        assert sol.success
        rows.append(sol.y.T)
        y = sol.y[:, -1]
    return np.vstack(rows)


def normalized_error(Y, ref):
    return np.abs(Y - ref) / (ATOL + RTOL * np.abs(ref))


def worst(e):
    i, k = np.unravel_index(np.argmax(e), e.shape)
    return f"max e = {e[i, k]:.2f} in {NAMES[k]} at t = {T_OUT[i]:.2f}"


def run(kmh, **kw):
    kw.setdefault("rtol", RTOL * LOCAL_SAFETY)
    kw.setdefault("atol", ATOL * LOCAL_SAFETY)
    ti = kw.pop("input_times", STEP_T)
    vi = kw.pop("input_values", STEP_V)
    return C.solve(K.capsule(), B, speed(kmh), ti, vi, T_OUT, Y0, **kw)


@pytest.mark.parametrize("nonlinear", ["fixedpoint", "newton"])
@pytest.mark.parametrize("mode", ["coupled", "sens"])
@pytest.mark.parametrize("kmh", [20, 60, 120])
def test_step_matches_reference(kmh, mode, nonlinear):
    Y, stats = run(kmh, mode=mode, nonlinear=nonlinear)
    assert Y.shape == (T_OUT.size, N_Y)
    np.testing.assert_array_equal(Y[0], Y0)
    assert stats["segments"] == 1 and stats["steps"] > 0
    assert (stats["sens_rhs_evals"] > 0) == (mode == "sens")
    assert (stats["jac_evals"] > 0) == (nonlinear == "newton")
    e = normalized_error(Y, reference(kmh))
    assert float(e.max()) < E_MAX, worst(e)


@pytest.mark.parametrize("mode", ["coupled", "sens"])
def test_ramp_with_breakpoint(mode):
    ramp = dict(input_times=np.array([0.0, 0.5]), input_values=np.array([[0.0], [0.07]]))
    Y, stats = run(80, mode=mode, breakpoints=[0.5], **ramp)
    assert stats["segments"] == 2
    ref = reference(80, (0.0, 0.5), (0.0, 0.07), (0.5,))
    e = normalized_error(Y, ref)
    assert float(e.max()) < E_MAX, worst(e)


@pytest.mark.parametrize("kmh", [60, 80])
def test_sens_fixedpoint_equals_coupled(kmh):
    # Guards the SUNDIALS 6.4 pitfall: the fixed-point sensitivity solver hands
    # the sensitivity RHS a ydot that is not f(t, y); using it would corrupt S.
    Yc, _ = run(kmh, mode="coupled", nonlinear="fixedpoint")
    Ys, _ = run(kmh, mode="sens", nonlinear="fixedpoint")
    e = normalized_error(Ys, Yc)
    assert float(e.max()) < E_MAX, worst(e)


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(mode="staggered"), "mode"),
        (dict(nonlinear="anderson"), "nonlinear"),
        (dict(rtol=-1e-8), "rtol"),
        (dict(atol=float("nan")), "atol"),
        (dict(max_order=13), "max_order"),
        (dict(max_order=0), "max_order"),
        (dict(max_steps=0), "max_steps"),
        (dict(h_max=-1.0), "h_max"),
        (dict(breakpoints=[0.0]), "breakpoints"),
        (dict(breakpoints=[2.0, 1.0]), "breakpoints"),
        (dict(input_values=np.zeros((2, 1))), "input_values"),
        (dict(input_times=np.array([1.0, 0.0]), input_values=np.zeros((2, 1))), "input_times"),
    ],
)
def test_bad_argument_raises_value_error(kw, name):
    with pytest.raises(ValueError, match=name):
        run(80, **kw)


@pytest.mark.parametrize(
    "args, name",
    [
        (dict(b=B[:5]), "b"),
        (dict(c=np.array([1.0, 2.0])), "c"),
        (dict(y0=np.zeros(2)), "y0"),
        (dict(t_out=T_OUT[::-1]), "t_out"),
    ],
)
def test_bad_array_raises_value_error(args, name):
    a = dict(b=B, c=speed(80), t_out=T_OUT, y0=Y0) | args
    with pytest.raises(ValueError, match=name):
        C.solve(K.capsule(), a["b"], a["c"], STEP_T, STEP_V, a["t_out"], a["y0"], rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("mode", ["coupled", "sens"])
def test_max_steps_raises_too_much_work(mode):
    with pytest.raises(C.CVodeError, match="CV_TOO_MUCH_WORK") as info:
        run(80, mode=mode, max_steps=5)
    assert "mxstep" in str(info.value)  # CVODES's own message is carried along


def test_nonfinite_model_raises():
    # V = 0 divides by zero in the bicycle model.
    with pytest.raises(C.CVodeError, match="non-finite"):
        run(0)


def test_stats_and_version():
    Y, stats = run(80, nonlinear="newton", max_order=5, h_max=0.05)
    assert set(stats) == {"steps", "rhs_evals", "sens_rhs_evals", "error_test_fails", "nonlinear_iters",
                          "nonlinear_conv_fails", "jac_evals", "linear_setups", "last_order",
                          "max_order_used", "last_step", "segments"}
    assert 1 <= stats["max_order_used"] <= 5
    assert 0 < stats["last_step"] <= 0.05
    assert stats["steps"] >= 3.0 / 0.05
    assert C.SUNDIALS_VERSION.startswith("6.")
