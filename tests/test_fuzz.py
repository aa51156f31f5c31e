"""The contract under hostile input, fuzzed (seeded, bounded): configs, steering tables, API calls.

The contract: bad input gives exit 2 and one line naming the problem (a solver failure exit 1
and one line), or the run succeeds with complete, finite outputs; never a traceback, a partial
output directory or NaN without an error. The API raises ValueError or SolverError and nothing
else. Outcomes are counted and printed at the end of the session (tests/conftest.py).
"""

from __future__ import annotations

import contextlib
import io
import math
import re
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fwsens
from fwsens.app.cli import main as cli
from fwsens.errors import SolverError
from fwsens.model.inputs import RampSteer, SineSteer, SineWithDwell, StepSteer, Tabulated

#: outcome counts per fuzz target, printed by the terminal summary hook in conftest.py
OUTCOMES: dict[str, Counter[str]] = {"config": Counter(), "table": Counter(), "api": Counter(), "data": Counter()}

def fuzz(n: int) -> settings:
    """Seeded (derandomized) and bounded: n cases, no example database, no per-case deadline."""
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

BASES = {
    "step-exact": """model = "bicycle_fws"
[vehicle]
preset = "study"
m = 1500
[maneuver]
kind = "step"
steering_wheel_deg = 60
ratio = 15
[run]
speeds_kmh = [40, 80]
t_end = 2.0
n_out = 41
method = "exact"
[output]
dir = "out"
formats = ["csv"]
""",
    "sine-cvodes": """model = "bicycle_4ws"
[vehicle]
k_r = 0.1
[maneuver]
kind = "sine"
amplitude_deg = 30
frequency_hz = 0.7
ratio = 16
[run]
speeds_kmh = { start = 40, stop = 80, step = 40 }
t_end = 2.0
n_out = 21
method = "cvodes"
rtol = 1e-6
atol = 1e-8
[output]
formats = ["csv"]
""",
    "table-lsoda": """model = "bicycle_fws"
[maneuver]
kind = "table"
file = "steer.csv"
[run]
speeds_kmh = [60]
t_end = 1.0
n_out = 11
method = "lsoda"
[output]
formats = ["csv"]
""",
}
TABLE = "time_s,front_wheel_rad\n0,0\n0.1,0.02\n1.0,0.02\n"

TOKENS = ["-1", "0", "1", "1e300", "-1e300", "1e-320", "nan", "inf", "-inf", '"x"', '""', "true", "[]", "{}",
          "[1, 2]", '["csv", "png"]', "5", "2.5", "1e15", '"/dev/zero"', '"../x"', '"steer.csv"', '"exact"',
          '"newton"', "{ start = 1, stop = 0, step = 1 }", "[0.1, 0.1000000001]", '"\\u00e9"', "10000000"]
KEYS = ["m", "kind", "method", "n_out", "t_end", "speeds_kmh", "ratio", "file", "rtol", "atol", "preset",
        "formats", "dir", "design_variables", "max_steps", "nonlinear", "unknown_key", "t0", "cycles"]


@st.composite
def mutated_config(draw: st.DrawFn) -> tuple[str, str]:
    name = draw(st.sampled_from(sorted(BASES)))
    lines = BASES[name].splitlines()
    for _ in range(draw(st.integers(1, 3))):
        k = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["value", "delete", "insert", "duplicate", "garble"]))
        if op == "value" and "=" in lines[k]:
            lines[k] = lines[k].split("=", 1)[0] + "= " + draw(st.sampled_from(TOKENS))
        elif op == "delete":
            del lines[k]
        elif op == "insert":
            lines.insert(k, f"{draw(st.sampled_from(KEYS))} = {draw(st.sampled_from(TOKENS))}")
        elif op == "duplicate":
            lines.insert(k, lines[k])
        else:
            lines[k] = lines[k][: draw(st.integers(0, len(lines[k])))]
        if not lines:
            break
    return name, "\n".join(lines) + "\n"


def _run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:  # argparse
            rc = exc.code if isinstance(exc.code, int) else 2
    return rc, err.getvalue()


