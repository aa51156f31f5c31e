# cython: language_level=3, boundscheck=False, wraparound=False
"""SUNDIALS CVODES (Adams-Moulton) wrapper for the coupled state/sensitivity system.

One vehicle is integrated with CVODES's variable-step, variable-order linear
multistep Adams-Moulton method, driven by a generated model kernel (the
``fws_kernel`` capsule of ``fwsens_kernel.h``) and a piecewise-linear input
table evaluated in C (``fwsens_input.h``). Two formulations are offered:

* ``mode="coupled"``: the n_y = n_z (1 + n_b) coupled DDM system is one ODE;
  the sensitivities are ordinary states, inside the error test.
* ``mode="sens"``: the n_z states are the ODE and CVODES's forward sensitivity
  module (simultaneous corrector) carries the n_b sensitivities, also inside
  the error test.

:class:`Solver` holds one CVODES memory for one model, output grid, input table
and set of tolerances; :meth:`Solver.solve` integrates one vehicle (``b``,
``c``, ``y0``) into an output array, the first time with ``CVodeInit``, then
with ``CVodeReInit`` (the same numbers, to the last bit). :func:`solve` is one
``Solver`` used once. Arguments are checked once, before the integration; the
integration itself - every ``CVode`` call, the output loop, the counters and
the finiteness check of the outputs - is one C function (``cv_solve_one``) that
reads only C data and runs with the GIL released once per solve. It returns a
status code and leaves its message in the solver, so a batch calls it from C
threads: :meth:`Solver.solve_batch` runs one OpenMP parallel region over the
vehicles (``cv_solve_batch``), one ``cv_solver`` per thread sharing one
read-only ``cv_problem``, a status and counters per vehicle, so one failing
vehicle neither stops nor changes the others.

Written against SUNDIALS 6.4 (``SUNContext`` API; link ``-lsundials_cvodes``,
which bundles the serial vector, dense matrix/linear solver and the Newton and
fixed-point nonlinear solvers).
"""

from cython.parallel cimport prange, threadid
from libc.math cimport NAN, isfinite
from libc.stdint cimport int64_t
from libc.stdio cimport snprintf
from libc.stdlib cimport calloc, free
from libc.string cimport memset

cimport openmp

import numpy as np

from fwsens.solvers._batch import batch_arguments, out_array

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

cdef extern from "sundials/sundials_context.h" nogil:
    cdef struct _SUNContext
    ctypedef _SUNContext *SUNContext
    int SUNContext_Create(void *comm, SUNContext *ctx)
    int SUNContext_Free(SUNContext *ctx)

cdef extern from "sundials/sundials_nvector.h" nogil:
    cdef struct _generic_N_Vector
    ctypedef _generic_N_Vector *N_Vector
    void N_VDestroy(N_Vector v)
    N_Vector *N_VCloneVectorArray(int count, N_Vector w)
    void N_VDestroyVectorArray(N_Vector *vs, int count)

cdef extern from "sundials/sundials_matrix.h" nogil:
    cdef struct _generic_SUNMatrix
    ctypedef _generic_SUNMatrix *SUNMatrix
    void SUNMatDestroy(SUNMatrix A)

cdef extern from "sundials/sundials_linearsolver.h" nogil:
    cdef struct _generic_SUNLinearSolver
    ctypedef _generic_SUNLinearSolver *SUNLinearSolver
    int SUNLinSolFree(SUNLinearSolver S)

cdef extern from "sundials/sundials_nonlinearsolver.h" nogil:
    cdef struct _generic_SUNNonlinearSolver
    ctypedef _generic_SUNNonlinearSolver *SUNNonlinearSolver
    int SUNNonlinSolFree(SUNNonlinearSolver NLS)

cdef extern from "nvector/nvector_serial.h" nogil:
    N_Vector N_VNew_Serial(sunindextype n, SUNContext ctx)
    int N_VEnableFusedOps_Serial(N_Vector v, int tf)
    double *NV_DATA_S(N_Vector v)

cdef extern from "sunmatrix/sunmatrix_dense.h" nogil:
    SUNMatrix SUNDenseMatrix(sunindextype M, sunindextype N, SUNContext ctx)
    double *SM_COLUMN_D(SUNMatrix A, sunindextype j)

cdef extern from "sunlinsol/sunlinsol_dense.h" nogil:
    SUNLinearSolver SUNLinSol_Dense(N_Vector y, SUNMatrix A, SUNContext ctx)

cdef extern from "sunnonlinsol/sunnonlinsol_fixedpoint.h" nogil:
    SUNNonlinearSolver SUNNonlinSol_FixedPoint(N_Vector y, int m, SUNContext ctx)
    SUNNonlinearSolver SUNNonlinSol_FixedPointSens(int count, N_Vector y, int m, SUNContext ctx)

cdef extern from "cvodes/cvodes.h" nogil:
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
    int CVode(void *mem, sunrealtype tout, N_Vector yout, sunrealtype *tret, int itask)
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

cdef extern from "cvodes/cvodes_ls.h" nogil:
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
    _ERR_LEN = 1024

# Status of cv_solver_init / cv_solve_one; the message is in cv_solver.err.
cdef enum:
    CV_OK = 0
    CV_FAILED = -1  # a CVODES call failed, the budget ran out, or an output is not finite
    CV_NOMEM = -2   # an allocation failed (err names it)


class CVodeError(RuntimeError):
    """A CVODES call returned a failure flag, or the solution is not finite."""


