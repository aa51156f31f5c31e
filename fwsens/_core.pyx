# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False, cdivision=True
"""Compiled core shared by the backends: kernel capsules, input tables, exact propagator.

* ``CompiledSystem``: the coupled RHS and Jacobian with the input evaluated in C,
  for the scipy backends (one Python call per RHS evaluation, none inside it).
* ``exact_propagate``: the exact solution of a linear coupled system for
  piecewise-linear inputs, batched over vehicles (OpenMP), exploiting the block
  structure of the DDM propagator (see ``_exact_one``).
"""

from libc.math cimport fabs, ceil, log2, ldexp, isfinite
from libc.stdlib cimport malloc, free
from libc.stddef cimport ptrdiff_t
from libc.string cimport memset, memcpy
from cython.parallel cimport prange, threadid
cimport openmp

import numpy as np

from fwsens.kernel_api cimport (
    FWS_FN_A,
    FWS_FN_B,
    FWS_FN_F_BU,
    FWS_FN_F_BZ,
    FWS_FN_F_Z_SENS,
    FWS_FN_JAC,
    FWS_FN_RHS,
    FWS_KERNEL_ABI,
    FWS_N_FN,
    fws_fn,
    fws_fn_reads,
    fws_fn_size,
    fws_input,
    fws_input_eval,
    fws_input_eval_segment,
    fws_kernel,
    kernel_from_capsule,
    kernel_function_names,
)

cdef extern from "fwsens_exact.h":
    void fws_exact_step(int nz, int nb, int m, const double *E, const double *P, const double *Lt,
                        const double *x, const double *y, double *ynew) noexcept nogil
    void fws_transpose_L(int nz, int nb, int m, double *L, double *tmp) noexcept nogil
    void _propagators "fws_propagators"(int nz, int nb, int m, const double *At, const double *Ap, const double *G,
                                        double h, double *E, double *P, double *L, double *work) noexcept nogil
    int fws_exact_use_avx(int want) noexcept nogil
    int fws_avx
    void fws_exact_walk(int walk, int nz, int nb, int nu, const double *At, const double *Ap, const double *G,
                        double *E, double *P, double *Lt, ptrdiff_t n_store, const double *hval, const ptrdiff_t *sidx,
                        ptrdiff_t n_int, const double *u_start, const double *u_slope, const ptrdiff_t *out_slot,
                        const double *y0, double *out, double *xs, double *sv, double *sn, double *work,
                        double *last) noexcept nogil

KERNEL_ABI = FWS_KERNEL_ABI
fws_exact_use_avx(1)  # the AVX versions of the exact propagator's loops where the processor has AVX


def exact_avx(use=None):
    """Whether the exact propagator runs its AVX versions (x86-64 with AVX; the same bits as the others).

    ``use`` (for the tests and benchmarks) switches them off (False) or on (True, where available); returns
    whether they run. Not thread-safe: switch only while no :func:`exact_propagate` runs.
    """
    if use is not None:
        fws_exact_use_avx(1 if use else 0)
    return bool(fws_avx)
#: Names of the kernel functions, in the order of the generated function table.
KERNEL_FUNCTIONS = kernel_function_names()


def kernel_info(capsule):
    """Sizes and flags of the kernel in ``capsule`` as a dict."""
    cdef const fws_kernel *k = kernel_from_capsule(capsule)
    return {
        "model": k.model.decode(), "variant": k.variant.decode(),
        "n_z": k.n_z, "n_b": k.n_b, "n_u": k.n_u, "n_c": k.n_c, "n_y": k.n_y,
        "linear": bool(k.linear),
        "functions": tuple(n for i, n in enumerate(KERNEL_FUNCTIONS) if k.fn[i] != NULL),
    }


cdef int _function_index(const fws_kernel *k, str name) except -1:
    """The slot of kernel function ``name`` in the function table, refused when unknown or not generated."""
    if name not in KERNEL_FUNCTIONS:
        raise ValueError(f"kernel function {name!r}: accepted {', '.join(KERNEL_FUNCTIONS)}")
    cdef int which = KERNEL_FUNCTIONS.index(name)
    if k.fn[which] == NULL:
        raise ValueError(f"kernel function {name!r} is not generated for model {k.model.decode()} (its model.json "
                         "says why: linear models only, or a model file with second_order=False)")
    return which


