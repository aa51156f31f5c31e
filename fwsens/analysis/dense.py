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
  derivative), accurate to the fourth power of the output step.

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
>>> bool(abs(y[0] - res.y[57, 0]) < 1e-14)
True
"""

from __future__ import annotations

import bisect
import operator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from fwsens.model.inputs import StepSteer
from fwsens.units import kmh_to_ms

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from fwsens.simulation.core import Result


def _expm(a: np.ndarray) -> np.ndarray:
    """scipy's matrix exponential, imported when first needed (scipy.linalg costs ~0.35 s of CPU to import)."""
    from scipy.linalg import expm

    return np.asarray(expm(a))


class HermiteSpline:
    """The cubic Hermite interpolant through ``y`` and ``dydx`` at ``x``: the numbers of scipy's
    ``CubicHermiteSpline(x, y, dydx, axis=0)``, without importing scipy.interpolate (~0.6 s of CPU).

    Built and evaluated with scipy's floating-point operations in scipy's order (``tests/test_dense.py``
    compares the two for exact equality): per interval ``[x_i, x_i+1)`` (the last one closed) the
    coefficients ``c[0] = t/dx, c[1] = (slope - dydx_i)/dx - t, c[2] = dydx_i, c[3] = y_i`` with
    ``slope = (y_i+1 - y_i)/dx``, ``t = (dydx_i + dydx_i+1 - 2 slope)/dx`` (its ``CubicHermiteSpline``),
    evaluated at ``s = x - x_i`` as ``sum_k c[3-k] s**k`` with the powers accumulated term by term and
    the derivative's factors ``k (k-1) ...`` applied after (its ``PPoly`` evaluation, ``_ppoly.pyx``);
    outside ``[x_0, x_-1]`` the first or last polynomial extrapolates, NaN gives NaN.

    Attributes
    ----------
    x
        The knots (m + 1,), increasing.
    c
        The coefficients (4, m, ...) of each interval, highest power first (scipy's ``PPoly.c``).

    Examples
    --------
    >>> import numpy as np
    >>> from fwsens.dense import HermiteSpline
    >>> spline = HermiteSpline([0.0, 1.0], np.array([0.0, 1.0]), np.array([0.0, 0.0]))
    >>> float(spline(0.5)), float(spline(0.5, 1))
    (0.5, 1.5)
    """

    def __init__(self, x: ArrayLike, y: ArrayLike, dydx: ArrayLike) -> None:
        # scipy's checks (interpolate/_cubic.py prepare_input), in its order and words
        xa = np.asarray(x)
        if np.iscomplexobj(xa):
            raise ValueError("`x` must contain real values.")
        xa = xa.astype(np.float64)
        ya, da = np.asarray(y, dtype=np.float64), np.asarray(dydx)
        if ya.shape != da.shape:
            raise ValueError("The shapes of `y` and `dydx` must be identical.")
        da = da.astype(np.float64, copy=False)
        if xa.ndim != 1:
            raise ValueError("`x` must be 1-dimensional.")
        if xa.shape[0] < 2:
            raise ValueError("`x` must contain at least 2 elements.")
        if ya.ndim == 0 or xa.shape[0] != ya.shape[0]:
            raise ValueError("The length of `y` along `axis`=0 doesn't match the length of `x`")
        if not np.all(np.isfinite(xa)):
            raise ValueError("`x` must contain only finite values.")
        if not np.all(np.isfinite(ya)):
            raise ValueError("`y` must contain only finite values.")
        if not np.all(np.isfinite(da)):
            raise ValueError("`dydx` must contain only finite values.")
        dx = np.diff(xa)
        if np.any(dx <= 0):
            raise ValueError("`x` must be strictly increasing sequence.")
        dxr = dx.reshape((dx.shape[0],) + (1,) * (ya.ndim - 1))
        slope = np.diff(ya, axis=0) / dxr
        t = (da[:-1, ...] + da[1:, ...] - 2 * slope) / dxr
        self.c = np.ascontiguousarray(np.stack((t / dxr, (slope - da[:-1, ...]) / dxr - t, da[:-1, ...],
                                                ya[:-1, ...])), dtype=np.float64)
        self.x = np.ascontiguousarray(xa, dtype=np.float64)
        self._knots = self.x.tolist()  # the interval search of a scalar, on Python floats (C doubles)
        self._flat = self.c.reshape(self.c.shape[0], self.c.shape[1], -1)
        # (m, 4, ...): one interval's coefficients, lowest power first (the order of scipy's sum)
        self._rows = np.ascontiguousarray(np.moveaxis(self._flat, 1, 0)[:, ::-1])
        self._column = (-1, 1)  # a vector over the powers, broadcast over the components
        self._factor_cache: dict[int, np.ndarray] = {}

    def __call__(self, x: ArrayLike, nu: int = 0) -> np.ndarray:
        """The ``nu``-th derivative at ``x`` (scalar or array): shape ``x.shape + y.shape[1:]``."""
        nu = operator.index(nu)
        if nu < 0:
            raise ValueError("Order of derivative cannot be negative")
        if isinstance(x, float):  # a Python or numpy float: the events' root finding, one time at a time
            return self._at(x, nu)
        xq = np.asarray(x)
        if xq.ndim == 0:
            return self._at(float(xq), nu)
        flat = np.ascontiguousarray(xq.ravel(), dtype=np.float64)
        # the interval with x_i <= x < x_i+1, the last one for x at or beyond the end, the first below it (scipy's
        # find_interval, whose binary search finds the same interval of increasing knots)
        ks = np.clip(np.searchsorted(self.x, flat, side="right") - 1, 0, len(self.x) - 2)
        out = self._poly(self._flat[:, ks, :], (flat - self.x[ks])[:, None], nu)
        out[np.isnan(flat)] = np.nan
        return out.reshape(xq.shape + self.c.shape[2:])

    def _at(self, xval: float, nu: int) -> np.ndarray:
        """:meth:`__call__` at one time: :meth:`_poly`'s terms formed in two array products and summed in its
        order (fewer numpy calls than term by term, the same bits)."""
        knots = self._knots
        k = min(max(bisect.bisect_right(knots, xval) - 1, 0), len(knots) - 2)
        s = xval - knots[k]
        n = self.c.shape[0]
        if nu >= n:
            out = np.zeros(self._rows.shape[2:])
        else:
            z = [1.0]  # the powers of s as scipy accumulates them: z *= s after each term
            for _ in range(n - nu - 1):
                z.append(z[-1] * s)
            terms = self._rows[k, nu:] * np.array(z).reshape(self._column)  # c[n-1-kp] z_kp for kp >= nu
            if nu:  # the derivative's factors, after the power (scipy's order; a factor 1 changes no bit)
                terms *= self._factors(nu)
            out = terms[0] + 0.0  # scipy's sum starts from 0.0: a -0.0 first term becomes 0.0
            for j in range(1, n - nu):
                out += terms[j]
        if xval != xval:
            out[...] = np.nan
        return out if self.c.ndim == 3 else out.reshape(self.c.shape[2:])

    def _factors(self, nu: int) -> np.ndarray:
        """``kp (kp-1) ... (kp-nu+1)`` for ``kp = nu .. 3``, multiplied up from 1.0 as scipy does (a column)."""
        if nu not in self._factor_cache:
            out = []
            for kp in range(nu, self.c.shape[0]):
                prefactor = 1.0
                for i in range(kp, kp - nu, -1):
                    prefactor *= i
                out.append(prefactor)
            self._factor_cache[nu] = np.array(out).reshape(self._column)
        return self._factor_cache[nu]

    @staticmethod
    def _poly(c: np.ndarray, s: float | np.ndarray, nu: int) -> np.ndarray:
        """scipy's ``evaluate_poly1`` (derivative order ``nu`` >= 0) on coefficients ``c`` (k, ...) at ``s``."""
        n = c.shape[0]
        res = np.zeros(c.shape[1:])
        z: float | np.ndarray = 1.0
        for kp in range(n):
            if kp < nu:
                continue
            prefactor = 1.0
            for i in range(kp, kp - nu, -1):
                prefactor *= i
            res = res + c[n - kp - 1] * z * prefactor
            if kp < n - 1:  # kp >= nu here
                z = z * s
        return res


