# cython: language_level=3, boundscheck=False, wraparound=False
"""DOP853 (explicit Runge-Kutta 8(5,3), dense output of order 7) for the coupled state/sensitivity system.

The integrator is C (``fwsens/include/fwsens_dop853.h``), driven by a generated model kernel (the
``fws_kernel`` capsule) and the piecewise-linear input table evaluated in C; it needs no library
(built everywhere fwsens is, SUNDIALS or not). :class:`Solver` holds one problem (model, input table,
output times, segments, tolerances); :meth:`Solver.solve` integrates one vehicle with the GIL
released; :meth:`Solver.solve_batch` integrates many in one OpenMP parallel region, work arrays per
thread, a status and counters per vehicle, so one failing vehicle neither stops nor changes the others.
Every vehicle's numbers are the same to the last bit whichever thread solved it.
"""

from cython.parallel cimport prange, threadid
from libc.math cimport NAN
from libc.stdint cimport int64_t
from libc.stdio cimport snprintf
from libc.stdlib cimport calloc, free
from libc.string cimport memset

cimport openmp

import numpy as np

from fwsens.solvers._batch import batch_arguments, out_array

from fwsens.kernel_api cimport FWS_FN_RHS, fws_input, fws_kernel, kernel_from_capsule


cdef extern from "fwsens_dop853.h" nogil:
    int FWS_RK_OK, FWS_RK_FAILED, FWS_RK_NOMEM
    enum: FWS_RK_ERR_LEN
    ctypedef struct fws_rk_problem:
        const fws_kernel *k
        double rtol, atol, h_max, h0
        long max_steps
        fws_input inp
        const double *t_out
        long n_out
        const double *ends
        int n_seg
    ctypedef struct fws_rk_stats:
        long steps, accepted, rejected, rhs_evals, dense_steps, stiff_tests
        double last_step
        int segments
    ctypedef struct fws_rk_solver:
        char err[1024]
    int fws_rk_init(fws_rk_solver *s, const fws_rk_problem *p)
    void fws_rk_free(fws_rk_solver *s)
    int fws_rk_solve_one(fws_rk_solver *s, const double *b, const double *c, const double *y0, double *Y,
                         fws_rk_stats *st)


class RKError(RuntimeError):
    """The step budget ran out, the step size became too small, or the solution is not finite."""


#: Columns of the per-vehicle counters of Solver.solve_batch (fws_rk_stats, in this order).
BATCH_COUNTERS = ("steps", "accepted", "rejected", "rhs_evals", "dense_steps", "stiff_tests")

cdef enum:
    _N_COUNTERS = 6


cdef dict _stats_dict(const fws_rk_stats *st):
    return {"steps": st.steps, "accepted": st.accepted, "rejected": st.rejected, "rhs_evals": st.rhs_evals,
            "dense_steps": st.dense_steps, "stiff_tests": st.stiff_tests, "last_step": st.last_step,
            "segments": st.segments}


cdef void _counters(const fws_rk_stats *st, int64_t *cnt) noexcept nogil:
    cnt[0] = st.steps
    cnt[1] = st.accepted
    cnt[2] = st.rejected
    cnt[3] = st.rhs_evals
    cnt[4] = st.dense_steps
    cnt[5] = st.stiff_tests


ctypedef struct rk_batch:
    # What the threads of one solve_batch share: inputs read-only; each vehicle's rows, status and
    # counters written by the one thread that solves it; per-thread solvers and messages by that thread.
    const fws_rk_problem *p
    fws_rk_solver *solvers  # n_threads, set up before the parallel region
    const double *b         # N x n_b
    const double *c         # N x n_c (NULL when n_c = 0)
    const double *y0        # N x n_y, or one n_y shared (y0_stride 0)
    Py_ssize_t y0_stride
    double *Y               # N x n_out x n_y
    int *status             # N
    int64_t *counters       # N x _N_COUNTERS
    Py_ssize_t *first_bad   # n_threads: the lowest failed vehicle each thread solved (N: none)
    char *msgs              # n_threads x FWS_RK_ERR_LEN: that vehicle's message


