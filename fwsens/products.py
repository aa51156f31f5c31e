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

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from fwsens import analysis

if TYPE_CHECKING:
    from fwsens.plots import FigureSpec
    from fwsens.simulation import Result

RANKING_COLUMNS = ("speed_kmh", "state", "criterion", "rank", "parameter", "value")
EVENT_COLUMNS = ("speed_kmh", "quantity", "kind", "t", "value")
METRIC_COLUMNS = ("speed_kmh", "metric", "value", "unit", "parameter", "derivative")

#: What the ``value`` column of a rankings table means (a note for file headers).
RANKINGS_NOTE = ("value: signed 0.01 * b_j * d state/d b_j; final = at the end of the run, "
                 "peak = largest magnitude, rms = root mean square with the sign of the peak")
#: What the kinds of an events table mean (a note for file headers).
EVENTS_NOTE = ("kinds: zero (sign change, t interpolated), peak (signed), overshoot (amount beyond "
               "the final value, at its largest), settling (2% band; value = final value used: "
               "the steady state of the linear system where it is stable; t = nan when the final "
               "value is zero within solver accuracy, so a relative band is undefined, or when the "
               "history has not settled by the end of the run)")


@dataclass(frozen=True)
class Provenance:
    """What produced a set of outputs; every file header, attribute and title repeats it.

    Attributes
    ----------
    title
        The first line: program, version and what was computed (figures show it).
    facts
        Further lines (model, method, input, units), most important first.
    warnings
        Problems found while computing; each is written as ``WARNING: ...`` after the facts.
    """

    title: str
    facts: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    def lines(self, *notes: str) -> list[str]:
        """The header lines: title, facts, warnings, then ``notes`` about one particular file."""
        return [self.title, *self.facts, *(f"WARNING: {w}" for w in self.warnings), *notes]

    def text(self) -> str:
        """:meth:`lines` joined by newlines (NetCDF and Parquet attributes)."""
        return "\n".join(self.lines())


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


def timeseries_table(results: Mapping[float, Result]) -> pd.DataFrame:
    """Wide table ``speed_kmh, t`` and one column per coupled component (states, then sensitivities)."""
    model = _first(results).model
    parts = []
    for v, r in results.items():
        cols = {"speed_kmh": np.full(len(r.t), v), "t": np.asarray(r.t, dtype=float)}
        cols |= {name: r.y[:, k] for k, name in enumerate(model.coupled_names)}
        parts.append(pd.DataFrame(cols))
    return pd.concat(parts, ignore_index=True)


def rankings(results: Mapping[float, Result], parameters: Sequence[str] | None = None,
             fraction: float = 0.01) -> pd.DataFrame:
    """Design variables ranked by their normalised sensitivity, per speed, state and criterion.

    Parameters
    ----------
    results
        Runs by speed [km/h], one model.
    parameters
        Design variables to rank (default: all, in model order).
    fraction
        Normalisation: ``fraction * b_j * d state/d b_j`` (the study's 1%).

    Returns
    -------
    pandas.DataFrame
        Columns :data:`RANKING_COLUMNS`; rank 1 is dominant, values signed
        (:func:`fwsens.analysis.rank`, criteria :data:`fwsens.analysis.CRITERIA`).
    """
    model = _first(results).model
    names = list(model.parameter_names if parameters is None else parameters)
    cols = [model.parameter_names.index(n) for n in names]
    rows = []
    for v, r in results.items():
        norm = r.normalized(fraction)[:, :, cols]
        for i, state in enumerate(model.state_names):
            for crit in analysis.CRITERIA:
                rows += [(v, state, crit, item.rank, item.parameter, item.value)
                         for item in analysis.rank(r.t, norm[:, i, :], names, crit)]
    return pd.DataFrame(rows, columns=list(RANKING_COLUMNS))


def final_values(result: Result, steady: np.ndarray | None) -> np.ndarray:
    """Final value of every coupled component: the steady state where known, else the last sample."""
    return np.asarray(result.y[-1] if steady is None else steady, dtype=float)


def events(results: Mapping[float, Result], steady: Mapping[float, np.ndarray] | None = None) -> pd.DataFrame:
    """Zero points, peaks, overshoots and 2% settling of every state and sensitivity.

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
        Columns :data:`EVENT_COLUMNS` (:func:`fwsens.analysis.events`). Sign changes below the
        accuracy of a history (:func:`fwsens.analysis.noise_floor` with the run's tolerances,
        rounding only for the exact backend) do not count.
    """
    steady = steady or {}
    rows = []
    for v, r in results.items():
        final = final_values(r, steady.get(v))
        rtol, atol = (0.0, 0.0) if r.method == "exact" else (r.rtol, r.atol)
        for k, name in enumerate(r.model.coupled_names):
            floor = analysis.noise_floor(r.y[:, k], rtol, atol)
            rows += [(v, e.quantity, e.kind, e.t, e.value)
                     for e in analysis.events(r.t, r.y[:, k], name, float(final[k]), floor)]
    return pd.DataFrame(rows, columns=list(EVENT_COLUMNS))


