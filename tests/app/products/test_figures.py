"""Figures: marks on the curves, the second panel, mathtext labels, reference curves, banners, bytes."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PathCollection

import fwsens
from fwsens.app.products import figures as plots
from fwsens.app.products import tables as products
from fwsens.model.inputs import StepSteer
from tests.support import ROOT

STEER = StepSteer(steering_wheel_deg=60, ratio=15)
SPEEDS = (20.0, 40.0, 120.0)


@pytest.fixture(scope="module")
def runs(model) -> dict[float, fwsens.Result]:
    return {v: fwsens.simulate(model, speed_kmh=v, steer=STEER, method="exact") for v in SPEEDS}


@pytest.fixture(scope="module")
def events(runs) -> pd.DataFrame:
    return products.events({40.0: runs[40.0]})  # one speed: the table is slow to compute


@pytest.fixture(scope="module")
def specs(runs, events) -> list[plots.FigureSpec]:
    return products.figure_specs(runs, labels=products.STUDY_LABELS, first=2, events=events)


def spec_of(specs: list[plots.FigureSpec], slug: str) -> plots.FigureSpec:
    return next(s for s in specs if s.slug == slug)


def simple_spec(**kwargs) -> plots.FigureSpec:
    t = np.linspace(0.0, 2.0, 21)
    curves = {"a": (np.sin(2 * t), "C0"), "b": (t**2, "C1")}
    return plots.FigureSpec(1, "simple", "simple", "y [m]", t, curves, "curve", **kwargs)


def mark_offsets(ax) -> np.ndarray:
    found = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(found) == 1, found
    return np.asarray(found[0].get_offsets())


# ---- marks -----------------------------------------------------------------------------------------------
def test_a_mark_sits_on_the_curve_interpolated_between_samples():
    t_mark = 0.537  # between samples 0.5 and 0.6
    spec = simple_spec(marks=(plots.Mark("a", t_mark, "peak"), plots.Mark("b", 1.23, "settling")))
    fig = plots.render(spec)
    (x1, y1), (x2, y2) = mark_offsets(fig.axes[0])
    assert (x1, x2) == (t_mark, 1.23)
    assert y1 == pytest.approx(np.interp(t_mark, spec.t, np.sin(2 * spec.t)), rel=1e-12)
    assert y1 != pytest.approx(np.sin(2 * t_mark), rel=1e-6)  # on the drawn polyline, not the exact sine
    assert y2 == pytest.approx(np.interp(1.23, spec.t, spec.t**2), rel=1e-12)


def test_a_zero_mark_sits_on_the_zero_line():
    spec = simple_spec(marks=(plots.Mark("a", 1.5, "zero"),))
    (x, y), = mark_offsets(plots.render(spec).axes[0])
    assert (x, y) == (1.5, 0.0)


def test_one_mark_per_time_and_curve_and_one_legend_entry_per_kind_drawn():
    marks = (plots.Mark("a", 0.8, "peak"), plots.Mark("a", 0.8, "overshoot"), plots.Mark("b", 0.8, "peak"),
             plots.Mark("a", np.nan, "zero"), plots.Mark("a", 5.0, "settling"), plots.Mark("a", 0.3, "bend"))
    spec = simple_spec(marks=marks)
    assert [(m.curve, m.kind) for m in plots.visible_marks(spec)] == [("a", "overshoot"), ("b", "peak")]
    texts = [t.get_text() for t in plots.render(spec).texts]
    assert "overshoot" in texts and "peak" in texts
    assert not {"zero point", "2% settling", "hump"} & set(texts)


def test_marks_come_from_the_events_table(events, specs):
    ev = events
    spec = spec_of(specs, "dbeta_dKf")
    sel = ev[(ev.quantity == "dbeta_dKf") & ev.kind.isin(plots.MARK_KINDS) & np.isfinite(ev.t)]
    assert len(sel) > 0 and len(spec.marks) == len(sel)
    assert {(m.curve, m.t, m.kind) for m in spec.marks} == {
        (f"{v:g} km/h", t, k) for v, t, k in zip(sel.speed_kmh, sel.t, sel.kind)}
    # states and sensitivities by their coupled names: every quantity's marks land in its own figure
    assert {m.kind for m in spec_of(specs, "r").marks} <= set(plots.MARK_KINDS)
    assert not spec_of(specs, "normalized_beta_40kmh").marks


def test_only_the_four_columns_are_read_and_unknown_kinds_are_ignored(runs):
    ev = pd.DataFrame({"speed_kmh": [40.0, 40.0, 40.0, 99.0], "quantity": ["r", "r", "r", "r"],
                       "kind": ["zero", "wiggle", "peak", "peak"], "t": [0.5, 0.7, np.nan, 0.2]})
    spec = spec_of(products.figure_specs(runs, events=ev), "r")
    assert spec.marks == (plots.Mark("40 km/h", 0.5, "zero"),)


# ---- the second panel --------------------------------------------------------------------------------------
def test_small_curves_get_a_second_panel_and_comparable_ones_do_not():
    t = np.linspace(0, 1, 11)
    big, small = (np.sin(3 * t), "k"), (0.05 * np.sin(3 * t), "k")
    assert plots.small_curves({"20 km/h": small, "40 km/h": small, "120 km/h": big}) == ("20 km/h", "40 km/h")
    assert plots.small_curves({"a": big, "b": (0.5 * big[0], "k"), "c": (0.2 * big[0], "k")}) == ()
    assert plots.small_curves({"a": big, "zero": (0 * t, "k")}) == ()  # a zero curve shows only rounding
    zoom = plots.auto_zoom({"20 km/h": small, "40 km/h": small, "120 km/h": big})
    assert zoom is not None and zoom.title == "20, 40 km/h at their own scale"
    assert plots.zoom_title(["m"]) == "m at its own scale"


def test_the_study_rule_shows_the_positive_low_speed_dbeta_dKf_below(specs):
    spec = spec_of(specs, "dbeta_dKf")
    assert spec.zoom is not None and "120 km/h" not in spec.zoom.curves
    assert all(spec.curves[k][0][-1] > 0 for k in spec.zoom.curves)  # the sign that is the study's point (P17)
    fig = plots.render(spec)
    assert len(fig.axes) == 2
    main, zoom = fig.axes
    assert len(zoom.lines) - 1 == len(spec.zoom.curves)  # and the zero line
    assert zoom.get_ylim()[1] < 0.2 * main.get_ylim()[1] - 0.2 * main.get_ylim()[0]


def test_an_explicit_zoom_replaces_the_computed_one(runs):
    zooms = {2: plots.Zoom(("40 km/h",), "40 km/h, first 0.5 s", (0.0, 0.5)), 1: None}
    specs = products.figure_specs(runs, zooms=zooms)
    assert specs[1].zoom == zooms[2] and specs[0].zoom is None
    fig = plots.render(specs[1])
    assert fig.axes[1].get_xlim() == (0.0, 0.5)
    assert all(s.zoom is None for s in products.figure_specs(runs, zoom_fraction=None))


# ---- labels --------------------------------------------------------------------------------------------------
def test_labels_are_mathtext_from_the_model_latex(specs):
    spec = spec_of(specs, "dbeta_dKf")
    assert spec.math is not None
    math = spec.math.resolved()
    assert r"$\partial \beta/\partial K_{f}$" in math.title and "cornering stiffness" in math.title
    assert math.ylabel.startswith(r"$\partial \beta/\partial K_{f}$ [")
    assert spec.ylabel == "dbeta/dKf [deg/(N/rad)]"  # the plain label stays for text outputs
    norm = spec_of(specs, "normalized_beta_40kmh").math.resolved()
    assert norm.curves["Kf"] == "$K_{f}$" and "$b_j$" in norm.legend_title
    assert "m²" in spec_of(specs, "dbeta_dI").math.resolved().ylabel  # units upright, no mathtext


def test_building_the_specs_runs_no_mathtext_parse(runs, monkeypatch):
    """Whether a label parses is decided where the figure is drawn (a worker), not by the caller."""
    def refuse(text):
        raise AssertionError(f"mathtext parsed while building specs: {text!r}")

    monkeypatch.setattr(plots, "drawable", refuse)
    specs = products.figure_specs(runs)
    assert specs and all(isinstance(s.math.title, plots.Label) for s in specs if s.math)


@pytest.mark.parametrize("latex", [r"\notacommand", "x^{", "", "a$b"])
def test_latex_that_mathtext_cannot_draw_falls_back_to_the_name(runs, latex):
    assert plots.math_symbol(latex) == ""
    model = next(iter(runs.values())).model
    meta = dict(model.meta, design_variables=[dict(q, latex=latex) if q["name"] == "Kf" else q
                                              for q in model.meta["design_variables"]])
    odd = dataclasses.replace(model, meta=meta)
    moved = {v: dataclasses.replace(r, model=odd) for v, r in runs.items()}
    specs = products.figure_specs(moved, parameters=["Kf"])
    spec = spec_of(specs, "dbeta_dKf")
    assert spec.math is not None and spec.math.resolved().title == plots.plain(spec.title)
    assert specs[-1].math.resolved().curves["Kf"] == "Kf"
    plots.render(spec).canvas.draw()  # and it draws


def test_names_with_dollars_are_shown_literally():
    assert plots.drawable(plots.plain("cost in $ and $")) and plots.plain("a$b") == r"a\$b"
    assert plots.drawable(r"$\beta$ [deg]") and plots.drawable(r"$\beta")  # one dollar: plain text
    assert not plots.drawable(r"$\nocommand$")
    assert not plots.drawable("$" + "{" * 100 + "x" + "}" * 100 + "$")  # too deep for mathtext's parser


def test_tick_labels_in_the_units_power_of_ten():
    assert plots.decade(-4.1e-4, 1e-5) == -4 and plots.decade(-0.5, 2.0) == 0 and plots.decade(0, 0) == 0
    assert plots.scaled_label("x [deg]", -4) == "x [10⁻⁴ deg]" and plots.scaled_label("x", 5) == "x (×10⁵)"
    fmt = plots._TickFormat()
    fmt.exponent = -4
    fmt.set_locs([-4e-4, -3.75e-4, -3.5e-4])
    assert [fmt(x) for x in fmt.ticks] == ["\N{MINUS SIGN}4.00", "\N{MINUS SIGN}3.75", "\N{MINUS SIGN}3.50"]


# ---- reference curves, notes, banners ----------------------------------------------------------------------------
def test_reference_curves_are_drawn_dashed_with_one_legend_entry(runs):
    shifted = {v: dataclasses.replace(r, coupled=r.coupled * 1.1) for v, r in runs.items()}
    specs = products.figure_specs(runs, reference=shifted, flag="UNSTABLE: a test")
    spec = spec_of(specs, "beta")
    np.testing.assert_allclose(spec.reference["40 km/h"], 1.1 * spec.curves["40 km/h"][0], rtol=1e-12)
    assert set(spec_of(specs, "normalized_r_120kmh").reference) == set(runs[40.0].model.parameter_names)
    fig = plots.render(spec)
    dashed = [ln for ln in fig.axes[0].lines if ln.get_linestyle() == "--"]
    assert len(dashed) == len(runs)
    assert any(np.allclose(ln.get_ydata(), spec.reference["120 km/h"]) for ln in dashed)
    texts = [t.get_text() for t in fig.texts]
    assert texts.count("as derived") == 1 and texts.count("UNSTABLE: a test") == 1
    assert all(s.flag == "UNSTABLE: a test" for s in specs)


def test_banner_lines_merge_the_suptitle_and_the_flag():
    assert plots._banner(simple_spec(flag="A"), "A") == ["A"]
    assert plots._banner(simple_spec(flag="B"), "A") == ["A", "B"]
    fig = plots.render(simple_spec(flag="B"), "A")
    assert {"A", "B"} <= {t.get_text() for t in fig.texts}
    assert fig.get_size_inches()[1] > plots.render(simple_spec()).get_size_inches()[1]


def test_notes_by_figure_number(runs):
    specs = products.figure_specs(runs, notes={2: ["m and Kf 2.6% apart at 3 s"]})
    assert specs[1].notes == ("m and Kf 2.6% apart at 3 s",) and specs[0].notes == ()
    assert any("2.6% apart" in t.get_text() for t in plots.render(specs[1]).texts)


# ---- files ---------------------------------------------------------------------------------------------------------
def test_written_twice_the_files_are_byte_identical_and_do_not_depend_on_the_figure_before(specs, tmp_path):
    chosen = [spec_of(specs, s) for s in ("beta", "dbeta_dKf", "dr_dKf", "normalized_beta_40kmh")]
    chosen[0] = dataclasses.replace(chosen[0], notes=("a note",))
    a, b, c = (tmp_path / n for n in "abc")
    for d in (a, b, c):
        d.mkdir()
    names = plots.write_figures(chosen, a, ["png"])
    plots.write_figures(chosen, b, ["png"], renderer=plots.Renderer())
    plots.write_figures(chosen[2:], c, ["png"])  # dr_dKf first on a new canvas
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    for spec in chosen[2:]:
        assert (a / f"{spec.filename}.png").read_bytes() == (c / f"{spec.filename}.png").read_bytes()


def test_a_png_has_no_metadata_and_the_figure_size(specs, tmp_path):
    from PIL import Image

    plots.write_figures([spec_of(specs, "beta")], tmp_path, ["png"])
    image = Image.open(tmp_path / "fig02_beta.png")
    assert image.size == (round(plots.WIDTH * plots.DPI), round(plots.HEIGHT * plots.DPI))
    assert set(image.info) <= {"dpi"}


def test_bode_still_draws(tmp_path: Path):
    from fwsens.analysis.frequency import frequency_response

    fr = frequency_response(fwsens.load_model("bicycle_fws"), None, 80.0, np.logspace(-1, 2, 50))
    plots.save(plots.bode(fr, "test", {out: "-" for out in fr.outputs}), tmp_path / "b.png", "png")
    assert (tmp_path / "b.png").stat().st_size > 10_000


def test_parallel_writing_gives_the_same_files_as_serial(specs, tmp_path):
    """write_jobs in worker processes (fork) writes byte for byte what one process writes."""
    jobs = {}
    for n in (1, 2):
        d = tmp_path / f"w{n}"
        d.mkdir()
        jobs[n] = [(s, d, "banner") for s in specs[:6]]
        plots.write_jobs(jobs[n], ["png"], workers=n)
    names = sorted(p.name for p in (tmp_path / "w1").iterdir())
    assert len(names) == 6 and names == sorted(p.name for p in (tmp_path / "w2").iterdir())
    for name in names:
        assert (tmp_path / "w1" / name).read_bytes() == (tmp_path / "w2" / name).read_bytes(), name


def test_a_replay_figure_that_matches_its_reference_is_recognised(runs):
    spec = plots.FigureSpec(1, "x", "t", "y", runs[40.0].t, {"a": (np.ones(301), "k")}, "legend",
                            reference={"a": np.ones(301) * (1 + 1e-9)})
    assert spec.matches_reference()
    moved = plots.FigureSpec(1, "x", "t", "y", runs[40.0].t, {"a": (np.ones(301), "k")}, "legend",
                             reference={"a": np.ones(301) * (1 + 1e-4)})
    assert not moved.matches_reference()
    alone = plots.FigureSpec(1, "x", "t", "y", runs[40.0].t, {"a": (np.ones(301), "k")}, "legend")
    assert not alone.matches_reference()


@pytest.mark.parametrize("text", [r"sensitivity $\partial \beta/\partial m$ (vehicle mass)",
                                  r"$x$ and $\nocommand$ here", r"a $x^{$ b $y$",
                                  r"$\partial r/\partial K_{f}$ [deg/s / (N/rad)]", r"cost \$5 and $y_1$"])
def test_a_label_is_drawable_when_each_of_its_math_pieces_is_as_when_parsed_whole(text):
    from matplotlib.mathtext import MathTextParser

    try:
        MathTextParser("path").parse(text)
        whole = True
    except ValueError:
        whole = False
    assert plots.drawable(text) is whole


def test_a_replay_figure_on_a_reused_renderer_is_that_of_a_fresh_one(specs):
    """A Renderer reuses its canvases: a figure drawn under a banner (a replay's) after others on the same canvas is,
    pixel for pixel, the one a new Renderer draws."""
    spec = spec_of(specs, "dbeta_dKf")
    renderer = plots.Renderer()
    for other in (spec_of(specs, "beta"), spec_of(specs, "dr_dKf")):
        renderer.render(other, "AS PRINTED replay").canvas.draw()
    fig = renderer.render(spec, "AS PRINTED replay")
    fig.canvas.draw()
    fresh = plots.Renderer().render(spec, "AS PRINTED replay")
    fresh.canvas.draw()
    assert bytes(fig.canvas.buffer_rgba()) == bytes(fresh.canvas.buffer_rgba())


@pytest.mark.parametrize("fmt,magic", [("png", b"\x89PNG\r\n\x1a\n"), ("svg", b"<?xml"), ("pdf", b"%PDF-")])
def test_every_format_is_written_the_same_twice(specs, tmp_path, fmt, magic):
    spec = spec_of(specs, "dbeta_dKf")  # mathtext labels, a second panel, marks
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    assert plots.write_figures([spec], a, [fmt], "banner") == [f"{spec.filename}.{fmt}"]
    plots.write_figures([spec], b, [fmt], "banner")
    data = (a / f"{spec.filename}.{fmt}").read_bytes()
    assert data.startswith(magic) and len(data) > 10_000
    assert data == (b / f"{spec.filename}.{fmt}").read_bytes()  # no dates, no random ids


# ---- the figure pool ------------------------------------------------------------------------------------------------
def _children() -> set[int]:
    """The pids of this process's child processes that are running (a pool's workers among them)."""
    return {p.pid for p in multiprocessing.active_children()}


def _started(before: set[int], n: int = 2) -> set[int]:
    """The ``n`` workers a warm pool starts from a thread on entering, once they are there (at most 60 s)."""
    deadline = time.monotonic() + 60
    while len(workers := _children() - before) < n:
        assert time.monotonic() < deadline, f"{len(workers)} of {n} workers started"
        time.sleep(0.01)
    return workers


def _renamed(specs: list[plots.FigureSpec], copies: int) -> list[plots.FigureSpec]:
    return [dataclasses.replace(s, slug=f"{s.slug}-{k}") for k in range(copies) for s in specs]


def _settled(folder: Path) -> set[Path]:
    """The files of ``folder``, checked to be all there will be (a worker left writing would add more)."""
    written = set(folder.iterdir())
    time.sleep(0.3)
    assert set(folder.iterdir()) == written
    return written


@pytest.mark.parametrize("workers", [1, 2])
def test_a_figure_pool_writes_in_parallel_what_one_process_writes(specs, tmp_path, workers):
    """Its workers at once (both drawing mathtext labels at the same time: fonts shared between processes corrupt
    glyphs), each figure's name to ``progress`` in the order submitted, every file that of one process, no job
    taken after wait(), no worker left after the block; with one worker, all in this process."""
    chosen = specs if workers > 1 else specs[:4]
    assert all(s.math is not None for s in chosen)
    one, pooled = tmp_path / "one", tmp_path / "pooled"
    one.mkdir()
    pooled.mkdir()
    names = plots.write_figures(chosen, one, ["png"], "banner")
    done: list[str] = []
    before = _children()
    with plots.FigurePool(["png"], workers=workers) as pool:
        pool.progress = done.append  # set after entering, as StudyWriter does
        pool.submit([(s, pooled, "banner") for s in chosen[:3]])
        pool.submit([(s, pooled, "banner") for s in chosen[3:]])
        workers_seen = _children() - before
        pool.wait()
        with pytest.raises(RuntimeError, match="takes no more jobs"):
            pool.submit([(chosen[0], pooled, None)])
    assert len(workers_seen) == (workers if workers > 1 else 0)
    assert not _children() & workers_seen
    assert done == [s.filename for s in chosen]
    assert sorted(p.name for p in pooled.iterdir()) == sorted(names)
    for name in names:
        assert (one / name).read_bytes() == (pooled / name).read_bytes(), name


def test_a_pool_writes_every_format(specs, tmp_path):
    with plots.FigurePool(["png", "svg", "pdf"], workers=2) as pool:
        pool.submit([(s, tmp_path, None) for s in specs[:2]])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{s.filename}.{fmt}" for s in specs[:2] for fmt in ("png", "svg", "pdf"))  # written: left normally, waited


def test_a_workers_error_is_raised_in_the_caller_and_the_jobs_not_started_are_dropped(specs, tmp_path):
    bad = dataclasses.replace(specs[0], t=specs[0].t[:3])  # curves longer than their times: drawing fails
    good = _renamed(specs, 3)
    before = _children()
    with pytest.raises(IndexError), plots.FigurePool(["png"], workers=2) as pool:
        pool.submit([(bad, tmp_path, None)] + [(s, tmp_path, None) for s in good])
        workers = _children() - before
        pool.wait()
    assert len(workers) == 2 and not _children() & workers
    assert len(_settled(tmp_path)) < len(good) // 2
    with pytest.raises(RuntimeError, match=f"stopped with {1 + len(good)} figure"):
        pool.wait()


def test_an_interrupt_while_waiting_stops_the_workers_and_propagates(specs, tmp_path):
    """A Ctrl-C (KeyboardInterrupt in the main thread) while the caller waits for the figures: it propagates, the
    jobs not started are dropped, every worker has ended when the block is left, and none writes on."""
    jobs = [(s, tmp_path, None) for s in _renamed(specs, 4)]

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    before = _children()
    previous = signal.signal(signal.SIGALRM, interrupt)
    try:
        with pytest.raises(KeyboardInterrupt), plots.FigurePool(["png"], workers=2) as pool:
            pool.submit(jobs)
            workers = _children() - before
            deadline = time.monotonic() + 60
            while not any(p.suffix == ".png" for p in tmp_path.iterdir()):
                assert time.monotonic() < deadline
                time.sleep(0.01)
            signal.setitimer(signal.ITIMER_REAL, 0.05)
            pool.wait()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert len(workers) == 2 and not _children() & workers
    assert len(_settled(tmp_path)) < len(jobs) // 2


def test_a_warm_pool_starts_its_workers_on_entering_and_an_interrupt_then_stops_them():
    """fwsens study enters a warm pool before it imports and computes the study; an interrupt before any figure
    propagates and leaves no worker."""
    before = _children()
    with pytest.raises(KeyboardInterrupt), plots.FigurePool(["png"], workers=2, warm=True):
        workers = _started(before)
        raise KeyboardInterrupt
    assert len(workers) == 2 and not _children() & workers


def test_an_interrupt_while_a_warm_pool_is_still_starting_leaves_no_worker():
    """The warm-up starts the workers from a thread: a pool left before they are all there still stops every one
    it started (or refuses the rest)."""
    before = _children()
    for _ in range(3):
        with pytest.raises(KeyboardInterrupt), plots.FigurePool(["png"], workers=2, warm=True):
            raise KeyboardInterrupt
        assert not _children() - before
        assert not [t for t in threading.enumerate() if t.name == "fwsens-figures-warm"]


def test_a_worker_that_dies_is_an_error_not_a_wait_forever(specs, tmp_path):
    """A figure worker killed from outside (the OOM killer): wait() (or submit, if the pool already knows) raises
    instead of waiting for a figure that never comes, and no worker is left."""
    before = _children()
    with plots.FigurePool(["png"], workers=2, warm=True) as pool:
        workers = _started(before)
        os.kill(min(workers), signal.SIGKILL)
        with pytest.raises(BrokenProcessPool):
            pool.submit([(s, tmp_path, None) for s in specs[:3]])
            pool.wait()
    assert len(workers) == 2 and not _children() & workers


def test_an_abandoned_pool_says_so_when_waited_for_and_takes_no_jobs(specs, tmp_path):
    before = _children()
    with plots.FigurePool(["png"], workers=2) as pool:
        pool.submit([(s, tmp_path, None) for s in specs[:3]])
        workers = _children() - before
        pool.abandon()
        assert len(workers) == 2 and not _children() & workers  # stopped by abandon, before the block is left
        with pytest.raises(RuntimeError, match="stopped with 3 figure"):
            pool.wait()
        with pytest.raises(RuntimeError, match="takes no more jobs"):
            pool.submit([(specs[0], tmp_path, None)])


def _running(pid: int) -> bool:
    """Process ``pid`` exists and has not ended (a zombie has)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the workers' states from /proc")
