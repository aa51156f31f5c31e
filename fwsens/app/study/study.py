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
from fwsens.analysis import dynamics
from fwsens.analysis import histories as analysis
from fwsens.analysis.equilibrium import coupled_steady_state
from fwsens.analysis.metrics import Metric
from fwsens.app.products import tables as products
from fwsens.app.products.figures import Zoom
from fwsens.app.study import claims
from fwsens.app.study.claims import NEAR_TIE, near_ties, swap_speed
from fwsens.app.study.record import RankChange, StudyRun, label_of
from fwsens.model.core import Model, ParamsLike, load_model, load_study_data
from fwsens.model.inputs import StepSteer
from fwsens.provenance import Provenance
from fwsens.simulation.core import Result, simulate, simulate_batch
from fwsens.simulation.results import normalized
from fwsens.solvers import AUTO, cvodes

if TYPE_CHECKING:
    from fwsens.app.products.figures import FigureSpec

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

    if method != AUTO:
        return method
    if cvodes.available():
        return STUDY_METHOD
    cvodes.notice(f"{STUDY_FALLBACK} for the study (the same Adams-Moulton method in scipy)")
    return STUDY_FALLBACK


def replays_that_differ(model_name: str = MODEL) -> tuple[str, ...]:
    """The printed equations whose replay differs from the derivation (those with a kernel variant)."""
    return tuple(eq for eq, variant in load_study_data(model_name)["replay_variants"].items() if variant)


def growth_rate(model: Model, params: Mapping[str, float], speed_kmh: float) -> float:
    """Largest real part of the eigenvalues of the coupled Jacobian at rest [1/s] (linear models; NaN else)."""
    if not model.linear:
        return float("nan")
    M = model.jac(0.0, np.zeros(model.n_y), params, speed_kmh=speed_kmh, delta=0.0)
    return float(np.linalg.eigvals(M).real.max())


def run_study(
    *,
    method: str = "auto",
    as_printed: str | None = None,
    speeds: Sequence[float] = SPEEDS_KMH,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    sweep_step_kmh: float | None = SWEEP_STEP_KMH,
    progress: Progress | None = None,
    reference: StudyRun | None = None,
    params: ParamsLike = None,
    steer: StepSteer = STEER,
) -> StudyRun:
    """Simulate the study vehicle at every speed (checked against the exact solution) and compute its products.

    ``method``: a backend, or ``auto``: the study's cvodes when it is built (:func:`study_method`);
    for an as-printed replay of the linear model, ``auto`` is the exact solution (the replay asks
    what the printed equation gives, not how an integrator copes with it; a replayed misprint can
    make the system unstable, where an integrator takes ever more steps).
    ``sweep_step_kmh``: speed step of the rank-change sweep between the lowest and highest
    speed (:func:`rank_changes`); None for no sweep. ``reference``: the derived run, whose curves a
    replay's figures show beside its own. ``params``: the vehicle (default the study's car: the model's nominal
    values; a mapping overrides some); ``steer``: a step steer (default the study's 60 deg / 15).
    """
    model = load_model(MODEL)
    if as_printed is not None:
        variant = replay_variant(as_printed)
        model = model.with_variant(variant) if variant else model
    if as_printed is not None and method == "auto" and model.linear:
        chosen, fell_back = "exact", False
    else:
        chosen = study_method(method)
        fell_back = method == "auto" and chosen != STUDY_METHOD
    method = chosen
    results, errors, steady, growth = {}, {}, {}, {}
    for v in speeds:
        res = simulate(model, params, speed_kmh=v, steer=steer, t=T_END, n_out=N_OUT, method=method, rtol=rtol,
                       atol=atol)
        results[float(v)] = res
        if model.linear and method != "exact":
            ref = simulate(model, params, speed_kmh=v, steer=steer, t=T_END, n_out=N_OUT, method="exact")
            errors[float(v)] = float((np.abs(res.coupled - ref.coupled) / (atol + rtol * np.abs(ref.coupled))).max())
        ss = coupled_steady_state(model, res.params, v, steer.front_wheel_rad)
        if ss is not None:
            steady[float(v)] = ss
        growth[float(v)] = growth_rate(model, res.params, v)
        if progress:
            progress(f"{v:g} km/h")
    params = next(iter(results.values())).params
    sweep, changes = np.array([]), list[RankChange]()
    if sweep_step_kmh is not None:
        sweep, changes = rank_changes(model, params, min(results), max(results), sweep_step_kmh, steer=steer)
    events = products.events(results, steady)
    rankings = products.rankings(results, steady=steady)
    unstable = {v: g for v, g in growth.items() if g >= 0}
    prov = provenance(model, method, rtol, atol, as_printed, fell_back=fell_back, unstable=unstable, steer=steer)
    flag = "UNSTABLE: a positive eigenvalue, the sensitivities grow without bound" if unstable else None
    # an unstable replay's events (settling to a value that is not final, ...) are not marked: they mean nothing
    figures = figure_specs(results, events=None if unstable else events, notes=near_tie_notes(rankings, changes),
                           reference=None if reference is None else reference.results, flag=flag)
    return StudyRun(model, method, rtol, atol, results, as_printed, errors, steady,
                    timeseries=products.timeseries_table(results),
                    rankings=rankings, events=events,
                    sweep_speeds=sweep, rank_changes=tuple(changes),
                    figures=tuple(figures), provenance=prov, growth=growth)


