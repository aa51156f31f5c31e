"""The solution of a run between its output samples, for locating event times.

Events (zero points, extrema, settling) are located by root finding on a
continuous solution, never by interpolating samples linearly:

- a linear model under a step input held from t = 0, starting from rest (the
  study's experiment), has the closed-form solution
  ``y(t) = [exp(t M_aug)]_{:n, n}`` of the coupled system ``y' = M y + N u``
  augmented by the constant input (``M_aug = [[M, N u], [0, 0]]``): exact to
  rounding at any time;
- any other run is interpolated by cubic Hermite polynomials through the
  samples and the coupled right-hand side evaluated there (the kernel's own
  derivative; :class:`scipy.interpolate.CubicHermiteSpline`), accurate to the
  fourth power of the output step.

Examples
--------
>>> import fwsens
>>> from fwsens.dense import dense_solution
>>> from fwsens.maneuvers import StepSteer
>>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")
>>> sol = dense_solution(res)
>>> sol.exact
True
>>> y, dy = sol(res.t[57])
>>> bool(abs(y[0] - res.coupled[57, 0]) < 1e-14)
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.interpolate import CubicHermiteSpline
from scipy.linalg import expm

from fwsens.model.inputs import StepSteer
from fwsens.units import kmh_to_ms

if TYPE_CHECKING:
    from fwsens.simulation.core import Result


@dataclass(eq=False)
class DenseSolution:
    """``y(t)`` and ``y'(t)`` of every coupled component (``model.coupled_names`` order) at any time of the run.

    ``exact``: True when the values are the closed-form solution, False for the Hermite interpolant.
    """

    exact: bool
    t0: float
    t1: float
    _aug: np.ndarray | None = field(default=None, repr=False)
    _spline: CubicHermiteSpline | None = field(default=None, repr=False)
    _cache: dict[float, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)
    _anchors: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)  # times, augmented states

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        t = float(t)
        if not self.t0 <= t <= self.t1:
            raise ValueError(f"t = {t!r}: accepted [{self.t0:g}, {self.t1:g}] s (the run)")
        hit = self._cache.get(t)
        if hit is not None:
            return hit
        if self._aug is not None:
            n = self._aug.shape[0] - 1
            col = self._from_anchor(t) if self._anchors is not None else expm(t * self._aug)[:, n]
            out = (col[:n].copy(), self._aug[:n] @ col)
        else:
            assert self._spline is not None
            out = (np.asarray(self._spline(t)), np.asarray(self._spline(t, 1)))
        if len(self._cache) < 4096:
            self._cache[t] = out
        return out

    def _from_anchor(self, t: float) -> np.ndarray:
        """``exp(t M_aug) e`` by the Taylor series from the nearest sample (where it is known exactly): the step
        is at most half an output step, so ``|M_aug| tau`` is small and the series converges to rounding in a few
        matrix-vector products (no matrix exponential, whose BLAS calls dominate otherwise)."""
        assert self._anchors is not None and self._aug is not None
        times, cols = self._anchors
        k = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1))
        k = k if abs(times[k] - t) < abs(t - times[k - 1]) else k - 1
        tau = t - float(times[k])
        total = cols[k].copy()
        term = cols[k]
        scale = float(np.abs(total).max())
        for m in range(1, 60):
            term = self._aug @ term * (tau / m)
            total += term
            if float(np.abs(term).max()) <= 1e-18 * scale:
                break
        return total

    def interpolant(self, t: np.ndarray) -> CubicHermiteSpline:
        """Cubic Hermite interpolant through the solution at ``t`` and its derivative there: a cheap first
        guess for root finding, polished on the solution itself."""
        if self._spline is not None:
            return self._spline
        y = self.samples(t)
        assert self._aug is not None
        n = self._aug.shape[0] - 1
        dy = y @ self._aug[:n, :n].T + self._aug[:n, n]
        return CubicHermiteSpline(np.asarray(t, dtype=float), y, dy, axis=0)

    def samples(self, t: np.ndarray) -> np.ndarray:
        """``y`` at every time of an increasing ``t`` (n_t, n_y); on a uniform grid by one propagator."""
        t = np.asarray(t, dtype=float)
        h = np.diff(t)
        if self._aug is None or t.size < 2 or np.ptp(h) > 1e-12 * h.max() or t[0] != 0.0:
            return np.array([self(tk)[0] for tk in t])
        n = self._aug.shape[0] - 1
        step = expm(float(h.mean()) * self._aug)
        col = np.zeros(n + 1)
        col[n] = 1.0
        cols = np.empty((t.size, n + 1))
        for k in range(t.size):
            cols[k] = col
            col = step @ col
        if self._anchors is None:
            self._anchors = (t.copy(), cols)
        return cols[:, :n].copy()


def _step_from_rest(result: Result) -> float | None:
    """The held input of a step applied at t = 0 from rest, or None if the run is not of that kind."""
    steer = result.steer
    if not (isinstance(steer, StepSteer) and steer.t0 == 0.0 and steer.rate_deg_s is None):
        return None
    if np.any(result.coupled[0] != 0.0) or len(result.model.inputs) != 1:
        return None
    return float(steer.front_wheel_rad)


def dense_solution(result: Result) -> DenseSolution:
    """The continuous solution of ``result`` (closed form where it exists, see the module docstring)."""
    model, t = result.model, np.asarray(result.t, dtype=float)
    V = kmh_to_ms(result.speed_kmh)
    delta = _step_from_rest(result) if model.linear else None
    if delta is not None:
        n = model.n_y
        M = model.jac(0.0, np.zeros(n), result.params, V_mps=V, delta=0.0)
        N = model.kernel_function("rhs_u", 0.0, None, result.params, V_mps=V)
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n] = M
        aug[:n, n] = N @ np.atleast_1d(delta)
        return DenseSolution(True, float(t[0]), float(t[-1]), _aug=aug)
    steer = result.steer
    dy = np.array([model.rhs(tk, yk, result.params, V_mps=V, delta=None if steer is None else steer(tk))
                   for tk, yk in zip(t, result.coupled)])
    return DenseSolution(False, float(t[0]), float(t[-1]), _spline=CubicHermiteSpline(t, result.coupled, dy, axis=0))
