"""``fwsens synth`` and ``fwsens fit``: the whole path from a synth.toml to a fit report, and bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fwsens.app.cli import fit as fitting
from fwsens.app.cli import texts
from fwsens.app.cli.main import main
from tests.support import ROOT

EXAMPLE = ROOT / "examples" / "synth.toml"


@pytest.fixture(scope="module")
def synthesized(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("synth")
    (d / "synth.toml").write_text(EXAMPLE.read_text())  # the example, so that it stays working
    assert main(["synth", str(d / "synth.toml"), "--quiet"]) == 0
    return d / "synth-out"


def test_synth_writes_runs_truth_and_a_fit_config(synthesized: Path) -> None:
    names = sorted(p.name for p in synthesized.iterdir() if p.name != ".fwsens-output")  # the marker of fwsens
    assert names == ["fit.toml", "run-1.csv", "run-1.json", "run-2.csv", "run-2.json", "synth.toml", "truth.json"]
    truth = json.loads((synthesized / "truth.json").read_text())
    assert truth["params"]["Kf"] == 42000 and truth["seed"] == 4
    side = json.loads((synthesized / "run-2.json").read_text())
    assert side["speed_kmh"] == 100 and side["noise"] == {"r": 0.1, "a_y": 0.05}
    frame = pd.read_csv(synthesized / "run-1.csv", comment="#")
    assert list(frame.columns) == ["t [s]", "delta_f [deg]", "r [deg/s]", "a_y [m/s^2]"]
    assert len(frame) == 151 and frame["t [s]"].iloc[-1] == 3.0
    # the steering is the manoeuvre's: 30 deg / 16 at the front wheels once the ramp is done
    assert frame["delta_f [deg]"].iloc[-1] == pytest.approx(30 / 16, abs=1e-12)


def test_fit_recovers_the_truth_and_writes_its_report(synthesized: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fit", str(synthesized / "fit.toml")]) == 0
    captured = capsys.readouterr()
    printed = captured.out
    assert "range of validity" not in captured.err  # both runs inside the linear range: no warning
    assert "Kf [N/rad]" in printed and "model solves" in printed
    out = synthesized / "fit-out"
    for name in ("estimates.csv", "covariance.csv", "correlation.csv", "residuals.csv", "channels.csv",
                 "profiles.csv", "identifiability.txt", "summary.md", "fit.toml", "figures/fit_run-1.png",
                 "figures/fit_run-2.png", "figures/correlation.png", "figures/profile_Kr.png"):
        assert (out / name).is_file(), name
    truth = json.loads((synthesized / "truth.json").read_text())["params"]
    est = pd.read_csv(out / "estimates.csv", comment="#").set_index("parameter")
    assert list(est.index) == ["I", "Kf", "Kr", "lf", "lr"]
    for n, row in est.iterrows():
        assert row.ci_lower < truth[n] < row.ci_upper, n  # seeded: this dataset covers every variable
        assert row.profile_lower < truth["Kr"] < row.profile_upper if n == "Kr" else math.isnan(row.profile_lower)
    corr = pd.read_csv(out / "correlation.csv", comment="#").set_index("parameter")
    np.testing.assert_allclose(corr.values.diagonal(), 1.0, rtol=1e-12)
    assert (abs(corr.values) <= 1 + 1e-12).all()
    res = pd.read_csv(out / "residuals.csv", comment="#")
    assert len(res) == 2 * 2 * 151
    np.testing.assert_allclose(res.residual, res.fitted - res.measured, rtol=0, atol=1e-15)
    # given noise: the normalized residuals are unit-variance white noise when the model is right
    assert res.normalized.std() == pytest.approx(1.0, abs=0.1)
    summary = (out / "summary.md").read_text()
    assert "every free design variable (I, Kf, Kr, lf, lr) is identifiable" in summary
    assert "| Kr | N/rad |" in summary


def _fit_file(d: Path, free: str, data: str = 'file = "run-1.csv"', extra: str = "") -> Path:
    p = d / "bad-fit.toml"
    p.write_text(f'model = "bicycle_fws"\n[fit]\nfree = {free}\n{extra}\n[[data]]\n{data}\n')
    return p


def test_an_unidentifiable_fit_is_refused_with_the_combination(synthesized: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    p = _fit_file(synthesized, '["m", "I", "Kf", "Kr", "lf", "lr"]')
    assert main(["fit", str(p), "--out", str(synthesized / "never")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "m, I, Kf and Kr scaled together" in err and "Fix one of m, I, Kf or Kr" in err
    assert not (synthesized / "never").exists()


@pytest.mark.parametrize(("table", "expected"), [
    ("t [s],delta_f [deg],r [deg/s]\n0,0,0\n0.1,1,1\n0.05,1,1\n", ["bad.csv", "column 't [s]'", "line 4",
                                                                    "strictly increasing"]),
    ("t [s],delta_f [deg],r [deg/s]\n0,0,0\n0.1,1,\n0.2,1,1\n", ["bad.csv", "column 'r [deg/s]'", "line 3",
                                                                  "not a number"]),
    ("t [s],delta_f [deg],r [deg/s]\n0,0,0\n0.1,1,nan\n0.2,1,1\n", ["column 'r [deg/s]'", "line 3", "finite"]),
    ("t [s],delta_f [deg],r [m/s^2]\n0,0,0\n0.1,1,1\n0.2,1,1\n", ["column 'r [m/s^2]'", "does not fit r",
                                                                   "rad/s, deg/s"]),
    ("t [s],delta_f [deg],roll_rate [deg/s]\n0,0,0\n0.1,1,1\n0.2,1,1\n", ["column 'roll_rate [deg/s]'",
                                                                           "cannot produce 'roll_rate'"]),
    ("t [s],delta_f [deg]\n0,0\n0.1,1\n0.2,1\n", ["bad.csv", "no measured channel"]),
])
def test_bad_data_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], table: str,
                                        expected: list[str]) -> None:
    (tmp_path / "bad.csv").write_text(table)
    p = _fit_file(tmp_path, '["Kf"]', 'file = "bad.csv"\nspeed_kmh = 80\nnoise = { r = 0.1 }')
    assert main(["fit", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for text in expected:
        assert text in err, (text, err)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("body", "expected"), [
    ('model = "bicycle_fws"\n[fit]\nfree = ["Q"]\n[[data]]\nfile = "run-1.csv"\n', ["[fit] free[0] = 'Q'", "'Kf'"]),
    ('model = "bicycle_fws"\n[fit]\nfree = ["Kf"]\n', ["[[data]] is missing"]),
    ('model = "bicycle_fws"\n[fit]\nfree = ["Kf"]\nbounds = { Kf = [50000, 60000] }\n[[data]]\nfile = "run-1.csv"\n',
     ["[fit] bounds Kf = [50000, 60000]", "containing the start Kf = 40000"]),
    ('model = "bicycle_fws"\n[fit]\nfree = ["Kf"]\nconfidence = 1.5\n[[data]]\nfile = "run-1.csv"\n',
     ["[fit] confidence = 1.5", "[0.5, 1)"]),
    ('model = "bicycle_fws"\n[fit]\nfree = ["Kf"]\n[[data]]\nfile = "nowhere.csv"\n',
     ["nowhere.csv", "cannot be read"]),
    ('model = "bicycle_fws"\n[fit]\nfree = ["Kf"]\n[[data]]\nfile = "run-1.csv"\nspeed_kmh = 70\n',
     ["run-1.json: speed_kmh = 60.0, but 70", "one value"]),
    ('model = "bicycle_fws"\n[fit]\nfree = ["Kf"]\n[design]\ncriterion = "target"\ncandidates = [{ speed_kmh = 50 }]\n'
     '[[data]]\nfile = "run-1.csv"\n', ["[design] target is missing"]),
])
def test_bad_fit_configs_exit_2_naming_the_field(synthesized: Path, capsys: pytest.CaptureFixture[str], body: str,
                                                 expected: list[str]) -> None:
    p = synthesized / "bad-config.toml"
    p.write_text(body)
    assert main(["fit", str(p), "--out", str(synthesized / "never")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "bad-config.toml" in err or "nowhere.csv" in err or "run-1.json" in err
    for text in expected:
        assert text in err, (text, err)


def test_design_ranks_candidates_and_never_widens_an_interval(synthesized: Path) -> None:
    body = (synthesized / "fit.toml").read_text().replace('profile = ["Kr"]\n', "") + (
        '\n[design]\ncriterion = "target"\ntarget = "Kr"\ncandidates = [{ speed_kmh = 40 }, { speed_kmh = 120, '
        'maneuver = { kind = "sine", steering_wheel_deg = 30, ratio = 16, frequency_hz = 1.0 } }]\n')
    p = synthesized / "design.toml"
    p.write_text(body.replace('dir = "fit-out"', 'dir = "design-out"'))
    cfg = fitting.load_fit_config(p)
    outcome = fitting.execute_fit(cfg)
    frame = fitting.design_table(outcome, cfg)
    now = frame.iloc[0]
    widths = frame.iloc[1:]
    assert list(widths["rank"]) == [1, 2]
    assert widths["half_width_Kr"].is_monotonic_increasing  # best first by the target's interval
    for n in outcome.fit.free:
        assert (widths[f"half_width_{n}"] <= now[f"half_width_{n}"] * (1 + 1e-9)).all(), n


@pytest.mark.parametrize(("body", "expected"), [
    ('model = "bicycle_fws"\n[synth]\nchannels = { roll = { noise = 1 } }\n[[run]]\nspeed_kmh = 80\n',
     ["[synth] channels 'roll'", "cannot produce it"]),
    ('model = "bicycle_fws"\n[synth]\nchannels = { r = { noise = 0.1, unit = "m/s^2" } }\n[[run]]\nspeed_kmh = 80\n',
     ["[synth] channels.r unit = 'm/s^2'", "'rad/s'"]),
    ('model = "bicycle_fws"\n[synth]\nchannels = { r = { noise = -1 } }\n[[run]]\nspeed_kmh = 80\n',
     ["[synth] channels.r noise = -1", "(0, inf)"]),
    ('model = "bicycle_fws"\n[synth]\nsample_rate_hz = 0\n[[run]]\nspeed_kmh = 80\n', ["sample_rate_hz = 0"]),
    ('model = "bicycle_fws"\n[[run]]\nspeed_kmh = 0\n', ["[[run]] 1 speed_kmh = 0", "km/h"]),
    ('model = "bicycle_fws"\n', ["[[run]] is missing"]),
])
def test_bad_synth_configs_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], body: str,
                                  expected: list[str]) -> None:
    p = tmp_path / "s.toml"
    p.write_text(body)
    assert main(["synth", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for text in expected:
        assert text in err, (text, err)
    assert not (tmp_path / "out").exists()


def test_the_same_file_twice_is_refused_and_equal_stems_stay_apart(synthesized: Path, tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    p = _fit_file(synthesized, '["Kf"]', 'file = "run-1.csv"\n[[data]]\nfile = "./run-1.csv"')
    assert main(["fit", str(p), "--out", str(synthesized / "never")]) == 2
    err = capsys.readouterr().err
    assert "[[data]] 2 file = './run-1.csv'" in err and "the same file as [[data]] 1" in err
    for sub, source in (("a", "run-1"), ("b", "run-2")):  # two runs both called run.csv, in two folders
        (tmp_path / sub).mkdir()
        for ext in ("csv", "json"):
            (tmp_path / sub / f"run.{ext}").write_text((synthesized / f"{source}.{ext}").read_text())
    cfg = tmp_path / "fit.toml"
    cfg.write_text('model = "bicycle_fws"\n[fit]\nfree = ["Kf", "Kr"]\n[[data]]\nfile = "a/run.csv"\n[[data]]\n'
                   'file = "b/run.csv"\n[output]\ndir = "out"\n')
    assert main(["fit", str(cfg), "--quiet"]) == 0
    figures = sorted(p.name for p in (tmp_path / "out" / "figures").glob("fit_*.png"))
    assert len(figures) == 2 and figures[0] != figures[1]
    res = pd.read_csv(tmp_path / "out" / "residuals.csv", comment="#")
    assert res.run.nunique() == 2


def test_fit_warnings_reach_stderr_and_the_summary(synthesized: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "fit.toml"
    data = synthesized / "run-1.csv"
    cfg.write_text('model = "bicycle_fws"\n[fit]\nfree = ["Kf", "Kr"]\nbounds = { Kf = [30000, 41000] }\n'
                   f'[[data]]\nfile = "{data}"\n[output]\ndir = "out"\n')
    assert main(["fit", str(cfg), "--quiet"]) == 0  # the truth, Kf = 42000, is outside the bounds
    err = capsys.readouterr().err
    assert "fwsens: warning: Kf = 41000 is on its upper bound" in err
    assert "WARNING: Kf = 41000 is on its upper bound" in (tmp_path / "out" / "summary.md").read_text()


@pytest.mark.parametrize("steering_wheel_deg", [75, 90])
def test_the_nonlinear_example_and_its_local_minimum(tmp_path: Path, steering_wheel_deg: int,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """examples/synth-nonlinear.toml recovers the tyre friction; its comment's claim about 90 deg steps (a local
    minimum, reported by the fit's warnings) holds too."""
    text = (EXAMPLE.parent / "synth-nonlinear.toml").read_text()
    assert "steering_wheel_deg = 75" in text
    (tmp_path / "s.toml").write_text(text.replace("steering_wheel_deg = 75",
                                                  f"steering_wheel_deg = {steering_wheel_deg}"))
    assert main(["synth", str(tmp_path / "s.toml"), "--quiet", "--out", str(tmp_path / "d")]) == 0
    assert main(["fit", str(tmp_path / "d" / "fit.toml"), "--quiet"]) == 0
    err = capsys.readouterr().err
    truth = json.loads((tmp_path / "d" / "truth.json").read_text())["params"]
    est = pd.read_csv(tmp_path / "d" / "fit-out" / "estimates.csv", comment="#").set_index("parameter")
    inside = [row.ci_lower < truth[n] < row.ci_upper for n, row in est.iterrows()]
    if steering_wheel_deg == 75:
        assert all(inside) and err == ""
    else:
        assert not any(inside) and "chi2/dof" in err and "above its 99.9 % range" in err


