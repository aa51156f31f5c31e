"""The command line's contract (issue 16.3): every error one line naming file, field and value, exit 2."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens.app.cli import main as cli
from fwsens.app.cli import run
from fwsens.app.io import outputs
from fwsens.app.products import tables as products
from fwsens.model.inputs import StepSteer

CONFIG = """\
model = "bicycle_fws"
[maneuver]
kind = "step"
steering_wheel_deg = 7.5  # inside the linear-tyre range: no validity warning among the ones these tests count
[run]
speeds_kmh = [40, 80]
t_end = 1.0
n_out = 11
method = "exact"
[output]
dir = "out"
formats = ["csv"]
"""


def config(tmp_path: Path, text: str = CONFIG) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(textwrap.dedent(text))
    return p


def one_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fwsens: error: "), err
    return err


@pytest.mark.parametrize("argv, words", [
    ([], ["COMMAND"]),
    (["run"], ["config"]),
    (["run", "c.toml", "--bogus"], ["--bogus"]),
    (["frobnicate"], ["'frobnicate'"]),
    (["freq", "--speeds", "fast"], ["--speeds", "'fast'"]),
    (["study", "--format", "gif"], ["--format", "'gif'"]),
], ids=["no-command", "run-no-config", "unknown-option", "unknown-command", "not-a-number", "bad-choice"])
def test_usage_errors_are_one_line(capsys, argv, words):
    assert cli.main(argv) == 2
    err = one_error(capsys)
    for w in words:
        assert w in err, err
    assert "--help" in err


@pytest.mark.parametrize("command", [["run", "CFG"], ["study"], ["freq"]], ids=["run", "study", "freq"])
def test_empty_out_is_refused(tmp_path, monkeypatch, capsys, command):
    monkeypatch.chdir(tmp_path)
    cfg = config(tmp_path)
    argv = [str(cfg) if a == "CFG" else a for a in command] + ["--out", "", "--quiet"]
    assert cli.main(argv) == 2
    assert "--out '' is empty" in one_error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_out_through_a_missing_directory_creates_only_the_target(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = config(tmp_path)
    assert cli.main(["run", str(cfg), "--quiet", "--out", "x/../y"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "y"]


def test_failed_run_removes_the_parents_it_created(tmp_path, monkeypatch, capsys):
    cfg = config(tmp_path)

    def boom(*a, **k):
        raise ValueError("[output] test: refused")

    monkeypatch.setattr(run, "write_outputs", boom)
    assert cli.main(["run", str(cfg), "--quiet", "--out", str(tmp_path / "a" / "b" / "out")]) == 2
    one_error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


@pytest.mark.parametrize("formats, name", [('"csv"', "states.csv"), ('"csv", "parquet"', "rankings.parquet"),
                                           ('"netcdf"', "results.nc"), ('"csv"', "summary.txt")])
def test_full_disk_names_the_file(tmp_path, monkeypatch, capsys, formats, name):
    if not os.path.exists("/dev/full"):
        pytest.skip("needs /dev/full")
    cfg = config(tmp_path, CONFIG.replace('formats = ["csv"]', f"formats = [{formats}]"))
    real = run.write_outputs

    def on_full_disk(outcome, directory, progress=None):
        (directory / name).symlink_to("/dev/full")  # writing it fails with ENOSPC, often only on close
        return real(outcome, directory, progress)

    monkeypatch.setattr(run, "write_outputs", on_full_disk)
    assert cli.main(["run", str(cfg), "--quiet"]) == 2
    err = one_error(capsys)
    assert "No space left on device" in err and f"{tmp_path / 'out' / name}" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_write_table_names_the_file_on_enospc():
    import pandas as pd

    if not os.path.exists("/dev/full"):
        pytest.skip("needs /dev/full")
    with pytest.raises(OSError) as info:
        outputs.write_table(Path("/dev/full"), pd.DataFrame({"a": [1.0]}))
    assert info.value.filename == "/dev/full"


@pytest.mark.parametrize("message, category, words", [
    ("At least one element of `rtol` is too small. Setting `rtol = np.maximum(rtol, 2.220446049250313e-14)`.",
     UserWarning, ["exact: the integrator's local rtol", "scipy used rtol = 2.22e-14", "less accurate"]),
    ("overflow encountered in exp\n  y = np.exp(x)", RuntimeWarning,
     ["exact: scipy warned (RuntimeWarning): overflow encountered in exp;", "the run finished"]),
], ids=["rtol-floor", "other"])
def test_warning_of_a_successful_run_is_one_line(tmp_path, monkeypatch, capsys, message, category, words):
    import warnings

    cfg = config(tmp_path)
    real = run.execute

    def execute(cfg, progress=None):
        for _ in range(2):  # repeated: still one line
            warnings.warn_explicit(message, category, "/usr/lib/python3/site-packages/scipy/integrate/_ivp/ivp.py",
                                   623)
        return real(cfg, progress)

    monkeypatch.setattr(run, "execute", execute)
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fwsens: warning: "), err
    for w in words:
        assert w in err, err
    assert "UserWarning:" not in err and ".py" not in err


def test_warnings_of_a_failed_run_are_not_printed(tmp_path, monkeypatch, capsys):
    import warnings

    cfg = config(tmp_path)

    def execute(cfg, progress=None):
        warnings.warn("something odd", RuntimeWarning, stacklevel=1)
        raise fwsens.SolverError("lsoda failed at t = 0.5: test")

    monkeypatch.setattr(run, "execute", execute)
    assert cli.main(["run", str(cfg), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err == "fwsens: error: lsoda failed at t = 0.5: test\n"


def test_freq_repeated_speed(capsys, tmp_path):
    assert cli.main(["freq", "--speeds", "40", "40", "--out", str(tmp_path / "f"), "--quiet"]) == 2
    assert "--speeds" in one_error(capsys)


# ---- speeds that print alike stay distinct ---------------------------------------------------------------
@pytest.mark.parametrize("speeds, labels", [
    ((40.0, 80.0), ["40", "80"]),
    ((40.0, 40.000001), ["40", "40.000001"]),
    ((40.0, 40.00000000000001), ["40", "40.00000000000001"]),
    ((1e-7, 1.0000001e-7), ["1e-07", "1.0000001e-07"]),
])
def test_speed_labels_are_distinct(speeds, labels):
    assert list(products.speed_labels(speeds).values()) == labels


def test_speeds_equal_under_g_give_distinct_curves():
    runs = {v: fwsens.simulate("bicycle_fws", speed_kmh=v, steer=StepSteer(), t=1.0, n_out=11, method="exact")
            for v in (40.0, 40.0000001)}
    specs = products.figure_specs(runs)
    assert all(len(s.curves) == 2 for s in specs[:2]), [list(s.curves) for s in specs[:2]]
    assert list(specs[0].curves) == ["40 km/h", "40.0000001 km/h"]
    slugs = [s.slug for s in specs if s.slug.startswith("normalized_")]
    assert len(set(slugs)) == len(slugs) == 4
    assert np.array_equal(specs[0].t, runs[40.0].t)
