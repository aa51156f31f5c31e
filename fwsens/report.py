"""Format a finished study run: CSV tables, figures, report.md and report.html.

Everything here reads a :class:`fwsens.study.StudyRun`, whose products were
computed once by :func:`fwsens.study.run_study`; nothing is simulated or
ranked here. Every sentence with a number is built from those products;
nothing about the results is typed in.
"""

from __future__ import annotations

import base64
import re
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fwsens import analysis, plots
from fwsens.models import load_study_data
from fwsens.outputs import markdown_table, write_table
from fwsens.products import EVENTS_NOTE, RANKINGS_NOTE
from fwsens.study import NORMALISED_FIGURES, STEER, StudyRun, replay_deviation

if TYPE_CHECKING:
    import pandas as pd

Progress = Callable[[str], None]


def write_tables(run: StudyRun, out: Path) -> None:
    """``timeseries.csv``, ``rankings.csv`` and ``events.csv``, each with the provenance first."""
    write_table(out / "timeseries.csv", run.timeseries, run.provenance.lines())
    write_table(out / "rankings.csv", run.rankings, run.provenance.lines(RANKINGS_NOTE))
    write_table(out / "events.csv", run.events, run.provenance.lines(EVENTS_NOTE))


def write_figures(run: StudyRun, out: Path, fmt: str, progress: Progress | None = None) -> list[str]:
    """Figs. 2-19 into ``out/figures`` (a replay's carry its title) and a contact sheet; returns the names."""
    figdir = out / "figures"
    figdir.mkdir()
    suptitle = run.provenance.title if run.replay else None
    names = plots.write_figures(run.figures, figdir, [fmt], suptitle, progress)
    sheet = plots.contact_sheet(run.figures, f"Figs. 2-19, {run.label}")
    plots.save(sheet, figdir / "contact_sheet.png", "png")
    return names


# ---- the report --------------------------------------------------------------

def _g(x: float | None, digits: int = 4) -> str:
    return "-" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{digits}g}"


def _state_scale(run: StudyRun, i: int) -> tuple[str, float]:
    return plots.edge_unit(run.model.states[i].unit)


def _trend(speeds: Sequence[float], values: Sequence[float]) -> str:
    d = np.diff(values)
    if np.all(d > 0):
        return "rises monotonically"
    if np.all(d < 0):
        return "falls monotonically"
    k = int(np.argmax(np.abs(values)))
    return f"is largest in magnitude at {speeds[k]:g} km/h"


def observations(run: StudyRun) -> list[str]:
    """Statements a reader of the study would check, from the computed numbers."""
    m, speeds, events = run.model, run.speeds, run.events
    out = []
    for i, q in enumerate(m.states):
        unit, k = _state_scale(run, i)
        finals = [run.final(v, i) * k for v in speeds]
        what = "steady-state" if run.steady else "final"
        out.append(f"The {what} {q.description} ({q.name}) {_trend(speeds, finals)} with speed: "
                   + ", ".join(f"{f:.4g} {unit} at {v:g} km/h" for v, f in zip(speeds, finals)) + ".")
        sign = np.sign(finals)
        for a in range(len(speeds) - 1):
            if sign[a] != sign[a + 1] and sign[a] != 0:
                (v0, v1), (f0, f1) = speeds[a:a + 2], finals[a:a + 2]
                out.append(f"{q.name} changes sign between {v0:g} and {v1:g} km/h "
                           f"(linear interpolation: {v0 - f0 * (v1 - v0) / (f1 - f0):.1f} km/h).")
    ev = events[events.quantity == "r"]
    over = _by_speed(ev[ev.kind == "overshoot"], "value")
    unit, k = _state_scale(run, 1)
    parts = []
    for v in speeds:
        if v in over and run.final(v, 1) != 0:
            parts.append(f"{100 * over[v] / run.final(v, 1):.3g}% at {v:g} km/h")
        else:
            parts.append(f"none at {v:g} km/h")
    out.append("Yaw-rate overshoot beyond its final value: " + ", ".join(parts) + ".")
    settle = _by_speed(ev[ev.kind == "settling"], "t")
    out.append("Yaw-rate 2% settling time: " + ", ".join(f"{_g(settle.get(v))} s at {v:g} km/h" for v in speeds) + ".")
    sens = m.coupled_names[m.n_z:]
    zero = events[events.kind == "zero"]
    zeros = set(zip(zero.speed_kmh.tolist(), zero.quantity.tolist()))
    for v in speeds:
        with_zero = [s for s in sens if (v, s) in zeros]
        verb = "has" if len(with_zero) == 1 else "have"
        out.append(f"At {v:g} km/h, {len(with_zero)} of {len(sens)} sensitivities {verb} zero points"
                   + (f" ({', '.join(with_zero)})" if with_zero else "") + ".")
    return out


def _by_speed(frame: pd.DataFrame, column: str) -> dict[float, float]:
    return dict(zip(frame.speed_kmh.tolist(), frame[column].tolist()))


