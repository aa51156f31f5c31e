/* One step of the exact block propagator (hand-written; see fwsens/_core.pyx).
 *
 *   x = [z; u; sigma] (m = n_z + 2 n_u), y = [z; vec(S)] row-major (n_y = n_z (1 + n_b))
 *   z_new           = E[0:n_z, :] x
 *   S_new[i][j]     = sum_q Lt[i][q][j] x[q] + sum_k P[i][k] S[k][j]
 *
 * Lt is the propagator's block L (n_b x n_z x m, as _propagators computes it) transposed to
 * n_z x m x n_b, so that the loop over the design variables j reads contiguous memory and
 * vectorises; each S_new[i][j] still sums the same products in the same order (bit-identical to
 * the untransposed loop). The generic version handles any sizes; the common case n_z = 2,
 * n_u = 1 (m = 4) gets one with compile-time bounds - this loop is the batch solver's hot spot.
 * fws_exact_walk (below) walks a whole grid: for that common case with the state in registers
 * and the shipped models' n_b at compile time, two lanes (SSE2) or four (AVX, chosen at run
 * time) of the same scalar expressions; every version gives the same bits.
 *
 * All multiply every entry of x and of each column of S (no zero entry is
 * skipped): the exact backend relies on it to check a solution finite by its
 * last state alone (inf * 0 = NaN keeps a non-finite value non-finite).
 */
#ifndef FWSENS_EXACT_H
#define FWSENS_EXACT_H

#include <math.h>
#include <stddef.h>
#include <string.h>
#if defined(__GNUC__) && defined(__SSE2__)
#include <emmintrin.h>
#endif

#if defined(__GNUC__)
#define FWS_ALWAYS_INLINE __attribute__((always_inline)) inline
#else
#define FWS_ALWAYS_INLINE inline
#endif

#if defined(__GNUC__)
/* Two lanes of the same scalar expression (GCC/clang vector extension: element-wise IEEE operations, the same
 * bits as the scalar code; SSE2 on x86-64, NEON on arm64): GCC did not vectorise the unrolled step itself. */
typedef double fws_v2 __attribute__((vector_size(16)));
#define FWS_V2(x) ((fws_v2){(x), (x)})
static FWS_ALWAYS_INLINE fws_v2 fws_load2(const double *p)
{
    fws_v2 v;
    memcpy(&v, p, sizeof v);
    return v;
}
static FWS_ALWAYS_INLINE void fws_store2(double *p, fws_v2 v) { memcpy(p, &v, sizeof v); }
typedef long long fws_v2l __attribute__((vector_size(16)));
static FWS_ALWAYS_INLINE fws_v2 fws_abs2(fws_v2 x)  /* fabs, lane by lane */
{
    const fws_v2l magnitude = {0x7fffffffffffffffLL, 0x7fffffffffffffffLL};
    return (fws_v2)((fws_v2l)x & magnitude);
}
static FWS_ALWAYS_INLINE fws_v2 fws_max2(fws_v2 a, fws_v2 b)  /* FWS_MAX(a, b) lane by lane: a NaN b is never taken */
{
#if defined(__SSE2__)
    return (fws_v2)_mm_max_pd((__m128d)b, (__m128d)a);  /* maxpd is exactly b > a ? b : a (NaN: the second) */
#else
    const fws_v2l gt = (fws_v2l)(b > a);
    return (fws_v2)(((fws_v2l)b & gt) | ((fws_v2l)a & ~gt));
#endif
}
#endif

#if defined(__GNUC__) && defined(__x86_64__) && !defined(__AVX__)
/* The hot loops also in an AVX version (function attribute target("avx"), chosen at run time: the build is for
 * any x86-64): four lanes of the same scalar expressions, the same bits (AVX has no fused multiply-add; FMA is
 * never enabled). */
#define FWS_AVX_VERSION 1
#define FWS_TARGET_AVX __attribute__((target("avx")))
/* four-lane values never pass through a function call (macros, not functions: GCC notes the ABI of 32-byte
 * arguments otherwise) */
typedef double fws_v4 __attribute__((vector_size(32)));
typedef long long fws_v4l __attribute__((vector_size(32)));
#define FWS_V4(x) ((fws_v4){(x), (x), (x), (x)})
#define fws_load4(p) __extension__({ fws_v4 v4_; memcpy(&v4_, (p), sizeof v4_); v4_; })
#define fws_store4(p, v) do { const fws_v4 v4_ = (v); memcpy((p), &v4_, sizeof v4_); } while (0)
#define FWS_MAGNITUDE4 ((fws_v4l){0x7fffffffffffffffLL, 0x7fffffffffffffffLL, 0x7fffffffffffffffLL, \
                                  0x7fffffffffffffffLL})
#define fws_abs4(x) ((fws_v4)((fws_v4l)(x) & FWS_MAGNITUDE4))  /* fabs, lane by lane */
#define fws_max4(a, b) __extension__({ /* FWS_MAX(a, b) lane by lane */                                  \
    const fws_v4 a4_ = (a), b4_ = (b);                                                                    \
    const fws_v4l gt4_ = (fws_v4l)(b4_ > a4_);                                                            \
    (fws_v4)(((fws_v4l)b4_ & gt4_) | ((fws_v4l)a4_ & ~gt4_));                                             \
})
#else
#define FWS_AVX_VERSION 0
#endif

/* 1 where the AVX versions run (set once at import by fws_exact_use_avx; the tests switch it) */
static int fws_avx = 0;

static int fws_exact_use_avx(int want)
{
#if FWS_AVX_VERSION
    __builtin_cpu_init();
    fws_avx = want && __builtin_cpu_supports("avx");
#else
    (void)want;
    fws_avx = 0;
#endif
    return fws_avx;
}

