"""Design optimisation: choose design variables that minimise a response objective, with exact gradients.

:func:`optimize` minimises a weighted sum of objective terms over several runs
(speeds x manoeuvres) with :func:`scipy.optimize.minimize`, subject to bounds and
to constraints on steady-state metrics and stability at each speed. Gradients are
exact derivatives of the same discrete objective the optimiser sees:

- time-domain terms (:class:`StateRMS`, :class:`Tracking`, :class:`FinalState`,
  transient :class:`MetricTerm`) from the DDM sensitivities of each run
  (:func:`fwsens.simulate`), the integrals by the trapezoid rule on the output
  grid, so ``dJ/db`` is the derivative of that very sum;
- steady-state metrics from their closed-form derivatives (:mod:`fwsens.metrics`);
- stability (largest real part of the eigenvalues of ``A``) by eigenvalue
  perturbation ``Re(w^H (dA/db) v / (w^H v))`` with ``dA/db`` the generated kernel
  ``f_bz`` of a linear model (derived symbolically by codegen) and central
  differences of the algebraic function ``A(b)`` for a nonlinear one.

``gradient="adjoint"`` takes the integral terms from :mod:`fwsens.adjoint` instead
(its own Gauss quadrature on the exact propagator, value and gradient alike); it is
cheaper only for models with many design variables (``bench/bench_adjoint.py``: above
about :data:`ADJOINT_FROM`), so ``"auto"`` picks DDM for every shipped model.
``gradient="fd"`` uses central differences of the objective (for checking and for
the benchmark). Every call of :func:`fwsens.simulate` is counted
(:attr:`OptimizationResult.solves`).

Examples
--------
>>> import fwsens
>>> from fwsens.maneuvers import StepSteer
>>> from fwsens.optimize import MetricTerm, Run, optimize
>>> model = fwsens.load_model("bicycle_4ws")
>>> res = optimize(model, free=["k_r"], objective=MetricTerm("sideslip_gain", target=0.0),
...                runs=[Run(80, StepSteer(30, 16))])
>>> round(res.x["k_r"], 4), res.solves      # steady metrics: only the baseline and optimum responses are solved
(0.4029, 2)
>>> res  # doctest: +ELLIPSIS
<fwsens OptimizationResult bicycle_4ws: k_r = 0.4029, J = ... (start ...), ... iterations, 2 solves, gradient ddm, ...>
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import scipy.linalg
import scipy.optimize

from fwsens import _display
from fwsens._validation import Choice, Integer, Interval, check_bool, show
from fwsens.analysis import adjoint
from fwsens.analysis import metrics as _metrics
from fwsens.model.core import Model, ParamsLike, load_model, speed_range
from fwsens.model.inputs import Maneuver, StepSteer
from fwsens.simulation.core import Result, check_tolerances, simulate

__all__ = ["ADJOINT_FROM", "GRADIENTS", "METHODS", "FinalState", "MetricBound", "MetricTerm", "OptimizationResult",
           "Run", "Stability", "StateRMS", "Tracking", "optimize", "stability", "stability_gradient"]

#: Optimisers: with gradients (SLSQP, trust-constr for constraints; L-BFGS-B for bounds only) and gradient-free.
METHODS = ("SLSQP", "trust-constr", "L-BFGS-B", "Nelder-Mead", "Powell")
GRADIENT_FREE = ("Nelder-Mead", "Powell")
GRADIENTS = ("auto", "ddm", "adjoint", "fd")
#: ``gradient="auto"`` uses the adjoint from this many design variables of the model on (bench_adjoint.py).
ADJOINT_FROM = 100
TRANSIENT_METRICS = ("response_time", "peak_response_time", "peak_value", "overshoot")
#: Relative step of central differences (of A for nonlinear models, of the objective for gradient="fd"):
#: truncation ~h^2, rounding ~eps/h balance near eps^(1/3) ~ 6e-6.
FD_REL_STEP = 6e-6

_WEIGHT = Interval(0, unit="")
_MARGIN = Interval(0, lower_open=False, unit="1/s")


# ---- problem description -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    """One run of the objective: a speed [km/h], a steering input, its grid and weight.

    ``t_end`` [s] and ``n_out`` equally spaced outputs from 0 as in :func:`fwsens.simulate`.
    """

    speed_kmh: float
    steer: Maneuver
    t_end: float = 3.0
    n_out: int = 301
    weight: float = 1.0

    def grid(self) -> np.ndarray:
        return np.linspace(0.0, self.t_end, self.n_out)

    def label(self) -> str:
        return f"{self.speed_kmh:g} km/h {self.steer.describe()}"


@dataclass(frozen=True)
class StateRMS:
    """``sqrt(trapz(z_i^2, t) / T)``: the rms of one state over the run (default the side slip, rad)."""

    state: str = "beta"
    weight: float = 1.0

    def describe(self) -> str:
        return f"rms of {self.state}"


@dataclass(frozen=True)
class Tracking:
    """``trapz((z_i - z_ref)^2, t) / T``: mean squared tracking error of one state (default the yaw rate).

    ``reference`` is a reference vehicle (a mapping of design variables of the same model, or a pair
    ``(model, params)`` of another model with the same states; simulated once per run, counted), or a
    table ``(times, values)`` of the state in SI units, interpolated linearly onto each run's grid.
    The mean square (not its root) keeps the objective smooth where the tracking is perfect.
    """

    reference: Any
    state: str = "r"
    weight: float = 1.0

    def describe(self) -> str:
        return f"mean squared tracking error of {self.state}"


@dataclass(frozen=True)
class FinalState:
    """``z_i(T)^2``: the square of one state at the end of the run (default the side slip)."""

    state: str = "beta"
    weight: float = 1.0

    def describe(self) -> str:
        return f"{self.state}(T)^2"


@dataclass(frozen=True)
class MetricTerm:
    """A metric of :mod:`fwsens.metrics`: steady-state at each run's speed or transient of each run.

    The term is the value, its square (``square=True``) or ``(value - target)^2`` when ``target`` is
    given. Transient metrics (``response_time``, ``peak_response_time``, ``peak_value``, ``overshoot``)
    of ``state`` need step-steer runs.
    """

    name: str
    target: float | None = None
    square: bool = False
    state: str = "r"
    weight: float = 1.0

    @property
    def transient(self) -> bool:
        return self.name in TRANSIENT_METRICS

    def describe(self) -> str:
        what = f"{self.name} of {self.state}" if self.transient else self.name
        if self.target is not None:
            return f"({what} - {self.target:g})^2"
        return f"{what}^2" if self.square else what


Term = StateRMS | Tracking | FinalState | MetricTerm


@dataclass(frozen=True)
class MetricBound:
    """``lower <= metric <= upper`` of a steady-state metric at each speed (default: every run's speed)."""

    name: str
    lower: float | None = None
    upper: float | None = None
    speeds_kmh: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Stability:
    """``max Re(eig A) <= -margin`` [1/s] at each speed (default: every run's speed), at rest."""

    margin: float = 0.0
    speeds_kmh: tuple[float, ...] | None = None


Constraint = MetricBound | Stability


# ---- stability and its derivative ----------------------------------------------------------------------
def stability(model: Model, params: ParamsLike, speed_kmh: float) -> float:
    """Largest real part of the eigenvalues of ``A`` at rest [1/s] (as :func:`fwsens.run.stability`)."""
    return float(np.max(np.linalg.eigvals(model.A(params, speed_kmh=speed_kmh)).real))


def dA_db(model: Model, params: ParamsLike, speed_kmh: float) -> tuple[np.ndarray, str]:
    """``dA/db_j`` (n_b, n_z, n_z) at rest and how it was obtained.

    A linear model has it as the generated kernel ``f_bz`` (derived symbolically); for a
    nonlinear model ``A(b)`` at rest is an algebraic function of b, differenced centrally with
    relative step :data:`FD_REL_STEP` (error ~1e-10 relative).
    """
    b = model.params_vector(params)
    if model.linear and "f_bz" in model.kernel_functions:
        derived = model.with_variant("") if model.variant else model
        return derived.kernel_function("f_bz", 0.0, None, b, speed_kmh=speed_kmh), "generated f_bz"
    out = np.empty((model.n_b, model.n_z, model.n_z))
    for j in range(model.n_b):
        h = FD_REL_STEP * max(abs(b[j]), 1e-3)
        up, dn = b.copy(), b.copy()
        up[j] += h
        dn[j] -= h
        out[j] = (model.A(up, speed_kmh=speed_kmh) - model.A(dn, speed_kmh=speed_kmh)) / (2 * h)
    return out, "central differences of A"


def stability_gradient(model: Model, params: ParamsLike, speed_kmh: float) -> tuple[float, np.ndarray]:
    """Largest real part of the eigenvalues of A and its gradient over the model's design variables.

    For a simple eigenvalue ``lambda`` with right and left eigenvectors ``A v = lambda v``,
    ``w^H A = lambda w^H``: ``d lambda/db_j = w^H (dA/db_j) v / (w^H v)`` (:func:`dA_db`); a complex pair
    shares its real part, so either member gives it. At a double eigenvalue (critical damping) the
    real part is not differentiable and the formula gives one of its one-sided values.
    """
    b = model.params_vector(params)
    A = model.A(b, speed_kmh=speed_kmh)
    lam, vl, vr = scipy.linalg.eig(A, left=True, right=True)
    k = int(np.argmax(lam.real))
    v, w = vr[:, k], vl[:, k]
    dA, _ = dA_db(model, b, speed_kmh)
    grad = np.real(np.einsum("a,jab,b->j", w.conj(), dA, v) / (w.conj() @ v))
    return float(lam[k].real), grad


# ---- the problem: free variables -> design vector -> objective, constraints --------------------------------
def _fail(what: str, value: Any, accepted: str, problem: str = " is out of range") -> ValueError:
    return ValueError(f"{what} = {show(value)}{problem}; accepted {accepted}")


class _Problem:
    """The validated problem; evaluates objective and constraints (cached by x) and counts solves."""

    def __init__(self, model: Model, free: Sequence[str], objective: Any, runs: Sequence[Any],
                 bounds: Mapping[str, Sequence[float]] | None, constraints: Sequence[Any],
                 start: Mapping[str, float] | None, params: ParamsLike, gradient: str, fixed_wheelbase: bool,
                 sim_method: str, rtol: float, atol: float) -> None:
        self.model = model
        names = model.parameter_names
        self.base = model.params_vector(params)
        if isinstance(free, str) or not isinstance(free, Sequence) or not free:
            raise _fail("free", free, f"a non-empty list of design variables of {model.name}: {', '.join(names)}",
                        " is not a list")
        for k, n in enumerate(free):
            Choice(names).check(n, f"free[{k}]")
        if len(set(free)) != len(free):
            raise _fail("free", list(free), "each design variable once", ": repeated entry")
        self.free = tuple(free)
        self.fixed_wheelbase = check_bool(fixed_wheelbase, "fixed_wheelbase")
        # b(x) = c + T x: the free variables and, with a fixed wheelbase, lr = L - lf
        self.T = np.zeros((model.n_b, len(self.free)))
        for j, n in enumerate(self.free):
            self.T[names.index(n), j] = 1.0
        self.c = self.base.copy()
        self.c[[names.index(n) for n in self.free]] = 0.0
        self.wheelbase = math.nan
        if self.fixed_wheelbase:
            if "lf" not in self.free or "lr" in self.free or "lr" not in names:
                raise _fail("fixed_wheelbase", True, "a free lf and lr not free (lr = L - lf follows)",
                            f" with free = {list(self.free)}")
            i_lf, i_lr = names.index("lf"), names.index("lr")
            self.wheelbase = float(self.base[i_lf] + self.base[i_lr])
            self.T[i_lr, self.free.index("lf")] = -1.0
            self.c[i_lr] = self.wheelbase
        self.x0 = np.array([self.base[names.index(n)] for n in self.free])
        if start is not None:
            if not isinstance(start, Mapping):
                raise _fail("start", start, "a mapping of free design variables to values", " is not a mapping")
            for n in start:
                Choice(self.free).check(n, "start key")
            self.x0 = np.array([model.parameters[names.index(n)].check(start.get(n, x), f"start[{n!r}]")
                                for n, x in zip(self.free, self.x0)])
        self.lower, self.upper = self._bounds(bounds)
        for n, x, lo, hi in zip(self.free, self.x0, self.lower, self.upper):
            if not lo <= x <= hi:
                raise _fail(f"start[{n!r}]", float(x), f"a value within its bounds [{lo:g}, {hi:g}]")
        # the optimiser works on u = (x - x0) / scale: unit steps are each variable's bound width
        self.scale = self.upper - self.lower
        self.runs = tuple(self._run(r, k) for k, r in enumerate(runs)) if isinstance(runs, Sequence) else ()
        if not self.runs:
            raise _fail("runs", runs, "a non-empty list of Run(speed_kmh, steer, t_end, n_out, weight)",
                        " is not a non-empty list")
        terms = (objective,) if not isinstance(objective, Sequence) else tuple(objective)
        if not terms:
            raise _fail("objective", objective, "a term or a non-empty list of terms", " is empty")
        self.terms = tuple(self._term(t, k) for k, t in enumerate(terms))
        self.constraints = tuple(self._constraint(c, k) for k, c in enumerate(constraints))
        self.sim_method = sim_method
        self.rtol, self.atol = check_tolerances(rtol, atol)
        self.needs_solve = any(not (isinstance(t, MetricTerm) and not t.transient) for t in self.terms)
        gradient = Choice(GRADIENTS).check(gradient, "gradient")
        integral = all(isinstance(t, (StateRMS, Tracking)) or (isinstance(t, MetricTerm) and not t.transient)
                       for t in self.terms)
        if gradient == "auto":
            gradient = "adjoint" if integral and model.linear and model.n_b >= ADJOINT_FROM else "ddm"
        if gradient == "adjoint":
            if not model.linear:
                raise _fail("gradient", "adjoint", "'ddm' or 'fd' for the nonlinear model " + model.name,
                            " needs a linear model")
            if not integral:
                raise _fail("gradient", "adjoint", "'ddm' or 'fd' for final-state and transient terms",
                            " covers integral terms (StateRMS, Tracking) and steady metrics only")
        self.gradient = gradient
        self.solves = 0
        self.adjoint_passes = 0
        self._cache: dict[bytes, dict[str, Any]] = {}
        self._references: dict[int, list[np.ndarray]] = {}
        # each constraint row's scale, fixed here from the start: cfun = slack / scale is then differentiated
        # exactly by grad / scale (a scale that moved with x would need its own derivative)
        self.row_scales: tuple[float, ...] = ()
        self.row_scales = tuple(r["scale"] for r in self._constraint_rows(self.x0))

    # -- validation helpers
    def _bounds(self, bounds: Mapping[str, Sequence[float]] | None) -> tuple[np.ndarray, np.ndarray]:
        names = self.model.parameter_names
        if bounds is not None and not isinstance(bounds, Mapping):
            raise _fail("bounds", bounds, "a mapping of free design variables to [lower, upper]", " is not a mapping")
        bounds = dict(bounds or {})
        for n in bounds:
            Choice(self.free).check(n, "bounds key")
        lo, hi = [], []
        for n in self.free:
            q = self.model.parameters[names.index(n)]
            if n not in bounds:
                if q.lower is None or q.upper is None or q.lower_open:
                    raise ValueError(f"bounds[{n!r}] is missing; accepted [lower, upper] within {q.accepted()} "
                                     "(the model's range is not a closed interval)")
                lo.append(float(q.lower))
                hi.append(float(q.upper))
                continue
            pair = bounds[n]
            if isinstance(pair, (str, bytes)) or not isinstance(pair, Sequence) or len(pair) != 2:
                raise _fail(f"bounds[{n!r}]", pair, f"[lower, upper] within {q.accepted()}", " is not a pair")
            a = q.check(pair[0], f"bounds[{n!r}][0]")
            b = q.check(pair[1], f"bounds[{n!r}][1]")
            if not a < b:
                raise _fail(f"bounds[{n!r}]", list(pair), "lower < upper", " is empty")
            if self.fixed_wheelbase and n == "lf" and b >= self.wheelbase:
                raise _fail("bounds['lf'][1]", b, f"below the wheelbase L = {self.wheelbase:g} m (lr = L - lf > 0)")
            lo.append(a)
            hi.append(b)
        return np.array(lo), np.array(hi)

    def _run(self, r: Any, k: int) -> Run:
        if isinstance(r, Mapping):
            try:
                r = Run(**r)
            except TypeError as exc:
                raise ValueError(f"runs[{k}]: {exc}; accepted keys speed_kmh, steer, t_end, n_out, weight") from None
        if not isinstance(r, Run):
            raise _fail(f"runs[{k}]", r, "a Run or a mapping with its fields", " is not a run")
        speed_range(self.model).check(r.speed_kmh, f"runs[{k}].speed_kmh")
        if not isinstance(r.steer, Maneuver):
            raise _fail(f"runs[{k}].steer", r.steer, "a manoeuvre of fwsens.maneuvers", " is not a manoeuvre")
        Interval(0, unit="s").check(r.t_end, f"runs[{k}].t_end")
        Integer(2, 1_000_000).check(r.n_out, f"runs[{k}].n_out")
        _WEIGHT.check(r.weight, f"runs[{k}].weight")
        return r

    def _term(self, t: Any, k: int) -> Term:
        what = f"objective[{k}]"
        if not isinstance(t, (StateRMS, Tracking, FinalState, MetricTerm)):
            raise _fail(what, t, "StateRMS, Tracking, FinalState or MetricTerm", " is not an objective term")
        _WEIGHT.check(t.weight, f"{what}.weight")
        Choice(self.model.state_names).check(t.state, f"{what}.state")
        if isinstance(t, MetricTerm):
            Choice((*_metrics.STEADY_METRICS, *TRANSIENT_METRICS)).check(t.name, f"{what}.name")
            if t.target is not None:
                Interval().check(t.target, f"{what}.target")
            check_bool(t.square, f"{what}.square")
            if t.transient:
                for j, r in enumerate(self.runs):
                    if not isinstance(r.steer, StepSteer):
                        raise _fail(f"runs[{j}].steer", r.steer.describe(), f"a step steer for the transient metric "
                                    f"{t.name} of {what}", " is not a step")
            elif not self.model.linear:
                raise _fail(f"{what}.name", t.name, f"a time-domain term for the nonlinear model {self.model.name}",
                            " is a steady-state metric of linear models")
        if isinstance(t, Tracking):
            ref = t.reference
            if isinstance(ref, Mapping):
                self.model.params_vector(ref)  # names and ranges, now
            elif isinstance(ref, tuple) and len(ref) == 2 and isinstance(ref[0], (Model, str)):
                other = ref[0] if isinstance(ref[0], Model) else load_model(ref[0])
                if other.state_names != self.model.state_names:
                    raise _fail(f"{what}.reference", other.name, f"a model with states {self.model.state_names}",
                                f" has states {other.state_names}")
                other.params_vector(ref[1])
            else:
                try:
                    times = Interval(lower_open=False, unit="s").check_array(ref[0], f"{what}.reference times")
                    values = Interval().check_array(ref[1], f"{what}.reference values")
                except (TypeError, IndexError, KeyError):
                    raise _fail(f"{what}.reference", ref, "design variables of a reference vehicle, (model, params) "
                                "or a table (times, values)", " is not a reference") from None
                if times.ndim != 1 or times.shape != values.shape or times.size < 2 or np.any(np.diff(times) <= 0):
                    raise _fail(f"{what}.reference", "table", "increasing times and as many values, at least 2",
                                " has the wrong shape")
        return t

    def _constraint(self, c: Any, k: int) -> Constraint:
        what = f"constraints[{k}]"
        if not isinstance(c, (MetricBound, Stability)):
            raise _fail(what, c, "MetricBound or Stability", " is not a constraint")
        if c.speeds_kmh is not None:
            speed_range(self.model).check_array(list(c.speeds_kmh), f"{what}.speeds_kmh")
        if isinstance(c, Stability):
            _MARGIN.check(c.margin, f"{what}.margin")
            return c
        if not self.model.linear:
            raise _fail(f"{what}.name", c.name, f"Stability for the nonlinear model {self.model.name}",
                        " is a steady-state metric of linear models")
        Choice(_metrics.STEADY_METRICS).check(c.name, f"{what}.name")
        if c.lower is None and c.upper is None:
            raise _fail(f"{what}", c.name, "a lower or an upper bound (or both)", " has no bound")
        lo = -math.inf if c.lower is None else Interval().check(c.lower, f"{what}.lower")
        hi = math.inf if c.upper is None else Interval().check(c.upper, f"{what}.upper")
        if not lo < hi:
            raise _fail(f"{what}.upper", hi, f"above lower = {lo:g}")
        return c

    # -- maps
    def params(self, x: np.ndarray) -> np.ndarray:
        return self.c + self.T @ x

    def params_dict(self, x: np.ndarray) -> dict[str, float]:
        return dict(zip(self.model.parameter_names, self.params(x).tolist()))

    def x_of(self, u: np.ndarray) -> np.ndarray:
        return self.x0 + self.scale * np.asarray(u, dtype=float)

    def u_of(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=float) - self.x0) / self.scale

    def constraint_speeds(self, c: Constraint) -> tuple[float, ...]:
        return tuple(c.speeds_kmh) if c.speeds_kmh is not None else tuple(dict.fromkeys(r.speed_kmh for r in self.runs))

    # -- solves
    def solve(self, b: np.ndarray, run: Run) -> Result:
        self.solves += 1
        return simulate(self.model, b, speed_kmh=run.speed_kmh, steer=run.steer, t=run.t_end, n_out=run.n_out,
                        method=self.sim_method, rtol=self.rtol, atol=self.atol)

    def reference(self, term_index: int, term: Tracking, run_index: int, run: Run) -> np.ndarray:
        """The reference history of the tracked state on the run's grid (a reference vehicle solved once)."""
        key = term_index
        refs = self._references.setdefault(key, [None] * len(self.runs))  # type: ignore[list-item]
        if refs[run_index] is None:
            ref = term.reference
            i = self.model.state_names.index(term.state)
            if isinstance(ref, Mapping) or (isinstance(ref, tuple) and isinstance(ref[0], (Model, str))):
                model, p = (self.model, ref) if isinstance(ref, Mapping) else (
                    ref[0] if isinstance(ref[0], Model) else load_model(ref[0]), ref[1])
                self.solves += 1
                res = simulate(model, p, speed_kmh=run.speed_kmh, steer=run.steer, t=run.t_end, n_out=run.n_out,
                               method=self.sim_method, rtol=self.rtol, atol=self.atol)
                refs[run_index] = res.states[:, i].copy()
            else:
                refs[run_index] = np.interp(run.grid(), np.asarray(ref[0], float), np.asarray(ref[1], float))
        return refs[run_index]

    # -- objective
    def evaluate(self, x: np.ndarray, *, gradient: bool = True) -> dict[str, Any]:
        """``J`` and ``dJ/db`` over every model design variable at free values ``x``, with the runs' results."""
        x = np.asarray(x, dtype=float)
        key = x.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        b = self.params(x)
        results: list[Result | None] = [None] * len(self.runs)
        if self.needs_solve and self.gradient != "adjoint":
            results = [self.solve(b, r) for r in self.runs]
        J, dJ, parts = 0.0, np.zeros(self.model.n_b), []
        for k, r in enumerate(self.runs):
            for m, term in enumerate(self.terms):
                v, g = self._term_value(m, term, k, r, b, results[k])
                w = r.weight * term.weight
                J += w * v
                dJ += w * g
                parts.append((k, m, v))
        out = {"J": J, "dJ_db": dJ, "results": results, "parts": parts, "x": x.copy()}
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[key] = out
        return out

    def _term_value(self, m: int, term: Term, k: int, run: Run, b: np.ndarray,
                    res: Result | None) -> tuple[float, np.ndarray]:
        model = self.model
        if isinstance(term, MetricTerm) and not term.transient:
            metric = _metrics.steady_state_metrics(model, b, run.speed_kmh)[term.name]
        elif isinstance(term, MetricTerm):
            assert res is not None
            metric = _metrics.transient_metrics(res, state=term.state)[term.name]
        else:
            metric = None
        if metric is not None:
            assert isinstance(term, MetricTerm)
            value, grad = metric.value, np.asarray(metric.gradient)
            if not math.isfinite(value) or not np.all(np.isfinite(grad)):
                raise ValueError(f"objective[{m}].name = {term.name!r} is NaN at {run.label()} for "
                                 f"{self._describe_x(b)}; accepted a metric that exists for this vehicle")
            if term.target is not None:
                return (value - term.target) ** 2, 2 * (value - term.target) * grad
            if term.square:
                return value ** 2, 2 * value * grad
            return value, grad
        i = model.state_names.index(term.state)
        if self.gradient == "adjoint":
            return self._adjoint_term(m, term, k, run, b, i)
        assert res is not None
        t, z, S = res.t, res.states[:, i], res.sensitivities[:, i, :]
        T = float(t[-1] - t[0])
        if isinstance(term, StateRMS):
            mean = float(np.trapezoid(z ** 2, t)) / T
            rms = math.sqrt(mean)
            dmean = np.trapezoid(2 * z[:, None] * S, t, axis=0) / T
            return rms, (dmean / (2 * rms) if rms > 0 else np.zeros_like(dmean))
        if isinstance(term, Tracking):
            e = z - self.reference(m, term, k, run)
            return float(np.trapezoid(e ** 2, t)) / T, np.trapezoid(2 * e[:, None] * S, t, axis=0) / T
        assert isinstance(term, FinalState)
        return float(z[-1] ** 2), 2 * z[-1] * S[-1]

    def _adjoint_term(self, m: int, term: Term, k: int, run: Run, b: np.ndarray, i: int) -> tuple[float, np.ndarray]:
        W = np.zeros((self.model.n_z, self.model.n_z))
        W[i, i] = 1.0
        ref = None
        if isinstance(term, Tracking):
            values = np.zeros((run.n_out, self.model.n_z))
            values[:, i] = self.reference(m, term, k, run)
            ref = (run.grid(), values)
        sys = adjoint.from_model(self.model, b, run.speed_kmh, "gradient='adjoint'")
        self.adjoint_passes += 1
        res = adjoint.adjoint_gradient(sys, adjoint.Objective(W, np.zeros(self.model.n_z), ref), run.steer,
                                       run.t_end, run.n_out - 1)
        mean, dmean = res.value / run.t_end, res.gradient / run.t_end
        if isinstance(term, Tracking):
            return mean, dmean
        rms = math.sqrt(mean)
        return rms, (dmean / (2 * rms) if rms > 0 else np.zeros_like(dmean))

    def _describe_x(self, b: np.ndarray) -> str:
        names = self.model.parameter_names
        return ", ".join(f"{n} = {b[names.index(n)]:.6g}" for n in self.free)

    # -- constraints: rows c(x) >= 0 in physical units, and their gradients over b
    def constraint_rows(self, x: np.ndarray) -> list[dict[str, Any]]:
        """One row per constraint, speed and side at free values ``x``: value, bounds, ``slack`` (>= 0 when
        satisfied), its gradient ``grad`` over b and ``scale``, the row's fixed unit of slack (:attr:`row_scales`).
        """
        x = np.asarray(x, dtype=float)
        key = b"c" + x.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit["rows"]  # type: ignore[no-any-return]
        rows = self._constraint_rows(x)
        self._cache[key] = {"rows": rows}
        return rows

    def _constraint_rows(self, x: np.ndarray) -> list[dict[str, Any]]:
        """The rows; before :attr:`row_scales` is fixed (at the start) each scale comes from ``x`` itself:
        ``max(1, |lambda|)`` [1/s] of a stability row, the band width of a two-sided metric bound, the larger of
        ``|bound|`` and ``|metric|`` of a one-sided one (so a bound of 0 is not a scale of 0)."""
        b = self.params(x)
        rows: list[dict[str, Any]] = []
        for k, c in enumerate(self.constraints):
            for v in self.constraint_speeds(c):
                if isinstance(c, Stability):
                    lam, g = stability_gradient(self.model, b, v)
                    rows.append({"constraint": k, "name": "stability", "speed_kmh": v, "value": lam,
                                 "lower": -math.inf, "upper": -c.margin, "slack": -c.margin - lam, "grad": -g,
                                 "scale": max(1.0, abs(lam))})
                    continue
                met = _metrics.steady_state_metrics(self.model, b, v)[c.name]
                if not math.isfinite(met.value):
                    raise ValueError(f"constraints[{k}].name = {c.name!r} is NaN at {v:g} km/h for "
                                     f"{self._describe_x(b)}; accepted a metric that exists for this vehicle")
                lo = -math.inf if c.lower is None else float(c.lower)
                hi = math.inf if c.upper is None else float(c.upper)
                bound = lo if math.isfinite(lo) else hi
                scale = (hi - lo) if math.isfinite(hi - lo) else (max(abs(bound), abs(met.value)) or 1.0)
                g = np.asarray(met.gradient)
                if math.isfinite(lo):
                    rows.append({"constraint": k, "name": c.name, "speed_kmh": v, "value": met.value, "lower": lo,
                                 "upper": hi, "slack": met.value - lo, "grad": g, "scale": scale, "side": "lower"})
                if math.isfinite(hi):
                    rows.append({"constraint": k, "name": c.name, "speed_kmh": v, "value": met.value, "lower": lo,
                                 "upper": hi, "slack": hi - met.value, "grad": -g, "scale": scale, "side": "upper"})
        if self.row_scales:
            for r, s in zip(rows, self.row_scales):
                r["scale"] = s
        return rows

    def cfun(self, u: np.ndarray) -> np.ndarray:
        """The constraint function handed to scipy: ``slack / scale`` of every row (>= 0) at scaled ``u``."""
        return np.array([r["slack"] / r["scale"] for r in self.constraint_rows(self.x_of(u))])

    def cjac(self, u: np.ndarray) -> np.ndarray:
        """The exact Jacobian of :meth:`cfun` over ``u`` (the scales are constants)."""
        return np.array([(self.T.T @ r["grad"]) * self.scale / r["scale"] for r in self.constraint_rows(self.x_of(u))])

    def row_label(self, row: Mapping[str, Any]) -> str:
        return f"{row['name']} {row.get('side', 'upper')} at {row['speed_kmh']:g} km/h"


