"""Response metrics and their gradients, each checked against an independent computation.

Independent references: the DDM sensitivities of long exact runs, textbook closed forms of the
linear bicycle model, central finite differences of the metrics themselves, and dense exact runs.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

import fwsens
from fwsens.analysis import metrics
from fwsens.app.study.study import replay_variant
from fwsens.model.inputs import StepSteer

STEER = StepSteer(steering_wheel_deg=60, ratio=15)
DELTA = STEER.front_wheel_rad
SPEEDS = [20.0, 40.0, 60.0, 80.0, 100.0, 120.0]
FD_STEP = 1e-5  # relative step of the central differences
FINE = np.linspace(0.0, 3.0, 3001)  # 1 ms sampling for the finite-difference reruns
OVERSTEER = {"Kf": 60000.0, "Kr": 25000.0, "lf": 1.4, "lr": 1.26}
# lf Kf = lr Kr exactly in binary floating point: neutral steer
NEUTRAL = {"Kf": 36000.0, "Kr": 30000.0, "lf": 1.25, "lr": 1.5}
STEADY = ("yaw_rate_gain", "sideslip_gain", "lateral_acceleration_gain", "understeer_gradient",
          "understeer_gradient_deg_g", "characteristic_speed", "critical_speed")
TRANSIENT = ("response_time", "peak_response_time", "peak_value", "overshoot")


def params_of(model: fwsens.Model, overrides: dict[str, float] | None = None) -> np.ndarray:
    return model.params_vector(overrides or {})


def k_us_closed_form(b: np.ndarray) -> float:
    """Textbook understeer gradient of the linear bicycle (per-tyre cornering stiffnesses)."""
    m, _, Kf, Kr, lf, lr = b
    return m / (lf + lr) * (lr / (2 * Kf) - lf / (2 * Kr))


def exact_run(model, b, speed, t=FINE, steer=STEER):
    return fwsens.simulate(model, b, speed_kmh=speed, steer=steer, method="exact", t=t)


def central_differences(fun, b: np.ndarray) -> np.ndarray:
    """d fun / d b_j by central differences at b_j (1 +- FD_STEP), for every j."""
    out = []
    for j in range(len(b)):
        up, down = b.copy(), b.copy()
        up[j] *= 1 + FD_STEP
        down[j] *= 1 - FD_STEP
        out.append((fun(up) - fun(down)) / (up[j] - down[j]))
    return np.array(out)


def assert_gradient(grad: np.ndarray, ref: np.ndarray, b: np.ndarray, rtol: float) -> float:
    """Compare b_j * gradients (the change per unit relative change of b_j) against the largest one.

    Returns the measured discrepancy relative to that scale. Components that are zero in exact
    arithmetic (e.g. steady states do not depend on I) are compared on the same absolute scale.
    """
    scale = np.abs(ref * b).max()
    err = float(np.abs((grad - ref) * b).max() / scale)
    assert err <= rtol, f"gradient differs by {err:.2e} of its scale (tolerance {rtol:.0e})"
    return err


# ---- steady state ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", SPEEDS)
def test_steady_state_matches_long_exact_run(model, nominal, speed):
    # slowest mode at 120 km/h decays like exp(-3.37 t): after 30 s the transient is exp(-100) of the start
    res = fwsens.simulate(model, nominal, speed_kmh=speed, steer=STEER, method="exact", t=np.linspace(0, 30, 3))
    ss = metrics.steady_state(model, nominal, speed, DELTA)
    assert ss.stable and np.all(ss.eigenvalues.real < 0)
    np.testing.assert_allclose(ss.z, res.states[-1], rtol=1e-8)
    for i in range(model.n_z):  # measured: 2e-14 of the largest normalised sensitivity of each state
        assert_gradient(ss.dz_db[i], res.sensitivities[-1, i], nominal, rtol=1e-8)
    # I multiplies the whole yaw equation, so it cannot move the equilibrium
    assert np.abs(ss.dz_db[:, 1] * nominal[1]).max() <= 1e-12 * np.abs(ss.dz_db * nominal).max()


@pytest.mark.parametrize("speed", [20.0, 50.0, 80.0, 120.0])
def test_gains_and_understeer_gradient_closed_form(model, nominal, speed):
    b, V = nominal, speed / 3.6
    m, _, Kf, Kr, lf, lr = b
    L = lf + lr
    K = k_us_closed_form(b)
    out = metrics.steady_state_metrics(model, b, speed)
    assert set(out) == set(STEADY)
    assert out["understeer_gradient"].value == pytest.approx(K, rel=1e-10)  # measured 1e-14
    assert out["yaw_rate_gain"].value == pytest.approx(V / (L + K * V**2), rel=1e-12)
    assert out["sideslip_gain"].value == pytest.approx((lr - m * lf * V**2 / (2 * Kr * L)) / (L + K * V**2),
                                                       rel=1e-12)
    assert out["lateral_acceleration_gain"].value == pytest.approx(V * out["yaw_rate_gain"].value, rel=1e-15)
    assert out["characteristic_speed"].value == pytest.approx(math.sqrt(L / K), rel=1e-10)
    assert math.isnan(out["critical_speed"].value) and np.isnan(out["critical_speed"].gradient).all()
    # K_us = m/L (lr/(2Kf) - lf/(2Kr)) differentiated by hand: independent of I and of the speed
    dK = np.array([K / m, 0.0, -m * lr / (2 * L * Kf**2), m * lf / (2 * L * Kr**2),
                   -K / L - m / (2 * L * Kr), -K / L + m / (2 * L * Kf)])
    assert_gradient(out["understeer_gradient"].gradient, dK, b, rtol=1e-9)
    # deg/g: rad -> deg and per (m/s^2) -> per g = 9.80665 m/s^2, written out independently
    per_g = out["understeer_gradient_deg_g"]
    assert per_g.unit == "deg/g" and per_g.value == pytest.approx(np.rad2deg(K) * 9.80665, rel=1e-10)
    assert_gradient(per_g.gradient, np.rad2deg(dK) * 9.80665, b, rtol=1e-9)


@pytest.mark.parametrize("speed", [20.0, 40.0, 60.0])
def test_oversteer_vehicle_has_a_critical_speed(model, speed):
    b = params_of(model, OVERSTEER)
    L, K = b[4] + b[5], k_us_closed_form(b)
    assert K < 0
    out = metrics.steady_state_metrics(model, b, speed)
    assert out["understeer_gradient"].value == pytest.approx(K, rel=1e-10)
    assert out["critical_speed"].value == pytest.approx(math.sqrt(-L / K), rel=1e-10)
    assert math.isnan(out["characteristic_speed"].value)
    assert np.isnan(out["characteristic_speed"].gradient).all()


def test_oversteer_vehicle_at_and_beyond_its_critical_speed(model):
    b = params_of(model, OVERSTEER)
    v_crit_kmh = math.sqrt(-(b[4] + b[5]) / k_us_closed_form(b)) * 3.6  # 63.49 km/h
    with pytest.raises(ValueError, match="A is singular"):
        metrics.steady_state(model, b, v_crit_kmh, DELTA)
    beyond = metrics.steady_state(model, b, 80.0, DELTA)
    assert not beyond.stable and beyond.eigenvalues.real.max() > 0
    # the unstable equilibrium turns against the steer: yaw-rate gain V / (L + K V^2) < 0
    V = 80 / 3.6
    gain = metrics.steady_state_metrics(model, b, 80.0)["yaw_rate_gain"].value
    assert gain == pytest.approx(V / (b[4] + b[5] + k_us_closed_form(b) * V**2), rel=1e-12) and gain < 0
    with pytest.raises(ValueError, match="unstable"):
        metrics.transient_metrics(exact_run(model, b, 80.0, t=1.0))


@pytest.mark.parametrize("speed", [30.0, 90.0])
def test_neutral_steer_vehicle(model, speed):
    b = params_of(model, NEUTRAL)
    V, L = speed / 3.6, b[4] + b[5]
    out = metrics.steady_state_metrics(model, b, speed)
    # K_us = 0 exactly; computed as 1/(V g) - L/V^2 it is left with rounding only
    assert abs(out["understeer_gradient"].value) <= 1e-14 * L / V**2
    assert out["yaw_rate_gain"].value == pytest.approx(V / L, rel=1e-13)  # kinematic (Ackermann) yaw rate
    assert out["lateral_acceleration_gain"].value == pytest.approx(V**2 / L, rel=1e-13)
    # both speeds would be infinite: reported as NaN ("does not exist"), never as a huge finite number
    for name in ("characteristic_speed", "critical_speed"):
        assert math.isnan(out[name].value) and np.isnan(out[name].gradient).all()


@pytest.mark.parametrize("vehicle", ["nominal", "oversteer"])
@pytest.mark.parametrize("speed", [20.0, 80.0, 120.0])
def test_steady_state_metric_gradients_vs_finite_differences(model, vehicle, speed):
    b = params_of(model, OVERSTEER if vehicle == "oversteer" else None)
    out = metrics.steady_state_metrics(model, b, speed)
    for name in STEADY:
        if math.isnan(out[name].value):
            continue
        fd = central_differences(lambda p, n=name: metrics.steady_state_metrics(model, p, speed)[n].value, b)
        # truncation ~ FD_STEP^2 = 1e-10; rounding ~ cond(A) eps / FD_STEP ~ 1e-14 / 1e-5 = 1e-9
        # (measured at most 2e-9): 1e-7 leaves a factor 50
        assert_gradient(out[name].gradient, fd, b, rtol=1e-7)


# ---- transient metrics -----------------------------------------------------------------------------------
@pytest.mark.parametrize("speed, state", [(40.0, "r"), (80.0, "r"), (120.0, "r"), (40.0, "beta"), (120.0, "beta")])
def test_transient_metric_gradients_vs_finite_differences(model, nominal, speed, state):
    out = metrics.transient_metrics(exact_run(model, nominal, speed), state=state)
    assert set(out) == set(TRANSIENT) and all(np.isfinite(out[n].value) for n in TRANSIENT)
    runs = {}

    def metric(p: np.ndarray, name: str) -> float:
        key = p.tobytes()
        if key not in runs:
            runs[key] = metrics.transient_metrics(exact_run(model, p, speed), state=state)
        return runs[key][name].value

    for name in TRANSIENT:
        fd = central_differences(lambda p, n=name: metric(p, n), nominal)
        # truncation ~ FD_STEP^2 = 1e-10; interpolation ((h |lambda|)^4 / 384 ~ 1e-10 at h = 1 ms) enters
        # metric and gradient alike; rounding: located times to 1e-14 s and states to ~1e-15, divided by
        # FD_STEP and, for the peak time, by the overshoot (2.7e-4 at 40 km/h): ~4e-7 (measured at most 2.1e-7)
        assert_gradient(out[name].gradient, fd, nominal, rtol=2e-6)


@pytest.mark.parametrize("speed", [40.0, 80.0, 120.0])
def test_transient_times_match_a_dense_exact_run(model, nominal, speed):
    coarse = metrics.transient_metrics(exact_run(model, nominal, speed, t=3.0))  # 10 ms samples
    dense = exact_run(model, nominal, speed, t=np.linspace(0, 3, 30001))  # 0.1 ms
    t, r, h = dense.t, dense.state("r"), 1e-4
    r_ss = metrics.steady_state(model, nominal, speed, DELTA).z[1]

    k = int(np.flatnonzero(r >= 0.9 * r_ss)[0])
    t90 = t[k - 1] + (0.9 * r_ss - r[k - 1]) / (r[k] - r[k - 1]) * h
    # linear interpolation on the dense grid errs by <= h^2/8 |r''| / |r'| at the crossing
    r1, r2 = (r[k] - r[k - 1]) / h, abs(r[k + 1] - 2 * r[k] + r[k - 1]) / h**2
    assert coarse["response_time"].value == pytest.approx(t90, abs=2 * h**2 / 8 * r2 / r1 + 1e-9)

    p = int(np.argmax(r))
    a, c, e = r[p - 1], r[p], r[p + 1]
    # vertex of the parabola through the three samples around the largest: O(h^2 |r'''/r''|) < 1e-7 s here
    tp = t[p] + 0.5 * h * (a - e) / (a - 2 * c + e)
    peak = c - (a - e) ** 2 / (8 * (a - 2 * c + e))
    assert coarse["peak_response_time"].value == pytest.approx(tp, abs=1e-6)
    # Hermite interpolation of the 10 ms samples errs by <= (h |lambda|)^4/384 of the transient (< r_ss);
    # the dense parabola's vertex value by ~h^3 |r'''| ~ 1e-12
    tol = (0.01 * np.abs(np.linalg.eigvals(model.A(nominal, V_mps=speed / 3.6))).max()) ** 4 / 384 * abs(r_ss)
    assert coarse["peak_value"].value == pytest.approx(peak, abs=tol)
    assert coarse["overshoot"].value == pytest.approx(peak / r_ss - 1, abs=tol / abs(r_ss))


@pytest.mark.parametrize("speed", [40.0, 80.0, 120.0])
def test_transient_metrics_independent_of_sampling(model, nominal, speed):
    coarse = metrics.transient_metrics(exact_run(model, nominal, speed, t=3.0))
    fine = metrics.transient_metrics(exact_run(model, nominal, speed))
    for name in TRANSIENT:  # measured: times within 3e-8 s, gradients within 3e-7 of their scale
        assert coarse[name].value == pytest.approx(fine[name].value, rel=1e-7, abs=1e-9)
        assert_gradient(coarse[name].gradient, fine[name].gradient, nominal, rtol=1e-6)


def test_monotone_response_has_no_peak(model):
    # at 10 km/h with a light yaw inertia both modes are real and the yaw rate rises monotonically
    b = params_of(model, {"I": 1000.0})
    assert np.all(np.isreal(np.linalg.eigvals(model.A(b, V_mps=10 / 3.6))))
    out = metrics.transient_metrics(exact_run(model, b, 10.0))
    assert 0 < out["response_time"].value < 0.1 and np.isfinite(out["response_time"].gradient).all()
    for name in ("peak_response_time", "peak_value"):
        assert math.isnan(out[name].value) and np.isnan(out[name].gradient).all()
    assert out["overshoot"].value == 0.0 and not out["overshoot"].gradient.any()


def test_rounding_level_overshoot_counts_only_when_asked(model, nominal):
    # the study car at 20 km/h is nearly critically damped: it overshoots by ~1.8e-11 only
    res = exact_run(model, nominal, 20.0, t=3.0)
    assert metrics.transient_metrics(res)["overshoot"].value == 0.0
    located = metrics.transient_metrics(res, floor=0.0)
    r_ss = metrics.steady_state(model, nominal, 20.0, DELTA).z[1]
    assert located["overshoot"].value == pytest.approx(res.state("r").max() / r_ss - 1, rel=0.05)
    assert 1.0 < located["peak_response_time"].value < 1.25


def test_run_that_ends_before_the_peak(model, nominal):
    out = metrics.transient_metrics(exact_run(model, nominal, 80.0, t=np.linspace(0, 0.4, 41)))
    assert 0.27 < out["response_time"].value < 0.29  # 0.2784 s, reached inside the run
    for name in ("peak_response_time", "peak_value", "overshoot"):
        assert math.isnan(out[name].value) and np.isnan(out[name].gradient).all()


def test_steering_to_the_other_side_mirrors_the_metrics(model, nominal):
    left = metrics.transient_metrics(exact_run(model, nominal, 80.0, t=3.0))
    right = metrics.transient_metrics(exact_run(model, nominal, 80.0, t=3.0,
                                                steer=StepSteer(steering_wheel_deg=-60, ratio=15)))
    for name, sign in (("response_time", 1), ("peak_response_time", 1), ("peak_value", -1), ("overshoot", 1)):
        assert right[name].value == pytest.approx(sign * left[name].value, rel=1e-12)
        np.testing.assert_allclose(right[name].gradient, sign * left[name].gradient, rtol=1e-9,
                                   atol=1e-12 * np.abs(left[name].gradient).max())


def test_side_slip_settling_on_the_negative_side(model, nominal):
    # at 120 km/h beta first swings positive, then settles negative (beta_ss = -0.111 rad)
    res = exact_run(model, nominal, 120.0, t=3.0)
    out = metrics.transient_metrics(res, state="beta")
    beta, beta_ss = res.state("beta"), metrics.steady_state(model, nominal, 120.0, DELTA).z[0]
    assert beta.max() > 0 > beta_ss
    assert out["peak_value"].unit == "rad" and out["peak_value"].value < beta_ss < 0
    assert out["peak_value"].value == pytest.approx(beta.min(), rel=1e-5)
    assert out["overshoot"].value == pytest.approx(out["peak_value"].value / beta_ss - 1, rel=1e-12)
    assert out["overshoot"].value > 0


# ---- steady state of the coupled system ------------------------------------------------------------------
@pytest.mark.parametrize("speed", [20.0, 80.0, 120.0])
def test_coupled_steady_state_is_the_model_steady_state(model, nominal, speed):
    y_ss = metrics.coupled_steady_state(model, nominal, speed, DELTA)
    ss = metrics.steady_state(model, nominal, speed, DELTA)
    want = np.r_[ss.z, ss.dz_db.ravel()]
    np.testing.assert_allclose(y_ss, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("equation, exists", [("8", False), ("A.5", True)])
def test_coupled_steady_state_of_a_replay_is_that_of_the_integrated_system(model, equation, exists):
    variant = model.with_variant(replay_variant(equation))
    y_ss = metrics.coupled_steady_state(variant, None, 80.0, DELTA)
    ss = metrics.steady_state(variant, None, 80.0, DELTA)  # the model's equations: unchanged
    assert ss.stable and (y_ss is not None) == exists
    if exists:
        np.testing.assert_allclose(y_ss[:2], ss.z, rtol=1e-12)  # the state equations are not replayed
        k = variant.coupled_names.index("dr_dlf")
        assert abs(y_ss[k] - ss.dz_db[1, 4]) > 1e-3 * abs(ss.dz_db[1, 4])


# ---- table and errors ------------------------------------------------------------------------------------
def test_metrics_table_rows(model, nominal):
    out = metrics.steady_state_metrics(model, nominal, 80.0)
    rows = metrics.metrics_table(out)
    assert [r["metric"] for r in rows] == list(STEADY)
    assert list(rows[0]) == ["metric", "value", "unit"] + [f"d_{n}" for n in model.parameter_names]
    for row, m in zip(rows, out.values()):
        assert row["unit"] == m.unit
        np.testing.assert_array_equal([row["value"]] + [row[f"d_{n}"] for n in model.parameter_names],
                                      np.r_[m.value, m.gradient])  # NaN == NaN here
    assert math.isnan(rows[-1]["value"])  # the study car has no critical speed
    assert out["understeer_gradient"].derivative("Kf") == out["understeer_gradient"].gradient[2]
    with pytest.raises(ValueError):
        out["yaw_rate_gain"].gradient[0] = 0.0  # read-only


def test_metrics_need_lf_and_lr(model):
    meta = copy.deepcopy(model.meta)
    for q in meta["design_variables"]:
        q["name"] = {"lf": "a", "lr": "b"}.get(q["name"], q["name"])
    renamed = fwsens.Model(model.name, meta, model.kernel)
    with pytest.raises(ValueError, match="need design variables lf and lr"):
        metrics.steady_state_metrics(renamed, None, 80.0)
    assert metrics.steady_state(renamed, None, 80.0, DELTA).z.shape == (2,)  # needs no wheelbase


def test_bad_arguments(model, nominal):
    res = exact_run(model, nominal, 80.0, t=1.0)
    with pytest.raises(ValueError, match="state 'psi'"):
        metrics.transient_metrics(res, state="psi")
    with pytest.raises(ValueError, match="speed_kmh"):
        metrics.steady_state_metrics(model, nominal, -5.0)
    with pytest.raises(ValueError, match="steady state of r is 0"):
        metrics.transient_metrics(exact_run(model, nominal, 80.0, t=1.0, steer=StepSteer(steering_wheel_deg=0.0)))


@pytest.mark.parametrize("name, has_kus", [("bicycle_4ws", True), ("bicycle_4ws_speed", True), ("bicycle_rws", False)])
def test_steering_other_than_front_has_no_characteristic_speed(name, has_kus):
    """K_us depends on speed with rear steer: sqrt(L/|K_us|) would be meaningless, so it is NaN."""
    m = fwsens.load_model(name)
    out = metrics.steady_state_metrics(m, None, 80.0)
    assert math.isnan(out["characteristic_speed"].value) and math.isnan(out["critical_speed"].value)
    assert math.isfinite(out["understeer_gradient"].value) == has_kus


@pytest.mark.parametrize("speed", [1.0, 269.0, 271.0, 400.0, 540.0])
@pytest.mark.parametrize("name", ["bicycle_fws", "bicycle_4ws"])
def test_every_accepted_speed_has_steady_state_metrics(name, speed):
    """Up to the end of the model's speed range (540 km/h): above 270 km/h the check that K_us is constant
    evaluated twice the speed, beyond the range, and raised (issue 15)."""
    model = fwsens.load_model(name)
    ss = metrics.steady_state_metrics(model, None, speed)
    at80 = metrics.steady_state_metrics(model, None, 80.0)
    assert np.isfinite(ss["understeer_gradient"].value)
    if name == "bicycle_fws":  # linear tyres, front steer: K_us and the characteristic speed do not depend on V
        assert ss["understeer_gradient"].value == pytest.approx(at80["understeer_gradient"].value, rel=1e-12)
        assert ss["characteristic_speed"].value == pytest.approx(at80["characteristic_speed"].value, rel=1e-12)
    else:  # rear steer proportional to the front: K_us varies with speed, no characteristic speed
        assert np.isnan(ss["characteristic_speed"].value)


def test_no_understeer_gradient_where_the_yaw_gain_vanishes():
    """4WS with the rear wheels steered as the front (k_r = 1) has no steady yaw rate: K_us is NaN, not 4e13."""
    import math

    import fwsens
    from fwsens.analysis.metrics import steady_state_metrics

    model = fwsens.load_model("bicycle_4ws")
    m = steady_state_metrics(model, {"k_r": 1.0}, 80)
    assert abs(m["yaw_rate_gain"].value) < 1e-12
    assert math.isnan(m["understeer_gradient"].value) and math.isnan(m["understeer_gradient_deg_g"].value)
    near = steady_state_metrics(model, {"k_r": 0.99}, 80)
    assert math.isfinite(near["understeer_gradient"].value)
