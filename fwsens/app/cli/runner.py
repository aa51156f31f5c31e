"""What every ``fwsens`` command shares: exit codes, one-line errors, the argument parser class, the
configuration-file subcommand shape, warnings reported once a run succeeded, and signal handling."""

from __future__ import annotations

import argparse
import contextlib
import re
import signal
import sys
import threading
import warnings
from collections.abc import Iterator
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, NoReturn

from fwsens.app.io import outputs
from fwsens.app.io.config import shorten
from fwsens.errors import FwsensWarning

#: Exit statuses scripts can rely on (``fwsens --help`` lists them; tests pin them). 0: done as asked.
EXIT_OK = 0
#: An integrator or a model build failed (the message says what it reported).
EXIT_FAILURE = 1
#: Bad input: a configuration, an argument, data or a missing dependency, in one line naming file and field.
EXIT_USAGE = 2
#: ``fwsens optimize``: the result is not an optimum (the optimiser did not converge, or a constraint is violated
#: at the result); every file is written, with the warning in its header.
EXIT_NOT_OPTIMUM = 3
#: ``fwsens fit``: the least-squares fit did not converge; every file is written, with the warning in its header.
EXIT_NOT_CONVERGED = 4
#: What ``fwsens --help`` prints about them.
EXIT_STATUS_HELP = ("exit status: 0 done; 1 an integrator or a model build failed; 2 bad input (configuration, "
                    "argument, data, a missing dependency); 3 fwsens optimize: the result is not an optimum (did not "
                    "converge, or a constraint is violated; files written); 4 fwsens fit: the fit did not converge "
                    "(files written); 128 + N the run was stopped by signal N (130: Ctrl-C), its partial output "
                    "removed")


#: Figure formats of ``study`` and ``freq`` (as :data:`fwsens.study.FORMATS`, not imported: ``--help`` stays fast).
FIGURE_FORMATS = ("png", "svg", "pdf")


#: ``--method`` of ``study`` (as :func:`fwsens.solvers.method_choices`, not imported for the same reason).
METHOD_CHOICES = ("cvodes", "cvodes-sens", "lsoda", "vode-adams", "dop853", "exact", "fd", "auto")


#: An interrupted run exits with 128 + the signal number (130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP).
EXIT_SIGNAL_BASE = 128


#: Signals handled like SIGINT: the partial output is removed and the run exits with one line.
SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


def one_line(text: str) -> str:
    return shorten(text.replace("\r", "\\r").replace("\n", "\\n"))


def message(exc: BaseException) -> str:
    """The text of ``exc`` with its notes (e.g. a partial directory that could not be removed)."""
    notes = getattr(exc, "__notes__", None) or []
    return "; ".join([str(exc), *notes])


def fail(msg: str) -> int:
    print(f"fwsens: error: {one_line(msg)}", file=sys.stderr)
    return EXIT_USAGE


def out_path(value: str) -> Path:
    """An --out value: a non-empty path."""
    if value == "":
        raise ValueError("--out '' is empty; accepted a directory name")
    return Path(value)


@contextlib.contextmanager
def reported_warnings(method: str) -> Iterator[None]:
    """Warnings of a run (scipy's, numpy's) as one line each saying what they mean, once the run succeeded."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for quiet in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.simplefilter("ignore", quiet)  # as Python's default filters: for developers, not users
        yield
    for line in dict.fromkeys(_meaning(w, method) for w in caught):
        print(f"fwsens: warning: {one_line(line)}", file=sys.stderr)


def _meaning(w: warnings.WarningMessage, method: str) -> str:
    text = str(w.message).strip().split("\n")[0]
    if issubclass(w.category, FwsensWarning):  # fwsens's own words, already for a user
        return text
    floor = re.search(r"`(rtol|atol)` is too small\. Setting `\w+ = np\.maximum\(\w+, ([-+0-9.eE]+)\)`", text)
    if floor:
        name, value = floor.group(1), float(floor.group(2))
        return (f"{method}: the integrator's local {name} ({name} x local_safety) is below scipy's smallest; "
                f"scipy used {name} = {value:.3g}, so the results are less accurate than requested")
    parts = Path(w.filename).parts
    origin = parts[parts.index("site-packages") + 1] if "site-packages" in parts[:-1] else Path(w.filename).stem
    return f"{method}: {origin} warned ({w.category.__name__}): {text}; the run finished, check its results"


class UsageError(Exception):
    """A command line argparse refuses (its message is one line)."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse with usage errors as one line (``fwsens: error: ...``) instead of usage text and exit, and a
    ``description`` that may be a function, called when the help is shown (one that imports what only that
    command needs: every other command starts without it)."""

    @property  # type: ignore[override]
    def description(self) -> str | None:
        text = self.__dict__.get("_description")
        return text() if callable(text) else text

    @description.setter
    def description(self, text: Any) -> None:
        self.__dict__["_description"] = text

    def error(self, message: str) -> NoReturn:
        where = "" if self.prog == "fwsens" else f"{self.prog}: "  # a subcommand: "fwsens run: ..."
        raise UsageError(f"{where}{message}; see {self.prog} --help")

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        """A value outside ``choices`` as the other messages word it: ``--format 'gif': accepted png, svg, pdf``."""
        if action.choices is not None and value not in action.choices:
            flag = action.option_strings[-1] if action.option_strings else (action.metavar or action.dest)
            raise argparse.ArgumentError(None, f"{flag} {value!r}: accepted {', '.join(map(str, action.choices))}")


def version_text() -> str:
    try:
        return version("fwsens")
    except PackageNotFoundError:
        return "unknown (not installed)"


def config_command(sub: Any, name: str, *, help: str, description: str, config: str, quiet: str,
                   **kwargs: Any) -> argparse.ArgumentParser:
    """A subcommand that reads one configuration file and writes an output directory: ``CONFIG``, ``--out``,
    ``--force``, ``--quiet`` (run, synth, fit, optimize). ``description``: the text, or a function that makes it
    when the help is shown."""
    c = sub.add_parser(name, help=help, description=description, **kwargs)
    c.add_argument("config", help=config)
    c.add_argument("--out", metavar="DIR", help="output directory (default: [output] dir of the file)")
    c.add_argument("--force", action="store_true",
                   help="replace an existing output directory written by fwsens (default: refuse)")
    c.add_argument("--quiet", action="store_true", help=quiet)
    return c


_interrupted = threading.Event()


def _on_signal(signum: int, frame: object) -> None:
    if _interrupted.is_set():
        return  # already stopping: let the clean-up finish
    if outputs.in_critical_section():
        outputs.defer(signum)  # publishing: acted on once the output directory is consistent
        return
    _interrupted.set()
    raise outputs.Interrupted(signum)


@contextlib.contextmanager
def signals_handled() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise :class:`fwsens.outputs.Interrupted` (main thread only), restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _on_signal) for s in SIGNALS}
    _interrupted.clear()
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _interrupted.clear()


def interrupt_exit(exc: KeyboardInterrupt) -> int:
    signum = getattr(exc, "signum", signal.SIGINT)
    published = getattr(exc, "published", None)
    done = (f"the output in {published} was complete before it" if published else "no output was written")
    print(f"fwsens: interrupted by {signal.Signals(signum).name}; {done}", file=sys.stderr)
    return EXIT_SIGNAL_BASE + int(signum)
