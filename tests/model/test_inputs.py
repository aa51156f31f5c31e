"""Manoeuvres: tables against the closed-form inputs, hard breakpoints, the exact backend's grid,
CVODES against exact end to end, dictionaries and CSV files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens.model.inputs import (
    MAX_SAMPLES,
    Maneuver,
    RampSteer,
    SineSteer,
    SineWithDwell,
    StepSteer,
    Tabulated,
    evaluate_table,
    from_dict,
)
from fwsens.solvers.exact import plan

RTOL, ATOL = 1e-8, 1e-10
T_OUT = np.linspace(0.0, 5.0, 501)
DEG = np.pi / 180


# ---- the ideal inputs, written out independently of the module (front wheel rad) --------------

def ideal_ramp(t, rate, ratio, t0, t_stop):
    return np.deg2rad(rate * np.clip(t - t0, 0.0, t_stop - t0) / ratio)


def ideal_sine(t, a, f, ratio, t0, end):
    """Right-continuous: zero from the end on (a fractional cycle jumps there)."""
    on = (t >= t0) & (t < end)
    return np.where(on, np.deg2rad(a * np.sin(2 * np.pi * f * (t - t0)) / ratio), 0.0)


def ideal_sine_with_dwell(t, a, ratio, f, dwell, t0):
    ts = t0 + 0.75 / f
    te = ts + dwell
    end = te + 0.25 / f
    sw = np.select([t < t0, t <= ts, t <= te, t <= end],
                   [0.0, a * np.sin(2 * np.pi * f * (t - t0)), -a, a * np.sin(2 * np.pi * f * (t - t0 - dwell))], 0.0)
    return np.deg2rad(sw / ratio)


def dense(m: Maneuver, t0: float, t1: float) -> np.ndarray:
    """A fine grid plus every table segment's midpoint (where the chord errs most)."""
    times, _ = m.table()
    return np.union1d(np.linspace(t0, t1, 200_001), 0.5 * (times[1:] + times[:-1]))


def delivered_error(y, y_true, rtol=RTOL, atol=ATOL):
    """Global error in units of the tolerance at the size each component has reached so far.

    CVODES bounds every step's local error by atol + rtol |y| at that step; the global error at t carries the
    local errors of all earlier steps, propagated. Near a zero of one component (the sensitivities of a sine with
    dwell cross zero many times) that component's |y(t)| -> 0 while the error it inherited does not, so the
    pointwise ratio |y - y_true| / (atol + rtol |y_true(t)|) measures the zero, not the integrator (it went from
    below 5 to 8.2 with nothing changed but the kernels' rounding). The running maximum of |y_true| over [0, t]
    is the scale the integrator was held to. `test_cvodes_error_is_proportional_to_tolerance` checks, beside it,
    that the error really is the tolerance's doing.
    """
    scale = np.maximum.accumulate(np.abs(y_true), axis=0)
    return np.abs(y - y_true) / (atol + rtol * scale)


# ---- table semantics ----------------------------------------------------------------------------

def test_step_steer_unchanged():
    d = np.deg2rad(60 / 15)
    times, values = StepSteer().table()
    assert times.tolist() == [0.0] and values.shape == (1, 1) and values[0, 0] == pytest.approx(d, rel=1e-15)
    assert StepSteer().front_wheel_rad == pytest.approx(d, rel=1e-15)
    assert StepSteer(60, 15, t0=1.0).table()[0].tolist() == [1.0, 1.0]
    assert "step steer 60 deg" in StepSteer().describe()


@pytest.mark.parametrize("t0", [0.0, 0.5])
def test_step_steer_with_rate_is_a_ramp_with_two_hard_breakpoints(t0):
    m = StepSteer(steering_wheel_deg=-60, ratio=15, t0=t0, rate_deg_s=400)
    t1 = t0 + 60 / 400
    assert m.hard_breakpoints() == pytest.approx([t0, t1], abs=1e-15)
    t = dense(m, 0.0, 2.0)
    assert np.abs(m(t) - ideal_ramp(t, -400, 15, t0, t1)).max() < 1e-15


