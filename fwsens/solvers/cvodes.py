"""``cvodes`` and ``cvodes-sens``: SUNDIALS CVODES, Adams-Moulton, variable step and order (1-12).

``cvodes`` integrates the plain coupled system (states and sensitivities are
ordinary states, all inside the error test). ``cvodes-sens`` integrates the
states and hands the sensitivities to CVODES's forward sensitivity module
(simultaneous corrector, sensitivities in the error test). Both drive the
generated C kernels through the capsule; no Python runs inside a step.
Their options are :class:`CvodesOptions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fwsens._validation import Choice, Integer, Interval
from fwsens.errors import SolverError
from fwsens.solvers.base import Backend, IntegratorOptions, Problem, Solution, check_finite, option

try:
    from fwsens.solvers import _cvodes
except ImportError as exc:  # built only where SUNDIALS headers were found
    _cvodes = None  # type: ignore[assignment]
    _IMPORT_ERROR = str(exc)

NONLINEAR = ("fixedpoint", "newton")


@dataclass(frozen=True)
class CvodesOptions(IntegratorOptions):
    """Options of ``cvodes`` and ``cvodes-sens``."""

    nonlinear: str = option("fixedpoint", Choice(NONLINEAR),
                            "fixedpoint (the classic Adams functional iteration) or newton (dense generated Jacobian)")
    max_order: int = option(12, Integer(1, 12), "highest Adams-Moulton order")
    h_max: float = option(0.0, Interval(0, math.inf, lower_open=False, unit="s"), "largest step; 0: no limit")


def available() -> bool:
    return _cvodes is not None


def _solve(problem: Problem, mode: str, name: str) -> Solution:
    if _cvodes is None:
        raise SolverError(
            f"method {name!r} is not built in this installation ({_IMPORT_ERROR}); install SUNDIALS "
            "(Debian: apt-get install libsundials-dev) and reinstall fwsens"
        )
    opts = problem.options_as(CvodesOptions)
    if mode == "sens" and opts.nonlinear == "newton" and _replaces_f_z(problem):
        raise ValueError(
            f"method 'cvodes-sens' with nonlinear='newton' takes df/dz as the sensitivity Jacobian, but kernel "
            f"variant {problem.model.variant!r} replaces it; accepted: method 'cvodes', or nonlinear='fixedpoint'"
        )
    try:
        y, stats = _cvodes.solve(
            problem.model.capsule(), problem.b, problem.c, problem.input_times, problem.input_values,
            problem.t, problem.y0, rtol=problem.local_rtol, atol=problem.local_atol, mode=mode,
            nonlinear=opts.nonlinear, max_steps=problem.step_budget, max_order=opts.max_order,
            breakpoints=problem.breakpoints, h_max=opts.h_max,
        )
    except _cvodes.CVodeError as exc:
        raise SolverError(str(exc)) from exc
    stats = dict(stats, method=name, nonlinear=opts.nonlinear, sundials=_cvodes.SUNDIALS_VERSION,
                 local_rtol=problem.local_rtol, local_atol=problem.local_atol, max_steps=problem.step_budget)
    return Solution(check_finite(y, name), stats)


def _replaces_f_z(problem: Problem) -> bool:
    """True if the sensitivity equations use another matrix than df/dz (a printed-equation replay)."""
    return "f_z" in problem.model.replaces


def solve(problem: Problem) -> Solution:
    """``cvodes``: the coupled system as one ODE."""
    return _solve(problem, "coupled", "cvodes")


def solve_sens(problem: Problem) -> Solution:
    """``cvodes-sens``: the states, with CVODES's forward sensitivity module."""
    return _solve(problem, "sens", "cvodes-sens")


CVODES: Backend = Backend("cvodes", solve, CvodesOptions, integrates=True)
CVODES_SENS: Backend = Backend("cvodes-sens", solve_sens, CvodesOptions, integrates=True)
