"""``exact``: matrix-exponential solution of a linear coupled system (the reference).

For a model whose coupled system is linear in (y, u), the solution over a step
on which the input is linear is ``expm`` of the augmented block matrix (see
``fwsens/_core.pyx``). Output times and input breakpoints are merged into one
grid, so piecewise-constant and piecewise-linear inputs are integrated exactly;
the only errors are rounding (about 1e-15 relative per step).

Memory is bounded whatever the input: propagators are stored for at most
:data:`PROPAGATOR_MEMORY` bytes per thread (the most frequent step lengths,
e.g. a sampled sine's lattice step); a step whose length has none (a logged
steering trace with timestamp jitter has a distinct length per row) gets its
propagator computed when it is taken - the same numbers, more time.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass, field

import numpy as np

from fwsens import _core
from fwsens._resources import usable_cpus
from fwsens.model.core import Model
from fwsens.model.inputs import evaluate_table
from fwsens.solvers.base import Backend, Options, Problem, Solution, check_finite, snap_to_outputs

#: Bytes of stored propagators per thread; above it, propagators are computed when a step needs them.
PROPAGATOR_MEMORY = 32 * 2 ** 20


@dataclass(frozen=True)
class Plan:
    """The merged grid shared by every vehicle of a batch."""

    hval: np.ndarray  # distinct step lengths
    hidx: np.ndarray  # step k has length hval[hidx[k]]
    u_start: np.ndarray  # (n_steps, n_u) input at the start of each step
    u_slope: np.ndarray  # (n_steps, n_u) input slope on each step
    out_slot: np.ndarray  # output row of each grid point, -1 if none
    n_out: int
    # the stored lengths and each step's slot, by the number stored (computed on first use: propagator_slots)
    slots: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, compare=False, repr=False)


def _cluster_steps(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct step lengths; near-equal ones (a linspace's last-bit noise) share one propagator
    when that moves no grid point by more than a few ulps. O(n log n): one sort; a group's length is
    the ``mean`` of its members (numpy's pairwise sum, which the grid's last bits depend on), taken
    only for groups of more than one (a logged trace with jitter has mostly single ones)."""
    h = np.diff(grid)
    if not len(h):
        return np.array([]), np.array([], dtype=np.intp)
    order = np.argsort(h, kind="stable")
    hs = h[order]
    new_group = np.diff(hs) > 1e-9 * hs[1:]
    groups = np.concatenate([[0], np.cumsum(new_group)])
    starts = np.flatnonzero(np.concatenate([[True], new_group]))
    counts = np.diff(np.append(starts, len(hs)))
    reps = hs[starts].copy()
    for g in np.flatnonzero(counts > 1):
        reps[g] = hs[starts[g]: starts[g] + counts[g]].mean()
    idx = np.empty(len(h), dtype=np.intp)
    idx[order] = groups
    # displacement of each grid point when every step takes its group's length
    drift = np.abs(np.cumsum(reps[idx] - h))
    if drift.max() > 64 * np.finfo(float).eps * max(1.0, np.abs(grid).max()):
        uniq, inv = np.unique(h, return_inverse=True)
        return uniq, inv.astype(np.intp)
    return reps, idx


_PLANS: dict[tuple[bytes, bytes, bytes], Plan] = {}  # by the digests of the plan's arrays
_PLAN_CACHE_SIZE = 32
_PLANS_LOCK = threading.Lock()  # simulate may be called from several Python threads


def plan(t: np.ndarray, input_times: np.ndarray, input_values: np.ndarray) -> Plan:
    """The merged grid for output times ``t`` and an input table (cached: sweeps reuse it)."""
    t = np.ascontiguousarray(t, dtype=float)
    key = (_digest(t), _digest(input_times), _digest(input_values))
    with _PLANS_LOCK:
        cached = _PLANS.get(key)
    if cached is None:
        cached = _make_plan(t, np.asarray(input_times, float), np.asarray(input_values, float))
        with _PLANS_LOCK:
            while len(_PLANS) >= _PLAN_CACHE_SIZE:
                _PLANS.pop(next(iter(_PLANS)))
            _PLANS[key] = cached
    return cached


def _digest(a: np.ndarray) -> bytes:
    """A key for an array's values: its shape and a BLAKE2 digest of its bytes (a measured run's arrays are
    megabytes; the cache keeps 32 bytes of each, and reading them copies nothing)."""
    a = np.ascontiguousarray(a, dtype=float)
    return hashlib.blake2b(a.data.cast("B"), digest_size=32, person=str(a.shape).encode()[:16]).digest()


