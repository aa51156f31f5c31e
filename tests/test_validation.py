"""The validation layer (fwsens._validation) and the backend records built on it."""

from __future__ import annotations

import dataclasses
import doctest
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import fwsens
from fwsens import _resources, _validation
from fwsens._validation import Choice, Integer, Interval, OrNone, Text, check_bool, check_keys, real_array
from fwsens.model.inputs import StepSteer
from fwsens.solvers import INTEGRATORS, METHODS, base, exact
from fwsens.solvers.base import Backend, IntegratorOptions, Options, option


def test_doctests_of_the_layer_and_the_contract():
    for module in (_validation, base):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.attempted > 0 and result.failed == 0, module.__name__


@pytest.mark.parametrize("interval, text", [
    (Interval(0), "(0, inf)"),
    (Interval(0, lower_open=False, unit="s"), "[0, inf) s"),
    (Interval(1, 12, lower_open=False, upper_open=False), "[1, 12]"),
    (Interval(0, 540, upper_open=False, unit="km/h"), "(0, 540] km/h"),
    (Interval(0, math.inf, upper_open=False), "(0, inf)"),           # an infinite bound is always open
    (Interval(-math.inf, 0, lower_open=False), "(-inf, 0)"),
    (Interval(1e-14, 0.1, lower_open=False, upper_open=False), "[1e-14, 0.1]"),
])
def test_interval_formats_itself(interval, text):
    assert str(interval) == text


def test_interval_refuses_reversed_bounds():
    with pytest.raises(ValueError, match="accepted lower <= upper"):
        Interval(2, 1)


@pytest.mark.parametrize("value, ok", [
    (0, False), (1e-300, True), (1, True), (1.0000001, False), (math.nan, False), (math.inf, False),
    (np.float32(0.5), True), (np.int64(1), True), (np.array(0.5), True),
])
def test_interval_check_bounds(value, ok):
    unit = Interval(0, 1, upper_open=False)
    if ok:
        assert unit.check(value, "x") == float(value)
    else:
        with pytest.raises(ValueError, match=r"^x = .* is out of range; accepted \(0, 1\]$"):
            unit.check(value, "x")


@pytest.mark.parametrize("value, shown", [
    ("1", "'1'"), (True, "True"), (None, "None"), ([1.0], "[1.0]"), (np.bool_(True), "True"),
])
def test_interval_check_refuses_non_numbers(value, shown):
    with pytest.raises(ValueError) as info:
        Interval(0, unit="kg").check(value, "m")
    assert str(info.value) == f"m = {shown} is not a number; accepted (0, inf) kg"


def test_interval_check_shows_numpy_values_as_python_numbers_and_the_note():
    with pytest.raises(ValueError) as info:
        Interval(0, 2, unit="s").check(np.float64(3.5), "t_end", note="after t0")
    assert str(info.value) == "t_end = 3.5 is out of range; accepted (0, 2) s (after t0)"


@pytest.mark.parametrize("values, message", [
    ([1.0, 2.0, -1.0, -2.0], "v[2] = -1.0 is out of range; accepted (0, inf) m"),
    ([[1.0, 2.0], [np.nan, 1.0]], "v[1, 0] = nan is out of range; accepted (0, inf) m"),
    (-3.0, "v = -3.0 is out of range; accepted (0, inf) m"),
    (["a"], "v[0] = 'a' is not a number; accepted (0, inf) m"),
    ([1.0, True], "v[1] = True is not a number; accepted (0, inf) m"),
    ([1.0, 2j], "v[1] = 2j is not a number; accepted (0, inf) m"),
    ([[1.0], [1.0, 2.0]], "v: accepted numbers in (0, inf) m"),
    ({"a": 1.0}, "v = {'a': 1.0} is not a number; accepted (0, inf) m"),
])
def test_check_array_reports_the_first_bad_entry(values, message):
    with pytest.raises(ValueError) as info:
        Interval(0, unit="m").check_array(values, "v")
    assert str(info.value) == message


@pytest.mark.parametrize("values", [np.array([1, 2], dtype=object), [np.float32(1), np.int64(2)], (1, 2.0),
                                    np.array([1, 2], dtype=np.uint8)])
