"""Products of a set of runs, computed once as tidy data that every output reads.

``fwsens run`` and ``fwsens study`` compute their runs, then these functions
turn the :class:`~fwsens.simulation.Result` objects into tidy
:class:`pandas.DataFrame` tables (time histories, rankings, events, metrics),
figure specifications and a :class:`Provenance`. Writers
(:mod:`fwsens.outputs`, :mod:`fwsens.report`) and figures (:mod:`fwsens.plots`)
only format what they are given; nothing here writes a file.

Examples
--------
>>> import fwsens
>>> from fwsens import products
>>> from fwsens.maneuvers import StepSteer
>>> runs = {v: fwsens.simulate("bicycle_fws", speed_kmh=v, steer=StepSteer(), method="exact") for v in (40.0, 80.0)}
>>> rk = products.rankings(runs)
>>> list(rk.columns)
['speed_kmh', 'state', 'criterion', 'rank', 'parameter', 'value']
>>> rk[(rk.speed_kmh == 80.0) & (rk.state == "r") & (rk.criterion == "peak")].parameter.tolist()
['lr', 'Kf', 'Kr', 'lf', 'I', 'm']
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from fwsens.analysis import histories as analysis
from fwsens.analysis import metrics as m
from fwsens.analysis import validity
from fwsens.analysis.dense import DenseSolution, dense_solution
from fwsens.analysis.standards import fmvss126, iso7401_frequency, tb_factor
from fwsens.app.products import figures as plots
from fwsens.model.inputs import SineWithDwell

if TYPE_CHECKING:
    from fwsens.app.products.figures import FigureSpec
    from fwsens.simulation.core import Result

RANKING_COLUMNS = ("speed_kmh", "state", "criterion", "rank", "parameter", "value")
EVENT_COLUMNS = ("speed_kmh", "quantity", "kind", "t", "value", "relative")
METRIC_COLUMNS = ("speed_kmh", "metric", "value", "unit", "parameter", "derivative")

#: What the ``value`` column of a rankings table means (a note for file headers).
RANKINGS_NOTE = ("value: signed 0.01 * b_j * d state/d b_j (SI units of the state); criteria: settled = the "
                 "steady state (linear, stable models), end = at the end of the run, peak = largest magnitude, "
                 "rms = root mean square over the run with the sign of the peak")
#: What the kinds of an events table mean (a note for file headers).
EVENTS_NOTE = ("t in s, value in SI units of the quantity; kinds: " + analysis.EVENT_DEFINITIONS
               + "; value of settling = the final value: the steady state where the linear system is stable, else "
               "the value at the end; t = nan when not settled by the end of the run")




def _first(results: Mapping[float, Result]) -> Result:
    if not results:
        raise ValueError("results: accepted at least one run")
    return next(iter(results.values()))


# ---- tidy tables ---------------------------------------------------------------------------------------
def _names(names: Sequence[str], codes: np.ndarray) -> pd.api.extensions.ExtensionArray:
    """``names[codes]`` as the string column pandas would make of it, built by one take (not one object per row)."""
    return pd.Series(list(names)).array.take(codes)


def _long(results: Mapping[float, Result], n_series: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, time and series index of a long table: per speed, ``n_series`` histories one after another."""
    speed = np.concatenate([np.full(len(r.t) * n_series, v, dtype=float) for v, r in results.items()])
    t = np.concatenate([np.tile(np.asarray(r.t, dtype=float), n_series) for r in results.values()])
    series = np.concatenate([np.repeat(np.arange(n_series), len(r.t)) for r in results.values()])
    return speed, t, series


def states_table(results: Mapping[float, Result]) -> pd.DataFrame:
    """Long table ``speed_kmh, t, state, value`` (SI), speed by speed, state by state."""
    model = _first(results).model
    speed, t, series = _long(results, model.n_z)
    return pd.DataFrame({
        "speed_kmh": speed,
        "t": t,
        "state": _names(model.state_names, series),
        "value": np.concatenate([r.states.T.ravel() for r in results.values()]),
    })


