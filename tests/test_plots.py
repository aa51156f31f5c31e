"""Figures: marks on the curves, the second panel, mathtext labels, reference curves, banners, bytes."""

from __future__ import annotations

import dataclasses
import signal
import time
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PathCollection

import fwsens
from fwsens.app.products import figures as plots
from fwsens.app.products import tables as products
from fwsens.model.inputs import StepSteer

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
    assert r"$\partial \beta/\partial K_{f}$" in spec.math.title and "cornering stiffness" in spec.math.title
    assert spec.math.ylabel.startswith(r"$\partial \beta/\partial K_{f}$ [")
    assert spec.ylabel == "dbeta/dKf [deg/(N/rad)]"  # the plain label stays for text outputs
    norm = spec_of(specs, "normalized_beta_40kmh")
    assert norm.math is not None and norm.math.curves["Kf"] == "$K_{f}$" and "$b_j$" in norm.math.legend_title
    assert "m²" in spec_of(specs, "dbeta_dI").math.ylabel  # units upright, no mathtext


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
    assert spec.math is not None and spec.math.title == plots.plain(spec.title)
    assert specs[-1].math.curves["Kf"] == "Kf"
    plots.render(spec).canvas.draw()  # and it draws


def test_names_with_dollars_are_shown_literally():
    assert plots.drawable(plots.plain("cost in $ and $")) and plots.plain("a$b") == r"a\$b"
    assert plots.drawable(r"$\beta$ [deg]") and plots.drawable(r"$\beta")  # one dollar: plain text
    assert not plots.drawable(r"$\nocommand$")


def test_tick_labels_in_the_units_power_of_ten():
    assert plots.decade(-4.1e-4, 1e-5) == -4 and plots.decade(-0.5, 2.0) == 0 and plots.decade(0, 0) == 0
    assert plots.scaled_label("x [deg]", -4) == "x [10⁻⁴ deg]" and plots.scaled_label("x", 5) == "x (×10⁵)"
    fmt = plots._TickFormat()
    fmt.exponent = -4
    fmt.set_locs([-4e-4, -3.75e-4, -3.5e-4])
    assert [fmt(x) for x in fmt.ticks] == ["\N{MINUS SIGN}4.00", "\N{MINUS SIGN}3.75", "\N{MINUS SIGN}3.50"]


# ---- reference curves, notes, banners ----------------------------------------------------------------------------
def test_reference_curves_are_drawn_dashed_with_one_legend_entry(runs):
    shifted = {v: dataclasses.replace(r, y=r.y * 1.1) for v, r in runs.items()}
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


def test_mathtext_said_plain_without_parsing_does_parse():
    """plots._plain_math answers for mathtext without parsing it (the study's labels: ~0.3 s of CPU less before its
    first figure): every body it accepts, of 40,000 drawn at random from the pieces it knows and some it refuses
    (nested scripts, blank groups, \\frac, a thin space as a script), parses; every command it knows parses."""
    import random

    from matplotlib.mathtext import MathTextParser

    parser = MathTextParser("path")

    def parses(body: str) -> bool:
        try:
            parser.parse(f"${body}$")
        except ValueError:
            return False
        return True

    pieces = ["a", "K", "1", " ", ",", ".", "/", "+", "-", "(", ")", "\\beta", "\\partial", "\\,", "_", "^", "{", "}",
              "x", "\\Omega", "{ }", "\\\\", "\\frac", "\\nocommand", "'"]
    rng = random.Random(7)
    accepted = [b for b in ("".join(rng.choice(pieces) for _ in range(rng.randint(1, 10))) for _ in range(40_000))
                if plots._plain_math(b)]
    assert len(accepted) > 2000  # the check is not vacuous
    assert [b for b in accepted if not parses(b)] == []
    assert all(parses(f"\\{c}_{{f}}^2 x") for c in plots.PLAIN_MATH_COMMANDS if c != ",")
    for refused in ("a_b_c", "x_{}", "_x", "a^", "\\frac{a}{b}", "x^\\,", " ", "\\nocommand",
                    "{" * 100 + "x" + "}" * 100, "x^{" * 100 + "x" + "}" * 100):  # mathtext's parser recurses
        assert not plots._plain_math(refused), refused[:20]
    deep = "{" * plots.PLAIN_MATH_DEPTH + "x" + "}" * plots.PLAIN_MATH_DEPTH
    assert plots._plain_math(deep) and parses(deep)