cdef void _batch_one(rk_batch *bt, Py_ssize_t i, int tid) noexcept nogil:
    cdef const fws_kernel *k = bt.p.k
    cdef fws_rk_solver *s = &bt.solvers[tid]
    cdef Py_ssize_t n_val = bt.p.n_out * k.n_y, j
    cdef double *Y = bt.Y + i * n_val
    cdef fws_rk_stats st
    cdef int rc = fws_rk_solve_one(s, bt.b + i * k.n_b, bt.c + i * k.n_c if bt.c != NULL else NULL,
                                   bt.y0 + i * bt.y0_stride, Y, &st)
    bt.status[i] = rc
    _counters(&st, bt.counters + i * _N_COUNTERS)
    if rc == FWS_RK_OK:
        return
    for j in range(n_val):  # the whole vehicle is marked, not half of it
        Y[j] = NAN
    if i < bt.first_bad[tid]:
        bt.first_bad[tid] = i
        snprintf(bt.msgs + tid * FWS_RK_ERR_LEN, FWS_RK_ERR_LEN, "%s", s.err)


cdef void _solve_batch(rk_batch *bt, Py_ssize_t N, int n_threads) noexcept nogil:
    cdef Py_ssize_t i
    if n_threads <= 1:
        for i in range(N):
            _batch_one(bt, i, 0)
    else:
        for i in prange(N, schedule="dynamic", chunksize=1, num_threads=n_threads):
            _batch_one(bt, i, threadid())


def _array(x, str name, shape):
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: must be finite")
    return a


