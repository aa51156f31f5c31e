"""CVODES without wrapper cost (issue 13.3): one fwsens ``cvodes`` solve against a minimal hand-written C driver.

The case is the study's: bicycle_fws, 80 km/h, 4 deg front-wheel step from rest, 0-3 s, 301 outputs,
rtol 1e-8, atol 1e-10 (CVODES's local test at local_safety x those, as fwsens runs it). The hand driver
(bench/cvodes_driver.c) is compiled here, with the kernels' flags, against the same generated kernel source
and the same SUNDIALS, and runs at the local tolerances fwsens reports, so both deliver the same error:
both are printed, measured against the exact matrix-exponential solution as max |y - y_exact| over
max |y_exact| of each coupled component, worst component.

Timed, interleaved in this one process (a drift in the machine's speed hits all alike), median CPU time
(time.process_time) and wall time per solve:

* ``hand C driver``: one ctypes call, arguments converted beforehand;
* ``fwsens cvodes backend``: ``fwsens.solvers.cvodes.solve(problem)`` on a validated problem (the wrapper:
  its checks, the CVODES setup, the integration, the result) - the target is within 1.1x of the driver;
* ``fwsens cvodes, reused solver``: ``cvodes.solver(problem).solve(b, c, y0)`` on one solver created once
  (CVodeReInit per vehicle), the path batches of vehicles take;
* ``fwsens.simulate(method="cvodes")``: the public call, with the front end's validation of every argument.

Not a test: numbers vary with the load, which is printed before and after.

    python bench/bench_cvodes_wrapper.py [--repeat 400]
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
# this checkout's fwsens (and the driver helper next to this file), not whichever one is installed
sys.path[:0] = [str(HERE.parent), str(HERE)]
from cvodes_driver import HandDriver  # noqa: E402

import fwsens  # noqa: E402
from fwsens.model.inputs import StepSteer  # noqa: E402
from fwsens.simulation.core import _validate  # noqa: E402
from fwsens.solvers import cvodes  # noqa: E402

MODEL = "bicycle_fws"
SPEED_KMH = 80.0
STEER = StepSteer(steering_wheel_deg=60, ratio=15)
T_END, N_OUT = 3.0, 301
RTOL, ATOL = 1e-8, 1e-10
TARGET = 1.1


def delivered_error(y: np.ndarray, ref: np.ndarray) -> float:
    scale = np.abs(ref).max(axis=0)
    return float((np.abs(y - ref).max(axis=0) / np.where(scale > 0, scale, 1.0)).max())


def load_line() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} CPUs"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=400, help="interleaved rounds (each times every path once)")
    args = ap.parse_args()
    if not cvodes.available():
        print(f"bench_cvodes_wrapper: skipped, {cvodes.unavailable_reason()}")
        return
    print(f"fwsens {fwsens.__version__} from {Path(fwsens.__file__).parent}, SUNDIALS {cvodes.version()}; "
          f"{load_line()} (start)")

    model = fwsens.load_model(MODEL)
    common = dict(speed_kmh=SPEED_KMH, steer=STEER, t=T_END, n_out=N_OUT)
    exact = fwsens.simulate(model, method="exact", **common).coupled
    res = fwsens.simulate(model, method="cvodes", rtol=RTOL, atol=ATOL, **common)
    problem = _validate(model, None, SPEED_KMH, STEER, T_END, n_out=N_OUT, z0=None, rtol=RTOL, atol=ATOL,
                        method="cvodes", options={}, variant="", batch=False).problem
    with tempfile.TemporaryDirectory() as tmp:
        c0 = time.perf_counter()
        driver = HandDriver.build(MODEL, Path(tmp))
        build_s = time.perf_counter() - c0
    driver_call, y_driver, steps, rhs = driver.prepare(
        problem.b, problem.c, problem.input_times, problem.input_values, problem.t, problem.y0,
        rtol=res.stats["local_rtol"], atol=res.stats["local_atol"], max_order=12)
    if driver_call() != 0:
        raise SystemExit("hand driver: CVODES failed")
    print(f"hand driver compiled in {build_s:.1f} s; CVODES local tolerances rtol {res.stats['local_rtol']:g}, "
          f"atol {res.stats['local_atol']:g}, Adams, fixed point, max order 12 for both")

    reused = cvodes.solver(problem)
    paths: dict[str, Callable[[], object]] = {
        "hand C driver": driver_call,
        "fwsens cvodes backend": lambda: cvodes.solve(problem),
        "fwsens cvodes, reused solver": lambda: reused.solve(problem.b, problem.c, problem.y0),
        'fwsens.simulate(method="cvodes")': lambda: fwsens.simulate(model, method="cvodes", rtol=RTOL, atol=ATOL,
                                                                    **common),
    }
    cpu: dict[str, list[float]] = {k: [] for k in paths}
    wall: dict[str, list[float]] = {k: [] for k in paths}
    for _ in range(args.repeat):
        for name, fn in paths.items():
            c0, w0 = time.process_time(), time.perf_counter()
            fn()
            cpu[name].append(time.process_time() - c0)
            wall[name].append(time.perf_counter() - w0)

    e_fwsens, e_driver = delivered_error(res.coupled, exact), delivered_error(y_driver, exact)
    diff = float(np.abs(res.coupled - y_driver).max())
    same = "bit-identical" if np.array_equal(res.coupled, y_driver) else f"max |difference| {diff:.2e}"
    print(f"\n{MODEL}, {SPEED_KMH:g} km/h, step steer, 0-{T_END:g} s, {N_OUT} outputs, rtol {RTOL:g}, atol {ATOL:g}")
    print(f"delivered error vs exact: fwsens cvodes {e_fwsens:.3e}, hand C driver {e_driver:.3e} ({same}); "
          f"steps {res.stats['steps']} / {steps.value}, RHS evaluations {res.stats['rhs_evals']} / {rhs.value}")
    base_cpu = statistics.median(cpu["hand C driver"])
    base_wall = statistics.median(wall["hand C driver"])
    print(f"\nmedians of {args.repeat} interleaved solves (us per solve)")
    print(f"{'path':34s} {'CPU us':>9s} {'wall us':>9s} {'CPU ratio':>10s} {'wall ratio':>10s}")
    for name in paths:
        c, w = statistics.median(cpu[name]), statistics.median(wall[name])
        print(f"{name:34s} {1e6 * c:9.1f} {1e6 * w:9.1f} {c / base_cpu:10.3f} {w / base_wall:10.3f}")
    ratio = statistics.median(cpu["fwsens cvodes backend"]) / base_cpu
    verdict = "met" if ratio <= TARGET else "NOT met"
    print(f"\nfwsens cvodes backend / hand C driver, CPU time at matched delivered error: {ratio:.3f} "
          f"(target <= {TARGET:g}: {verdict})")
    print(f"{load_line()} (end)")


if __name__ == "__main__":
    main()