def test_the_workers_end_when_their_caller_is_killed(tmp_path):
    """A caller killed with SIGKILL cannot stop its pool: the workers end by themselves instead of waiting for jobs
    for ever."""
    (tmp_path / "caller.py").write_text(
        "import multiprocessing, time\n"
        "from fwsens.app.products import figures as plots\n"
        "if __name__ == '__main__':\n"
        "    with plots.FigurePool(['png'], workers=2, warm=True):\n"
        "        while len(multiprocessing.active_children()) < 2:\n"
        "            time.sleep(0.01)\n"
        "        print(*(p.pid for p in multiprocessing.active_children()), flush=True)\n"
        "        time.sleep(120)\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, str(tmp_path / "caller.py")], stdout=subprocess.PIPE, text=True,
                            env=env)
    try:
        workers = [int(p) for p in proc.stdout.readline().split()]  # type: ignore[union-attr]
    finally:
        proc.kill()
        proc.communicate()
    assert len(workers) == 2
    deadline = time.monotonic() + 30
    while any(_running(p) for p in workers):
        assert time.monotonic() < deadline, "a worker outlived its caller"
        time.sleep(0.05)


def test_a_study_writer_stops_a_pool_it_was_given_on_an_error_before_the_directory_goes(specs, tmp_path):
    """fwsens study hands its writer a pool started earlier; on an error inside the writer's block the workers are
    stopped when the writer is left, before the enclosing atomic directory removes the folder they write into."""
    from fwsens.app.study.report import StudyWriter

    before = _children()
    with plots.FigurePool(["png"], workers=2, warm=True) as pool:
        workers = _started(before)
        with pytest.raises(KeyboardInterrupt), StudyWriter(tmp_path, "png", pool=pool) as writer:
            writer.pool.submit([(s, tmp_path, None) for s in _renamed(specs, 2)])
            raise KeyboardInterrupt
        assert len(workers) == 2 and not _children() & workers
        assert len(_settled(tmp_path)) < len(specs)