def sensitivities_table(results: Mapping[float, Result], fraction: float = 0.01) -> pd.DataFrame:
    """Long table ``speed_kmh, t, state, parameter, sensitivity, normalized`` (SI).

    ``normalized`` is ``fraction * b_j * d state/d b_j``: the change of the state per ``fraction``
    change of b_j.
    """
    model = _first(results).model
    n_b = model.n_b
    speed, t, series = _long(results, model.n_z * n_b)
    # (n_t, n_z, n_b) -> state-major, then parameter, then time
    return pd.DataFrame({
        "speed_kmh": speed,
        "t": t,
        "state": _names(model.state_names, series // n_b),
        "parameter": _names(model.parameter_names, series % n_b),
        "sensitivity": np.concatenate([r.sensitivities.transpose(1, 2, 0).ravel() for r in results.values()]),
        "normalized": np.concatenate([r.normalized(fraction).transpose(1, 2, 0).ravel() for r in results.values()]),
    })


def outputs_table(results: Mapping[float, Result], fraction: float = 0.01) -> pd.DataFrame:
    """Long table ``speed_kmh, t, output, unit, parameter, value, sensitivity, normalized`` (SI) of the model's
    outputs (slip angles, lateral acceleration; :mod:`fwsens.validity`): one row per speed, time, output and
    design variable, ``value`` repeated along the design variables; ``normalized`` is ``fraction * b_j * d
    output/d b_j``. Empty for a model without outputs."""

    model = _first(results).model
    columns = ["speed_kmh", "t", "output", "unit", "parameter", "value", "sensitivity", "normalized"]
    if not model.outputs:
        return pd.DataFrame(columns=columns)
    n_o, n_b = len(model.outputs), model.n_b
    parts = []
    for v, r in results.items():
        out = validity.outputs(r)
        b = np.array([r.params[n] for n in model.parameter_names])
        n_t = len(r.t)
        # output-major, then parameter, then time (as the sensitivities table)
        o_idx = np.repeat(np.arange(n_o), n_b * n_t)
        p_idx = np.tile(np.repeat(np.arange(n_b), n_t), n_o)
        sens = out.sensitivities.transpose(1, 2, 0).ravel()
        parts.append(pd.DataFrame({
            "speed_kmh": np.full(n_o * n_b * n_t, v, dtype=float),
            "t": np.tile(np.asarray(r.t, dtype=float), n_o * n_b),
            "output": _names(out.names, o_idx),
            "unit": _names(out.units, o_idx),
            "parameter": _names(model.parameter_names, p_idx),
            "value": np.repeat(out.values.T, n_b, axis=0).ravel(),
            "sensitivity": sens,
            "normalized": fraction * b[p_idx] * sens,
        }))
    return pd.concat(parts, ignore_index=True)


def timeseries_table(results: Mapping[float, Result]) -> pd.DataFrame:
    """Wide table ``speed_kmh, t`` and one column per coupled component (states, then sensitivities)."""
    model = _first(results).model
    parts = []
    for v, r in results.items():
        cols = {"speed_kmh": np.full(len(r.t), v), "t": np.asarray(r.t, dtype=float)}
        cols |= {name: r.coupled[:, k] for k, name in enumerate(model.coupled_names)}
        parts.append(pd.DataFrame(cols))
    return pd.concat(parts, ignore_index=True)


def _settled_normalized(result: Result, steady: np.ndarray | None, fraction: float) -> np.ndarray | None:
    """``fraction * b_j * d z_i/d b_j`` of the steady state (n_z, n_b), or None without one."""
    if steady is None:
        return None
    m = result.model
    b = np.array([result.params[n] for n in m.parameter_names])
    ss = np.asarray(steady[m.n_z:], dtype=float).reshape(m.n_z, m.n_b)
    # a settled value 1e9 times below its own history's peak is rounding of an exact zero (e.g. d/dI)
    peak = np.abs(result.sensitivities).max(axis=0)
    return fraction * np.where(np.abs(ss) <= analysis.ZERO_FINAL * peak, 0.0, ss) * b


def rankings(results: Mapping[float, Result], parameters: Sequence[str] | None = None,
             fraction: float = 0.01, steady: Mapping[float, np.ndarray] | None = None) -> pd.DataFrame:
    """Design variables ranked by their normalised sensitivity, per speed, state and criterion.

    Parameters
    ----------
    results
        Runs by speed [km/h], one model.
    parameters
        Design variables to rank (default: all, in model order).
    fraction
        Normalisation: ``fraction * b_j * d state/d b_j`` (the study's 1%).
    steady
        Steady state of the coupled system by speed (:func:`fwsens.equilibrium.coupled_steady_state`):
        where given, the ``settled`` criterion ranks it; speeds without one have no ``settled`` rows.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`RANKING_COLUMNS`; rank 1 is dominant, values signed
        (:func:`fwsens.analysis.rank`, criteria :data:`fwsens.analysis.CRITERIA`).
    """
    model = _first(results).model
    names = list(model.parameter_names if parameters is None else parameters)
    cols = [model.parameter_names.index(n) for n in names]
    steady = steady or {}
    rows = []
    for v, r in results.items():
        norm = r.normalized(fraction)[:, :, cols]
        settled = _settled_normalized(r, steady.get(v), fraction)
        for i, state in enumerate(model.state_names):
            for crit in analysis.CRITERIA:
                if crit == "settled" and settled is None:
                    continue
                s_i = None if settled is None else settled[i, cols]
                rows += [(v, state, crit, item.rank, item.parameter, item.value)
                         for item in analysis.rank(r.t, norm[:, i, :], names, crit, s_i)]
    return pd.DataFrame(rows, columns=list(RANKING_COLUMNS))


def final_values(result: Result, steady: np.ndarray | None) -> np.ndarray:
    """Final value of every coupled component: the steady state where known, else the last sample."""
    return np.asarray(result.coupled[-1] if steady is None else steady, dtype=float)


#: Accuracy of a history on the exact solution, relative to its own largest magnitude (rounding, with margin).
EXACT_ACCURACY = 1e-10


def _component(solution: Any, k: int, order: int) -> Callable[[float], float]:
    """Component ``k`` of a continuous solution (order 0) or of its derivative (1): a
    :class:`fwsens.dense.DenseSolution` (``solution(t) -> (y, y')``) or a scipy spline (``spline(t, nu)``)."""

    if isinstance(solution, DenseSolution):
        return lambda u: float(solution(u)[order][k])
    return lambda u: float(solution(u, order)[k])


def events(results: Mapping[float, Result], steady: Mapping[float, np.ndarray] | None = None) -> pd.DataFrame:
    """Zero points, peaks, humps, overshoots and 2% settling of every state and sensitivity.

    Parameters
    ----------
    results
        Runs by speed [km/h], one model.
    steady
        Steady state of the coupled system by speed (overshoot and settling are measured
        against it); where missing, the last sample is the final value.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`EVENT_COLUMNS` (:func:`fwsens.analysis.histories`). Where the run has a
        closed-form solution (:func:`fwsens.dense.dense_solution`: a linear model under a step
        from rest) the events are those of that exact solution, at the run's sample times for
        the brackets and by root finding for the times, with an accuracy of
        :data:`EXACT_ACCURACY` of each history's own scale; otherwise of the run's samples with
        its tolerances (:func:`fwsens.analysis.noise_floor`) and a Hermite interpolant.
    """

    steady = steady or {}
    rows = []
    for v, r in results.items():
        final = final_values(r, steady.get(v))
        sol = dense_solution(r)
        y = sol.samples(r.t) if sol.exact else r.coupled
        spline = sol.interpolant(r.t)
        for k, name in enumerate(r.model.coupled_names):
            x = y[:, k]
            if sol.exact:
                accuracy = EXACT_ACCURACY * float(np.abs(x).max())
            else:
                accuracy = analysis.noise_floor(x, r.rtol, r.atol)

            value, slope = _component(sol, k, 0), _component(sol, k, 1)
            guess = (_component(spline, k, 0), _component(spline, k, 1))
            exact = (value, slope) if sol.exact else guess
            rows += [(v, e.quantity, e.kind, e.t, e.value, e.relative)
                     for e in analysis.events(r.t, x, name, float(final[k]), accuracy=accuracy,
                                              dense=exact[0], slope=exact[1], guesses=guess if sol.exact else None)]
    return pd.DataFrame(rows, columns=list(EVENT_COLUMNS))


def metrics(results: Mapping[float, Result], *, step: bool, skip: Iterable[float] = (),
            ratings: Mapping[float, Any] | None = None) -> tuple[pd.DataFrame, dict[float, list[str]]]:
    """Response metrics with their derivative per design variable, and why any were skipped.

    Steady-state metrics (:func:`fwsens.metrics.steady_state_metrics`) and ISO 7401's
    frequency-response measures of the yaw rate (``iso7401_*``, :mod:`fwsens.standards`) for
    linear models with design variables lf and lr; with ``step`` (a step steer from t = 0) also
    the transient metrics of the yaw rate (:func:`fwsens.metrics.transient_metrics`) and the TB
    factor; for a sine with dwell the FMVSS 126 measures (``fmvss126_*``). Speeds in ``skip``
    (e.g. unstable ones) get none but FMVSS 126's; ``ratings`` (by speed, :func:`fmvss126_of`) are used
    when given instead of rating each run again.

    Returns
    -------
    (pandas.DataFrame, dict)
        Columns :data:`METRIC_COLUMNS`, one row per speed, metric and design variable; and,
        by speed, a warning for each speed whose metrics could not be computed.
    """

    skip = set(skip)
    rows, warnings = [], {}
    for v, r in results.items():
        model = r.model
        found: dict[str, m.Metric] = {}
        if v not in skip and model.linear and {"lf", "lr"} <= set(model.parameter_names):
            try:
                found |= m.steady_state_metrics(model, r.params, r.speed_kmh)
                ratio = getattr(r.steer, "ratio", None)  # ISO 7401's gains are per steering-wheel angle
                found |= {f"iso7401_{k}": x for k, x in iso7401_frequency(model, r.params, r.speed_kmh,
                                                                          ratio=ratio).items()}
                if step:
                    found |= m.transient_metrics(r)
                    found["iso7401_tb_factor"] = tb_factor(r)
            except ValueError as exc:
                warnings[v] = [f"metrics at {r.speed_kmh:g} km/h skipped: {exc}"]
        rated = ratings[v] if ratings is not None else fmvss126_of(r)
        if isinstance(rated, str):
            warnings.setdefault(v, []).append(f"FMVSS 126 measures at {r.speed_kmh:g} km/h skipped: {rated}")
        elif rated is not None:
            found |= {f"fmvss126_{k}": x for k, x in rated.metrics.items()}
        rows += [(r.speed_kmh, name, float(x.value), x.unit, p, float(x.gradient[j]))
                 for name, x in found.items() for j, p in enumerate(model.parameter_names)]
    return pd.DataFrame(rows, columns=list(METRIC_COLUMNS)), warnings


def fmvss126_of(result: Result) -> Any:
    """The FMVSS 126 rating (:func:`fwsens.standards.fmvss126`) of a sine-with-dwell run, None for another
    manoeuvre, or why it cannot be rated (a string: a run too short, a model without a_y)."""

    if not isinstance(result.steer, SineWithDwell):
        return None
    try:
        return fmvss126(result)
    except ValueError as exc:
        return str(exc)


# ---- figure specifications -----------------------------------------------------------------------------
@dataclass(frozen=True)
class FigureLabels:
    """Label templates of the figures that differ between outputs (``str.format`` fields in braces).

    Fields: ``state``, ``unit`` (display unit of the state), ``unit_p`` (the same, parenthesised
    if compound), ``parameter``, ``parameter_unit``, ``parameter_unit_p``, ``description`` (of
    the parameter), ``speed`` (the speed in km/h as :func:`speed_labels` writes it). The ``math_``
    templates are what the figures show (matplotlib mathtext); they have the fields ``state_tex``
    and ``parameter_tex`` (the model's LaTeX, without dollars), ``unit_tex``, ``unit_p_tex``,
    ``parameter_unit_tex``, ``parameter_unit_p_tex`` (units for mathtext labels) and ``description``.
    A figure whose mathtext label matplotlib cannot draw shows the plain one.
    """

    state_short: str
    sensitivity_title: str
    sensitivity_ylabel: str
    normalised_legend: str
    normalised_short: str
    math_sensitivity_title: str = r"sensitivity $\partial {state_tex}/\partial {parameter_tex}$"
    math_sensitivity_ylabel: str = (r"$\partial {state_tex}/\partial {parameter_tex}$ "
                                    "[{unit_tex} / ({parameter_unit_tex})]")
    math_normalised_legend: str = "design variable"


#: The labels of ``fwsens run`` figures.
RUN_LABELS = FigureLabels(
    state_short="{state}",
    sensitivity_title="sensitivity d{state}/d{parameter}",
    sensitivity_ylabel="d{state}/d{parameter} [{unit} / ({parameter_unit})]",
    normalised_legend="design variable",
    normalised_short="norm. {state}, {speed} km/h",
)
#: The labels of the study's Figs. 2-19.
STUDY_LABELS = FigureLabels(
    state_short="{state} [{unit}]",
    sensitivity_title="sensitivity d{state}/d{parameter} ({description})",
    sensitivity_ylabel="d{state}/d{parameter} [{unit_p}/{parameter_unit_p}]",
    normalised_legend="design variable b_j",
    normalised_short="0.01 b dz/db, {state}, {speed} km/h",
    math_sensitivity_title=r"sensitivity $\partial {state_tex}/\partial {parameter_tex}$ ({description})",
    math_sensitivity_ylabel=r"$\partial {state_tex}/\partial {parameter_tex}$ [{unit_p_tex}/{parameter_unit_p_tex}]",
    math_normalised_legend="design variable $b_j$",
)


def speed_labels(speeds: Iterable[float]) -> dict[float, str]:
    """Each speed [km/h] as figures and file names write it: ``%g``, or with as many digits as tell them apart.

    Examples
    --------
    >>> from fwsens.app.products.tables import speed_labels
    >>> speed_labels([40.0, 80.0])
    {40.0: '40', 80.0: '80'}
    >>> speed_labels([40.0, 40.0000001])
    {40.0: '40', 40.0000001: '40.0000001'}
    """
    values = list(dict.fromkeys(float(v) for v in speeds))
    for digits in range(6, 18):  # 6: %g; 17 digits tell any two doubles apart
        labels = {v: f"{v:.{digits}g}" for v in values}
        if len(set(labels.values())) == len(values):
            return labels
    return {v: repr(v) for v in values}


if TYPE_CHECKING:
    from fwsens.app.products.figures import Zoom


def _compound(unit: str) -> str:
    return f"({unit})" if (" " in unit or "/" in unit) else unit


def _math(text: str, fallback: str) -> plots.Label:
    """``text`` (mathtext), drawn if matplotlib can draw it, else the plain ``fallback``, shown literally (decided
    where the figure is drawn: :class:`fwsens.app.products.figures.Label`)."""

    return plots.Label(text, fallback)


def _symbol(latex: str) -> str:
    """A quantity's LaTeX for a mathtext label, or ``""`` when it cannot be one (the label falls back). One that
    mathtext cannot parse makes the label it is in fall back where it is drawn."""

    return latex if latex.strip() and "$" not in latex else ""


def _marks(events: pd.DataFrame | None) -> dict[tuple[float, str], list[tuple[float, str]]]:
    """(time, kind) of the marked events by (speed, quantity); unknown kinds and t = nan left out."""

    found: dict[tuple[float, str], list[tuple[float, str]]] = {}
    if events is None or events.empty:
        return found
    for v, quantity, kind, t in zip(events.speed_kmh.tolist(), events.quantity.tolist(), events.kind.tolist(),
                                    events.t.tolist()):
        if kind in plots.MARK_KINDS and t is not None and np.isfinite(t):
            found.setdefault((float(v), str(quantity)), []).append((float(t), str(kind)))
    return found


def _on_grid(t: np.ndarray, result: Result, values: np.ndarray) -> np.ndarray:
    """``values`` (on ``result.t``) on the time grid ``t``."""
    rt = np.asarray(result.t, dtype=float)
    return values if rt.shape == t.shape and np.array_equal(rt, t) else np.interp(t, rt, values)


def figure_specs(results: Mapping[float, Result], *, parameters: Sequence[str] | None = None,
                 normalised: Iterable[tuple[int, str, float]] | None = None, first: int = 1,
                 labels: FigureLabels = RUN_LABELS, speed_range: tuple[float, float] | None = None,
                 events: pd.DataFrame | None = None, notes: Mapping[int, Sequence[str]] | None = None,
                 reference: Mapping[float, Result] | None = None, flag: str | None = None,
                 zoom_fraction: float | None = 0.1, zooms: Mapping[int, Zoom | None] | None = None
                 ) -> list[FigureSpec]:
    """Figures of a set of runs: states, then sensitivities, then normalised sensitivities.

    Parameters
    ----------
    results
        Runs by speed [km/h], one model and time grid; one curve per speed.
    parameters
        Design variables with a sensitivity figure per state (and curves in the normalised
        figures); default all.
    normalised
        ``(figure number, state, speed)`` of each normalised figure (``0.01 b_j dz/db_j`` of
        every design variable at one speed); default every state at every speed, numbered on.
    first
        Number of the first figure; states and sensitivities are numbered on from it.
    labels
        Label templates (:data:`RUN_LABELS` or :data:`STUDY_LABELS`).
    speed_range
        Speeds [km/h] at the ends of the colour scale; default the lowest and highest run.
    events
        Events to mark on the curves of the state and sensitivity figures: a table with at least
        the columns ``speed_kmh, quantity, kind, t`` (quantity a coupled component name such as
        ``dbeta_dKf``; kinds :data:`fwsens.plots.MARK_KINDS`, others and t = nan left out), e.g.
        :func:`events`.
    notes
        Lines of text drawn in the figure, by figure number.
    reference
        Runs by speed of another computation (e.g. the derived run under a replay): their curves
        are drawn thin and dashed under the same speeds' (and design variables') curves.
    flag
        A red banner over every figure (e.g. why the whole set is suspect).
    zoom_fraction
        A second panel shows the curves whose largest magnitude is below this fraction of the
        largest curve's at their own scale (:func:`fwsens.plots.auto_zoom`); None: none.
    zooms
        A second panel by figure number, in place of the computed one (None: no second panel).

    Returns
    -------
    list of FigureSpec
        Curves in display units (deg, deg/s; :func:`fwsens.plots.edge_unit`).
    """
    from dataclasses import replace


    r0 = _first(results)
    model, t = r0.model, r0.t
    names = list(model.parameter_names if parameters is None else parameters)
    lo, hi = speed_range or (min(results), max(results))
    label = speed_labels(results)
    key = {v: f"{label[v]} km/h" for v in results}
    marked = _marks(events)
    refs = {float(v): r for v, r in (reference or {}).items() if float(v) in key}
    notes, zooms = notes or {}, zooms or {}
    specs: list[FigureSpec] = []

    def number() -> int:
        return first + len(specs)

    def add(spec: FigureSpec, quantity: str | None, ref: dict[str, np.ndarray]) -> None:
        """``spec`` with what is not its curves: marks of ``quantity``, reference curves, notes, panel, flag."""
        n = spec.number
        marks = () if quantity is None else tuple(
            plots.Mark(key[v], tm, kind) for v in results for tm, kind in marked.get((v, quantity), []))
        if n in zooms:
            zoom = zooms[n]
        else:
            zoom = None if zoom_fraction is None else plots.auto_zoom(spec.curves, zoom_fraction)
        specs.append(replace(spec, marks=marks, reference=ref, notes=tuple(notes.get(n, ())), zoom=zoom, flag=flag))

    for i, q in enumerate(model.states):
        unit, k = plots.edge_unit(q.unit)
        z, desc = _symbol(q.latex), plots.plain(q.description)
        curves: dict[str, tuple[np.ndarray, object]] = {
            key[v]: (r.states[:, i] * k, plots.speed_color(v, lo, hi)) for v, r in results.items()}
        title, ylabel = f"{q.description} ({q.name})", f"{q.name} [{unit}]"
        math = plots.Mathtext(_math(f"{desc} (${z}$)" if z else "", title),
                              _math(f"${z}$ [{plots.unit_text(unit)}]" if z else "", ylabel), "speed")
        add(plots.FigureSpec(number(), q.name, title, ylabel, t, curves, "speed",
                             labels.state_short.format(state=q.name, unit=unit), math=math),
            q.name, {key[v]: _on_grid(t, r, r.states[:, i] * k) for v, r in refs.items()})
    for name in names:
        j = model.parameter_names.index(name)
        p = model.parameters[j]
        for i, q in enumerate(model.states):
            unit, k = plots.edge_unit(q.unit)
            fields = {"state": q.name, "unit": unit, "unit_p": _compound(unit), "parameter": name,
                      "parameter_unit": p.unit, "parameter_unit_p": _compound(p.unit), "description": p.description}
            z, b = _symbol(q.latex), _symbol(p.latex)
            tex = {"state_tex": z, "parameter_tex": b, "unit_tex": plots.unit_text(unit),
                   "unit_p_tex": plots.unit_text(_compound(unit)), "parameter_unit_tex": plots.unit_text(p.unit),
                   "parameter_unit_p_tex": plots.unit_text(_compound(p.unit)),
                   "description": plots.plain(p.description)}
            curves = {key[v]: (r.sensitivities[:, i, j] * k, plots.speed_color(v, lo, hi))
                      for v, r in results.items()}
            title, ylabel = labels.sensitivity_title.format(**fields), labels.sensitivity_ylabel.format(**fields)
            math = plots.Mathtext(_math(labels.math_sensitivity_title.format(**tex) if z and b else "", title),
                                  _math(labels.math_sensitivity_ylabel.format(**tex) if z and b else "", ylabel),
                                  "speed")
            add(plots.FigureSpec(number(), f"d{q.name}_d{name}", title, ylabel, t, curves, "speed",
                                 f"d{q.name}/d{name}", math=math),
                model.coupled_names[model.n_z + i * model.n_b + j],
                {key[v]: _on_grid(t, r, r.sensitivities[:, i, j] * k) for v, r in refs.items()})
    if normalised is None:
        normalised = [(first + len(specs) + n, s, v)
                      for n, (v, s) in enumerate((v, s) for v in results for s in model.state_names)]
    for n, state, speed in normalised:
        i = model.state_names.index(state)
        q = model.states[i]
        unit, k = plots.edge_unit(q.unit)
        index = {p: model.parameter_names.index(p) for p in names}
        norm = results[speed].normalized(0.01)
        curves = {p: (norm[:, i, j] * k, plots.parameter_color(j)) for p, j in index.items()}
        speed_text = label[float(speed)]
        z = _symbol(q.latex)
        title, ylabel = f"0.01 b_j d{state}/db_j at {speed_text} km/h", f"change of {state} per +1% of b_j [{unit}]"
        legend = {p: _math(f"${b}$" if (b := _symbol(model.parameters[j].latex)) else "", p) for p, j in index.items()}
        math = plots.Mathtext(
            _math(rf"$0.01\,b_j\,\partial {z}/\partial b_j$ at {speed_text} km/h" if z else "", title),
            _math(f"change of ${z}$ per +1% of $b_j$ [{plots.unit_text(unit)}]" if z else "", ylabel),
            _math(labels.math_normalised_legend, labels.normalised_legend), legend)
        ref = refs.get(float(speed))
        ref_norm = ref.normalized(0.01) if ref is not None else None
        add(plots.FigureSpec(n, f"normalized_{state}_{speed_text}kmh", title, ylabel, t, curves,
                             labels.normalised_legend, labels.normalised_short.format(state=state, speed=speed_text),
                             math=math),
            None, {} if ref is None or ref_norm is None else
            {p: _on_grid(t, ref, ref_norm[:, i, j] * k) for p, j in index.items()})
    return specs
