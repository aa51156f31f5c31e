"""Format a finished study: CSV tables, figures, report.md and a self-contained report.html.

Everything here reads a :class:`fwsens.study.Study` (the derived run, the
as-printed replays and their comparison with the paper), computed once by
:func:`fwsens.study.run`; nothing is simulated, ranked or judged here. Every
sentence with a number is built from those products; nothing about the
results is typed in.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from fwsens.analysis import histories as analysis
from fwsens.analysis import validity
from fwsens.app.io.htmlreport import prepare, render
from fwsens.app.io.outputs import markdown_table, write_table
from fwsens.app.products import figures as plots
from fwsens.app.products.tables import EVENTS_NOTE, RANKINGS_NOTE
from fwsens.app.study import claims
from fwsens.app.study.study import NORMALISED_FIGURES, Study, StudyRun, replay_deviation
from fwsens.model.core import load_study_data
from fwsens.units import KMH

if TYPE_CHECKING:
    from fwsens.analysis.metrics import Metric
    from fwsens.app.io.htmlreport import Page

Progress = Callable[[str], None]

CLAIMS_NOTE = ("verdict of each numbered finding of the study (fwsens/data/study_findings.toml), computed by the "
               "predicate of that ID in fwsens/claims.py; value: the numbers it rests on (SI unless a unit is given)")
COMPARISON_NOTE = ("published vs computed order of Figs. 16-19; reading: derivative = 0.01 b_j dz/db_j (DDM), "
                   "finite +-1% = z(b_j (1 +- 0.01)) - z(b) of the state equations; near_ties: adjacent design "
                   "variables within 5% of each other")
DYNAMICS_NOTE = ("per speed: eigenvalues of A, natural frequency sqrt(det A), damping ratio -tr A/(2 sqrt(det A)), "
                 "steady-state metrics; d_<b>: derivative per SI unit of design variable b")


def folder_of(run: StudyRun) -> str:
    """The sub-folder of a replay's outputs (``as-printed-A5``); "" for the derived run."""
    return f"as-printed-{run.replay.replace('.', '')}" if run.replay else ""


# ---- files -----------------------------------------------------------------------------------------------
def write_tables(study: Study, run: StudyRun, out: Path) -> None:
    """``timeseries.csv``, ``rankings.csv``, ``events.csv`` and ``claims.csv`` of ``run`` (SI, provenance first);
    with the derived run also ``comparison.csv`` and ``dynamics.csv``."""
    prov = run.provenance
    write_table(out / "timeseries.csv", run.timeseries, prov.lines())
    write_table(out / "rankings.csv", run.rankings, prov.lines(RANKINGS_NOTE))
    write_table(out / "events.csv", run.events, prov.lines(EVENTS_NOTE))
    write_table(out / "claims.csv", study.claims[study.claims.equations == run.label], prov.lines(CLAIMS_NOTE))
    if run is study.derived:
        write_table(out / "comparison.csv", study.comparison, prov.lines(COMPARISON_NOTE))
        if len(study.dynamics):
            write_table(out / "dynamics.csv", study.dynamics, prov.lines(DYNAMICS_NOTE))


def figure_plan(run: StudyRun, out: Path, fmt: str) -> tuple[list[plots.FigureJob], list[str]]:
    """The figures of ``run`` to draw into ``out/figures`` and the paths of Figs. 2-19 relative to that folder.

    A replay's figure that shows the same as the derived run's (the misprint does not enter it:
    :meth:`fwsens.plots.FigureSpec.matches_reference`) is not drawn again: its path is the derived run's
    (``../../figures/...``).
    """
    figdir = out / "figures"
    suptitle = run.provenance.title if run.replay else None
    same = {s.filename for s in run.figures if run.replay and s.matches_reference()}
    jobs = [(s, figdir, suptitle) for s in run.figures if s.filename not in same]
    names = [f"../../figures/{s.filename}.{fmt}" if s.filename in same else f"{s.filename}.{fmt}"
             for s in run.figures]
    return jobs, names


# ---- formatting --------------------------------------------------------------------------------------------
def _g(x: float | None, digits: int = 4) -> str:
    return "-" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{digits}g}"


def _unit(run: StudyRun, state: str) -> tuple[str, float]:
    return plots.edge_unit(run.model.states[run.model.state_names.index(state)].unit)


def _verdict_mark(verdict: str) -> str:
    return {claims.REPRODUCED: "reproduced", claims.PARTLY: "partly", claims.NOT: "**not**",
            claims.NOT_TESTED: "not tested"}[verdict]