@pytest.mark.parametrize("kwargs, t_stop", [
    (dict(rate_deg_s=15, ratio=15, max_steering_wheel_deg=45), 3.0),
    (dict(rate_deg_s=-20, ratio=16, t0=0.5, max_steering_wheel_deg=-30), 2.0),
    (dict(rate_deg_s=10, ratio=15, t0=1.0, t_end=4.0), 4.0),
], ids=["max", "negative-max", "t_end"])
def test_ramp_against_closed_form(kwargs, t_stop):
    m = RampSteer(**kwargs)
    t0 = kwargs.get("t0", 0.0)
    assert m.end_time == pytest.approx(t_stop, rel=1e-15)
    assert m.hard_breakpoints() == pytest.approx([t0, t_stop], rel=1e-15)
    t = dense(m, 0.0, 10.0)
    assert np.abs(m(t) - ideal_ramp(t, kwargs["rate_deg_s"], kwargs["ratio"], t0, t_stop)).max() < 1e-15
    assert m(t0 - 1e-9)[0] == 0.0                     # zero before t0
    assert m(100.0)[0] == pytest.approx(np.deg2rad(m.final_steering_wheel_deg / kwargs["ratio"]), rel=1e-15)


SINES = [
    dict(amplitude_deg=30, frequency_hz=0.7, ratio=15, sample_dt=1e-3),
    dict(amplitude_deg=-45, frequency_hz=0.5, ratio=16, t0=0.5, cycles=2, sample_dt=1e-3),
    dict(amplitude_deg=20, frequency_hz=2.0, ratio=15, t0=0.3, cycles=1.3, sample_dt=5e-4),   # ends with a jump
    dict(amplitude_deg=90, frequency_hz=0.25, ratio=18, t0=0.25, cycles=0.5, sample_dt=2e-3),
]


@pytest.mark.parametrize("kwargs", SINES, ids=lambda k: f"{k['frequency_hz']}Hz-{k.get('cycles', 1)}c")
def test_sine_against_closed_form(kwargs):
    m = SineSteer(**kwargs)
    a, f, ratio = kwargs["amplitude_deg"], kwargs["frequency_hz"], kwargs["ratio"]
    t0, cycles, dt = kwargs.get("t0", 0.0), kwargs.get("cycles", 1.0), kwargs.get("sample_dt", 1e-3)
    end = m.end_time
    assert end == pytest.approx(t0 + cycles / f, rel=1e-14)   # the table's end time, an ulp off at most
    times, values = m.table()

    def ideal(t):
        return ideal_sine(t, a, f, ratio, t0, end)

    # exact at the table times (the right-continuous value; a fractional cycle's end is checked below)
    assert np.abs(m(times) - ideal(times)).max() < 1e-15
    # the documented bound holds, and is nearly reached (it is the right bound, not a loose one)
    bound = np.deg2rad(abs(a) / ratio) * (2 * np.pi * f * dt) ** 2 / 8
    assert bound == pytest.approx(np.deg2rad(m.error_bound_deg() / ratio), rel=1e-12)
    err = np.abs(m(dense(m, 0.0, end + 1.0)) - ideal(dense(m, 0.0, end + 1.0))).max()
    assert 0.9 * bound < err <= bound * (1 + 1e-9) + 1e-16
    # samples on the lattice m * dt; the only other times are the hard breakpoints
    off = times[np.abs(times / dt - np.round(times / dt)) > 1e-9]
    assert np.all(np.isin(off, m.hard_breakpoints()))
    assert m.hard_breakpoints() == pytest.approx([t0, end], rel=1e-12)
    # zero before the start and after the end; the left limit at the end is the sine's value there
    assert np.all(m(np.linspace(-1.0, t0, 50)) == 0.0) and np.all(m(np.linspace(end, end + 5, 50)) == 0.0)
    left = evaluate_table(times, values, [end], side="left")[0, 0]
    assert left == pytest.approx(np.deg2rad(a * np.sin(2 * np.pi * cycles) / ratio), abs=1e-15)


