"""Analysis of state and sensitivity histories: normalisation, rankings, events.

Everything works on plain arrays (time ``t`` (n_t,), signal ``x`` (n_t,)) so the
numbers in reports are recomputable from the CSV files by anyone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq

#: Ranking criteria: the settled value (steady state; linear stable models), the value at the end of the run,
#: the peak (largest magnitude) and the rms over the run (signed like the peak).
CRITERIA = ("settled", "end", "peak", "rms")
SETTLING_BAND = 0.02



def peak(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(time, signed value) of the largest magnitude; the first one on ties."""
    k = int(np.argmax(np.abs(x)))
    return float(t[k]), float(x[k])


def rms(t: np.ndarray, x: np.ndarray) -> float:
    """Root mean square over the run, trapezoidal in time."""
    return float(np.sqrt(np.trapezoid(np.asarray(x) ** 2, t) / (t[-1] - t[0])))


def criterion_value(t: np.ndarray, x: np.ndarray, criterion: str, settled: float | None = None) -> float:
    """Signed size of a history under one of :data:`CRITERIA`.

    ``settled``: the history's steady-state value, required by the ``settled`` criterion.
    """
    if criterion == "settled":
        if settled is None:
            raise ValueError("criterion 'settled' needs the steady state (a linear, stable model)")
        return float(settled)
    if criterion == "end":
        return float(x[-1])
    if criterion == "peak":
        return peak(t, x)[1]
    if criterion == "rms":
        return float(np.sign(peak(t, x)[1])) * rms(t, x)
    raise ValueError(f"criterion = {criterion!r}: accepted {', '.join(CRITERIA)}")


@dataclass(frozen=True)
class Ranked:
    rank: int
    parameter: str
    value: float


def rank(t: np.ndarray, normalized_histories: np.ndarray, names: Sequence[str], criterion: str,
         settled: ArrayLike | None = None) -> list[Ranked]:
    """Rank design variables by the magnitude of their normalised sensitivity (rank 1 dominant).

    ``normalized_histories`` is (n_t, n_b); ``settled`` (n_b,) their steady-state values (for the
    ``settled`` criterion). Ties keep the model order.
    """
    s = None if settled is None else np.asarray(settled, dtype=float)
    values = [criterion_value(t, normalized_histories[:, j], criterion, None if s is None else float(s[j]))
              for j in range(len(names))]
    order = sorted(range(len(names)), key=lambda j: (-abs(values[j]), j))
    return [Ranked(r + 1, names[j], values[j]) for r, j in enumerate(order)]


#: Smallest swing of a zero point that the study's counts include, relative to the signal's own peak:
#: with complex eigenvalues a sensitivity that settles at zero crosses it indefinitely, ever smaller.
COUNT_SWING = 1e-3
#: An excursion beyond the final value by more than this fraction of it is a hump, not an overshoot: an overshoot
#: belongs to the approach to the final value, not to an early transient ten times it.
HUMP_EXCESS = 1.0
#: An excursion (beyond the final value, or the wrong way) is visible, and an event, when it exceeds this fraction
#: of the curve's own largest magnitude (what a figure of the curve shows): smaller ones are neither overshoots
#: nor humps.
VISIBLE = 0.01
#: A settled value below this fraction of the signal's own peak is zero (rounding of the steady-state
#: solve is ~1e-15 of it here; a genuine settled value is not 1e9 times smaller than its transient).
ZERO_FINAL = 1e-9

Dense = Callable[[float], float]


def _brent(f: Dense, a: float, b: float, guess: Dense | None = None) -> float | None:
    """A root of ``f`` in ``[a, b]``, None if ``f`` does not change sign there; ``guess`` (a cheap approximation
    of ``f``) narrows the bracket first."""
    if guess is not None:
        g = _brent(guess, a, b)
        if g is not None:
            lo, hi = max(a, g - 1e-7), min(b, g + 1e-7)
            flo, fhi = (f(lo), f(hi)) if lo < hi else (0.0, 0.0)
            if flo * fhi < 0:  # confirmed on f within 2e-7 s: one secant step is exact to ~1e-14 s there
                return float(lo - flo * (hi - lo) / (fhi - flo))
    fa, fb = f(a), f(b)
    if fa == 0.0:
        return a
    if fb == 0.0:
        return b
    if fa * fb > 0:
        return None
    return float(brentq(f, a, b, xtol=1e-13, rtol=4 * np.finfo(float).eps))


