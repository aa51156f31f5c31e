"""Backends behind one contract (see :mod:`fwsens.solvers.base`), chosen by name from :data:`METHODS`.

Each backend module declares its :class:`~fwsens.solvers.base.Backend` record(s)
once; this table is built from them.
"""

from __future__ import annotations

from fwsens.solvers import cvodes, exact, fd, scipy_lsoda, scipy_vode
from fwsens.solvers.base import Backend, Options, Problem, Solution

#: name -> backend record, in the order the documentation lists them.
METHODS: dict[str, Backend] = {
    b.name: b
    for b in (cvodes.CVODES, cvodes.CVODES_SENS, scipy_lsoda.LSODA, scipy_vode.VODE_ADAMS, exact.EXACT, fd.FD)
}

#: Backends that integrate (their error is controlled by rtol/atol).
INTEGRATORS: tuple[str, ...] = tuple(name for name, b in METHODS.items() if b.integrates)

__all__ = ["METHODS", "INTEGRATORS", "Backend", "Options", "Problem", "Solution"]
