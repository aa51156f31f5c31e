# cython: language_level=3, boundscheck=False, wraparound=False
"""SUNDIALS CVODES (Adams-Moulton) wrapper for the coupled state/sensitivity system.

``solve`` integrates one vehicle with CVODES's variable-step, variable-order
linear multistep Adams-Moulton method, driven by a generated model kernel (the
``fws_kernel`` capsule of ``fwsens_kernel.h``) and a piecewise-linear input
table evaluated in C (``fwsens_input.h``). Two formulations are offered:

* ``mode="coupled"``: the n_y = n_z (1 + n_b) coupled DDM system is one ODE;
  the sensitivities are ordinary states, inside the error test.
* ``mode="sens"``: the n_z states are the ODE and CVODES's forward sensitivity
  module (simultaneous corrector) carries the n_b sensitivities, also inside
  the error test.

The RHS, sensitivity RHS and Jacobian callbacks are C functions that read only
C data, so no Python code runs inside a step and the GIL is released around
every ``CVode`` call.

Written against SUNDIALS 6.4 (``SUNContext`` API; link ``-lsundials_cvodes``,
which bundles the serial vector, dense matrix/linear solver and the Newton and
fixed-point nonlinear solvers).
"""

from libc.math cimport isfinite
from libc.stdint cimport int64_t
from libc.stdio cimport snprintf
from libc.stdlib cimport free

import numpy as np

from fwsens.kernel_api cimport (
    FWS_FN_A,
    FWS_FN_F,
    FWS_FN_JAC,
    FWS_FN_RHS,
    FWS_KERNEL_ABI,
    fws_fn,
    fws_input,
    fws_input_eval,
    fws_input_eval_left,
    fws_kernel,
    kernel_from_capsule,
)

cdef extern from "sundials/sundials_config.h":
    const char *_SUNDIALS_VERSION "SUNDIALS_VERSION"

cdef extern from "sundials/sundials_types.h":
    ctypedef double sunrealtype
    ctypedef int64_t sunindextype
    int SUNTRUE

cdef extern from "sundials/sundials_context.h":
    cdef struct _SUNContext
    ctypedef _SUNContext *SUNContext
    int SUNContext_Create(void *comm, SUNContext *ctx)
    int SUNContext_Free(SUNContext *ctx)

cdef extern from "sundials/sundials_nvector.h":
    cdef struct _generic_N_Vector
    ctypedef _generic_N_Vector *N_Vector
    void N_VDestroy(N_Vector v)
    N_Vector *N_VCloneVectorArray(int count, N_Vector w)
    void N_VDestroyVectorArray(N_Vector *vs, int count)

cdef extern from "sundials/sundials_matrix.h":
    cdef struct _generic_SUNMatrix
    ctypedef _generic_SUNMatrix *SUNMatrix
    void SUNMatDestroy(SUNMatrix A)

cdef extern from "sundials/sundials_linearsolver.h":
    cdef struct _generic_SUNLinearSolver
    ctypedef _generic_SUNLinearSolver *SUNLinearSolver
    int SUNLinSolFree(SUNLinearSolver S)

cdef extern from "sundials/sundials_nonlinearsolver.h":
    cdef struct _generic_SUNNonlinearSolver
    ctypedef _generic_SUNNonlinearSolver *SUNNonlinearSolver
    int SUNNonlinSolFree(SUNNonlinearSolver NLS)

cdef extern from "nvector/nvector_serial.h":
    N_Vector N_VNew_Serial(sunindextype n, SUNContext ctx)
    int N_VEnableFusedOps_Serial(N_Vector v, int tf)
    double *NV_DATA_S(N_Vector v) nogil

cdef extern from "sunmatrix/sunmatrix_dense.h":
    SUNMatrix SUNDenseMatrix(sunindextype M, sunindextype N, SUNContext ctx)
    double *SM_COLUMN_D(SUNMatrix A, sunindextype j) nogil

cdef extern from "sunlinsol/sunlinsol_dense.h":
    SUNLinearSolver SUNLinSol_Dense(N_Vector y, SUNMatrix A, SUNContext ctx)