def zero_points(t: np.ndarray, x: np.ndarray, *, accuracy: float = 0.0, dense: Dense | None = None,
                guess: Dense | None = None) -> list[tuple[float, float]]:
    """Sign changes of a history: ``(time, swing)`` of each.

    A sign change counts between two samples of opposite sign whose magnitudes exceed ``accuracy``
    (the error bound of the history), across any samples within it. Its time is the root of
    ``dense`` (the continuous solution, :mod:`fwsens.dense`) in that bracket, else the linear
    interpolation of the bracketing samples (``guess``, a cheap approximation of ``dense``, narrows the
    search). ``swing`` is the smaller of the largest magnitudes
    on either side (up to the neighbouring zero points or the ends of the run), relative to the
    largest magnitude of the whole history: a scale-free measure of how much the zero point matters.

    Examples
    --------
    >>> import numpy as np
    >>> from fwsens.analysis.histories import zero_points
    >>> t = np.linspace(0, 3, 31)
    >>> def x(u):
    ...     return np.sin(2 * u) * np.exp(-u)
    >>> [(round(tz, 9), round(s, 3)) for tz, s in zero_points(t, x(t), dense=x)]   # the root: pi/2
    [(1.570796327, 0.209)]
    """
    x = np.asarray(x, dtype=float)
    big = np.flatnonzero(np.abs(x) > accuracy)
    signs = np.sign(x[big])
    turn = np.flatnonzero(signs[:-1] != signs[1:])  # neighbours (among the samples beyond the accuracy) that differ
    brackets = list(zip(big[turn].tolist(), big[turn + 1].tolist()))
    peak_abs = float(np.abs(x).max()) if x.size else 0.0
    out = []
    edges = np.array([0, *(b for _, b in brackets)], dtype=np.intp)
    # the largest magnitude between neighbouring zero points (each lobe is non-empty: the edges increase)
    lobes = np.maximum.reduceat(np.abs(x), edges).tolist() if x.size else [0.0]
    for n, (a, b) in enumerate(brackets):
        tz = None if dense is None else _brent(dense, float(t[a]), float(t[b]), guess)
        if tz is not None:
            pass
        elif b == a + 1:
            tz = float(t[a] - x[a] * (t[b] - t[a]) / (x[b] - x[a]))
        else:  # samples within the accuracy between: the zero is somewhere among them
            tz = float(0.5 * (t[a] + t[b]))
        out.append((tz, min(lobes[n], lobes[n + 1]) / peak_abs))
    return out


def overshoot(t: np.ndarray, x: np.ndarray, final: float) -> tuple[float, float] | None:
    """(time, amount) by which the history goes beyond ``final`` on its side; None if never."""
    if final == 0:
        return None
    beyond = (np.asarray(x) - final) * np.sign(final)
    k = int(np.argmax(beyond))
    return (float(t[k]), float(beyond[k] * np.sign(final))) if beyond[k] > 0 else None


def settling_time(t: np.ndarray, x: np.ndarray, final: float, band: float = SETTLING_BAND, *,
                  scale: float | None = None, dense: Dense | None = None, guess: Dense | None = None
                  ) -> float | None:
    """First time after which ``|x - final| <= band * scale`` holds to the end of the run.

    ``scale`` is ``|final|`` by default (pass the peak magnitude for a history that settles at
    zero). The time is the root of ``|dense - final| - band * scale`` at the last exit from the
    band, else interpolated linearly. None if the history is outside the band at the end of the
    run (not settled) or the band is empty.
    """
    x = np.asarray(x, dtype=float)
    tol = band * (abs(final) if scale is None else scale)
    if tol == 0:
        return None
    dev = np.abs(x - final) - tol
    if dev[-1] > 0:
        return None
    outside = np.flatnonzero(dev > 0)
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    if dense is not None:
        g = None if guess is None else (lambda u: abs(guess(u) - final) - tol)
        ts = _brent(lambda u: abs(dense(u) - final) - tol, float(t[k]), float(t[k + 1]), g)
        if ts is not None:
            return ts
    return float(t[k] + dev[k] * (t[k + 1] - t[k]) / (dev[k] - dev[k + 1]))


def noise_floor(x: np.ndarray, rtol: float, atol: float, factor: float = 5.0) -> float:
    """Magnitude below which a computed history is indistinguishable from zero.

    The backends deliver errors below ``factor * (atol + rtol |x|)`` (the test
    suite's bound); rounding alone gives 1e-12 relative for the exact backend.
    """
    peak_abs = float(np.abs(x).max()) if np.size(x) else 0.0
    return max(factor * (atol + rtol * peak_abs), 1e-12 * peak_abs)


