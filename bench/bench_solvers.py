"""Solver benchmark: every backend against a hand-written numpy baseline, in one process.

Baseline: what a user writes by hand - a numpy RHS of the 14-state coupled
system passed to scipy's solve_ivp(LSODA, rtol=1e-8, atol=1e-10); study
vehicle, 80 km/h, 4 deg step, 0-3 s, 301 outputs. Prints the median wall time
of each backend, its speed-up over the baseline, and its error against
`exact` (max |error| / max |exact| per component, worst component, and
scipy's tolerance-normalised error). Then the batch throughput of
simulate_batch(method="exact"). Not a test: numbers vary with the machine's load.

    python bench/bench_solvers.py [--repeat 30] [--batch 200000]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

import fwsens
from fwsens.model.inputs import StepSteer

SPEED = 80.0
STEER = StepSteer(steering_wheel_deg=60, ratio=15)
T = np.linspace(0, 3, 301)
RTOL, ATOL = 1e-8, 1e-10


def baseline_rhs(b: np.ndarray, V: float, delta: float):
    m, I, Kf, Kr, lf, lr = b

    def rhs(t, y):
        beta, r = y[0], y[1]
        S = y[2:].reshape(2, 6)
        A = np.array([
            [-2 * (Kf + Kr) / (m * V), -1 - 2 * (lf * Kf - lr * Kr) / (m * V**2)],
            [-2 * (lf * Kf - lr * Kr) / I, -2 * (lf**2 * Kf + lr**2 * Kr) / (I * V)],
        ])
        f = A @ y[:2] + np.array([2 * Kf / (m * V), 2 * lf * Kf / I]) * delta
        fb = np.array([
            [-(f[0] + r) / m, 0.0,
             -2 / (m * V) * beta - 2 * lf / (m * V**2) * r + 2 / (m * V) * delta,
             -2 / (m * V) * beta + 2 * lr / (m * V**2) * r,
             -2 * Kf / (m * V**2) * r, 2 * Kr / (m * V**2) * r],
            [0.0, -f[1] / I,
             -2 * lf / I * beta - 2 * lf**2 / (I * V) * r + 2 * lf / I * delta,
             2 * lr / I * beta - 2 * lr**2 / (I * V) * r,
             -2 * Kf / I * beta - 4 * lf * Kf / (I * V) * r + 2 * Kf / I * delta,
             2 * Kr / I * beta - 4 * lr * Kr / (I * V) * r],
        ])
        return np.concatenate([f, (A @ S + fb).ravel()])

    return rhs


def timed(fn, repeat: int) -> tuple[float, object]:
    out = fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def errors(y: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    rel = (np.abs(y - ref) / np.abs(ref).max(axis=0)).max()
    e = (np.abs(y - ref) / (ATOL + RTOL * np.abs(ref))).max()
    return float(rel), float(e)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--batch", type=int, default=200_000)
    args = ap.parse_args()
    model = fwsens.load_model("bicycle_fws")
    b = np.array([model.nominal[n] for n in model.parameter_names])
    V = SPEED / 3.6
    rhs = baseline_rhs(b, V, STEER.front_wheel_rad)
    exact = fwsens.simulate(model, speed_kmh=SPEED, steer=STEER, t=T, method="exact")

    def baseline():
        return solve_ivp(rhs, (0, 3), np.zeros(14), method="LSODA", t_eval=T, rtol=RTOL, atol=ATOL).y.T

    t_base, y_base = timed(baseline, args.repeat)
    rel, e = errors(y_base, exact.coupled)
    print(f"{'backend':<28}{'median':>11}{'speed-up':>10}{'max rel err':>13}{'max e':>9}  stats")
    print(f"{'baseline numpy+LSODA':<28}{t_base * 1e3:>9.3f}ms{1.0:>9.1f}x{rel:>13.2e}{e:>9.2f}")
    cases = [("cvodes", {}), ("cvodes", {"nonlinear": "newton"}), ("cvodes-sens", {}),
             ("cvodes-sens", {"nonlinear": "newton"}), ("lsoda", {}), ("vode-adams", {}), ("exact", {}),
             ("fd", {})]
    for method, opts in cases:
        def run(method=method, opts=opts):
            return fwsens.simulate(model, speed_kmh=SPEED, steer=STEER, t=T, method=method,
                                   rtol=RTOL, atol=ATOL, **opts)
        t, res = timed(run, args.repeat)
        rel, e = errors(res.coupled, exact.coupled) if method != "exact" else (0.0, 0.0)
        name = method + "".join(f" {v}" for v in opts.values())
        keep = {k: res.stats[k] for k in ("steps", "rhs_evals", "max_order_used") if k in res.stats}
        print(f"{name:<28}{t * 1e3:>9.3f}ms{t_base / t:>9.1f}x{rel:>13.2e}{e:>9.2f}  {keep}")

    rng = np.random.default_rng(0)
    P = b * rng.uniform(0.8, 1.2, (args.batch, 6))
    speeds = rng.uniform(20, 120, args.batch)
    for threads in (1, 2):
        def batch(threads=threads):
            # reduce keeps memory bounded: one chunk of 128 x 301 x 14 doubles at a time
            return fwsens.simulate_batch(model, P, speeds, STEER, T, reduce=lambda c: None, n_threads=threads)
        t, _ = timed(batch, 3)
        print(f"simulate_batch exact, {threads} thread(s): {args.batch / t:,.0f} solves/s "
              f"(301 x 14 outputs each, median of 3 runs of {args.batch:,})")
    t, _ = timed(lambda: fwsens.simulate_batch(model, P[:20000], speeds[:20000], STEER, T), 3)
    print(f"simulate_batch exact, all outputs kept (20,000 x 301 x 14 array): {20000 / t:,.0f} solves/s")


if __name__ == "__main__":
    main()
