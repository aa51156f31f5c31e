"""Steering inputs as piecewise-linear tables of the front wheel angle.

Every manoeuvre reduces to a table of times and front-wheel angles [rad] (a
repeated time is a jump, the end values are held); the compiled solvers
evaluate that table in C (``fwsens/include/fwsens_input.h``), so no Python runs
inside a step, and the exact backend integrates it exactly.

Two kinds of table time matter to the integrators:

* **hard breakpoints** (:meth:`Maneuver.hard_breakpoints`): where the ideal
  input jumps or has a kink - the start and end of a ramp, the start and end of
  a sine, the edges of a dwell. Integrators (CVODES, LSODA, VODE) stop and
  restart there (:meth:`Maneuver.breakpoints`).
* **sampling points**: the other times of a table, on the smooth parts of a
  sampled shape (a sine every millisecond). Restarting at each would cost a
  fresh low-order start each time, so integrators step across them.

Sampled shapes (:class:`SineSteer`, :class:`SineWithDwell`) put their samples
on the lattice ``m * sample_dt`` (m integer, anchored at t = 0) plus their exact
hard breakpoints, and start and end on that lattice. The exact backend merges
every table time into its time grid and pays one propagator per distinct step
length, so a regular lattice that coincides with the output grid (e.g.
``np.linspace(0, 5, 501)`` with ``sample_dt = 2e-5``) keeps that count small.

Choosing ``sample_dt``: integrators step across the samples, while the exact
backend integrates the table exactly, so the two agree to a tolerance ``rtol``
only when the table itself is about that close to the smooth shape: keep the
relative interpolation bound ``(2 pi f sample_dt)**2 / 8`` below ``rtol / 10``.
The default ``sample_dt = 2e-5`` s gives 1e-9 of the amplitude at 0.7 Hz (8e-9
at 2 Hz), so every backend agrees with the exact one within the default
tolerances (rtol = 1e-8); a coarser lattice (1 ms: 2.4e-6 at 0.7 Hz) is cheaper
for sweeps with the exact backend but then CVODES, which steps across the
samples, differs from exact by about 60 times rtol = 1e-8.

Steering-wheel angles are given in degrees at the API edge and divided by the
steering ratio to give the front wheel angle. :func:`from_dict` and each
manoeuvre's ``to_dict()`` convert to and from plain dictionaries (config files).

Examples
--------
>>> from fwsens.maneuvers import SineWithDwell, from_dict
>>> m = SineWithDwell(amplitude_deg=90, ratio=16)
>>> [round(float(t), 4) for t in m.hard_breakpoints()]
[0.0, 1.0714, 1.5714, 1.9286]
>>> from_dict(m.to_dict()) == m
True
"""

from __future__ import annotations

import csv
import math
import os
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from fwsens._validation import Choice, Interval, check_bool, check_keys, show
from fwsens.units import deg_to_rad

#: Largest number of samples a sampled manoeuvre may put in its table (bounds memory).
MAX_SAMPLES = 1_000_000
#: Largest steering-table file :meth:`Tabulated.from_csv` reads [bytes] (64 MiB: millions of rows).
MAX_TABLE_BYTES = 64 << 20

# A hard time closer than this (relative to sample_dt) to a lattice point differs
# from it only by rounding (0.3 + 2.0 vs 2300 * 1e-3); it is moved onto the
# lattice point so the grid has no step of a few ulps.
_SNAP = 1e-9


def evaluate_table(times: np.ndarray, values: np.ndarray, x: np.ndarray, side: str = "right") -> np.ndarray:
    """Evaluate a table at ``x``: right-continuous (``side="right"``) or left limits.

    Same semantics as ``fws_input_eval``/``fws_input_eval_left`` in C; ends are held.
    """
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(times), -1)
    x = np.atleast_1d(np.asarray(x, dtype=float))
    i = np.searchsorted(times, x, side="right" if side == "right" else "left") - 1
    out = np.empty((len(x), values.shape[1]))
    lo = i < 0
    hi = i >= len(times) - 1
    mid = ~(lo | hi)
    out[lo] = values[0]
    out[hi] = values[-1]
    im = i[mid]
    w = ((x[mid] - times[im]) / (times[im + 1] - times[im]))[:, None]
    out[mid] = (1 - w) * values[im] + w * values[im + 1]
    return out


# ---- validation -------------------------------------------------------------

# the ranges of the manoeuvre fields (fwsens._validation formats the messages)
ANGLE = Interval(unit="deg")
RATIO = Interval(0)
START = Interval(0, lower_open=False, unit="s")
RATE = Interval(0, unit="deg/s")
FREQUENCY = Interval(0, unit="Hz")
DURATION = Interval(0, lower_open=False, unit="s")
CYCLES = Interval(0)


def _set(obj: object, name: str, value: Any) -> None:
    # frozen dataclasses: normalise fields (numpy scalars, ints) to floats once, in __post_init__
    object.__setattr__(obj, name, value)


def _check_field(obj: object, name: str, interval: Interval, note: str = "") -> float:
    """Field ``name`` of ``obj`` checked against ``interval`` and stored back as a float."""
    value = interval.check(getattr(obj, name), name, note=note)
    _set(obj, name, value)
    return value


