"""Test-standard measures with their sensitivities: FMVSS 126 (sine with dwell), ISO 7401 (frequency response,
TB factor of a step).

FMVSS No. 126 (49 CFR 571.126, electronic stability control) rates a sine-with-dwell run by

* lateral stability: the yaw rate 1.0 s and 1.75 s after the completion of steer (COS) as a fraction of
  the first yaw-rate peak after the steering wheel angle changes sign, at most 35 % and 20 % (S5.2.1, S5.2.2);
* responsiveness: the lateral displacement of the centre of gravity 1.07 s after the beginning of steer
  (BOS), at least 1.83 m for a vehicle of at most 3,500 kg gross weight, 1.52 m above (S5.2.3),
  computed as the standard does: the double integral of the lateral acceleration from BOS, with lateral
  velocity and displacement zero there. BOS is where the steering-wheel angle first reaches 5 deg in the
  direction of the first steer, ``t0 + asin(5/|A|) / (2 pi f)``; COS where it returns to zero,
  ``t0 + 1/f + dwell``.

Each measure comes with its derivative with respect to every design variable, from the DDM sensitivities:
the peak by the envelope theorem (``dr/dt = 0`` there, so ``d r_peak/db = dr/db(t_peak)``), the ratios by the
quotient rule, the displacement ``Y(T) = int_BOS^T (T - s) a_y(s) ds`` with ``da_y/db = g_z S + g_b`` of the
model's ``a_y`` output (:mod:`fwsens.validity`). Between output times the run is the cubic Hermite
interpolant of :mod:`fwsens.metrics`. The standard's test conditions (80 km/h, the amplitude series from the
slowly increasing steer) are the user's to set: fwsens rates the run it is given.

Examples
--------
>>> import fwsens
>>> from fwsens.maneuvers import SineWithDwell
>>> from fwsens.standards import fmvss126
>>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=SineWithDwell(90, 16), t=4.0, method="exact")
>>> r = fmvss126(res)
>>> [(m, r.verdicts[m]) for m in r.metrics]
[('yaw_rate_ratio_1s', 'pass'), ('yaw_rate_ratio_1_75s', 'pass'), ('lateral_displacement', 'pass')]
>>> r.valid  # 1.3 g: far beyond the linear tyres; the verdicts rate the model (r.lines() says so)
False
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from fwsens import _core
from fwsens.analysis.frequency import frequency_response, yaw_resonance
from fwsens.analysis.metrics import Metric, Trajectory, steady_state_metrics, transient_metrics
from fwsens.analysis.validity import Excursion, excursions, summary
from fwsens.model.core import Model, ParamsLike
from fwsens.model.inputs import Maneuver, SineWithDwell
from fwsens.simulation.core import Result
from fwsens.units import KMH

#: The standard's limits: (bound, "max" or "min"); the displacement's for a gross weight of at most 3,500 kg.
FMVSS126_LIMITS = {"yaw_rate_ratio_1s": (0.35, "max"), "yaw_rate_ratio_1_75s": (0.20, "max"),
                   "lateral_displacement": (1.83, "min")}
#: The displacement limit above 3,500 kg gross vehicle weight rating [m].
HEAVY_DISPLACEMENT = 1.52
#: The steering-wheel angle that marks the beginning of steer (BOS) [deg].
BOS_ANGLE_DEG = 5.0
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(5)


@dataclass(frozen=True)
class Rated:
    """FMVSS 126 measures of one run: ``metrics`` (with gradients), ``limits``, ``verdicts`` ("pass"/"fail") and,
    per measure, the design variable whose +1 % change moves it most (``decisive``: name, change of the measure,
    "toward" or "away from" the limit). ``times``: BOS, COS and the time of the yaw-rate peak [s].

    ``validity``: where the run leaves its model's range of validity (:func:`fwsens.validity.excursions`; empty
    inside it). A linear model cannot spin or lose grip, so outside that range its verdicts rate the model, not
    the vehicle: :attr:`valid` is False and :meth:`lines` says so."""

    metrics: dict[str, Metric]
    limits: dict[str, tuple[float, str]]
    verdicts: dict[str, str]
    decisive: dict[str, tuple[str, float, str]]
    times: dict[str, float]
    validity: tuple[Excursion, ...] = ()

    @property
    def valid(self) -> bool:
        """Whether the run stays inside its model's range of validity (the verdicts then rate the vehicle)."""
        return not self.validity

    def lines(self) -> list[str]:
        """One line per measure: value, limit, verdict and the design variable that moves it most; then, for a run
        outside its model's range of validity, a line that says so."""
        out = []
        for name, m in self.metrics.items():
            bound, kind = self.limits[name]
            var, change, way = self.decisive[name]
            sign = "<=" if kind == "max" else ">="
            out.append(f"{name} = {m.value:.4g} {m.unit} ({sign} {bound:g}: {self.verdicts[name]}); "
                       f"+1 % {var} moves it by {change:+.3g} {m.unit}, {way} the limit")
        if self.validity:
            out.append(f"OUTSIDE THE MODEL'S RANGE OF VALIDITY: {summary(list(self.validity))}; these verdicts rate "
                       "the model, not a vehicle (a linear model cannot spin)")
        return out


