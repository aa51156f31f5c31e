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
import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import matplotlib.ticker
import numpy as np

from fwsens.units import DEG

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from fwsens.analysis.frequency import FrequencyResponse

# Figure objects, never pyplot: no backend or global state is touched. The drawing modules (axes, figure, Agg;
# ~0.3 s) are imported where a figure is drawn or a FigurePool starts (:func:`_drawing`), not with this module: a
# command that computes figure data, or none, does not load them.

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
    from types import SimpleNamespace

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
    from matplotlib.cbook import is_math_text

    if not text.strip():
        return False
    if not is_math_text(text):
        return True
    pieces = [p for p in _split_math(text) if p.startswith("$") and p.endswith("$") and len(p) > 1]
    if len(pieces) != 1 or pieces[0] != text:
        # only a $...$ piece can fail, and mathtext parses each on its own (its plain text around it costs
        # ~0.5 ms a character and cannot fail): the pieces, each parsed once however many labels share it
        return all(drawable(p) for p in pieces)
    if _plain_math(text[1:-1]):
        return True
    from matplotlib.mathtext import MathTextParser  # ~0.1 s to import: only for what _plain_math cannot tell

    try:
        MathTextParser("path").parse(text)
    except ValueError:
        return False
    return True


#: The commands :func:`_plain_math` accepts: the Greek letters, the partial sign and the thin space, each of which
#: mathtext knows (a test parses every one).
PLAIN_MATH_COMMANDS = frozenset((
    "alpha beta gamma delta epsilon varepsilon zeta eta theta vartheta iota kappa lambda mu nu xi pi rho sigma tau "
    "upsilon phi varphi chi psi omega Gamma Delta Theta Lambda Xi Pi Sigma Upsilon Phi Psi Omega partial").split()
    + [","])
#: Deepest nesting of groups :func:`_plain_math` accepts (mathtext parses 20 and fails on 100).
PLAIN_MATH_DEPTH = 8
_PLAIN_MATH_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 ,./+-()")


def _plain_math(body: str) -> bool:
    """True if the mathtext ``body`` (without the dollars) is certain to parse: letters, digits, spaces and
    ``,./+-()``, the commands of :data:`PLAIN_MATH_COMMANDS`, ``{...}`` groups of the same (not blank, nested at
    most :data:`PLAIN_MATH_DEPTH` deep), and after a letter, digit, command or group at most one subscript and one
    superscript, each a letter, digit, command (not the thin space) or group; not blank. False says nothing:
    :func:`drawable` then asks mathtext (a parse costs ~5 ms, the first ~0.2 s: building its grammar). A model's
    symbols (``K_{f}``, ``\\partial \\beta/\\partial m``) are of this kind."""
    n = len(body)
    depth = [0]  # groups open: mathtext's parser recurses, and fails on deep nesting

    def atom(i: int) -> int:  # the end of the atom at i (a character, command or group), or -1
        if i >= n:
            return -1
        c = body[i]
        if c == "\\":
            j = i + 1
            while j < n and body[j].isascii() and body[j].isalpha():
                j += 1
            if j == i + 1 and j < n:  # a one-character command: \,
                j += 1
            return j if body[i + 1:j] in PLAIN_MATH_COMMANDS else -1
        if c == "{":
            if depth[0] >= PLAIN_MATH_DEPTH:
                return -1
            depth[0] += 1
            j = sequence(i + 1)
            depth[0] -= 1
            return j + 1 if j > i + 1 and j < n and body[j] == "}" and body[i + 1:j].strip() else -1
        return i + 1 if c in _PLAIN_MATH_CHARS else -1

    def sequence(i: int) -> int:  # the end of the items from i (at a closing brace or the end), or -1
        while i < n and body[i] != "}":
            scriptable = body[i] not in " ,./+-()" and not body.startswith("\\,", i)
            j = atom(i)
            if j < 0:
                return -1
            seen = set()
            while j < n and body[j] in "_^":
                script = body[j + 1:j + 2]
                if not scriptable or body[j] in seen or not (script.isalnum() or script == "{"
                                                            or (script == "\\" and body[j + 2:j + 3].isalpha())):
                    return -1
                seen.add(body[j])
                j = atom(j + 1)
                if j < 0:
                    return -1
            i = j
        return i

    return bool(body.strip()) and sequence(0) == n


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
    import re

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
class Mathtext:
    """The labels of a figure as matplotlib mathtext (``$...$``); the plain ones stay for text outputs.

    ``curves`` maps a curve's key to its legend text (keys missing: the key, as plain text).
    """

    title: str
    ylabel: str
    legend_title: str
    curves: Mapping[str, str] = field(default_factory=dict)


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
    import struct
    import zlib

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
    from fwsens.app.io.outputs import naming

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


