/* The adjoint gradient of a scalar objective of a generated model, linear or not (hand-written).
 *
 *     J = int_t0^T (z - z_ref)^T W (z - z_ref) dt + p^T z(T),     z' = f(z, b, u; c),  z(t0) = z0
 *
 * Forward: the states and the running cost [z; int phi] by DOP853 (fwsens_dop853.h), the dense output of
 * every step kept (8 (n_z + 1) doubles a step: the memory does not grow with the design variables).
 * Backward, in tau = T - t, from lambda(T) = p:
 *
 *     d lambda/d tau = A(z)^T lambda + (W + W^T)(z - z_ref),    dJ/db = int f_b(z)^T lambda dtau,
 *
 * with A = df/dz and f_b = df/db of the kernel at z(t) from the forward dense output (order 7). The backward
 * solve integrates lambda alone (n_z components whatever n_b, where direct differentiation integrates
 * n_z (1 + n_b)); the gradient's integral is a Gauss-Legendre quadrature of 5 nodes (exact to degree 9) on each
 * accepted backward step, lambda from that step's dense output: f_b is evaluated 5 times a step instead of at
 * all 12 stages, and the gradient's n_b components are not in the step size control (on the docs'
 * double-track model, f_b's 473 Magic Formula derivatives were most of the backward pass). Both passes are
 * split at the same segment ends (input breakpoints, the
 * reference's times) and step exactly onto them; in each segment the input is that segment's piece (its
 * left limit at its end), as in the forward solve of the coupled system.
 */
#ifndef FWSENS_ADJOINT_H
#define FWSENS_ADJOINT_H

#include "fwsens_dop853.h"

#define FWS_ADJ_STIFF_HINT "an explicit method's step is bounded by stability there, and gradient() integrates with " \
    "DOP853 only; for a stiff vehicle, direct differentiation by simulate(method='cvodes', nonlinear='newton')"

typedef struct {
    const fws_kernel *k;
    double rtol, atol;   /* the local error test of both passes */
    long max_steps;      /* budget of each pass */
    fws_input inp;       /* the inputs */
    fws_input ref;       /* z_ref: n_u = n_z values a row; ref.n = 0: none */
    const double *W;     /* n_z x n_z, row-major */
    const double *pT;    /* n_z: the terminal weights */
    double t0;
    const double *ends;  /* n_seg: the segment ends, the last one T */
    int n_seg;
} fws_adj_problem;

typedef struct {
    const fws_adj_problem *p;
    const double *b, *c;
    double *buf;         /* owner of u, zr, z, zfull, e, A, fb, lam, q */
    double *u, *zr, *z, *zfull, *e, *A, *fb, *lam, *q;
    double t_seg_start, t_seg_end;
    int seg;             /* the segment being integrated */
    double T;
    /* the forward pass's steps: start, length, dense output (8 (n_z + 1)) */
    double *step_t, *step_h, *step_rc;
    long n_steps, cap;
    long *seg_first;     /* n_seg + 1: first stored step of each segment */
    char err[FWS_RK_ERR_LEN];
} fws_adj_solver;

static inline void fws_adj_ref(const fws_adj_solver *s, double t, double *zr)
{
    int i, n_z = s->p->k->n_z;
    if (s->p->ref.n == 0) {
        for (i = 0; i < n_z; i++) zr[i] = 0.0;
        return;
    }
    fws_rk_input(&s->p->ref, t, s->t_seg_end, zr);
}

/* forward: [z; int phi]' = [f(z); (z - z_ref)^T W (z - z_ref)] */
static void fws_adj_forward_rhs(void *ctx, double t, const double *y, double *out)
{
    fws_adj_solver *s = (fws_adj_solver *)ctx;
    const fws_adj_problem *p = s->p;
    int n_z = p->k->n_z, i, j;
    double phi = 0.0;
    fws_rk_input(&p->inp, t, s->t_seg_end, s->u);
    p->k->fn[FWS_FN_F](t, y, s->b, s->c, s->u, out);
    fws_adj_ref(s, t, s->zr);
    for (i = 0; i < n_z; i++) s->e[i] = y[i] - s->zr[i];
    for (i = 0; i < n_z; i++)
        for (j = 0; j < n_z; j++) phi += s->e[i] * p->W[i * n_z + j] * s->e[j];
    out[n_z] = phi;
}

