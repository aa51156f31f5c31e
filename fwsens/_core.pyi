"""Type stub of the compiled core (fwsens/_core.pyx)."""

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

KERNEL_ABI: int
KERNEL_FUNCTIONS: tuple[str, ...]

def kernel_info(capsule: Any) -> dict[str, Any]: ...
def call_kernel(capsule: Any, name: str, t: float, y: ArrayLike, b: ArrayLike, c: ArrayLike,
                u: ArrayLike) -> NDArray[np.float64]: ...

class CompiledSystem:
    n_rhs: int
    n_jac: int
    def __init__(self, capsule: Any, b: ArrayLike, c: ArrayLike, input_times: ArrayLike,
                 input_values: ArrayLike) -> None: ...
    def set_segment(self, lo: float, hi: float) -> None: ...
    def rhs(self, t: float, y: ArrayLike) -> NDArray[np.float64]: ...
    def jac(self, t: float, y: ArrayLike) -> NDArray[np.float64]: ...

def exact_avx(use: bool | None = None) -> bool: ...
def exact_scratch_size(capsule: Any, n_store: int) -> int: ...

class ExactGrid:
    n_out: int
    def __init__(self, capsule: Any, hval: NDArray[np.float64], stored: NDArray[np.intp], sidx: NDArray[np.intp],
                 u_start: NDArray[np.float64], u_slope: NDArray[np.float64], out_slot: NDArray[np.intp],
                 n_out: int) -> None: ...
    def propagate(self, b: NDArray[np.float64], c: NDArray[np.float64], y0: NDArray[np.float64],
                  out: NDArray[np.float64], n_threads: int = 0, *, walk: int = 0) -> int: ...
def exact_propagate(capsule: Any, b: NDArray[np.float64], c: NDArray[np.float64], hval: NDArray[np.float64],
                    stored: NDArray[np.intp], sidx: NDArray[np.intp], u_start: NDArray[np.float64],
                    u_slope: NDArray[np.float64], out_slot: NDArray[np.intp], y0: NDArray[np.float64],
                    out: NDArray[np.float64], n_threads: int = 0, *, walk: int = 0) -> NDArray[np.float64]: ...