def _check_sampling(obj: Any, duration: float, frequency_hz: float) -> None:
    """sample_dt: at most a quarter period (the sine must be resolved) and at most MAX_SAMPLES samples."""
    quarter = 0.25 / frequency_hz
    finest = duration / MAX_SAMPLES  # MAX_SAMPLES intervals (plus the lattice points bracketing t0 and the end)
    note = f"a quarter period at frequency_hz = {frequency_hz:g} at most, {MAX_SAMPLES} samples at most"
    dt = _check_field(obj, "sample_dt", Interval(finest, quarter, lower_open=False, upper_open=False, unit="s"), note)
    # the lattice m * sample_dt must be representable where the input ends: its times one ulp apart
    # at most a thousandth of a sample (t0 = 1e15 made the lattice index overflow int64)
    latest = 1e-3 * dt / np.finfo(float).eps - duration
    _check_field(obj, "t0", Interval(0, latest, lower_open=False, upper_open=False, unit="s"),
                 f"the sample lattice of sample_dt = {dt:g} s is exact only up to {latest + duration:.3g} s")


# ---- sampling on the lattice ------------------------------------------------

def _snap(t: float, dt: float) -> float:
    m = round(t / dt)
    return m * dt if abs(m * dt - t) <= _SNAP * dt else t


def _sample(hard: list[float], hard_deg: list[float], dt: float,
            shape: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample ``shape`` (steering-wheel deg, zero outside [hard[0], hard[-1]]) on the lattice ``m * dt``.

    The table holds the lattice points from the one at or before ``hard[0]`` to the one at or
    after ``hard[-1]`` (zero outside the shape, so the table starts and ends on the lattice) and
    the hard times themselves, with their exact values ``hard_deg``. Returns times, steering-wheel
    angles [deg] and the (snapped) hard times.
    """
    h = np.array([_snap(x, dt) for x in hard])
    m = np.arange(math.floor(h[0] / dt + _SNAP), math.ceil(h[-1] / dt - _SNAP) + 1)
    times = np.union1d(m * dt, h)
    deg = np.where((times > h[0]) & (times < h[-1]), shape(times), 0.0)
    deg[np.searchsorted(times, h)] = hard_deg
    return times, deg, h


def _sin_cycles(c: float) -> float:
    """sin(2 pi c), exact at quarter cycles (so a whole sine ends at exactly zero)."""
    q = 4.0 * c
    if q == round(q):
        return (0.0, 1.0, 0.0, -1.0)[int(round(q)) % 4]
    return math.sin(2.0 * math.pi * c)


# ---- manoeuvres -------------------------------------------------------------

class Maneuver:
    """Base class: a front-wheel steer angle history as a piecewise-linear table.

    Subclasses implement :meth:`table`, :meth:`describe` and :meth:`to_dict`, and
    override :meth:`hard_breakpoints` when their table samples a smooth shape.
    """

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        """Table times [s] (n,) and front wheel angles [rad] (n, 1)."""
        raise NotImplementedError

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Front wheel angle [rad] at ``t`` (right-continuous), as the solvers see it."""
        times, values = self.table()
        return evaluate_table(times, values, np.atleast_1d(t))[:, 0]

    def hard_breakpoints(self) -> np.ndarray:
        """Times [s] where the ideal input jumps or has a kink (sorted, unique; all are table times).

        Default: every table time (a table of measured points is treated as kinked everywhere).
        """
        times, _ = self.table()
        if len(times) < 2:
            return np.array(times, dtype=float)
        return times[np.concatenate(([True], times[1:] != times[:-1]))]  # tables are non-decreasing: np.unique

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """Hard breakpoints strictly inside (t0, t1): where integrators stop and restart."""
        h = np.asarray(self.hard_breakpoints(), dtype=float)
        h = h[(h > t0) & (h < t1)]
        return h if len(h) < 2 else np.unique(h)  # hard_breakpoints are sorted and unique already

    def describe(self) -> str:
        """One human-readable line (angles in degrees at the steering wheel)."""
        return type(self).__name__

    def to_dict(self) -> dict[str, Any]:
        """Constructor arguments and a ``kind`` key; :func:`from_dict` is the inverse."""
        raise NotImplementedError


@dataclass(frozen=True)
class StepSteer(Maneuver):
    """Step steer: the steering wheel turned by ``steering_wheel_deg`` at ``t0``.

    The front wheel angle is ``steering_wheel_deg / ratio``. Without a rate the
    step is ideal (held from ``t0``; at ``t0 = 0`` the vehicle starts with the
    wheel already turned, as in the study). With ``rate_deg_s`` (steering-wheel
    rate, ISO 7401 style) the wheel ramps to the final angle; the hard
    breakpoints are then ``t0`` and the end of the ramp.

    Parameters
    ----------
    steering_wheel_deg
        Final steering-wheel angle [deg], any sign.
    ratio
        Steering ratio (steering-wheel angle / front wheel angle), in (0, inf).
    t0
        Start of the step [s], in [0, inf).
    rate_deg_s
        Steering-wheel rate [deg/s] in (0, inf), or None for an ideal step.

    Examples
    --------
    >>> from fwsens.maneuvers import StepSteer
    >>> round(float(StepSteer(steering_wheel_deg=60, ratio=15)(1.0)[0]), 6)   # 4 deg in rad
    0.069813
    >>> StepSteer(60, 15, t0=0.5, rate_deg_s=400).hard_breakpoints().tolist()
    [0.5, 0.65]
    """

    steering_wheel_deg: float = 60.0
    ratio: float = 15.0
    t0: float = 0.0
    rate_deg_s: float | None = None

    def __post_init__(self) -> None:
        _check_field(self, "steering_wheel_deg", ANGLE)
        _check_field(self, "ratio", RATIO)
        _check_field(self, "t0", START)
        if self.rate_deg_s is not None:
            _check_field(self, "rate_deg_s", RATE)

    @property
    def front_wheel_rad(self) -> float:
        """Final front wheel angle [rad]."""
        return deg_to_rad(self.steering_wheel_deg / self.ratio)

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.front_wheel_rad
        if self.t0 == 0.0 and self.rate_deg_s is None:
            return np.array([0.0]), np.array([[d]])
        if self.rate_deg_s is None:
            return np.array([self.t0, self.t0]), np.array([[0.0], [d]])
        t1 = self.t0 + abs(self.steering_wheel_deg) / self.rate_deg_s
        return np.array([self.t0, t1]), np.array([[0.0], [d]])

    def describe(self) -> str:
        rate = f", {self.rate_deg_s:g} deg/s" if self.rate_deg_s else ""
        return (f"step steer {self.steering_wheel_deg:g} deg at the steering wheel / ratio {self.ratio:g} "
                f"= {self.steering_wheel_deg / self.ratio:g} deg at the front wheels from t = {self.t0:g} s{rate}")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": "step", "steering_wheel_deg": self.steering_wheel_deg, "ratio": self.ratio,
                             "t0": self.t0}
        if self.rate_deg_s is not None:  # None is the default; omitted so the dict fits TOML
            d["rate_deg_s"] = self.rate_deg_s
        return d