static int fws_adj_store(void *octx, fws_rk_core *w, double t, double h, double t_new)
{
    fws_adj_solver *s = (fws_adj_solver *)octx;
    size_t m = (size_t)8 * w->n;
    (void)t_new;
    if (s->n_steps == s->cap) {
        long cap = s->cap ? 2 * s->cap : 64;
        double *nt = (double *)realloc(s->step_t, (size_t)cap * sizeof(double));
        double *nh = nt ? (double *)realloc(s->step_h, (size_t)cap * sizeof(double)) : NULL;
        double *nr = nh ? (double *)realloc(s->step_rc, (size_t)cap * m * sizeof(double)) : NULL;
        if (nt) s->step_t = nt;
        if (nh) s->step_h = nh;
        if (nr == NULL) {
            snprintf(s->err, FWS_RK_ERR_LEN, "adjoint: cannot keep %ld forward steps", cap);
            return FWS_RK_NOMEM;
        }
        s->step_rc = nr;
        s->cap = cap;
    }
    fws_rk_dense(w, t, h);
    s->step_t[s->n_steps] = t;
    s->step_h[s->n_steps] = h;
    memcpy(s->step_rc + (size_t)s->n_steps * m, w->rc, m * sizeof(double));
    s->n_steps++;
    return FWS_RK_OK;
}

/* z(t) from the dense output of the forward step of the current segment that holds t. */
static inline void fws_adj_state(const fws_adj_solver *s, double t, double *z)
{
    int n = s->p->k->n_z + 1;
    long lo = s->seg_first[s->seg], hi = s->seg_first[s->seg + 1] - 1;
    double theta;
    while (lo < hi) { /* the last step starting at or before t */
        long mid = (lo + hi + 1) / 2;
        if (s->step_t[mid] <= t) lo = mid; else hi = mid - 1;
    }
    theta = (t - s->step_t[lo]) / s->step_h[lo];
    if (theta < 0.0) theta = 0.0;
    if (theta > 1.0) theta = 1.0;
    fws_rk_interp(s->step_rc + (size_t)lo * 8 * n, n, theta, s->zfull);
    memcpy(z, s->zfull, (size_t)(n - 1) * sizeof(double));
}

/* the physical time of backward time tau, within the segment being integrated
 * (T - (T - t) may miss t by an ulp: a jump at the segment's start must not leak in) */
static inline double fws_adj_time(const fws_adj_solver *s, double tau)
{
    double t = s->T - tau;
    if (t < s->t_seg_start) t = s->t_seg_start;
    if (t > s->t_seg_end) t = s->t_seg_end;
    return t;
}

/* backward, in tau = T - t: lambda' = A^T lambda + (W + W^T) e */
static void fws_adj_backward_rhs(void *ctx, double tau, const double *y, double *out)
{
    fws_adj_solver *s = (fws_adj_solver *)ctx;
    const fws_adj_problem *p = s->p;
    int n_z = p->k->n_z, i, j;
    double t = fws_adj_time(s, tau);
    fws_adj_state(s, t, s->z);
    fws_rk_input(&p->inp, t, s->t_seg_end, s->u);
    p->k->fn[FWS_FN_A](t, s->z, s->b, s->c, s->u, s->A);
    fws_adj_ref(s, t, s->zr);
    for (i = 0; i < n_z; i++) s->e[i] = s->z[i] - s->zr[i];
    for (j = 0; j < n_z; j++) {
        double acc = 0.0;
        for (i = 0; i < n_z; i++) acc += s->A[i * n_z + j] * y[i] + (p->W[j * n_z + i] + p->W[i * n_z + j]) * s->e[i];
        out[j] = acc;
    }
}

