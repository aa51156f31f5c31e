"""``vode-adams``: scipy's ``ode("vode", method="adams")`` on the compiled coupled RHS.

VODE's variable-step, variable-order Adams-Moulton method (orders 1-12), the
closest scipy relative of the study's Adams predictor-corrector; restarted at
input breakpoints.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fwsens import _core
from fwsens._validation import Integer
from fwsens.errors import SolverError
from fwsens.solvers.base import (
    Backend,
    IntegratorOptions,
    Problem,
    Solution,
    budget_exhausted,
    check_finite,
    option,
    segments,
)

if TYPE_CHECKING:
    from scipy.integrate import ode

#: Steps VODE may take in one call (its MXSTEP, fixed when it starts): the step budget of the run is
#: checked after every call, so a run stops at most this many steps past it. A call stopped here is
#: continued where it stopped (the same steps as one long call).
CALL_STEPS = 500
_NST = 10  # VODE's IWORK(11): steps taken since the start (scipy's iwork array)

_VODE_MESSAGES = {
    -1: "excess work done",
    -2: "excess accuracy requested (tolerances too small)",
    -3: "illegal input",
    -4: "repeated error test failures",
    -5: "repeated convergence failures",
    -6: "error weight became zero (a component vanished with atol = 0)",
}


@dataclass(frozen=True)
class VodeOptions(IntegratorOptions):
    """Options of ``vode-adams``."""

    max_order: int = option(12, Integer(1, 12), "highest Adams-Moulton order")


def _integrate(r: ode, tk: float, used: int, budget: int, t_end: float) -> tuple[np.ndarray, int]:
    """``r`` integrated to ``tk``; returns the state and the steps of this segment so far.

    Raises SolverError when the run's steps (``used`` before this segment and this segment's) exceed
    ``budget``, or VODE fails.
    """
    while True:
        y = r.integrate(tk)
        steps = int(r._integrator.iwork[_NST])
        if used + steps > budget:
            raise budget_exhausted("vode-adams", budget, r.t, t_end)
        if r.successful():
            return y, steps
        code = r.get_return_code()
        if code != -1:
            raise SolverError(f"vode-adams failed at t = {r.t:g}: {_VODE_MESSAGES.get(code, code)}")
        # -1: the per-call limit CALL_STEPS, within the budget: continue (VODE: set ISTATE = 2 and call again)
        r._integrator.call_args[3] = 2
        r._integrator.success = 1


def solve(problem: Problem) -> Solution:
    """``vode-adams`` on the compiled coupled RHS, restarted at input breakpoints."""
    # imported here, not with the module: the backend table imports every backend, and scipy.integrate
    # costs ~0.5 s of CPU that only a run with this backend needs
    from scipy.integrate import ode

    sys = _core.CompiledSystem(problem.model.capsule(), problem.b, problem.c,
                               problem.input_times, problem.input_values)
    opts = problem.options_as(VodeOptions)
    budget = problem.step_budget
    t = problem.t
    t_end = float(t[-1])
    y = np.empty((len(t), problem.model.n_y))
    y[0] = problem.y0
    row = 1
    used = 0  # steps of the finished segments
    state = problem.y0.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # failures are reported through the return code (_integrate)
        for a, b, t_out in segments(t, problem.breakpoints):
            sys.set_segment(a, b)  # VODE steps past b (no tcrit): it must see the input of this segment
            r = ode(sys.rhs).set_integrator(
                "vode", method="adams", rtol=problem.local_rtol, atol=problem.local_atol,
                nsteps=min(CALL_STEPS, budget), order=opts.max_order,
            )
            r.set_initial_value(state, a)
            steps = 0
            for tk in t_out:
                y[row], steps = _integrate(r, tk, used, budget, t_end)
                row += 1
            if not len(t_out) or t_out[-1] != b:
                # the next segment starts from the state at the breakpoint, not at the last output
                state, steps = _integrate(r, b, used, budget, t_end)
            else:
                state = y[row - 1]
            used += steps
            state = np.array(state, copy=True)
    return Solution(check_finite(y, "vode-adams"), {"method": "vode-adams", "steps": used, "rhs_evals": sys.n_rhs,
                                                    "max_steps": budget})


VODE_ADAMS: Backend = Backend("vode-adams", solve, VodeOptions, integrates=True)
