"""CPU and wall time of the figures of a study run (every run's PNGs, as ``fwsens study`` draws them): in this
process, and in a :class:`fwsens.app.products.figures.FigurePool` of worker processes.

serial : every figure in this process, on one Renderer (its canvases reused), after a first figure not counted
         (the drawing modules imported, the fonts loaded).
pool   : the same figures by a pool of N workers, started cold (started, warmed up, the figures, stopped); CPU of
         this process and of the workers (started by spawn here, so that they are this process's children and
         their CPU is counted; fwsens starts them by the forkserver).

Run: python3 bench/bench_figures.py [--repeat N] [--workers N]

--compare A B: instead, the largest pixel difference between the PNGs of two output folders (say two `fwsens study
--out` runs, before and after a change to the figures), every PNG decoded (matplotlib.image.imread) and compared
by relative path, the images a report.html embeds included; exit status 1 if any differs or is missing.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402 - after the thread setting, which must precede numpy
import gc  # noqa: E402
import multiprocessing  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

from fwsens.app.products import figures as plots  # noqa: E402
from fwsens.app.study import report, study  # noqa: E402


def cpu() -> float:
    """CPU seconds of this process and of its children that have ended (and were waited for)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def timed(what: str, n: int, run: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Best CPU and wall seconds of ``repeat`` calls of ``run``, printed per figure."""
    best_cpu, best_wall = float("inf"), float("inf")
    for _ in range(repeat):
        gc.collect()  # the garbage of the previous way is not charged to this one
        c0, w0 = cpu(), time.perf_counter()
        run()
        best_cpu = min(best_cpu, cpu() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    print(f"{what:8s} {best_cpu:6.2f} s CPU {best_wall:6.2f} s wall ({1e3 * best_cpu / n:5.1f} / "
          f"{1e3 * best_wall / n:5.1f} ms a figure; {n} figures, best of {repeat})")
    return best_cpu, best_wall


def jobs_of(out: Path) -> list[plots.FigureJob]:
    """The figure jobs of the study (the derived run and the replays that differ), writing below ``out``."""
    computed = study.run(sweep_step_kmh=None)
    jobs: list[plots.FigureJob] = []
    for run in computed.runs:
        where = out / report.folder_of(run) if run.replay else out
        (where / "figures").mkdir(parents=True, exist_ok=True)
        jobs += report.figure_plan(run, where, "png")[0]
    return jobs


def serial(jobs: Sequence[plots.FigureJob]) -> None:
    renderer = plots.Renderer()
    for spec, directory, suptitle in jobs:
        plots.write_figures([spec], directory, ["png"], suptitle, renderer=renderer)


def pooled(jobs: Sequence[plots.FigureJob], workers: int) -> None:
    with plots.FigurePool(["png"], workers=workers, warm=True) as pool:
        pool.submit(jobs)
        pool.wait()


def _pngs(folder: Path) -> dict[str, bytes]:
    """Every PNG below ``folder`` by relative path, with those embedded in its report.html files (``page#k``)."""
    import base64
    import re

    found = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*.png"))}
    for page in sorted(folder.rglob("*.html")):
        for k, data in enumerate(re.findall(r'src="data:image/png;base64,([^"]*)"', page.read_text())):
            found[f"{page.relative_to(folder)}#{k}"] = base64.b64decode(data)
    return found


def compare(a: Path, b: Path) -> int:
    """Print the largest pixel difference of the PNGs of two folders; 1 if any differs or is in one only."""
    import io

    import numpy as np
    from matplotlib.image import imread

    pa, pb = _pngs(a), _pngs(b)
    worst, bad = 0.0, sorted(set(pa) ^ set(pb))
    for name in sorted(set(pa) & set(pb)):
        x, y = (imread(io.BytesIO(d), format="png") for d in (pa[name], pb[name]))
        diff = float(np.abs(x.astype(float) - y.astype(float)).max()) if x.shape == y.shape else float("inf")
        worst = max(worst, diff)
        if diff:
            bad.append(f"{name}: {diff:g}")
    print(f"{len(set(pa) & set(pb))} PNGs compared, largest pixel difference {worst:g} (0-1 scale)"
          + "".join(f"\n  {line}" for line in bad))
    return 1 if bad else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--workers", type=int, default=plots.figure_workers())
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"))
    args = parser.parse_args()
    if args.compare:
        raise SystemExit(compare(*args.compare))
    # workers this process waits for, so that their CPU is counted (fwsens's own pools use the forkserver)
    plots._pool_context = lambda: multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        jobs = jobs_of(Path(tmp))
        n = len(jobs)
        serial(jobs[:1])  # the first figure of a process: imports and fonts, paid once
        one_cpu, one_wall = timed("serial", n, lambda: serial(jobs), args.repeat)
        pool_cpu, pool_wall = timed(f"pool of {args.workers}", n, lambda: pooled(jobs, args.workers), args.repeat)
    print(f"pool/serial: wall {pool_wall / one_wall:.2f}x, CPU {pool_cpu / one_cpu:.2f}x")


if __name__ == "__main__":
    main()