/* Gauss-Legendre on [0, 1], 5 nodes: exact for polynomials of degree 9 */
static const double FWS_GL5_THETA[5] = {0.04691007703066800, 0.23076534494715845, 0.5, 0.76923465505284155,
                                        0.95308992296933200};
static const double FWS_GL5_WEIGHT[5] = {0.11846344252809454, 0.23931433524968324, 0.28444444444444444,
                                         0.23931433524968324, 0.11846344252809454};

/* After each accepted backward step tau -> tau + h: q += int over the step of f_b(z)^T lambda dtau. */
static int fws_adj_quadrature(void *octx, fws_rk_core *w, double tau, double h, double tau_new)
{
    fws_adj_solver *s = (fws_adj_solver *)octx;
    const fws_adj_problem *p = s->p;
    int n_z = p->k->n_z, n_b = p->k->n_b, i, j, node;
    (void)tau_new;
    fws_rk_dense(w, tau, h);
    for (node = 0; node < 5; node++) {
        double t = fws_adj_time(s, tau + FWS_GL5_THETA[node] * h), wh = FWS_GL5_WEIGHT[node] * h;
        fws_rk_interp(w->rc, n_z, FWS_GL5_THETA[node], s->lam);
        fws_adj_state(s, t, s->z);
        fws_rk_input(&p->inp, t, s->t_seg_end, s->u);
        p->k->fn[FWS_FN_F_B](t, s->z, s->b, s->c, s->u, s->fb);
        for (j = 0; j < n_b; j++) {
            double acc = 0.0;
            for (i = 0; i < n_z; i++) acc += s->fb[i * n_b + j] * s->lam[i];
            s->q[j] += wh * acc;
        }
    }
    return FWS_RK_OK;
}

static inline void fws_adj_free(fws_adj_solver *s)
{
    free(s->buf);
    free(s->step_t);
    free(s->step_h);
    free(s->step_rc);
    free(s->seg_first);
    memset(s, 0, sizeof(*s));
}

/* The solver's state for one vehicle: its buffers (u, zr, z, zfull, e, A, fb, lam, q) and the segments' first
 * steps. */
static inline int fws_adj_setup(fws_adj_solver *s, const fws_adj_problem *p, const double *b, const double *c)
{
    const fws_kernel *k = p->k;
    int n_z = k->n_z, n_b = k->n_b, n_u = k->n_u;
    size_t nbuf = (size_t)(n_u + 1) + 5 * (size_t)n_z + 1 + (size_t)n_z * n_z + (size_t)n_z * (n_b > 0 ? n_b : 1)
                  + (size_t)n_b;
    memset(s, 0, sizeof(*s));
    s->p = p;
    s->b = b;
    s->c = c;
    s->T = p->ends[p->n_seg - 1];
    s->buf = (double *)calloc(nbuf, sizeof(double));
    s->seg_first = (long *)calloc((size_t)p->n_seg + 1, sizeof(long));
    if (s->buf == NULL || s->seg_first == NULL) {
        snprintf(s->err, FWS_RK_ERR_LEN, "gradient: cannot allocate %zu doubles of work space", nbuf);
        return FWS_RK_NOMEM;
    }
    s->u = s->buf;
    s->zr = s->u + (n_u + 1);
    s->z = s->zr + n_z;
    s->zfull = s->z + n_z;
    s->e = s->zfull + n_z + 1;
    s->A = s->e + n_z;
    s->fb = s->A + (size_t)n_z * n_z;
    s->lam = s->fb + (size_t)n_z * (n_b > 0 ? n_b : 1);
    s->q = s->lam + n_z;
    return FWS_RK_OK;
}

/* A DOP853 core of n components for one of the passes, its counters in st. */
static inline int fws_adj_core(fws_rk_core *w, fws_adj_solver *s, int n, const char *who, fws_rk_fn f,
                               fws_rk_stats *st)
{
    int rc = fws_rk_core_init(w, n, s->err);
    if (rc != FWS_RK_OK) return rc;
    w->who = who;
    w->stiff_hint = FWS_ADJ_STIFF_HINT;
    w->rtol = s->p->rtol;
    w->atol = s->p->atol;
    w->f = f;
    w->ctx = s;
    w->st = st;
    st->segments = s->p->n_seg;
    return FWS_RK_OK;
}

