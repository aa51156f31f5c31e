/* Piecewise-linear inputs evaluated in C (hand-written; shared by all compiled solvers).
 *
 * An input is a table of n breakpoint times t[0..n) (non-decreasing; a repeated
 * time is a jump) and values v[n][n_u] (row-major). Outside the table the end
 * values are held. fws_input_eval is right-continuous (the value just after t),
 * fws_input_eval_left the limit from the left.
 */
#ifndef FWSENS_INPUT_H
#define FWSENS_INPUT_H

typedef struct {
    const double *t;
    const double *v;
    int n;
    int n_u;
} fws_input;

/* Largest i with t[i] <= x (strict: t[i] < x), -1 if none. */
static inline int fws_input_find(const fws_input *in, double x, int strict)
{
    int lo = -1, hi = in->n; /* invariant: t[lo] passes, t[hi] fails */
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        int pass = strict ? (in->t[mid] < x) : (in->t[mid] <= x);
        if (pass) lo = mid; else hi = mid;
    }
    return lo;
}

static inline void fws_input_interp(const fws_input *in, int i, double x, double *u)
{
    int k;
    if (i < 0) {
        for (k = 0; k < in->n_u; k++) u[k] = in->v[k];
    } else if (i >= in->n - 1) {
        for (k = 0; k < in->n_u; k++) u[k] = in->v[(in->n - 1) * in->n_u + k];
    } else {
        double w = (x - in->t[i]) / (in->t[i + 1] - in->t[i]);
        for (k = 0; k < in->n_u; k++)
            u[k] = (1.0 - w) * in->v[i * in->n_u + k] + w * in->v[(i + 1) * in->n_u + k];
    }
}

static inline void fws_input_eval(const fws_input *in, double x, double *u)
{
    fws_input_interp(in, fws_input_find(in, x, 0), x, u);
}

static inline void fws_input_eval_left(const fws_input *in, double x, double *u)
{
    fws_input_interp(in, fws_input_find(in, x, 1), x, u);
}

/* The input as seen by an integrator restricted to the segment [lo, hi] between two
 * breakpoints: outside it, the linear piece at the nearest end is extended. Integrators
 * that cannot stop exactly at a breakpoint (VODE has no tcrit) step past it while the
 * solution must still see a smooth input. */
static inline void fws_input_eval_segment(const fws_input *in, double x, double lo, double hi, double *u)
{
    int i, k;
    double ref;
    if (x <= hi && x >= lo) {
        fws_input_eval(in, x, u);
        return;
    }
    ref = x > hi ? hi : lo;
    i = x > hi ? fws_input_find(in, hi, 1) : fws_input_find(in, lo, 0);  /* the piece inside the segment */
    if (i < 0 || i >= in->n - 1) {
        fws_input_interp(in, i, ref, u); /* held end value: constant extension */
        return;
    }
    for (k = 0; k < in->n_u; k++) {
        double slope = (in->v[(i + 1) * in->n_u + k] - in->v[i * in->n_u + k]) / (in->t[i + 1] - in->t[i]);
        double w = (ref - in->t[i]) / (in->t[i + 1] - in->t[i]);
        double at = (1.0 - w) * in->v[i * in->n_u + k] + w * in->v[(i + 1) * in->n_u + k];
        u[k] = at + slope * (x - ref);
    }
}

#endif
