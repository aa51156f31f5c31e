"""`fwsens study` end to end: files, and numbers recomputed independently from the solver."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens import cli, report
from fwsens.maneuvers import StepSteer

STUDY = StepSteer(steering_wheel_deg=60, ratio=15)
RTOL, ATOL = 1e-8, 1e-10


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("study") / "out"
    assert cli.main(["study", "--out", str(d), "--quiet", "--as-printed", "A.5"]) == 0
    return d


def test_all_outputs_exist(out):
    figs = sorted(p.name for p in (out / "figures").glob("fig*.png"))
    assert [f[:5] for f in figs] == [f"fig{n:02d}" for n in range(2, 20)]
    assert "fig12_dbeta_dlf.png" in figs and "fig19_normalized_r_80kmh.png" in figs
    assert (out / "figures" / "contact_sheet.png").stat().st_size > 10_000
    for name in ("timeseries.csv", "rankings.csv", "events.csv", "report.md", "report.html"):
        assert (out / name).stat().st_size > 0
    assert "data:image/png;base64," in (out / "report.html").read_text()
    assert not list(out.parent.glob(".*partial*"))


def test_timeseries_columns_and_values(out, model):
    rows = read_csv(out / "timeseries.csv")
    cols = list(rows[0])
    assert cols[:4] == ["speed_kmh", "t", "beta", "r"]
    assert cols[4:10] == ["dbeta_dm", "dbeta_dI", "dbeta_dKf", "dbeta_dKr", "dbeta_dlf", "dbeta_dlr"]
    assert cols[-1] == "dr_dlr" and len(cols) == 16
    assert len(rows) == 6 * 301
    sel = [r for r in rows if float(r["speed_kmh"]) == 60.0]
    y = np.array([[float(r[c]) for c in cols[2:]] for r in sel])
    ref = fwsens.simulate(model, speed_kmh=60, steer=STUDY, method="exact").y
    assert (np.abs(y - ref) / (ATOL + RTOL * np.abs(ref))).max() < 5


@pytest.mark.parametrize("speed, state, criterion", [(40.0, "beta", "final"), (80.0, "r", "final"),
                                                     (80.0, "r", "peak"), (40.0, "r", "rms")])
def test_rankings_recomputed(out, model, nominal, speed, state, criterion):
    rows = [r for r in read_csv(out / "rankings.csv")
            if float(r["speed_kmh"]) == speed and r["state"] == state and r["criterion"] == criterion]
    assert [int(r["rank"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    ex = fwsens.simulate(model, speed_kmh=speed, steer=STUDY, method="exact")
    i = model.state_names.index(state)
    norm = 0.01 * nominal * ex.sensitivities[:, i, :]  # (n_t, n_b)
    if criterion == "final":
        want = norm[-1]
    elif criterion == "peak":
        want = norm[np.argmax(np.abs(norm), axis=0), np.arange(6)]
    else:
        want = np.sign(norm[np.argmax(np.abs(norm), axis=0), np.arange(6)]) * np.sqrt(
            np.trapezoid(norm**2, ex.t, axis=0) / 3.0)
    order = [model.parameter_names[j] for j in np.argsort(-np.abs(want), kind="stable")]
    # the smallest entry may be the steady-state-free I, whose final value is solver noise
    assert [r["parameter"] for r in rows][:5] == order[:5]
    got = {r["parameter"]: float(r["value"]) for r in rows}
    for j, p in enumerate(model.parameter_names):
        assert abs(got[p] - want[j]) <= 5 * 0.01 * nominal[j] * (ATOL + RTOL * np.abs(ex.sensitivities[:, i, j]).max())


def test_zero_point_recomputed_on_a_fine_grid(out, model):
    rows = [r for r in read_csv(out / "events.csv")
            if float(r["speed_kmh"]) == 80.0 and r["quantity"] == "dbeta_dKf" and r["kind"] == "zero"]
    assert len(rows) == 1
    fine = fwsens.simulate(model, speed_kmh=80, steer=STUDY, t=np.linspace(0, 3, 30001), method="exact")
    x = fine.sensitivity("beta", "Kf")
    k = np.flatnonzero(np.sign(x[1:]) * np.sign(x[:-1]) < 0)
    assert len(k) == 1
    assert float(rows[0]["t"]) == pytest.approx(fine.t[k[0]], abs=2e-3)


def test_settling_and_steady_state_recomputed(out, model, nominal):
    V = 80 / 3.6
    z_ss = -np.linalg.solve(model.A(nominal, V_mps=V), model.B(nominal, V_mps=V)[:, 0] * STUDY.front_wheel_rad)
    (row,) = [r for r in read_csv(out / "events.csv")
              if float(r["speed_kmh"]) == 80.0 and r["quantity"] == "r" and r["kind"] == "settling"]
    assert float(row["value"]) == pytest.approx(z_ss[1], rel=1e-10)
    fine = fwsens.simulate(model, speed_kmh=80, steer=STUDY, t=np.linspace(0, 3, 30001), method="exact")
    outside = np.abs(fine.state("r") - z_ss[1]) > 0.02 * abs(z_ss[1])
    assert float(row["t"]) == pytest.approx(fine.t[np.flatnonzero(outside)[-1]], abs=2e-3)
    text = (out / "report.md").read_text()
    assert f"{np.rad2deg(z_ss[1]):.4g} deg/s at 80 km/h" in text


def test_report_has_errata_rankings_and_observations(out):
    text = (out / "report.md").read_text()
    assert "## Errata of the study" in text and "| (8) | row 2, col 2 |" in text and "| (A.5) | row 2 |" in text
    assert "**r** at 80 km/h (Fig. 19)" in text and "**beta** at 40 km/h (Fig. 16)" in text
    assert re.search(r"beta changes sign between 40 and 60 km/h \(linear interpolation: \d+\.\d km/h\)", text)
    assert "overtakes" in text
    assert "![contact sheet" in text


def test_as_printed_replay_is_marked_and_differs_only_where_printed(out):
    rp = out / "as-printed-A5"
    assert (rp / "report.md").read_text().startswith("# AS PRINTED replay of Eq. (A.5)")
    for name in ("timeseries.csv", "rankings.csv", "events.csv"):
        assert "AS PRINTED replay of Eq. (A.5)" in (rp / name).read_text().splitlines()[0]
    assert "AS PRINTED" not in (out / "timeseries.csv").read_text().splitlines()[0]
    a, b = read_csv(out / "timeseries.csv"), read_csv(rp / "timeseries.csv")
    col = lambda rows, c: np.array([float(r[c]) for r in rows])  # noqa: E731
    # unaffected columns agree to the solvers' tolerance (the step sequences differ: the error
    # test sees all 14 components); two runs each within 5 units of tolerance of the truth
    for c in ("r", "dbeta_dm", "dr_dKr"):
        assert (np.abs(col(a, c) - col(b, c)) / (ATOL + RTOL * np.abs(col(a, c)))).max() < 10
    assert np.abs(col(a, "dr_dlf") - col(b, "dr_dlf")).max() > 1e-3


@pytest.mark.parametrize("argv, match", [
    (["--as-printed", "A.9"], "--as-printed 'A.9': accepted 8, A.1"),
    (["--method", "euler"], "--method 'euler': accepted cvodes"),
])
def test_bad_cli_input_exits_2_with_one_line(tmp_path, capsys, argv, match):
    assert cli.main(["study", "--out", str(tmp_path / "o"), "--quiet", *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_existing_directory_needs_force(tmp_path, capsys):
    d = tmp_path / "o"
    d.mkdir()
    (d / "keep.txt").write_text("mine")
    assert cli.main(["study", "--out", str(d), "--quiet"]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert (d / "keep.txt").read_text() == "mine"


def test_interrupted_run_leaves_nothing(tmp_path, monkeypatch, capsys):
    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_figures", boom)
    assert cli.main(["study", "--out", str(tmp_path / "o"), "--quiet"]) == 130  # 128 + SIGINT, not the bad-input 2
    assert list(tmp_path.iterdir()) == []
    assert capsys.readouterr().err == "fwsens: interrupted by SIGINT; no output was written\n"
