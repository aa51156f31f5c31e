"""Writing outputs: a run either leaves a complete output directory or none; tables in three formats.

Output directories (:func:`atomic_directory`) are built under a hidden partial name beside
the target and published by ``rename`` under an exclusive lock file beside the target
(``fcntl.flock``: runs publishing to one target take turns), after a re-check of what is
at the target then. ``force`` rules are applied to what is at the target at that moment:
an fwsens output directory that was there when the run started (the same directory, its
:data:`MARKER` still fwsens's) or an empty one is replaced, anything else is kept and this
run's output is moved to ``<target>.new`` (:class:`OutputConflict`). A directory to be
replaced is first moved aside and checked again there: what changed at the target in the
instant before is put back, not removed.

Writers only format what they are given: tidy tables (:mod:`fwsens.products`)
as CSV or Parquet with the provenance lines first, as Markdown (the report)
or as aligned text (summaries).
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import io
import itertools
import os
import shutil
import signal
import socket
import stat
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fwsens import __version__
from fwsens._resources import require_extra

if TYPE_CHECKING:
    import pandas as pd

#: Left in every output directory: --force replaces only directories that have it.
MARKER = ".fwsens-output"
#: First line of every marker fwsens writes.
MARKER_SIGNATURE = "fwsens-output 1"
# what fwsens wrote before the marker had a signature: still fwsens's
_LEGACY_MARKER = "written by fwsens; `--force` may replace this directory\n"
_MAX_MARKER_BYTES = 4096
_PARTIAL = ".partial-"  # .<name>.partial-<random>: an output being written (or a replaced one being removed)
_OLD = ".old-"  # .<name>.old-<random>: a replaced output being checked, then removed


class OutputConflict(FileExistsError):
    """The target changed during the run and was not replaced; this run's output is in ``kept``."""

    def __init__(self, message: str, kept: Path) -> None:
        super().__init__(message)
        self.kept = kept


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal (SIGINT, SIGTERM, SIGHUP); ``signum`` is the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def marker_text(run: str = "") -> str:
    """Content of the marker of a finished output directory: the signature, then the run that wrote it.

    Nothing in it differs between two runs of one configuration (no time, no process id).
    """
    lines = [MARKER_SIGNATURE, f"written by fwsens {__version__}" + (f": {run}" if run else ""),
             "`--force` may replace this directory (fwsens replaces only directories with this file)"]
    return "\n".join(lines) + "\n"


def partial_marker_text(pid: int, host: str) -> str:
    """Content of the marker of a partial directory: which process owns it (stale once that process is gone)."""
    return f"{MARKER_SIGNATURE}\npartial: pid {pid} on host {host}\n"


def _marker_state(directory: Path) -> str:
    """"fwsens", "missing", or what the entry named :data:`MARKER` is instead of a marker fwsens wrote."""
    path = directory / MARKER
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "missing"
    if stat.S_ISLNK(st.st_mode):
        return "a symbolic link"
    if stat.S_ISDIR(st.st_mode):
        return "a directory"
    if not stat.S_ISREG(st.st_mode):
        return "not a regular file"
    if st.st_size == 0:
        return "an empty file"
    if st.st_size > _MAX_MARKER_BYTES:
        return "not written by fwsens (too long)"
    text = _read_marker(path)
    if text is not None and (text == _LEGACY_MARKER or text.split("\n", 1)[0] == MARKER_SIGNATURE):
        return "fwsens"
    return "not written by fwsens (foreign content)"


def _read_marker(path: Path) -> str | None:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    with os.fdopen(fd, "rb") as fh:
        data = fh.read(_MAX_MARKER_BYTES + 1)
    try:
        return data.decode()
    except UnicodeDecodeError:
        return None


