"""fwsens: time-domain state sensitivity analysis of vehicle lateral dynamics (direct differentiation).

>>> import fwsens
>>> from fwsens.maneuvers import StepSteer
>>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")
>>> res.sensitivity("r", "Kf").shape
(301,)
"""

from fwsens import maneuvers
from fwsens.errors import ModelBuildError, SolverError
from fwsens.models import Model, available_models, load_model
from fwsens.simulation import BatchResult, Result, iter_batch, simulate, simulate_batch

__version__ = "0.1.0"

__all__ = [
    "BatchResult",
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
