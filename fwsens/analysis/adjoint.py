"""Adjoint sensitivities of scalar objectives: of any generated model (:func:`gradient`, nonlinear ones
included, by DOP853 in C), and of linear systems on the exact propagator (:func:`adjoint_gradient`).

Objective, for ``z' = A z + B u`` from rest with a piecewise-linear input and
an optional piecewise-linear reference ``z_ref``:

    J = int_0^T (z - z_ref)^T W (z - z_ref) dt + p^T z(T)

e.g. ``W = e_r e_r^T`` gives the integral of r^2 (or a yaw-rate tracking error
with ``z_ref``), ``p = e_beta`` the final side slip. The adjoint
``lambda' = -A^T lambda - 2 W (z - z_ref)``, ``lambda(T) = p``, is integrated
backwards exactly (matrix exponential of the system augmented with z, the input
and the reference, restarted from the forward state at every grid point), and

    dJ/db_j = int_0^T lambda^T (dA/db_j z + dB/db_j u) dt

by 4-point Gauss-Legendre quadrature per step. Forward states are kept only at
checkpoints (every ~sqrt(n) steps) and recomputed block by block on the way back,
so memory grows like sqrt(n). The cost of the backward pass does not grow with the
number of design variables except for the quadrature's dot products; DDM solves one
sensitivity system per design variable (:func:`ddm_gradient`, the reference).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from fwsens import _display
from fwsens._validation import Integer, Interval, real_array
from fwsens.analysis.linear import LinearSystem, from_model
from fwsens.errors import SolverError
from fwsens.model.core import Model
from fwsens.model.inputs import Maneuver, evaluate_table
from fwsens.simulation.core import validate_run
from fwsens.solvers import _rk
from fwsens.solvers.base import MAX_STEPS_LIMIT

# from_model is part of this module's API: build the system of a generated model here
__all__ = ["AdjointResult", "LinearSystem", "ModelGradient", "Objective", "adjoint_gradient",
           "check_breakpoints_on_grid", "ddm_gradient", "from_model", "gradient", "synthetic"]

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(4)
_NODES = 0.5 * (_GAUSS_X + 1.0)  # in (0, 1)
_WEIGHTS = 0.5 * _GAUSS_W


def synthetic(n_b: int, seed: int = 0) -> LinearSystem:
    """A stable 2-state, 1-input system with ``n_b`` parameters: A = A0 + sum_j theta_j A_j at theta = 0."""
    rng = np.random.default_rng(seed)
    A = np.array([[-5.0, -1.0], [8.0, -6.0]])
    B = np.array([[1.0], [30.0]])
    dA = rng.normal(scale=0.3, size=(n_b, 2, 2))
    dB = rng.normal(scale=0.5, size=(n_b, 2, 1))
    return LinearSystem(A, B, dA, dB, tuple(f"theta{j}" for j in range(n_b)))


@dataclass(frozen=True)
class Objective:
    """``int (z - z_ref)^T W (z - z_ref) dt + p^T z(T)``; ``ref`` is a table (times, values (n, n_z)) or None."""

    W: np.ndarray
    p: np.ndarray
    ref: tuple[np.ndarray, np.ndarray] | None = None


def _augmented(sys: LinearSystem, obj: Objective) -> tuple[np.ndarray, int, int]:
    """Generator of x = [z; lam; u; du; zr; dzr] (du, dzr: slopes on the step)."""
    nz, nu = sys.B.shape
    n = 2 * nz + 2 * nu + 2 * nz
    M = np.zeros((n, n))
    iz, il, iu, idu, ir, idr = 0, nz, 2 * nz, 2 * nz + nu, 2 * nz + 2 * nu, 3 * nz + 2 * nu
    M[iz:iz + nz, iz:iz + nz] = sys.A
    M[iz:iz + nz, iu:iu + nu] = sys.B
    M[il:il + nz, il:il + nz] = -sys.A.T
    M[il:il + nz, iz:iz + nz] = -2 * obj.W
    M[il:il + nz, ir:ir + nz] = 2 * obj.W
    M[iu:iu + nu, idu:idu + nu] = np.eye(nu)
    M[ir:ir + nz, idr:idr + nz] = np.eye(nz)
    return M, nz, nu


def _pieces(times: np.ndarray, values: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value at each step start and slope on each step of a piecewise-linear table (breakpoints on the grid)."""
    start = evaluate_table(times, values, grid[:-1], side="right")
    end = evaluate_table(times, values, grid[1:], side="left")
    return start, (end - start) / np.diff(grid)[:, None]