cdef extern from "sunnonlinsol/sunnonlinsol_fixedpoint.h":
    SUNNonlinearSolver SUNNonlinSol_FixedPoint(N_Vector y, int m, SUNContext ctx)
    SUNNonlinearSolver SUNNonlinSol_FixedPointSens(int count, N_Vector y, int m, SUNContext ctx)

cdef extern from "cvodes/cvodes.h":
    int CV_ADAMS, CV_NORMAL, CV_SIMULTANEOUS
    int CV_TSTOP_RETURN, CV_TOO_MUCH_WORK
    ctypedef int (*CVRhsFn)(sunrealtype t, N_Vector y, N_Vector ydot, void *ud) noexcept nogil
    ctypedef int (*CVSensRhsFn)(int Ns, sunrealtype t, N_Vector y, N_Vector ydot,
                                N_Vector *yS, N_Vector *ySdot, void *ud,
                                N_Vector tmp1, N_Vector tmp2) noexcept nogil
    ctypedef void (*CVErrHandlerFn)(int error_code, const char *module, const char *function,
                                    char *msg, void *ud) noexcept nogil
    void *CVodeCreate(int lmm, SUNContext ctx)
    int CVodeInit(void *mem, CVRhsFn f, sunrealtype t0, N_Vector y0)
    int CVodeReInit(void *mem, sunrealtype t0, N_Vector y0)
    int CVodeSStolerances(void *mem, sunrealtype rtol, sunrealtype atol)
    int CVodeSetErrHandlerFn(void *mem, CVErrHandlerFn ehfun, void *eh_data)
    int CVodeSetUserData(void *mem, void *ud)
    int CVodeSetMaxNumSteps(void *mem, long mxsteps)
    int CVodeSetMaxOrd(void *mem, int maxord)
    int CVodeSetMaxStep(void *mem, sunrealtype hmax)
    int CVodeSetStopTime(void *mem, sunrealtype tstop)
    int CVodeSetNonlinearSolver(void *mem, SUNNonlinearSolver NLS)
    int CVode(void *mem, sunrealtype tout, N_Vector yout, sunrealtype *tret, int itask) nogil
    int CVodeGetNumSteps(void *mem, long *n)
    int CVodeGetNumRhsEvals(void *mem, long *n)
    int CVodeGetNumErrTestFails(void *mem, long *n)
    int CVodeGetNumNonlinSolvIters(void *mem, long *n)
    int CVodeGetNumNonlinSolvConvFails(void *mem, long *n)
    int CVodeGetNumLinSolvSetups(void *mem, long *n)
    int CVodeGetLastOrder(void *mem, int *q)
    int CVodeGetLastStep(void *mem, sunrealtype *h)
    char *CVodeGetReturnFlagName(long flag)
    void CVodeFree(void **mem)
    int CVodeSensInit(void *mem, int Ns, int ism, CVSensRhsFn fS, N_Vector *yS0)
    int CVodeSensReInit(void *mem, int ism, N_Vector *yS0)
    int CVodeSensSStolerances(void *mem, sunrealtype rtolS, sunrealtype *atolS)
    int CVodeSetSensErrCon(void *mem, int errconS)
    int CVodeSetNonlinearSolverSensSim(void *mem, SUNNonlinearSolver NLS)
    int CVodeGetSens(void *mem, sunrealtype *tret, N_Vector *yS)
    int CVodeGetSensNumRhsEvals(void *mem, long *n)

cdef extern from "cvodes/cvodes_ls.h":
    ctypedef int (*CVLsJacFn)(sunrealtype t, N_Vector y, N_Vector fy, SUNMatrix J, void *ud,
                              N_Vector tmp1, N_Vector tmp2, N_Vector tmp3) noexcept nogil
    int CVodeSetLinearSolver(void *mem, SUNLinearSolver LS, SUNMatrix A)
    int CVodeSetJacFn(void *mem, CVLsJacFn jac)
    int CVodeGetNumJacEvals(void *mem, long *n)