def provenance(model: Model, method: str, rtol: float, atol: float, replay: str | None = None, *,
               fell_back: bool = False, unstable: Mapping[float, float] | None = None,
               steer: StepSteer = STEER) -> Provenance:
    """Header of the study's files: version, model source, kernel variant, method and input; ``fell_back``:
    ``method`` replaces the study's cvodes, which is not built here; ``unstable``: growth rate [1/s] by
    speed where the integrated system is unstable."""
    variant = f", kernel variant {model.variant}" if model.variant else ""
    tolerances = "" if method == "exact" else f", rtol {rtol:g}, atol {atol:g}"
    facts = [f"model {model.name} (source sha256 {model.meta['source_sha256'][:16]}, "
             f"codegen {model.meta['generator_version']}){variant}",
             f"method {method}{FALLBACK_NOTE if fell_back else ''}{tolerances}; {steer.describe()}",
             "units: " + ", ".join(f"{q.name} [{q.unit}]" for q in (*model.states, *model.parameters))
             + "; sensitivity d<state>_d<parameter> in [state unit]/[parameter unit]; speed_kmh in km/h, t in s"]
    warnings = []
    if replay:
        # not a warning about one speed: the whole output is not the corrected analysis, so it comes first
        facts.insert(0, f"WARNING: computed with the study's printed Eq. ({replay}) substituted "
                        "for the derived one; see the errata table in report.md")
    if unstable:
        warnings.append("UNSTABLE: the integrated sensitivity system has an eigenvalue with positive real part at "
                        + ", ".join(f"{v:g} km/h (+{g:.3g} 1/s)" for v, g in unstable.items())
                        + "; its sensitivities grow without bound, so their rankings and events mean nothing")
    return Provenance(f"fwsens {fwsens.__version__} study reproduction, {label_of(replay)}", tuple(facts),
                      tuple(warnings))


def figure_specs(results: Mapping[float, Result], *, events: pd.DataFrame | None = None,
                 notes: Mapping[int, Sequence[str]] | None = None, reference: Mapping[float, Result] | None = None,
                 flag: str | None = None) -> list[FigureSpec]:
    """The study's Figs. 2-19 (those of Figs. 16-19 whose speed was run), in order, with ``events`` marked,
    ``notes`` by figure number, a replay's ``reference`` (the derived run's results) and ``flag`` on every figure."""

    normalised = [(n, state, v) for n, (state, v) in NORMALISED_FIGURES.items() if v in results]
    # P44: I and Kf matter at 40 km/h through their transients in the first 0.5 s, too small on the main axis
    zooms = {16: Zoom(("I", "Kf"), "I and Kf in the first 0.5 s (P44)", (0.0, 0.5))} if 40.0 in results else {}
    return products.figure_specs(results, normalised=normalised, first=2, labels=products.STUDY_LABELS,
                                 speed_range=COLOR_RANGE_KMH, events=events, notes=notes, reference=reference,
                                 flag=flag, zooms=zooms)


