"""``dop853``: the explicit Runge-Kutta method of order 8 of Dormand and Prince, in C, for non-stiff runs.

The coupled system (states and sensitivities, all inside the error test) is integrated by DOP853
(Hairer, Norsett & Wanner, *Solving Ordinary Differential Equations I*, 2nd ed., 1993, section II.10:
12 stages, error estimators of orders 5 and 3, dense output of order 7 for the output times inside a
step) written in C against the generated kernels (``fwsens/include/fwsens_dop853.h``); it needs no
library, so it is built wherever fwsens is. Its batch path integrates the vehicles of a batch on
OpenMP threads, the GIL released, a status per vehicle.

Where it pays: a sweep of non-stiff vehicles at tight tolerances. On ``bicycle_nonlinear`` (0-3 s, all 24
sensitivities, at most 1.4e-8 delivered: rtol 3e-8) it takes about 580 right-hand sides a vehicle (410-870,
28-60 steps) where CVODES's Adams takes about 1,100 plus its corrector's work (``bench/bench_batch_methods.py``).
An explicit method's step is bounded by stability, not accuracy, when the problem is stiff: Hairer's stiffness
test runs on every accepted step, and a run that uses up its budget where it fired says so (use ``cvodes``
with ``nonlinear="newton"`` or ``lsoda`` there). ``method="auto"`` does not choose it: CVODES's Adams method
is the study's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fwsens._validation import Interval
from fwsens.errors import SolverError
from fwsens.solvers import _rk
from fwsens.solvers._batch import batch_result
from fwsens.solvers.base import Backend, IntegratorOptions, Problem, Solution, option

NAME = "dop853"


@dataclass(frozen=True)
class Dop853Options(IntegratorOptions):
    """Options of ``dop853``.

    ``local_safety`` defaults to 0.01, not 0.1: DOP853's delivered error runs further above its local test
    than Adams's does. On the study's vehicle at 20 km/h (targets rtol 1e-8, atol 1e-10; tests/solvers/
    test_backends.py's metric, the error over ``atol + rtol |y|`` at every output) it is 19.8 x the target at
    0.1, 5.4 x at 0.03 and 0.48 x at 0.01, for 530, 590 and 650 right-hand sides.
    """

    local_safety: float = option(0.01, Interval(0, 1, upper_open=False),
                                 "local error test = rtol/atol x local_safety")
    h_max: float = option(0.0, Interval(0, math.inf, lower_open=False, unit="s"), "largest step; 0: no limit")
    first_step: float = option(0.0, Interval(0, math.inf, lower_open=False, unit="s"),
                               "first step of the run and after each input breakpoint; 0: estimated")


def solver(problem: Problem) -> _rk.Solver:
    """A DOP853 solver for ``problem``'s model, input, output times and tolerances, reusable across vehicles."""
    opts = problem.options_as(Dop853Options)
    return _rk.Solver(problem.model.capsule(), problem.input_times, problem.input_values, problem.t,
                      rtol=problem.local_rtol, atol=problem.local_atol, max_steps=problem.step_budget,
                      breakpoints=problem.breakpoints, h_max=opts.h_max, first_step=opts.first_step)


def solve(problem: Problem) -> Solution:
    """``dop853``: the coupled system as one ODE."""
    try:
        y, stats = solver(problem).solve(problem.b, problem.c, problem.y0)
    except _rk.RKError as exc:
        raise SolverError(str(exc)) from exc
    # (every value of y is finite: the C loop checks each output as it writes it)
    stats.update(method=NAME, local_rtol=problem.local_rtol, local_atol=problem.local_atol,
                 max_steps=problem.step_budget)
    return Solution(y, stats)


def run_batch(problem: Problem, b: np.ndarray, c: np.ndarray, *, out: np.ndarray | None = None,
              n_threads: int = 1, first_row: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The vehicles in the rows of ``b`` (n, n_b) and ``c`` (n, n_c), everything else as in ``problem``,
    integrated in C on ``n_threads`` OpenMP threads: ``(y (n, n_t, n_y), counters)``, ``counters``
    mapping each name of ``_rk.BATCH_COUNTERS`` to an int64 array (n,). Every row is, to the last bit,
    what :func:`solve` gives for that vehicle, whatever the thread count.

    A vehicle that fails stops no other: afterwards one :class:`fwsens.errors.BatchSolverError` names
    the first failed row (``first_row + i``), how many failed and why; ``out`` (when given) holds every
    other row's solution, the failed rows NaN.
    """
    y, status, message, counts = solver(problem).solve_batch(b, c, problem.y0, out=out, n_threads=n_threads)
    return batch_result(NAME, y, status, message, counts, _rk.BATCH_COUNTERS, first_row)


def batch(problem: Problem, b: np.ndarray, c: np.ndarray, out: np.ndarray | None = None,
          n_threads: int = 1, first_row: int = 0) -> np.ndarray:
    """``dop853``'s batch path: :func:`run_batch`, the solutions only."""
    return run_batch(problem, b, c, out=out, n_threads=n_threads, first_row=first_row)[0]


DOP853: Backend = Backend(NAME, solve, Dop853Options, integrates=True, batch=batch)
