"""``cvodes`` and ``cvodes-sens``: SUNDIALS CVODES, Adams-Moulton, variable step and order (1-12).

``cvodes`` integrates the plain coupled system (states and sensitivities are
ordinary states, all inside the error test). ``cvodes-sens`` integrates the
states and hands the sensitivities to CVODES's forward sensitivity module
(simultaneous corrector, sensitivities in the error test). Both drive the
generated C kernels through the capsule; no Python runs inside a step.

Options: ``nonlinear`` ("fixedpoint", the classic Adams functional iteration,
or "newton" with the dense generated Jacobian), ``max_steps``, ``max_order``,
``h_max``.
"""

from __future__ import annotations

import numpy as np

from fwsens.errors import SolverError
from fwsens.solvers.base import Problem, Solution, check_finite

try:
    from fwsens.solvers import _cvodes
except ImportError as exc:  # built only where SUNDIALS headers were found
    _cvodes = None
    _IMPORT_ERROR = str(exc)

NONLINEAR = ("fixedpoint", "newton")


def available() -> bool:
    return _cvodes is not None


def _solve(problem: Problem, mode: str, name: str) -> Solution:
    if _cvodes is None:
        raise SolverError(
            f"method {name!r} is not built in this installation ({_IMPORT_ERROR}); install SUNDIALS "
            "(Debian: apt-get install libsundials-dev) and reinstall fwsens"
        )
    opts = problem.options
    nonlinear = opts.get("nonlinear", "fixedpoint")
    if nonlinear not in NONLINEAR:
        raise ValueError(f"nonlinear = {nonlinear!r}: accepted {NONLINEAR}")
    if mode == "sens" and nonlinear == "newton" and _replaces_f_z(problem):
        raise ValueError(
            f"method 'cvodes-sens' with nonlinear='newton' takes df/dz as the sensitivity Jacobian, but kernel "
            f"variant {problem.model.variant!r} replaces it; accepted: method 'cvodes', or nonlinear='fixedpoint'"
        )
    try:
        y, stats = _cvodes.solve(
            problem.model.capsule(), problem.b, problem.c, problem.input_times, problem.input_values,
            problem.t, problem.y0, rtol=problem.local_rtol, atol=problem.local_atol, mode=mode, nonlinear=nonlinear,
            max_steps=int(opts.get("max_steps", 100000)), max_order=int(opts.get("max_order", 12)),
            breakpoints=problem.breakpoints, h_max=float(opts.get("h_max", 0.0)),
        )
    except _cvodes.CVodeError as exc:
        raise SolverError(str(exc)) from exc
    stats = dict(stats, method=name, nonlinear=nonlinear, sundials=_cvodes.SUNDIALS_VERSION,
                 local_rtol=problem.local_rtol, local_atol=problem.local_atol)
    return Solution(check_finite(y, name), stats)


def _replaces_f_z(problem: Problem) -> bool:
    """True if the sensitivity equations use another matrix than df/dz (a printed-equation replay)."""
    return "f_z" in problem.model.replaces


def solve(problem: Problem) -> Solution:
    return _solve(problem, "coupled", "cvodes")


def solve_sens(problem: Problem) -> Solution:
    return _solve(problem, "sens", "cvodes-sens")
