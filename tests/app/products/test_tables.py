"""Products computed once (fwsens.products) and read, never recomputed, by the writers of run, study and freq."""

from __future__ import annotations

import csv
import math
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import fwsens
from fwsens.analysis import histories as analysis
from fwsens.analysis import metrics
from fwsens.app.cli import run
from fwsens.app.cli.freq import write_frequency
from fwsens.app.io import outputs
from fwsens.app.io.config import load_config
from fwsens.app.products import tables as products
from fwsens.app.study import report, study
from fwsens.model.inputs import StepSteer
from fwsens.provenance import Provenance
from fwsens.units import DEG

STEER = StepSteer(steering_wheel_deg=60, ratio=15)
SPEEDS = (40.0, 80.0)

CONFIG = """
model = "bicycle_fws"
[maneuver]
kind = "step"
steering_wheel_deg = 60
ratio = 15
[run]
speeds_kmh = [40, 80]
t_end = 3.0
n_out = 301
method = "exact"
[output]
formats = ["csv", "parquet", "png"]
"""


@pytest.fixture(scope="module")
def runs(model) -> dict[float, fwsens.Result]:
    return {v: fwsens.simulate(model, speed_kmh=v, steer=STEER, method="exact") for v in SPEEDS}


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "car.toml"
    path.write_text(textwrap.dedent(CONFIG))
    return load_config(path)


def read_rows(path: Path) -> list[list[str]]:
    with open(path) as fh:
        return list(csv.reader(line for line in fh if not line.startswith("#")))


def count_calls(monkeypatch, module, name: str) -> list[int]:
    calls = [0]
    original = getattr(module, name)

    def counted(*args, **kwargs):
        calls[0] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, counted)
    return calls


def forbid(monkeypatch, module, name: str) -> None:
    def refused(*args, **kwargs):
        raise AssertionError(f"{module.__name__}.{name} called while writing")

    monkeypatch.setattr(module, name, refused)


# ---- computed once, only formatted afterwards -----------------------------------------------------------
def test_run_computes_rankings_once_and_writers_only_format(config, monkeypatch, tmp_path):
    calls = count_calls(monkeypatch, products, "rankings")
    out = run.execute(config)
    assert calls[0] == 1
    for name in ("rank", "events", "criterion_value"):
        forbid(monkeypatch, analysis, name)
    forbid(monkeypatch, run, "simulate")
    run.write_outputs(out, tmp_path)
    run.summary_lines(out)
    assert calls[0] == 1
    written = read_rows(tmp_path / "rankings.csv")
    assert written[0] == list(products.RANKING_COLUMNS)
    # no steady state is given in fwsens run (any manoeuvre): every criterion but "settled"
    assert len(written) - 1 == len(out.rankings) == len(SPEEDS) * 2 * (len(analysis.CRITERIA) - 1) * 6
    assert [float(x) for x in next(zip(*written[1:]))] == out.rankings.speed_kmh.tolist()
    assert pd.read_parquet(tmp_path / "rankings.parquet").equals(out.rankings)


def test_study_computes_everything_before_the_report(monkeypatch, tmp_path):
    calls = count_calls(monkeypatch, products, "rankings")
    sweeps = count_calls(monkeypatch, study, "simulate_batch")
    done = study.run(method="exact", speeds=SPEEDS, sweep_step_kmh=10.0, replays=())
    assert calls[0] == 1 and sweeps[0] == 1
    assert done.derived.sweep_speeds.tolist() == [40.0, 50.0, 60.0, 70.0, 80.0]
    for name in ("rank", "events", "criterion_value", "zero_points"):
        forbid(monkeypatch, analysis, name)
    for name in ("simulate", "simulate_batch"):
        forbid(monkeypatch, study, name)
    report.write_study(done, tmp_path, "png")
    assert calls[0] == 1
    text = (tmp_path / "report.md").read_text()
    assert "Fine sweep 40-80 km/h in steps of 10 km/h" in text
    r = done.derived.rankings
    (top,) = r[(r.speed_kmh == 80.0) & (r.state == "r") & (r.criterion == "peak") & (r["rank"] == 1)].itertuples()
    block = text.split("r at 80 km/h (Fig. 19), in deg/s:")[1]
    first = next(line for line in block.splitlines() if line.startswith("| 1 |"))
    assert first.split(" | ")[3] == f"{top.parameter} ({top.value / DEG:+.4g})"  # rank, settled, end, peak, rms
    assert len(read_rows(tmp_path / "events.csv")) - 1 == len(done.derived.events)
    assert len(read_rows(tmp_path / "claims.csv")) - 1 == 51