def _interval(t: np.ndarray, tq: float) -> int:
    k = int(np.searchsorted(t, tq, side="right")) - 1
    return min(max(k, 0), len(t) - 2)


def _first_peak_after(traj: Trajectory, i: int, t_from: float, sgn: float) -> float:
    """Time of the first local maximum of ``sgn * z_i`` after ``t_from`` (located as a zero of z_i')."""
    t = traj.t

    def rate(tq: float) -> float:
        return float(sgn * traj.f(tq, traj.at(tq, _interval(t, tq)))[i])

    start = int(np.searchsorted(t, t_from, side="right"))
    for k in range(max(start, 1), len(t) - 1):
        a, b = rate(t[k]), rate(t[k + 1])
        if a > 0 >= b:
            def inside(s: float, k: int = k) -> float:
                return float(sgn * traj.f(s, traj.at(s, k))[i])
            return float(brentq(inside, t[k], t[k + 1], xtol=1e-14))
    raise ValueError(f"no yaw-rate peak opposite the first steer after the steering reversal at t = {t_from:g} s "
                     "within the run (the vehicle did not yaw back, or the run ends too early)")


def fmvss126(result: Result, *, heavy: bool = False) -> Rated:
    """The FMVSS 126 measures of a sine-with-dwell run, their gradients and verdicts.

    ``heavy``: the vehicle's gross weight rating exceeds 3,500 kg (displacement limit 1.52 m instead of 1.83 m).

    Raises
    ------
    ValueError
        The run is not a sine with dwell, ends before COS + 1.75 s, or its model has no states beta, r or no
        ``a_y`` output.
    """
    steer = result.steer
    if not isinstance(steer, SineWithDwell):
        raise ValueError(f"FMVSS 126 measures need a SineWithDwell run, got {type(steer).__name__}")
    model = result.model
    if "r" not in model.state_names or "a_y" not in model.output_names:
        raise ValueError(f"model {model.name}: FMVSS 126 needs the state r and the output a_y")
    amplitude = abs(steer.amplitude_deg)
    if amplitude < BOS_ANGLE_DEG:
        raise ValueError(f"FMVSS 126: the steering-wheel amplitude {amplitude:g} deg never reaches the "
                         f"{BOS_ANGLE_DEG:g} deg that marks the beginning of steer; accepted >= {BOS_ANGLE_DEG:g} deg")
    bos = steer.t0 + np.arcsin(BOS_ANGLE_DEG / amplitude) / (2 * np.pi * steer.frequency_hz)
    cos = steer.t0 + 1.0 / steer.frequency_hz + steer.dwell_s
    if result.t[-1] < cos + 1.75 or result.t[0] > bos:
        raise ValueError(f"the run covers [{result.t[0]:g}, {result.t[-1]:g}] s; FMVSS 126 needs [BOS, COS + 1.75 s]"
                         f" = [{bos:g}, {cos + 1.75:g}] s")
    traj = Trajectory(result)
    i = model.state_names.index("r")
    reversal = steer.t0 + 0.5 / steer.frequency_hz  # the steering wheel angle changes sign
    sgn = -float(np.sign(steer.amplitude_deg))  # the second lobe turns the other way
    tp = _first_peak_after(traj, i, reversal, sgn)
    yp = traj.at(tp, _interval(traj.t, tp))
    r_p, S_p = yp[i], traj.sensitivity(yp)[i]
    if not sgn * r_p > 0:
        raise ValueError(f"no yaw-rate peak opposite the first steer after the steering reversal at t = {reversal:g} s "
                         "(the vehicle did not yaw back: it spins the first way); the yaw-rate ratios are undefined")
    names = model.parameter_names
    metrics = {}
    for name, dt in (("yaw_rate_ratio_1s", 1.0), ("yaw_rate_ratio_1_75s", 1.75)):
        y = traj.at(cos + dt, _interval(traj.t, cos + dt))
        r, S = y[i], traj.sensitivity(y)[i]
        metrics[name] = Metric(name, r / r_p, "-", (S * r_p - r * S_p) / r_p**2,
                               f"yaw rate {dt:g} s after completion of steer over the first peak after the "
                               "steering reversal (FMVSS 126 S5.2)", names)
    metrics["lateral_displacement"] = _displacement(traj, result, bos, bos + 1.07, np.sign(steer.amplitude_deg))
    limits = dict(FMVSS126_LIMITS)
    if heavy:
        limits["lateral_displacement"] = (HEAVY_DISPLACEMENT, "min")
    b = np.array([result.params[n] for n in names])
    verdicts, decisive = {}, {}
    for name, m in metrics.items():
        bound, kind = limits[name]
        ok = m.value <= bound if kind == "max" else m.value >= bound
        verdicts[name] = "pass" if ok else "fail"
        effect = 0.01 * b * m.gradient  # the change of the measure for +1 % of each design variable
        j = int(np.argmax(np.abs(effect)))
        toward = (effect[j] > 0) == (kind == "max")  # up toward a maximum, down toward a minimum
        decisive[name] = (names[j], float(effect[j]), "toward" if toward else "away from")
    return Rated(metrics, limits, verdicts, decisive, {"BOS": bos, "COS": cos, "yaw_rate_peak": tp},
                 tuple(excursions(result)))


