"""CLI polish (issue 11, item 7): a fast --help, every option explained, escaped tables and HTML."""

from __future__ import annotations

import argparse
import io
import os
import subprocess
import sys
import textwrap

import pytest

import fwsens
from fwsens.app.cli import main as cli
from fwsens.app.cli import run
from fwsens.app.study import report, study
from fwsens.solvers import method_choices

HEAVY = ("scipy", "matplotlib")


def loaded_after(code: str) -> list[str]:
    """The heavy modules loaded by ``code`` in a fresh interpreter."""
    probe = f"import sys\n{code}\nprint(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    return eval(out.strip().splitlines()[-1])


@pytest.mark.parametrize("code", [
    "import fwsens",
    "import fwsens.app.cli.main; fwsens.app.cli.main.parser()",
    "import fwsens.app.cli.main\ntry:\n    fwsens.app.cli.main.main(['--help'])\nexcept SystemExit:\n    pass",
    "import fwsens.app.cli.main\ntry:\n    fwsens.app.cli.main.main(['run', '--help'])\nexcept SystemExit:\n    pass",
], ids=["import", "parser", "help", "run-help"])
def test_help_imports_neither_scipy_nor_matplotlib(code):
    assert loaded_after(code) == []


def test_lazy_package_keeps_its_names():
    from fwsens import Model, Result, SolverError, load_model, simulate

    assert fwsens.simulate is simulate and fwsens.load_model is load_model
    assert Result.__module__ == "fwsens.simulation.results" and Model.__module__ == "fwsens.model.core"
    assert issubclass(SolverError, Exception)
    assert fwsens.maneuvers.StepSteer().describe()
    assert set(fwsens.__all__) <= set(dir(fwsens))
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        fwsens.nope  # noqa: B018


def _actions(parser: argparse.ArgumentParser, prog: str = "fwsens"):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, f"{prog} {name}")
        elif not isinstance(action, argparse._HelpAction):
            yield prog, parser, action


def test_every_option_has_help_with_its_default():
    for prog, parser, action in _actions(cli.parser()):
        where = f"{prog} {'/'.join(action.option_strings) or action.dest}"
        assert action.help and action.help != argparse.SUPPRESS, where
        text = parser._get_formatter()._expand_help(action)
        if action.option_strings and not isinstance(action, argparse._VersionAction):
            assert "default" in text, (where, text)
        if action.default not in (None, False, [], argparse.SUPPRESS) and not isinstance(action.default, list):
            assert str(action.default) in text, (where, text)


@pytest.mark.parametrize("command, flag, expected", [
    ("study", "--method", tuple(method_choices())),
    ("study", "--format", study.FORMATS),
    ("freq", "--format", study.FORMATS),
    ("study", "--as-printed", tuple(fwsens.model.load_study_data()["replay_variants"])),
])
def test_finite_options_declare_their_choices(command, flag, expected):
    [action] = [a for p, _, a in _actions(cli.parser()) if p == f"fwsens {command}" and flag in a.option_strings]
    assert tuple(action.choices) == expected


def test_help_shows_choices_and_defaults(capsys):
    with pytest.raises(SystemExit):
        cli.main(["study", "--help"])
    out = capsys.readouterr().out
    assert "{cvodes,cvodes-sens,lsoda,vode-adams,dop853,exact,fd,auto}" in out
    assert "(default: auto)" in out and "(default: study-out)" in out and "{png,svg,pdf}" in out


def test_a_bad_choice_is_one_line_listing_the_choices(capsys):
    assert cli.main(["study", "--method", "euler"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "--method 'euler': accepted cvodes, cvodes-sens, lsoda, vode-adams, dop853, exact, fd, auto" in err


def _run_config(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(textwrap.dedent("""\
        model = "bicycle_fws"
        [maneuver]
        kind = "step"
        [run]
        speeds_kmh = [40, 80]
        t_end = 1.0
        n_out = 11
        [output]
        formats = ["csv"]
        """))
    return p


def test_run_summary_table_keeps_bracketed_units(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "250")
    assert cli.main(["run", str(_run_config(tmp_path)), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "speed [km/h]" in out and "K_us [mrad/(m/s^2)]" in out and "r/delta [1/s]" in out
    assert "(method exact)" in out  # the resolved backend, in the title


def test_summary_table_escapes_markup():
    from rich.console import Console

    class Cfg:
        model = "m [bold]x[/bold]"
        method = "exact"

        class maneuver:  # noqa: N801
            @staticmethod
            def describe():
                return "step [deg]"

    console = Console(record=True, width=200, file=io.StringIO())
    console.print(run.summary_table(Cfg, ["a [km/h]", "b"], [["[red]1[/red]", "stable"]]))
    text = " ".join(console.export_text().split())  # the title wraps at the table's width
    assert "m [bold]x[/bold]: step [deg] (method exact)" in text and "a [km/h]" in text and "[red]1[/red]" in text


def test_report_html_escapes_angle_brackets(tmp_path, model):
    lines = study.provenance(model, "cvodes", 1e-8, 1e-10).lines()
    md = "# report\n\n| a | b |\n|---|---|\n| d<state> | `x<y>` |\n\n" + "\n".join(f"{x}  " for x in lines)
    html = report.report_html(md, tmp_path)
    assert "sensitivity d&lt;state&gt;_d&lt;parameter&gt;" in html
    assert "<td>d&lt;state&gt;</td>" in html and "<code>x&lt;y&gt;</code>" in html
    assert "<state>" not in html and "<parameter>" not in html
    assert "<h1>report</h1>" in html and "<table>" in html  # Markdown itself still renders


def test_cli_constants_match_the_library():
    assert cli.METHOD_CHOICES == method_choices()
    assert cli.FIGURE_FORMATS == study.FORMATS


def test_a_reader_that_leaves_early_is_not_an_error():
    """`fwsens info | grep -q x`: the reader closes the pipe; fwsens stops quietly with SIGPIPE's status."""
    r, w = os.pipe()
    os.close(r)  # nobody reads: the first write gets EPIPE
    proc = subprocess.run([sys.executable, "-m", "fwsens", "info"], stdout=w, stderr=subprocess.PIPE, text=True,
                          timeout=60)
    os.close(w)
    assert proc.returncode == 141, proc.stderr
    assert proc.stderr == ""


def _parsers(parser: argparse.ArgumentParser, prog: str = "fwsens"):
    yield prog, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{prog} {name}")


def test_help_is_plain_text_without_rest_markup():
    """What --help prints is read in a terminal: no ``literal`` quotes, no :role:`x` (issue 26: the first line of
    fwsens --help showed ``fwsens``)."""
    for prog, parser in _parsers(cli.parser()):
        texts = [parser.format_help()] + [a.help or "" for a in parser._actions]
        for text in texts:
            assert "``" not in text and not any(f":{r}:`" in text for r in ("func", "mod", "class", "doc", "data")), \
                (prog, text[:200])


def test_presets_name_sources_a_user_can_read():
    """No source is a file of the repository's shared folder, which no user has (issue 26: shared/study.md)."""
    from fwsens.app.io.config import load_presets

    for name, preset in load_presets().items():
        assert "shared/" not in preset["source"], name
    assert "Time-domain state sensitivity analysis of a front-wheel-steering vehicle" in \
        load_presets()["study"]["source"]
