"""The gradient of a scalar objective of a nonlinear model: adjoint vs direct differentiation (issue 28, item 3).

Objective J = int_0^3 z^T z dt + sum(z(3)) of the ramped step steer (two breakpoints) at 72 km/h; its gradient
by every design variable, by ``fwsens.analysis.adjoint.gradient``'s two methods on DOP853 in C (local tests at
rtol 1e-10, atol 1e-12, as gradient(rtol=1e-8, atol=1e-10) runs them):

- value: the forward pass alone (the states and the running cost: what one state-only solve costs);
- adjoint: that pass keeping its dense output, then the adjoint and the gradient's quadrature backwards
  (n_z + n_b components);
- forward: direct differentiation, the coupled system (n_z (1 + n_b)) and J's quadratures in one pass.

Models: the shipped bicycle_fws (n 2, p 6) and bicycle_nonlinear (2, 12), then the synthetic chains of
bench_growth.py (nonlinear tanh springs; n = 2 per mass, p = 4 per mass), built into a temporary cache. Per
model: CPU time (median of --repeat, OPENBLAS_NUM_THREADS=1, 1 thread), right-hand sides, the adjoint's
memory (its stored dense outputs) and the largest difference of the two gradients over the largest component;
the ratio adjoint / value (target < 5 x) and forward / adjoint (> 1: the adjoint is cheaper), the crossover
in p / n. With CasADi installed, the chains' gradient by CasADi's reverse mode through its CVODES beside fwsens's
adjoint (the step held from t = 0). Not a test: numbers vary with the load.

    OPENBLAS_NUM_THREADS=1 python bench/bench_adjoint_nonlinear.py [--masses 1 2 3 4 8] [--repeat 7] [--magic-formula]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS threads inflate CPU time of tiny products

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from bench_growth import casadi_chain  # noqa: E402
from chain_model import CHAIN  # noqa: E402

import fwsens  # noqa: E402
from fwsens.model.inputs import RampSteer, StepSteer  # noqa: E402
from fwsens.simulation.core import validate_run  # noqa: E402
from fwsens.solvers import _rk  # noqa: E402

STEER = StepSteer(steering_wheel_deg=60, ratio=15, t0=0.5, rate_deg_s=400)
SPEED, T_END, LOCAL_RTOL, LOCAL_ATOL = 72.0, 3.0, 1e-10, 1e-12


def load_line() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} CPUs"


def measure(model: fwsens.Model, repeat: int, steer: object = STEER, W: np.ndarray | None = None,
            p: np.ndarray | None = None) -> dict[str, float]:
    pr = validate_run(model, None, SPEED, steer, T_END, rtol=1e-8, atol=1e-10)
    ends = np.append(pr.breakpoints, T_END)
    n = model.n_z
    args = (model.capsule(), pr.b, pr.c, pr.y0[:n], pr.input_times, pr.input_values, 0.0, ends,
            np.eye(n) if W is None else W, np.ones(n) if p is None else p, [], np.empty((0, n)))
    out: dict[str, float] = {"n": n, "p": model.n_b}
    grads = {}
    for mode in ("value", "adjoint", "forward"):
        cpu = []
        for _ in range(repeat + 1):
            c0 = time.process_time()
            J, g, fwd, bwd = _rk.adjoint(*args, rtol=LOCAL_RTOL, atol=LOCAL_ATOL, mode=mode)
            cpu.append(time.process_time() - c0)
        out[mode] = statistics.median(cpu[1:])
        out[mode + "_rhs"] = fwd["rhs_evals"] + bwd["rhs_evals"]
        grads[mode] = g
        if mode == "adjoint":
            out["adjoint_kb"] = fwd["stored_steps"] * 8 * (n + 1) * 8 / 1024
    out["diff"] = float(np.abs(grads["adjoint"] - grads["forward"]).max() / np.abs(grads["forward"]).max())
    return out


def versus_casadi(model: fwsens.Model, k: int, repeat: int) -> dict[str, float]:
    """The chain of ``k`` masses in CasADi (SX), its CVODES with the objective as a quadrature and the gradient
    by reverse mode (CasADi's adjoint through CVODES's adjoint module), against fwsens's adjoint at the same
    tolerances (rtol 1e-8, atol 1e-10 as the local tests of both) on the step held from t = 0 (CasADi's
    integrator takes a constant input); both gradients' errors against fwsens's forward gradient at 1e-12."""
    try:
        import casadi as ca
    except ImportError:
        return {}
    X, P, f = casadi_chain(k)
    steer = StepSteer()
    t0 = time.perf_counter()
    F = ca.integrator("F", "cvodes", {"x": X, "p": P, "ode": f, "quad": ca.dot(X, X)}, 0.0, T_END,
                      {"reltol": 1e-10, "abstol": 1e-12})
    Ps = ca.MX.sym("P", P.shape[0])
    sol = F(x0=ca.DM.zeros(2 * k), p=Ps)
    J = sol["qf"] + ca.sum1(sol["xf"])
    G = ca.Function("G", [Ps], [J, ca.gradient(J, Ps)])
    setup = time.perf_counter() - t0
    b = model.params_vector()
    cpu = []
    for _ in range(repeat + 1):
        c0 = time.process_time()
        J_ca, g_ca = G(b)
        cpu.append(time.process_time() - c0)
    from fwsens.analysis import adjoint as ad

    obj = ad.Objective(W=np.eye(model.n_z), p=np.ones(model.n_z))
    ours = []
    for _ in range(repeat + 1):
        c0 = time.process_time()
        g = ad.gradient(model, obj, speed_kmh=SPEED, steer=steer, t=T_END, method="adjoint")
        ours.append(time.process_time() - c0)
    ref = ad.gradient(model, obj, speed_kmh=SPEED, steer=steer, t=T_END, method="forward", rtol=1e-12, atol=1e-14)
    scale = np.abs(ref.gradient).max()
    return {"ca_setup": setup, "ca_grad": statistics.median(cpu[1:]), "fw_grad": statistics.median(ours[1:]),
            "ca_err": float(np.abs(np.array(g_ca).ravel() - ref.gradient).max() / scale),
            "fw_err": float(np.abs(g.gradient - ref.gradient).max() / scale)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--masses", type=int, nargs="*", default=[1, 2, 3, 4, 8], help="chain sizes (masses)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--magic-formula", action="store_true",
                    help="also the docs' single-track Magic Formula model (n 5, p 16; about 90 s to build): its 0.06 "
                         "rad ramp at 0.1 rad/s, J the integral of r^2")
    args = ap.parse_args()
    print(f"fwsens {fwsens.__version__} from {Path(fwsens.__file__).parent}; {load_line()} (start)")
    models = [("bicycle_fws", fwsens.load_model("bicycle_fws")),
              ("bicycle_nonlinear", fwsens.load_model("bicycle_nonlinear"))]
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["FWSENS_CACHE"] = str(Path(tmp) / "cache")
        chains = {}
        for k in args.masses:
            path = Path(tmp) / f"chain{k}.py"
            path.write_text(CHAIN.format(k=k))
            t0 = time.perf_counter()
            chains[k] = fwsens.load_model(path)
            models.append((f"chain, {k} mass{'es' if k > 1 else ''}", chains[k]))
            print(f"built chain{k} in {time.perf_counter() - t0:.1f} s")
        rows = [(name, measure(m, args.repeat)) for name, m in models]
        if args.magic_formula:
            t0 = time.perf_counter()
            mf = fwsens.load_model(HERE.parent / "docs" / "guide" / "models" / "single_track_mf.py")
            print(f"built the single-track Magic Formula model in {time.perf_counter() - t0:.1f} s")
            ramp = RampSteer(rate_deg_s=math.degrees(0.1), ratio=1.0, max_steering_wheel_deg=math.degrees(0.06))
            rows.append(("single-track MF", measure(mf, args.repeat, ramp, np.diag([0.0, 0.0, 1.0, 0.0, 0.0]),
                                                    np.zeros(5))))
        casadi = {k: versus_casadi(chain, k, args.repeat) for k, chain in chains.items()}
    print(f"\n{'model':22s} {'n':>3s} {'p':>3s} {'p/n':>5s} {'value ms':>9s} {'adjoint ms':>11s} {'forward ms':>11s} "
          f"{'adj/value':>9s} {'fwd/adj':>8s} {'RHS v/a/f':>16s} {'adj KB':>7s} {'|diff|':>8s}")
    for name, r in rows:
        print(f"{name:22s} {r['n']:3.0f} {r['p']:3.0f} {r['p'] / r['n']:5.1f} {1e3 * r['value']:9.3f} "
              f"{1e3 * r['adjoint']:11.3f} {1e3 * r['forward']:11.3f} {r['adjoint'] / r['value']:9.2f} "
              f"{r['forward'] / r['adjoint']:8.2f} {r['value_rhs']:5.0f}/{r['adjoint_rhs']:5.0f}/"
              f"{r['forward_rhs']:4.0f} {r['adjoint_kb']:7.1f} {r['diff']:8.1e}")
    cheaper = [(r["p"] / r["n"], name) for name, r in rows if r["forward"] > r["adjoint"]]
    dearer = [(r["p"] / r["n"], name) for name, r in rows if r["forward"] <= r["adjoint"]]
    print(f"\nadjoint cheaper than forward for: {', '.join(n for _, n in cheaper) or 'none'}; "
          f"forward cheaper for: {', '.join(n for _, n in dearer) or 'none'}")
    print(f"adjoint / one state-only solve: at most {max(r['adjoint'] / r['value'] for _, r in rows):.2f} x "
          "(target < 5 x)")
    if any(casadi.values()):
        import casadi as ca

        print(f"\nCasADi {ca.__version__}: the chains' gradient by reverse mode through its CVODES (the step held from "
              "t = 0; local tolerances 1e-10/1e-12 for both), CPU time, error against fwsens's forward gradient at "
              "1e-12 over its largest component")
        print(f"{'masses':>6s} {'CasADi setup s':>14s} {'CasADi ms':>10s} {'fwsens ms':>10s} {'CasADi/fwsens':>13s} "
              f"{'CasADi err':>10s} {'fwsens err':>10s}")
        for k, r in casadi.items():
            if r:
                print(f"{k:6d} {r['ca_setup']:14.3f} {1e3 * r['ca_grad']:10.3f} {1e3 * r['fw_grad']:10.3f} "
                      f"{r['ca_grad'] / r['fw_grad']:13.2f} {r['ca_err']:10.1e} {r['fw_err']:10.1e}")
    print(f"{load_line()} (end)")


if __name__ == "__main__":
    main()
