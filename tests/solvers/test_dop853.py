"""The dop853 backend: DOP853 in C (fwsens/include/fwsens_dop853.h) for the coupled system.

Its coefficients are checked by what they must achieve, independently of where they were copied from: order 8
of the step and order 7 of the dense output, measured on the nonlinear model against CVODES at rtol 1e-13 with
steps held fixed (h_max and tolerances so loose that the error test never rejects). test_backends.py holds it,
with every integrator, to the exact solution at the study's speeds; test_resource_bounds.py to its step budget.
Here: the convergence orders, the counters, breakpoints, the batch path (bit-identical rows on 1 and 2
threads, a failing vehicle failing alone), the stiffness notice and the wheel's independence from SUNDIALS.
"""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.errors import BatchSolverError
from fwsens.model.inputs import SineWithDwell, StepSteer, Tabulated
from fwsens.simulation.core import _validate
from fwsens.solvers import METHODS, dop853

STEP = StepSteer(steering_wheel_deg=60, ratio=15, t0=0.5, rate_deg_s=400)  # two breakpoints
STUDY = StepSteer(steering_wheel_deg=60, ratio=15)


def vehicles(model, n, seed=3):
    rng = np.random.default_rng(seed)
    nominal = model.params_vector(None)
    return nominal * rng.uniform(0.8, 1.2, size=(n, nominal.size)), rng.uniform(40, 140, size=n)


def problem(model, steer=STEP, t=3.0, n_out=301, rtol=1e-8, atol=1e-10, **options):
    return _validate(model, None, 80.0, steer, t, n_out=n_out, z0=None, rtol=rtol, atol=atol, method="dop853",
                     options=options, variant="", batch=False).problem


@pytest.fixture(scope="module")
def nonlinear():
    return fwsens.load_model("bicycle_nonlinear")


def _fixed_step_error(model, reference, h, t_out):
    """Max error over the outputs, relative to each component's peak, with every step of length h (the error
    test does not reject at tolerances of 0.5)."""
    res = fwsens.simulate(model, speed_kmh=60, steer=STUDY, t=t_out, method="dop853", rtol=0.5, atol=0.5,
                          local_safety=1.0, h_max=h, first_step=h)
    assert res.stats["rejected"] == 0 and res.stats["steps"] == round(t_out[-1] / h)
    scale = np.abs(reference).max(axis=0)
    scale[scale == 0] = 1.0
    return (np.abs(res.coupled - reference) / scale).max()


def test_step_and_dense_output_converge_at_order_8(nonlinear):
    """Halving h divides the error at the step ends by 2^8 = 256 (measured: 2^8.9, 2^8.2) and between them as well
    (theta = 1/3, 2/3 of a step, the dense output of order 7, whose local error O(h^8) adds to the global O(h^8):
    2^8.1, 2^8.0). A wrong coefficient in any stage, weight or dense-output row drops the rate by an order or more."""
    hs = [1 / 8, 1 / 16, 1 / 32]
    ends = np.linspace(0.0, 3.0, 25)  # the step ends of h = 1/8 (and of the smaller ones)
    k = np.arange(24)
    thirds = np.sort(np.concatenate([(3 * k + 1) / 24, (3 * k + 2) / 24]))  # inside steps of every h: 32 (3k+1)/24
    inner = np.concatenate([[0.0], thirds, [3.0]])                          # is no integer
    for t_out in (ends, inner):
        ref = fwsens.simulate(nonlinear, speed_kmh=60, steer=STUDY, t=t_out, method="cvodes" if
                              "cvodes" in METHODS and not METHODS["cvodes"].unavailable() else "dop853",
                              rtol=1e-13, atol=1e-15).coupled
        errs = [_fixed_step_error(nonlinear, ref, h, t_out) for h in hs]
        rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
        assert errs[-1] > 1e-13, errs  # above the reference's own error: the rates are the method's
        assert (rates > 7.5).all() and (rates < 9.5).all(), (errs, rates)


def test_counters_add_up(nonlinear):
    res = fwsens.simulate(nonlinear, speed_kmh=80, steer=STEP, method="dop853")
    st = res.stats
    assert st["method"] == "dop853" and st["segments"] == 3
    assert st["steps"] == st["accepted"] + st["rejected"]
    # 12 stages a step, 3 more for a dense output, and a segment's first derivative and first-step probe
    assert st["rhs_evals"] == 12 * st["steps"] + 3 * st["dense_steps"] + 2 * st["segments"]
    assert st["local_rtol"] == pytest.approx(1e-10) and st["local_atol"] == pytest.approx(1e-12)


