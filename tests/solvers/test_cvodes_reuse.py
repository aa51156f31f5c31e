"""The lean CVODES path: bit-identical results across repeated solves, fresh vs reused solvers
(CVodeInit vs CVodeReInit) and the minimal hand-written C driver; work budgets; errors.

Bit-identity is asserted with np.array_equal (to the last bit), never a tolerance: the wrapper's
claim is that it makes the same CVODES calls in the same order as a minimal C driver, whatever
it did before on the same CVODES memory.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

import fwsens
from fwsens.model.inputs import RampSteer, SineWithDwell, StepSteer
from fwsens.simulation.core import _validate
from fwsens.solvers import cvodes
from tests.support import ROOT

C = pytest.importorskip("fwsens.solvers._cvodes")

RTOL, ATOL = 1e-8, 1e-10
STUDY = StepSteer(steering_wheel_deg=60, ratio=15)
DWELL = SineWithDwell(amplitude_deg=90, ratio=16)
MODES = [("coupled", "fixedpoint"), ("coupled", "newton"), ("sens", "fixedpoint"), ("sens", "newton")]


def problem(model, steer=STUDY, t=3.0, speed=80.0, **options):
    return _validate(model, None, speed, steer, t, n_out=301, z0=None, rtol=RTOL, atol=ATOL, method="cvodes",
                     options=options, variant="", batch=False).problem


def vehicles(model, n=4, seed=7):
    """n design-variable vectors within +-30% of the study car, speeds 40-140 km/h (c = [V])."""
    rng = np.random.default_rng(seed)
    nominal = model.params_vector(None)
    b = nominal * rng.uniform(0.7, 1.3, size=(n, nominal.size))
    c = rng.uniform(40, 140, size=(n, 1)) / 3.6
    return b, c


@pytest.mark.parametrize("method", ["cvodes", "cvodes-sens"])
@pytest.mark.parametrize("nonlinear", ["fixedpoint", "newton"])
def test_repeated_simulate_is_bit_identical(model, method, nonlinear):
    runs = [fwsens.simulate(model, speed_kmh=80, steer=DWELL, t=5.0, method=method, nonlinear=nonlinear)
            for _ in range(3)]
    for r in runs[1:]:
        assert np.array_equal(r.coupled, runs[0].coupled)
        assert r.stats == runs[0].stats


@pytest.mark.parametrize("mode, nonlinear", MODES)
@pytest.mark.parametrize("steer", [STUDY, RampSteer(rate_deg_s=200, ratio=15, t0=0.2, t_end=0.8), DWELL],
                         ids=["step", "ramp", "dwell"])
def test_reused_solver_equals_fresh_solver(model, mode, nonlinear, steer):
    p = problem(model, steer=steer, t=5.0 if steer is DWELL else 3.0, nonlinear=nonlinear)
    b, c = vehicles(model)
    y0 = p.y0
    reused = cvodes.solver(p, mode)
    for i in range(len(b)):
        y_reused, st_reused = reused.solve(b[i], c[i], y0)
        y_fresh, st_fresh = cvodes.solver(p, mode).solve(b[i], c[i], y0)
        assert np.array_equal(y_reused, y_fresh), f"vehicle {i}"
        assert st_reused == st_fresh, f"vehicle {i}"  # counters too: CVodeReInit resets CVODES's own
        assert st_fresh["steps"] > 0 and st_fresh["segments"] == 1 + len(p.breakpoints)


def test_reused_solver_after_failures_equals_fresh(model, nominal):
    # A vehicle that fails (V = 0 divides by zero; a budget of 5 steps) leaves nothing behind.
    p = problem(model)
    good = (nominal, p.c, p.y0)
    expected, _ = cvodes.solver(p).solve(*good)
    s = cvodes.solver(p)
    with pytest.raises(C.CVodeError, match="non-finite values at t=0"):
        s.solve(nominal, [0.0], p.y0)
    assert np.array_equal(s.solve(*good)[0], expected)

    # the budget is each vehicle's: the second run fails where the first did, not at once
    s = cvodes.solver(problem(model, max_steps=5))
    messages = []
    for _ in range(2):
        with pytest.raises(C.CVodeError, match="max_steps = 5") as info:
            s.solve(*good)
        messages.append(str(info.value))
    assert messages[0] == messages[1]


def test_nonlinear_model_reused_equals_fresh():
    model = fwsens.load_model("bicycle_nonlinear")
    p = problem(model, steer=DWELL, t=5.0)
    b, c = vehicles(model, n=3, seed=3)
    reused = cvodes.solver(p)
    for i in range(len(b)):
        assert np.array_equal(reused.solve(b[i], c[i], p.y0)[0], cvodes.solver(p).solve(b[i], c[i], p.y0)[0])


def test_solver_equals_backend_and_writes_into_out(model):
    p = problem(model)
    res = cvodes.solve(p)
    out = np.full((3, len(p.t), model.n_y), np.nan)
    s = cvodes.solver(p)
    for k in range(3):
        y, stats = s.solve(p.b, p.c, p.y0, out=out[k])
        assert np.shares_memory(y, out[k])
        assert stats["steps"] == res.stats["steps"] and stats["rhs_evals"] == res.stats["rhs_evals"]
    assert np.array_equal(out, np.broadcast_to(res.y, out.shape))


@pytest.mark.parametrize(
    "out, got",
    [
        (np.empty((301, 13)), r"shape \(301, 13\)"),
        (np.empty((301, 14), dtype=np.float32), "float32"),
        (np.empty((14, 301)).T, r"float64 array of shape \(301, 14\), not C-contiguous$"),
        ([[0.0] * 14] * 301, "list$"),
    ],
)
def test_bad_out_raises_value_error(model, out, got):
    p = problem(model)
    with pytest.raises(ValueError, match=rf"^out: expected a writeable C-contiguous float64 array of shape "
                                         rf"\(301, 14\), got .*{got}"):
        cvodes.solver(p).solve(p.b, p.c, p.y0, out=out)


def test_read_only_out_raises_value_error(model):
    p = problem(model)
    out = np.empty((301, 14))
    out.flags.writeable = False
    with pytest.raises(ValueError, match="^out: expected a writeable .*, read-only$"):
        cvodes.solver(p).solve(p.b, p.c, p.y0, out=out)


@pytest.mark.parametrize("arg, value", [("b", np.ones(5)), ("b", np.full(6, np.nan)), ("c", np.ones((1, 1))),
                                        ("y0", np.zeros(13)), ("y0", np.full(14, np.inf))])
def test_solver_solve_checks_the_vehicle(model, arg, value):
    p = problem(model)
    kw = dict(b=p.b, c=p.c, y0=p.y0) | {arg: value}
    with pytest.raises(ValueError, match=f"^{arg}: "):
        cvodes.solver(p).solve(**kw)


def test_solver_mode_is_checked(model):
    with pytest.raises(ValueError, match="^mode = 'staggered' is unknown; accepted 'coupled', 'sens'$"):
        cvodes.solver(problem(model), "staggered")


def test_single_output_time(model, nominal):
    s = C.Solver(model.capsule(), [0.0], [[0.07]], [0.5], rtol=1e-9, atol=1e-11)
    y0 = np.arange(model.n_y, dtype=float)
    y, stats = s.solve(nominal, [20.0], y0)
    assert np.array_equal(y, y0[None, :]) and stats["steps"] == 0


def _hand_driver():
    spec = importlib.util.spec_from_file_location("cvodes_driver", ROOT / "bench" / "cvodes_driver.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("cvodes_driver", mod)
    spec.loader.exec_module(mod)
    if mod.compiler() is None:
        pytest.skip("no C compiler")
    return mod.HandDriver


@pytest.fixture(scope="module")
def hand_driver(tmp_path_factory):
    """bench/cvodes_driver.c compiled with the kernels' flags against generated/bicycle_fws/kernel.c."""
    return _hand_driver().build("bicycle_fws", tmp_path_factory.mktemp("driver"))


@pytest.mark.parametrize("speed", [20, 80, 140])
@pytest.mark.parametrize("max_order", [12, 5])
def test_backend_is_bit_identical_to_the_hand_driver(model, hand_driver, speed, max_order):
    # The minimal driver makes only the CVODES calls that shape the numbers; equality to the last bit
    # says the wrapper adds none and drops none (the benchmark's ratio compares the same arithmetic).
    res = fwsens.simulate(model, speed_kmh=speed, steer=STUDY, method="cvodes", max_order=max_order)
    p = problem(model, speed=speed, max_order=max_order)
    y, steps, rhs = hand_driver.solve(p.b, p.c, p.input_times, p.input_values, p.t, p.y0,
                                      rtol=res.stats["local_rtol"], atol=res.stats["local_atol"],
                                      max_order=max_order)
    assert np.array_equal(res.coupled, y)
    assert (res.stats["steps"], res.stats["rhs_evals"]) == (steps, rhs)