static inline void fws_exact_step_generic(int nz, int nb, int m, const double *restrict E,
                                          const double *restrict P, const double *restrict Lt,
                                          const double *restrict x, const double *restrict y,
                                          double *restrict ynew)
{
    int i, j, q, k;
    for (i = 0; i < nz; i++) {
        double acc = 0.0;
        for (q = 0; q < m; q++) acc += E[i * m + q] * x[q];
        ynew[i] = acc;
    }
    for (i = 0; i < nz; i++) {
        for (j = 0; j < nb; j++) {
            double acc = 0.0;
            for (q = 0; q < m; q++) acc += Lt[(i * m + q) * nb + j] * x[q];
            for (k = 0; k < nz; k++) acc += P[i * nz + k] * y[nz + k * nb + j];
            ynew[nz + i * nb + j] = acc;
        }
    }
}

static FWS_ALWAYS_INLINE void fws_exact_step_2_4(int nb, const double *restrict E, const double *restrict P,
                                      const double *restrict Lt, const double *restrict x,
                                      const double *restrict y, double *restrict ynew)
{
    const double x0 = x[0], x1 = x[1], x2 = x[2], x3 = x[3];
    const double p00 = P[0], p01 = P[1], p10 = P[2], p11 = P[3];
    const double *restrict s0 = y + 2, *restrict s1 = y + 2 + nb;
    const double *restrict a0 = Lt, *restrict a1 = Lt + nb, *restrict a2 = Lt + 2 * nb, *restrict a3 = Lt + 3 * nb;
    const double *restrict c0 = Lt + 4 * nb, *restrict c1 = Lt + 5 * nb, *restrict c2 = Lt + 6 * nb,
                 *restrict c3 = Lt + 7 * nb;
    double *restrict n0 = ynew + 2, *restrict n1 = ynew + 2 + nb;
    int j;
    ynew[0] = E[0] * x0 + E[1] * x1 + E[2] * x2 + E[3] * x3;
    ynew[1] = E[4] * x0 + E[5] * x1 + E[6] * x2 + E[7] * x3;
    for (j = 0; j < nb; j++)
        n0[j] = a0[j] * x0 + a1[j] * x1 + a2[j] * x2 + a3[j] * x3 + p00 * s0[j] + p01 * s1[j];
    for (j = 0; j < nb; j++)
        n1[j] = c0[j] * x0 + c1[j] * x1 + c2[j] * x2 + c3[j] * x3 + p10 * s0[j] + p11 * s1[j];
}

/* L (nb x nz x m) -> Lt (nz x m x nb) in place, through tmp (nb * nz * m doubles). */
static inline void fws_transpose_L(int nz, int nb, int m, double *restrict L, double *restrict tmp)
{
    int i, j, q;
    for (j = 0; j < nb; j++)
        for (i = 0; i < nz; i++)
            for (q = 0; q < m; q++)
                tmp[(i * m + q) * nb + j] = L[(j * nz + i) * m + q];
    for (i = 0; i < nb * nz * m; i++) L[i] = tmp[i];
}

static inline void fws_exact_step(int nz, int nb, int m, const double *restrict E,
                                  const double *restrict P, const double *restrict Lt,
                                  const double *restrict x, const double *restrict y,
                                  double *restrict ynew)
{
    if (nz == 2 && m == 4)
        fws_exact_step_2_4(nb, E, P, Lt, x, y, ynew);
    else
        fws_exact_step_generic(nz, nb, m, E, P, Lt, x, y, ynew);
}

/* ---- the propagators of one step length (the C form of what _core.pyx describes) ----
 *
 * E (m x m), P (nz x nz), L (nb x nz x m; transposed afterwards for the step) of
 * expm(h [[At, 0], [G_j, Ap]]) by scaling and squaring of the Taylor series on the blocks.
 * fws_propagators calls the one implementation with constant sizes for the common case
 * (nz = 2, m = 4: the compiler unrolls every block product) and with the sizes as given
 * otherwise; both run the same operations in the same order, so the results are the same bits.
 */
#define FWS_TAYLOR_MAX 30
#define FWS_SQUARINGS_MAX 1100  /* beyond this many squarings (h ||A|| > 2^1100) every entry overflowed */
#define FWS_MAX(a, b) (((b) > (a)) ? (b) : (a))  /* Cython's max(a, b), as the code this replaces */


static FWS_ALWAYS_INLINE void fws_matmul(const double *restrict a, const double *restrict b, double *restrict c,
                                         int n, int k, int m)
{
    int i, j, q;
    for (i = 0; i < n; i++)
        for (j = 0; j < m; j++) {
            double s = 0.0;
            for (q = 0; q < k; q++) s = s + a[i * k + q] * b[q * m + j];
            c[i * m + j] = s;
        }
}

