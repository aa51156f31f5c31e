/* DOP853 for the coupled state/sensitivity system of a generated kernel (hand-written).
 *
 * The explicit Runge-Kutta method of order 8 of Dormand and Prince with the error
 * estimator of orders 5 and 3 and the dense output of order 7 (E. Hairer, S. P. Norsett,
 * G. Wanner, Solving Ordinary Differential Equations I, 2nd ed., Springer 1993, section II.10;
 * the coefficients as published with Hairer's code DOP853, 30 digits, rounded here to double).
 * Error norm, step-size control (exponent 1/8, factors in [1/3, 6], safety 0.9), the initial
 * step and the stiffness test follow section II.4 and II.10 of the same book.
 *
 * One vehicle = one fws_rk_solver (work arrays for n_y components) and a read-only
 * fws_rk_problem (kernel, input table, output times, segments, tolerances) that several
 * threads may share. The integration is split at the segment ends (input breakpoints and the
 * last output time), stepping exactly onto each: a segment sees the input's left limit at its
 * end (as the CVODES wrapper does), and the next one starts afresh (a new first step). Output
 * times inside a step are filled by the dense output (three more right-hand sides per step
 * that holds an output); an output at a segment end is the step's end value itself.
 */
#ifndef FWSENS_DOP853_H
#define FWSENS_DOP853_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fwsens_input.h"
#include "fwsens_kernel.h"

#define FWS_RK_OK 0
#define FWS_RK_FAILED (-1) /* budget used up, step size too small, non-finite solution (err says which) */
#define FWS_RK_NOMEM (-2)
#define FWS_RK_ERR_LEN 1024

/* ---- the coefficients (Hairer, Norsett & Wanner 1993; DOP853) ---- */

static const double fws_d853_c[16] = {
    0.0,
    0.526001519587677318785587544488e-01,
    0.789002279381515978178381316732e-01,
    0.118350341907227396726757197510,
    0.281649658092772603273242802490,
    0.333333333333333333333333333333,
    0.25,
    0.307692307692307692307692307692,
    0.651282051282051282051282051282,
    0.6,
    0.857142857142857142857142857142,
    1.0,
    1.0,
    0.1,
    0.2,
    0.777777777777777777777777777778,
};

/* a[i][j], stage i (0-based) from stages j < i; rows 12 (the weights b of the 8th-order solution,
 * whose stage 12 is f at the new point) and 13-15 (the dense output's extra stages). */
