"""``lsoda``: scipy's ``solve_ivp(method="LSODA")`` on the compiled coupled RHS.

LSODA switches between Adams (non-stiff) and BDF (stiff); the RHS and its
Jacobian are the generated C kernels with the input evaluated in C, one Python
call per evaluation. The span is split at input breakpoints.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from fwsens import _core
from fwsens.errors import SolverError
from fwsens.solvers.base import Backend, IntegratorOptions, Problem, Solution, check_finite, segments


def solve(problem: Problem) -> Solution:
    """``lsoda`` on the compiled coupled RHS and Jacobian, restarted at input breakpoints."""
    sys = _core.CompiledSystem(problem.model.capsule(), problem.b, problem.c,
                               problem.input_times, problem.input_values)
    t = problem.t
    y = np.empty((len(t), problem.model.n_y))
    y[0] = problem.y0
    state = problem.y0.copy()
    row = 1
    nfev = njev = 0
    for a, b, t_out in segments(t, problem.breakpoints):
        # always evaluate at the segment end: the next segment starts from the state there
        t_eval = t_out if len(t_out) and t_out[-1] == b else np.append(t_out, b)
        sys.set_segment(a, b)
        sol = solve_ivp(sys.rhs, (a, b), state, method="LSODA", t_eval=t_eval,
                        rtol=problem.local_rtol, atol=problem.local_atol, jac=sys.jac, dense_output=False)
        if not sol.success:
            raise SolverError(f"lsoda failed at t = {sol.t[-1] if len(sol.t) else a:g}: {sol.message}")
        nfev += sol.nfev
        njev += sol.njev
        if len(t_out):
            y[row:row + len(t_out)] = sol.y.T[: len(t_out)]
            row += len(t_out)
        state = sol.y[:, -1].copy()
    return Solution(check_finite(y, "lsoda"), {"method": "lsoda", "rhs_evals": nfev, "jac_evals": njev})


LSODA: Backend = Backend("lsoda", solve, IntegratorOptions, integrates=True)
