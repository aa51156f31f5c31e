"""Writing outputs: a run either leaves a complete output directory or none; tables in three formats.

Writers only format what they are given: tidy tables (:mod:`fwsens.products`)
as CSV or Parquet with the provenance lines first, as Markdown (the report)
or as aligned text (summaries).
"""

from __future__ import annotations

import contextlib
import csv
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

    from fwsens.frequency import FrequencyProducts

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


def _rows(frame: pd.DataFrame) -> Iterator[tuple[object, ...]]:
    # tolist: Python scalars (a numpy float's repr is not the plain number)
    return zip(*(frame[c].tolist() for c in frame.columns))


def write_table(path: Path, frame: pd.DataFrame, comments: Sequence[str] = ()) -> None:
    """A tidy table as CSV (:func:`write_csv`): columns in frame order, floats bit-exact."""
    write_csv(path, list(frame.columns), _rows(frame), comments)


def write_parquet(path: Path, frame: pd.DataFrame, comments: Sequence[str] = ()) -> None:
    """A tidy table as Parquet, with ``comments`` as the ``provenance`` attribute; needs pyarrow."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise ValueError("[output] formats: 'parquet' needs pyarrow (pip install 'fwsens[parquet]')") from None
    df = frame.copy(deep=False)
    df.attrs = {"provenance": "\n".join(comments)}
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


def write_frequency(directory: Path, freq: FrequencyProducts, fmt: str = "png") -> list[str]:
    """``fwsens freq``: one Bode figure per speed, ``frequency.csv`` and ``resonance.csv``; returns the names."""
    from fwsens import plots
    from fwsens.frequency import OUTPUT_UNITS, RESONANCE_NOTE

    files = []
    for v, fr in freq.responses.items():
        name = f"bode_{v:g}kmh.{fmt}"
        title = f"{freq.model} at {v:g} km/h: steer -> output (per rad of front wheel angle)"
        plots.save(plots.bode(fr, title, OUTPUT_UNITS), directory / name, fmt)
        files.append(name)
    write_table(directory / "frequency.csv", freq.table, freq.provenance.lines())
    write_table(directory / "resonance.csv", freq.resonance, freq.provenance.lines(RESONANCE_NOTE))
    return files + ["frequency.csv", "resonance.csv"]