static const double fws_d853_a[16][16] = {
    {0},
    {5.26001519587677318785587544488e-2},
    {1.97250569845378994544595329183e-2, 5.91751709536136983633785987549e-2},
    {2.95875854768068491816892993775e-2, 0.0, 8.87627564304205475450678981324e-2},
    {2.41365134159266685502369798665e-1, 0.0, -8.84549479328286085344864962717e-1,
     9.24834003261792003115737966543e-1},
    {3.7037037037037037037037037037e-2, 0.0, 0.0, 1.70828608729473871279604482173e-1,
     1.25467687566822425016691814123e-1},
    {3.7109375e-2, 0.0, 0.0, 1.70252211019544039314978060272e-1, 6.02165389804559606850219397283e-2,
     -1.7578125e-2},
    {3.70920001185047927108779319836e-2, 0.0, 0.0, 1.70383925712239993810214054705e-1,
     1.07262030446373284651809199168e-1, -1.53194377486244017527936158236e-2,
     8.27378916381402288758473766002e-3},
    {6.24110958716075717114429577812e-1, 0.0, 0.0, -3.36089262944694129406857109825,
     -8.68219346841726006818189891453e-1, 2.75920996994467083049415600797e1,
     2.01540675504778934086186788979e1, -4.34898841810699588477366255144e1},
    {4.77662536438264365890433908527e-1, 0.0, 0.0, -2.48811461997166764192642586468,
     -5.90290826836842996371446475743e-1, 2.12300514481811942347288949897e1,
     1.52792336328824235832596922938e1, -3.32882109689848629194453265587e1,
     -2.03312017085086261358222928593e-2},
    {-9.3714243008598732571704021658e-1, 0.0, 0.0, 5.18637242884406370830023853209,
     1.09143734899672957818500254654, -8.14978701074692612513997267357,
     -1.85200656599969598641566180701e1, 2.27394870993505042818970056734e1,
     2.49360555267965238987089396762, -3.0467644718982195003823669022},
    {2.27331014751653820792359768449, 0.0, 0.0, -1.05344954667372501984066689879e1,
     -2.00087205822486249909675718444, -1.79589318631187989172765950534e1,
     2.79488845294199600508499808837e1, -2.85899827713502369474065508674,
     -8.87285693353062954433549289258, 1.23605671757943030647266201528e1,
     6.43392746015763530355970484046e-1},
    {5.42937341165687622380535766363e-2, 0.0, 0.0, 0.0, 0.0, 4.45031289275240888144113950566,
     1.89151789931450038304281599044, -5.8012039600105847814672114227,
     3.1116436695781989440891606237e-1, -1.52160949662516078556178806805e-1,
     2.01365400804030348374776537501e-1, 4.47106157277725905176885569043e-2},
    {5.61675022830479523392909219681e-2, 0.0, 0.0, 0.0, 0.0, 0.0, 2.53500210216624811088794765333e-1,
     -2.46239037470802489917441475441e-1, -1.24191423263816360469010140626e-1,
     1.5329179827876569731206322685e-1, 8.20105229563468988491666602057e-3,
     7.56789766054569976138603589584e-3, -8.298e-3},
    {3.18346481635021405060768473261e-2, 0.0, 0.0, 0.0, 0.0, 2.83009096723667755288322961402e-2,
     5.35419883074385676223797384372e-2, -5.49237485713909884646569340306e-2, 0.0, 0.0,
     -1.08347328697249322858509316994e-4, 3.82571090835658412954920192323e-4,
     -3.40465008687404560802977114492e-4, 1.41312443674632500278074618366e-1},
    {-4.28896301583791923408573538692e-1, 0.0, 0.0, 0.0, 0.0, -4.69762141536116384314449447206,
     7.68342119606259904184240953878, 4.06898981839711007970213554331,
     3.56727187455281109270669543021e-1, 0.0, 0.0, 0.0, -1.39902416515901462129418009734e-3,
     2.9475147891527723389556272149, -9.15095847217987001081870187138},
};

/* The 3rd-order weights are b - bhh on stages 0, 8, 11 (bhh: 0.2440944881889763779527559055118,
 * 0.7338466882816118573413617415469, 0.2205882352941176470588235294118e-1); the 5th-order error weights: */
static const double fws_d853_bhh[3] = {0.244094488188976377952755905512, 0.733846688281611857341361741547,
                                       0.220588235294117647058823529412e-1};
static const double fws_d853_e5[12] = {
    0.1312004499419488073250102996e-1, 0.0, 0.0, 0.0, 0.0, -0.1225156446376204440720569753e1,
    -0.4957589496572501915214079952, 0.1664377182454986536961530415e1, -0.3503288487499736816886487290,
    0.3341791187130174790297318841, 0.8192320648511571246570742613e-1, -0.2235530786388629525884427845e-1,
};

/* The dense output's coefficients d[4][16] on stages 0, 5..15 (stage 12 = f at the new point). */
static const double fws_d853_d[4][16] = {
    {-0.84289382761090128651353491142e1, 0.0, 0.0, 0.0, 0.0, 0.56671495351937776962531783590,
     -0.30689499459498916912797304727e1, 0.23846676565120698287728149680e1, 0.21170345824450282767155149946e1,
     -0.87139158377797299206789907490, 0.22404374302607882758541771650e1, 0.63157877876946881815570249290,
     -0.88990336451333310820698117400e-1, 0.18148505520854727256656404962e2, -0.91946323924783554000451984436e1,
     -0.44360363875948939664310572000e1},
    {0.10427508642579134603413151009e2, 0.0, 0.0, 0.0, 0.0, 0.24228349177525818288430175319e3,
     0.16520045171727028198505394887e3, -0.37454675472269020279518312152e3, -0.22113666853125306036270938578e2,
     0.77334326684722638389603898808e1, -0.30674084731089398182061213626e2, -0.93321305264302278729567221706e1,
     0.15697238121770843886131091075e2, -0.31139403219565177677282850411e2, -0.93529243588444783865713862664e1,
     0.35816841486394083752465898540e2},
    {0.19985053242002433820987653617e2, 0.0, 0.0, 0.0, 0.0, -0.38703730874935176555105901742e3,
     -0.18917813819516756882830838328e3, 0.52780815920542364900561016686e3, -0.11573902539959630126141871134e2,
     0.68812326946963000169666922661e1, -0.10006050966910838403183860980e1, 0.77771377980534432092869265740,
     -0.27782057523535084065932004339e1, -0.60196695231264120758267380846e2, 0.84320405506677161018159903784e2,
     0.11992291136182789328035130030e2},
    {-0.25693933462703749003312586129e2, 0.0, 0.0, 0.0, 0.0, -0.15418974869023643374053993627e3,
     -0.23152937917604549567536039109e3, 0.35763911791061412378285349910e3, 0.93405324183624310003907691704e2,
     -0.37458323136451633156875139351e2, 0.10409964950896230045147246184e3, 0.29840293426660503123344363579e2,
     -0.43533456590011143754432175058e2, 0.96324553959188282948394950600e2, -0.39177261675615439165231486172e2,
     -0.14972683625798562581422125276e3},
};