def _partial_owner(directory: Path) -> tuple[int, str] | None:
    """(pid, host) from the marker of a partial directory, or None if it is not one fwsens wrote."""
    try:
        if not stat.S_ISREG(os.lstat(directory / MARKER).st_mode):
            return None
    except OSError:
        return None
    text = _read_marker(directory / MARKER)
    lines = (text or "").split("\n")
    if lines[0] != MARKER_SIGNATURE or len(lines) < 2 or not lines[1].startswith("partial: pid "):
        return None
    pid, _, host = lines[1][len("partial: pid "):].partition(" on host ")
    return (int(pid), host) if pid.isdigit() else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # somebody else's process
        return True
    return True


def _remove_tree(path: Path) -> None:
    """Remove an fwsens directory, its marker last (an interrupted removal stays recognisable); errors raise."""
    with os.scandir(path) as entries:
        for entry in entries:
            if entry.name == MARKER:
                continue
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path / MARKER)
    os.rmdir(path)


def _write_marker(directory: Path, text: str) -> None:
    """Write (or replace) the marker of ``directory`` atomically."""
    tmp = directory / f"{MARKER}.tmp-{os.getpid()}"
    tmp.write_text(text)
    os.replace(tmp, directory / MARKER)


def _clean_stale(dest: Path) -> None:
    """Remove partial directories of earlier runs to ``dest``: only fwsens's, whose process is gone."""
    host = socket.gethostname()
    prefixes = (f".{dest.name}{_PARTIAL}", f".{dest.name}{_OLD}")
    try:
        with os.scandir(dest.parent) as it:
            entries = list(it)
    except FileNotFoundError:
        return
    for entry in entries:
        if not entry.name.startswith(prefixes) or not entry.is_dir(follow_symlinks=False):
            continue
        owner = _partial_owner(Path(entry.path))
        if owner is None or owner[1] != host or _alive(owner[0]):
            continue
        with contextlib.suppress(FileNotFoundError):  # another run removed it first
            _remove_tree(Path(entry.path))


# ---- publishing: one run at a time per target -------------------------------------------------------------
@contextlib.contextmanager
def _lock(dest: Path) -> Iterator[None]:
    """An exclusive flock on ``.<name>.lock`` beside ``dest``, removed on release (re-opened if another removed it)."""
    path = dest.parent / f".{dest.name}.lock"
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            if os.path.samestat(os.fstat(fd), os.stat(path)):
                break
        except FileNotFoundError:  # removed by its previous holder: lock the new one
            pass
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
    try:
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)


# ---- deferred signals: publishing is not interrupted half way -----------------------------------------------
_critical = [0]  # sections in progress (any thread)
_critical_lock = threading.Lock()
_deferred: list[int] = []


def in_critical_section() -> bool:
    """True while an output is being published; a signal handler then calls :func:`defer` instead of raising."""
    return _critical[0] > 0


def defer(signum: int) -> None:
    """Record a signal that arrived while publishing; :class:`Interrupted` is raised once publishing is done."""
    _deferred.append(signum)


@contextlib.contextmanager
def _uninterrupted() -> Iterator[None]:
    with _critical_lock:
        _critical[0] += 1
    pending: list[int] = []
    try:
        yield
    finally:
        with _critical_lock:
            _critical[0] -= 1
            # signals are the main thread's: raised there, when no publication is in progress
            if not _critical[0] and _deferred and threading.current_thread() is threading.main_thread():
                pending = list(_deferred)
                _deferred.clear()  # also when the block failed: its error is reported, not a later interrupt
    if pending:
        raise Interrupted(pending[0])


# ---- the output directory -------------------------------------------------------------------------------------
def _shown(path: Path) -> str:
    """A path as messages show it: relative to the current directory when inside it."""
    rel = os.path.relpath(path)
    return path.as_posix() if rel.startswith("..") else rel


def resolve_target(target: str | Path) -> Path:
    """The absolute, resolved output path (symbolic links and ``..`` resolved once), after the safety checks.

    Raises ValueError for an empty name and FileExistsError for the current directory, one
    of its parents or the root.
    """
    if str(target) == "":
        raise ValueError("output directory '' is empty; accepted a directory name")
    dest = Path(os.path.realpath(target))
    cwd = Path.cwd().resolve()
    if dest == cwd or dest in cwd.parents or dest.parent == dest:
        raise FileExistsError(f"output directory {str(target)!r} is the current directory or one of its parents; "
                              "accepted a new or fwsens-written directory")
    return dest


