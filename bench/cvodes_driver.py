"""The minimal hand-written CVODES driver (bench/cvodes_driver.c), compiled at run time and called via ctypes.

It is compiled with the kernels' flags (``codegen.KERNEL_CFLAGS``) together with the same generated kernel
source the fwsens extension is built from (``generated/<model>/kernel.c``) and linked against the same
SUNDIALS library (``-lsundials_cvodes``, which on Debian also holds the serial vector and the nonlinear
solvers), so it does fwsens's arithmetic with none of its wrapper: the reference of
bench/bench_cvodes_wrapper.py and of tests/solvers/test_cvodes_reuse.py.

    driver = HandDriver.build("bicycle_fws", workdir)
    y, steps, rhs_evals = driver.solve(b, c, input_times, input_values, t_out, y0, rtol=1e-9, atol=1e-11)
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import sys
import sysconfig
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SOURCE = Path(__file__).resolve().parent / "cvodes_driver.c"

_D = ctypes.POINTER(ctypes.c_double)
_L = ctypes.POINTER(ctypes.c_long)


def compiler() -> str | None:
    """The C compiler fwsens's extensions are built with (``CC``), or ``cc``; None if there is none."""
    cc = (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(cc) or shutil.which("cc")


def compile_command(model: str, out: Path) -> list[str]:
    """The command that builds the driver for ``model`` into the shared library ``out``."""
    sys.path.insert(0, str(ROOT))
    try:
        from codegen import KERNEL_CFLAGS
    finally:
        sys.path.remove(str(ROOT))
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC)")
    prefix = os.environ.get("SUNDIALS_DIR")  # as setup.py: elsewhere than /usr
    extra = [f"-I{prefix}/include", f"-L{prefix}/lib", f"-Wl,-rpath,{prefix}/lib"] if prefix else []
    gen = ROOT / "generated" / model
    # -O2 first: KERNEL_CFLAGS carries the kernels' own optimisation level, which wins when it is given
    return [cc, "-O2", *KERNEL_CFLAGS, "-fPIC", "-shared", f"-DFWSB_KERNEL=fws_kernel_{model}",
            f"-I{ROOT / 'fwsens' / 'include'}", f"-I{gen}", *extra, str(SOURCE), str(gen / "kernel.c"),
            "-o", str(out), "-lsundials_cvodes", "-lm"]


class HandDriver:
    """ctypes front of one compiled driver library."""

    def __init__(self, library: Path) -> None:
        self.lib = ctypes.CDLL(str(library))
        self.lib.fwsb_n_y.restype = ctypes.c_int
        self.lib.fwsb_solve.restype = ctypes.c_int
        self.lib.fwsb_solve.argtypes = [_D, _D, _D, _D, ctypes.c_int, _D, ctypes.c_int, _D, ctypes.c_double,
                                        ctypes.c_double, ctypes.c_int, _D, _L, _L]
        self.n_y = int(self.lib.fwsb_n_y())

    @classmethod
    def build(cls, model: str, workdir: Path) -> HandDriver:
        """Compile the driver for ``model`` in ``workdir`` and load it."""
        out = Path(workdir) / f"libcvodes_driver_{model}.so"
        cmd = compile_command(model, out)
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling the hand driver failed ({' '.join(cmd)}):\n{proc.stderr}")
        return cls(out)

    def prepare(self, b: np.ndarray, c: np.ndarray, input_times: np.ndarray, input_values: np.ndarray,
                t_out: np.ndarray, y0: np.ndarray, *, rtol: float, atol: float,
                max_order: int = 12) -> tuple[Callable[[], int], np.ndarray, ctypes.c_long, ctypes.c_long]:
        """A call without arguments that solves once into the returned ``Y`` (and the step and RHS counters):
        every conversion done beforehand, so that timing it times the C function."""
        arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (b, c, input_times, input_values, t_out, y0)]
        b, c, ti, vi, t, y0 = arrays
        Y = np.empty((len(t), self.n_y))
        steps, rhs = ctypes.c_long(), ctypes.c_long()
        args = (b.ctypes.data_as(_D), c.ctypes.data_as(_D), ti.ctypes.data_as(_D), vi.ctypes.data_as(_D), len(ti),
                t.ctypes.data_as(_D), len(t), y0.ctypes.data_as(_D), rtol, atol, max_order, Y.ctypes.data_as(_D),
                ctypes.byref(steps), ctypes.byref(rhs))
        fn = self.lib.fwsb_solve

        def call() -> int:
            return fn(*args)

        call.keep = arrays  # type: ignore[attr-defined]  # the pointers stay valid as long as call lives
        return call, Y, steps, rhs

    def solve(self, b: np.ndarray, c: np.ndarray, input_times: np.ndarray, input_values: np.ndarray,
              t_out: np.ndarray, y0: np.ndarray, *, rtol: float, atol: float,
              max_order: int = 12) -> tuple[np.ndarray, int, int]:
        """One solve: ``(Y, steps, rhs_evals)``; RuntimeError with CVODES's flag if it fails."""
        call, Y, steps, rhs = self.prepare(b, c, input_times, input_values, t_out, y0, rtol=rtol, atol=atol,
                                           max_order=max_order)
        flag = call()
        if flag != 0:
            raise RuntimeError(f"hand driver: CVODES flag {flag}")
        return Y, steps.value, rhs.value
