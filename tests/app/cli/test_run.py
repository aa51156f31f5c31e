"""`fwsens run CONFIG`: configs, presets, outputs, robustness (exit 2 + one line), determinism."""

from __future__ import annotations

import csv
import filecmp
import textwrap
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens.app.cli import main as cli
from fwsens.app.cli import run
from fwsens.app.io.config import ConfigError, load_config, load_presets
from tests.support import run_examples

BASE = """
model = "bicycle_fws"
[vehicle]
preset = "study"
m = 1650
[maneuver]
kind = "step"
steering_wheel_deg = 60
ratio = 15
[run]
speeds_kmh = [40, 80]
t_end = 3.0
n_out = 301
method = "cvodes"
design_variables = ["m", "Kf", "Kr"]
[output]
dir = "out"
formats = ["csv", "netcdf", "parquet", "png"]
"""


def write(tmp_path: Path, text: str, name: str = "run.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def rows(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    cfg = write(d, BASE)
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    return d / "out"


def test_outputs_written(done):
    names = {p.name for p in done.iterdir()}
    assert {"states.csv", "sensitivities.csv", "rankings.csv", "metrics.csv", "results.nc",
            "states.parquet", "sensitivities.parquet", "run.toml", "summary.txt", "figures"} <= names
    figs = sorted(p.name for p in (done / "figures").glob("*.png"))
    # 2 states + 2 x 3 selected sensitivities + 2 states x 2 speeds normalised
    assert len(figs) == 2 + 6 + 4


def test_tidy_csv_matches_simulation(done, model):
    sens = rows(done / "sensitivities.csv")
    assert list(sens[0]) == ["speed_kmh", "t", "state", "parameter", "sensitivity", "normalized"]
    sel = [r for r in sens if r["speed_kmh"] == "80.0" and r["state"] == "r" and r["parameter"] == "Kf"]
    got = np.array([float(r["sensitivity"]) for r in sel])
    p = dict(model.nominal, m=1650.0)
    ex = fwsens.simulate(model, p, speed_kmh=80, steer=fwsens.maneuvers.StepSteer(), method="exact")
    want = ex.sensitivity("r", "Kf")
    assert (np.abs(got - want) / (1e-10 + 1e-8 * np.abs(want))).max() < 5
    norm = np.array([float(r["normalized"]) for r in sel])
    np.testing.assert_allclose(norm, 0.01 * 40000.0 * got, rtol=1e-15)


def test_rankings_only_selected_variables(done):
    r = rows(done / "rankings.csv")
    assert {x["parameter"] for x in r} == {"m", "Kf", "Kr"}
    assert {x["criterion"] for x in r} == {"end", "peak", "rms"}  # no steady state for an arbitrary manoeuvre


def test_netcdf_and_parquet_round_trip(done):
    import pandas as pd
    import xarray as xr

    ds = xr.open_dataset(done / "results.nc", engine="scipy")
    assert dict(ds.sensitivities.sizes) == {"speed_kmh": 2, "time": 301, "state": 2, "parameter": 6}
    pq = pd.read_parquet(done / "sensitivities.parquet")
    sel = pq[(pq.speed_kmh == 40.0) & (pq.state == "beta") & (pq.parameter == "m")].sensitivity.to_numpy()
    np.testing.assert_array_equal(sel, ds.sensitivities.sel(speed_kmh=40.0, state="beta", parameter="m").values)
    assert "preset study" in ds.attrs["provenance"]


def test_metrics_have_derivatives(done):
    m = rows(done / "metrics.csv")
    metrics = {x["metric"] for x in m}
    assert {"yaw_rate_gain", "understeer_gradient"} <= metrics
    assert {x["parameter"] for x in m} == {"m", "I", "Kf", "Kr", "lf", "lr"}


@pytest.mark.slow
def test_same_config_gives_identical_files(tmp_path):
    cfg = write(tmp_path, BASE.replace('formats = ["csv", "netcdf", "parquet", "png"]',
                                       'formats = ["csv", "netcdf", "parquet", "png", "svg", "pdf"]'))
    assert cli.main(["run", str(cfg), "--quiet", "--out", str(tmp_path / "a")]) == 0
    assert cli.main(["run", str(cfg), "--quiet", "--out", str(tmp_path / "b")]) == 0
    cmp = filecmp.dircmp(tmp_path / "a", tmp_path / "b")

    def same(c):
        assert not c.diff_files and not c.left_only and not c.right_only, (c.diff_files, c.left_only)
        for sub in c.subdirs.values():
            same(sub)

    same(cmp)
    _, mismatch, errors = filecmp.cmpfiles(tmp_path / "a", tmp_path / "b", ["results.nc", "states.parquet"],
                                           shallow=False)
    assert not mismatch and not errors


def test_unstable_speed_warns_and_computes(tmp_path, capsys):
    text = BASE.replace('preset = "study"\nm = 1650', 'Kf = 80000\nKr = 20000\nlf = 1.5\nlr = 1.16')
    text = text.replace('formats = ["csv", "netcdf", "parquet", "png"]', 'formats = ["csv"]')
    cfg = write(tmp_path, text)
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "unstable at 80 km/h" in err and "unstable at 40 km/h" not in err
    summary = (tmp_path / "out" / "summary.txt").read_text()
    assert "UNSTABLE" in summary and "WARNING: the vehicle is unstable at 80 km/h" in summary
    assert "WARNING" in (tmp_path / "out" / "states.csv").read_text().splitlines()[4]


BAD = [
    ("colour = 'red'\n" + BASE, "unknown key 'colour'; accepted model, vehicle"),
    (BASE.replace('model = "bicycle_fws"', 'model = "truck"'),
     "model = 'truck' is unknown; accepted 'bicycle_4ws', 'bicycle_4ws_speed', 'bicycle_fws'"),
    (BASE.replace('preset = "study"', 'preset = "tank"'), "[vehicle] preset = 'tank' is unknown; accepted 'study'"),
    (BASE.replace("m = 1650", "m = -1650"), "[vehicle] m = -1650 is out of range; accepted (0, inf) kg\n"),
    (BASE.replace("m = 1650", 'mass = 1650'), "[vehicle] unknown key 'mass'; accepted preset, m, I"),
    (BASE.replace("m = 1650", "V = 20"), "[vehicle] V: the speed is set by [run] speeds_kmh"),
    (BASE.replace("t_end = 3.0", 't_end = "five"'),
     "[run] t_end = 'five' is not a number; accepted (0, 3600] s\n"),
    (BASE.replace("t_end = 3.0", "t_end = inf"), "[run] t_end = inf is out of range"),
    (BASE.replace("t_end = 3.0", "t_end = nan"), "[run] t_end = nan is out of range"),
    (BASE.replace("n_out = 301", "n_out = 1"), "[run] n_out = 1 is out of range; accepted an integer in [2,"),
    (BASE.replace("n_out = 301", "n_out = 3.5"),
     "[run] n_out = 3.5 is not an integer; accepted an integer in [2, 1000000]\n"),
    (BASE.replace("speeds_kmh = [40, 80]", "speeds_kmh = [40, 0]"), "speeds_kmh[1] = 0 is out of range"),
    (BASE.replace("speeds_kmh = [40, 80]", "speeds_kmh = {start = 20, stop = 10, step = 5}"),
     "stop = 10.0; accepted a speed >= start = 20 km/h"),
    (BASE.replace("speeds_kmh = [40, 80]", "speeds_kmh = [40, 600]"),
     "[run] speeds_kmh[1] = 600 is out of range; accepted (0, 540] km/h\n"),      # the model's V gives the range
    (BASE.replace("speeds_kmh = [40, 80]", "speeds_kmh = [40, true]"),
     "[run] speeds_kmh[1] = True is not a number; accepted (0, 540] km/h\n"),
    (BASE.replace("speeds_kmh = [40, 80]", "speeds_kmh = {start = 20, stop = 600, step = 5}"),
     "[run] speeds_kmh stop = 600 is out of range; accepted (0, 540] km/h\n"),
    (BASE.replace("[run]", "[run]\nrtol = -1"), "[run] rtol = -1 is out of range; accepted [0, 1)\n"),
    (BASE.replace("[run]", "[run]\nrtol = 0\natol = 0"), "[run] rtol and atol are both 0; accepted: at least one in"),
    (BASE.replace('preset = "study"', "preset = 3"), "[vehicle] preset = 3 is unknown; accepted 'study'"),
    (BASE.replace('method = "cvodes"', 'method = "euler"'),
     "[run] method = 'euler' is unknown; accepted 'cvodes', 'cvodes-sens'"),
    (BASE.replace('["m", "Kf", "Kr"]', '["m", "Cf"]'),
     "[run] design_variables[1] = 'Cf' is unknown; accepted 'm', 'I'"),
    (BASE.replace('"csv", "netcdf"', '"csv", "xlsx"'),
     "[output] formats[1] = 'xlsx' is unknown; accepted 'csv', 'netcdf'"),
    (BASE.replace('kind = "step"', 'kind = "slalom"'), "[maneuver]"),
    (BASE.replace('kind = "step"\nsteering_wheel_deg = 60\nratio = 15', 'kind = "table"\nfile = "missing.csv"'),
     "missing.csv"),
    (BASE.replace("[run]", "[run]\nspeed = 3"), "[run] unknown key 'speed'; accepted speeds_kmh"),
    ("model = [1\n", "not valid TOML"),
]


@pytest.mark.parametrize("text, match", BAD, ids=[f"bad{k}" for k in range(len(BAD))])
def test_bad_config_exits_2_with_one_line(tmp_path, capsys, text, match):
    cfg = write(tmp_path, text)
    assert cli.main(["run", str(cfg), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert match in err, err
    assert err.count("\n") == 1 and err.startswith("fwsens: error: ")
    assert not (tmp_path / "out").exists()


def test_unreadable_config(tmp_path, capsys):
    assert cli.main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_existing_output_needs_force(tmp_path, capsys):
    cfg = write(tmp_path, BASE.replace('["csv", "netcdf", "parquet", "png"]', '["csv"]'))
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "mine.txt").write_text("keep")
    assert cli.main(["run", str(cfg), "--quiet"]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert (tmp_path / "out" / "mine.txt").read_text() == "keep"
    # --force replaces only directories fwsens wrote: this one is somebody's
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 2
    assert "was not written by fwsens" in capsys.readouterr().err
    assert (tmp_path / "out" / "mine.txt").read_text() == "keep"
    (tmp_path / "out" / "mine.txt").unlink()
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 0  # empty: fine
    (tmp_path / "out" / "stale.csv").write_text("old")
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 0  # fwsens-written: replaced
    assert not (tmp_path / "out" / "stale.csv").exists() and (tmp_path / "out" / "states.csv").exists()


def test_output_into_current_directory_is_refused(tmp_path, monkeypatch, capsys):
    cfg = write(tmp_path, BASE.replace('["csv", "netcdf", "parquet", "png"]', '["csv"]'))
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", str(cfg), "--quiet", "--force", "--out", "."]) == 2
    assert "is the current directory" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.toml"]


def test_failed_run_leaves_no_directory(tmp_path, monkeypatch, capsys):
    cfg = write(tmp_path, BASE)

    def boom(*a, **k):
        raise fwsens.SolverError("CVODES CVode failed at t=0.1 with CV_TOO_MUCH_WORK: test")

    monkeypatch.setattr(run, "write_outputs", boom)
    assert cli.main(["run", str(cfg), "--quiet"]) == 1
    assert "CV_TOO_MUCH_WORK" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.toml"]


def test_presets_are_sourced_and_loadable(model):
    presets = load_presets()
    assert "study" in presets and len(presets) >= 4
    for name, p in presets.items():
        assert p["source"] and p["description"]
        b = model.params_vector({k: v for k, v in p.items() if k in model.parameter_names})
        assert np.all(b > 0), name
    assert {k: presets["study"][k] for k in model.parameter_names} == model.nominal


def test_load_config_defaults(tmp_path):
    cfg = load_config(write(tmp_path, 'model = "bicycle_fws"\n'))
    # [run] method defaults to auto, which resolves to exact for the linear model
    assert cfg.speeds_kmh == (20.0, 40.0, 60.0, 80.0, 100.0, 120.0) and cfg.method == "exact"
    assert cfg.params == fwsens.load_model("bicycle_fws").nominal
    assert cfg.out_dir == tmp_path / "out"
    with pytest.raises(ConfigError):
        load_config(write(tmp_path, "[run]\nrtol = -1\n", "x.toml"))


def test_dataset_api(model):
    from fwsens.simulation.results import to_dataset

    runs = [fwsens.simulate(model, speed_kmh=v, steer=fwsens.maneuvers.StepSteer(), method="exact") for v in (20, 60)]
    ds = to_dataset(runs)
    assert ds.normalized.dims == ("speed_kmh", "time", "state", "parameter")
    np.testing.assert_array_equal(ds.sensitivities.sel(speed_kmh=60).values, runs[1].sensitivities)
    with pytest.raises(ValueError, match="share the vehicle"):
        to_dataset([runs[0], fwsens.simulate(model, {"m": 1000}, speed_kmh=20, steer=fwsens.maneuvers.StepSteer(),
                                             method="exact")])


EXAMPLES = run_examples()


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_shipped_examples_run(tmp_path, example):
    cfg = load_config(example)
    assert cli.main(["run", str(example), "--quiet", "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "summary.txt").read_text().count("km/h") >= 1
    assert len(list((tmp_path / "o" / "figures").glob("*.png"))) >= 2 + 2 * len(cfg.speeds_kmh)


def test_progress_counts_every_step(tmp_path):
    cfg = load_config(write(tmp_path, BASE))
    outcome = run.execute(cfg)
    assert run.planned_steps(cfg) == len(cfg.speeds_kmh) + len(run._figures(outcome))


def test_copied_config_is_the_one_that_ran(tmp_path, monkeypatch):
    cfg = write(tmp_path, BASE.replace('["csv", "netcdf", "parquet", "png"]', '["csv"]'))
    original = cfg.read_text()
    real = run.write_outputs

    def edited_meanwhile(outcome, directory, progress=None):
        cfg.write_text(original.replace("m = 1650", "m = 1800"))
        return real(outcome, directory, progress)

    monkeypatch.setattr(run, "write_outputs", edited_meanwhile)
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    assert (tmp_path / "out" / "run.toml").read_text() == original


def test_a_run_warns_once_each_about_an_implausible_value_and_an_unstable_speed(tmp_path, capsys):
    """lf = 120 (centimetres typed as metres) ran with exit 0 and no word (issue 26); an unstable speed was warned
    about twice, once in the API's words wrapped as '... run warned (UnstableRunWarning)' and once in the CLI's."""
    cfg = write(tmp_path, textwrap.dedent("""\
        model = "bicycle_fws"
        [vehicle]
        lf = 1.65
        lr = 1.01
        Kf = 30000
        Kr = 40000
        I = 2100
        [maneuver]
        kind = "step"
        steering_wheel_deg = 10
        ratio = 15
        [run]
        speeds_kmh = [60, 140]
        t_end = 1.0
        method = "exact"
        """))
    assert cli.main(["run", str(cfg), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "UnstableRunWarning" not in err and err.count("is unstable at 140 km/h") == 1, err
    implausible = cfg.read_text().replace("lf = 1.65", "lf = 120")
    cfg.write_text(implausible)
    assert cli.main(["run", str(cfg), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    err = capsys.readouterr().err
    line = "[vehicle] lf = 120 m is far above a length of any road vehicle (plausible 0.001 .. 50 m); results " \
           "computed anyway"
    assert err.count(line) == 1 and "ImplausibleValueWarning" not in err, err
    assert f"# WARNING: {line}" in (tmp_path / "b" / "states.csv").read_text()  # in every file's header
