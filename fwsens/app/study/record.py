"""The record of a finished study run (:class:`StudyRun`), which the claims read and the report writes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from fwsens.app.products import tables as products
from fwsens.app.products.figures import FigureSpec
from fwsens.model.core import Model
from fwsens.provenance import Provenance
from fwsens.simulation.core import Result


@dataclass(frozen=True)
class RankChange:
    state: str
    criterion: str
    speed_kmh: float  # interpolated speed where the two swap
    faster: str  # the design variable that overtakes (larger above the speed)
    slower: str
    ranks: tuple[int, int]  # the two ranks exchanged


@dataclass(frozen=True, eq=False)
class StudyRun:
    """A finished study run: the runs and every product computed from them.

    Attributes
    ----------
    results
        Runs by speed [km/h].
    replay
        The printed equation substituted (``--as-printed``), or None.
    reference_error
        By speed, the largest error against the exact solution in units of the tolerance.
    steady
        By speed, the steady state of the integrated coupled system where it is stable
        (:func:`fwsens.metrics.coupled_steady_state`).
    timeseries, rankings, events
        Tidy tables (:mod:`fwsens.products`).
    sweep_speeds, rank_changes
        The fine speed sweep (exact backend; empty for nonlinear models) and the speeds in it
        where two design variables swap places (:func:`rank_changes`).
    figures
        Figs. 2-19.
    provenance
        The header of every file and the footer of the report.
    growth
        By speed, the largest real part of the eigenvalues of the integrated coupled system's
        Jacobian [1/s]: negative where it is stable; positive (a replayed misprint can make it so)
        means sensitivities that grow without bound, whose rankings mean nothing.
    """

    model: Model
    method: str
    rtol: float
    atol: float
    results: dict[float, Result]
    replay: str | None
    reference_error: dict[float, float]
    steady: dict[float, np.ndarray]
    timeseries: pd.DataFrame
    rankings: pd.DataFrame
    events: pd.DataFrame
    sweep_speeds: np.ndarray
    rank_changes: tuple[RankChange, ...]
    figures: tuple[FigureSpec, ...]
    provenance: Provenance
    growth: dict[float, float]

    @property
    def speeds(self) -> tuple[float, ...]:
        return tuple(self.results)

    @property
    def t(self) -> np.ndarray:
        return next(iter(self.results.values())).t

    @property
    def label(self) -> str:
        return label_of(self.replay)

    def final(self, speed: float, k: int) -> float:
        """Final value of coupled component k: the steady state if known, else the value at the end."""
        return float(products.final_values(self.results[speed], self.steady.get(speed))[k])

    @property
    def unstable_speeds(self) -> tuple[float, ...]:
        """Speeds at which the integrated coupled system is unstable (:attr:`growth` >= 0)."""
        return tuple(v for v, g in self.growth.items() if g >= 0)


def label_of(replay: str | None) -> str:
    return f"AS PRINTED replay of Eq. ({replay})" if replay else "as derived"