@pytest.mark.parametrize("kwargs", [
    dict(amplitude_deg=90, ratio=16),
    dict(amplitude_deg=-120, ratio=15, frequency_hz=0.5, dwell_s=0.25, t0=0.3),
    dict(amplitude_deg=60, ratio=16, dwell_s=0.0, sample_dt=5e-4),
], ids=["fmvss-126", "offset", "no-dwell"])
def test_sine_with_dwell_against_closed_form(kwargs):
    m = SineWithDwell(**kwargs)
    a, ratio = kwargs["amplitude_deg"], kwargs["ratio"]
    f, dwell, t0 = kwargs.get("frequency_hz", 0.7), kwargs.get("dwell_s", 0.5), kwargs.get("t0", 0.0)
    dt = kwargs.get("sample_dt", 1e-3)
    ts, te, end = m.dwell_start, m.dwell_end, m.end_time     # the table's times, an ulp off at most
    assert [ts, te, end] == pytest.approx([t0 + 0.75 / f, t0 + 0.75 / f + dwell, t0 + 1 / f + dwell], rel=1e-14)
    times, values = m.table()

    def ideal(t):
        return ideal_sine_with_dwell(t, a, ratio, f, dwell, t0)

    hard = [t0, ts, te, end] if dwell else [t0, end]
    assert m.hard_breakpoints() == pytest.approx(hard, rel=1e-12)
    assert np.abs(m(times) - ideal(times)).max() < 1e-15
    bound = np.deg2rad(abs(a) / ratio) * (2 * np.pi * f * dt) ** 2 / 8
    t = dense(m, 0.0, end + 1.0)
    assert np.abs(m(t) - ideal(t)).max() <= bound * (1 + 1e-9) + 1e-16
    # the dwell holds the negative peak exactly; the input is continuous (no jump anywhere)
    if dwell:
        assert np.all(m(np.linspace(ts, te, 101)) == np.deg2rad(-a / ratio))
    assert np.abs(evaluate_table(times, values, times, side="left") - values).max() < 1e-15
    assert np.all(m(np.linspace(-1.0, t0, 50)) == 0.0) and np.all(m(np.linspace(end, end + 5, 50)) == 0.0)


# ---- hard breakpoints ---------------------------------------------------------------------------

@pytest.mark.parametrize("m, expected", [
    (StepSteer(), []),
    (StepSteer(t0=1.0), [1.0]),
    (StepSteer(60, 15, t0=0.5, rate_deg_s=400), [0.5, 0.65]),
    (RampSteer(15, 15, max_steering_wheel_deg=45), [3.0]),
    (RampSteer(15, 15, t0=1.0, t_end=5.0), [1.0]),                      # t_end = t1 is not inside
    (SineSteer(30, 0.5, 15), [2.0]),
    (SineSteer(30, 0.5, 15, t0=0.5, cycles=3), [0.5]),                  # ends after the span
    (SineWithDwell(90, 16, frequency_hz=0.5), [1.5, 2.0, 2.5]),
    (Tabulated([0.0, 1.0, 1.0, 2.0, 6.0], [0.0, 0.1, 0.0, 0.0, 0.1]), [1.0, 2.0]),
], ids=lambda x: x.describe()[:30] if isinstance(x, Maneuver) else "")
def test_breakpoints_are_the_hard_times_inside_the_span(m, expected):
    bp = m.breakpoints(0.0, 5.0)
    assert bp == pytest.approx(expected, rel=1e-12)
    times, _ = m.table()
    assert np.all(np.isin(m.hard_breakpoints(), times))             # every hard time is a table time
    if isinstance(m, (SineSteer, SineWithDwell)):
        assert len(times) > 1000 > len(bp)                            # the samples are not breakpoints


# ---- the exact backend's merged grid ------------------------------------------------------------

DEFAULT_SINES = [SineSteer(30, 0.7, 15), SineSteer(30, 0.5, 15), SineWithDwell(90, 16)]


def grouped_step_lengths(grid: np.ndarray) -> int:
    """Distinct step lengths, near-equal ones (rounding, 1e-9 relative) counted once."""
    hs = np.sort(np.diff(grid))
    return int(1 + np.count_nonzero(np.diff(hs) > 1e-9 * hs[1:]))


@pytest.mark.parametrize("m", DEFAULT_SINES, ids=lambda m: m.describe()[:30])
def test_exact_plan_has_few_propagators(m):
    # output step, lattice step, and the pieces around an off-lattice end time
    assert len(plan(T_OUT, *m.table()).hval) <= 6


# ---- end to end: CVODES against exact -----------------------------------------------------------

