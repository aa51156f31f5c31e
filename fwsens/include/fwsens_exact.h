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

static inline void fws_exact_step_2_4(int nb, const double *restrict E, const double *restrict P,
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

#endif
