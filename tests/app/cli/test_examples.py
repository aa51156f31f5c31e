"""``fwsens examples DIR``: the shipped configurations for a user without the repository."""

from __future__ import annotations

import subprocess
import sys

from fwsens.app.cli.main import main
from tests.support import ROOT


def test_examples_are_every_shipped_configuration_and_run_where_they_land(tmp_path, capsys):
    out = tmp_path / "ex"
    assert main(["examples", str(out), "--quiet"]) == 0
    shipped = sorted(p.name for p in (ROOT / "examples").glob("*.toml"))
    assert sorted(p.name for p in out.glob("*.toml")) == shipped and len(shipped) >= 6
    for name in shipped:
        assert (out / name).read_text() == (ROOT / "examples" / name).read_text()
    # they work from there (paths in them are relative to the file)
    assert main(["synth", str(out / "synth.toml"), "--quiet"]) == 0
    assert (out / "synth-out" / "fit.toml").is_file()
    assert main(["examples", str(out)]) == 2  # not over an existing folder without --force
    assert "exists; pass --force" in capsys.readouterr().err


def test_the_help_names_the_examples_command():
    help_text = subprocess.run([sys.executable, "-m", "fwsens", "--help"], capture_output=True, text=True,
                               cwd=ROOT).stdout
    assert "fwsens examples ex && fwsens synth ex/synth.toml" in help_text and "examples" in help_text
