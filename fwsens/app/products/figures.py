"""Figures: time histories per speed and normalised sensitivities per design variable.

Degrees and deg/s only here, at the edge. Colours are fixed per speed (a
sequential map over the study's 20-120 km/h) and per design variable, so a
colour means the same thing in every figure.

A figure is drawn from a :class:`FigureSpec` (tidy data computed once by
:func:`fwsens.products.figure_specs`): its curves, the events marked on them
(:class:`Mark`), a second panel for curves the main axis hides (:class:`Zoom`),
notes, reference curves of another run and a red banner. The layout is fixed
in inches (legend in a right margin of its own), not computed by a layout
engine: a figure is drawn once, and :func:`write_figures` reuses one Figure
for all specs of the same shape, which is what makes ~40 figures cheap.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import re
import signal
import struct
import textwrap
import threading
import zlib
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import matplotlib
import matplotlib.ticker
import numpy as np
from matplotlib.cbook import is_math_text

from fwsens._resources import usable_cpus
from fwsens.app.io.outputs import naming
from fwsens.units import DEG

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from fwsens.analysis.frequency import FrequencyResponse

# Figure objects, never pyplot: no backend or global state is touched. The drawing modules (axes, figure, Agg;
# ~0.3 s) are imported where a figure is drawn or a FigurePool worker starts (:func:`_drawing`), not with this
# module: a command that computes figure data, or none, does not load them.

PARAMETER_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
                    "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
STATE_UNITS = {"rad": ("deg", 1 / DEG), "rad/s": ("deg/s", 1 / DEG)}
BANNER_COLOR = "#b00020"

#: How each kind of event is marked (matplotlib line properties; the colour is the curve's).
MARK_STYLES: dict[str, dict[str, Any]] = {
    "zero": {"marker": "o", "markersize": 6.5, "markerfacecolor": "white", "markeredgewidth": 1.4},
    "peak": {"marker": "^", "markersize": 7.0, "markeredgecolor": "black", "markeredgewidth": 0.5},
    "hump": {"marker": "D", "markersize": 5.0, "markeredgecolor": "black", "markeredgewidth": 0.5},
    "overshoot": {"marker": "v", "markersize": 7.0, "markeredgecolor": "black", "markeredgewidth": 0.5},
    "settling": {"marker": "|", "markersize": 13.0, "markeredgewidth": 2.0},
}
#: Legend text of each kind of mark, in legend order.
MARK_LABELS = {"zero": "zero point", "peak": "peak", "hump": "hump", "overshoot": "overshoot",
               "settling": "2% settling"}
MARK_KINDS = tuple(MARK_LABELS)

#: A curve is shown again at its own scale (:func:`small_curves`) when its largest magnitude is
#: below this fraction of the largest curve's.
ZOOM_FRACTION = 0.1


@functools.cache
def _drawing() -> Any:
    """matplotlib's drawing classes, imported on first use."""
    # deferred: matplotlib's drawing modules are heavy (~0.3 s), and only a command that draws needs them
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PathCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.markers import MarkerStyle
    from matplotlib.transforms import IdentityTransform

    return SimpleNamespace(FigureCanvasAgg=FigureCanvasAgg, PathCollection=PathCollection, Figure=Figure,
                           Line2D=Line2D, MarkerStyle=MarkerStyle, IdentityTransform=IdentityTransform)


def speed_color(speed_kmh: float, lo: float = 20.0, hi: float = 120.0) -> tuple[float, ...]:
    frac = 0.0 if hi == lo else float(np.clip((speed_kmh - lo) / (hi - lo), 0, 1))
    return matplotlib.colormaps["viridis"](0.05 + 0.85 * frac)


def parameter_color(index: int) -> str:
    return PARAMETER_COLORS[index % len(PARAMETER_COLORS)]


def edge_unit(si_unit: str) -> tuple[str, float]:
    """Display unit and factor for an SI state unit (rad -> deg, rad/s -> deg/s)."""
    return STATE_UNITS.get(si_unit, (si_unit, 1.0))


# ---- labels ------------------------------------------------------------------------------------------
def plain(text: str) -> str:
    """``text`` as matplotlib shows it literally: dollar signs escaped, so no mathtext starts."""
    return text.replace("$", r"\$")


@functools.lru_cache(maxsize=1024)
def drawable(text: str) -> bool:
    """Whether matplotlib draws ``text`` (plain, or with ``$...$`` mathtext) without a parse error.

    Mathtext knows only part of LaTeX; an empty string is not drawable (there is nothing to show).
    """
    if not text.strip():
        return False
    if not is_math_text(text):
        return True
    from matplotlib.mathtext import MathTextParser  # deferred: matplotlib's mathtext (~0.1 s), for math labels only

    try:
        MathTextParser("path").parse(text)
    except (ValueError, RecursionError):  # RecursionError: groups nested too deep for its parser
        return False
    return True


