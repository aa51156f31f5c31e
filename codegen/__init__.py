"""Build-time code generator of fwsens: sympy models -> derivation -> verification -> C/Cython.

Never imported by the ``fwsens`` runtime.
"""

#: Bumped whenever generated code changes shape; the runtime refuses other versions.
GENERATOR_VERSION = "1.0"
#: Must equal FWS_KERNEL_ABI in fwsens/include/fwsens_kernel.h.
KERNEL_ABI = 1