def test_real_array_accepts_real_numbers_of_any_kind(values):
    arr = real_array(values, "v", accepted="numbers")
    assert arr.dtype == float and arr.tolist() == [1.0, 2.0]


@pytest.mark.parametrize("values, message", [
    (np.array([True, False]), "v[0] = True is not a number; accepted (0, 1)"),
    ([[1.0, 2.0], [3.0, np.bool_(False)]], "v[1, 1] = False is not a number; accepted (0, 1)"),
    (np.array(["1.0"]), "v[0] = '1.0' is not a number; accepted (0, 1)"),
    ([1.0, None], "v[1] = None is not a number; accepted (0, 1)"),
    (None, "v = None is not a number; accepted (0, 1)"),
    ("12", "v = '12' is not a number; accepted (0, 1)"),
    ([10 ** 400], None),
])
def test_real_array_refuses_what_numpy_would_convert(values, message):
    if message is None:  # an integer beyond the float range is a number: out of any finite range
        assert real_array(values, "v", accepted="(0, 1)").tolist() == [math.inf]
        return
    with pytest.raises(ValueError) as info:
        real_array(values, "v", accepted="(0, 1)")
    assert str(info.value) == message


def test_long_values_are_shown_truncated():
    with pytest.raises(ValueError) as info:
        Interval(0).check("x" * 100_000, "m")
    assert len(str(info.value)) < 200 and "100002 characters" in str(info.value)


def test_interval_check_refuses_integers_beyond_the_float_range():
    with pytest.raises(ValueError, match=r"^v = 1000000.* is out of range; accepted \(0, inf\)$"):
        Interval(0).check(10 ** 400, "v")


def test_check_memory(monkeypatch):
    monkeypatch.setattr(_resources, "available_memory", lambda: 10 ** 9)
    _resources.check_memory(10 ** 9, "x", "hint")
    with pytest.raises(ValueError, match=r"^x needs 2.5 GB, more than the 1 GB of memory available; hint$"):
        _resources.check_memory(25 * 10 ** 8, "x", "hint")
    monkeypatch.setattr(_resources, "available_memory", lambda: None)
    _resources.check_memory(10 ** 15, "x", "hint")  # unknown: not refused


def test_check_array_label_and_result():
    arr = Interval(0).check_array([1, 2], "v")
    assert arr.dtype == float and arr.tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match=r"^params\[1, 3\] \(Kr\) = 0.0 is out of range"):
        Interval(0).check_array([1, 0], "params", label=lambda k: f"params[{k[0]}, 3] (Kr)")


@pytest.mark.parametrize("validator, value, message", [
    (Integer(1), 0, "n = 0 is out of range; accepted an integer in [1, inf)"),
    (Integer(2, 1_000_000), 1, "n = 1 is out of range; accepted an integer in [2, 1000000]"),
    (Integer(1, 12), 2.0, "n = 2.0 is not an integer; accepted an integer in [1, 12]"),
    (Integer(1), True, "n = True is not an integer; accepted an integer in [1, inf)"),
    (Choice(("a", "b")), "c", "n = 'c' is unknown; accepted 'a', 'b'"),
    (Choice(("a", "b")), ["a"], "n = ['a'] is unknown; accepted 'a', 'b'"),
    (OrNone(Interval(0, 0.1)), 0.5, "n = 0.5 is out of range; accepted (0, 0.1) or None"),
    (OrNone(Choice(("x",))), "y", "n = 'y' is unknown; accepted 'x' or None"),
    (Text(), 3, "n = 3 is not a string; accepted a string"),
])
def test_validator_messages(validator, value, message):
    with pytest.raises(ValueError) as info:
        validator.check(value, "n")
    assert str(info.value) == message


@pytest.mark.parametrize("validator, value, accepted", [
    (Integer(1), np.int64(7), 7),
    (Choice(("a", "b")), "b", "b"),
    (OrNone(Interval(0)), None, None),
    (OrNone(Interval(0)), 2, 2.0),
    (Text(), "out", "out"),
])
def test_validators_return_the_accepted_value(validator, value, accepted):
    got = validator.check(value, "n")
    assert got == accepted and type(got) is type(accepted)