def _make_plan(t: np.ndarray, input_times: np.ndarray, input_values: np.ndarray) -> Plan:
    # the table itself is moved (a near-jump over one ulp becomes a jump at the output time), not only the grid
    input_times = snap_to_outputs(input_times, t)
    inner = input_times[(input_times > t[0]) & (input_times < t[-1])]
    grid = np.union1d(t, inner)
    hval, hidx = _cluster_steps(grid)
    u_start = evaluate_table(input_times, input_values, grid[:-1], side="right")
    u_end = evaluate_table(input_times, input_values, grid[1:], side="left")
    h = np.diff(grid)[:, None]
    slot = np.full(len(grid), -1, dtype=np.intp)
    slot[np.searchsorted(grid, t)] = np.arange(len(t), dtype=np.intp)
    u_start, u_slope = np.ascontiguousarray(u_start), np.ascontiguousarray((u_end - u_start) / h)
    for a in (hval, hidx, u_start, u_slope, slot):
        a.setflags(write=False)  # shared through the cache
    return Plan(hval, hidx, u_start, u_slope, slot, len(t))


def default_threads() -> int:
    """The CPUs this process may run on (its affinity mask), at least 1."""
    return usable_cpus()


_PROPAGATOR_BYTES: dict[tuple[int, int, int], int] = {}  # by (n_z, n_b, n_u): the bytes of one stored propagator