@dataclass(frozen=True)
class Event:
    """One event of a history.

    ``value`` is the history's value at ``t`` (0 for a zero point; the final value for
    ``settling``); ``relative`` is scale-free: the swing of a zero point (:func:`zero_points`),
    ``value / final - 1`` of an overshoot, ``value / final`` of a hump or peak (NaN if the final
    value is zero), the band of a settling time.
    """

    quantity: str
    kind: str  # zero | peak | hump | overshoot | settling
    t: float
    value: float
    relative: float = float("nan")


def extrema(x: np.ndarray, accuracy: float = 0.0) -> list[int]:
    """Sample indices of the interior local extrema of ``x`` (strict turns of the sampled slope) above ``accuracy``.

    Examples
    --------
    >>> import numpy as np
    >>> from fwsens.analysis.histories import extrema
    >>> extrema(np.array([0.0, 1.0, 0.5, 0.7, 0.7]))
    [1, 2]
    """
    d = np.diff(np.asarray(x, dtype=float))
    k = np.flatnonzero(d[:-1] * d[1:] < 0) + 1
    return [int(j) for j in k if abs(x[j]) > accuracy]


def _refine_extremum(t: np.ndarray, k: int, slope: Dense | None, guess: Dense | None) -> float:
    """The time of the extremum at sample k: the root of ``slope`` between the neighbours, else the sample."""
    tk = None if slope is None else _brent(slope, float(t[k - 1]), float(t[k + 1]), guess)
    return float(t[k]) if tk is None else tk


def is_zero_final(final: float, x: np.ndarray, accuracy: float = 0.0) -> bool:
    """A settled value is zero when within the accuracy or below :data:`ZERO_FINAL` of the history's own peak."""
    return abs(final) <= max(accuracy, ZERO_FINAL * float(np.abs(x).max(initial=0.0)))