@dataclass(frozen=True)
class AdjointResult:
    value: float
    gradient: np.ndarray
    names: tuple[str, ...]
    checkpoints: int

    def __repr__(self) -> str:
        """One line: objective value, number of design variables and checkpoints.

        Returns
        -------
        str
            The summary (no gradient array).
        """

        return (f"<fwsens AdjointResult: J = {_display.num(self.value)}, gradient over {len(self.gradient)} "
                f"design variables ({_display.names(self.names, 4)}), {self.checkpoints} checkpoints>")

    def _repr_html_(self) -> str:
        """A small HTML table: J, then dJ/db_j of the first 20 design variables.

        Returns
        -------
        str
            HTML (escaped).
        """

        body = [(n, _display.num(g)) for n, g in list(zip(self.names, self.gradient, strict=False))[:20]]
        return _display.table("AdjointResult", [("J", _display.num(self.value)), ("checkpoints", self.checkpoints),
                                                ("design variables", len(self.gradient))], ("b_j", "dJ/db_j"), body)


def _grid_through(times: np.ndarray, t_end: float, n_steps: int) -> int | None:
    """The smallest n >= n_steps (up to 64 n_steps) whose uniform grid on [0, t_end] passes through every time."""
    for n in range(n_steps, 64 * n_steps + 1):
        pos = times * (n / t_end)
        if np.all(np.abs(pos - np.round(pos)) <= 1e-9 * n):
            return n
    return None


def check_breakpoints_on_grid(steer: Maneuver, obj: Objective, t_end: float, n_steps: int) -> None:
    """ValueError unless every hard breakpoint of ``steer`` and every time of the reference table lies on the grid.

    The gradient integrates each input and reference piece as linear over a whole step: a jump or a kink
    inside a step (a step steer at 0.503 s on a 0.01 s grid) is smeared over that step, and the gradient
    is wrong by 1e-5 to 1e-3 relative without any other sign. The message names the first time off the
    grid and an ``n_steps`` whose grid passes through all of them, when there is one.
    """
    kinks = [("steer", np.asarray(steer.hard_breakpoints(), dtype=float))]
    if obj.ref is not None:
        kinks.append(("reference", np.asarray(obj.ref[0], dtype=float)))
    inner = {what: t[(t > 0) & (t < t_end)] for what, t in kinks}
    every = np.concatenate(list(inner.values()))
    for what, t in inner.items():
        pos = t * (n_steps / t_end)
        off = np.abs(pos - np.round(pos)) > 1e-9 * n_steps
        if off.any():
            n = _grid_through(every, t_end, n_steps)
            fix = f"e.g. n_steps = {n}" if n is not None else "a t_end and n_steps whose grid contains them"
            raise ValueError(
                f"{what} breakpoint t = {t[off][0]:.9g} s is not on the grid of n_steps = {n_steps} steps of "
                f"{t_end / n_steps:.6g} s over [0, {t_end:g}] s (a jump or kink inside a step is smeared over "
                f"it); accepted: a grid through every breakpoint ({fix})")