@dataclass(frozen=True)
class RampSteer(Maneuver):
    """Continuous ramp steer (ISO 4138 style): the steering wheel turned at a constant rate.

    The steering-wheel angle is ``rate_deg_s * (t - t0)`` from ``t0`` (zero
    before) and is held once it stops. Exactly one of the two ends must be
    given, so the ramp never silently runs on for ever:

    * ``max_steering_wheel_deg``: the ramp stops when the angle reaches it (same
      sign as the rate), at ``t0 + max_steering_wheel_deg / rate_deg_s``;
    * ``t_end``: the ramp stops at that time and the angle reached is held. For an
      uninterrupted ramp over a run, give the run's end time.

    The hard breakpoints are ``t0`` and the end of the ramp; the table is exactly
    these two points.

    Parameters
    ----------
    rate_deg_s
        Steering-wheel rate [deg/s], non-zero (the sign gives the direction).
    ratio
        Steering ratio, in (0, inf).
    t0
        Start of the ramp [s], in [0, inf).
    max_steering_wheel_deg
        Angle [deg] at which the ramp stops, same sign as ``rate_deg_s``; or None.
    t_end
        Time [s] at which the ramp stops, in (t0, inf); or None.

    Examples
    --------
    >>> from fwsens.maneuvers import RampSteer
    >>> m = RampSteer(rate_deg_s=15, ratio=15, max_steering_wheel_deg=45)
    >>> m.hard_breakpoints().tolist()
    [0.0, 3.0]
    >>> round(float(m(10.0)[0] * 180 / 3.141592653589793), 9)   # held at 45 / 15 = 3 deg
    3.0
    """

    rate_deg_s: float
    ratio: float
    t0: float = 0.0
    max_steering_wheel_deg: float | None = None
    t_end: float | None = None

    def __post_init__(self) -> None:
        given = self.rate_deg_s
        if _check_field(self, "rate_deg_s", Interval(unit="deg/s")) == 0.0:
            raise ValueError(f"rate_deg_s = {show(given)} is out of range; accepted "
                             f"{Interval(upper=0)} or {Interval(0, unit='deg/s')}")
        rate = self.rate_deg_s
        _check_field(self, "ratio", RATIO)
        _check_field(self, "t0", START)
        if (self.max_steering_wheel_deg is None) == (self.t_end is None):
            raise ValueError(f"max_steering_wheel_deg = {self.max_steering_wheel_deg!r}, t_end = {self.t_end!r}: "
                             "accepted exactly one of them (where the ramp stops)")
        if self.max_steering_wheel_deg is not None:
            same_sign = Interval(0, unit="deg") if rate > 0 else Interval(upper=0, unit="deg")
            _check_field(self, "max_steering_wheel_deg", same_sign, "the sign of rate_deg_s")
        else:
            _check_field(self, "t_end", Interval(self.t0, unit="s"), "after t0")

    @property
    def end_time(self) -> float:
        """Time [s] at which the ramp stops."""
        if self.t_end is not None:
            return self.t_end
        assert self.max_steering_wheel_deg is not None  # exactly one of the two (__post_init__)
        return self.t0 + self.max_steering_wheel_deg / self.rate_deg_s

    @property
    def final_steering_wheel_deg(self) -> float:
        """Steering-wheel angle [deg] held after the ramp."""
        if self.max_steering_wheel_deg is not None:
            return self.max_steering_wheel_deg
        assert self.t_end is not None  # exactly one of the two (__post_init__)
        return self.rate_deg_s * (self.t_end - self.t0)

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        d = deg_to_rad(self.final_steering_wheel_deg / self.ratio)
        return np.array([self.t0, self.end_time]), np.array([[0.0], [d]])

    def hard_breakpoints(self) -> np.ndarray:
        return np.array([self.t0, self.end_time])

    def describe(self) -> str:
        a = self.final_steering_wheel_deg
        return (f"ramp steer {self.rate_deg_s:g} deg/s at the steering wheel from t = {self.t0:g} s to "
                f"{self.end_time:g} s, then held at {a:g} deg (ratio {self.ratio:g}: {a / self.ratio:g} deg "
                "at the front wheels)")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": "ramp", "rate_deg_s": self.rate_deg_s, "ratio": self.ratio, "t0": self.t0}
        if self.max_steering_wheel_deg is not None:
            d["max_steering_wheel_deg"] = self.max_steering_wheel_deg
        else:
            d["t_end"] = self.t_end
        return d


