"""Layer 3, simulation: :func:`simulate`, :func:`simulate_batch`, :func:`iter_batch` (in
:mod:`fwsens.simulation.core`) and what they return, :class:`Result` and :class:`BatchResult` with their
xarray form (in :mod:`fwsens.simulation.results`, public as :mod:`fwsens.datasets`).
"""

from fwsens.simulation.core import (
    DEFAULT_N_OUT,
    check_tolerances,
    iter_batch,
    simulate,
    simulate_batch,
    threads_used,
)
from fwsens.simulation.results import BatchResult, Result, normalized, to_dataset

__all__ = ["DEFAULT_N_OUT", "BatchResult", "Result", "check_tolerances", "iter_batch", "normalized", "simulate",
           "simulate_batch", "threads_used", "to_dataset"]