def _refusal(dest: Path) -> str | None:
    """Why ``dest`` (a directory) may not be replaced with --force (e.g. "no .fwsens-output"); None if it may."""
    state = _marker_state(dest)
    if state == "fwsens":
        return None
    if state == "missing":
        with os.scandir(dest) as entries:
            if not any(entries):
                return None
        return f"no {MARKER}"
    return f"its {MARKER} is {state}"


@dataclass(frozen=True)
class _Seen:
    """The existing target as the run found it: its identity and every entry inside (a change to any of them
    during the run keeps the target; the output goes to ``<target>.new``)."""

    dev: int
    ino: int
    tree: dict[str, tuple[int, int, int, int]]


def _tree(root: Path) -> dict[str, tuple[int, int, int, int]]:
    """Every entry below ``root`` by relative path: (file type, size, mtime in ns, inode), links not followed."""
    found = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            path = os.path.join(folder, name)
            try:
                st = os.lstat(path)
            except FileNotFoundError:  # removed while walking: absent, as it now is
                continue
            found[os.path.relpath(path, root)] = (stat.S_IFMT(st.st_mode), st.st_size, st.st_mtime_ns, st.st_ino)
    return found


def _tree_change(then: dict[str, tuple[int, int, int, int]], now: dict[str, tuple[int, int, int, int]]) -> str:
    """What changed between two trees, in words ('' if nothing): the first added, changed and removed entry."""
    added = sorted(set(now) - set(then))
    removed = sorted(set(then) - set(now))
    changed = sorted(k for k in set(now) & set(then) if now[k] != then[k])
    parts = [f"{what} {names[0]!r}" + (f" and {len(names) - 1} more" if len(names) > 1 else "")
             for what, names in (("added", added), ("changed", changed), ("removed", removed)) if names]
    return ", ".join(parts)


def _check_at_start(dest: Path, shown: str, force: bool) -> _Seen | None:
    """The existing target that --force may replace, as found; None if there is none."""
    try:
        st = os.lstat(dest)
    except FileNotFoundError:
        return None
    if not stat.S_ISDIR(st.st_mode):
        raise FileExistsError(f"output path {shown!r} exists and is not a directory")
    if not force:
        raise FileExistsError(f"output directory {shown!r} exists; pass --force to replace it")
    reason = _refusal(dest)
    if reason:
        raise FileExistsError(f"output directory {shown!r} was not written by fwsens ({reason}); "
                              "--force replaces only fwsens output directories")
    return _Seen(st.st_dev, st.st_ino, _tree(dest))


def _why_not_now(dest: Path, st: os.stat_result, before: _Seen | None, shown: str) -> str | None:
    """Why what is at ``dest`` now may not be replaced (None if it may): the --force rules at this moment."""
    if before is None:
        return f"output directory {shown!r} appeared during the run"
    if not stat.S_ISDIR(st.st_mode) or (st.st_dev, st.st_ino) != (before.dev, before.ino):
        return f"output directory {shown!r} was replaced during the run"
    reason = _refusal(dest)
    if reason:
        return f"output directory {shown!r} changed during the run and is not fwsens's any more ({reason})"
    change = _tree_change(before.tree, _tree(dest))
    if change:
        return f"output directory {shown!r} changed during the run ({change})"
    return None


def _rename_unless_taken(src: Path, dst: Path) -> bool:
    """``rename(src, dst)`` if nothing is at ``dst``; False if something is.

    ``rename`` replaces no file, link or non-empty directory (it fails); the check before it keeps an empty
    directory too, but for one that appears in the instant between the two.
    """
    if os.path.lexists(dst):
        return False
    try:
        os.rename(src, dst)
    except OSError as exc:
        if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
            raise
        return False
    return True