ctypedef struct cv_stats:
    # counters summed over segments (CVodeReInit resets CVODES's own)
    long steps
    long rhs_evals
    long sens_rhs_evals
    long error_test_fails
    long nonlinear_iters
    long nonlinear_conv_fails
    long jac_evals
    long linear_setups
    int last_order
    int max_order_used
    int segments
    double last_step


ctypedef struct cv_problem:
    # What every vehicle of a solver shares, read-only while solving (several threads may share one).
    const fws_kernel *k
    bint sens            # mode "sens"
    bint newton          # nonlinear "newton"
    double rtol
    double atol
    double h_max         # 0: unlimited
    int max_order
    long max_steps       # step budget of the whole run
    fws_input inp
    const double *t_out  # n_out, strictly increasing
    Py_ssize_t n_out
    const double *ends   # n_seg: the breakpoints, then t_out[n_out - 1]
    int n_seg


ctypedef struct _udata:
    const fws_kernel *k
    const double *b
    const double *c
    fws_input inp
    double t_seg_end     # end of the current segment (a breakpoint or t_out[-1])
    double *u            # n_u
    double *ybuf         # n_y: packed [z; vec(S)] for the sensitivity RHS
    double *obuf         # n_y
    double *jbuf         # n_state * n_state (Newton only), row-major kernel Jacobian (or A)
    int nonfinite        # an RHS produced a non-finite value (last seen at t_nonfinite)
    double t_nonfinite
    char msg[_MSG_LEN]   # CVODES's message of the last failure


ctypedef struct cv_solver:
    # One CVODES memory, reused vehicle after vehicle (CVodeReInit); one per thread.
    const cv_problem *p
    SUNContext ctx
    void *mem
    N_Vector y
    N_Vector *yS
    SUNNonlinearSolver nls
    SUNNonlinearSolver nls_sens
    SUNMatrix J
    SUNLinearSolver ls
    double *work         # owner of ud.u, ud.ybuf, ud.obuf, ud.jbuf and satol
    double *satol        # n_b sensitivity absolute tolerances
    bint initialized     # CVodeInit and the solver setup are done: the next vehicle starts with CVodeReInit
    bint broken          # the setup failed half way: the solver refuses further vehicles
    _udata ud
    char err[_ERR_LEN]   # the message of a failed cv_solver_init / cv_solve_one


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


# ---- the C level: status codes and messages, no Python objects, no GIL ----

cdef void _flag_name(int flag, char *buf, int size) noexcept nogil:
    cdef char *name = CVodeGetReturnFlagName(flag)
    if name == NULL:
        snprintf(buf, size, "flag %d", flag)
    else:
        snprintf(buf, size, "%s", name)
        free(name)


cdef int _fail(cv_solver *s, int flag, const char *where, bint has_t, double t) noexcept nogil:
    """CV_FAILED, with "CVODES <where> failed[ at t=..] with <flag>: <CVODES's message>" in s.err."""
    cdef char name[64]
    cdef char at[48]
    cdef char nonfinite[96]
    cdef const char *sep = " "
    _flag_name(flag, name, sizeof(name))
    at[0] = 0
    nonfinite[0] = 0
    if has_t:
        snprintf(at, sizeof(at), " at t=%g", t)
    if s.ud.nonfinite:
        if s.ud.msg[0] == 0:
            sep = ""
        snprintf(nonfinite, sizeof(nonfinite), "%s(the model returned non-finite values at t=%g)",
                 sep, s.ud.t_nonfinite)
    snprintf(s.err, _ERR_LEN, "CVODES %s failed%s with %s: %s%s", where, at, name, s.ud.msg, nonfinite)
    return CV_FAILED


cdef int _nomem(cv_solver *s, const char *what) noexcept nogil:
    snprintf(s.err, _ERR_LEN, "%s", what)
    return CV_NOMEM


cdef int cv_solver_init(cv_solver *s, const cv_problem *p) noexcept nogil:
    """Allocate a solver for problem ``p`` (zeroed ``s``; ``cv_solver_free`` it even on failure).

    Only what does no arithmetic happens here (buffers, context, vector, CVODES memory, error
    handler); CVodeInit and the solver setup come with the first vehicle, in the order they always
    had, so a solver's first vehicle and a reused solver's next one are the same CVODES calls.
    """
    cdef const fws_kernel *k = p.k
    cdef int n_y = k.n_y, n_u1 = k.n_u if k.n_u > 0 else 1, j
    cdef int n_state = k.n_z if p.sens else n_y
    s.p = p
    s.err[0] = 0
    # the kernel's Jacobian buffer only for Newton: n_y^2 doubles for the coupled system (3.2 GB at n_y 20,100),
    # n_z^2 for the sensitivity module's
    cdef size_t n_jac = <size_t>n_state * n_state if p.newton else 0
    s.work = <double *>calloc(n_u1 + 2 * n_y + n_jac + k.n_b, sizeof(double))
    if s.work == NULL:
        return _nomem(s, "calloc")
    s.ud.k = k
    s.ud.inp = p.inp
    s.ud.u = s.work
    s.ud.ybuf = s.ud.u + n_u1
    s.ud.obuf = s.ud.ybuf + n_y
    s.ud.jbuf = s.ud.obuf + n_y
    s.satol = s.ud.jbuf + n_jac
    for j in range(k.n_b):
        s.satol[j] = p.atol
    s.ud.msg[0] = 0
    s.ud.nonfinite = 0
    if SUNContext_Create(NULL, &s.ctx) != 0:
        s.ctx = NULL
        snprintf(s.err, _ERR_LEN, "CVODES SUNContext_Create failed")
        return CV_FAILED
    s.y = N_VNew_Serial(n_state, s.ctx)
    if s.y == NULL:
        return _nomem(s, "N_VNew_Serial")
    # Fused vector operations are inherited by every clone; they cut the
    # per-vector overhead that dominates the sens module's n_b tiny vectors.
    N_VEnableFusedOps_Serial(s.y, SUNTRUE)
    s.mem = CVodeCreate(CV_ADAMS, s.ctx)
    if s.mem == NULL:
        return _nomem(s, "CVodeCreate")
    cdef int flag = CVodeSetErrHandlerFn(s.mem, _err_handler, &s.ud)
    if flag < 0:
        return _fail(s, flag, "CVodeSetErrHandlerFn", 0, 0.0)
    return CV_OK


