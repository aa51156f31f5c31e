"""A nonlinear model's frequency response is that of its linearisation at straight running (issue 26, item 3):
the linearisation's total derivatives against central differences of the equilibrium and its matrices computed
afresh, and its transfer function against a small-amplitude sine run of the nonlinear model itself."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
from scipy.optimize import brentq

import fwsens
from fwsens.analysis import frequency, linear
from fwsens.model.inputs import SineSteer

pytest.importorskip("sympy")

#: one state whose straight-running equilibrium depends on every design variable, an input that enters
#: through the state (f_uz != 0) and a cubic (f_zz != 0): each term of the total derivatives matters
CUBIC = '''
import sympy as sp
from fwsens.codegen.spec import ModelSpec, Quantity


def build():
    x, d, V = sp.symbols("x delta_f V", real=True)
    c, k, a, g = sp.symbols("c k a g", positive=True)
    return ModelSpec(name="cubic_lag", title="Cubic lag", description="x' = c - k x - a x^3 + g (1 + x^2) delta",
                     states=(Quantity(x, "x", "1", "the state"),),
                     design_variables=(Quantity(c, "c", "1/s", "offset", 0.6, lower=0.0),
                                       Quantity(k, "k", "1/s", "rate", 1.5, lower=0.0),
                                       Quantity(a, "a", "1/s", "cubic rate", 0.8, lower=0.0),
                                       Quantity(g, "g", "1/s", "input gain", 2.0, lower=0.0)),
                     inputs=(Quantity(d, "delta_f", "rad", "steer"),),
                     fixed=(Quantity(V, "V", "m/s", "speed", 20.0, lower=0.0, upper=100.0),),
                     rhs=(c - k * x - a * x**3 + g * (1 + x**2) * d,))
'''


@pytest.fixture(scope="module")
def cubic(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cubic")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FWSENS_CACHE", str(folder / "cache"))
        (folder / "cubic_lag.py").write_text(textwrap.dedent(CUBIC))
        model = fwsens.load_model(folder / "cubic_lag.py")
        yield model


def _by_hand(b):
    """x* by a bracketing root search (not Newton), then A, B of the closed form."""
    c, k, a, g = b
    x = brentq(lambda x: c - k * x - a * x**3, -10, 10, xtol=1e-15, rtol=1e-15)
    return x, -k - 3 * a * x**2, g * (1 + x**2)


def test_the_linearisation_and_its_total_derivatives_against_the_closed_form(cubic):
    b = cubic.params_vector()
    sys = linear.from_model(cubic, b, 72.0, linearise=True)
    x, A, B = _by_hand(b)
    assert sys.operating_point is not None and abs(sys.operating_point[0] - x) < 1e-14
    assert abs(sys.A[0, 0] - A) < 1e-13 and abs(sys.B[0, 0] - B) < 1e-13
    for j in range(cubic.n_b):
        h = 1e-6 * b[j]
        up, dn = b.copy(), b.copy()
        up[j] += h
        dn[j] -= h
        (_, Au, Bu), (_, Ad, Bd) = _by_hand(up), _by_hand(dn)
        # central differences: truncation ~ h^2 |f'''|, rounding ~ eps / h: both below 1e-8 here
        assert abs(sys.dA[j, 0, 0] - (Au - Ad) / (2 * h)) < 1e-8 * max(1.0, abs(sys.dA[j, 0, 0])), j
        assert abs(sys.dB[j, 0, 0] - (Bu - Bd) / (2 * h)) < 1e-8 * max(1.0, abs(sys.dB[j, 0, 0])), j
    with pytest.raises(ValueError, match="nonlinear; the adjoint needs a linear model"):
        linear.from_model(cubic, b, 72.0, "the adjoint")


def test_the_frequency_response_of_the_linearisation_and_its_derivatives(cubic):
    b = cubic.params_vector()
    w = np.array([0.0, 0.5, 3.0])
    fr = frequency.frequency_response(cubic, b, 72.0, w)
    x, A, B = _by_hand(b)
    np.testing.assert_allclose(fr.G[:, 0], B / (1j * w - A), rtol=1e-13)
    assert fr.operating_point == pytest.approx((x,), abs=1e-14)
    for j in range(cubic.n_b):
        h = 1e-6 * b[j]
        up, dn = b.copy(), b.copy()
        up[j] += h
        dn[j] -= h
        Gu = frequency.frequency_response(cubic, up, 72.0, w).G[:, 0]
        Gd = frequency.frequency_response(cubic, dn, 72.0, w).G[:, 0]
        np.testing.assert_allclose(fr.dG[:, 0, j], (Gu - Gd) / (2 * h), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", ["bicycle_nonlinear", "bicycle_transient"])
def test_a_shipped_nonlinear_model_against_a_small_sine_run_of_itself(name):
    """The yaw-rate gain and phase of the linearisation match the steady sinusoidal response of the nonlinear
    model to a 0.01 deg steer (the nonlinearity's share at that amplitude is ~1e-8 relative)."""
    model = fwsens.load_model(name)
    f_hz, v = 1.0, 80.0
    fr = frequency.frequency_response(model, None, v, [2 * np.pi * f_hz])
    steer = SineSteer(0.01 * 15, ratio=15, frequency_hz=f_hz, cycles=12)
    t = np.linspace(8.0, 12.0, 401)  # the last four periods, transients gone (rectangles: exact for a period)
    res = fwsens.simulate(model, speed_kmh=v, steer=steer, t=np.r_[0.0, t], method="cvodes", rtol=1e-10, atol=1e-15,
                          max_steps=10**6)
    r = res.state("r")[1:]
    amp = np.deg2rad(0.01)
    # the fundamental by projection on sin and cos over whole periods
    s, c = np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t)
    dt = t[1] - t[0]
    a_s = 2 * np.sum((r * s)[:-1]) * dt / 4.0
    a_c = 2 * np.sum((r * c)[:-1]) * dt / 4.0
    measured = (a_s + 1j * a_c) / amp  # r = Im(G e^{jwt}) amp = (Re G sin + Im G cos) amp
    G = fr.G[0, fr.output("r")]
    assert abs(measured - G) < 1e-5 * abs(G), (measured, G)


def test_fwsens_freq_takes_a_nonlinear_model_and_says_it_is_linearised(tmp_path, capsys):
    from fwsens.app.cli import main as cli

    assert cli.main(["freq", "--model", "bicycle_nonlinear", "--speeds", "60", "--out", str(tmp_path / "f")]) == 0
    err = capsys.readouterr().err
    assert "bicycle_nonlinear is nonlinear: these are the transfer functions of its linearisation at straight " \
           "running" in err
    head = (tmp_path / "f" / "frequency.csv").read_text().splitlines()[:3]
    assert any("linearisation at straight running" in line for line in head)
