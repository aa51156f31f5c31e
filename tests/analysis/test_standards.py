"""FMVSS 126 measures of a sine-with-dwell run and their derivatives (issue 15.2)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, trapezoid

import fwsens
from fwsens.analysis.metrics import transient_metrics
from fwsens.analysis.standards import FMVSS126_LIMITS, fmvss126, half_steer_time, iso7401_frequency, tb_factor
from fwsens.analysis.validity import outputs
from fwsens.model.inputs import SineWithDwell, StepSteer

SWD = SineWithDwell(90, 16)
NAMES = ("yaw_rate_ratio_1s", "yaw_rate_ratio_1_75s", "lateral_displacement")


def rated(model, b, method, steer=SWD, **kw):
    res = fwsens.simulate(model, b, speed_kmh=80, steer=steer, t=4.0, method=method, **kw)
    return fmvss126(res)


@pytest.mark.parametrize("name, method, rel, tol, kw", [
    # exact: the measures are smooth functions of b on a fixed grid; 1e-6 steps leave ~1e-9 of rounding
    ("bicycle_fws", "exact", 1e-6, 1e-6, {}),
    # cvodes at rtol 1e-11: the solver's error over a 1e-4 step is ~1e-7, the truncation ~1e-8
    ("bicycle_nonlinear", "cvodes", 1e-4, 1e-4, {"rtol": 1e-11, "atol": 1e-14}),
])
def test_each_derivative_equals_central_differences_of_the_measure(name, method, rel, tol, kw):
    model = fwsens.load_model(name)
    b = np.array([model.nominal[n] for n in model.parameter_names])
    base = rated(model, b, method, **kw)
    for j, p in enumerate(model.parameter_names):
        h = rel * abs(b[j])
        up, down = b.copy(), b.copy()
        up[j] += h
        down[j] -= h
        hi, lo = rated(model, up, method, **kw), rated(model, down, method, **kw)
        for m in NAMES:
            fd = (hi.metrics[m].value - lo.metrics[m].value) / (2 * h)
            got = base.metrics[m].gradient[j]
            scale = max(abs(0.01 * b * base.metrics[m].gradient).max() / (0.01 * abs(b[j])), 1e-300)
            assert abs(got - fd) <= tol * scale, f"{name} d{m}/d{p}: {got:.8g} vs {fd:.8g}"


@pytest.mark.parametrize("amplitude, t0", [(90, 0.0), (-30, 0.4)])
def test_lateral_displacement_is_the_double_integral_written_out(model, nominal, amplitude, t0):
    """From BOS (the steering wheel at 5 deg), with lateral velocity and displacement zero there: the tyre forces
    (-2 Kf alpha_f - 2 Kr alpha_r)/m written out, integrated twice on a 0.1 ms grid (trapezoid error ~1e-8)."""
    steer = SineWithDwell(amplitude, 16, t0=t0)
    bos = t0 + np.arcsin(5 / abs(amplitude)) / (2 * np.pi * 0.7)
    t = np.linspace(bos, bos + 1.07, 10701)
    fine = fwsens.simulate(model, speed_kmh=80, steer=steer, t=np.concatenate([[0.0], t]), method="exact")
    m, _, Kf, Kr, lf, lr = nominal
    V = 80 / 3.6
    beta, r = fine.state("beta")[1:], fine.state("r")[1:]
    a_y = (-2 * Kf * (beta + lf * r / V - steer(t)) - 2 * Kr * (beta - lr * r / V)) / m
    want = np.sign(amplitude) * trapezoid(cumulative_trapezoid(a_y, t, initial=0.0), t)
    res = fwsens.simulate(model, speed_kmh=80, steer=steer, t=4.5, method="exact")
    r_ = fmvss126(res)
    assert r_.times["BOS"] == pytest.approx(bos, abs=1e-15)
    assert r_.metrics["lateral_displacement"].value == pytest.approx(want, rel=1e-6)


def test_a_run_that_does_not_yaw_back_is_refused_with_why(model):
    spin = fwsens.simulate("bicycle_nonlinear", {"mu_r": 0.5}, speed_kmh=80, steer=SWD, t=4.0, method="cvodes")
    with pytest.raises(ValueError, match="no yaw-rate peak opposite the first steer"):
        fmvss126(spin)
    with pytest.raises(ValueError, match="never reaches the 5 deg"):
        fmvss126(fwsens.simulate(model, speed_kmh=80, steer=SineWithDwell(4, 16), t=4.0, method="exact"))


def test_the_peak_is_the_first_after_the_steering_reversal(model):
    res = fwsens.simulate(model, speed_kmh=80, steer=SWD, t=4.0, method="exact")
    r = fmvss126(res)
    tp = r.times["yaw_rate_peak"]
    assert 0.5 / 0.7 < tp < r.times["COS"]
    k = np.argmin(np.abs(res.t - tp))
    window = res.state("r")[max(k - 5, 0): k + 6]
    assert res.state("r")[k] == pytest.approx(window.min(), rel=1e-4)  # a minimum: the second lobe turns right


def test_verdicts_follow_the_physics():
    """The linear car's yaw rate decays after the steer: it passes; with saturating tyres the same car at the same
    90 deg keeps turning after the steer (a spin): it fails."""
    linear = rated("bicycle_fws", None, "exact")
    assert all(v == "pass" for v in linear.verdicts.values())
    spin = rated("bicycle_nonlinear", None, "cvodes")
    assert spin.verdicts["yaw_rate_ratio_1s"] == "fail" and spin.metrics["yaw_rate_ratio_1s"].value > 0.35
    for name, (bound, kind) in FMVSS126_LIMITS.items():
        v = spin.metrics[name].value
        assert spin.verdicts[name] == ("pass" if (v <= bound if kind == "max" else v >= bound) else "fail")


def test_decisive_variable_is_the_largest_one_percent_effect(model, nominal):
    r = rated(model, None, "exact")
    for name, m in r.metrics.items():
        effect = 0.01 * nominal * m.gradient
        var, change, way = r.decisive[name]
        j = int(np.argmax(np.abs(effect)))
        assert var == model.parameter_names[j] and change == effect[j]
        bound, kind = r.limits[name]
        assert way == ("toward" if (change > 0) == (kind == "max") else "away from")
    assert len(r.lines()) == 3 + (not r.valid) and all("\n" not in line for line in r.lines())


@pytest.mark.parametrize("amplitude, inside", [(20.0, True), (270.0, False)])
def test_a_rating_outside_the_linear_range_says_so(model, amplitude, inside):
    """A linear model cannot spin: far outside its range (270 deg, about 1.4 g here) it "passes"; the rating
    carries the run's excursions and says that its verdicts rate the model."""

    res = fwsens.simulate(model, speed_kmh=80, steer=SineWithDwell(amplitude, 16), t=4.0, method="exact")
    r = fmvss126(res)
    a_y = np.abs(outputs(res).values[:, model.output_names.index("a_y")]).max() / 9.80665  # independent of validity
    assert r.valid == inside == (a_y <= 0.4)
    warned = [line for line in r.lines() if "OUTSIDE THE MODEL'S RANGE OF VALIDITY" in line]
    assert len(warned) == (0 if inside else 1)
    if not inside:
        assert "lateral acceleration" in warned[0] and "rate the model, not a vehicle" in warned[0]