# ---- result ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class OptimizationResult:
    """The outcome of :func:`optimize`.

    Attributes
    ----------
    x, start
        Free design variables at the optimum and at the start, by name (SI).
    params, baseline_params
        Every design variable of the model at the optimum and at the start.
    objective, objective_start
        ``J`` at the optimum and at the start.
    gradient
        ``dJ/dx`` of the free variables at the optimum (physical units; the chain rule through
        ``lr = L - lf`` with a fixed wheelbase); ``gradient_method`` says how it was computed
        (``ddm``, ``adjoint``, ``fd`` or ``none`` for a gradient-free optimiser, then DDM at the end).
    bounds
        ``(lower, upper)`` of each free variable.
    constraints
        One row per constraint and speed at the optimum: value, bounds, slack (>= 0 when satisfied).
    history
        One row per iteration (0: the start): x of each free variable, objective, gradient norm,
        and each constraint row's slack.
    solves
        Calls of :func:`fwsens.simulate` by the optimisation (reference vehicles included; the
        final evaluations of baseline and optimum too). ``adjoint_passes`` counts adjoint solves.
    baseline, optimum
        The runs' results at the start and at the optimum (None where the objective needs no run).
    sensitivities
        ``dJ/db`` of every design variable of the model at the optimum, and ``normalized``:
        the change of J for +1 % of each (``0.01 b dJ/db``).
    """

    model: Model = field(repr=False)
    free: tuple[str, ...]
    x: dict[str, float]
    start: dict[str, float]
    params: dict[str, float]
    baseline_params: dict[str, float]
    objective: float
    objective_start: float
    gradient: np.ndarray
    gradient_method: str
    bounds: tuple[tuple[float, float], ...]
    constraints: pd.DataFrame
    history: pd.DataFrame
    solves: int
    adjoint_passes: int
    iterations: int
    success: bool
    message: str
    method: str
    runs: tuple[Run, ...]
    baseline: tuple[Result | None, ...] = field(repr=False)
    optimum: tuple[Result | None, ...] = field(repr=False)
    sensitivities: pd.DataFrame = field(repr=False)
    fixed_wheelbase: bool = False
    _problem: _Problem | None = field(default=None, repr=False)

    def __repr__(self) -> str:
        """One line: model, optimum, objective (and at the start), iterations, solves, gradient, message.

        Returns
        -------
        str
            The summary line.
        """

        xs = ", ".join(f"{n} = {_display.num(v)}" for n, v in self.x.items())
        return (f"<fwsens OptimizationResult {self.model.name}: {xs}, J = {_display.num(self.objective)} "
                f"(start {_display.num(self.objective_start)}), {self.iterations} iterations, {self.solves} solves, "
                f"gradient {self.gradient_method}, {self.method}: {self.message}>")

    def check_gradient(self, rel_step: float = FD_REL_STEP) -> pd.DataFrame:
        """The gradient at the optimum beside central differences of the same objective (extra solves, not
        counted in :attr:`solves`): one row per free variable with both, their difference and ``relative``,
        the difference times the variable's bound width over ``|J|`` (the first-order change of J across
        the bounds that the two disagree on, relative to J: meaningful at a stationary point too).

        Examples
        --------
        >>> import fwsens
        >>> from fwsens.maneuvers import StepSteer
        >>> from fwsens.optimize import Run, StateRMS, optimize
        >>> res = optimize("bicycle_4ws", free=["k_r"], objective=StateRMS(), runs=[Run(80, StepSteer(30, 16))])
        >>> float(res.check_gradient()["relative"].max()) < 1e-5
        True
        """
        p = self._problem
        if p is None:
            raise ValueError("check_gradient: this result has no problem attached")
        x = np.array([self.x[n] for n in self.free])
        solves = p.solves
        fd = _fd_gradient(p, x, rel_step)
        p.solves = solves
        g = self.gradient
        rel = np.abs(g - fd) * p.scale / max(abs(self.objective), np.finfo(float).tiny)
        return pd.DataFrame({"variable": list(self.free), "gradient": g, "central_difference": fd,
                             "difference": g - fd, "relative": rel})

    def kkt(self) -> dict[str, Any]:
        """First-order optimality at the optimum, computed here (not scipy's message), and feasibility.

        ``feasible`` says whether every constraint row holds to ``1e-6`` of its scale; otherwise ``violated``
        names the violated rows (worst first) with ``violations`` their slacks (negative, in the metric's
        units), ``worst`` the worst row and ``max_violation`` its violation as a fraction of the row's scale
        (0 when feasible). An infeasible point is not a KKT point whatever the rest says.

        The gradient in the optimiser's scaled variables is written as a nonnegative combination of
        the gradients of the active bounds and constraints (``scipy.optimize.nnls``); ``residual`` is what
        remains (dJ per bound width of each variable) and ``relative`` that over ``|J|``: the first-order
        decrease of J still available across the bounds, as a fraction of J. ``active`` names the active
        bounds and constraint rows (satisfied to within ``1e-6`` of their scale; violated rows are not
        active), ``multipliers`` their nonnegative multipliers.
        """
        p = self._problem
        if p is None:
            raise ValueError("kkt: this result has no problem attached")
        x = np.array([self.x[n] for n in self.free])
        g = (p.T.T @ p.evaluate(x)["dJ_db"]) * p.scale
        return _kkt(p, x, g, self.objective)