def _displacement(traj: Trajectory, result: Result, t0: float, T: float, sign: float) -> Metric:
    """``Y(T) = int_t0^T (T - s) a_y(s) ds`` in the direction of the first steer, and its gradient."""
    model = result.model
    cap, b = model.capsule(), traj.b
    c = np.array([result.speed_kmh * KMH])
    n_z, n_b = model.n_z, model.n_b
    j = model.output_names.index("a_y")
    n_o = len(model.outputs)
    nodes = np.unique(np.concatenate([[t0, T], traj.t[(traj.t > t0) & (traj.t < T)]]))
    value, grad = 0.0, np.zeros(n_b)
    for lo, hi in zip(nodes[:-1], nodes[1:]):
        k = _interval(traj.t, 0.5 * (lo + hi))
        for x, w in zip(_GAUSS_X, _GAUSS_W):
            s = 0.5 * (lo + hi) + 0.5 * (hi - lo) * x
            y = traj.at(s, k)
            z, S, u = y[:n_z], traj.sensitivity(y), traj.u(s)
            g = _core.call_kernel(cap, "out", s, z, b, c, u)[j]
            gz = _core.call_kernel(cap, "out_z", s, z, b, c, u).reshape(n_o, n_z)[j]
            gb = _core.call_kernel(cap, "out_b", s, z, b, c, u).reshape(n_o, n_b)[j]
            weight = 0.5 * (hi - lo) * w * (T - s)
            value += weight * g
            grad += weight * (gz @ S + gb)
    return Metric("lateral_displacement", sign * value, "m", sign * grad,
                  "lateral displacement of the c.g. 1.07 s after the beginning of steer, double integral of a_y, "
                  "in the direction of the first steer (FMVSS 126 S5.2.3)", model.parameter_names)


