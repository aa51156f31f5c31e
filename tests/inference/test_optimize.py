"""fwsens.inference.optimize and fwsens optimize: exact gradients of the discrete objective and of the constraints,
stationarity checked here (not from scipy's message), a closed-form optimum, the work budget against a
gradient-free optimiser, and the command's files and refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize

import fwsens
from fwsens.analysis import metrics
from fwsens.app.cli import main as cli
from fwsens.inference.optimize import (
    FinalState,
    MetricBound,
    MetricTerm,
    Run,
    Stability,
    StateRMS,
    Tracking,
    _fd_gradient,
    _Problem,
    dA_db,
    optimize,
    stability,
    stability_gradient,
)
from fwsens.model.inputs import StepSteer
from tests.support import ROOT

EXAMPLE = ROOT / "examples" / "optimize-4ws.toml"
# The exact backend's states are correct to ~1e-13 relative; central differences with relative step
# h = 6e-6 of the bound width err by h^2 J''' ~ 4e-11 relative and by rounding eps |J| / h ~ 4e-11 relative:
# agreement to 1e-6 of the gradient's scale leaves a factor of 1e4 for the objective's curvature.
EXACT_RTOL = 1e-6
STEER = StepSteer(30, 16)


@pytest.fixture(scope="module")
def m4() -> fwsens.Model:
    return fwsens.load_model("bicycle_4ws")


@pytest.fixture(scope="module")
def m4s() -> fwsens.Model:
    return fwsens.load_model("bicycle_4ws_speed")


def problem(model, free, terms, runs, constraints=(), **kw) -> _Problem:
    args = {"bounds": None, "start": None, "params": None, "gradient": "ddm", "fixed_wheelbase": False,
            "sim_method": "exact", "rtol": 1e-8, "atol": 1e-10} | kw
    return _Problem(model, free, terms, runs, args.pop("bounds"), constraints, args.pop("start"),
                    args.pop("params"), args.pop("gradient"), args.pop("fixed_wheelbase"), **args)


def closed_form_k_r(b: dict[str, float], V: float) -> float:
    """k_r with zero steady side slip, from the steady balances of bicycle_4ws (two tyres per axle).

    beta = 0: m V r = F_f + F_r and lf F_f = lr F_r give F_f = m V r lr / L, F_r = m V r lf / L; with
    F = -2 K alpha, alpha_f = lf r / V - delta and alpha_r = -lr r / V - k_r delta, so
    delta = r (lf / V + m V lr / (2 Kf L)) and k_r delta = r (m V lf / (2 Kr L) - lr / V).
    """
    L = b["lf"] + b["lr"]
    mV2 = b["m"] * V**2
    return (mV2 * b["lf"] / (2 * b["Kr"] * L) - b["lr"]) / (b["lf"] + mV2 * b["lr"] / (2 * b["Kf"] * L))


def fd_free(p: _Problem, x: np.ndarray) -> np.ndarray:
    return _fd_gradient(p, np.asarray(x, float), 6e-6)


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ---- gradients of the objective ---------------------------------------------------------------------------
RUNS = [Run(40, STEER, t_end=2.0, n_out=201), Run(120, STEER, t_end=2.0, n_out=201, weight=0.5)]
TERMS = {
    "rms beta": StateRMS(),
    "rms r": StateRMS("r", weight=2.0),
    "tracking a reference vehicle": Tracking({"k_r0": 0.0, "k_r1": 0.0}),
    "tracking a table": Tracking((np.array([0.0, 0.3, 2.0]), np.array([0.0, 0.2, 0.25]))),
    "final beta": FinalState(),
    "steady sideslip gain target": MetricTerm("sideslip_gain", target=0.01),
    "steady yaw gain": MetricTerm("yaw_rate_gain"),
    "sum of terms": (StateRMS(), MetricTerm("yaw_rate_gain", target=4.0, weight=1e-4)),
}


@pytest.mark.parametrize("name", list(TERMS))
def test_objective_gradient_equals_central_differences(m4s, name):
    p = problem(m4s, ["k_r0", "k_r1", "Kr"], TERMS[name], RUNS, bounds={"Kr": (20000, 40000)})
    x = np.array([-0.1, 0.01, 28000.0])
    g = p.T.T @ p.evaluate(x)["dJ_db"]
    assert relative(g, fd_free(p, x)) < EXACT_RTOL


def test_transient_metric_gradient_equals_central_differences(m4):
    # overshoot of r on the Hermite interpolant: its gradient is the exact derivative of that metric
    runs = [Run(80, STEER, t_end=3.0, n_out=601)]
    p = problem(m4, ["k_r", "Kf"], MetricTerm("overshoot", square=True), runs, bounds={"Kf": (30000, 50000)})
    x = np.array([-0.2, 40000.0])
    g = p.T.T @ p.evaluate(x)["dJ_db"]
    assert relative(g, fd_free(p, x)) < 1e-5  # transient_metrics: 3e-7 of the scale at 0.001 s, here 0.005 s


def test_fixed_wheelbase_is_the_chain_rule(m4):
    p = problem(m4, ["lf"], StateRMS(), [Run(80, STEER)], bounds={"lf": (0.8, 1.8)}, fixed_wheelbase=True)
    x = np.array([1.2])
    b = p.params(x)
    names = m4.parameter_names
    assert b[names.index("lr")] == pytest.approx(1.01 + 1.65 - 1.2, abs=1e-15)
    dJ = p.evaluate(x)["dJ_db"]
    g = p.T.T @ dJ
    assert g[0] == dJ[names.index("lf")] - dJ[names.index("lr")]
    assert relative(g, fd_free(p, x)) < EXACT_RTOL


def test_adjoint_gradient_equals_central_differences_of_its_objective(m4):
    runs = [Run(80, STEER, t_end=1.0, n_out=51)]
    p = problem(m4, ["k_r"], StateRMS(), runs, gradient="adjoint")
    x = np.array([0.1])
    ev = p.evaluate(x)
    assert p.solves == 0 and p.adjoint_passes == 1
    assert relative(p.T.T @ ev["dJ_db"], fd_free(p, x)) < EXACT_RTOL
    # the same objective as the trapezoid one up to the quadrature: Gauss vs trapezoid on 0.02 s steps
    ddm = problem(m4, ["k_r"], StateRMS(), runs).evaluate(x)["J"]
    assert ev["J"] == pytest.approx(ddm, rel=1e-3)


# ---- gradients of the constraints ---------------------------------------------------------------------------
def test_constraint_gradients_equal_central_differences(m4):
    cons = [MetricBound("yaw_rate_gain", lower=2.0, upper=9.0), Stability(margin=0.5, speeds_kmh=(60, 150))]
    p = problem(m4, ["k_r", "Kf", "lf"], StateRMS(), [Run(40, STEER), Run(120, STEER)], cons,
                bounds={"Kf": (30000, 50000), "lf": (0.8, 1.8)}, fixed_wheelbase=True)
    x = np.array([0.1, 38000.0, 1.1])
    rows = p.constraint_rows(x)
    assert len(rows) == 2 * 2 + 2
    for k, row in enumerate(rows):
        g = p.T.T @ row["grad"]
        fd = np.zeros(len(x))
        for j in range(len(x)):
            h = 6e-6 * p.scale[j]
            up, dn = x.copy(), x.copy()
            up[j] += h
            dn[j] -= h
            fd[j] = (p.constraint_rows(up)[k]["slack"] - p.constraint_rows(dn)[k]["slack"]) / (2 * h)
        assert np.max(np.abs(g - fd) * p.scale) < EXACT_RTOL * np.max(np.abs(fd) * p.scale), row["name"]


class _Captured(Exception):
    """Raised by the spy of scipy.optimize.minimize once it has what optimize() hands to scipy."""


def scipy_constraint(monkeypatch, model, method, **kw):
    """The constraint function and Jacobian that optimize() hands to scipy.optimize.minimize (captured, not run)."""
    captured = {}

    def spy(fun, x0, **options):
        captured.update(options, x0=x0)
        raise _Captured

    monkeypatch.setattr(scipy.optimize, "minimize", spy)
    with pytest.raises(_Captured):
        optimize(model, method=method, **kw)
    (con,) = captured["constraints"]
    return (con["fun"], con["jac"]) if isinstance(con, dict) else (con.fun, con.jac)


JACOBIAN_CASES = {
    # rear steer, a gain band, a one-sided gain bound and stability at two speeds, lr = L - lf
    "bicycle_4ws": {"free": ["k_r", "Kf", "lf"], "bounds": {"Kf": (30000, 50000), "lf": (0.8, 1.8)},
                    "start": {"k_r": 0.1, "Kf": 38000.0, "lf": 1.1}, "fixed_wheelbase": True,
                    "runs": [Run(40, STEER, t_end=1.0, n_out=11), Run(120, STEER, t_end=1.0, n_out=11)],
                    "constraints": [MetricBound("yaw_rate_gain", lower=2.0, upper=9.0),
                                    MetricBound("sideslip_gain", upper=0.0, speeds_kmh=(80,)),
                                    Stability(margin=0.5, speeds_kmh=(60, 150))]},
    # the review's case: lambda = -4 1/s at 100 km/h with a margin of 0.1 (the old row scale |lambda|
    # moved with x: its Jacobian -1/|lambda| against the true -margin/lambda^2, 40 times too large)
    "bicycle_nonlinear": {"free": ["Kf", "Kr", "lf"], "bounds": {"Kf": (30000, 50000), "Kr": (20000, 40000),
                                                                 "lf": (0.8, 1.6)},
                          "start": {"Kf": 40000.0, "Kr": 30000.0, "lf": 1.01},
                          "runs": [Run(100, StepSteer(6, 16), t_end=1.0, n_out=11)],
                          "constraints": [Stability(margin=0.1, speeds_kmh=(100, 140))]},
}


@pytest.mark.parametrize("method", ["SLSQP", "trust-constr"])
@pytest.mark.parametrize("case", list(JACOBIAN_CASES))
def test_constraint_jacobian_handed_to_scipy_equals_central_differences_of_its_function(monkeypatch, case, method):
    # not the raw constraint's gradient (above): the very function scipy gets, scaling included, so a
    # scale that moves with x (the stability row's max(1, |lambda|) did) shows as a wrong Jacobian
    kw = JACOBIAN_CASES[case]
    fun, jac = scipy_constraint(monkeypatch, case, method, objective=StateRMS(), **kw)
    p = problem(fwsens.load_model(case), kw["free"], StateRMS(), kw["runs"], kw["constraints"],
                bounds=kw["bounds"], start=kw["start"], fixed_wheelbase=kw.get("fixed_wheelbase", False))
    h = 1e-6
    for u in (np.zeros(3), np.array([0.2, -0.25, 0.3]), np.array([-0.3, 0.35, -0.1])):
        J = jac(u)
        fd = np.zeros_like(J)
        for j in range(len(u)):
            e = np.zeros(len(u))
            e[j] = h
            fd[:, j] = (fun(u + e) - fun(u - e)) / (2 * h)
        assert J.shape == (len(fun(u)), len(u))
        for k in range(len(J)):
            # the exact-backend-free parts here (steady metrics, eigenvalues) are smooth: 1e-6 leaves 1e3 to spare
            assert np.max(np.abs(J[k] - fd[k])) <= 1e-6 * max(np.max(np.abs(fd[k])), 1e-6), (case, k, u)
        assert len(J) == len(p.row_scales)
        # each row's scale is a constant: the same at every x as at the start
        assert [r["scale"] for r in p.constraint_rows(p.x_of(u))] == list(p.row_scales)


def test_a_bound_of_zero_is_not_a_scale_of_zero(m4):
    # K_us >= 0 (no oversteer) binds when the yaw-rate gain is pushed above the neutral car's: the row's scale was
    # max(|0|, 1e-12), so SLSQP stopped 2e-10 short ("Positive directional derivative") and kkt() saw a violation
    # of 232 scales; now the scale is |K_us| at the start
    res = optimize(m4, free=["Kf"], objective=MetricTerm("yaw_rate_gain", target=10.0), runs=[Run(80, STEER)],
                   bounds={"Kf": (20000, 200000)}, constraints=[MetricBound("understeer_gradient", lower=0.0)])
    start = metrics.steady_state_metrics(m4, m4.nominal, 80)["understeer_gradient"].value
    assert res.success
    assert abs(res.constraints.slack.iloc[0]) < 1e-9 * start
    kkt = res.kkt()
    assert kkt["active"] == ["understeer_gradient lower at 80 km/h"] and kkt["relative"] < 1e-6
    assert kkt["feasible"]
    assert res._problem.row_scales == (start,)


@pytest.mark.parametrize("name", ["bicycle_4ws", "bicycle_nonlinear"])
def test_stability_gradient_equals_differences_of_the_eigenvalue(name):
    model = fwsens.load_model(name)
    b = model.params_vector(None)
    lam, g = stability_gradient(model, b, 90)
    assert lam == stability(model, b, 90)
    fd = np.zeros(model.n_b)
    for j in range(model.n_b):
        h = 1e-5 * abs(b[j])
        up, dn = b.copy(), b.copy()
        up[j] += h
        dn[j] -= h
        fd[j] = (stability(model, up, 90) - stability(model, dn, 90)) / (2 * h)
    scaled = np.abs(g - fd) * np.abs(b)
    assert np.max(scaled) < 1e-7 * np.max(np.abs(fd * b))


def test_generated_dA_db_equals_central_differences_of_A(m4):
    b = m4.params_vector(None)
    dA, how = dA_db(m4, b, 80)
    assert how == "generated f_bz"
    for j in range(m4.n_b):
        h = 1e-6 * max(abs(b[j]), 1e-3)
        up, dn = b.copy(), b.copy()
        up[j] += h
        dn[j] -= h
        fd = (m4.A(up, speed_kmh=80) - m4.A(dn, speed_kmh=80)) / (2 * h)
        assert np.allclose(dA[j], fd, rtol=1e-7, atol=1e-9 * np.abs(m4.A(b, speed_kmh=80)).max() / abs(b[j]))
    assert np.all(dA[m4.parameter_names.index("k_r")] == 0)  # rear steer enters through B only


# ---- the optimum -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [40.0, 80.0, 120.0])
@pytest.mark.parametrize("method", ["SLSQP", "L-BFGS-B"])
def test_zero_steady_sideslip_has_the_closed_form_k_r(m4, speed, method):
    res = optimize(m4, free=["k_r"], objective=MetricTerm("sideslip_gain", target=0.0),
                   runs=[Run(speed, STEER)], method=method, tol=1e-14)
    k = closed_form_k_r(m4.nominal, speed / 3.6)
    assert -1 < k < 1
    # J = (d beta_ss/d k_r)^2 (k_r - k)^2: scipy stops when J changes by less than tol times J(start)
    slope = metrics.steady_state_metrics(m4, m4.nominal, speed)["sideslip_gain"].derivative("k_r")
    assert abs(res.x["k_r"] - k) < 10 * math.sqrt(1e-14 * res.objective_start) / abs(slope) + 1e-12
    assert metrics.steady_state_metrics(m4, res.params, speed)["sideslip_gain"].value == pytest.approx(0, abs=1e-6)


def test_final_side_slip_of_a_long_step_finds_the_same_k_r(m4):
    # beta(T) -> beta_ss at exp(-5 T) for this car at 80 km/h: at T = 6 s the two optima are the same
    res = optimize(m4, free=["k_r"], objective=FinalState(), runs=[Run(80, STEER, t_end=6.0, n_out=61)], tol=1e-14)
    assert res.x["k_r"] == pytest.approx(closed_form_k_r(m4.nominal, 80 / 3.6), abs=1e-6)


def active_set_residual(p: _Problem, x: np.ndarray, J: float) -> float:
    """KKT residual from central differences (objective and constraints), independent of DDM and scipy."""
    g = fd_free(p, x) * p.scale
    cols = []
    u, lo, hi = p.u_of(x), p.u_of(p.lower), p.u_of(p.upper)
    for j in range(len(x)):
        if min(u[j] - lo[j], hi[j] - u[j]) < 1e-7:
            cols.append(np.eye(len(x))[j] * (1.0 if u[j] - lo[j] < 1e-7 else -1.0))
    for k, row in enumerate(p.constraint_rows(x)):
        if row["slack"] / row["scale"] < 1e-7:
            d = np.zeros(len(x))
            for j in range(len(x)):
                h = 6e-6 * p.scale[j]
                up, dn = x.copy(), x.copy()
                up[j] += h
                dn[j] -= h
                d[j] = (p.constraint_rows(up)[k]["slack"] - p.constraint_rows(dn)[k]["slack"]) / (2 * h) * p.scale[j]
            cols.append(d)
    if not cols:
        return float(np.linalg.norm(g)) / abs(J)
    return float(scipy.optimize.nnls(np.array(cols).T, g)[1]) / abs(J)


@pytest.fixture(scope="module")
def example():
    from fwsens.app.cli.optimize import execute, load_optimize_config

    cfg = load_optimize_config(EXAMPLE)
    return cfg, execute(cfg)


def test_the_4ws_example_converges_to_a_kkt_point(example):
    cfg, res = example
    p = res._problem
    x = np.array([res.x[n] for n in res.free])
    assert res.objective < res.objective_start
    assert (res.constraints.slack / res.constraints.value.abs().clip(lower=1) > -1e-9).all()  # feasible
    # SLSQP stops when J changes by less than tol = 1e-10 of J(start): the remaining first-order decrease
    # across the bounds is then of order sqrt(tol) of J
    assert active_set_residual(p, x, res.objective) < 1e-4
    assert res.kkt()["relative"] < 1e-4
    assert res.check_gradient()["relative"].max() < EXACT_RTOL
    assert len(res.kkt()["active"]) >= 1  # the yaw-rate gain band binds: a constrained optimum
    assert res.kkt()["feasible"] and res.kkt()["max_violation"] == 0 and res.kkt()["violated"] == []


INFEASIBLE = {"free": ["k_r0", "k_r1"], "objective": StateRMS(), "bounds": {"k_r0": (-0.5, 0.5), "k_r1": (-0.05, 0.05)},
              "runs": [Run(v, StepSteer(12, 16)) for v in (40, 80, 120)],
              "constraints": [MetricBound("yaw_rate_gain", lower=50.0)]}


def test_kkt_reports_an_infeasible_point_as_infeasible(m4s):
    # a gain of 50 1/s is out of reach: the rows were violated (slack -42) and counted as active, so the nnls
    # absorbed the gradient and kkt() reported a remaining decrease of 0, "optimal"
    res = optimize(m4s, **INFEASIBLE)
    kkt = res.kkt()
    slack = dict(zip(res.constraints.speed_kmh, res.constraints.slack))
    assert all(s < -20 for s in slack.values())
    assert not kkt["feasible"]
    assert kkt["worst"] == "yaw_rate_gain lower at 40 km/h"
    assert kkt["max_violation"] == pytest.approx(-slack[40] / 50.0, rel=1e-12)  # its scale: the bound
    assert kkt["violated"] == [f"yaw_rate_gain lower at {v} km/h" for v in (40, 80, 120)]
    assert kkt["violations"] == pytest.approx([slack[v] for v in (40, 80, 120)], rel=1e-12)
    assert not any("yaw_rate_gain" in a for a in kkt["active"])  # violated rows are not active
    # over the bounds alone the point is not stationary either: the rms falls away from the lower bounds
    assert kkt["relative"] > 0.1


def test_work_budget_gradient_vs_gradient_free(m4s):
    kw = {"free": ["k_r0", "k_r1"], "objective": StateRMS(), "bounds": {"k_r0": (-0.5, 0.5), "k_r1": (-0.05, 0.05)},
          "runs": [Run(v, STEER, t_end=2.0, n_out=201) for v in (40, 80, 120)], "start": {"k_r0": 0, "k_r1": 0}}
    ddm = optimize(m4s, method="SLSQP", **kw)
    nm = optimize(m4s, method="Nelder-Mead", tol=1e-10, **kw)
    assert nm.objective <= ddm.objective * (1 + 1e-6)  # Nelder-Mead got as far ...
    assert ddm.solves * 5 < nm.solves  # ... with more than five times the solves
    first = nm.history[nm.history.objective <= ddm.objective * (1 + 1e-6)].iloc[0]
    assert ddm.solves < first.solves  # and it needed more even to first reach the gradient optimum


def test_result_records_history_solves_and_sensitivities(m4s):
    runs = [Run(80, STEER, t_end=2.0, n_out=101)]
    res = optimize(m4s, free=["k_r0"], objective=StateRMS(), runs=runs, bounds={"k_r0": (-0.5, 0.5)})
    assert list(res.history.columns[:3]) == ["iteration", "k_r0", "objective"]
    assert res.history.objective.iloc[0] == res.objective_start
    assert res.history.solves.iloc[-1] <= res.solves
    assert len(res.baseline) == len(res.optimum) == 1
    b = np.array([res.params[n] for n in m4s.parameter_names])
    assert np.allclose(res.sensitivities.normalized, 0.01 * b * res.sensitivities.dJ_db)
    assert "k_r0" in repr(res) and "\n" not in repr(res)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"free": ["x"]}, "free[0] = 'x' is unknown"),
    ({"free": []}, "free = []"),
    ({"free": ["k_r", "k_r"]}, "free = ['k_r', 'k_r']: repeated"),
    ({"free": ["Kf"]}, "bounds['Kf'] is missing; accepted [lower, upper] within (0, inf) N/rad"),
    ({"bounds": {"k_r": (0.5, 2.0)}}, "bounds['k_r'][1] = 2.0 is out of range; accepted [-1, 1]"),
    ({"bounds": {"k_r": (0.5, 0.2)}}, "bounds['k_r'] = [0.5, 0.2] is empty"),
    ({"start": {"k_r": 0.9}, "bounds": {"k_r": (0, 0.5)}}, "start['k_r'] = 0.9"),
    ({"method": "BFGS"}, "method = 'BFGS' is unknown"),
    ({"gradient": "magic"}, "gradient = 'magic' is unknown"),
    ({"runs": []}, "runs = []"),
    ({"runs": [Run(0, STEER)]}, "runs[0].speed_kmh = 0 is out of range"),
    ({"runs": [Run(80, STEER, weight=-1)]}, "runs[0].weight = -1 is out of range"),
    ({"objective": MetricTerm("grip")}, "objective[0].name = 'grip' is unknown"),
    ({"objective": StateRMS("psi")}, "objective[0].state = 'psi' is unknown"),
    ({"constraints": [MetricBound("yaw_rate_gain")]}, "has no bound"),
    ({"constraints": [Stability(margin=-1)]}, "constraints[0].margin = -1 is out of range"),
    ({"constraints": [Stability()], "method": "L-BFGS-B"}, "method = 'L-BFGS-B' handles bounds only"),
    ({"fixed_wheelbase": True}, "fixed_wheelbase = True with free = ['k_r']"),
])
def test_bad_input_is_one_line_naming_the_field(m4, kwargs, field):
    args = {"free": ["k_r"], "objective": StateRMS(), "runs": [Run(80, STEER)]} | kwargs
    with pytest.raises(ValueError) as info:
        optimize(m4, **args)
    assert field in str(info.value) and "\n" not in str(info.value)
    assert "accepted" in str(info.value)


# ---- configuration and command line ------------------------------------------------------------------------
def write_config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "opt.toml"
    path.write_text(text)
    return path


def example_with(old: str, new: str) -> str:
    text = EXAMPLE.read_text()
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize(("old", "new", "field"), [
    ('free = ["k_r0", "k_r1"]', 'free = ["k_r9"]', "[optimize] free[0] = 'k_r9' is unknown; accepted 'm'"),
    ('k_r0 = [-0.5, 0.5]', 'k_r0 = [-0.5, 2.5]', "[optimize] bounds k_r0[1] = 2.5 is out of range; accepted [-1, 1]"),
    ('k_r0 = [-0.5, 0.5]', 'k_r0 = [0.5, -0.5]', "[optimize] bounds k_r0 = [0.5, -0.5] is empty"),
    ('k_r0 = [-0.5, 0.5]', 'k_r0 = "wide"', "[optimize] bounds k_r0 = 'wide': wrong type; accepted [lower, upper]"),
    ('start = { k_r0 = 0.0', 'start = { k_r0 = 0.9', "[optimize] start k_r0 = 0.9 is out of range; accepted its"),
    ('objective = "sideslip-rms"', 'objective = "comfort"', "[optimize] objective = 'comfort' is unknown"),
    ('objective = "sideslip-rms"', 'objective = [{ kind = "metric", name = "grip" }]',
     "[optimize] objective[0] name = 'grip' is unknown"),
    ('method = "SLSQP"', 'method = "L-BFGS-B"', "[optimize] method = 'L-BFGS-B' handles bounds only"),
    ('method = "SLSQP"', 'method = "BFGS"', "[optimize] method = 'BFGS' is unknown; accepted 'SLSQP'"),
    ('tol = 1e-10', 'tol = 0', "[optimize] tol = 0 is out of range; accepted (0, 1)"),
    ('speeds_kmh = [40, 80, 120]', 'speeds_kmh = [40, 80, 120]\nweights = [1, 2]', "[run] weights = [1, 2]"),
    ('speeds_kmh = [40, 80, 120]', 'speeds_kmh = [40, 0]', "[run] speeds_kmh[1] = 0 is out of range"),
    ('yaw_rate_gain = { lower = 3.0 }', 'yaw_rate_gain = { lower = 3.0, upper = 2.0 }',
     "[constraints] yaw_rate_gain upper = 2.0; accepted a value above lower = 3"),
    ('yaw_rate_gain = { lower = 3.0 }', 'grip = { lower = 3.0 }', "[constraints] unknown key 'grip'"),
    ('stability_margin = 0.5', 'stability_margin = -0.5', "[constraints] stability_margin = -0.5 is out of range"),
    ('[vehicle]', '[vehicle]\nk_r0 = 5', "[vehicle] k_r0 = 5 is out of range; accepted [-1, 1]"),
    ('[output]', '[output]\ncolour = "red"', "[output] unknown key 'colour'"),
])
def test_bad_config_is_one_line_naming_the_field(tmp_path, old, new, field):
    from fwsens.app.cli.optimize import load_optimize_config
    from fwsens.app.io.config import ConfigError

    path = write_config(tmp_path, example_with(old, new))
    with pytest.raises(ConfigError) as info:
        load_optimize_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and field in message and "\n" not in message


def test_config_forms_give_the_same_problem(tmp_path):
    from fwsens.app.cli.optimize import load_optimize_config

    text = """model = "bicycle_4ws_speed"