@pytest.mark.parametrize("speed", [20, 80])
def test_breakpoints_and_a_table_against_the_exact_solution(model, nominal, speed):
    """A ramp with two breakpoints and a table with a jump: within the targets of the exact solution
    (the error over atol + rtol |y| at every output, as test_backends.py measures every integrator)."""
    times, angles = [0.0, 0.3, 0.3, 1.2, 2.0], [0.0, 0.03, 0.05, -0.02, 0.01]
    for steer in (STEP, Tabulated(times, angles)):
        ref = fwsens.simulate(model, speed_kmh=speed, steer=steer, method="exact")
        res = fwsens.simulate(model, speed_kmh=speed, steer=steer, method="dop853", rtol=1e-8, atol=1e-10)
        e = np.abs(res.coupled - ref.coupled) / (1e-10 + 1e-8 * np.abs(ref.coupled))
        assert e.max() < 5, (steer, e.max())


@pytest.mark.parametrize("model_name", ["bicycle_nonlinear", "bicycle_fws"])
@pytest.mark.parametrize("steer, t", [(STEP, 3.0), (SineWithDwell(amplitude_deg=90, ratio=16), 5.0)],
                         ids=["step", "dwell"])
def test_batch_is_bit_identical_to_single_solves_on_1_and_2_threads(model_name, steer, t):
    model = fwsens.load_model(model_name)
    P, speeds = vehicles(model, 7)
    one = fwsens.simulate_batch(model, P, speeds, steer, t, method="dop853", n_threads=1)
    two = fwsens.simulate_batch(model, P, speeds, steer, t, method="dop853", n_threads=2)
    assert np.array_equal(one.coupled, two.coupled)
    for i in range(len(P)):
        single = fwsens.simulate(model, P[i], speed_kmh=speeds[i], steer=steer, t=t, method="dop853")
        assert np.array_equal(one.coupled[i], single.coupled), f"row {i}"


def test_batch_counters_are_the_single_solves_and_the_work_budget(nonlinear):
    """The work of one vehicle of the issue's sweep (rtol 1e-8 as targets): at most ~700 right-hand sides
    (measured 350-650 over these vehicles; CVODES's Adams needs about 1,100)."""
    p = problem(nonlinear, STUDY)
    P, speeds = vehicles(nonlinear, 8)
    c = speeds[:, None] / 3.6
    y, counters = dop853.run_batch(p, P, c, n_threads=2)
    s = dop853.solver(p)
    for i in range(len(P)):
        yi, stats = s.solve(P[i], c[i], p.y0)
        assert np.array_equal(y[i], yi)
        for name in counters:
            assert counters[name][i] == stats[name], (i, name)
    assert counters["rhs_evals"].max() <= 800 and counters["rhs_evals"].min() > 100


def test_a_failing_vehicle_fails_alone(nonlinear):
    P, speeds = vehicles(nonlinear, 6)
    P[[1, 4], 0] = 1e-300  # the mass: the right-hand side overflows at once
    outs = []
    for n_threads in (1, 2):
        out = np.zeros((6, 301, nonlinear.n_y))
        with pytest.raises(BatchSolverError, match=r"^dop853: row 1 of params failed \(2 of 6 rows of this batch "
                                                   r"failed: 1, 4; the others are solved\): dop853: step size") as info:
            fwsens.simulate_batch(nonlinear, P, speeds, STEP, 3.0, method="dop853", n_threads=n_threads, out=out)
        assert list(info.value.rows) == [1, 4]
        outs.append(out)
    assert np.array_equal(outs[0], outs[1], equal_nan=True)
    assert np.isnan(outs[0][[1, 4]]).all() and np.isfinite(outs[0][[0, 2, 3, 5]]).all()
    with pytest.raises(fwsens.SolverError, match="^dop853: step size .* too small at t=0 "):
        fwsens.simulate(nonlinear, P[1], speed_kmh=speeds[1], steer=STEP, method="dop853")