/* Every segment forward from t0 (w->y holds the start); on_step after each accepted step (may be NULL). */
static inline int fws_adj_forward(fws_rk_core *w, fws_adj_solver *s, fws_rk_on_step on_step, const char *t_final)
{
    const fws_adj_problem *p = s->p;
    double t = p->t0;
    int seg, rc;
    for (seg = 0; seg < p->n_seg; seg++) {
        s->seg_first[seg] = s->n_steps;
        s->t_seg_end = p->ends[seg];
        rc = fws_rk_segment(w, t, p->ends[seg], p->max_steps, t_final, on_step, s, s->err);
        if (rc != FWS_RK_OK) return rc;
        t = p->ends[seg];
    }
    s->seg_first[p->n_seg] = s->n_steps;
    return FWS_RK_OK;
}

/* J and dJ/db (grad, n_b) for the vehicle (b, c) from z0; fst/bst get each pass's counters. value_only: the
 * forward pass alone (J; nothing kept, no backward pass: what a solve of the states alone costs).
 * FWS_RK_OK, or FWS_RK_FAILED / FWS_RK_NOMEM with the message in s->err. */
static inline int fws_adj_solve(fws_adj_solver *s, const fws_adj_problem *p, const double *b, const double *c,
                                const double *z0, double *J, double *grad, fws_rk_stats *fst, fws_rk_stats *bst,
                                int value_only)
{
    int n_z = p->k->n_z, n_b = p->k->n_b, seg, i, rc;
    fws_rk_core w;
    char t_final[32];

    memset(fst, 0, sizeof(*fst));
    memset(bst, 0, sizeof(*bst));
    if ((rc = fws_adj_setup(s, p, b, c)) != FWS_RK_OK) return rc;
    snprintf(t_final, sizeof(t_final), "%g", s->T);

    /* forward */
    rc = fws_adj_core(&w, s, n_z + 1, "adjoint gradient, forward pass (DOP853)", fws_adj_forward_rhs, fst);
    if (rc != FWS_RK_OK) return rc;
    for (i = 0; i < n_z; i++) w.y[i] = z0[i];
    w.y[n_z] = 0.0;
    rc = fws_adj_forward(&w, s, value_only ? NULL : fws_adj_store, t_final);
    if (rc != FWS_RK_OK) {
        fws_rk_core_free(&w);
        return rc;
    }
    *J = w.y[n_z];
    for (i = 0; i < n_z; i++) *J += p->pT[i] * w.y[i];
    fws_rk_core_free(&w);
    if (!isfinite(*J)) {
        snprintf(s->err, FWS_RK_ERR_LEN, "adjoint gradient: the objective is not finite (J = %g)", *J);
        return FWS_RK_FAILED;
    }
    if (value_only) return FWS_RK_OK;

    /* backward */
    rc = fws_adj_core(&w, s, n_z, "adjoint gradient, backward pass (DOP853)", fws_adj_backward_rhs, bst);
    if (rc != FWS_RK_OK) return rc;
    w.reversed = 1;
    w.T = s->T;
    for (i = 0; i < n_z; i++) w.y[i] = p->pT[i];
    for (seg = p->n_seg - 1; seg >= 0; seg--) {
        double t_start = seg > 0 ? p->ends[seg - 1] : p->t0;
        s->seg = seg;
        s->t_seg_start = t_start;
        s->t_seg_end = p->ends[seg];
        rc = fws_rk_segment(&w, s->T - p->ends[seg], s->T - t_start, p->max_steps, t_final, fws_adj_quadrature, s,
                            s->err);
        if (rc != FWS_RK_OK) {
            fws_rk_core_free(&w);
            return rc;
        }
    }
    for (i = 0; i < n_b; i++) grad[i] = s->q[i];
    fws_rk_core_free(&w);
    for (i = 0; i < n_b; i++) {
        if (!isfinite(grad[i])) {
            snprintf(s->err, FWS_RK_ERR_LEN, "adjoint gradient: the gradient is not finite (component %d)", i);
            return FWS_RK_FAILED;
        }
    }
    return FWS_RK_OK;
}

