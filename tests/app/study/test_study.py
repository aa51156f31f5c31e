"""`fwsens study` end to end: files, and numbers recomputed independently from the solver."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens.analysis import histories
from fwsens.app.cli import main as cli
from fwsens.app.study import report
from fwsens.model.inputs import StepSteer
from tests.support import ROOT

STUDY = StepSteer(steering_wheel_deg=60, ratio=15)
RTOL, ATOL = 1e-8, 1e-10


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


@pytest.fixture(scope="module")
def out(full_study) -> Path:
    return full_study[0]  # the session's one full study (conftest.py)


def test_all_outputs_exist(out):
    figs = sorted(p.name for p in (out / "figures").glob("fig*.png"))
    assert [f[:5] for f in figs] == [f"fig{n:02d}" for n in range(2, 20)]
    assert "fig12_dbeta_dlf.png" in figs and "fig19_normalized_r_80kmh.png" in figs
    for name in ("timeseries.csv", "rankings.csv", "events.csv", "claims.csv", "comparison.csv", "dynamics.csv",
                 "report.md", "report.html"):
        assert (out / name).stat().st_size > 0
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 18  # every figure embedded, not linked
    assert 'src="figures/' not in html
    assert not list(out.parent.glob(".*partial*"))


def test_the_report_opens_alone_in_a_headless_browser(out, tmp_path):
    """report.html copied alone into an empty folder: every figure shows, every formula is laid out as MathML."""
    from tests.app.io.test_htmlreport import inspect_in_browser

    text = (out / "report.html").read_text()
    result = inspect_in_browser(text, tmp_path)
    assert len(result["images"]) == 18 and all(w > 0 for w in result["images"])
    assert result["resources"] == [] and result["notes"] == 0  # nothing loaded, no formula left unconverted
    maths = result["maths"]
    assert len(maths) == text.count("<math") > 9
    assert all(w > 0 and h > 0 for w, h in (m["box"] for m in maths))
    display = [m for m in maths if m["display"] == "block"]
    inline = [m for m in maths if m["display"] != "block"]
    assert display and inline and max(m["box"][1] for m in display) > 3 * min(m["box"][1] for m in inline)


def test_replays_by_default_are_the_misprints_solved_exactly(out):
    assert sorted(p.name for p in out.glob("as-printed-*")) == ["as-printed-8", "as-printed-A5"]
    for eq, folder in (("8", "as-printed-8"), ("A.5", "as-printed-A5")):
        head = (out / folder / "timeseries.csv").read_text().splitlines()[:4]
        assert head[1].startswith(f"# WARNING: computed with the study's printed Eq. ({eq})")
        assert any(line.startswith("# method exact;") for line in head)


def test_unstable_replay_is_flagged_everywhere(out):
    rp = out / "as-printed-8"
    for name in ("timeseries.csv", "rankings.csv", "events.csv", "claims.csv"):
        header = [line for line in (rp / name).read_text().splitlines() if line.startswith("#")]
        assert any("UNSTABLE" in line for line in header), name
    text = (rp / "report.md").read_text()
    assert "**The sensitivity system is then UNSTABLE**" in text
    assert "> **These figures show an unstable replay:**" in text
    assert "UNSTABLE" not in (out / "as-printed-A5" / "report.md").read_text().split("## Summary")[0]
    # growth rates in the warning are the eigenvalues of the printed system: A(2,2) with the wrong sign
    m = fwsens.load_model("bicycle_fws").with_variant("printed_8")
    lam = np.linalg.eigvals(m.jac(0.0, np.zeros(m.n_y), None, speed_kmh=80.0, delta=0.0)).real.max()
    assert f"80 km/h (+{lam:.3g} 1/s)" in (rp / "events.csv").read_text()


def test_each_replay_report_shows_the_equation_substituted(out):
    for folder, eq in (("as-printed-8", "8"), ("as-printed-A5", "A.5")):
        text = (out / folder / "report.md").read_text()
        assert f"## The equation substituted: Eq. ({eq}) as printed" in text
        assert "## Equations (derived" not in text


def test_timeseries_columns_and_values(out, model):
    rows = read_csv(out / "timeseries.csv")
    cols = list(rows[0])
    assert cols[:4] == ["speed_kmh", "t", "beta", "r"]
    assert cols[4:10] == ["dbeta_dm", "dbeta_dI", "dbeta_dKf", "dbeta_dKr", "dbeta_dlf", "dbeta_dlr"]
    assert cols[-1] == "dr_dlr" and len(cols) == 16
    assert len(rows) == 6 * 301
    sel = [r for r in rows if float(r["speed_kmh"]) == 60.0]
    y = np.array([[float(r[c]) for c in cols[2:]] for r in sel])
    ref = fwsens.simulate(model, speed_kmh=60, steer=STUDY, method="exact").coupled
    assert (np.abs(y - ref) / (ATOL + RTOL * np.abs(ref))).max() < 5


@pytest.mark.parametrize("speed, state, criterion", [(40.0, "beta", "settled"), (80.0, "r", "end"),
                                                     (80.0, "r", "peak"), (40.0, "r", "rms")])
def test_rankings_recomputed(out, model, nominal, speed, state, criterion):
    from fwsens.analysis.equilibrium import steady_state

    rows = [r for r in read_csv(out / "rankings.csv")
            if float(r["speed_kmh"]) == speed and r["state"] == state and r["criterion"] == criterion]
    assert [int(r["rank"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    ex = fwsens.simulate(model, speed_kmh=speed, steer=STUDY, method="exact")
    i = model.state_names.index(state)
    norm = 0.01 * nominal * ex.sensitivities[:, i, :]  # (n_t, n_b)
    if criterion == "settled":
        want = 0.01 * nominal * steady_state(model, nominal, speed, STUDY.front_wheel_rad).dz_db[i]
    elif criterion == "end":
        want = norm[-1]
    elif criterion == "peak":
        want = norm[np.argmax(np.abs(norm), axis=0), np.arange(6)]
    else:
        want = np.sign(norm[np.argmax(np.abs(norm), axis=0), np.arange(6)]) * np.sqrt(
            np.trapezoid(norm**2, ex.t, axis=0) / 3.0)
    order = [model.parameter_names[j] for j in np.argsort(-np.abs(want), kind="stable")]
    assert [r["parameter"] for r in rows] == order
    got = {r["parameter"]: float(r["value"]) for r in rows}
    for j, p in enumerate(model.parameter_names):
        assert abs(got[p] - want[j]) <= 5 * 0.01 * nominal[j] * (ATOL + RTOL * np.abs(ex.sensitivities[:, i, j]).max())
    if criterion == "settled":
        assert got["I"] == 0.0  # the steady state does not depend on the inertia: exactly zero, not rounding


def _exact_at(model, speed, times):
    return fwsens.simulate(model, speed_kmh=speed, steer=STUDY, t=np.array([0.0, *times]), method="exact").coupled[1:]


def test_every_zero_point_is_a_root_of_the_exact_solution(out, model):
    rows = [r for r in read_csv(out / "events.csv") if r["kind"] == "zero"]
    assert len(rows) > 20
    for r in rows:
        t, k = float(r["t"]), model.coupled_names.index(r["quantity"])
        before, after = _exact_at(model, float(r["speed_kmh"]), [t - 1e-6, t + 1e-6])[:, k]
        assert before * after < 0, (r, before, after)  # a sign change within 1e-6 s of the reported time


def test_settling_and_steady_state_recomputed(out, model, nominal):
    V = 80 / 3.6
    z_ss = -np.linalg.solve(model.A(nominal, V_mps=V), model.B(nominal, V_mps=V)[:, 0] * STUDY.front_wheel_rad)
    (row,) = [r for r in read_csv(out / "events.csv")
              if float(r["speed_kmh"]) == 80.0 and r["quantity"] == "r" and r["kind"] == "settling"]
    assert float(row["value"]) == pytest.approx(z_ss[1], rel=1e-10)
    t = float(row["t"])
    dev = np.abs(_exact_at(model, 80.0, [t - 1e-6, t + 1e-6])[:, 1] - z_ss[1]) - 0.02 * abs(z_ss[1])
    assert dev[0] > 0 > dev[1]  # the last exit from the 2% band, to 1e-6 s
    text = (out / "report.md").read_text()
    assert f"{np.rad2deg(z_ss[1]):.3g} deg/s at 80" in text


def test_report_has_claims_rankings_errata_and_dynamics(out):
    text = (out / "report.md").read_text()
    assert "## The study's findings, checked" in text
    claims_rows = [line for line in text.splitlines() if re.match(r"\| P\d+ \|", line)]
    assert [line.split("|")[1].strip() for line in claims_rows] == [f"P{k}" for k in range(1, 52)]
    assert "## Dominant design variables: published and computed orders" in text
    for fig in (16, 17, 18, 19):
        assert f"**Fig. {fig}: " in text
    assert "## Errata of the study" in text and "| (8) | row 2, col 2 |" in text and "| (A.5) | row 2 |" in text
    assert "Misprints in the study's text:" in text and "caption of Fig. 9" in text
    assert "## Dynamics of the vehicle per speed" in text and "deg/g" in text
    assert "python -m codegen" not in text and "`fwsens verify`" in text
    assert "$$" in text and "```latex" not in text
    assert "overtakes" in text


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

    monkeypatch.setattr(report, "write_report", boom)
    # the smallest study (no replays): interrupted while its report is written
    assert cli.main(["study", "--out", str(tmp_path / "o"), "--quiet", "--no-replays"]) == 130  # 128 + SIGINT, not 2
    assert list(tmp_path.iterdir()) == []
    assert capsys.readouterr().err == "fwsens: interrupted by SIGINT; no output was written\n"


def test_each_run_is_handed_on_as_soon_as_it_is_finished():
    from fwsens.app.study import study

    seen = []
    s = study.run(replays=["A.5", "8"], sweep_step_kmh=None, speeds=(40.0, 80.0),
                  on_run=lambda r: seen.append((r.replay, len(seen))))
    assert seen == [(None, 0), ("A.5", 1), ("8", 2)] and [r.replay for r in s.runs] == [None, "A.5", "8"]


@pytest.mark.slow
def test_sigterm_while_figures_are_drawn_leaves_nothing_and_no_worker(tmp_path):
    """The figure workers run while the study is computed: a SIGTERM then stops them before the partial output is
    removed (none writes into a removed folder) and none outlives the command."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "fwsens", "study", "--out", "o", "--quiet", "--no-replays"],
                            cwd=tmp_path, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".o.partial-*/figures/*.png")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted by SIGTERM" in err and err.count("\n") == 1
    # nothing of the command's process group is left: its workers, multiprocessing's forkserver and resource
    # tracker end with it (they can stay zombies for a moment, until init reaps them)
    deadline = time.monotonic() + 10
    while True:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "a process of the study's group outlived it by 10 s"
        time.sleep(0.05)
    assert list(tmp_path.iterdir()) == []  # and none wrote after the partial output was removed