def _split_math(text: str) -> list[str]:
    """``text`` cut at its mathtext: plain and ``$...$`` pieces in turn (escaped dollars stay plain)."""
    pieces, current, math = [], "", False
    i = 0
    while i < len(text):
        c = text[i]
        if c == "\\" and i + 1 < len(text) and text[i + 1] == "$":
            current += "\\$"
            i += 2
            continue
        if c == "$":
            if math:
                pieces.append(f"${current}$")
            elif current:
                pieces.append(current)
            current, math = "", not math
        else:
            current += c
        i += 1
    if current:
        pieces.append(f"${current}$" if math else current)
    return pieces


class _Canvas:
    """One Figure and its axes for every spec of one shape (zoom panel or not, banner lines).

    Creating the axes (their ticks) costs as much as drawing them, so a canvas is kept and
    cleared between specs: everything a spec adds is removed again, and the axes limits are set
    from the new curves alone. A figure does not depend on the one drawn before it
    (``tests/test_plots.py`` checks the bytes).
    """

    def __init__(self, zoom: bool, banner: int) -> None:
        w, h = WIDTH, HEIGHT + banner * BANNER_LINE + ((ZOOM_GAP + ZOOM_HEIGHT) if zoom else 0.0)
        mpl = _drawing()
        self.fig = mpl.Figure(figsize=(w, h), dpi=DPI)
        # its own Agg canvas: savefig would make a new one per call, and with it a new renderer, whose
        # caches of text metrics and parsed mathtext would start empty for every figure
        mpl.FigureCanvasAgg(self.fig)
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
            ax.set_title("", loc="left")
            ax.set_xlabel("")
            ax.set_ylabel("")


def _curve_label(spec: FigureSpec, key: str) -> str:
    return spec.math.curves.get(key, plain(key)) if spec.math else plain(key)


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


def _title(canvas: _Canvas, ax: Axes, text: str) -> None:
    """The title centred over ``ax``, drawn piece by piece: only its ``$...$`` pieces go through mathtext,
    which costs ~0.5 ms a character, plain text included."""
    fig = canvas.fig
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    pos = ax.get_position()
    pieces = [fig.text(0, 0, p, fontsize=11, ha="left", va="baseline") for p in _split_math(text)]
    widths = [p.get_window_extent(renderer).width for p in pieces]
    w_px, h_px = fig.bbox.width, fig.bbox.height
    x = (pos.x0 + pos.x1) / 2 * w_px - sum(widths) / 2
    y = pos.y1 + 7 / 72 * fig.dpi / h_px
    for piece, width in zip(pieces, widths):
        piece.set_position((x / w_px, y))
        canvas.add(piece)
        x += width


def _legend(canvas: _Canvas, spec: FigureSpec, marks: Sequence[Mark]) -> float:
    """The legend in the right margin, entry by entry at fixed steps; returns its bottom [figure fraction]."""
    fig, (w, h) = canvas.fig, canvas.size
    x0 = (w - RIGHT + 0.12) / w
    y = canvas.ax.get_position().y1
    step, handle = LEGEND_LINE / h, 0.32 / w

    def text(x: float, line: str) -> None:
        canvas.add(fig.text(x, y - step / 2, line, fontsize=8, va="center", ha="left"))

    title = spec.math.legend_title if spec.math else plain(spec.legend_title)
    text(x0, title)
    entries: list[tuple[str, dict[str, Any]]] = [
        (_curve_label(spec, k), {"color": c, "lw": 1.6}) for k, (_, c) in spec.curves.items()]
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
    ax, math, zoom = canvas.ax, spec.math, spec.zoom if canvas.zoom_ax is not None else None
    marks = visible_marks(spec)
    zkeys = [k for k in zoom.curves if k in spec.curves] if zoom else []
    # curves shown again below carry their marks there, where they can be read
    window = zoom.window if zoom else None
    main_marks = [m for m in marks if m.curve not in zkeys or window is not None]
    keys = list(spec.curves)
    exponent = _limits(spec, ax, None, keys)
    canvas.formats[id(ax)].exponent = exponent
    _plot_curves(canvas, ax, spec, keys, 1.6, main_marks)
    _title(canvas, ax, f"Fig. {spec.number}: {math.title if math else plain(spec.title)}")
    ax.set_ylabel(scaled_label(math.ylabel if math else plain(spec.ylabel), exponent))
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
    bottom = _legend(canvas, spec, marks)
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


