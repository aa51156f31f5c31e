"""Metrics of the lateral response and their derivatives with respect to every design variable.

Steady-state metrics (yaw-rate, side-slip and lateral-acceleration gains, the
understeer gradient, characteristic and critical speed) come in closed form
from the equilibrium of the state equations (:mod:`fwsens.equilibrium`); transient metrics of a step steer
(90 % response time, peak time, peak value, overshoot) come from a DDM
:class:`~fwsens.Result`. Every :class:`Metric` carries its gradient
``d metric / d b`` in ``model.parameter_names`` order, obtained analytically
(implicit function theorem, envelope theorem, chain rule) from the state
sensitivities, never by finite differences.

Examples
--------
>>> import fwsens
>>> from fwsens import metrics
>>> model = fwsens.load_model("bicycle_fws")
>>> ss = metrics.steady_state_metrics(model, None, 80)
>>> round(ss["understeer_gradient"].value, 7)      # rad/(m/s^2)
0.0018531
>>> round(ss["characteristic_speed"].value * 3.6, 1)   # km/h
136.4
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from fwsens import _display
from fwsens.analysis import histories as analysis
from fwsens.analysis.equilibrium import SINGULAR_COND, SteadyState, coupled_steady_state, speed_ms, steady_state
from fwsens.model.core import Model, ParamsLike
from fwsens.model.inputs import evaluate_table
from fwsens.simulation.core import Result
from fwsens.units import KMH

#: The steady states live in :mod:`fwsens.equilibrium`; they are part of this module's interface too.
__all__ = ["SINGULAR_COND", "NEUTRAL_RTOL", "PEAK_RTOL", "RESPONSE_FRACTION", "STEADY_METRICS", "Metric",
           "SteadyState", "coupled_steady_state", "metrics_table", "steady_state", "steady_state_metrics",
           "transient_metrics"]

#: rad/(m/s^2) -> deg/g (standard gravity 9.80665 m/s^2): the unit understeer gradients are quoted in.
DEG_PER_G = 180.0 / math.pi * 9.80665

#: ``|K_us|`` below this fraction of ``L/V^2`` counts as neutral steer: a characteristic or critical speed
#: beyond 1e6 times the evaluated speed is indistinguishable from infinite given the rounding in K_us.
NEUTRAL_RTOL = 1e-12

#: Default smallest overshoot (relative to the steady state) that counts as a peak of the transient metrics:
#: below it the response is monotone for any practical purpose and the peak time is ill-conditioned.
PEAK_RTOL = 1e-6

#: Fraction of the steady state that defines the response time.
RESPONSE_FRACTION = 0.9

# brentq stops within 1e-14 s (+ 4 eps relative): far below the interpolation error, and small enough
# that finite differences of the located times (relative steps 1e-5) are not dominated by it.
_XTOL = 1e-14


@dataclass(frozen=True, eq=False)
class Metric:
    """One scalar metric and its gradient ``d value / d b_j`` (SI units).

    ``gradient`` is read-only, in the order of ``parameter_names``. A metric that
    does not exist for this vehicle (e.g. the critical speed of an understeering
    car) has NaN value and NaN gradient.
    """

    name: str
    value: float
    unit: str
    gradient: np.ndarray
    description: str
    parameter_names: tuple[str, ...]

    def __post_init__(self) -> None:
        g = np.array(self.gradient, dtype=float).reshape(-1)
        if g.shape != (len(self.parameter_names),):
            raise ValueError(f"metric {self.name}: gradient has {g.size} entries for "
                             f"{len(self.parameter_names)} design variables")
        g.setflags(write=False)
        object.__setattr__(self, "gradient", g)
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "parameter_names", tuple(self.parameter_names))

    def __repr__(self) -> str:
        """One line: name, value with unit and the design variables of the gradient.

        Returns
        -------
        str
            E.g. ``<fwsens Metric r_gain = 5.29 1/s, gradient d/d(m, I, Kf, Kr, lf, lr)>``.
        """

        return (f"<fwsens Metric {self.name} = {_display.num(self.value)} {self.unit}, "
                f"gradient d/d({_display.names(self.parameter_names)})>")

    def _repr_html_(self) -> str:
        """A small HTML table: the value, then ``d value / d b_j`` per design variable.

        Returns
        -------
        str
            HTML (escaped).
        """

        return _display.table(f"Metric {self.name}", [("value", f"{_display.num(self.value)} {self.unit}"),
                                                      ("description", self.description)],
                              ("design variable", "d value / d b_j"),
                              [(n, _display.num(g)) for n, g in zip(self.parameter_names, self.gradient, strict=True)])

    def derivative(self, parameter: str) -> float:
        """``d value / d parameter``."""
        if parameter not in self.parameter_names:
            raise ValueError(f"parameter {parameter!r}: accepted {list(self.parameter_names)}")
        return float(self.gradient[self.parameter_names.index(parameter)])


# ---- helpers ---------------------------------------------------------------------------------------------
def _index(names: Sequence[str], name: str, what: str, model: Model) -> int:
    if name not in names:
        raise ValueError(f"model {model.name}: {what} {name!r} is needed; it has {list(names)}")
    return list(names).index(name)


def _wheelbase(model: Model, b: np.ndarray) -> tuple[float, np.ndarray]:
    """Wheelbase ``L = lf + lr`` and ``dL/db``."""
    names = model.parameter_names
    if "lf" not in names or "lr" not in names:
        raise ValueError(f"model {model.name}: the understeer gradient and characteristic/critical speed need "
                         f"design variables lf and lr (wheelbase L = lf + lr); it has {list(names)}")
    dL = np.zeros(model.n_b)
    dL[names.index("lf")] = dL[names.index("lr")] = 1.0
    return float(b[names.index("lf")] + b[names.index("lr")]), dL


def _nan_metric(name: str, unit: str, description: str, names: tuple[str, ...]) -> Metric:
    return Metric(name, math.nan, unit, np.full(len(names), math.nan), description, names)


# ---- steady state ----------------------------------------------------------------------------------------
def steady_state_metrics(model: Model, params: ParamsLike, speed_kmh: float) -> dict[str, Metric]:
    """Steady-state cornering metrics per unit front wheel angle, with gradients.

    With ``g = r_ss/delta`` (yaw-rate gain) and ``L = lf + lr``:

    ===============================  ===============================  ==============
    metric                           value                            unit
    ===============================  ===============================  ==============
    ``yaw_rate_gain``                ``r_ss / delta``                 1/s
    ``sideslip_gain``                ``beta_ss / delta``              - (rad/rad)
    ``lateral_acceleration_gain``    ``V r_ss / delta``               m/s^2/rad
    ``understeer_gradient``          ``K_us = 1/(V g) - L/V^2``       rad/(m/s^2)
    ``understeer_gradient_deg_g``    ``K_us`` in degrees per g        deg/g
    ``characteristic_speed``         ``sqrt(L/K_us)`` if K_us > 0     m/s
    ``critical_speed``               ``sqrt(-L/K_us)`` if K_us < 0    m/s
    ===============================  ===============================  ==============

    ``K_us`` follows from ``delta = L/R + K_us a_y`` with ``R = V/r`` and
    ``a_y = V r``; ``understeer_gradient_deg_g`` is the same number in the unit
    engineers quote, ``K_us * (180/pi) * g0`` with standard gravity ``g0 =
    9.80665 m/s^2``. The speed that does not apply is NaN with a NaN gradient; a
    neutral-steer vehicle (``|K_us|`` below :data:`NEUTRAL_RTOL` ``* L/V^2``,
    i.e. a speed beyond 1e6 V) has both NaN (the limit is infinite, reported as
    "does not exist"). Above the critical speed the equilibrium is unstable;
    its gains are still reported (negative yaw-rate gain). For a model with
    other steering terms (e.g. rear steer proportional to the front) ``K_us``
    is the effective understeer gradient defined by the yaw-rate gain above;
    where that gain is 0 (4WS with rear steer equal to the front) it is NaN.

    Gradients follow by the chain rule from ``dz_ss/db`` (:func:`steady_state`)
    and from the explicit dependence of ``L`` on lf and lr.

    Raises
    ------
    ValueError
        The model has no states beta and r, no design variables lf and lr, more
        than one input, or is not linear (see :func:`steady_state`).

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.metrics import steady_state_metrics
    >>> model = fwsens.load_model("bicycle_fws")
    >>> m = steady_state_metrics(model, {"Kf": 60000, "Kr": 25000, "lf": 1.4, "lr": 1.26}, 80)
    >>> round(m["critical_speed"].value, 2), m["characteristic_speed"].value
    (17.64, nan)
    """
    names = model.parameter_names
    i_beta = _index(model.state_names, "beta", "state", model)
    i_r = _index(model.state_names, "r", "state", model)
    if len(model.inputs) != 1:
        raise ValueError(f"model {model.name}: gains per unit front wheel angle need exactly one input, "
                         f"it has {list(model.input_names)}")
    b = model.params_vector(params)
    L, dL = _wheelbase(model, b)
    V = speed_ms(model, speed_kmh)
    # linear model: the equilibrium under a unit angle is the gain itself
    ss = steady_state(model, b, speed_kmh, 1.0)
    g, dg = float(ss.z[i_r]), ss.dz_db[i_r]
    out = {
        "yaw_rate_gain": Metric("yaw_rate_gain", g, "1/s", dg,
                                "steady-state yaw rate per unit front wheel angle", names),
        "sideslip_gain": Metric("sideslip_gain", ss.z[i_beta], "-", ss.dz_db[i_beta],
                                "steady-state side-slip angle at the centre of gravity per unit front wheel angle",
                                names),
        "lateral_acceleration_gain": Metric("lateral_acceleration_gain", V * g, "m/s^2/rad", V * dg,
                                            "steady-state lateral acceleration V r per unit front wheel angle",
                                            names),
    }
    desc_ch = "characteristic speed sqrt(L/K_us) (understeer, K_us > 0): the yaw-rate gain is largest there"
    desc_cr = "critical speed sqrt(-L/K_us) (oversteer, K_us < 0): the steady state is unstable beyond it"
    out["characteristic_speed"] = _nan_metric("characteristic_speed", "m/s", desc_ch, names)
    out["critical_speed"] = _nan_metric("critical_speed", "m/s", desc_cr, names)
    desc_k = "understeer gradient K_us in delta = L/R + K_us a_y"
    if model.input_names != ("delta_f",):
        # delta = L/R + K_us a_y is defined for the front wheel angle; a rear-steered model has no K_us
        out["understeer_gradient"] = _nan_metric("understeer_gradient", "rad/(m/s^2)", desc_k, names)
        out["understeer_gradient_deg_g"] = _nan_metric("understeer_gradient_deg_g", "deg/g", desc_k + " in deg/g",
                                                       names)
        return _ordered(out)
    if abs(g) * L / V <= 1e-12:  # no steady yaw rate for this input (4WS with k_r = 1, rear steer equal to the
        # front: the gain is 0 to rounding, 1e-15 of the kinematic V/L); delta = L/R + K_us a_y has no finite K_us:
        # NaN with a NaN gradient, as a speed that does not apply
        out["understeer_gradient"] = _nan_metric("understeer_gradient", "rad/(m/s^2)", desc_k, names)
        out["understeer_gradient_deg_g"] = _nan_metric("understeer_gradient_deg_g", "deg/g", desc_k + " in deg/g",
                                                       names)
        return _ordered(out)
    a, c = 1.0 / (V * g), L / V**2
    K = a - c
    dK = -dg / (V * g**2) - dL / V**2
    out["understeer_gradient"] = Metric("understeer_gradient", K, "rad/(m/s^2)", dK, desc_k, names)
    out["understeer_gradient_deg_g"] = Metric("understeer_gradient_deg_g", K * DEG_PER_G, "deg/g", dK * DEG_PER_G,
                                              desc_k + " in deg/g (standard gravity)", names)
    if not _constant_understeer(model, b, speed_kmh, K, L, i_r):
        # the speeds sqrt(L/|K_us|) assume K_us independent of speed (front steer, linear tyres);
        # with rear steer proportional to the front it is not, and they would be meaningless
        return _ordered(out)
    if abs(K) > NEUTRAL_RTOL * max(abs(a), c):
        name, desc = ("characteristic_speed", desc_ch) if K > 0 else ("critical_speed", desc_cr)
        v = math.sqrt(L / abs(K))
        # v^2 = L/|K|: dv/db = v/2 (dL/L - dK/K) for either sign of K
        out[name] = Metric(name, v, "m/s", 0.5 * v * (dL / L - dK / K), desc, names)
    return _ordered(out)


STEADY_METRICS = ("yaw_rate_gain", "sideslip_gain", "lateral_acceleration_gain", "understeer_gradient",
                  "understeer_gradient_deg_g", "characteristic_speed", "critical_speed")


def _ordered(out: dict[str, Metric]) -> dict[str, Metric]:
    return {k: out[k] for k in STEADY_METRICS}


def _constant_understeer(model: Model, b: np.ndarray, speed_kmh: float, K: float, L: float, i_r: int) -> bool:
    """True if K_us is the same at half and twice the speed (to rounding); at a quarter instead of twice where
    twice is beyond the model's speed range (every accepted speed must work, up to the range's end)."""
    (q,) = model.fixed
    top = math.inf if q.upper is None else 0.99 * q.upper / KMH
    for f in (0.5, 2.0 if 2.0 * speed_kmh <= top else 0.25):
        v = speed_kmh * f
        try:
            g = float(steady_state(model, b, v, 1.0).z[i_r])
        except ValueError:  # singular exactly at the critical speed: another speed settles it
            g = float(steady_state(model, b, v * 1.01, 1.0).z[i_r])
            v *= 1.01
        Vms = speed_ms(model, v)
        Kv = 1.0 / (Vms * g) - L / Vms**2
        if abs(Kv - K) > 1e-9 * max(abs(K), L / Vms**2):
            return False
    return True


# ---- transient metrics -----------------------------------------------------------------------------------
class Trajectory:
    """Cubic Hermite interpolant of the coupled solution ``y = [z, vec(S)]`` of a Result.

    The node slopes are the coupled RHS ``[f; A S + f_b]`` at the stored samples (input at its
    right limit on the left node of an interval and its left limit on the right node, so steps
    on the grid are handled). Because interpolation is linear in the node data, the sensitivity
    part is exactly ``d/db`` of the state part. Error per interval of length h is at most
    ``h^4/384 max|y''''|`` with ``|y''''| <= |lambda|^4`` times the transient still present; for
    the bicycle model (``|lambda| <= 20.2 1/s``, at 20 km/h) that is below 5e-6 of the transient at
    h = 0.01 s and 5e-10 at h = 0.001 s.
    """

    def __init__(self, result: Result) -> None:
        if result.steer is None:
            raise ValueError("result: transient metrics need the steering input (Result.steer is None)")
        self.model = result.model
        self.b = self.model.params_vector(result.params)
        self.V = speed_ms(self.model, result.speed_kmh)
        self.t = np.asarray(result.t, dtype=float)
        self.y = np.asarray(result.coupled, dtype=float)
        self.times, values = result.steer.table()
        self.values = np.asarray(values, dtype=float).reshape(len(self.times), -1)
        self._slopes: dict[tuple[int, str], np.ndarray] = {}

    def u(self, t: float, side: str = "right") -> np.ndarray:
        return evaluate_table(self.times, self.values, np.array([t]), side)[0]

    def u_rate(self, t: float) -> np.ndarray:
        """Slope of the piecewise-linear input at ``t`` (0 on held segments and outside the table)."""
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        if 0 <= k < len(self.times) - 1 and self.times[k + 1] > self.times[k]:
            return (self.values[k + 1] - self.values[k]) / (self.times[k + 1] - self.times[k])
        return np.zeros(self.values.shape[1])

    def rhs(self, t: float, y: np.ndarray, side: str = "right") -> np.ndarray:
        return self.model.rhs(t, y, self.b, V_mps=self.V, delta=self.u(t, side))

    def slope(self, k: int, side: str) -> np.ndarray:
        key = (k, side)
        if key not in self._slopes:
            self._slopes[key] = self.rhs(self.t[k], self.y[k], side)
        return self._slopes[key]

    def at(self, tq: float, k: int) -> np.ndarray:
        """Interpolated coupled solution at ``tq`` in the interval ``[t_k, t_k+1]``."""
        h = self.t[k + 1] - self.t[k]
        s = (tq - self.t[k]) / h
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        return (h00 * self.y[k] + h10 * h * self.slope(k, "right")
                + h01 * self.y[k + 1] + h11 * h * self.slope(k + 1, "left"))

    def f(self, tq: float, y: np.ndarray) -> np.ndarray:
        return self.model.f(y[: self.model.n_z], self.b, V_mps=self.V, delta=self.u(tq))

    def fdot(self, tq: float, y: np.ndarray) -> np.ndarray:
        """Time derivative of f along the trajectory: ``A f + B du/dt``."""
        z, u = y[: self.model.n_z], self.u(tq)
        A = self.model.A(self.b, V_mps=self.V, z=z, delta=u)
        B = self.model.B(self.b, V_mps=self.V, z=z, delta=u)
        return A @ self.model.f(z, self.b, V_mps=self.V, delta=u) + B @ self.u_rate(tq)

    def sensitivity(self, y: np.ndarray) -> np.ndarray:
        return y[self.model.n_z:].reshape(self.model.n_z, self.model.n_b)

    def sensitivity_rate(self, tq: float, y: np.ndarray) -> np.ndarray:
        """``d/dt dz/db = A S + f_b`` from the coupled RHS."""
        return self.sensitivity(self.rhs(tq, y))


def transient_metrics(result: Result, *, state: str = "r", floor: float | None = None) -> dict[str, Metric]:
    """Step-steer metrics of one state from a DDM run, with gradients.

    The steady state ``x_ss`` and ``dx_ss/db`` come from :func:`steady_state`
    at the run's speed and design variables under the input held at the end of
    the run. Between samples the solution is the cubic Hermite interpolant
    whose slopes are the coupled RHS (see the accuracy note below). Times are on
    the run's clock (the study's step is at t = 0).

    ``response_time``
        First time ``x`` reaches 90 % of ``x_ss``; by the implicit function
        theorem ``dt90/db = -(dx/db(t90) - 0.9 dx_ss/db) / x'(t90)`` with ``x'``
        from the model RHS at the interpolated state. NaN if never reached, or
        already reached at the first sample.
    ``peak_response_time``
        Time ``t_p`` of the largest ``x`` (on the side of ``x_ss``), located as
        the zero of ``x'`` (RHS at the interpolated state) by brentq between the
        samples around the sampled maximum; ``dt_p/db = -(dx'/db)(t_p) / x''(t_p)``
        with ``dx'/db = (A S + f_b)`` from the coupled RHS and
        ``x'' = (A f + B du/dt)``.
    ``peak_value``
        ``x(t_p)``; by the envelope theorem ``d/db = dx/db(t_p)``.
    ``overshoot``
        ``x(t_p)/x_ss - 1`` (quotient rule).

    The peak counts only if it is inside the run and exceeds ``x_ss`` (sampled
    and located) by more than ``floor``. The default is the larger of
    :data:`PEAK_RTOL` ``* |x_ss|`` and the accuracy of the history
    (:func:`fwsens.analysis.noise_floor` as in the study's events: 1e-12 of the
    peak for the exact backend, the solver tolerances otherwise): the located
    peak time errs by about (state error / overshoot) / damped frequency, so a
    rounding-level overshoot (1.8e-11 for the study car at 20 km/h, nearly
    critically damped) would give a peak time uncertain by 1e-4 s and a
    meaningless gradient. Pass ``floor=0.0`` to locate such peaks anyway (a
    floor below the rounding level, 1e-12 of the peak, is raised to it).
    Without a peak the peak metrics are NaN with NaN gradients and
    ``overshoot`` is 0 with zero gradient if the run ends settled (within 2 %
    of ``x_ss`` over at least its last slowest time constant ``1/min|Re
    lambda|``), NaN if it does not (the run is too short to tell).

    Accuracy: the interpolant errs by at most ``h^4/384 max|y''''|`` per
    interval of length h, and ``y''''`` scales with the transient still present
    (``|lambda|^4`` times it, ``|lambda| <= 20.2 1/s`` for the study car). The
    located times move by under 1e-7 s between 0.01 s and 0.001 s sampling and
    agree with a 1e-4 s dense exact run to that run's own interpolation error
    (tests/analysis/test_metrics.py). The gradients are the exact derivatives of the
    metrics evaluated on the interpolant; they match central differences of the
    computed metrics within 3e-7 of their scale at 0.001 s sampling.

    Raises
    ------
    ValueError
        ``state`` is not a state of the model, the run has no steering input,
        the steady state is zero or unstable (no step response to measure), or
        the peak cannot be bracketed between samples (grid too coarse).

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> from fwsens.metrics import transient_metrics
    >>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=3.0, method="exact")
    >>> m = transient_metrics(res)
    >>> round(m["response_time"].value, 4), round(m["peak_response_time"].value, 4)
    (0.2784, 0.5926)
    >>> round(m["overshoot"].value, 4), m["overshoot"].gradient.shape
    (0.0269, (6,))
    """
    traj = Trajectory(result)
    model = traj.model
    names = model.parameter_names
    i = _index(model.state_names, state, "state", model)
    unit = model.states[i].unit
    t, x = traj.t, traj.y[:, i]
    ss = steady_state(model, traj.b, result.speed_kmh, traj.u(float(t[-1])))
    if not ss.stable:
        raise ValueError(f"model {model.name} at {result.speed_kmh:g} km/h is unstable "
                         f"(eigenvalues {np.round(ss.eigenvalues, 6).tolist()}): no steady state is approached")
    x_ss, dx_ss = float(ss.z[i]), ss.dz_db[i]
    if x_ss == 0:
        raise ValueError(f"the steady state of {state} is 0 under the final input: no step response to measure")
    sgn = math.copysign(1.0, x_ss)
    if floor is None:
        rtol, atol = (0.0, 0.0) if result.method == "exact" else (result.rtol, result.atol)
        floor = max(analysis.noise_floor(x, rtol, atol), PEAK_RTOL * abs(x_ss))

    out: dict[str, Metric] = {}

    # response time: first sample at/after 90 % of x_ss, refined on the interpolant before it
    desc = f"first time {state} reaches {RESPONSE_FRACTION:.0%} of its steady state"
    target = RESPONSE_FRACTION * x_ss
    reached = np.flatnonzero(sgn * (x - target) >= 0)
    if reached.size and reached[0] > 0:
        k = int(reached[0]) - 1
        t90 = brentq(lambda tq: sgn * (traj.at(tq, k)[i] - target), t[k], t[k + 1], xtol=_XTOL)
        y90 = traj.at(t90, k)
        rate = traj.f(t90, y90)[i]
        grad = -(traj.sensitivity(y90)[i] - RESPONSE_FRACTION * dx_ss) / rate
        out["response_time"] = Metric("response_time", t90, "s", grad, desc, names)
    else:
        out["response_time"] = _nan_metric("response_time", "s", desc, names)

    # peak: the zero of x' next to the largest sample
    desc_tp = f"time of the peak of {state}"
    desc_xp = f"peak value of {state}"
    desc_ov = f"overshoot of {state}: peak / steady state - 1"
    # never below rounding: a sampled maximum that close to x_ss is a settled plateau, not a peak to locate
    floor = max(float(floor), analysis.noise_floor(x, 0.0, 0.0))
    peak = _locate_peak(traj, i, sgn) if np.max(sgn * (x - x_ss)) > floor else None
    if peak is not None and sgn * (peak[1][i] - x_ss) > floor:
        tp, yp = peak
        xp = float(yp[i])
        S_p = traj.sensitivity(yp)[i]
        grad_tp = -traj.sensitivity_rate(tp, yp)[i] / traj.fdot(tp, yp)[i]
        out["peak_response_time"] = Metric("peak_response_time", tp, "s", grad_tp, desc_tp, names)
        out["peak_value"] = Metric("peak_value", xp, unit, S_p, desc_xp, names)
        out["overshoot"] = Metric("overshoot", xp / x_ss - 1, "-", S_p / x_ss - xp * dx_ss / x_ss**2, desc_ov, names)
    else:
        out["peak_response_time"] = _nan_metric("peak_response_time", "s", desc_tp, names)
        out["peak_value"] = _nan_metric("peak_value", unit, desc_xp, names)
        # inside the band only at the very end may still be a rise towards a later peak
        tau = 1.0 / np.abs(ss.eigenvalues.real).min()
        tail = t >= t[-1] - tau
        settled = t[-1] - t[0] >= tau and np.all(np.abs(x[tail] - x_ss) <= analysis.SETTLING_BAND * abs(x_ss))
        if settled:
            out["overshoot"] = Metric("overshoot", 0.0, "-", np.zeros(len(names)), desc_ov, names)
        else:
            out["overshoot"] = _nan_metric("overshoot", "-", desc_ov + " (run ends before settling)", names)
    return out


def _locate_peak(traj: Trajectory, i: int, sgn: float) -> tuple[float, np.ndarray] | None:
    """(t_p, y(t_p)) of the largest ``sgn * x_i`` inside the run, or None if it is at an end."""
    t, x = traj.t, sgn * traj.y[:, i]
    n = len(t)
    k = int(np.argmax(x))
    if k == 0:
        return None
    if k == n - 1:
        if sgn * traj.slope(k, "left")[i] >= 0:
            return None  # still rising at the end of the run
        lo = k - 1
    else:
        d = sgn * traj.slope(k, "right")[i]
        if d == 0:
            return float(t[k]), traj.y[k].copy()
        lo = k if d > 0 else k - 1

    def rate(tq: float) -> float:
        return float(sgn * traj.f(tq, traj.at(tq, lo))[i])

    a, b = rate(t[lo]), rate(t[lo + 1])
    if not (a >= 0 >= b):
        raise ValueError(f"the peak of state {traj.model.state_names[i]} near t = {t[k]:g} s cannot be bracketed "
                         "between samples; use a finer time grid")
    tp = brentq(rate, t[lo], t[lo + 1], xtol=_XTOL)
    return tp, traj.at(tp, lo)


def metrics_table(metrics: Mapping[str, Metric]) -> list[dict[str, float | str]]:
    """Flat rows ``{metric, value, unit, d_<param>...}``, one per metric, for CSV files.

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.metrics import metrics_table, steady_state_metrics
    >>> rows = metrics_table(steady_state_metrics(fwsens.load_model("bicycle_fws"), None, 80))
    >>> list(rows[0])
    ['metric', 'value', 'unit', 'd_m', 'd_I', 'd_Kf', 'd_Kr', 'd_lf', 'd_lr']
    """
    rows: list[dict[str, float | str]] = []
    for m in metrics.values():
        row: dict[str, float | str] = {"metric": m.name, "value": m.value, "unit": m.unit}
        row.update({f"d_{p}": float(g) for p, g in zip(m.parameter_names, m.gradient)})
        rows.append(row)
    return rows