SUNDIALS_VERSION = _SUNDIALS_VERSION.decode()

MODES = ("coupled", "sens")
NONLINEAR = ("fixedpoint", "newton")

cdef enum:
    _MSG_LEN = 512


class CVodeError(RuntimeError):
    """A CVODES call returned a failure flag, or the solution is not finite."""


ctypedef struct _udata:
    const fws_kernel *k
    const double *b
    const double *c
    fws_input inp
    double t_seg_end     # end of the current segment (a breakpoint or t_out[-1])
    double *u            # n_u
    double *ybuf         # n_y: packed [z; vec(S)] for the sensitivity RHS
    double *obuf         # n_y
    double *jbuf         # n_y * n_y, row-major kernel Jacobian
    int nonfinite        # an RHS produced a non-finite value (last seen at t_nonfinite)
    double t_nonfinite
    char msg[_MSG_LEN]


cdef inline void _input(_udata *ud, double t) noexcept nogil:
    # A segment is integrated as if its input had no discontinuity: at its end
    # (a breakpoint, where CVODES stops exactly) the limit from the left belongs
    # to it; the right-continuous value is used from the restart onwards.
    if t >= ud.t_seg_end:
        fws_input_eval_left(&ud.inp, t, ud.u)
    else:
        fws_input_eval(&ud.inp, t, ud.u)


cdef inline int _finite_or_flag(_udata *ud, const double *x, int n, double t) noexcept nogil:
    # A positive return is CVODES's "recoverable": it retries with a smaller
    # step, which is right for an overflow on an over-long trial step; a truly
    # non-finite RHS still ends in CV_*RHSFUNC_ERR, reported with this time.
    cdef int i
    for i in range(n):
        if not isfinite(x[i]):
            ud.nonfinite = 1
            ud.t_nonfinite = t
            return 1
    return 0


cdef int _rhs_coupled(sunrealtype t, N_Vector y, N_Vector ydot, void *user_data) noexcept nogil:
    cdef _udata *ud = <_udata *>user_data
    _input(ud, t)
    ud.k.fn[FWS_FN_RHS](t, NV_DATA_S(y), ud.b, ud.c, ud.u, NV_DATA_S(ydot))
    return _finite_or_flag(ud, NV_DATA_S(ydot), ud.k.n_y, t)


cdef int _rhs_states(sunrealtype t, N_Vector y, N_Vector ydot, void *user_data) noexcept nogil:
    cdef _udata *ud = <_udata *>user_data
    _input(ud, t)
    ud.k.fn[FWS_FN_F](t, NV_DATA_S(y), ud.b, ud.c, ud.u, NV_DATA_S(ydot))
    return _finite_or_flag(ud, NV_DATA_S(ydot), ud.k.n_z, t)


cdef int _rhs_sens(int Ns, sunrealtype t, N_Vector y, N_Vector ydot, N_Vector *yS,
                   N_Vector *ySdot, void *user_data, N_Vector tmp1, N_Vector tmp2) noexcept nogil:
    # ydot is not used: with the fixed-point simultaneous sensitivity solver
    # SUNDIALS 6.4 passes a vector that is not f(t, y). Going through the
    # coupled kernel->rhs also keeps sens mode identical to coupled mode for
    # kernel variants whose sensitivity equations use a printed A' != A.
    cdef _udata *ud = <_udata *>user_data
    cdef int nz = ud.k.n_z, nb = ud.k.n_b, i, j
    cdef const double *z = NV_DATA_S(y)
    cdef double *s
    for i in range(nz):
        ud.ybuf[i] = z[i]
    for j in range(nb):
        s = NV_DATA_S(yS[j])
        for i in range(nz):
            ud.ybuf[nz + i * nb + j] = s[i]
    _input(ud, t)
    ud.k.fn[FWS_FN_RHS](t, ud.ybuf, ud.b, ud.c, ud.u, ud.obuf)
    if _finite_or_flag(ud, ud.obuf + nz, nz * nb, t):
        return 1
    for j in range(nb):
        s = NV_DATA_S(ySdot[j])
        for i in range(nz):
            s[i] = ud.obuf[nz + i * nb + j]
    return 0