def _counts_text(c: dict[str, int]) -> str:
    return (f"{c[claims.REPRODUCED]} reproduced, {c[claims.PARTLY]} partly, {c[claims.NOT]} not reproduced"
            + (f", {c[claims.NOT_TESTED]} not tested" if c[claims.NOT_TESTED] else ""))


def _summary(study: Study, run: StudyRun, valid: ValidityRows) -> list[str]:
    out = []
    for r in study.runs if run is study.derived else (run,):
        c = claims.counts(study.claims[study.claims.equations == r.label])
        flag = " - its sensitivity system is UNSTABLE" if r.unstable_speeds else ""
        out.append(f"- **{r.label}**{flag}: of {sum(c.values())} findings of the study, {_counts_text(c)}.")
    out.append(f"- Rankings (Figs. 16-19): {claims.ranking_sentence(study.comparison)}")
    outside = [v for v, _, exc in valid if exc]
    if outside:
        out.append("- The study's step leaves the linear model's range of validity at "
                   f"{', '.join(f'{v:g}' for v in outside)} km/h (Range of validity, below): findings resting on "
                   "those runs describe the model there.")
    v0 = study.sideslip_zero
    if np.isfinite(v0.value):
        v = v0.value / KMH
        below, above = [s for s in run.speeds if s < v], [s for s in run.speeds if s > v]
        sides = (f"; the study's speeds {below[-1]:g} and {above[0]:g} km/h lie on either side" if below and above
                 else "")
        out.append(f"- The steady side slip changes sign at {v:.2f} km/h (closed form below){sides}.")
    return out


# ---- sections -------------------------------------------------------------------------------------------------
def _setup(run: StudyRun) -> list[str]:
    m = run.model
    p0 = next(iter(run.results.values())).params
    return ["## Set-up", "",
            markdown_table(["design variable", "value", "unit", "meaning"],
                           [[f"${p.latex}$" if p.latex else p.name, f"{p0[p.name]:g}", p.unit, p.description]
                            for p in m.parameters]), "",
            f"Input: {_steer(run).describe()}. Speeds: {', '.join(f'{v:g}' for v in run.speeds)} km/h. "
            f"Time 0-{run.t[-1]:g} s, {len(run.t)} outputs. Initial state z = 0: the car runs straight ahead at "
            "its speed (no side slip, no yaw rate), with the wheels already turned at t = 0; sensitivities start "
            "at zero.", "",
            "Definitions used throughout: **settled** = the steady state of the integrated linear system "
            f"(exists where it is stable), **end** = the value at the end of the run ({run.t[-1]:g} s). Every number "
            "is in SI units unless a unit is given (figures and the tables of 0.01 b_j dz/db_j: deg and deg/s).",
            ""]


def _steer(run: StudyRun) -> Any:
    return next(iter(run.results.values())).steer


def validity_rows(run: StudyRun) -> ValidityRows:
    """Per speed: the largest magnitude of each output of the model with a limit (display units: deg, g) and the
    excursions beyond the model's range of validity (:func:`fwsens.validity.excursions`)."""
    rows = []
    for v, r in run.results.items():
        out = validity.outputs(r)
        peaks = {}
        for j, meta in enumerate(run.model.outputs):
            if meta.get("limit") is not None:
                peaks[meta["name"]] = float(np.abs(out.values[:, j]).max()) / float(meta.get("display_factor", 1.0))
        rows.append((v, peaks, validity.excursions(r, computed=out)))
    return rows


ValidityRows = list[tuple[float, dict[str, float], list[validity.Excursion]]]


def _validity_section(run: StudyRun, rows: ValidityRows) -> list[str]:
    limited = [m for m in run.model.outputs if m.get("limit") is not None]
    if not limited:
        return []
    header = ["speed [km/h]", *(f"largest {m['name']} [{m.get('display_unit', m['unit'])}] (limit "
                                f"{m['limit'] / float(m.get('display_factor', 1.0)):g})" for m in limited),
              "inside the range"]
    table = [[f"{v:g}", *(f"{peaks[m['name']]:.3g}" for m in limited), "yes" if not exc else "**no**"]
             for v, peaks, exc in rows]
    outside = [v for v, _, exc in rows if exc]
    notes = list(dict.fromkeys(m.get("limit_note", "") for m in limited if m.get("limit_note")))
    lines = ["## Range of validity of the runs", "",
             f"The model holds within its outputs' limits ({'; '.join(notes) or 'as declared by the model'}). "
             f"The study's step ({_steer(run).describe()}) at each speed:", "", markdown_table(header, table), ""]
    if outside:
        lines += [f"At {', '.join(f'{v:g}' for v in outside)} km/h the runs leave that range: what the findings "
                  "and rankings say there describes the linear model, not a vehicle (whose tyres saturate).", ""]
    return lines


