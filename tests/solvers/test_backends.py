"""Every backend against the exact solution; exact against DOP853; DDM against FD and complex step."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import sympy as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import fwsens
from fwsens import _core
from fwsens.model.inputs import StepSteer, Tabulated
from fwsens.solvers import INTEGRATORS

SPEEDS = [20, 40, 60, 80, 100, 120]
RTOL, ATOL = 1e-8, 1e-10
STUDY = StepSteer(steering_wheel_deg=60, ratio=15)


def normalized_error(y, y_true, rtol=RTOL, atol=ATOL):
    """scipy's test metric: error in units of the requested tolerance."""
    return np.abs(y - y_true) / (atol + rtol * np.abs(y_true))


@pytest.fixture(scope="module")
def exact_solutions(model):
    return {v: fwsens.simulate(model, speed_kmh=v, steer=STUDY, method="exact") for v in SPEEDS}


BACKENDS = [(m, {}) for m in INTEGRATORS] + [("cvodes", {"nonlinear": "newton"}),
                                             ("cvodes-sens", {"nonlinear": "newton"})]


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize("method, options", BACKENDS, ids=lambda x: x if isinstance(x, str) else
                         "-".join(f"{k}={v}" for k, v in x.items()) or "default")
def test_backend_agrees_with_exact(model, exact_solutions, method, options, speed):
    ref = exact_solutions[speed]
    res = fwsens.simulate(model, speed_kmh=speed, steer=STUDY, method=method, rtol=RTOL, atol=ATOL, **options)
    e = normalized_error(res.coupled, ref.coupled)
    k = np.unravel_index(np.argmax(e), e.shape)
    assert e.max() < 5, f"e = {e.max():.2f} in {model.coupled_names[k[1]]} at t = {res.t[k[0]]}"
    assert res.stats["method"] == method


@pytest.mark.parametrize("speed", [20, 80, 120])
def test_exact_agrees_with_tight_dop853(model, nominal, exact_solutions, speed):
    ref = exact_solutions[speed]
    times, values = STUDY.table()
    sys = _core.CompiledSystem(model.capsule(), nominal, [speed / 3.6], times, values)
    sol = solve_ivp(sys.rhs, (0, 3), np.zeros(14), method="DOP853", rtol=1e-13, atol=1e-16, t_eval=ref.t)
    scale = np.abs(ref.coupled).max(axis=0)
    assert (np.abs(sol.y.T - ref.coupled) / scale).max() < 1e-10


def test_exact_piecewise_linear_input(model, nominal):
    """A ramp-hold-jump table: exact on the merged grid, checked against DOP853 segment by segment."""
    man = Tabulated([0.0, 0.4, 1.2, 1.2, 2.0], [0.0, 0.05, 0.05, -0.02, 0.0])
    t = np.linspace(0, 3, 151)
    res = fwsens.simulate(model, speed_kmh=70, steer=man, t=t, method="exact")
    times, values = man.table()
    sys = _core.CompiledSystem(model.capsule(), nominal, [70 / 3.6], times, values)
    y, rows = np.zeros(14), [np.zeros(14)]
    for a, b in [(0, 0.4), (0.4, 1.2), (1.2, 2.0), (2.0, 3.0)]:
        sel = t[(t > a) & (t <= b)]
        sol = solve_ivp(sys.rhs, (a, b), y, method="DOP853", rtol=1e-13, atol=1e-16, t_eval=sel,
                        dense_output=True)
        rows.append(sol.y.T)
        y = sol.sol(b)
    ref = np.vstack(rows)
    assert (np.abs(res.coupled - ref) / np.abs(ref).max(axis=0)).max() < 1e-10
    cvodes = fwsens.simulate(model, speed_kmh=70, steer=man, t=t, method="cvodes")
    assert normalized_error(cvodes.coupled, res.coupled).max() < 5


# Inputs with kinks and jumps inside the run: integrators restart at the hard breakpoints (and VODE,
# which cannot stop at one, sees the segment's input extended past it). Pointwise relative error is
# meaningless at the zero crossings these oscillating histories have, so the error is measured against
# each component's largest magnitude: |y - y_exact| / (atol + rtol max_t |y_exact|) < 5.
KINKED = [
    StepSteer(60, 15, t0=0.5, rate_deg_s=400),
    Tabulated([0.0, 0.4, 1.2, 1.2, 2.0], [0.0, 0.05, 0.05, -0.02, 0.0]),
    fwsens.maneuvers.SineWithDwell(60, 15),
]