def events(t: np.ndarray, x: np.ndarray, quantity: str, final: float, *, accuracy: float = 0.0,
           dense: Dense | None = None, slope: Dense | None = None,
           guesses: tuple[Dense, Dense] | None = None) -> list[Event]:
    """Zero points, the peak, a hump or an overshoot, and the 2% settling time of one history.

    Every threshold is relative to the history's own scale (its largest magnitude) or to its
    ``accuracy`` (absolute error bound, :func:`noise_floor`); times are roots of ``dense`` (the
    history as a function of time) and ``slope`` (its derivative) where given; ``guesses``, cheap
    approximations of the two (an interpolant), narrow each search first.

    - ``zero``: every sign change (:func:`zero_points`), ``relative`` = its swing.
    - ``peak``: the largest magnitude when it is an interior extremum; a monotone history has none.
    - ``overshoot`` / ``hump``: the largest extremum beyond the final value on its side, when the excursion is
      visible (more than :data:`VISIBLE` of the curve's largest magnitude), is an overshoot when it exceeds the
      final value by at most :data:`HUMP_EXCESS` of it, else a hump (an early transient that dwarfs the final
      value is not an overshoot of the approach to it). The largest extremum of the opposite sign to the final
      value (an excursion the wrong way, before a zero point), when visible, is a hump too. These are the
      definitions the events tables print (:data:`EVENT_DEFINITIONS`).
    - ``settling``: the 2% band about the final value (about zero, 2% of the peak, when the final
      value is zero); NaN when not settled by the end of the run.

    A final value below :data:`ZERO_FINAL` of the peak is zero (:func:`is_zero_final`).

    Examples
    --------
    >>> import numpy as np
    >>> from fwsens.analysis.histories import events
    >>> t = np.linspace(0, 3, 301)
    >>> [e.kind for e in events(t, 1 - np.exp(-3 * t), "x", 1.0)]      # monotone: no peak
    ['settling']
    >>> [(e.kind, round(e.relative, 2)) for e in events(t, 1 - np.exp(-10 * t) + 4 * t * np.exp(-3 * t), "x", 1.0)]
    [('peak', 1.46), ('overshoot', 0.46), ('settling', 0.02)]
    >>> [(e.kind, round(e.relative, 2)) for e in events(t, 1 - np.exp(-10 * t) + 12 * t * np.exp(-3 * t), "x", 1.0)]
    [('peak', 2.44), ('hump', 2.44), ('settling', 0.02)]
    >>> [e.kind for e in events(t, 1 - np.exp(-10 * t) + 0.005 * np.sin(3 * t) * np.exp(-t), "x", 1.0)]  # 0.1 %
    ['peak', 'settling']
    >>> wobble = 1 - np.exp(-2 * t) * (np.cos(6 * t) + np.sin(6 * t) / 3)   # damping ratio 0.32: it oscillates
    >>> [(e.kind, round(e.relative, 3)) for e in events(t, wobble, "x", 1.0)]
    [('peak', 1.351), ('overshoot', 0.351), ('settling', 0.02)]
    """
    x = np.asarray(x, dtype=float)
    scale = float(np.abs(x).max()) if x.size else 0.0
    if scale <= accuracy:  # zero within the accuracy of the history
        return [Event(quantity, "settling", float(t[0]), 0.0, SETTLING_BAND)]
    if is_zero_final(final, x, accuracy):
        final = 0.0
    gx, gs = guesses if guesses is not None else (None, None)
    out = [Event(quantity, "zero", tz, 0.0, swing)
           for tz, swing in zero_points(t, x, accuracy=accuracy, dense=dense, guess=gx)]
    turns = extrema(x, accuracy)

    def located(j: int) -> tuple[float, float]:
        tj = _refine_extremum(t, j, slope, gs)
        return tj, float(dense(tj)) if dense is not None else float(x[j])

    k = int(np.argmax(np.abs(x)))
    if k in turns:
        tp, vp = located(k)
        out.append(Event(quantity, "peak", tp, vp, vp / final if final else float("nan")))
    if final:
        visible = max(VISIBLE * scale, accuracy)
        beyond = [j for j in turns if (x[j] - final) * np.sign(final) > visible]
        if beyond:  # the largest visible excursion beyond the final value, on its side
            j = max(beyond, key=lambda j: (x[j] - final) * np.sign(final))
            tj, vj = located(j)
            excess = (vj - final) / final
            kind, rel = ("overshoot", excess) if excess <= HUMP_EXCESS else ("hump", vj / final)
            out.append(Event(quantity, kind, tj, vj, rel))
        opposite = [j for j in turns if np.sign(x[j]) != np.sign(final) and abs(x[j]) > visible]
        if opposite:  # a visible early excursion the wrong way (before a zero point)
            tj, vj = located(max(opposite, key=lambda j: abs(x[j])))
            out.append(Event(quantity, "hump", tj, vj, vj / final))
    if final == 0.0:
        ts = settling_time(t, x, 0.0, scale=scale, dense=dense, guess=gx)
    else:
        ts = settling_time(t, x, final, dense=dense, guess=gx)
    out.append(Event(quantity, "settling", float("nan") if ts is None else ts, final, SETTLING_BAND))
    return out


#: The event kinds as every events table states them (its header) and :func:`events` finds them.
EVENT_DEFINITIONS = (
    "zero (sign change; t = root of the solution; relative = swing: the smaller largest magnitude on either side "
    "over the signal's own largest magnitude), peak (largest magnitude, an interior extremum; none for a monotone "
    f"history; relative = value/final), overshoot (the largest extremum beyond the final value on its side, beyond "
    f"it by more than {100 * VISIBLE:g}% of the curve's largest magnitude and by at most {100 * HUMP_EXCESS:g}% of "
    f"the final value; relative = value/final - 1), hump (such an extremum beyond the final value by more than "
    f"{100 * HUMP_EXCESS:g}% of it, or the largest extremum of the opposite sign to the final value larger than "
    f"{100 * VISIBLE:g}% of the curve's largest magnitude; relative = value/final), settling (last entry into the "
    f"{100 * SETTLING_BAND:g}% band about the final value, or about zero with {100 * SETTLING_BAND:g}% of the peak "
    "when the final value is zero)")


def crossing_speed(speeds: np.ndarray, a: np.ndarray, b: np.ndarray) -> list[float]:
    """Speeds where |a| and |b| (values over ``speeds``) swap order, linearly interpolated."""
    d = np.abs(a) - np.abs(b)
    out = []
    for k in range(len(d) - 1):
        if d[k] == 0:
            out.append(float(speeds[k]))
        elif d[k] * d[k + 1] < 0:
            out.append(float(speeds[k] - d[k] * (speeds[k + 1] - speeds[k]) / (d[k + 1] - d[k])))
    return out