def test_heavy_vehicle_limit_and_bad_runs(model):
    res = fwsens.simulate(model, speed_kmh=80, steer=SWD, t=4.0, method="exact")
    assert fmvss126(res, heavy=True).limits["lateral_displacement"] == (1.52, "min")
    with pytest.raises(ValueError, match="need a SineWithDwell run, got StepSteer"):
        fmvss126(fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), method="exact"))
    with pytest.raises(ValueError, match=r"FMVSS 126 needs \[BOS, COS \+ 1.75 s\]"):
        fmvss126(fwsens.simulate(model, speed_kmh=80, steer=SWD, t=3.0, method="exact"))


# ---- ISO 7401 -----------------------------------------------------------------------------------------

def _central(fun, b, rel=1e-6):
    out = []
    for j in range(len(b)):
        h = rel * abs(b[j])
        up, down = b.copy(), b.copy()
        up[j] += h
        down[j] -= h
        out.append((fun(up) - fun(down)) / (2 * h))
    return np.array(out)


def test_iso7401_frequency_measures_and_their_derivatives(model, nominal):
    from scipy.optimize import minimize_scalar


    ratio = 16.0
    got = iso7401_frequency(model, nominal, 80, ratio=ratio)
    # independent: the transfer function of the 2x2 system written out at s = 0 and s = 2 pi i
    A, B = model.A(nominal, speed_kmh=80), model.B(nominal, speed_kmh=80)

    def G(s):
        return np.linalg.solve(s * np.eye(2) - A, B)[1, 0]

    for f, s in (("0hz", 0.0), ("1hz", 2j * np.pi)):
        assert got[f"wheel_gain_{f}"].value == pytest.approx(abs(G(s)), rel=1e-12)
        assert got[f"gain_{f}"].value == pytest.approx(abs(G(s)) / ratio, rel=1e-12)  # per steering-wheel angle
    assert got["phase_lag_1hz"].value == pytest.approx(-np.degrees(np.angle(G(2j * np.pi))), rel=1e-12)
    # the resonance: the largest |G| over frequency, by a bounded scalar search of its own
    grid = np.linspace(0.01, 50.0, 5000)
    k = int(np.argmax([abs(G(1j * w)) for w in grid]))
    peak = minimize_scalar(lambda w: -abs(G(1j * w)), bracket=(grid[k - 1], grid[k], grid[k + 1]), tol=1e-12)
    assert got["resonance_frequency"].value == pytest.approx(peak.x / (2 * np.pi), rel=1e-6)
    assert got["peak_ratio"].value == pytest.approx(-peak.fun / abs(G(0.0)), rel=1e-10)
    assert set(iso7401_frequency(model, nominal, 80)) == set(got) - {"gain_0hz", "gain_1hz"}  # no ratio: no ISO gain
    with pytest.raises(ValueError, match="ratio = 0.0; accepted a steering ratio > 0"):
        iso7401_frequency(model, nominal, 80, ratio=0.0)
    names = list(got)

    # every measure from the same perturbed solutions (one evaluation per step, not one per measure)
    def values(b: np.ndarray) -> np.ndarray:
        measures = iso7401_frequency(model, b, 80, ratio=ratio)
        return np.array([measures[n].value for n in names])

    fd_all = _central(values, nominal)
    for k, name in enumerate(names):
        fd = fd_all[:, k]
        np.testing.assert_allclose(got[name].gradient, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max(), err_msg=name)