def test_the_report_says_per_speed_whether_the_study_s_step_stays_linear(out):
    """The run table of the range of validity: the largest lateral acceleration, recomputed here from the states as
    a_y = V (beta' + r) with beta' from the model's A and B, and the verdict against 0.4 g."""
    text = (out / "report.md").read_text()
    section = text.split("## Range of validity of the runs")[1].split("\n## ")[0]
    rows = [line.split("|")[1:-1] for line in section.splitlines() if line.startswith("| 1") or line.startswith("| 2")
            or line.startswith("| 4") or line.startswith("| 6") or line.startswith("| 8")]
    assert [float(r[0]) for r in rows] == [20.0, 40.0, 60.0, 80.0, 100.0, 120.0]
    model = fwsens.load_model("bicycle_fws")
    b = model.nominal
    for r in rows:
        v = float(r[0])
        res = fwsens.simulate(model, speed_kmh=v, steer=STUDY, method="exact")
        A, B = model.A(b, speed_kmh=v), model.B(b, speed_kmh=v)[:, 0]
        beta_dot = res.states @ A[0] + B[0] * STUDY.front_wheel_rad
        a_y = v / 3.6 * (beta_dot + res.states[:, 1])
        g = float(np.abs(a_y).max()) / 9.80665
        assert r[3].strip() == f"{g:.3g}"  # as the table rounds it
        assert (r[4].strip() == "yes") == (g <= 0.4 and float(r[1]) <= 4 and float(r[2]) <= 4)
    assert "leaves the linear model's range of validity at" in text.split("## Set-up")[0]


