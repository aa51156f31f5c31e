"""Performance figures of issue 13 next to their targets, from one run, with the machine's load.

Every figure is measured here, in this process or in a child process it times (CPU time from
``time.process_time`` or the child's rusage, wall time from ``time.perf_counter``); medians of repeats,
the paths being compared interleaved so that a change in the machine's load hits both. The machine is
shared: the load average is printed at the start and the end, and a 2-thread figure on a loaded machine
says little about an idle one. The case is the study's: bicycle_fws, 4 deg step (60 deg at the steering
wheel, ratio 15), 0-3 s, 301 outputs; batches: random vehicles (+-20 % around nominal) at 20-120 km/h.
Not a test (the tests keep work budgets); ``make bench`` runs it last.

    python bench/bench_targets.py [--quick] [--setup]

``--setup`` also times ``make setup`` in a fresh clone and virtual environment (about 1.5 min, and it
downloads the dependencies); without it that row says "not measured".
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only inflate CPU time

import argparse  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(ROOT), str(HERE)]  # this checkout's fwsens, and the helpers next to this file

import fwsens  # noqa: E402
from fwsens import _core  # noqa: E402
from fwsens.model.inputs import StepSteer  # noqa: E402
from fwsens.solvers import METHODS, cvodes  # noqa: E402
from fwsens.solvers import exact as exact_backend  # noqa: E402

STEER = StepSteer(steering_wheel_deg=60, ratio=15)
T = np.linspace(0.0, 3.0, 301)
RTOL, ATOL = 1e-8, 1e-10


@dataclass
class Row:
    figure: str
    value: str
    target: str
    verdict: str  # met / NOT met / not measured / - (no target)
    detail: str = ""


ROWS: list[Row] = []


def add(figure: str, value: str, target: str, ok: bool | None, detail: str = "") -> None:
    verdict = "-" if ok is None else ("met" if ok else "NOT met")
    ROWS.append(Row(figure, value, target, verdict, detail))
    print(f"  {figure}: {value} (target {target}: {verdict}) {detail}", flush=True)


def skip(figure: str, target: str, why: str) -> None:
    ROWS.append(Row(figure, "-", target, "not measured", why))
    print(f"  {figure}: not measured ({why})", flush=True)


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Median CPU and wall seconds of ``repeat`` calls (after one warm-up call)."""
    fn()
    cpu, wall = [], []
    for _ in range(repeat):
        c, w = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return statistics.median(cpu), statistics.median(wall)


def interleaved(paths: dict[Any, Callable[[], object]], repeat: int) -> dict[Any, tuple[float, float]]:
    """Median (CPU, wall) seconds per path, the paths called in turn ``repeat`` times."""
    for fn in paths.values():
        fn()
    cpu: dict[Any, list[float]] = {k: [] for k in paths}
    wall: dict[Any, list[float]] = {k: [] for k in paths}
    for _ in range(repeat):
        for name, fn in paths.items():
            c, w = time.process_time(), time.perf_counter()
            fn()
            cpu[name].append(time.process_time() - c)
            wall[name].append(time.perf_counter() - w)
    return {k: (statistics.median(cpu[k]), statistics.median(wall[k])) for k in paths}