static FWS_ALWAYS_INLINE void fws_propagators_sized(int nz, int nb, int m, const double *restrict At,
                                                    const double *restrict Ap, const double *restrict G, double h,
                                                    double *restrict E, double *restrict P, double *restrict L,
                                                    double *restrict work)
{
    int i, j, q, s, kk;
    double theta = 0.0, row, hs, f, mag, tot;
    /* scaling: infinity norm of the block matrix, bounded crudely but safely */
    for (i = 0; i < m; i++) {
        row = 0.0;
        for (q = 0; q < m; q++) row = row + fabs(At[i * m + q]);
        theta = FWS_MAX(theta, row);
    }
    for (j = 0; j < nb; j++)
        for (i = 0; i < nz; i++) {
            row = 0.0;
            for (q = 0; q < m; q++) row = row + fabs(G[(j * nz + i) * m + q]);
            for (q = 0; q < nz; q++) row = row + fabs(Ap[i * nz + q]);
            theta = FWS_MAX(theta, row);
        }
    theta = theta * h;
    s = 0;
    if (!isfinite(theta) || theta > ldexp(0.5, FWS_SQUARINGS_MAX))
        s = FWS_SQUARINGS_MAX;  /* (a cast of inf to int is undefined); the result is non-finite, reported upstream */
    else if (theta > 0.5)
        s = (int)ceil(log2(theta / 0.5));
    hs = ldexp(h, -s);
    double *tE = work, *tP = tE + m * m, *tL = tP + nz * nz, *nE = tL + nb * nz * m, *nP = nE + m * m,
           *nL = nP + nz * nz, *tmp = nL + nb * nz * m;
    memset(E, 0, (size_t)(m * m) * sizeof(double));
    memset(P, 0, (size_t)(nz * nz) * sizeof(double));
    memset(L, 0, (size_t)(nb * nz * m) * sizeof(double));
    memset(tE, 0, (size_t)(m * m) * sizeof(double));
    memset(tP, 0, (size_t)(nz * nz) * sizeof(double));
    memset(tL, 0, (size_t)(nb * nz * m) * sizeof(double));
    for (i = 0; i < m; i++) { E[i * m + i] = 1.0; tE[i * m + i] = 1.0; }
    for (i = 0; i < nz; i++) { P[i * nz + i] = 1.0; tP[i * nz + i] = 1.0; }
    for (kk = 1; kk < FWS_TAYLOR_MAX + 1; kk++) {
        f = hs / kk;
        /* lower-left term: (hs/k) (G_j T^E + A' T^L_j), from the previous terms */
        for (j = 0; j < nb; j++) {
            fws_matmul(G + j * nz * m, tE, nL + j * nz * m, nz, m, m);
            fws_matmul(Ap, tL + j * nz * m, tmp, nz, nz, m);
            for (i = 0; i < nz * m; i++) nL[j * nz * m + i] = f * (nL[j * nz * m + i] + tmp[i]);
        }
        fws_matmul(tE, At, nE, m, m, m);
        fws_matmul(Ap, tP, nP, nz, nz, nz);
        mag = 0.0;
        tot = 0.0;
        for (i = 0; i < m * m; i++) {
            tE[i] = f * nE[i];
            E[i] = E[i] + tE[i];
            mag = FWS_MAX(mag, fabs(tE[i]));
            tot = FWS_MAX(tot, fabs(E[i]));
        }
        for (i = 0; i < nz * nz; i++) {
            tP[i] = f * nP[i];
            P[i] = P[i] + tP[i];
            mag = FWS_MAX(mag, fabs(tP[i]));
            tot = FWS_MAX(tot, fabs(P[i]));
        }
        for (i = 0; i < nb * nz * m; i++) {
            tL[i] = nL[i];
            L[i] = L[i] + tL[i];
            mag = FWS_MAX(mag, fabs(tL[i]));
            tot = FWS_MAX(tot, fabs(L[i]));
        }
        if (mag <= 1e-18 * tot) break;
    }
    /* squaring: [[E,0],[L,P]]^2 = [[E E, 0], [L E + P L, P P]] */
    for (kk = 0; kk < s; kk++) {
        for (j = 0; j < nb; j++) {
            fws_matmul(L + j * nz * m, E, nL, nz, m, m);
            fws_matmul(P, L + j * nz * m, tmp, nz, nz, m);
            for (i = 0; i < nz * m; i++) L[j * nz * m + i] = nL[i] + tmp[i];
        }
        fws_matmul(E, E, nE, m, m, m);
        memcpy(E, nE, (size_t)(m * m) * sizeof(double));
        fws_matmul(P, P, nP, nz, nz, nz);
        memcpy(P, nP, (size_t)(nz * nz) * sizeof(double));
    }
}

#if defined(__GNUC__)
/* c (n x 4) = a (n x k) b (k x 4), each entry summed from 0.0 in the order of q, as fws_matmul: two columns a lane */
static FWS_ALWAYS_INLINE void fws_matmul_x4(const double *restrict a, const double *restrict b, double *restrict c,
                                            int n, int k)
{
    int i, q;
    for (i = 0; i < n; i++) {
        fws_v2 lo = FWS_V2(0.0), hi = FWS_V2(0.0);
        for (q = 0; q < k; q++) {
            const fws_v2 aiq = FWS_V2(a[i * k + q]);
            lo = lo + aiq * fws_load2(b + q * 4);
            hi = hi + aiq * fws_load2(b + q * 4 + 2);
        }
        fws_store2(c + i * 4, lo);
        fws_store2(c + i * 4 + 2, hi);
    }
}

/* c (2 x 2) = a (2 x 2) b (2 x 2), as fws_matmul */
static FWS_ALWAYS_INLINE void fws_matmul_2x2(const double *restrict a, const double *restrict b, double *restrict c)
{
    const fws_v2 b0 = fws_load2(b), b1 = fws_load2(b + 2);
    fws_store2(c, FWS_V2(0.0) + FWS_V2(a[0]) * b0 + FWS_V2(a[1]) * b1);
    fws_store2(c + 2, FWS_V2(0.0) + FWS_V2(a[2]) * b0 + FWS_V2(a[3]) * b1);
}

#if FWS_AVX_VERSION
/* fws_matmul_x4 four columns a lane */
static FWS_ALWAYS_INLINE void fws_matmul_x4w(const double *restrict a, const double *restrict b, double *restrict c,
                                             int n, int k)
{
    int i, q;
    for (i = 0; i < n; i++) {
        fws_v4 acc = FWS_V4(0.0);
        for (q = 0; q < k; q++) acc = acc + FWS_V4(a[i * k + q]) * fws_load4(b + q * 4);
        fws_store4(c + i * 4, acc);
    }
}
#endif