/* ---- the stepper: one dimension, any right-hand side ---- */

typedef void (*fws_rk_fn)(void *ctx, double t, const double *y, double *out);

typedef struct {
    long steps;          /* attempted steps (accepted + rejected) */
    long accepted;
    long rejected;
    long rhs_evals;      /* every right-hand side, the dense output's and the first steps' included */
    long dense_steps;    /* accepted steps that evaluated the dense output */
    long stiff_tests;    /* stiffness tests that found h |lambda| > 6.1 (Hairer's test, each accepted step) */
    double last_step;
    int segments;
} fws_rk_stats;

typedef struct {
    int n;
    double rtol, atol;   /* the local error test: sk = atol + rtol max(|y|, |y_new|) per component */
    double h_max;        /* 0: unlimited */
    double h0;           /* first step of a segment; 0: estimated (fws_rk_first_step) */
    fws_rk_fn f;
    void *ctx;
    fws_rk_stats *st;    /* where the counters go */
    int stiff_run, nonstiff_run;
    double stiff_at;     /* where Hairer's test first found the run stiff (15 such steps, < 6 others between); NAN */
    const char *who;     /* the messages' first word: "dop853", "adjoint backward pass", ... */
    const char *stiff_hint; /* what a message about a stiff run advises */
    int reversed;        /* the integration variable is tau = T - t: messages give t */
    double T;
    double *work;        /* owner of every array below */
    double *K[16];       /* stage derivatives, n each */
    double *y, *ynew, *ytmp, *y12;
    double *rc;          /* 8 n: the dense output of the last dense step (fws_rk_interp) */
} fws_rk_core;

static inline int fws_rk_core_init(fws_rk_core *w, int n, char *err)
{
    int i;
    size_t total = (size_t)(n > 0 ? n : 1) * (16 + 4 + 8);
    memset(w, 0, sizeof(*w));
    w->n = n;
    w->work = (double *)calloc(total, sizeof(double));
    if (w->work == NULL) {
        snprintf(err, FWS_RK_ERR_LEN, "dop853: cannot allocate %zu doubles of work space", total);
        return FWS_RK_NOMEM;
    }
    for (i = 0; i < 16; i++) w->K[i] = w->work + (size_t)i * n;
    w->y = w->work + (size_t)16 * n;
    w->ynew = w->y + n;
    w->ytmp = w->ynew + n;
    w->y12 = w->ytmp + n;
    w->rc = w->y12 + n;
    w->stiff_at = NAN;
    w->who = "dop853";
    w->stiff_hint = "use method 'cvodes' with nonlinear='newton', or 'lsoda'";
    return FWS_RK_OK;
}

static inline void fws_rk_core_free(fws_rk_core *w)
{
    free(w->work);
    w->work = NULL;
}

static inline void fws_rk_eval(fws_rk_core *w, double t, const double *y, double *out)
{
    w->f(w->ctx, t, y, out);
    w->st->rhs_evals++;
}

/* Weighted RMS norm of x with the weights of y (section II.4). */
static inline double fws_rk_norm(const fws_rk_core *w, const double *x, const double *y)
{
    double sum = 0.0;
    int i;
    for (i = 0; i < w->n; i++) {
        double q = x[i] / (w->atol + w->rtol * fabs(y[i]));
        sum += q * q;
    }
    return w->n > 0 ? sqrt(sum / w->n) : 0.0;
}