# Sampled sines at the default sample_dt = 2e-5, where the interpolation bound (2 pi f dt)^2 / 8 is 1e-9 of
# the amplitude (rtol / 10). A 1e-3 lattice gives 2.4e-6 at 0.7 Hz, 240 x rtol: CVODES, stepping across the
# samples, then follows neither the table (58 x tolerance) nor the sine, so rtol = 1e-8 needs a table within ~rtol.
E2E = [
    StepSteer(60, 15, t0=0.5, rate_deg_s=400),
    RampSteer(20, 15, t0=0.5, max_steering_wheel_deg=60),
    RampSteer(-20, 15, t0=1.0, t_end=3.0),
    SineSteer(30, 0.7, 15, sample_dt=2e-5),
    SineSteer(-20, 0.5, 15, t0=0.5, cycles=1.25, sample_dt=2e-5),
    SineWithDwell(90, 16, sample_dt=2e-5),
    SineWithDwell(-90, 16, t0=0.3, sample_dt=2e-5),
]


@pytest.mark.parametrize("m", E2E, ids=lambda m: m.describe()[:40])
def test_cvodes_agrees_with_exact(model, m):
    ref = fwsens.simulate(model, speed_kmh=80, steer=m, t=T_OUT, method="exact")
    res = fwsens.simulate(model, speed_kmh=80, steer=m, t=T_OUT, method="cvodes", rtol=RTOL, atol=ATOL)
    e = delivered_error(res.coupled, ref.coupled)                  # states and sensitivities
    k = np.unravel_index(np.argmax(e), e.shape)
    assert e.max() < 5, f"e = {e.max():.2f} in {model.coupled_names[k[1]]} at t = {res.t[k[0]]}"
    assert res.stats["segments"] == len(m.breakpoints(T_OUT[0], T_OUT[-1])) + 1


@pytest.mark.parametrize("m", E2E, ids=lambda m: m.describe()[:40])
def test_cvodes_error_is_proportional_to_tolerance(model, m):
    # Two decades tighter must buy at least one decade less error (Adams at these tolerances gives 33-590x):
    # an error floor from the input table, the kernels or the reference would stop it.
    ref = fwsens.simulate(model, speed_kmh=80, steer=m, t=T_OUT, method="exact")
    err = []
    for rtol in (RTOL, RTOL / 100):
        res = fwsens.simulate(model, speed_kmh=80, steer=m, t=T_OUT, method="cvodes", rtol=rtol, atol=rtol / 100)
        assert delivered_error(res.coupled, ref.coupled, rtol, rtol / 100).max() < 5
        err.append(np.abs(res.coupled - ref.coupled).max())
    assert err[1] < err[0] / 10, f"max error {err[0]:.2e} at rtol {RTOL:g}, {err[1]:.2e} at {RTOL / 100:g}"


@pytest.mark.parametrize("m", DEFAULT_SINES, ids=lambda m: m.describe()[:30])
def test_cvodes_restarts_only_at_hard_breakpoints(model, m):
    res = fwsens.simulate(model, speed_kmh=80, steer=m, t=T_OUT, method="cvodes")
    inside = m.hard_breakpoints()[(m.hard_breakpoints() > 0) & (m.hard_breakpoints() < 5)]
    assert res.stats["segments"] == len(inside) + 1 <= 4


# ---- descriptions and dictionaries --------------------------------------------------------------

ALL = [
    StepSteer(), StepSteer(-90, 16, t0=0.5, rate_deg_s=500),
    RampSteer(15, 15, max_steering_wheel_deg=45), RampSteer(-10, 18, t0=1, t_end=6),
    SineSteer(30, 0.7, 15), SineSteer(-20, 1.5, 16, t0=0.2, cycles=2.5, sample_dt=2e-4),
    SineWithDwell(90, 16), SineWithDwell(-200, 15, frequency_hz=0.5, dwell_s=0.3, t0=1, sample_dt=5e-4),
    Tabulated([0.0, 0.4, 1.2, 1.2, 2.0], [0.0, 0.05, 0.05, -0.02, 0.0]),
]


@pytest.mark.parametrize("m", ALL, ids=lambda m: m.describe()[:40])
def test_to_dict_round_trips(m):
    d = m.to_dict()
    assert d["kind"] in ("step", "ramp", "sine", "sine-with-dwell", "table")
    again = from_dict(json.loads(json.dumps(d)))      # plain data: survives a config file
    assert again == m and type(again) is type(m)
    assert np.array_equal(again.table()[0], m.table()[0]) and np.array_equal(again.table()[1], m.table()[1])


@pytest.mark.parametrize("m", ALL, ids=lambda m: m.describe()[:40])
def test_describe_is_one_line(m):
    text = m.describe()
    assert "\n" not in text and 20 < len(text) < 250
    if not isinstance(m, Tabulated):
        assert "at the steering wheel" in text and "deg" in text