/* c (n x 4) = a (n x k) b (k x 4) as fws_matmul, four lanes when wide */
static FWS_ALWAYS_INLINE void fws_mm4(int wide, const double *restrict a, const double *restrict b,
                                      double *restrict c, int n, int k)
{
#if FWS_AVX_VERSION
    if (wide) {
        fws_matmul_x4w(a, b, c, n, k);
        return;
    }
#endif
    (void)wide;
    fws_matmul_x4(a, b, c, n, k);
}

/* fws_propagators_sized(2, nb, 4, ...) two entries a lane (four when wide): the same operations on each entry in
 * the same order (the largest magnitudes, mag and tot, are maxima of the same values: FWS_MAX never takes a NaN,
 * so the order in which they are taken does not matter), the same bits. */
static FWS_ALWAYS_INLINE void fws_propagators_2_4(int wide, int nb, const double *restrict At,
                                                  const double *restrict Ap, const double *restrict G, double h,
                                                  double *restrict E, double *restrict P, double *restrict L,
                                                  double *restrict work)
{
    int i, j, q, s, kk;
    double theta = 0.0, row, hs, f, mg, tt;
    const int nl = nb * 8;
    for (i = 0; i < 4; i++) {
        row = 0.0;
        for (q = 0; q < 4; q++) row = row + fabs(At[i * 4 + q]);
        theta = FWS_MAX(theta, row);
    }
    for (j = 0; j < nb; j++)
        for (i = 0; i < 2; i++) {
            row = 0.0;
            for (q = 0; q < 4; q++) row = row + fabs(G[(j * 2 + i) * 4 + q]);
            for (q = 0; q < 2; q++) row = row + fabs(Ap[i * 2 + q]);
            theta = FWS_MAX(theta, row);
        }
    theta = theta * h;
    s = 0;
    if (!isfinite(theta) || theta > ldexp(0.5, FWS_SQUARINGS_MAX))
        s = FWS_SQUARINGS_MAX;
    else if (theta > 0.5)
        s = (int)ceil(log2(theta / 0.5));
    hs = ldexp(h, -s);
    double *tE = work, *tP = tE + 16, *tL = tP + 4, *nE = tL + nl, *nP = nE + 16, *nL = nP + 4, *tmp = nL + nl;
    memset(E, 0, 16 * sizeof(double));
    memset(P, 0, 4 * sizeof(double));
    memset(L, 0, (size_t)nl * sizeof(double));
    memset(tE, 0, 16 * sizeof(double));
    memset(tP, 0, 4 * sizeof(double));
    memset(tL, 0, (size_t)nl * sizeof(double));
    for (i = 0; i < 4; i++) { E[i * 4 + i] = 1.0; tE[i * 4 + i] = 1.0; }
    for (i = 0; i < 2; i++) { P[i * 2 + i] = 1.0; tP[i * 2 + i] = 1.0; }
    for (kk = 1; kk < FWS_TAYLOR_MAX + 1; kk++) {
        f = hs / kk;
        const fws_v2 F = FWS_V2(f);
        for (j = 0; j < nb; j++) {
            fws_mm4(wide, G + j * 8, tE, nL + j * 8, 2, 4);
            fws_mm4(wide, Ap, tL + j * 8, tmp, 2, 2);
            for (i = 0; i < 8; i += 2)
                fws_store2(nL + j * 8 + i, F * (fws_load2(nL + j * 8 + i) + fws_load2(tmp + i)));
        }
        fws_mm4(wide, tE, At, nE, 4, 4);
        fws_matmul_2x2(Ap, tP, nP);
#if FWS_AVX_VERSION
        if (wide) {
            const fws_v4 F4 = FWS_V4(f);
            fws_v4 mag = FWS_V4(0.0), tot = FWS_V4(0.0), t, e;
            for (i = 0; i < 16; i += 4) {
                t = F4 * fws_load4(nE + i);
                e = fws_load4(E + i) + t;
                fws_store4(tE + i, t);
                fws_store4(E + i, e);
                mag = fws_max4(mag, fws_abs4(t));
                tot = fws_max4(tot, fws_abs4(e));
            }
            t = F4 * fws_load4(nP);
            e = fws_load4(P) + t;
            fws_store4(tP, t);
            fws_store4(P, e);
            mag = fws_max4(mag, fws_abs4(t));
            tot = fws_max4(tot, fws_abs4(e));
            for (i = 0; i < nl; i += 4) {
                t = fws_load4(nL + i);
                e = fws_load4(L + i) + t;
                fws_store4(tL + i, t);
                fws_store4(L + i, e);
                mag = fws_max4(mag, fws_abs4(t));
                tot = fws_max4(tot, fws_abs4(e));
            }
            mg = FWS_MAX(FWS_MAX(mag[0], mag[1]), FWS_MAX(mag[2], mag[3]));
            tt = FWS_MAX(FWS_MAX(tot[0], tot[1]), FWS_MAX(tot[2], tot[3]));
        } else
#endif
        {
            fws_v2 mag = FWS_V2(0.0), tot = FWS_V2(0.0);
            for (i = 0; i < 16; i += 2) {
                const fws_v2 t = F * fws_load2(nE + i), e = fws_load2(E + i) + t;
                fws_store2(tE + i, t);
                fws_store2(E + i, e);
                mag = fws_max2(mag, fws_abs2(t));
                tot = fws_max2(tot, fws_abs2(e));
            }
            for (i = 0; i < 4; i += 2) {
                const fws_v2 t = F * fws_load2(nP + i), e = fws_load2(P + i) + t;
                fws_store2(tP + i, t);
                fws_store2(P + i, e);
                mag = fws_max2(mag, fws_abs2(t));
                tot = fws_max2(tot, fws_abs2(e));
            }
            for (i = 0; i < nl; i += 2) {
                const fws_v2 t = fws_load2(nL + i), e = fws_load2(L + i) + t;
                fws_store2(tL + i, t);
                fws_store2(L + i, e);
                mag = fws_max2(mag, fws_abs2(t));
                tot = fws_max2(tot, fws_abs2(e));
            }
            mg = FWS_MAX(mag[0], mag[1]);
            tt = FWS_MAX(tot[0], tot[1]);
        }
        if (mg <= 1e-18 * tt) break;
    }
    for (kk = 0; kk < s; kk++) {
        for (j = 0; j < nb; j++) {
            fws_mm4(wide, L + j * 8, E, nL, 2, 4);
            fws_mm4(wide, P, L + j * 8, tmp, 2, 2);
            for (i = 0; i < 8; i += 2) fws_store2(L + j * 8 + i, fws_load2(nL + i) + fws_load2(tmp + i));
        }
        fws_mm4(wide, E, E, nE, 4, 4);
        memcpy(E, nE, 16 * sizeof(double));
        fws_matmul_2x2(P, P, nP);
        memcpy(P, nP, 4 * sizeof(double));
    }
}