@pytest.mark.slow
@fuzz(120)
@given(case=mutated_config())
def test_config_fuzz(tmp_path_factory, case):
    name, text = case
    root = tmp_path_factory.mktemp("fuzz")
    (root / "steer.csv").write_text(TABLE)
    cfg = root / "c.toml"
    cfg.write_text(text)
    out = root / "result"
    rc, err = _run_cli(["run", str(cfg), "--out", str(out), "--quiet"])
    lines = [x for x in err.splitlines() if x.strip()]
    assert "Traceback" not in err, err
    assert rc in (0, 1, 2), (rc, err)
    leftovers = [p.name for p in root.iterdir() if "partial" in p.name or ".old-" in p.name]
    assert not leftovers, leftovers
    if rc == 0:
        OUTCOMES["config"]["ok"] += 1
        csv = (out / "states.csv").read_text()
        assert not re.search(r"(^|,)(nan|inf|-inf)(,|$)", csv, re.M), "non-finite values in a successful run"
    else:
        OUTCOMES["config"][f"exit {rc}"] += 1
        assert len(lines) == 1 and "error" in lines[0], err
        assert not out.exists(), "a failed run left its output directory"


TABLE_LINES = ["time_s,front_wheel_rad", "0,0", "0.5,0.01", "0.5,0.02", "1,0.02", "1,x", ",", "", "0;0", "1e300,1",
               "nan,0", "-1,0", "2,1.6", '"0.1","0.02"', "\ufefftime_s,front_wheel_rad", "0,0,0", "3", "1e15,0"]


@fuzz(300)
@given(rows=st.lists(st.sampled_from(TABLE_LINES), min_size=0, max_size=8))
def test_steering_table_fuzz(tmp_path_factory, rows):
    path = tmp_path_factory.mktemp("table") / "t.csv"
    path.write_text("\n".join(rows) + "\n")
    try:
        table = Tabulated.from_csv(path)
    except ValueError as exc:
        OUTCOMES["table"]["ValueError"] += 1
        assert "\n" not in str(exc) and str(path.name) in str(exc), str(exc)
        return
    OUTCOMES["table"]["ok"] += 1
    times, values = table.table()
    assert np.all(np.isfinite(times)) and np.all(np.isfinite(values))
    assert np.all(np.diff(times) >= 0)


NOMINAL = fwsens.load_model("bicycle_fws").nominal
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20),
                    st.sampled_from([0, 1, -1, 1e-300, 1e300, 2**63, True, None, "80", 1j, [80], {"a": 1}]))
STEERS = st.sampled_from([StepSteer(), StepSteer(steering_wheel_deg=-90, ratio=15, rate_deg_s=400),
                          RampSteer(rate_deg_s=20, ratio=15, t_end=1.0), SineSteer(amplitude_deg=30, frequency_hz=1.0,
                                                                                  ratio=16),
                          SineWithDwell(amplitude_deg=60, ratio=16), Tabulated([0.0, 0.5], [0.0, 0.05])])


def _mostly(draw: st.DrawFn, valid: st.SearchStrategy, hostile: st.SearchStrategy = NUMBERS) -> object:
    """A valid value 3 times in 4, so that the success path is fuzzed as well as the refusals."""
    return draw(valid if draw(st.integers(0, 3)) else hostile)


@st.composite
def api_call(draw: st.DrawFn) -> dict[str, object]:
    kw: dict[str, object] = {
        "speed_kmh": _mostly(draw, st.floats(0.1, 200)),
        "steer": draw(STEERS),
        "method": draw(st.sampled_from(["exact", "cvodes", "cvodes-sens", "lsoda", "vode-adams", "fd", "nope"])),
    }
    if draw(st.booleans()):
        kw["t"] = _mostly(draw, st.floats(1e-3, 3.0),
                          st.one_of(NUMBERS, st.lists(st.floats(0, 3), min_size=0, max_size=5)))
    if draw(st.booleans()):
        name = draw(st.sampled_from(["m", "I", "Kf", "Kr", "lf", "lr", "zz"]))
        kw["params"] = {name: _mostly(draw, st.floats(0.5, 2.0).map(lambda x: x * NOMINAL.get(name, 1.0)))}
    valid = {"rtol": st.floats(1e-10, 1e-3), "atol": st.floats(1e-12, 1e-4), "n_out": st.integers(2, 400),
             "max_steps": st.integers(10, 10**6), "z0": st.lists(st.floats(-0.5, 0.5), min_size=2, max_size=2)}
    for key, strategy in valid.items():
        if draw(st.integers(0, 4)) == 0:
            kw[key] = _mostly(draw, strategy, NUMBERS if key != "z0" else st.lists(NUMBERS, max_size=3))
    return kw


