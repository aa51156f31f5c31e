"""Nonlinear sweeps at matched delivered accuracy (issue 28.5): fwsens dop853 and cvodes vs JAX + diffrax.

The case (as bench_cvodes_batch.py): bicycle_nonlinear (magic-formula tyres, exact slip kinematics), N random
vehicles (every design variable within +-20% of nominal, 40-140 km/h), the study's 4 deg front-wheel step held
from t = 0, 0-3 s, 301 outputs, states and all 24 sensitivities.

Work-precision: each method runs at several tolerances; its delivered error is measured against cvodes at rtol
1e-12 on the first 32 vehicles (worst over vehicles and coupled components of max_t |y - y_ref| / max_t |y_ref|).
The comparison is at the cheapest tolerance of each method that delivers at most TARGET_ERROR (1.4e-8, the
figure the issue quotes). Timed: median over interleaved rounds of wall time (and CPU time, all threads) of the
whole batch, on 1 and 2 threads. fwsens batches run in this process; JAX (when importable: ``pip install jax
diffrax``, not a dependency of fwsens) runs in a child process pinned to 1 CPU and then in one with 2 CPUs
(``os.sched_setaffinity`` before jax loads: XLA sizes its thread pool from the CPUs it may use), its compile
(first call minus a steady call) reported apart. The machine is shared: the load is printed, and how many
times one process's work two get done at once (2.00 on an idle 2-core machine, the ceiling of any 2-thread
ratio).

Not a test: numbers vary with the load (on a shared machine a single round can be off by 20 %: the figures are
indicative; compare within one run).

    OPENBLAS_NUM_THREADS=1 python bench/bench_batch_methods.py [--vehicles 2000] [--repeat 5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # set before numpy loads: BLAS threads only inflate CPU time

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # this checkout's fwsens, not whichever one is installed
sys.path.insert(0, str(HERE))

from bench_cvodes_batch import (  # noqa: E402
    ERROR_VEHICLES,
    MODEL,
    N_OUT,
    STEER,
    T_END,
    delivered_error,
    jax_solver,
    load_line,
    parallel_capacity,
    timed,
    vehicles,
)

import fwsens  # noqa: E402
from fwsens.solvers import cvodes  # noqa: E402

TARGET_ERROR = 1.4e-8
#: delivered-error targets handed to fwsens (rtol; atol = rtol / 100): its integrators test at local_safety x them
#: (cvodes 0.1, dop853 0.01)
FWSENS_RTOLS = {"dop853": (1e-7, 3e-8, 1e-8, 3e-9, 1e-9), "cvodes": (1e-7, 3e-8, 1e-8, 3e-9, 1e-9)}
JAX_RTOLS = (1e-7, 3e-8, 1e-8, 3e-9, 1e-9, 3e-10)
THROUGHPUT_TARGET = 1.5  # dop853 vs JAX + diffrax, same threads, matched error
THREADS_TARGET = 1.8


def fwsens_paths(model: fwsens.Model, P: np.ndarray, V: np.ndarray, method: str, rtol: float,
                 out: np.ndarray) -> dict[int, Callable[[], np.ndarray]]:
    def run(threads: int) -> Callable[[], np.ndarray]:
        return lambda: fwsens.simulate_batch(model, P, V, STEER, T_END, method=method, n_threads=threads, out=out,
                                             rtol=rtol, atol=rtol * 1e-2, n_out=N_OUT).coupled
    return {1: run(1), 2: run(2)}


def jax_child(n: int, repeat: int, cpus: int) -> None:
    """Child: diffrax at every JAX_RTOLS on ``cpus`` CPUs; prints one JSON line."""
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cpus]))
    import time

    model = fwsens.load_model(MODEL)
    P, V = vehicles(model, n)
    solve = jax_solver(model, np.linspace(0.0, T_END, N_OUT))
    if solve is None:
        print(json.dumps(None))
        return
    import jax

    k = min(ERROR_VEHICLES, n)
    ref = fwsens.simulate_batch(model, P[:k], V[:k], STEER, T_END, method="cvodes" if cvodes.available() else "dop853",
                                rtol=1e-12, atol=1e-14, n_out=N_OUT).coupled
    rows = []
    for rtol in JAX_RTOLS:
        atol = rtol * 1e-2
        t0 = time.perf_counter()
        solve(P, V, rtol, atol)  # compiles
        first = time.perf_counter() - t0
        c, w = timed({"jax": lambda r=rtol, a=atol: solve(P, V, r, a)}, repeat)["jax"]
        err = delivered_error(solve(P[:k], V[:k], rtol, atol), ref)
        rows.append({"rtol": rtol, "error": err, "cpu": c, "wall": w, "compile": max(0.0, first - w)})
    print(json.dumps({"jax": jax.__version__, "platform": jax.devices()[0].platform, "cpus": cpus, "rows": rows}))


def run_jax(n: int, repeat: int, cpus: int) -> dict | None:
    proc = subprocess.run([sys.executable, __file__, "--jax-child", str(cpus), "--vehicles", str(n),
                           "--repeat", str(repeat)], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        print(f"JAX child ({cpus} CPU) failed: {proc.stderr.strip().splitlines()[-1:]}")
        return None
    result: dict | None = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def cheapest(rows: list[dict], key: str) -> dict | None:
    """The fastest row (by ``key``) among those that deliver at most TARGET_ERROR."""
    ok = [r for r in rows if r["error"] <= TARGET_ERROR]
    return min(ok, key=lambda r: r[key]) if ok else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=2000, help="vehicles per batch")
    ap.add_argument("--repeat", type=int, default=5, help="interleaved rounds (each times every path once)")
    ap.add_argument("--no-jax", action="store_true", help="skip JAX + diffrax even when importable")
    ap.add_argument("--jax-child", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.jax_child:
        jax_child(args.vehicles, args.repeat, args.jax_child)
        return
    methods = ["dop853"] + (["cvodes"] if cvodes.available() else [])
    print(f"fwsens {fwsens.__version__} from {Path(fwsens.__file__).parent}; {load_line()} (start)")
    model = fwsens.load_model(MODEL)
    n = args.vehicles
    P, V = vehicles(model, n)
    k = min(ERROR_VEHICLES, n)
    ref = fwsens.simulate_batch(model, P[:k], V[:k], STEER, T_END, method=methods[-1], rtol=1e-12, atol=1e-14,
                                n_out=N_OUT).coupled
    out = np.empty((n, N_OUT, model.n_y))
    print(f"{MODEL}, {n} vehicles, 0-{T_END:g} s, {N_OUT} outputs, {model.n_y} coupled components; error vs "
          f"{methods[-1]} at rtol 1e-12 over {k} vehicles; target error {TARGET_ERROR:g}")
    results: dict[str, list[dict]] = {}
    for method in methods:
        rows = []
        for rtol in FWSENS_RTOLS[method]:
            paths = fwsens_paths(model, P, V, method, rtol, out)
            err = delivered_error(paths[1]()[:k], ref)
            res = timed({str(th): fn for th, fn in paths.items()}, args.repeat)
            rows.append({"rtol": rtol, "error": err, "cpu1": res["1"][0], "wall1": res["1"][1], "cpu2": res["2"][0],
                         "wall2": res["2"][1]})
        results[method] = rows
    jax_runs = {} if args.no_jax else {c: run_jax(n, args.repeat, c) for c in (1, 2)}
    print(f"\n{'method':>8s} {'rtol':>7s} {'error':>9s} {'1 thread /s':>12s} {'/CPU-s':>8s} {'2 threads /s':>13s} "
          f"{'/CPU-s':>8s} {'2 vs 1':>7s}")
    for method, rows in results.items():
        for r in rows:
            print(f"{method:>8s} {r['rtol']:7.0e} {r['error']:9.2e} {n / r['wall1']:12,.0f} {n / r['cpu1']:8,.0f} "
                  f"{n / r['wall2']:13,.0f} {n / r['cpu2']:8,.0f} {r['wall1'] / r['wall2']:7.2f}")
    jr = {c: run for c, run in jax_runs.items() if run is not None}
    if jr:
        one, two = jr.get(1), jr.get(2)
        print(f"\nJAX {next(iter(jr.values()))['jax']} + diffrax (Tsit5, PID controller, jit(vmap)), child processes "
              "pinned to 1 and 2 CPUs; compile apart")
        print(f"{'rtol':>7s} {'error':>9s} {'1 CPU /s':>9s} {'/CPU-s':>8s} {'2 CPUs /s':>10s} {'/CPU-s':>8s} "
              f"{'compile s':>9s}")
        for i, r in enumerate((one or two)["rows"]):
            r2 = two["rows"][i] if two else None
            r1 = one["rows"][i] if one else None
            w1 = f"{n / r1['wall']:9,.0f} {n / r1['cpu']:8,.0f}" if r1 else f"{'-':>9s} {'-':>8s}"
            w2 = f"{n / r2['wall']:10,.0f} {n / r2['cpu']:8,.0f}" if r2 else f"{'-':>10s} {'-':>8s}"
            print(f"{r['rtol']:7.0e} {r['error']:9.2e} {w1} {w2} {r['compile']:9.1f}")
    print(f"\nat matched delivered error (the cheapest tolerance of each that delivers <= {TARGET_ERROR:g}):")
    best = {m: (cheapest(rows, "wall1"), cheapest(rows, "wall2")) for m, rows in results.items()}
    for m, (b1, b2) in best.items():
        if b1 and b2:
            print(f"  {m:8s} 1 thread: rtol {b1['rtol']:g} (error {b1['error']:.2e}) {n / b1['wall1']:,.0f}/s; "
                  f"2 threads: rtol {b2['rtol']:g} {n / b2['wall2']:,.0f}/s; 2 vs 1: {b1['wall1'] / b2['wall2']:.2f}x "
                  f"(target >= {THREADS_TARGET:g}x on an idle machine)")
    for c, run in jr.items():
        b = cheapest(run["rows"], "wall")
        d = best["dop853"][c - 1]
        if b and d:
            w_d = d["wall1"] if c == 1 else d["wall2"]
            c_d = d["cpu1"] if c == 1 else d["cpu2"]
            print(f"  diffrax  {c} CPU: rtol {b['rtol']:g} (error {b['error']:.2e}) {n / b['wall']:,.0f}/s; "
                  f"dop853 / diffrax = {b['wall'] / w_d:.2f}x wall, {b['cpu'] / c_d:.2f}x CPU "
                  f"(target >= {THROUGHPUT_TARGET:g}x)")
        elif not b:
            print(f"  diffrax  {c} CPU: no tolerance tried delivers {TARGET_ERROR:g}")
    print(f"{load_line()} (end); two processes get {parallel_capacity():.2f}x one's work done now")


if __name__ == "__main__":
    main()