cdef void cv_solver_free(cv_solver *s) noexcept nogil:
    """Free what ``cv_solver_init`` and the first vehicle allocated (NULL members are skipped)."""
    # CVodeFree first: it may still reference the solvers and vectors.
    if s.mem != NULL:
        CVodeFree(&s.mem)
    if s.nls_sens != NULL:
        SUNNonlinSolFree(s.nls_sens)
    if s.nls != NULL:
        SUNNonlinSolFree(s.nls)
    if s.ls != NULL:
        SUNLinSolFree(s.ls)
    if s.J != NULL:
        SUNMatDestroy(s.J)
    if s.yS != NULL and s.p != NULL:
        N_VDestroyVectorArray(s.yS, s.p.k.n_b)
    if s.y != NULL:
        N_VDestroy(s.y)
    if s.ctx != NULL:
        SUNContext_Free(&s.ctx)
    free(s.work)
    memset(s, 0, sizeof(cv_solver))


cdef void _load_y0(cv_solver *s, const double *y0) noexcept nogil:
    cdef const fws_kernel *k = s.p.k
    cdef int i, j, n_state = k.n_z if s.p.sens else k.n_y
    cdef double *yd = NV_DATA_S(s.y)
    cdef double *sd
    for i in range(n_state):
        yd[i] = y0[i]
    if s.yS != NULL:
        for j in range(k.n_b):
            sd = NV_DATA_S(s.yS[j])
            for i in range(k.n_z):
                sd[i] = y0[k.n_z + i * k.n_b + j]


cdef int _setup(cv_solver *s, const double *y0) noexcept nogil:
    """The first vehicle: CVodeInit, tolerances, options, sensitivities, the corrector."""
    cdef const cv_problem *p = s.p
    cdef const fws_kernel *k = p.k
    cdef int flag, n_state = k.n_z if p.sens else k.n_y
    s.broken = 1  # until the last call below succeeded
    _load_y0(s, y0)
    flag = CVodeInit(s.mem, _rhs_states if p.sens else _rhs_coupled, p.t_out[0], s.y)
    if flag < 0:
        return _fail(s, flag, "CVodeInit", 0, 0.0)
    flag = CVodeSStolerances(s.mem, p.rtol, p.atol)
    if flag < 0:
        return _fail(s, flag, "CVodeSStolerances", 0, 0.0)
    flag = CVodeSetUserData(s.mem, &s.ud)
    if flag < 0:
        return _fail(s, flag, "CVodeSetUserData", 0, 0.0)
    flag = CVodeSetMaxOrd(s.mem, p.max_order)
    if flag < 0:
        return _fail(s, flag, "CVodeSetMaxOrd", 0, 0.0)
    if p.h_max > 0.0:
        flag = CVodeSetMaxStep(s.mem, p.h_max)
        if flag < 0:
            return _fail(s, flag, "CVodeSetMaxStep", 0, 0.0)
    if p.sens:
        s.yS = N_VCloneVectorArray(k.n_b, s.y)
        if s.yS == NULL:
            return _nomem(s, "N_VCloneVectorArray")
        _load_y0(s, y0)
        flag = CVodeSensInit(s.mem, k.n_b, CV_SIMULTANEOUS, _rhs_sens, s.yS)
        if flag < 0:
            return _fail(s, flag, "CVodeSensInit", 0, 0.0)
        flag = CVodeSensSStolerances(s.mem, p.rtol, s.satol)
        if flag < 0:
            return _fail(s, flag, "CVodeSensSStolerances", 0, 0.0)
        flag = CVodeSetSensErrCon(s.mem, SUNTRUE)
        if flag < 0:
            return _fail(s, flag, "CVodeSetSensErrCon", 0, 0.0)
    if p.newton:
        # CVodeInit/CVodeSensInit already attached CVODES-owned Newton
        # solvers; they only lack the linear solver.
        s.J = SUNDenseMatrix(n_state, n_state, s.ctx)
        if s.J == NULL:
            return _nomem(s, "SUNDenseMatrix")
        s.ls = SUNLinSol_Dense(s.y, s.J, s.ctx)
        if s.ls == NULL:
            return _nomem(s, "SUNLinSol_Dense")
        flag = CVodeSetLinearSolver(s.mem, s.ls, s.J)
        if flag < 0:
            return _fail(s, flag, "CVodeSetLinearSolver", 0, 0.0)
        flag = CVodeSetJacFn(s.mem, _jac_states if p.sens else _jac_coupled)
        if flag < 0:
            return _fail(s, flag, "CVodeSetJacFn", 0, 0.0)
    else:
        s.nls = SUNNonlinSol_FixedPoint(s.y, 0, s.ctx)
        if s.nls == NULL:
            return _nomem(s, "SUNNonlinSol_FixedPoint")
        flag = CVodeSetNonlinearSolver(s.mem, s.nls)
        if flag < 0:
            return _fail(s, flag, "CVodeSetNonlinearSolver", 0, 0.0)
        if p.sens:
            s.nls_sens = SUNNonlinSol_FixedPointSens(k.n_b + 1, s.y, 0, s.ctx)
            if s.nls_sens == NULL:
                return _nomem(s, "SUNNonlinSol_FixedPointSens")
            flag = CVodeSetNonlinearSolverSensSim(s.mem, s.nls_sens)
            if flag < 0:
                return _fail(s, flag, "CVodeSetNonlinearSolverSensSim", 0, 0.0)
    # Also stopping at the final time keeps CVODES from stepping past the
    # last output (and past the input table's meaning there).
    flag = CVodeSetStopTime(s.mem, p.ends[0])
    if flag < 0:
        return _fail(s, flag, "CVodeSetStopTime", 0, 0.0)
    s.broken = 0
    s.initialized = 1
    return CV_OK