@pytest.mark.slow
@fuzz(400)
@given(kw=api_call())
def test_api_fuzz(kw):
    params = kw.pop("params", None)
    try:
        res = fwsens.simulate("bicycle_fws", params, **kw)  # type: ignore[arg-type]
    except ValueError as exc:
        OUTCOMES["api"]["ValueError"] += 1
        assert str(exc) and len(str(exc)) < 1000, str(exc)[:2000]
        return
    except SolverError:
        OUTCOMES["api"]["SolverError"] += 1
        return
    OUTCOMES["api"]["ok"] += 1
    assert np.all(np.isfinite(res.coupled)), "non-finite result without an error"
    assert res.coupled.shape == (len(res.t), 14) and math.isfinite(float(res.t[-1]))


# ---- measured runs: the readers' limits (issue 27, item 4) ------------------------------------------------------

#: pieces a hostile or broken data-logger file is made of
CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.sampled_from(
    ["", " ", "1e308", "-1e308", "1e-320", "abc", "0,5", '"1"', '"', "nan", "#", "1" * 300]))
HEADERS = st.sampled_from([["t [s]", "delta_f [deg]", "r [deg/s]"], ["t [s]", "delta_f [rad]", "a_y [g]"],
                           ["t [s]", "steering_wheel [deg]", "r [rad/s]"], ["t [s]", "r [deg/s]"],
                           ["t [s]", "delta_f [deg]", "r [m/s^2]"], ["time [s]", "delta_f [deg]", "yaw_rate [deg/s]"]])
SIDECARS = st.one_of(
    st.just('{"speed_kmh": 60}'), st.just('{"speed_kmh": 60, "noise": {"r": 0.1}}'),
    st.integers(1, 3000).map(lambda d: '{"speed_kmh": 60, "noise": ' + "[" * d + "]" * d + "}"),
    st.integers(1, 3000).map(lambda d: "[" * d + "]" * d), st.just('{"speed_kmh": 1e308}'),
    st.just('{"speed_kmh": 60, "steering_ratio": 0}'), st.just("{"), st.just('"just a string"'),
    st.text(max_size=40))


@fuzz(300)
@given(header=HEADERS, rows=st.integers(0, 12), cells=st.lists(CELLS, min_size=0, max_size=60),
       comment=st.one_of(st.just(""), st.integers(0, 200_000).map(lambda n: '# "' + "x" * n)),
       long_line=st.booleans(), sidecar=SIDECARS)
def test_measured_run_fuzz(tmp_path_factory, header, rows, cells, comment, long_line, sidecar):
    """A measured run is read or refused with one DataError line: never another exception (RecursionError, csv's
    field limit), never a run with non-finite or overflowing values."""
    from fwsens.inference import measurements as M

    path = tmp_path_factory.mktemp("data") / "run.csv"
    lines = [comment] if comment else []
    lines.append(",".join(header))
    pool = iter(cells)
    for k in range(rows):
        row = [f"{0.01 * k:g}"] + [next(pool, f"{0.1 * k:g}") for _ in header[1:]]
        lines.append(",".join(row))
    if long_line:
        lines.append("0," * 40_000)
    path.write_text("\n".join(lines) + "\n")
    path.with_suffix(".json").write_text(sidecar)
    try:
        run = M.read_run(path, fwsens.load_model("bicycle_fws"))
    except M.DataError as exc:
        assert "\n" not in str(exc) and str(path.parent) in str(exc), str(exc)[:300]
        OUTCOMES["data"]["DataError"] += 1
        return
    for values in run.channels.values():
        assert np.all(np.abs(values) <= M.MAX_MAGNITUDE)
    OUTCOMES["data"]["ok"] += 1


def test_outcomes_are_counted():
    """Runs after the fuzz tests in this module (file order): every target saw cases."""
    for target, counts in OUTCOMES.items():
        assert sum(counts.values()) > 0, target