#: kkt(): a constraint row is active within, and violated beyond, this fraction of its scale.
ACTIVE_TOL = 1e-6


def _kkt(p: _Problem, x: np.ndarray, g: np.ndarray, J: float, active_tol: float = ACTIVE_TOL) -> dict[str, Any]:
    cols, names = [], []
    u = p.u_of(x)
    lo_u, hi_u = p.u_of(p.lower), p.u_of(p.upper)
    for j, n in enumerate(p.free):
        e = np.zeros(len(p.free))
        if u[j] - lo_u[j] <= active_tol:
            e[j] = 1.0  # u - lo >= 0
            cols.append(e)
            names.append(f"{n} at lower bound")
        elif hi_u[j] - u[j] <= active_tol:
            e[j] = -1.0
            cols.append(e)
            names.append(f"{n} at upper bound")
    violated = []
    for row in p.constraint_rows(x):
        s = row["slack"] / row["scale"]
        if s < -active_tol:  # violated: not active, and the point is not feasible
            violated.append((s, row))
        elif s <= active_tol:
            cols.append((p.T.T @ row["grad"]) * p.scale / row["scale"])
            names.append(p.row_label(row))
    violated.sort(key=lambda item: item[0])
    norm = float(np.linalg.norm(g))
    if cols:
        Cm = np.array(cols).T
        mu, res = scipy.optimize.nnls(Cm, g)
        residual = float(res)
    else:
        mu, residual = np.zeros(0), norm
    return {"residual": residual, "relative": residual / max(abs(J), np.finfo(float).tiny), "gradient_norm": norm,
            "active": names, "multipliers": mu.tolist(), "feasible": not violated,
            "max_violation": -violated[0][0] if violated else 0.0,
            "worst": p.row_label(violated[0][1]) if violated else None,
            "violated": [p.row_label(r) for _, r in violated], "violations": [float(r["slack"]) for _, r in violated]}


