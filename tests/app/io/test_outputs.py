"""Output safety (issue 16.1): nothing lost, nothing stranded, whatever happens to the target meanwhile.

`fwsens.app.io.outputs.atomic_directory` builds a run's output under a hidden partial name
beside the target and publishes it by ``rename`` under a lock beside the target, after
checking again what is there. The ``--force`` rules are applied to what is at the target
when the output is published.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from fwsens.app.cli import main as cli
from fwsens.app.cli import run
from fwsens.app.io import outputs
from fwsens.app.io.outputs import MARKER, OutputConflict, atomic_directory
from tests.support import ROOT

CONFIG = """
model = "bicycle_fws"
[maneuver]
kind = "step"
steering_wheel_deg = 7.5  # inside the linear-tyre range: the only stderr lines are the ones these tests expect
[run]
speeds_kmh = [40, 80]
t_end = 1.0
n_out = 11
method = "exact"
[output]
dir = "{out}"
formats = ["csv"]
"""


def config(tmp_path: Path, out: str = "out", name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(CONFIG.format(out=out)))
    return p


def hidden(directory: Path) -> list[str]:
    """What a run may not leave beside its target: partial, displaced or lock entries."""
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


def one_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("fwsens: "), err
    return err


# ---- the target is resolved once ----------------------------------------------------------------------
def test_dotdot_target_with_force_replaces_in_place(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    cfg = config(tmp_path)
    assert cli.main(["run", str(cfg), "--quiet", "--out", "res"]) == 0
    (tmp_path / "res" / "stale.txt").write_text("from the first run")
    assert cli.main(["run", str(cfg), "--quiet", "--out", "res/../res", "--force"]) == 0, capsys.readouterr().err
    assert (tmp_path / "res" / "states.csv").is_file() and not (tmp_path / "res" / "stale.txt").exists()
    assert hidden(tmp_path) == []


def test_dotdot_output_dir_in_config(tmp_path, capsys):
    cfg = config(tmp_path, out="out/../out")
    assert cli.main(["run", str(cfg), "--quiet"]) == 0, capsys.readouterr().err
    assert (tmp_path / "out" / "states.csv").is_file()
    assert hidden(tmp_path) == []
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 0, capsys.readouterr().err
    assert (tmp_path / "out" / "states.csv").is_file() and hidden(tmp_path) == []


# ---- the marker -------------------------------------------------------------------------------------------
def test_marker_is_a_regular_file_naming_fwsens_and_the_run(tmp_path):
    cfg = config(tmp_path)
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    marker = tmp_path / "out" / MARKER
    assert marker.is_file() and not marker.is_symlink()
    text = marker.read_text()
    assert text.splitlines()[0] == outputs.MARKER_SIGNATURE
    assert "fwsens run c.toml" in text and "pid" not in text  # the run, but nothing that differs between runs


def _empty_file(d: Path) -> None:
    (d / MARKER).write_text("")


def _directory(d: Path) -> None:
    (d / MARKER).mkdir()


def _symlink(d: Path) -> None:
    genuine = d.parent / "genuine-marker"
    genuine.write_text(outputs.marker_text("fwsens run c.toml"))
    (d / MARKER).symlink_to(genuine)


def _foreign(d: Path) -> None:
    (d / MARKER).write_text("my notes on fwsens\n")


@pytest.mark.parametrize("forge, what", [(_empty_file, "an empty file"), (_directory, "a directory"),
                                         (_symlink, "a symbolic link"), (_foreign, "not written by fwsens")],
                         ids=["empty-file", "directory", "symlink", "foreign-content"])
def test_force_refuses_a_forged_marker(tmp_path, capsys, forge, what):
    cfg = config(tmp_path)
    home = tmp_path / "out"
    home.mkdir()
    (home / "thesis.tex").write_text("years of work")
    forge(home)
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "was not written by fwsens" in err and what in err, err
    assert (home / "thesis.tex").read_text() == "years of work"
    assert hidden(tmp_path) == []


# ---- what is at the target when the output is published ----------------------------------------------
def _appear_during_run(monkeypatch, target: Path, make) -> None:
    real = run.write_outputs

    def write_outputs(outcome, directory, progress=None):
        make(target)
        return real(outcome, directory, progress)

    monkeypatch.setattr(run, "write_outputs", write_outputs)


def _thesis(target: Path) -> None:
    target.mkdir()
    (target / "thesis.tex").write_text("years of work")


@pytest.mark.parametrize("force", [False, True], ids=["no-force", "force"])
def test_directory_appearing_during_the_run_is_kept(tmp_path, monkeypatch, capsys, force):
    cfg = config(tmp_path, out="results")
    target = tmp_path / "results"
    _appear_during_run(monkeypatch, target, _thesis)
    assert cli.main(["run", str(cfg), "--quiet"] + (["--force"] if force else [])) == 2
    err = one_line(capsys.readouterr().err)
    assert "appeared during the run" in err and "results.new" in err, err
    assert sorted(p.name for p in target.iterdir()) == ["thesis.tex"]
    kept = tmp_path / "results.new"
    assert (kept / "states.csv").is_file() and (kept / MARKER).is_file()
    assert hidden(tmp_path) == []


def _taken_over(target: Path) -> None:
    """Somebody removes the marker of an fwsens directory and keeps their work in it."""
    (target / MARKER).unlink()
    (target / "thesis.tex").write_text("years of work")


def _swapped(target: Path) -> None:
    """The fwsens directory is moved away and another one is put in its place."""
    target.rename(target.with_name("moved"))
    _thesis(target)


@pytest.mark.parametrize("change, kept", [(_taken_over, ["thesis.tex"]), (_swapped, ["thesis.tex"])],
                         ids=["marker-removed", "swapped"])
def test_force_rules_apply_at_publication(tmp_path, monkeypatch, capsys, change, kept):
    cfg = config(tmp_path, out="results")
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    target = tmp_path / "results"
    _appear_during_run(monkeypatch, target, change)
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "was not replaced" in err and "results.new" in err, err
    assert kept[0] in {p.name for p in target.iterdir()}
    assert (target / "thesis.tex").read_text() == "years of work"
    assert (tmp_path / "results.new" / "states.csv").is_file()
    assert hidden(tmp_path) == []


def _added(target: Path) -> None:
    (target / "notes.txt").write_text("my notes about this run")


def _changed(target: Path) -> None:
    (target / "states.csv").write_text("edited by hand")


def _removed(target: Path) -> None:
    (target / "states.csv").unlink()


@pytest.mark.parametrize("change, what", [(_added, "added 'notes.txt'"), (_changed, "changed 'states.csv'"),
                                          (_removed, "removed 'states.csv'")], ids=["added", "changed", "removed"])
def test_a_change_inside_the_target_during_a_force_run_keeps_it(tmp_path, monkeypatch, capsys, change, what):
    """A file written into (or changed in, or removed from) an fwsens directory while a --force run goes was
    deleted without a word (issue 27): only a changed inode or marker counted. Now any change keeps the target and
    the output goes to DIR.new, as the README promises."""
    cfg = config(tmp_path, out="results")
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    target = tmp_path / "results"
    before = sorted(p.name for p in target.iterdir())
    _appear_during_run(monkeypatch, target, change)
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"changed during the run ({what})" in err and "results.new" in err, err
    if change is _added:
        assert (target / "notes.txt").read_text() == "my notes about this run"
        assert sorted(p.name for p in target.iterdir()) == sorted(before + ["notes.txt"])
    if change is _changed:
        assert (target / "states.csv").read_text() == "edited by hand"
    assert (tmp_path / "results.new" / "states.csv").is_file()
    assert hidden(tmp_path) == []


def test_an_unchanged_target_is_replaced_by_force(tmp_path, capsys):
    cfg = config(tmp_path, out="results")
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    assert cli.main(["run", str(cfg), "--quiet", "--force"]) == 0
    assert not (tmp_path / "results.new").exists() and hidden(tmp_path) == []


@pytest.mark.parametrize("force", [False, True], ids=["no-force", "force"])
def test_an_empty_directory_appearing_during_the_run_is_kept(tmp_path, force):
    target = tmp_path / "res"
    with pytest.raises(OutputConflict, match="appeared during the run"):
        with atomic_directory(target, force=force) as tmp:
            target.mkdir()  # somebody's, about to be filled: not replaced although rename could
            (tmp / "who").write_text("run")
    assert target.is_dir() and list(target.iterdir()) == []
    assert (tmp_path / "res.new" / "who").read_text() == "run"
    assert hidden(tmp_path) == []


def _change_right_after_the_check(monkeypatch, target: Path, refill: bool) -> None:
    """The check of the target passes, then somebody takes the directory over before it is moved aside
    (and, with ``refill``, puts a new one at the target once it was moved)."""
    real = outputs._why_not_now

    def why_not_now(path, st, before, shown):
        reason = real(path, st, before, shown)
        if path.name == target.name:
            _taken_over(path)
        elif refill and path.name.startswith(f".{target.name}.old-"):
            target.mkdir()
            (target / "late.txt").write_text("written meanwhile")
        return reason

    monkeypatch.setattr(outputs, "_why_not_now", why_not_now)


def test_a_change_right_before_the_replacement_is_put_back(tmp_path, monkeypatch):
    target = tmp_path / "res"
    with atomic_directory(target) as tmp:
        (tmp / "who").write_text("first")
    _change_right_after_the_check(monkeypatch, target, refill=False)
    with pytest.raises(OutputConflict, match="not fwsens's any more") as info:
        with atomic_directory(target, force=True) as tmp:
            (tmp / "who").write_text("second")
    assert (target / "thesis.tex").read_text() == "years of work" and (target / "who").read_text() == "first"
    assert info.value.kept == tmp_path / "res.new" and (info.value.kept / "who").read_text() == "second"
    assert hidden(tmp_path) == []


def test_a_change_that_cannot_be_put_back_is_kept_and_named(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    target = tmp_path / "res"
    with atomic_directory(target) as tmp:
        (tmp / "who").write_text("first")
    _change_right_after_the_check(monkeypatch, target, refill=True)
    with pytest.raises(OutputConflict, match="what was at the target is in ") as info:
        with atomic_directory(target, force=True) as tmp:
            (tmp / "who").write_text("second")
    moved = tmp_path / str(info.value).rsplit(" is in ", 1)[1]
    assert moved.name.startswith(".res.old-") and (moved / "thesis.tex").read_text() == "years of work"
    assert (target / "late.txt").read_text() == "written meanwhile"
    assert (info.value.kept / "who").read_text() == "second"
    assert hidden(tmp_path) == [moved.name]


@pytest.mark.parametrize("force", [False, True], ids=["no-force", "force"])
def test_interleaved_runs_never_delete_the_earlier_output(tmp_path, force):
    target = tmp_path / "res"
    with pytest.raises(OutputConflict, match="appeared during the run") as info:
        with atomic_directory(target, force=force) as later:
            with atomic_directory(target, force=force) as earlier:
                (earlier / "who").write_text("earlier")
            assert (target / "who").read_text() == "earlier"
            (later / "who").write_text("later")
    assert (target / "who").read_text() == "earlier"
    assert info.value.kept == tmp_path / "res.new" and (info.value.kept / "who").read_text() == "later"
    assert hidden(tmp_path) == []


def test_concurrent_threads_to_one_target(tmp_path):
    target = tmp_path / "res"
    both_started = threading.Barrier(2, timeout=10)
    conflicts: list[OutputConflict] = []

    def one_run(name: str) -> None:
        try:
            with atomic_directory(target, force=True) as tmp:
                both_started.wait()
                (tmp / "who").write_text(name)
        except OutputConflict as exc:
            conflicts.append(exc)

    threads = [threading.Thread(target=one_run, args=(n,)) for n in ("a", "b")]
    for th in threads:
        th.start()
    for th in threads:
        th.join(20)
    assert len(conflicts) == 1
    published, kept = (target / "who").read_text(), (conflicts[0].kept / "who").read_text()
    assert {published, kept} == {"a", "b"}
    assert hidden(tmp_path) == []


def test_failed_cleanup_of_the_replaced_output_is_reported(tmp_path, monkeypatch):
    target = tmp_path / "res"
    with atomic_directory(target) as tmp:
        (tmp / "x").write_text("1")

    def refuse(path):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(outputs, "_remove_tree", refuse)
    with pytest.raises(OSError, match="could not be removed"):
        with atomic_directory(target, force=True) as tmp:
            (tmp / "x").write_text("2")
    assert (target / "x").read_text() == "2"  # published; the old one is named in the error


# ---- interrupts -----------------------------------------------------------------------------------------
class NotHandled(BaseException):
    """Raised by the test's own handler: fwsens did not handle the signal (instead of killing pytest)."""