def _keep(tmp: Path, dest: Path, reason: str) -> OutputConflict:
    """Move this run's output to ``<dest>.new`` (``.new-2``, ...) and return the error saying so."""
    for k in range(1, 1000):
        kept = dest.with_name(f"{dest.name}.new" if k == 1 else f"{dest.name}.new-{k}")
        if _rename_unless_taken(tmp, kept):
            return OutputConflict(f"{reason} and was not replaced; this run's output is in {_shown(kept)}", kept)
    raise OSError(errno.EEXIST, f"{reason}; no free name for this run's output beside it", str(tmp))


def _dispose(old: Path) -> None:
    """Remove a replaced output: first marked as ours (so that an interrupted removal is cleaned later)."""
    _write_marker(old, partial_marker_text(os.getpid(), socket.gethostname()))
    _remove_tree(old)


def _publish(tmp: Path, dest: Path, before: _Seen | None, shown: str) -> Path | None:
    """Move ``tmp`` to ``dest`` if the rules allow; returns the replaced directory's new place (to remove) or None.

    The lock keeps other runs of fwsens from publishing to ``dest`` meanwhile; what anything else does there is
    caught by checking again after each step.
    """
    with _lock(dest):
        for _ in range(10):  # a target that disappears between two steps: start again
            try:
                st = os.lstat(dest)
            except FileNotFoundError:
                if _rename_unless_taken(tmp, dest):
                    return None
                continue  # something appeared this instant: the rules decide on it
            reason = _why_not_now(dest, st, before, shown)
            if reason:
                raise _keep(tmp, dest, reason)
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}{_OLD}", dir=dest.parent))
            try:
                os.rename(dest, old)  # onto the empty placeholder
            except OSError as exc:
                os.rmdir(old)
                if isinstance(exc, FileNotFoundError):
                    continue
                raise
            now = os.lstat(old)
            reason = (_why_not_now(old, now, before, shown) if os.path.samestat(now, st)
                      else f"output directory {shown!r} was replaced during the run")
            if reason:  # it changed in the instant between the check and the move: put it back
                if not _rename_unless_taken(old, dest):
                    conflict = _keep(tmp, dest, reason)
                    raise OutputConflict(f"{conflict}; what was at the target is in {_shown(old)}",
                                         conflict.kept) from None
                raise _keep(tmp, dest, reason)
            if not _rename_unless_taken(tmp, dest):
                conflict = _keep(tmp, dest, f"output directory {shown!r} appeared while it was being replaced")
                raise OutputConflict(f"{conflict}; the replaced output is in {_shown(old)}", conflict.kept) from None
            return old
        raise _keep(tmp, dest, f"output directory {shown!r} kept changing during the run")


