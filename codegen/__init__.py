"""Build-time code generator of fwsens: sympy models -> derivation -> verification -> C/Cython.

Never imported by the ``fwsens`` runtime.
"""

#: Bumped whenever generated code changes shape; the runtime refuses other versions.
GENERATOR_VERSION = "2.0"
#: Written into fwsens/include/fwsens_kernel.h (FWS_KERNEL_ABI) by `make generate`.
KERNEL_ABI = 2
