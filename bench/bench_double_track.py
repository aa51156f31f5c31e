"""The double-track model (docs/guide/models/double_track_mf.py: 11 states, 43 design variables, four Magic Formula
tyres, roll, pitch, load transfer, wheel spin) end to end, beside CasADi (issue 28's acceptance for this model).

- build: ``fwsens.modelbuild.build_model(..., force=True)`` (derive, generate, compile), as ``fwsens build`` does;
  with ``--second-order`` also the build with the second-derivative kernels (several minutes);
- one 3 s manoeuvre (the front wheel ramped at 0.1 rad/s to 0.06 rad at 20 m/s, 31 outputs) with forward
  sensitivities for all 43 design variables: fwsens ``cvodes`` and ``dop853`` and CasADi 3.8's CVODES with its
  forward sensitivities (the same equations: the model file's sympy expressions turned into CasADi SX by
  ``sympy.lambdify``; split at the ramp's end as fwsens splits there), each over a ladder of tolerances, each
  delivered error measured against fwsens ``cvodes`` at rtol 1e-12. The error: per state, the largest error of
  its normalised sensitivities b_j dz/db_j over the largest of them (the study's normalisation, which puts every
  design variable of a state in the state's unit). At matched delivered error: each one's cheapest run that
  delivers it, CPU time;
- the adjoint gradient of J = int r^2 dt + sum z(3) (``fwsens.adjoint.gradient``'s C passes, local tolerances
  1e-10/1e-12), in state-only solves of the same passes (bench_adjoint_nonlinear.py's measure).

    OPENBLAS_NUM_THREADS=1 python bench/bench_double_track.py [--second-order] [--repeat 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS threads inflate CPU time of tiny products

import numpy as np  # noqa: E402
import sympy as sp  # noqa: E402
from bench_adjoint_nonlinear import load_line, measure  # noqa: E402

import fwsens  # noqa: E402
from fwsens.model import build  # noqa: E402
from fwsens.model.inputs import RampSteer  # noqa: E402

MODEL = Path(__file__).resolve().parents[1] / "docs" / "guide" / "models" / "double_track_mf.py"
V, RATE, DELTA, T_END = 20.0, 0.1, 0.06, 3.0
T = np.linspace(0.0, T_END, 31)
STEER = RampSteer(rate_deg_s=math.degrees(RATE), ratio=1.0, max_steering_wheel_deg=math.degrees(DELTA))
RTOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
TARGETS = (1e-4, 1e-5, 1e-6, 1e-7)


def timed(fn: Any, repeat: int, budget: float = 5.0) -> tuple[Any, float]:
    """fn()'s result and the median CPU time of up to ``repeat`` calls after a first one (fewer once they have
    taken ``budget`` seconds; the first call's time if it alone took that long)."""
    c0 = time.process_time()
    out = fn()
    cpu = [time.process_time() - c0]
    spent = 0.0
    for _ in range(repeat):
        if spent > budget or cpu[0] > budget:
            break
        c0 = time.process_time()
        fn()
        cpu.append(time.process_time() - c0)
        spent += cpu[-1]
    return out, statistics.median(cpu[1:] or cpu)


def normalised_error(S: np.ndarray, ref: np.ndarray, b: np.ndarray) -> float:
    """Per state, max |b_j (S - ref)| over max |b_j ref| (times, design variables); the largest over states."""
    w = np.where(b != 0, np.abs(b), 1.0)
    e = np.abs((S - ref) * w).max(axis=(0, 2))
    scale = np.abs(ref * w).max(axis=(0, 2))
    return float((e / scale).max())


