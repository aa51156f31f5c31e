"""``cvodes`` and ``cvodes-sens``: SUNDIALS CVODES, Adams-Moulton, variable step and order (1-12).

``cvodes`` integrates the plain coupled system (states and sensitivities are
ordinary states, all inside the error test). ``cvodes-sens`` integrates the
states and hands the sensitivities to CVODES's forward sensitivity module
(simultaneous corrector, sensitivities in the error test). Both drive the
generated C kernels through the capsule; no Python runs inside a step.
Their options are :class:`CvodesOptions`. Both have a batch path (:func:`batch`,
:func:`batch_sens`): the vehicles of a batch are integrated in C on OpenMP
threads, one CVODES memory per thread, a status per vehicle.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fwsens._validation import Choice, Integer, Interval
from fwsens.errors import SolverError
from fwsens.solvers._batch import batch_result
from fwsens.solvers.base import Backend, IntegratorOptions, Problem, Solution, option

if TYPE_CHECKING:
    from fwsens.solvers._cvodes import Solver

_IMPORT_ERROR = ""
try:
    from fwsens.solvers import _cvodes
except ImportError as exc:  # built only where SUNDIALS headers were found
    _cvodes = None  # type: ignore[assignment]
    _IMPORT_ERROR = str(exc)

#: How to get the cvodes backends (the one line every "not built" message ends with).
FIX = ("install SUNDIALS 6 (Debian/Ubuntu: apt-get install libsundials-dev; elsewhere set SUNDIALS_DIR "
       "to its prefix), then reinstall fwsens (in a checkout: make setup)")
_noticed = False

NONLINEAR = ("fixedpoint", "newton")


@dataclass(frozen=True)
class CvodesOptions(IntegratorOptions):
    """Options of ``cvodes`` and ``cvodes-sens``."""

    nonlinear: str = option("fixedpoint", Choice(NONLINEAR),
                            "fixedpoint (the classic Adams functional iteration) or newton (dense generated Jacobian)")
    max_order: int = option(12, Integer(1, 12), "highest Adams-Moulton order")
    h_max: float = option(0.0, Interval(0, math.inf, lower_open=False, unit="s"), "largest step; 0: no limit")


def available() -> bool:
    """True if the SUNDIALS CVODES wrapper ``fwsens.solvers._cvodes`` is built and loads."""
    return _cvodes is not None


def version() -> str | None:
    """The SUNDIALS version the wrapper was built against, or None when it is not built."""
    return None if _cvodes is None else str(_cvodes.SUNDIALS_VERSION)


def unavailable_reason() -> str:
    """Why the cvodes backends cannot run ("" when they can)."""
    if _cvodes is not None:
        return ""
    import importlib.util

    try:
        compiled = importlib.util.find_spec("fwsens.solvers._cvodes") is not None
    except (ImportError, ValueError):
        compiled = False
    if not compiled or not _IMPORT_ERROR:  # never compiled (or hidden, as the tests do)
        return "the SUNDIALS CVODES wrapper was not built: no SUNDIALS 6 headers were found when fwsens was installed"
    return f"the SUNDIALS CVODES wrapper was built but does not load: {_IMPORT_ERROR}"


def notice(using: str) -> None:
    """Say once per process, in one line on stderr, that CVODES is missing, what is used instead and the fix."""
    global _noticed
    if _noticed:
        return
    _noticed = True
    print(f"fwsens: note: cvodes is not available: {unavailable_reason()}; using {using}; to get cvodes: {FIX}",
          file=sys.stderr)


def _solve(problem: Problem, mode: str, name: str) -> Solution:
    if _cvodes is None:
        raise SolverError(f"method {name!r} is not available: {unavailable_reason()}; {FIX}; or use "
                          "method='auto' (exact for linear models, lsoda otherwise)")
    opts = _options(problem, mode)
    try:
        y, stats = _solver(problem, mode, opts).solve(problem.b, problem.c, problem.y0)
    except _cvodes.CVodeError as exc:
        raise SolverError(str(exc)) from exc
    # (every value of y is finite: the wrapper checks each output as it writes it, naming time and component)
    stats.update(method=name, nonlinear=opts.nonlinear, sundials=_cvodes.SUNDIALS_VERSION,
                 local_rtol=problem.local_rtol, local_atol=problem.local_atol, max_steps=problem.step_budget)
    return Solution(y, stats)


def _options(problem: Problem, mode: str) -> CvodesOptions:
    opts = problem.options_as(CvodesOptions)
    if mode != "sens" and opts.nonlinear == "newton":
        problem.model.require_kernels(("jac",), "method 'cvodes' with "
                                      "nonlinear='newton' (its dense coupled Jacobian; cvodes-sens's Newton needs only "
                                      "df/dz)")
    if mode == "sens" and opts.nonlinear == "newton" and _replaces_f_z(problem):
        raise ValueError(
            f"method 'cvodes-sens' with nonlinear='newton' takes df/dz as the sensitivity Jacobian, but kernel "
            f"variant {problem.model.variant!r} replaces it; accepted: method 'cvodes', or nonlinear='fixedpoint'"
        )
    return opts


def _solver(problem: Problem, mode: str, opts: CvodesOptions) -> Solver:
    """A ``_cvodes.Solver`` for ``problem``'s model, input, output times and options."""
    return _cvodes.Solver(problem.model.capsule(), problem.input_times, problem.input_values, problem.t,
                          rtol=problem.local_rtol, atol=problem.local_atol, mode=mode, nonlinear=opts.nonlinear,
                          max_steps=problem.step_budget, max_order=opts.max_order, breakpoints=problem.breakpoints,
                          h_max=opts.h_max)