def test_from_dict_accepts_config_style_values():
    m = from_dict({"kind": "sine-with-dwell", "amplitude_deg": 90, "ratio": 16})
    assert m == SineWithDwell(90.0, 16.0)
    assert from_dict({"kind": "step"}) == StepSteer()
    assert from_dict({"kind": "ramp", "rate_deg_s": np.float64(5), "ratio": 15, "t_end": 3}).t_end == 3.0


def test_from_dict_table_file(tmp_path):
    p = tmp_path / "steer.csv"
    p.write_text("t,sw_deg\n0,0\n1,30\n")
    m = from_dict({"kind": "table", "file": str(p), "degrees": True, "ratio": 15})
    assert m == Tabulated([0, 1], [0, np.deg2rad(2.0)])


@pytest.mark.parametrize("d, words", [
    ({"kind": "spiral"}, ["kind", "'spiral'", "accepted 'step', 'ramp', 'sine', 'sine-with-dwell', 'table'"]),
    ({"amplitude_deg": 1}, ["kind", "None", "accepted"]),
    ({"kind": "sine", "amplitude_deg": 1, "frequency_hz": 1, "ratio": 15, "phase": 0}, ["'phase'", "sample_dt"]),
    ({"kind": "sine", "amplitude_deg": 1, "ratio": 15}, ["'frequency_hz'", "required"]),
    ({"kind": "ramp", "rate_deg_s": 1}, ["'ratio'"]),
    ({"kind": "table", "times": [0], "front_wheel_rad": [0], "file": "x.csv"}, ["'times'", "file"]),
    ({"kind": "table", "times": [0], "front_wheel_rad": [0], "ratio": 15}, ["'ratio'", "only with 'file'"]),
    ({"kind": "table", "times": [0]}, ["'front_wheel_rad'"]),
    ({"kind": "table", "file": 3}, ["file = 3"]),
    ({"kind": "sine", "amplitude_deg": 1, "frequency_hz": "fast", "ratio": 15}, ["frequency_hz = 'fast'"]),
    (["kind", "step"], ["dictionary"]),
], ids=lambda x: str(x)[:40])
def test_from_dict_errors_name_the_problem(d, words):
    with pytest.raises(ValueError) as info:
        from_dict(d)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


# ---- validation ---------------------------------------------------------------------------------

BAD = [
    (StepSteer, dict(steering_wheel_deg=float("nan")), "steering_wheel_deg"),
    (StepSteer, dict(ratio=0), "ratio"),
    (StepSteer, dict(t0=-1), "t0"),
    (StepSteer, dict(rate_deg_s=-5), "rate_deg_s"),
    (RampSteer, dict(rate_deg_s=0, ratio=15, t_end=1), "rate_deg_s"),
    (RampSteer, dict(rate_deg_s=10, ratio=-1, t_end=1), "ratio"),
    (RampSteer, dict(rate_deg_s=10, ratio=15), "max_steering_wheel_deg"),
    (RampSteer, dict(rate_deg_s=10, ratio=15, max_steering_wheel_deg=10, t_end=2), "t_end"),
    (RampSteer, dict(rate_deg_s=10, ratio=15, max_steering_wheel_deg=-10), "max_steering_wheel_deg"),
    (RampSteer, dict(rate_deg_s=10, ratio=15, t0=2, t_end=1), "t_end"),
    (RampSteer, dict(rate_deg_s=10, ratio=15, t0=float("inf"), t_end=1), "t0"),
    (SineSteer, dict(amplitude_deg=float("inf"), frequency_hz=1, ratio=15), "amplitude_deg"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=-1, ratio=15), "frequency_hz"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=True, ratio=15), "frequency_hz"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=1, ratio="15"), "ratio"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=1, ratio=15, cycles=0), "cycles"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=1, ratio=15, t0=-0.1), "t0"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=1, ratio=15, sample_dt=0.3), "sample_dt"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=1, ratio=15, sample_dt=0), "sample_dt"),
    (SineSteer, dict(amplitude_deg=30, frequency_hz=1, ratio=15, cycles=1e4), "sample_dt"),    # > MAX_SAMPLES
    (SineWithDwell, dict(amplitude_deg=None, ratio=16), "amplitude_deg"),
    (SineWithDwell, dict(amplitude_deg=90, ratio=0), "ratio"),
    (SineWithDwell, dict(amplitude_deg=90, ratio=16, frequency_hz=0), "frequency_hz"),
    (SineWithDwell, dict(amplitude_deg=90, ratio=16, dwell_s=-0.5), "dwell_s"),
    (SineWithDwell, dict(amplitude_deg=90, ratio=16, t0=float("nan")), "t0"),
    (SineWithDwell, dict(amplitude_deg=90, ratio=16, sample_dt=1.0), "sample_dt"),
    (Tabulated, dict(times=[], front_wheel_rad=[]), "times"),
    (Tabulated, dict(times=[0, 1], front_wheel_rad=[0]), "front_wheel_rad"),
    (Tabulated, dict(times=[0, float("nan")], front_wheel_rad=[0, 0]), "times[1]"),
    (Tabulated, dict(times=[0, 1], front_wheel_rad=[0, float("inf")]), "front_wheel_rad[1]"),
    (Tabulated, dict(times=[0, 2, 1], front_wheel_rad=[0, 0, 0]), "times[2]"),
    (Tabulated, dict(times=[0, 1, 1, 1], front_wheel_rad=[0, 0, 0, 0]), "times[1]"),
    (Tabulated, dict(times="abc", front_wheel_rad=[0]), "times"),
]