def _adopt_orphans() -> bool:
    """Make this process the subreaper of its descendants (Linux): a process the command leaves to end after it
    (multiprocessing's fork server, whose children are the figure workers of ``fwsens study``) is then reaped here,
    and its CPU time, its children's included, counts in the command's. False where that cannot be had."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    return ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER


ADOPTS = _adopt_orphans()


def _reap_orphans() -> None:
    """Wait for every descendant the last command left behind (adopted: :func:`_adopt_orphans`)."""
    while ADOPTS:
        try:
            os.wait4(-1, 0)
        except ChildProcessError:
            return


def child(cmd: list[str], cwd: Path, repeat: int, env: dict[str, str] | None = None) -> tuple[float, float]:
    """Median CPU (user + system of the child and of every process it started, also those that end after it) and
    wall seconds (until the command returns) of a command."""
    cpu, wall = [], []
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        w = time.perf_counter()
        subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        wall.append(time.perf_counter() - w)
        _reap_orphans()
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(cpu), statistics.median(wall)


def population(model: fwsens.Model, n: int) -> tuple[np.ndarray, np.ndarray]:
    b = np.array([model.nominal[k] for k in model.parameter_names])
    rng = np.random.default_rng(0)
    return b * rng.uniform(0.8, 1.2, (n, model.n_b)), rng.uniform(20, 120, n)


# ---- the figures -------------------------------------------------------------------------------------

def cvodes_vs_hand_driver(repeat: int) -> None:
    figure = "cvodes one solve / hand-written C driver, CPU, matched error"
    if not cvodes.available():
        skip(figure, "<= 1.1x", cvodes.unavailable_reason())
        return
    from cvodes_driver import HandDriver

    from fwsens.simulation.core import _validate

    model = fwsens.load_model("bicycle_fws")
    problem = _validate(model, None, 80.0, STEER, T, n_out=301, z0=None, rtol=RTOL, atol=ATOL, method="cvodes",
                        options={}, variant="", batch=False).problem
    res = fwsens.simulate(model, speed_kmh=80, steer=STEER, t=T, method="cvodes", rtol=RTOL, atol=ATOL)
    with tempfile.TemporaryDirectory() as tmp:
        driver = HandDriver.build("bicycle_fws", Path(tmp))
    call, y_driver, _, _ = driver.prepare(problem.b, problem.c, problem.input_times, problem.input_values,
                                          problem.t, problem.y0, rtol=res.stats["local_rtol"],
                                          atol=res.stats["local_atol"], max_order=12)
    got = interleaved({"driver": call, "fwsens": lambda: cvodes.solve(problem)}, repeat)
    same = "bit-identical outputs" if np.array_equal(res.coupled, y_driver) else "outputs differ"
    ratio = got["fwsens"][0] / got["driver"][0]
    add(figure, f"{ratio:.3f}x", "<= 1.1x", ratio <= 1.1,
        f"(fwsens {1e6 * got['fwsens'][0]:.0f} us CPU / {1e6 * got['fwsens'][1]:.0f} us wall, driver "
        f"{1e6 * got['driver'][0]:.0f} / {1e6 * got['driver'][1]:.0f} us; {same})")
    add("cvodes default max order", str(cvodes.CvodesOptions().max_order), "chosen by work-precision", None,
        "(order 5 is ~5-30 % faster at matched error but delivers up to 30x the error at the same rtol: "
        "bench/bench_work_precision.py)")


def exact_vs_baseline(repeat: int) -> None:
    from bench_solvers import baseline_rhs
    from scipy.integrate import solve_ivp

    model = fwsens.load_model("bicycle_fws")
    b = np.array([model.nominal[k] for k in model.parameter_names])
    rhs = baseline_rhs(b, 80 / 3.6, STEER.front_wheel_rad)
    got = interleaved({
        "baseline": lambda: solve_ivp(rhs, (0, 3), np.zeros(14), method="LSODA", t_eval=T, rtol=RTOL, atol=ATOL),
        "exact": lambda: [fwsens.simulate(model, speed_kmh=80, steer=STEER, t=T, method="exact") for _ in range(50)],
    }, max(3, repeat // 20))
    one = got["exact"][0] / 50
    ratio = got["baseline"][0] / one
    add("exact one solve vs hand numpy+LSODA baseline, CPU", f"{ratio:.0f}x", ">= 100x", ratio >= 100,
        f"(exact {1e6 * one:.0f} us CPU / {1e6 * got['exact'][1] / 50:.0f} us wall per solve; baseline "
        f"{1e3 * got['baseline'][0]:.1f} ms)")


def batches(n: int) -> None:
    model = fwsens.load_model("bicycle_fws")
    P, v = population(model, n)
    out = np.empty((n, len(T), model.n_y))
    got = interleaved({threads: (lambda threads=threads: fwsens.simulate_batch(
        model, P, v, STEER, T, n_threads=threads, out=out)) for threads in (1, 2)}, 5)
    rates = {threads: n / w for threads, (_, w) in got.items()}
    for threads, (c, w) in got.items():
        add(f"batch exact, full 301 x 14 output into a reused array, {threads} thread(s)", f"{n / w:,.0f} /s",
            ">= 100,000 /s" if threads == 2 else "-", (n / w >= 100_000) if threads == 2 else None,
            f"(CPU {n / c:,.0f} solves per CPU-second)")
    ratio = rates[2] / rates[1]
    add("batch exact, 2 threads / 1 thread (wall, on this load)", f"{ratio:.2f}x", ">= 1.0x (never slower)",
        ratio >= 1.0)
    c, w = timed(lambda: fwsens.simulate_batch(model, P, v, STEER, T, n_threads=2), 3)
    add("batch exact, full output, fresh array, 2 threads", f"{n / w:,.0f} /s", "-", None,
        f"(CPU {n / c:,.0f}/s; the first touch of new memory is what out= saves)")
    c, w = timed(lambda: fwsens.simulate_batch(model, P, v, STEER, T, n_threads=2,
                                               reduce=lambda r: r.states[:, -1, 1].copy()), 3)
    add("batch exact, reduce= (final yaw rate), 2 threads", f"{n / w:,.0f} /s", ">= 200,000 /s", n / w >= 200_000,
        f"(CPU {n / c:,.0f}/s)")
    # the propagator alone: one C call over 1000 vehicles, 1 thread, memory already touched
    p = exact_backend.plan(T, *STEER.table())
    stored, sidx = exact_backend.propagator_slots(p, exact_backend.stored_propagators(model, p))
    m = 1000
    b, c_ = np.ascontiguousarray(P[:m]), np.ascontiguousarray((v[:m] / 3.6)[:, None])
    y0, o = np.zeros((m, model.n_y)), np.empty((m, len(T), model.n_y))
    avx = _core.exact_avx()

    def propagate(use_avx: bool) -> None:
        _core.exact_avx(use_avx)
        _core.exact_propagate(model.capsule(), b, c_, p.hval, stored, sidx, p.u_start, p.u_slope, p.out_slot, y0, o, 1)

    try:  # as shipped (AVX where the processor has it), and the SSE2 versions beside it
        got = interleaved({isa: (lambda isa=isa: propagate(isa)) for isa in {avx, False}}, 7)
    finally:
        _core.exact_avx(avx)
    cpu = got[avx][0]
    add("exact propagator per vehicle (C, 1 thread)", f"{1e6 * cpu / m:.1f} us", "<= 9.3 us (a fixed-size C version)",
        1e6 * cpu / m <= 9.3, f"({'AVX' if avx else 'SSE2'} versions; SSE2 {1e6 * got[False][0] / m:.1f} us, the "
        "same bits)" if avx else "(SSE2 versions: the processor has no AVX)")


def nonlinear_batches(n: int) -> None:
    figure = "batch cvodes (nonlinear model), 2 threads / 1 thread"
    if not cvodes.available():
        skip(figure, ">= 1.8x", cvodes.unavailable_reason())
        return
    if METHODS["cvodes"].batch is None:
        model = fwsens.load_model("bicycle_nonlinear")
        P, v = population(model, n // 20)
        c, w = timed(lambda: fwsens.simulate_batch(model, P, v, STEER, T, method="cvodes"), 3)
        add("batch cvodes (nonlinear model), Python loop over vehicles", f"{len(P) / w:,.0f} /s", "-", None,
            f"(CPU {len(P) / c:,.0f}/s)")
        skip(figure, ">= 1.8x", "no batch path for cvodes yet (issue 13.4)")
        return
    model = fwsens.load_model("bicycle_nonlinear")
    P, v = population(model, n // 10)
    rates = {}
    for threads in (1, 2):
        c, w = timed(lambda threads=threads: fwsens.simulate_batch(model, P, v, STEER, T, method="cvodes",
                                                                   n_threads=threads), 3)
        rates[threads] = len(P) / w
        add(f"batch cvodes (nonlinear model), {threads} thread(s)", f"{len(P) / w:,.0f} /s", "-", None,
            f"(CPU {len(P) / c:,.0f}/s)")
    ratio = rates[2] / rates[1]
    add(figure, f"{ratio:.2f}x", ">= 1.8x (idle machine)", ratio >= 1.8)


def study(repeat: int) -> None:
    """As a user's Python runs the command: with its bytecode cached (one untimed run first writes the caches; where
    PYTHONDONTWRITEBYTECODE is set, as on some CI machines, every run would compile fwsens' modules again, ~0.3 s)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    with tempfile.TemporaryDirectory() as tmp:
        # the 2.5 s target of issue 13 is withdrawn (issue 24): the study may take up to 5 s on an idle machine
        for args, target in ((["--no-replays"], None), ([], 5.0)):
            cmd = [sys.executable, "-m", "fwsens", "study", *args, "--out", tmp, "--force"]
            subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
            cpu, wall = child(cmd, ROOT, repeat, env=env)
            what = "fwsens study --no-replays (derived only)" if args else "fwsens study (with the replays)"
            add(what, f"{wall:.2f} s wall", f"<= {target:g} s (idle machine)" if target else "-",
                None if target is None else wall <= target, f"(CPU {cpu:.2f} s; median of {repeat}, bytecode cached)")