@dataclass(eq=False)
class DenseSolution:
    """``y(t)`` and ``y'(t)`` of every coupled component (``model.coupled_names`` order) at any time of the run.

    ``exact``: True when the values are the closed-form solution, False for the Hermite interpolant.
    """

    exact: bool
    t0: float
    t1: float
    _aug: np.ndarray | None = field(default=None, repr=False)
    _spline: HermiteSpline | None = field(default=None, repr=False)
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
            col = self._from_anchor(t) if self._anchors is not None else _expm(t * self._aug)[:, n]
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

    def interpolant(self, t: np.ndarray) -> HermiteSpline:
        """Cubic Hermite interpolant through the solution at ``t`` and its derivative there: a cheap first
        guess for root finding, polished on the solution itself."""
        if self._spline is not None:
            return self._spline
        y = self.samples(t)
        assert self._aug is not None
        n = self._aug.shape[0] - 1
        dy = y @ self._aug[:n, :n].T + self._aug[:n, n]
        return HermiteSpline(np.asarray(t, dtype=float), y, dy)

    def samples(self, t: np.ndarray) -> np.ndarray:
        """``y`` at every time of an increasing ``t`` (n_t, n_y); on a uniform grid by one propagator."""
        t = np.asarray(t, dtype=float)
        h = np.diff(t)
        if self._aug is None or t.size < 2 or np.ptp(h) > 1e-12 * h.max() or t[0] != 0.0:
            return np.array([self(tk)[0] for tk in t])
        n = self._aug.shape[0] - 1
        step = _expm(float(h.mean()) * self._aug)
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
    if np.any(result.y[0] != 0.0) or len(result.model.inputs) != 1:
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
                   for tk, yk in zip(t, result.y)])
    return DenseSolution(False, float(t[0]), float(t[-1]), _spline=HermiteSpline(t, result.y, dy))