@pytest.mark.parametrize("cls, kwargs, field", BAD, ids=lambda x: str(x)[:40])
def test_bad_input_names_the_field(cls, kwargs, field):
    with pytest.raises(ValueError) as info:
        cls(**kwargs)
    msg = str(info.value)
    assert field in msg and "accepted" in msg and "\n" not in msg


def test_out_of_range_message_format():
    with pytest.raises(ValueError, match=r"^frequency_hz = -1 is out of range; accepted \(0, inf\) Hz$"):
        SineSteer(amplitude_deg=30, frequency_hz=-1, ratio=15)
    with pytest.raises(ValueError, match=r"^sample_dt = 0.3 is out of range; accepted \[.*, 0\.25\] s \("):
        SineSteer(amplitude_deg=30, frequency_hz=1, ratio=15, sample_dt=0.3)
    assert MAX_SAMPLES >= 100_000


# ---- CSV files ----------------------------------------------------------------------------------

def test_from_csv_reads_header_comments_and_extra_columns(tmp_path):
    p = tmp_path / "steer.csv"
    p.write_text("# recorded 2024\n time [s] , steering wheel [deg], note\n\n0, 0, a\n0.5, 30 # ramp\n"
                 "1.0, 30, b\n1.0, 0, jump\n")
    m = Tabulated.from_csv(p, degrees=True, ratio=15)
    assert m.times.tolist() == [0.0, 0.5, 1.0, 1.0]
    assert m.front_wheel_rad == pytest.approx([0, np.deg2rad(2), np.deg2rad(2), 0], rel=1e-15)
    q = tmp_path / "rad.csv"
    q.write_text("0,0.01\n2,0.03\n")                   # no header, front wheel rad
    assert Tabulated.from_csv(q) == Tabulated([0, 2], [0.01, 0.03])


@pytest.mark.parametrize("text, words", [
    ("time\n0\n1\n", ["line 2", "1 column"]),
    ("t,delta\n0,0\n0.5,abc\n", ["line 3", "'abc'", "not a number"]),
    ("0,0\n1,\n", ["line 2", "angle ''"]),
    ("0,0\nnan,1\n", ["line 2", "time 'nan'", "not finite"]),
    ("0,0\n1,inf\n", ["line 2", "angle 'inf'", "not finite"]),
    ("0,0\n2,1\n# comment\n1,1\n", ["line 4", "time 1 < previous time 2", "non-decreasing"]),
    ("# only comments\n\n", ["no data rows"]),
    ("t,delta\n", ["no data rows"]),
    ("0,0\n1,0\n1,1\n1,2\n", ["appears three times"]),
], ids=["one-column", "non-numeric", "empty-cell", "nan", "inf", "decreasing", "empty", "header-only", "triple"])
def test_from_csv_errors_name_file_and_problem(tmp_path, text, words):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError) as info:
        Tabulated.from_csv(p)
    msg = str(info.value)
    assert msg.startswith(f"table file {str(p)!r}: ") and "\n" not in msg
    for w in words:
        assert w in msg