def test_every_overshoot_and_hump_of_events_csv_satisfies_the_definition_in_its_header(out):
    """events.csv prints its definitions; each overshoot and hump row is checked against them, with the curve's
    largest magnitude and final value taken from timeseries.csv and the settling rows."""
    for folder in (out, out / "as-printed-A5"):
        text = (folder / "events.csv").read_text()
        header = " ".join(line[2:] for line in text.splitlines() if line.startswith("#"))
        assert histories.EVENT_DEFINITIONS in header
        ev = read_csv(folder / "events.csv")
        series = read_csv(folder / "timeseries.csv")
        finals = {(e["speed_kmh"], e["quantity"]): float(e["value"]) for e in ev if e["kind"] == "settling"}
        checked = 0
        for e in ev:
            if e["kind"] not in ("overshoot", "hump"):
                continue
            q, v = e["quantity"], e["speed_kmh"]
            scale = max(abs(float(row[q])) for row in series if row["speed_kmh"] == v)
            final, value = finals[(v, q)], float(e["value"])
            visible = histories.VISIBLE * scale
            beyond = (value - final) * np.sign(final)
            if e["kind"] == "overshoot":
                assert beyond > visible and beyond <= histories.HUMP_EXCESS * abs(final), e
            elif np.sign(value) == np.sign(final):
                assert beyond > histories.HUMP_EXCESS * abs(final) and beyond > visible, e
            else:
                assert abs(value) > visible, e  # the wrong way, visibly
            checked += 1
        assert checked > 5