cdef int _restart(cv_solver *s, const double *y0) noexcept nogil:
    """A next vehicle: the first vehicle's state after its setup, from CVodeReInit (options are kept)."""
    cdef const cv_problem *p = s.p
    cdef int flag
    _load_y0(s, y0)
    flag = CVodeReInit(s.mem, p.t_out[0], s.y)
    if flag < 0:
        return _fail(s, flag, "CVodeReInit", 0, 0.0)
    if p.sens:
        flag = CVodeSensReInit(s.mem, CV_SIMULTANEOUS, s.yS)
        if flag < 0:
            return _fail(s, flag, "CVodeSensReInit", 0, 0.0)
    # a stop time is cleared once reached (SUNDIALS 6.4)
    flag = CVodeSetStopTime(s.mem, p.ends[0])
    if flag < 0:
        return _fail(s, flag, "CVodeSetStopTime", 0, 0.0)
    return CV_OK


cdef void _accumulate(cv_solver *s, cv_stats *st) noexcept nogil:
    """Add the counters of the current segment (CVodeReInit resets them)."""
    cdef long n = 0
    CVodeGetNumSteps(s.mem, &n)
    st.steps += n
    CVodeGetNumRhsEvals(s.mem, &n)
    st.rhs_evals += n
    CVodeGetNumErrTestFails(s.mem, &n)
    st.error_test_fails += n
    CVodeGetNumNonlinSolvIters(s.mem, &n)
    st.nonlinear_iters += n
    CVodeGetNumNonlinSolvConvFails(s.mem, &n)
    st.nonlinear_conv_fails += n
    CVodeGetNumLinSolvSetups(s.mem, &n)
    st.linear_setups += n
    if s.p.newton:
        CVodeGetNumJacEvals(s.mem, &n)
        st.jac_evals += n
    if s.p.sens:
        CVodeGetSensNumRhsEvals(s.mem, &n)
        st.sens_rhs_evals += n