def load_module() -> Any:
    spec = importlib.util.spec_from_file_location("double_track_mf_bench", MODEL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def casadi_model(spec: Any) -> tuple[Any, Any, Any, Any]:
    """The model file's equations as CasADi SX: (states, design variables, time, right-hand side)."""
    import casadi as ca

    X, P, t = ca.SX.sym("x", len(spec.states)), ca.SX.sym("p", len(spec.design_variables)), ca.SX.sym("t")
    args = [q.symbol for q in spec.states + spec.design_variables + spec.inputs + spec.fixed]
    # cse=True: the tyre's repeated subexpressions written once (CasADi's SX graph shares them), then CasADi's own
    # common-subexpression elimination over what remains
    f = sp.lambdify(args, list(spec.rhs), modules=[{"atan": ca.atan, "sin": ca.sin, "cos": ca.cos, "tan": ca.tan,
                                                    "sqrt": ca.sqrt, "exp": ca.exp, "log": ca.log}, "math"], cse=True)
    delta = ca.fmin(RATE * t, DELTA)
    return X, P, t, ca.cse(ca.vertcat(*f(*ca.vertsplit(X), *ca.vertsplit(P), delta, V)))


def casadi_runs(spec: Any, b: np.ndarray, ref: np.ndarray, repeat: int) -> list[dict[str, float]]:
    """CasADi's CVODES with forward sensitivities (its integrator's Jacobian by the design variables), split at
    the ramp's end, over the tolerance ladder."""
    import casadi as ca

    X, P, t, f = casadi_model(spec)
    te = DELTA / RATE  # the ramp's end, an output time (to rounding)
    k = int(np.argmin(np.abs(T - te)))
    assert abs(T[k] - te) < 1e-12
    rows = []
    for rtol in RTOLS:
        c0 = time.process_time()
        opts = {"reltol": rtol, "abstol": rtol * 1e-2}
        dae = {"x": X, "p": P, "t": t, "ode": f}
        F1 = ca.integrator("F1", "cvodes", dae, 0.0, [*T[1:k], te], opts)
        F2 = ca.integrator("F2", "cvodes", dae, te, T[k + 1:], opts)
        Ps = ca.MX.sym("P", P.shape[0])
        x1 = F1(x0=ca.DM.zeros(X.shape[0]), p=Ps)["xf"]
        x2 = F2(x0=x1[:, -1], p=Ps)["xf"]
        J = ca.Function("J", [Ps], [ca.jacobian(ca.vec(ca.horzcat(x1, x2)), Ps)])
        setup = time.process_time() - c0
        jac, cpu = timed(lambda: np.array(J(b)), repeat)  # noqa: B023 (called here, in the iteration)
        S = np.concatenate([np.zeros((1, X.shape[0], P.shape[0])), jac.reshape(len(T) - 1, X.shape[0], -1)])
        rows.append({"method": "casadi cvodes", "rtol": rtol, "cpu": cpu, "setup": setup,
                     "error": normalised_error(S, ref, b)})
    return rows


def fwsens_runs(model: fwsens.Model, b: np.ndarray, ref: np.ndarray, repeat: int) -> list[dict[str, float]]:
    rows = []
    for method in ("cvodes", "dop853"):
        for rtol in RTOLS:
            def run(method: str = method, rtol: float = rtol) -> fwsens.Result:
                return fwsens.simulate(model, V_mps=V, steer=STEER, t_eval=T, method=method, rtol=rtol,
                                       atol=rtol * 1e-2)

            res, cpu = timed(run, repeat)
            rows.append({"method": f"fwsens {method}", "rtol": rtol, "cpu": cpu, "steps": res.stats["steps"],
                         "error": normalised_error(res.sensitivities, ref, b)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--second-order", action="store_true", help="also build with the second-derivative kernels")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(load_line())
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["FWSENS_CACHE"] = str(Path(tmp) / "cache")
        w0, c0 = time.perf_counter(), time.process_time()
        build.build_model(MODEL, force=True)
        print(f"fwsens build {MODEL.name}: {time.perf_counter() - w0:.1f} s wall, {time.process_time() - c0:.1f} s "
              "CPU of this process (the compiler's is a child's)")
        model = fwsens.load_model(MODEL)
        lines = sum(p.read_text().count("\n") for p in build.entry_dir(MODEL).glob("*/*.c"))
        print(f"  n {model.n_z}, p {model.n_b}, n_y {model.n_y}; {lines:,} lines of C; kernels "
              f"{', '.join(model.kernel_functions)}")
        if args.second_order:
            full = Path(tmp) / "double_track_mf2.py"
            full.write_text("from _double_track_mf import build as dt\n\n\ndef build():\n"
                            "    return dt(name='double_track_mf2', second_order=True)\n")
            (Path(tmp) / "_double_track_mf.py").write_text(MODEL.read_text())
            w0 = time.perf_counter()
            build.build_model(full, force=True)
            lines2 = sum(p.read_text().count("\n") for p in build.entry_dir(full).glob("*/*.c"))
            print(f"  with second_order=True: {time.perf_counter() - w0:.1f} s wall, {lines2:,} lines of C", flush=True)
        b = model.params_vector()
        ref = fwsens.simulate(model, V_mps=V, steer=STEER, t_eval=T, method="cvodes", rtol=1e-12,
                              atol=1e-14).sensitivities
        rows = fwsens_runs(model, b, ref, args.repeat)
        try:
            rows += casadi_runs(load_module().build(), b, ref, args.repeat)
        except ImportError:
            print("(casadi is not installed: fwsens only)")
        print(f"\none manoeuvre, all {model.n_b} sensitivities; error: normalised, against cvodes at rtol 1e-12")
        print(f"{'method':>16} {'rtol':>7} {'error':>9} {'CPU ms':>8}")
        for r in rows:
            print(f"{r['method']:>16} {r['rtol']:>7.0e} {r['error']:>9.1e} {1e3 * r['cpu']:>8.1f}")
        print("\nat matched delivered error (each method's cheapest run that delivers it):")
        methods = sorted({r["method"] for r in rows})
        print(f"{'error <=':>9} " + " ".join(f"{m:>16}" for m in methods) + "   casadi / best fwsens")
        for target in TARGETS:
            best = {m: min((r["cpu"] for r in rows if r["method"] == m and r["error"] <= target), default=math.nan)
                    for m in methods}
            fw = min(v for m, v in best.items() if m.startswith("fwsens"))
            ratio = best.get("casadi cvodes", math.nan) / fw
            print(f"{target:>9.0e} " + " ".join(f"{1e3 * best[m]:>13.1f} ms" for m in methods) + f"   {ratio:.2f}")
        objective_W = np.zeros((model.n_z, model.n_z))
        objective_W[2, 2] = 1.0  # J = int r^2 dt + sum z(3)
        a = measure(model, args.repeat, steer=STEER, W=objective_W)
        print(f"\nadjoint gradient of J = int r^2 dt + sum z(3): {1e3 * a['adjoint']:.1f} ms CPU = "
              f"{a['adjoint'] / a['value']:.2f} state-only solves ({1e3 * a['value']:.1f} ms; target < 5); the forward "
              f"gradient {1e3 * a['forward']:.1f} ms ({a['forward'] / a['adjoint']:.2f} x the adjoint); the two "
              f"gradients differ by {a['diff']:.1e}; the adjoint keeps {a['adjoint_kb']:.0f} KB of dense output")


if __name__ == "__main__":
    main()