def near_tie_notes(rankings: pd.DataFrame, changes: Sequence[RankChange]) -> dict[int, list[str]]:
    """For each of Figs. 16-19: adjacent design variables within :data:`fwsens.claims.NEAR_TIE` of each other under
    the settled (else end) criterion, with the speed where they swap, as a sentence for the figure."""

    out: dict[int, list[str]] = {}
    for n, (state, v) in NORMALISED_FIGURES.items():
        for crit in ("settled", "end"):
            sel = rankings[(rankings.speed_kmh == v) & (rankings.state == state) & (rankings.criterion == crit)]
            if len(sel):
                break
        order = list(zip(sel.sort_values("rank").parameter, sel.sort_values("rank").value))
        for a, b, d in near_ties(order):
            swap = swap_speed(changes, state, crit, a, b, v)
            out.setdefault(n, []).append(
                f"{a} and {b} {100 * d:.1f}% apart ({crit}; near-tie: within {100 * NEAR_TIE:g}%)"
                + (f", swap at {swap:.1f} km/h" if swap is not None else ""))
    return out


def _settled_sweep(model: Model, b: np.ndarray, speeds: np.ndarray, peaks: np.ndarray, angle: float
                   ) -> np.ndarray | None:
    """``0.01 b_j dz_i/db_j`` of the coupled steady state at every sweep speed (n_speed, n_z, n_b); None if some
    speed has none (unstable). ``peaks``: the largest magnitude of each sensitivity history (same shape)."""
    rows = []
    for v in speeds:
        ss = coupled_steady_state(model, b, float(v), angle)
        if ss is None:
            return None
        rows.append(ss[model.n_z:].reshape(model.n_z, model.n_b))
    sens = np.array(rows)  # (n_speed, n_z, n_b)
    # as the rankings of the runs (analysis.is_zero_final): 1e9 below its history's peak is rounding of a zero
    return 0.01 * np.where(np.abs(sens) <= analysis.ZERO_FINAL * peaks, 0.0, sens) * b


def _criterion_values(t: np.ndarray, norm: np.ndarray, settled: np.ndarray | None, i: int, crit: str
                      ) -> np.ndarray | None:
    """(n_speed, n_b) values of one criterion for state i from a sweep's normalised histories (``settled``: from
    :func:`_settled_sweep`); None for ``settled`` without steady states."""
    if crit == "settled":
        return None if settled is None else settled[:, i, :]
    x = norm[:, :, i, :]  # (n_speed, n_t, n_b)
    if crit == "end":
        return x[:, -1, :]
    if crit in ("peak", "rms"):  # as analysis.criterion_value, for every speed and design variable at once
        k = np.argmax(np.abs(x), axis=1)
        peak = np.take_along_axis(x, k[:, None, :], axis=1)[:, 0, :]
        if crit == "peak":
            return peak
        return np.sign(peak) * np.sqrt(np.trapezoid(x**2, t, axis=1) / (t[-1] - t[0]))
    raise ValueError(f"criterion = {crit!r}: accepted {', '.join(analysis.CRITERIA)}")


def rank_changes(model: Model, params: Mapping[str, float], lo_kmh: float, hi_kmh: float,
                 step: float = SWEEP_STEP_KMH, *, steer: StepSteer = STEER) -> tuple[np.ndarray, list[RankChange]]:
    """Speeds where two design variables swap places in a ranking, from a fine sweep (exact backend).

    For each state and criterion (:data:`fwsens.analysis.CRITERIA`; ``settled`` where every sweep
    speed has a steady state), every crossing of two normalised magnitudes between sweep speeds
    ``lo_kmh, lo_kmh + step, ... hi_kmh``, interpolated linearly. Returns the sweep speeds and the
    changes; both empty for a nonlinear model.
    """
    if not model.linear:
        return np.array([]), []
    speeds = np.arange(lo_kmh, hi_kmh + step / 2, step)
    b = np.array([params[n] for n in model.parameter_names])
    batch = simulate_batch(model, np.tile(b, (len(speeds), 1)), speeds, steer, T_END, n_out=N_OUT)
    norm = normalized(batch.sensitivities, b)  # (n_speed, n_t, n_z, n_b)
    t = batch.t
    changes: list[RankChange] = []
    names = model.parameter_names
    settled = _settled_sweep(model, b, speeds, np.abs(batch.sensitivities).max(axis=1), steer.front_wheel_rad)
    for i, state in enumerate(model.state_names):
        for crit in analysis.CRITERIA:
            vals = _criterion_values(t, norm, settled, i, crit)
            if vals is None:
                continue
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