def test_run_and_study_rank_with_the_same_function(config, model):
    out = run.execute(config)
    done = study.run_study(method="exact", speeds=SPEEDS, sweep_step_kmh=None)
    # the same vehicle, input and backend: one ranking routine gives one table
    # (the study also ranks the settled values: it knows the steady state of its step)
    pd.testing.assert_frame_equal(out.rankings, done.rankings[done.rankings.criterion != "settled"]
                                  .reset_index(drop=True))
    assert done.sweep_speeds.size == 0 and done.rank_changes == ()


# ---- tidy tables ----------------------------------------------------------------------------------------
def test_sensitivities_table_is_the_result_reshaped(runs, nominal):
    tab = products.sensitivities_table(runs)
    assert list(tab.columns) == ["speed_kmh", "t", "state", "parameter", "sensitivity", "normalized"]
    assert len(tab) == len(SPEEDS) * 301 * 2 * 6
    sel = tab[(tab.speed_kmh == 80.0) & (tab.state == "r") & (tab.parameter == "Kf")]
    np.testing.assert_array_equal(sel.t.to_numpy(), runs[80.0].t)
    np.testing.assert_array_equal(sel.sensitivity.to_numpy(), runs[80.0].sensitivity("r", "Kf"))
    np.testing.assert_array_equal(sel.normalized.to_numpy(), 0.01 * runs[80.0].sensitivity("r", "Kf") * nominal[2])
    # file order: speed, state, parameter, time
    assert tab.iloc[301][["state", "parameter"]].tolist() == ["beta", "I"]


def test_states_and_timeseries_tables(runs, model):
    st = products.states_table(runs)
    sel = st[(st.speed_kmh == 40.0) & (st.state == "beta")]
    np.testing.assert_array_equal(sel.value.to_numpy(), runs[40.0].state("beta"))
    ts = products.timeseries_table(runs)
    assert list(ts.columns) == ["speed_kmh", "t", *model.coupled_names]
    np.testing.assert_array_equal(ts[ts.speed_kmh == 80.0].iloc[:, 2:].to_numpy(), runs[80.0].coupled)


def test_rankings_of_selected_design_variables(runs):
    rk = products.rankings(runs, ["m", "Kr"])
    assert set(rk.parameter) == {"m", "Kr"}
    sel = rk[(rk.speed_kmh == 40.0) & (rk.state == "beta") & (rk.criterion == "end")]
    assert sel["rank"].tolist() == [1, 2]
    norm = runs[40.0].normalized()[-1, 0]
    want = sorted([("m", norm[0]), ("Kr", norm[3])], key=lambda x: -abs(x[1]))
    assert list(zip(sel.parameter, sel.value)) == want


def test_events_measure_settling_against_the_steady_state_where_given(runs, model):
    y_ss = metrics.coupled_steady_state(model, None, 80.0, STEER.front_wheel_rad)
    with_ss = products.events(runs, {80.0: y_ss})
    without = products.events(runs)

    def settling(frame, speed, quantity):
        sel = frame[(frame.speed_kmh == speed) & (frame.quantity == quantity) & (frame.kind == "settling")]
        (row,) = sel.itertuples()
        return row

    assert settling(with_ss, 80.0, "r").value == y_ss[1]
    assert settling(without, 80.0, "r").value == runs[80.0].state("r")[-1]
    assert settling(with_ss, 40.0, "r").value == settling(without, 40.0, "r").value  # no steady state given at 40
    assert set(with_ss.kind) == {"zero", "peak", "hump", "overshoot", "settling"}


def test_metrics_skip_speeds_and_report_failures(model):
    zero = StepSteer(steering_wheel_deg=0.0)
    res = {v: fwsens.simulate(model, speed_kmh=v, steer=zero, method="exact") for v in SPEEDS}
    frame, warnings = products.metrics(res, step=True, skip=[40.0])
    assert list(frame.columns) == list(products.METRIC_COLUMNS)
    assert set(frame.speed_kmh) == {80.0}
    # the transient metrics need a non-zero step; the steady-state ones and ISO 7401's frequency measures are there
    iso = {f"iso7401_{k}" for k in ("gain_0hz", "gain_1hz", "wheel_gain_0hz", "wheel_gain_1hz", "phase_lag_1hz",
                                      "resonance_frequency", "peak_ratio", "bandwidth_3db")}
    assert set(frame.metric) == set(metrics.STEADY_METRICS) | iso
    assert list(warnings) == [80.0] and "steady state of r is 0" in warnings[80.0][0]
    nonlinear = {40.0: fwsens.simulate("bicycle_nonlinear", speed_kmh=40.0, steer=STEER, method="cvodes")}
    frame, warnings = products.metrics(nonlinear, step=True)
    assert frame.empty and list(frame.columns) == list(products.METRIC_COLUMNS) and warnings == {}


