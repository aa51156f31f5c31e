"""Identify a vehicle's design variables from measured runs, with honest uncertainty.

:func:`identify` fits any subset of the design variables by weighted least squares (scipy's
``least_squares``, trust-region reflective with bounds, Levenberg-Marquardt without) to the measured channels
of one or more runs (:mod:`fwsens.measurements`), at several speeds and manoeuvres at once. The residuals are
``(model - measured) / sigma`` per channel; their Jacobian is the exact DDM sensitivity of every channel
(states directly, outputs such as ``a_y`` through their derived derivatives), never finite differences
unless asked (``jacobian="fd"``, for comparison). Works for linear (``exact``) and nonlinear (``cvodes``)
models.

The result carries the estimates, standard errors, covariance and correlation (from the Fisher information
``J^T J`` of the weighted residuals), confidence intervals (Wald, and profile likelihood for chosen
variables), residual statistics per channel and the identifiability analysis before and after the fit.

:func:`identifiability` decomposes the Fisher information of an experiment (measured or planned): every
direction in the design variables the data cannot determine is reported in words, which combination of which
variables, and why (for example: ``m, I, Kf and Kr`` scaled together leave every lateral signal unchanged, so
only their ratios can be measured). The fit refuses such a problem with that explanation unless the user fixes
what it names. :func:`design` ranks candidate manoeuvres and speeds by how much each would improve the
experiment (D- or A-optimal, or one variable's confidence interval).

Examples
--------
>>> import fwsens
>>> from fwsens import identify, measurements
>>> from fwsens.maneuvers import StepSteer
>>> step = StepSteer(steering_wheel_deg=40, ratio=16, rate_deg_s=200)
>>> plan = [measurements.Experiment.planned(v, step, t_end=3.0, sample_rate_hz=50,
...                                          noise={"r": 0.002, "a_y": 0.05}) for v in (60, 100)]
>>> runs = measurements.synthesize("bicycle_fws", {"Kf": 42000, "Kr": 31000}, plan, seed=3)
>>> fit = identify.identify("bicycle_fws", runs, free=["Kf", "Kr"])
>>> [round(fit.estimates[k], -2) for k in ("Kf", "Kr")]
[42000.0, 31000.0]
>>> bool(fit.ci_lower["Kf"] < 42000 < fit.ci_upper["Kf"])
True
>>> print(identify.identifiability("bicycle_fws", plan, free=["m", "I", "Kf", "Kr"]).describe())
... # doctest: +ELLIPSIS
1 direction cannot be determined from this experiment: m, I, Kf and Kr scaled together by one factor ...
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from fwsens._resources import check_memory
from fwsens.errors import SolverError
from fwsens.inference.measurements import (
    Experiment,
    Run,
    channel_kinds,
    estimate_noise,
    out_of_range,
    predict,
    predicted_channels,
)
from fwsens.model.core import Model, load_model

#: A singular value of the scaled, weighted Jacobian below this fraction of the largest is a direction the
#: data cannot determine at all (structurally, to the precision of the sensitivities: exact ~1e-13,
#: cvodes at rtol 1e-10 ~1e-9).
# a profile refit's relative tolerance on chi2 and the step: the profile is read where it crosses its threshold
# (chi2 + about 4), so a relative 1e-10 of chi2 (2e-4 for the 2e6 of a million samples) moves an interval's end by
# 5e-5 of a standard error; tighter lies below the noise of the ODE solve (rtol 1e-10), where steps are rejected
PROFILE_TOL = 1e-10
#: Rows of the residuals factored at once by :meth:`_Problem.factor`.
FACTOR_ROWS = 1 << 16
STRUCTURAL = 1e-6
#: A direction whose 95 % interval is wider than this (relative, +-) is reported as poorly determined.
POOR = 0.5
#: Components of a direction smaller than this fraction of its largest are left out of its description.
NEGLIGIBLE = 0.05


class Unidentifiable(ValueError):
    """The data cannot determine the free design variables; the message says which combination and why."""


# ---- the residual problem --------------------------------------------------------------------------------------

class _Problem:
    """Weighted residuals of runs as a function of the free design variables, and their DDM Jacobian."""

    def __init__(self, model: Model, runs: Sequence[Experiment], free: Sequence[str], base: np.ndarray,
                 sigma: Sequence[Mapping[str, float]], method: str, rtol: float, atol: float) -> None:
        self.model, self.runs, self.free = model, list(runs), list(free)
        self.idx = [model.parameter_names.index(n) for n in free]
        self.base = base.copy()
        self.sigma = [dict(s) for s in sigma]
        self.method, self.rtol, self.atol = method, rtol, atol
        self.solves = 0
        self.stage = "fit"
        self.progress: Callable[[int, str], None] | None = None
        self._cache: tuple[bytes, np.ndarray, np.ndarray, list[dict[str, np.ndarray]]] | None = None
        self._factored: tuple[bytes, np.ndarray, np.ndarray, list[dict[str, np.ndarray]]] | None = None

    @property
    def n_residuals(self) -> int:
        return sum(len(run.t) * len(run.channel_names) for run in self.runs)

    def params(self, b_free: np.ndarray) -> np.ndarray:
        b = self.base.copy()
        b[self.idx] = b_free
        return b

    def _solved(self, b_free: np.ndarray,
                pred: list[dict[str, np.ndarray]]) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Per run and channel (in residual order): the weighted residuals and their Jacobian, one channel at a
        time; each run's predicted channels are appended to ``pred``."""
        b = self.params(np.asarray(b_free, dtype=float))
        for run, sig in zip(self.runs, self.sigma):
            values: dict[str, np.ndarray] = {}
            for c, v, J_c in predicted_channels(self.model, b, run, method=self.method, rtol=self.rtol,
                                                atol=self.atol, wrt=self.free):
                if not values:  # the solve is done when the first channel comes
                    self.solves += 1
                    if self.progress is not None:
                        self.progress(self.solves, self.stage)
                values[c] = v
                J_c /= sig[c]
                yield (v - (run.channels[c] if isinstance(run, Run) else v)) / sig[c], J_c
                del J_c
            pred.append(values)

    def evaluate(self, b_free: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[dict[str, np.ndarray]]]:
        """Residuals (N,), their Jacobian d r / d b_free (N, p) and the predicted channels by run."""
        key = np.asarray(b_free, dtype=float).tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2], self._cache[3]
        res, jac, pred = [], [], []  # type: ignore[var-annotated]
        for r_c, J_c in self._solved(b_free, pred):
            res.append(r_c)
            jac.append(J_c)
        r, J = np.concatenate(res), np.concatenate(jac)
        self._cache = (key, r, J, pred)
        return r, J, pred

    def factor(self, b_free: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[dict[str, np.ndarray]]]:
        """Residuals (N,), the triangle ``R`` ((p + 1) x (p + 1)) of ``[J | r] = Q R`` and the predicted channels.

        ``R`` is built by rows in chunks (the Jacobian of a long run is never held whole) and carries all a
        Gauss-Newton fit needs: ``R[:, :p]`` has ``J``'s Gram matrix ``J^T J``, its product with ``R[:, p]``
        is ``J^T r`` and ``|R[:, p]| = |r|``; so is any choice of its columns for a subset of the variables.
        """
        key = np.asarray(b_free, dtype=float).tobytes()
        if self._factored is not None:
            if self._factored[0] == key:
                return self._factored[1], self._factored[2], self._factored[3]
            self._factored = None  # the last point's solution goes before the next is solved
        p = len(self.idx)
        R = np.zeros((0, p + 1))
        res: list[np.ndarray] = []
        pred: list[dict[str, np.ndarray]] = []
        for r_c, J_c in self._solved(b_free, pred):
            res.append(r_c)
            for lo in range(0, len(r_c), FACTOR_ROWS):
                hi = min(lo + FACTOR_ROWS, len(r_c))
                R = np.linalg.qr(np.vstack([R, np.column_stack([J_c[lo:hi], r_c[lo:hi]])]),  # type: ignore[assignment]
                                 mode="r")  # (mode "r": the triangle alone, an array)
        if R.shape[0] < p + 1:  # fewer residuals than columns
            R = np.vstack([R, np.zeros((p + 1 - R.shape[0], p + 1))])
        r = np.concatenate(res)
        self._factored = (key, r, R, pred)
        return r, R, pred

    def forget(self) -> None:
        """Drop the cached solutions (after a change of the noise levels)."""
        self._cache = self._factored = None

    def residuals(self, b_free: np.ndarray) -> np.ndarray:
        return self.evaluate(b_free)[0]

    def jacobian(self, b_free: np.ndarray) -> np.ndarray:
        return self.evaluate(b_free)[1]

    def channel_slices(self) -> list[tuple[int, str, slice]]:
        """(run index, channel, slice of the residual vector) in residual order."""
        out, k = [], 0
        for i, run in enumerate(self.runs):
            for c in run.channel_names:
                out.append((i, c, slice(k, k + len(run.t))))
                k += len(run.t)
        return out