@dataclass(frozen=True, eq=False)
class Study:
    """The whole study: the derived run, the as-printed replays and what compares them with the paper.

    Attributes
    ----------
    derived
        The run with the derived equations.
    replays
        One run per replayed printed equation (:func:`replays_that_differ` by default).
    dynamics
        Eigenvalues, damping, natural frequency and steady-state metrics per speed, with derivatives
        (:func:`fwsens.dynamics.summary`).
    sideslip_zero
        The speed at which the steady side slip changes sign, with its gradient.
    finite
        Rankings of finite +-1% perturbations at the speeds of Figs. 16-19 (:func:`fwsens.claims.finite_rankings`).
    comparison
        Published vs computed orders of Figs. 16-19 (:func:`fwsens.claims.ranking_comparison`).
    claims
        The verdict on each finding P1-P51 for the derived run and each replay (:func:`fwsens.claims.evaluate`).
    """

    derived: StudyRun
    replays: tuple[StudyRun, ...]
    dynamics: pd.DataFrame
    sideslip_zero: Metric
    finite: pd.DataFrame
    comparison: pd.DataFrame
    claims: pd.DataFrame

    @property
    def runs(self) -> tuple[StudyRun, ...]:
        return (self.derived, *self.replays)


def run(*, method: str = "auto", replays: Sequence[str] | None = None, progress: Progress | None = None,
        sweep_step_kmh: float | None = SWEEP_STEP_KMH, speeds: Sequence[float] = SPEEDS_KMH,
        on_run: Callable[[StudyRun], None] | None = None, params: ParamsLike = None,
        steer: StepSteer = STEER) -> Study:
    """The derived study, the replay of every printed equation in ``replays`` (default: each that differs from the
    derivation; ``()`` for none), and their comparison with the published findings. ``speeds``: the study's by
    default (findings about particular speeds need 40 and 80 km/h among them). ``on_run``: called with each run
    (the derived one first) as soon as it is finished, before the comparison (e.g. to start drawing its figures:
    :class:`fwsens.report.StudyWriter`). ``params`` and ``steer``: another vehicle (a mapping overrides the study
    car's values) or step steer; every finding is then evaluated for it, or says why it is not tested.

    Examples
    --------
    >>> from fwsens import study
    >>> s = study.run(replays=["A.5"], sweep_step_kmh=None)
    >>> s.replays[0].label, s.replays[0].method
    ('AS PRINTED replay of Eq. (A.5)', 'exact')
    >>> sorted(set(s.claims.verdict))
    ['not reproduced', 'not tested', 'partly', 'reproduced']
    """

    equations = replays_that_differ() if replays is None else tuple(dict.fromkeys(replays))
    for eq in equations:
        replay_variant(eq)  # every ID checked before any work
    def finished(r: StudyRun) -> StudyRun:
        if on_run is not None:
            on_run(r)
        return r

    derived = finished(run_study(method=method, progress=progress, sweep_step_kmh=sweep_step_kmh, speeds=speeds,
                                 params=params, steer=steer))
    reps = tuple(finished(run_study(method=method, as_printed=eq, progress=progress, sweep_step_kmh=sweep_step_kmh,
                                    reference=derived, speeds=speeds, params=params, steer=steer))
                 for eq in equations)
    params = next(iter(derived.results.values())).params
    base = derived.model
    fig_speeds = sorted({v for _, v in NORMALISED_FIGURES.values() if v in derived.results})
    finite = claims.finite_rankings(base, params, fig_speeds, steer, T_END, N_OUT)
    runs = (derived, *reps)
    dyn = dynamics.summary(base, params, derived.speeds) if base.linear else pd.DataFrame()
    return Study(derived, reps,
                 dynamics=dyn,
                 sideslip_zero=dynamics.sideslip_zero_speed(base, params),
                 finite=finite,
                 comparison=claims.ranking_comparison(runs, finite),
                 claims=pd.concat([claims.evaluate(r, finite, dyn) for r in runs], ignore_index=True))


def replay_deviation(run: StudyRun, replay: StudyRun) -> float:
    """Largest difference of the replay's sensitivities from the derived ones, relative to the derived maximum."""
    return max(float(np.abs(replay.results[v].sensitivities - run.results[v].sensitivities).max()
                     / max(np.abs(run.results[v].sensitivities).max(), 1e-300)) for v in run.speeds)