def adjoint_gradient(sys: LinearSystem, obj: Objective, steer: Maneuver, t_end: float, n_steps: int) -> AdjointResult:
    """J and dJ/db by the adjoint method on a uniform grid of ``n_steps`` steps.

    Every hard breakpoint of the input and every time of the reference must lie on the grid
    (:func:`check_breakpoints_on_grid` refuses otherwise, with an ``n_steps`` that works).
    """
    check_breakpoints_on_grid(steer, obj, t_end, n_steps)
    grid = np.linspace(0.0, t_end, n_steps + 1)
    h = grid[1] - grid[0]
    M, nz, nu = _augmented(sys, obj)
    u_times, u_values = steer.table()
    u0, du = _pieces(u_times, u_values, grid)
    rt, rv = obj.ref if obj.ref is not None else (np.array([0.0]), np.zeros((1, nz)))
    r0, dr = _pieces(rt, rv, grid)
    # forward: z only (the z block of M does not see lam or the reference)
    Ef = scipy.linalg.expm(M * h)
    back = scipy.linalg.expm(-M * h)
    back_nodes = [scipy.linalg.expm(-M * (1 - c) * h) for c in _NODES]
    fwd_nodes = [scipy.linalg.expm(M * c * h) for c in _NODES]
    iu = 2 * nz

    def x_at(k: int, z: np.ndarray, lam: np.ndarray) -> np.ndarray:
        return np.concatenate([z, lam, u0[k], du[k], r0[k], dr[k]])

    def step_forward(k: int, z: np.ndarray) -> np.ndarray:
        return (Ef @ x_at(k, z, np.zeros(nz)))[:nz]

    K = max(1, int(np.ceil(np.sqrt(n_steps))))
    checkpoints = {0: np.zeros(nz)}
    z = np.zeros(nz)
    J = 0.0
    for k in range(n_steps):
        # objective by the same quadrature as the gradient
        for w, F in zip(_WEIGHTS, fwd_nodes):
            x = F @ x_at(k, z, np.zeros(nz))
            e = x[:nz] - x[2 * nz + 2 * nu:3 * nz + 2 * nu]
            J += w * h * float(e @ obj.W @ e)
        z = step_forward(k, z)
        if (k + 1) % K == 0:
            checkpoints[k + 1] = z.copy()
    J += float(obj.p @ z)
    lam = obj.p.astype(float).copy()
    grad = np.zeros(len(sys.names))
    starts = sorted(checkpoints)
    for s in reversed(starts):
        stop = min(s + K, n_steps)
        zs = [checkpoints[s]]
        for k in range(s, stop):  # recompute the block's forward states from its checkpoint
            zs.append(step_forward(k, zs[-1]))
        for k in range(stop - 1, s - 1, -1):
            x_end = x_at(k, zs[k - s + 1], lam)
            # the augmented state at the end of step k carries this step's input and reference pieces;
            # their values at the end are start + slope h
            x_end[iu:iu + nu] = u0[k] + du[k] * h
            x_end[2 * nz + 2 * nu:3 * nz + 2 * nu] = r0[k] + dr[k] * h
            for w, Bn in zip(_WEIGHTS, back_nodes):
                x = Bn @ x_end
                zn, ln, un = x[:nz], x[nz:2 * nz], x[iu:iu + nu]
                grad += w * h * (np.einsum("jab,b->ja", sys.dA, zn) + np.einsum("jab,b->ja", sys.dB, un)) @ ln
            x = back @ x_end
            lam = x[nz:2 * nz]
    return AdjointResult(J, grad, sys.names, len(checkpoints))


def ddm_gradient(sys: LinearSystem, obj: Objective, steer: Maneuver, t_end: float, n_steps: int) -> np.ndarray:
    """The same gradient by direct differentiation: ``S_j' = A S_j + dA_j z + dB_j u`` for every j.

    dJ/db_j = int 2 (z - z_ref)^T W S_j dt + p^T S_j(T), same grid and quadrature as the adjoint.
    """
    check_breakpoints_on_grid(steer, obj, t_end, n_steps)
    nz, nu = sys.B.shape
    nb = len(sys.names)
    grid = np.linspace(0.0, t_end, n_steps + 1)
    h = grid[1] - grid[0]
    u_times, u_values = steer.table()
    u0, du = _pieces(u_times, u_values, grid)
    rt, rv = obj.ref if obj.ref is not None else (np.array([0.0]), np.zeros((1, nz)))
    r0, dr = _pieces(rt, rv, grid)
    # per design variable: w_j = [z; S_j; u; du] with the block generator [[A,0,B,0],[dA_j,A,dB_j,0],...]
    m = 2 * nz + 2 * nu
    gens = np.zeros((nb, m, m))
    gens[:, :nz, :nz] = sys.A
    gens[:, :nz, 2 * nz:2 * nz + nu] = sys.B
    gens[:, nz:2 * nz, :nz] = sys.dA
    gens[:, nz:2 * nz, nz:2 * nz] = sys.A
    gens[:, nz:2 * nz, 2 * nz:2 * nz + nu] = sys.dB
    gens[:, 2 * nz:2 * nz + nu, 2 * nz + nu:] = np.eye(nu)
    E = scipy.linalg.expm(gens * h)
    En = [scipy.linalg.expm(gens * c * h) for c in _NODES]
    z = np.zeros(nz)
    S = np.zeros((nb, nz))
    grad = np.zeros(nb)
    for k in range(n_steps):
        w = np.concatenate([np.broadcast_to(z, (nb, nz)), S, np.broadcast_to(u0[k], (nb, nu)),
                            np.broadcast_to(du[k], (nb, nu))], axis=1)
        for c, wq, F in zip(_NODES, _WEIGHTS, En):
            x = np.einsum("jab,jb->ja", F, w)
            e = x[0, :nz] - (r0[k] + dr[k] * c * h)
            grad += wq * h * 2 * (x[:, nz:2 * nz] @ (obj.W @ e))
        x = np.einsum("jab,jb->ja", E, w)
        z, S = x[0, :nz], x[:, nz:2 * nz]
    return grad + S @ obj.p


