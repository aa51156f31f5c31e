"""Backends behind one contract (see :mod:`fwsens.solvers.base`), chosen by name from :data:`METHODS`.

Each backend module declares its :class:`~fwsens.solvers.base.Backend` record(s)
once; this table is built from them. ``method="auto"`` (:data:`AUTO`) is not a
backend: :func:`resolve_method` turns it into one that is built.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fwsens.solvers import cvodes, exact, fd, scipy_lsoda, scipy_vode
from fwsens.solvers.base import Backend, Options, Problem, Solution

if TYPE_CHECKING:
    from fwsens.models import Model

#: name -> backend record, in the order the documentation lists them.
METHODS: dict[str, Backend] = {
    b.name: b
    for b in (cvodes.CVODES, cvodes.CVODES_SENS, scipy_lsoda.LSODA, scipy_vode.VODE_ADAMS, exact.EXACT, fd.FD)
}

#: Backends that integrate (their error is controlled by rtol/atol).
INTEGRATORS: tuple[str, ...] = tuple(name for name, b in METHODS.items() if b.integrates)

#: The method name that picks a backend for the model (:func:`resolve_method`).
AUTO = "auto"


def method_choices() -> tuple[str, ...]:
    """What ``simulate``, ``simulate_batch``, ``fwsens run`` and ``fwsens study`` accept as a method: every
    backend in :data:`METHODS` (read now: a backend added to the table is accepted), then :data:`AUTO`."""
    return (*METHODS, AUTO)

#: ``auto`` for a nonlinear model when CVODES is not built.
FALLBACK = scipy_lsoda.LSODA.name


def resolve_method(name: Any, model: Model) -> Any:
    """The backend ``name`` stands for: ``auto`` becomes ``exact`` for a linear model, ``cvodes`` for a
    nonlinear one, or ``lsoda`` when CVODES is not built (said once on stderr, with the fix); any other
    name is returned as it is (validated by the caller).

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.solvers import resolve_method
    >>> m = fwsens.load_model("bicycle_fws")
    >>> resolve_method("auto", m), resolve_method("lsoda", m)
    ('exact', 'lsoda')
    """
    if not (isinstance(name, str) and name == AUTO):
        return name
    if model.linear:
        return exact.EXACT.name
    if cvodes.available():
        return cvodes.CVODES.name
    cvodes.notice(f"{FALLBACK} for nonlinear models (method='auto')")
    return FALLBACK


def status() -> dict[str, str]:
    """Every backend by name: "" if it can run here, else why not (``fwsens info``)."""
    missing = cvodes.unavailable_reason()
    return {name: (missing if b in (cvodes.CVODES, cvodes.CVODES_SENS) else "") for name, b in METHODS.items()}


__all__ = ["METHODS", "INTEGRATORS", "AUTO", "method_choices", "Backend", "Options", "Problem", "Solution",
           "resolve_method", "status"]