def _verification(run: StudyRun) -> list[str]:
    lines = ["## Verification", ""]
    if run.method == "exact":
        lines += ["This run is the exact solution (matrix exponential of the coupled system): it is the "
                  "reference itself.", ""]
        return lines
    rows = []
    bound = 5.0
    for v, r in run.results.items():
        s, e = r.stats, run.reference_error.get(v)
        flag = " **above the bound**" if e is not None and e >= bound else ""
        rows.append([f"{v:g}", _g(e, 3) + flag, s.get("steps", "-"), s.get("rhs_evals", "-"),
                     s.get("max_order_used", "-")])
    lines += [f"Backend `{run.method}` (rtol {run.rtol:g}, atol {run.atol:g}); error against the exact "
              "matrix-exponential solution in units of the tolerance, |y - y_exact| / (atol + rtol |y_exact|), "
              f"largest over all {run.model.n_y} components and {len(run.t)} outputs (1 = exactly the requested "
              f"tolerance; the test suite requires below {bound:g}):", "",
              markdown_table(["speed [km/h]", "max error / tolerance", "steps", "RHS evaluations", "max order"],
                             rows), ""]
    return lines


def _metric_row(name: str, unit: str, table: pd.DataFrame, speeds: Sequence[float], scale: float = 1.0) -> list[str]:
    row = [f"{name} [{unit}]"]
    for v in speeds:
        sel = table[(table.speed_kmh == v) & (table.quantity == name)]
        row.append(_g(float(sel.value.iloc[0]) * scale) if len(sel) else "-")
    return row


def _dynamics(study: Study) -> list[str]:
    d, speeds = study.dynamics, study.derived.speeds
    if not len(d):
        return []
    lines = ["## Dynamics of the vehicle per speed", ""]
    rows = []
    for v in speeds:
        sel = d[d.speed_kmh == v].set_index("quantity").value
        lam = [complex(sel[f"eigenvalue_{k}_real"], sel[f"eigenvalue_{k}_imag"]) for k in (1, 2)]
        rows.append([f"{v:g}", ", ".join(f"{x.real:.4g} {'+' if x.imag >= 0 else '-'} {abs(x.imag):.4g}j" for x in lam),
                     _g(sel.get("natural_frequency")), _g(sel.get("damping_ratio")),
                     _g(sel.get("yaw_rate_gain")), _g(sel.get("sideslip_gain"))])
    lines += [markdown_table(["speed [km/h]", "eigenvalues of A [1/s]", "natural frequency [rad/s]",
                              "damping ratio [-]", "yaw-rate gain r/delta [1/s]", "side-slip gain beta/delta [-]"],
                             rows), ""]
    k = d[d.quantity == "understeer_gradient"]
    kdg = d[d.quantity == "understeer_gradient_deg_per_g"]
    ch = d[d.quantity == "characteristic_speed"]
    params = next(iter(study.derived.results.values())).params
    grads = _grad_text(d[(d.speed_kmh == speeds[0]) & (d.quantity == "understeer_gradient_deg_per_g")],
                       study.derived.model.parameter_names, "deg/g", params)
    if len(k):
        kus, kg = float(k.value.iloc[0]), float(kdg.value.iloc[0])
        stable = all(float(d[(d.speed_kmh == v) & (d.quantity == "eigenvalue_1_real")].value.iloc[0]) < 0
                     for v in speeds)
        same = bool(np.ptp(k.value) <= 1e-9 * abs(kus))
        lines.append(f"Understeer gradient K_us = {kus:.4g} rad/(m/s^2) = {kg:.4g} deg/g "
                     f"({'understeer' if kus > 0 else 'oversteer'}"
                     + ("; the same at every speed" if same else f" at {speeds[0]:g} km/h; it varies with speed")
                     + f"); its derivatives: {grads}. ")
        if len(ch) and np.isfinite(ch.value.iloc[0]):
            lines[-1] += f"Characteristic speed sqrt(L/K_us) = {float(ch.value.iloc[0]) / KMH:.4g} km/h. "
        lines[-1] += ("Every eigenvalue has a negative real part at every study speed: stable." if stable else
                      "Some eigenvalue has a non-negative real part: unstable at some speed.")
        lines.append("")
    v0 = study.sideslip_zero
    if np.isfinite(v0.value):
        tex = load_study_data().get("sideslip_zero_speed", {}).get("latex")
        form = f" $V_0 = {tex}$" if tex else ""
        nearby = [c for c in study.derived.rank_changes if abs(c.speed_kmh - v0.value / KMH) < 0.75]
        also = ("; in the same place " + "; ".join(f"{c.faster} overtakes {c.slower} for {c.state} ({c.criterion}) "
                                                   f"at {c.speed_kmh:.2f} km/h" for c in nearby)) if nearby else ""
        lines += [f"The steady side slip beta_ss = 0 at V_0 = {v0.value:.6g} m/s = {v0.value / KMH:.6g} km/h{form} "
                  f"(root of the closed-form steady state); below it the car's rear points out of the turn "
                  f"(beta_ss > 0), above it into the turn{also}. dV_0/db: "
                  f"{_grad_text_metric(v0, 'm/s', params)}.", ""]
    return lines


