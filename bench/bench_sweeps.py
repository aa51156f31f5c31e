"""Sweep throughput: in process (OpenMP, 2 threads) vs a local Dask cluster of 2 single-thread workers.

Random vehicles (+-20% around the study car) at random speeds, the study's step,
301 outputs each, reduced on the workers to the final yaw rate. Prints
configurations per second (median of --repeat runs) and memory peaks (resident
set of this process; of each worker for Dask). Not a test.

    python bench/bench_sweeps.py [--sizes 100000 1000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np

import fwsens
from fwsens.analysis.distributed import final_yaw_rate, sweep
from fwsens.model.inputs import StepSteer


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from dask.distributed import Client, LocalCluster

    model = fwsens.load_model("bicycle_fws")
    b = np.array([model.nominal[n] for n in model.parameter_names])
    steer = StepSteer()
    rng = np.random.default_rng(0)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        for n in args.sizes:
            P = b * rng.uniform(0.8, 1.2, (n, 6))
            speeds = rng.uniform(20, 120, n)
            times = {}
            for name, kw in (("in-process", {"client": "inprocess"}), ("dask 2 workers", {"client": client})):
                runs = []
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    if name == "in-process":
                        out = np.concatenate(fwsens.simulate_batch(model, P, speeds, steer, 3.0, reduce=final_yaw_rate,
                                                                   chunk_size=128, n_threads=2))
                    else:
                        out = sweep(model, P, speeds, steer, 3.0, reduce=final_yaw_rate, chunk_size=8192, **kw)
                    runs.append(time.perf_counter() - t0)
                times[name] = statistics.median(runs)
                assert out.shape == (n,)
            worker_mb = max(client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024).values())
            for name, t in times.items():
                print(f"{n:>9,} configurations, {name:<15}: {n / t:>10,.0f} /s  (median {t:.2f} s)")
            print(f"{'':>9}  memory peak: this process {peak_mb():.0f} MB, largest worker {worker_mb:.0f} MB; "
                  f"dask / in-process time ratio {times['dask 2 workers'] / times['in-process']:.2f}")


if __name__ == "__main__":
    main()
