"""The dynamics summary and the continuous solution, each against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.analysis import dynamics, metrics
from fwsens.analysis.dense import dense_solution
from fwsens.model.inputs import SineSteer, StepSteer

SPEEDS = (20.0, 60.0, 120.0)


@pytest.fixture(scope="module")
def table(model):
    return dynamics.summary(model, None, SPEEDS)


def _value(table, v, q):
    return float(table[(table.speed_kmh == v) & (table.quantity == q)].value.iloc[0])


@pytest.mark.parametrize("v", SPEEDS)
def test_modal_numbers_match_the_eigenvalues_of_A(model, table, v):
    lam = np.linalg.eigvals(model.A(None, speed_kmh=v))
    wn = np.sqrt(np.prod(lam).real)
    assert _value(table, v, "natural_frequency") == pytest.approx(wn, rel=1e-12)
    assert _value(table, v, "damping_ratio") == pytest.approx(-lam.real.sum() / (2 * wn), rel=1e-12)
    got = sorted((complex(_value(table, v, f"eigenvalue_{k}_real"), _value(table, v, f"eigenvalue_{k}_imag"))
                  for k in (1, 2)), key=lambda z: (z.real, z.imag))
    assert np.allclose(sorted(lam, key=lambda z: (z.real, z.imag)), got, rtol=1e-12)


@pytest.mark.parametrize("q", ["eigenvalue_1_real", "eigenvalue_1_imag", "natural_frequency", "damping_ratio",
                               "understeer_gradient_deg_per_g", "yaw_rate_gain"])
def test_derivatives_match_central_differences(model, nominal, table, q):
    v = 60.0
    row = table[(table.speed_kmh == v) & (table.quantity == q)].iloc[0]
    for j, name in enumerate(model.parameter_names):
        h = 1e-6 * nominal[j]
        up, dn = nominal.copy(), nominal.copy()
        up[j] += h
        dn[j] -= h
        fd = (_value(dynamics.summary(model, up, [v]), v, q) - _value(dynamics.summary(model, dn, [v]), v, q)) / (2 * h)
        # a central difference carries the rounding of its two evaluations: k eps |value| / h for k ulps of
        # rounding in a metric's evaluation (a 2x2 solve and a few operations: k = 50 with margin); the bound
        # for a derivative that is exactly zero (d/dI), whose difference is that rounding alone
        rounding = 50 * np.finfo(float).eps * abs(row.value) / h
        assert row[f"d_{name}"] == pytest.approx(fd, rel=1e-5, abs=rounding), name


def test_understeer_in_deg_per_g(table):
    k = _value(table, 60.0, "understeer_gradient")
    assert _value(table, 60.0, "understeer_gradient_deg_per_g") == pytest.approx(np.rad2deg(k) * 9.80665)


def test_sideslip_sign_change_speed_is_the_closed_form(model, nominal):
    p = dict(zip(model.parameter_names, nominal))
    L = p["lf"] + p["lr"]

    def closed(b):
        return np.sqrt(2 * b["Kr"] * L_of(b) * b["lr"] / (b["m"] * b["lf"]))

    def L_of(b):
        return b["lf"] + b["lr"]

    v0 = dynamics.sideslip_zero_speed(model, None)
    assert v0.value == pytest.approx(np.sqrt(2 * p["Kr"] * L * p["lr"] / (p["m"] * p["lf"])), rel=1e-12)
    for j, name in enumerate(model.parameter_names):  # gradient of the closed form, by central differences
        h = 1e-6 * nominal[j]
        up, dn = dict(p), dict(p)
        up[name] += h
        dn[name] -= h
        fd = (closed(up) - closed(dn)) / (2 * h)
        assert v0.gradient[j] == pytest.approx(fd, rel=1e-6, abs=1e-9), name
    beta = [metrics.steady_state(model, None, (v0.value + d) * 3.6, 1.0).z[0] for d in (-0.01, 0.01)]
    assert beta[0] > 0 > beta[1]


def test_no_sign_change_gives_nan(model):
    v0 = dynamics.sideslip_zero_speed(model, None, lo_kmh=60, hi_kmh=120)
    assert np.isnan(v0.value) and np.isnan(v0.gradient).all()


def test_dense_solution_is_the_exact_solution_between_samples(model):
    res = fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), method="exact")
    sol = dense_solution(res)
    assert sol.exact
    times = np.array([0.0, 0.0123, 0.5, 1.23456, 2.999])
    ref = fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), t=times, method="exact")
    for k, tk in enumerate(times):
        y, dy = sol(tk)
        assert np.allclose(y, ref.coupled[k], rtol=1e-12, atol=1e-15)
        assert np.allclose(dy, model.rhs(tk, ref.coupled[k], None, speed_kmh=80, delta=StepSteer()(tk)), rtol=1e-10,
                           atol=1e-14)
    assert np.allclose(sol.samples(res.t), res.coupled, rtol=1e-11, atol=1e-15)
    with pytest.raises(ValueError, match=r"accepted \[0, 3\] s"):
        sol(3.5)


def test_dense_solution_of_other_inputs_is_a_hermite_interpolant(model):
    steer = SineSteer(amplitude_deg=30, frequency_hz=0.7, ratio=15)
    res = fwsens.simulate(model, speed_kmh=80, steer=steer, t=3.0, n_out=601, method="exact")
    sol = dense_solution(res)
    assert not sol.exact
    fine = np.linspace(0.0011, 2.9, 37)
    ref = fwsens.simulate(model, speed_kmh=80, steer=steer, t=np.r_[0.0, fine], method="exact").coupled[1:]
    err = max(np.abs(sol(tk)[0] - ref[k]).max() for k, tk in enumerate(fine))
    assert err < 1e-6 * np.abs(res.coupled).max()  # fourth order in the 5 ms output step


def test_the_generated_closed_form_is_the_computed_root(model, nominal):
    """study.json's closed form (sympy at generation) evaluated here equals the root found at run time."""
    import sympy as sp

    from fwsens.model.core import load_study_data

    form = load_study_data()["sideslip_zero_speed"]
    p = dict(zip(model.parameter_names, nominal))
    value = float(sp.sympify(form["expr"]).subs({"K_r": p["Kr"], "l_r": p["lr"], "l_f": p["lf"], "m": p["m"]}))
    assert value == pytest.approx(dynamics.sideslip_zero_speed(model, None).value, rel=1e-12)
    assert form["latex"].startswith(r"\sqrt{")