cdef inline int _fill_dense(_udata *ud, SUNMatrix J, int n, double t) noexcept nogil:
    # The kernel writes row-major, SUNDenseMatrix stores columns.
    cdef int i, j
    cdef double *col
    for j in range(n):
        col = SM_COLUMN_D(J, j)
        for i in range(n):
            col[i] = ud.jbuf[i * n + j]
    return _finite_or_flag(ud, ud.jbuf, n * n, t)


cdef int _jac_coupled(sunrealtype t, N_Vector y, N_Vector fy, SUNMatrix J, void *user_data,
                      N_Vector tmp1, N_Vector tmp2, N_Vector tmp3) noexcept nogil:
    cdef _udata *ud = <_udata *>user_data
    _input(ud, t)
    ud.k.fn[FWS_FN_JAC](t, NV_DATA_S(y), ud.b, ud.c, ud.u, ud.jbuf)
    return _fill_dense(ud, J, ud.k.n_y, t)


cdef int _jac_states(sunrealtype t, N_Vector y, N_Vector fy, SUNMatrix J, void *user_data,
                     N_Vector tmp1, N_Vector tmp2, N_Vector tmp3) noexcept nogil:
    # CVODES's simultaneous Newton corrector reuses the state iteration matrix
    # (I - gamma A) for the sensitivity block, so only A is needed here.
    cdef _udata *ud = <_udata *>user_data
    _input(ud, t)
    ud.k.fn[FWS_FN_A](t, NV_DATA_S(y), ud.b, ud.c, ud.u, ud.jbuf)
    return _fill_dense(ud, J, ud.k.n_z, t)


cdef void _err_handler(int error_code, const char *module, const char *function,
                       char *msg, void *eh_data) noexcept nogil:
    # Warnings (CV_WARNING > 0, e.g. "t + h = t") are dropped: only the failure
    # that explains a negative return flag is kept. Installing the handler also
    # stops CVODES from printing to stderr.
    cdef _udata *ud = <_udata *>eh_data
    if error_code < 0:
        snprintf(ud.msg, _MSG_LEN, "%s", msg)


cdef str _flag_name(int flag):
    cdef char *name = CVodeGetReturnFlagName(flag)
    if name == NULL:
        return f"flag {flag}"
    try:
        return name.decode(errors="replace")
    finally:
        free(name)


cdef int _check(int flag, str where, _udata *ud, t=None) except -1:
    if flag >= 0:
        return 0
    cdef str msg = ud.msg.decode(errors="replace")
    if ud.nonfinite:
        msg = f"{msg} (the model returned non-finite values at t={ud.t_nonfinite:g})".lstrip()
    at = "" if t is None else f" at t={t:g}"
    raise CVodeError(f"CVODES {where} failed{at} with {_flag_name(flag)}: {msg}")


cdef _as_vector(x, str name, Py_ssize_t n):
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim != 1 or a.shape[0] != n:
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite")
    return a


