"""``fd``: central finite differences of the state solution, for checking the DDM.

States come from a base solve; each sensitivity column from two extra solves
with ``b_j (1 +- eps)``. Options (:class:`FdOptions`): the base backend
``fd_base`` (default: what ``method="auto"`` picks - ``exact`` for linear models, ``cvodes``
otherwise, ``lsoda`` where CVODES is not built),
``fd_step``, the relative step (default: cube root of the machine epsilon for
exact, larger for integrators), and any option of the base backend, passed on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from fwsens._validation import Choice, Interval, OrNone
from fwsens.solvers import cvodes, exact, scipy_lsoda, scipy_vode
from fwsens.solvers._registry import resolve_method
from fwsens.solvers.base import Backend, Options, Problem, Solution, check_finite, option

#: Backends fd can difference.
BASES: dict[str, Backend] = {b.name: b for b in (cvodes.CVODES, cvodes.CVODES_SENS, scipy_lsoda.LSODA,
                                                 scipy_vode.VODE_ADAMS, exact.EXACT)}
#: Differences of two integrations amplify their errors by 1/step: integrators run this much tighter.
INTEGRATOR_LOCAL_SAFETY = 1e-3


@dataclass(frozen=True)
class FdOptions(Options):
    """Options of ``fd``; every other keyword is an option of the base backend (``base_options``)."""

    fd_base: str | None = option(None, OrNone(Choice(BASES)),
                                 "backend differenced; None: what method='auto' picks for the model")
    fd_step: float | None = option(None, OrNone(Interval(0, 0.1)),
                                   "relative step; None: eps**(1/3) for exact, 1e-4 for integrators")
    base_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "base_options", MappingProxyType(dict(self.base_options)))
        # validated now against the named base (cvodes when it is decided by the model), again when solving
        BASES[self.fd_base or cvodes.CVODES.name].parse_options(self.base_options)

    @classmethod
    def from_dict(cls, options: Mapping[str, Any], *, method: str) -> FdOptions:
        """``fd_base`` and ``fd_step``; the other keywords go to the base backend."""
        own = {k: v for k, v in options.items() if k in ("fd_base", "fd_step")}
        return cls(**own, base_options={k: v for k, v in options.items() if k not in own})

    def to_dict(self) -> dict[str, Any]:
        """The keyword arguments :meth:`from_dict` takes: fd's own and the base backend's, side by side."""
        return {"fd_base": self.fd_base, "fd_step": self.fd_step, **self.base_options}


def solve(problem: Problem) -> Solution:
    """Sensitivities by central differences of ``1 + 2 n_b`` solves of the base backend."""
    model = problem.model
    opts = problem.options_as(FdOptions)
    base = BASES[opts.fd_base or resolve_method("auto", model)]
    step = opts.fd_step
    if step is None:
        step = float(np.cbrt(np.finfo(float).eps)) if base.name == "exact" else 1e-4
    raw = dict(opts.base_options)
    if base.integrates:
        raw.setdefault("local_safety", INTEGRATOR_LOCAL_SAFETY)
    try:
        inner = base.parse_options(raw)
    except ValueError as exc:
        raise ValueError(f"fd_base = {base.name!r} (the base of method 'fd'): {exc}") from None

    def states(b: np.ndarray) -> np.ndarray:
        return base.solve(dataclasses.replace(problem, b=b, options=inner)).y[:, : model.n_z]

    y = np.zeros((len(problem.t), model.n_y))
    y[:, : model.n_z] = states(problem.b)
    S = np.empty((len(problem.t), model.n_z, model.n_b))
    for j in range(model.n_b):
        # relative step; a design variable at 0 (k_r = 0, E = 0) gets an absolute step instead
        h = step * (abs(problem.b[j]) if problem.b[j] != 0 else 1.0)
        bp, bm = problem.b.copy(), problem.b.copy()
        bp[j] += h
        bm[j] -= h
        S[:, :, j] = (states(bp) - states(bm)) / (bp[j] - bm[j])
    y[:, model.n_z:] = S.reshape(len(problem.t), -1)
    return Solution(check_finite(y, "fd"), {"method": "fd", "base": base.name, "relative_step": step,
                                            "solves": 1 + 2 * model.n_b})


FD: Backend = Backend("fd", solve, FdOptions, integrates=False)
