"""Backends behind one contract (see :mod:`fwsens.solvers.base`), chosen by name from METHODS."""

from __future__ import annotations

from collections.abc import Callable

from fwsens.solvers import cvodes, exact, fd, scipy_lsoda, scipy_vode
from fwsens.solvers.base import Problem, Solution

METHODS: dict[str, Callable[[Problem], Solution]] = {
    "cvodes": cvodes.solve,
    "cvodes-sens": cvodes.solve_sens,
    "lsoda": scipy_lsoda.solve,
    "vode-adams": scipy_vode.solve,
    "exact": exact.solve,
    "fd": fd.solve,
}

#: Backends that integrate (their error is controlled by rtol/atol).
INTEGRATORS = ("cvodes", "cvodes-sens", "lsoda", "vode-adams")

__all__ = ["METHODS", "INTEGRATORS", "Problem", "Solution"]
