"""``lsoda``: scipy's LSODA (the ``solve_ivp(method="LSODA")`` solver) on the compiled coupled RHS.

LSODA switches between Adams (non-stiff) and BDF (stiff); the RHS and its
Jacobian are the generated C kernels with the input evaluated in C, one Python
call per evaluation. The span is split at input breakpoints. The solver is
stepped here as ``solve_ivp`` steps it (same steps, same dense output at the
output times), so that the step budget ``max_steps`` holds over the whole run:
``solve_ivp`` has no step limit, and a span of 1e-300 s or a state of 1e300
made it loop forever without advancing.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np

from fwsens import _core
from fwsens.errors import SolverError
from fwsens.solvers.base import (
    Backend,
    IntegratorOptions,
    Problem,
    Solution,
    budget_exhausted,
    check_finite,
    segments,
)

if TYPE_CHECKING:
    from scipy.integrate import LSODA as _LSODA

#: Steps in a row that leave t where it was before lsoda is given up (its step size underflows; each
#: such step is cheap, and without this the budget would be spent on nothing).
STALL_STEPS = 1000


def _failure(solver: _LSODA, message: str | None) -> str:
    """LSODA's own words for a failed step (its istate message), else scipy's."""
    integrator = getattr(getattr(solver, "_lsoda_solver", None), "_integrator", None)
    istate = getattr(integrator, "istate", None)
    return str(getattr(integrator, "messages", {}).get(istate, message or "failed"))


def solve(problem: Problem) -> Solution:
    """``lsoda`` on the compiled coupled RHS and Jacobian, restarted at input breakpoints."""
    # imported here, not with the module: the backend table imports every backend, and scipy.integrate
    # costs ~0.5 s of CPU that only a run with this backend needs
    from scipy.integrate import LSODA as _LSODA

    sys = _core.CompiledSystem(problem.model.capsule(), problem.b, problem.c,
                               problem.input_times, problem.input_values)
    # its stiff (BDF) steps use the coupled Jacobian; a model built without it (second_order=False) lets LSODA
    # difference the right-hand side instead
    jac = sys.jac if "jac" in problem.model.kernel_functions else None
    t = problem.t
    budget = problem.step_budget
    y = np.empty((len(t), problem.model.n_y))
    y[0] = problem.y0
    state = problem.y0.copy()
    row = 1
    steps = nfev = njev = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a failure is reported through the solver's status below
        for a, b, t_out in segments(t, problem.breakpoints):
            # always evaluate at the segment end: the next segment starts from the state there
            t_eval = t_out if len(t_out) and t_out[-1] == b else np.append(t_out, b)
            sys.set_segment(a, b)
            solver = _LSODA(sys.rhs, a, state, b, rtol=problem.local_rtol, atol=problem.local_atol, jac=jac)
            done, values, stalled = 0, [], 0
            while solver.status == "running":
                if steps >= budget:
                    raise budget_exhausted("lsoda", budget, solver.t, float(t[-1]))
                before = solver.t
                message = solver.step()
                steps += 1
                if solver.status == "failed":
                    raise SolverError(f"lsoda failed at t = {solver.t:g}: {_failure(solver, message)}")
                stalled = stalled + 1 if solver.t == before else 0
                if stalled >= STALL_STEPS:
                    raise SolverError(f"lsoda made no progress at t = {solver.t:g} in {STALL_STEPS} steps (its step "
                                      "size underflows: a time span or a state beyond its range, or a vehicle "
                                      "whose dynamics overflow)")
                upto = int(np.searchsorted(t_eval, solver.t, side="right"))
                if upto > done:  # outputs passed by this step, from its dense output (as solve_ivp does)
                    values.append(solver.dense_output()(t_eval[done:upto]))
                    done = upto
            nfev += solver.nfev
            njev += solver.njev
            sol_y = np.hstack(values)
            if len(t_out):
                y[row:row + len(t_out)] = sol_y.T[: len(t_out)]
                row += len(t_out)
            state = sol_y[:, -1].copy()
    return Solution(check_finite(y, "lsoda"), {"method": "lsoda", "steps": steps, "rhs_evals": nfev,
                                               "jac_evals": njev, "max_steps": budget})


LSODA: Backend = Backend("lsoda", solve, IntegratorOptions, integrates=True, auto_for="nonlinear-fallback")
