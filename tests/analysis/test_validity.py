"""Model outputs (slip angles, lateral acceleration) with their sensitivities, and the range of validity (issue 15)."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens.analysis import validity
from fwsens.app.cli import main as cli
from fwsens.app.io.config import load_config
from fwsens.model.inputs import SineWithDwell, StepSteer
from tests.support import run_examples

EXAMPLES = run_examples()
SMALL = StepSteer(steering_wheel_deg=7.5, ratio=15)  # 0.5 deg at the front wheels


def test_outputs_are_the_kinematics_written_out(model, nominal):
    res = fwsens.simulate(model, speed_kmh=80, steer=SineWithDwell(90, 16), method="exact")
    out = validity.outputs(res)
    m, _, Kf, Kr, lf, lr = nominal
    V = 80 / 3.6
    beta, r = res.state("beta"), res.state("r")
    delta = SineWithDwell(90, 16)(res.t)
    np.testing.assert_allclose(out.output("alpha_f"), beta + lf * r / V - delta, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.output("alpha_r"), beta - lr * r / V, rtol=1e-12, atol=1e-15)
    # a_y = V (beta' + r), beta' from the model's own right-hand side
    beta_dot = np.array([model.kernel_function("f", 0.0, res.states[k], nominal, speed_kmh=80, delta=[delta[k]])[0]
                         for k in range(len(res.t))])
    np.testing.assert_allclose(out.output("a_y"), V * (beta_dot + r), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name, method, fd_rel, rtol", [
    ("bicycle_fws", "exact", 1e-6, 1e-6),
    ("bicycle_4ws", "exact", 1e-6, 1e-6),
    ("bicycle_nonlinear", "cvodes", 1e-4, 2e-4),
])
def test_output_sensitivities_equal_finite_differences(name, method, fd_rel, rtol):
    """d out/db = dg/dz S + dg/db against central differences of the outputs of re-solved vehicles.

    The exact backend is exact to rounding: 1e-6 steps leave the differences' own error ~1e-9 of the scale. The
    nonlinear model runs on cvodes at rtol 1e-11: with 1e-4 steps the truncation (~1e-8) and the solver's
    error over the step (1e-11 / 1e-4 = 1e-7) stay far below the 2e-4 asked.
    """
    model = fwsens.load_model(name)
    b = np.array([model.nominal[n] for n in model.parameter_names])
    steer = StepSteer(steering_wheel_deg=30, ratio=15, t0=0.2, rate_deg_s=300)
    kw = dict(speed_kmh=70, steer=steer, t=2.0, method=method)
    if method == "cvodes":
        kw.update(rtol=1e-11, atol=1e-14)
    out = validity.outputs(fwsens.simulate(model, b, **kw))
    for j, pname in enumerate(model.parameter_names):
        h = fd_rel * b[j] if b[j] != 0 else fd_rel
        up, down = b.copy(), b.copy()
        up[j] += h
        down[j] -= h
        fd = (validity.outputs(fwsens.simulate(model, up, **kw)).values
              - validity.outputs(fwsens.simulate(model, down, **kw)).values) / (2 * h)
        got = out.sensitivities[:, :, j]
        scale = np.abs(fd).max(axis=0) + 1e-300
        err = (np.abs(got - fd) / scale).max()
        assert err < rtol, f"{name} d out/d{pname}: {err:.2e} of the largest"


def test_a_small_step_stays_in_range_and_a_sine_with_dwell_does_not(model):
    assert validity.excursions(fwsens.simulate(model, speed_kmh=80, steer=SMALL, method="exact")) == []
    res = fwsens.simulate(model, speed_kmh=80, steer=SineWithDwell(90, 16), method="exact")
    found = {e.output: e for e in validity.excursions(res)}
    assert set(found) == {"alpha_f", "alpha_r", "a_y"}
    out = validity.outputs(res)
    a_y = found["a_y"]
    k = int(np.argmax(np.abs(out.output("a_y"))))
    assert a_y.peak == out.output("a_y")[k] and a_y.t_peak == res.t[k]
    assert a_y.limit == pytest.approx(0.4 * 9.80665) and a_y.ratio == pytest.approx(abs(a_y.peak) / a_y.limit)
    first = res.t[np.flatnonzero(np.abs(out.output("a_y")) > a_y.limit)[0]]
    assert a_y.t_first == first
    line = validity.summary(list(found.values()))
    pattern = r"lateral acceleration \d\.\d+ g at t = [\d.]+ s \(\d\.\dx its limit 0\.4 g\)"
    assert "\n" not in line and re.search(pattern, line), line


def test_limits_can_be_overridden_or_switched_off(model):
    res = fwsens.simulate(model, speed_kmh=80, steer=SineWithDwell(90, 16), method="exact")
    assert [e.output for e in validity.excursions(res, {"alpha_f": None, "alpha_r": None, "a_y": 30.0})] == []
    assert [e.output for e in validity.excursions(res, {"alpha_f": None, "alpha_r": None})] == ["a_y"]
    with pytest.raises(ValueError, match=r"^limits: unknown output\(s\) \['slip'\]; accepted \['alpha_f'"):
        validity.excursions(res, {"slip": 1.0})
    with pytest.raises(ValueError, match=r"^limits\['a_y'\] = -1.0: accepted a positive number"):
        validity.excursions(res, {"a_y": -1.0})


def test_nonlinear_model_flags_side_slip_beyond_45_deg():
    model = fwsens.load_model("bicycle_nonlinear")
    names = model.output_names
    assert names == ("alpha_f", "alpha_r", "a_y", "sideslip")
    assert [o.get("limit") for o in model.outputs][:3] == [None, None, None]  # saturating tyres: no tyre limit
    # a low-grip car thrown into a spin
    res = fwsens.simulate(model, {"mu_r": 0.3}, speed_kmh=120, steer=SineWithDwell(200, 16), t=3.0, method="cvodes")
    found = validity.excursions(res)
    beta = res.state("beta")
    assert np.abs(beta).max() > np.deg2rad(80)  # it spins (84 deg)
    assert [e.output for e in found] == ["sideslip"] and found[0].peak == beta[np.argmax(np.abs(beta))]
    assert "constant forward speed" in found[0].describe() and " deg at t = " in found[0].describe()
    # the same car at a gentle input stays inside
    calm = fwsens.simulate(model, {"mu_r": 0.3}, speed_kmh=120, steer=StepSteer(5, 16), t=3.0, method="cvodes")
    assert validity.excursions(calm) == []


def _config(tmp_path: Path, steer_deg: float) -> Path:
    p = tmp_path / "run.toml"
    p.write_text(textwrap.dedent(f"""\
        model = "bicycle_fws"
        [maneuver]
        kind = "step"
        steering_wheel_deg = {steer_deg}
        ratio = 15
        [run]
        speeds_kmh = [40, 80]
        [output]
        dir = "out"
        formats = ["csv"]
        """))
    return p


def test_run_reports_where_it_leaves_the_range_in_every_output(tmp_path, capsys):
    assert cli.main(["run", str(_config(tmp_path, 60)), "--quiet"]) == 0
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if "range of validity" in x]
    assert len(lines) == 2 and lines[1].startswith("fwsens: warning: 80 km/h leaves the model's range of validity")
    out = tmp_path / "out"
    assert "80 km/h leaves the model's range of validity" in (out / "summary.txt").read_text()
    header = [x for x in (out / "states.csv").read_text().splitlines() if x.startswith("#")]
    assert any("80 km/h leaves the model's range of validity" in x for x in header)


def test_a_run_inside_the_range_says_nothing(tmp_path, capsys):
    assert cli.main(["run", str(_config(tmp_path, 7.5)), "--quiet"]) == 0
    assert "range of validity" not in capsys.readouterr().err


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_each_example_says_where_it_leaves_the_range(example):
    """The examples are limit manoeuvres: each says so in one comment line, naming the speeds it computes."""
    lines = [x for x in example.read_text().splitlines() if x.startswith("# Validity:")]
    assert len(lines) == 1, f"{example.name}: one '# Validity:' line"
    cfg = load_config(example)
    leaving = []
    for v in cfg.speeds_kmh:
        res = fwsens.simulate(cfg.model, cfg.params, speed_kmh=v, steer=cfg.maneuver, t=cfg.t_end, n_out=cfg.n_out,
                              method="auto")
        if validity.excursions(res):
            leaving.append(v)
    said = [float(x) for x in re.findall(r"(\d+(?:\.\d+)?) km/h", lines[0])]
    assert said and said[0] == min(leaving), f"{example.name}: leaves from {min(leaving)} km/h; the line says {said}"


def test_run_writes_the_outputs_and_their_sensitivities(tmp_path, capsys):
    import csv

    assert cli.main(["run", str(_config(tmp_path, 60)), "--quiet"]) == 0
    with open(tmp_path / "out" / "outputs.csv") as fh:
        rows = [r for r in csv.DictReader(x for x in fh if not x.startswith("#"))]
    cfg = load_config(tmp_path / "run.toml")
    res = fwsens.simulate(cfg.model, cfg.params, speed_kmh=80, steer=cfg.maneuver, t=cfg.t_end, n_out=cfg.n_out,
                          method="auto")
    out = validity.outputs(res)
    mine = [r for r in rows if r["speed_kmh"] == "80.0" and r["output"] == "a_y" and r["parameter"] == "Kf"]
    assert len(mine) == len(res.t) and {r["unit"] for r in mine} == {"m/s^2"}
    np.testing.assert_allclose([float(r["value"]) for r in mine], out.output("a_y"), rtol=1e-15)
    np.testing.assert_allclose([float(r["sensitivity"]) for r in mine], out.sensitivity("a_y", "Kf"), rtol=1e-15)
    Kf = res.params["Kf"]
    np.testing.assert_allclose([float(r["normalized"]) for r in mine], 0.01 * Kf * out.sensitivity("a_y", "Kf"),
                               rtol=1e-14)


def test_outputs_of_a_selection_in_chunks_are_the_columns_of_all_outputs(model, monkeypatch):
    """(issue 27) outputs(names=, wrt=), evaluated in chunks of rows, are the selected columns of the whole"""
    res = fwsens.simulate(model, None, speed_kmh=80, steer=SineWithDwell(amplitude_deg=60, ratio=15),
                         t=np.linspace(0, 3, 301))
    full = validity.outputs(res)
    monkeypatch.setattr(validity, "OUTPUT_CHUNK", 7)  # chunks that end between the rows of the steer's table
    some = validity.outputs(res, names=["a_y", "alpha_f"], wrt=["lr", "m"])
    k = [full.names.index(n) for n in ("a_y", "alpha_f")]
    j = [model.parameter_names.index(n) for n in ("lr", "m")]
    assert some.names == ("a_y", "alpha_f") and some.parameter_names == ("lr", "m")
    np.testing.assert_array_equal(some.values, full.values[:, k])
    np.testing.assert_allclose(some.sensitivities, full.sensitivities[:, k][:, :, j], rtol=1e-14, atol=1e-300)
    assert validity.outputs(res, names=["a_y"], wrt=()).sensitivities.shape == (len(res.t), 1, 0)
    for field, bad in (("names", "a_y"), ("names", ["a_y", "nope"]), ("wrt", ["Kf", "x"])):
        with pytest.raises(ValueError, match=field):
            validity.outputs(res, **{field: bad})
