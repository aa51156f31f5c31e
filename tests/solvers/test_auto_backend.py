"""method="auto" and an installation without SUNDIALS (issue 11, item 2).

"Not built" is simulated by hiding the compiled wrapper (``fwsens.solvers.cvodes._cvodes = None``),
never by uninstalling anything.
"""

from __future__ import annotations

import importlib.util
import textwrap

import numpy as np
import pytest

import fwsens
from fwsens.app.cli import main as cli
from fwsens.app.cli.run import provenance
from fwsens.app.io.config import load_config
from fwsens.app.study import study
from fwsens.errors import SolverError
from fwsens.model.inputs import StepSteer
from fwsens.solvers import METHODS, cvodes, method_choices, resolve_method

LINEAR = ("bicycle_fws", "bicycle_4ws", "bicycle_4ws_speed", "bicycle_rws")
NONLINEAR = "bicycle_nonlinear"
STEER = StepSteer()
built = pytest.mark.skipif(not cvodes.available(), reason="CVODES not built in this installation")


@pytest.fixture
def no_cvodes(monkeypatch):
    """CVODES hidden as in a build without SUNDIALS; the once-per-process notice not said yet."""
    monkeypatch.setattr(cvodes, "_cvodes", None)
    monkeypatch.setattr(cvodes, "_noticed", False)
    assert not cvodes.available()


@pytest.fixture
def fresh_notice(monkeypatch):
    monkeypatch.setattr(cvodes, "_noticed", False)


def notices(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("fwsens: note:")]


# ---- resolution ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", LINEAR)
def test_auto_is_exact_for_linear_models_built_or_not(name, monkeypatch, capsys):
    model = fwsens.load_model(name)
    assert resolve_method("auto", model) == "exact"
    monkeypatch.setattr(cvodes, "_cvodes", None)
    monkeypatch.setattr(cvodes, "_noticed", False)
    assert resolve_method("auto", model) == "exact"
    assert notices(capsys) == []  # nothing is missing for a linear model


@built
def test_auto_is_cvodes_for_a_nonlinear_model(fresh_notice, capsys):
    assert resolve_method("auto", fwsens.load_model(NONLINEAR)) == "cvodes"
    assert notices(capsys) == []


def test_auto_is_lsoda_without_cvodes_and_says_so_once(no_cvodes, capsys):
    model = fwsens.load_model(NONLINEAR)
    assert resolve_method("auto", model) == "lsoda"
    assert resolve_method("auto", model) == "lsoda"
    fwsens.simulate(model, speed_kmh=80, steer=STEER, t=0.5, n_out=6)
    said = notices(capsys)
    assert len(said) == 1, said
    line = said[0]
    assert "cvodes is not available" in line and "using lsoda" in line
    assert "apt-get install libsundials-dev" in line and "reinstall fwsens" in line  # the fix
    assert "circular import" not in line


def test_other_names_pass_through(no_cvodes, capsys):
    model = fwsens.load_model(NONLINEAR)
    for name in METHODS:
        assert resolve_method(name, model) == name
    assert notices(capsys) == []


def test_auto_is_accepted_and_listed(model):
    assert method_choices() == (*METHODS, "auto")
    with pytest.raises(ValueError, match="method = 'euler' is unknown; accepted 'cvodes', .*'auto'"):
        fwsens.simulate(model, speed_kmh=80, steer=STEER, method="euler")


# ---- simulate, batches ---------------------------------------------------------------------------------

def test_simulate_defaults_to_auto_and_records_the_backend(model):
    res = fwsens.simulate(model, speed_kmh=80, steer=STEER)
    assert res.method == res.stats["method"] == "exact"
    exact = fwsens.simulate(model, speed_kmh=80, steer=STEER, method="exact")
    np.testing.assert_array_equal(res.coupled, exact.coupled)


@built
def test_explicit_methods_keep_their_numbers(model):
    """An explicitly chosen backend is used as before (cvodes stays cvodes for a linear model)."""
    res = fwsens.simulate(model, speed_kmh=80, steer=STEER, method="cvodes")
    assert res.method == res.stats["method"] == "cvodes" and res.stats["steps"] > 0
    again = fwsens.simulate(model, speed_kmh=80, steer=STEER, method="cvodes")
    np.testing.assert_array_equal(res.coupled, again.coupled)