def call_kernel(capsule, str name, double t, y, b, c, u):
    """Evaluate kernel function ``name`` of the kernel in ``capsule``: a new flat array (row-major).

    The one accessor for every generated model: sizes come from the generated
    function table (``fws_fn_size``/``fws_fn_reads``), never from per-model code.
    """
    cdef const fws_kernel *k = kernel_from_capsule(capsule)
    cdef int which = _function_index(k, name)
    cdef long reads = fws_fn_reads(k, which)
    cdef const double[::1] yv = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
    cdef const double[::1] bv = np.ascontiguousarray(b, dtype=np.float64).reshape(-1)
    cdef const double[::1] cv = np.ascontiguousarray(c, dtype=np.float64).reshape(-1)
    cdef const double[::1] uv = np.ascontiguousarray(u, dtype=np.float64).reshape(-1)
    if yv.shape[0] < reads or bv.shape[0] != k.n_b or cv.shape[0] != k.n_c or uv.shape[0] != k.n_u:
        raise ValueError(
            f"{k.model.decode()}.{name}: expected y of length {reads}, b {k.n_b}, c {k.n_c}, u {k.n_u}; "
            f"got {yv.shape[0]}, {bv.shape[0]}, {cv.shape[0]}, {uv.shape[0]}"
        )
    out = np.empty(fws_fn_size(k, which), dtype=np.float64)
    cdef double[::1] ov = out
    cdef double dummy = 0.0  # a valid address for zero-length arrays (n_u = 0, empty outputs)
    k.fn[which](t, &yv[0] if yv.shape[0] else &dummy, &bv[0] if bv.shape[0] else &dummy,
                &cv[0] if cv.shape[0] else &dummy, &uv[0] if uv.shape[0] else &dummy,
                &ov[0] if ov.shape[0] else &dummy)
    return out


