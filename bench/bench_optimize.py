"""Design optimisation: DDM gradients vs gradient-free optimisers vs finite-difference gradients.

The 4WS problem of examples/optimize-4ws.toml without its constraints (the gradient-free methods take
bounds only): side-slip rms over 3 s step steers at 40/80/120 km/h, exact backend; with 2 free
variables (k_r0, k_r1) and with 4 (k_r0, k_r1, Kf, Kr). Each method runs to its own stop; the table
gives the model solves (fwsens.simulate calls) until it first reached the best objective of all
methods within 1e-6 relative, the total solves, CPU and wall time of the whole run, and the ratios to
DDM-gradient SLSQP. Not a test.

    python bench/bench_optimize.py [--repeat 3]
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # 2x2 matrices: BLAS threads only spin (set before numpy loads)

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import fwsens  # noqa: E402
from fwsens.inference.optimize import Run, StateRMS, optimize  # noqa: E402
from fwsens.model.inputs import StepSteer  # noqa: E402

CASES = {
    "2 variables": {"free": ["k_r0", "k_r1"], "bounds": {"k_r0": (-0.5, 0.5), "k_r1": (-0.05, 0.05)},
                    "start": {"k_r0": 0.0, "k_r1": 0.0}},
    "4 variables": {"free": ["k_r0", "k_r1", "Kf", "Kr"],
                    "bounds": {"k_r0": (-0.5, 0.5), "k_r1": (-0.05, 0.05), "Kf": (30000, 50000), "Kr": (25000, 35000)},
                    "start": {"k_r0": 0.0, "k_r1": 0.0, "Kf": 40000, "Kr": 30000}},
}
METHODS = {
    "SLSQP, DDM gradient": {"method": "SLSQP", "gradient": "ddm"},
    "SLSQP, central differences": {"method": "SLSQP", "gradient": "fd"},
    "Nelder-Mead": {"method": "Nelder-Mead", "tol": 1e-10, "max_iter": 20000},
    "Powell": {"method": "Powell", "tol": 1e-10, "max_iter": 20000},
}
TARGET_RTOL = 1e-6


def run_once(model, case, options):
    runs = [Run(v, StepSteer(12, 16), t_end=3.0, n_out=301) for v in (40, 80, 120)]
    c0, w0 = time.process_time(), time.perf_counter()
    res = optimize(model, objective=StateRMS(), runs=runs, **case, **options)
    return res, time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per method; median times (default: 3)")
    args = ap.parse_args()
    model = fwsens.load_model("bicycle_4ws_speed")
    header = (f"{'problem':<13}{'method':<28}{'J':>12}{'solves to J*':>14}{'total':>8}{'CPU s':>8}{'wall s':>8}"
              f"{'solves/DDM':>12}{'CPU/DDM':>9}")
    print(header)
    print("-" * len(header))
    for cname, case in CASES.items():
        rows = {}
        for mname, options in METHODS.items():
            runs = [run_once(model, case, options) for _ in range(args.repeat)]
            rows[mname] = (runs[0][0], statistics.median(r[1] for r in runs), statistics.median(r[2] for r in runs))
        best = min(r[0].objective for r in rows.values())
        target = best * (1 + TARGET_RTOL)
        base = None
        for mname, (res, cpu, wall) in rows.items():
            reached = res.history[res.history.objective <= target]
            to_target = int(reached.solves.iloc[0]) if len(reached) else None
            if base is None:
                base = (to_target, cpu)
            ratio = f"{to_target / base[0]:.1f}x" if to_target and base[0] else "not reached"
            shown = str(to_target) if to_target is not None else "-"
            print(f"{cname:<13}{mname:<28}{res.objective:>12.8f}{shown:>14}{res.solves:>8}{cpu:>8.2f}{wall:>8.2f}"
                  f"{ratio:>12}{cpu / base[1]:>8.1f}x")
        print()
    print(f"J*: the best objective of the four methods; 'solves to J*': fwsens.simulate calls until within "
          f"{TARGET_RTOL:g} of it (each iteration's evaluation solves 3 runs). CPU and wall: whole run, median of "
          f"{args.repeat}; {os.cpu_count()} CPUs.")


if __name__ == "__main__":
    main()
