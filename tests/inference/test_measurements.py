"""The measured-run format (fwsens.measurements): round trips, units, aliases, one-line errors, synthetic runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens.inference import measurements as M
from fwsens.model.inputs import StepSteer, Tabulated
from fwsens.units import DEG

STEP = StepSteer(steering_wheel_deg=40, ratio=16, rate_deg_s=200)
TRUTH = {"Kf": 42000.0, "Kr": 31000.0}
# a double divided by a unit factor, printed with 17 digits and multiplied back, is within a few ulp
ULP4 = 4 * np.finfo(float).eps


@pytest.fixture(scope="module")
def model() -> fwsens.Model:
    return fwsens.load_model("bicycle_fws")


def plan(noise: dict[str, float], *, units: dict[str, str] | None = None, speed: float = 80.0, t_end: float = 2.0,
         rate: float = 50.0) -> M.Experiment:
    return M.Experiment.planned(speed, STEP, t_end=t_end, sample_rate_hz=rate, noise=noise, units=units)


def write_csv(path: Path, header: list[str], rows: list[list[str]], *, comment: str = "# a test run",
              sidecar: dict | None = None) -> Path:
    lines = ([comment] if comment else []) + [",".join(header)] + [",".join(r) for r in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    if sidecar is not None:
        path.with_suffix(".json").write_text(json.dumps(sidecar), encoding="utf-8")
    return path


def good_rows(n: int = 6) -> list[list[str]]:
    """t [s], delta_f [deg], r [deg/s]: a ramp, as text."""
    return [[f"{0.01 * k:g}", f"{0.1 * k:g}", f"{0.05 * k:g}"] for k in range(n)]


HEADER = ["t [s]", "delta_f [deg]", "r [deg/s]"]
SIDECAR = {"speed_kmh": 80}
FIRST_DATA_LINE = 3  # one comment line, the header, then the rows


# ---- round trips ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("units", [None, {"r": "deg/s", "a_y": "g", "beta": "deg"}])
def test_csv_round_trip(tmp_path, model, units):
    noise = {"r": 0.002, "a_y": 0.05, "beta": 0.001}
    if units:  # noise levels are given in the shown units
        noise = {"r": 0.1, "a_y": 0.005, "beta": 0.05}
    run, = M.synthesize(model, TRUTH, [plan(noise, units=units)], seed=4)
    path = tmp_path / "run.csv"
    written = M.write_run(run, path, comment="synthetic\nsecond comment line")
    assert written == [path, tmp_path / "run.json"]
    back = M.read_run(path, model)
    assert back.speed_kmh == run.speed_kmh and back.source == str(path)
    np.testing.assert_array_equal(back.t, run.t)
    np.testing.assert_allclose(back.steer(back.t), run.steer(run.t), rtol=ULP4, atol=0)
    assert sorted(back.channels) == sorted(run.channels)
    for c in run.channels:
        np.testing.assert_allclose(back.channels[c], run.channels[c], rtol=ULP4, atol=0)
        assert back.noise[c] == pytest.approx(run.noise[c], rel=ULP4)
    if units:
        assert back.units == units
        header = path.read_text().splitlines()[2]
        assert header == "t [s],delta_f [deg],r [deg/s],a_y [g],beta [deg]"


def test_parquet_round_trip(tmp_path, model):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    run, = M.synthesize(model, TRUTH, [plan({"r": 0.002, "a_y": 0.05})], seed=5)
    table = pa.table({"t [s]": run.t, "delta_f [rad]": run.steer(run.t), "yaw_rate [deg/s]": run.channels["r"] / DEG,
                      "a_y [m/s^2]": run.channels["a_y"]})
    path = tmp_path / "run.parquet"
    pq.write_table(table, path)
    path.with_suffix(".json").write_text(json.dumps({"speed_kmh": 80, "noise": {"yaw_rate": 0.1, "a_y": 0.05}}))
    back = M.read_run(path, model)
    np.testing.assert_array_equal(back.t, run.t)
    np.testing.assert_array_equal(back.steer(back.t), run.steer(run.t))
    np.testing.assert_array_equal(back.channels["a_y"], run.channels["a_y"])
    np.testing.assert_allclose(back.channels["r"], run.channels["r"], rtol=ULP4, atol=0)
    assert back.noise == {"r": pytest.approx(0.1 * DEG, rel=ULP4), "a_y": 0.05}


# ---- units, steering wheel, aliases -----------------------------------------------------------------------------

def test_units_convert_to_si(tmp_path, model):
    header = ["time [s]", "steer [deg]", "r [deg/s]", "a_y [g]", "beta [rad]", "alpha_f [deg]"]
    rows = [["0", "0", "0", "0", "0", "0"], ["0.5", "2", "3", "0.25", "0.01", "1.5"],
            ["1", "4", "6", "0.5", "0.02", "3"]]
    run = M.read_run(write_csv(tmp_path / "u.csv", header, rows, sidecar=SIDECAR), model)
    np.testing.assert_array_equal(run.t, [0, 0.5, 1])
    np.testing.assert_allclose(run.steer(np.array([0.5, 0.75])), [2 * math.pi / 180, 3 * math.pi / 180], rtol=1e-15)
    np.testing.assert_allclose(run.channels["r"], np.array([0, 3, 6]) * math.pi / 180, rtol=1e-15)
    np.testing.assert_allclose(run.channels["a_y"], [0, 0.25 * 9.80665, 0.5 * 9.80665], rtol=1e-15)
    np.testing.assert_array_equal(run.channels["beta"], [0, 0.01, 0.02])
    np.testing.assert_allclose(run.channels["alpha_f"], np.array([0, 1.5, 3]) * math.pi / 180, rtol=1e-15)
    assert run.units == {"r": "deg/s", "a_y": "g", "beta": "rad", "alpha_f": "deg"}


def test_units_from_the_sidecar_and_noise_in_column_units(tmp_path, model):
    side = {"speed_kmh": 60, "units": {"r": "deg/s", "a_y": "m/s2"}, "noise": {"r": 0.2, "a_y": 0.05}}
    run = M.read_run(write_csv(tmp_path / "s.csv", ["t [s]", "delta_f [deg]", "r", "a_y"],
                               [["0", "0", "0", "0"], ["0.1", "1", "2", "3"], ["0.2", "2", "4", "6"]], sidecar=side),
                     model)
    np.testing.assert_allclose(run.channels["r"], np.array([0, 2, 4]) * DEG, rtol=1e-15)
    np.testing.assert_array_equal(run.channels["a_y"], [0, 3, 6])
    assert run.noise == {"r": pytest.approx(0.2 * DEG, rel=1e-15), "a_y": 0.05}
    assert run.speed_kmh == 60


def test_steering_wheel_with_ratio(tmp_path, model):
    header = ["t [s]", "steering_wheel [deg]", "r [rad/s]"]
    rows = [["0", "0", "0"], ["0.1", "16", "0.01"], ["0.2", "32", "0.02"]]
    run = M.read_run(write_csv(tmp_path / "w.csv", header, rows, sidecar={"speed_kmh": 80, "steering_ratio": 16}),
                     model)
    np.testing.assert_allclose(run.steer(np.array([0.1, 0.15, 0.2])), np.array([1, 1.5, 2]) * DEG, rtol=1e-15)


@pytest.mark.parametrize("ratio", [None, 0.5, 101, "16", True])
def test_steering_wheel_needs_a_ratio(tmp_path, model, ratio):
    side = {"speed_kmh": 80} if ratio is None else {"speed_kmh": 80, "steering_ratio": ratio}
    path = write_csv(tmp_path / "w.csv", ["t [s]", "steering_wheel [deg]", "r [rad/s]"],
                     [["0", "0", "0"], ["0.1", "16", "0.01"], ["0.2", "32", "0.02"]], sidecar=side)
    with pytest.raises(M.DataError) as err:
        M.read_run(path, model)
    msg = str(err.value)
    assert "\n" not in msg and "w.json" in msg and "steering_ratio" in msg and "steering_wheel [deg]" in msg


def test_aliases(tmp_path, model):
    header = ["t [s]", "delta_f [rad]", "yaw_rate [deg/s]", "lateral_acceleration [g]", "side_slip [deg]"]
    rows = [["0", "0", "0", "0", "0"], ["0.1", "0.01", "1", "0.1", "0.5"], ["0.2", "0.02", "2", "0.2", "1"]]
    side = {"speed_kmh": 80, "noise": {"yaw_rate": 0.1, "a_y": 0.01}}  # by column name or by the channel
    run = M.read_run(write_csv(tmp_path / "a.csv", header, rows, sidecar=side), model)
    assert sorted(run.channels) == ["a_y", "beta", "r"]
    np.testing.assert_allclose(run.channels["r"], np.array([0, 1, 2]) * DEG, rtol=1e-15)
    np.testing.assert_allclose(run.channels["a_y"], np.array([0, 0.1, 0.2]) * 9.80665, rtol=1e-15)
    np.testing.assert_allclose(run.channels["beta"], np.array([0, 0.5, 1]) * DEG, rtol=1e-15)
    assert run.noise["r"] == pytest.approx(0.1 * DEG) and run.noise["a_y"] == pytest.approx(0.01 * 9.80665)
    assert run.noise["beta"] is None


def test_speed_and_noise_where_the_run_is_named(tmp_path, model):
    path = write_csv(tmp_path / "n.csv", HEADER, good_rows(), sidecar={"noise": {"r": 0.1}})
    run = M.read_run(path, model, speed_kmh=100, noise={"r": 0.1})
    assert run.speed_kmh == 100 and run.noise["r"] == pytest.approx(0.1 * DEG)
    with pytest.raises(M.DataError, match=r"noise of 'r' is 0.1 in the sidecar and 0.2"):
        M.read_run(path, model, speed_kmh=100, noise={"r": 0.2})
    path.with_suffix(".json").write_text(json.dumps({"speed_kmh": 80}))
    with pytest.raises(M.DataError, match=r"n\.json: speed_kmh = 80, but 100"):
        M.read_run(path, model, speed_kmh=100)


# ---- one-line errors -------------------------------------------------------------------------------------------

def _expect(path: Path, model, *fragments: str, speed_kmh: float | None = None) -> str:
    with pytest.raises(M.DataError) as err:
        M.read_run(path, model, speed_kmh=speed_kmh)
    msg = str(err.value)
    assert "\n" not in msg, msg
    for f in fragments:
        assert f in msg, f"{f!r} not in {msg!r}"
    return msg


def _edit(rows: list[list[str]], k: int, col: int, value: str) -> list[list[str]]:
    rows = [list(r) for r in rows]
    rows[k][col] = value
    return rows


# (description, row index edited, column index, new value, the column named, more expected text)
CELL_ERRORS = [
    ("time goes back", 3, 0, "0.015", "t [s]", "time 0.015 s after 0.02 s"),
    ("time repeats", 2, 0, "0.01", "t [s]", "strictly increasing"),
    ("empty cell", 4, 2, "", "r [deg/s]", "an empty cell"),
    ("blank cell", 1, 1, "  ", "delta_f [deg]", "an empty cell"),
    ("NaN", 2, 2, "NaN", "r [deg/s]", "NaN"),
    ("infinity", 5, 1, "-inf", "delta_f [deg]", "infinity"),
    ("text", 3, 2, "abc", "r [deg/s]", "'abc' is not a number"),
    ("decimal comma", 3, 1, "0;3", "delta_f [deg]", "'0;3' is not a number"),
]


CELL_ERRORS += [  # finite, but their squares are not (scipy said "Residuals are not finite in the initial point")
    ("1e308 measured", 2, 2, "1e308", "r [deg/s]", "1e+308; accepted values of magnitude at most 1e+100 in SI units"),
    ("1e200 steer", 4, 1, "-1e200", "delta_f [deg]", "-1e+200; accepted values of magnitude at most 1e+100"),
]


@pytest.mark.parametrize("what, row, col, value, column, text", CELL_ERRORS, ids=[c[0] for c in CELL_ERRORS])
def test_bad_cell_names_file_column_and_line(tmp_path, model, what, row, col, value, column, text):
    path = write_csv(tmp_path / "bad.csv", HEADER, _edit(good_rows(), row, col, value), sidecar=SIDECAR)
    _expect(path, model, str(path), repr(column), f"line {FIRST_DATA_LINE + row}", text)


def test_first_time_not_zero(tmp_path, model):
    rows = [[f"{0.5 + 0.01 * k:g}", "0", "0"] for k in range(4)]
    path = write_csv(tmp_path / "late.csv", HEADER, rows, sidecar=SIDECAR)
    _expect(path, model, str(path), "'t [s]'", f"line {FIRST_DATA_LINE}", "first time 0.5 s", "accepted 0")


def test_line_numbers_count_comments_and_blank_lines(tmp_path, model):
    path = tmp_path / "gaps.csv"
    path.write_text("# one\n\n# two\nt [s],delta_f [deg],r [deg/s]\n0,0,0\n# mid-table comment\n0.01,0,x\n")
    path.with_suffix(".json").write_text(json.dumps(SIDECAR))
    _expect(path, model, "'r [deg/s]'", "line 7", "'x'")


def test_wrong_cell_count(tmp_path, model):
    rows = good_rows()
    rows[2] = rows[2] + ["7"]
    path = write_csv(tmp_path / "cells.csv", HEADER, rows, sidecar=SIDECAR)
    _expect(path, model, str(path), f"line {FIRST_DATA_LINE + 2}", "has 4 cells; accepted 3")
    rows = good_rows()
    rows[4] = rows[4][:2]
    path = write_csv(tmp_path / "cells.csv", HEADER, rows, sidecar=SIDECAR)
    _expect(path, model, f"line {FIRST_DATA_LINE + 4}", "has 2 cells; accepted 3")


# (header of the channel column, the column named, more expected text)
HEADER_ERRORS = [
    ("r [m/s^2]", "r [m/s^2]", "unit 'm/s^2' does not fit r; accepted rad/s, deg/s"),
    ("a_y [deg]", "a_y [deg]", "unit 'deg' does not fit a_y"),
    ("beta [deg/s]", "beta [deg/s]", "does not fit beta; accepted rad, deg"),
    ("roll_rate [deg/s]", "roll_rate [deg/s]", "cannot produce 'roll_rate'"),
    ("r", "'r'", "has no unit; accepted r [rad/s|deg/s]"),
    ("r [furlong]", "r [furlong]", "unit 'furlong' does not fit r"),
    ("yaw rate [deg/s]", "yaw rate [deg/s]", "not 'name [unit]'"),
]


@pytest.mark.parametrize("column, named, text", HEADER_ERRORS, ids=[h[0] for h in HEADER_ERRORS])
def test_bad_header_names_file_and_column(tmp_path, model, column, named, text):
    path = write_csv(tmp_path / "head.csv", ["t [s]", "delta_f [deg]", column], good_rows(), sidecar=SIDECAR)
    _expect(path, model, str(path), named, text)


def test_bad_time_and_steering_units(tmp_path, model):
    path = write_csv(tmp_path / "ms.csv", ["t [ms]", "delta_f [deg]", "r [deg/s]"], good_rows(), sidecar=SIDECAR)
    in_s = write_csv(tmp_path / "s.csv", ["t [s]", "delta_f [deg]", "r [deg/s]"], good_rows(), sidecar=SIDECAR)
    np.testing.assert_allclose(M.read_run(path, model).t, 1e-3 * M.read_run(in_s, model).t, rtol=1e-15)  # ms
    path = write_csv(tmp_path / "min.csv", ["t [min]", "delta_f [deg]", "r [deg/s]"], good_rows(), sidecar=SIDECAR)
    _expect(path, model, "'t [min]'", "unit 'min' does not fit t; accepted s, ms")
    path = write_csv(tmp_path / "st.csv", ["t [s]", "delta_f [m]", "r [deg/s]"], good_rows(), sidecar=SIDECAR)
    _expect(path, model, "'delta_f [m]'", "does not fit delta_f; accepted rad, deg")


@pytest.mark.parametrize("header, text", [
    (["delta_f [deg]", "r [deg/s]", "beta [deg]"], "no time column; accepted a column t [s]"),
    (["t [s]", "r [deg/s]", "beta [deg]"], "no steering input; accepted a column delta_f"),
    (["t [s]", "delta_f [deg]", "steer [deg]"], "a second steering input"),
    (["t [s]", "r [deg/s]", "yaw_rate [deg/s]"], "r appears twice"),
], ids=["no time", "no steering", "two steering", "channel twice"])
def test_missing_or_repeated_columns(tmp_path, model, header, text):
    path = write_csv(tmp_path / "cols.csv", header, good_rows(), sidecar=SIDECAR)
    _expect(path, model, str(path), text)


def test_no_measured_channel_and_too_few_rows(tmp_path, model):
    path = write_csv(tmp_path / "few.csv", ["t [s]", "delta_f [deg]"], [["0", "0"], ["1", "1"], ["2", "2"]],
                     sidecar=SIDECAR)
    _expect(path, model, str(path), "no measured channel")
    path = write_csv(tmp_path / "few.csv", HEADER, good_rows(2), sidecar=SIDECAR)
    _expect(path, model, str(path), "2 data rows; accepted at least 3")


@pytest.mark.parametrize("side, fragments", [
    ({}, ["speed_kmh is missing", "(0, 540] km/h"]),
    ({"speed_kmh": 0}, ["speed_kmh"]),
    ({"speed_kmh": 600}, ["speed_kmh", "600"]),
    ({"speed_kmh": 80, "sped_kmh": 80}, ["unknown key 'sped_kmh'", "accepted speed_kmh, noise"]),
    ({"speed_kmh": 80, "noise": {"r": 0}}, ["noise of 'r' = 0", "accepted a standard deviation > 0 in deg/s"]),
    ({"speed_kmh": 80, "noise": {"r": -0.1}}, ["noise of 'r' = -0.1"]),
    ({"speed_kmh": 80, "noise": {"a_y": 0.1}}, ["noise of 'a_y': no such measured column"]),
    ({"speed_kmh": 80, "noise": [0.1]}, ["noise = [0.1]; accepted an object"]),
    ([80], ["a list; accepted a JSON object"]),
], ids=["missing speed", "speed 0", "speed 600", "unknown key", "noise 0", "noise < 0", "noise of no column",
        "noise not an object", "not an object"])
def test_bad_sidecar_names_the_sidecar(tmp_path, model, side, fragments):
    path = write_csv(tmp_path / "side.csv", HEADER, good_rows(), sidecar=side)
    _expect(path, model, str(path.with_suffix(".json")), *fragments)


def test_missing_speed_without_sidecar_names_the_table(tmp_path, model):
    path = write_csv(tmp_path / "alone.csv", HEADER, good_rows())
    msg = _expect(path, model, str(path), "speed_kmh is missing")
    assert msg.startswith(f"{path}: ") and "there is no sidecar alone.json beside the file" in msg
    _expect(path, model, str(path), "speed_kmh", speed_kmh=-5)


def test_sidecar_not_json(tmp_path, model):
    path = write_csv(tmp_path / "broken.csv", HEADER, good_rows())
    path.with_suffix(".json").write_text('{"speed_kmh": 80,')
    _expect(path, model, str(path.with_suffix(".json")), "not a readable JSON file", "accepted a JSON object")


def test_not_a_file_and_no_header(tmp_path, model):
    _expect(tmp_path / "absent.csv", model, "absent.csv", "cannot be read")
    _expect(tmp_path, model, str(tmp_path), "not a regular file")
    path = tmp_path / "empty.csv"
    path.write_text("# only a comment\n")
    _expect(path, model, str(path), "no header line")


@pytest.mark.parametrize("value, text", [(math.nan, "nan"), (None, "nan"), (math.inf, "inf")],
                         ids=["NaN", "null", "infinity"])
def test_parquet_bad_value_names_row(tmp_path, model, value, text):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    r = [0.0, 0.1, 0.2, value, 0.4]
    path = tmp_path / "bad.parquet"
    pq.write_table(pa.table({"t [s]": [0.0, 0.1, 0.2, 0.3, 0.4], "delta_f [deg]": [0.0] * 5,
                             "r [deg/s]": pa.array(r, pa.float64())}), path)
    path.with_suffix(".json").write_text(json.dumps(SIDECAR))
    _expect(path, model, str(path), "'r [deg/s]'", "row 3", text)


def test_parquet_time_errors_name_row_and_text_column(tmp_path, model):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    path = tmp_path / "t.parquet"
    path.with_suffix(".json").write_text(json.dumps(SIDECAR))
    pq.write_table(pa.table({"t [s]": [0.0, 0.1, 0.3, 0.2], "delta_f [deg]": [0.0] * 4, "r [deg/s]": [0.0] * 4}),
                   path)
    _expect(path, model, "'t [s]'", "row 3", "time 0.2 s after 0.3 s")
    pq.write_table(pa.table({"t [s]": [0.0, 0.1, 0.2], "delta_f [deg]": [0.0] * 3, "r [deg/s]": ["a", "b", "c"]}),
                   path)
    _expect(path, model, str(path), "'r [deg/s]'", "accepted numbers")
    path.write_bytes(b"not parquet at all")
    _expect(path, model, str(path), "not a readable Parquet file")


# ---- synthetic runs --------------------------------------------------------------------------------------------

def test_synthesize_is_seeded(model):
    plans = [plan({"r": 0.002, "a_y": 0.05}), plan({"beta": 0.001}, speed=100)]
    a = M.synthesize(model, TRUTH, plans, seed=7)
    b = M.synthesize(model, TRUTH, plans, seed=7)
    c = M.synthesize(model, TRUTH, plans, seed=8)
    for ra, rb, rc in zip(a, b, c):
        for ch in ra.channels:
            np.testing.assert_array_equal(ra.channels[ch], rb.channels[ch])
            # independent draws differ by sqrt(2) sigma on average: no sample may coincide
            assert np.all(ra.channels[ch] != rc.channels[ch])
    # one generator for all runs: the second run continues the stream instead of starting it again
    alone, = M.synthesize(model, TRUTH, plans[1:], seed=7)
    assert np.all(alone.channels["beta"] != a[1].channels["beta"])


def test_synthesized_noise_has_the_requested_level(model):
    sigma = {"r": 0.002, "a_y": 0.05, "beta": 0.001}
    long = M.Experiment.planned(80, STEP, t_end=100.0, sample_rate_hz=100, noise=sigma)
    run, = M.synthesize(model, TRUTH, [long], seed=11)
    clean, _ = M.predict(model, TRUTH, long)
    n = len(long.t)
    assert n == 10_001
    for c, s in sigma.items():
        e = run.channels[c] - clean[c]
        # sample sd of n normals: relative standard error 1/sqrt(2(n-1)) = 0.71 %; 4 of them is 2.8 %
        assert np.std(e, ddof=1) == pytest.approx(s, rel=4 / math.sqrt(2 * (n - 1)))
        assert abs(np.mean(e)) < 4 * s / math.sqrt(n)
        # white: lag-1 autocorrelation within 4 / sqrt(n) of 0
        assert abs(np.corrcoef(e[:-1], e[1:])[0, 1]) < 4 / math.sqrt(n)
    e_r, e_a = run.channels["r"] - clean["r"], run.channels["a_y"] - clean["a_y"]
    assert abs(np.corrcoef(e_r, e_a)[0, 1]) < 4 / math.sqrt(n)


def test_synthesize_noise_in_shown_units(model):
    e = M.Experiment.planned(80, STEP, t_end=2.0, sample_rate_hz=50, noise={"r": 0.1}, units={"r": "deg/s"})
    assert e.noise == {"r": pytest.approx(0.1 * DEG, rel=1e-15)}


def test_synthesize_without_noise_reproduces_simulate(model):
    tiny = 1e-300  # > 0 as required, and far below one ulp of any signal
    e = plan({"beta": tiny, "r": tiny, "a_y": tiny}, t_end=3.0, rate=100)
    run, = M.synthesize(model, TRUTH, [e], seed=0)
    sampled = Tabulated(e.t, STEP(e.t))
    res = fwsens.simulate(model, TRUTH, speed_kmh=80, steer=sampled, t=e.t, method="exact")
    # the same exact propagators on the same input table: equal to rounding
    for k, c in enumerate(("beta", "r")):
        scale = np.abs(res.states[:, k]).max()
        np.testing.assert_allclose(run.channels[c], res.states[:, k], rtol=0, atol=1e-12 * scale)
    # a_y = V (beta' + r) with beta' from the model's state equation at the sampled input
    V = 80 / 3.6
    beta_dot = np.array([model.f(z, TRUTH, speed_kmh=80, delta=d)[0] for z, d in zip(res.states, STEP(e.t))])
    a_y = V * (beta_dot + res.states[:, 1])
    np.testing.assert_allclose(run.channels["a_y"], a_y, rtol=0, atol=1e-10 * np.abs(a_y).max())
    assert np.abs(a_y).max() > 1.0  # a real signal, not zeros matching zeros


def test_synthesize_refuses_unknown_or_missing_noise(model):
    with pytest.raises(ValueError, match="has no channel 'yaw_rate'"):
        M.synthesize(model, TRUTH, [plan({"yaw_rate": 0.002})])
    with pytest.raises(ValueError, match=r"noise\['r'\] is None"):
        M.synthesize(model, TRUTH, [M.Experiment(80.0, STEP, np.linspace(0, 1, 11), {"r": None})])


@pytest.mark.parametrize("kwargs, text", [
    ({"sample_rate_hz": 0}, "sample_rate_hz"), ({"t_end": -1}, "t_end"), ({"t_end": 0.01}, "gives 2 samples"),
    ({"noise": {"r": 0}}, r"noise\['r'\]"), ({"noise": {}}, "no channel"),
])
def test_planned_refuses_bad_arguments(kwargs, text):
    args = {"t_end": 2.0, "sample_rate_hz": 100, "noise": {"r": 0.002}} | kwargs
    with pytest.raises(ValueError, match=text):
        M.Experiment.planned(80, STEP, **args)


def test_planned_samples(model):
    e = plan({"r": 0.002}, t_end=3.0, rate=100)
    assert len(e.t) == 301 and e.t[-1] == pytest.approx(3.0, abs=1e-15)
    np.testing.assert_array_equal(e.steer(e.t), STEP(e.t))


# ---- noise estimation -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("sigma", [1e-3, 0.05])
def test_estimate_noise_recovers_known_level(sigma):
    rng = np.random.default_rng(2)
    t = np.linspace(0.0, 10.0, 5001)
    smooth = 0.3 * np.sin(2 * np.pi * 0.5 * t) + 0.1 * t
    y = smooth + rng.normal(0.0, sigma, t.size)
    # the curvature of the signal adds (2 pi 0.5)^2 0.3 dt^2 ~ 4e-6 per second difference: negligible here;
    # the estimator's own relative standard error: the second differences have variance 6 sigma^2 and lag-1, -2
    # correlations -4/6, 1/6, so var(mean d^2) = 2 (36 + 2*16 + 2*1) sigma^4 / n and the sd of the estimate
    # is sqrt(140/36)/2 / sqrt(n) = 0.99 / sqrt(n) relative (1.4 % here); allow 5 of them
    assert M.estimate_noise(t, y) == pytest.approx(sigma, rel=5 * 0.99 / math.sqrt(t.size))
    assert M.estimate_noise(t, smooth) < 1e-5  # a smooth signal alone gives ~ its curvature, far below sigma


# ---- regressions (both were xfail until fixed in 6585b15) ----------------------------------------------------

def test_write_run_round_trips_a_dimensionless_output(tmp_path):
    """A dimensionless output (bicycle_transient's transfer_f, unit '-') is written as [-], not [rad]."""
    e = M.Experiment.planned(80, STEP, t_end=1.0, sample_rate_hz=50, noise={"r": 0.002, "transfer_f": 0.01})
    run, = M.synthesize("bicycle_transient", None, [e], seed=1)
    path = tmp_path / "transient.csv"
    M.write_run(run, path)
    assert "transfer_f [-]" in path.read_text().splitlines()[0]
    back = M.read_run(path, "bicycle_transient")
    np.testing.assert_array_equal(back.channels["transfer_f"], run.channels["transfer_f"])


def test_a_row_of_empty_cells_is_refused(tmp_path, model):
    """A line of empty cells (',,') is a row of missing values, refused with its line, not a blank line."""
    rows = good_rows()
    rows[3] = ["", "", ""]
    path = write_csv(tmp_path / "holes.csv", HEADER, rows, sidecar=SIDECAR)
    _expect(path, model, str(path), f"line {FIRST_DATA_LINE + 3}", "an empty cell")


# ---- what a newcomer ran into -------------------------------------------------------------------------------------

def test_sidecar_units_name_real_columns_and_agree_with_the_header(tmp_path, model):
    path = write_csv(tmp_path / "u.csv", ["t [s]", "delta_f [deg]", "r"], good_rows(),
                     sidecar={"speed_kmh": 80, "units": {"r": "deg/s"}})
    assert M.read_run(path, model).units == {"r": "deg/s"}
    path = write_csv(tmp_path / "typo.csv", ["t [s]", "delta_f [deg]", "r"], good_rows(),
                     sidecar={"speed_kmh": 80, "units": {"yawrate": "deg/s"}})
    _expect(path, model, "typo.json", "units of 'yawrate': no such column; accepted t, delta_f, r")
    path = write_csv(tmp_path / "both.csv", HEADER, good_rows(), sidecar={"speed_kmh": 80, "units": {"r": "rad/s"}})
    _expect(path, model, "both.json", "units of 'r' = 'rad/s', but the header says 'r [deg/s]'; accepted one unit")


def test_steering_ratio_where_the_run_is_named_and_only_with_a_wheel_angle(tmp_path, model):
    rows = good_rows()
    wheel = write_csv(tmp_path / "w.csv", ["t [s]", "steering_wheel [deg]", "r [deg/s]"], rows, sidecar=SIDECAR)
    _expect(wheel, model, "w.json", "steering_ratio is missing", "steering-wheel angle")
    run = M.read_run(wheel, model, steering_ratio=16)
    front = M.read_run(write_csv(tmp_path / "f.csv", HEADER, rows, sidecar=SIDECAR), model)
    np.testing.assert_allclose(run.steer(run.t), front.steer(front.t) / 16, rtol=1e-15)
    alone = write_csv(tmp_path / "alone.csv", ["t [s]", "steering_wheel [deg]", "r [deg/s]"], rows)
    with pytest.raises(M.DataError, match="there is no sidecar alone.json beside the file"):
        M.read_run(alone, model, speed_kmh=80)
    extra = write_csv(tmp_path / "x.csv", HEADER, rows, sidecar={"speed_kmh": 80, "steering_ratio": 16})
    _expect(extra, model, "x.json", "steering_ratio = 16, but the input 'delta_f [deg]' is the front wheel angle")


@pytest.mark.parametrize("sep, said", [(";", "';'"), ("\t", "a tab")])
def test_a_semicolon_or_tab_separated_file_says_so(tmp_path, model, sep, said):
    path = tmp_path / "eu.csv"
    path.write_text(sep.join(HEADER) + "\n" + "\n".join(sep.join(r) for r in good_rows()) + "\n")
    path.with_suffix(".json").write_text(json.dumps(SIDECAR))
    _expect(path, model, "eu.csv: line 1", f"separated by {said}; accepted comma-separated values")


def test_runs_have_a_one_line_repr(tmp_path, model):
    run = M.read_run(write_csv(tmp_path / "r.csv", HEADER, good_rows(), sidecar={"speed_kmh": 80, "noise": {"r": 0.1}}),
                     model)
    text = repr(run)
    assert "\n" not in text and text.startswith(f"<fwsens Run {tmp_path / 'r.csv'}, 80 km/h; 6 samples to 0.05 s")
    plan = M.Experiment.planned(60, STEP, t_end=1.0, sample_rate_hz=10, noise={"r": 0.002})
    assert repr(plan) == f"<fwsens Experiment 60 km/h, {STEP.describe()}; 11 samples to 1 s; channels r +-0.002 (SI)>"


def test_a_deeply_nested_sidecar_is_one_line(tmp_path, model):
    """json.loads of a nesting deeper than the interpreter's recursion raised RecursionError (issue 27)."""
    path = write_csv(tmp_path / "deep.csv", HEADER, good_rows())
    path.with_suffix(".json").write_text('{"speed_kmh": 80, "noise": ' + "[" * 100_000 + "]" * 100_000 + "}")
    _expect(path, model, str(path.with_suffix(".json")), "values nested 100001 deep", "nested at most 8 deep")
    path.with_suffix(".json").write_text('{"speed_kmh": 80, "units": {"r": "[[[[[[[[[[deg/s"}}')  # in a string
    _expect(path, model, "units of 'r' = '[[[[[[[[[[deg/s'")  # read, then refused for what it says
    path.with_suffix(".json").write_text(" " * (M.MAX_SIDECAR_BYTES + 1))
    _expect(path, model, "bytes; accepted a JSON object", f"of at most {M.MAX_SIDECAR_BYTES} bytes")


@pytest.mark.parametrize("where", ["comment", "data"])
def test_a_line_longer_than_the_limit_is_one_line(tmp_path, model, where):
    """A comment longer than csv's 128 KiB field limit is skipped like any comment; a data line beyond
    MAX_LINE_CHARS is refused naming its line (it raised _csv.Error: field larger than field limit)."""
    rows = good_rows()
    if where == "comment":
        path = write_csv(tmp_path / "c.csv", HEADER, rows, comment="# " + "x" * 200_000, sidecar=SIDECAR)
        assert len(M.read_run(path, model).t) == len(rows)
        path.write_text(path.read_text().replace("# x", '# "an open quote x', 1))  # no CSV inside a comment
        assert len(M.read_run(path, model).t) == len(rows)
    else:
        rows[2][2] = "1" + "0" * 200_000
        path = write_csv(tmp_path / "d.csv", HEADER, rows, sidecar=SIDECAR)
        _expect(path, model, str(path), f"line {FIRST_DATA_LINE + 2} has 200", f"accepted lines of at most "
                f"{M.MAX_LINE_CHARS}")


# ---- the fast reader ------------------------------------------------------------------------------------------

_BODY = "t [s],delta_f [deg],r [deg/s]\n0,0,0\n0.01,0.1,0.05\n0.02,0.2,1e-3\n0.03, 0.3 ,-0.02\n"


@pytest.mark.parametrize("text, fast", [
    ("# a comment\n\n" + _BODY, True),                       # comments and blank lines above the header
    (_BODY.rstrip("\n"), True),                              # no newline at the end
    ("\ufeff" + _BODY, True),                                # a byte-order mark
    (_BODY.replace("0.01,", "# 0.01,", 1), False),           # a comment among the rows: line numbers
    (_BODY + "\n0.04,0.4,0\n", False),                       # a blank line among the rows
    (_BODY.replace("\n", "\r\n"), True),                     # Windows line ends
    (_BODY.replace("\n", "\r"), False),                       # old Mac line ends
    (_BODY.replace("0.02,0.2", '"0.02",0.2', 1), False),     # a quoted cell
    (_BODY.replace("1e-3", "nan", 1), False),                # not finite
    (_BODY.replace("1e-3", "1_0", 1), False),                # Python's float() reads it, numpy's does not
    (_BODY.replace("0.02,0.2", "0.02,0.2,7", 1), False),     # a cell too many
    (_BODY.replace("r [deg/s]", "r [°/s]", 1), False),       # not ASCII
])
def test_the_fast_csv_reader_reads_what_the_checked_one_reads_or_leaves_it(tmp_path, text, fast):
    """(issue 27) numpy's C reader takes the common file; what it would read differently it leaves to the
    checked reader (None), so values, header and line numbers are always the checked reader's"""
    path = tmp_path / "run.csv"
    path.write_bytes(text.encode("utf-8"))
    got = M._read_csv_fast(path)
    assert (got is not None) == fast
    try:
        want = M._read_csv_checked(path)
    except M.DataError:
        assert got is None
        return
    if got is not None:
        assert got[0] == want[0] and np.array_equal(got[1], want[1]) and np.array_equal(got[2], want[2])
    both = M._read_csv(path)
    assert both[0] == want[0] and np.array_equal(both[1], want[1]) and np.array_equal(both[2], want[2])


def test_predict_for_some_design_variables_is_predict_for_all_of_them_cut(model):
    """predict(wrt=) gives the columns of the full sensitivities, in the order asked, states and outputs alike"""
    e = plan({"r": 0.1, "a_y": 0.05, "beta": 0.01})
    values, sens = M.predict(model, None, e)
    v2, s2 = M.predict(model, None, e, wrt=["lr", "Kf"])
    j = [model.parameter_names.index(n) for n in ("lr", "Kf")]
    for c in e.channel_names:
        assert np.array_equal(values[c], v2[c]) and np.array_equal(sens[c][:, j], s2[c])
    for bad in ("Kf", ["Kf", "nope"]):
        with pytest.raises(ValueError, match="wrt"):
            M.predict(model, None, e, wrt=bad)


def test_a_measured_steering_is_a_sampled_table(tmp_path, model):
    """read_run's steer is Tabulated(sampled=True): the integrators stop only at its ends"""
    run = M.read_run(write_csv(tmp_path / "run.csv", HEADER, good_rows(), sidecar=SIDECAR), model)
    assert run.steer.sampled and run.steer.hard_breakpoints().tolist() == [run.t[0], run.t[-1]]
