"""DDM vs adjoint cost as the number of design variables grows (6: the study car; 20, 100: synthetic).

Objective: integral of (r-weighted) squared states plus a final-state term, step
input, 0-3 s on 300 steps; both methods on the same exact propagators and
quadrature (fwsens.adjoint). Prints median wall time of each, their ratio, and
the largest relative difference of the gradients. Not a test.

    python bench/bench_adjoint.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import fwsens
from fwsens.analysis import adjoint as ad
from fwsens.model.inputs import StepSteer


def timed(fn, repeat: int):
    out, runs = fn(), []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    steer = StepSteer()
    obj = ad.Objective(np.diag([0.0, 1.0]), np.array([1.0, 0.0]))
    systems = [("study car (6)", ad.from_model(fwsens.load_model("bicycle_fws"), None, 80))]
    systems += [(f"synthetic ({n})", ad.synthetic(n)) for n in (20, 100, 300, 1000)]
    print(f"{'design variables':<18}{'DDM':>10}{'adjoint':>10}{'DDM/adjoint':>13}{'max rel diff':>14}")
    for name, sys in systems:
        t_ddm, g_ddm = timed(lambda sys=sys: ad.ddm_gradient(sys, obj, steer, 3.0, 300), args.repeat)
        t_adj, res = timed(lambda sys=sys: ad.adjoint_gradient(sys, obj, steer, 3.0, 300), args.repeat)
        diff = np.abs(res.gradient - g_ddm).max() / np.abs(g_ddm).max()
        print(f"{name:<18}{t_ddm * 1e3:>8.1f}ms{t_adj * 1e3:>8.1f}ms{t_ddm / t_adj:>12.2f}x{diff:>14.1e}")


if __name__ == "__main__":
    main()
