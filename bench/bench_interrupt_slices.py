"""What interruptible batches cost (issue 27, item 2): ``simulate_batch`` handed to the compiled loop in slices of
about ``SLICE_SECONDS`` (so that Ctrl-C is acted on between slices) against one call for the whole batch (the
baseline, ``SLICE_SECONDS`` made huge), in this one process, interleaved, best of the rounds, CPU time of all
threads and wall time. Two threads, the nonlinear model with cvodes and the linear one with exact.

Not a test: numbers vary with the load.

    OPENBLAS_NUM_THREADS=1 python bench/bench_interrupt_slices.py [--repeat 3]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # set before numpy loads: BLAS threads only inflate CPU time

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import fwsens  # noqa: E402
from fwsens.maneuvers import StepSteer  # noqa: E402
from fwsens.simulation import core  # noqa: E402

CASES = (("bicycle_nonlinear", "cvodes", 6000, 31), ("bicycle_fws", "exact", 400_000, 3))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"load before: {os.getloadavg()[0]:.2f}")
    for name, method, n, n_out in CASES:
        model = fwsens.load_model(name)
        P = np.tile(model.params_vector(), (n, 1))
        P[:, 0] *= np.linspace(0.9, 1.1, n)
        best: dict[str, tuple[float, float]] = {}
        for _ in range(args.repeat):
            for label, seconds in (("one call", 1e9), ("sliced", core.SLICE_SECONDS)):
                saved, core.SLICE_SECONDS = core.SLICE_SECONDS, seconds
                t, c = time.perf_counter(), time.process_time()
                fwsens.simulate_batch(model, P, 80, StepSteer(), 3.0, method=method, n_out=n_out, n_threads=2)
                took = (time.perf_counter() - t, time.process_time() - c)
                core.SLICE_SECONDS = saved
                best[label] = min(best.get(label, took), took)
        (w0, c0), (w1, c1) = best["one call"], best["sliced"]
        print(f"{name} {method}, {n} vehicles: one call {w0:.2f} s wall / {c0:.2f} s CPU; sliced {w1:.2f} s / "
              f"{c1:.2f} s; sliced / one call: wall {w1 / w0:.3f}, CPU {c1 / c0:.3f}")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