def solve(capsule, b, c, input_times, input_values, t_out, y0, *,
          double rtol, double atol, str mode="coupled", str nonlinear="fixedpoint",
          long max_steps=100000, int max_order=12, breakpoints=None, double h_max=0.0):
    """Integrate the coupled state/sensitivity system with CVODES Adams-Moulton.

    Parameters
    ----------
    capsule : PyCapsule
        ``"fwsens.kernel"`` capsule of a generated model (``K.capsule(variant)``).
    b : array_like, shape (n_b,)
        Design variables.
    c : array_like, shape (n_c,)
        Fixed parameters.
    input_times : array_like, shape (n_k,)
        Non-decreasing times of the piecewise-linear input table (a repeated time
        is a jump; end values are held outside the table).
    input_values : array_like, shape (n_k, n_u)
        Input values at `input_times`.
    t_out : array_like, shape (n_out,)
        Strictly increasing output times; integration starts at ``t_out[0]``.
    y0 : array_like, shape (n_y,)
        Initial coupled state ``[z; vec(S)]`` (row-major: state i, design
        variable j at ``n_z + i*n_b + j``) at ``t_out[0]``, in both modes.
    rtol, atol : float
        Scalar relative and absolute tolerances (>= 0), applied to the states
        and to every sensitivity.
    mode : {"coupled", "sens"}
        ``"coupled"`` integrates the n_y coupled system; ``"sens"`` integrates
        the n_z states and the sensitivities with CVODES's forward sensitivity
        module (simultaneous corrector, sensitivities in the error test).
    nonlinear : {"fixedpoint", "newton"}
        Corrector: fixed-point iteration, or Newton with a dense linear solver
        and the kernel's analytic Jacobian (``jac`` in coupled mode, ``A`` in
        sens mode).
    max_steps : int, optional
        Step budget of the whole run, every output interval and segment together
        (before each ``CVode`` call ``CVodeSetMaxNumSteps`` gets what is left of it).
        Exhausting it raises CVodeError naming max_steps (and CV_TOO_MUCH_WORK).
    max_order : int, optional
        Maximum Adams order, 1..12.
    breakpoints : array_like, optional
        Strictly increasing times strictly inside ``(t_out[0], t_out[-1])`` where
        the input has kinks or jumps. CVODES stops exactly at each one and is
        restarted there (order 1, fresh history); the segment before a breakpoint
        sees the input's left limit at it.
    h_max : float, optional
        Maximum step size; 0 means unlimited.

    Returns
    -------
    Y : ndarray, shape (n_out, n_y)
        Coupled solution at `t_out` (``Y[0] = y0``), same layout as `y0`.
    stats : dict
        Counters summed over segments: ``steps``, ``rhs_evals``,
        ``sens_rhs_evals`` (0 in coupled mode), ``error_test_fails``,
        ``nonlinear_iters``, ``nonlinear_conv_fails``, ``jac_evals`` (0 with
        fixed point), ``linear_setups``; ``last_order`` and ``last_step`` at the
        end, ``max_order_used`` over all outputs, ``segments``.

    Raises
    ------
    ValueError
        An argument has the wrong shape or value (the message names it).
    CVodeError
        A CVODES call failed (message: function, time, flag name and CVODES's
        own message), or the solution is not finite.
    """
    cdef const fws_kernel *k = kernel_from_capsule(capsule)
    cdef int n_z = k.n_z, n_b = k.n_b, n_y = k.n_y, n_u = k.n_u

    # ---- validation (before any SUNDIALS object exists) ----
    if mode not in MODES:
        raise ValueError(f"mode: {mode!r} is not one of {MODES}")
    if nonlinear not in NONLINEAR:
        raise ValueError(f"nonlinear: {nonlinear!r} is not one of {NONLINEAR}")
    if not rtol >= 0.0:
        raise ValueError(f"rtol: must be >= 0, got {rtol}")
    if not atol >= 0.0:
        raise ValueError(f"atol: must be >= 0, got {atol}")
    if not 1 <= max_order <= 12:
        raise ValueError(f"max_order: must be in 1..12 (Adams-Moulton), got {max_order}")
    if max_steps < 1:
        raise ValueError(f"max_steps: must be >= 1, got {max_steps}")
    if not h_max >= 0.0:
        raise ValueError(f"h_max: must be >= 0 (0 = unlimited), got {h_max}")
    bv = _as_vector(b, "b", n_b)
    cv = _as_vector(c, "c", k.n_c)
    yv0 = _as_vector(y0, "y0", n_y)
    tin = np.ascontiguousarray(input_times, dtype=np.float64)
    if tin.ndim != 1 or tin.shape[0] < 1:
        raise ValueError(f"input_times: expected shape (n_k,) with n_k >= 1, got {tin.shape}")
    if not np.all(np.isfinite(tin)) or np.any(np.diff(tin) < 0):
        raise ValueError("input_times: must be finite and non-decreasing")
    vin = np.ascontiguousarray(input_values, dtype=np.float64)
    if vin.ndim != 2 or vin.shape[0] != tin.shape[0] or vin.shape[1] != n_u:
        raise ValueError(f"input_values: expected shape ({tin.shape[0]}, {n_u}), got {vin.shape}")
    if not np.all(np.isfinite(vin)):
        raise ValueError("input_values: must be finite")
    tv = np.ascontiguousarray(t_out, dtype=np.float64)
    if tv.ndim != 1 or tv.shape[0] < 1:
        raise ValueError(f"t_out: expected shape (n_out,) with n_out >= 1, got {tv.shape}")
    if not np.all(np.isfinite(tv)) or np.any(np.diff(tv) <= 0):
        raise ValueError("t_out: must be finite and strictly increasing")
    if breakpoints is None:
        bp = np.empty(0)
    else:
        bp = np.ascontiguousarray(breakpoints, dtype=np.float64).reshape(-1)
        if np.any(np.diff(bp) <= 0) or np.any(bp <= tv[0]) or np.any(bp >= tv[tv.shape[0] - 1]) \
                or not np.all(np.isfinite(bp)):
            raise ValueError("breakpoints: must be strictly increasing and strictly inside "
                             f"(t_out[0], t_out[-1]) = ({tv[0]:g}, {tv[tv.shape[0] - 1]:g})")
    cdef bint sens = mode == "sens"
    cdef bint newton = nonlinear == "newton"
    cdef int n_state = n_z if sens else n_y
    cdef Py_ssize_t n_out = tv.shape[0]

    Y = np.empty((n_out, n_y), dtype=np.float64)
    Y[0] = yv0
    stats = {"steps": 0, "rhs_evals": 0, "sens_rhs_evals": 0, "error_test_fails": 0,
             "nonlinear_iters": 0, "nonlinear_conv_fails": 0, "jac_evals": 0,
             "linear_setups": 0, "last_order": 0, "max_order_used": 0, "last_step": 0.0,
             "segments": 1 + bp.shape[0]}
    if n_out == 1:
        return Y, stats

    # C-side buffers; the numpy owners stay referenced for the whole call.
    ubuf = np.zeros(max(n_u, 1))
    ybuf = np.zeros(n_y)
    obuf = np.zeros(n_y)
    jbuf = np.zeros(n_y * n_y)
    satol = np.full(n_b, atol)
    cdef double[::1] ubuf_v = ubuf, ybuf_v = ybuf, obuf_v = obuf, jbuf_v = jbuf, satol_v = satol
    cdef double[::1] b_v = bv, c_v = cv, tin_v = tin, vin_v = vin.reshape(-1), y0_v = yv0
    cdef double[:, ::1] Y_v = Y

    cdef _udata ud
    ud.k = k
    ud.b = &b_v[0]
    ud.c = &c_v[0] if k.n_c > 0 else NULL
    ud.inp.t = &tin_v[0]
    ud.inp.v = &vin_v[0] if n_u > 0 else NULL
    ud.inp.n = tin.shape[0]
    ud.inp.n_u = n_u
    ud.u = &ubuf_v[0]
    ud.ybuf = &ybuf_v[0]
    ud.obuf = &obuf_v[0]
    ud.jbuf = &jbuf_v[0]
    ud.nonfinite = 0
    ud.t_nonfinite = 0.0
    ud.msg[0] = 0

    ends = [float(x) for x in bp] + [float(tv[tv.shape[0] - 1])]
    cdef int n_seg = len(ends), seg = 0
    cdef SUNContext ctx = NULL
    cdef void *mem = NULL
    cdef N_Vector y = NULL
    cdef N_Vector *yS = NULL
    cdef SUNNonlinearSolver nls = NULL
    cdef SUNNonlinearSolver nls_sens = NULL
    cdef SUNMatrix J = NULL
    cdef SUNLinearSolver ls = NULL
    cdef double *yd
    cdef double *sd
    cdef double tret = tv[0], target, tout, h_last = 0.0
    cdef int flag = 0, q = 0, i, j, jj
    cdef Py_ssize_t m
    cdef long n, seg_steps = 0, left
    cdef bint at_break

    try:
        if SUNContext_Create(NULL, &ctx) != 0:
            raise CVodeError("CVODES SUNContext_Create failed")
        y = N_VNew_Serial(n_state, ctx)
        if y == NULL:
            raise MemoryError("N_VNew_Serial")
        # Fused vector operations are inherited by every clone; they cut the
        # per-vector overhead that dominates the sens module's n_b tiny vectors.
        N_VEnableFusedOps_Serial(y, SUNTRUE)
        yd = NV_DATA_S(y)
        for i in range(n_state):
            yd[i] = y0_v[i]
        mem = CVodeCreate(CV_ADAMS, ctx)
        if mem == NULL:
            raise MemoryError("CVodeCreate")
        _check(CVodeSetErrHandlerFn(mem, _err_handler, &ud), "CVodeSetErrHandlerFn", &ud)
        ud.t_seg_end = ends[0]
        _check(CVodeInit(mem, _rhs_states if sens else _rhs_coupled, tv[0], y), "CVodeInit", &ud)
        _check(CVodeSStolerances(mem, rtol, atol), "CVodeSStolerances", &ud)
        _check(CVodeSetUserData(mem, &ud), "CVodeSetUserData", &ud)
        _check(CVodeSetMaxOrd(mem, max_order), "CVodeSetMaxOrd", &ud)
        if h_max > 0.0:
            _check(CVodeSetMaxStep(mem, h_max), "CVodeSetMaxStep", &ud)
        if sens:
            yS = N_VCloneVectorArray(n_b, y)
            if yS == NULL:
                raise MemoryError("N_VCloneVectorArray")
            for j in range(n_b):
                sd = NV_DATA_S(yS[j])
                for i in range(n_z):
                    sd[i] = y0_v[n_z + i * n_b + j]
            _check(CVodeSensInit(mem, n_b, CV_SIMULTANEOUS, _rhs_sens, yS), "CVodeSensInit", &ud)
            _check(CVodeSensSStolerances(mem, rtol, &satol_v[0]), "CVodeSensSStolerances", &ud)
            _check(CVodeSetSensErrCon(mem, SUNTRUE), "CVodeSetSensErrCon", &ud)
        if newton:
            # CVodeInit/CVodeSensInit already attached CVODES-owned Newton
            # solvers; they only lack the linear solver.
            J = SUNDenseMatrix(n_state, n_state, ctx)
            if J == NULL:
                raise MemoryError("SUNDenseMatrix")
            ls = SUNLinSol_Dense(y, J, ctx)
            if ls == NULL:
                raise MemoryError("SUNLinSol_Dense")
            _check(CVodeSetLinearSolver(mem, ls, J), "CVodeSetLinearSolver", &ud)
            _check(CVodeSetJacFn(mem, _jac_states if sens else _jac_coupled), "CVodeSetJacFn", &ud)
        else:
            nls = SUNNonlinSol_FixedPoint(y, 0, ctx)
            if nls == NULL:
                raise MemoryError("SUNNonlinSol_FixedPoint")
            _check(CVodeSetNonlinearSolver(mem, nls), "CVodeSetNonlinearSolver", &ud)
            if sens:
                nls_sens = SUNNonlinSol_FixedPointSens(n_b + 1, y, 0, ctx)
                if nls_sens == NULL:
                    raise MemoryError("SUNNonlinSol_FixedPointSens")
                _check(CVodeSetNonlinearSolverSensSim(mem, nls_sens),
                       "CVodeSetNonlinearSolverSensSim", &ud)
        # Also stopping at the final time keeps CVODES from stepping past the
        # last output (and past the input table's meaning there).
        _check(CVodeSetStopTime(mem, ends[0]), "CVodeSetStopTime", &ud)

        for m in range(1, n_out):
            tout = tv[m]
            while True:
                target = tout if tout < ends[seg] else ends[seg]
                ud.nonfinite = 0
                # the budget is the whole run's: this call may take what is left of it (at least 1,
                # since 0 would mean CVODES's default; a step beyond the budget is caught below)
                CVodeGetNumSteps(mem, &seg_steps)
                left = max_steps - stats["steps"] - seg_steps
                _check(CVodeSetMaxNumSteps(mem, left if left > 0 else 1), "CVodeSetMaxNumSteps", &ud)
                with nogil:
                    flag = CVode(mem, target, y, &tret, CV_NORMAL)
                CVodeGetNumSteps(mem, &seg_steps)
                if flag == CV_TOO_MUCH_WORK or stats["steps"] + seg_steps > max_steps:
                    raise CVodeError(
                        f"CVODES: max_steps = {max_steps} (the step budget of the whole run) used up at "
                        f"t={tret:g} of {tv[n_out - 1]:g} ({_flag_name(CV_TOO_MUCH_WORK)}: "
                        f"{ud.msg.decode(errors='replace') or 'stopped at the budget'})")
                _check(flag, "CVode", &ud, tret)
                if sens:
                    _check(CVodeGetSens(mem, &tret, yS), "CVodeGetSens", &ud, tret)
                CVodeGetLastOrder(mem, &q)
                if q > stats["max_order_used"]:
                    stats["max_order_used"] = q
                at_break = target == ends[seg] and seg < n_seg - 1
                if not at_break:
                    break
                # Restart at the breakpoint from the state reached there.
                _accumulate(mem, stats, sens, newton)
                seg += 1
                ud.t_seg_end = ends[seg]
                _check(CVodeReInit(mem, target, y), "CVodeReInit", &ud, target)
                if sens:
                    _check(CVodeSensReInit(mem, CV_SIMULTANEOUS, yS), "CVodeSensReInit", &ud, target)
                _check(CVodeSetStopTime(mem, ends[seg]), "CVodeSetStopTime", &ud, target)
                if target == tout:
                    break
            yd = NV_DATA_S(y)
            for i in range(n_state):
                Y_v[m, i] = yd[i]
            if sens:
                for j in range(n_b):
                    sd = NV_DATA_S(yS[j])
                    for i in range(n_z):
                        Y_v[m, n_z + i * n_b + j] = sd[i]

        _accumulate(mem, stats, sens, newton)
        CVodeGetLastOrder(mem, &q)
        CVodeGetLastStep(mem, &h_last)
        stats["last_order"] = q
        stats["last_step"] = h_last
    finally:
        # CVodeFree first: it may still reference the solvers and vectors.
        if mem != NULL:
            CVodeFree(&mem)
        if nls_sens != NULL:
            SUNNonlinSolFree(nls_sens)
        if nls != NULL:
            SUNNonlinSolFree(nls)
        if ls != NULL:
            SUNLinSolFree(ls)
        if J != NULL:
            SUNMatDestroy(J)
        if yS != NULL:
            N_VDestroyVectorArray(yS, n_b)
        if y != NULL:
            N_VDestroy(y)
        if ctx != NULL:
            SUNContext_Free(&ctx)

    bad = ~np.isfinite(Y)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise CVodeError(f"CVODES CVode returned a non-finite solution at t={tv[row]:g} "
                         f"(component {col}); the model or its inputs are not well defined there")
    return Y, stats


cdef _accumulate(void *mem, dict stats, bint sens, bint newton):
    """Add the counters of the current segment (CVodeReInit resets them)."""
    cdef long n = 0
    CVodeGetNumSteps(mem, &n); stats["steps"] += n
    CVodeGetNumRhsEvals(mem, &n); stats["rhs_evals"] += n
    CVodeGetNumErrTestFails(mem, &n); stats["error_test_fails"] += n
    CVodeGetNumNonlinSolvIters(mem, &n); stats["nonlinear_iters"] += n
    CVodeGetNumNonlinSolvConvFails(mem, &n); stats["nonlinear_conv_fails"] += n
    CVodeGetNumLinSolvSetups(mem, &n); stats["linear_setups"] += n
    if newton:
        CVodeGetNumJacEvals(mem, &n); stats["jac_evals"] += n
    if sens:
        CVodeGetSensNumRhsEvals(mem, &n); stats["sens_rhs_evals"] += n