class _SampledShape(Maneuver):
    """A smooth shape sampled on a lattice: ``_sampled() -> (times, steering-wheel deg, hard times)``.

    The samples are computed once per instance (a sine has ~10^5 of them, and a run asks for
    the table and the breakpoints separately); they are a cache derived from the fields, so
    equality and hashing of the frozen dataclass are unaffected.
    """

    ratio: float

    def _sampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cached = self.__dict__.get("_samples_cache")
        if cached is None:
            cached = self._sampled()
            object.__setattr__(self, "_samples_cache", cached)
        return cached

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        times, deg, _ = self._samples()
        return times.copy(), deg_to_rad(deg / self.ratio)[:, None]  # copies: callers own what they get

    def hard_breakpoints(self) -> np.ndarray:
        return self._samples()[2].copy()


@dataclass(frozen=True)
class SineSteer(_SampledShape):
    """Sine steer: steering wheel ``amplitude_deg * sin(2 pi f (t - t0))`` for ``cycles`` cycles.

    Zero before ``t0`` and after the end ``t0 + cycles / frequency_hz``. A whole
    or half number of cycles ends at zero (a kink); any other ``cycles`` ends
    with a jump back to zero.

    The sine is sampled as a piecewise-linear table on the lattice
    ``m * sample_dt`` (m integer; that is ``t0 + k * sample_dt`` when ``t0`` is a
    multiple of ``sample_dt``, as for ``t0 = 0``) plus the exact start and end.
    The table values are the exact sine, so the table is exact at its times, and
    on every segment (length at most ``sample_dt``) linear interpolation errs by
    at most ``|g''| h**2 / 8``, giving at the steering wheel::

        max |pwl - sine| <= amplitude_deg * (2 pi frequency_hz sample_dt)**2 / 8

    (divide by ``ratio`` for the front wheels): 2.0e-9 of the amplitude at 1 Hz
    with the default 2e-5 s. The hard breakpoints are the start and the end only,
    so integrators step across the samples without restarting; see the module
    notes on choosing ``sample_dt`` against the tolerances.

    Parameters
    ----------
    amplitude_deg
        Steering-wheel amplitude [deg], any sign (negative: first lobe to the other side).
    frequency_hz
        Frequency [Hz], in (0, inf).
    ratio
        Steering ratio, in (0, inf).
    t0
        Start [s], in [0, inf).
    cycles
        Number of cycles, in (0, inf).
    sample_dt
        Lattice spacing [s]; at most a quarter period and at most :data:`MAX_SAMPLES` samples.

    Examples
    --------
    >>> from fwsens.maneuvers import SineSteer
    >>> m = SineSteer(amplitude_deg=30, frequency_hz=0.5, ratio=15)
    >>> m.breakpoints(0.0, 5.0).tolist()     # only the end: no restart at the 100000 samples
    [2.0]
    >>> f"{m.error_bound_deg():.2g} deg"       # interpolation error bound at the steering wheel
    '1.5e-08 deg'
    """

    amplitude_deg: float
    frequency_hz: float
    ratio: float
    t0: float = 0.0
    cycles: float = 1.0
    sample_dt: float = 2e-5

    def __post_init__(self) -> None:
        _check_field(self, "amplitude_deg", ANGLE)
        _check_field(self, "frequency_hz", FREQUENCY)
        _check_field(self, "ratio", RATIO)
        _check_field(self, "t0", START)
        _check_field(self, "cycles", CYCLES)
        _check_sampling(self, self.cycles / self.frequency_hz, self.frequency_hz)

    @property
    def end_time(self) -> float:
        """End of the sine [s] (a table time: on the lattice if within rounding of it)."""
        return _snap(self.t0 + self.cycles / self.frequency_hz, self.sample_dt)

    def error_bound_deg(self) -> float:
        """Bound on ``max |table - ideal sine|`` at the steering wheel [deg]."""
        return abs(self.amplitude_deg) * (2.0 * math.pi * self.frequency_hz * self.sample_dt) ** 2 / 8.0

    def _sampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, w = self.amplitude_deg, 2.0 * math.pi * self.frequency_hz
        end_deg = a * _sin_cycles(self.cycles)
        times, deg, hard = _sample([self.t0, self.end_time], [0.0, end_deg], self.sample_dt,
                                   lambda t: a * np.sin(w * (t - self.t0)))
        if end_deg != 0.0:  # a fractional cycle: the end value, then the jump back to zero
            k = int(np.searchsorted(times, hard[-1]))
            times = np.insert(times, k + 1, hard[-1])
            deg = np.insert(deg, k + 1, 0.0)
        return times, deg, hard

    def describe(self) -> str:
        a, cycles = self.amplitude_deg, f"{self.cycles:g} cycle" + ("" if self.cycles == 1 else "s")
        return (f"sine steer {a:g} deg amplitude at the steering wheel (ratio {self.ratio:g}: {a / self.ratio:g} deg "
                f"at the front wheels), {self.frequency_hz:g} Hz, {cycles} from t = {self.t0:g} s to "
                f"{self.end_time:g} s")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "sine", "amplitude_deg": self.amplitude_deg, "frequency_hz": self.frequency_hz,
                "ratio": self.ratio, "t0": self.t0, "cycles": self.cycles, "sample_dt": self.sample_dt}


