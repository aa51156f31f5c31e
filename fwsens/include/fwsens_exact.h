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
 *
 * Both multiply every entry of x and of each column of S (no zero entry is
 * skipped): the exact backend relies on it to check a solution finite by its
 * last state alone (inf * 0 = NaN keeps a non-finite value non-finite).
 */
#ifndef FWSENS_EXACT_H
#define FWSENS_EXACT_H

#include <math.h>
#include <string.h>

#if defined(__GNUC__)
#define FWS_ALWAYS_INLINE __attribute__((always_inline)) inline
#else
#define FWS_ALWAYS_INLINE inline
#endif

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

static void fws_propagators(int nz, int nb, int m, const double *At, const double *Ap, const double *G, double h,
                            double *E, double *P, double *L, double *work)
{
    if (nz == 2 && m == 4)
        fws_propagators_sized(2, nb, 4, At, Ap, G, h, E, P, L, work);
    else
        fws_propagators_sized(nz, nb, m, At, Ap, G, h, E, P, L, work);
}

#endif
