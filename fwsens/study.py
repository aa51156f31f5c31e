"""Reproduce the reference study: runs, figures 2-19, CSV tables, events and the report.

``run_study`` computes; ``write_study`` writes a complete output directory (or
nothing). Every number in the tables and the report comes from the solver
output held in :class:`StudyRun`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fwsens import analysis, plots
from fwsens.maneuvers import StepSteer
from fwsens.models import Model, load_model, load_study_data
from fwsens.simulation import Result, simulate, simulate_batch
from fwsens.units import kmh_to_ms

MODEL = "bicycle_fws"
SPEEDS_KMH = (20.0, 40.0, 60.0, 80.0, 100.0, 120.0)
STEER = StepSteer(steering_wheel_deg=60.0, ratio=15.0)
T_END, N_OUT = 3.0, 301
#: Figs. 16-19: normalised sensitivities of (state) at (speed).
NORMALISED_FIGURES = {16: ("beta", 40.0), 17: ("r", 40.0), 18: ("beta", 80.0), 19: ("r", 80.0)}
FORMATS = ("png", "svg", "pdf")
SWEEP_STEP_KMH = 0.5

Progress = Callable[[str], None]


@dataclass(frozen=True)
class StudyRun:
    model: Model
    method: str
    rtol: float
    atol: float
    results: dict[float, Result]
    replay: str | None = None  # printed equation ID substituted, or None
    reference_error: dict[float, float] = field(default_factory=dict)  # max normalised error vs exact
    steady: dict[float, np.ndarray] = field(default_factory=dict)  # coupled steady state per speed

    @property
    def speeds(self) -> tuple[float, ...]:
        return tuple(self.results)

    @property
    def t(self) -> np.ndarray:
        return next(iter(self.results.values())).t

    @property
    def label(self) -> str:
        return f"AS PRINTED replay of Eq. ({self.replay})" if self.replay else "as derived"

    def final(self, speed: float, k: int) -> float:
        """Final value of coupled component k: the steady state if known, else the value at the end."""
        ss = self.steady.get(speed)
        return float(ss[k]) if ss is not None else float(self.results[speed].y[-1, k])


def replay_variant(equation: str, model_name: str = MODEL) -> str:
    """Kernel variant that replays printed equation ``equation`` ("" if it is printed correctly)."""
    replay = load_study_data(model_name)["replay_variants"]
    if equation not in replay:
        raise ValueError(f"--as-printed {equation!r}: accepted {', '.join(replay)}")
    return replay[equation]


def _steady_state(model: Model, params: dict[str, float], speed_kmh: float) -> np.ndarray | None:
    """Equilibrium of the linear coupled system under the held step input, if it is stable."""
    if not model.linear:
        return None
    V = kmh_to_ms(speed_kmh)
    zero = np.zeros(model.n_y)
    M = model.jac(0.0, zero, params, V, 0.0)
    if np.max(np.linalg.eigvals(M).real) >= 0:
        return None
    N = model.rhs(0.0, zero, params, V, 1.0)[:, None]
    return analysis.steady_state(M, N, [STEER.front_wheel_rad])


def run_study(
    *,
    method: str = "cvodes",
    as_printed: str | None = None,
    speeds: Sequence[float] = SPEEDS_KMH,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    progress: Progress | None = None,
) -> StudyRun:
    """Simulate the study vehicle at every speed (and check against the exact solution)."""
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
        ss = _steady_state(model, res.params, v)
        if ss is not None:
            steady[float(v)] = ss
        if progress:
            progress(f"{v:g} km/h")
    return StudyRun(model, method, rtol, atol, results, as_printed, errors, steady)


# ---- figures -----------------------------------------------------------------

def _per(unit: str) -> str:
    return f"({unit})" if (" " in unit or "/" in unit) else unit


def _sens_unit(model: Model, i: int, j: int) -> str:
    unit, _ = plots.edge_unit(model.states[i].unit)
    return f"{_per(unit)}/{_per(model.parameters[j].unit)}"


def figure_specs(run: StudyRun) -> list[plots.FigureSpec]:
    """The study's Figs. 2-19 as FigureSpecs, in order."""
    model, t = run.model, run.t
    specs = []
    speed_label = "speed"
    for n, i in ((2, 0), (3, 1)):
        q = model.states[i]
        unit, k = plots.edge_unit(q.unit)
        curves = {f"{v:g} km/h": (r.states[:, i] * k, plots.speed_color(v)) for v, r in run.results.items()}
        specs.append(plots.FigureSpec(n, q.name, f"{q.description} ({q.name})", f"{q.name} [{unit}]", t,
                                      curves, speed_label, f"{q.name} [{unit}]"))
    for j, p in enumerate(model.parameters):
        for i, q in enumerate(model.states):
            n = 4 + 2 * j + i
            _, k = plots.edge_unit(q.unit)
            curves = {f"{v:g} km/h": (r.sensitivities[:, i, j] * k, plots.speed_color(v))
                      for v, r in run.results.items()}
            specs.append(plots.FigureSpec(
                n, f"d{q.name}_d{p.name}", f"sensitivity d{q.name}/d{p.name} ({p.description})",
                f"d{q.name}/d{p.name} [{_sens_unit(model, i, j)}]", t, curves, speed_label, f"d{q.name}/d{p.name}"))
    for n, (state, speed) in NORMALISED_FIGURES.items():
        if speed not in run.results:
            continue
        i = model.state_names.index(state)
        q = model.states[i]
        unit, k = plots.edge_unit(q.unit)
        norm = run.results[speed].normalized(0.01)
        curves = {p.name: (norm[:, i, j] * k, plots.parameter_color(j)) for j, p in enumerate(model.parameters)}
        specs.append(plots.FigureSpec(
            n, f"normalized_{state}_{speed:g}kmh", f"0.01 b_j d{state}/db_j at {speed:g} km/h",
            f"change of {state} per +1% of b_j [{unit}]", t, curves, "design variable b_j",
            f"0.01 b dz/db, {state}, {speed:g} km/h"))
    return specs