def _model(model: Model | str | Path) -> Model:
    return model if isinstance(model, Model) else load_model(model)


def _runs(data: Run | Experiment | Sequence[Experiment], model: Model) -> list[Experiment]:
    runs = [data] if isinstance(data, Experiment) else list(data)
    if not runs:
        raise ValueError("data: no run; accepted one or more runs (fwsens.measurements.read_run / synthesize)")

    kinds = channel_kinds(model)
    for k, run in enumerate(runs):
        if not isinstance(run, Experiment):
            raise ValueError(f"data[{k}]: a {type(run).__name__}; accepted fwsens.measurements.Run or Experiment")
        for c in run.channel_names:
            if c not in kinds:
                raise ValueError(f"data[{k}] ({run.source or 'run'}): channel {c!r}: model {model.name} cannot produce "
                                 f"it; accepted {', '.join(kinds)}")
    return runs


def _free(model: Model, free: Sequence[str], fixed: Sequence[str] = ()) -> list[str]:
    if isinstance(free, str):
        free = [free]
    names = model.parameter_names
    out = []
    for k, n in enumerate(free):
        if n not in names:
            raise ValueError(f"free[{k}] = {n!r}: not a design variable of {model.name}; accepted {', '.join(names)}")
        if n in out:
            raise ValueError(f"free[{k}] = {n!r} is repeated; accepted each design variable once")
        out.append(n)
    for k, n in enumerate(fixed):
        if n not in names:
            raise ValueError(f"fixed[{k}] = {n!r}: not a design variable of {model.name}; accepted {', '.join(names)}")
    out = [n for n in out if n not in fixed]
    if not out:
        raise ValueError(f"free = {list(free)}: nothing left to fit; accepted at least one of {', '.join(names)}")
    return out


def _scale(b: np.ndarray) -> np.ndarray:
    """The size of each variable, for relative coordinates: |b|, or 1 where b is 0."""
    s = np.abs(b)
    return np.where(s > 0, s, 1.0)


# ---- identifiability -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Direction:
    """A combination of design variables the experiment determines badly or not at all.

    ``weights`` are a unit vector in relative changes (d b_j / b_j, or d b_j where b_j = 0), signed so that the
    largest is positive; ``singular_value`` is how much the weighted residual norm changes per unit relative
    step along it (the data's information on it is its square); ``half_width`` the 95 % interval of a relative
    step along it (1.96 / singular value, inf when it is 0); ``signal_change`` the rms change of the predicted
    channels, in noise standard deviations, for a 1 % step along it computed by solving the model again
    (None for a poorly determined direction).
    """

    weights: dict[str, float]
    singular_value: float
    half_width: float
    structural: bool
    signal_change: float | None = None
    #: the rms change of the signals (noise standard deviations) for a 1 % step along the best-determined
    #: direction, to first order: what ``signal_change`` compares with
    reference_change: float | None = None

    def involved(self) -> list[str]:
        top = max(abs(w) for w in self.weights.values())
        return [n for n, w in self.weights.items() if abs(w) >= NEGLIGIBLE * top]

    def common_factor(self) -> bool:
        """Whether the direction is all involved variables changing by one relative factor (a scale)."""
        w = [self.weights[n] for n in self.involved()]
        return len(w) >= 2 and max(w) - min(w) <= 0.02 * max(abs(x) for x in w)

    def combination(self) -> str:
        """The direction as relative changes, e.g. ``+1.00 dlf/lf - 0.61 dlr/lr``."""
        top = max(abs(w) for w in self.weights.values())
        parts = []
        for n in self.involved():
            w = self.weights[n] / top
            parts.append(f"{'-' if w < 0 else '+'} {abs(w):.2f} d{n}/{n}")
        text = " ".join(parts)
        return text[2:] if text.startswith("+ ") else "-" + text[2:]

    def describe(self) -> str:
        names = self.involved()
        listed = _and(names)
        if self.structural and len(names) == 1:
            what = f"{names[0]} has no effect on the measured signals"
        elif self.structural and self.common_factor():
            ratios = ", ".join(f"{n}/{names[0]}" for n in names[1:])
            what = (f"{listed} scaled together by one factor leave every measured signal unchanged, so only their "
                    f"ratios ({ratios}) can be determined, not their size")
        elif self.structural:
            what = (f"changing {listed} in the proportion {self.combination()} leaves every measured signal "
                    "unchanged to first order: the data determine only the other combinations of them")
        else:
            what = (f"the combination {self.combination()} of {listed} is poorly determined: its 95 % interval is "
                    f"+-{100 * self.half_width:.3g} %")
        if self.signal_change is not None:
            what += (f" (a 1 % step along it changes the signals by an rms of {self.signal_change:.2g} noise standard "
                     "deviations per sample")
            what += (f", against {self.reference_change:.2g} along the best-determined direction)"
                     if self.reference_change else ")")
        return what