cdef class Solver:
    """One DOP853 problem (model, input table, output times, breakpoints, tolerances), any number of vehicles.

    ``rtol``/``atol`` are the local error test's (the backend passes the delivered-error targets times
    ``local_safety``); ``max_steps`` is the budget of the whole run (accepted and rejected steps);
    ``h_max`` the largest step (0: none); ``first_step`` the first step of every segment (0: estimated,
    Hairer's starting step). The input table and output times are kept as given
    (float64 C-contiguous arrays are not copied). Not for two threads at once; a batch uses
    work arrays per thread.

    Examples
    --------
    >>> import numpy as np
    >>> import fwsens
    >>> from fwsens.solvers._rk import Solver
    >>> m = fwsens.load_model("bicycle_nonlinear")
    >>> s = Solver(m.capsule(), [0.0], [[0.07]], np.linspace(0.0, 3.0, 301), rtol=1e-9, atol=1e-11)
    >>> y, stats = s.solve(m.params_vector(None), [80 / 3.6], np.zeros(m.n_y))
    >>> y.shape, stats["rhs_evals"] == 12 * stats["steps"] + 3 * stats["dense_steps"] + 2
    ((301, 26), True)
    """

    cdef fws_rk_problem p
    cdef fws_rk_solver s
    cdef bint busy
    cdef object keep
    cdef readonly Py_ssize_t n_out
    cdef readonly int n_y

    def __cinit__(self, capsule, input_times, input_values, t_out, *, double rtol, double atol,
                  long max_steps=100000, breakpoints=None, double h_max=0.0, double first_step=0.0):
        cdef const fws_kernel *k = kernel_from_capsule(capsule)
        if not (rtol >= 0.0 and atol > 0.0):
            raise ValueError(f"rtol, atol: must be >= 0 and > 0 (the sensitivities start at 0), got {rtol}, {atol}")
        if max_steps < 1:
            raise ValueError(f"max_steps: must be >= 1, got {max_steps}")
        if not h_max >= 0.0:
            raise ValueError(f"h_max: must be >= 0 (0 = unlimited), got {h_max}")
        if not first_step >= 0.0:
            raise ValueError(f"first_step: must be >= 0 (0 = estimated), got {first_step}")
        tin = np.ascontiguousarray(input_times, dtype=np.float64)
        if tin.ndim != 1 or tin.shape[0] < 1 or not np.isfinite(tin).all() or (np.diff(tin) < 0).any():
            raise ValueError("input_times: expected finite non-decreasing times, shape (n_k,) with n_k >= 1")
        vin = _array(input_values, "input_values", (tin.shape[0], k.n_u)).reshape(-1)
        tv = np.ascontiguousarray(t_out, dtype=np.float64)
        if tv.ndim != 1 or tv.shape[0] < 1 or not np.isfinite(tv).all() or (np.diff(tv) <= 0).any():
            raise ValueError("t_out: expected finite strictly increasing times, shape (n_out,) with n_out >= 1")
        bp = np.empty(0) if breakpoints is None else np.ascontiguousarray(breakpoints, dtype=np.float64).reshape(-1)
        t_first, t_last = float(tv[0]), float(tv[tv.shape[0] - 1])
        if bp.size and not (np.isfinite(bp).all() and (np.diff(bp) > 0).all() and bp.min() > t_first
                            and bp.max() < t_last):
            raise ValueError("breakpoints: must be strictly increasing and strictly inside "
                             f"(t_out[0], t_out[-1]) = ({t_first:g}, {t_last:g})")
        ends = np.append(bp, t_last)
        cdef const double[::1] tin_v = tin, vin_v = vin, tv_v = tv, ends_v = ends
        self.keep = (capsule, tin, vin, tv, ends)
        self.n_out = tv.shape[0]
        self.n_y = k.n_y
        self.p.k = k
        self.p.rtol = rtol
        self.p.atol = atol
        self.p.h_max = h_max
        self.p.h0 = first_step
        self.p.max_steps = max_steps
        self.p.inp.t = &tin_v[0]
        self.p.inp.v = &vin_v[0] if k.n_u > 0 else NULL
        self.p.inp.n = <int>tin.shape[0]
        self.p.inp.n_u = k.n_u
        self.p.t_out = &tv_v[0]
        self.p.n_out = tv.shape[0]
        self.p.ends = &ends_v[0]
        self.p.n_seg = <int>ends.shape[0]
        if fws_rk_init(&self.s, &self.p) != FWS_RK_OK:
            raise MemoryError(self.s.err.decode(errors="replace"))

    def __dealloc__(self):
        fws_rk_free(&self.s)

    def solve(self, b, c, y0, out=None):
        """Integrate one vehicle: ``(Y (n_out, n_y), stats)``; RKError when it fails (the message says why)."""
        cdef const fws_kernel *k = self.p.k
        bv = _array(b, "b", (k.n_b,))
        cv = _array(c, "c", (k.n_c,))
        yv = _array(y0, "y0", (k.n_y,))
        Y = out_array(out, (self.n_out, k.n_y))
        cdef const double[::1] b_v = bv, c_v = cv, y_v = yv
        cdef double[:, ::1] Y_v = Y
        cdef double dummy = 0.0
        cdef const double *bp = &b_v[0] if k.n_b > 0 else &dummy
        cdef const double *cp = &c_v[0] if k.n_c > 0 else NULL
        cdef fws_rk_stats st
        cdef int rc
        if self.busy:
            raise RuntimeError("Solver.solve: this solver is already solving in another thread; use one per thread")
        self.busy = 1
        try:
            with nogil:
                rc = fws_rk_solve_one(&self.s, bp, cp, &y_v[0], &Y_v[0, 0], &st)
        finally:
            self.busy = 0
        if rc != FWS_RK_OK:
            raise RKError(self.s.err.decode(errors="replace"))
        return Y, _stats_dict(&st)

    def solve_batch(self, b, c, y0, out=None, int n_threads=1):
        """Integrate the vehicles in the rows of ``b`` (N, n_b) and ``c`` (N, n_c) from ``y0`` ((n_y,) or
        (N, n_y)) on ``n_threads`` OpenMP threads: ``(Y (N, n_out, n_y), status (N,), message, counters)``.

        A failed vehicle's rows are NaN and its status negative; ``message`` is the lowest failed vehicle's
        ("" when none failed); ``counters`` (N, len(BATCH_COUNTERS)) int64.
        """
        cdef const fws_kernel *k = self.p.k
        cdef int n_y = k.n_y
        bv, cv, yv, Y, status, counters = batch_arguments(b, c, y0, out, n_threads, n_b=k.n_b, n_c=k.n_c, n_y=n_y,
                                                          n_out=self.n_out, n_counters=_N_COUNTERS)
        cdef Py_ssize_t N = bv.shape[0]
        if N == 0:
            return Y, status, "", counters
        cdef int nthreads = <int>min(n_threads, N, max(1, openmp.omp_get_num_procs()))
        cdef double dummy = 0.0
        cdef const double[:, ::1] b_v = bv
        cdef const double[:, ::1] c_v = cv
        cdef const double[::1] y_flat = yv.reshape(-1)
        cdef double[:, :, ::1] Y_v = Y
        cdef int[::1] st_v = status
        cdef int64_t[:, ::1] cnt_v = counters
        cdef rk_batch bt
        cdef Py_ssize_t t, lowest
        cdef int ready = 0
        memset(&bt, 0, sizeof(rk_batch))
        bt.p = &self.p
        bt.b = &b_v[0, 0] if k.n_b > 0 else &dummy
        bt.c = &c_v[0, 0] if k.n_c > 0 else NULL
        bt.y0 = &y_flat[0]
        bt.y0_stride = n_y if yv.ndim == 2 else 0
        bt.Y = &Y_v[0, 0, 0]
        bt.status = &st_v[0]
        bt.counters = &cnt_v[0, 0]
        bt.solvers = <fws_rk_solver *>calloc(nthreads, sizeof(fws_rk_solver))
        bt.first_bad = <Py_ssize_t *>calloc(nthreads, sizeof(Py_ssize_t))
        bt.msgs = <char *>calloc(nthreads, FWS_RK_ERR_LEN)
        try:
            if bt.solvers == NULL or bt.first_bad == NULL or bt.msgs == NULL:
                raise MemoryError(f"dop853 batch: cannot allocate the work space of {nthreads} thread(s)")
            for t in range(nthreads):
                if fws_rk_init(&bt.solvers[t], &self.p) != FWS_RK_OK:
                    raise MemoryError(bt.solvers[t].err.decode(errors="replace"))
                ready += 1
                bt.first_bad[t] = N
            with nogil:
                _solve_batch(&bt, N, nthreads)
            lowest = 0
            for t in range(1, nthreads):
                if bt.first_bad[t] < bt.first_bad[lowest]:
                    lowest = t
            message = ("" if bt.first_bad[lowest] == N
                       else (bt.msgs + lowest * FWS_RK_ERR_LEN).decode(errors="replace"))
        finally:
            if bt.solvers != NULL:
                for t in range(ready):
                    fws_rk_free(&bt.solvers[t])
            free(bt.solvers)
            free(bt.first_bad)
            free(bt.msgs)
        return Y, status, message, counters


