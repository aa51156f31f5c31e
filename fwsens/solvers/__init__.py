"""Backends behind one contract (see :mod:`fwsens.solvers.base`), chosen by name from :data:`METHODS`.

Each backend module declares its :class:`~fwsens.solvers.base.Backend` record(s)
once; they are registered here, in the order the documentation lists them, into the
table of :mod:`fwsens.solvers._registry`. ``method="auto"`` (:data:`AUTO`) is not a
backend: :func:`resolve_method` turns it into one that is built.
"""

from __future__ import annotations

from fwsens.solvers import cvodes, dop853, exact, fd, scipy_lsoda, scipy_vode
from fwsens.solvers._registry import AUTO, METHODS, method_choices, register, resolve_method, status
from fwsens.solvers.base import Backend, Options, Problem, Solution

register(cvodes.CVODES, cvodes.CVODES_SENS, scipy_lsoda.LSODA, scipy_vode.VODE_ADAMS, dop853.DOP853, exact.EXACT,
         fd.FD)

#: Backends that integrate (their error is controlled by rtol/atol).
INTEGRATORS: tuple[str, ...] = tuple(name for name, b in METHODS.items() if b.integrates)

#: ``auto`` for a nonlinear model when CVODES is not built.
FALLBACK = scipy_lsoda.LSODA.name

__all__ = ["METHODS", "INTEGRATORS", "AUTO", "FALLBACK", "method_choices", "Backend", "Options", "Problem",
           "Solution", "resolve_method", "status"]