@dataclass(frozen=True)
class SineWithDwell(_SampledShape):
    """Sine with dwell (FMVSS 126 style): 3/4 of a sine, a dwell at the negative peak, the last 1/4.

    The shape comes from FMVSS No. 126, the US Federal Motor Vehicle Safety
    Standard on electronic stability control systems (49 CFR 571.126), which
    uses it to test oversteer intervention; ISO 19365 describes the same test.
    With ``A = amplitude_deg``, ``f = frequency_hz`` and ``ts = t0 + 3 / (4 f)``,
    the steering-wheel angle is::

        0                                   t < t0
        A sin(2 pi f (t - t0))              t0 <= t <= ts        (3/4 cycle: up to +A, down to -A)
        -A                                  ts <= t <= ts + dwell_s   (the dwell at the negative peak)
        A sin(2 pi f (t - t0 - dwell_s))    ts + dwell_s <= t <= end  (last 1/4 cycle, back to zero)
        0                                   t > end = t0 + 1 / f + dwell_s

    The standard uses f = 0.7 Hz and a 500 ms dwell (the defaults) and raises
    the amplitude run by run. The input is continuous; it has kinks at ``t0`` and
    the end, and its curvature jumps at the dwell edges: these four times are the
    hard breakpoints (without a dwell, ``dwell_s = 0``, it is one sine cycle with
    two).

    The sine parts are sampled like :class:`SineSteer` (lattice ``m * sample_dt``
    plus the exact hard times, same bound ``|A| (2 pi f sample_dt)**2 / 8``). The
    dwell is sampled on the lattice too although it is constant: then the exact
    backend's grid keeps the lattice step through it instead of mixing output
    steps with two odd pieces at each dwell edge.

    Parameters
    ----------
    amplitude_deg
        Steering-wheel amplitude [deg], any sign (the first lobe's direction).
    ratio
        Steering ratio, in (0, inf).
    frequency_hz
        Frequency of the sine [Hz], in (0, inf).
    dwell_s
        Duration of the dwell [s], in [0, inf).
    t0
        Start [s], in [0, inf).
    sample_dt
        Lattice spacing [s]; at most a quarter period and at most :data:`MAX_SAMPLES` samples.

    Examples
    --------
    >>> import numpy as np
    >>> from fwsens.maneuvers import SineWithDwell
    >>> m = SineWithDwell(amplitude_deg=90, ratio=16)
    >>> np.round(m([0.357, 1.3, 3.0]) * 16 * 180 / np.pi, 1)    # steering wheel [deg]: peak, dwell, after
    array([ 90., -90.,   0.])
    """

    amplitude_deg: float
    ratio: float
    frequency_hz: float = 0.7
    dwell_s: float = 0.5
    t0: float = 0.0
    sample_dt: float = 2e-5

    def __post_init__(self) -> None:
        _check_field(self, "amplitude_deg", ANGLE)
        _check_field(self, "ratio", RATIO)
        _check_field(self, "frequency_hz", FREQUENCY)
        _check_field(self, "dwell_s", DURATION)
        _check_field(self, "t0", START)
        _check_sampling(self, 1.0 / self.frequency_hz + self.dwell_s, self.frequency_hz)

    # the hard times are table times: on the lattice if within rounding of it (see _snap)
    @property
    def dwell_start(self) -> float:
        """Start of the dwell [s], ``t0 + 3 / (4 f)``."""
        return _snap(self.t0 + 0.75 / self.frequency_hz, self.sample_dt)

    @property
    def dwell_end(self) -> float:
        """End of the dwell [s], ``t0 + 3 / (4 f) + dwell_s``."""
        return _snap(self.t0 + 0.75 / self.frequency_hz + self.dwell_s, self.sample_dt)

    @property
    def end_time(self) -> float:
        """End of the manoeuvre [s], ``t0 + 1 / f + dwell_s``."""
        return _snap(self.t0 + 1.0 / self.frequency_hz + self.dwell_s, self.sample_dt)

    def error_bound_deg(self) -> float:
        """Bound on ``max |table - ideal input|`` at the steering wheel [deg]."""
        return abs(self.amplitude_deg) * (2.0 * math.pi * self.frequency_hz * self.sample_dt) ** 2 / 8.0

    def _sampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, w = self.amplitude_deg, 2.0 * math.pi * self.frequency_hz
        ts, te = self.dwell_start, self.dwell_end

        def shape(t: np.ndarray) -> np.ndarray:
            # the last quarter as -A cos(w (t - te)): the same curve, without subtracting nearly equal times
            return np.select([t <= ts, t < te], [a * np.sin(w * (t - self.t0)), np.full_like(t, -a)],
                             -a * np.cos(w * (t - te)))

        if self.dwell_s == 0.0:  # a plain sine: the peak is a smooth point, not a breakpoint
            return _sample([self.t0, self.end_time], [0.0, 0.0], self.sample_dt, shape)
        hard, hard_deg = [self.t0, ts, te, self.end_time], [0.0, -a, -a, 0.0]
        return _sample(hard, hard_deg, self.sample_dt, shape)

    def describe(self) -> str:
        a = self.amplitude_deg
        return (f"sine with dwell (FMVSS 126) {a:g} deg amplitude at the steering wheel (ratio {self.ratio:g}: "
                f"{a / self.ratio:g} deg at the front wheels), {self.frequency_hz:g} Hz, {self.dwell_s:g} s dwell at "
                f"{-a:g} deg from t = {self.dwell_start:.4g} s; from t = {self.t0:g} s to {self.end_time:.4g} s")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "sine-with-dwell", "amplitude_deg": self.amplitude_deg, "ratio": self.ratio,
                "frequency_hz": self.frequency_hz, "dwell_s": self.dwell_s, "t0": self.t0,
                "sample_dt": self.sample_dt}