# ---- provenance and figures -----------------------------------------------------------------------------
def test_provenance_lines_order():
    p = Provenance("fwsens x", ("model m", "units SI"), ("unstable at 80 km/h",))
    assert p.lines("note") == ["fwsens x", "model m", "units SI", "WARNING: unstable at 80 km/h", "note"]
    assert p.text() == "fwsens x\nmodel m\nunits SI\nWARNING: unstable at 80 km/h"


def test_study_provenance_marks_a_replay_first(model):
    p = study.provenance(model, "cvodes", 1e-8, 1e-10, "A.5")
    assert p.title.endswith("study reproduction, AS PRINTED replay of Eq. (A.5)")
    assert p.lines()[1].startswith("WARNING: computed with the study's printed Eq. (A.5)")
    assert not any("WARNING" in x for x in study.provenance(model, "cvodes", 1e-8, 1e-10).lines())


def test_study_figures_keep_their_numbers(runs):
    specs = study.figure_specs(runs)
    assert [s.number for s in specs] == list(range(2, 20))
    assert specs[0].filename == "fig02_beta" and specs[-1].filename == "fig19_normalized_r_80kmh"
    assert specs[2].ylabel == "dbeta/dm [deg/kg]" and specs[3].short == "dr/dm"
    # without 40 km/h there are no Figs. 16 and 17; 18 and 19 keep their numbers
    only80 = study.figure_specs({80.0: runs[80.0]})
    assert [s.number for s in only80][-2:] == [18, 19]
    # in the display unit, deg/s
    np.testing.assert_array_equal(specs[1].curves["80 km/h"][0], runs[80.0].state("r") * (1 / DEG))


def test_run_figures_numbered_on_with_the_selected_variables(runs):
    specs = products.figure_specs(runs, parameters=["Kf"])
    assert [s.number for s in specs] == list(range(1, 2 + 2 + 2 * len(SPEEDS) + 1))
    assert [s.slug for s in specs[2:4]] == ["dbeta_dKf", "dr_dKf"]
    assert specs[2].ylabel == "dbeta/dKf [deg / (N/rad)]"
    assert [s.slug for s in specs[4:]] == ["normalized_beta_40kmh", "normalized_r_40kmh", "normalized_beta_80kmh",
                                           "normalized_r_80kmh"]
    assert list(specs[-1].curves) == ["Kf"]


# ---- formatters -----------------------------------------------------------------------------------------
def test_write_table_is_bit_exact(tmp_path):
    frame = pd.DataFrame({"a": [0.1, 1 / 3, math.nan], "n": [1, 2, 3], "s": ["x", "y", "z"]})
    outputs.write_table(tmp_path / "t.csv", frame, ["first", "second"])
    text = (tmp_path / "t.csv").read_text()
    assert text.startswith("# first\n# second\na,n,s\n0.1,1,x\n")
    rows = read_rows(tmp_path / "t.csv")
    assert float(rows[2][0]) == 1 / 3 and rows[3] == ["nan", "3", "z"]


def test_text_and_markdown_tables():
    assert outputs.text_table(["a", "bb"], [["ccc", "d"]]) == ["a    bb", "ccc  d"]
    assert outputs.markdown_table(["a", "b"], [[1, "x"]]) == "| a | b |\n|---|---|\n| 1 | x |"


def test_frequency_products_and_writer(model, tmp_path):
    from fwsens.analysis.frequency import frequency_products, frequency_response

    omega = np.array([0.0, 1.0, 10.0])
    fp = frequency_products(model, None, [60.0], omega)
    fr = frequency_response(model, None, 60.0, omega)
    sel = fp.table[(fp.table.output == "r") & (fp.table.parameter == "lr")]
    np.testing.assert_array_equal(sel.magnitude.to_numpy(), fr.magnitude[:, 1])
    np.testing.assert_array_equal(sel.d_phase.to_numpy(), fr.d_phase[:, 1, 5])
    assert len(fp.resonance) == 6 and fp.resonance.parameter.tolist() == list(model.parameter_names)
    files = write_frequency(tmp_path, fp, "svg")
    assert files == ["bode_60kmh.svg", "frequency.csv", "resonance.csv"]
    assert len(read_rows(tmp_path / "frequency.csv")) == 1 + 3 * 3 * 6