def _and(names: Sequence[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


@dataclass(frozen=True)
class Identifiability:
    """The Fisher information of an experiment for the free design variables, in relative coordinates.

    ``fim`` (p, p) is ``J^T J`` of the weighted residuals with respect to relative changes of the free
    variables; ``singular_values`` (descending) and ``directions`` (rows, unit vectors) its decomposition;
    ``unidentifiable`` the directions it cannot determine, ``poorly`` those with a 95 % interval wider than
    :data:`POOR`; ``relative_se`` each variable's standard error relative to its value (inf when some
    direction through it is undetermined).
    """

    free: tuple[str, ...]
    values: dict[str, float]
    fim: np.ndarray
    singular_values: np.ndarray
    directions: np.ndarray
    unidentifiable: tuple[Direction, ...]
    poorly: tuple[Direction, ...]
    relative_se: dict[str, float]
    #: no free variable changes the measured signals at all (e.g. a steering input that stays 0)
    unexcited: bool = False

    @property
    def rank(self) -> int:
        return len(self.free) - len(self.unidentifiable)

    @property
    def identifiable(self) -> bool:
        return not self.unidentifiable

    def fixable(self) -> list[str]:
        """Design variables any one of which, fixed, removes an undetermined direction (one per direction)."""
        return sorted({n for d in self.unidentifiable for n in d.involved()}, key=self.free.index)

    def suggested_fix(self) -> list[str]:
        """As many variables as there are undetermined directions whose fixing removes them all (the columns of
        the directions' matrix a pivoted QR picks first)."""
        from scipy.linalg import qr

        if not self.unidentifiable:
            return []
        V = np.array([[d.weights[n] for n in self.free] for d in self.unidentifiable])
        piv = qr(V, pivoting=True)[2]
        return [self.free[j] for j in sorted(piv[:len(self.unidentifiable)])]

    def describe(self) -> str:
        """In words: what the experiment cannot determine and why, or that it determines every variable."""
        if self.unexcited:
            lines = [f"the runs do not excite the model: no free design variable ({', '.join(self.free)}) changes "
                     "the measured signals (is the steering input zero, or are the channels unaffected by them?). "
                     "Drive a manoeuvre that steers"]
        elif self.unidentifiable:
            n = len(self.unidentifiable)
            fix = self.fixable()
            how = (f"Fix {fix[0]}" if len(fix) == 1 else f"Fix one of {_or(fix)}" if n == 1 else
                   f"Fix {n} of {_and(fix)} that leave no direction free, e.g. {_and(self.suggested_fix())}")
            lines = [f"{n} direction{'s' if n > 1 else ''} cannot be determined from this experiment: "
                     + "; ".join(d.describe() for d in self.unidentifiable)
                     + f". {how} (give {'its value' if n == 1 else 'their values'} and leave "
                     f"{'it' if n == 1 else 'them'} out of free), or measure something that sees "
                     f"{'it' if n == 1 else 'them'}."]
        else:
            worst = max(self.relative_se, key=lambda k: self.relative_se[k])
            lines = [f"every free design variable ({', '.join(self.free)}) is identifiable from this experiment "
                     f"(rank {self.rank} of {len(self.free)}; largest relative standard error "
                     f"{100 * self.relative_se[worst]:.3g} % for {worst})"]
        if self.poorly:
            lines.append("poorly determined: " + "; ".join(d.describe() for d in self.poorly))
        return ". ".join(lines)


def _or(names: Sequence[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]


def _decompose(problem: _Problem, b_free: np.ndarray, J: np.ndarray, *, probe: bool = True) -> Identifiability:
    """Identifiability from the Jacobian ``J`` (d r / d b_free) at ``b_free``, or any matrix of its Gram matrix
    (the factor of :meth:`_Problem.factor`): only singular values and right singular vectors are read."""
    scale = _scale(b_free)
    Jr = J * scale[None, :]
    _, s, Vt = np.linalg.svd(Jr, full_matrices=False)
    smax = s[0] if s.size and s[0] > 0 else 1.0
    n_res = max(problem.n_residuals, 1)
    #: below this the signals change by less than 1e-9 noise standard deviations for a 100 % change of anything
    unexcited = not s.size or s[0] * math.sqrt(1.0 / n_res) < 1e-9
    reference = 0.01 * float(s[0]) / math.sqrt(n_res) if s.size and not unexcited else None
    free = tuple(problem.free)
    structural = s <= STRUCTURAL * smax
    null = _readable_basis(Vt[structural]) if structural.any() else np.empty((0, len(free)))
    zero: list[Direction] = []
    poor: list[Direction] = []
    for v in null:
        change = _signal_change(problem, b_free, scale * v) if probe and not unexcited else None
        zero.append(Direction(dict(zip(free, v.tolist())), float(np.linalg.norm(Jr @ v)), math.inf, True, change,
                              reference))
    for k in np.flatnonzero(~structural):
        half = 1.96 / s[k]
        if half > POOR:
            v = Vt[k] * np.sign(Vt[k][np.argmax(np.abs(Vt[k]))])
            poor.append(Direction(dict(zip(free, v.tolist())), float(s[k]), half, False, None, reference))
    fim = Jr.T @ Jr
    rel: dict[str, float] = {}
    if zero:
        rel = {n: math.inf for n in free}
        for n in free:  # a variable outside every undetermined direction still has a standard error
            j = free.index(n)
            if all(abs(d.weights[n]) < 1e-8 for d in zero):
                keep = s > STRUCTURAL * smax
                cov = (Vt[keep].T / s[keep] ** 2) @ Vt[keep]
                rel[n] = float(np.sqrt(cov[j, j]))
    else:
        cov = np.linalg.inv(fim)
        rel = {n: float(np.sqrt(cov[j, j])) for j, n in enumerate(free)}
    return Identifiability(free, dict(zip(free, b_free.tolist())), fim, s, Vt, tuple(zero), tuple(poor), rel,
                           bool(unexcited))


def _readable_basis(null: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the span of ``null`` (rows) that says what it is in words where it can: first
    every "scale together" direction in it (equal relative changes of a set of variables, smallest sets
    first), then the rest of the span; each row signed so that its largest entry is positive.

    The SVD's own basis of a null space of dimension 2 or more is an arbitrary rotation, which hides such a
    symmetry (m, I, Kf and Kr scaled together) in mixtures with the other directions.
    """
    from itertools import combinations

    k, p = null.shape
    rows: list[np.ndarray] = []
    if k >= 2:
        proj = null.T @ null  # projector onto the span
        involved = [j for j in range(p) if np.linalg.norm(null[:, j]) > 1e-8]
        for size in range(2, len(involved) + 1):
            for subset in combinations(involved, size):
                if len(rows) == k or len(subset) > 12:
                    break
                u = np.zeros(p)
                u[list(subset)] = 1 / math.sqrt(size)
                if np.linalg.norm(proj @ u - u) > 1e-6:
                    continue
                for r in rows:  # independent of those found (Gram-Schmidt)
                    u = u - (r @ u) * r
                if np.linalg.norm(u) > 1e-6 and all(abs(r @ u) < 1e-9 for r in rows):
                    rows.append(u / np.linalg.norm(u))
    rest = null.copy()
    for r in rows:  # the remainder of the span, orthogonal to what was found
        rest = rest - np.outer(rest @ r, r)
    if rows:
        _, sv, vt = np.linalg.svd(rest, full_matrices=False)
        rest = vt[sv > 1e-6]
    out = [*rows, *rest]
    return np.array([v * np.sign(v[np.argmax(np.abs(v))]) for v in out]).reshape(len(out), p)


def _signal_change(problem: _Problem, b_free: np.ndarray, step: np.ndarray) -> float:
    """rms change of the predicted channels (noise standard deviations) for a 1 % relative step ``step``,
    solving the model again (measured and planned runs alike)."""
    before = problem.factor(b_free)[2]
    moved = (b_free * np.exp(0.01 * step / _scale(b_free)) if np.all(b_free != 0) else b_free + 0.01 * step)
    after = problem.factor(moved)[2]
    d = np.concatenate([(a[c] - b[c]) / sig[c] for a, b, sig, run in zip(after, before, problem.sigma, problem.runs)
                        for c in run.channel_names])
    return float(np.sqrt(np.mean(d ** 2)))


def identifiability(model: Model | str, data: Experiment | Sequence[Experiment], *, free: Sequence[str],
                    params: Mapping[str, float] | None = None, method: str = "auto", rtol: float = 1e-10,
                    atol: float = 1e-12) -> Identifiability:
    """What an experiment (measured runs or planned :class:`~fwsens.measurements.Experiment`) can determine
    about the ``free`` design variables at ``params`` (missing ones nominal).

    Channels without a noise level are weighted as if their noise were 1 % of their largest predicted value.
    """
    m = _model(model)
    runs = _runs(data, m)
    names = _free(m, free)
    b = m.params_vector(params)
    problem = _Problem(m, runs, names, b, _planned_sigma(m, runs, b, method, rtol, atol), method, rtol, atol)
    b_free = b[problem.idx]
    return _decompose(problem, b_free, problem.factor(b_free)[1][:, :-1])


def _planned_sigma(model: Model, runs: Sequence[Experiment], b: np.ndarray, method: str, rtol: float,
                   atol: float) -> list[dict[str, float]]:
    out = []
    for run in runs:
        if all(s is not None for s in run.noise.values()):
            out.append({c: float(s) for c, s in run.noise.items() if s is not None})
            continue
        values, _ = predict(model, b, run, method=method, rtol=rtol, atol=atol)
        out.append({c: s if s is not None else 0.01 * max(float(np.max(np.abs(values[c]))), 1e-12)
                    for c, s in run.noise.items()})
    return out


# ---- the fit ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Profile:
    """The profile likelihood of one design variable: ``chi2`` minimised over the others at each ``values``."""

    name: str
    values: np.ndarray
    chi2: np.ndarray
    threshold: float  # chi2 above the minimum that bounds the confidence interval
    lower: float  # -inf / inf when the profile does not rise above the threshold within the grid
    upper: float
    note: str = ""  # where the profile stopped or reached a bound (empty when it crossed on both sides)


@dataclass(frozen=True)
class ChannelStats:
    """Residuals of one channel of one run: count, mean, rms (SI), rms / noise, lag-1 autocorrelation."""

    run: str
    channel: str
    n: int
    mean: float
    rms: float
    sigma: float
    sigma_estimated: bool
    normalized_rms: float
    autocorrelation: float


@dataclass(frozen=True, eq=False)
class Identification:
    """The result of :func:`identify` (SI units). ``covariance``/``correlation`` are in ``free`` order."""

    model: Model
    free: tuple[str, ...]
    params: dict[str, float]
    start: dict[str, float]
    estimates: dict[str, float]
    std_errors: dict[str, float]
    covariance: np.ndarray
    correlation: np.ndarray
    ci_lower: dict[str, float]
    ci_upper: dict[str, float]
    confidence: float
    chi2: float
    dof: int
    noise_estimated: bool
    channels: tuple[ChannelStats, ...]
    before: Identifiability
    after: Identifiability
    runs: tuple[Experiment, ...]
    predicted: tuple[dict[str, np.ndarray], ...]
    solves: int
    nfev: int
    njev: int
    success: bool
    message: str
    jacobian: str
    profiles: dict[str, Profile] = field(default_factory=dict)
    #: (variable, "lower" | "upper", bound) of every estimate on a bound
    at_bounds: tuple[tuple[str, str, float], ...] = ()
    #: what makes the numbers less than they seem (not converged, a bound active, chi2 out of range, ...)
    warnings: tuple[str, ...] = ()
    #: the bounds the fit used for each free variable: the given ones within the physical range
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    def __repr__(self) -> str:
        est = ", ".join(f"{n}={self.estimates[n]:.5g}+-{self.std_errors[n]:.2g}" for n in self.free)
        return (f"<fwsens Identification of {self.model.name}: {est}; chi2/dof = {self.reduced_chi2:.3g}, "
                f"{self.solves} model solves>")

    def table(self) -> Any:
        """Estimates, standard errors and confidence intervals as a DataFrame (one row per free variable)."""
        import pandas as pd

        units = {q.name: q.unit for q in self.model.parameters}
        rows = []
        for n in self.free:
            p = self.profiles.get(n)
            rows.append({"parameter": n, "unit": units[n], "start": self.start[n], "estimate": self.estimates[n],
                         "std_error": self.std_errors[n],
                         "relative_std_error": self.std_errors[n] / abs(self.estimates[n]) if self.estimates[n]
                         else math.nan,
                         "ci_lower": self.ci_lower[n], "ci_upper": self.ci_upper[n],
                         "profile_lower": p.lower if p else math.nan, "profile_upper": p.upper if p else math.nan})
        return pd.DataFrame(rows)


def _bounds(model: Model, free: Sequence[str], bounds: Mapping[str, Sequence[float]] | None,
            start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.full(len(free), -np.inf), np.full(len(free), np.inf)
    qs = {q.name: q for q in model.parameters}
    for j, n in enumerate(free):
        q = qs[n]
        if q.lower is not None and math.isfinite(q.lower):
            lo[j] = q.lower + (1e-9 * _scale(start[j:j + 1])[0] if q.lower_open else 0.0)
        if q.upper is not None and math.isfinite(q.upper):
            hi[j] = q.upper
    for n, pair in (bounds or {}).items():
        if n not in free:
            raise ValueError(f"bounds[{n!r}]: not a free design variable; accepted {', '.join(free)}")
        try:
            a, b = (float(x) for x in pair)
        except (TypeError, ValueError):
            raise ValueError(f"bounds[{n!r}] = {pair!r}; accepted [lower, upper]") from None
        j = list(free).index(n)
        if not (a < b) or math.isnan(a) or math.isnan(b):
            raise ValueError(f"bounds[{n!r}] = [{a:g}, {b:g}]; accepted lower < upper")
        lo[j], hi[j] = max(lo[j], a), min(hi[j], b)
        if not lo[j] < hi[j]:
            raise ValueError(f"bounds[{n!r}] = [{a:g}, {b:g}] is outside the range of {n} ({qs[n]}); accepted an "
                             "overlapping range")
    for j, n in enumerate(free):
        if not lo[j] <= start[j] <= hi[j]:
            raise ValueError(f"params[{n!r}] = {start[j]:g} (the start) is outside its bounds [{lo[j]:g}, {hi[j]:g}]; "
                             "accepted a start within them")
    return lo, hi


def _channel_stats(problem: _Problem, r: np.ndarray, estimated: Sequence[Mapping[str, bool]]) -> list[ChannelStats]:
    out = []
    for i, c, sl in problem.channel_slices():
        sig = problem.sigma[i][c]
        e = r[sl] * sig
        ac = float(np.corrcoef(e[:-1], e[1:])[0, 1]) if len(e) > 2 and np.std(e) > 0 else math.nan
        out.append(ChannelStats(problem.runs[i].source or f"run {i + 1}", c, len(e), float(np.mean(e)),
                                float(np.sqrt(np.mean(e ** 2))), sig, bool(estimated[i][c]),
                                float(np.sqrt(np.mean(r[sl] ** 2))), ac))
    return out


#: Doubles a fit holds per measured sample, calibrated on a 1e6-sample run (bicycle_fws, yaw rate and lateral
#: acceleration, 5 free design variables and a profile: 0.46 GB peak, 0.08 GB of it the interpreter): the solution
#: (twice, for the allocator's slack), the exact solution's plan and the input, the run, and per channel its
#: Jacobian rows, residuals and prediction (the factor of [J | r] replaces the whole Jacobian and scipy's copies).
def _fit_doubles_per_sample(m: Model, channels: int, n_free: int) -> int:
    return 2 * m.n_y + 16 + channels * (n_free + 6)


def _check_fit_memory(m: Model, runs: Sequence[Run], n_free: int) -> None:
    """A fit whose runs do not fit in memory is refused before anything is solved, with how to resample."""
    need = sum(8 * len(r.t) * _fit_doubles_per_sample(m, len(r.channels), n_free) for r in runs)
    rows = sum(len(r.t) for r in runs)
    check_memory(need, f"a fit of {rows} measured samples ({len(runs)} run(s))",
                 "resample the runs to a lower rate (every k-th row of each file keeps its time and input; the "
                 "docs' identification page says how far that changes the estimate), or fit fewer runs at once")


def identify(model: Model | str, data: Run | Sequence[Run], *, free: Sequence[str],
             params: Mapping[str, float] | None = None, fixed: Sequence[str] = (),
             bounds: Mapping[str, Sequence[float]] | None = None, jacobian: str = "ddm",
             profile: Sequence[str] = (), confidence: float = 0.95, method: str = "auto", rtol: float = 1e-10,
             atol: float = 1e-12, max_nfev: int = 200,
             progress: Callable[[int, str], None] | None = None) -> Identification:
    """Fit the ``free`` design variables of ``model`` to measured runs by weighted least squares.

    Parameters
    ----------
    data
        Runs of :func:`fwsens.measurements.read_run` or :func:`~fwsens.measurements.synthesize`.
    free
        The design variables to fit; ``fixed`` removes names from it (the others keep ``params``' values).
    params
        Start values of the free variables and values of the fixed ones (missing: nominal).
    bounds
        ``{name: (lower, upper)}``, within the variable's physical range (which always applies).
    jacobian
        ``"ddm"`` (exact sensitivities, the default) or ``"fd"`` (scipy's finite differences, for comparison).
    profile
        Free variables whose profile likelihood to compute (a refit of the others on a grid).
    method, rtol, atol
        The simulation backend and its tolerances.
    progress
        Called after every model solve with the count so far and the stage (``"fit"``, ``"refit"``,
        ``"profile <name>"``): ``fwsens fit`` shows it on stderr.

    Channels whose noise level the run does not give have it estimated: first from the data's second
    differences, then from the fit's residuals (and the fit repeated once with those weights); the intervals
    then use Student's t with the residual degrees of freedom. Raises :class:`Unidentifiable` when the data
    cannot determine the free variables, with the combination and what to fix.
    """
    from scipy import optimize, special

    m = _model(model)
    runs = _runs(data, m)
    for k, run in enumerate(runs):
        if not isinstance(run, Run):
            raise ValueError(f"data[{k}]: a planned Experiment without measurements; accepted measured runs")
    if jacobian not in ("ddm", "fd"):
        raise ValueError(f"jacobian = {jacobian!r}; accepted 'ddm' or 'fd'")
    if not (isinstance(confidence, float) and 0.5 <= confidence < 1):
        raise ValueError(f"confidence = {confidence!r}; accepted [0.5, 1)")
    names = _free(m, free, fixed)
    for k, n in enumerate(profile):
        if n not in names:
            raise ValueError(f"profile[{k}] = {n!r}: not a free design variable; accepted {', '.join(names)}")
    b = m.params_vector(params)
    _check_fit_memory(m, [r for r in runs if isinstance(r, Run)], len(names))  # (every one is: checked above)
    sigma: list[dict[str, float]] = []
    estimated: list[dict[str, bool]] = []
    for run in runs:
        sigma.append({c: s if s is not None else max(estimate_noise(run.t, run.channels[c]), 1e-12)  # type: ignore
                      for c, s in run.noise.items()})
        estimated.append({c: s is None for c, s in run.noise.items()})
    noise_estimated = any(any(e.values()) for e in estimated)
    problem = _Problem(m, runs, names, b, sigma, method, rtol, atol)
    problem.progress = progress
    start = b[problem.idx].copy()
    lo, hi = _bounds(m, names, bounds, start)
    before = _decompose(problem, start, problem.factor(start)[1][:, :-1])
    if before.unidentifiable:
        raise Unidentifiable(f"{before.describe()}")
    scale = _scale(start)
    bounded = bool(np.isfinite(lo).any() or np.isfinite(hi).any())

    def solve(x0: np.ndarray, keep: np.ndarray | None = None, pinned: np.ndarray | None = None,
              tol: float = 1e-12) -> Any:
        """least_squares in scaled variables; ``keep`` masks the variables fitted (others ``pinned``); ``tol`` its
        relative tolerance on the cost and the step."""
        mask = np.ones(len(names), bool) if keep is None else keep
        full = start.copy() if pinned is None else pinned.copy()

        def b_of(x: np.ndarray) -> np.ndarray:
            out = full.copy()
            out[mask] = x * scale[mask]
            return out

        jac: Any
        if jacobian == "ddm":
            # least squares on the factor R of [J | r]: the same cost, gradient J^T r and Gram matrix J^T J as
            # on the residuals, hence the same steps, with (p + 1) x p matrices in place of N x p
            fun = lambda x: problem.factor(b_of(x))[1][:, -1]  # noqa: E731
            jac = lambda x: problem.factor(b_of(x))[1][:, :-1][:, mask] * scale[mask]  # noqa: E731
        else:
            fun, jac = (lambda x: problem.residuals(b_of(x))), "2-point"  # noqa: E731
        method_ls = "trf" if bounded or problem.n_residuals < mask.sum() else "lm"
        return optimize.least_squares(fun, x0, jac=jac, bounds=(lo[mask] / scale[mask], hi[mask] / scale[mask])
                                      if method_ls == "trf" else (-np.inf, np.inf), method=method_ls,
                                      x_scale=1.0, max_nfev=max_nfev, xtol=tol, ftol=tol, gtol=1e-10), b_of

    sol, b_of = solve(start / scale)
    nfev, njev = sol.nfev, int(sol.njev or 0)
    if noise_estimated:  # re-estimate the unknown noise levels from the residuals, refit once with them
        r = problem.factor(b_of(sol.x))[0]
        n_total, p = len(r), len(names)
        for i, c, sl in problem.channel_slices():
            if estimated[i][c]:
                e = r[sl] * problem.sigma[i][c]
                dof_c = max(len(e) - p * len(e) / n_total, 1.0)
                problem.sigma[i][c] = max(float(np.sqrt(np.sum(e ** 2) / dof_c)), 1e-12)
        problem.forget()
        problem.stage = "refit"
        sol, b_of = solve(sol.x)
        nfev, njev = nfev + sol.nfev, njev + int(sol.njev or 0)
    est = b_of(sol.x)
    r, R, pred = problem.factor(est)
    J = R[:, :-1]  # (a matrix of the Jacobian's Gram matrix: all the statistics below need)
    after = _decompose(problem, est, J, probe=False)
    dof = len(r) - len(names)
    chi2 = float(r @ r)
    fim = J.T @ J
    try:
        cov = np.linalg.inv(fim)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(fim)
    # with estimated noise the refit's weights already carry the residual variance (chi2/dof ~ 1); its own
    # uncertainty is in the Student t quantile below
    se = np.sqrt(np.diag(cov))
    corr = cov / np.outer(se, se)
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    q = float(special.stdtrit(dof, 0.5 + confidence / 2)) if noise_estimated and dof > 0 else z
    b_full = problem.params(est)
    result_params = dict(zip(m.parameter_names, b_full.tolist()))
    lower, upper = est - q * se, est + q * se
    warnings = _fit_warnings(runs, names, est, lo, hi, m, lower, upper, chi2, dof, noise_estimated,
                             _channel_stats(problem, r, estimated), sol)
    for k, run in enumerate(runs):  # a linear model fitted outside its range: biased, and the intervals hide it
        outside = out_of_range(m, b_full, run, method=method, rtol=rtol, atol=atol)
        if outside:
            out_name = f"data[{k}]" + (f" ({run.source})" if getattr(run, "source", None) else "")
            warnings.append(f"{out_name} leaves the model's range of validity: {'; '.join(outside)}; the estimates "
                            "are biased by what the model leaves out there, and the intervals do not show it")
    profiles: dict[str, Profile] = {}
    threshold = q * q  # chi2 of one degree of freedom (F(1, dof) with estimated noise, as the t interval)
    for n in profile:
        problem.stage = f"profile {n}"
        profiles[n] = _profile(names, n, est, se, chi2, threshold, solve, scale, problem, lo, hi, cov=cov)
        if profiles[n].note:
            warnings.append(f"profile of {n}: {profiles[n].note}")
    return Identification(
        m, tuple(names), result_params, dict(zip(names, start.tolist())), dict(zip(names, est.tolist())),
        dict(zip(names, se.tolist())), cov, corr, dict(zip(names, lower.tolist())), dict(zip(names, upper.tolist())),
        confidence, chi2, dof, noise_estimated, tuple(_channel_stats(problem, r, estimated)), before, after,
        tuple(runs), tuple(pred), problem.solves, nfev, njev, bool(sol.success), str(sol.message), jacobian, profiles,
        tuple(_at_bounds(names, est, lo, hi)), tuple(warnings),
        {n: (float(lo[j]), float(hi[j])) for j, n in enumerate(names)})


def _at_bounds(names: Sequence[str], est: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[tuple[str, str, float]]:
    """(variable, "lower" | "upper", bound) for every estimate on (within 1e-9 relative of) one of its bounds."""
    out = []
    for j, n in enumerate(names):
        tol = 1e-9 * max(abs(est[j]), abs(lo[j]) if math.isfinite(lo[j]) else 0, abs(hi[j]) if math.isfinite(hi[j])
                         else 0, 1e-300)
        if math.isfinite(lo[j]) and est[j] - lo[j] <= tol:
            out.append((n, "lower", float(lo[j])))
        elif math.isfinite(hi[j]) and hi[j] - est[j] <= tol:
            out.append((n, "upper", float(hi[j])))
    return out


def _fit_warnings(runs: Sequence[Experiment], names: Sequence[str], est: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  model: Model, lower: np.ndarray, upper: np.ndarray, chi2: float, dof: int, noise_estimated: bool,
                  channels: Sequence[ChannelStats], sol: Any) -> list[str]:
    """What makes the fit's numbers less than they seem, each in one sentence."""
    from scipy import special

    out = []
    if not sol.success:
        out.append(f"the fit did not converge ({sol.message}): the estimates are where it stopped")
    for n, side, bound in _at_bounds(names, est, lo, hi):
        out.append(f"{n} = {bound:.6g} is on its {side} bound: the estimates and intervals of every variable are "
                   f"conditional on it, and {n}'s own interval is not meaningful")
    qs = {q.name: q for q in model.parameters}
    for j, n in enumerate(names):
        iv = qs[n].interval
        if not (iv.contains(float(lower[j])) and iv.contains(float(upper[j]))):
            out.append(f"the interval of {n}, [{lower[j]:.6g}, {upper[j]:.6g}], leaves its physical range {iv}: "
                       "the data determine it poorly, and the Wald interval (a linearisation) is not to be trusted "
                       "there; see its profile")
    if not noise_estimated and dof > 0:
        hi_q, lo_q = float(special.chdtri(dof, 0.001)), float(special.chdtri(dof, 0.999))
        if chi2 > hi_q:
            out.append(f"chi2/dof = {chi2 / dof:.3g} is above its 99.9 % range ({hi_q / dof:.3g}) for the given noise "
                       "levels: the noise is larger than given or the model does not explain the data; the intervals "
                       f"are too narrow (by about {math.sqrt(chi2 / dof):.2g}x if it is the noise)")
        elif chi2 < lo_q:
            out.append(f"chi2/dof = {chi2 / dof:.3g} is below its 0.1 % range ({lo_q / dof:.3g}) for the given noise "
                       "levels: the noise is smaller than given; the intervals are too wide")
    auto = [c for c in channels if abs(c.autocorrelation) > 0.5]
    if auto:
        out.append("residuals correlated in time (lag-1 autocorrelation > 0.5) for "
                   + ", ".join(f"{c.channel} of {c.run}" for c in auto)
                   + ": the model does not explain these signals to their noise level, and the intervals are too "
                   "narrow")
    seen: dict[int, int] = {}
    for k, run in enumerate(runs):
        twin = next((i for i in seen.values() if runs[i] is run or _same_run(runs[i], run)), None)
        if twin is not None:
            out.append(f"data[{k}] repeats data[{twin}] ({run.source or 'the same run'}): it is counted twice, "
                       "which narrows the intervals by about 1/sqrt(2)")
        seen[k] = k
    return out


def _same_run(a: Experiment, b: Experiment) -> bool:
    return (isinstance(a, Run) and isinstance(b, Run) and a.speed_kmh == b.speed_kmh and len(a.t) == len(b.t)
            and bool(np.array_equal(a.t, b.t)) and a.channels.keys() == b.channels.keys()
            and all(np.array_equal(a.channels[c], b.channels[c]) for c in a.channels))


def _profile(names: Sequence[str], name: str, est: np.ndarray, se: np.ndarray, chi2_min: float, threshold: float,
             solve: Any, scale: np.ndarray, problem: _Problem, lo: np.ndarray, hi: np.ndarray, n_points: int = 13,
             width: float = 4.0, cov: np.ndarray | None = None) -> Profile:
    """chi2 minimised over the other free variables with ``name`` held on a grid of +-``width`` standard errors,
    cut at its bounds; ``scale`` is the one ``solve`` works in. Each refit starts from its neighbour's solution
    moved along the estimate's covariance (with ``cov``: the others' conditional mean given ``name``, the exact
    minimiser of a quadratic chi2, so a refit needs an iteration or two where the model is nearly linear in them);
    the estimate itself is the centre point, not refitted."""

    j = list(names).index(name)
    keep = np.ones(len(names), bool)
    keep[j] = False
    half = n_points // 2
    a, b = max(est[j] - width * se[j], lo[j]), min(est[j] + width * se[j], hi[j])
    grid = np.concatenate([np.linspace(a, est[j], half + 1)[:-1], np.linspace(est[j], b, half + 1)])
    chi = np.full(len(grid), np.nan)
    centre = half
    notes = []
    chi[centre] = chi2_min  # the fit's own minimum: grid[centre] is the estimate
    slope = cov[:, j] / cov[j, j] if cov is not None and cov[j, j] > 0 else np.zeros(len(names))
    for side in (range(centre + 1, len(grid)), range(centre - 1, -1, -1)):  # outward from the estimate
        x = est.copy()
        for k in side:
            pinned = np.clip(x + (grid[k] - x[j]) * slope, lo, hi)  # the neighbour moved along the covariance
            pinned[j] = grid[k]
            try:
                if keep.any():
                    sol, b_of = solve(pinned[keep] / scale[keep], keep, pinned, tol=PROFILE_TOL)
                    x = b_of(sol.x)
                    chi[k] = 2 * float(sol.cost)
                else:
                    x = pinned
                    r = problem.factor(x)[0]
                    chi[k] = float(r @ r)
            except (ValueError, SolverError) as exc:  # a refit the model cannot solve: the profile stops here
                notes.append(f"stopped at {name} = {grid[k]:.6g} ({str(exc).splitlines()[0]})")
                break
    d = chi - min(chi2_min, float(np.nanmin(chi)))
    lower, upper = -math.inf, math.inf
    for k in range(centre, 0, -1):
        if not np.isfinite(d[k - 1]):
            break
        if d[k - 1] > threshold >= d[k]:
            lower = float(np.interp(threshold, [d[k], d[k - 1]], [grid[k], grid[k - 1]]))
            break
    else:
        if a == lo[j] and np.isfinite(d[0]):
            lower = float(lo[j])  # the profile stays below the threshold down to the bound
    for k in range(centre, len(grid) - 1):
        if not np.isfinite(d[k + 1]):
            break
        if d[k + 1] > threshold >= d[k]:
            upper = float(np.interp(threshold, [d[k], d[k + 1]], [grid[k], grid[k + 1]]))
            break
    else:
        if b == hi[j] and np.isfinite(d[-1]):
            upper = float(hi[j])
    if lower == lo[j] or upper == hi[j]:
        notes.append("the interval reaches a bound of the variable")
    if not math.isfinite(lower) or not math.isfinite(upper):
        notes.append(f"the profile does not rise above the threshold within {width:g} standard errors on "
                     + ("both sides" if not math.isfinite(lower) and not math.isfinite(upper) else
                        "the lower side" if not math.isfinite(lower) else "the upper side")
                     + " (an open interval)")
    return Profile(name, grid, chi, threshold, lower, upper, "; ".join(notes))


def residual_function(model: Model | str, data: Sequence[Run], *, free: Sequence[str],
                      params: Mapping[str, float] | None = None, method: str = "auto", rtol: float = 1e-10,
                      atol: float = 1e-12) -> tuple[Any, Any, np.ndarray]:
    """The fit's weighted residual function, its DDM Jacobian and the start (free variables in SI units),
    for checks: ``fun(b_free) -> (N,)``, ``jac(b_free) -> (N, p)``. Noise levels the runs lack are estimated
    from the second differences, as the fit's first pass does."""
    m = _model(model)
    runs = _runs(data, m)
    names = _free(m, free)
    b = m.params_vector(params)
    sigma = [{c: s if s is not None else max(estimate_noise(run.t, run.channels[c]), 1e-12)  # type: ignore
              for c, s in run.noise.items()} for run in runs]
    problem = _Problem(m, runs, names, b, sigma, method, rtol, atol)
    return problem.residuals, problem.jacobian, b[problem.idx].copy()


# ---- experiment design ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DesignChoice:
    """A candidate run and what adding it to the experiment gives."""

    candidate: Experiment
    label: str
    criterion: float  # larger is better: log det (D), -trace of the covariance (A), -variance of target
    half_width: dict[str, float]  # relative 95 % half-widths of every free variable with it added


def design(model: Model | str, candidates: Sequence[Experiment], *, free: Sequence[str],
           current: Sequence[Experiment] = (), params: Mapping[str, float] | None = None, criterion: str = "D",
           target: str | None = None, labels: Sequence[str] | None = None, method: str = "auto",
           rtol: float = 1e-10, atol: float = 1e-12) -> list[DesignChoice]:
    """Rank candidate runs (manoeuvres, speeds) by how much each, added to ``current``, improves the experiment.

    ``criterion``: ``"D"`` (largest log det of the Fisher information), ``"A"`` (smallest sum of the relative
    variances) or ``"target"`` (smallest confidence interval of the free variable ``target``). Best first.
    """
    m = _model(model)
    names = _free(m, free)
    if criterion not in ("D", "A", "target"):
        raise ValueError(f"criterion = {criterion!r}; accepted 'D', 'A' or 'target'")
    if criterion == "target" and target not in names:
        raise ValueError(f"target = {target!r}; accepted one of the free variables {', '.join(names)}")
    cands = _runs(candidates, m)
    labels = list(labels) if labels is not None else [c.source or f"{c.speed_kmh:g} km/h, {c.steer.describe()}"
                                                      for c in cands]
    if len(labels) != len(cands):
        raise ValueError(f"labels: {len(labels)} for {len(cands)} candidates; accepted one per candidate")
    b = m.params_vector(params)

    def fim_of(runs: Sequence[Experiment]) -> np.ndarray:
        if not runs:
            return np.zeros((len(names), len(names)))
        p = _Problem(m, runs, names, b, _planned_sigma(m, runs, b, method, rtol, atol), method, rtol, atol)
        Jr = p.jacobian(b[p.idx]) * _scale(b[p.idx])[None, :]
        return Jr.T @ Jr

    base = fim_of(list(current))
    out = []
    for cand, label in zip(cands, labels):
        F = base + fim_of([cand])
        eig = np.linalg.eigvalsh(F)
        if eig[-1] <= 0 or eig[0] <= STRUCTURAL ** 2 * eig[-1]:  # a direction still undetermined
            cov = np.full((len(names), len(names)), np.inf)
            value = -math.inf
        else:
            cov = np.linalg.inv(F)
            value = {"D": float(np.sum(np.log(eig))), "A": -float(np.trace(cov)),
                     "target": -float(cov[names.index(target), names.index(target)]) if target else 0.0}[criterion]
        out.append(DesignChoice(cand, label, float(value),
                                {n: float(1.96 * math.sqrt(cov[j, j])) if math.isfinite(cov[j, j]) else math.inf
                                 for j, n in enumerate(names)}))
    return sorted(out, key=lambda c: -c.criterion)