@built
def test_auto_on_a_nonlinear_model_is_cvodes(fresh_notice):
    res = fwsens.simulate(NONLINEAR, speed_kmh=80, steer=STEER, t=0.5, n_out=6)
    ref = fwsens.simulate(NONLINEAR, speed_kmh=80, steer=STEER, t=0.5, n_out=6, method="cvodes")
    assert res.method == res.stats["method"] == "cvodes"
    np.testing.assert_array_equal(res.coupled, ref.coupled)


def test_without_cvodes_auto_on_a_nonlinear_model_is_lsoda(no_cvodes):
    res = fwsens.simulate(NONLINEAR, speed_kmh=80, steer=STEER, t=0.5, n_out=6)
    ref = fwsens.simulate(NONLINEAR, speed_kmh=80, steer=STEER, t=0.5, n_out=6, method="lsoda")
    assert res.method == res.stats["method"] == "lsoda"
    np.testing.assert_array_equal(res.coupled, ref.coupled)


@pytest.mark.parametrize("method", ["cvodes", "cvodes-sens"])
def test_without_cvodes_an_explicit_cvodes_says_why_and_the_fix(no_cvodes, model, method):
    with pytest.raises(SolverError) as info:
        fwsens.simulate(model, speed_kmh=80, steer=STEER, method=method)
    msg = str(info.value)
    assert "\n" not in msg and f"method {method!r} is not available" in msg
    assert "libsundials-dev" in msg and "method='auto'" in msg


def test_batches_keep_exact_as_default_and_accept_auto(model):
    P = np.tile([model.nominal[n] for n in model.parameter_names], (2, 1))
    default = fwsens.simulate_batch(model, P, 80, STEER, 1.0, n_out=11)
    auto = fwsens.simulate_batch(model, P, 80, STEER, 1.0, n_out=11, method="auto")
    np.testing.assert_array_equal(default.coupled, auto.coupled)
    [(rows, chunk)] = list(fwsens.iter_batch(model, P, 80, STEER, 1.0, n_out=11, method="auto"))
    np.testing.assert_array_equal(chunk.coupled, default.coupled)


def test_batch_auto_on_a_nonlinear_model_without_cvodes(no_cvodes):
    m = fwsens.load_model(NONLINEAR)
    P = np.tile([m.nominal[n] for n in m.parameter_names], (2, 1))
    out = fwsens.simulate_batch(m, P, 80, STEER, 0.5, n_out=6, method="auto")
    ref = fwsens.simulate(m, speed_kmh=80, steer=STEER, t=0.5, n_out=6, method="lsoda")
    np.testing.assert_array_equal(out.coupled[1], ref.coupled)


# ---- fwsens run -------------------------------------------------------------------------------------------

def write(tmp_path, model, run=""):
    p = tmp_path / "c.toml"
    p.write_text(textwrap.dedent(f"""\
        model = "{model}"
        [maneuver]
        kind = "step"
        [run]
        speeds_kmh = [80]
        t_end = 0.5
        n_out = 6
        {run}
        [output]
        formats = ["csv"]
        """))
    return p


def test_config_method_defaults_to_auto(tmp_path):
    cfg = load_config(write(tmp_path, "bicycle_fws"))
    assert cfg.method == "exact"
    assert "method exact (auto)," in provenance(cfg).title
    explicit = load_config(write(tmp_path, "bicycle_fws", 'method = "lsoda"'))
    assert explicit.method == "lsoda" and "method lsoda," in provenance(explicit).title
    assert load_config(write(tmp_path, "bicycle_fws", 'method = "auto"')).method == "exact"