def test_the_study_of_another_vehicle_and_step_from_the_command_line(tmp_path, capsys):
    """--set/--preset and --steer-deg/--ratio: the claims are evaluated for that vehicle and step; bad values are one
    line and exit 2 before anything is written."""
    out = tmp_path / "swapped"
    assert cli.main(["study", "--out", str(out), "--quiet", "--no-replays", "--set", "lf=1.5", "--set", "lr=1.16",
                     "--steer-deg", "-40", "--ratio", "16"]) == 0
    claims_rows = read_csv(out / "claims.csv")
    assert len(claims_rows) == 51
    by = {r["finding"]: r for r in claims_rows}
    assert by["P24"]["verdict"] == "not tested" and "UNSTABLE" in by["P24"]["why"]
    text = (out / "report.md").read_text()
    assert "lf | 1.5 |" in text.replace("$l_{f}$", "lf")
    assert "step steer -40 deg at the steering wheel / ratio 16" in text
    suv = tmp_path / "suv"
    assert cli.main(["study", "--out", str(suv), "--quiet", "--no-replays", "--preset", "suv"]) == 0
    assert len(read_csv(suv / "claims.csv")) == 51
    capsys.readouterr()
    for flags, message in ((["--set", "zz=1"], "unknown design variable(s) ['zz']"),
                           (["--set", "lf=-1"], "params['lf'] = -1.0 is out of range"),
                           (["--preset", "tank"], "--preset = 'tank' is unknown"),
                           (["--steer-deg", "0"], "--steer-deg 0: accepted a non-zero"),
                           (["--set", "lf"], "--set 'lf': accepted NAME=VALUE")):
        assert cli.main(["study", "--out", str(tmp_path / "bad"), *flags]) == 2, flags
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
        assert not (tmp_path / "bad").exists()