def test_from_csv_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match=r"^table file '.*missing\.csv': cannot be read \(No such file"):
        Tabulated.from_csv(tmp_path / "missing.csv")
    with pytest.raises(ValueError, match="cannot be read"):
        Tabulated.from_csv(tmp_path)                  # a directory
    b = tmp_path / "binary.csv"
    b.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(ValueError, match="not a text file"):
        Tabulated.from_csv(b)
    ok = tmp_path / "ok.csv"
    ok.write_text("0,0\n1,1\n")
    with pytest.raises(ValueError, match="^ratio = 0 is out of range"):
        Tabulated.from_csv(ok, ratio=0)
    with pytest.raises(ValueError, match="^degrees = 'yes'"):
        Tabulated.from_csv(ok, degrees="yes")


@pytest.mark.parametrize("text", [
    "\ufefftime_s,front_wheel_rad\n0,0\n1,0.01\n",           # a UTF-8 BOM before the header
    "\ufeff0,0\n1,0.01\n",                                    # ... or before the first number
    '"time_s","front_wheel_rad"\n"0","0"\n"1", "0.01"\n',     # quoted cells
], ids=["bom-header", "bom-data", "quoted"])
def test_from_csv_accepts_bom_and_quoted_cells(tmp_path, text):
    p = tmp_path / "steer.csv"
    p.write_bytes(text.encode("utf-8"))
    assert Tabulated.from_csv(p) == Tabulated([0, 1], [0.0, 0.01])


@pytest.mark.parametrize("special", ["fifo", "/dev/zero"])
def test_from_csv_refuses_non_regular_files_without_reading(tmp_path, special):
    import os
    import resource
    import subprocess
    import sys

    path = tmp_path / "pipe.csv" if special == "fifo" else Path(special)
    if special == "fifo":
        os.mkfifo(path)

    def limit() -> None:  # a reader that reads /dev/zero without end fails instead of exhausting the machine
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    code = ("import sys\nfrom fwsens.maneuvers import Tabulated\ntry:\n    Tabulated.from_csv(sys.argv[1])\n"
            "except ValueError as exc:\n    print(exc)\n    sys.exit(3)")
    try:
        proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=30,
                              preexec_fn=limit)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"reading {special} blocked") from None
    assert proc.returncode == 3, (proc.returncode, proc.stderr[-500:])
    assert proc.stdout.startswith(f"table file {str(path)!r}: cannot be read (") and "regular file" in proc.stdout


def test_from_csv_size_limit(tmp_path, monkeypatch):
    from fwsens.model import inputs as maneuvers

    p = tmp_path / "long.csv"
    p.write_text("0,0\n" * 100)
    monkeypatch.setattr(maneuvers, "MAX_TABLE_BYTES", 64)
    with pytest.raises(ValueError, match=r"^table file '.*long\.csv': 400 bytes; accepted at most 64 bytes"):
        Tabulated.from_csv(p)


@pytest.mark.parametrize("make", [lambda t0: SineSteer(amplitude_deg=30, frequency_hz=1.0, ratio=16, t0=t0),
                                  lambda t0: SineWithDwell(amplitude_deg=30, ratio=16, t0=t0)])
def test_sampled_inputs_refuse_a_start_their_lattice_cannot_represent(make):
    """t0 = 1e15 made the lattice index overflow int64 (TypeError from an object array)."""
    with pytest.raises(ValueError, match=r"t0 = 1000000000000000.0 is out of range; accepted \[0, "):
        make(1e15)
    assert make(3600.0).table()[0][0] == 3600.0


# ---- the arrays a run reads, computed once per built-in manoeuvre --------------------------------

@pytest.mark.parametrize("make", [
    lambda: StepSteer(60, 15, t0=0.5, rate_deg_s=400),
    lambda: RampSteer(rate_deg_s=15, ratio=15, max_steering_wheel_deg=45),
    lambda: SineWithDwell(amplitude_deg=90, ratio=16, sample_dt=1e-3),
    lambda: Tabulated([0.0, 1.0, 1.0, 2.0], [0.0, 0.05, 0.0, 0.0]),
])
def test_input_arrays_are_the_table_computed_once_read_only_and_do_not_change_equality(make):
    from fwsens.model.inputs import input_arrays

    m = make()
    arrays = input_arrays(m)
    times, values = m.table()
    assert np.array_equal(arrays.times, times) and np.array_equal(arrays.values, values)
    assert np.array_equal(arrays.hard, m.hard_breakpoints())
    assert arrays.peak == np.abs(values).max()
    assert input_arrays(m) is arrays and not arrays.values.flags.writeable
    assert m == make() and hash(m) == hash(make())
    again = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=m, t=T_OUT, method="exact")
    fresh = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=make(), t=T_OUT, method="exact")
    assert np.array_equal(again.coupled, fresh.coupled)  # bit-identical whether the arrays were cached or not


