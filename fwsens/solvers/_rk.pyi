"""Type stub of the compiled DOP853 integrator (fwsens/solvers/_rk.pyx)."""

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

BATCH_COUNTERS: tuple[str, ...]
MODES: tuple[str, ...]

class RKError(RuntimeError): ...

class Solver:
    n_out: int
    n_y: int
    def __init__(self, capsule: Any, input_times: ArrayLike, input_values: ArrayLike, t_out: ArrayLike, *,
                 rtol: float, atol: float, max_steps: int = 100000, breakpoints: ArrayLike | None = None,
                 h_max: float = 0.0, first_step: float = 0.0) -> None: ...
    def solve(self, b: ArrayLike, c: ArrayLike, y0: ArrayLike,
              out: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], dict[str, Any]]: ...
    def solve_batch(self, b: ArrayLike, c: ArrayLike, y0: ArrayLike, out: NDArray[np.float64] | None = None,
                    n_threads: int = 1) -> tuple[NDArray[np.float64], NDArray[np.intc], str, NDArray[np.int64]]: ...

def adjoint(capsule: Any, b: ArrayLike, c: ArrayLike, z0: ArrayLike, input_times: ArrayLike, input_values: ArrayLike,
            t0: float, ends: ArrayLike, W: ArrayLike, p: ArrayLike, ref_times: ArrayLike, ref_values: ArrayLike, *,
            rtol: float, atol: float, max_steps: int = 100000, mode: str = "adjoint"
            ) -> tuple[float, NDArray[np.float64], dict[str, Any], dict[str, Any]]: ...