#: What matplotlib reads from a font's tables for every line of text it lays out (``Text._get_layout``), in its
#: order of preference: (table, line gap, ascent, descent).
_FONT_HEIGHT_TABLES = (("OS/2", "sTypoLineGap", "sTypoAscender", "sTypoDescender"),
                       ("hhea", "lineGap", "ascent", "descent"))


def _cache_font_heights(agg: Any) -> None:
    """Give an Agg renderer the font height metrics that ``Text._get_layout`` asks a renderer for first
    (``_get_font_height_metrics``, which only the PDF and PS renderers have), computed as it computes them without
    one but once per font and size: it otherwise looks the font up and reads its tables for every tick label, legend
    entry and title piece of every figure (~7 ms a figure). The figures are the same (a test compares the pixels with
    a renderer without it)."""
    from matplotlib.font_manager import fontManager, get_font

    if hasattr(agg, "_get_font_height_metrics"):
        return
    dpi = agg.dpi
    cache: dict[Any, tuple[float | None, float | None, float | None]] = {}

    def metrics(prop: Any) -> tuple[float | None, float | None, float | None]:
        key = prop.copy()  # matplotlib keys its own caches by a copy: the properties are mutable
        found = cache.get(key)
        if found is None:
            found = (None, None, None)  # matplotlib then measures "lp" itself
            font = get_font(fontManager._find_fonts_by_props(prop))
            for table_name, gap, ascent, descent in _FONT_HEIGHT_TABLES:
                table: Any = font.get_sfnt_table(table_name)  # type: ignore[call-overload]  # names from a tuple
                if table is None:
                    continue
                head = font.get_sfnt_table("head")
                if head is None:  # no header table: matplotlib measures the text itself
                    break
                scale = 1 / head["unitsPerEm"] * prop.get_size_in_points() * dpi / 72
                found = (table[ascent] * scale, -table[descent] * scale, table[gap] * scale)
                break
            cache[key] = found
        return found

    agg._get_font_height_metrics = metrics


#: matplotlib versions whose Agg text drawing :func:`_cache_glyphs` mirrors (glyph by glyph, since 3.11); on others
#: the figures are drawn without the cache (the same figures, ~25 % more CPU).
GLYPH_CACHE_MATPLOTLIB = ("3.11",)


def _cache_glyphs(agg: Any) -> bool:
    """Give an Agg renderer caches of what it computes again for every text of every figure: the layout of a string
    (the shaping of its glyphs, ``FT2Font._layout``, ~0.4 ms a string) and the bitmap of a glyph at a sub-pixel
    offset (``FT2Font._render_glyph``). Tick labels, legend entries and axis labels repeat across the figures,
    mostly at the same places, so most of their glyphs are drawn from the cache (~25 % of a figure's CPU).

    A glyph's bitmap depends on its font, size, resolution, rotation, rendering mode and the fractional part of its
    position in 1/64 pixel (FreeType's 26.6 units): moved by whole pixels it is the same bitmap, moved (the
    rasteriser works relative to the outline's pixel box). The glyphs are drawn as matplotlib 3.11 draws them
    (``RendererAgg._draw_text_glyphs_and_boxes``), boxes (mathtext's rules) by matplotlib itself. A test compares
    the pixels of every study figure with a renderer without the caches. False where the matplotlib version is not
    one whose drawing this mirrors (:data:`GLYPH_CACHE_MATPLOTLIB`)."""
    import math

    from matplotlib.backends import backend_agg
    from matplotlib.ft2font import RenderMode

    version = ".".join(matplotlib.__version__.split(".")[:2])
    if version not in GLYPH_CACHE_MATPLOTLIB or "_draw_text_glyphs_and_boxes" in vars(agg):
        return False
    original_text, original_glyphs = agg.draw_text, agg._draw_text_glyphs_and_boxes
    layouts: dict[Any, Any] = {}
    bitmaps: dict[Any, tuple[Any, int, int]] = {}

    def draw_text(gc: Any, x: float, y: float, s: str, prop: Any, angle: float, ismath: Any = False,
                  mtext: Any = None) -> None:
        if ismath:
            return original_text(gc, x, y, s, prop, angle, ismath, mtext)
        flags = backend_agg.get_hinting_flag()
        features = mtext.get_fontfeatures() if mtext is not None else None
        language = mtext.get_language() if mtext is not None else None
        key = (s, prop.copy(), flags, None if features is None else tuple(features), language, agg.dpi)
        items = layouts.get(key)
        if items is None:
            font = agg._prepare_font(prop)
            items = layouts[key] = tuple((item.ft_object, item.glyph_index, item.x, item.y) for item in font._layout(
                s, flags=flags, features=features, language=language))
        size = prop.get_size_in_points()
        glyphs_and_boxes(gc, x, y, angle, ((font, size, index, 0, 1, dx, dy) for font, index, dx, dy in items), [])
        return None

    def glyphs_and_boxes(gc: Any, x: float, y: float, angle: float, glyphs: Any, boxes: Any) -> None:
        cos = math.cos(math.radians(angle))
        sin = math.sin(math.radians(angle))
        flags = backend_agg.get_hinting_flag()
        antialiased = gc.get_antialiased()
        height = agg.height
        for font, size, glyph_index, slant, extend, dx, dy in glyphs:  # dy is upwards
            matrix = (0x10000 * np.array([[cos, -sin], [sin, cos]]) @ [[extend, extend * slant], [0, 1]]
                      ).round().astype(int)
            tx = round(0x40 * (x + dx * cos - dy * sin))
            ty = round(0x40 * (height - y + dx * sin + dy * cos))  # FreeType's y is upwards
            key = (font, size, agg.dpi, glyph_index, flags, antialiased, matrix.tobytes(), tx & 63, ty & 63)
            hit = bitmaps.get(key)
            if hit is None:
                font.set_size(size, agg.dpi)
                font._set_transform(matrix, [tx, ty])
                bitmap = font._render_glyph(glyph_index, flags, RenderMode.NORMAL if antialiased else RenderMode.MONO)
                buffer = bitmap.buffer
                if not antialiased:
                    buffer *= 0xff
                hit = bitmaps[key] = (buffer, bitmap.left - (tx >> 6), bitmap.top - (ty >> 6))
            buffer, left, top = hit
            # draw_text_image's y is downwards and the bitmap's bottom side
            agg._renderer.draw_text_image(buffer, left + (tx >> 6), int(height) - (top + (ty >> 6)) + buffer.shape[0],
                                          0, gc)
        boxes = list(boxes)
        if boxes:
            original_glyphs(gc, x, y, angle, (), boxes)

    agg.draw_text = draw_text
    agg._draw_text_glyphs_and_boxes = glyphs_and_boxes
    agg.fwsens_text_caches = (layouts, bitmaps)  # they hold fonts: a forked process clears them (_forget_fonts)
    return True