/* fws_propagators for nz = 2, m = 4: the shipped models' n_b at compile time */
#define FWS_PROPAGATORS_2_4(wide)                                                                               \
    switch (nb) {                                                                                               \
    case 6: fws_propagators_2_4(wide, 6, At, Ap, G, h, E, P, L, work); return;                                  \
    case 7: fws_propagators_2_4(wide, 7, At, Ap, G, h, E, P, L, work); return;                                  \
    case 8: fws_propagators_2_4(wide, 8, At, Ap, G, h, E, P, L, work); return;                                  \
    default: fws_propagators_2_4(wide, nb, At, Ap, G, h, E, P, L, work); return;                                \
    }

static void fws_propagators_2_4_sse2(int nb, const double *At, const double *Ap, const double *G, double h,
                                     double *E, double *P, double *L, double *work)
{
    FWS_PROPAGATORS_2_4(0)
}

#if FWS_AVX_VERSION
static FWS_TARGET_AVX void fws_propagators_2_4_avx(int nb, const double *At, const double *Ap, const double *G,
                                                   double h, double *E, double *P, double *L, double *work)
{
    FWS_PROPAGATORS_2_4(1)
}
#endif
#endif

static void fws_propagators(int nz, int nb, int m, const double *At, const double *Ap, const double *G, double h,
                            double *E, double *P, double *L, double *work)
{
    if (nz == 2 && m == 4) {
#if defined(__GNUC__)
#if FWS_AVX_VERSION
        if (fws_avx) {
            fws_propagators_2_4_avx(nb, At, Ap, G, h, E, P, L, work);
            return;
        }
#endif
        fws_propagators_2_4_sse2(nb, At, Ap, G, h, E, P, L, work);
#else
        fws_propagators_sized(2, nb, 4, At, Ap, G, h, E, P, L, work);
#endif
    } else
        fws_propagators_sized(nz, nb, m, At, Ap, G, h, E, P, L, work);
}


/* ---- the walk over the merged grid of one vehicle ----
 *
 * Step k takes the propagator of slot sidx[k] (slot-major arrays E, P, Lt of n_store + 1 slots), or,
 * when sidx[k] < 0, computes that of length hval[-1 - sidx[k]] into the spare slot n_store; its input is
 * u_start[k] + u_slope[k] (t - t_k); the state after it is written to output row out_slot[k] when that is
 * >= 0. The final coupled state is left in last (ny doubles). sv, sn: ny doubles each, the state between
 * steps that have no output row; work: what fws_propagators needs.
 *
 * The common shape (nz = 2, nu = 1) walks with the state in registers and, for the n_b of the shipped models,
 * compile-time n_b (fully unrolled: the step is ~80 multiplications and the loop bookkeeping of a runtime
 * n_b cost as much again); the others walk with the state in memory. Each walks through the same operations
 * in the same order as fws_exact_step, so every path gives the same bits.
 */
#define FWS_NB_REGISTERS 8  /* the largest n_b whose state is kept in registers */

/* the state in registers (z0, z1; s0, s1 and the odd s0o, s1o) into an output row or last */
#if defined(__GNUC__)
#define FWS_PUT_STATE_2_1(dst) do {                                                                           \
    double *restrict d_ = (dst);                                                                              \
    d_[0] = z0;                                                                                               \
    d_[1] = z1;                                                                                               \
    for (j = 0; j < np; j++) {                                                                                \
        fws_store2(d_ + 2 + 2 * j, s0[j]);                                                                    \
        fws_store2(d_ + 2 + nb + 2 * j, s1[j]);                                                               \
    }                                                                                                         \
    if (nb & 1) {                                                                                             \
        d_[1 + nb] = s0o;                                                                                     \
        d_[1 + 2 * nb] = s1o;                                                                                 \
    }                                                                                                         \
} while (0)
#else
#define FWS_PUT_STATE_2_1(dst) do {                                                                           \
    double *restrict d_ = (dst);                                                                              \
    d_[0] = z0;                                                                                               \
    d_[1] = z1;                                                                                               \
    for (j = 0; j < nb; j++) {                                                                                \
        d_[2 + j] = s0[j];                                                                                    \
        d_[2 + nb + j] = s1[j];                                                                               \
    }                                                                                                         \
} while (0)
#endif