/* Initial step (Hairer, Norsett & Wanner, section II.4, "starting step size"); K[0] = f(t, y) on entry. */
static inline double fws_rk_first_step(fws_rk_core *w, double t, double span)
{
    int n = w->n, i;
    double d0 = fws_rk_norm(w, w->y, w->y), d1 = fws_rk_norm(w, w->K[0], w->y), d2, h0, h1, dm;
    h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    if (h0 > span) h0 = span;
    if (w->h_max > 0.0 && h0 > w->h_max) h0 = w->h_max;
    for (i = 0; i < n; i++) w->ytmp[i] = w->y[i] + h0 * w->K[0][i];
    fws_rk_eval(w, t + h0, w->ytmp, w->K[1]);
    for (i = 0; i < n; i++) w->ynew[i] = w->K[1][i] - w->K[0][i];
    d2 = fws_rk_norm(w, w->ynew, w->y) / h0;
    dm = d1 > d2 ? d1 : d2;
    h1 = dm <= 1e-15 ? (h0 * 1e-3 > 1e-6 ? h0 * 1e-3 : 1e-6) : pow(0.01 / dm, 1.0 / 8.0);
    h0 = 100.0 * h0 < h1 ? 100.0 * h0 : h1;
    if (!(h0 > 0.0) || !isfinite(h0)) h0 = 1e-6;
    if (h0 > span) h0 = span;
    if (w->h_max > 0.0 && h0 > w->h_max) h0 = w->h_max;
    return h0;
}

/* One step attempt t -> t_new = t + h from y with K[0] = f(t, y): ynew, K[12] = f(t_new, ynew) and the
 * error norm of Hairer's DOP853 (orders 5 and 3 combined); y12 keeps stage 12's argument (stiffness test). */
static inline double fws_rk_attempt(fws_rk_core *w, double t, double h, double t_new)
{
    int n = w->n, i, j, r;
    double **K = w->K, err5 = 0.0, err3 = 0.0, deno;
    for (r = 1; r < 12; r++) {
        double *dst = r == 11 ? w->y12 : w->ytmp;
        for (i = 0; i < n; i++) {
            double acc = 0.0;
            for (j = 0; j < r; j++) acc += fws_d853_a[r][j] * K[j][i];
            dst[i] = w->y[i] + h * acc;
        }
        fws_rk_eval(w, t + fws_d853_c[r] * h, dst, K[r]);
    }
    for (i = 0; i < n; i++) {
        double acc = 0.0;
        for (j = 0; j < 12; j++) acc += fws_d853_a[12][j] * K[j][i];
        w->ynew[i] = w->y[i] + h * acc;
    }
    fws_rk_eval(w, t_new, w->ynew, K[12]);
    for (i = 0; i < n; i++) {
        double sk = w->atol + w->rtol * fmax(fabs(w->y[i]), fabs(w->ynew[i]));
        double e3, e5 = 0.0, acc = 0.0;
        for (j = 0; j < 12; j++) {
            acc += fws_d853_a[12][j] * K[j][i];
            e5 += fws_d853_e5[j] * K[j][i];
        }
        e3 = acc - fws_d853_bhh[0] * K[0][i] - fws_d853_bhh[1] * K[8][i] - fws_d853_bhh[2] * K[11][i];
        err3 += (e3 / sk) * (e3 / sk);
        err5 += (e5 / sk) * (e5 / sk);
    }
    deno = err5 + 0.01 * err3;
    if (deno <= 0.0) deno = 1.0;
    return n > 0 ? fabs(h) * err5 * sqrt(1.0 / (n * deno)) : 0.0;
}

/* The dense output of the accepted step t -> t + h (y: old, ynew: new, K[12] = f(t + h, ynew)):
 * three more stages and the 8 coefficient vectors of Hairer's CONTD8, into rc. */
