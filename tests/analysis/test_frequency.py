"""Frequency-domain sensitivities against finite differences, the steady state, and the FFT of the impulse response."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import fwsens
from fwsens.analysis import metrics
from fwsens.analysis.frequency import frequency_response, yaw_resonance
from fwsens.model.inputs import Tabulated

W = np.array([0.0, 0.7, 3.0, 8.0, 25.0])


@pytest.mark.parametrize("speed", [30, 80, 130])
def test_dc_gain_is_the_steady_state(model, nominal, speed):
    fr = frequency_response(model, nominal, speed, [0.0])
    m = metrics.steady_state_metrics(model, nominal, speed)
    assert fr.G[0, 1].real == pytest.approx(m["yaw_rate_gain"].value, rel=1e-12)
    assert fr.G[0, 0].real == pytest.approx(m["sideslip_gain"].value, rel=1e-12)
    assert fr.G[0, 2].real == pytest.approx(speed / 3.6 * m["yaw_rate_gain"].value, rel=1e-12)
    grad = m["yaw_rate_gain"].gradient
    # d/dI is exactly 0 at steady state: both are rounding there
    np.testing.assert_allclose(fr.dG[0, 1].real, grad, rtol=1e-10, atol=1e-12 * np.abs(grad).max())


@pytest.mark.parametrize("speed", [30, 80, 130])
def test_dG_vs_central_differences(model, nominal, speed):
    fr = frequency_response(model, nominal, speed, W)
    for j in range(6):
        h = 1e-6 * nominal[j]
        bp, bm = nominal.copy(), nominal.copy()
        bp[j] += h
        bm[j] -= h
        fd = (frequency_response(model, bp, speed, W).G - frequency_response(model, bm, speed, W).G) / (2 * h)
        scale = np.abs(fr.dG[:, :, j]).max(axis=0) + 1e-300
        # truncation (1e-6)^2 and rounding 1e-16/1e-6 relative
        assert (np.abs(fd - fr.dG[:, :, j]) / scale).max() < 1e-7
        fdm = (np.abs(frequency_response(model, bp, speed, W).G) - np.abs(frequency_response(model, bm, speed, W).G))
        np.testing.assert_allclose(fdm / (2 * h), fr.d_magnitude[:, :, j], rtol=1e-6,
                                   atol=1e-7 * np.abs(fr.d_magnitude[:, :, j]).max())


def test_transfer_function_is_the_fft_of_the_impulse_response(model, nominal):
    """h(t) = C e^{At} B from the exact backend (initial state B, no input); G = its Fourier transform."""
    speed = 80
    V = speed / 3.6
    B = model.B(nominal, V_mps=V)[:, 0]
    dt, T = 1e-3, 16.384
    t = np.arange(0, T, dt)
    res = fwsens.simulate(model, nominal, speed_kmh=speed, steer=Tabulated([0.0], [0.0]), t=t, method="exact", z0=B)
    h = res.states  # (n_t, 2): beta and r impulse responses
    spectrum = dt * (np.fft.rfft(h, axis=0) - 0.5 * h[0])  # trapezoid rule at t = 0 (h decays to ~0 at T)
    omega = 2 * np.pi * np.fft.rfftfreq(len(t), dt)
    sel = omega <= 10.0
    G = frequency_response(model, nominal, speed, omega[sel]).G[:, :2]
    # Fourier trapezoid rule: relative error ~ (omega dt)^2 / 12 < 1e-5 up to 10 rad/s
    assert (np.abs(spectrum[sel] - G) / np.abs(G).max(axis=0)).max() < 2e-5


def test_resonance_and_bandwidth_derivatives(model, nominal):
    speed = 120
    yr = yaw_resonance(model, nominal, speed)
    assert np.isfinite(yr.peak_omega) and np.isfinite(yr.bandwidth) and yr.bandwidth > yr.peak_omega
    for j in range(6):
        h = 1e-4 * nominal[j]
        bp, bm = nominal.copy(), nominal.copy()
        bp[j] += h
        bm[j] -= h
        p, m = yaw_resonance(model, bp, speed), yaw_resonance(model, bm, speed)
        for attr, d in (("peak_omega", yr.d_peak_omega), ("peak_gain", yr.d_peak_gain),
                        ("bandwidth", yr.d_bandwidth)):
            fd = (getattr(p, attr) - getattr(m, attr)) / (2 * h)
            assert fd == pytest.approx(d[j], rel=2e-3, abs=1e-6 * abs(getattr(yr, attr)) / nominal[j]), (attr, j)


def test_no_resonance_at_low_speed(model, nominal):
    yr = yaw_resonance(model, nominal, 20)
    assert np.isnan(yr.peak_omega) and np.all(np.isnan(yr.d_peak_omega))


@pytest.mark.parametrize("kwargs, match", [
    ({"speed_kmh": -1}, "speed_kmh = -1 is out of range"),
    ({"omega": [-1.0]}, "omega: accepted a non-empty array"),
    ({"omega": []}, "omega: accepted a non-empty array"),
])
def test_bad_input(model, kwargs, match):
    args = {"speed_kmh": 80, "omega": [1.0]} | kwargs
    with pytest.raises(ValueError, match=match):
        frequency_response(model, None, args["speed_kmh"], args["omega"])


def test_nonlinear_model_is_linearised_at_straight_running():
    """(tests/analysis/test_linearisation.py checks the linearisation against independent computations)"""
    fr = frequency_response(fwsens.load_model("bicycle_nonlinear"), None, 80, [1.0])
    assert fr.operating_point == (0.0, 0.0) and np.all(np.isfinite(fr.dG))
    assert frequency_response(fwsens.load_model("bicycle_fws"), None, 80, [1.0]).operating_point is None


def test_freq_cli_writes_tables_and_bode(tmp_path):
    from fwsens.app.cli import main as cli

    out = tmp_path / "f"
    assert cli.main(["freq", "--out", str(out), "--speeds", "60", "120", "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".fwsens-output", "bode_120kmh.png", "bode_60kmh.png",
                                                     "frequency.csv", "resonance.csv"]
    lines = [x for x in (out / "frequency.csv").read_text().splitlines() if not x.startswith("#")]
    assert lines[0] == "speed_kmh,omega,output,magnitude,phase,parameter,d_magnitude,d_phase"
    assert len(lines) == 1 + 2 * 201 * 3 * 6
    assert cli.main(["freq", "--out", str(tmp_path / "g"), "--speeds", "0", "--quiet"]) == 2
    assert not (tmp_path / "g").exists()


def test_a_model_with_more_states_than_beta_and_r_gives_them_too():
    """A yaw-roll or tyre-lag model: beta, r, a_y, then its other states (issue 26: freq gave no roll angle),
    each the row of (jwI - A)^-1 B of its linearisation."""
    from fwsens.analysis.linear import from_model

    model = fwsens.load_model("bicycle_transient")
    w = np.array([0.0, 2.0, 20.0])
    fr = frequency_response(model, None, 80, w)
    assert fr.outputs == ("beta", "r", "a_y", "alpha_f", "alpha_r")
    assert fr.units["alpha_f"] == "rad/rad"
    sys = from_model(model, None, 80, linearise=True)
    for k, wk in enumerate(w):
        X = np.linalg.solve(1j * wk * np.eye(model.n_z) - sys.A, sys.B)[:, 0]
        for name in ("alpha_f", "alpha_r", "beta"):
            assert fr.G[k, fr.output(name)] == pytest.approx(X[model.state_names.index(name)], rel=1e-12)


def test_magnitude_and_phase_derivatives_are_nan_where_the_response_is_zero():
    """A roll rate's response at w = 0 is 0, where |G| and the phase have no derivative (0/0 warned before)."""
    from fwsens.analysis.frequency import FrequencyResponse

    G = np.array([[0.0 + 0j, 1.0 + 1j]])
    dG = np.array([[[1.0 + 0j], [0.5 + 0.5j]]])
    fr = FrequencyResponse(np.array([0.0]), ("p", "r"), ("k",), G, dG)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dm, dp = fr.d_magnitude, fr.d_phase
    assert np.isnan(dm[0, 0, 0]) and np.isnan(dp[0, 0, 0])
    assert dm[0, 1, 0] == pytest.approx(np.real(np.conj(G[0, 1]) * dG[0, 1, 0]) / abs(G[0, 1]))
    assert dp[0, 1, 0] == pytest.approx(np.imag(dG[0, 1, 0] / G[0, 1]))