def test_a_png_holds_exactly_the_drawn_pixels_and_the_resolution(specs, tmp_path):
    from PIL import Image

    fig = plots.render(spec_of(specs, "normalized_beta_40kmh"))
    plots.save(fig, tmp_path / "f.png", "png")
    drawn = np.asarray(fig.canvas.buffer_rgba())
    with Image.open(tmp_path / "f.png") as image:
        assert image.mode == "RGB" and image.info["dpi"] == pytest.approx((plots.DPI, plots.DPI), abs=0.01)
        assert np.array_equal(np.asarray(image), drawn[:, :, :3]) and (drawn[:, :, 3] == 255).all()


def _ignores_sigint(pid: int) -> bool:
    with open(f"/proc/{pid}/status") as f:
        ignored = next(line for line in f if line.startswith("SigIgn:")).split()[1]
    return bool(int(ignored, 16) & (1 << (signal.SIGINT - 1)))


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the workers' signal masks from /proc")
def test_a_ctrl_c_to_the_process_group_leaves_the_workers_to_the_caller(specs, tmp_path):
    """A Ctrl-C sends SIGINT to every process of the group: the workers, once started, ignore it (the caller decides
    whether to stop them) and go on writing."""
    before = _children()
    with plots.FigurePool(["png"], workers=2, warm=True) as pool:
        workers = _started(before)
        deadline = time.monotonic() + 60
        while not all(_ignores_sigint(p) for p in workers):
            assert time.monotonic() < deadline
            time.sleep(0.02)
        for pid in workers:
            os.kill(pid, signal.SIGINT)
        pool.submit([(s, tmp_path, None) for s in specs[:4]])
        pool.wait()
    assert len(workers) == 2 and len(list(tmp_path.iterdir())) == 4