def solver(problem: Problem, mode: str = "coupled") -> Solver:
    """A CVODES solver for ``problem``, reusable across vehicles: ``solver(p).solve(b, c, y0, out=None)``.

    It holds one CVODES memory for the problem's model, input, output times, tolerances and options;
    each ``solve`` integrates one vehicle (``CVodeReInit`` after the first), with the same results, to
    the last bit, as :func:`solve` on a problem with that ``b``, ``c`` and ``y0``. Raises SolverError
    when CVODES is not built; ``solve`` raises ``_cvodes.CVodeError`` when CVODES fails. (No example
    here: the doctests run where CVODES is not built too; tests/solvers/test_cvodes_reuse.py has them.)
    """
    if _cvodes is None:
        raise SolverError(f"cvodes is not available: {unavailable_reason()}; {FIX}")
    if mode not in _cvodes.MODES:
        raise ValueError(f"mode = {mode!r} is unknown; accepted {', '.join(map(repr, _cvodes.MODES))}")
    return _solver(problem, mode, _options(problem, mode))


def _replaces_f_z(problem: Problem) -> bool:
    """True if the sensitivity equations use another matrix than df/dz (a printed-equation replay)."""
    return "f_z" in problem.model.replaces


def solve(problem: Problem) -> Solution:
    """``cvodes``: the coupled system as one ODE."""
    return _solve(problem, "coupled", "cvodes")


def solve_sens(problem: Problem) -> Solution:
    """``cvodes-sens``: the states, with CVODES's forward sensitivity module."""
    return _solve(problem, "sens", "cvodes-sens")


def run_batch(problem: Problem, b: np.ndarray, c: np.ndarray, *, mode: str = "coupled",
              out: np.ndarray | None = None, n_threads: int = 1,
              first_row: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The vehicles in the rows of ``b`` (n, n_b) and ``c`` (n, n_c), everything else as in ``problem``,
    integrated in C (:meth:`fwsens.solvers._cvodes.Solver.solve_batch`): solutions and counters.

    One OpenMP parallel region over the vehicles (``n_threads``, at most the vehicles and the
    processors; dynamic schedule), one CVODES memory per thread reused with ``CVodeReInit``, the GIL
    released throughout: every row is, to the last bit, what :func:`solve` gives for that vehicle,
    whatever the thread count. Returns ``(y (n, n_t, n_y), counters)``; ``counters`` maps each name
    of ``_cvodes.BATCH_COUNTERS`` (``steps``, ``rhs_evals``, ...) to an int64 array (n,).

    A vehicle that fails (a CVODES failure, the step budget used up, a non-finite solution) stops
    no other: after the loop one :class:`fwsens.errors.BatchSolverError` names the first failed row
    (``first_row + i``), how many failed and CVODES's message for that row; its ``rows`` are every
    failed row (``first_row + i``), and ``out`` (when given) holds every other row's solution, the
    failed rows set to NaN.
    """
    name = "cvodes-sens" if mode == "sens" else "cvodes"
    if _cvodes is None:
        raise SolverError(f"method {name!r} is not available: {unavailable_reason()}; {FIX}")
    opts = _options(problem, mode)
    y, status, message, counts = _solver(problem, mode, opts).solve_batch(b, c, problem.y0, out=out,
                                                                          n_threads=n_threads)
    return batch_result(name, y, status, message, counts, _cvodes.BATCH_COUNTERS, first_row)


def batch(problem: Problem, b: np.ndarray, c: np.ndarray, out: np.ndarray | None = None,
          n_threads: int = 1, first_row: int = 0) -> np.ndarray:
    """``cvodes``'s batch path: :func:`run_batch` of the coupled system, the solutions only."""
    return run_batch(problem, b, c, mode="coupled", out=out, n_threads=n_threads, first_row=first_row)[0]


def batch_sens(problem: Problem, b: np.ndarray, c: np.ndarray, out: np.ndarray | None = None,
               n_threads: int = 1, first_row: int = 0) -> np.ndarray:
    """``cvodes-sens``'s batch path: :func:`run_batch` with the forward sensitivity module."""
    return run_batch(problem, b, c, mode="sens", out=out, n_threads=n_threads, first_row=first_row)[0]


CVODES: Backend = Backend("cvodes", solve, CvodesOptions, integrates=True, batch=batch, auto_for="nonlinear",
                          unavailable=unavailable_reason, on_fallback=notice)
CVODES_SENS: Backend = Backend("cvodes-sens", solve_sens, CvodesOptions, integrates=True, batch=batch_sens,
                               unavailable=unavailable_reason)