def _reference(objective: Objective, n_z: int, states: str) -> tuple[np.ndarray, np.ndarray]:
    """The objective's reference table as (times (n_r,), values (n_r, n_z)); empty without one."""
    if objective.ref is None:
        return np.empty(0), np.empty((0, n_z))
    accepted = f"(times, values): increasing finite times (a repeated time is a jump) and one row of {states} each"
    try:
        times, values = objective.ref
    except (TypeError, ValueError):
        raise ValueError(f"objective.ref: accepted {accepted}") from None
    rt = real_array(times, "objective.ref times", accepted=accepted).ravel()
    rv = real_array(values, "objective.ref values", accepted=accepted)
    if (rt.size == 0 or rv.shape != (rt.size, n_z) or not (np.isfinite(rt).all() and np.isfinite(rv).all())
            or (np.diff(rt) < 0).any()):
        raise ValueError(f"objective.ref: {rt.size} times and values of shape {rv.shape}; accepted {accepted}")
    return rt, rv


def _segment_ends(breakpoints: np.ndarray, ref_times: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Where both passes restart: the input's breakpoints and the reference's times inside (t0, t1), then t1; a
    reference time within rounding (64 ulps of t1) of a breakpoint or of the ends is that one (no sliver)."""
    tol = 64 * np.finfo(float).eps * max(1.0, abs(t1))
    ends = list(breakpoints)
    for r in np.unique(ref_times):
        if t0 + tol < r < t1 - tol and all(abs(r - e) > tol for e in ends):
            ends.append(float(r))
    return np.append(np.sort(np.asarray(ends, dtype=float)), t1)


@dataclass(frozen=True)
class ModelGradient:
    """J and dJ/db of one vehicle of a generated model (:func:`gradient`)."""

    value: float
    gradient: np.ndarray
    names: tuple[str, ...]
    #: "adjoint" or "forward" (direct differentiation)
    method: str
    #: the forward pass's counters (DOP853 on the states and the running cost, ``stored_steps`` the dense outputs
    #: kept for the backward pass; "forward": on the coupled system) and the backward pass's (n_z + n_b
    #: components; "forward": none)
    forward: dict
    backward: dict

    def __repr__(self) -> str:
        return (f"<fwsens ModelGradient: J = {_display.num(self.value)}, gradient over {len(self.gradient)} design "
                f"variables ({_display.names(self.names, 4)}) by {self.method}; {self.forward['steps']} forward and "
                f"{self.backward['steps']} backward steps>")


#: ``gradient(method="auto")`` picks "adjoint" from this size n_z (1 + n_b) of the coupled system on: the forward
#: pass costs about n_z^2 n_b a right-hand side, the adjoint's two about n_z^2 + n_z n_b, and expensive
#: expressions favour the adjoint earlier. Measured (bench/bench_adjoint_nonlinear.py, CPU time forward / adjoint,
#: two runs, the gradient's integral a quadrature beside the backward solve): 0.76-0.77 at n_y 26
#: (bicycle_nonlinear), 0.62-0.63 at 36 (a chain of 2 masses), 0.90-0.96 at 78 (3 masses), 1.58 at 85 (the docs'
#: single-track Magic Formula model, n 5, p 16), 1.02 at 136 (4 masses), 1.55-1.60 at 528 (8 masses), 2.5-2.8 at
#: 484 (the docs' double-track model, n 11, p 43): the chains cross at about 130, the Magic Formula models before 85
ADJOINT_FROM_N_Y = 80
GRADIENT_METHODS = ("auto", "adjoint", "forward")


def gradient(model: Model | str, objective: Objective, params: object = None, *, speed_kmh: float, steer: Maneuver,
             t: float = 3.0, method: str = "auto", rtol: float = 1e-8, atol: float = 1e-10,
             max_steps: int | None = None) -> ModelGradient:
    """J = int_0^t (z - z_ref)^T W (z - z_ref) dt + p^T z(t) of one run and its gradient dJ/db, for any
    generated model, nonlinear ones included, by the adjoint method or by direct differentiation.

    ``method="adjoint"``: one forward pass integrates the states and the running cost by DOP853 and keeps every
    step's dense output (memory: 8 (n_z + 1) doubles a step); one backward pass integrates the adjoint lambda (n_z)
    from lambda(t) = p with df/dz of the kernel at the forward states, and the gradient int f_b^T lambda dt is a
    Gauss-Legendre quadrature of 5 nodes on each backward step (fwsens/include/fwsens_adjoint.h). Its cost grows
    with n_b only through df/db's evaluation, 5 times a backward step.
    ``method="forward"``: the coupled system (n_z (1 + n_b) components) with J's quadratures, one DOP853 pass.
    ``"auto"``: the adjoint once the coupled system has :data:`ADJOINT_FROM_N_Y` components or more, where it became
    the cheaper of the two (``bench/bench_adjoint_nonlinear.py``). The two agree to their tolerances
    (tests/analysis/test_adjoint_nonlinear.py). The run starts from rest, as :func:`fwsens.simulate` does; the
    passes split at the input's breakpoints and the reference's times. ``rtol``/``atol`` are targets for the
    delivered error (the local tests run 100 x tighter, as ``method="dop853"``'s); ``max_steps`` is each pass's
    budget (None: as simulate's). The model is differentiated as derived: a kernel variant that replaces df/dz is
    refused.

    Raises
    ------
    ValueError
        A bad argument (as simulate says it), an objective of the wrong size, or a replaying variant.
    SolverError
        A pass failed (its budget, a non-finite value): the message says which.

    Examples
    --------
    >>> import numpy as np
    >>> import fwsens
    >>> from fwsens.analysis.adjoint import Objective, gradient
    >>> from fwsens.maneuvers import StepSteer
    >>> obj = Objective(W=np.diag([0.0, 1.0]), p=np.zeros(2))  # the integral of r^2
    >>> g = gradient("bicycle_nonlinear", obj, speed_kmh=80, steer=StepSteer(), t=3.0, method="adjoint")
    >>> g.gradient.shape, g.backward["segments"]
    ((12,), 1)
    >>> f = gradient("bicycle_nonlinear", obj, speed_kmh=80, steer=StepSteer(), t=3.0, method="forward")
    >>> bool(np.allclose(f.gradient, g.gradient, rtol=1e-6, atol=1e-9 * np.abs(g.gradient).max()))
    True
    """
    if not isinstance(method, str) or method not in GRADIENT_METHODS:
        raise ValueError(f"method = {method!r}: accepted {', '.join(map(repr, GRADIENT_METHODS))}")
    if not isinstance(objective, Objective):
        raise ValueError(f"objective = {objective!r}: accepted an fwsens.adjoint.Objective(W, p, ref=None)")
    t_end = Interval(0, math.inf, unit="s").check(t, "t")  # (the end time: the run starts at 0, from rest)
    budget = None if max_steps is None else Integer(1, MAX_STEPS_LIMIT).check(max_steps, "max_steps")
    problem = validate_run(model, params, speed_kmh, steer, t_end, rtol=rtol, atol=atol, stacklevel=2)
    m = problem.model
    if method == "auto":
        method = "adjoint" if m.n_y >= ADJOINT_FROM_N_Y else "forward"
    if m.replaces:
        raise ValueError(f"gradient: kernel variant {m.variant!r} replaces {', '.join(m.replaces)} in the sensitivity "
                         "equations; the adjoint differentiates the model as derived: use the model without it")
    n_z = m.n_z
    states = f"{m.name}'s states {', '.join(m.state_names)}"
    W = real_array(objective.W, "objective.W", accepted=f"a finite ({n_z}, {n_z}) matrix for {states}")
    p = real_array(objective.p, "objective.p", accepted=f"{n_z} finite values for {states}").ravel()
    if W.shape != (n_z, n_z) or p.shape != (n_z,) or not (np.isfinite(W).all() and np.isfinite(p).all()):
        raise ValueError(f"objective: W must be finite of shape ({n_z}, {n_z}) and p of shape ({n_z},) for "
                         f"{states}; got {W.shape} and {p.shape}")
    t0, t1 = float(problem.t[0]), float(problem.t[-1])
    ref_t, ref_v = _reference(objective, n_z, states)
    ends = _segment_ends(problem.breakpoints, ref_t, t0, t1)
    try:
        J, grad, fwd, bwd = _rk.adjoint(m.capsule(), problem.b, problem.c, problem.y0[:n_z], problem.input_times,
                                        problem.input_values, t0, ends, W, p, ref_t, ref_v, rtol=problem.local_rtol,
                                        atol=problem.local_atol, mode=method,
                                        max_steps=problem.step_budget if budget is None else budget)
    except _rk.RKError as exc:
        raise SolverError(str(exc)) from exc
    return ModelGradient(float(J), grad, m.parameter_names, method, fwd, bwd)