_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def read_text_file(path: str | Path, *, limit: int, where: str) -> str:
    """The text of an input file (a steering table, a configuration): UTF-8, an initial BOM dropped.

    Only a regular file of at most ``limit`` bytes is read: a FIFO, a device (``/dev/zero``)
    or a directory is refused without reading (a FIFO is opened non-blocking), and so is a
    larger file. Every problem is a one-line ValueError starting with ``where``.

    Examples
    --------
    >>> from fwsens.maneuvers import read_text_file
    >>> read_text_file("/dev/zero", limit=100, where="table file '/dev/zero'")
    Traceback (most recent call last):
    ...
    ValueError: table file '/dev/zero': cannot be read (a character device); accepted a regular file
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ValueError(f"{where}: cannot be read ({exc.strerror or exc})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        kind = next((k for test, k in _FILE_KINDS if test(st.st_mode)), "not a regular file")
        raise ValueError(f"{where}: cannot be read ({kind}); accepted a regular file")
    with os.fdopen(fd, "rb") as fh:
        if st.st_size > limit:
            raise ValueError(f"{where}: {st.st_size} bytes; accepted at most {limit} bytes")
        try:
            data = fh.read(limit + 1)  # never more, even if the file grows meanwhile
        except OSError as exc:
            raise ValueError(f"{where}: cannot be read ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise ValueError(f"{where}: more than {limit} bytes; accepted at most {limit} bytes")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where}: cannot be read (not a text file: byte 0x{data[exc.start]:02x} at offset "
                         f"{exc.start} is not UTF-8)") from None


def _csv_rows(path: str | Path) -> tuple[list[int], list[list[str]]]:
    """Data rows (line numbers, cells) of a CSV file: ``#`` comments, blank lines and a header dropped."""
    where = f"table file {str(path)!r}"
    text = read_text_file(path, limit=MAX_TABLE_BYTES, where=where)
    lines, rows = [], []
    for k, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].strip()
        if body:
            lines.append(k)
            # quoted cells ("0.5") through the csv module, one line at a time (a stray quote stays on its line)
            cells = next(csv.reader([body], skipinitialspace=True)) if '"' in body else body.split(",")
            rows.append([c.strip() for c in cells])
    if rows and not any(_is_number(c) for c in rows[0]):  # a header: no cell of the first row is a number
        lines, rows = lines[1:], rows[1:]
    return lines, rows


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