def test_tb_factor_and_its_derivative(model, nominal):
    def tb(b):
        return tb_factor(fwsens.simulate(model, b, speed_kmh=80, steer=StepSteer(), method="exact"))

    res = fwsens.simulate(model, nominal, speed_kmh=80, steer=StepSteer(), method="exact")
    m = tb(nominal)
    A, B = model.A(nominal, speed_kmh=80), model.B(nominal, speed_kmh=80)
    z_ss = -np.linalg.solve(A, B[:, 0]) * StepSteer().front_wheel_rad
    want = transient_metrics(res)["peak_response_time"].value * abs(np.degrees(z_ss[0]))
    assert m.value == pytest.approx(want, rel=1e-10)
    fd = _central(lambda b: tb(b).value, nominal)
    np.testing.assert_allclose(m.gradient, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def _tb(model, b, steer, t):
    return tb_factor(fwsens.simulate(model, b, speed_kmh=80, steer=steer, t=t, method="exact"))


def test_tb_factor_is_measured_from_the_half_steer_instant(model, nominal):
    """ISO 7401:2011 clause 10: the peak response time runs from the instant the steer reaches 50 % of its final
    value. The same step started 0.5 s later gives the same TB; an ideal step agrees with the closed form."""
    from scipy.linalg import expm
    from scipy.optimize import brentq


    ramp = {t0: StepSteer(40, 16, t0=t0, rate_deg_s=200) for t0 in (0.0, 0.5)}
    assert half_steer_time(ramp[0.0]) == pytest.approx(0.1, abs=1e-15)
    assert half_steer_time(ramp[0.5]) == pytest.approx(0.6, abs=1e-15)
    grid = np.linspace(0.0, 3.0, 301)
    early, late = _tb(model, nominal, ramp[0.0], grid), _tb(model, nominal, ramp[0.5], grid + 0.5)
    assert late.value == pytest.approx(early.value, abs=1e-9)
    np.testing.assert_allclose(late.gradient, early.gradient, rtol=1e-7, atol=1e-9 * np.abs(early.gradient).max())

    # an ideal step at t0 = 0.5 s, against the exact solution: r'(t) = [exp(A (t - t0)) B delta]_r = 0 at the peak
    step = StepSteer(40, 16, t0=0.5)
    ideal = _tb(model, nominal, step, grid + 0.5)
    A, B = model.A(nominal, speed_kmh=80), model.B(nominal, speed_kmh=80)[:, 0] * step.front_wheel_rad
    r = model.state_names.index("r")
    rdot = lambda tau: (expm(A * tau) @ B)[r]  # noqa: E731
    taus = np.linspace(1e-3, 3.0, 3000)
    k = int(np.argmax(np.sign([rdot(x) for x in taus]) != np.sign(rdot(taus[0]))))
    tau_peak = brentq(rdot, taus[k - 1], taus[k], xtol=1e-14)
    beta_ss = abs(np.degrees(np.linalg.solve(A, -B)[model.state_names.index("beta")]))
    assert ideal.value == pytest.approx(tau_peak * beta_ss, rel=1e-8)
    # a 200 deg/s ramp comes close to the ideal step (ISO 7401's point in measuring from 50 %)
    assert early.value == pytest.approx(ideal.value, rel=0.05)