static FWS_ALWAYS_INLINE void fws_walk_2_1(int nb, const double *restrict At, const double *restrict Ap,
                                           const double *restrict G, double *restrict E, double *restrict P,
                                           double *restrict Lt, ptrdiff_t n_store, const double *restrict hval,
                                           const ptrdiff_t *restrict sidx, ptrdiff_t n_int,
                                           const double *restrict u_start, const double *restrict u_slope,
                                           const ptrdiff_t *restrict out_slot, const double *restrict y0,
                                           double *restrict out, double *restrict work, double *restrict last)
{
    const int ny = 2 * (1 + nb);
    const ptrdiff_t sL = (ptrdiff_t)nb * 8;
    double z0 = y0[0], z1 = y0[1];
    ptrdiff_t k;
    int j;
#if defined(__GNUC__)
    const int np = nb / 2;  /* pairs of design variables; an odd one is scalar */
    fws_v2 s0[FWS_NB_REGISTERS / 2], s1[FWS_NB_REGISTERS / 2];
    double s0o = 0.0, s1o = 0.0;
    for (j = 0; j < np; j++) {
        s0[j] = fws_load2(y0 + 2 + 2 * j);
        s1[j] = fws_load2(y0 + 2 + nb + 2 * j);
    }
    if (nb & 1) {
        s0o = y0[1 + nb];
        s1o = y0[1 + 2 * nb];
    }
#else
    double s0[FWS_NB_REGISTERS], s1[FWS_NB_REGISTERS];
    for (j = 0; j < nb; j++) {
        s0[j] = y0[2 + j];
        s1[j] = y0[2 + nb + j];
    }
#endif
    for (k = 0; k < n_int; k++) {
        ptrdiff_t ps = sidx[k];
        if (ps < 0) {  /* a length without a stored propagator: computed now, into the spare slot */
            fws_propagators(2, nb, 4, At, Ap, G, hval[-1 - ps], E + n_store * 16, P + n_store * 4,
                            Lt + n_store * sL, work);
            fws_transpose_L(2, nb, 4, Lt + n_store * sL, work);
            ps = n_store;
        }
        const double *restrict e = E + ps * 16, *restrict p = P + ps * 4, *restrict a = Lt + ps * sL;
        const double x0 = z0, x1 = z1, x2 = u_start[k], x3 = u_slope[k];
        const double p00 = p[0], p01 = p[1], p10 = p[2], p11 = p[3];
        z0 = e[0] * x0 + e[1] * x1 + e[2] * x2 + e[3] * x3;
        z1 = e[4] * x0 + e[5] * x1 + e[6] * x2 + e[7] * x3;
#if defined(__GNUC__)
        {
            const fws_v2 X0 = FWS_V2(x0), X1 = FWS_V2(x1), X2 = FWS_V2(x2), X3 = FWS_V2(x3);
            const fws_v2 P00 = FWS_V2(p00), P01 = FWS_V2(p01), P10 = FWS_V2(p10), P11 = FWS_V2(p11);
            for (j = 0; j < np; j++) {
                const int o = 2 * j;
                const fws_v2 n0 = fws_load2(a + o) * X0 + fws_load2(a + nb + o) * X1 + fws_load2(a + 2 * nb + o) * X2
                                  + fws_load2(a + 3 * nb + o) * X3 + P00 * s0[j] + P01 * s1[j];
                const fws_v2 n1 = fws_load2(a + 4 * nb + o) * X0 + fws_load2(a + 5 * nb + o) * X1
                                  + fws_load2(a + 6 * nb + o) * X2 + fws_load2(a + 7 * nb + o) * X3 + P10 * s0[j]
                                  + P11 * s1[j];
                s0[j] = n0;
                s1[j] = n1;
            }
            if (nb & 1) {
                const int o = nb - 1;
                const double n0 = a[o] * x0 + a[nb + o] * x1 + a[2 * nb + o] * x2 + a[3 * nb + o] * x3 + p00 * s0o
                                  + p01 * s1o;
                const double n1 = a[4 * nb + o] * x0 + a[5 * nb + o] * x1 + a[6 * nb + o] * x2 + a[7 * nb + o] * x3
                                  + p10 * s0o + p11 * s1o;
                s0o = n0;
                s1o = n1;
            }
        }
#else
        {
            double n0[FWS_NB_REGISTERS], n1[FWS_NB_REGISTERS];
            for (j = 0; j < nb; j++)
                n0[j] = a[j] * x0 + a[nb + j] * x1 + a[2 * nb + j] * x2 + a[3 * nb + j] * x3 + p00 * s0[j]
                        + p01 * s1[j];
            for (j = 0; j < nb; j++)
                n1[j] = a[4 * nb + j] * x0 + a[5 * nb + j] * x1 + a[6 * nb + j] * x2 + a[7 * nb + j] * x3
                        + p10 * s0[j] + p11 * s1[j];
            for (j = 0; j < nb; j++) {
                s0[j] = n0[j];
                s1[j] = n1[j];
            }
        }
#endif
        const ptrdiff_t slot = out_slot[k];
        if (slot >= 0)
            FWS_PUT_STATE_2_1(out + slot * ny);
    }
    FWS_PUT_STATE_2_1(last);
#undef FWS_PUT_STATE_2_1
}

#if FWS_AVX_VERSION
/* the state in registers (z0, z1; s0, s1 in fours, the pair s0p, s1p, the single s0o, s1o) into a row or last */
#define FWS_PUT_STATE_2_1_V4(dst) do {                                                                        \
    double *restrict d_ = (dst);                                                                              \
    d_[0] = z0;                                                                                               \
    d_[1] = z1;                                                                                               \
    for (j = 0; j < n4; j++) {                                                                                \
        fws_store4(d_ + 2 + 4 * j, s0[j]);                                                                    \
        fws_store4(d_ + 2 + nb + 4 * j, s1[j]);                                                               \
    }                                                                                                         \
    if (n2) {                                                                                                 \
        fws_store2(d_ + 2 + o2, s0p);                                                                         \
        fws_store2(d_ + 2 + nb + o2, s1p);                                                                    \
    }                                                                                                         \
    if (n1) {                                                                                                 \
        d_[2 + o1] = s0o;                                                                                     \
        d_[2 + nb + o1] = s1o;                                                                                \
    }                                                                                                         \
} while (0)