def stored_propagators(model: Model, p: Plan) -> int:
    """How many propagators of ``p`` one thread stores for ``model``: all, up to PROPAGATOR_MEMORY bytes."""
    key = (model.n_z, model.n_b, len(model.inputs))
    per = _PROPAGATOR_BYTES.get(key)
    if per is None:
        capsule = model.capsule()
        per = _PROPAGATOR_BYTES[key] = 8 * (_core.exact_scratch_size(capsule, 1) - _core.exact_scratch_size(capsule, 0))
    return min(len(p.hval), max(1, PROPAGATOR_MEMORY // per))


def propagator_slots(p: Plan, n_store: int) -> tuple[np.ndarray, np.ndarray]:
    """``(stored, sidx)`` for ``n_store`` stored propagators (see :func:`fwsens._core.exact_propagate`).

    ``stored``: the indices into ``p.hval`` of the stored lengths, all of them when they fit, else the
    ``n_store`` most frequent (ties: the shorter); ``sidx``: each step's slot, or ``-1 - hidx`` for a
    step whose propagator is computed when it is taken.
    """
    cached = p.slots.get(n_store)
    if cached is not None:
        return cached
    n_h = len(p.hval)
    if n_store >= n_h:
        stored = np.arange(n_h, dtype=np.intp)
        sidx = p.hidx
    else:
        counts = np.bincount(p.hidx, minlength=n_h)
        stored = np.sort(np.argsort(-counts, kind="stable")[:n_store]).astype(np.intp)
        slot = np.full(n_h, -1, dtype=np.intp)
        slot[stored] = np.arange(n_store, dtype=np.intp)
        sidx = slot[p.hidx]
        sidx[sidx < 0] = -1 - p.hidx[sidx < 0]
    for a in (stored, sidx):
        a.setflags(write=False)
    p.slots[n_store] = (stored, sidx)
    return stored, sidx


def _require_linear(model: Model) -> None:
    if not model.linear:
        raise ValueError(
            f"method 'exact': model {model.name} is nonlinear; accepted only for linear models "
            "(use cvodes, lsoda or vode-adams)"
        )


def propagate(model: Model, b: np.ndarray, c: np.ndarray, p: Plan, y0: np.ndarray,
              out: np.ndarray | None = None, n_threads: int = 1, first_row: int | None = 0) -> np.ndarray:
    """Exact coupled solutions (N, n_out, n_y) for N vehicles (rows of ``b`` and ``c``).

    A non-finite solution raises SolverError naming its output and component, and its row
    (``first_row + i``) unless ``first_row`` is None (a single solution).
    """
    _require_linear(model)
    b = np.ascontiguousarray(b, dtype=float)
    c = np.ascontiguousarray(c, dtype=float)
    if np.shape(y0) != (b.shape[0], model.n_y):
        y0 = np.broadcast_to(y0, (b.shape[0], model.n_y))
    y0 = np.ascontiguousarray(y0, dtype=float)
    if out is None:
        out = np.empty((b.shape[0], p.n_out, model.n_y))
    return _propagate(model, b, c, p, y0, out, n_threads, first_row, stored_propagators(model, p))


def _propagate(model: Model, b: np.ndarray, c: np.ndarray, p: Plan, y0: np.ndarray, out: np.ndarray,
               n_threads: int, first_row: int | None, n_store: int) -> np.ndarray:
    """:func:`propagate` on arrays already C-contiguous float64 of the right shapes (the C call checks them)."""
    stored, sidx = propagator_slots(p, n_store)
    bad = _core.exact_propagate(model.capsule(), b, c, p.hval, stored, sidx, p.u_start, p.u_slope, p.out_slot,
                                y0, out, n_threads)
    return _checked(out, bad, first_row)


def _checked(out: np.ndarray, bad: np.ndarray, first_row: int | None) -> np.ndarray:
    """``out``, or the SolverError of its first row the C call marked non-finite (``bad[i] >= 0``)."""
    failed = bad >= 0
    if np.count_nonzero(failed):
        r = int(np.argmax(failed))
        check_finite(out[r] if first_row is None else out[r: r + 1], "exact", first_row=(first_row or 0) + r)
    return out


def solve(problem: Problem) -> Solution:
    """The exact solution of one vehicle."""
    model = problem.model
    _require_linear(model)
    p = plan(problem.t, problem.input_times, problem.input_values)
    n_store = stored_propagators(model, p)
    b = np.ascontiguousarray(problem.b, dtype=float)[None, :]
    c = np.ascontiguousarray(problem.c, dtype=float)[None, :]
    y0 = np.ascontiguousarray(problem.y0, dtype=float)
    y0 = y0[None, :] if y0.shape == (model.n_y,) else np.ascontiguousarray(np.broadcast_to(y0, (1, model.n_y)))
    y = _propagate(model, b, c, p, y0, np.empty((1, p.n_out, model.n_y)), 1, None, n_store)[0]
    stats = {"method": "exact", "steps": len(p.hidx), "propagators": len(p.hval), "stored_propagators": n_store}
    return Solution(y, stats)


def batch(problem: Problem, b: np.ndarray, c: np.ndarray, out: np.ndarray | None = None,
          n_threads: int = 1, first_row: int = 0) -> np.ndarray:
    """Exact solutions (n, n_t, n_y) of the vehicles in the rows of ``b`` and ``c``, OpenMP over rows.

    One plan (merged grid and propagator lengths) serves every row; ``out`` receives the result
    when given (no copy); a non-finite row raises SolverError naming row ``first_row + i``.
    """
    if problem.y0.ndim != 1:  # one initial state per row: propagate's general path
        return propagate(problem.model, b, c, plan(problem.t, problem.input_times, problem.input_values),
                         problem.y0, out, n_threads, first_row)
    setup = _batch_setup(problem)
    b = np.ascontiguousarray(b, dtype=float)
    c = np.ascontiguousarray(c, dtype=float)
    n = b.shape[0]
    if setup.y0.shape[0] < n:
        setup.y0 = np.repeat(np.broadcast_to(problem.y0, (1, problem.model.n_y)), n, axis=0)
        setup.y0.setflags(write=False)
    if out is None:
        out = np.empty((n, setup.plan.n_out, problem.model.n_y))
    first = setup.grid.propagate(b, c, setup.y0[:n], out, n_threads)
    if first >= 0:
        check_finite(out[first: first + 1], "exact", first_row=first_row + first)
    return out


@dataclass
class _BatchSetup:
    """What every chunk of one batch shares: the plan and its compiled grid, rows of the initial state."""

    plan: Plan
    grid: _core.ExactGrid  # the plan with the stored count's propagator slots, checked once for the model
    y0: np.ndarray  # problem.y0 repeated for as many rows as a chunk has needed (read-only)


def _batch_setup(problem: Problem) -> _BatchSetup:
    """The setup of ``problem``'s batch, kept on the (frozen, validated) problem: simulate_batch and
    iter_batch solve chunk after chunk of one problem, and the plan lookup, the propagator count, the checks
    of the grid and the initial states would otherwise be redone for each."""
    setup = problem.__dict__.get("_exact_batch")
    if setup is None:
        _require_linear(problem.model)
        p = plan(problem.t, problem.input_times, problem.input_values)
        stored, sidx = propagator_slots(p, stored_propagators(problem.model, p))
        grid = _core.ExactGrid(problem.model.capsule(), p.hval, stored, sidx, p.u_start, p.u_slope, p.out_slot,
                               p.n_out)
        setup = _BatchSetup(p, grid, np.empty((0, problem.model.n_y)))
        object.__setattr__(problem, "_exact_batch", setup)
    return setup


EXACT: Backend = Backend("exact", solve, Options, integrates=False, batch=batch, auto_for="linear")