static inline void fws_rk_dense(fws_rk_core *w, double t, double h)
{
    int n = w->n, i, j, r;
    double **K = w->K, *rc = w->rc;
    for (r = 13; r < 16; r++) {
        for (i = 0; i < n; i++) {
            double acc = 0.0;
            for (j = 0; j < r; j++) acc += fws_d853_a[r][j] * K[j][i];
            w->ytmp[i] = w->y[i] + h * acc;
        }
        fws_rk_eval(w, t + fws_d853_c[r] * h, w->ytmp, K[r]);
    }
    for (i = 0; i < n; i++) {
        double ydiff = w->ynew[i] - w->y[i], bspl = h * K[0][i] - ydiff;
        rc[i] = w->y[i];
        rc[n + i] = ydiff;
        rc[2 * n + i] = bspl;
        rc[3 * n + i] = ydiff - h * K[12][i] - bspl;
        for (r = 0; r < 4; r++) {
            double acc = 0.0;
            for (j = 0; j < 16; j++) acc += fws_d853_d[r][j] * K[j][i];
            rc[(4 + r) * n + i] = h * acc;
        }
    }
    w->st->dense_steps++;
}

/* A dense output rc (8 n, as fws_rk_dense writes it) at theta in [0, 1] of its step, into out. */
static inline void fws_rk_interp(const double *rc, int n, double theta, double *out)
{
    int i;
    double t1 = 1.0 - theta;
    for (i = 0; i < n; i++) {
        double conpar = rc[4 * n + i] + theta * (rc[5 * n + i] + t1 * (rc[6 * n + i] + theta * rc[7 * n + i]));
        out[i] = rc[i] + theta * (rc[n + i] + t1 * (rc[2 * n + i] + theta * (rc[3 * n + i] + t1 * conpar)));
    }
}

/* Called after each accepted step t -> t_new (w->y old, w->ynew new; fws_rk_dense may be called); nonzero
 * stops the integration with that status. */
typedef int (*fws_rk_on_step)(void *octx, fws_rk_core *w, double t, double h, double t_new);

/* The time a message names: t, or T - tau in a reversed integration. */
static inline double fws_rk_shown(const fws_rk_core *w, double t)
{
    return w->reversed ? w->T - t : t;
}

/* Integrate w->y from t to t_end, stepping exactly onto t_end (a step may exceed h_max by up to 1 % to land
 * there, as in Hairer's code). The step budget is max_steps for the whole run (w->st->steps counts every
 * attempt). A segment shorter than 16 ulps of its ends is empty. FWS_RK_OK, or FWS_RK_FAILED with the message
 * in err. */
