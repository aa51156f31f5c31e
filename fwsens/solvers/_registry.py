"""The table of backends by name, and what ``method="auto"`` resolves to; it imports no backend.

:mod:`fwsens.solvers` registers every backend record here (in the order the documentation lists them);
a backend that needs the table at run time (``fd`` resolves its base method) imports this module, not the
package that imports it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fwsens.solvers.base import Backend

if TYPE_CHECKING:
    from fwsens.model.core import Model

#: name -> backend record, in the order the documentation lists them.
METHODS: dict[str, Backend] = {}

#: The method name that picks a backend for the model (:func:`resolve_method`).
AUTO = "auto"


def register(*backends: Backend) -> None:
    """Add backend records to :data:`METHODS` (a name registered twice is an error)."""
    for b in backends:
        if b.name in METHODS or b.name == AUTO:
            raise ValueError(f"backend {b.name!r} is registered already")
        METHODS[b.name] = b


def method_choices() -> tuple[str, ...]:
    """What ``simulate``, ``simulate_batch``, ``fwsens run`` and ``fwsens study`` accept as a method: every
    backend in :data:`METHODS` (read now: a backend added to the table is accepted), then :data:`AUTO`."""
    return (*METHODS, AUTO)


def _auto(role: str) -> list[Backend]:
    return [b for b in METHODS.values() if b.auto_for == role]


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
    role = "linear" if model.linear else "nonlinear"
    preferred = _auto(role)
    for b in preferred:
        if not b.unavailable():
            return b.name
    fallback = _auto(f"{role}-fallback")
    if not fallback:
        raise ValueError(f"no backend can solve a {role} model here: "
                         + "; ".join(f"{b.name}: {b.unavailable()}" for b in preferred))
    for b in preferred:
        if b.on_fallback is not None:
            b.on_fallback(f"{fallback[0].name} for {role} models (method='auto')")
    return fallback[0].name


def status() -> dict[str, str]:
    """Every backend by name: "" if it can run here, else why not (``fwsens info``)."""
    return {name: b.unavailable() for name, b in METHODS.items()}