def test_the_study_labels_need_no_mathtext_parse(model, monkeypatch):
    """Work budget: deciding that a model's symbols and the study's labels are drawable parses no mathtext."""
    from matplotlib import mathtext

    def refuse(*args, **kwargs):
        raise AssertionError("mathtext parsed")

    monkeypatch.setattr(mathtext.MathTextParser, "parse", refuse)
    plots.drawable.cache_clear()
    try:
        runs = {v: fwsens.simulate(model, speed_kmh=v, steer=STEER, method="exact", n_out=31) for v in (40.0, 80.0)}
        specs = products.figure_specs(runs, labels=products.STUDY_LABELS, first=2)
        assert specs and all(s.math is not None for s in specs)
    finally:
        plots.drawable.cache_clear()


def test_a_replay_figure_parses_no_label_the_derived_one_parsed(specs):
    """Work budget: the canvases of a Renderer share one mathtext parser, so a figure drawn again under a banner
    (a replay's) parses none of its labels again, and its bytes are those of a fresh Renderer's."""
    spec = spec_of(specs, "dbeta_dKf")
    renderer = plots.Renderer()
    renderer.render(spec).canvas.draw()
    parse = renderer._mathtext._parse_cached
    before = parse.cache_info().misses
    fig = renderer.render(spec, "AS PRINTED replay")
    fig.canvas.draw()
    assert parse.cache_info().misses == before
    fresh = plots.Renderer().render(spec, "AS PRINTED replay")
    fresh.canvas.draw()
    assert bytes(fig.canvas.buffer_rgba()) == bytes(fresh.canvas.buffer_rgba())


