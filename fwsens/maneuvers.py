"""Steering inputs as piecewise-linear tables of the front wheel angle.

Every manoeuvre reduces to a table of breakpoint times and front-wheel angles
[rad] (a repeated time is a jump); the compiled solvers evaluate that table in
C (``fwsens/include/fwsens_input.h``), so no Python runs inside a step, and the
exact backend integrates it exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fwsens.units import deg_to_rad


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


class Maneuver:
    """Base class: a front-wheel steer angle history as a table."""

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        """Breakpoint times [s] (n,) and front wheel angles [rad] (n, 1)."""
        raise NotImplementedError

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Front wheel angle [rad] at ``t`` (right-continuous)."""
        times, values = self.table()
        return evaluate_table(times, values, np.atleast_1d(t))[:, 0]

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """Table times strictly inside (t0, t1): where integrators restart."""
        times, _ = self.table()
        return np.unique(times[(times > t0) & (times < t1)])

    def describe(self) -> str:
        return type(self).__name__


@dataclass(frozen=True)
class StepSteer(Maneuver):
    """Step steer: the steering wheel turned by ``steering_wheel_deg`` at ``t0``.

    The front wheel angle is ``steering_wheel_deg / ratio``. Without a rate the
    step is ideal (held from ``t0``; at ``t0 = 0`` the vehicle starts with the
    wheel already turned, as in the study). With ``rate_deg_s`` (steering-wheel
    rate, ISO 7401 style) the wheel ramps to the final angle.

    Examples
    --------
    >>> from fwsens.maneuvers import StepSteer
    >>> round(float(StepSteer(steering_wheel_deg=60, ratio=15)(1.0)[0]), 6)   # 4 deg in rad
    0.069813
    """

    steering_wheel_deg: float = 60.0
    ratio: float = 15.0
    t0: float = 0.0
    rate_deg_s: float | None = None

    def __post_init__(self) -> None:
        if not np.isfinite(self.steering_wheel_deg):
            raise ValueError(f"steering_wheel_deg = {self.steering_wheel_deg!r}: accepted a finite angle in degrees")
        if not (np.isfinite(self.ratio) and self.ratio > 0):
            raise ValueError(f"ratio = {self.ratio!r} is out of range; accepted (0, inf)")
        if not (np.isfinite(self.t0) and self.t0 >= 0):
            raise ValueError(f"t0 = {self.t0!r} is out of range; accepted [0, inf) s")
        if self.rate_deg_s is not None and not (np.isfinite(self.rate_deg_s) and self.rate_deg_s > 0):
            raise ValueError(f"rate_deg_s = {self.rate_deg_s!r} is out of range; accepted (0, inf) deg/s")

    @property
    def front_wheel_rad(self) -> float:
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


@dataclass(frozen=True)
class Tabulated(Maneuver):
    """Piecewise-linear front wheel angle through (``times`` [s], ``front_wheel_rad`` [rad]).

    A repeated time is a jump. Values are held before the first and after the last time.
    """

    times: tuple[float, ...]
    front_wheel_rad: tuple[float, ...]

    def __init__(self, times, front_wheel_rad) -> None:  # noqa: ANN001
        t = np.asarray(times, dtype=float).ravel()
        v = np.asarray(front_wheel_rad, dtype=float).ravel()
        if t.size == 0 or t.shape != v.shape:
            raise ValueError(f"table: times and angles must be non-empty and of equal length (got {t.size}, {v.size})")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError("table: times and angles must be finite")
        if np.any(np.diff(t) < 0):
            raise ValueError("table: times must be non-decreasing (repeat a time for a jump)")
        if np.any((t[2:] == t[1:-1]) & (t[1:-1] == t[:-2])):
            raise ValueError("table: a time may appear at most twice (once on each side of a jump)")
        object.__setattr__(self, "times", tuple(t))
        object.__setattr__(self, "front_wheel_rad", tuple(v))

    @classmethod
    def from_csv(cls, path: str | Path, *, degrees: bool = False, ratio: float = 1.0) -> Tabulated:
        """Read two columns (time [s], angle) from a CSV file with an optional header line.

        ``degrees`` and ``ratio`` convert a steering-wheel angle in degrees to front wheel radians.
        """
        try:
            data = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
        except ValueError:
            data = np.loadtxt(path, delimiter=",", ndmin=2, comments="#", skiprows=1)
        except OSError as exc:
            raise ValueError(f"table file {str(path)!r}: cannot be read ({exc.strerror or exc})") from None
        if data.shape[1] < 2:
            raise ValueError(f"table file {str(path)!r}: needs two columns, time and angle")
        angle = data[:, 1] / ratio
        return cls(data[:, 0], np.deg2rad(angle) if degrees else angle)

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.times), np.array(self.front_wheel_rad)[:, None]

    def describe(self) -> str:
        return f"tabulated front wheel angle, {len(self.times)} points from {self.times[0]:g} to {self.times[-1]:g} s"