@pytest.mark.parametrize("speed", [20, 80, 120])
@pytest.mark.parametrize("steer", KINKED, ids=["ramp-step", "table-jump", "sine-with-dwell"])
@pytest.mark.parametrize("method", INTEGRATORS)
def test_integrators_across_breakpoints(model, method, steer, speed):
    t = np.linspace(0, 4, 401)
    ref = fwsens.simulate(model, speed_kmh=speed, steer=steer, t=t, method="exact")
    res = fwsens.simulate(model, speed_kmh=speed, steer=steer, t=t, method=method)
    e = np.abs(res.coupled - ref.coupled) / (ATOL + RTOL * np.abs(ref.coupled).max(axis=0))
    assert e.max() < 5, e.max()


def test_fd_with_a_design_variable_at_zero():
    """k_r = 0 is valid: a relative step would be 0 (0/0); fd then takes an absolute step."""
    ws4 = fwsens.load_model("bicycle_4ws")
    fd = fwsens.simulate(ws4, {"k_r": 0.0}, speed_kmh=80, steer=STUDY, method="fd")
    ex = fwsens.simulate(ws4, {"k_r": 0.0}, speed_kmh=80, steer=STUDY, method="exact")
    assert np.all(np.isfinite(fd.sensitivities))
    np.testing.assert_allclose(fd.sensitivities[:, :, 6], ex.sensitivities[:, :, 6], rtol=1e-7,
                               atol=1e-8 * np.abs(ex.sensitivities[:, :, 6]).max())
    with pytest.raises(ValueError, match="fd_step = 0 is out of range"):
        fwsens.simulate(ws4, speed_kmh=80, steer=STUDY, method="fd", fd_step=0)


def test_sens_newton_refuses_a_replay_that_replaces_df_dz(model):
    replay = model.with_variant("printed_8")
    with pytest.raises(ValueError, match="variant 'printed_8' replaces it"):
        fwsens.simulate(replay, speed_kmh=80, steer=STUDY, method="cvodes-sens", nonlinear="newton")


@pytest.mark.parametrize("method, options", [("cvodes", {"nonlinear": "newton"}), ("cvodes-sens", {})])
def test_replay_that_replaces_df_dz_with_the_other_integrators(model, method, options):
    replay = model.with_variant("printed_8")
    ref = fwsens.simulate(replay, speed_kmh=80, steer=STUDY, method="exact")
    res = fwsens.simulate(replay, speed_kmh=80, steer=STUDY, method=method, **options)
    assert normalized_error(res.coupled, ref.coupled).max() < 5


# ---- sensitivities against independent derivatives -------------------------

@pytest.fixture(scope="module")
def complex_solution(derivation):
    """z(t) for a step from rest, as a function of complex design variables (complex step)."""
    d = derivation
    Af = sp.lambdify(list(d.b) + list(d.c), d.A, "numpy")
    Bf = sp.lambdify(list(d.b) + list(d.c), d.B, "numpy")

    def z_of(b, V, delta, t):
        A = np.array(Af(*b, V), dtype=complex)
        Bu = np.array(Bf(*b, V), dtype=complex)[:, 0] * delta
        M = np.zeros((3, 3), dtype=complex)
        M[:2, :2], M[:2, 2] = A, Bu
        return np.array([scipy.linalg.expm(M * tk)[:2, 2] for tk in t])

    return z_of


vehicles = st.tuples(*[st.floats(0.7, 1.3) for _ in range(6)])


@settings(max_examples=15, deadline=None)
@given(scale=vehicles, speed=st.floats(10, 140))
@example(scale=(0.99999, 1.113129811176477, 0.908203125, 1.0918690307985506, 0.9284258881906395,
                1.1868906546035503), speed=24.5)  # found by hypothesis in CI: beyond the former rounding bound
def test_ddm_vs_complex_step_and_fd(model, nominal, complex_solution, scale, speed):
    b = nominal * np.array(scale)
    t = np.linspace(0, 3, 31)
    V = speed / 3.6
    delta = STUDY.front_wheel_rad
    ddm = fwsens.simulate(model, b, speed_kmh=speed, steer=STUDY, t=t, method="exact")
    cvodes = fwsens.simulate(model, b, speed_kmh=speed, steer=STUDY, t=t, method="cvodes")
    fd = fwsens.simulate(model, b, speed_kmh=speed, steer=STUDY, t=t, method="fd")
    h = 1e-20
    for j in range(6):
        bc = b.astype(complex)
        bc[j] += 1j * h * b[j]
        cs = np.imag(complex_solution(bc, V, delta, t)) / (h * b[j])
        scale_j = np.abs(cs).max(axis=0) + 1e-300
        # exact DDM vs complex step: both exact up to rounding
        assert (np.abs(ddm.sensitivities[:, :, j] - cs) / scale_j).max() < 1e-9
        # central FD with relative step s = eps^(1/3): truncation ~ s^2 of the sensitivity, rounding
        # ~ k eps |z| / (s b_j) - which dominates for sensitivities much smaller than |z|/b_j (dr/dI); the exact
        # propagator applies one step's matrix per output interval, so its rounding grows with their number
        # (k = len(t) - 1 = 30; a fixed k = 10 was exceeded by 2 % for a vehicle hypothesis found)
        s = np.cbrt(np.finfo(float).eps)
        rounding = (len(t) - 1) * np.finfo(float).eps / s * np.abs(ddm.states).max(axis=0) / b[j]
        assert np.all(np.abs(fd.sensitivities[:, :, j] - cs) <= 1e-7 * scale_j + rounding)
        # the integrator within its tolerance
        assert normalized_error(cvodes.sensitivities[:, :, j], cs).max() < 5


