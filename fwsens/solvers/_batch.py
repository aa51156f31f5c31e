"""The argument checks and results of the compiled solvers' batch paths (``_cvodes.Solver.solve_batch``,
``_rk.Solver.solve_batch``): one set of rules and messages for both."""

from __future__ import annotations

from typing import Any

import numpy as np

from fwsens.errors import BatchSolverError


def out_array(out: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``out`` if it can receive ``shape`` in place (writeable C-contiguous float64), a new array if None;
    else one ValueError saying what ``out`` is."""
    if out is None:
        return np.empty(shape)
    if (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.flags.c_contiguous
            and out.flags.writeable and out.shape == shape):
        return out
    if isinstance(out, np.ndarray):
        got = (f"{out.dtype} array of shape {out.shape}"
               + ("" if out.flags.c_contiguous else ", not C-contiguous")
               + ("" if out.flags.writeable else ", read-only"))
    else:
        got = type(out).__name__
    raise ValueError(f"out: expected a writeable C-contiguous float64 array of shape {shape}, got {got}")


def batch_arguments(b: Any, c: Any, y0: Any, out: Any, n_threads: int, *, n_b: int, n_c: int, n_y: int,
                    n_out: int, n_counters: int) -> tuple[np.ndarray, ...]:
    """``(b (N, n_b), c (N, n_c), y0 (n_y,) or (N, n_y), Y (N, n_out, n_y), status (N,), counters (N, n_counters))``
    as C-contiguous arrays, each checked (shape, finiteness), or one ValueError naming the argument."""
    if n_threads < 1:
        raise ValueError(f"n_threads: must be >= 1, got {n_threads}")
    bv = np.ascontiguousarray(b, dtype=np.float64)
    if bv.ndim != 2 or bv.shape[1] != n_b:
        raise ValueError(f"b: expected shape (N, {n_b}), got {bv.shape}")
    N = bv.shape[0]
    cv = np.ascontiguousarray(c, dtype=np.float64)
    if cv.shape != (N, n_c):
        raise ValueError(f"c: expected shape ({N}, {n_c}) (one row per row of b), got {cv.shape}")
    yv = np.ascontiguousarray(y0, dtype=np.float64)
    if yv.shape != (n_y,) and yv.shape != (N, n_y):
        raise ValueError(f"y0: expected shape ({n_y},) or ({N}, {n_y}), got {yv.shape}")
    for name, a in (("b", bv), ("c", cv), ("y0", yv)):
        if not np.isfinite(a).all():
            raise ValueError(f"{name}: must be finite")
    Y = out_array(out, (N, n_out, n_y))
    return bv, cv, yv, Y, np.zeros(N, dtype=np.intc), np.zeros((N, n_counters), dtype=np.int64)


def batch_result(name: str, y: np.ndarray, status: np.ndarray, message: str, counts: np.ndarray,
                 counter_names: tuple[str, ...], first_row: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(y, counters by name)`` of a solved batch, or the BatchSolverError of its failed rows (``first_row + i``)."""
    bad = np.flatnonzero(status != 0)
    if len(bad):
        raise BatchSolverError.of(name, first_row + bad, len(status), message)
    return y, dict(zip(counter_names, counts.T))
