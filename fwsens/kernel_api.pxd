# Cython declarations of the hand-written C seam (fwsens/include/*.h), shared by _core and _cvodes.

cdef extern from "fwsens_kernel.h":
    ctypedef void (*fws_fn)(double t, const double *y, const double *b, const double *c,
                            const double *u, double *out) noexcept nogil
    ctypedef struct fws_kernel:
        int abi
        const char *model
        const char *variant
        int n_z, n_b, n_u, n_c, n_y
        int linear
        fws_fn rhs, jac, f, A, B, f_b
    int FWS_KERNEL_ABI

cdef extern from "fwsens_input.h":
    ctypedef struct fws_input:
        const double *t
        const double *v
        int n
        int n_u
    void fws_input_eval(const fws_input *inp, double x, double *u) noexcept nogil
    void fws_input_eval_left(const fws_input *inp, double x, double *u) noexcept nogil
    void fws_input_eval_segment(const fws_input *inp, double x, double lo, double hi, double *u) noexcept nogil