def test_batch_equals_single(model, nominal):
    rng = np.random.default_rng(3)
    P = nominal * rng.uniform(0.8, 1.2, (7, 6))
    speeds = rng.uniform(20, 120, 7)
    batch = fwsens.simulate_batch(model, P, speeds, STUDY, 3.0, chunk_size=3)
    chunks = fwsens.simulate_batch(model, P, speeds, STUDY, 3.0, chunk_size=2, n_threads=2,
                                   reduce=lambda c: c.sensitivities[:, -1].copy())
    for i in range(7):
        single = fwsens.simulate(model, P[i], speed_kmh=speeds[i], steer=STUDY, method="exact")
        np.testing.assert_array_equal(batch.coupled[i], single.coupled)
    np.testing.assert_array_equal(np.concatenate(chunks), batch.sensitivities[:, -1])


# ---- bad input and failures -------------------------------------------------

@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"speed_kmh": 0}, r"speed_kmh = 0 is out of range; accepted \(0, 540\] km/h"),
        ({"speed_kmh": -10}, "speed_kmh = -10 is out of range"),
        ({"speed_kmh": float("inf")}, "speed_kmh = inf is out of range"),
        ({"params": {"m": 0}}, r"params\['m'\] = 0 is out of range; accepted \(0, inf\) kg"),
        ({"params": {"lr": float("nan")}}, r"params\['lr'\] = nan is out of range"),
        ({"params": {"mass": 1}}, "unknown design variable"),
        ({"rtol": -1e-6}, r"rtol = -1e-06 is out of range; accepted \[0, 1\)"),
        ({"atol": float("nan")}, "atol = nan is out of range"),
        ({"rtol": 0, "atol": 0}, "both 0"),
        ({"rtol": 1e-6, "atol": 0}, r"^atol = 0 is out of range; accepted \(0, 1\) \(the sensitivities start at 0"),
        ({"t": []}, "t: accepted a 1-D array of at least 2 times"),
        ({"t": [0, 2, 1]}, r"t: times must be strictly increasing \(t\[1\] = 2"),
        ({"t": -1.0}, r"t = -1.0 is out of range; accepted \(0, inf\) s \(an end time, or an increasing array"),
        ({"method": "rk4"}, "method = 'rk4' is unknown; accepted 'cvodes', 'cvodes-sens', 'lsoda'"),
        ({"steer": 0.07}, "steer: accepted a manoeuvre"),
        ({"method": "cvodes", "nonlinear": "anderson"},
         "nonlinear = 'anderson' is unknown; accepted 'fixedpoint', 'newton'$"),
        ({"method": "cvodes", "local_safety": 2}, r"local_safety = 2 is out of range; accepted \(0, 1\]"),
        ({"method": "lsoda", "h_max": 0.1},
         "^method 'lsoda': unknown option 'h_max'; accepted local_safety, max_steps$"),
        ({"method": "exact", "max_steps": 10}, "^method 'exact': unknown option 'max_steps'; accepted none$"),
        ({"method": "cvodes", "foo": 1},
         "^method 'cvodes': unknown option 'foo'; accepted local_safety, max_steps, nonlinear, max_order, h_max$"),
        ({"method": "cvodes", "h_max": -1}, r"^h_max = -1 is out of range; accepted \[0, inf\) s$"),
        ({"method": "vode-adams", "max_order": 13},
         r"^max_order = 13 is out of range; accepted an integer in \[1, 12\]$"),
        ({"method": "cvodes", "max_steps": "many"},
         r"^max_steps = 'many' is not an integer; accepted an integer in \[1, 2147483647\] or None$"),
        ({"method": "fd", "fd_base": "fd"},
         "^fd_base = 'fd' is unknown; accepted 'cvodes', 'cvodes-sens', 'lsoda', 'vode-adams', 'exact' or None$"),
        ({"method": "fd", "fd_base": "lsoda", "max_order": 3}, "^method 'lsoda': unknown option 'max_order'"),
        ({"t": "3"}, "t = '3': accepted an end time"),
        ({"n_out": 10.5}, r"^n_out = 10.5 is not an integer; accepted an integer in \[2, inf\)$"),
        ({"params": ["a"] * 6}, r"^params\['m'\] = 'a' is not a number; accepted \(0, inf\) kg$"),
        ({"params": "abcdef"}, "params: accepted a mapping by name or 6 numbers"),
        ({"steer": StepSteer(steering_wheel_deg=1e9)},
         r"front wheel angle 6.667e\+07 deg; accepted \|angle\| <= 90 deg"),
    ],
)
def test_bad_input_raises_valueerror(model, kwargs, match):
    args = {"speed_kmh": 80, "steer": STUDY, "method": "exact"} | kwargs
    params = args.pop("params", None)
    with pytest.raises(ValueError, match=match):
        fwsens.simulate(model, params, **args)


