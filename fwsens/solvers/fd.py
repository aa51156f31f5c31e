"""``fd``: central finite differences of the state solution, for checking the DDM.

States come from a base solve; each sensitivity column from two extra solves
with ``b_j (1 +- eps)``. The base backend is ``exact`` for linear models and
``cvodes`` otherwise (option ``fd_base``); ``fd_step`` is the relative step
(default: cube root of the machine epsilon for exact, larger for integrators).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fwsens.solvers.base import Problem, Solution, check_finite


def solve(problem: Problem) -> Solution:
    from fwsens.solvers import METHODS  # circular at import time

    model = problem.model
    base = problem.options.get("fd_base", "exact" if model.linear else "cvodes")
    if base == "fd" or base not in METHODS:
        raise ValueError(f"fd_base = {base!r}: accepted {sorted(set(METHODS) - {'fd'})}")
    step = problem.options.get("fd_step", np.cbrt(np.finfo(float).eps) if base == "exact" else 1e-4)
    if not (isinstance(step, (int, float)) and np.isfinite(step) and 0 < step < 0.1):
        raise ValueError(f"fd_step = {step!r} is out of range; accepted (0, 0.1) (relative step)")
    step = float(step)
    inner = {k: v for k, v in problem.options.items() if k not in ("fd_base", "fd_step")}
    if base != "exact":
        # differences of two integrations amplify their errors by 1/step: integrate much tighter
        inner.setdefault("local_safety", 1e-3)

    def states(b: np.ndarray) -> np.ndarray:
        p = dataclasses.replace(problem, b=b, options=inner)
        return METHODS[base](p).y[:, : model.n_z]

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
    return Solution(check_finite(y, "fd"), {"method": "fd", "base": base, "relative_step": step,
                                            "solves": 1 + 2 * model.n_b})