# ---- ISO 7401 (lateral transient response) --------------------------------------------------------------

def iso7401_frequency(model: Model, params: ParamsLike, speed_kmh: float, *, ratio: float | None = None,
                      output: str = "r") -> dict[str, Metric]:
    """ISO 7401's frequency-response characteristic values of one output, with gradients (linear models).

    ISO 7401:2011, clauses 11-14 (frequency response from sinusoidal, random, pulse or continuous sinusoidal
    input) characterise the response by its gains per unit *steering-wheel* angle, the yaw-rate resonance
    frequency and its relative magnitude (peak ratio), and the phase lags at 1 Hz. From the exact transfer
    function of the front wheel angle:

    ``gain_0hz``, ``gain_1hz``
        The gain at 0 Hz (steady state) and at 1 Hz per unit steering-wheel angle: the front-wheel gain divided
        by ``ratio`` (steering-wheel angle per front wheel angle; a manoeuvre's ``ratio``). Only with ``ratio``.
    ``wheel_gain_0hz``, ``wheel_gain_1hz``
        The same per unit front wheel angle (not ISO 7401's normalisation, which needs the steering ratio).
    ``phase_lag_1hz``
        The lag of the output behind the steer at 1 Hz [deg], positive when it lags.
    ``resonance_frequency``, ``peak_ratio`` (yaw rate only)
        The frequency [Hz] of the largest yaw-rate gain and that gain over the gain at 0 Hz
        (:func:`fwsens.frequency.yaw_resonance`); NaN where the gain has no peak.
    ``bandwidth_3db`` (yaw rate only)
        Where the yaw-rate gain has fallen 3 dB below its steady state [Hz]: a common measure, not one of
        ISO 7401's characteristic values; NaN where it never falls that far.
    """

    if ratio is not None and not (np.isfinite(ratio) and ratio > 0):
        raise ValueError(f"iso7401_frequency: ratio = {ratio!r}; accepted a steering ratio > 0 (steering-wheel "
                         "angle per front wheel angle)")
    fr = frequency_response(model, params, speed_kmh, np.array([0.0, 2 * np.pi]))
    k = fr.output(output)
    names = model.parameter_names
    unit = fr.units[output]
    deg = 180.0 / np.pi
    lag = -fr.phase[1, k] * deg
    out: dict[str, Metric] = {}
    for f, i in (("0hz", 0), ("1hz", 1)):
        when = "steady-state gain" if i == 0 else "gain at 1 Hz"
        if ratio is not None:
            out[f"gain_{f}"] = Metric(f"gain_{f}", fr.magnitude[i, k] / ratio, unit, fr.d_magnitude[i, k] / ratio,
                                      f"{when} of {output} per unit steering-wheel angle, ratio {ratio:g} "
                                      "(ISO 7401:2011)", names)
        out[f"wheel_gain_{f}"] = Metric(f"wheel_gain_{f}", fr.magnitude[i, k], unit, fr.d_magnitude[i, k],
                                        f"{when} of {output} per unit front wheel angle", names)
    out["phase_lag_1hz"] = Metric("phase_lag_1hz", lag, "deg", -fr.d_phase[1, k] * deg,
                                  f"phase lag of {output} behind the steer at 1 Hz (ISO 7401:2011)", names)
    if output == "r":
        yr = yaw_resonance(model, params, speed_kmh)
        dc, d_dc = fr.magnitude[0, k], fr.d_magnitude[0, k]
        out["resonance_frequency"] = Metric("resonance_frequency", yr.peak_omega / (2 * np.pi), "Hz",
                                            yr.d_peak_omega / (2 * np.pi),
                                            "yaw-rate resonance frequency (ISO 7401:2011)", names)
        out["peak_ratio"] = Metric("peak_ratio", yr.peak_gain / dc, "-", yr.d_peak_gain / dc - yr.peak_gain * d_dc
                                   / dc**2, "yaw-rate peak gain over its gain at 0 Hz (ISO 7401:2011's relative "
                                   "resonance magnitude)", names)
        out["bandwidth_3db"] = Metric("bandwidth_3db", yr.bandwidth / (2 * np.pi), "Hz", yr.d_bandwidth / (2 * np.pi),
                                      "-3 dB bandwidth of the yaw-rate gain (not an ISO 7401 value)", names)
    return out