def generate() -> None:
    figure = "python -m codegen generate bicycle_nonlinear"
    try:
        import jinja2  # noqa: F401
        import sympy  # noqa: F401
    except ImportError:
        skip(figure, "< 10 s", "the codegen extra (sympy, jinja2) is not installed")
        return
    cpu, wall = child([sys.executable, "-m", "codegen", "generate", "bicycle_nonlinear"], ROOT, 1)
    add(figure, f"{wall:.1f} s wall", "< 10 s", wall < 10, f"(CPU {cpu:.1f} s; the files it writes are unchanged)")


def make_setup(measure: bool) -> None:
    figure = "make setup in a fresh clone and virtual environment"
    if not measure:
        skip(figure, "< 60 s", "pass --setup: it downloads and builds everything, about 40 s")
        return
    with tempfile.TemporaryDirectory() as tmp:
        clone, venv = Path(tmp) / "clone", Path(tmp) / "venv"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        cpu, wall = child(["make", "setup", f"PYTHON={venv / 'bin' / 'python'}"], clone, 1)
    add(figure, f"{wall:.0f} s wall", "< 60 s", wall < 60, f"(CPU {cpu:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and vehicles (a smoke run)")
    ap.add_argument("--setup", action="store_true", help="also time make setup in a fresh clone (slow)")
    args = ap.parse_args()
    repeat, n = (20, 4000) if args.quick else (200, 40_000)
    start = os.getloadavg()
    print(f"fwsens {fwsens.__version__} from {Path(fwsens.__file__).parent}; {os.cpu_count()} CPUs; "
          f"load average {start[0]:.2f} {start[1]:.2f} {start[2]:.2f} (start)", flush=True)
    cvodes_vs_hand_driver(repeat)
    exact_vs_baseline(repeat)
    batches(n)
    nonlinear_batches(n)
    study(1 if args.quick else 3)
    generate()
    make_setup(args.setup)
    end = os.getloadavg()
    width = max(len(r.figure) for r in ROWS)
    print(f"\nIssue 13 targets (load average {start[0]:.2f} at the start, {end[0]:.2f} at the end; "
          f"{os.cpu_count()} CPUs)")
    print(f"{'figure':<{width}}  {'measured':>16}  {'target':<36} verdict")
    for r in ROWS:
        print(f"{r.figure:<{width}}  {r.value:>16}  {r.target:<36} {r.verdict}")


if __name__ == "__main__":
    main()