def math_symbol(latex: str) -> str:
    """``latex`` (mathtext without the dollars) if matplotlib can draw it, else ``""`` (write the name then).

    Examples
    --------
    >>> math_symbol("K_{f}"), math_symbol(r"\\unknowncommand")
    ('K_{f}', '')
    """
    return latex if latex.strip() and "$" not in latex and drawable(f"${latex}$") else ""


def unit_text(unit: str) -> str:
    """A unit as figures write it: upright, powers raised in Unicode (``kg m^2`` -> ``kg m²``), no mathtext.

    Examples
    --------
    >>> unit_text("kg m^2"), unit_text("1/s^-1")
    ('kg m²', '1/s⁻¹')
    """
    return re.sub(r"\^\{?(-?\d+)\}?", lambda m: m.group(1).translate(SUPERSCRIPT), plain(unit))


# ---- figure specifications ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Mark:
    """An event marked on a curve: ``kind`` (one of :data:`MARK_KINDS`) at time ``t`` [s].

    The mark sits on the displayed curve (its value interpolated at ``t``); a zero point at 0.
    """

    curve: str  # key of FigureSpec.curves
    t: float
    kind: str


@dataclass(frozen=True)
class Zoom:
    """A second panel below the main one: ``curves`` (keys of FigureSpec.curves) at their own scale.

    ``window``: time interval [s] shown (default the whole run).
    """

    curves: tuple[str, ...]
    title: str
    window: tuple[float, float] | None = None


@dataclass(frozen=True)
class Label:
    """A label drawn as mathtext when matplotlib can parse it (:func:`drawable`), else as ``fallback``, shown
    literally. Decided where the figure is drawn (:meth:`shown`): the process that builds the specs never runs
    matplotlib's mathtext parser, the figure workers do (and draw the label with the same parse)."""

    text: str
    fallback: str

    def shown(self) -> str:
        return self.text if drawable(self.text) else plain(self.fallback)


def _shown(label: str | Label) -> str:
    return label.shown() if isinstance(label, Label) else label


@dataclass(frozen=True)
class Mathtext:
    """The labels of a figure as matplotlib mathtext (``$...$``); the plain ones stay for text outputs.

    ``curves`` maps a curve's key to its legend text (keys missing: the key, as plain text). A :class:`Label`
    falls back to plain text where mathtext cannot draw it; :meth:`resolved` gives the text drawn.
    """

    title: str | Label
    ylabel: str | Label
    legend_title: str | Label
    curves: Mapping[str, str | Label] = field(default_factory=dict)

    def resolved(self) -> Mathtext:
        """The labels as drawn: each :class:`Label` as its mathtext or its fallback."""
        return Mathtext(_shown(self.title), _shown(self.ylabel), _shown(self.legend_title),
                        {k: _shown(v) for k, v in self.curves.items()})


@dataclass(frozen=True)
class FigureSpec:
    """One figure: curves sharing an axis. ``curves`` maps a legend label to (values, colour).

    ``title``, ``ylabel``, ``legend_title`` and the curve keys are plain text (file names, the
    report's captions, tests); ``math`` holds what the figure shows instead. ``marks`` are events
    on the curves, ``zoom`` a second panel, ``notes`` lines drawn in the figure, ``reference``
    curves of another run by the same keys (drawn thin and dashed, legend ``reference_label``),
    ``flag`` a red banner over the figure.
    """

    number: int
    slug: str
    title: str
    ylabel: str
    t: np.ndarray
    curves: Mapping[str, tuple[np.ndarray, object]]
    legend_title: str
    short: str = ""  # title on the contact sheet
    math: Mathtext | None = None
    marks: tuple[Mark, ...] = ()
    zoom: Zoom | None = None
    notes: tuple[str, ...] = ()
    reference: Mapping[str, np.ndarray] = field(default_factory=dict)
    reference_label: str = "as derived"
    flag: str | None = None

    @property
    def filename(self) -> str:
        return f"fig{self.number:02d}_{self.slug}"

    def matches_reference(self, rtol: float = 1e-6) -> bool:
        """Every curve equals its reference curve to ``rtol`` of the figure's largest magnitude (far below a
        pixel): the reference run's figure shows the same. False without reference curves."""
        if not self.reference or set(self.reference) != set(self.curves):
            return False
        scale = max(float(np.abs(y).max()) for y, _ in self.curves.values())
        return all(float(np.abs(y - self.reference[k]).max()) <= rtol * scale for k, (y, _) in self.curves.items())

    def mark_y(self, mark: Mark) -> float:
        """Where ``mark`` sits: 0 for a zero point, else the displayed curve interpolated at its time."""
        if mark.kind == "zero":
            return 0.0
        return float(np.interp(mark.t, self.t, self.curves[mark.curve][0]))