def _derivatives(names: Sequence[str], gradient: Sequence[float], value: float, params: dict[str, float],
                 unit: str) -> str:
    """``d/db_j`` of a value; a derivative whose 1% effect is below 1e-12 of the value is rounding of a zero."""
    parts = []
    for n, g in zip(names, gradient):
        g = 0.0 if abs(0.01 * params[n] * g) <= 1e-12 * abs(value) else float(g)
        parts.append(f"d/d{n} {g:+.3g}" if g else f"d/d{n} 0")
    return ", ".join(parts) + f" ({unit} per SI unit of the design variable)"


def _grad_text(sel: pd.DataFrame, names: Sequence[str], unit: str, params: dict[str, float]) -> str:
    if not len(sel):
        return "-"
    return _derivatives(names, [float(sel[f"d_{n}"].iloc[0]) for n in names], float(sel.value.iloc[0]), params, unit)


def _grad_text_metric(m: Metric, unit: str, params: dict[str, float]) -> str:
    return _derivatives(m.parameter_names, list(m.gradient), m.value, params, unit)


def _claims_section(study: Study, run: StudyRun, valid: ValidityRows) -> list[str]:
    labels = [r.label for r in (study.runs if run is study.derived else (run,))]
    c = study.claims
    lines = ["## The study's findings, checked", "",
             "Each finding of the study (paraphrased, numbered P1-P51) is a predicate over the computed results "
             "(`fwsens/claims.py`); the verdicts below are computed, and each names the reading of the study's "
             "words it tests. Full values: `claims.csv`.", "",
             "How the findings are read (one rule each, for every finding):", "",
             *[f"- {rule}" for rule in claims.RULES], ""]
    outside = [v for v, _, exc in valid if exc]
    if outside:
        lines += [f"**Outside the linear range:** the runs at {', '.join(f'{v:g}' for v in outside)} km/h leave the "
                  "model's range of validity (Range of validity, above); every verdict that rests on them is about "
                  "the linear model there, not about a vehicle.", ""]
    header = ["#", "finding", *(_short(lbl) for lbl in labels), "computed (derived equations)" if len(labels) > 1
              else "computed", "why"]
    rows = []
    first = c[c.equations == labels[0]].set_index("finding")
    others = {lbl: c[c.equations == lbl].set_index("finding") for lbl in labels}
    for fid, row in first.iterrows():
        verdicts = [_verdict_mark(str(others[lbl].loc[fid, "verdict"])) for lbl in labels]
        rows.append([fid, row["text"], *verdicts, _cell(str(row["value"])), _cell(str(row["why"]))])
    lines += [markdown_table(header, rows), ""]
    return lines


def _short(label: str) -> str:
    return "derived" if label == "as derived" else label.replace("AS PRINTED replay of ", "printed ")


def _cell(text: str, limit: int = 400) -> str:
    text = text.replace("|", "/")
    return text if len(text) <= limit else text[:limit - 1] + "..."


