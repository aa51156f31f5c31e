"""Analysis helpers on signals whose answers are known in closed form."""

import numpy as np
import pytest

from fwsens import analysis


def test_zero_points_interpolated():
    t = np.linspace(0, 2 * np.pi, 2001)
    z = analysis.zero_points(t, np.sin(t + 0.3))
    assert z == pytest.approx([np.pi - 0.3, 2 * np.pi - 0.3], abs=1e-6)


def test_zero_points_ignore_noise_below_floor():
    t = np.linspace(0, 1, 101)
    x = np.r_[np.linspace(0, 1, 51), 1e-14 * np.cos(np.arange(50) * 3.0)]
    assert analysis.zero_points(t, x, floor=1e-12) == []
    assert len(analysis.zero_points(t, x)) > 0


def test_settling_overshoot_peak_of_second_order_response():
    t = np.linspace(0, 10, 100001)
    zeta, wn = 0.3, 3.0
    wd = wn * np.sqrt(1 - zeta**2)
    x = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))
    tp, over = analysis.overshoot(t, x, 1.0)
    assert tp == pytest.approx(np.pi / wd, abs=1e-3)
    assert over == pytest.approx(np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2)), rel=1e-6)
    ts = analysis.settling_time(t, x, 1.0)
    band = np.abs(x - 1) > 0.02
    assert ts == pytest.approx(t[np.flatnonzero(band)[-1]], abs=2e-4)
    assert analysis.settling_time(t[:100], x[:100], 1.0) is None  # still rising at the end
    assert analysis.peak(t, -x) == (pytest.approx(tp, abs=1e-3), pytest.approx(-(1 + over), rel=1e-6))


def test_rank_by_magnitude_signed_values():
    t = np.linspace(0, 1, 11)
    h = np.stack([0.1 * t, -0.5 * t, 0.2 * np.ones_like(t)], axis=1)
    r = analysis.rank(t, h, ["a", "b", "c"], "final")
    assert [(x.rank, x.parameter) for x in r] == [(1, "b"), (2, "c"), (3, "a")]
    assert r[0].value == pytest.approx(-0.5)
    r = analysis.rank(t, h, ["a", "b", "c"], "rms")
    assert r[0].parameter == "b" and r[0].value == pytest.approx(-0.5 / np.sqrt(3), rel=1e-2)
    with pytest.raises(ValueError, match="criterion = 'max': accepted final, peak, rms"):
        analysis.rank(t, h, ["a", "b", "c"], "max")


def test_crossing_speed():
    v = np.array([10.0, 20.0, 30.0])
    assert analysis.crossing_speed(v, np.array([1.0, 2.0, 3.0]), np.array([2.5, 2.5, 2.5])) == [pytest.approx(25.0)]