def small_curves(curves: Mapping[str, tuple[np.ndarray, object]], fraction: float = ZOOM_FRACTION
                 ) -> tuple[str, ...]:
    """Keys of the curves the main axis hides: largest magnitude below ``fraction`` of the largest curve's.

    Curves that are zero (below 1e-9 of the largest) are left out: at their own scale they would show
    only rounding. Empty when no curve is small or all are.

    Examples
    --------
    >>> import numpy as np
    >>> small_curves({"a": (np.array([0.0, 1.0]), "k"), "b": (np.array([0.0, -0.05]), "k")})
    ('b',)
    """
    size = {k: float(np.max(np.abs(y))) if len(y) else 0.0 for k, (y, _) in curves.items()}
    top = max(size.values(), default=0.0)
    if not np.isfinite(top) or top == 0.0:
        return ()
    small = tuple(k for k, s in size.items() if 1e-9 * top < s < fraction * top)
    big = [k for k, s in size.items() if s >= fraction * top]
    return small if big else ()


def zoom_title(keys: Sequence[str]) -> str:
    """``20, 40 km/h at their own scale``: the keys, a shared last word written once."""
    words = [k.rsplit(" ", 1) for k in keys]
    if len(keys) > 1 and all(len(w) == 2 for w in words) and len({w[1] for w in words}) == 1:
        what = ", ".join(w[0] for w in words) + " " + words[0][1]
    else:
        what = ", ".join(keys)
    return f"{what} at {'its' if len(keys) == 1 else 'their'} own scale"


def auto_zoom(curves: Mapping[str, tuple[np.ndarray, object]], fraction: float = ZOOM_FRACTION) -> Zoom | None:
    """A :class:`Zoom` of :func:`small_curves`, or None when every curve is visible on the main axis."""
    keys = small_curves(curves, fraction)
    return Zoom(keys, zoom_title(keys)) if keys else None


# ---- drawing -----------------------------------------------------------------------------------------
#: Metadata that would make files differ between identical runs.
NO_DATE = {"png": {"Software": None}, "svg": {"Date": None}, "pdf": {"CreationDate": None}}
#: zlib level of PNG figures: 1 costs about half of the default 6 and makes files ~5% larger.
PNG_COMPRESS_LEVEL = 1

# The fixed layout, in inches: margins around the main axes, the zoom panel below it.
WIDTH, HEIGHT, DPI = 7.8, 4.4, 110
LEFT, RIGHT, BOTTOM, TOP = 0.85, 1.7, 0.55, 0.4
BANNER_LINE = 0.22  # per banner line, above the title
ZOOM_GAP, ZOOM_HEIGHT = 0.4, 1.75
LEGEND_LINE = 0.165  # inches per legend entry (8 pt text)
NOTE_WRAP = 30  # characters per note line in the right margin
SUPERSCRIPT = str.maketrans("-0123456789", "\N{SUPERSCRIPT MINUS}⁰¹²³⁴⁵⁶⁷⁸⁹")
#: Of several marks at one time on one curve only the first kind in this order is drawn
#: (an overshoot is the peak beyond the final value: one mark says both).
MARK_PRIORITY = ("zero", "overshoot", "hump", "peak", "settling")


def png_bytes(rgba: np.ndarray, dpi: float) -> bytes:
    """A PNG of an opaque RGBA image (rows, columns, 4): RGB (a quarter less to compress), rows unfiltered, zlib
    level :data:`PNG_COMPRESS_LEVEL`, the resolution and no other metadata.

    Encoded here, not by savefig or Pillow: Pillow tries five row filters per row (adaptive filtering), which made
    it ~14 ms a figure of which ~6 ms are saved, for files ~4% larger; the pixels are the same (a test decodes them).
    """
    h, w = rgba.shape[:2]
    rows = np.empty((h, 1 + 3 * w), dtype=np.uint8)
    rows[:, 0] = 0  # filter type None
    rows[:, 1:].reshape(h, w, 3)[...] = rgba[:, :, :3]

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    per_metre = int(dpi / 0.0254 + 0.5)  # as Pillow writes pHYs
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1))
            + chunk(b"IDAT", zlib.compress(rows.data, PNG_COMPRESS_LEVEL)) + chunk(b"IEND", b""))


def save(fig: Figure, path: Path, fmt: str) -> None:
    """Write ``fig`` deterministically: no dates or software stamps, fixed SVG ids."""
    if fmt == "png":
        agg = _drawing().FigureCanvasAgg
        canvas = fig.canvas if isinstance(fig.canvas, agg) else agg(fig)
        canvas.draw()
        data = png_bytes(np.asarray(canvas.buffer_rgba()), fig.dpi)
        with naming(path), open(path, "wb") as fh:
            fh.write(data)
        return
    with naming(path), matplotlib.rc_context({"svg.hashsalt": "fwsens"}):
        fig.savefig(path, format=fmt, metadata=NO_DATE[fmt])