def _rankings_section(study: Study, run: StudyRun) -> list[str]:
    cmp = study.comparison
    if run is not study.derived:
        cmp = cmp[cmp.equations.isin([run.label, "Eq. 3 (no sensitivity equations)"])]
    lines = ["## Dominant design variables: published and computed orders", "",
             "The study ranks the design variables by their 1% normalised sensitivity 0.01 b_j dz/db_j but says "
             "neither which criterion it ranked by nor whether its 1% figures are derivatives or finite 1% "
             "perturbations. Every reading is tested: the DDM derivative of each set of equations, and finite "
             "+-1% perturbations of the state equations (which the misprints of the sensitivity equations do not "
             "touch), each under the settled value, the value at the end, the peak and the rms. A check mark "
             "means the computed order is the published one.", "",
             f"**{claims.ranking_sentence(study.comparison)}**", ""]
    for fig, g in cmp.groupby("figure", sort=True):
        state, v, pub = g.state.iloc[0], g.speed_kmh.iloc[0], g.published.iloc[0]
        lines += [f"**Fig. {fig}: {state} at {v:g} km/h** - published: {pub}", ""]
        rows = []
        for (eqs, reading), h in g.groupby(["equations", "reading"], sort=False):
            label = _short(eqs) if h.meaningful.all() else f"{_short(eqs)} (UNSTABLE: not meaningful)"
            cells = []
            first: dict[str, Any] = {}  # the first row of each criterion
            for r in h.itertuples(index=False):
                first.setdefault(r.criterion, r)
            for crit in analysis.CRITERIA:
                r0 = first.get(crit)
                if r0 is None:
                    cells.append("-")
                    continue
                mark = "**ok**" if r0.matches else f"{r0.places}/6"
                cells.append(f"{r0.order} ({mark})" + (f"; near-tie {r0.near_ties}" if r0.near_ties else ""))
            rows.append([label, reading, *cells])
        lines += [markdown_table(["equations", "reading", *analysis.CRITERIA], rows), ""]
    lines += ["The values behind each order (0.01 b_j dz/db_j of the derived equations, display units):", ""]
    for v in sorted({v for _, v in NORMALISED_FIGURES.values()}):
        if v in run.results:
            lines += [_values_table(run, v), ""]
    return lines


def _values_table(run: StudyRun, speed: float) -> str:
    m, rk = run.model, run.rankings
    blocks = []
    at = rk[rk.speed_kmh == speed]
    present = set(at.criterion.tolist())
    for state in m.state_names:
        unit, k = _unit(run, state)
        crits = [c for c in analysis.CRITERIA if c in present]
        cols = []
        for crit in crits:
            sel = at[(at.state == state) & (at.criterion == crit)].sort_values("rank")
            cols.append([f"{p} ({x * k:+.4g})" for p, x in zip(sel.parameter, sel.value)])
        rows = [[rank + 1, *(c[rank] for c in cols)] for rank in range(m.n_b)]
        fig = [n for n, (s, v) in NORMALISED_FIGURES.items() if s == state and v == speed]
        blocks.append(f"{state} at {speed:g} km/h" + (f" (Fig. {fig[0]})" if fig else "") + f", in {unit}:\n\n"
                      + markdown_table(["rank", *crits], rows))
    return "\n\n".join(blocks)


def _sweep_section(run: StudyRun) -> list[str]:
    sweep, changes = run.sweep_speeds, run.rank_changes
    if not len(sweep):
        return []
    lines = ["### Where the ranking changes", "",
             f"Fine sweep {sweep[0]:g}-{sweep[-1]:g} km/h in steps of {sweep[1] - sweep[0]:g} km/h (exact solution): "
             "speeds where two design variables swap places (interpolated between sweep speeds):", ""]
    rows = [[c.state, c.criterion, f"{c.speed_kmh:.2f}", f"{c.faster} overtakes {c.slower}",
             f"{c.ranks[0]} and {c.ranks[1]}"] for c in changes]
    lines += [markdown_table(["state", "criterion", "speed [km/h]", "swap", "ranks below that speed"], rows)
              if rows else "None: the ranking is the same at every speed.", ""]
    top = sorted({(c.state, c.criterion) for c in changes if c.ranks[0] == 1})
    lines += ["The dominant design variable (rank 1) " + (
        "changes for " + ", ".join(f"{s} ({c})" for s, c in top) if top
        else "is the same over the whole sweep for both states and every criterion") + ".", ""]
    return lines