def test_run_without_cvodes_records_the_backend_in_every_header(no_cvodes, tmp_path, capsys):
    cfg = write(tmp_path, NONLINEAR)
    assert load_config(cfg).method == "lsoda"
    assert cli.main(["run", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert len(notices(capsys)) == 1
    for name in ("states.csv", "sensitivities.csv", "rankings.csv", "metrics.csv", "summary.txt"):
        head = (tmp_path / "o" / name).read_text().splitlines()[0]
        assert "method lsoda (auto)" in head, (name, head)


# ---- fwsens study ------------------------------------------------------------------------------------------

@built
def test_study_keeps_cvodes_when_built(fresh_notice, capsys):
    assert study.study_method("auto") == study.STUDY_METHOD == "cvodes"
    run = study.run_study(speeds=(80.0,), sweep_step_kmh=None)
    assert run.method == "cvodes" and run.results[80.0].method == "cvodes"
    assert not any("in place of" in line for line in run.provenance.lines())
    assert notices(capsys) == []


def test_study_without_cvodes_uses_vode_adams_and_says_so(no_cvodes, tmp_path, capsys):
    assert study.study_method("auto") == study.STUDY_FALLBACK == "vode-adams"
    assert study.study_method("lsoda") == "lsoda"
    assert cli.main(["study", "--out", str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    said = [line for line in captured.err.splitlines() if line.startswith("fwsens: note:")]
    assert len(said) == 1 and "using vode-adams for the study" in said[0], captured.err
    assert "with method vode-adams (in place of the study's cvodes, not built here)" in captured.out
    header = (tmp_path / "o" / "timeseries.csv").read_text().splitlines()[:4]
    assert any("method vode-adams (in place of the study's cvodes" in line for line in header), header
    assert "Backend `vode-adams`" in (tmp_path / "o" / "report.md").read_text()


def test_study_with_an_explicit_method_says_nothing_extra(no_cvodes):
    run = study.run_study(method="lsoda", speeds=(80.0,), sweep_step_kmh=None)
    assert run.method == "lsoda"
    assert not any("in place of" in line for line in run.provenance.lines())


# ---- fwsens info --------------------------------------------------------------------------------------------

def test_info_lists_versions_backends_and_the_cache(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("FWSENS_CACHE", str(tmp_path / "cache"))
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    import numpy
    import scipy

    assert out.startswith("fwsens ")
    assert f"numpy {numpy.__version__}, scipy {scipy.__version__}" in out
    assert f"model cache: {tmp_path / 'cache'}" in out
    for name in METHODS:
        assert any(line.split()[:1] == [name] for line in out.splitlines()), name
    if cvodes.available():
        assert f"SUNDIALS {cvodes.version()}" in out
        assert "auto         exact for linear models, cvodes for nonlinear ones" in out


def test_info_without_cvodes_says_why_and_how(no_cvodes, capsys):
    assert cli.main(["info"]) == 0
    lines = capsys.readouterr().out.splitlines()
    sundials = next(line for line in lines if line.startswith("SUNDIALS"))
    assert "not available" in sundials and "not built" in sundials and "libsundials-dev" in sundials
    by_name = {line.split()[0]: line for line in lines if line.startswith("  ")}
    assert "NOT BUILT" in by_name["cvodes"] and "NOT BUILT" in by_name["cvodes-sens"]
    assert by_name["lsoda"].split()[1:] == ["built"] and by_name["exact"].split()[1:] == ["built"]
    assert "lsoda (cvodes is not built) for nonlinear ones" in by_name["auto"]


def test_reason_of_a_wrapper_that_does_not_load(monkeypatch):
    monkeypatch.setattr(cvodes, "_cvodes", None)
    monkeypatch.setattr(cvodes, "_IMPORT_ERROR", "libsundials_cvodes.so.6: cannot open shared object file")
    if importlib.util.find_spec("fwsens.solvers._cvodes") is None:
        pytest.skip("needs the compiled wrapper present")
    assert "built but does not load: libsundials_cvodes.so.6" in cvodes.unavailable_reason()


def test_fd_differences_what_auto_picks_when_cvodes_is_not_built(monkeypatch):
    import fwsens
    from fwsens.model.inputs import StepSteer
    from fwsens.solvers import cvodes

    monkeypatch.setattr(cvodes, "available", lambda: False)
    monkeypatch.setattr(cvodes, "_cvodes", None, raising=False)
    res = fwsens.simulate("bicycle_nonlinear", speed_kmh=60, steer=StepSteer(steering_wheel_deg=10, ratio=15),
                          t=0.5, n_out=6, method="fd")
    assert res.stats["base"] == "lsoda" and np.all(np.isfinite(res.coupled))