def visible_marks(spec: FigureSpec) -> tuple[Mark, ...]:
    """The marks drawn: known kinds at finite times in the run, one per curve and time (:data:`MARK_PRIORITY`)."""
    t0, t1 = float(spec.t[0]), float(spec.t[-1])
    tol = 0.5 * float(np.min(np.diff(spec.t))) if len(spec.t) > 1 else 0.0
    kept: list[Mark] = []
    for m in sorted((m for m in spec.marks if m.kind in MARK_PRIORITY and m.curve in spec.curves
                     and t0 <= m.t <= t1), key=lambda m: MARK_PRIORITY.index(m.kind)):
        if not any(k.curve == m.curve and abs(k.t - m.t) <= tol for k in kept):
            kept.append(m)
    return tuple(sorted(kept, key=lambda m: (list(spec.curves).index(m.curve), m.t)))


def decade(lo: float, hi: float) -> int:
    """Power of ten written once in the axis label for limits ``lo, hi`` (0: the numbers read as they are)."""
    top = max(abs(lo), abs(hi))
    if not np.isfinite(top) or top == 0.0:
        return 0
    e = int(np.floor(np.log10(top)))
    return 0 if -2 <= e <= 3 else e


def scaled_label(label: str, exponent: int) -> str:
    """``label`` with 10^exponent put in its unit: ``x [deg]`` -> ``x [10⁻⁴ deg]`` (appended if no unit)."""
    if exponent == 0:
        return label
    power = f"10{str(exponent).translate(SUPERSCRIPT)}"
    head, sep, unit = label.rpartition(" [")
    if sep and unit.endswith("]"):
        return f"{head} [{power} {unit}"
    return f"{label} (×{power})"


class _TickFormat(matplotlib.ticker.Formatter):
    """Tick labels divided by 10^exponent, with as many decimals as the tick spacing needs."""

    def __init__(self) -> None:
        self.exponent = 0
        self.ticks = np.zeros(0)

    def set_locs(self, locs: Sequence[float]) -> None:
        self.ticks = np.asarray(locs, dtype=float)

    def __call__(self, x: float, pos: int | None = None) -> str:
        scale = 10.0 ** self.exponent
        locs = self.ticks / scale
        step = float(np.min(np.abs(np.diff(locs)))) if len(locs) > 1 else 1.0
        digits = 0  # as many as the step has (0.025: 3), so that no two labels round alike
        while digits < 12 and step > 0 and abs(step * 10**digits - round(step * 10**digits)) > 1e-6 * step * 10**digits:
            digits += 1
        text = f"{x / scale:.{digits}f}"
        if float(text) == 0.0:
            text = text.lstrip("-")
        return text.replace("-", "\N{MINUS SIGN}")


class _Canvas:
    """One Figure and its axes for every spec of one shape (zoom panel or not, banner lines).

    Creating the axes (their ticks) costs as much as drawing them, so a canvas is kept and
    cleared between specs: everything a spec adds is removed again, and the axes limits are set
    from the new curves alone. A figure does not depend on the one drawn before it
    (``tests/app/products/test_figures.py`` checks the bytes).
    """

    def __init__(self, zoom: bool, banner: int) -> None:
        w, h = WIDTH, HEIGHT + banner * BANNER_LINE + ((ZOOM_GAP + ZOOM_HEIGHT) if zoom else 0.0)
        mpl = _drawing()
        self.fig = mpl.Figure(figsize=(w, h), dpi=DPI)
        mpl.FigureCanvasAgg(self.fig)  # its own Agg canvas, which :func:`save` draws and reads the pixels of
        self.size = (w, h)
        main_h = HEIGHT - BOTTOM - TOP
        bottom = BOTTOM + ((ZOOM_HEIGHT + ZOOM_GAP) if zoom else 0.0)
        self.ax = self.fig.add_axes((LEFT / w, bottom / h, (w - LEFT - RIGHT) / w, main_h / h))
        self.zoom_ax = (self.fig.add_axes((LEFT / w, BOTTOM / h, (w - LEFT - RIGHT) / w, ZOOM_HEIGHT / h))
                        if zoom else None)
        self.banner_y = [1 - (TOP * 0.1 + (k + 0.5) * BANNER_LINE) / h for k in range(banner)]
        self.formats: dict[int, _TickFormat] = {}
        for ax, bins in zip(self.axes, (7, 5)):
            # at fixed places: the axis would otherwise measure every tick label to place its label
            ax.yaxis.set_label_coords(-0.5 / (w - LEFT - RIGHT), 0.5)
            ax.xaxis.set_label_coords(0.5, -0.28 / ax.get_position().height / h)
            ax.grid(True, lw=0.4, alpha=0.5)
            ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
            ax.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(nbins=bins, steps=[1, 2, 2.5, 5, 10]))
            ax.yaxis.set_major_formatter(fmt := _TickFormat())
            self.formats[id(ax)] = fmt
            ax.tick_params(labelsize=9)
        self.added: list[Any] = []

    @property
    def axes(self) -> list[Axes]:
        return [self.ax] if self.zoom_ax is None else [self.ax, self.zoom_ax]

    def add(self, artist: Any) -> Any:
        self.added.append(artist)
        return artist

    def clear(self) -> None:
        for artist in self.added:
            artist.remove()
        self.added.clear()
        for ax in self.axes:
            ax.set_title("")
            ax.set_title("", loc="left")
            ax.set_xlabel("")
            ax.set_ylabel("")


