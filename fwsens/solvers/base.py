"""The contract every backend implements.

1. A backend is a function ``solve(problem: Problem) -> Solution`` registered in
   :data:`fwsens.solvers.METHODS` under its name.
2. ``problem`` is already validated (by :func:`fwsens.simulate`): design
   variables ``b`` (n_b,), fixed parameters ``c`` (n_c,), the input table
   (``input_times`` (n_k,), ``input_values`` (n_k, n_u), front wheel angle in
   rad), input breakpoints strictly inside the time span, output times ``t``
   (strictly increasing; the initial condition ``y0`` holds at ``t[0]``), and
   tolerances ``rtol``/``atol`` applied to states and sensitivities alike.
   ``rtol``/``atol`` are targets for the *delivered* (global) error. Local error
   control does not bound the global error - Adams-Moulton at 20 km/h delivers up
   to 28x its local tolerance - so integrators run their error test at
   ``local_rtol``/``local_atol`` = target x ``local_safety`` (default 0.1, option
   ``local_safety``), which keeps the delivered error within the targets.
3. The backend returns the coupled solution ``y`` (n_t, n_y) in the model's
   layout ``[z; vec(dz/db)]`` row-major (state, design variable), and a stats
   dict with at least ``method``; integrators add ``steps`` and ``rhs_evals``.
4. Failure raises :class:`fwsens.errors.SolverError` with what the integrator
   reported; a backend never returns non-finite values.
5. A backend that cannot handle the model (``exact`` for a nonlinear model)
   raises ValueError saying so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fwsens.errors import SolverError
from fwsens.models import Model

#: Integrators run their local error test this much tighter than the delivered-error targets.
DEFAULT_LOCAL_SAFETY = 0.1


@dataclass(frozen=True)
class Problem:
    model: Model
    b: np.ndarray
    c: np.ndarray
    input_times: np.ndarray
    input_values: np.ndarray
    breakpoints: np.ndarray
    t: np.ndarray
    y0: np.ndarray
    rtol: float
    atol: float
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def local_safety(self) -> float:
        k = self.options.get("local_safety", DEFAULT_LOCAL_SAFETY)
        if not (isinstance(k, (int, float)) and 0 < k <= 1):
            raise ValueError(f"local_safety = {k!r} is out of range; accepted (0, 1]")
        return float(k)

    @property
    def local_rtol(self) -> float:
        return self.rtol * self.local_safety

    @property
    def local_atol(self) -> float:
        return self.atol * self.local_safety


@dataclass(frozen=True)
class Solution:
    y: np.ndarray
    stats: dict[str, Any]


def check_finite(y: np.ndarray, method: str) -> np.ndarray:
    if not np.all(np.isfinite(y)):
        bad = np.argwhere(~np.isfinite(y))[0]
        raise SolverError(f"{method}: non-finite solution at output {bad[0]} (component {bad[1]})")
    return y


def snap_to_outputs(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``x`` with every time a few ulps from an output time moved onto it (a copy).

    An input time on a sample lattice ``m * dt`` and a linspace output time can differ by an
    ulp: kept apart, integrators would be asked for a step of 1e-17 s (CVODES: CV_TOO_CLOSE) and
    the exact backend would add a propagator for it.
    """
    x = np.array(x, dtype=float)
    tol = 64 * np.finfo(float).eps * max(1.0, float(np.abs(t).max()))
    pos = np.searchsorted(t, x)
    for side in (pos - 1, pos):
        ok = (side >= 0) & (side < len(t))
        near = ok.copy()
        near[ok] = np.abs(t[side[ok]] - x[ok]) <= tol
        x[near] = t[side[near]]
    return x


def segments(t: np.ndarray, breakpoints: np.ndarray) -> list[tuple[float, float, np.ndarray]]:
    """Split the span at breakpoints: (start, end, output times inside (start, end]) per segment."""
    edges = np.concatenate([[t[0]], breakpoints, [t[-1]]])
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        mask = (t > a) & (t <= b)
        out.append((float(a), float(b), t[mask]))
    return out
