"""Work-precision: CPU time per solve against the delivered error, every backend, rtol 1e-4 to 1e-10.

The study's case (bicycle_fws, 4 deg step, 0-3 s, 301 outputs) at 40 and 120 km/h. Delivered error is
measured against the exact matrix-exponential solution: the largest |y - y_exact| of each coupled
component over its own largest |y_exact|, worst component. Each point is the median CPU time
(time.process_time) and wall time of repeated solves in this one process, interleaved by method so that
a drift in the machine's speed hits every method alike; atol = 1e-2 rtol.

Two references share the table: the minimal hand-written C CVODES driver (bench/cvodes_driver.c, at the
local tolerances fwsens's cvodes uses: the same points but for the wrapper's cost) and the numpy+LSODA
baseline a user writes by hand (bench/bench_solvers.py).

The table also gives, for cvodes and vode-adams with their default highest order (12) and with order 5,
the CPU-time ratio at matched delivered error: the other curve's CPU time interpolated (log-log) at each
point's error. A ratio above 1 means the default order is slower for the same accuracy.

Writes bench/out/work_precision.csv and .png; prints the table. Not a test: numbers vary with the load.

    python bench/bench_work_precision.py [--repeat 15] [--speeds 40 120]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only inflate CPU time

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE)]  # this checkout's fwsens, and the helpers next to this file

import fwsens  # noqa: E402
import fwsens.solvers.cvodes  # noqa: E402
from fwsens.model.inputs import StepSteer  # noqa: E402

STEER = StepSteer(steering_wheel_deg=60, ratio=15)
RTOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
#: (label, method, options)
METHODS = (
    ("cvodes", "cvodes", {}),
    ("cvodes max_order=5", "cvodes", {"max_order": 5}),
    ("cvodes-sens", "cvodes-sens", {}),
    ("vode-adams", "vode-adams", {}),
    ("vode-adams max_order=5", "vode-adams", {"max_order": 5}),
    ("lsoda", "lsoda", {}),
)
OUT = Path(__file__).parent / "out"


def delivered_error(y: np.ndarray, ref: np.ndarray) -> float:
    scale = np.abs(ref).max(axis=0)
    return float((np.abs(y - ref).max(axis=0) / np.where(scale > 0, scale, 1.0)).max())


def reference_cases(model: fwsens.Model, speed: float, driver: object) -> list[tuple[str, float, Callable[[], tuple]]]:
    """(label, rtol, solve) of the two references, each solve returning (y, steps, rhs_evals).

    The hand-written C driver (bench/cvodes_driver.c) runs at the local tolerances fwsens's cvodes uses for
    that rtol, so its points sit on the cvodes curve but for the wrapper's cost; the numpy+LSODA baseline is
    what a user writes by hand (bench/bench_solvers.py), at rtol and atol = 1e-2 rtol.
    """
    from bench_solvers import baseline_rhs
    from scipy.integrate import solve_ivp

    from fwsens.simulation.core import _validate

    b = np.array([model.nominal[n] for n in model.parameter_names])
    rhs = baseline_rhs(b, speed / 3.6, STEER.front_wheel_rad)
    t = np.linspace(0.0, 3.0, 301)
    cases = []
    for rtol in RTOLS:
        def baseline(rtol: float = rtol) -> tuple:
            sol = solve_ivp(rhs, (0, 3), np.zeros(14), method="LSODA", t_eval=t, rtol=rtol, atol=1e-2 * rtol)
            return sol.y.T, None, sol.nfev
        cases.append(("numpy+LSODA baseline", rtol, baseline))
        if driver is not None:
            stats = fwsens.simulate(model, speed_kmh=speed, steer=STEER, method="cvodes", rtol=rtol,
                                    atol=1e-2 * rtol).stats
            p = _validate(model, None, speed, STEER, 3.0, n_out=301, z0=None, rtol=rtol, atol=1e-2 * rtol,
                          method="cvodes", options={}, variant="", batch=False).problem
            call, y, steps, rhs_evals = driver.prepare(p.b, p.c, p.input_times, p.input_values, p.t, p.y0,
                                                       rtol=stats["local_rtol"], atol=stats["local_atol"],
                                                       max_order=12)

            def hand(call: Callable[[], int] = call, y: np.ndarray = y, steps: object = steps,
                     rhs_evals: object = rhs_evals) -> tuple:
                if call() != 0:
                    raise SystemExit("hand driver: CVODES failed")
                return y, steps.value, rhs_evals.value
            cases.append(("hand C driver (CVODES)", rtol, hand))
    return cases


def measure(model: fwsens.Model, speed: float, repeat: int, driver: object = None) -> list[dict]:
    ref = fwsens.simulate(model, speed_kmh=speed, steer=STEER, method="exact")
    t_exact = []
    rows = []
    cases: list[tuple[str, float, Callable[[], tuple]]] = []
    for rtol in RTOLS:
        for label, method, opts in METHODS:
            def run(method: str = method, opts: dict = opts, rtol: float = rtol) -> tuple:
                res = fwsens.simulate(model, speed_kmh=speed, steer=STEER, method=method, rtol=rtol,
                                      atol=1e-2 * rtol, **opts)
                return res.coupled, res.stats.get("steps"), res.stats.get("rhs_evals")
            cases.append((label, rtol, run))
    cases += reference_cases(model, speed, driver)
    times: dict[tuple, list[tuple[float, float]]] = {(label, rtol): [] for label, rtol, _ in cases}
    results = {}
    for _ in range(repeat):  # interleaved: every case once per round
        for label, rtol, solve in cases:
            c0, w0 = time.process_time(), time.perf_counter()
            out = solve()
            times[(label, rtol)].append((time.process_time() - c0, time.perf_counter() - w0))
            results[(label, rtol)] = out
        c0 = time.process_time()
        fwsens.simulate(model, speed_kmh=speed, steer=STEER, method="exact")
        t_exact.append(time.process_time() - c0)
    for label, rtol, _ in cases:
        y, steps, rhs_evals = results[(label, rtol)]
        cpu = statistics.median(c for c, _ in times[(label, rtol)])
        wall = statistics.median(w for _, w in times[(label, rtol)])
        rows.append({"speed_kmh": speed, "method": label, "rtol": rtol, "error": delivered_error(y, ref.coupled),
                     "cpu_ms": 1e3 * cpu, "wall_ms": 1e3 * wall, "steps": steps, "rhs_evals": rhs_evals})
    rows.append({"speed_kmh": speed, "method": "exact", "rtol": float("nan"), "error": 0.0,
                 "cpu_ms": 1e3 * statistics.median(t_exact), "wall_ms": float("nan"), "steps": None,
                 "rhs_evals": None})
    return rows


def matched_ratio(rows: list[dict], a: str, b: str, speed: float) -> list[tuple[float, float]]:
    """(error, cpu_a / cpu_b at that error) for each point of ``a`` inside ``b``'s error range."""
    pa = sorted((r["error"], r["cpu_ms"]) for r in rows if r["method"] == a and r["speed_kmh"] == speed)
    pb = sorted((r["error"], r["cpu_ms"]) for r in rows if r["method"] == b and r["speed_kmh"] == speed)
    eb, cb = np.log([e for e, _ in pb]), np.log([c for _, c in pb])
    out = []
    for e, c in pa:
        le = np.log(e)
        if eb.min() <= le <= eb.max():
            out.append((e, c / float(np.exp(np.interp(le, eb, cb)))))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--speeds", type=float, nargs="+", default=[40.0, 120.0])
    args = ap.parse_args()
    model = fwsens.load_model("bicycle_fws")
    load = os.getloadavg()
    print(f"fwsens {fwsens.__version__}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on "
          f"{os.cpu_count()} CPUs; medians of {args.repeat} interleaved solves; CPU = process time")
    with tempfile.TemporaryDirectory() as tmp:
        driver = None
        if fwsens.solvers.cvodes.available():
            from cvodes_driver import HandDriver
            driver = HandDriver.build("bicycle_fws", Path(tmp))
        rows = [r for v in args.speeds for r in measure(model, v, args.repeat, driver)]
    OUT.mkdir(exist_ok=True)
    import pandas as pd

    table = pd.DataFrame(rows)
    table.to_csv(OUT / "work_precision.csv", index=False)
    for v in args.speeds:
        sel = table[table.speed_kmh == v]
        print(f"\n{v:g} km/h: delivered error (max over components of max |y - y_exact| / max |y_exact|), "
              "CPU and wall ms per solve, steps, RHS evaluations")
        print(f"{'method':24s} {'rtol':>7s} {'error':>9s} {'cpu ms':>8s} {'wall ms':>8s} {'steps':>6s} {'rhs':>6s}")
        for r in sel.itertuples():
            steps = "-" if r.steps is None or r.steps != r.steps else f"{int(r.steps)}"
            rhs = "-" if r.rhs_evals is None or r.rhs_evals != r.rhs_evals else f"{int(r.rhs_evals)}"
            print(f"{r.method:24s} {r.rtol:7.0e} {r.error:9.2e} {r.cpu_ms:8.3f} {r.wall_ms:8.3f} {steps:>6s} {rhs:>6s}")
        for a, b in (("cvodes", "cvodes max_order=5"), ("vode-adams", "vode-adams max_order=5")):
            ratios = matched_ratio(rows, a, b, v)
            if ratios:
                text = ", ".join(f"{r:.2f} at {e:.0e}" for e, r in ratios)
                print(f"CPU time {a} / {b} at matched delivered error: {text} "
                      f"(median {statistics.median(r for _, r in ratios):.2f})")
    try:
        from matplotlib.figure import Figure
    except ImportError:
        return
    fig = Figure(figsize=(10, 4.2), dpi=110, layout="constrained")
    axes = fig.subplots(1, len(args.speeds), squeeze=False)[0]
    for ax, v in zip(axes, args.speeds):
        sel = table[(table.speed_kmh == v) & (table.method != "exact")]
        for label, g in sel.groupby("method", sort=False):
            ax.loglog(g.error, g.cpu_ms, marker="o", ms=3, label=label)
        ex = table[(table.speed_kmh == v) & (table.method == "exact")].cpu_ms.iloc[0]
        ax.axhline(ex, color="0.4", ls="--", lw=0.8, label="exact (error 0)")
        ax.set_xlabel("delivered error (relative to each component's peak)")
        ax.set_ylabel("CPU ms per solve")
        ax.set_title(f"bicycle_fws, step steer, {v:g} km/h")
        ax.grid(True, which="both", lw=0.3)
    axes[-1].legend(fontsize=7)
    fig.savefig(OUT / "work_precision.png")
    print(f"\nwrote {OUT / 'work_precision.csv'} and {OUT / 'work_precision.png'}")


if __name__ == "__main__":
    main()