def _curve_label(math: Mathtext | None, key: str) -> str:
    return _shown(math.curves.get(key, plain(key))) if math else plain(key)


def _plot_curves(canvas: _Canvas, ax: Axes, spec: FigureSpec, keys: Sequence[str], lw: float,
                 marks: Sequence[Mark]) -> None:
    for key in keys:
        y, color = spec.curves[key]
        if key in spec.reference:
            canvas.add(ax.plot(spec.t, spec.reference[key], color=color, lw=0.9, ls=(0, (3, 2)), alpha=0.85,
                               zorder=1.5)[0])
        canvas.add(ax.plot(spec.t, y, color=color, lw=lw, zorder=2)[0])
    lo, hi = ax.get_xlim()
    # all marks of the axes in one collection (one path per mark: its kind's marker): building a
    # collection per kind through Axes.scatter costs more than drawing them
    here = [m for m in marks if m.curve in keys and lo <= m.t <= hi]
    if not here:
        return
    mpl = _drawing()
    paths, sizes, faces, edges, widths = [], [], [], [], []
    for m in here:
        style, color = MARK_STYLES[m.kind], spec.curves[m.curve][1]
        marker = mpl.MarkerStyle(style["marker"])
        paths.append(marker.get_path().transformed(marker.get_transform()))
        sizes.append(style["markersize"] ** 2)
        faces.append("white" if m.kind == "zero" else "none" if m.kind == "settling" else color)
        edges.append(color if m.kind in ("zero", "settling") else style["markeredgecolor"])
        widths.append(style["markeredgewidth"])
    collection = mpl.PathCollection(paths, sizes, offsets=[(m.t, spec.mark_y(m)) for m in here],
                                offset_transform=ax.transData, facecolors=faces, edgecolors=edges,
                                linewidths=widths, zorder=3, clip_on=False)
    collection.set_transform(mpl.IdentityTransform())  # the marker paths are in points, placed at the offsets
    canvas.add(ax.add_collection(collection, autolim=False))


def _limits(spec: FigureSpec, ax: Axes, window: tuple[float, float] | None, keys: Sequence[str]) -> int:
    """Set the axes' limits from ``keys``' curves (and the zero line) alone; returns the label's power of ten."""
    lo, hi = window or (float(spec.t[0]), float(spec.t[-1]))
    ax.set_xlim(lo, hi)
    inside = (spec.t >= lo) & (spec.t <= hi)
    values = [spec.curves[k][0][inside] for k in keys]
    values += [spec.reference[k][inside] for k in keys if k in spec.reference]
    finite = np.concatenate([v[np.isfinite(v)] for v in values] + [np.zeros(1)])
    y0, y1 = float(finite.min()), float(finite.max())
    pad = 0.05 * (y1 - y0) or 1.0
    ax.set_ylim(y0 - pad, y1 + pad)
    return decade(y0 - pad, y1 + pad)