def test_solver_failure_says_what_cvodes_reported(model):
    with pytest.raises(fwsens.SolverError, match="CV_TOO_MUCH_WORK"):
        fwsens.simulate(model, speed_kmh=80, steer=STUDY, method="cvodes", max_steps=3)


def test_exact_refuses_nonlinear(model):
    meta = dict(model.meta, coupled_linear=False)
    nonlinear = fwsens.Model(model.name, meta, model.kernel)
    with pytest.raises(ValueError, match="model bicycle_fws is nonlinear"):
        fwsens.simulate(nonlinear, speed_kmh=80, steer=STUDY, method="exact")


@pytest.mark.parametrize("kwargs, match", [
    ({"params": np.ones((2, 5))}, r"shape \(N, 6\)"),
    ({"params": "nominal-neg"}, r"params\[1, 0\] \(m\) = -1.0 is out of range"),
    ({"speeds_kmh": [80, -1]}, r"^speeds_kmh\[1\] = -1.0 is out of range; accepted \(0, 540\] km/h$"),
    ({"chunk_size": 0}, r"^chunk_size = 0 is out of range; accepted an integer in \[1, inf\)$"),
    ({"speeds_kmh": [80, 80, 80]}, r"speeds_kmh: accepted one speed or 2 \(one per row of params\)"),
])
def test_batch_bad_input(model, nominal, kwargs, match):
    P = np.tile(nominal, (2, 1))
    if isinstance(kwargs.get("params"), str):
        P[1, 0] = -1.0
        kwargs = {}
    args = {"params": P, "speeds_kmh": [80, 80]} | kwargs
    with pytest.raises(ValueError, match=match):
        fwsens.simulate_batch(model, args.pop("params"), args.pop("speeds_kmh"), STUDY, 3.0, **args)


@pytest.mark.parametrize("method", ["exact", "lsoda"])
@pytest.mark.parametrize("kwargs", [
    {"steer": StepSteer(steering_wheel_deg=1e9)},      # 6.7e7 deg at the front wheels
    {"rtol": -1.0},
    {"foo": 1},
    {"local_safety": 2},
], ids=["steer", "rtol", "unknown-option", "local_safety"])
def test_batch_refuses_what_simulate_refuses(model, nominal, method, kwargs):
    args = {"steer": STUDY, "method": method} | kwargs
    with pytest.raises(ValueError) as single:
        fwsens.simulate(model, nominal, speed_kmh=80, t=3.0, **args)
    with pytest.raises(ValueError) as batch:
        fwsens.simulate_batch(model, nominal[None, :], 80, t=3.0, **args)
    assert str(batch.value) == str(single.value)


@pytest.mark.parametrize("reduce", [None, lambda c: c.states[:, -1]], ids=["whole", "reduce"])
def test_batch_non_finite_solution_raises_like_simulate(model, nominal, reduce):
    P = np.tile(nominal, (3, 1))
    P[1, 0] = 1e-300  # m: the exact propagator overflows
    with pytest.raises(fwsens.SolverError, match="non-finite"):
        fwsens.simulate(model, P[1], speed_kmh=80, steer=STUDY, method="exact")
    with pytest.raises(fwsens.SolverError, match=r"^exact: non-finite solution in row 1 at output 1 "):
        fwsens.simulate_batch(model, P, 80, STUDY, 3.0, chunk_size=2, reduce=reduce)


def test_batch_reduce_returning_a_view_is_safe(model, nominal):
    P = np.tile(nominal, (5, 1)) * np.linspace(0.9, 1.1, 5)[:, None]
    views = fwsens.simulate_batch(model, P, 80, STUDY, 3.0, chunk_size=2, reduce=lambda c: c.states[:, -1, 1])
    full = fwsens.simulate_batch(model, P, 80, STUDY, 3.0)
    np.testing.assert_array_equal(np.concatenate(views), full.states[:, -1, 1])