cdef extern from "fwsens_adjoint.h" nogil:
    ctypedef struct fws_adj_problem:
        const fws_kernel *k
        double rtol, atol
        long max_steps
        fws_input inp
        fws_input ref
        const double *W
        const double *pT
        double t0
        const double *ends
        int n_seg
    ctypedef struct fws_adj_solver:
        char err[1024]
        long n_steps
    int fws_adj_solve(fws_adj_solver *s, const fws_adj_problem *p, const double *b, const double *c,
                      const double *z0, double *J, double *grad, fws_rk_stats *fst, fws_rk_stats *bst,
                      int value_only)
    int fws_fwd_solve(fws_adj_solver *s, const fws_adj_problem *p, const double *b, const double *c,
                      const double *z0, double *J, double *grad, fws_rk_stats *st)
    void fws_adj_free(fws_adj_solver *s)


MODES = ("adjoint", "forward", "value")


def adjoint(capsule, b, c, z0, input_times, input_values, double t0, ends, W, p, ref_times, ref_values, *,
            double rtol, double atol, long max_steps=100000, str mode="adjoint"):
    """J = int (z - z_ref)^T W (z - z_ref) dt + p^T z(T) of one vehicle and dJ/db
    (fwsens/include/fwsens_adjoint.h): ``(J, grad (n_b,), forward stats, backward stats)``.

    ``mode``: "adjoint" (the states forward, the adjoint backward), "forward" (direct differentiation: the
    coupled system with J's quadratures, one pass; its stats are the forward ones, the backward ones empty) or
    "value" (J from the states alone; the gradient is NaN).

    ``ends``: the segment ends (input breakpoints and reference times strictly inside, then T, increasing);
    ``ref_times`` (n_r,) / ``ref_values`` (n_r, n_z) a piecewise-linear reference (n_r = 0: none).
    ``rtol``/``atol`` are both passes' local error test. Arguments are checked here; RKError when a pass
    fails (the message says which and why).
    """
    cdef const fws_kernel *k = kernel_from_capsule(capsule)
    cdef int n_z = k.n_z, n_b = k.n_b
    if mode not in MODES:
        raise ValueError(f"mode: {mode!r} is not one of {MODES}")
    cdef int which = MODES.index(mode)
    if not (rtol >= 0.0 and atol > 0.0):
        raise ValueError(f"rtol, atol: must be >= 0 and > 0, got {rtol}, {atol}")
    if max_steps < 1:
        raise ValueError(f"max_steps: must be >= 1, got {max_steps}")
    bv = _array(b, "b", (n_b,))
    cv = _array(c, "c", (k.n_c,))
    zv = _array(z0, "z0", (n_z,))
    tin = np.ascontiguousarray(input_times, dtype=np.float64)
    if tin.ndim != 1 or tin.shape[0] < 1 or not np.isfinite(tin).all() or (np.diff(tin) < 0).any():
        raise ValueError("input_times: expected finite non-decreasing times, shape (n_k,) with n_k >= 1")
    vin = _array(input_values, "input_values", (tin.shape[0], k.n_u)).reshape(-1)
    ev = np.ascontiguousarray(ends, dtype=np.float64).reshape(-1)
    if ev.shape[0] < 1 or not np.isfinite(ev).all() or (np.diff(ev) <= 0).any() or not ev.min() > t0:
        raise ValueError(f"ends: expected finite strictly increasing times after t0 = {t0:g}")
    Wv = _array(W, "W", (n_z, n_z))
    pv = _array(p, "p", (n_z,))
    rt = np.ascontiguousarray(ref_times, dtype=np.float64).reshape(-1)
    rv = _array(ref_values, "ref_values", (rt.shape[0], n_z)).reshape(-1)
    if not np.isfinite(rt).all() or (np.diff(rt) < 0).any():
        raise ValueError("ref_times: expected finite non-decreasing times")
    cdef const double[::1] b_v = bv, c_v = cv, z_v = zv, tin_v = tin, vin_v = vin, e_v = ev
    cdef const double[:, ::1] W_v = Wv
    cdef const double[::1] p_v = pv
    cdef double dummy = 0.0
    cdef double[::1] rt_v = np.append(rt, 0.0), rv_v = np.append(rv, 0.0)  # (a valid address when empty)
    grad = np.zeros(n_b)
    cdef double[::1] g_v = np.append(grad, 0.0)
    cdef fws_adj_problem prob
    cdef fws_adj_solver s
    cdef fws_rk_stats fst, bst
    cdef double J = 0.0
    cdef int rc
    memset(&prob, 0, sizeof(prob))
    prob.k = k
    prob.rtol = rtol
    prob.atol = atol
    prob.max_steps = max_steps
    prob.inp.t = &tin_v[0]
    prob.inp.v = &vin_v[0] if k.n_u > 0 else NULL
    prob.inp.n = <int>tin.shape[0]
    prob.inp.n_u = k.n_u
    prob.ref.t = &rt_v[0]
    prob.ref.v = &rv_v[0]
    prob.ref.n = <int>rt.shape[0]
    prob.ref.n_u = n_z
    prob.W = &W_v[0, 0]
    prob.pT = &p_v[0]
    prob.t0 = t0
    prob.ends = &e_v[0]
    prob.n_seg = <int>ev.shape[0]
    cdef const double *bp = &b_v[0] if n_b > 0 else &dummy
    cdef const double *cp = &c_v[0] if k.n_c > 0 else NULL
    memset(&bst, 0, sizeof(bst))
    with nogil:
        if which == 1:
            rc = fws_fwd_solve(&s, &prob, bp, cp, &z_v[0], &J, &g_v[0], &fst)
        else:
            rc = fws_adj_solve(&s, &prob, bp, cp, &z_v[0], &J, &g_v[0], &fst, &bst, which == 2)
    message = s.err.decode(errors="replace")
    stored = s.n_steps
    fws_adj_free(&s)
    if rc == FWS_RK_NOMEM:
        raise MemoryError(message)
    if rc != FWS_RK_OK:
        raise RKError(message)
    fstats = _stats_dict(&fst)
    fstats["stored_steps"] = stored
    grad = np.full(n_b, np.nan) if which == 2 else np.asarray(g_v[:n_b]).copy()
    return J, grad, fstats, _stats_dict(&bst)
