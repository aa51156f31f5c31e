"""Configuration files (issue 16.2): bounded reading, and one line naming file, field and value for each problem."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import pytest

from fwsens.app.cli import main as cli
from fwsens.app.io import config
from fwsens.app.io.config import ConfigError, load_config

BASE = """\
model = "bicycle_fws"
[vehicle]
preset = "study"
[maneuver]
kind = "step"
steering_wheel_deg = 60
ratio = 15
[run]
speeds_kmh = [40, 80]
t_end = 1.0
n_out = 11
method = "exact"
[output]
dir = "out"
formats = ["csv"]
"""


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def fails(tmp_path: Path, capsys, cfg: Path) -> str:
    """Run the CLI on ``cfg``: exit 2, one line, no output directory; returns the line."""
    assert cli.main(["run", str(cfg), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fwsens: error: "), err
    assert not (tmp_path / "out").exists()
    return err


# ---- reading the file ---------------------------------------------------------------------------------
def test_utf8_bom_is_accepted(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + BASE.encode())
    assert load_config(p).speeds_kmh == (40.0, 80.0)


def test_not_utf8_names_the_file(tmp_path, capsys):
    p = tmp_path / "latin1.toml"
    p.write_bytes(BASE.encode() + b"# V\xe4hicle\n")
    err = fails(tmp_path, capsys, p)
    assert f"{p}: cannot be read (not a text file" in err and "0xe4" in err, err


def read_in_child(statement: str, path: Path) -> str:
    """Run ``statement`` (reading ``PATH``) in a child with bounded memory and time; its error message.

    A child, so that a reader that blocks (a FIFO) or reads without end (/dev/zero) fails this
    test instead of hanging or exhausting the machine.
    """
    import resource
    import subprocess
    import sys

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    code = f"import sys\ntry:\n    {statement}\nexcept ValueError as exc:\n    print(exc)\n    sys.exit(3)"
    try:
        proc = subprocess.run([sys.executable, "-c", code.replace("PATH", repr(str(path)))], capture_output=True,
                              text=True, timeout=30, preexec_fn=limit)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"reading {path} blocked") from None
    assert proc.returncode == 3, (proc.returncode, proc.stderr[-500:])
    return proc.stdout


@pytest.mark.parametrize("special", ["fifo", "/dev/zero", "directory"])
def test_non_regular_files_are_refused_without_reading(tmp_path, special):
    if special == "fifo":
        path = tmp_path / "pipe.toml"
        os.mkfifo(path)
    else:
        path = tmp_path if special == "directory" else Path(special)
    msg = read_in_child("from fwsens.app.io.config import load_config; load_config(PATH)", path)
    assert msg.startswith(f"{path}: cannot be read (") and "accepted a regular file" in msg, msg


def test_size_limit(tmp_path, monkeypatch, capsys):
    p = write(tmp_path, BASE + "# " + "x" * 200 + "\n")
    monkeypatch.setattr(config, "MAX_CONFIG_BYTES", 100)
    err = fails(tmp_path, capsys, p)
    assert "accepted at most 100 bytes" in err and str(p) in err, err
    assert config.MAX_CONFIG_BYTES < os.path.getsize(p)


# ---- one line naming file, field and value ----------------------------------------------------------------
BAD = [
    ("nested", "x = " + "[" * 500 + "]" * 500 + "\n" + BASE, ["not valid TOML", "nested too deeply"]),
    ("file-not-string", BASE.replace('kind = "step"\nsteering_wheel_deg = 60\nratio = 15', 'kind = "table"\nfile = 5'),
     ["[maneuver] file = 5 is not a string"]),
    ("sine-t0", BASE.replace('kind = "step"\nsteering_wheel_deg = 60',
                             'kind = "sine"\namplitude_deg = 10\nfrequency_hz = 0.5\nt0 = 1e15'),
     ["[maneuver]", "t0 = 1000000000000000.0 is out of range; accepted [0, 3600] s"]),
    ("speeds-round-to-duplicates",
     BASE.replace("speeds_kmh = [40, 80]", "speeds_kmh = { start = 20, stop = 20.000000000001, step = 1e-13 }"),
     ["[run] speeds_kmh", "step = 1e-13", "repeated"]),
    ("lf-overflows", BASE.replace('preset = "study"', 'preset = "study"\nlf = 1e300'),
     ["[vehicle] lf = 1e+300", "not finite"]),
    ("samples", BASE.replace("n_out = 11", "n_out = 1000000").replace("[40, 80]", "[20, 40, 60]"),
     ["[run] n_out = 1000000 x 3 speeds = 3000000 samples", "accepted at most"]),
    ("empty-dir", BASE.replace('dir = "out"', 'dir = ""'), ["[output] dir = '' is empty"]),
    ("long-value", BASE.replace('preset = "study"', 'preset = "' + "a" * 100_000 + '"'),
     ["[vehicle] preset = 'aaaa", "accepted 'study'"]),
]


@pytest.mark.parametrize("text, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_config_one_line(tmp_path, capsys, text, words):
    err = fails(tmp_path, capsys, write(tmp_path, text))
    for w in words:
        assert w in err, err
    assert len(err) < 1000


def test_long_value_is_truncated_in_the_message(tmp_path):
    cfg = write(tmp_path, BASE.replace('method = "exact"', 'method = "' + "x" * 100_000 + '"'))
    with pytest.raises(ConfigError) as info:
        load_config(cfg)
    msg = str(info.value)
    assert len(msg) < 1000 and "[run] method = 'xxx" in msg and "accepted 'cvodes'" in msg, msg