def _events_section(run: StudyRun) -> list[str]:
    m = run.model
    sens = m.coupled_names[m.n_z:]
    # (time, relative) of the events by (quantity, speed, kind), in table order: plain floats, not a frame per cell
    by: dict[tuple[str, float, str], list[tuple[float, float]]] = {}
    ev = run.events
    for key in zip(ev.quantity.tolist(), ev.speed_kmh.tolist(), ev.kind.tolist(), ev.t.tolist(), ev.relative.tolist()):
        by.setdefault(key[:3], []).append(key[3:])

    def sel(q: str, v: float, kind: str) -> list[tuple[float, float]]:
        return by.get((q, v, kind), [])

    swing = analysis.COUNT_SWING
    lines = ["## Events: zero points, humps, overshoots, settling", "",
             "Located by root finding on the exact solution of the same equations (closed form for this step from "
             "rest; the run's own samples agree with it to the tolerance under Verification), with thresholds "
             "relative to each history's own largest magnitude, so they do not depend on units. Zero points counted "
             "over the run "
             f"(0-{run.t[-1]:g} s) where the signal swings beyond {100 * swing:g}% of its own peak on both sides "
             "(smaller ones are listed in `events.csv` with their swing: with complex eigenvalues a sensitivity "
             "that settles at zero crosses it indefinitely, ever smaller). Times in s:", ""]
    rows = []
    counts = dict.fromkeys(run.speeds, 0)
    for s in sens:
        row = [s]
        for v in run.speeds:
            z = sel(s, v, "zero")
            big = [t for t, rel in z if rel >= swing]
            small = sum(rel < swing for _, rel in z)
            counts[v] += bool(big)
            row.append((", ".join(f"{t:.3f}" for t in big) or "-") + (f" (+{small} smaller)" if small else ""))
        rows.append(row)
    lines += [markdown_table(["sensitivity", *(f"{v:g} km/h" for v in run.speeds)], rows), ""]
    lines += ["Sensitivities with zero points (swing above the threshold): "
              + ", ".join(f"{counts[v]} of {len(sens)} at {v:g} km/h" for v in run.speeds) + ".", ""]
    shape = []
    for q in m.coupled_names:
        for v in run.speeds:
            for t, rel in sel(q, v, "overshoot"):
                shape.append([q, f"{v:g}", "overshoot", f"{t:.3f}", f"{100 * rel:.3g}% beyond settled"])
            for t, rel in sel(q, v, "hump"):
                shape.append([q, f"{v:g}", "hump", f"{t:.3f}", f"{rel:.3g} x settled"])
    lines += [f"Overshoots (an extremum beyond the settled value by more than {100 * analysis.VISIBLE:g}% of the "
              f"curve's largest magnitude and at most {100 * analysis.HUMP_EXCESS:g}% of the settled value) and humps "
              f"(beyond it by more than {100 * analysis.HUMP_EXCESS:g}%, or an extremum of the opposite sign larger "
              f"than {100 * analysis.VISIBLE:g}% of the curve; the definitions of `events.csv`):", "",
              markdown_table(["quantity", "speed [km/h]", "kind", "t [s]", "size"], shape) if shape else "none", ""]
    rows = []
    for q in m.coupled_names:
        row = [q]
        for v in run.speeds:
            st = sel(q, v, "settling")
            row.append(_g(float(st[0][0]), 3) if st else "-")
        rows.append(row)
    lines += [f"2% settling times [s] (about zero with 2% of the peak where the settled value is zero; '-' not "
              f"settled by {run.t[-1]:g} s):", "",
              markdown_table(["quantity", *(f"{v:g} km/h" for v in run.speeds)], rows), ""]
    return lines


def _tex(entry: dict, key: str) -> str:
    tex = entry.get(f"{key}_latex")
    return f"${tex}$" if tex else f"`{entry[key]}`"


def _errata_section(run: StudyRun) -> list[str]:
    data = load_study_data()
    rows = [[f"({e['equation']})", f"row {e['row']}" + (f", col {e['col']}" if e["col"] else ""),
             _tex(e, "printed"), _tex(e, "derived"), _tex(e, "difference")] for e in data["errata"]]
    lines = ["## Errata of the study", "",
             f"{len(data['checked'])} printed entries (Eq. 3, Eq. 8, A.1-A.6) were compared symbolically with the "
             f"derivation from Eq. (3); {len(rows)} differ (`fwsens verify` prints this table):", "",
             markdown_table(["equation", "entry", "printed", "derived", "printed - derived"], rows), ""]
    mis = claims.findings()["text_misprints"]
    lines += ["Misprints in the study's text:", "",
              markdown_table(["where", "printed", "should read"],
                             [[m["where"], m["printed"], m["correct"]] for m in mis]),
              ""]
    return lines