@dataclass(frozen=True, eq=False, repr=False)
class Tabulated(Maneuver):
    """Piecewise-linear front wheel angle through (``times`` [s], ``front_wheel_rad`` [rad]).

    A repeated time is a jump (at most two equal times). Values are held before
    the first and after the last time. Every time is a hard breakpoint, where the
    integrators stop and restart: nothing is known about the input between the
    points. With ``sampled=True`` the table is a data logger's samples of a smooth
    signal: only its ends and jumps are hard breakpoints, and the integrators pass
    through the points under their error control (a measured run of a million
    samples is not a million restarts; the exact solution is the same either way).
    Both arrays are kept read-only (a million samples: 16 MB, not 64 MB of Python
    floats); two tables are equal when their arrays and ``sampled`` are.

    Examples
    --------
    >>> from fwsens.maneuvers import Tabulated
    >>> m = Tabulated([0.0, 1.0, 1.0, 2.0], [0.0, 0.05, 0.0, 0.0])
    >>> m([0.5, 1.0]).tolist()
    [0.025, 0.0]
    >>> m.breakpoints(0.0, 5.0).tolist()
    [1.0, 2.0]
    """

    times: np.ndarray
    front_wheel_rad: np.ndarray
    sampled: bool = False

    def __init__(self, times: Any, front_wheel_rad: Any, *, sampled: bool = False) -> None:
        try:
            t = np.asarray(times, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ValueError(f"times = {times!r} is not a sequence of numbers; accepted finite times in s") from None
        try:
            v = np.asarray(front_wheel_rad, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ValueError(f"front_wheel_rad = {front_wheel_rad!r} is not a sequence of numbers; "
                             "accepted finite angles in rad") from None
        if t.size == 0 or t.shape != v.shape:
            raise ValueError(f"times has {t.size} values and front_wheel_rad {v.size}; "
                             "accepted equal lengths of at least 1")
        Interval(unit="s").check_array(t, "times")
        Interval(unit="rad").check_array(v, "front_wheel_rad")
        if np.any(np.diff(t) < 0):
            k = int(np.argmax(np.diff(t) < 0)) + 1
            raise ValueError(f"times[{k}] = {t[k]:g} < times[{k - 1}] = {t[k - 1]:g}; accepted non-decreasing "
                             "times (repeat a time for a jump)")
        triple = (t[2:] == t[1:-1]) & (t[1:-1] == t[:-2])
        if triple.any():
            k = int(np.argmax(triple))
            raise ValueError(f"times[{k}] = {t[k]:g} appears three times; accepted at most twice "
                             "(once on each side of a jump)")
        t, v = t.copy(), v.copy()  # (the caller's arrays stay the caller's)
        for a in (t, v):
            a.setflags(write=False)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "front_wheel_rad", v)
        object.__setattr__(self, "sampled", check_bool(sampled, "sampled"))

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return bool(self.sampled == other.sampled and np.array_equal(self.times, other.times)  # type: ignore
                    and np.array_equal(self.front_wheel_rad, other.front_wheel_rad))  # type: ignore

    def __hash__(self) -> int:
        return hash((self.times.tobytes(), self.front_wheel_rad.tobytes(), self.sampled))

    def __repr__(self) -> str:
        with np.printoptions(threshold=8, edgeitems=3):
            return (f"Tabulated(times={self.times!r}, front_wheel_rad={self.front_wheel_rad!r}"
                    + (", sampled=True)" if self.sampled else ")"))

    def hard_breakpoints(self) -> np.ndarray:
        if not self.sampled:
            return super().hard_breakpoints()
        t = self.times
        return np.unique(np.concatenate(([t[0], t[-1]], t[1:][t[1:] == t[:-1]])))  # the ends and the jumps

    @classmethod
    def from_csv(cls, path: str | Path, *, degrees: bool = False, ratio: float = 1.0,
                 sampled: bool = False) -> Tabulated:
        """Read a table from a CSV file: time [s] in the first column, angle in the second.

        A first line with no number in it is a header; ``#`` starts a comment;
        blank lines are skipped; cells may be quoted; further columns are ignored.
        The file is UTF-8 text (a byte-order mark is allowed), a regular file of at
        most :data:`MAX_TABLE_BYTES` bytes (FIFOs and devices are refused). The angle is the
        front wheel angle in rad, or with ``degrees=True`` an angle in degrees;
        either is divided by ``ratio`` (give the steering ratio for a
        steering-wheel angle); ``sampled`` as for :class:`Tabulated`. Every problem
        is a one-line ValueError naming the file (and the line).

        Examples
        --------
        >>> import tempfile, os
        >>> from fwsens.maneuvers import Tabulated
        >>> with tempfile.NamedTemporaryFile("w", suffix=".csv", delete=False) as f:
        ...     _ = f.write("time_s, steering_wheel_deg\\n0, 0\\n0.5, 60  # ramp\\n")
        >>> m = Tabulated.from_csv(f.name, degrees=True, ratio=15)
        >>> float(m.front_wheel_rad[-1]) == 60 / 15 * 3.141592653589793 / 180
        True
        >>> os.unlink(f.name)
        """
        where = f"table file {str(path)!r}"
        degrees = check_bool(degrees, "degrees")
        ratio = RATIO.check(ratio, "ratio")
        lines, rows = _csv_rows(path)  # bounded: MAX_TABLE_BYTES
        if not rows:
            raise ValueError(f"{where}: no data rows; accepted two columns, time [s] and angle")
        data = np.empty((len(rows), 2))
        for i, (line, cells) in enumerate(zip(lines, rows)):
            if len(cells) < 2:
                raise ValueError(f"{where}: line {line} has {len(cells)} column; accepted two columns, "
                                 "time [s] and angle")
            for j, (cell, what) in enumerate(zip(cells[:2], ("time", "angle"))):
                if not _is_number(cell):
                    raise ValueError(f"{where}: line {line}: {what} {cell!r} is not a number")
                data[i, j] = float(cell)
                if not math.isfinite(data[i, j]):
                    raise ValueError(f"{where}: line {line}: {what} {cell!r} is not finite")
            if i and data[i, 0] < data[i - 1, 0]:
                raise ValueError(f"{where}: line {line}: time {data[i, 0]:g} < previous time {data[i - 1, 0]:g}; "
                                 "accepted non-decreasing times (repeat a time for a jump)")
        angle = data[:, 1] / ratio
        try:
            return cls(data[:, 0], deg_to_rad(angle) if degrees else angle, sampled=sampled)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        return self.times.copy(), self.front_wheel_rad[:, None].copy()

    def describe(self) -> str:
        return f"tabulated front wheel angle, {len(self.times)} points from {self.times[0]:g} to {self.times[-1]:g} s"

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": "table", "times": self.times.tolist(),
                             "front_wheel_rad": self.front_wheel_rad.tolist()}
        if self.sampled:
            d["sampled"] = True
        return d