cdef int cv_solve_one(cv_solver *s, const double *b, const double *c, const double *y0, double *Y,
                      cv_stats *st) noexcept nogil:
    """Integrate one vehicle (design variables ``b``, fixed parameters ``c``, initial state ``y0``)
    into ``Y`` (n_out x n_y, row-major); ``st`` gets the counters.

    Returns CV_OK, or CV_FAILED / CV_NOMEM with the message in ``s.err``; on failure the rows of
    ``Y`` after the last good output are undefined. The arguments must be valid (the Python layer
    checks them once); only C data is read, so this runs without the GIL, one solver per thread.
    """
    cdef const cv_problem *p = s.p
    cdef const fws_kernel *k = p.k
    cdef int n_y = k.n_y, n_z = k.n_z, n_b = k.n_b, n_state = n_z if p.sens else n_y
    cdef Py_ssize_t n_out = p.n_out, m
    cdef int flag, q = 0, i, j, seg = 0
    cdef long seg_steps = 0, left
    cdef double tret = p.t_out[0], target, tout, h_last = 0.0
    cdef const double *yd
    cdef const double *sd
    cdef double *row
    cdef char name[64]
    cdef const char *why

    memset(st, 0, sizeof(cv_stats))
    st.segments = p.n_seg
    s.err[0] = 0
    for i in range(n_y):
        Y[i] = y0[i]
    if n_out == 1:
        return CV_OK
    if s.broken:
        snprintf(s.err, _ERR_LEN, "CVODES solver unusable: its setup failed for an earlier vehicle")
        return CV_FAILED
    s.ud.b = b
    s.ud.c = c if k.n_c > 0 else NULL
    s.ud.nonfinite = 0
    s.ud.t_nonfinite = 0.0
    s.ud.msg[0] = 0
    s.ud.t_seg_end = p.ends[0]
    flag = _restart(s, y0) if s.initialized else _setup(s, y0)
    if flag != CV_OK:
        return flag

    for m in range(1, n_out):
        tout = p.t_out[m]
        while True:
            target = tout if tout < p.ends[seg] else p.ends[seg]
            s.ud.nonfinite = 0
            # the budget is the whole run's: this call may take what is left of it (at least 1,
            # since 0 would mean CVODES's default; a step beyond the budget is caught below)
            CVodeGetNumSteps(s.mem, &seg_steps)
            left = p.max_steps - st.steps - seg_steps
            flag = CVodeSetMaxNumSteps(s.mem, left if left > 0 else 1)
            if flag < 0:
                return _fail(s, flag, "CVodeSetMaxNumSteps", 0, 0.0)
            flag = CVode(s.mem, target, s.y, &tret, CV_NORMAL)
            CVodeGetNumSteps(s.mem, &seg_steps)
            if flag == CV_TOO_MUCH_WORK or st.steps + seg_steps > p.max_steps:
                _flag_name(CV_TOO_MUCH_WORK, name, sizeof(name))
                why = s.ud.msg
                if why[0] == 0:
                    why = "stopped at the budget"
                snprintf(s.err, _ERR_LEN,
                         "CVODES: max_steps = %ld (the step budget of the whole run) used up at t=%g of %g (%s: %s)",
                         p.max_steps, tret, p.t_out[n_out - 1], name, why)
                return CV_FAILED
            if flag < 0:
                return _fail(s, flag, "CVode", 1, tret)
            if p.sens:
                flag = CVodeGetSens(s.mem, &tret, s.yS)
                if flag < 0:
                    return _fail(s, flag, "CVodeGetSens", 1, tret)
            CVodeGetLastOrder(s.mem, &q)
            if q > st.max_order_used:
                st.max_order_used = q
            if not (target == p.ends[seg] and seg < p.n_seg - 1):
                break
            # Restart at the breakpoint from the state reached there.
            _accumulate(s, st)
            seg += 1
            s.ud.t_seg_end = p.ends[seg]
            flag = CVodeReInit(s.mem, target, s.y)
            if flag < 0:
                return _fail(s, flag, "CVodeReInit", 1, target)
            if p.sens:
                flag = CVodeSensReInit(s.mem, CV_SIMULTANEOUS, s.yS)
                if flag < 0:
                    return _fail(s, flag, "CVodeSensReInit", 1, target)
            flag = CVodeSetStopTime(s.mem, p.ends[seg])
            if flag < 0:
                return _fail(s, flag, "CVodeSetStopTime", 1, target)
            if target == tout:
                break
        row = Y + m * n_y
        yd = NV_DATA_S(s.y)
        for i in range(n_state):
            row[i] = yd[i]
        if p.sens:
            for j in range(n_b):
                sd = NV_DATA_S(s.yS[j])
                for i in range(n_z):
                    row[n_z + i * n_b + j] = sd[i]
        for i in range(n_y):
            if not isfinite(row[i]):
                snprintf(s.err, _ERR_LEN, "CVODES CVode returned a non-finite solution at t=%g (component %d); "
                         "the model or its inputs are not well defined there", tout, i)
                return CV_FAILED

    _accumulate(s, st)
    CVodeGetLastOrder(s.mem, &q)
    CVodeGetLastStep(s.mem, &h_last)
    st.last_order = q
    st.last_step = h_last
    return CV_OK


# ---- the batch: vehicles in C threads, one cv_solver per thread, status per vehicle ----

#: Columns of the per-vehicle counters of Solver.solve_batch (cv_stats, in this order).
BATCH_COUNTERS = ("steps", "rhs_evals", "sens_rhs_evals", "error_test_fails", "nonlinear_iters",
                  "nonlinear_conv_fails", "jac_evals", "linear_setups")

cdef enum:
    _N_COUNTERS = 8


ctypedef struct cv_batch:
    # What the threads of one solve_batch call share: inputs read-only, each vehicle's output, status and
    # counters written by the one thread that solves it, per-thread solvers and messages by that thread.
    const cv_problem *p
    cv_solver *solvers      # n_threads, zeroed: a thread's solver is set up on its first vehicle
    const double *b         # N x n_b
    const double *c         # N x n_c (NULL when n_c = 0)
    const double *y0        # N x n_y, or one n_y shared (y0_stride 0)
    Py_ssize_t y0_stride
    double *Y               # N x n_out x n_y
    int *status             # N: CV_OK, CV_FAILED or CV_NOMEM
    int64_t *counters       # N x _N_COUNTERS
    Py_ssize_t *first_bad   # n_threads: the lowest failed vehicle each thread solved (N: none)
    char *msgs              # n_threads x _ERR_LEN: that vehicle's message


cdef int _thread_solver(cv_solver *s, const cv_problem *p) noexcept nogil:
    """A thread's solver ready for its next vehicle: set up on its first one, and set up anew after a
    vehicle left it unusable (a setup that failed half way), so one vehicle cannot fail the next ones."""
    if s.p != NULL and not s.broken:
        return CV_OK
    if s.p != NULL:
        cv_solver_free(s)
    if p.n_out == 1:  # nothing to integrate: no CVODES objects, as in Solver
        s.p = p
        s.err[0] = 0
        return CV_OK
    cdef int rc = cv_solver_init(s, p)
    if rc != CV_OK:
        s.broken = 1  # (its message stays in s.err) the thread's next vehicle tries again from scratch
    return rc


