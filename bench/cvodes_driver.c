/*
 * A minimal hand-written CVODES driver: the reference the fwsens wrapper is measured against
 * (bench/bench_cvodes_wrapper.py compiles it at run time, with the kernels' flags, together with
 * the generated kernel source of one model, into a shared library it calls through ctypes).
 *
 * It does the arithmetic of fwsens's ``cvodes`` backend (mode "coupled", fixed point) and nothing
 * else: one CVODES Adams-Moulton memory on the coupled n_y system, scalar tolerances, a maximum
 * order, fused vector operations, the generated coupled RHS with the input table evaluated by
 * fwsens_input.h (left limit at the end of the span), a stop time at the last output, and one
 * CVode call per output time. No breakpoints, no step budget bookkeeping, no finiteness checks:
 * the cheapest honest way to get the same numbers out of the same CVODES.
 *
 * The kernel is chosen at compile time: -DFWSB_KERNEL=fws_kernel_<model>.
 */
#include <stddef.h>

#include <cvodes/cvodes.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunnonlinsol/sunnonlinsol_fixedpoint.h>

#include "fwsens_input.h"
#include "fwsens_kernel.h"

#ifndef FWSB_KERNEL
#error "define FWSB_KERNEL, e.g. -DFWSB_KERNEL=fws_kernel_bicycle_fws"
#endif
const fws_kernel *FWSB_KERNEL(const char *variant);

#define FWSB_MAX_U 16

typedef struct {
    const fws_kernel *k;
    const double *b, *c;
    fws_input inp;
    double t_end;
    double u[FWSB_MAX_U];
} fwsb_data;

static int fwsb_rhs(sunrealtype t, N_Vector y, N_Vector ydot, void *user_data)
{
    fwsb_data *d = (fwsb_data *)user_data;
    if (t >= d->t_end)
        fws_input_eval_left(&d->inp, t, d->u);
    else
        fws_input_eval(&d->inp, t, d->u);
    d->k->fn[FWS_FN_RHS](t, NV_DATA_S(y), d->b, d->c, d->u, NV_DATA_S(ydot));
    return 0;
}

/* n_y of the compiled-in kernel (the caller sizes its arrays with it). */
int fwsb_n_y(void) { return FWSB_KERNEL("")->n_y; }

/*
 * Solve once: Y (n_out x n_y, row-major) at t_out from y0 at t_out[0]; *steps and *rhs_evals get
 * CVODES's counters. Returns 0, or the failing CVODES flag (negative), or 1 for bad sizes.
 */
int fwsb_solve(const double *b, const double *c, const double *input_times, const double *input_values,
               int n_k, const double *t_out, int n_out, const double *y0, double rtol, double atol,
               int max_order, double *Y, long *steps, long *rhs_evals)
{
    const fws_kernel *k = FWSB_KERNEL("");
    fwsb_data d;
    SUNContext ctx = NULL;
    N_Vector y = NULL;
    SUNNonlinearSolver nls = NULL;
    void *mem = NULL;
    sunrealtype tret;
    int flag = 0, i, m, n_y = k->n_y;

    if (k->n_u > FWSB_MAX_U || n_out < 2)
        return 1;
    d.k = k;
    d.b = b;
    d.c = c;
    d.inp.t = input_times;
    d.inp.v = input_values;
    d.inp.n = n_k;
    d.inp.n_u = k->n_u;
    d.t_end = t_out[n_out - 1];

    if (SUNContext_Create(NULL, &ctx) != 0)
        return -1;
    y = N_VNew_Serial(n_y, ctx);
    N_VEnableFusedOps_Serial(y, SUNTRUE);
    for (i = 0; i < n_y; i++)
        NV_DATA_S(y)[i] = y0[i];
    mem = CVodeCreate(CV_ADAMS, ctx);
    flag = CVodeInit(mem, fwsb_rhs, t_out[0], y);
    if (flag == 0) flag = CVodeSStolerances(mem, rtol, atol);
    if (flag == 0) flag = CVodeSetUserData(mem, &d);
    if (flag == 0) flag = CVodeSetMaxOrd(mem, max_order);
    if (flag == 0) flag = CVodeSetMaxNumSteps(mem, 100000);
    nls = SUNNonlinSol_FixedPoint(y, 0, ctx);
    if (flag == 0) flag = CVodeSetNonlinearSolver(mem, nls);
    if (flag == 0) flag = CVodeSetStopTime(mem, d.t_end);

    for (i = 0; i < n_y; i++)
        Y[i] = y0[i];
    for (m = 1; m < n_out && flag >= 0; m++) {
        flag = CVode(mem, t_out[m], y, &tret, CV_NORMAL);
        for (i = 0; i < n_y; i++)
            Y[(size_t)m * n_y + i] = NV_DATA_S(y)[i];
    }
    if (flag >= 0) {
        flag = 0;
        CVodeGetNumSteps(mem, steps);
        CVodeGetNumRhsEvals(mem, rhs_evals);
    }
    CVodeFree(&mem);
    SUNNonlinSolFree(nls);
    N_VDestroy(y);
    SUNContext_Free(&ctx);
    return flag;
}