@pytest.fixture
def own_handlers():
    """Handlers of this test for the three signals, restored afterwards; fwsens's replace them while it runs."""
    def not_handled(signum, frame):
        raise NotHandled(signal.Signals(signum).name)

    signums = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, not_handled) for s in signums}
    try:
        yield {s: signal.getsignal(s) for s in signums}
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)],
                         ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_signal_during_the_run_leaves_nothing(tmp_path, monkeypatch, capsys, own_handlers, signum, code):
    cfg = config(tmp_path)

    def write_outputs(outcome, directory, progress=None):
        (directory / "states.csv").write_text("half")
        os.kill(os.getpid(), signum)
        time.sleep(5)  # the handler interrupts this
        raise AssertionError("not interrupted")

    monkeypatch.setattr(run, "write_outputs", write_outputs)
    assert cli.main(["run", str(cfg), "--quiet"]) == code
    err = one_line(capsys.readouterr().err)
    assert signal.Signals(signum).name in err and "no output was written" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]
    assert {s: signal.getsignal(s) for s in own_handlers} == own_handlers  # restored for the caller


def test_interrupt_during_start_up_exits_130_without_traceback(monkeypatch, capsys):
    def parser():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "parser", parser)
    try:
        code = cli.main(["models"])
    except KeyboardInterrupt:
        pytest.fail("KeyboardInterrupt escaped cli.main: a traceback when interrupted during start-up")
    assert code == 130
    assert "interrupted" in one_line(capsys.readouterr().err)