[vehicle]
preset = "study"
[optimize]
free = ["k_r0", "k_r1"]
start = { k_r0 = 0.0, k_r1 = 0.0 }
bounds = { k_r0 = [-0.5, 0.5], k_r1 = [-0.05, 0.05] }
[[optimize.objective]]
kind = "rms"
state = "beta"
""" + "".join(f"""[[run]]
speed_kmh = {v}
maneuver = {{ kind = "step", steering_wheel_deg = 12, ratio = 16 }}
""" for v in (40, 80, 120)) + """[constraints]
yaw_rate_gain = { lower = 3.0 }
stability_margin = 0.5
"""
    a, b = load_optimize_config(EXAMPLE), load_optimize_config(write_config(tmp_path, text))
    assert len(b.runs) == 3
    assert a.runs == b.runs and a.objective == b.objective and a.constraints == b.constraints
    assert a.bounds == b.bounds and a.start == b.start and a.free == b.free


OUTPUT_FILES = ["history.csv", "optimum.csv", "sensitivities.csv", "constraints.csv", "responses.csv",
                "figures/convergence.png", "figures/responses.png", "optimize.toml", "summary.md"]


def test_cli_writes_every_file(tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "out"
    assert cli.main(["optimize", str(EXAMPLE), "--out", str(out)]) == 0
    for name in OUTPUT_FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    opt = pd.read_csv(out / "optimum.csv", comment="#")
    assert list(opt.variable) == ["k_r0", "k_r1"]
    assert (opt.lower <= opt.optimum).all() and (opt.optimum <= opt.upper).all()
    hist = pd.read_csv(out / "history.csv", comment="#")
    assert hist.objective.iloc[-1] < hist.objective.iloc[0]
    resp = pd.read_csv(out / "responses.csv", comment="#")
    assert set(resp.vehicle) == {"baseline", "optimum"} and set(resp.speed_kmh) == {40, 80, 120}
    sens = pd.read_csv(out / "sensitivities.csv", comment="#")
    assert len(sens) == 8 and np.isfinite(sens.normalized).all()
    assert "## Optimum" in (out / "summary.md").read_text()
    assert "fwsens optimize: k_r0 = " in capsys.readouterr().out


def test_cli_refuses_bad_input_with_exit_2(tmp_path, capsys):
    bad = write_config(tmp_path, example_with('method = "SLSQP"', 'method = "BFGS"'))
    out = tmp_path / "out"
    assert cli.main(["optimize", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fwsens: error: ") and "method = 'BFGS' is unknown" in err and "\n" not in err
    assert not out.exists()


def test_cli_refuses_an_existing_output_without_force(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("not fwsens's")
    assert cli.main(["optimize", str(EXAMPLE), "--out", str(out), "--quiet"]) == 2
    assert (out / "mine.txt").read_text() == "not fwsens's"



def test_cli_warns_of_a_violated_constraint(tmp_path, capsys):
    # the only warning was scipy's success=False; a violated constraint is reported as such, on stderr and in the
    # provenance of every file, and summary.md does not call the point first-order optimal
    bad = write_config(tmp_path, example_with("yaw_rate_gain = { lower = 3.0 }", "yaw_rate_gain = { lower = 50.0 }"))
    out = tmp_path / "out"
    assert cli.main(["optimize", str(bad), "--out", str(out), "--quiet"]) == 3  # not an optimum: scripts see it
    err = capsys.readouterr().err
    assert "fwsens optimize: not an optimum (exit status 3); the files hold the last point" in err
    line = next(w for w in err.splitlines() if "constraint violated" in w)
    assert line.startswith("fwsens: warning: constraint violated")
    assert "worst yaw_rate_gain lower at 40 km/h" in line and "slack -42.09" in line
    summary = (out / "summary.md").read_text()
    assert "WARNING: constraint violated" in summary
    assert "Infeasible: not an optimum" in summary and "First-order optimality" not in summary
    assert "WARNING: constraint violated" in (out / "constraints.csv").read_text()


def test_cli_does_not_warn_of_a_feasible_optimum(tmp_path, example):
    from fwsens.app.cli.optimize import provenance, summary_markdown

    cfg, res = example
    prov = provenance(cfg, res)
    assert not any("constraint violated" in w for w in prov.warnings)
    assert "First-order optimality (computed here): remaining decrease" in summary_markdown(cfg, res, prov, [])