def _legend(canvas: _Canvas, spec: FigureSpec, math: Mathtext | None, marks: Sequence[Mark]) -> float:
    """The legend in the right margin, entry by entry at fixed steps; returns its bottom [figure fraction]."""
    fig, (w, h) = canvas.fig, canvas.size
    x0 = (w - RIGHT + 0.12) / w
    y = canvas.ax.get_position().y1
    step, handle = LEGEND_LINE / h, 0.32 / w

    def text(x: float, line: str) -> None:
        canvas.add(fig.text(x, y - step / 2, line, fontsize=8, va="center", ha="left"))

    title = _shown(math.legend_title) if math else plain(spec.legend_title)
    text(x0, title)
    entries: list[tuple[str, dict[str, Any]]] = [
        (_curve_label(math, k), {"color": c, "lw": 1.6}) for k, (_, c) in spec.curves.items()]
    if spec.reference:
        entries.append((plain(spec.reference_label), {"color": "0.45", "lw": 0.9, "ls": (0, (3, 2))}))
    kinds = {m.kind for m in marks}
    entries += [(MARK_LABELS[k], {"ls": "none", "color": "0.25", "markeredgecolor": "0.25", **MARK_STYLES[k],
                                  **({"markerfacecolor": "white"} if k == "zero" else {})})
                for k in MARK_KINDS if k in kinds]
    line = _drawing().Line2D
    for label, style in entries:
        y -= step
        xs = [x0 + 0.25 * handle, x0 + handle] if style.get("ls") != "none" else [x0 + 0.62 * handle]
        canvas.add(fig.add_artist(line(xs, [y - step / 2] * len(xs), transform=fig.transFigure, **style)))
        text(x0 + 1.2 * handle, label)
    return y - step


def _draw(canvas: _Canvas, spec: FigureSpec, banner: Sequence[str]) -> None:
    ax, zoom = canvas.ax, spec.zoom if canvas.zoom_ax is not None else None
    math = spec.math.resolved() if spec.math else None
    marks = visible_marks(spec)
    zkeys = [k for k in zoom.curves if k in spec.curves] if zoom else []
    # curves shown again below carry their marks there, where they can be read
    window = zoom.window if zoom else None
    main_marks = [m for m in marks if m.curve not in zkeys or window is not None]
    keys = list(spec.curves)
    exponent = _limits(spec, ax, None, keys)
    canvas.formats[id(ax)].exponent = exponent
    _plot_curves(canvas, ax, spec, keys, 1.6, main_marks)
    ax.set_title(f"Fig. {spec.number}: {_shown(math.title) if math else plain(spec.title)}", fontsize=11, pad=7)
    ax.set_ylabel(scaled_label(_shown(math.ylabel) if math else plain(spec.ylabel), exponent))
    bottom_ax = ax
    if zoom is not None and canvas.zoom_ax is not None:
        zax = bottom_ax = canvas.zoom_ax
        z_exponent = _limits(spec, zax, zoom.window, zkeys)
        canvas.formats[id(zax)].exponent = z_exponent
        _plot_curves(canvas, zax, spec, zkeys, 1.3, marks)
        zax.set_title(plain(zoom.title), fontsize=9, loc="left", pad=3)
        # the unit of the main axis (its symbol is there), with the panel's own power of ten
        unit = spec.ylabel.rpartition(" [")[2] if spec.ylabel.endswith("]") else ""
        zax.set_ylabel(scaled_label(f" [{unit_text(unit)}" if unit else "", z_exponent).strip(), fontsize=8)
    ax.tick_params(labelbottom=zoom is None or window is not None)
    bottom_ax.set_xlabel("time $t$ [s]")
    fig = canvas.fig
    w, _ = canvas.size
    bottom = _legend(canvas, spec, math, marks)
    if spec.notes:
        note = "\n".join(textwrap.fill(n, NOTE_WRAP) for n in spec.notes)
        canvas.add(fig.text((w - RIGHT + 0.12) / w, bottom - 0.02, plain(note), fontsize=7.5, va="top", ha="left",
                            linespacing=1.25, bbox={"boxstyle": "round,pad=0.35", "facecolor": "#fff8e1",
                                                    "edgecolor": "0.7", "lw": 0.6}))
    for y, line in zip(canvas.banner_y, banner):
        canvas.add(fig.text(0.5, y, plain(line), color=BANNER_COLOR, fontsize=10, ha="center", va="center",
                            weight="bold"))


def _banner(spec: FigureSpec, suptitle: str | None) -> list[str]:
    return [line for line in dict.fromkeys((suptitle, spec.flag)) if line]


class Renderer:
    """Draws specs on reused canvases, one per shape (second panel or not, banner lines).

    Share one between :func:`write_figures` calls (a study's derived run and its replays): creating a canvas's
    axes costs as much as drawing a figure on them.
    """

    def __init__(self) -> None:
        self._canvases: dict[tuple[bool, int], _Canvas] = {}

    def render(self, spec: FigureSpec, suptitle: str | None = None) -> Figure:
        """The figure of ``spec`` (valid until the next call: the Figure is reused)."""
        banner = _banner(spec, suptitle)
        canvas = self.canvas((spec.zoom is not None, len(banner)))
        canvas.clear()
        _draw(canvas, spec, banner)
        return canvas.fig

    def canvas(self, shape: tuple[bool, int]) -> _Canvas:
        """The canvas of ``shape`` (second panel, banner lines), made on first use."""
        canvas = self._canvases.get(shape)
        if canvas is None:
            canvas = self._canvases[shape] = _Canvas(*shape)
        return canvas


