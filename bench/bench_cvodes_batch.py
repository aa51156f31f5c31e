"""Nonlinear sweeps in C (issue 13.4): ``simulate_batch(method="cvodes")`` on 1 and 2 threads vs a Python loop.

The case: the nonlinear model (bicycle_nonlinear: magic-formula tyres, exact slip kinematics), N vehicles
with every design variable within +-20% of nominal and speeds 40-140 km/h, the study's 4 deg front-wheel
step from rest, 0-3 s, 301 outputs, rtol 1e-8, atol 1e-10; states and all 12 sensitivities.

Timed, interleaved in this one process (a drift in the machine's speed hits all alike), medians over the
rounds of CPU time (time.process_time, all threads) and wall time for the whole batch:

* ``python loop``: ``fwsens.simulate(method="cvodes")`` per vehicle, what simulate_batch did before;
* ``batch, 1 thread`` / ``batch, 2 threads``: ``simulate_batch(method="cvodes", n_threads=..., out=...)``
  into one reused array: the vehicles in C, one CVODES memory per thread.

The 2-vs-1-thread ratio (wall) has the target >= 1.8x on an idle machine; the machine is shared, so its
load is printed before and after, and CPU time says whether a slow wall time was the machine's doing.

With ``jax`` and ``diffrax`` importable (optional, not a dependency of fwsens), the same model written in
jax.numpy, its sensitivities by the same direct differentiation (dS/dt = f_z S + f_b, via jax.jacfwd), is
solved by diffrax (Tsit5, PID step control) under ``jit(vmap(...))`` over the same vehicles, at several
tolerances; the delivered error of every path is measured against cvodes at rtol 1e-12 (max over vehicles
and components of |y - y_ref| / max |y_ref| per component), and the comparison is at the cheapest diffrax
tolerance that delivers no more error than fwsens cvodes.

Not a test: numbers vary with the load.

    OPENBLAS_NUM_THREADS=1 python bench/bench_cvodes_batch.py [--vehicles 256] [--repeat 7]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # set before numpy loads: BLAS threads only inflate CPU time

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # this checkout's fwsens, not whichever one is installed

import fwsens  # noqa: E402
from fwsens.model.inputs import StepSteer  # noqa: E402
from fwsens.simulation.core import threads_used  # noqa: E402
from fwsens.solvers import cvodes  # noqa: E402

MODEL = "bicycle_nonlinear"
STEER = StepSteer(steering_wheel_deg=60, ratio=15)  # held from t = 0: a constant front wheel angle
T_END, N_OUT = 3.0, 301
RTOL, ATOL = 1e-8, 1e-10
TARGET = 1.8
JAX_RTOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
ERROR_VEHICLES = 32  # vehicles whose delivered error is measured (a reference solve each)


def load_line() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} CPUs"


def vehicles(model: fwsens.Model, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    nominal = model.params_vector(None)
    return nominal * rng.uniform(0.8, 1.2, size=(n, nominal.size)), rng.uniform(40, 140, size=n)


def delivered_error(y: np.ndarray, ref: np.ndarray) -> float:
    """Worst over vehicles and coupled components of max_t |y - ref| / max_t |ref| ((n, n_t, n_y) arrays)."""
    scale = np.abs(ref).max(axis=1)
    err = np.abs(y - ref).max(axis=1) / np.where(scale > 0, scale, 1.0)
    return float(err.max())


def _spin(n: int) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i
    return time.perf_counter() - t0


def parallel_capacity(n: int = 3_000_000) -> float:
    """How many times one process's pure-Python work two processes get done at once right now (2.0 on an idle
    2-core machine; near 1 when others keep a core busy): what a 2-thread speed-up can be at most."""
    import multiprocessing as mp

    one = _spin(n)
    with mp.get_context("fork").Pool(2) as pool:
        pool.map(_spin, [n // 10, n // 10])  # workers started
        t0 = time.perf_counter()
        pool.map(_spin, [n, n])
        both = time.perf_counter() - t0
    return 2 * one / both


def timed(paths: dict[str, Callable[[], Any]], repeat: int) -> dict[str, tuple[float, float]]:
    """Median (CPU, wall) seconds of each path, the paths interleaved in every round."""
    cpu: dict[str, list[float]] = {k: [] for k in paths}
    wall: dict[str, list[float]] = {k: [] for k in paths}
    for fn in paths.values():
        fn()  # warm: first touch, lazy imports, compilation
    for _ in range(repeat):
        for name, fn in paths.items():
            c0, w0 = time.process_time(), time.perf_counter()
            fn()
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
    return {k: (statistics.median(cpu[k]), statistics.median(wall[k])) for k in paths}


def jax_solver(model: fwsens.Model, t: np.ndarray) -> Callable[[np.ndarray, np.ndarray, float, float], Any] | None:
    """``solve(P, V, rtol, atol) -> y (N, n_t, n_y)`` with diffrax under jit(vmap), or None without jax/diffrax."""
    try:
        import diffrax
        import jax
        import jax.numpy as jnp
    except ImportError:
        return None
    jax.config.update("jax_enable_x64", True)
    n_z, n_b = model.n_z, model.n_b
    assert model.parameter_names == ("m", "I", "Kf", "Kr", "lf", "lr", "mu_f", "mu_r", "C_f", "C_r", "E_f", "E_r")
    delta = float(STEER(0.5)[0])

    def magic(alpha: Any, K: Any, D: Any, C: Any, E: Any) -> Any:
        x = K / (C * D) * alpha
        return -D * jnp.sin(C * jnp.arctan(x - E * (x - jnp.arctan(x))))

    def f(z: Any, b: Any, V: Any) -> Any:
        # codegen/models/bicycle_nonlinear.py, term by term
        beta, r = z[0], z[1]
        m, I, Kf, Kr, lf, lr, mu_f, mu_r, C_f, C_r, E_f, E_r = (b[k] for k in range(n_b))
        L, g = lf + lr, 9.81
        alpha_f = jnp.arctan(jnp.tan(beta) + lf * r / V) - delta
        alpha_r = jnp.arctan(jnp.tan(beta) - lr * r / V)
        F_f = 2 * magic(alpha_f, Kf, mu_f * m * g * lr / (2 * L), C_f, E_f)
        F_r = 2 * magic(alpha_r, Kr, mu_r * m * g * lf / (2 * L), C_r, E_r)
        beta_dot = jnp.cos(beta) ** 2 * ((F_f * jnp.cos(delta) + F_r) / (m * V) - r)
        r_dot = (lf * F_f * jnp.cos(delta) - lr * F_r) / I
        return jnp.stack([beta_dot, r_dot])

    f_z, f_b = jax.jacfwd(f, 0), jax.jacfwd(f, 1)

    def coupled(_t: Any, y: Any, args: Any) -> Any:
        b, V = args
        z, S = y[:n_z], y[n_z:].reshape(n_z, n_b)
        return jnp.concatenate([f(z, b, V), (f_z(z, b, V) @ S + f_b(z, b, V)).reshape(-1)])

    ts = jnp.asarray(t)
    cache: dict[tuple[float, float], Any] = {}

    def make(rtol: float, atol: float) -> Any:
        def one(b: Any, V: Any) -> Any:
            sol = diffrax.diffeqsolve(diffrax.ODETerm(coupled), diffrax.Tsit5(), t0=ts[0], t1=ts[-1], dt0=None,
                                      y0=jnp.zeros(model.n_y), args=(b, V), saveat=diffrax.SaveAt(ts=ts),
                                      stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
                                      max_steps=100_000)
            return sol.ys
        return jax.jit(jax.vmap(one))

    def solve(P: np.ndarray, V: np.ndarray, rtol: float, atol: float) -> Any:
        key = (rtol, atol)
        if key not in cache:
            cache[key] = make(rtol, atol)
        return np.asarray(cache[key](jnp.asarray(P), jnp.asarray(V / 3.6)).block_until_ready())  # c = V [m/s]

    return solve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=256, help="vehicles per batch")
    ap.add_argument("--repeat", type=int, default=7, help="interleaved rounds (each times every path once)")
    ap.add_argument("--no-jax", action="store_true", help="skip the JAX+diffrax comparison even when importable")
    args = ap.parse_args()
    if not cvodes.available():
        print(f"bench_cvodes_batch: skipped, {cvodes.unavailable_reason()}")
        return
    print(f"fwsens {fwsens.__version__} from {Path(fwsens.__file__).parent}, SUNDIALS {cvodes.version()}, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}, "
          f"usable CPUs {threads_used(1024)}; {load_line()} (start)")
    model = fwsens.load_model(MODEL)
    n = args.vehicles
    P, V = vehicles(model, n)
    common = dict(rtol=RTOL, atol=ATOL, n_out=N_OUT)
    out = np.empty((n, N_OUT, model.n_y))

    def loop() -> np.ndarray:
        return np.array([fwsens.simulate(model, P[i], speed_kmh=V[i], steer=STEER, t=T_END, method="cvodes",
                                         **common).coupled for i in range(n)])

    def batch(threads: int) -> Callable[[], np.ndarray]:
        return lambda: fwsens.simulate_batch(model, P, V, STEER, T_END, method="cvodes", n_threads=threads,
                                             out=out, **common).coupled

    looped = loop()
    same = np.array_equal(batch(2)(), looped) and np.array_equal(batch(1)(), looped)
    print(f"{MODEL}, {n} vehicles, step {STEER.steering_wheel_deg / STEER.ratio:g} deg, 0-{T_END:g} s, "
          f"{N_OUT} outputs, rtol {RTOL:g}, atol {ATOL:g}; batch (1 and 2 threads) == Python loop to the last bit: "
          f"{'yes' if same else 'NO'}")
    paths = {"python loop (simulate per row)": loop, "batch, 1 thread": batch(1), "batch, 2 threads": batch(2)}
    res = timed(paths, args.repeat)
    print(f"\n{'path':34s} {'solves/s (wall)':>16s} {'solves/CPU-s':>13s} {'wall ms':>9s} {'CPU ms':>9s}")
    for name, (c, w) in res.items():
        print(f"{name:34s} {n / w:16,.0f} {n / c:13,.0f} {1e3 * w:9.1f} {1e3 * c:9.1f}")
    one, two, py = res["batch, 1 thread"][1], res["batch, 2 threads"][1], res["python loop (simulate per row)"][1]
    print(f"\n2 threads vs 1 (wall): {one / two:.2f}x (target >= {TARGET:g}x on an idle machine); "
          f"1 thread vs the Python loop: {py / one:.2f}x; 2 threads vs the Python loop: {py / two:.2f}x")
    print(f"{load_line()} (end of the cvodes timings); two processes get {parallel_capacity():.2f}x one's work "
          "done now (2.00 on an idle 2-core machine: the ceiling of the 2-thread ratio)")

    solve_jax = None if args.no_jax else jax_solver(model, np.linspace(0.0, T_END, N_OUT))
    if solve_jax is None:
        print("\nJAX+diffrax: skipped (jax and diffrax are not importable here, or --no-jax)")
        return
    import jax

    k = min(ERROR_VEHICLES, n)
    ref = fwsens.simulate_batch(model, P[:k], V[:k], STEER, T_END, method="cvodes", rtol=1e-12, atol=1e-14,
                                n_out=N_OUT).coupled
    err_cv = delivered_error(batch(2)()[:k], ref)
    c_cv, w_cv = res["batch, 2 threads"]
    print(f"\nJAX {jax.__version__} + diffrax (Tsit5, PID), jit(vmap) over the {n} vehicles, on "
          f"{jax.devices()[0].platform}; delivered error vs cvodes at rtol 1e-12 over {k} vehicles; "
          f"cvodes batch (2 threads): error {err_cv:.2e}, {n / w_cv:,.0f} solves/s wall, {n / c_cv:,.0f}/CPU-s")
    print(f"{'diffrax rtol':>12s} {'atol':>8s} {'error':>9s} {'solves/s (wall)':>16s} {'solves/CPU-s':>13s}")
    best = None
    for rtol in JAX_RTOLS:
        atol = rtol * 1e-2
        err = delivered_error(solve_jax(P[:k], V[:k], rtol, atol), ref)
        c, w = timed({"jax": lambda r=rtol, a=atol: solve_jax(P, V, r, a)}, max(3, args.repeat // 2))["jax"]
        print(f"{rtol:12.0e} {atol:8.0e} {err:9.2e} {n / w:16,.0f} {n / c:13,.0f}")
        if best is None and err <= err_cv:
            best = (rtol, err, c, w)
    if best is None:
        print(f"no diffrax tolerance tried delivers cvodes's error {err_cv:.2e}")
    else:
        rtol, err, c, w = best
        print(f"at equal delivered accuracy (diffrax rtol {rtol:g}, error {err:.2e} <= {err_cv:.2e}): cvodes batch "
              f"on 2 threads / JAX+diffrax = {w / w_cv:.2f}x (wall), {c / c_cv:.2f}x (CPU)")
    print(f"{load_line()} (end)")


if __name__ == "__main__":
    main()