class Renderer:
    """Draws specs on reused canvases, one per shape (second panel or not, banner lines).

    Share one between :func:`write_figures` calls (a study's derived run and its replays): its
    canvases keep the parsed mathtext and text metrics of the labels they have drawn.
    """

    def __init__(self, glyph_cache: bool = True) -> None:
        self._canvases: dict[tuple[bool, int], _Canvas] = {}
        self._mathtext: Any = None
        self.glyph_cache = glyph_cache  # False: matplotlib lays out and renders every glyph itself (the same pixels)

    def _share_mathtext(self, canvas: _Canvas) -> None:
        """One mathtext parser (and cache) for every canvas: a replay's figure, on a canvas with a banner, has the
        labels of the derived run's, parsed once (~5 ms each); the parse does not depend on the canvas."""
        agg = canvas.fig.canvas.get_renderer()  # type: ignore[attr-defined]
        if not hasattr(agg, "mathtext_parser"):
            return
        if self._mathtext is None:
            self._mathtext = agg.mathtext_parser
            parse = getattr(type(self._mathtext)._parse_cached, "__wrapped__", None)
            if parse is not None:  # matplotlib's cache holds 50 parses for all parsers: a figure has ~4 of its own
                self._mathtext._parse_cached = functools.lru_cache(512)(functools.partial(parse, self._mathtext))
        agg.mathtext_parser = self._mathtext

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
            self._share_mathtext(canvas)
            _cache_font_heights(canvas.fig.canvas.get_renderer())  # type: ignore[attr-defined]
            if self.glyph_cache:
                _cache_glyphs(canvas.fig.canvas.get_renderer())  # type: ignore[attr-defined]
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
_JOBS: Sequence[FigureJob] = ()  # the jobs of write_jobs, inherited by its forked workers (nothing is pickled)
_WORKER_RENDERER: Renderer | None = None