@pytest.mark.filterwarnings("ignore::UserWarning")  # (the stiffnesses are implausible: said, not refused)
def test_a_stiff_vehicle_uses_up_its_budget_and_is_told_why(model, nominal):
    """Cornering stiffnesses 1000 x nominal at 20 km/h: eigenvalues near -1e4 1/s, where an explicit method's
    step is bounded by stability (h |lambda| <= ~6), not accuracy."""
    stiff = nominal.copy()
    stiff[list(model.parameter_names).index("Kf")] *= 1000
    stiff[list(model.parameter_names).index("Kr")] *= 1000
    with pytest.raises(fwsens.SolverError, match=r"^dop853: max_steps = 2000 .*looks stiff from t=.*method "
                                                 r"'cvodes' with nonlinear='newton'"):
        fwsens.simulate(model, stiff, speed_kmh=20, steer=STUDY, method="dop853", max_steps=2000)


def test_options_and_the_problem_checks(model):
    assert METHODS["dop853"].options.names() == ("local_safety", "max_steps", "h_max", "first_step")
    assert METHODS["dop853"].parse_options({}).local_safety == 0.01
    with pytest.raises(ValueError, match=r"^method 'dop853': unknown option 'max_order'"):
        fwsens.simulate(model, speed_kmh=80, steer=STUDY, method="dop853", max_order=5)
    with pytest.raises(ValueError, match="h_max"):
        fwsens.simulate(model, speed_kmh=80, steer=STUDY, method="dop853", h_max=-1.0)
    s = dop853.solver(problem(model))
    with pytest.raises(ValueError, match=r"^b: expected shape \(6,\)"):
        s.solve(np.ones(5), [22.0], np.zeros(model.n_y))
    with pytest.raises(ValueError, match=r"^y0: must be finite$"):
        s.solve(model.params_vector(None), [22.0], np.full(model.n_y, np.nan))
    with pytest.raises(ValueError, match=r"^out: expected a writeable C-contiguous float64 array"):
        s.solve_batch(np.ones((2, 6)), np.ones((2, 1)), np.zeros(model.n_y), out=np.empty((2, 301, 13)))


def test_it_needs_no_sundials():
    """The C integrator is an extension of its own, linked against nothing but libm and OpenMP."""
    from fwsens.solvers import _rk

    assert not METHODS["dop853"].unavailable()
    with open(_rk.__file__, "rb") as f:
        assert b"libsundials" not in f.read()


def test_the_error_estimator_controls_the_delivered_error(nonlinear):
    """Tolerance proportionality: 4 decades of rtol give about 4 decades of delivered error, each below its target
    (a wrong error-estimator weight would break one or the other; the fixed-step order test does not see them)."""
    ref = fwsens.simulate(nonlinear, speed_kmh=60, steer=STEP, method="cvodes" if not METHODS["cvodes"].unavailable()
                          else "dop853", rtol=1e-13, atol=1e-15).coupled
    scale = np.abs(ref).max(axis=0)
    scale[scale == 0] = 1.0
    errs = []
    for rtol in (1e-6, 1e-10):
        res = fwsens.simulate(nonlinear, speed_kmh=60, steer=STEP, method="dop853", rtol=rtol, atol=rtol * 1e-2)
        errs.append((np.abs(res.coupled - ref) / scale).max())
        assert errs[-1] < rtol, (rtol, errs[-1])
    assert 1e3 < errs[0] / errs[1] < 1e5, errs


def test_solve_batch_with_a_state_per_vehicle(nonlinear):
    p = problem(nonlinear)
    P, speeds = vehicles(nonlinear, 3)
    c = speeds[:, None] / 3.6
    y0 = np.zeros((3, nonlinear.n_y))
    y0[:, :2] = [[0.01, 0.1], [0.0, -0.2], [-0.02, 0.0]]
    s = dop853.solver(p)
    Y, status, message, counters = s.solve_batch(P, c, y0, n_threads=2)
    assert status.tolist() == [0, 0, 0] and message == ""
    for i in range(3):
        assert np.array_equal(Y[i], s.solve(P[i], c[i], y0[i])[0])
        assert np.array_equal(Y[i, 0], y0[i])


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_stiff_nonlinear_vehicle_is_told_why(nonlinear):
    """m = 1e-3 kg: the stiffness test fires on about one step in ten, never 15 close together (the step size
    hovers at the stability limit); the message says so."""
    b = nonlinear.params_vector({"m": 1e-3})
    with pytest.raises(fwsens.SolverError, match=r"max_steps = 5000 .*the problem looks stiff \(Hairer's test: "
                                                 r"h \|lambda\| > 6.1 on \d+ of \d+ accepted steps\)"):
        fwsens.simulate(nonlinear, b, speed_kmh=80, steer=STUDY, method="dop853", max_steps=5000)