def _alive(pid: int) -> bool:
    """Process ``pid`` exists and has not ended (a zombie has)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


@pytest.mark.parametrize("warm", [False, True])
def test_a_figure_pool_writes_what_one_process_writes_and_stops_its_workers_on_an_error(specs, tmp_path, warm):
    """Also when its workers warmed up first by drawing a made-up figure on the canvases they then reuse, the leader
    alone, the other worker forked from it afterwards."""
    one, pooled, dropped = (tmp_path / n for n in ("one", "pooled", "dropped"))
    for d in (one, pooled, dropped):
        d.mkdir()
    chosen = specs[:5]
    names = plots.write_figures(chosen, one, ["png"], "banner")
    done = []
    with plots.FigurePool(["png"], done.append, workers=2, warm=warm) as pool:
        pool.submit([(s, pooled, "banner") for s in chosen[:2]])
        pool.submit([(s, pooled, "banner") for s in chosen[2:]])
        pool.wait()
        assert len(pool.processes()) == 2
        with pytest.raises(RuntimeError, match="takes no more jobs"):
            pool.submit([(chosen[0], pooled, None)])
    assert done == [s.filename for s in chosen]
    for name in names:
        assert (one / name).read_bytes() == (pooled / name).read_bytes(), name
    with pytest.raises(KeyboardInterrupt), plots.FigurePool(["png"], workers=2) as pool:
        pool.submit([(s, dropped, None) for s in specs * 4])
        while len(pool.processes()) < 2:  # the leader says which worker it forked with the first message
            pool._receive(block=True)
        workers = pool.processes()
        raise KeyboardInterrupt
    assert len(workers) == 2 and not any(_alive(p) for p in workers)  # none left writing into the folder
    written = set(dropped.iterdir())
    time.sleep(0.3)
    assert len(written) < 8 and set(dropped.iterdir()) == written  # of 4 x len(specs): those not started dropped


def test_warm_workers_draw_the_same_mathtext_figures_side_by_side(specs, tmp_path):
    """The second worker is forked from the first after it has drawn: the fonts it inherited share their file
    offsets with the first's, so both reading glyphs at the same time made FreeType fail ("invalid outline", "too
    many hints") or draw another glyph, in one study of three. Each must draw with fonts of its own: many figures
    with mathtext labels, drawn by both at once, are those one process draws."""
    one, pooled = tmp_path / "one", tmp_path / "pooled"
    one.mkdir()
    pooled.mkdir()
    chosen = [dataclasses.replace(s, slug=f"{s.slug}-{k}") for k in range(3) for s in specs]
    assert all(s.math is not None for s in chosen)
    plots.write_figures(chosen, one, ["png"])
    with plots.FigurePool(["png"], workers=2, warm=True) as pool:
        pool.submit([(s, pooled, None) for s in chosen])
        pool.wait()
    for s in chosen:
        name = f"{s.filename}.png"
        assert (one / name).read_bytes() == (pooled / name).read_bytes(), name


def test_a_worker_that_dies_is_an_error_not_a_wait_forever(specs, tmp_path):
    """A figure worker killed from outside (the OOM killer) while the command waits for its figure: wait() raises
    instead of waiting for a figure that never comes, for the leader and for the worker it forked."""
    import os
    import signal

    for victim in (0, 1):
        with plots.FigurePool(["png"], workers=2) as pool:
            while len(pool.processes()) < 2:
                pool._receive(block=True)
            os.kill(pool.processes()[victim], signal.SIGKILL)
            pool.submit([(s, tmp_path, None) for s in specs[:3]])
            with pytest.raises(RuntimeError, match="figure worker"):
                pool.wait()
            workers = pool.processes()
        assert not any(_alive(p) for p in workers), victim


def test_a_workers_error_reaches_the_caller_with_its_traceback(specs, tmp_path):
    bad = dataclasses.replace(specs[0], t=specs[0].t[:3])  # curves longer than their times: drawing fails
    with pytest.raises(IndexError) as info, plots.FigurePool(["png"], workers=2) as pool:
        pool.submit([(s, tmp_path, None) for s in (specs[1], bad, specs[2])])
        pool.wait()
    assert "in the figure worker" in str(info.value.__cause__) and "Traceback" in str(info.value.__cause__)


class _TwoArguments(Exception):
    def __init__(self, a: str, b: str) -> None:
        super().__init__(f"{a}: {b}")  # pickles with one argument, so it does not unpickle


def test_a_job_or_an_error_that_does_not_pickle_is_said_as_itself(specs, tmp_path, monkeypatch):
    """A job that does not pickle is the error of submit (not a worker's end without a word); a worker's error
    that pickles but does not unpickle reaches the caller as a RuntimeError naming the figure; a stopped pool says
    so when waited for."""
    import pickle

    with plots.FigurePool(["png"], workers=2) as pool:
        with pytest.raises((pickle.PicklingError, AttributeError, TypeError)):
            pool.submit([(dataclasses.replace(specs[0], t=lambda: 0), tmp_path, None)])
        pool.submit([(specs[0], tmp_path, None)])
        pool.wait()

    def fails(*args: object) -> str:
        raise _TwoArguments("1", "2")

    monkeypatch.setattr(plots, "_write_spec", fails)  # inherited by the workers forked below
    with pytest.raises(RuntimeError, match=r"figure fig\d\d_\w+: _TwoArguments"), \
            plots.FigurePool(["png"], workers=2) as pool:
        pool.submit([(specs[0], tmp_path, None)])
        pool.wait()
    pool = plots.FigurePool(["png"], workers=2)
    with pool:
        pool.submit([(s, tmp_path, None) for s in specs[:3]])
        pool.abandon()
        with pytest.raises(RuntimeError, match="stopped with 3 figure"):
            pool.wait()
        with pytest.raises(RuntimeError, match="takes no more jobs"):
            pool.submit([(specs[0], tmp_path, None)])


def test_an_interrupt_before_any_figure_kills_the_warming_workers_instead_of_waiting_for_them():
    """A warm pool left on an error before any job was submitted (SIGTERM while the command imports): the leader
    has nothing to finish and is killed, not waited for through its warm-up (~1 s), before it forks the other."""
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt), plots.FigurePool(["png"], workers=2, warm=True) as pool:
        leader = pool._leader
        raise KeyboardInterrupt
    assert not leader.is_alive() and leader.exitcode == -signal.SIGKILL
    assert pool.processes() == [] and time.monotonic() - t0 < 0.5


def test_a_study_writer_stops_a_pool_it_was_given_on_an_error_before_the_directory_goes(specs, tmp_path):
    """fwsens study hands its writer a pool started earlier; on an error inside the writer's block the workers are
    stopped when the writer is left, before the enclosing atomic directory removes the folder they write into."""
    from fwsens.app.study.report import StudyWriter

    with plots.FigurePool(["png"], workers=2) as pool:
        with pytest.raises(KeyboardInterrupt), StudyWriter(tmp_path, "png", pool=pool) as writer:
            writer.pool.submit([(s, tmp_path, None) for s in specs * 2])
            while len(pool.processes()) < 2:
                pool._receive(block=True)
            workers = pool.processes()
            raise KeyboardInterrupt
        assert pool._leader is None and not any(_alive(p) for p in workers)
        written = set(tmp_path.iterdir())
        time.sleep(0.3)
        assert set(tmp_path.iterdir()) == written  # nothing more is written once the writer is left


def test_cached_font_heights_lay_text_out_as_matplotlib_does(specs):
    """The Renderer's canvases answer Text._get_layout's font height query from a cache: the pixels are those of
    an Agg renderer that reads the font's tables itself, for every kind of figure (second panel, banner, notes)."""
    renderer = plots.Renderer()
    chosen = [spec_of(specs, "beta"), spec_of(specs, "normalized_beta_40kmh"),
              dataclasses.replace(spec_of(specs, "dr_dKf"), notes=("a note", "and a second one"))]
    for spec, banner in [(s, b) for s in chosen for b in (None, "AS PRINTED replay")]:
        fig = renderer.render(spec, banner)
        agg = fig.canvas.get_renderer()
        assert "_get_font_height_metrics" in vars(agg)
        fig.canvas.draw()
        cached = bytes(fig.canvas.buffer_rgba())
        del agg._get_font_height_metrics
        try:
            fig.canvas.draw()
            assert bytes(fig.canvas.buffer_rgba()) == cached, (spec.slug, banner)
        finally:
            plots._cache_font_heights(agg)


def test_cached_glyphs_draw_the_pixels_matplotlib_draws(specs):
    """The glyph and layout caches (:func:`fwsens.plots._cache_glyphs`) draw every study figure, with and without a
    banner, and the warm-up's made-up one (rotated labels, mathtext with rules, every mark), pixel for pixel as
    matplotlib does; most glyphs come from the cache by the last figure."""
    if not plots._cache_glyphs(plots.Renderer(glyph_cache=False).canvas((False, 0)).fig.canvas.get_renderer()):
        pytest.skip(f"matplotlib {matplotlib.__version__}: drawn without the cache")
    cached, plain = plots.Renderer(), plots.Renderer(glyph_cache=False)
    chosen = [*specs, dataclasses.replace(spec_of(specs, "dr_dKf"), notes=("a note", "and a second one")),
              *plots._warm_up_specs()]
    for spec, banner in [(s, b) for b in (None, "AS PRINTED replay") for s in chosen]:
        figures = [r.render(spec, banner) for r in (cached, plain)]
        for fig in figures:
            fig.canvas.draw()
        assert bytes(figures[0].canvas.buffer_rgba()) == bytes(figures[1].canvas.buffer_rgba()), (spec.slug, banner)
    agg = cached.canvas((False, 0)).fig.canvas.get_renderer()
    assert "_draw_text_glyphs_and_boxes" in vars(agg) and "_draw_text_glyphs_and_boxes" not in vars(
        plain.canvas((False, 0)).fig.canvas.get_renderer())


def test_a_png_holds_exactly_the_drawn_pixels_and_the_resolution(specs, tmp_path):
    from PIL import Image

    fig = plots.render(spec_of(specs, "normalized_beta_40kmh"))
    plots.save(fig, tmp_path / "f.png", "png")
    drawn = np.asarray(fig.canvas.buffer_rgba())
    with Image.open(tmp_path / "f.png") as image:
        assert image.mode == "RGB" and image.info["dpi"] == pytest.approx((plots.DPI, plots.DPI), abs=0.01)
        assert np.array_equal(np.asarray(image), drawn[:, :, :3]) and (drawn[:, :, 3] == 255).all()