def render(spec: FigureSpec, suptitle: str | None = None) -> Figure:
    """A new Figure of ``spec``; ``suptitle`` (and ``spec.flag``) as a red banner over it."""
    return Renderer().render(spec, suptitle)


def write_figures(specs: Sequence[FigureSpec], directory: Path, formats: Sequence[str], suptitle: str | None = None,
                  progress: Callable[[str], None] | None = None, *, renderer: Renderer | None = None) -> list[str]:
    """Render every spec and save it in every format; returns the file names, in order.

    ``suptitle`` is a red banner over every figure (with each spec's own ``flag``, if different).
    ``renderer``: one to share with other calls (faster; the files are the same).
    """
    names = []
    renderer = renderer or Renderer()
    for spec in specs:
        fig = renderer.render(spec, suptitle)
        for fmt in formats:
            name = f"{spec.filename}.{fmt}"
            save(fig, directory / name, fmt)
            names.append(name)
        if progress:
            progress(spec.filename)
    return names


#: One figure to write: its spec, the directory, and the banner over it (or None).
FigureJob = tuple[FigureSpec, Path, "str | None"]
_WORKER_RENDERER: Renderer | None = None  # a worker's, reused for every job it is given


def figure_workers() -> int:
    """Processes a :class:`FigurePool` uses by default: the CPUs this process may run on, at most 4."""
    return min(4, usable_cpus())


#: What the fork server imports once, before it forks the first worker: every worker then starts with matplotlib's
#: drawing modules imported (~0.5 s of CPU each otherwise), and the server does it while the caller computes.
FORKSERVER_PRELOAD = ("__main__", "matplotlib.backends.backend_agg", "matplotlib.figure", __name__)


def _pool_context() -> Any:
    """How workers start: multiprocessing's forkserver (spawn where there is none), with
    :data:`FORKSERVER_PRELOAD` (it applies when this process's fork server is not started yet). A worker is a
    new process that shares nothing with the caller (fork would hand it the caller's open fonts, which two
    processes reading at once corrupt, and its signal handlers); it shares with the server only modules
    imported, no font opened."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(FORKSERVER_PRELOAD))
    return context


def _worker_init() -> None:
    """A worker's start (the pool's ``initializer``): SIGINT, which a Ctrl-C sends the whole process group, is left
    to the caller, which stops the pool; the worker ends when the caller does, also when it is killed; and it
    imports matplotlib's drawing modules before its first job."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=_end_with, args=(parent.sentinel,), name="fwsens-figures-parent", daemon=True).start()
    _drawing()


def _end_with(sentinel: int) -> None:
    """Kill this process once ``sentinel`` (its parent's) is ready: the parent has ended without stopping the pool
    (SIGKILL), and the worker would otherwise wait for jobs for ever."""
    wait_ready([sentinel])
    os.kill(os.getpid(), signal.SIGKILL)


def _ready() -> None:
    """A job that does nothing: submitted once per worker, it makes the pool start them (:class:`FigurePool`)."""


def _write_spec(spec: FigureSpec, directory: Path, suptitle: str | None, formats: Sequence[str]) -> str:
    """A worker's job: write one figure in every format; returns its name."""
    global _WORKER_RENDERER
    if _WORKER_RENDERER is None:
        _WORKER_RENDERER = Renderer()
    fig = _WORKER_RENDERER.render(spec, suptitle)
    for fmt in formats:
        save(fig, directory / f"{spec.filename}.{fmt}", fmt)
    return spec.filename


def write_jobs(jobs: Sequence[FigureJob], formats: Sequence[str], progress: Callable[[str], None] | None = None,
               workers: int | None = None) -> None:
    """Write many figures, in ``workers`` processes (default :func:`figure_workers`; fewer than 4 figures: in this
    one). Every file is the same as :func:`write_figures` writes (figures do not depend on each other or on the
    order)."""
    with FigurePool(formats, progress, 1 if len(jobs) < 4 else workers) as pool:
        pool.submit(jobs)
        pool.wait()