/* fws_walk_2_1 four lanes at a time: the design variables in n4 groups of four, then n2 (0 or 1) pairs, then
 * n1 (0 or 1) single; each lane the same expression as there */
static FWS_ALWAYS_INLINE void fws_walk_2_1_v4(int nb, const double *restrict At, const double *restrict Ap,
                                              const double *restrict G, double *restrict E, double *restrict P,
                                              double *restrict Lt, ptrdiff_t n_store, const double *restrict hval,
                                              const ptrdiff_t *restrict sidx, ptrdiff_t n_int,
                                              const double *restrict u_start, const double *restrict u_slope,
                                              const ptrdiff_t *restrict out_slot, const double *restrict y0,
                                              double *restrict out, double *restrict work, double *restrict last)
{
    const int ny = 2 * (1 + nb), n4 = nb / 4, n2 = (nb % 4) / 2, n1 = nb % 2, o2 = 4 * n4, o1 = nb - 1;
    const ptrdiff_t sL = (ptrdiff_t)nb * 8;
    double z0 = y0[0], z1 = y0[1], s0o = 0.0, s1o = 0.0;
    fws_v4 s0[FWS_NB_REGISTERS / 4], s1[FWS_NB_REGISTERS / 4];
    fws_v2 s0p = FWS_V2(0.0), s1p = FWS_V2(0.0);
    ptrdiff_t k;
    int j;
    for (j = 0; j < n4; j++) {
        s0[j] = fws_load4(y0 + 2 + 4 * j);
        s1[j] = fws_load4(y0 + 2 + nb + 4 * j);
    }
    if (n2) {
        s0p = fws_load2(y0 + 2 + o2);
        s1p = fws_load2(y0 + 2 + nb + o2);
    }
    if (n1) {
        s0o = y0[2 + o1];
        s1o = y0[2 + nb + o1];
    }
    for (k = 0; k < n_int; k++) {
        ptrdiff_t ps = sidx[k];
        if (ps < 0) {  /* a length without a stored propagator: computed now, into the spare slot */
            fws_propagators(2, nb, 4, At, Ap, G, hval[-1 - ps], E + n_store * 16, P + n_store * 4,
                            Lt + n_store * sL, work);
            fws_transpose_L(2, nb, 4, Lt + n_store * sL, work);
            ps = n_store;
        }
        const double *restrict e = E + ps * 16, *restrict p = P + ps * 4, *restrict a = Lt + ps * sL;
        const double x0 = z0, x1 = z1, x2 = u_start[k], x3 = u_slope[k];
        const double p00 = p[0], p01 = p[1], p10 = p[2], p11 = p[3];
        z0 = e[0] * x0 + e[1] * x1 + e[2] * x2 + e[3] * x3;
        z1 = e[4] * x0 + e[5] * x1 + e[6] * x2 + e[7] * x3;
        {
            const fws_v4 X0 = FWS_V4(x0), X1 = FWS_V4(x1), X2 = FWS_V4(x2), X3 = FWS_V4(x3);
            const fws_v4 P00 = FWS_V4(p00), P01 = FWS_V4(p01), P10 = FWS_V4(p10), P11 = FWS_V4(p11);
            for (j = 0; j < n4; j++) {
                const int o = 4 * j;
                const fws_v4 n0 = fws_load4(a + o) * X0 + fws_load4(a + nb + o) * X1 + fws_load4(a + 2 * nb + o) * X2
                                  + fws_load4(a + 3 * nb + o) * X3 + P00 * s0[j] + P01 * s1[j];
                const fws_v4 n1v = fws_load4(a + 4 * nb + o) * X0 + fws_load4(a + 5 * nb + o) * X1
                                   + fws_load4(a + 6 * nb + o) * X2 + fws_load4(a + 7 * nb + o) * X3 + P10 * s0[j]
                                   + P11 * s1[j];
                s0[j] = n0;
                s1[j] = n1v;
            }
        }
        if (n2) {
            const int o = o2;
            const fws_v2 X0 = FWS_V2(x0), X1 = FWS_V2(x1), X2 = FWS_V2(x2), X3 = FWS_V2(x3);
            const fws_v2 n0 = fws_load2(a + o) * X0 + fws_load2(a + nb + o) * X1 + fws_load2(a + 2 * nb + o) * X2
                              + fws_load2(a + 3 * nb + o) * X3 + FWS_V2(p00) * s0p + FWS_V2(p01) * s1p;
            const fws_v2 n1v = fws_load2(a + 4 * nb + o) * X0 + fws_load2(a + 5 * nb + o) * X1
                               + fws_load2(a + 6 * nb + o) * X2 + fws_load2(a + 7 * nb + o) * X3 + FWS_V2(p10) * s0p
                               + FWS_V2(p11) * s1p;
            s0p = n0;
            s1p = n1v;
        }
        if (n1) {
            const int o = o1;
            const double n0 = a[o] * x0 + a[nb + o] * x1 + a[2 * nb + o] * x2 + a[3 * nb + o] * x3 + p00 * s0o
                              + p01 * s1o;
            const double n1v = a[4 * nb + o] * x0 + a[5 * nb + o] * x1 + a[6 * nb + o] * x2 + a[7 * nb + o] * x3
                               + p10 * s0o + p11 * s1o;
            s0o = n0;
            s1o = n1v;
        }
        const ptrdiff_t slot = out_slot[k];
        if (slot >= 0)
            FWS_PUT_STATE_2_1_V4(out + slot * ny);
    }
    FWS_PUT_STATE_2_1_V4(last);
#undef FWS_PUT_STATE_2_1_V4
}
#endif

