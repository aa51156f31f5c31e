"""Your own model without a fork: a model file anywhere, built into a per-user cache and loaded by path."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import fwsens
from fwsens._resources import install_command
from fwsens.analysis.validity import outputs
from fwsens.model import build as modelbuild
from fwsens.model.inputs import StepSteer
from tests.model.test_add_model import MODEL as CHECKOUT_MODEL

pytest.importorskip("sympy")
pytest.importorskip("jinja2")

# the add-a-model guide's model, as a file outside any checkout: the spec types from the installed package
MODEL = (CHECKOUT_MODEL.replace("from codegen.spec import", "from fwsens.codegen.spec import")
         .replace('name="yaw_lag"', 'name="{name}"').replace("0.15, lower=0.0", "{tau}, lower=0.0"))


def write_model(folder: Path, name: str = "yaw_lag", tau: float = 0.15) -> Path:
    path = folder / f"{name}.py"
    text = textwrap.dedent(MODEL).format(name=name, tau=tau)
    assert f'name="{name}"' in text and "fwsens.codegen.spec" in text  # the substitutions took
    path.write_text(text)
    return path


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FWSENS_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def analytic(t: np.ndarray, tau: float) -> np.ndarray:
    V, delta, L = 20.0, np.deg2rad(4.0), 2.66
    r_ss = V * delta / L
    return np.stack([-r_ss / L * (1 - np.exp(-t / tau)), -r_ss * t / tau**2 * np.exp(-t / tau)], axis=1)


@pytest.mark.parametrize("method", ["exact", "cvodes", "lsoda"])
def test_model_file_builds_and_runs_with_every_backend(tmp_path, cache, method):
    path = write_model(tmp_path)
    model = fwsens.load_model(path)
    assert model.name == "yaw_lag" and model.linear and model.source == str(path.resolve())
    t = np.linspace(0, 1, 101)
    res = fwsens.simulate(model, speed_kmh=72, steer=StepSteer(steering_wheel_deg=60, ratio=15), t=t, method=method)
    want = analytic(t, 0.15)
    e = np.abs(res.sensitivities[:, 0, :] - want) / (1e-10 + 1e-8 * np.abs(want))
    assert e.max() < 5, e.max()


def test_second_load_uses_the_cache_and_a_changed_source_builds_anew(tmp_path, cache, monkeypatch):
    path = write_model(tmp_path)
    first = modelbuild.build_model(path)
    calls = []
    monkeypatch.setattr(modelbuild, "_compile", lambda *a: calls.append(a))
    assert modelbuild.build_model(path) == first and calls == []  # up to date: nothing compiled
    monkeypatch.undo()
    monkeypatch.setenv("FWSENS_CACHE", str(cache))
    write_model(tmp_path, tau=0.3)  # edited source: a new key, never the stale entry
    second = modelbuild.build_model(path)
    assert second != first
    res = fwsens.simulate(fwsens.load_model(path), speed_kmh=72, steer=StepSteer(steering_wheel_deg=60, ratio=15),
                          t=np.linspace(0, 1, 11), method="exact")
    np.testing.assert_allclose(res.sensitivities[:, 0, :], analytic(res.t, 0.3), rtol=1e-10, atol=1e-14)


def test_concurrent_builds_of_one_model_do_not_corrupt_the_cache(tmp_path, cache):
    path = write_model(tmp_path)
    code = f"import fwsens; print(fwsens.load_model({str(path)!r}).kernel_function('A', 0, None, None, V_mps=20.0))"
    env = dict(os.environ, FWSENS_CACHE=str(cache))
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-1000:] for o in outs]
    assert len({o[0] for o in outs}) == 1
    entries = list((cache / "models").iterdir())
    assert [e.name for e in entries if not e.name.startswith(".")] == [modelbuild.entry_dir(path).name]
    assert not [e for e in entries if ".partial-" in e.name]


def test_user_model_pickles_and_loads_by_name_from_fwsens_models(tmp_path, cache, monkeypatch):
    path = write_model(tmp_path, name="lag_two")
    model = fwsens.load_model(path)
    again = pickle.loads(pickle.dumps(model))
    assert again.source == model.source and again.name == "lag_two"
    monkeypatch.setenv("FWSENS_MODELS", str(tmp_path))
    assert fwsens.load_model("lag_two").source == str(path.resolve())


@pytest.mark.parametrize(("text", "match"), [
    ("x = 1\n", "defines no build"),
    ("def build():\n    raise RuntimeError('boom')\n",
     "build\\(\\) failed at [a-z_]+\\.py line 2 \\(`raise RuntimeError\\('boom'\\)`\\): RuntimeError: boom"),
    ("import nonexistent_module_xyz\n", "importing it failed: ModuleNotFoundError"),
])
def test_bad_model_files_give_one_line(tmp_path, cache, text, match):
    path = tmp_path / "bad_model.py"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        fwsens.load_model(path)


@pytest.mark.parametrize(("name", "create", "match"), [("nope.py", False, "does not exist"),
                                                       ("notes.txt", True, "accepted a path to a .py"),
                                                       ("_private.py", True, "must be a Python identifier")])
def test_bad_model_paths(tmp_path, cache, name, create, match):
    if create:
        (tmp_path / name).write_text("x = 1\n")
    with pytest.raises(ValueError, match=match):
        modelbuild.model_file(tmp_path / name)


def _cli(*argv: str) -> tuple[int, str, str]:
    proc = subprocess.run([sys.executable, "-m", "fwsens", *argv], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ))
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.slow
def test_cli_build_then_run_a_config_naming_the_model_file(tmp_path, cache):
    write_model(tmp_path)
    rc, out, err = _cli("build", str(tmp_path / "yaw_lag.py"))
    assert rc == 0, err
    assert "yaw_lag: Yaw-rate first-order lag (linear; states r; design variables L, tau)" in out
    (tmp_path / "run.toml").write_text(textwrap.dedent("""\
        model = "yaw_lag.py"
        [maneuver]
        kind = "step"
        steering_wheel_deg = 60
        ratio = 15
        [run]
        speeds_kmh = [72]
        t_end = 1.0
        n_out = 11
        method = "exact"
        [output]
        formats = ["csv"]
        """))
    rc, _, err = _cli("run", str(tmp_path / "run.toml"), "--out", str(tmp_path / "out"), "--quiet")
    assert rc == 0, err
    import pandas as pd

    table = pd.read_csv(tmp_path / "out" / "sensitivities.csv", comment="#")
    got = {(t, p): v for t, p, v in zip(table.t, table.parameter, table.sensitivity)}
    want = analytic(np.array([1.0]), 0.15)[0]
    assert got[1.0, "L"] == pytest.approx(want[0], rel=1e-10)
    assert got[1.0, "tau"] == pytest.approx(want[1], rel=1e-10)


def test_cli_lists_model_files_and_says_its_version(tmp_path, cache):
    write_model(tmp_path, name="lag_three")
    rc, out, _ = _cli("--models", str(tmp_path), "models")
    assert rc == 0 and f"lag_three: model file {tmp_path / 'lag_three.py'}" in out
    rc, out, _ = _cli("--version")
    assert rc == 0 and out.strip() == f"fwsens {fwsens.__version__}"


def test_run_headers_name_the_user_models_own_units(tmp_path, cache):
    from fwsens.app.cli import run

    write_model(tmp_path)
    assert run._units(str(tmp_path / "yaw_lag.py")) == ["rad/s", "m", "s"]
    assert run._units("bicycle_fws") == ["rad", "rad/s", "kg", "kg m^2", "N/rad", "m", "s"]


@pytest.mark.parametrize("command", [["build", "{file}"], ["latex", "{file}"], ["run", "{config}"]],
                         ids=["build", "latex", "run"])
def test_without_sympy_and_jinja2_a_model_file_is_one_line_naming_a_working_command(tmp_path, cache, command):
    """A wheel installed without the codegen extra: building a model file says, in one line, which command installs
    what is missing (one that needs no package index that knows fwsens), exit 2."""
    write_model(tmp_path)
    config = tmp_path / "run.toml"
    config.write_text('model = "yaw_lag.py"\n[maneuver]\nkind = "step"\n[run]\nspeeds_kmh = [72]\n')
    args = [a.format(file=tmp_path / "yaw_lag.py", config=config) for a in command]
    script = ("import sys; sys.modules['sympy'] = None; sys.modules['jinja2'] = None  # not installed\n"
              "from fwsens.app.cli.main import main\nsys.exit(main(sys.argv[1:]))\n")
    proc = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(Path(fwsens.__file__).parents[1])})
    assert proc.returncode == 2, proc.stderr
    want = install_command(modelbuild.codegen_requirements())  # this Python's pip: a bare pip may be another's
    assert want.startswith(f"{sys.executable} -m pip install ")
    assert proc.stderr.count("\n") == 1 and "needs sympy and jinja2 (not installed)" in proc.stderr, proc.stderr
    assert want in proc.stderr and "Traceback" not in proc.stderr


def test_freq_takes_a_model_file_and_gives_its_closed_form(tmp_path, cache):
    """fwsens freq --model yaw_lag.py: r/delta = (V/L) / (1 + j w tau), its derivatives by hand, no yaw resonance
    (a first-order lag is monotone) and a -3 dB bandwidth at w = 1/tau."""
    import pandas as pd

    write_model(tmp_path)
    rc, _, err = _cli("freq", "--model", str(tmp_path / "yaw_lag.py"), "--speeds", "72", "--out",
                      str(tmp_path / "fq"), "--quiet")
    assert rc == 0, err
    table = pd.read_csv(tmp_path / "fq" / "frequency.csv", comment="#")
    assert set(table.output) == {"r"}
    V, L, tau = 20.0, 2.66, 0.15
    for p, rows in table.groupby("parameter"):
        w = rows.omega.to_numpy()
        G = (V / L) / (1 + 1j * w * tau)
        np.testing.assert_allclose(rows.magnitude, np.abs(G), rtol=1e-12)
        np.testing.assert_allclose(rows.phase, np.angle(G), rtol=1e-12, atol=1e-15)
        dG = -G / L if p == "L" else -G * 1j * w / (1 + 1j * w * tau)
        np.testing.assert_allclose(rows.d_magnitude, np.real(np.conj(G) * dG) / np.abs(G), rtol=1e-9, atol=1e-12)
    res = pd.read_csv(tmp_path / "fq" / "resonance.csv", comment="#")
    assert res.peak_omega.isna().all() and res.bandwidth.to_numpy() == pytest.approx(1 / tau, rel=1e-9)
    rc, _, err = _cli("freq", "--model", "tank", "--out", str(tmp_path / "nl"))
    assert rc == 2 and "--model 'tank' is unknown; accepted a shipped model" in err


def test_model_listings_show_only_model_files_and_a_cache_hit_says_so(tmp_path, cache):
    write_model(tmp_path, name="lag_four")
    (tmp_path / "plot_results.py").write_text("import matplotlib\nprint('a script, not a model')\n")
    (tmp_path / "half_written.py").write_text("def build(:\n")  # not Python
    (tmp_path / "notes_build.py").write_text("build = 3  # a name, not a function\n")
    rc, out, _ = _cli("--models", str(tmp_path), "models")
    assert rc == 0 and "lag_four: model file" in out
    assert not any(n in out for n in ("plot_results", "half_written", "notes_build"))
    rc, out, err = _cli("build", str(tmp_path / "lag_four.py"))
    assert rc == 0 and "built in " in out and "up to date" not in out, err
    rc, out, err = _cli("build", str(tmp_path / "lag_four.py"))
    assert rc == 0 and "up to date in the cache, not built again" in out and "built in" not in out, err


def test_latex_of_a_user_model_names_neither_the_study_nor_make_generate(tmp_path, cache):
    write_model(tmp_path)
    rc, out, err = _cli("latex", str(tmp_path / "yaw_lag.py"))
    assert rc == 0, err
    assert "\\dot{r}" in out and "the study" not in out and "make generate" not in out
    assert "build it again (fwsens build" in out  # how a user regenerates it
    rc, out, _ = _cli("latex", "bicycle_fws")
    assert rc == 0 and "(the study's Eq. 3)" in out  # the study's model keeps the study's names
    rc, out, _ = _cli("latex", "bicycle_4ws")
    assert rc == 0 and "the study's" not in out  # another shipped model: not the study's equations


SINGULAR = '''
import sympy as sp
from fwsens.codegen.spec import ModelSpec, Quantity, solve_derivatives


def build():
    b, r, bd, rd, d, V = sp.symbols("beta r beta_dot r_dot delta_f V", real=True)
    k = sp.Symbol("k", positive=True)
    balances = [bd + rd - k * d, 2 * bd + 2 * rd - 2 * k * d]  # the same balance twice: r' is not determined
    rhs = {how}
    return ModelSpec(name="{name}", title="t", description="d",
                     states=(Quantity(b, "beta", "rad", "side slip"), Quantity(r, "r", "rad/s", "yaw rate")),
                     design_variables=(Quantity(k, "k", "1/s", "gain", 1.0, lower=0.0),),
                     inputs=(Quantity(d, "delta_f", "rad", "steer"),),
                     fixed=(Quantity(V, "V", "m/s", "speed", 20.0, lower=0.0, upper=100.0),), rhs=rhs)
'''


@pytest.mark.parametrize("how, want", [
    ("tuple(sp.solve(balances, [bd, rd], dict=True)[0][x] for x in (bd, rd))",
     ["build() failed at singular_a.py line", "sp.solve(balances", "KeyError", "solve_derivatives"]),
    ("solve_derivatives(balances, [bd, rd])",
     ["build() failed at singular_b.py line", "the balances are singular (rank 1 of 2): they do not determine "
      "r_dot"]),
], ids=["sympy-solve", "solve_derivatives"])
def test_balances_that_cannot_be_solved_say_where_and_why(tmp_path, cache, how, want):
    name = "singular_a" if "sp.solve" in how else "singular_b"
    (tmp_path / f"{name}.py").write_text(SINGULAR.format(how=how, name=name))
    rc, _, err = _cli("build", str(tmp_path / f"{name}.py"), "--quiet")
    assert rc == 2 and err.count("\n") == 1, err
    for w in want:
        assert w in err, (w, err)


def test_solve_derivatives_gives_the_study_models_right_hand_side():
    """Against sympy.solve (the shipped helper's way): the bicycle balances solved as a linear system."""
    import sympy as sp

    from codegen.models import _bicycle
    from codegen.spec import solve_derivatives

    s = _bicycle.symbols()
    delta = sp.Symbol("delta_f", real=True)
    alpha_f = s["beta"] + s["lf"] * s["r"] / s["V"] - delta
    alpha_r = s["beta"] - s["lr"] * s["r"] / s["V"]
    want = _bicycle.linear_balances(s, alpha_f, alpha_r)
    F_f, F_r = -2 * s["Kf"] * alpha_f, -2 * s["Kr"] * alpha_r
    got = solve_derivatives([s["m"] * s["V"] * (s["beta_dot"] + s["r"]) - F_f - F_r,
                             s["I"] * s["r_dot"] - s["lf"] * F_f + s["lr"] * F_r], [s["beta_dot"], s["r_dot"]])
    assert all(sp.simplify(g - w) == 0 for g, w in zip(got, want, strict=True))


def test_the_guides_template_has_outputs_checked_against_independent_computations(tmp_path, cache):
    """docs/guide/models/bicycle_relax.py, the README's template: a_y = V (beta' + r) against a finite difference
    of the solution in time, and the outputs' sensitivities against central differences in the design variables."""
    from tests.support import ROOT

    path = tmp_path / "bicycle_relax.py"
    path.write_text((ROOT / "docs" / "guide" / "models" / "bicycle_relax.py").read_text())
    model = fwsens.load_model(path)
    assert model.output_names == ("alpha_f", "alpha_r", "a_y")
    steer, t = StepSteer(20, 15), np.linspace(0.0, 2.0, 4001)
    res = fwsens.simulate(model, speed_kmh=80, steer=steer, t=t, method="exact")
    out = outputs(res)
    V = 80 / 3.6
    beta_dot = np.gradient(res.states[:, 0], t)
    a_y = V * (beta_dot + res.states[:, 1])
    inner = slice(100, -10)  # central differences, after the first 0.05 s (the ideal step makes beta''' large there)
    np.testing.assert_allclose(out.values[inner, 2], a_y[inner], rtol=1e-4, atol=1e-5 * np.abs(a_y).max())
    b = model.params_vector(None)
    j = model.parameter_names.index("sigma_f")

    def central(h: float) -> np.ndarray:
        up, down = b.copy(), b.copy()
        up[j] += h
        down[j] -= h
        def values(p: np.ndarray) -> np.ndarray:
            return outputs(fwsens.simulate(model, p, speed_kmh=80, steer=steer, t=t, method="exact")).values

        return (values(up) - values(down)) / (2 * h)

    fd = central(1e-3 * b[j])  # truncation ~1e-6 of the values, rounding of the solutions ~1e-7 (the suite's 1e-5)
    np.testing.assert_allclose(out.sensitivities[:, :, j], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


@pytest.mark.parametrize("damage", ["truncate", "remove", "record"])
def test_a_broken_cache_entry_is_rebuilt_with_a_notice(tmp_path, cache, damage):
    """A truncated kernel .so crashed the loading process (SIGBUS in dlopen) or was refused with `make build`,
    which means nothing for a cached user model (issue 27): every file of a complete entry is checked against the
    digests recorded when it was built, and a broken entry is built again, with a CacheRepairWarning (API) or a
    line (fwsens build). In a subprocess: a crash must fail the test, not the suite."""
    path = write_model(tmp_path)
    want = fwsens.load_model(path).A(speed_kmh=72).tolist()
    folder = modelbuild.build_model(path)
    (so,) = folder.glob("_kernel*.so")
    if damage == "truncate":  # a new inode: this process has the old one mapped, which must stay whole
        part = so.with_name("part")
        part.write_bytes(so.read_bytes()[:1000])
        os.replace(part, so)
    elif damage == "remove":
        so.unlink()
    else:
        (folder.parent / modelbuild.COMPLETE).write_text("{not json")
    code = textwrap.dedent(f"""
        import warnings, fwsens
        from fwsens.errors import CacheRepairWarning
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = fwsens.load_model({str(path)!r})
        print([str(w.message) for w in caught if issubclass(w.category, CacheRepairWarning)])
        print(m.A(speed_kmh=72).tolist())
        """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    notices, A = proc.stdout.strip().splitlines()
    assert "is broken (" in notices and "building it again" in notices, notices
    assert eval(A) == want
    assert modelbuild._broken(folder.parent, folder) is None  # healed: the next load takes the fast path
    rc, _, err = _cli("build", str(path), "--quiet")
    assert rc == 0 and "broken" not in err
