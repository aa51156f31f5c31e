"""fwsens: time-domain state sensitivity analysis of vehicle lateral dynamics (direct differentiation).

>>> import fwsens
>>> from fwsens.maneuvers import StepSteer
>>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")
>>> res.sensitivity("r", "Kf").shape
(301,)

The names below are imported on first use (PEP 562), so ``import fwsens`` and the
``fwsens`` command line start without numpy's heavier neighbours (scipy, matplotlib).
"""

from __future__ import annotations

import importlib
import os
from typing import TYPE_CHECKING, Any

# The batch solvers' OpenMP threads sleep when they have no work instead of spinning (libgomp's default spins
# ~0.3 ms at every barrier): on a shared or busy machine the spinning thread takes the core from the one that
# has work, which made 2 threads 5x slower than 1. Read once when libgomp loads (with fwsens._core); a value
# the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

if TYPE_CHECKING:
    from fwsens.errors import BatchSolverError, ModelBuildError, SolverError
    from fwsens.model import Model, available_models, load_model
    from fwsens.model import inputs as maneuvers
    from fwsens.simulation import BatchResult, Result, iter_batch, simulate, simulate_batch

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_LAZY = {
    "BatchResult": "fwsens.simulation",
    "BatchSolverError": "fwsens.errors",
    "Model": "fwsens.model",
    "ModelBuildError": "fwsens.errors",
    "Result": "fwsens.simulation",
    "SolverError": "fwsens.errors",
    "available_models": "fwsens.model",
    "iter_batch": "fwsens.simulation",
    "load_model": "fwsens.model",
    "simulate": "fwsens.simulation",
    "simulate_batch": "fwsens.simulation",
}

__all__ = [
    "BatchResult",
    "BatchSolverError",
    "Model",
    "ModelBuildError",
    "Result",
    "SolverError",
    "available_models",
    "iter_batch",
    "load_model",
    "maneuvers",
    "simulate",
    "simulate_batch",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif name == "maneuvers":
        value = importlib.import_module("fwsens.maneuvers")
    else:
        raise AttributeError(f"module 'fwsens' has no attribute {name!r}")
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