cdef void _batch_one(cv_batch *bt, Py_ssize_t i, int tid) noexcept nogil:
    """Vehicle ``i`` on thread ``tid``: its output, status and counters; a failed vehicle's output is NaN
    and, if it is the thread's lowest failed one, its message is kept."""
    cdef const cv_problem *p = bt.p
    cdef const fws_kernel *k = p.k
    cdef cv_solver *s = &bt.solvers[tid]
    cdef Py_ssize_t n_val = p.n_out * k.n_y, j
    cdef double *Y = bt.Y + i * n_val
    cdef int64_t *cnt = bt.counters + i * _N_COUNTERS
    cdef cv_stats st
    memset(&st, 0, sizeof(cv_stats))
    cdef int rc = _thread_solver(s, p)
    if rc == CV_OK:
        rc = cv_solve_one(s, bt.b + i * k.n_b, bt.c + i * k.n_c if bt.c != NULL else NULL,
                          bt.y0 + i * bt.y0_stride, Y, &st)
    bt.status[i] = rc
    cnt[0] = st.steps
    cnt[1] = st.rhs_evals
    cnt[2] = st.sens_rhs_evals
    cnt[3] = st.error_test_fails
    cnt[4] = st.nonlinear_iters
    cnt[5] = st.nonlinear_conv_fails
    cnt[6] = st.jac_evals
    cnt[7] = st.linear_setups
    if rc == CV_OK:
        return
    # (the rows after the last good output are undefined: the whole vehicle is marked, not half of it)
    for j in range(n_val):
        Y[j] = NAN
    if i < bt.first_bad[tid]:
        bt.first_bad[tid] = i
        snprintf(bt.msgs + tid * _ERR_LEN, _ERR_LEN, "%s", s.err)


cdef void cv_solve_batch(cv_batch *bt, Py_ssize_t N, int n_threads) noexcept nogil:
    """Every vehicle of ``bt`` on ``n_threads`` OpenMP threads (dynamic schedule: a thread the OS
    deschedules on a shared machine holds back one vehicle, not its static share). Each vehicle is
    written by one thread with that thread's solver; a solver's next vehicle gives the same numbers
    as a fresh solver's first (CVodeReInit), so the results do not depend on which thread solved what."""
    cdef Py_ssize_t i
    if n_threads <= 1:
        for i in range(N):
            _batch_one(bt, i, 0)
    else:
        for i in prange(N, schedule="dynamic", chunksize=1, num_threads=n_threads):
            _batch_one(bt, i, threadid())


# ---- the Python level: checks once, then one C call ----

cdef int _check_finite(const double *x, Py_ssize_t n) noexcept nogil:
    """Index of the first non-finite value, or -1."""
    cdef Py_ssize_t i
    for i in range(n):
        if not isfinite(x[i]):
            return <int>i
    return -1


cdef int _check_increasing(const double *x, Py_ssize_t n, bint strict) noexcept nogil:
    """1 if x is finite and (strictly) increasing."""
    cdef Py_ssize_t i
    for i in range(n):
        if not isfinite(x[i]):
            return 0
        if i > 0 and (x[i] <= x[i - 1] if strict else x[i] < x[i - 1]):
            return 0
    return 1


cdef object _vector(x, str name, Py_ssize_t n):
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim != 1 or a.shape[0] != n:
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    cdef const double[::1] v = a
    if n > 0 and _check_finite(&v[0], n) >= 0:
        raise ValueError(f"{name}: must be finite")
    return a


cdef dict _stats_dict(const cv_stats *st):
    return {"steps": st.steps, "rhs_evals": st.rhs_evals, "sens_rhs_evals": st.sens_rhs_evals,
            "error_test_fails": st.error_test_fails, "nonlinear_iters": st.nonlinear_iters,
            "nonlinear_conv_fails": st.nonlinear_conv_fails, "jac_evals": st.jac_evals,
            "linear_setups": st.linear_setups, "last_order": st.last_order,
            "max_order_used": st.max_order_used, "last_step": st.last_step, "segments": st.segments}