# ---- the arrays a run reads ---------------------------------------------------

#: Manoeuvres whose table and hard breakpoints are functions of their frozen fields alone; a subclass may
#: override table(), so the exact class is what counts.
_FROZEN_KINDS = frozenset({StepSteer, RampSteer, SineSteer, SineWithDwell, Tabulated})


class InputArrays(NamedTuple):
    """A built-in manoeuvre's table, its hard breakpoints (sorted, unique) and the largest ``|value|``."""

    times: np.ndarray
    values: np.ndarray
    hard: np.ndarray
    peak: float


def input_arrays(steer: Maneuver) -> InputArrays | None:
    """:meth:`~Maneuver.table`, :meth:`~Maneuver.hard_breakpoints` and the peak ``|angle|`` of a built-in
    manoeuvre, computed once per instance (None for any other class: a subclass may compute its table anew).

    The manoeuvres are frozen, so the arrays are a cache derived from the fields, like a sampled shape's
    samples (equality and hashing are unaffected); they are read-only: copy before writing.
    """
    if type(steer) not in _FROZEN_KINDS:
        return None
    cached = steer.__dict__.get("_input_arrays")
    if cached is None:
        times, values = steer.table()
        times, values = np.array(times, dtype=float), np.array(values, dtype=float)
        hard = np.unique(np.asarray(steer.hard_breakpoints(), dtype=float))  # as Maneuver.breakpoints filters
        for a in (times, values, hard):
            a.setflags(write=False)
        cached = InputArrays(times, values, hard, float(np.abs(values).max()))
        object.__setattr__(steer, "_input_arrays", cached)
    return cached


# ---- dictionaries (config files) -------------------------------------------

#: kind -> (class, required keys, optional keys); ``to_dict()`` writes these keys.
KINDS: dict[str, tuple[type[Maneuver], tuple[str, ...], tuple[str, ...]]] = {
    "step": (StepSteer, (), ("steering_wheel_deg", "ratio", "t0", "rate_deg_s")),
    "ramp": (RampSteer, ("rate_deg_s", "ratio"), ("t0", "max_steering_wheel_deg", "t_end")),
    "sine": (SineSteer, ("amplitude_deg", "frequency_hz", "ratio"), ("t0", "cycles", "sample_dt")),
    "sine-with-dwell": (SineWithDwell, ("amplitude_deg", "ratio"), ("frequency_hz", "dwell_s", "t0", "sample_dt")),
    "table": (Tabulated, (), ("times", "front_wheel_rad", "sampled", "file", "degrees", "ratio")),
}


def from_dict(d: Mapping[str, Any]) -> Maneuver:
    """Build a manoeuvre from a dictionary with a ``kind`` key (the inverse of ``to_dict()``).

    Kinds and keys are listed in :data:`KINDS`. A ``"table"`` takes either
    ``times`` and ``front_wheel_rad`` (and ``sampled``), or ``file`` (a CSV file for
    :meth:`Tabulated.from_csv`) with optional ``degrees`` and ``ratio``.
    Unknown kinds and keys, missing keys and bad values raise a ValueError
    naming them and what is accepted.

    Examples
    --------
    >>> from fwsens.maneuvers import from_dict
    >>> m = from_dict({"kind": "sine", "amplitude_deg": 30, "frequency_hz": 0.5, "ratio": 15})
    >>> m.end_time, m.to_dict()["sample_dt"]
    (2.0, 2e-05)
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"maneuver: accepted a dictionary with a 'kind' key, got {type(d).__name__}")
    kind = Choice(KINDS).check(d.get("kind"), "maneuver kind")
    cls, required, optional = KINDS[kind]
    args = {k: v for k, v in d.items() if k != "kind"}
    check_keys(args, ("kind",) + required + optional, where=f"maneuver kind {kind!r}:")
    missing = [k for k in required if k not in args]
    if missing:
        raise ValueError(f"maneuver kind {kind!r}: missing key {missing[0]!r}; required {', '.join(required)}")
    if kind != "table":
        return cls(**args)
    if "file" in args:
        extra = [k for k in ("times", "front_wheel_rad") if k in args]
        if extra:
            raise ValueError(f"maneuver kind 'table': key {extra[0]!r} given with 'file'; accepted either times "
                             "and front_wheel_rad, or file with optional degrees and ratio")
        if not isinstance(args["file"], (str, Path)):
            raise ValueError(f"file = {args['file']!r} is not a path; accepted a CSV file name")
        return Tabulated.from_csv(args["file"], degrees=args.get("degrees", False), ratio=args.get("ratio", 1.0),
                                  sampled=args.get("sampled", False))
    stray = [k for k in ("degrees", "ratio") if k in args]
    if stray:
        raise ValueError(f"maneuver kind 'table': key {stray[0]!r} applies only with 'file'; accepted either times "
                         "and front_wheel_rad, or file with optional degrees and ratio")
    for key in ("times", "front_wheel_rad"):
        if key not in args:
            raise ValueError(f"maneuver kind 'table': missing key {key!r}; required times and front_wheel_rad, "
                             "or file")
    return Tabulated(args["times"], args["front_wheel_rad"], sampled=args.get("sampled", False))