def test_the_documented_fit_toml_is_valid(synthesized: Path, tmp_path: Path) -> None:
    """The example fit.toml (what `fwsens fit --help` and the docs show) loads as it is."""
    text = texts.FIT_EXAMPLE
    for k in (1, 2):
        for ext in ("csv", "json"):
            (tmp_path / f"run-{k}.{ext}").write_text((synthesized / f"run-{k}.{ext}").read_text())
    text = text.replace('speed_kmh = 60                   # unless the sidecar gives it\n', "")  # the sidecar does
    (tmp_path / "fit.toml").write_text(text.replace('file = "run-1.csv"', 'file = "run-1.csv"\n[[data]]\n'
                                                    'file = "run-2.csv"'))
    cfg = fitting.load_fit_config(tmp_path / "fit.toml")
    assert cfg.free == ("I", "Kf", "Kr", "lf", "lr") and cfg.design is not None
    assert [s for s, _ in cfg.design.candidates] == [120.0, 40.0]


def test_profile_of_a_fixed_variable_says_it_is_not_free(synthesized: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _fit_file(synthesized, '["Kf", "Kr"]', extra='profile = ["I"]')
    assert main(["fit", str(p), "--out", str(synthesized / "never")]) == 2
    assert "[fit] profile[0] = 'I': not in free; accepted a free variable (Kf, Kr)" in capsys.readouterr().err


def test_synth_takes_the_channel_aliases(tmp_path: Path) -> None:
    text = EXAMPLE.read_text().replace("channels = { r = ", "channels = { yaw_rate = ").replace(
        "a_y = {", "lateral_acceleration = {")
    (tmp_path / "s.toml").write_text(text)
    cfg = fitting.load_synth_config(tmp_path / "s.toml")
    assert cfg.experiments[0].channel_names == ("r", "a_y")
    (tmp_path / "t.toml").write_text(text.replace("lateral_acceleration = {", "r = {"))
    with pytest.raises(ValueError, match=r"\[synth\] channels 'r': r appears twice"):
        fitting.load_synth_config(tmp_path / "t.toml")


def test_help_shows_the_example_files(capsys: pytest.CaptureFixture[str]) -> None:
    for command, marker in (("fit", "[[data]]"), ("synth", "[[run]]")):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        out = capsys.readouterr().out
        assert marker in out and "python -m pydoc fwsens.measurements" in out


def test_summary_lists_the_bounds_used(synthesized: Path, tmp_path: Path) -> None:
    assert main(["fit", str(synthesized / "fit.toml"), "--quiet", "--out", str(tmp_path / "o")]) == 0
    summary = (tmp_path / "o" / "summary.md").read_text()
    assert "Bounds used (the given ones within each variable's physical range): only the physical ranges." in summary


def test_the_shipped_example_stays_inside_the_linear_range(synthesized: Path) -> None:
    """Measured lateral acceleration and the truth's response of both runs within 0.4 g (and no warning)."""
    for run in ("run-1", "run-2"):
        frame = pd.read_csv(synthesized / f"{run}.csv", comment="#")
        assert frame["a_y [m/s^2]"].abs().max() < 0.4 * 9.80665, run
        assert "WARNING" not in (synthesized / f"{run}.csv").read_text()


def test_synth_and_fit_warn_about_runs_beyond_the_linear_range(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """A 40 deg step at 100 km/h asks 0.88 g of the linear tyres: synth says so on stderr and in the run's file,
    and fit says so on stderr, in its summary and in the returned warnings; the 60 km/h run stays quiet."""
    text = EXAMPLE.read_text().replace("steering_wheel_deg = 15,", "steering_wheel_deg = 40,")
    assert "steering_wheel_deg = 40," in text
    (tmp_path / "synth.toml").write_text(text)
    assert main(["synth", str(tmp_path / "synth.toml"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.count("leaves the model's range of validity") == 1 and "run-2 (100 km/h)" in err
    assert "lateral acceleration 0.8" in err
    assert "WARNING: run-2 (100 km/h) leaves" in (tmp_path / "synth-out" / "run-2.csv").read_text()
    assert "WARNING" not in (tmp_path / "synth-out" / "run-1.csv").read_text()
    assert main(["fit", str(tmp_path / "synth-out" / "fit.toml"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "data[1] (" in err and "leaves the model's range of validity" in err and "data[0]" not in err
    assert "the measured lateral acceleration reaches" in err  # the data themselves, beside the prediction
    summary = (tmp_path / "synth-out" / "fit-out" / "summary.md").read_text()
    assert "WARNING: data[1]" in summary and "range of validity" in summary


def test_a_fit_that_did_not_converge_exits_4_with_its_files(synthesized: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    """A script that checks the exit status is not handed an unconverged fit as a result (issue 27, item 5): the
    least-squares solver stopped by its evaluation budget (scipy's max_nfev, as a hard problem would)."""
    import dataclasses

    from fwsens.inference import identify

    real = identify.identify

    def stopped(*args, **kwargs):
        fit = real(*args, **kwargs)
        return dataclasses.replace(fit, success=False, message="The maximum number of function evaluations is "
                                                               "exceeded.")

    monkeypatch.setattr(identify, "identify", stopped)
    out = tmp_path / "fit-out"
    assert main(["fit", str(synthesized / "fit.toml"), "--out", str(out), "--quiet"]) == 4
    err = capsys.readouterr().err
    assert "fwsens fit: the fit did not converge (exit status 4): The maximum number of function evaluations" in err
    assert (out / "estimates.csv").is_file() and "NOT converged" in (out / "summary.md").read_text()


def test_exit_statuses_are_listed_in_the_help(capsys: pytest.CaptureFixture[str]) -> None:
    from fwsens.app.cli import runner

    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for code, what in ((runner.EXIT_OK, "done"), (runner.EXIT_FAILURE, "an integrator or a model build failed"),
                       (runner.EXIT_USAGE, "bad input"), (runner.EXIT_NOT_OPTIMUM, "fwsens optimize: the result is "
                                                          "not an optimum"),
                       (runner.EXIT_NOT_CONVERGED, "fwsens fit: the fit did not converge")):
        assert f"{code} {what}" in text, code
