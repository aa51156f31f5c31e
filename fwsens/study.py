"""Reproduce the reference study: the runs and, computed once, every product of them.

:func:`run_study` simulates the study's vehicle at its speeds and computes a
:class:`StudyRun`: the runs, their error against the exact solution, the
steady states, and the tidy products that the files and the report are made of
(time histories, rankings, events, the rank-change sweep, Figs. 2-19 and the
provenance). :mod:`fwsens.report` only formats a finished :class:`StudyRun`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

import fwsens
from fwsens import analysis, products
from fwsens.equilibrium import coupled_steady_state
from fwsens.maneuvers import StepSteer
from fwsens.models import Model, load_model, load_study_data
from fwsens.products import Provenance
from fwsens.simulation import Result, simulate, simulate_batch

if TYPE_CHECKING:
    from fwsens.plots import FigureSpec

MODEL = "bicycle_fws"
SPEEDS_KMH = (20.0, 40.0, 60.0, 80.0, 100.0, 120.0)
STEER = StepSteer(steering_wheel_deg=60.0, ratio=15.0)
T_END, N_OUT = 3.0, 301
#: Figs. 16-19: normalised sensitivities of (state) at (speed).
NORMALISED_FIGURES = {16: ("beta", 40.0), 17: ("r", 40.0), 18: ("beta", 80.0), 19: ("r", 80.0)}
#: Speeds [km/h] at the ends of the figures' colour scale: a colour is the same speed in every figure.
COLOR_RANGE_KMH = (20.0, 120.0)
FORMATS = ("png", "svg", "pdf")
SWEEP_STEP_KMH = 0.5
#: The study's integrator (Adams-Moulton, variable step and order), used when it is built ...
STUDY_METHOD = "cvodes"
#: ... else the same Adams-Moulton method in scipy (VODE, from which CVODE descends: the same steps here).
STUDY_FALLBACK = "vode-adams"
#: After the method in the header of a study that fell back.
FALLBACK_NOTE = f" (in place of the study's {STUDY_METHOD}, not built here)"

Progress = Callable[[str], None]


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

    @property
    def speeds(self) -> tuple[float, ...]:
        return tuple(self.results)

    @property
    def t(self) -> np.ndarray:
        return next(iter(self.results.values())).t

    @property
    def label(self) -> str:
        return _label(self.replay)

    def final(self, speed: float, k: int) -> float:
        """Final value of coupled component k: the steady state if known, else the value at the end."""
        return float(products.final_values(self.results[speed], self.steady.get(speed))[k])


def _label(replay: str | None) -> str:
    return f"AS PRINTED replay of Eq. ({replay})" if replay else "as derived"


def replay_variant(equation: str, model_name: str = MODEL) -> str:
    """Kernel variant that replays printed equation ``equation`` ("" if it is printed correctly)."""
    replay = load_study_data(model_name)["replay_variants"]
    if equation not in replay:
        raise ValueError(f"--as-printed {equation!r}: accepted {', '.join(replay)}")
    return replay[equation]


def study_method(method: str = "auto") -> str:
    """The backend of a study run: ``auto`` is :data:`STUDY_METHOD` when it is built, else
    :data:`STUDY_FALLBACK` (said once on stderr, with the fix); another name is returned as it is.

    Examples
    --------
    >>> from fwsens.study import study_method
    >>> study_method("exact")
    'exact'
    """
    from fwsens.solvers import AUTO, cvodes

    if method != AUTO:
        return method
    if cvodes.available():
        return STUDY_METHOD
    cvodes.notice(f"{STUDY_FALLBACK} for the study (the same Adams-Moulton method in scipy)")
    return STUDY_FALLBACK


def run_study(
    *,
    method: str = "auto",
    as_printed: str | None = None,
    speeds: Sequence[float] = SPEEDS_KMH,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    sweep_step_kmh: float | None = SWEEP_STEP_KMH,
    progress: Progress | None = None,
) -> StudyRun:
    """Simulate the study vehicle at every speed (checked against the exact solution) and compute its products.

    ``method``: a backend, or ``auto`` (:func:`study_method`: the study's cvodes when it is built).
    ``sweep_step_kmh``: speed step of the rank-change sweep between the lowest and highest
    speed (:func:`rank_changes`); None for no sweep.
    """
    chosen = study_method(method)
    fell_back, method = method == "auto" and chosen != STUDY_METHOD, chosen
    model = load_model(MODEL)
    if as_printed is not None:
        variant = replay_variant(as_printed)
        model = model.with_variant(variant) if variant else model
    results, errors, steady = {}, {}, {}
    for v in speeds:
        res = simulate(model, speed_kmh=v, steer=STEER, t=T_END, n_out=N_OUT, method=method, rtol=rtol, atol=atol)
        results[float(v)] = res
        if model.linear and method != "exact":
            ref = simulate(model, speed_kmh=v, steer=STEER, t=T_END, n_out=N_OUT, method="exact")
            errors[float(v)] = float((np.abs(res.y - ref.y) / (atol + rtol * np.abs(ref.y))).max())
        ss = coupled_steady_state(model, res.params, v, STEER.front_wheel_rad)
        if ss is not None:
            steady[float(v)] = ss
        if progress:
            progress(f"{v:g} km/h")
    params = next(iter(results.values())).params
    sweep, changes = np.array([]), list[RankChange]()
    if sweep_step_kmh is not None:
        sweep, changes = rank_changes(model, params, min(results), max(results), sweep_step_kmh)
    return StudyRun(model, method, rtol, atol, results, as_printed, errors, steady,
                    timeseries=products.timeseries_table(results),
                    rankings=products.rankings(results),
                    events=products.events(results, steady),
                    sweep_speeds=sweep, rank_changes=tuple(changes),
                    figures=tuple(figure_specs(results)),
                    provenance=provenance(model, method, rtol, atol, as_printed, fell_back=fell_back))


def provenance(model: Model, method: str, rtol: float, atol: float, replay: str | None = None, *,
               fell_back: bool = False) -> Provenance:
    """Header of the study's files: version, model source, kernel variant, method and input; ``fell_back``:
    ``method`` replaces the study's cvodes, which is not built here."""
    variant = f", kernel variant {model.variant}" if model.variant else ""
    facts = [f"model {model.name} (source sha256 {model.meta['source_sha256'][:16]}, "
             f"codegen {model.meta['generator_version']}){variant}",
             f"method {method}{FALLBACK_NOTE if fell_back else ''}, rtol {rtol:g}, atol {atol:g}; {STEER.describe()}",
             "units: SI (rad, rad/s, kg, kg m^2, N/rad, m); sensitivities d<state>_d<parameter>"]
    if replay:
        # not a warning about one speed: the whole output is not the corrected analysis, so it comes first
        facts.insert(0, f"WARNING: computed with the study's printed Eq. ({replay}) substituted "
                        "for the derived one; see the errata table in report.md")
    return Provenance(f"fwsens {fwsens.__version__} study reproduction, {_label(replay)}", tuple(facts))


def figure_specs(results: Mapping[float, Result]) -> list[FigureSpec]:
    """The study's Figs. 2-19 (those of Figs. 16-19 whose speed was run), in order."""
    normalised = [(n, state, v) for n, (state, v) in NORMALISED_FIGURES.items() if v in results]
    return products.figure_specs(results, normalised=normalised, first=2, labels=products.STUDY_LABELS,
                                 speed_range=COLOR_RANGE_KMH)


def rank_changes(model: Model, params: Mapping[str, float], lo_kmh: float, hi_kmh: float,
                 step: float = SWEEP_STEP_KMH) -> tuple[np.ndarray, list[RankChange]]:
    """Speeds where two design variables swap places in a ranking, from a fine sweep (exact backend).

    For each state and the ``final`` and ``peak`` criteria, every crossing of two normalised
    magnitudes between sweep speeds ``lo_kmh, lo_kmh + step, ... hi_kmh``, interpolated
    linearly. Returns the sweep speeds and the changes; both empty for a nonlinear model.
    """
    if not model.linear:
        return np.array([]), []
    speeds = np.arange(lo_kmh, hi_kmh + step / 2, step)
    b = np.array([params[n] for n in model.parameter_names])
    batch = simulate_batch(model, np.tile(b, (len(speeds), 1)), speeds, STEER, T_END, n_out=N_OUT)
    norm = analysis.normalized(batch.sensitivities, b)  # (n_speed, n_t, n_z, n_b)
    t = batch.t
    changes: list[RankChange] = []
    names = model.parameter_names
    for i, state in enumerate(model.state_names):
        for crit in ("final", "peak"):
            vals = np.array([[analysis.criterion_value(t, norm[s, :, i, j], crit) for j in range(model.n_b)]
                             for s in range(len(speeds))])
            order = np.argsort(-np.abs(vals), axis=1, kind="stable")
            for s in np.flatnonzero(np.any(order[1:] != order[:-1], axis=1)):
                before = list(order[s])
                after = list(order[s + 1])
                for a in range(model.n_b):
                    for c in range(a + 1, model.n_b):
                        ja, jc = before[a], before[c]
                        if after.index(ja) > after.index(jc):  # jc overtook ja
                            cross = analysis.crossing_speed(speeds[s:s + 2], vals[s:s + 2, ja], vals[s:s + 2, jc])
                            changes.append(RankChange(state, crit, cross[0] if cross else float(speeds[s + 1]),
                                                      names[jc], names[ja], (a + 1, c + 1)))
    return speeds, changes


def replay_deviation(run: StudyRun, replay: StudyRun) -> float:
    """Largest difference of the replay's sensitivities from the derived ones, relative to the derived maximum."""
    return max(float(np.abs(replay.results[v].sensitivities - run.results[v].sensitivities).max()
                     / max(np.abs(run.results[v].sensitivities).max(), 1e-300)) for v in run.speeds)
