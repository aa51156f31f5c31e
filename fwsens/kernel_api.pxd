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

from cpython.pycapsule cimport PyCapsule_GetPointer, PyCapsule_IsValid


cdef inline const fws_kernel *kernel_from_capsule(object capsule) except NULL:
    """The generated model's kernel struct; refuses other capsules and other ABI versions."""
    if not PyCapsule_IsValid(capsule, b"fwsens.kernel"):
        raise TypeError("capsule: expected a 'fwsens.kernel' capsule from a generated model")
    cdef const fws_kernel *k = <const fws_kernel *>PyCapsule_GetPointer(capsule, b"fwsens.kernel")
    if k.abi != FWS_KERNEL_ABI:
        raise RuntimeError(f"kernel ABI {k.abi} != runtime ABI {FWS_KERNEL_ABI}; rebuild (make build)")
    return k