static void fws_walk_memory(int nz, int nb, int nu, const double *restrict At, const double *restrict Ap,
                            const double *restrict G, double *restrict E, double *restrict P, double *restrict Lt,
                            ptrdiff_t n_store, const double *restrict hval, const ptrdiff_t *restrict sidx,
                            ptrdiff_t n_int, const double *restrict u_start, const double *restrict u_slope,
                            const ptrdiff_t *restrict out_slot, const double *restrict y0, double *restrict out,
                            double *restrict xs, double *restrict sv, double *restrict sn, double *restrict work,
                            double *restrict last)
{
    const int m = nz + 2 * nu, ny = nz * (1 + nb);
    const ptrdiff_t sE = (ptrdiff_t)m * m, sP = (ptrdiff_t)nz * nz, sL = (ptrdiff_t)nb * nz * m;
    double xstack[16];  /* x on the stack when it fits: the compiler keeps it in registers */
    double *x = m <= 16 ? xstack : xs;
    const double *cur = sv;
    ptrdiff_t k;
    int i, q;
    memcpy(sv, y0, (size_t)ny * sizeof(double));
    for (k = 0; k < n_int; k++) {
        for (i = 0; i < nz; i++) x[i] = cur[i];
        for (q = 0; q < nu; q++) {
            x[nz + q] = u_start[k * nu + q];
            x[nz + nu + q] = u_slope[k * nu + q];
        }
        ptrdiff_t ps = sidx[k];
        if (ps < 0) {
            fws_propagators(nz, nb, m, At, Ap, G, hval[-1 - ps], E + n_store * sE, P + n_store * sP,
                            Lt + n_store * sL, work);
            fws_transpose_L(nz, nb, m, Lt + n_store * sL, work);
            ps = n_store;
        }
        const ptrdiff_t slot = out_slot[k];
        /* write straight into the output row when there is one (it becomes the current state) */
        double *nxt = slot >= 0 ? out + slot * ny : (cur != sn ? sn : sv);
        fws_exact_step(nz, nb, m, E + ps * sE, P + ps * sP, Lt + ps * sL, x, cur, nxt);
        cur = nxt;
    }
    memcpy(last, cur, (size_t)ny * sizeof(double));
}

/* the register walks for n_z = 2, n_u = 1: the shipped models' n_b (bicycle_fws and _rws 6, bicycle_4ws 7,
 * bicycle_4ws_speed 8) at compile time, any other (or walk 2) at run time */
#define FWS_WALK_2_1(fn)                                                                                        \
    switch (walk == 2 ? -1 : nb) {                                                                              \
    case 6: fn(6, At, Ap, G, E, P, Lt, n_store, hval, sidx, n_int, u_start, u_slope, out_slot, y0, out, work,   \
               last); return;                                                                                   \
    case 7: fn(7, At, Ap, G, E, P, Lt, n_store, hval, sidx, n_int, u_start, u_slope, out_slot, y0, out, work,   \
               last); return;                                                                                   \
    case 8: fn(8, At, Ap, G, E, P, Lt, n_store, hval, sidx, n_int, u_start, u_slope, out_slot, y0, out, work,   \
               last); return;                                                                                   \
    default: fn(nb, At, Ap, G, E, P, Lt, n_store, hval, sidx, n_int, u_start, u_slope, out_slot, y0, out, work, \
                last); return;                                                                                  \
    }

static void fws_walk_2_1_sse2(int walk, int nb, const double *At, const double *Ap, const double *G, double *E,
                              double *P, double *Lt, ptrdiff_t n_store, const double *hval, const ptrdiff_t *sidx,
                              ptrdiff_t n_int, const double *u_start, const double *u_slope,
                              const ptrdiff_t *out_slot, const double *y0, double *out, double *work, double *last)
{
    FWS_WALK_2_1(fws_walk_2_1)
}

#if FWS_AVX_VERSION
static FWS_TARGET_AVX void fws_walk_2_1_avx(int walk, int nb, const double *At, const double *Ap, const double *G,
                                            double *E, double *P, double *Lt, ptrdiff_t n_store,
                                            const double *hval, const ptrdiff_t *sidx, ptrdiff_t n_int,
                                            const double *u_start, const double *u_slope,
                                            const ptrdiff_t *out_slot, const double *y0, double *out, double *work,
                                            double *last)
{
    FWS_WALK_2_1(fws_walk_2_1_v4)
}
#endif

/* walk: 0 the path for these sizes (below); 1 the state in memory (fws_exact_step), 2 the state in registers with a
 * runtime n_b (nz = 2, nu = 1, nb <= FWS_NB_REGISTERS; else as 1) - the tests check that all give the same bits */
static void fws_exact_walk(int walk, int nz, int nb, int nu, const double *At, const double *Ap, const double *G,
                           double *E, double *P, double *Lt, ptrdiff_t n_store, const double *hval,
                           const ptrdiff_t *sidx, ptrdiff_t n_int, const double *u_start, const double *u_slope,
                           const ptrdiff_t *out_slot, const double *y0, double *out, double *xs, double *sv, double *sn,
                           double *work, double *last)
{
    if (walk != 1 && nz == 2 && nu == 1 && nb <= FWS_NB_REGISTERS) {
#if FWS_AVX_VERSION
        if (fws_avx) {
            fws_walk_2_1_avx(walk, nb, At, Ap, G, E, P, Lt, n_store, hval, sidx, n_int, u_start, u_slope, out_slot,
                             y0, out, work, last);
            return;
        }
#endif
        fws_walk_2_1_sse2(walk, nb, At, Ap, G, E, P, Lt, n_store, hval, sidx, n_int, u_start, u_slope, out_slot, y0,
                          out, work, last);
        return;
    }
    fws_walk_memory(nz, nb, nu, At, Ap, G, E, P, Lt, n_store, hval, sidx, n_int, u_start, u_slope, out_slot, y0, out,
                    xs, sv, sn, work, last);
}

#endif
