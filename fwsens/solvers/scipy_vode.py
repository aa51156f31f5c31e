"""``vode-adams``: scipy's ``ode("vode", method="adams")`` on the compiled coupled RHS.

VODE's variable-step, variable-order Adams-Moulton method (orders 1-12), the
closest scipy relative of the study's Adams predictor-corrector; restarted at
input breakpoints.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.integrate import ode

from fwsens import _core
from fwsens._validation import Integer
from fwsens.errors import SolverError
from fwsens.solvers.base import Backend, IntegratorOptions, Problem, Solution, check_finite, option, segments

_VODE_MESSAGES = {
    -1: "excess work done (raise max_steps)",
    -2: "excess accuracy requested (tolerances too small)",
    -3: "illegal input",
    -4: "repeated error test failures",
    -5: "repeated convergence failures",
    -6: "error weight became zero (a component vanished with atol = 0)",
}


@dataclass(frozen=True)
class VodeOptions(IntegratorOptions):
    """Options of ``vode-adams``."""

    max_steps: int = option(100000, Integer(1), "steps allowed between two output times (VODE nsteps)")
    max_order: int = option(12, Integer(1, 12), "highest Adams-Moulton order")


def solve(problem: Problem) -> Solution:
    """``vode-adams`` on the compiled coupled RHS, restarted at input breakpoints."""
    sys = _core.CompiledSystem(problem.model.capsule(), problem.b, problem.c,
                               problem.input_times, problem.input_values)
    opts = problem.options_as(VodeOptions)
    t = problem.t
    y = np.empty((len(t), problem.model.n_y))
    y[0] = problem.y0
    row = 1
    state = problem.y0.copy()
    for a, b, t_out in segments(t, problem.breakpoints):
        sys.set_segment(a, b)  # VODE steps past b (no tcrit): it must see the input of this segment
        r = ode(sys.rhs).set_integrator(
            "vode", method="adams", rtol=problem.local_rtol, atol=problem.local_atol,
            nsteps=opts.max_steps, order=opts.max_order,
        )
        r.set_initial_value(state, a)
        for tk in t_out:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # failures are reported through the return code below
                y[row] = r.integrate(tk)
            if not r.successful():
                code = r.get_return_code()
                raise SolverError(f"vode-adams failed at t = {r.t:g}: {_VODE_MESSAGES.get(code, code)}")
            row += 1
        if not len(t_out) or t_out[-1] != b:
            # the next segment starts from the state at the breakpoint, not at the last output
            state = r.integrate(b)
            if not r.successful():
                raise SolverError(f"vode-adams failed at t = {r.t:g}: {_VODE_MESSAGES.get(r.get_return_code())}")
        else:
            state = y[row - 1]
        state = np.array(state, copy=True)
    return Solution(check_finite(y, "vode-adams"), {"method": "vode-adams", "rhs_evals": sys.n_rhs})


VODE_ADAMS: Backend = Backend("vode-adams", solve, VodeOptions, integrates=True)