class FigurePool:
    """Figures written by worker processes while the caller computes what comes next: a
    :class:`concurrent.futures.ProcessPoolExecutor` of ``workers`` processes (default :func:`figure_workers`),
    started and stopped by the ``with`` block.

    :meth:`submit` hands the workers jobs as they become known and returns at once; :meth:`wait` says no more jobs
    come, blocks until every job submitted is written, calling ``progress`` with each figure's name in the order
    submitted (it may be set after entering), and re-raises the first error of a worker, the jobs not started
    dropped. A worker that dies (the OOM killer) is such an error (:class:`concurrent.futures.process.
    BrokenProcessPool`), never a wait for ever. A pool takes no jobs after :meth:`wait` or :meth:`abandon`.

    Leaving the ``with`` block on an exception (an interrupt), or :meth:`abandon`, cancels the jobs not started and
    waits for those being written, so that no worker writes into a directory the caller removes next; every worker
    has ended when it returns. Left normally, the block waits for the jobs as :meth:`wait` does.

    With ``workers`` <= 1 the jobs are written in this process by :meth:`wait`. Every file is the same as
    :func:`write_figures` writes. The workers are new processes (:func:`_pool_context`), so a script that uses a
    pool needs the guard every multiprocessing program needs (``if __name__ == "__main__":``).

    ``warm``: the workers are started on entering, from a thread, while the caller computes the first figures'
    data (the fork server imports the drawing modules once, :data:`FORKSERVER_PRELOAD`, and forks them); otherwise
    they start with the first job.
    """

    def __init__(self, formats: Sequence[str], progress: Callable[[str], None] | None = None,
                 workers: int | None = None, *, warm: bool = False) -> None:
        self.formats = tuple(formats)
        self.progress = progress
        self.workers = figure_workers() if workers is None else workers
        self.warm = warm
        self._executor: ProcessPoolExecutor | None = None
        self._futures: list[Future[str]] = []
        self._serial: list[FigureJob] = []  # with one worker: the jobs wait() writes here
        self._submitted = 0
        self._collected = 0
        self._closed = False  # no more jobs: waited for or stopped
        self._stopped = False
        self._warming: threading.Thread | None = None

    def __enter__(self) -> FigurePool:
        if self.workers > 1:
            self._executor = ProcessPoolExecutor(self.workers, mp_context=_pool_context(), initializer=_worker_init)
            if self.warm:  # started from a thread: starting the fork server and the workers waits (~0.5 s)
                self._warming = threading.Thread(target=self._warm, args=(self._executor,),
                                                 name="fwsens-figures-warm", daemon=True)
                self._warming.start()
        return self

    def _warm(self, executor: ProcessPoolExecutor) -> None:
        try:
            for _ in range(self.workers):  # each job not yet taken makes the executor start one more worker
                executor.submit(_ready)
        except RuntimeError:  # stopped meanwhile, or a worker died (BrokenProcessPool): submit and wait say so
            pass

    def submit(self, jobs: Sequence[FigureJob]) -> None:
        if self._closed:
            raise RuntimeError("FigurePool.submit: the pool was waited for or stopped; it takes no more jobs")
        if self._executor is None:
            self._serial += jobs
            self._submitted += len(jobs)
            return
        try:
            for spec, directory, suptitle in jobs:
                self._futures.append(self._executor.submit(_write_spec, spec, directory, suptitle, self.formats))
                self._submitted += 1
        except BaseException:  # a worker died (BrokenProcessPool), or an interrupt: the pool is of no more use
            self._stop()
            raise

    def wait(self) -> None:
        """Write (one worker) or wait for every job submitted; no more come. Raises the first error, in the order
        submitted, after stopping the pool."""
        if self._stopped and self._collected < self._submitted:
            raise RuntimeError(f"FigurePool.wait: the pool was stopped with {self._submitted - self._collected} "
                               "figure(s) not waited for")
        self._closed = True
        try:
            if self._serial:
                jobs, self._serial = self._serial, []
                renderer = Renderer()
                for spec, directory, suptitle in jobs:
                    write_figures([spec], directory, self.formats, suptitle, renderer=renderer)
                    self._done(spec.filename)
            for future in self._futures[self._collected:]:
                self._done(future.result())
        except BaseException:  # a worker's error, or an interrupt: the jobs not started are dropped
            self._stop()
            raise

    def abandon(self) -> None:
        """Stop as on an error: jobs not started are dropped, those being written waited for."""
        self._stop()

    def _done(self, name: str) -> None:
        self._collected += 1
        if self.progress:
            self.progress(name)

    def _stop(self) -> None:
        """Drop the jobs not started and wait for those being written (they cannot be cancelled) and the workers'
        end."""
        self._closed = self._stopped = True
        self._serial = []
        warming, self._warming = self._warming, None
        executor, self._executor = self._executor, None
        if executor is not None:
            for future in self._futures:
                future.cancel()
            executor.shutdown(wait=True, cancel_futures=True)
        if warming is not None:  # its submits came before the shutdown (their workers are stopped) or were refused
            warming.join()

    def __exit__(self, exc_type: object, *rest: object) -> None:
        try:
            if exc_type is None and not self._stopped:
                self.wait()
        finally:
            self._stop()


def bode(response: FrequencyResponse, title: str, units: Mapping[str, str]) -> Figure:
    """Bode diagram of every output of a frequency response (the first frequency, 0 rad/s, is left out)."""
    fig = _drawing().Figure(figsize=(8.0, 6.0), dpi=110, layout="constrained")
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