def test_check_bool_and_keys():
    assert check_bool(np.bool_(False), "degrees") is False
    with pytest.raises(ValueError, match=r"^degrees = 1 is not a boolean; accepted True or False$"):
        check_bool(1, "degrees")
    check_keys({"a": 1}, ("a", "b"), where="[run]")
    with pytest.raises(ValueError, match=r"^\[run\] unknown key 'c'; accepted a, b$"):
        check_keys({"a": 1, "c": 2}, ("a", "b"), where="[run]")
    with pytest.raises(ValueError, match=r"^method 'exact': unknown option 'x'; accepted none$"):
        check_keys({"x": 1}, (), where="method 'exact':", noun="option")


# ---- backend records ----------------------------------------------------------------------------

def test_methods_are_built_from_the_records():
    assert list(METHODS) == ["cvodes", "cvodes-sens", "lsoda", "vode-adams", "dop853", "exact", "fd"]
    assert all(isinstance(b, Backend) and b.name == name for name, b in METHODS.items())
    assert INTEGRATORS == ("cvodes", "cvodes-sens", "lsoda", "vode-adams", "dop853")
    assert [name for name, b in METHODS.items() if b.batch is not None] == ["cvodes", "cvodes-sens", "dop853", "exact"]
    assert all(issubclass(METHODS[n].options, IntegratorOptions) for n in INTEGRATORS)


@pytest.mark.parametrize("method, names", [
    ("cvodes", ("local_safety", "max_steps", "nonlinear", "max_order", "h_max")),
    ("cvodes-sens", ("local_safety", "max_steps", "nonlinear", "max_order", "h_max")),
    ("lsoda", ("local_safety", "max_steps")),
    ("vode-adams", ("local_safety", "max_steps", "max_order")),
    ("exact", ()),
    ("fd", ("fd_base", "fd_step", "base_options")),
])
def test_each_backend_declares_its_options(method, names):
    assert METHODS[method].options.names() == names


def test_options_are_frozen_validated_and_round_trip():
    opts = METHODS["cvodes"].parse_options({"max_order": np.int64(5), "h_max": 1})
    assert opts.max_order == 5 and type(opts.max_order) is int and opts.h_max == 1.0
    assert opts.local_safety == base.DEFAULT_LOCAL_SAFETY
    assert type(opts).from_dict(opts.to_dict(), method="cvodes") == opts
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.max_order = 3
    with pytest.raises(ValueError, match=r"^local_safety = 0 is out of range; accepted \(0, 1\]$"):
        type(opts)(local_safety=0)


def test_fd_options_pass_the_rest_on_to_the_base():
    opts = METHODS["fd"].parse_options({"fd_base": "vode-adams", "max_order": 3})
    assert opts.fd_base == "vode-adams" and dict(opts.base_options) == {"max_order": 3}
    assert METHODS["fd"].parse_options(opts.to_dict()) == opts
    with pytest.raises(ValueError, match="^method 'vode-adams': unknown option 'h_max'"):
        METHODS["fd"].parse_options({"fd_base": "vode-adams", "h_max": 0.1})


def test_fd_default_base_refuses_options_it_does_not_take(model):
    """A linear model's fd base is exact, which takes no options (they are not silently dropped)."""
    with pytest.raises(ValueError, match=r"^fd_base = 'exact' \(the base of method 'fd'\): method 'exact': unknown "
                                         "option 'max_steps'"):
        fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), method="fd", max_steps=10)


@dataclasses.dataclass(frozen=True)
class _ScaledOptions(Options):
    scale: float = option(1.0, Interval(0, unit="-"), "factor on the exact solution")


def _scaled(problem):
    sol = exact.solve(problem)
    return dataclasses.replace(sol, y=sol.y * problem.options.scale)


def test_a_new_backend_is_one_record(model, monkeypatch):
    """A backend and its option need no edit in fwsens.simulation: the record carries them."""
    monkeypatch.setitem(METHODS, "scaled", Backend("scaled", _scaled, _ScaledOptions))
    ref = fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), method="exact")
    res = fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), method="scaled", scale=2.0)
    np.testing.assert_array_equal(res.coupled, 2.0 * ref.coupled)
    with pytest.raises(ValueError, match=r"^scale = -1 is out of range; accepted \(0, inf\) -$"):
        fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), method="scaled", scale=-1)
    batch = fwsens.simulate_batch(model, np.tile(list(model.nominal.values()), (2, 1)), 80, StepSteer(),
                                  method="scaled", scale=3.0)
    np.testing.assert_array_equal(batch.coupled[1], 3.0 * ref.coupled)