@contextlib.contextmanager
def atomic_directory(target: str | Path, *, force: bool = False, run: str = "") -> Iterator[Path]:
    """Build a directory under a hidden partial name beside ``target``, then publish it there atomically.

    Parameters
    ----------
    target
        The output directory; resolved once (symbolic links, ``..``), before anything is created.
    force
        Replace an existing ``target`` that fwsens wrote (its :data:`MARKER` a regular file with
        fwsens's signature) or that is empty; anything else is refused before the run starts.
    run
        What writes the directory (e.g. ``"fwsens run car.toml"``), recorded in its marker.

    Raises
    ------
    OutputConflict
        When the output is published, ``target`` is something the rules do not let it replace
        (it appeared during the run, was swapped, or is not fwsens's any more): ``target`` is
        left as it is and this run's output is moved to ``<target>.new``.

    Notes
    -----
    On any error (including KeyboardInterrupt and :class:`Interrupted`) the partial directory
    and the parent directories created for it are removed and ``target`` is left as it was.
    Partial directories of earlier runs to the same target whose process is gone are removed
    first (only those whose marker says fwsens wrote them).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from fwsens.app.io.outputs import atomic_directory
    >>> root = Path(tempfile.mkdtemp())
    >>> with atomic_directory(root / "out") as tmp:
    ...     _ = (tmp / "a.txt").write_text("done")
    >>> sorted(p.name for p in (root / "out").iterdir())
    ['.fwsens-output', 'a.txt']
    """
    shown = str(target)
    dest = resolve_target(target)
    before = _check_at_start(dest, shown, force)
    created = []
    parent = dest.parent
    while not parent.exists():
        created.append(parent)
        parent = parent.parent
    dest.parent.mkdir(parents=True, exist_ok=True)
    _clean_stale(dest)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}{_PARTIAL}", dir=dest.parent))
    except OSError as exc:  # named by the directory, not the random name tried in it
        raise OSError(exc.errno, exc.strerror, str(dest.parent)) from None
    ours = os.lstat(tmp)
    published = False
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary directory
        _write_marker(tmp, partial_marker_text(os.getpid(), socket.gethostname()))
        yield tmp
        try:
            with _uninterrupted():  # a signal now is acted on once the target is consistent
                _write_marker(tmp, marker_text(run))
                old = _publish(tmp, dest, before, shown)
                published = True
                if old is not None:
                    try:
                        _dispose(old)
                    except OSError as exc:
                        raise OSError(exc.errno, f"wrote {shown}, but the directory it replaced could not be "
                                                 f"removed ({exc.strerror or exc})", _shown(old)) from None
        except Interrupted as exc:
            exc.published = shown if published else None  # type: ignore[attr-defined]
            raise
    except BaseException as exc:
        if _same(tmp, ours):  # this run's output is still at tmp (not published, not kept elsewhere)
            _discard(tmp, exc)
        for d in created:  # deepest first; a parent someone else filled is kept
            try:
                os.rmdir(d)
            except OSError:
                break
        if isinstance(exc, OSError) and isinstance(exc.filename, str) and exc.filename.startswith(str(tmp)):
            exc.filename = str(Path(shown) / os.path.relpath(exc.filename, tmp))
        raise


def _same(path: Path, st: os.stat_result) -> bool:
    try:
        return os.path.samestat(os.lstat(path), st)
    except FileNotFoundError:
        return False


def _discard(tmp: Path, exc: BaseException) -> None:
    """Remove this run's partial output; a failure is added to ``exc`` as a note, not hidden."""
    try:
        _remove_tree(tmp)
    except FileNotFoundError:
        pass
    except OSError as err:
        notes = getattr(exc, "__notes__", None)
        note = f"the partial output {tmp} could not be removed ({err.strerror or err})"
        try:
            if notes is None:
                exc.__notes__ = [note]  # type: ignore[attr-defined]
            else:
                notes.append(note)
        except AttributeError:
            pass


# ---- tables ---------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def naming(path: Path) -> Iterator[None]:
    """Add ``path`` to an OSError raised without a file name (a full disk reports ENOSPC on write or close)."""
    try:
        yield
    except OSError as exc:
        if exc.filename is None:
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]],
              comments: Sequence[str] = ()) -> None:
    """CSV with ``# `` provenance lines first (pandas: ``read_csv(path, comment="#")``)."""
    with naming(path), open(path, "w", newline="") as fh:
        for line in comments:
            fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(header)
        _write_rows(w, rows)


def _write_rows(w: Any, rows: Iterable[Sequence[object]]) -> None:
    for row in rows:
        w.writerow([_fmt(x) for x in row])


def _fmt(x: object) -> object:
    if isinstance(x, float):
        return repr(x) if x == x else "nan"  # repr: shortest round-trip form, bit-exact on reading
    return x


def _rows(frame: pd.DataFrame) -> Iterator[tuple[object, ...]]:
    # tolist: Python scalars (a numpy float's repr is not the plain number)
    return zip(*(frame[c].tolist() for c in frame.columns))


#: Rows formatted and written at a time by :func:`write_table` (bounds its memory).
CSV_CHUNK_ROWS = 1 << 15


def _cell(value: object) -> str:
    """One value as :func:`write_csv` writes it (``_fmt``, then the csv module's quoting)."""
    buf = io.StringIO()
    csv.writer(buf).writerow([_fmt(value), ""])  # a row of two: an empty value alone would be written as ""
    return buf.getvalue()[:-3]  # without ",\r\n"