# ---- tables ------------------------------------------------------------------

def timeseries_rows(run: StudyRun) -> tuple[list[str], list[list[float]]]:
    header = ["speed_kmh", "t", *run.model.coupled_names]
    rows = []
    for v, r in run.results.items():
        for k in range(len(r.t)):
            rows.append([v, float(r.t[k]), *map(float, r.y[k])])
    return header, rows


def ranking_table(run: StudyRun) -> list[dict[str, Any]]:
    """Rows of rankings.csv: every speed, state and criterion; rank 1 dominant; signed values."""
    model, rows = run.model, []
    for v, r in run.results.items():
        norm = r.normalized(0.01)
        for i, state in enumerate(model.state_names):
            for crit in analysis.CRITERIA:
                for item in analysis.rank(r.t, norm[:, i, :], model.parameter_names, crit):
                    rows.append({"speed_kmh": v, "state": state, "criterion": crit, "rank": item.rank,
                                 "parameter": item.parameter, "value": item.value})
    return rows


def event_table(run: StudyRun) -> list[dict[str, Any]]:
    """Rows of events.csv: zero points, peaks, overshoots, 2% settling of every state and sensitivity."""
    rows = []
    for v, r in run.results.items():
        for k, name in enumerate(run.model.coupled_names):
            floor = analysis.noise_floor(r.y[:, k], run.rtol, run.atol) if run.method != "exact" \
                else analysis.noise_floor(r.y[:, k], 0.0, 0.0)
            for e in analysis.events(r.t, r.y[:, k], name, run.final(v, k), floor):
                rows.append({"speed_kmh": v, "quantity": e.quantity, "kind": e.kind, "t": e.t, "value": e.value})
    return rows


@dataclass(frozen=True)
class RankChange:
    state: str
    criterion: str
    speed_kmh: float  # interpolated speed where the two swap
    faster: str  # the design variable that overtakes (larger above the speed)
    slower: str
    ranks: tuple[int, int]  # the two ranks exchanged


def rank_changes(run: StudyRun, step: float = SWEEP_STEP_KMH) -> tuple[np.ndarray, list[RankChange]]:
    """Speeds where two design variables swap places in a ranking, from a fine sweep (exact backend).

    For each state and the ``final`` and ``peak`` criteria, every crossing of
    two normalised magnitudes between sweep speeds, interpolated linearly.
    """
    model = run.model
    if not model.linear:
        return np.array([]), []
    lo, hi = min(run.speeds), max(run.speeds)
    speeds = np.arange(lo, hi + step / 2, step)
    b = np.array([next(iter(run.results.values())).params[n] for n in model.parameter_names])
    batch = simulate_batch(model, np.tile(b, (len(speeds), 1)), speeds, STEER, T_END, n_out=N_OUT)
    norm = analysis.normalized(batch.sensitivities, b)  # (n_speed, n_t, n_z, n_b)
    t = batch.t
    changes = []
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
