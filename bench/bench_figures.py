"""CPU and wall time per PNG figure of the study's Figs. 2-19: the old way against the new, in one process.

old   : a new Figure per spec with layout="constrained" (drawn twice to lay out), savefig at the
        default zlib level 6 - as fwsens.plots.render/save were before the fixed layout.
new   : fwsens.plots.write_figures with marks, second panels and mathtext labels (fixed layout,
        one reused Figure per shape, zlib level 1).
again : the same specs once more on the same Renderer (a replay's figures: labels already parsed).

Run: python3 bench/bench_figures.py [--repeat N]

--compare A B: instead, the largest pixel difference between the PNGs of two output folders (say two `fwsens study
--out` runs, before and after a change to the figures), every PNG decoded (matplotlib.image.imread) and compared
by relative path, the images a report.html embeds included; exit status 1 if any differs or is missing.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402 - after the thread setting, which must precede numpy
import gc  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

from matplotlib.figure import Figure  # noqa: E402

from fwsens.app.products import figures as plots
from fwsens.app.products import tables as products
from fwsens.app.study import study# noqa: E402


def old_render(spec: plots.FigureSpec) -> Figure:
    """The figure as the constrained-layout renderer drew it (plain labels, legend outside)."""
    fig = Figure(figsize=(7.8, 4.4), dpi=110, layout="constrained")
    ax = fig.subplots()
    for label, (y, color) in spec.curves.items():
        ax.plot(spec.t, y, color=color, lw=1.6, label=label)
    ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
    ax.set_xlim(spec.t[0], spec.t[-1])
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_title(f"Fig. {spec.number}: {spec.title}")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(spec.ylabel)
    ax.legend(title=spec.legend_title, fontsize=8, title_fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return fig


def old_write(specs: Sequence[plots.FigureSpec], directory: Path) -> None:
    for spec in specs:
        old_render(spec).savefig(directory / f"{spec.filename}.png", format="png", metadata=plots.NO_DATE["png"])


def timed(what: str, n: int, run: Callable[[], object], repeat: int) -> float:
    best_cpu, best_wall = float("inf"), float("inf")
    for _ in range(repeat):
        gc.collect()  # the garbage of the previous way is not charged to this one
        c0, w0 = time.process_time(), time.perf_counter()
        run()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    print(f"{what:8s} {1e3 * best_cpu / n:7.1f} ms CPU {1e3 * best_wall / n:7.1f} ms wall per figure "
          f"({n} figures, best of {repeat})")
    return best_cpu / n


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
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"))
    args = parser.parse_args()
    if args.compare:
        raise SystemExit(compare(*args.compare))
    run = study.run_study(sweep_step_kmh=None)
    events = products.events(run.results, run.steady)
    normalised = [(n, s, v) for n, (s, v) in study.NORMALISED_FIGURES.items() if v in run.results]
    specs = products.figure_specs(run.results, normalised=normalised, first=2, labels=products.STUDY_LABELS,
                                  speed_range=study.COLOR_RANGE_KMH, events=events)
    n = len(specs)
    with tempfile.TemporaryDirectory() as tmp:
        old_dir, new_dir = Path(tmp, "old"), Path(tmp, "new")
        old_dir.mkdir()
        new_dir.mkdir()
        old = timed("old", n, lambda: old_write(specs, old_dir), args.repeat)
        # each repeat on a fresh Renderer: the first set of a process, nothing parsed yet
        new = timed("new", n, lambda: plots.write_figures(specs, new_dir, ["png"]), args.repeat)
        shared = plots.Renderer()
        plots.write_figures(specs, new_dir, ["png"], renderer=shared)
        again = timed("again", n, lambda: plots.write_figures(specs, new_dir, ["png"], renderer=shared), args.repeat)
        size = sum(p.stat().st_size for p in new_dir.glob("*.png")) / n
        old_size = sum(p.stat().st_size for p in old_dir.glob("*.png")) / n
    print(f"old/new CPU {old / new:.2f}x, old/again {old / again:.2f}x; "
          f"PNG {old_size / 1e3:.0f} kB -> {size / 1e3:.0f} kB per figure")


if __name__ == "__main__":
    main()