def _equations_section(run: StudyRun) -> list[str]:
    if run.replay:
        data = load_study_data()
        tex = data.get("printed_equations", {}).get(run.replay)
        entries = [e for e in data["errata"] if e["equation"] == run.replay]
        lines = [f"## The equation substituted: Eq. ({run.replay}) as printed", "",
                 "The state equations (Eq. 3) are the derived ones; in the sensitivity equations "
                 f"z_b' = f_z z_b + f_b, Eq. ({run.replay}) replaces the derived "
                 + ("f_z = A" if run.replay == "8" else "column of f_b") + ":", ""]
        if tex:
            lines += ["$$", tex, "$$", ""]
        lines += [f"It differs from the derivation in {len(entries)} entr{'y' if len(entries) == 1 else 'ies'}: "
                  + "; ".join(f"row {e['row']}" + (f", col {e['col']}" if e["col"] else "")
                              + f": printed - derived = {_tex(e, 'difference')}" for e in entries) + ".", ""]
        return lines
    text = resources.files("fwsens.generated").joinpath(run.model.name, "equations.tex").read_text()
    lines = [f"## Equations (derived; generated/{run.model.name}/equations.tex)", ""]
    block: list[str] = []
    for line in text.splitlines():
        if line.startswith("% Generated") or line.startswith("% Do not edit"):
            continue
        if line.startswith("%"):
            if block:
                lines += ["$$", *block, "$$", ""]
                block = []
            words = line.lstrip("% ").strip()
            if words:
                lines += [words, ""]
            continue
        block.append(line)
    if block:
        lines += ["$$", *block, "$$", ""]
    return lines


def _replays_section(study: Study) -> list[str]:
    if not study.replays:
        return []
    lines = ["## As-printed replays", "",
             "Each replay substitutes one printed equation into the sensitivity equations and is solved exactly; "
             "its full outputs (report, figures, tables) are in its own folder.", ""]
    rows = []
    for rp in study.replays:
        dev = replay_deviation(study.derived, rp)
        c = claims.counts(study.claims[study.claims.equations == rp.label])
        stab = ("**UNSTABLE** (growth rate up to +" + f"{max(rp.growth.values()):.3g} 1/s)"
                if rp.unstable_speeds else "stable")
        folder = folder_of(rp)
        rows.append([f"({rp.replay})", rp.model.variant or "(printed correctly)", stab, f"{dev:.3g}",
                     _counts_text(c), f"[{folder}/report.md]({folder}/report.md), [html]({folder}/report.html)"])
    lines += [markdown_table(["equation", "kernel variant", "sensitivity system",
                              "largest sensitivity deviation / derived largest", "findings", "outputs"], rows), ""]
    return lines


def _figures_section(run: StudyRun, figures: Sequence[str]) -> list[str]:
    lines = ["## Figures", ""]
    if run.unstable_speeds:
        lines += ["> **These figures show an unstable replay:** the sensitivities grow without bound; the figures "
                  "show what the printed equation gives, not a meaningful sensitivity.", ""]
    specs = {s.filename: s for s in run.figures}
    same = [specs[Path(n).stem].number for n in figures if n.startswith("../") and Path(n).stem in specs]
    if same:
        lines += [f"Figs. {', '.join(map(str, same))} are the same as the derived run's (the printed equation does "
                  "not enter them, to 1e-6 of each figure's scale) and are shown from its folder.", ""]
    for name in figures:
        spec = specs.get(Path(name).stem)
        title = f"Fig. {spec.number}: {spec.title}" if spec else name
        lines += [f"![{_plain(title)}](figures/{name})", ""]
    return lines


def _plain(text: str) -> str:
    return text.replace("$", "").replace("\\", "").replace("[", "(").replace("]", ")")


def report_markdown(study: Study, run: StudyRun, figures: Sequence[str]) -> str:
    """report.md of one run of a finished study (the derived run's report covers the replays too)."""
    title = "fwsens: reproduction of the FWS state sensitivity study"
    if run.replay:
        title = f"AS PRINTED replay of Eq. ({run.replay}) - {title}"
    lines = [f"# {title}", "",
             f"Reproduces *{claims.findings()['title']}* (the reference study) with the exact derivation and, "
             "one misprint at a time, with its printed equations.", ""]
    if run.replay:
        lines += [f"> **This is not the corrected analysis.** Eq. ({run.replay}) of the study is used exactly as "
                  f"printed in the sensitivity equations (kernel variant: {run.model.variant or 'none'})."
                  + (" **The sensitivity system is then UNSTABLE** (an eigenvalue with positive real part at every "
                     "study speed): its sensitivities grow without bound, and their rankings and events mean "
                     "nothing." if run.unstable_speeds else ""), ""]
    valid = validity_rows(run)  # computed once: the summary, the section and the claims read it
    lines += ["## Summary", "", *_summary(study, run, valid), ""]
    lines += _setup(run) + _validity_section(run, valid) + _verification(run)
    if run is study.derived:
        lines += _dynamics(study)
    lines += _claims_section(study, run, valid) + _rankings_section(study, run) + _sweep_section(run)
    lines += _events_section(run)
    if run.replay:
        lines += _equations_section(run) + _errata_section(run)
    else:
        lines += _errata_section(run) + _equations_section(run) + _replays_section(study)
    lines += _figures_section(run, figures)
    lines += ["---", *[f"{p}  " for p in run.provenance.lines()], ""]
    return "\n".join(lines)


