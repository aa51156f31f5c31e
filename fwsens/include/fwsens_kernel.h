/* The seam between generated models and solvers (hand-written, stable ABI).
 *
 * Every generated model exports one fws_kernel per variant. Solvers (the
 * CVODES wrapper, the exact propagator, the scipy adaptors) are written once
 * against this struct and receive it from Python as a PyCapsule named
 * FWS_KERNEL_CAPSULE; no Python call happens inside a step.
 *
 * All kernel functions share one signature:
 *   t    time [s]
 *   y    coupled state [z (n_z); vec(dz/db) row-major (state, design variable)]
 *        (the plain functions f, A, B, f_b read only the first n_z entries)
 *   b    design variables (n_b), c fixed parameters (n_c), u inputs (n_u)
 *   out  rhs: n_y; jac: n_y*n_y row-major; f: n_z; A: n_z*n_z; B: n_z*n_u;
 *        f_b: n_z*n_b (all row-major)
 */
#ifndef FWSENS_KERNEL_H
#define FWSENS_KERNEL_H

#define FWS_KERNEL_ABI 1
#define FWS_KERNEL_CAPSULE "fwsens.kernel"

typedef void (*fws_fn)(double t, const double *y, const double *b, const double *c,
                       const double *u, double *out);

typedef struct {
    int abi;
    const char *model;
    const char *variant; /* "" for the model as derived */
    int n_z, n_b, n_u, n_c, n_y;
    int linear;          /* coupled system homogeneous linear in (y, u) */
    fws_fn rhs, jac, f, A, B, f_b;
} fws_kernel;

#endif
