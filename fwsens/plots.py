"""Figures: time histories per speed and normalised sensitivities per design variable.

Degrees and deg/s only here, at the edge. Colours are fixed per speed (a
sequential map over the study's 20-120 km/h) and per design variable, so a
colour means the same thing in every figure.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure  # Figure objects, never pyplot: no backend or global state is touched

from fwsens.units import DEG

if TYPE_CHECKING:
    from fwsens.frequency import FrequencyResponse

PARAMETER_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
                    "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
STATE_UNITS = {"rad": ("deg", 1 / DEG), "rad/s": ("deg/s", 1 / DEG)}


def speed_color(speed_kmh: float, lo: float = 20.0, hi: float = 120.0) -> tuple[float, ...]:
    frac = 0.0 if hi == lo else float(np.clip((speed_kmh - lo) / (hi - lo), 0, 1))
    return matplotlib.colormaps["viridis"](0.05 + 0.85 * frac)


def parameter_color(index: int) -> str:
    return PARAMETER_COLORS[index % len(PARAMETER_COLORS)]


def edge_unit(si_unit: str) -> tuple[str, float]:
    """Display unit and factor for an SI state unit (rad -> deg, rad/s -> deg/s)."""
    return STATE_UNITS.get(si_unit, (si_unit, 1.0))


@dataclass(frozen=True)
class FigureSpec:
    """One figure: curves sharing an axis. ``curves`` maps a legend label to (values, colour)."""

    number: int
    slug: str
    title: str
    ylabel: str
    t: np.ndarray
    curves: Mapping[str, tuple[np.ndarray, object]]
    legend_title: str
    short: str = ""  # title on the contact sheet

    @property
    def filename(self) -> str:
        return f"fig{self.number:02d}_{self.slug}"


#: Metadata that would make files differ between identical runs.
NO_DATE = {"png": {"Software": None}, "svg": {"Date": None}, "pdf": {"CreationDate": None}}


def save(fig: Figure, path: Path, fmt: str) -> None:
    """Write ``fig`` deterministically: no dates or software stamps, fixed SVG ids."""
    from fwsens.outputs import naming

    with naming(path), matplotlib.rc_context({"svg.hashsalt": "fwsens"}):
        fig.savefig(path, format=fmt, metadata=NO_DATE[fmt])


def draw(ax: Axes, spec: FigureSpec, *, small: bool = False) -> None:
    for label, (y, color) in spec.curves.items():
        ax.plot(spec.t, y, color=color, lw=1.0 if small else 1.6, label=label)
    ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
    ax.set_xlim(spec.t[0], spec.t[-1])
    ax.grid(True, lw=0.4, alpha=0.5)
    if small:
        ax.set_title(f"Fig. {spec.number}: {spec.short or spec.title}", fontsize=7)
        ax.tick_params(labelsize=5)
        return
    ax.set_title(f"Fig. {spec.number}: {spec.title}")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(spec.ylabel)
    # outside the axes: curves of the study fill the whole plot area
    ax.legend(title=spec.legend_title, fontsize=8, title_fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))


def render(spec: FigureSpec, suptitle: str | None = None) -> Figure:
    fig = Figure(figsize=(7.8, 4.4), dpi=110, layout="constrained")
    ax = fig.subplots()
    draw(ax, spec)
    if suptitle:
        fig.suptitle(suptitle, color="#b00020", fontsize=10)
    return fig


def contact_sheet(specs: Sequence[FigureSpec], title: str, columns: int = 6) -> Figure:
    rows = int(np.ceil(len(specs) / columns))
    fig = Figure(figsize=(2.3 * columns, 1.75 * rows), dpi=90, layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, columns)).ravel()
    for ax, spec in zip(axes, specs):
        draw(ax, spec, small=True)
    for ax in axes[len(specs):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=9)
    return fig


def write_figures(specs: Sequence[FigureSpec], directory: Path, formats: Sequence[str], suptitle: str | None = None,
                  progress: Callable[[str], None] | None = None) -> list[str]:
    """Render every spec (:func:`render`) and save it in every format; returns the file names, in order."""
    names = []
    for spec in specs:
        fig = render(spec, suptitle)
        for fmt in formats:
            name = f"{spec.filename}.{fmt}"
            save(fig, directory / name, fmt)
            names.append(name)
        if progress:
            progress(spec.filename)
    return names


def bode(response: FrequencyResponse, title: str, units: Mapping[str, str]) -> Figure:
    """Bode diagram of every output of a frequency response (the first frequency, 0 rad/s, is left out)."""
    fig = Figure(figsize=(8.0, 6.0), dpi=110, layout="constrained")
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    w, mag, ph = response.omega, response.magnitude, response.phase
    for i, out in enumerate(response.outputs):
        ax_m.loglog(w[1:], mag[1:, i], color=parameter_color(i), label=f"{out} [{units[out]}]")
        ax_p.semilogx(w[1:], np.rad2deg(ph[1:, i]), color=parameter_color(i), label=out)
    ax_m.set_title(title)
    ax_m.set_ylabel("|G|")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("angular frequency [rad/s]")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", lw=0.4, alpha=0.5)
    ax_m.legend(fontsize=8)
    return fig