/* ---- the same gradient by direct differentiation: the coupled system and J's quadratures ---- */

/* [z; vec(S); int phi; G]' = [f; f_z S + f_b; e^T W e; e^T (W + W^T) S], G(T) + S(T)^T p = dJ/db */
static void fws_fwd_rhs(void *ctx, double t, const double *y, double *out)
{
    fws_adj_solver *s = (fws_adj_solver *)ctx;
    const fws_adj_problem *p = s->p;
    const fws_kernel *k = p->k;
    int n_z = k->n_z, n_b = k->n_b, n_y = k->n_y, i, l, j;
    double phi = 0.0;
    fws_rk_input(&p->inp, t, s->t_seg_end, s->u);
    k->fn[FWS_FN_RHS](t, y, s->b, s->c, s->u, out);
    fws_adj_ref(s, t, s->zr);
    for (i = 0; i < n_z; i++) s->e[i] = y[i] - s->zr[i];
    for (i = 0; i < n_z; i++) {
        double we = 0.0;
        for (l = 0; l < n_z; l++) {
            phi += s->e[i] * p->W[i * n_z + l] * s->e[l];
            we += s->e[l] * (p->W[l * n_z + i] + p->W[i * n_z + l]);
        }
        s->z[i] = we; /* (e^T (W + W^T))_i */
    }
    out[n_y] = phi;
    for (j = 0; j < n_b; j++) {
        double acc = 0.0;
        for (i = 0; i < n_z; i++) acc += s->z[i] * y[n_z + i * n_b + j];
        out[n_y + 1 + j] = acc;
    }
}

/* J and dJ/db by direct differentiation (n_z (1 + n_b) + 1 + n_b components, all in the error test). */
static inline int fws_fwd_solve(fws_adj_solver *s, const fws_adj_problem *p, const double *b, const double *c,
                                const double *z0, double *J, double *grad, fws_rk_stats *st)
{
    const fws_kernel *k = p->k;
    int n_z = k->n_z, n_b = k->n_b, n_y = k->n_y, i, j, rc;
    fws_rk_core w;
    char t_final[32];

    memset(st, 0, sizeof(*st));
    if ((rc = fws_adj_setup(s, p, b, c)) != FWS_RK_OK) return rc;
    snprintf(t_final, sizeof(t_final), "%g", s->T);
    rc = fws_adj_core(&w, s, n_y + 1 + n_b, "forward gradient (DOP853)", fws_fwd_rhs, st);
    if (rc != FWS_RK_OK) return rc;
    for (i = 0; i < n_z; i++) w.y[i] = z0[i];
    rc = fws_adj_forward(&w, s, NULL, t_final);
    if (rc != FWS_RK_OK) {
        fws_rk_core_free(&w);
        return rc;
    }
    *J = w.y[n_y];
    for (i = 0; i < n_z; i++) *J += p->pT[i] * w.y[i];
    for (j = 0; j < n_b; j++) {
        grad[j] = w.y[n_y + 1 + j];
        for (i = 0; i < n_z; i++) grad[j] += p->pT[i] * w.y[n_z + i * n_b + j];
    }
    fws_rk_core_free(&w);
    if (!isfinite(*J)) {
        snprintf(s->err, FWS_RK_ERR_LEN, "forward gradient: the objective is not finite (J = %g)", *J);
        return FWS_RK_FAILED;
    }
    for (j = 0; j < n_b; j++) {
        if (!isfinite(grad[j])) {
            snprintf(s->err, FWS_RK_ERR_LEN, "forward gradient: the gradient is not finite (component %d)", j);
            return FWS_RK_FAILED;
        }
    }
    return FWS_RK_OK;
}

#endif