def _worker_init(pooled: bool = False) -> None:
    """Workers leave signals to the parent, which stops the pool and removes the partial output (``pooled``: also
    SIGTERM and SIGHUP, whose handlers a :class:`FigurePool` worker inherits from the command by the fork, and the
    worker dies with its parent)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP") if pooled else ():
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    if pooled:
        _die_with_parent()


def _die_with_parent() -> None:
    """Linux: this process is killed when its parent dies (a pooled worker ignores SIGTERM and SIGHUP, and would
    otherwise wait forever on its queue after the command was killed with SIGKILL)."""
    import ctypes
    import os
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    import multiprocessing

    parent = multiprocessing.parent_process()
    # the parent died before the call: nobody would send it (an orphan's new parent is init or a subreaper)
    if parent is not None and os.getppid() != parent.pid:
        os._exit(1)


def _warm_up() -> None:
    """What a worker's first figure costs beyond the others (~0.5 s of CPU), paid before any job arrives: the drawing
    modules, the fonts, the mathtext grammar, a canvas of either common shape (with and without the second panel)
    and the lazy parts of drawing on it, by drawing a made-up figure with every kind of mark, a legend and mathtext
    labels on each. A figure does not depend on what was drawn before it (``tests/test_plots.py`` compares the bytes
    of figures drawn on a reused canvas with those of a new one), so neither does it on this."""
    renderer = _worker_renderer()
    for spec in _warm_up_specs():
        fig = renderer.render(spec)
        fig.canvas.draw()  # type: ignore[attr-defined]
        png_bytes(np.asarray(fig.canvas.buffer_rgba()), fig.dpi)  # type: ignore[attr-defined]


def _warm_up_specs() -> list[FigureSpec]:
    """The made-up figures of :func:`_warm_up`: every kind of mark, a legend, mathtext labels, either shape."""
    t = np.linspace(0.0, 3.0, 31)
    curves = {f"{v} km/h": (np.sin((k + 1) * t) * 10.0 ** -k, speed_color(v)) for k, v in enumerate((20, 60, 120))}
    marks = tuple(Mark(key, 0.3 * (k + 1), kind) for k, key in enumerate(curves) for kind in MARK_KINDS)
    math = Mathtext(r"sensitivity $\partial \beta/\partial K_{f}$", r"$\partial r/\partial m$ [deg/s]",
                    r"speed $v$")
    return [FigureSpec(0, "warm-up", "warm-up", "y", t, curves, "speed", math=math, marks=marks, zoom=zoom)
            for zoom in (None, Zoom(tuple(curves)[1:], "smaller curves"))]


def _worker_renderer() -> Renderer:
    global _WORKER_RENDERER
    if _WORKER_RENDERER is None:
        _WORKER_RENDERER = Renderer()
    return _WORKER_RENDERER


def _write_job(k: int, formats: Sequence[str]) -> str:
    spec, directory, suptitle = _JOBS[k]
    return _write_spec(spec, directory, suptitle, formats)


def _write_spec(spec: FigureSpec, directory: Path, suptitle: str | None, formats: Sequence[str]) -> str:
    fig = _worker_renderer().render(spec, suptitle)
    for fmt in formats:
        save(fig, directory / f"{spec.filename}.{fmt}", fmt)
    return spec.filename


def figure_workers() -> int:
    """Processes :func:`write_jobs` uses: the CPUs this process may run on (at most 4), 1 where fork is unavailable
    or unsafe (not Linux)."""
    import os
    import sys

    if sys.platform != "linux":
        return 1
    return max(1, min(4, len(os.sched_getaffinity(0))))


def write_jobs(jobs: Sequence[FigureJob], formats: Sequence[str], progress: Callable[[str], None] | None = None,
               workers: int | None = None) -> None:
    """Write many figures, in ``workers`` processes (default :func:`figure_workers`): rendering is CPU-bound
    Python, one process per core. Every file is the same as :func:`write_figures` writes (figures do not depend
    on each other or on the order)."""
    global _JOBS
    workers = figure_workers() if workers is None else workers
    if workers <= 1 or len(jobs) < 4:
        renderer = Renderer()
        for spec, directory, suptitle in jobs:
            write_figures([spec], directory, formats, suptitle, progress, renderer=renderer)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from itertools import repeat

    _JOBS = jobs
    try:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                                 initializer=_worker_init) as pool:
            for name in pool.map(_write_job, range(len(jobs)), repeat(formats)):
                if progress:
                    progress(name)
    finally:
        _JOBS = ()


class FigurePool:
    """Figures written by worker processes while the caller computes what comes next.

    :meth:`submit` hands the workers jobs as they become known (pickled) and returns at once; :meth:`wait` says no
    more jobs come, blocks until every job submitted is written and re-raises a worker's error (a pool takes no jobs
    after it). Leaving the ``with`` block on an exception (an interrupt) drops the jobs not started and waits for
    those being written, so that no worker writes into a directory the caller removes next. A worker that dies (the
    OOM killer) is an error, never a wait for ever: the others are killed. With ``workers`` <= 1
    (:func:`figure_workers`: not Linux) the jobs are written in this process by :meth:`wait`. Every file is the same
    as :func:`write_figures` writes.

    The workers: one process forked on entering the block (the leader), which forks the others from itself once
    it is ready, and then writes figures beside them. ``warm``: the leader is forked before the caller has imported
    what it computes with; it imports the drawing modules and pays the first figure's extra cost
    (:func:`_warm_up`) on a core the caller leaves idle meanwhile, and the others inherit all of it by the fork
    (~1 s of CPU paid once instead of once per worker); the caller never imports the drawing modules. Without it
    they are imported here before the fork (the right choice when the figures' data is already computed).
    ``progress`` is called with each figure's name, in the order submitted, as :meth:`wait` collects it (it may be
    set after entering).
    """

    def __init__(self, formats: Sequence[str], progress: Callable[[str], None] | None = None,
                 workers: int | None = None, *, warm: bool = False) -> None:
        self.formats = tuple(formats)
        self.progress = progress
        self.workers = figure_workers() if workers is None else workers
        self.warm = warm
        self._leader: Any = None
        self._followers: list[int] = []  # the pids of the workers the leader forked (known once it says them)
        self._submitted = 0
        self._collected = 0
        self._done: dict[int, str] = {}
        self._closed = False
        self._broken: str | None = None  # why the workers cannot finish (one died)
        self._ended: set[Any] = set()  # the pipes whose writers have all closed
        self._serial: list[FigureJob] = []

    def __enter__(self) -> FigurePool:
        if self.workers > 1:
            import multiprocessing

            if not self.warm:
                # the drawing modules imported once, before the fork: imported by the workers after it (while this
                # process computes), they took ~0.35 s of CPU there for ~0.3 s less here before the first figure
                _drawing()
            context = multiprocessing.get_context("fork")
            # jobs: a Queue, whose feeder thread lets submit return at once (18 specs are ~300 kB, a pipe holds
            # 64 kB); results: a SimpleQueue this process alone reads; status: the leader alone writes it (the
            # workers it forked, and their deaths: a dead worker may hold the queues' locks)
            self._jobs, self._results = context.Queue(), context.SimpleQueue()
            self._status, status = context.Pipe(duplex=False)
            self._cancelled = context.RawValue("b", 0)
            self._leader = context.Process(target=_lead, name="fwsens-figures", args=(
                self._jobs, self._results, status, self._cancelled, self.formats, self.workers, self.warm))
            import signal

            # a signal during the fork would run the caller's handler in the leader before it ignores signals
            # (or in the fork hooks of this process): held until the leader is started, in both
            held = signal.pthread_sigmask(signal.SIG_BLOCK, _pool_signals())
            try:
                self._leader.start()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, held)
            status.close()
            # the workers' ends only: a worker killed in the middle of a result then ends the read (EOF)
            self._results._writer.close()  # type: ignore[attr-defined]
            self._leader_end = _process_end(self._leader)
        return self

    def submit(self, jobs: Sequence[FigureJob]) -> None:
        import pickle

        if self._closed:
            raise RuntimeError("FigurePool.submit: the pool was waited for or stopped; it takes no more jobs")
        if self._leader is None:
            self._serial += jobs
            return
        for spec, directory, suptitle in jobs:
            # pickled here: a job that does not pickle is this call's error (the queue's thread would only print it)
            self._jobs.put(pickle.dumps((self._submitted, spec, directory, suptitle), pickle.HIGHEST_PROTOCOL))
            self._submitted += 1

    def processes(self) -> list[int]:
        """The pids of the worker processes known so far (the leader, then those it forked)."""
        leader = [] if self._leader is None or self._leader.pid is None else [self._leader.pid]
        return leader + self._followers

    def wait(self) -> None:
        if self._serial:
            jobs, self._serial = self._serial, []
            write_jobs(jobs, self.formats, self.progress, workers=1)
        self._close()
        if self._leader is None and self._collected < self._submitted:
            raise RuntimeError(f"FigurePool.wait: the pool was stopped with {self._submitted - self._collected} "
                               "figure(s) not written")
        while self._collected < self._submitted:
            if not self._receive(block=True):
                missing = self._submitted - self._collected - len(self._done)
                raise RuntimeError(f"figure workers ended (exit code {self._leader.exitcode}) with {missing} "
                                   "figure(s) not written")
            while self._collected in self._done:
                name = self._done.pop(self._collected)
                self._collected += 1
                if self.progress:
                    self.progress(name)

    def abandon(self) -> None:
        """Stop as on an error: jobs not started are dropped, those being written waited for; with none submitted,
        the workers are killed at once (a command that fails before its first figure)."""
        self.__exit__(RuntimeError)

    def _close(self) -> None:
        """No more jobs: each worker leaves once it finds the queue empty."""
        if not self._closed and self._leader is not None:
            for _ in range(self.workers):
                self._jobs.put(None)
        self._closed = True

    def _receive(self, block: bool) -> bool:
        """Take one message of the workers; False when none is waiting (``block``: and the leader has ended). A
        worker's error is raised here, and so is a worker's death."""
        from multiprocessing.connection import wait

        reader = self._results._reader  # type: ignore[attr-defined]
        ready = wait([c for c in (self._status, reader) if c not in self._ended] + [self._leader_end],
                     None if block else 0)
        if self._status in ready:
            try:
                said = self._status.recv()
            except EOFError:  # the leader has ended: its end of the pipe closed
                self._ended.add(self._status)
            else:
                if isinstance(said, list):
                    self._followers += said
                    return True
                self._broken = f"a figure worker (pid {said[0]}) ended with exit code {said[1]}"
                raise RuntimeError(self._broken)
        if reader in ready:
            try:
                k, value, error = self._results.get()
            except EOFError:  # every worker has ended: nothing more comes
                self._ended.add(reader)
                block = True  # the leader has ended, or ends now: how, below
            except OSError:  # every worker has ended, one in the middle of a result
                self._ended.add(reader)
                self._leader.join()
                self._broken = f"figure workers ended (exit code {self._leader.exitcode}) in the middle of a result"
                raise RuntimeError(self._broken) from None
            else:
                if error is not None:
                    raise _unpickled(*error)
                self._done[k] = value
                return True
        if block or self._leader.exitcode is not None:
            self._leader.join()
            code = self._leader.exitcode
            if code and self._broken is None:  # said once
                self._broken = f"the figure worker (pid {self._leader.pid}) ended with exit code {code}"
                if not self._cancelled.value:
                    raise RuntimeError(self._broken)
        return False

    def _kill(self) -> None:
        """Kill the workers: the leader, and those it forked (they would die with it, PR_SET_PDEATHSIG, but the kill
        does not depend on that)."""
        import os
        import signal

        self._leader.kill()
        self._leader.join()
        for pid in self._followers:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:  # gone
                pass

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if self._leader is None:
            if exc_type is not None:  # one process: the jobs not written are dropped
                self._serial, self._closed = [], True
            return
        leader, failed, said = self._leader, exc_type is not None, self._broken is not None
        if failed:
            self._cancelled.value = 1  # jobs not started are dropped: a worker takes them off the queue unread
        if (failed and not self._submitted) or said:
            # nothing submitted (an interrupt while the caller imports or computes its first run): the workers have
            # nothing to finish, so they are killed (they ignore SIGTERM) instead of waited for through the warm-up
            # (~1 s); a worker died (raised already): the others may wait for ever on a lock it held. Those the
            # leader forked die with it (PR_SET_PDEATHSIG).
            self._kill()
            self._closed = True
        error: Exception | None = None
        try:
            self._close()
            while True:  # what the workers still say, until the leader has ended
                try:
                    if not self._receive(block=True):
                        break
                except Exception as e:  # noqa: BLE001 (raised once the workers have ended, unless leaving on one)
                    error = error or e
                    if leader.exitcode is not None:  # what more it said does not change the outcome
                        break
                    if self._broken:
                        self._kill()
            missing = self._submitted - self._collected - len(self._done)
            if not error and missing and not self._cancelled.value:
                error = RuntimeError(f"figure workers ended (exit code {leader.exitcode}) with {missing} figure(s) "
                                     "not written")
        finally:
            self._leader = None
            self._jobs.cancel_join_thread()  # the workers are gone: what was not read will not be
            self._jobs.close()
            self._results.close()
            self._status.close()
            if isinstance(self._leader_end, int):
                import os

                os.close(self._leader_end)
            for pid in self._followers:  # ended with the leader: it waits for them, or they die with it
                _reap(pid)
        if error is not None and not failed and not said:
            raise error


def _reap(pid: int) -> None:
    """Wait until process ``pid`` (a worker the leader forked, not a child of this process) has ended (at most
    ~1 s: it ends with the leader)."""
    import time

    for _ in range(200):
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X"):
                    return
        except OSError:  # gone
            return
        time.sleep(0.005)


def _lead(jobs: Any, results: Any, status: Any, cancelled: Any, formats: Sequence[str], workers: int,
          warm: bool) -> None:
    """The leader of a :class:`FigurePool`: warms up (``warm``), forks the other workers, says their pids, watches
    them (a death goes to ``status``), writes figures beside them, then waits for them."""
    import multiprocessing
    import signal
    import threading

    _worker_init(pooled=True)  # the signals the caller held during the fork are ignored here before they arrive
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _pool_signals())
    if warm:
        try:
            _warm_up()
        except Exception:  # noqa: BLE001 (only a head start: the first real figure meets any such error itself)
            pass
    if cancelled.value:  # left on an error while this warmed up: nothing to write, no one to fork
        return
    context = multiprocessing.get_context("fork")
    followers = [context.Process(target=_follow, name="fwsens-figures", args=(jobs, results, cancelled, formats))
                 for _ in range(workers - 1)]
    for process in followers:
        process.start()
    status.send([p.pid for p in followers])
    threading.Thread(target=_watch, args=(followers, status), daemon=True).start()
    _serve(jobs, results, cancelled, formats)
    for process in followers:
        process.join()


def _watch(followers: list[Any], status: Any) -> None:
    """A thread of the leader: say each worker it forked that ends other than by leaving the queue (a kill)."""
    from multiprocessing.connection import wait

    running = {p.sentinel: p for p in followers}
    while running:
        for sentinel in wait(list(running)):
            process = running.pop(sentinel)  # type: ignore[call-overload]
            process.join()
            if process.exitcode:
                status.send((process.pid, process.exitcode))
                # the others may wait for ever on a lock it held, or the caller on the rest of its result: the
                # leader ends, and those it forked with it (their ends of the queues close)
                import os
                import signal

                os.kill(os.getpid(), signal.SIGKILL)


def _follow(jobs: Any, results: Any, cancelled: Any, formats: Sequence[str]) -> None:
    _die_with_parent()  # with the leader
    _forget_fonts()
    _serve(jobs, results, cancelled, formats)


def _serve(jobs: Any, results: Any, cancelled: Any, formats: Sequence[str]) -> None:
    """Write the jobs of ``jobs`` until its end (None); each one's name, or its error, goes to ``results``."""
    import pickle
    import traceback

    while (job := jobs.get()) is not None:
        if cancelled.value:  # dropped unread
            continue
        k, spec, directory, suptitle = pickle.loads(job)
        try:
            results.put((k, _write_spec(spec, directory, suptitle, formats), None))
        except BaseException as e:  # noqa: BLE001 (every error goes to the caller, which decides)
            text = "".join(traceback.format_exception(e))  # a pickled error loses its traceback: sent beside it
            try:
                sent = pickle.dumps(e, pickle.HIGHEST_PROTOCOL)
                pickle.loads(sent)  # an error may pickle and then not unpickle (an __init__ of other arguments)
            except Exception:  # noqa: BLE001 (an error that does not round-trip: its text does)
                sent = pickle.dumps(RuntimeError(f"figure {spec.filename}: {e!r}"))
            results.put((k, None, (sent, text)))