def metrics(results: Mapping[float, Result], *, step: bool, skip: Iterable[float] = ()
            ) -> tuple[pd.DataFrame, dict[float, list[str]]]:
    """Response metrics with their derivative per design variable, and why any were skipped.

    Steady-state metrics (:func:`fwsens.metrics.steady_state_metrics`) for linear models with
    design variables lf and lr; with ``step`` (a step steer from t = 0) also the transient
    metrics of the yaw rate (:func:`fwsens.metrics.transient_metrics`). Speeds in ``skip``
    (e.g. unstable ones) get none.

    Returns
    -------
    (pandas.DataFrame, dict)
        Columns :data:`METRIC_COLUMNS`, one row per speed, metric and design variable; and,
        by speed, a warning for each speed whose metrics could not be computed.
    """
    from fwsens import metrics as m

    skip = set(skip)
    rows, warnings = [], {}
    for v, r in results.items():
        model = r.model
        if v in skip or not (model.linear and {"lf", "lr"} <= set(model.parameter_names)):
            continue
        found: dict[str, m.Metric] = {}
        try:
            found |= m.steady_state_metrics(model, r.params, r.speed_kmh)
            if step:
                found |= m.transient_metrics(r)
        except ValueError as exc:
            warnings[v] = [f"metrics at {r.speed_kmh:g} km/h skipped: {exc}"]
        rows += [(r.speed_kmh, name, float(x.value), x.unit, p, float(x.gradient[j]))
                 for name, x in found.items() for j, p in enumerate(model.parameter_names)]
    return pd.DataFrame(rows, columns=list(METRIC_COLUMNS)), warnings


# ---- figure specifications -----------------------------------------------------------------------------
@dataclass(frozen=True)
class FigureLabels:
    """Label templates of the figures that differ between outputs (``str.format`` fields in braces).

    Fields: ``state``, ``unit`` (display unit of the state), ``unit_p`` (the same, parenthesised
    if compound), ``parameter``, ``parameter_unit``, ``parameter_unit_p``, ``description`` (of
    the parameter), ``speed`` (the speed in km/h as :func:`speed_labels` writes it).
    """

    state_short: str
    sensitivity_title: str
    sensitivity_ylabel: str
    normalised_legend: str
    normalised_short: str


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
)


def speed_labels(speeds: Iterable[float]) -> dict[float, str]:
    """Each speed [km/h] as figures and file names write it: ``%g``, or with as many digits as tell them apart.

    Examples
    --------
    >>> from fwsens.products import speed_labels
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


def _compound(unit: str) -> str:
    return f"({unit})" if (" " in unit or "/" in unit) else unit


def figure_specs(results: Mapping[float, Result], *, parameters: Sequence[str] | None = None,
                 normalised: Iterable[tuple[int, str, float]] | None = None, first: int = 1,
                 labels: FigureLabels = RUN_LABELS, speed_range: tuple[float, float] | None = None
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

    Returns
    -------
    list of FigureSpec
        Curves in display units (deg, deg/s; :func:`fwsens.plots.edge_unit`).
    """
    from fwsens import plots  # matplotlib: only where figures are wanted

    r0 = _first(results)
    model, t = r0.model, r0.t
    names = list(model.parameter_names if parameters is None else parameters)
    lo, hi = speed_range or (min(results), max(results))
    label = speed_labels(results)
    specs: list[FigureSpec] = []

    def number() -> int:
        return first + len(specs)

    for i, q in enumerate(model.states):
        unit, k = plots.edge_unit(q.unit)
        curves: dict[str, tuple[np.ndarray, object]] = {
            f"{label[v]} km/h": (r.states[:, i] * k, plots.speed_color(v, lo, hi)) for v, r in results.items()}
        specs.append(plots.FigureSpec(number(), q.name, f"{q.description} ({q.name})", f"{q.name} [{unit}]", t,
                                      curves, "speed", labels.state_short.format(state=q.name, unit=unit)))
    for name in names:
        j = model.parameter_names.index(name)
        p = model.parameters[j]
        for i, q in enumerate(model.states):
            unit, k = plots.edge_unit(q.unit)
            fields = {"state": q.name, "unit": unit, "unit_p": _compound(unit), "parameter": name,
                      "parameter_unit": p.unit, "parameter_unit_p": _compound(p.unit), "description": p.description}
            curves = {f"{label[v]} km/h": (r.sensitivities[:, i, j] * k, plots.speed_color(v, lo, hi))
                      for v, r in results.items()}
            specs.append(plots.FigureSpec(number(), f"d{q.name}_d{name}", labels.sensitivity_title.format(**fields),
                                          labels.sensitivity_ylabel.format(**fields), t, curves, "speed",
                                          f"d{q.name}/d{name}"))
    if normalised is None:
        normalised = [(first + len(specs) + n, s, v)
                      for n, (v, s) in enumerate((v, s) for v in results for s in model.state_names)]
    for n, state, speed in normalised:
        i = model.state_names.index(state)
        unit, k = plots.edge_unit(model.states[i].unit)
        norm = results[speed].normalized(0.01)
        index = {p: model.parameter_names.index(p) for p in names}
        curves = {p: (norm[:, i, j] * k, plots.parameter_color(j)) for p, j in index.items()}
        speed_text = label[float(speed)]
        specs.append(plots.FigureSpec(n, f"normalized_{state}_{speed_text}kmh",
                                      f"0.01 b_j d{state}/db_j at {speed_text} km/h",
                                      f"change of {state} per +1% of b_j [{unit}]", t, curves,
                                      labels.normalised_legend,
                                      labels.normalised_short.format(state=state, speed=speed_text)))
    return specs