# ---- the speed: one quantity, one range -----------------------------------------------------------

def test_speed_range_comes_from_the_model(model):
    from fwsens.model.core import speed_range

    V = next(q for q in model.fixed if q.name == "V")
    assert str(speed_range(model)) == f"(0, {V.upper * 3.6:g}] km/h" == "(0, 540] km/h"


def test_model_without_speed_parameter_says_so(model):
    meta = dict(model.meta, fixed=[])
    speedless = fwsens.Model(model.name, meta, model.kernel)
    with pytest.raises(ValueError) as info:
        fwsens.simulate(speedless, speed_kmh=80, steer=StepSteer(), method="exact")
    msg = str(info.value)
    assert msg.startswith("model bicycle_fws has no speed parameter V") and "fixed=" not in msg


@pytest.mark.parametrize("field, value, message", [
    ("speed_kmh", 541, "speed_kmh = 541 is out of range; accepted (0, 540] km/h"),
    ("speed_kmh", "80", "speed_kmh = '80' is not a number; accepted (0, 540] km/h"),
    ("params", {"m": "1500"}, "params['m'] = '1500' is not a number; accepted (0, inf) kg"),
    ("params", {"k_r": 2}, "params['k_r'] = 2 is out of range; accepted [-1, 1]"),
])
def test_api_messages(field, value, message):
    ws4 = fwsens.load_model("bicycle_4ws")
    args = {"params": None, "speed_kmh": 80} | {field: value}
    with pytest.raises(ValueError) as info:
        fwsens.simulate(ws4, args.pop("params"), steer=StepSteer(), method="exact", **args)
    assert str(info.value) == message


@pytest.mark.parametrize("argv, message", [
    (["freq", "--speeds", "40", "600"], "--speeds[1] = 600.0 is out of range; accepted (0, 540] km/h"),
    (["freq", "--w-max", "0"], "--w-max = 0.0 is out of range; accepted (0, inf) rad/s"),
    (["freq", "--preset", "tank"], "--preset = 'tank' is unknown; accepted 'study', "),
    (["latex", "nope"], "model = 'nope' is unknown; accepted 'bicycle_4ws', "),
], ids=["speed", "w-max", "preset", "latex-model"])
def test_cli_bad_input_exits_2_naming_the_flag(tmp_path, capsys, argv, message):
    from fwsens.app.cli import main as cli

    out = ["--out", str(tmp_path / "o")] if argv[0] == "freq" else []
    assert cli.main(argv + out) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fwsens: error: {message}") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@given(st.floats(1e-300, 1e300), st.floats(1e-300, 1e300))
def test_an_interval_never_shows_a_bound_it_refuses(a, b):
    """The bounds a message prints are accepted by the interval (issue 27: 'sample_dt = 0.001 is out of range;
    accepted [0.001, 0.5] s', its computed bound 0.001000003 printed as 0.001)."""
    lo, hi = min(a, b), max(a, b)
    iv = Interval(lo, hi, lower_open=False, upper_open=False)
    shown_lo, shown_hi = (float(x) for x in str(iv)[1:-1].split(", "))
    assert iv.contains(shown_lo) and iv.contains(shown_hi)


def test_a_sine_of_a_million_samples_accepts_the_round_sample_step_it_names():
    from fwsens.model.inputs import MAX_SAMPLES, SineSteer

    steer = SineSteer(37.5, ratio=15, frequency_hz=0.5, cycles=500, sample_dt=1e-3)  # 1000 s at 1 ms
    assert len(steer.table()[0]) <= MAX_SAMPLES + 3
    with pytest.raises(ValueError, match=r"sample_dt = 0.00099999 is out of range; accepted \[0.001, 0.5\] s"):
        SineSteer(37.5, ratio=15, frequency_hz=0.5, cycles=500, sample_dt=0.99999e-3)