def _column_cells(column: pd.Series) -> Callable[[int, int], list[str]] | None:
    """A function giving the CSV text of rows [a, b) of ``column``; None for a dtype written row by row."""
    import pandas as pd

    dtype = column.dtype
    if isinstance(dtype, np.dtype) and dtype.kind == "f":
        values = column.to_numpy(dtype=np.float64)  # tolist widens float32 the same way
        bits = values.view(np.int64)
        sample = bits[:65536]
        if len(pd.unique(sample)) * 4 < len(sample):  # few distinct values (speeds, times): format each once
            codes, uniques = pd.factorize(bits)
            text = np.array([repr(x) for x in uniques.view(np.float64).tolist()], dtype=object)
            return lambda a, b: text[codes[a:b]].tolist()
        return lambda a, b: list(map(repr, values[a:b].tolist()))  # repr(nan) == "nan", as _fmt writes
    if isinstance(dtype, np.dtype) and dtype.kind in "iub":
        ints = column.to_numpy()
        return lambda a, b: list(map(str, ints[a:b].tolist()))
    strings = dtype == np.dtype(object) and pd.api.types.infer_dtype(column, skipna=False) == "string"
    if isinstance(dtype, pd.StringDtype) or strings:
        codes, uniques = pd.factorize(column, use_na_sentinel=True)
        # code -1 (a missing value) takes the last entry: what tolist gives there, written as write_csv does
        missing = _cell(getattr(dtype, "na_value", np.nan))
        text = np.array([_cell(x) for x in uniques.tolist()] + [missing], dtype=object)
        return lambda a, b: text[codes[a:b]].tolist()
    return None


def write_table(path: Path, frame: pd.DataFrame | Iterable[pd.DataFrame], comments: Sequence[str] = ()) -> None:
    """A tidy table as CSV (:func:`write_csv`): columns in frame order, floats bit-exact.

    Byte for byte what :func:`write_csv` writes for the rows of ``frame``, formatted column by
    column in chunks of :data:`CSV_CHUNK_ROWS` rows (each distinct time or speed formatted once).
    ``frame`` may be an iterable of frames with the same columns, written one after the other as
    the rows of their concatenation (a long fit's residuals: one run and channel held at a time).
    """
    import pandas as pd  # deferred, as in _column_cells: the commands that write no table do not load it

    frames = iter([frame] if isinstance(frame, pd.DataFrame) else frame)
    first = next(frames, None)
    if first is None:
        raise ValueError(f"write_table({path}): no frame to write")
    columns = list(first.columns)
    with naming(path), open(path, "w", newline="") as fh:
        for line in comments:
            fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(columns)
        for part in itertools.chain([first], frames):
            if list(part.columns) != columns:
                raise ValueError(f"write_table: a frame with columns {list(part.columns)} after {columns}")
            cells = [_column_cells(part[c]) for c in part.columns]
            if len(columns) < 2 or any(c is None for c in cells):
                _write_rows(w, _rows(part))  # as write_csv writes them
                continue
            for a in range(0, len(part), CSV_CHUNK_ROWS):
                b = min(a + CSV_CHUNK_ROWS, len(part))
                chunk = [c(a, b) for c in cells if c is not None]
                fh.write("\r\n".join(map(",".join, zip(*chunk))))
                fh.write("\r\n")
            del cells, part


def write_parquet(path: Path, frame: pd.DataFrame, comments: Sequence[str] = ()) -> None:
    """A tidy table as Parquet, with ``comments`` as the ``provenance`` attribute; needs pyarrow."""
    require_extra("parquet", ("pyarrow",), "[output] formats: 'parquet'", ["pyarrow>=14"])
    df = frame.copy(deep=False)
    df.attrs = {"provenance": "\n".join(comments)}
    with naming(path):
        df.to_parquet(path, index=False)


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A Markdown (GitHub) table; cells are written with ``str``."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def text_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """Lines of a plain-text table, columns left-aligned and separated by two spaces."""
    table = [list(header), *(list(r) for r in rows)]
    widths = [max(len(r[k]) for r in table) for k in range(len(header))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in table]