def _order(run: StudyRun, speed: float, state: str, criterion: str) -> list[tuple[str, float]]:
    """(design variable, value) of one ranking, rank 1 first."""
    rk = run.rankings
    sel = rk[(rk.speed_kmh == speed) & (rk.state == state) & (rk.criterion == criterion)].sort_values("rank")
    return list(zip(sel.parameter.tolist(), sel.value.tolist()))


def _ranking_section(run: StudyRun, speed: float) -> str:
    m = run.model
    blocks = []
    for i, state in enumerate(m.state_names):
        unit, k = _state_scale(run, i)
        orders = [_order(run, speed, state, crit) for crit in analysis.CRITERIA]
        rows = [[rank, *(f"{p} ({v * k:+.4g})" for p, v in (o[rank - 1] for o in orders))]
                for rank in range(1, m.n_b + 1)]
        fig = [n for n, (s, v) in NORMALISED_FIGURES.items() if s == state and v == speed]
        title = f"**{state}** at {speed:g} km/h" + (f" (Fig. {fig[0]})" if fig else "")
        blocks.append(f"{title}, value = 0.01 b_j d{state}/db_j in {unit}:\n\n"
                      + markdown_table(["rank", *analysis.CRITERIA], rows))
    return "\n\n".join(blocks)


def _order_changes(run: StudyRun) -> list[str]:
    out = []
    m = run.model
    for state in m.state_names:
        for crit in analysis.CRITERIA:
            orders = {v: [p for p, _ in _order(run, v, state, crit)] for v in run.speeds}
            sp = run.speeds
            diffs = [(a, b) for a, b in zip(sp[:-1], sp[1:]) if orders[a] != orders[b]]
            if diffs:
                out.append(f"{state}, {crit}: the order changes between "
                           + "; ".join(f"{a:g} and {b:g} km/h ({' > '.join(orders[a])} to {' > '.join(orders[b])})"
                                       for a, b in diffs))
            else:
                out.append(f"{state}, {crit}: the same order at every speed ({' > '.join(orders[sp[0]])})")
    return out


def _zero_table(run: StudyRun) -> str:
    sens = run.model.coupled_names[run.model.n_z:]
    zero = run.events[run.events.kind == "zero"]
    rows = []
    for s in sens:
        row = [s]
        for v in run.speeds:
            ts = zero.t[(zero.speed_kmh == v) & (zero.quantity == s)].tolist()
            row.append(", ".join(f"{t:.3f}" for t in ts) if ts else "-")
        rows.append(row)
    return markdown_table(["sensitivity", *(f"{v:g} km/h" for v in run.speeds)], rows)


def _errata_section() -> str:
    data = load_study_data()
    rows = [[f"({e['equation']})", f"row {e['row']}" + (f", col {e['col']}" if e["col"] else ""),
             f"`{e['printed']}`", f"`{e['derived']}`", f"`{e['difference']}`"] for e in data["errata"]]
    checked = len(data["checked"])
    return (f"{checked} printed entries (Eq. 3, Eq. 8, A.1-A.6) were compared symbolically with the "
            f"derivation from Eq. (3); {len(rows)} differ (`python -m codegen verify`):\n\n"
            + markdown_table(["equation", "entry", "printed", "derived", "printed - derived"], rows))


def _equations() -> str:
    tex = resources.files("fwsens.generated").joinpath("bicycle_fws", "equations.tex").read_text()
    body = "\n".join(line for line in tex.splitlines() if not line.startswith("% Generated")
                     and not line.startswith("% Do not edit"))
    return "```latex\n" + body.strip() + "\n```"