def half_steer_time(steer: Maneuver, t_start: float = 0.0) -> float:
    """The instant the steer first reaches 50 % of its final value [s]: the origin of a step's response times in
    ISO 7401:2011, clause 10 (step input; the response times are measured from the instant of 50 % of the
    steering-wheel angle change). ``t_start``: the run's start, where a steer that is at its final value from
    the beginning (an ideal step at t = 0) reaches it. For a ramp from ``t0`` to ``t1``, ``(t0 + t1) / 2``; for an
    ideal step at ``t0``, ``t0``; for a table, linear between its points, as the solvers see it.

    Examples
    --------
    >>> from fwsens.maneuvers import StepSteer
    >>> half_steer_time(StepSteer(40, 16, t0=0.5, rate_deg_s=200))
    0.6
    """
    times, values = steer.table()
    v = np.asarray(values, dtype=float)[:, 0]
    final = float(v[-1])
    if final == 0.0:
        raise ValueError("half_steer_time: the steer ends at 0; accepted a step to a non-zero angle")
    w = v * np.sign(final)  # towards the final value: positive
    k = int(np.argmax(w >= 0.5 * abs(final)))
    if k == 0:
        return float(t_start)  # at its final half from the start (tables hold their ends): reached there
    t0, t1, w0, w1 = float(times[k - 1]), float(times[k]), float(w[k - 1]), float(w[k])
    return t1 if t1 == t0 else t0 + (0.5 * abs(final) - w0) / (w1 - w0) * (t1 - t0)


def tb_factor(result: Result) -> Metric:
    """ISO 7401's TB factor of a step steer: the yaw rate's peak response time times the steady side slip.

    ``TB = (t_peak(r) - t_50) * |beta_ss|`` in s deg (smaller is better), where ``t_50`` is the instant the
    steer reaches half its final value (:func:`half_steer_time`; ISO 7401:2011, clause 10: the peak response
    time is measured from the instant of 50 % of the steering-wheel angle change), so the value is the same for
    any start time of the step and nearly the same for any ramp rate. ``d TB/db = dt_peak/db |beta_ss| +
    (t_peak - t_50) d|beta_ss|/db`` from :func:`fwsens.metrics.transient_metrics` and the steady state (``t_50``
    is the input's). NaN when the yaw rate has no peak.
    """

    model = result.model
    tm = transient_metrics(result, state="r")
    tp = tm["peak_response_time"]
    if result.steer is None:
        raise ValueError("tb_factor: the run has no steer (a step steer); accepted a run of fwsens.simulate")
    t50 = half_steer_time(result.steer, float(result.t[0]))
    delta = abs(float(result.steer.table()[1][-1, 0]))
    ss = steady_state_metrics(model, result.params, result.speed_kmh)["sideslip_gain"]
    deg = 180.0 / np.pi
    beta = abs(ss.value) * delta * deg
    dbeta = np.sign(ss.value) * ss.gradient * delta * deg
    peak = tp.value - t50
    return Metric("tb_factor", peak * beta, "s deg", tp.gradient * beta + peak * dbeta,
                  "TB factor: yaw-rate peak response time from the 50 % steer instant times the steady side slip "
                  "(ISO 7401:2011, clause 10)", model.parameter_names)
