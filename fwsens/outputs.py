"""Writing outputs safely: a run either leaves a complete output directory or none."""

from __future__ import annotations

import contextlib
import csv
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

#: Left in every output directory: --force replaces only directories that have it.
MARKER = ".fwsens-output"


@contextlib.contextmanager
def atomic_directory(target: str | Path, *, force: bool = False) -> Iterator[Path]:
    """Build a directory under a temporary name next to ``target``, then move it into place.

    An existing ``target`` is replaced only with ``force``; on any error
    (including KeyboardInterrupt) the partial directory is removed and
    ``target`` is left as it was.
    """
    target = Path(target)
    resolved = target.resolve()
    if resolved == Path.cwd().resolve() or resolved in Path.cwd().resolve().parents or resolved.parent == resolved:
        raise FileExistsError(f"output directory {str(target)!r} is the current directory or one of its parents; "
                              "accepted a new or fwsens-written directory")
    if target.exists() and not force:
        raise FileExistsError(f"output directory {str(target)!r} exists; pass --force to replace it")
    if target.exists() and not target.is_dir():
        raise FileExistsError(f"output path {str(target)!r} exists and is not a directory")
    if target.exists() and any(target.iterdir()) and not (target / MARKER).exists():
        raise FileExistsError(f"output directory {str(target)!r} was not written by fwsens (no {MARKER}); "
                              "--force replaces only fwsens output directories")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary directory
    try:
        yield tmp
        (tmp / MARKER).write_text("written by fwsens; `--force` may replace this directory\n")
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            os.replace(target, old / "d")
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]],
              comments: Sequence[str] = ()) -> None:
    """CSV with ``# `` provenance lines first (pandas: ``read_csv(path, comment="#")``)."""
    with open(path, "w", newline="") as fh:
        for line in comments:
            fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow([_fmt(x) for x in row])


def _fmt(x: object) -> object:
    if isinstance(x, float):
        return repr(x) if x == x else "nan"  # repr: shortest round-trip form, bit-exact on reading
    return x