def test_a_subclass_table_is_read_at_every_run():
    class Adjustable(StepSteer):  # not frozen in spirit: its table follows an attribute set between runs
        def table(self):
            return np.array([0.0]), np.array([[self.__dict__.get("level", 0.01)]])

    from fwsens.model.inputs import input_arrays

    m = Adjustable()
    assert input_arrays(m) is None
    first = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=m, method="exact").states[-1]
    object.__setattr__(m, "level", 0.02)
    second = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=m, method="exact").states[-1]
    assert np.allclose(second, 2 * first, rtol=1e-12)


def test_a_table_keeps_read_only_arrays_equal_and_hashed_by_value():
    """(issue 27) a measured run's table is two float arrays, not a million Python floats: read-only (the
    caller's arrays stay writable and unshared), equal and hashed by value, a short repr, plain lists in to_dict"""
    t, v = np.linspace(0, 10, 100_001), np.zeros(100_001)
    m = Tabulated(t, v)
    t[0] = -1.0  # the caller's array is not the table's
    assert m.times[0] == 0.0 and m.times.dtype == float and not m.times.flags.writeable
    with pytest.raises(ValueError):
        m.front_wheel_rad[0] = 1.0
    same = Tabulated(np.linspace(0, 10, 100_001), np.zeros(100_001))
    assert m == same and hash(m) == hash(same) and len({m, same}) == 1
    assert m != Tabulated([0.0, 1.0], [0.0, 0.0]) and m != StepSteer()
    assert len(repr(m)) < 300 and "..." in repr(m)
    d = m.to_dict()
    assert type(d["times"][1]) is float and from_dict(d) == m


def test_a_sampled_table_breaks_only_at_its_ends_and_jumps():
    """(issue 27) sampled=True: a logger's samples of a smooth signal; its jumps (repeated times) stay hard"""
    m = Tabulated([0.0, 0.5, 1.0, 1.0, 2.0, 3.0], [0.0, 0.01, 0.02, 0.0, 0.01, 0.0], sampled=True)
    assert m.hard_breakpoints().tolist() == [0.0, 1.0, 3.0]
    assert m.breakpoints(0.0, 3.0).tolist() == [1.0]
    hard = Tabulated(m.times, m.front_wheel_rad)
    assert hard.hard_breakpoints().tolist() == [0.0, 0.5, 1.0, 2.0, 3.0]
    assert m != hard and hash(m) != hash(hard) and "sampled=True" in repr(m)
    assert from_dict(m.to_dict()) == m and "sampled" not in hard.to_dict()
    with pytest.raises(ValueError, match="sampled"):
        Tabulated([0, 1], [0, 0], sampled="yes")


@pytest.mark.parametrize("method", ["cvodes", "vode-adams"])
def test_integrators_pass_through_a_sampled_table_as_accurately_in_a_fraction_of_the_steps(model, method):
    """a 1 kHz table of a sine, against the exact solution: passing through its points under error control
    takes a fifth of the steps of a restart at every point or fewer, at the accuracy the restarts give"""
    sine = SineSteer(30, ratio=16, frequency_hz=0.5, cycles=1, sample_dt=1e-3)
    times, values = sine.table()
    t = np.linspace(0, 2, 2001)
    exact = fwsens.simulate(model, None, speed_kmh=80, steer=sine, t=t, method="exact")
    runs = {s: fwsens.simulate(model, None, speed_kmh=80, t=t, method=method,
                               steer=Tabulated(times, values[:, 0], sampled=s)) for s in (True, False)}

    def err(r):
        return max(np.abs(r.states - exact.states).max() / np.abs(exact.states).max(),
                   np.abs(r.sensitivities - exact.sensitivities).max() / np.abs(exact.sensitivities).max())

    assert runs[True].stats["steps"] * 5 < runs[False].stats["steps"]
    assert err(runs[True]) < 2 * err(runs[False])