def _responses(p: _Problem, ev: dict[str, Any]) -> tuple[Result, ...]:
    """The runs' results of an evaluation; solved now (and counted) where the objective needed none."""
    if all(r is not None for r in ev["results"]):
        return tuple(ev["results"])
    return tuple(p.solve(p.params(ev["x"]), r) for r in p.runs)


def _fd_gradient(p: _Problem, x: np.ndarray, rel_step: float) -> np.ndarray:
    """Central differences of J over the free variables (steps relative to each variable's scale)."""
    g = np.zeros(len(x))
    for j in range(len(x)):
        h = rel_step * p.scale[j]
        up, dn = x.copy(), x.copy()
        up[j] += h
        dn[j] -= h
        g[j] = (p.evaluate(up, gradient=False)["J"] - p.evaluate(dn, gradient=False)["J"]) / (2 * h)
    return g


# ---- the optimiser -----------------------------------------------------------------------------------------
def optimize(model: Model | str, *, free: Sequence[str], objective: Term | Sequence[Term], runs: Sequence[Run],
             bounds: Mapping[str, Sequence[float]] | None = None, constraints: Sequence[Constraint] = (),
             start: Mapping[str, float] | None = None, params: ParamsLike = None, method: str = "SLSQP",
             gradient: str = "auto", fixed_wheelbase: bool = False, max_iter: int = 200, tol: float = 1e-10,
             sim_method: str = "auto", rtol: float = 1e-8, atol: float = 1e-10,
             fd_step: float = FD_REL_STEP) -> OptimizationResult:
    """Minimise ``J = sum_runs w_run sum_terms w_term J_term(run)`` over the free design variables.

    Parameters
    ----------
    model
        A model or its name.
    free
        The design variables to choose (names of ``model.parameter_names``); the others stay at ``params``.
    objective
        One term or a list: :class:`StateRMS` (default side slip), :class:`Tracking` (a reference
        response), :class:`FinalState`, :class:`MetricTerm` (steady-state at each run's speed, or
        transient of a step-steer run).
    runs
        The runs (:class:`Run`: speed, steering input, grid, weight).
    bounds
        ``{name: (lower, upper)}`` within the model's range; default the model's range where it is a
        closed interval (e.g. k_r in [-1, 1]), otherwise required.
    constraints
        :class:`MetricBound` (e.g. a steady yaw-rate gain band at each speed) and :class:`Stability`
        (``max Re(eig A) <= -margin`` at each speed); with constraints the method must be SLSQP or
        trust-constr.
    start
        Start values of free variables (default ``params``).
    params
        The vehicle (mapping by name; missing names nominal).
    method
        One of :data:`METHODS`: SLSQP (default), trust-constr, L-BFGS-B (bounds only), or the
        gradient-free Nelder-Mead and Powell (bounds only).
    gradient
        ``auto`` (DDM, the adjoint for linear models with at least :data:`ADJOINT_FROM` design
        variables and integral terms), ``ddm``, ``adjoint``, ``fd`` (central differences of J).
    fixed_wheelbase
        With ``lf`` free (and ``lr`` not): ``lr = L - lf`` with ``L`` the start's wheelbase, so the
        layout moves the centre of gravity at a constant wheelbase; ``dJ/dlf`` then is
        ``dJ/dlf - dJ/dlr`` of the model's design variables.
    max_iter, tol
        The optimiser's iteration limit and tolerance (scipy's ``tol``, on the objective scaled by
        its start value and the variables scaled by their bound widths).
    sim_method, rtol, atol
        Backend and tolerances of :func:`fwsens.simulate`.
    fd_step
        Relative step (of each bound width) of ``gradient="fd"``.

    Returns
    -------
    OptimizationResult

    Raises
    ------
    ValueError
        Bad input: one line naming the field and the accepted range.
    """
    model = load_model(model) if isinstance(model, str) else model
    if not isinstance(model, Model):
        raise _fail("model", model, "a fwsens.Model or a model name", " is not a model")
    method = Choice(METHODS).check(method, "method")
    Integer(1, 1_000_000).check(max_iter, "max_iter")
    Interval(0, 1).check(tol, "tol")
    Interval(0, 0.1).check(fd_step, "fd_step")
    p = _Problem(model, free, objective, runs, bounds, constraints, start, params, gradient, fixed_wheelbase,
                 sim_method, rtol, atol)
    if p.constraints and method not in ("SLSQP", "trust-constr"):
        raise _fail("method", method, "'SLSQP' or 'trust-constr' with constraints", " handles bounds only")
    if p.gradient == "fd" and method in GRADIENT_FREE:
        raise _fail("gradient", "fd", f"'auto' with the gradient-free {method}", " is not used by it")

    first = p.evaluate(p.x0)
    J0 = first["J"]
    f_scale = abs(J0) if J0 != 0 and math.isfinite(J0) else 1.0

    def grad_x(x: np.ndarray) -> np.ndarray:
        if p.gradient == "fd":
            return _fd_gradient(p, x, fd_step)
        return p.T.T @ p.evaluate(x)["dJ_db"]

    def fun(u: np.ndarray) -> float:
        return float(p.evaluate(p.x_of(u), gradient=False)["J"]) / f_scale

    def jac(u: np.ndarray) -> np.ndarray:
        return grad_x(p.x_of(u)) * p.scale / f_scale

    lo_u, hi_u = p.u_of(p.lower), p.u_of(p.upper)
    bnds = scipy.optimize.Bounds(lo_u, hi_u)
    history: list[dict[str, Any]] = []

    def record(x: np.ndarray) -> None:
        ev = p.evaluate(x)
        g = grad_x(x) if method not in GRADIENT_FREE else p.T.T @ ev["dJ_db"]
        row: dict[str, Any] = {"iteration": len(history)}
        row.update({n: float(v) for n, v in zip(p.free, x)})
        row.update({"objective": ev["J"], "gradient_norm": float(np.linalg.norm(g * p.scale)), "solves": p.solves})
        for r in p.constraint_rows(x):
            row[f"{r['name']}{'_' + r['side'] if 'side' in r else ''}@{r['speed_kmh']:g}kmh"] = r["slack"]
        history.append(row)

    record(p.x0)

    def callback(xk: Any, *args: Any) -> None:
        record(p.x_of(np.asarray(xk, dtype=float)))

    cons: list[Any] = []
    if p.constraints:
        if method == "SLSQP":
            cons = [{"type": "ineq", "fun": p.cfun, "jac": p.cjac}]
        else:
            n_rows = len(p.row_scales)
            cons = [scipy.optimize.NonlinearConstraint(p.cfun, np.zeros(n_rows), np.full(n_rows, np.inf), jac=p.cjac)]
    u0 = np.zeros(len(p.free))
    options: dict[str, Any] = {"maxiter": max_iter}
    if method in GRADIENT_FREE:
        sol = scipy.optimize.minimize(fun, u0, method=method, bounds=bnds, tol=tol, callback=callback,
                                      options=options)
    else:
        kw: dict[str, Any] = {"jac": jac, "bounds": bnds, "tol": tol, "callback": callback, "options": options}
        if cons:
            kw["constraints"] = cons
        sol = scipy.optimize.minimize(fun, u0, method=method, **kw)
    x_opt = np.clip(p.x_of(sol.x), p.lower, p.upper)
    if not np.allclose([history[-1][n] for n in p.free], x_opt, rtol=0, atol=1e-14 * float(np.max(p.scale))):
        record(x_opt)
    ev = p.evaluate(x_opt)
    baseline, optimum = _responses(p, first), _responses(p, ev)
    g_opt = grad_x(x_opt) if p.gradient == "fd" else p.T.T @ ev["dJ_db"]
    b_opt = p.params(x_opt)
    rows = p.constraint_rows(x_opt)
    ctab = pd.DataFrame([{k: r[k] for k in ("name", "speed_kmh", "value", "lower", "upper", "slack")} |
                         {"side": r.get("side", "upper")} for r in rows],
                        columns=["name", "side", "speed_kmh", "value", "lower", "upper", "slack"])
    names = model.parameter_names
    sens = pd.DataFrame({"parameter": list(names), "unit": [q.unit for q in model.parameters], "value": b_opt,
                         "dJ_db": ev["dJ_db"], "normalized": 0.01 * b_opt * ev["dJ_db"]})
    return OptimizationResult(
        model=model, free=p.free, x=dict(zip(p.free, x_opt.tolist())), start=dict(zip(p.free, p.x0.tolist())),
        params=dict(zip(names, b_opt.tolist())), baseline_params=dict(zip(names, p.params(p.x0).tolist())),
        objective=float(ev["J"]), objective_start=float(J0), gradient=np.asarray(g_opt, dtype=float),
        gradient_method="none (final gradient ddm)" if method in GRADIENT_FREE else p.gradient,
        bounds=tuple(zip(p.lower.tolist(), p.upper.tolist())), constraints=ctab, history=pd.DataFrame(history),
        solves=p.solves, adjoint_passes=p.adjoint_passes, iterations=int(getattr(sol, "nit", len(history) - 1)),
        success=bool(sol.success), message=str(sol.message), method=method, runs=p.runs, baseline=baseline,
        optimum=optimum, sensitivities=sens, fixed_wheelbase=p.fixed_wheelbase, _problem=p)