def report_markdown(run: StudyRun, figures: Sequence[str], replays: Sequence[tuple[str, str, StudyRun]] = ()) -> str:
    """report.md of a finished run; ``replays`` are (equation, folder, run) of the as-printed replays."""
    m = run.model
    title = "fwsens: reproduction of the FWS state sensitivity study"
    if run.replay:
        title = f"AS PRINTED replay of Eq. ({run.replay}) - {title}"
    lines = [f"# {title}", ""]
    if run.replay:
        variant = m.variant or "none (printed correctly)"
        lines += [f"> **This is not the corrected analysis.** Eq. ({run.replay}) of the study is used exactly "
                  f"as printed in the sensitivity equations (kernel variant: {variant}).", ""]
    lines += ["## Set-up", "",
              markdown_table(["design variable", "value", "unit", "meaning"],
                     [[p.name, f"{run.results[run.speeds[0]].params[p.name]:g}", p.unit, p.description]
                      for p in m.parameters]), "",
              f"Input: {STEER.describe()}. Speeds: {', '.join(f'{v:g}' for v in run.speeds)} km/h. "
              f"Time 0-{run.t[-1]:g} s, {len(run.t)} outputs. Initial state at rest, sensitivities zero.", "",
              "## Verification", ""]
    stats_rows = []
    for v, r in run.results.items():
        s = r.stats
        stats_rows.append([f"{v:g}", _g(run.reference_error.get(v), 3), s.get("steps", "-"), s.get("rhs_evals", "-"),
                           s.get("max_order_used", "-")])
    lines += [f"Backend `{run.method}` (rtol {run.rtol:g}, atol {run.atol:g}); error against the exact "
              "matrix-exponential solution in units of the tolerance, |y - y_exact| / (atol + rtol |y_exact|), "
              "max over all 14 components and 301 outputs (1 = exactly the requested tolerance; the test "
              "suite requires below 5 at every study speed):", "",
              markdown_table(["speed [km/h]", "max error / tolerance", "steps", "RHS evaluations", "max order"],
                             stats_rows),
              "", "## Errata of the study", "", _errata_section(), "",
              "## Equations (derived; generated/bicycle_fws/equations.tex)", "", _equations(), "",
              "## Observations", ""]
    lines += [f"- {o}" for o in observations(run)]
    lines += ["", "## Dominant design variables (1% normalisation)", ""]
    for v in sorted({v for _, v in NORMALISED_FIGURES.values()}):
        if v in run.results:
            lines += [_ranking_section(run, v), ""]
    lines += ["### Where the ranking changes", "", "At the study's speeds:", ""]
    lines += [f"- {o}" for o in _order_changes(run)]
    sweep, changes = run.sweep_speeds, run.rank_changes
    if len(sweep):
        lines += ["", f"Fine sweep {sweep[0]:g}-{sweep[-1]:g} km/h in steps of {sweep[1] - sweep[0]:g} km/h "
                  "(exact backend): speeds where two design variables swap places (interpolated):", ""]
        lines += [f"- {c.state}, {c.criterion}: {c.faster} overtakes {c.slower} at {c.speed_kmh:.2f} km/h "
                  f"(ranks {c.ranks[0]} and {c.ranks[1]} below that speed)" for c in changes] \
            or ["- none: the ranking is the same at every speed"]
        top = {(c.state, c.criterion) for c in changes if c.ranks[0] == 1}
        lines += ["", "The dominant design variable (rank 1) " + (
            "changes for " + ", ".join(f"{s} ({c})" for s, c in sorted(top)) if top
            else "is the same over the whole sweep for both states and both criteria") + "."]
    lines += ["", "## Zero points of the sensitivities (times in s)", "", _zero_table(run), ""]
    if replays:
        lines += ["## As-printed replays", "",
                  "Each replay substitutes one printed equation; full outputs are in its own folder.", ""]
        rows = []
        for eq, folder, rp in replays:
            dev = replay_deviation(run, rp)
            rows.append([f"({eq})", rp.model.variant or "(printed correctly)",
                         f"[{folder}/report.md]({folder}/report.md)", f"{dev:.3g}"])
        header = ["equation", "kernel variant", "outputs", "max sensitivity deviation, relative to the derived maximum"]
        lines += [markdown_table(header, rows), ""]
    lines += ["## Figures", "", "![contact sheet of Figs. 2-19](figures/contact_sheet.png)", ""]
    lines += [f"- [{f}](figures/{f})" for f in figures]
    lines += ["", "---", *[f"{p}  " for p in run.provenance.lines()], ""]
    return "\n".join(lines)


def markdown_to_html(markdown_text: str) -> str:
    """The HTML of report.md's text. Raw HTML is not passed through: ``d<state>_d<parameter>`` is text, so every
    ``<`` and ``&`` outside the Markdown syntax is escaped (Markdown's own entities such as ``&amp;`` stay).

    Examples
    --------
    >>> from fwsens.report import markdown_to_html
    >>> markdown_to_html("sensitivities d<state>_d<parameter>")
    '<p>sensitivities d&lt;state&gt;_d&lt;parameter&gt;</p>'
    """
    import markdown

    md = markdown.Markdown(extensions=["tables", "fenced_code"])
    md.preprocessors.deregister("html_block")  # raw HTML blocks
    md.inlinePatterns.deregister("html")  # inline tags
    return str(md.convert(markdown_text))


def report_html(markdown_text: str, out: Path) -> str:
    body = markdown_to_html(markdown_text)

    def embed(match: re.Match) -> str:
        path = out / match.group(1)
        if path.suffix == ".png" and path.exists():
            data = base64.b64encode(path.read_bytes()).decode()
            return f'src="data:image/png;base64,{data}"'
        return match.group(0)

    body = re.sub(r'src="([^"]+)"', embed, body)
    style = ("body{font-family:sans-serif;max-width:70em;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
             "img{max-width:100%}pre{background:#f6f6f6;padding:.5em;overflow-x:auto}")
    return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>fwsens study</title>"
            f"<style>{style}</style></head><body>\n{body}\n</body></html>\n")


def write_run(run: StudyRun, out: Path, fmt: str, progress: Progress | None = None,
              replays: Sequence[tuple[str, str, StudyRun]] = ()) -> None:
    """Everything of one run into the (new, empty) directory ``out``."""
    write_tables(run, out)
    figures = write_figures(run, out, fmt, progress)
    md = report_markdown(run, figures, replays)
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(report_html(md, out))
    if progress:
        progress("report")


__all__ = ["write_run", "report_markdown", "observations"]