def report_html(markdown_text: str, out: Path, title: str = "fwsens study") -> str:
    """The self-contained report.html of ``markdown_text`` (figures read from ``out``; :mod:`fwsens.htmlreport`)."""

    return render(markdown_text, out, title=title)


def _title(run: StudyRun) -> str:
    return f"fwsens study, {run.label}"


def write_report(study: Study, run: StudyRun, out: Path, figures: Sequence[str],
                 prepared: tuple[str, Page] | None = None) -> None:
    """report.md and report.html of one run (its figures already written: the HTML embeds them); ``prepared``: its
    Markdown and HTML page made while the figures were drawn (:func:`fwsens.htmlreport.prepare`)."""

    if prepared is None:
        md = report_markdown(study, run, figures)
        page = prepare(md, title=_title(run))
    else:
        md, page = prepared
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(page.html(out))


class StudyWriter:
    """Writes a study into ``out`` as it is computed: each run's figures go to worker processes as soon as the run
    is finished (:meth:`add`, e.g. ``study.run(on_run=writer.add)``), drawn while the rest is computed; :meth:`finish`
    writes the tables and reports, the reports' text converted while the last figures are drawn.

    A ``with`` block: the workers (:class:`fwsens.plots.FigurePool`) are started on entering and stopped on leaving,
    on an error before anything is removed. ``pool``: workers already started (``FigurePool([fmt], warm=True)``,
    entered before the study's modules are imported: they get ready meanwhile), used and left running (stopped
    on an error, as its own).
    """

    def __init__(self, out: Path, fmt: str, progress: Progress | None = None, workers: int | None = None,
                 pool: plots.FigurePool | None = None) -> None:
        self.out, self.fmt, self.progress = out, fmt, progress
        if pool is not None and pool.formats != (fmt,):
            raise ValueError(f"pool: writes {', '.join(pool.formats)}; accepted a pool of the format {fmt!r}")
        self.own = pool is None
        self.pool = plots.FigurePool([fmt], progress, workers) if pool is None else pool
        self.pool.progress = progress
        self.plans: list[tuple[StudyRun, Path, list[str]]] = []

    def __enter__(self) -> StudyWriter:
        if self.own:
            self.pool.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        # on an error the pool is stopped here, given or not: the output directory is removed next, and no worker
        # may still be writing into it
        if self.own or exc[0] is not None:
            self.pool.__exit__(*exc)

    def where(self, run: StudyRun) -> Path:
        return self.out / folder_of(run) if run.replay else self.out

    def add(self, run: StudyRun) -> None:
        """Start drawing the figures of a finished run (the derived run first: a replay's may point to its)."""
        where = self.where(run)
        (where / "figures").mkdir(parents=True)
        jobs, names = figure_plan(run, where, self.fmt)
        self.pool.submit(jobs)
        self.plans.append((run, where, names))

    def finish(self, study: Study) -> None:
        """Tables and reports of every run of ``study`` (each added, or added now), once its figures are written."""

        for run in study.runs:
            if all(run is not r for r, *_ in self.plans):
                self.add(run)
        pages = []
        for run, where, names in self.plans:
            write_tables(study, run, where)
            md = report_markdown(study, run, names)
            pages.append((md, prepare(md, title=_title(run))))
        self.pool.wait()
        for (run, where, names), page in zip(self.plans, pages):
            write_report(study, run, where, names, page)
            if self.progress:
                self.progress("report")


def write_study(study: Study, out: Path, fmt: str, progress: Progress | None = None) -> None:
    """Everything of the derived run into ``out`` and of each replay into its folder (:func:`folder_of`) below it:
    tables, every figure (in parallel, :class:`StudyWriter`) and the reports, which embed them."""
    with StudyWriter(out, fmt, progress) as writer:
        writer.finish(study)


__all__ = ["write_study", "write_report", "report_markdown", "figure_plan", "folder_of", "StudyWriter"]
