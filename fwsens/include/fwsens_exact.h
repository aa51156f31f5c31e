/* One step of the exact block propagator (hand-written; see fwsens/_core.pyx).
 *
 *   x = [z; u; sigma] (m = n_z + 2 n_u), y = [z; vec(S)] row-major (n_y = n_z (1 + n_b))
 *   z_new           = E[0:n_z, :] x
 *   S_new[i][j]     = sum_q L[j][i][q] x[q] + sum_k P[i][k] S[k][j]
 *
 * The generic version handles any sizes; the common case n_z = 2, n_u = 1
 * (m = 4) gets a version with compile-time bounds the compiler unrolls -
 * this loop is the batch solver's hot spot.
 *
 * Both multiply every entry of x and of each column of S (no zero entry is
 * skipped): the exact backend relies on it to check a solution finite by its
 * last state alone (inf * 0 = NaN keeps a non-finite value non-finite).
 */
#ifndef FWSENS_EXACT_H
#define FWSENS_EXACT_H

static inline void fws_exact_step_generic(int nz, int nb, int m, const double *restrict E,
                                          const double *restrict P, const double *restrict L,
                                          const double *restrict x, const double *restrict y,
                                          double *restrict ynew)
{
    int i, j, q, k;
    for (i = 0; i < nz; i++) {
        double acc = 0.0;
        for (q = 0; q < m; q++) acc += E[i * m + q] * x[q];
        ynew[i] = acc;
    }
    for (j = 0; j < nb; j++) {
        for (i = 0; i < nz; i++) {
            double acc = 0.0;
            for (q = 0; q < m; q++) acc += L[(j * nz + i) * m + q] * x[q];
            for (k = 0; k < nz; k++) acc += P[i * nz + k] * y[nz + k * nb + j];
            ynew[nz + i * nb + j] = acc;
        }
    }
}

static inline void fws_exact_step_2_4(int nb, const double *restrict E, const double *restrict P,
                                      const double *restrict L, const double *restrict x,
                                      const double *restrict y, double *restrict ynew)
{
    const double x0 = x[0], x1 = x[1], x2 = x[2], x3 = x[3];
    const double p00 = P[0], p01 = P[1], p10 = P[2], p11 = P[3];
    const double *restrict s0 = y + 2, *restrict s1 = y + 2 + nb;
    double *restrict n0 = ynew + 2, *restrict n1 = ynew + 2 + nb;
    int j;
    ynew[0] = E[0] * x0 + E[1] * x1 + E[2] * x2 + E[3] * x3;
    ynew[1] = E[4] * x0 + E[5] * x1 + E[6] * x2 + E[7] * x3;
    for (j = 0; j < nb; j++) {
        const double *restrict l = L + j * 8;
        const double a = s0[j], b = s1[j];
        n0[j] = l[0] * x0 + l[1] * x1 + l[2] * x2 + l[3] * x3 + p00 * a + p01 * b;
        n1[j] = l[4] * x0 + l[5] * x1 + l[6] * x2 + l[7] * x3 + p10 * a + p11 * b;
    }
}

static inline void fws_exact_step(int nz, int nb, int m, const double *restrict E,
                                  const double *restrict P, const double *restrict L,
                                  const double *restrict x, const double *restrict y,
                                  double *restrict ynew)
{
    if (nz == 2 && m == 4)
        fws_exact_step_2_4(nb, E, P, L, x, y, ynew);
    else
        fws_exact_step_generic(nz, nb, m, E, P, L, x, y, ynew);
}

#endif
