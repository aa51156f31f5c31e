"""The models added through the pipeline: DDM against complex step and finite differences, and their limits."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

import fwsens
from fwsens.model.inputs import StepSteer

NEW = ["bicycle_4ws", "bicycle_4ws_speed", "bicycle_rws", "bicycle_nonlinear"]
RTOL, ATOL = 1e-8, 1e-10
T = np.linspace(0, 2, 41)


def normalized_error(y, y_true, rtol=RTOL, atol=ATOL):
    return np.abs(y - y_true) / (atol + rtol * np.abs(y_true))


@pytest.fixture(scope="module")
def state_rhs():
    """f(z, b, u, V) of every model, lambdified from its sympy spec (complex-capable)."""
    out = {}
    for name in NEW:
        spec = importlib.import_module(f"codegen.models.{name}").build()
        args = [q.symbol for q in spec.states + spec.design_variables + spec.inputs + spec.fixed]
        out[name] = sp.lambdify(args, list(spec.rhs), "numpy")
    return out


def complex_step(f, b, j, V, delta, h=1e-20, n_z=2):
    """d z(t) / d b_j by complex step: the state ODE (n_z states) in complex arithmetic, as a doubled real system."""
    bc = b.astype(complex)
    bc[j] += 1j * h * abs(b[j])

    def rhs(t, w):
        z = w[:n_z] + 1j * w[n_z:]
        dz = np.array(f(*z, *bc, delta, V), dtype=complex)
        return np.concatenate([dz.real, dz.imag])

    sol = solve_ivp(rhs, (T[0], T[-1]), np.zeros(2 * n_z), method="DOP853", t_eval=T, rtol=1e-13, atol=1e-30)
    assert sol.success
    return sol.y[n_z:].T / (h * abs(b[j]))


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("name", NEW)
def test_ddm_vs_complex_step_and_fd(name, seed, state_rhs):
    model = fwsens.load_model(name)
    rng = np.random.default_rng(seed)
    nominal = np.array([model.nominal[n] for n in model.parameter_names])
    b = nominal * rng.uniform(0.85, 1.15, nominal.shape)
    speed = float(rng.uniform(30, 110))
    steer = StepSteer(steering_wheel_deg=float(rng.uniform(20, 60)), ratio=15)
    ddm = fwsens.simulate(model, b, speed_kmh=speed, steer=steer, t=T, method="cvodes")
    # the differences at rtol 1e-13 (fd's 1e-3 x 1e-10): their noise is the states' error over the step, and a small
    # sensitivity (bicycle_nonlinear's E_f, seed 1) sees it relative to its own peak: at fd's default rtol 1e-11
    # that was 1.6e-5 of it
    fd = fwsens.simulate(model, b, speed_kmh=speed, steer=steer, t=T, method="fd", rtol=1e-10, atol=1e-12)
    for j in range(model.n_b):
        cs = complex_step(state_rhs[name], b, j, speed / 3.6, steer.front_wheel_rad)
        # the integrator against the (essentially exact) complex-step derivative: within its tolerance
        e = normalized_error(ddm.sensitivities[:, :, j], cs)
        assert e.max() < 5, (model.parameter_names[j], e.max())
        # central differences of tight integrations: truncation ~ (1e-4)^2, integration noise ~ 1e-13/1e-4
        scale = np.abs(cs).max(axis=0) + 1e-300
        assert (np.abs(fd.sensitivities[:, :, j] - cs) / scale).max() < 1e-5, model.parameter_names[j]


def test_4ws_with_zero_rear_steer_is_fws():
    fws, ws4 = fwsens.load_model("bicycle_fws"), fwsens.load_model("bicycle_4ws")
    for speed in (20, 60, 120):
        a = fwsens.simulate(fws, speed_kmh=speed, steer=StepSteer(), method="exact")
        b = fwsens.simulate(ws4, {"k_r": 0.0}, speed_kmh=speed, steer=StepSteer(), method="exact")
        np.testing.assert_allclose(b.states, a.states, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(b.sensitivities[:, :, :6], a.sensitivities, rtol=1e-12,
                                   atol=1e-13 * np.abs(a.sensitivities).max())
        # and the same coupled RHS at random points (not only along one trajectory)
        y = np.random.default_rng(speed).normal(size=fws.n_y)
        y4 = np.concatenate([y[:2], np.insert(y[2:].reshape(2, 6), 6, 0.0, axis=1).ravel()])
        got = ws4.rhs(0.0, y4, {"k_r": 0.0}, V_mps=speed / 3.6, delta=0.05).reshape(-1)
        want = fws.rhs(0.0, y, None, V_mps=speed / 3.6, delta=0.05)
        np.testing.assert_allclose(got[:2], want[:2], rtol=1e-14)
        np.testing.assert_allclose(got[2:].reshape(2, 7)[:, :6].ravel(), want[2:], rtol=1e-13, atol=1e-12)


def test_speed_dependent_4ws_with_constant_ratio_is_4ws():
    ws4, wsv = fwsens.load_model("bicycle_4ws"), fwsens.load_model("bicycle_4ws_speed")
    a = fwsens.simulate(ws4, {"k_r": 0.12}, speed_kmh=80, steer=StepSteer(), method="exact")
    b = fwsens.simulate(wsv, {"k_r0": 0.12, "k_r1": 0.0}, speed_kmh=80, steer=StepSteer(), method="exact")
    np.testing.assert_allclose(b.states, a.states, rtol=1e-13, atol=1e-13 * np.abs(a.states).max())
    # d/dk_r0 is d/dk_r; d/dk_r1 is V times it
    np.testing.assert_allclose(b.sensitivities[:, :, 6], a.sensitivities[:, :, 6], rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(b.sensitivities[:, :, 7], 80 / 3.6 * a.sensitivities[:, :, 6], rtol=1e-12,
                               atol=1e-16)


def test_nonlinear_approaches_linear_at_small_steer():
    lin, nl = fwsens.load_model("bicycle_fws"), fwsens.load_model("bicycle_nonlinear")
    errors = []
    for sw in (60.0, 15.0, 3.75):  # steering wheel degrees: 4, 1, 0.25 deg at the front wheels
        steer = StepSteer(steering_wheel_deg=sw, ratio=15)
        a = fwsens.simulate(lin, speed_kmh=80, steer=steer, method="exact")
        b = fwsens.simulate(nl, speed_kmh=80, steer=steer, method="cvodes", rtol=1e-10, atol=1e-14)
        err_z = (np.abs(b.states - a.states) / np.abs(a.states).max(axis=0)).max()
        err_s = (np.abs(b.sensitivities[:, :, :6] - a.sensitivities)
                 / np.abs(a.sensitivities).max(axis=(0, 1))).max()
        errors.append((err_z, err_s))
    errors = np.array(errors)
    # saturation and trigonometry enter at second order in the amplitude: 4x smaller steer, ~16x smaller error
    assert np.all(errors[1:, 0] < errors[:-1, 0] / 10), errors
    assert np.all(errors[1:, 1] < errors[:-1, 1] / 10), errors
    # measured: 1.05, 0.030, 0.0018 for beta (4 deg at 80 km/h saturates the tyres: about 1 g demanded, mu 0.9)
    assert errors[-1, 0] < 5e-3


def test_exact_is_refused_for_the_nonlinear_model():
    nl = fwsens.load_model("bicycle_nonlinear")
    assert not nl.linear
    with pytest.raises(ValueError, match="method 'exact': model bicycle_nonlinear is nonlinear; accepted only"):
        fwsens.simulate(nl, speed_kmh=80, steer=StepSteer(), method="exact")


def test_models_command_lists_every_model(capsys):
    from fwsens.app.cli import main as cli

    assert cli.main(["models"]) == 0
    out = capsys.readouterr().out
    for name in ["bicycle_fws", *NEW]:
        assert f"{name}:" in out
    assert "bicycle_nonlinear: Nonlinear" in out and "(nonlinear;" in out


@pytest.mark.parametrize("name", NEW)
def test_equations_tex_generated(name):
    from importlib import resources

    tex = resources.files("fwsens.generated").joinpath(name, "equations.tex").read_text()
    assert "\\dot{\\beta}" in tex and "\\frac{\\partial f}{\\partial" in tex