static inline int fws_rk_segment(fws_rk_core *w, double t, double t_end, long max_steps, const char *t_final,
                                 fws_rk_on_step on_step, void *octx, char *err)
{
    int n = w->n, i, last = 0, rejected_before = 0, rc;
    double h, **K = w->K;
    const double expo = 1.0 / 8.0, safe = 0.9, fac_min = 1.0 / 3.0, fac_max = 6.0;
    const double h_floor = 16.0 * 2.220446049250313e-16 * fmax(fabs(t), fabs(t_end));
    fws_rk_stats *st = w->st;

    if (t_end - t <= h_floor) return FWS_RK_OK;
    fws_rk_eval(w, t, w->y, K[0]);
    h = w->h0 > 0.0 ? w->h0 : fws_rk_first_step(w, t, t_end - t);
    while (!last) {
        double err_norm, fac, h_new, t_new;
        if (st->steps >= max_steps) {
            /* stiff: Hairer's run of 15 (fewer than 6 others between), or the test firing on 5 % of the steps (a
             * step size that hovers at the stability limit fires it every few steps, never 15 in a row) */
            int stiff = !isnan(w->stiff_at) || (st->accepted >= 100 && 20 * st->stiff_tests >= st->accepted);
            char from[64] = "";
            if (!isnan(w->stiff_at)) snprintf(from, sizeof(from), " from t=%g on", w->stiff_at);
            if (!stiff)
                snprintf(err, FWS_RK_ERR_LEN, "%s: max_steps = %ld (the step budget of the whole run) used up at t=%g "
                         "of %s", w->who, max_steps, fws_rk_shown(w, t), t_final);
            else
                snprintf(err, FWS_RK_ERR_LEN, "%s: max_steps = %ld (the step budget of the whole run) used up at t=%g "
                         "of %s; the problem looks stiff%s (Hairer's test: h |lambda| > 6.1 on %ld of %ld accepted "
                         "steps): %s", w->who, max_steps, fws_rk_shown(w, t), t_final, from, st->stiff_tests,
                         st->accepted, w->stiff_hint);
            return FWS_RK_FAILED;
        }
        if (w->h_max > 0.0 && h > w->h_max) h = w->h_max;
        if (t + 1.01 * h >= t_end) {
            h = t_end - t;
            last = 1;
        }
        if (h <= h_floor || h <= 0.0) {
            snprintf(err, FWS_RK_ERR_LEN, "%s: step size %g too small at t=%g (the error test fails for every step; "
                     "a non-finite right-hand side or a singularity there)", w->who, h, fws_rk_shown(w, t));
            return FWS_RK_FAILED;
        }
        st->steps++;
        t_new = last ? t_end : t + h;
        err_norm = fws_rk_attempt(w, t, h, t_new);
        if (!isfinite(err_norm)) {
            /* an overflow on an over-long trial step: retry much shorter */
            h *= 0.1;
            last = 0;
            st->rejected++;
            rejected_before = 1;
            continue;
        }
        fac = err_norm > 0.0 ? safe * pow(err_norm, -expo) : fac_max;
        if (fac < fac_min) fac = fac_min;
        if (fac > fac_max) fac = fac_max;
        h_new = h * fac;
        if (err_norm > 1.0) {
            st->rejected++;
            rejected_before = 1;
            last = 0;
            h = h_new;
            continue;
        }
        st->accepted++;
        {
            /* Hairer's stiffness test: h |lambda| from the last two stages at t + h */
            double num = 0.0, den = 0.0;
            for (i = 0; i < n; i++) {
                double dk = K[12][i] - K[11][i], dy = w->ynew[i] - w->y12[i];
                num += dk * dk;
                den += dy * dy;
            }
            if (den > 0.0 && h * sqrt(num / den) > 6.1) {
                st->stiff_tests++;
                w->nonstiff_run = 0;
                if (++w->stiff_run == 15 && isnan(w->stiff_at)) w->stiff_at = fws_rk_shown(w, t_new);
            } else if (++w->nonstiff_run >= 6) {
                w->stiff_run = 0;
            }
        }
        if (on_step != NULL && (rc = on_step(octx, w, t, h, t_new)) != FWS_RK_OK) return rc;
        memcpy(w->y, w->ynew, (size_t)n * sizeof(double));
        {
            double *tmp = K[0];
            K[0] = K[12]; /* first same as last */
            K[12] = tmp;
        }
        t = t_new;
        st->last_step = h;
        if (rejected_before && h_new > h) h_new = h;
        rejected_before = 0;
        h = h_new;
    }
    return FWS_RK_OK;
}

/* ---- the coupled system of a generated kernel: one vehicle, outputs at given times ---- */

typedef struct {
    /* What every vehicle shares, read-only while solving (threads may share one). */
    const fws_kernel *k;
    double rtol, atol, h_max, h0;
    long max_steps;      /* step budget of the whole run (accepted and rejected steps) */
    fws_input inp;
    const double *t_out; /* n_out, strictly increasing */
    long n_out;
    const double *ends;  /* n_seg: the breakpoints, then t_out[n_out - 1] */
    int n_seg;
} fws_rk_problem;

typedef struct {
    const fws_rk_problem *p;
    fws_rk_core core;
    double *u;           /* n_u */
    const double *b, *c;
    double t_seg_end;
    double *Y;           /* the vehicle's output rows */
    long m;              /* next output row */
    char err[FWS_RK_ERR_LEN];
} fws_rk_solver;

static inline int fws_rk_init(fws_rk_solver *s, const fws_rk_problem *p)
{
    int rc;
    memset(s, 0, sizeof(*s));
    s->p = p;
    rc = fws_rk_core_init(&s->core, p->k->n_y, s->err);
    if (rc != FWS_RK_OK) return rc;
    s->u = (double *)calloc((size_t)(p->k->n_u > 0 ? p->k->n_u : 1), sizeof(double));
    if (s->u == NULL) {
        fws_rk_core_free(&s->core);
        snprintf(s->err, FWS_RK_ERR_LEN, "dop853: cannot allocate the input buffer");
        return FWS_RK_NOMEM;
    }
    return FWS_RK_OK;
}

static inline void fws_rk_free(fws_rk_solver *s)
{
    fws_rk_core_free(&s->core);
    free(s->u);
    memset(s, 0, sizeof(*s));
}