SLOW = """
model = "bicycle_fws"
[maneuver]
kind = "sine"
amplitude_deg = 30
frequency_hz = 0.7
ratio = 15
[run]
speeds_kmh = {start = 20, stop = 140, step = 2}
t_end = 10.0
n_out = 2001
method = "cvodes"
[output]
dir = "out"
formats = ["csv"]
"""


def test_sigterm_of_a_running_process(tmp_path):
    cfg = tmp_path / "slow.toml"
    cfg.write_text(SLOW)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "fwsens", "run", str(cfg), "--quiet"], cwd=tmp_path,
                            stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    while not any(p.name.startswith(".out.partial-") for p in tmp_path.iterdir()):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted by SIGTERM" in one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["slow.toml"]


# ---- partial directories of earlier runs ------------------------------------------------------------------
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _partial(tmp_path: Path, name: str, marker: str | None) -> Path:
    d = tmp_path / name
    d.mkdir()
    (d / "sensitivities.csv").write_text("x" * 1000)
    if marker is not None:
        (d / MARKER).write_text(marker)
    return d


@pytest.mark.parametrize("name, marker, removed", [
    (".out.partial-dead", "dead", True),                       # fwsens's, its process is gone
    (".out.old-dead", "dead", True),                           # a replaced output whose removal was cut short
    (".out.partial-alive", "alive", False),                    # a run in progress
    (".out.partial-nomarker", None, False),                    # not identified as fwsens's
    (".out.partial-final", "final", False),                    # a complete output under that name: kept
    (".other.partial-dead", "dead", False),                    # another target's
], ids=["dead", "old-dead", "alive", "no-marker", "final-marker", "other-target"])
def test_stale_partial_directories_cleaned(tmp_path, name, marker, removed):
    import socket

    text = {"dead": outputs.partial_marker_text(_dead_pid(), socket.gethostname()),
            "alive": outputs.partial_marker_text(os.getpid(), socket.gethostname()),
            "final": outputs.marker_text("fwsens run c.toml"), None: None}[marker]
    stale = _partial(tmp_path, name, text)
    cfg = config(tmp_path)
    assert cli.main(["run", str(cfg), "--quiet"]) == 0
    assert stale.exists() is not removed