def call_kernel_many(capsule, str name, t, y, b, c, u, int n_threads=1):
    """Kernel function ``name`` at every row: times ``t`` (n,), states ``y`` (n, at least what it reads), inputs
    ``u`` (n, n_u), one vehicle ``b``, ``c``; a new array (n, size), row-major per row. The loop runs in C, on
    ``n_threads`` OpenMP threads for long arrays (the kernels are pure functions): the outputs along a run of a
    million samples cost no Python per sample."""
    cdef const fws_kernel *k = kernel_from_capsule(capsule)
    cdef int which = _function_index(k, name)
    cdef long reads = fws_fn_reads(k, which)
    cdef const double[::1] tv = np.ascontiguousarray(t, dtype=np.float64).reshape(-1)
    cdef Py_ssize_t n = tv.shape[0]
    cdef const double[:, ::1] yv = np.ascontiguousarray(y, dtype=np.float64).reshape(n, -1)
    cdef const double[::1] bv = np.ascontiguousarray(b, dtype=np.float64).reshape(-1)
    cdef const double[::1] cv = np.ascontiguousarray(c, dtype=np.float64).reshape(-1)
    cdef const double[:, ::1] uv = np.ascontiguousarray(u, dtype=np.float64).reshape(n, k.n_u)
    if yv.shape[1] < reads or bv.shape[0] != k.n_b or cv.shape[0] != k.n_c:
        raise ValueError(f"{k.model.decode()}.{name}: expected rows of y of length {reads}, b {k.n_b}, c {k.n_c}; "
                         f"got {yv.shape[1]}, {bv.shape[0]}, {cv.shape[0]}")
    cdef long size = fws_fn_size(k, which)
    out = np.empty((n, size), dtype=np.float64)
    cdef double[:, ::1] ov = out
    cdef double dummy[1]
    cdef Py_ssize_t i
    if n == 0 or size == 0:
        return out
    cdef const double *bp = &bv[0] if bv.shape[0] else dummy
    cdef const double *cp = &cv[0] if cv.shape[0] else dummy
    cdef int threads = <int>max(1, min(n_threads, openmp.omp_get_num_procs(), n // 4096 + 1))
    cdef fws_fn fn = k.fn[which]
    cdef bint has_y = yv.shape[1] > 0
    cdef bint has_u = uv.shape[1] > 0
    if threads == 1:
        with nogil:
            for i in range(n):
                fn(tv[i], &yv[i, 0] if has_y else dummy, bp, cp, &uv[i, 0] if has_u else dummy, &ov[i, 0])
    else:
        for i in prange(n, nogil=True, schedule="static", num_threads=threads):
            fn(tv[i], &yv[i, 0] if has_y else dummy, bp, cp, &uv[i, 0] if has_u else dummy, &ov[i, 0])
    return out


cdef class CompiledSystem:
    """Coupled RHS ``y' = F(t, y)`` of one vehicle with its input table, callable from Python.

    The input is looked up in C at every call; ``rhs`` and ``jac`` return new arrays
    (as scipy's integrators expect).
    """

    cdef const fws_kernel *k
    cdef object _keep
    cdef double[::1] b, c, t_in, v_in, ubuf
    cdef fws_input inp
    cdef double lo, hi
    cdef public long n_rhs, n_jac

    def __init__(self, capsule, b, c, input_times, input_values):
        self.k = kernel_from_capsule(capsule)
        self._keep = capsule
        self.b = np.ascontiguousarray(b, dtype=np.float64)
        self.c = np.ascontiguousarray(c, dtype=np.float64)
        self.t_in = np.ascontiguousarray(input_times, dtype=np.float64)
        self.v_in = np.ascontiguousarray(input_values, dtype=np.float64).reshape(-1)
        if self.b.shape[0] != self.k.n_b or self.c.shape[0] != self.k.n_c:
            raise ValueError("design variable / fixed parameter vector has the wrong length")
        if self.v_in.shape[0] != self.t_in.shape[0] * self.k.n_u or self.t_in.shape[0] < 1:
            raise ValueError("input table: values must have shape (len(times), n_u), len(times) >= 1")
        self.ubuf = np.zeros(max(self.k.n_u, 1))
        self.inp.t = &self.t_in[0]
        self.inp.v = &self.v_in[0]
        self.inp.n = self.t_in.shape[0]
        self.inp.n_u = self.k.n_u
        self.n_rhs = 0
        self.n_jac = 0
        self.lo = -np.inf
        self.hi = np.inf

    def set_segment(self, double lo, double hi):
        """Integrate between breakpoints lo and hi: beyond them the input's end pieces are extended."""
        self.lo, self.hi = lo, hi

    cdef const double[::1] _y(self, y) except *:
        cdef const double[::1] yv = np.ascontiguousarray(y, dtype=np.float64)
        if yv.shape[0] != self.k.n_y:
            raise ValueError(f"y: expected {self.k.n_y} values (the coupled state), got {yv.shape[0]}")
        return yv

    def rhs(self, double t, y):
        cdef const double[::1] yv = self._y(y)
        out = np.empty(self.k.n_y)
        cdef double[::1] ov = out
        fws_input_eval_segment(&self.inp, t, self.lo, self.hi, &self.ubuf[0])
        self.k.fn[FWS_FN_RHS](t, &yv[0], &self.b[0], &self.c[0], &self.ubuf[0], &ov[0])
        self.n_rhs += 1
        return out

    def jac(self, double t, y):
        if self.k.fn[FWS_FN_JAC] == NULL:
            raise ValueError(f"model {self.k.model.decode()} has no coupled Jacobian (built with second_order=False)")
        cdef const double[::1] yv = self._y(y)
        out = np.empty((self.k.n_y, self.k.n_y))
        cdef double[:, ::1] ov = out
        fws_input_eval_segment(&self.inp, t, self.lo, self.hi, &self.ubuf[0])
        self.k.fn[FWS_FN_JAC](t, &yv[0], &self.b[0], &self.c[0], &self.ubuf[0], &ov[0, 0])
        self.n_jac += 1
        return out


# ---------------------------------------------------------------------------
# Exact propagator for linear coupled systems.
#
# For a linear model the coupled DDM system splits, per design variable j, into
#     z'   = A  z + B u
#     s_j' = A' s_j + C_j z + D_j u        (A' = A unless a printed form replaces it)
# With the input linear on a step, u = u_k + sigma_k (t - t_k), the augmented
# state x = [z; u; sigma] obeys x' = Atil x, and one step of length h is
#     x_{k+1} = E x_k,   s_j,{k+1} = P' s_j,k + L_j x_k
# with [[E, 0], [L_j, P']] = expm(h [[Atil, 0], [G_j, A']]), G_j = [C_j D_j 0].
# E, P', L_j are computed by scaling and squaring of the Taylor series on the
# blocks (never the full n_y x n_y matrix), once per stored step length (the
# caller bounds their number by memory), and when needed for a step whose length
# is not stored. Sizes and offsets that grow with the grid are Py_ssize_t: a C
# int wrapped at ~51 M propagators.
# ---------------------------------------------------------------------------

# The propagators are computed in C (fwsens_exact.h: fws_propagators), with constant block sizes for the common
# model shape so that the compiler unrolls the block products.


cdef inline Py_ssize_t _prop_doubles(Py_ssize_t nz, Py_ssize_t nb, Py_ssize_t m) noexcept nogil:
    """Doubles of one stored propagator (E, P', L)."""
    return m * m + nz * nz + nb * nz * m


cdef Py_ssize_t _scratch_doubles(Py_ssize_t nz, Py_ssize_t nb, Py_ssize_t nu, Py_ssize_t ny,
                                 Py_ssize_t n_store) noexcept nogil:
    """Doubles of one thread's scratch for n_store stored propagators (see _exact_one's layout)."""
    cdef Py_ssize_t m = nz + 2 * nu
    cdef Py_ssize_t prop = _prop_doubles(nz, nb, m)
    return (nz * nz + nz * nu + nb * nz * nz + nb * nz * nu + ny + nu + m * m + nz * nz + nb * nz * m
            + (n_store + 1) * prop            # the stored ones, and one computed when needed
            + 2 * m + 2 * ny + 2 * prop + nz * m + ny + 16)


def exact_scratch_size(capsule, Py_ssize_t n_store):
    """Doubles of scratch one thread of :func:`exact_propagate` uses with ``n_store`` stored propagators."""
    cdef const fws_kernel *k = kernel_from_capsule(capsule)
    if n_store < 0:
        raise ValueError(f"n_store = {n_store}: accepted a count >= 0")
    return _scratch_doubles(k.n_z, k.n_b, k.n_u, k.n_y, n_store)


cdef int _exact_one(const fws_kernel *k, const double *b, const double *c,
                    Py_ssize_t n_int, const double *hval, const Py_ssize_t *stored, Py_ssize_t n_store,
                    const Py_ssize_t *sidx,
                    const double *u_start, const double *u_slope, const Py_ssize_t *out_slot,
                    const double *y0, double *out, Py_ssize_t n_out, double *scratch, int walk) noexcept nogil:
    """Exact solution for one vehicle on the merged grid; writes out (n_out x n_y).

    Returns the first output row holding a non-finite value, or -1 (checked while the row is in cache:
    a separate pass over a batch's output cost half as much as solving it).
    """
    cdef int nz = k.n_z, nb = k.n_b, nu = k.n_u, ny = k.n_y
    cdef int m = nz + 2 * nu
    cdef int i, j, q
    cdef Py_ssize_t ps
    cdef Py_ssize_t sE = <Py_ssize_t>m * m, sP = <Py_ssize_t>nz * nz, sL = <Py_ssize_t>nb * nz * m
    cdef double *Am = scratch                 # nz x nz: df/dz
    cdef double *Bm = Am + nz * nz            # nz x nu: df/du
    cdef double *Fz = Bm + nz * nu            # nb x nz x nz: d f_b[:, j]/dz (C_j)
    cdef double *Fu = Fz + nb * nz * nz       # nb x nz x nu: d f_b[:, j]/du (D_j)
    cdef double *zero = Fu + nb * nz * nu     # ny
    cdef double *ue = zero + ny               # nu
    cdef double *At = ue + nu                 # m x m
    cdef double *Ap = At + m * m              # nz x nz: f_z of the sensitivity equations (A')
    cdef double *G = Ap + nz * nz             # nb x nz x m
    cdef double *E = G + nb * nz * m          # (n_store + 1) x m x m; the last: a step computed when needed
    cdef double *P = E + (n_store + 1) * sE   # (n_store + 1) x nz x nz
    cdef double *L = P + (n_store + 1) * sP   # (n_store + 1) x nb x nz x m
    cdef double *xs = L + (n_store + 1) * sL  # m: x, when it does not fit on the stack
    cdef double *xn = xs + m                  # m (unused)
    cdef double *sv = xn + m                  # ny: current coupled state
    cdef double *sn = sv + ny                 # ny: next coupled state
    cdef double *work = sn + ny               # fws_propagators' (2 prop + nz m doubles)
    cdef double *last = work + 2 * (sE + sP + sL) + nz * m  # ny: the final state
    memset(zero, 0, ny * sizeof(double))
    memset(ue, 0, nu * sizeof(double))
    # the blocks come from their generated kernels (constant for a linear model)
    k.fn[FWS_FN_A](0.0, zero, b, c, ue, Am)
    k.fn[FWS_FN_B](0.0, zero, b, c, ue, Bm)
    k.fn[FWS_FN_F_Z_SENS](0.0, zero, b, c, ue, Ap)
    k.fn[FWS_FN_F_BZ](0.0, zero, b, c, ue, Fz)
    k.fn[FWS_FN_F_BU](0.0, zero, b, c, ue, Fu)
    memset(At, 0, m * m * sizeof(double))
    for i in range(nz):
        for q in range(nz):
            At[i * m + q] = Am[i * nz + q]
        for q in range(nu):
            At[i * m + nz + q] = Bm[i * nu + q]
    for q in range(nu):
        At[(nz + q) * m + nz + nu + q] = 1.0
    memset(G, 0, nb * nz * m * sizeof(double))
    for j in range(nb):
        for i in range(nz):
            for q in range(nz):
                G[(j * nz + i) * m + q] = Fz[(j * nz + i) * nz + q]
            for q in range(nu):
                G[(j * nz + i) * m + nz + q] = Fu[(j * nz + i) * nu + q]
    for ps in range(n_store):  # L is kept transposed, as the step reads it (fwsens_exact.h)
        _propagators(nz, nb, m, At, Ap, G, hval[stored[ps]], E + ps * sE, P + ps * sP, L + ps * sL, work)
        fws_transpose_L(nz, nb, m, L + ps * sL, work)
    if out_slot[0] >= 0:
        memcpy(out + out_slot[0] * ny, y0, ny * sizeof(double))
    # the grid walk is C (fwsens_exact.h): compile-time sizes for the shipped models' shape
    fws_exact_walk(walk, nz, nb, nu, At, Ap, G, E, P, L, <ptrdiff_t>n_store, hval, <const ptrdiff_t *>sidx,
                   <ptrdiff_t>n_int, u_start, u_slope, <const ptrdiff_t *>(out_slot + 1), y0, out, xs, sv, sn, work,
                   last)
    # Non-finite values are absorbing: every step multiplies every entry of x (and of each column of S) by a
    # propagator entry, and inf * 0 and NaN * 0 are NaN, so a value that ever left the finite numbers leaves
    # one in the last state (in its z or its S column). One check per vehicle, then a scan only when it fails
    # (a check of every output value cost 20% of the solve: a chain of dependent adds).
    cdef double probe = 0.0
    for i in range(ny):
        probe = probe + (last[i] - last[i]) + (y0[i] - y0[i])
    if probe == 0.0:
        return -1
    cdef Py_ssize_t row
    for row in range(n_out):
        for i in range(ny):
            if not isfinite(out[row * ny + i]):
                return <int>row
    return n_out - 1 if n_out > 0 else -1


cdef class ExactGrid:
    """A linear model's kernel and a merged grid, checked once: what :func:`exact_propagate` needs besides the
    vehicles. A batch solved chunk by chunk (``reduce=``) builds one and calls :meth:`propagate` per chunk:
    the checks of the grid's indices and the conversion of its seven arrays cost ~8 us a call, which a chunk
    of 128 vehicles (~1 ms) paid every time.

    ``hval`` are the distinct step lengths of the merged grid; the propagators of ``hval[stored[s]]`` are
    stored (slot s), the others computed at every step that needs them: one thread's scratch is
    :func:`exact_scratch_size` ``(len(stored))`` doubles. The grid has ``len(sidx)`` steps; step k uses slot
    ``sidx[k]`` if ``sidx[k] >= 0``, else length ``hval[-1 - sidx[k]]``, and input ``u_start[k] + u_slope[k]
    (t - t_k)``; ``out_slot[k]`` is the output row (of ``n_out``) of grid point k, or -1, and every output row
    is exactly one grid point's. The index arrays are copied (checked once, they must not change); the others
    are kept, not copied.
    """

    cdef const fws_kernel *k
    cdef object _keep
    cdef const double[::1] hval
    cdef const Py_ssize_t[::1] stored, sidx, out_slot
    cdef const double[:, ::1] u_start, u_slope
    cdef readonly Py_ssize_t n_out

    def __init__(self, capsule, const double[::1] hval, const Py_ssize_t[::1] stored, const Py_ssize_t[::1] sidx,
                 const double[:, ::1] u_start, const double[:, ::1] u_slope, const Py_ssize_t[::1] out_slot,
                 Py_ssize_t n_out):
        cdef const fws_kernel *k = kernel_from_capsule(capsule)
        if not k.linear or k.fn[FWS_FN_F_BZ] == NULL or k.fn[FWS_FN_F_BU] == NULL:
            raise ValueError(f"model {k.model.decode()}: the exact backend needs a linear model")
        # the indices drive pointer arithmetic in the walk: copied, so that the ones checked here are the ones used
        stored, sidx, out_slot = np.array(stored, dtype=np.intp), np.array(sidx, dtype=np.intp), \
            np.array(out_slot, dtype=np.intp)
        cdef Py_ssize_t n_int = sidx.shape[0], n_h = hval.shape[0], n_store = stored.shape[0]
        if n_out < 0 or out_slot.shape[0] != n_int + 1 or u_start.shape[0] != n_int \
                or u_slope.shape[0] != n_int \
                or (k.n_u > 0 and (u_start.shape[1] != k.n_u or u_slope.shape[1] != k.n_u)):
            raise ValueError("exact_propagate: inconsistent array shapes")
        # indices drive pointer arithmetic in the walk: check them all before any write
        cdef Py_ssize_t j, r
        for j in range(n_store):
            if stored[j] < 0 or stored[j] >= n_h:
                raise ValueError(f"exact_propagate: stored[{j}] = {stored[j]} is not an index of hval ({n_h} lengths)")
        for j in range(n_int):
            if sidx[j] >= n_store or sidx[j] < -n_h:
                raise ValueError(f"exact_propagate: sidx[{j}] = {sidx[j]} is neither a slot of the {n_store} stored "
                                 f"propagators nor -1 - an index of hval ({n_h} lengths)")
        written = np.zeros(n_out, dtype=np.intp)
        cdef Py_ssize_t[::1] wv = written
        for j in range(n_int + 1):
            r = out_slot[j]
            if r >= n_out or r < -1:
                raise ValueError(f"exact_propagate: out_slot[{j}] = {r} is not a row of the {n_out} outputs")
            if r >= 0:
                wv[r] += 1
        for r in range(n_out):
            if wv[r] != 1:  # a row never written would be returned uninitialised
                if wv[r] == 0:
                    raise ValueError(f"exact_propagate: output row {r} is not written (no grid point has it)")
                raise ValueError(f"exact_propagate: output row {r} is written {wv[r]} times")
        self.k = k
        self._keep = capsule
        self.hval, self.stored, self.sidx, self.out_slot = hval, stored, sidx, out_slot
        self.u_start, self.u_slope = u_start, u_slope
        self.n_out = n_out

    def propagate(self, const double[:, ::1] b, const double[:, ::1] c, const double[:, ::1] y0,
                  double[:, :, ::1] out, int n_threads=0, *, int walk=0):
        """The exact coupled solution of each row of ``b``/``c`` (initial state the row of ``y0``) into ``out``
        (N, n_out, n_y); returns the first row whose solution holds a non-finite value, or -1. At most
        ``n_threads`` OpenMP threads run, and never more than the processors, in one parallel region over all
        rows (dynamic schedule). ``walk`` (for the tests) picks the compiled walk over the grid: 0 the one for
        the model's sizes, 1 the generic one (state in memory), 2 the state in registers with a runtime n_b
        (n_z = 2, n_u = 1 only); all give the same bits."""
        cdef Py_ssize_t N = b.shape[0], i
        cdef int *bad = <int *>malloc(<size_t>max(N, 1) * sizeof(int))
        if bad == NULL:
            raise MemoryError()
        try:
            self._run(b, c, y0, out, n_threads, walk, bad)
            for i in range(N):
                if bad[i] >= 0:
                    return i
            return -1
        finally:
            free(bad)

    cdef int _check(self, const double[:, ::1] b, const double[:, ::1] c, const double[:, ::1] y0,
                    double[:, :, ::1] out, int walk) except -1:
        cdef const fws_kernel *k = self.k
        if k == NULL:  # made by ExactGrid.__new__ without __init__
            raise ValueError("ExactGrid: not initialised (construct it with a kernel and a grid)")
        if b.shape[1] != k.n_b or c.shape[0] != b.shape[0] or c.shape[1] != k.n_c or y0.shape[0] != b.shape[0] \
                or y0.shape[1] != k.n_y or out.shape[0] != b.shape[0] or out.shape[1] != self.n_out \
                or out.shape[2] != k.n_y:
            raise ValueError("exact_propagate: inconsistent array shapes")
        if walk not in (0, 1, 2):
            raise ValueError(f"exact_propagate: walk = {walk}: accepted 0, 1 or 2")
        return 0

    cdef int _run(self, const double[:, ::1] b, const double[:, ::1] c, const double[:, ::1] y0,
                  double[:, :, ::1] out, int n_threads, int walk, int *bad) except -1:
        """Solve every row into out, bad[i]: the first non-finite output row of row i, or -1."""
        self._check(b, c, y0, out, walk)
        cdef const fws_kernel *k = self.k
        cdef Py_ssize_t N = b.shape[0], n_int = self.sidx.shape[0], n_h = self.hval.shape[0], n_out = self.n_out
        cdef Py_ssize_t n_store = self.stored.shape[0]
        cdef int nz = k.n_z, nb = k.n_b, nu = k.n_u, ny = k.n_y
        if N == 0:
            return 0
        cdef Py_ssize_t nscratch = _scratch_doubles(nz, nb, nu, ny, n_store)
        cdef Py_ssize_t i
        cdef int nthreads = 1
        if n_threads > 1 and N > 1:
            nthreads = <int>min(n_threads, N, max(1, openmp.omp_get_num_procs()))
        cdef double no_input = 0.0  # a valid address for the input pointers when there is no input (walked by += 0)
        cdef const double *us = &self.u_start[0, 0] if n_int > 0 and nu > 0 else &no_input
        cdef const double *ul = &self.u_slope[0, 0] if n_int > 0 and nu > 0 else &no_input
        cdef const Py_ssize_t *si = &self.sidx[0] if n_int > 0 else NULL
        cdef const double *hv = &self.hval[0] if n_h > 0 else NULL
        cdef const Py_ssize_t *st = &self.stored[0] if n_store > 0 else NULL
        cdef const Py_ssize_t *slots = &self.out_slot[0]
        cdef double *scratch = <double *>malloc(<size_t>nthreads * <size_t>nscratch * sizeof(double))
        if scratch == NULL:
            raise MemoryError(f"exact: cannot allocate {nthreads * nscratch * 8 / 1e6:.3g} MB of propagator scratch "
                              f"({nthreads} thread(s), {n_store} stored propagators)")
        try:
            if nthreads == 1:
                with nogil:
                    for i in range(N):
                        bad[i] = _exact_one(k, &b[i, 0], &c[i, 0], n_int, hv, st, n_store, si, us, ul, slots,
                                            &y0[i, 0], &out[i, 0, 0], n_out, scratch, walk)
            else:
                # dynamic, one vehicle at a time: a thread the OS deschedules (a shared machine) holds back one
                # vehicle, not its static half, and the threads finish a chunk of a reduce= batch (a region
                # each) at most one vehicle (~10 us) apart; taking a vehicle is one atomic add
                for i in prange(N, nogil=True, schedule="dynamic", chunksize=1, num_threads=nthreads):
                    bad[i] = _exact_one(k, &b[i, 0], &c[i, 0], n_int, hv, st, n_store, si, us, ul, slots,
                                        &y0[i, 0], &out[i, 0, 0], n_out, scratch + threadid() * nscratch, walk)
        finally:
            free(scratch)
        return 0


def exact_propagate(capsule, const double[:, ::1] b, const double[:, ::1] c, const double[::1] hval,
                    const Py_ssize_t[::1] stored, const Py_ssize_t[::1] sidx,
                    const double[:, ::1] u_start, const double[:, ::1] u_slope, const Py_ssize_t[::1] out_slot,
                    const double[:, ::1] y0, double[:, :, ::1] out, int n_threads=0, *, int walk=0):
    """Exact coupled solution for each row of ``b``/``c`` into ``out`` (N, n_out, n_y): the grid's arrays as
    for :class:`ExactGrid`, the rest as for :meth:`ExactGrid.propagate`. Returns an int array (N,): the first
    output row of each vehicle holding a non-finite value, or -1.
    """
    cdef ExactGrid grid = ExactGrid(capsule, hval, stored, sidx, u_start, u_slope, out_slot, out.shape[1])
    bad = np.empty(b.shape[0], dtype=np.intc)
    cdef int[::1] bv = bad
    grid._run(b, c, y0, out, n_threads, walk, &bv[0] if b.shape[0] > 0 else NULL)
    return bad
