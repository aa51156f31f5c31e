"""Type stub of the compiled CVODES wrapper (fwsens/solvers/_cvodes.pyx)."""

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

SUNDIALS_VERSION: str
MODES: tuple[str, ...]
NONLINEAR: tuple[str, ...]
BATCH_COUNTERS: tuple[str, ...]

class CVodeError(RuntimeError): ...

class Solver:
    n_out: int
    n_y: int
    def __init__(self, capsule: Any, input_times: ArrayLike, input_values: ArrayLike, t_out: ArrayLike, *,
                 rtol: float, atol: float, mode: str = "coupled", nonlinear: str = "fixedpoint",
                 max_steps: int = 100000, max_order: int = 12, breakpoints: ArrayLike | None = None,
                 h_max: float = 0.0) -> None: ...
    def solve(self, b: ArrayLike, c: ArrayLike, y0: ArrayLike,
              out: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], dict[str, Any]]: ...
    def solve_batch(self, b: ArrayLike, c: ArrayLike, y0: ArrayLike, out: NDArray[np.float64] | None = None,
                    n_threads: int = 1) -> tuple[NDArray[np.float64], NDArray[np.intc], str, NDArray[np.int64]]: ...

def solve(capsule: Any, b: ArrayLike, c: ArrayLike, input_times: ArrayLike, input_values: ArrayLike,
          t_out: ArrayLike, y0: ArrayLike, *, rtol: float, atol: float, mode: str = "coupled",
          nonlinear: str = "fixedpoint", max_steps: int = 100000, max_order: int = 12,
          breakpoints: ArrayLike | None = None, h_max: float = 0.0) -> tuple[NDArray[np.float64], dict[str, Any]]: ...