/* The input at t of the segment ending at t_seg_end: its left limit at the end (as the CVODES wrapper). */
static inline void fws_rk_input(const fws_input *inp, double t, double t_seg_end, double *u)
{
    if (inp->n_u == 0) return;
    if (t >= t_seg_end)
        fws_input_eval_left(inp, t, u);
    else
        fws_input_eval(inp, t, u);
}

static void fws_rk_kernel_rhs(void *ctx, double t, const double *y, double *out)
{
    fws_rk_solver *s = (fws_rk_solver *)ctx;
    fws_rk_input(&s->p->inp, t, s->t_seg_end, s->u);
    s->p->k->fn[FWS_FN_RHS](t, y, s->b, s->c, s->u, out);
}

static inline int fws_rk_check_row(char *err, const double *row, int n, double t)
{
    int i;
    for (i = 0; i < n; i++) {
        if (!isfinite(row[i])) {
            snprintf(err, FWS_RK_ERR_LEN, "dop853: non-finite solution at t=%g (component %d); the model or its "
                     "inputs are not well defined there", t, i);
            return FWS_RK_FAILED;
        }
    }
    return FWS_RK_OK;
}

/* After each accepted step: the output rows in (t, t_new) from the dense output, one at t_new exactly. */
static int fws_rk_outputs(void *octx, fws_rk_core *w, double t, double h, double t_new)
{
    fws_rk_solver *s = (fws_rk_solver *)octx;
    const fws_rk_problem *p = s->p;
    int n = w->n;
    if (s->m < p->n_out && p->t_out[s->m] < t_new) {
        fws_rk_dense(w, t, h);
        while (s->m < p->n_out && p->t_out[s->m] < t_new) {
            double *row = s->Y + (size_t)s->m * n;
            fws_rk_interp(w->rc, n, (p->t_out[s->m] - t) / h, row);
            if (fws_rk_check_row(s->err, row, n, p->t_out[s->m]) != FWS_RK_OK) return FWS_RK_FAILED;
            s->m++;
        }
    }
    if (s->m < p->n_out && p->t_out[s->m] == t_new) {
        double *row = s->Y + (size_t)s->m * n;
        memcpy(row, w->ynew, (size_t)n * sizeof(double));
        if (fws_rk_check_row(s->err, row, n, t_new) != FWS_RK_OK) return FWS_RK_FAILED;
        s->m++;
    }
    return FWS_RK_OK;
}

/* Integrate one vehicle (b, c, y0) into Y (n_out x n_y, row-major); st gets the counters.
 * Returns FWS_RK_OK or FWS_RK_FAILED with the message in s->err (the rows after the last good
 * output are then undefined). Reads only C data: one solver per thread, no GIL. */
static inline int fws_rk_solve_one(fws_rk_solver *s, const double *b, const double *c, const double *y0, double *Y,
                                   fws_rk_stats *st)
{
    const fws_rk_problem *p = s->p;
    fws_rk_core *w = &s->core;
    int n = p->k->n_y, seg, i, rc;
    double t = p->t_out[0];
    char t_final[32];

    memset(st, 0, sizeof(*st));
    st->segments = p->n_seg;
    s->err[0] = 0;
    s->b = b;
    s->c = c;
    s->Y = Y;
    s->m = 1;
    w->rtol = p->rtol;
    w->atol = p->atol;
    w->h_max = p->h_max;
    w->h0 = p->h0;
    w->f = fws_rk_kernel_rhs;
    w->ctx = s;
    w->st = st;
    w->stiff_run = w->nonstiff_run = 0;
    w->stiff_at = NAN;
    for (i = 0; i < n; i++) Y[i] = w->y[i] = y0[i];
    if (p->n_out == 1) return FWS_RK_OK;
    snprintf(t_final, sizeof(t_final), "%g", p->t_out[p->n_out - 1]);
    for (seg = 0; seg < p->n_seg; seg++) {
        s->t_seg_end = p->ends[seg];
        rc = fws_rk_segment(w, t, p->ends[seg], p->max_steps, t_final, fws_rk_outputs, s, s->err);
        if (rc != FWS_RK_OK) return rc;
        t = p->ends[seg];
    }
    if (s->m != p->n_out) {
        snprintf(s->err, FWS_RK_ERR_LEN, "dop853: internal error: %ld of %ld outputs written", s->m, p->n_out);
        return FWS_RK_FAILED;
    }
    return FWS_RK_OK;
}

#endif
