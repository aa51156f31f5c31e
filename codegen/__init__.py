"""Build-time code generator of fwsens: sympy models -> derivation -> verification -> C/Cython.

Never imported by the ``fwsens`` runtime.
"""

#: Bumped whenever generated code changes shape; the runtime refuses other versions.
GENERATOR_VERSION = "2.1"
#: Written into fwsens/include/fwsens_kernel.h (FWS_KERNEL_ABI) by `make generate`.
KERNEL_ABI = 4
#: C flags of every generated kernel, wherever it is compiled: setup.py (shipped models), fwsens.modelbuild (a
#: user's model) and `generate`'s compile-time probe. -g0: no debug info in the wheel. -ffp-contract=off: no
#: multiply-add is fused, whatever the compiler's default (GCC's is off under -std=c99, clang's is on) or the
#: target (-march=native with FMA): the exact propagator's vector and scalar versions give the same bits.
KERNEL_CFLAGS = ("-O3", "-g0", "-std=c99", "-ffp-contract=off", "-Wno-unused-function")
