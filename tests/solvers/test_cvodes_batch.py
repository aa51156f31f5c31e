"""The CVODES batch path: vehicles solved in C on OpenMP threads, one CVODES memory per thread.

Bit-identity is asserted with np.array_equal (to the last bit): a thread's solver reuses its CVODES
memory with CVodeReInit, which gives a fresh solver's numbers, so a row cannot depend on the thread
count or on which thread solved it. Failures are per vehicle: one failed row neither stops nor
changes the others.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import fwsens
from fwsens.errors import BatchSolverError
from fwsens.model.inputs import SineWithDwell, StepSteer
from fwsens.simulation.core import _validate
from fwsens.solvers import METHODS, cvodes

C = pytest.importorskip("fwsens.solvers._cvodes")

RTOL, ATOL = 1e-8, 1e-10
# both with breakpoints (CVODES restarts at each): a ramped step and the sine with dwell
STEP = StepSteer(steering_wheel_deg=60, ratio=15, t0=0.5, rate_deg_s=400)
DWELL = SineWithDwell(amplitude_deg=90, ratio=16)
STEERS = {"step": (STEP, 3.0), "dwell": (DWELL, 5.0)}
MODELS = ["bicycle_nonlinear", "bicycle_fws"]


@pytest.fixture(scope="module", params=MODELS)
def any_model(request):
    return fwsens.load_model(request.param)


def vehicles(model, n, seed=3):
    """n design-variable vectors within +-20% of the nominal vehicle (inside the nonlinear model's ranges)
    and speeds 40-140 km/h."""
    rng = np.random.default_rng(seed)
    nominal = model.params_vector(None)
    return nominal * rng.uniform(0.8, 1.2, size=(n, nominal.size)), rng.uniform(40, 140, size=n)


def problem(model, steer=STEP, t=3.0, method="cvodes", **options):
    return _validate(model, None, 80.0, steer, t, n_out=301, z0=None, rtol=RTOL, atol=ATOL, method=method,
                     options=options, variant="", batch=False).problem


def singles(model, P, speeds, steer, t, method, **options):
    return [fwsens.simulate(model, P[i], speed_kmh=speeds[i], steer=steer, t=t, method=method, **options)
            for i in range(len(P))]


@pytest.mark.parametrize("method", ["cvodes", "cvodes-sens"])
@pytest.mark.parametrize("steer", list(STEERS), ids=list(STEERS))
def test_batch_is_bit_identical_to_single_solves_on_1_and_2_threads(any_model, method, steer):
    maneuver, t = STEERS[steer]
    assert len(maneuver.breakpoints(0.0, t)) >= 2
    P, speeds = vehicles(any_model, 7)
    one = fwsens.simulate_batch(any_model, P, speeds, maneuver, t, method=method, n_threads=1)
    two = fwsens.simulate_batch(any_model, P, speeds, maneuver, t, method=method, n_threads=2)
    assert np.array_equal(one.coupled, two.coupled)
    ref = singles(any_model, P, speeds, maneuver, t, method)
    for i, r in enumerate(ref):
        assert np.array_equal(one.coupled[i], r.coupled), f"row {i}"


@pytest.mark.parametrize("mode", ["coupled", "sens"])
@pytest.mark.parametrize("nonlinear", ["fixedpoint", "newton"])
def test_batch_counters_equal_single_solves_and_stay_in_budget(mode, nonlinear):
    # the work of each vehicle is that of its single solve, and the nonlinear model's dwell stays within
    # its measured budget (at most ~1230 RHS evaluations per vehicle, fixed point; +30% slack)
    model = fwsens.load_model("bicycle_nonlinear")
    p = problem(model, DWELL, 5.0, nonlinear=nonlinear)
    P, speeds = vehicles(model, 8)
    c = speeds[:, None] / 3.6
    y, counters = cvodes.run_batch(p, P, c, mode=mode, n_threads=2)
    s = cvodes.solver(p, mode)
    for i in range(len(P)):
        yi, stats = s.solve(P[i], c[i], p.y0)
        assert np.array_equal(y[i], yi)
        for name in C.BATCH_COUNTERS:
            assert counters[name][i] == stats[name], (i, name)
    assert set(counters) == set(C.BATCH_COUNTERS)
    assert counters["steps"].max() <= 1000 and counters["rhs_evals"].max() <= 1700
    assert counters["steps"].min() > 0
    assert (counters["jac_evals"] > 0).all() == (nonlinear == "newton")


def test_backends_declare_the_batch_path():
    assert METHODS["cvodes"].batch is cvodes.batch
    assert METHODS["cvodes-sens"].batch is cvodes.batch_sens


def _budget_failing_one(model, steer, t, n, bad):
    """Vehicles of which only row ``bad`` needs more steps than the budget returned."""
    P, speeds = vehicles(model, n)
    p = problem(model, steer, t)
    _, counters = cvodes.run_batch(p, P, speeds[:, None] / 3.6)
    steps = counters["steps"]
    worst = int(np.argmax(steps))
    order = [i for i in range(n) if i != worst]
    order.insert(bad, worst)  # the one vehicle over budget sits at row `bad`
    budget = int(np.sort(steps)[-2])
    assert budget < steps[worst]
    return P[order], speeds[order], budget


@pytest.mark.parametrize("n_threads", [1, 2])
def test_a_vehicle_over_its_step_budget_fails_alone(n_threads):
    model = fwsens.load_model("bicycle_nonlinear")
    P, speeds, budget = _budget_failing_one(model, DWELL, 5.0, 7, bad=3)
    out = np.zeros((7, 301, model.n_y))
    with pytest.raises(BatchSolverError, match=rf"^cvodes: row 3 of params failed \(1 of 7 rows of this batch "
                                               rf"failed: 3; the others are solved\): CVODES: max_steps = {budget} "):
        fwsens.simulate_batch(model, P, speeds, DWELL, 5.0, method="cvodes", n_threads=n_threads, out=out,
                              max_steps=budget)
    assert np.isnan(out[3]).all()
    good = [0, 1, 2, 4, 5, 6]
    ref = singles(model, P[good], speeds[good], DWELL, 5.0, "cvodes", max_steps=budget)
    for k, i in enumerate(good):
        assert np.array_equal(out[i], ref[k].coupled), f"row {i}"
    with pytest.raises(fwsens.SolverError, match=f"max_steps = {budget} "):
        fwsens.simulate(model, P[3], speed_kmh=speeds[3], steer=DWELL, t=5.0, method="cvodes", max_steps=budget)


@pytest.mark.parametrize("method", ["cvodes", "cvodes-sens"])
def test_blown_up_vehicles_fail_alone_and_are_all_listed(method):
    # m = 1e-300 makes the RHS overflow at t = 0 (CV_FIRST_RHSFUNC_ERR); rows 2 and 5 of 8
    model = fwsens.load_model("bicycle_nonlinear")
    P, speeds = vehicles(model, 8)
    P[[2, 5], 0] = 1e-300
    outs, messages = [], []
    for n_threads in (1, 2):
        out = np.zeros((8, 301, model.n_y))
        with pytest.raises(BatchSolverError) as info:
            fwsens.simulate_batch(model, P, speeds, STEP, 3.0, method=method, n_threads=n_threads, out=out)
        assert list(info.value.rows) == [2, 5]
        outs.append(out)
        messages.append(str(info.value))
    assert messages[0] == messages[1]  # the first failed row's message, whichever thread met it first
    assert messages[0].startswith(f"{method}: row 2 of params failed (2 of 8 rows of this batch failed: 2, 5; "
                                  "the others are solved): CVODES CVode failed at t=0 with CV_FIRST_")
    assert "(the model returned non-finite values at t=0)" in messages[0]
    assert np.array_equal(outs[0], outs[1], equal_nan=True)
    good = [0, 1, 3, 4, 6, 7]
    ref = singles(model, P[good], speeds[good], STEP, 3.0, method)
    for k, i in enumerate(good):
        assert np.array_equal(outs[0][i], ref[k].coupled), f"row {i}"


def test_failed_row_is_named_in_the_whole_batch_with_reduce():
    model = fwsens.load_model("bicycle_nonlinear")
    P, speeds = vehicles(model, 9)
    P[7, 0] = 1e-300
    seen = []
    with pytest.raises(BatchSolverError, match=r"^cvodes: row 7 of params failed \(1 of 3 rows of this batch") as info:
        fwsens.simulate_batch(model, P, speeds, STEP, 3.0, method="cvodes", chunk_size=3, n_threads=2,
                              reduce=lambda ch: seen.append(ch.states[:, -1, 1].copy()))
    assert list(info.value.rows) == [7]
    assert len(seen) == 2  # the chunks before the failed one were reduced


def test_every_row_failing_says_so():
    model = fwsens.load_model("bicycle_nonlinear")
    P, speeds = vehicles(model, 3)
    with pytest.raises(BatchSolverError, match=r"\(3 of 3 rows of this batch failed: 0, 1, 2; none solved\): "
                                               r"CVODES: max_steps = 5 ") as info:
        fwsens.simulate_batch(model, P, speeds, STEP, 3.0, method="cvodes", max_steps=5)
    assert list(info.value.rows) == [0, 1, 2]


def test_many_failed_rows_are_listed_up_to_a_limit_and_all_kept():
    model = fwsens.load_model("bicycle_fws")
    P, speeds = vehicles(model, 14)
    with pytest.raises(BatchSolverError, match=r"failed: 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, \.\.\.; none solved") as info:
        fwsens.simulate_batch(model, P, speeds, STEP, 3.0, method="cvodes", max_steps=5)
    assert list(info.value.rows) == list(range(14))


def test_batch_solver_error_pickles_with_its_rows():
    # Dask sends a worker's exception to the client pickled
    err = pickle.loads(pickle.dumps(BatchSolverError("cvodes: row 3 of params failed", rows=np.array([3, 7]))))
    assert isinstance(err, BatchSolverError) and isinstance(err, fwsens.SolverError)
    assert str(err) == "cvodes: row 3 of params failed" and list(err.rows) == [3, 7]


def test_solve_batch_per_vehicle_y0_and_threads_beyond_the_vehicles(model):
    p = problem(model)
    P, speeds = vehicles(model, 3)
    c = speeds[:, None] / 3.6
    y0 = np.zeros((3, model.n_y))
    y0[:, : model.n_z] = [[0.01, 0.1], [0.0, -0.2], [-0.02, 0.0]]
    s = cvodes.solver(p)
    Y, status, message, counters = s.solve_batch(P, c, y0, n_threads=64)
    assert status.tolist() == [0, 0, 0] and message == "" and counters.shape == (3, len(C.BATCH_COUNTERS))
    for i in range(3):
        assert np.array_equal(Y[i], s.solve(P[i], c[i], y0[i])[0])


def test_solve_batch_empty_and_single_output_time(model, nominal):
    s = C.Solver(model.capsule(), [0.0], [[0.07]], [0.5], rtol=1e-9, atol=1e-11)
    Y, status, message, counters = s.solve_batch(np.empty((0, 6)), np.empty((0, 1)), np.zeros(model.n_y))
    assert Y.shape == (0, 1, model.n_y) and status.shape == (0,) and message == ""
    y0 = np.arange(model.n_y, dtype=float)
    Y, status, _, counters = s.solve_batch(np.tile(nominal, (3, 1)), [[20.0]] * 3, y0, n_threads=2)
    assert np.array_equal(Y, np.broadcast_to(y0, (3, 1, model.n_y))) and not status.any() and not counters.any()


def test_solve_batch_writes_into_out(model):
    p = problem(model)
    P, speeds = vehicles(model, 4)
    out = np.full((4, 301, model.n_y), np.nan)
    Y, *_ = cvodes.solver(p).solve_batch(P, speeds[:, None] / 3.6, p.y0, out=out, n_threads=2)
    assert Y is out and np.isfinite(out).all()


@pytest.mark.parametrize("kwargs, match", [
    ({"b": np.ones(6)}, r"^b: expected shape \(N, 6\), got \(6,\)$"),
    ({"c": np.ones((3, 1))}, r"^c: expected shape \(4, 1\) \(one row per row of b\), got \(3, 1\)$"),
    ({"y0": np.zeros(13)}, r"^y0: expected shape \(14,\) or \(4, 14\), got \(13,\)$"),
    ({"b": np.full((4, 6), np.nan)}, "^b: must be finite$"),
    ({"y0": np.full((4, 14), np.inf)}, "^y0: must be finite$"),
    ({"n_threads": 0}, "^n_threads: must be >= 1, got 0$"),
    ({"out": np.empty((4, 301, 13))}, r"^out: expected a writeable C-contiguous float64 array of shape "
                                      r"\(4, 301, 14\), got float64 array of shape \(4, 301, 13\)$"),
    ({"out": np.empty((301, 4, 14)).transpose(1, 0, 2)}, r", not C-contiguous$"),
])
def test_solve_batch_checks_its_arguments(model, kwargs, match):
    p = problem(model)
    P, speeds = vehicles(model, 4)
    args = {"b": P, "c": speeds[:, None] / 3.6, "y0": p.y0} | kwargs
    with pytest.raises(ValueError, match=match):
        cvodes.solver(p).solve_batch(**args)