class _RemoteTraceback(Exception):
    """A worker's traceback, the cause of the error :meth:`FigurePool.wait` re-raises."""

    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return f"\n(in the figure worker)\n{self.text}"


def _unpickled(sent: bytes, text: str) -> BaseException:
    """A worker's error (pickled, and checked to unpickle), with its traceback as the cause."""
    import pickle

    error: BaseException = pickle.loads(sent)
    error.__cause__ = _RemoteTraceback(text)
    return error


def _pool_signals() -> set[Any]:
    """The signals held while the leader is forked (:meth:`FigurePool.__enter__`) and that the workers ignore."""
    import signal

    return {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


def _process_end(process: Any) -> Any:
    """What becomes readable when ``process`` has ended: a pidfd (Linux 5.3+), which, unlike its sentinel, the
    processes it forked do not hold open; else the sentinel."""
    import os

    try:
        return os.pidfd_open(process.pid)
    except (AttributeError, OSError):
        return process.sentinel


def _forget_fonts() -> None:
    """In a process forked from one that has drawn text: drop the fonts it inherited. An open font shares its file
    offset with the parent's, which reads glyphs through it at the same time (FreeType then fails with "invalid
    outline", or draws the wrong glyph). matplotlib's own font cache is cleared at every fork
    (``os.register_at_fork``); the mathtext parses cached by the warm-up (matplotlib's and the Renderer's own cache)
    and the glyph caches of its canvases (:func:`_cache_glyphs`) hold fonts too. What the warm-up paid for stays:
    the modules, the mathtext grammar, the canvases."""
    from matplotlib.mathtext import MathTextParser

    MathTextParser._parse_cached.cache_clear()  # type: ignore[attr-defined]
    if _WORKER_RENDERER is None:
        return
    parser = _WORKER_RENDERER._mathtext
    if parser is not None and "_parse_cached" in vars(parser):  # the Renderer's own cache (_share_mathtext)
        parser._parse_cached.cache_clear()
    for canvas in _WORKER_RENDERER._canvases.values():  # the glyph caches (_cache_glyphs)
        for cache in getattr(canvas.fig.canvas.get_renderer(), "fwsens_text_caches", ()):  # type: ignore[attr-defined]
            cache.clear()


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
