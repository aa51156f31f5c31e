"""Analysis of state and sensitivity histories: normalisation, rankings, events.

Everything works on plain arrays (time ``t`` (n_t,), signal ``x`` (n_t,)) so the
numbers in reports are recomputable from the CSV files by anyone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

CRITERIA = ("final", "peak", "rms")
SETTLING_BAND = 0.02


def normalized(sensitivities: ArrayLike, params: ArrayLike, fraction: float = 0.01) -> np.ndarray:
    """``fraction * b_j * dz_i/db_j``: the state change for a ``fraction`` change of b_j.

    ``sensitivities`` has the design variables on its last axis.
    """
    return fraction * np.asarray(sensitivities) * np.asarray(params, dtype=float)


def peak(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(time, signed value) of the largest magnitude; the first one on ties."""
    k = int(np.argmax(np.abs(x)))
    return float(t[k]), float(x[k])


def rms(t: np.ndarray, x: np.ndarray) -> float:
    """Root mean square over the run, trapezoidal in time."""
    return float(np.sqrt(np.trapezoid(np.asarray(x) ** 2, t) / (t[-1] - t[0])))


def criterion_value(t: np.ndarray, x: np.ndarray, criterion: str) -> float:
    """Signed size of a history: ``final`` value, ``peak`` value, or ``rms`` with the sign of the peak."""
    if criterion == "final":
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


def rank(t: np.ndarray, normalized_histories: np.ndarray, names: Sequence[str], criterion: str) -> list[Ranked]:
    """Rank design variables by the magnitude of their normalised sensitivity (rank 1 dominant).

    ``normalized_histories`` is (n_t, n_b). Ties keep the model order.
    """
    values = [criterion_value(t, normalized_histories[:, j], criterion) for j in range(len(names))]
    order = sorted(range(len(names)), key=lambda j: (-abs(values[j]), j))
    return [Ranked(r + 1, names[j], values[j]) for r, j in enumerate(order)]


def zero_points(t: np.ndarray, x: np.ndarray, *, floor: float = 0.0) -> list[float]:
    """Times of sign changes, linearly interpolated between samples.

    Samples with ``|x| <= floor`` count as zero and are skipped: pass the
    accuracy of the history (see :func:`noise_floor`) so that the start from
    rest and solver noise around a steady zero are not zero points.
    """
    x = np.asarray(x, dtype=float)
    idx = np.flatnonzero(np.abs(x) > floor)
    out = []
    for a, b in zip(idx[:-1], idx[1:]):
        if np.sign(x[a]) != np.sign(x[b]):
            # a zero lies between samples a and b (possibly across skipped near-zero samples)
            if b == a + 1:
                out.append(float(t[a] - x[a] * (t[b] - t[a]) / (x[b] - x[a])))
            else:
                out.append(float(0.5 * (t[a + 1] + t[b - 1])))
    return out


def overshoot(t: np.ndarray, x: np.ndarray, final: float) -> tuple[float, float] | None:
    """(time, amount) by which the history goes beyond ``final`` on its side; None if never."""
    if final == 0:
        return None
    beyond = (np.asarray(x) - final) * np.sign(final)
    k = int(np.argmax(beyond))
    return (float(t[k]), float(beyond[k] * np.sign(final))) if beyond[k] > 0 else None


def settling_time(t: np.ndarray, x: np.ndarray, final: float, band: float = SETTLING_BAND) -> float | None:
    """First time after which ``|x - final| <= band * |final|`` holds to the end of the run.

    Interpolated linearly at the last crossing of the band. None if the history
    is outside the band at the end of the run (not settled) or ``final`` is 0.
    """
    x = np.asarray(x, dtype=float)
    tol = band * abs(final)
    if tol == 0:
        return None
    dev = np.abs(x - final) - tol
    if dev[-1] > 0:
        return None
    outside = np.flatnonzero(dev > 0)
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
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
    quantity: str
    kind: str  # zero | peak | overshoot | settling
    t: float
    value: float


def events(t: np.ndarray, x: np.ndarray, quantity: str, final: float, floor: float = 0.0) -> list[Event]:
    """Zero points, peak, overshoot beyond ``final`` and the 2% settling time of one history.

    ``floor``: accuracy of the history (:func:`noise_floor`); sign changes and a
    final value below it do not count.
    """
    if abs(final) <= floor:
        final = 0.0
    out = [Event(quantity, "zero", tz, 0.0) for tz in zero_points(t, x, floor=floor)]
    tp, vp = peak(t, x)
    out.append(Event(quantity, "peak", tp, vp))
    ov = overshoot(t, x, final)
    if ov is not None and abs(ov[1]) > floor:
        out.append(Event(quantity, "overshoot", ov[0], ov[1]))
    ts = settling_time(t, x, final)
    out.append(Event(quantity, "settling", float("nan") if ts is None else ts, final))
    return out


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