cdef class Solver:
    """One CVODES memory for one model, input table, output grid and set of options, reused
    vehicle after vehicle.

    The arguments are those of :func:`solve` without the vehicle (``b``, ``c``, ``y0``), which
    :meth:`solve` takes. The first vehicle starts CVODES with ``CVodeInit``, every later one
    with ``CVodeReInit``: the results are the same to the last bit as a fresh solver's. Not
    for two threads at once (a second concurrent :meth:`solve` raises RuntimeError); a batch
    uses one solver per thread. The input table and output times are read from the arrays
    given (float64 C-contiguous ones are not copied: a sine table has 10^5 rows), so changing
    them in place afterwards changes what later vehicles see, unchecked.

    Examples
    --------
    >>> import numpy as np
    >>> import fwsens
    >>> from fwsens.solvers._cvodes import Solver
    >>> m = fwsens.load_model("bicycle_fws")
    >>> t = np.linspace(0.0, 3.0, 301)
    >>> s = Solver(m.capsule(), [0.0], [[0.07]], t, rtol=1e-9, atol=1e-11)
    >>> y1, stats = s.solve(m.params_vector(None), [80 / 3.6], np.zeros(m.n_y))
    >>> y2, _ = s.solve(m.params_vector({"m": 1500.0}), [80 / 3.6], np.zeros(m.n_y))
    >>> y1.shape, bool(np.array_equal(y1, s.solve(m.params_vector(None), [80 / 3.6], np.zeros(m.n_y))[0]))
    ((301, 14), True)
    """

    cdef cv_problem p
    cdef cv_solver s
    cdef bint busy
    cdef object keep  # owners of the memory p points to (capsule, input table, times, ends)
    cdef readonly Py_ssize_t n_out
    cdef readonly int n_y

    def __cinit__(self, capsule, input_times, input_values, t_out, *, double rtol, double atol,
                  str mode="coupled", str nonlinear="fixedpoint", long max_steps=100000, int max_order=12,
                  breakpoints=None, double h_max=0.0):
        cdef const fws_kernel *k = kernel_from_capsule(capsule)
        cdef int n_u = k.n_u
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
        tin = np.ascontiguousarray(input_times, dtype=np.float64)
        if tin.ndim != 1 or tin.shape[0] < 1:
            raise ValueError(f"input_times: expected shape (n_k,) with n_k >= 1, got {tin.shape}")
        cdef const double[::1] tin_v = tin
        if not _check_increasing(&tin_v[0], tin.shape[0], 0):
            raise ValueError("input_times: must be finite and non-decreasing")
        vin = np.ascontiguousarray(input_values, dtype=np.float64)
        if vin.ndim != 2 or vin.shape[0] != tin.shape[0] or vin.shape[1] != n_u:
            raise ValueError(f"input_values: expected shape ({tin.shape[0]}, {n_u}), got {vin.shape}")
        vin = vin.reshape(-1)
        cdef const double[::1] vin_v = vin
        if n_u > 0 and _check_finite(&vin_v[0], vin.shape[0]) >= 0:
            raise ValueError("input_values: must be finite")
        tv = np.ascontiguousarray(t_out, dtype=np.float64)
        if tv.ndim != 1 or tv.shape[0] < 1:
            raise ValueError(f"t_out: expected shape (n_out,) with n_out >= 1, got {tv.shape}")
        cdef const double[::1] tv_v = tv
        cdef Py_ssize_t n_out = tv.shape[0]
        if not _check_increasing(&tv_v[0], n_out, 1):
            raise ValueError("t_out: must be finite and strictly increasing")
        cdef Py_ssize_t n_bp = 0, i
        if breakpoints is None:
            ends = np.empty(1)
        else:
            bp = np.ascontiguousarray(breakpoints, dtype=np.float64).reshape(-1)
            n_bp = bp.shape[0]
            ends = np.empty(n_bp + 1)
            ends[:n_bp] = bp
        cdef double[::1] ends_v = ends
        ends_v[n_bp] = tv_v[n_out - 1]
        for i in range(n_bp):
            # (a bad breakpoint is caught whatever the others are: the checks see every one, NaN too)
            if not (isfinite(ends_v[i]) and tv_v[0] < ends_v[i] < tv_v[n_out - 1]
                    and (i == 0 or ends_v[i] > ends_v[i - 1])):
                raise ValueError("breakpoints: must be strictly increasing and strictly inside "
                                 f"(t_out[0], t_out[-1]) = ({tv_v[0]:g}, {tv_v[n_out - 1]:g})")
        self.keep = (capsule, tin, vin, tv, ends)
        self.n_out = n_out
        self.n_y = k.n_y
        self.p.k = k
        self.p.sens = mode == "sens"
        self.p.newton = nonlinear == "newton"
        self.p.rtol = rtol
        self.p.atol = atol
        self.p.h_max = h_max
        self.p.max_order = max_order
        self.p.max_steps = max_steps
        self.p.inp.t = &tin_v[0]
        self.p.inp.v = &vin_v[0] if n_u > 0 else NULL
        self.p.inp.n = <int>tin.shape[0]
        self.p.inp.n_u = n_u
        self.p.t_out = &tv_v[0]
        self.p.n_out = n_out
        self.p.ends = &ends_v[0]
        self.p.n_seg = <int>(n_bp + 1)
        self.s.p = &self.p
        if n_out == 1:
            return  # nothing to integrate: no CVODES objects
        cdef int rc = cv_solver_init(&self.s, &self.p)
        if rc != CV_OK:
            _raise(rc, self.s.err)

    def __dealloc__(self):
        cv_solver_free(&self.s)

    def solve(self, b, c, y0, out=None):
        """Integrate one vehicle.

        Parameters
        ----------
        b : array_like, shape (n_b,)
            Design variables.
        c : array_like, shape (n_c,)
            Fixed parameters.
        y0 : array_like, shape (n_y,)
            Initial coupled state at ``t_out[0]`` (layout as in :func:`solve`).
        out : ndarray, shape (n_out, n_y), optional
            Where to write the solution (C-contiguous float64, e.g. a row of a batch's output);
            a new array when None.

        Returns
        -------
        Y : ndarray, shape (n_out, n_y)
            The solution (``out`` when given).
        stats : dict
            As returned by :func:`solve`.

        Raises
        ------
        ValueError
            An argument has the wrong shape or is not finite (the message names it).
        CVodeError
            A CVODES call failed, the step budget ran out, or an output is not finite.
        """
        cdef const fws_kernel *k = self.p.k
        bv = _vector(b, "b", k.n_b)
        cv = _vector(c, "c", k.n_c)
        yv = _vector(y0, "y0", k.n_y)
        Y = out_array(out, (self.n_out, k.n_y))
        cdef const double[::1] b_v = bv, c_v = cv, y_v = yv
        cdef double[:, ::1] Y_v = Y
        cdef const double *bp = &b_v[0] if k.n_b > 0 else NULL
        cdef const double *cp = &c_v[0] if k.n_c > 0 else NULL
        cdef cv_stats st
        cdef int rc
        if self.busy:
            raise RuntimeError("Solver.solve: this solver is already solving in another thread; use one per thread")
        self.busy = 1
        try:
            with nogil:
                rc = cv_solve_one(&self.s, bp, cp, &y_v[0], &Y_v[0, 0], &st)
        finally:
            self.busy = 0
        if rc != CV_OK:
            _raise(rc, self.s.err)
        return Y, _stats_dict(&st)

    def solve_batch(self, b, c, y0, out=None, int n_threads=1):
        """Integrate many vehicles (rows of ``b`` and ``c``) in C, OpenMP over the vehicles.

        One parallel region over every vehicle (dynamic schedule), the GIL released for all of it, no
        Python per vehicle; each thread sets up one CVODES memory on its first vehicle and reuses it
        (``CVodeReInit``) for the next. Every vehicle's numbers are those of :meth:`solve` to the last
        bit, whatever the thread count. A failing vehicle (a CVODES failure, the step budget used up, a
        non-finite solution) does not stop the others: its status is recorded, its output rows are set
        to NaN, and the message of the lowest failed vehicle is returned.

        Parameters
        ----------
        b : array_like, shape (N, n_b)
            Design variables, one vehicle per row.
        c : array_like, shape (N, n_c)
            Fixed parameters, one vehicle per row.
        y0 : array_like, shape (n_y,) or (N, n_y)
            Initial coupled state, shared or per vehicle.
        out : ndarray, shape (N, n_out, n_y), optional
            Where to write the solutions (C-contiguous float64); a new array when None.
        n_threads : int, optional
            OpenMP threads (>= 1); at most the vehicles and the processors run.

        Returns
        -------
        Y : ndarray, shape (N, n_out, n_y)
            The solutions (``out`` when given); a failed vehicle's rows are NaN.
        status : ndarray of int, shape (N,)
            0 for a solved vehicle; negative for a failed one (-2: an allocation failed).
        message : str
            The message of the lowest failed vehicle ("" when none failed).
        counters : ndarray of int64, shape (N, len(BATCH_COUNTERS))
            Each vehicle's counters, columns :data:`BATCH_COUNTERS` (those of :meth:`solve`'s stats).

        Raises
        ------
        ValueError
            An argument has the wrong shape or is not finite, or ``n_threads < 1`` (the message names it).
        """
        cdef const fws_kernel *k = self.p.k
        cdef int n_y = k.n_y
        bv, cv, yv, Y, status, counters = batch_arguments(b, c, y0, out, n_threads, n_b=k.n_b, n_c=k.n_c, n_y=n_y,
                                                          n_out=self.n_out, n_counters=_N_COUNTERS)
        cdef Py_ssize_t N = bv.shape[0]
        if N == 0:
            return Y, status, "", counters
        cdef int nthreads = <int>min(n_threads, N, max(1, openmp.omp_get_num_procs()))
        cdef const double[:, ::1] b_v = bv
        cdef const double[:, ::1] c_v = cv
        cdef const double[::1] y_flat = yv.reshape(-1)
        cdef double[:, :, ::1] Y_v = Y
        cdef int[::1] st_v = status
        cdef int64_t[:, ::1] cnt_v = counters
        cdef cv_batch bt
        cdef Py_ssize_t t, lowest
        memset(&bt, 0, sizeof(cv_batch))
        bt.p = &self.p
        bt.b = &b_v[0, 0]
        bt.c = &c_v[0, 0] if k.n_c > 0 else NULL
        bt.y0 = &y_flat[0]
        bt.y0_stride = n_y if yv.ndim == 2 else 0
        bt.Y = &Y_v[0, 0, 0]
        bt.status = &st_v[0]
        bt.counters = &cnt_v[0, 0]
        bt.solvers = <cv_solver *>calloc(nthreads, sizeof(cv_solver))
        bt.first_bad = <Py_ssize_t *>calloc(nthreads, sizeof(Py_ssize_t))
        bt.msgs = <char *>calloc(nthreads, _ERR_LEN)
        try:
            if bt.solvers == NULL or bt.first_bad == NULL or bt.msgs == NULL:
                raise MemoryError(f"cvodes batch: cannot allocate the solvers of {nthreads} thread(s)")
            for t in range(nthreads):
                bt.first_bad[t] = N
            with nogil:
                cv_solve_batch(&bt, N, nthreads)
            lowest = 0
            for t in range(1, nthreads):
                if bt.first_bad[t] < bt.first_bad[lowest]:
                    lowest = t
            message = "" if bt.first_bad[lowest] == N else (bt.msgs + lowest * _ERR_LEN).decode(errors="replace")
        finally:
            if bt.solvers != NULL:
                for t in range(nthreads):
                    cv_solver_free(&bt.solvers[t])
            free(bt.solvers)
            free(bt.first_bad)
            free(bt.msgs)
        return Y, status, message, counters


cdef int _raise(int rc, const char *err) except -1:
    msg = err.decode(errors="replace")
    if rc == CV_NOMEM:
        raise MemoryError(msg)
    raise CVodeError(msg)


def solve(capsule, b, c, input_times, input_values, t_out, y0, *,
          double rtol, double atol, str mode="coupled", str nonlinear="fixedpoint",
          long max_steps=100000, int max_order=12, breakpoints=None, double h_max=0.0):
    """Integrate the coupled state/sensitivity system with CVODES Adams-Moulton.

    One :class:`Solver` used once: every argument is checked, then the whole integration runs in C.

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
        Coupled solution at `t_out` (``Y[0] = y0``), same layout as `y0`; every value finite.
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
        own message), the step budget ran out, or the solution is not finite
        (message: the time and the component).
    """
    solver = Solver(capsule, input_times, input_values, t_out, rtol=rtol, atol=atol, mode=mode,
                    nonlinear=nonlinear, max_steps=max_steps, max_order=max_order, breakpoints=breakpoints,
                    h_max=h_max)
    return solver.solve(b, c, y0)
