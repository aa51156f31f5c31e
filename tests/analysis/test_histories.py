"""Analysis helpers on signals whose answers are known in closed form."""

import numpy as np
import pytest

from fwsens.analysis import histories as analysis


def test_zero_points_interpolated():
    t = np.linspace(0, 2 * np.pi, 2001)
    z = analysis.zero_points(t, np.sin(t + 0.3))
    assert [tz for tz, _ in z] == pytest.approx([np.pi - 0.3, 2 * np.pi - 0.3], abs=1e-6)


def test_zero_points_found_by_root_finding_not_interpolation():
    t = np.linspace(0, 3, 31)  # coarse: linear interpolation would be off by ~1e-3

    def x(u):
        return np.sin(2 * u) * np.exp(-u)

    (tz, swing), = analysis.zero_points(t, x(t), dense=x)
    assert tz == pytest.approx(np.pi / 2, abs=1e-12)
    lin = analysis.zero_points(t, x(t))[0][0]
    assert abs(lin - np.pi / 2) > 1e-4
    assert swing == pytest.approx(np.abs(x(t[t > np.pi / 2])).max() / np.abs(x(t)).max())


def test_zero_points_ignore_noise_below_the_accuracy():
    t = np.linspace(0, 1, 101)
    x = np.r_[np.linspace(0, 1, 51), 1e-14 * np.cos(np.arange(50) * 3.0)]
    assert analysis.zero_points(t, x, accuracy=1e-12) == []
    assert len(analysis.zero_points(t, x)) > 0


def _damped(t):
    return np.exp(-2 * t) * np.sin(5 * t) + 0.3 * (1 - np.exp(-4 * t))


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_events_do_not_depend_on_units(scale):
    """The same signal in other units (x 1e6, x 1e-6) gives the same event times and relative sizes."""
    t = np.linspace(0, 3, 301)
    ref = analysis.events(t, _damped(t), "x", 0.3, accuracy=1e-12, dense=_damped)
    got = analysis.events(t, scale * _damped(t), "x", scale * 0.3, accuracy=scale * 1e-12,
                          dense=lambda u: scale * _damped(u))
    assert [e.kind for e in got] == [e.kind for e in ref]
    assert [e.t for e in got] == pytest.approx([e.t for e in ref], abs=1e-12)
    assert [e.relative for e in got] == pytest.approx([e.relative for e in ref], rel=1e-12, nan_ok=True)
    assert [e.value for e in got] == pytest.approx([scale * e.value for e in ref], rel=1e-12)


def test_overshoot_and_hump_as_the_events_tables_define_them():
    """The definitions the tables print (EVENT_DEFINITIONS): beyond the final value by at most 100 % of it is an
    overshoot, by more a hump, the wrong way a hump; an excursion within 1 % of the curve's largest magnitude is
    neither, whether or not the history swings back."""
    t = np.linspace(0, 3, 301)
    assert [e.kind for e in analysis.events(t, 1 - np.exp(-3 * t), "x", 1.0)] == ["settling"]
    for size, kind in ((0.5, "overshoot"), (4.0, "overshoot"), (12.0, "hump"), (40.0, "hump")):
        x = 1 - np.exp(-10 * t) + size * t * np.exp(-3 * t)  # returns from above without swinging back
        found = {e.kind: e for e in analysis.events(t, x, "x", 1.0)}
        other = {"overshoot": "hump", "hump": "overshoot"}[kind]
        assert kind in found and other not in found, size
        excess = x.max() - 1.0
        assert (excess <= analysis.HUMP_EXCESS) == (kind == "overshoot")
        want = x.max() - 1 if kind == "overshoot" else x.max()
        assert found[kind].relative == pytest.approx(want, rel=1e-12)
    over = 1 - np.exp(-2 * t) * (np.cos(6 * t) + np.sin(6 * t) / 3)  # damping ratio 0.32: oscillates, 35% beyond
    kinds = {e.kind: e for e in analysis.events(t, over, "x", 1.0)}
    assert "overshoot" in kinds and "hump" not in kinds
    assert kinds["overshoot"].relative == pytest.approx(over.max() - 1, rel=1e-12)
    # too small to see (0.5 % and 0.9 % of the curve): neither, although it swings back
    for trace in (0.005, 0.009):
        tiny = 1 - np.exp(-10 * t) + trace * np.sin(3 * t) * np.exp(-t)
        assert not {"hump", "overshoot"} & {e.kind for e in analysis.events(t, tiny, "x", 1.0)}, trace
    wrong_way = -5 * t * np.exp(-20 * t) + 1 - np.exp(-t)  # dips below zero first, by 9 % of the curve
    kinds = [e.kind for e in analysis.events(t, wrong_way, "x", 1.0)]
    assert "hump" in kinds and "zero" in kinds
    faint = -0.05 * t * np.exp(-20 * t) + 1 - np.exp(-t)  # the same dip at 0.1 % of the curve: no hump
    assert "hump" not in [e.kind for e in analysis.events(t, faint, "x", 1.0)]


def test_settling_about_zero_uses_the_peak():
    t = np.linspace(0, 3, 3001)
    x = np.exp(-2 * t) * np.sin(5 * t)
    (s,) = [e for e in analysis.events(t, x, "x", 0.0) if e.kind == "settling"]
    outside = np.abs(x) > 0.02 * np.abs(x).max()
    assert s.t == pytest.approx(t[np.flatnonzero(outside)[-1]], abs=2e-3)
    assert s.value == 0.0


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
    r = analysis.rank(t, h, ["a", "b", "c"], "end")
    assert [(x.rank, x.parameter) for x in r] == [(1, "b"), (2, "c"), (3, "a")]
    assert r[0].value == pytest.approx(-0.5)
    r = analysis.rank(t, h, ["a", "b", "c"], "rms")
    assert r[0].parameter == "b" and r[0].value == pytest.approx(-0.5 / np.sqrt(3), rel=1e-2)
    with pytest.raises(ValueError, match="criterion = 'max': accepted settled, end, peak, rms"):
        analysis.rank(t, h, ["a", "b", "c"], "max")
    with pytest.raises(ValueError, match="needs the steady state"):
        analysis.rank(t, h, ["a", "b", "c"], "settled")
    r = analysis.rank(t, h, ["a", "b", "c"], "settled", settled=[0.0, 0.1, -0.3])
    assert [x.parameter for x in r] == ["c", "b", "a"]


def test_crossing_speed():
    v = np.array([10.0, 20.0, 30.0])
    assert analysis.crossing_speed(v, np.array([1.0, 2.0, 3.0]), np.array([2.5, 2.5, 2.5])) == [pytest.approx(25.0)]
