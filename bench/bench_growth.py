"""What the pipeline costs as a model grows: states n, design variables p (issue 28, item 2, a first part).

A family of model files written as a user would (the public ``fwsens.codegen.spec`` API): the docs' bicycle with
tyre relaxation (n = 4, p = 8) and yaw-roll model, then a synthetic chain of masses with nonlinear (tanh) springs
and dampers, 4 design variables per mass (mass, stiffness, damping, the spring's saturation), driven by the
steering input at its first mass: n = 2 per mass, p = 4 per mass, up to the size asked. For each, in this process:

- derive: ``codegen.derive.derive`` (df/dz, df/db, the coupled system and its Jacobian, symbolically);
- render: the kernels' C with common-subexpression elimination (``codegen.render.render_model``), and its lines;
- compile: the C compiler on the generated kernel (what ``fwsens build`` runs);
- rhs: the coupled right-hand side (state + all n p sensitivities) at one point, in C (1000 points per call);
- solve: one cvodes solve with forward sensitivities for every design variable (step steer, 0-3 s, 31 outputs),
  its steps and the solution's bytes (n (1 + p) per output time);

then the growth exponent of each (the slope of log cost over log n p, from the two largest sizes). Wall and CPU
time; sizes beyond ``--max-seconds`` of build are not attempted. With CasADi installed, the same chains in CasADi
(its SX Jacobians, its CVODES with forward sensitivities) side by side, with both errors against a tight reference.
The adjoint gradient of these chains: bench_adjoint_nonlinear.py. Not a test.

    OPENBLAS_NUM_THREADS=1 python bench/bench_growth.py [--masses 1 2 4 8 16] [--max-seconds 300]
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import statistics
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS threads inflate CPU time of tiny products

import numpy as np  # noqa: E402

import fwsens  # noqa: E402
from fwsens import _core  # noqa: E402
from fwsens.model import build  # noqa: E402
from fwsens.model.inputs import StepSteer  # noqa: E402

RTOL, ATOL = 1e-8, 1e-10  # fwsens.simulate's defaults, given to both fwsens and CasADi

CHAIN = '''
"""A chain of {k} masses with tanh springs and linear dampers, the steering input forcing the first."""

import sympy as sp
from fwsens.codegen.spec import ModelSpec, Quantity

K = {k}


def build() -> ModelSpec:
    V, delta = sp.symbols("V delta_f", real=True)
    x = sp.symbols(f"x0:{{K}}", real=True)
    v = sp.symbols(f"v0:{{K}}", real=True)
    m = sp.symbols(f"m0:{{K}}", positive=True)
    k = sp.symbols(f"k0:{{K}}", positive=True)
    c = sp.symbols(f"c0:{{K}}", positive=True)
    a = sp.symbols(f"a0:{{K}}", positive=True)

    def spring(i, stretch):  # force of link i: k tanh(a s) / a, linear (k s) for small stretches
        return k[i] * sp.tanh(a[i] * stretch) / a[i]

    rhs_x, rhs_v = [], []
    for i in range(K):
        left = spring(i, x[i] - (x[i - 1] if i else 0)) + c[i] * (v[i] - (v[i - 1] if i else 0))
        right = spring(i + 1, x[i + 1] - x[i]) + c[i + 1] * (v[i + 1] - v[i]) if i + 1 < K else 0
        drive = 1000 * V * delta if i == 0 else 0
        rhs_x.append(v[i])
        rhs_v.append((right - left + drive) / m[i])
    pos = {{"lower": 0.0}}
    return ModelSpec(
        name="chain{k}", title="A chain of {k} masses", description="Synthetic: pipeline growth.",
        states=tuple(Quantity(s, str(s), "m", "position") for s in x)
        + tuple(Quantity(s, str(s), "m/s", "velocity") for s in v),
        design_variables=tuple(Quantity(s, str(s), "kg", "mass", 100.0 + i, **pos) for i, s in enumerate(m))
        + tuple(Quantity(s, str(s), "N/m", "stiffness", 1.0e4 * (1 + 0.1 * i), **pos) for i, s in enumerate(k))
        + tuple(Quantity(s, str(s), "N s/m", "damping", 300.0, **pos) for s in c)
        + tuple(Quantity(s, str(s), "1/m", "saturation", 5.0, **pos) for s in a),
        inputs=(Quantity(delta, "delta_f", "rad", "steering input"),),
        fixed=(Quantity(V, "V", "m/s", "forward speed", 20.0, lower=0.0, upper=150.0),),
        rhs=tuple(rhs_x) + tuple(rhs_v),
    )
'''


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def measure(path: Path, workdir: Path) -> dict[str, float]:
    cg = build._codegen()  # the generator fwsens build uses (fwsens.codegen, or codegen in a checkout)
    derive = importlib.import_module(cg.__name__ + ".derive")
    render = importlib.import_module(cg.__name__ + ".render")
    spec = build._load_spec(path)
    d, t_derive, c_derive = timed(lambda: derive.derive(spec))
    files, t_render, c_render = timed(lambda: render.render_model(d, [], path, {}, None))
    package = workdir / path.stem
    render.write_if_changed(package, files)
    lines = sum(text.count("\n") for name, text in files.items() if name.endswith(".c"))
    _, t_cc, c_cc = timed(lambda: build._compile(package, path.stem, True))
    model = fwsens.load_model(path)  # the cache's own build of the same file (built again: its kernel runs)
    cap = model.capsule()
    b = model.params_vector()
    rows = 1000  # one call over many rows: the kernel's own cost, not the Python call's
    y = np.random.default_rng(0).normal(scale=1e-3, size=(rows, model.n_y))
    u = np.full((rows, _core.kernel_info(cap)["n_u"]), 0.01)
    cvec = np.array([20.0])
    ts = []
    for _ in range(7):
        t0 = time.perf_counter()
        _core.call_kernel_many(cap, "rhs", np.zeros(rows), y, b, cvec, u)
        ts.append((time.perf_counter() - t0) / rows)
    res, t_solve, c_solve = timed(lambda: fwsens.simulate(model, None, speed_kmh=72, steer=StepSteer(),
                                                          t=np.linspace(0.0, 3.0, 31), method="cvodes",
                                                          rtol=RTOL, atol=ATOL))
    out = {"n": model.n_z, "p": model.n_b, "n_y": model.n_y, "derive": t_derive, "derive_cpu": c_derive,
            "render": t_render, "render_cpu": c_render, "c_lines": lines, "compile": t_cc, "compile_cpu": c_cc,
            "rhs_us": 1e6 * statistics.median(ts), "solve": t_solve, "solve_cpu": c_solve,
            "steps": res.stats["steps"], "solution_mb": res.coupled.nbytes / 2 ** 20}
    if path.stem.startswith("chain"):
        out.update(versus_casadi(model, int(path.stem[5:]), res))
    return out


def casadi_chain(k: int) -> tuple[Any, Any, Any]:
    """The chain of ``k`` masses in CasADi SX (as CHAIN writes it), the step held from t = 0 at 20 m/s:
    (states, design variables, right-hand side). Needs casadi."""
    import casadi as ca

    x, v = ca.SX.sym("x", k), ca.SX.sym("v", k)
    m, kk, c, a = (ca.SX.sym(n, k) for n in "mkca")
    delta, V = StepSteer().front_wheel_rad, 20.0

    def spring(i: int, stretch: Any) -> Any:
        return kk[i] * ca.tanh(a[i] * stretch) / a[i]

    rv = []
    for i in range(k):
        left = spring(i, x[i] - (x[i - 1] if i else 0)) + c[i] * (v[i] - (v[i - 1] if i else 0))
        right = spring(i + 1, x[i + 1] - x[i]) + c[i + 1] * (v[i + 1] - v[i]) if i + 1 < k else 0
        rv.append((right - left + (1000 * V * delta if i == 0 else 0)) / m[i])
    return ca.vertcat(x, v), ca.vertcat(m, kk, c, a), ca.vertcat(v, *rv)


def versus_casadi(model: fwsens.Model, k: int, res: fwsens.Result) -> dict[str, float]:
    """The same chain in CasADi (SX): its symbolic Jacobians, its CVODES with forward sensitivities (the
    Jacobian of the outputs by the design variables) at the same tolerances; both solutions' largest
    sensitivity error against fwsens at rtol 1e-12 (over each sensitivity's peak)."""
    try:
        import casadi as ca
    except ImportError:
        return {}
    X, P, f = casadi_chain(k)
    _, t_jac, _ = timed(lambda: (ca.jacobian(f, X), ca.jacobian(f, P)))
    t_out = res.t[1:]

    def setup() -> Any:
        F = ca.integrator("F", "cvodes", {"x": X, "p": P, "ode": f}, 0.0, t_out,
                          {"reltol": RTOL, "abstol": ATOL})
        return F.factory("J", ["x0", "p"], ["jac:xf:p"])

    J, t_setup, _ = timed(setup)
    b = model.params_vector()
    jac, t_solve, c_solve = timed(lambda: np.array(J(np.zeros(2 * k), b)))
    S_ca = jac.reshape(len(t_out), 2 * k, model.n_b)  # rows of vec(xf): state fastest, then time
    ref = fwsens.simulate(model, None, speed_kmh=72, steer=StepSteer(), t=res.t, method="cvodes", rtol=1e-12,
                          atol=1e-14).sensitivities[1:]
    peak = np.abs(ref).max(axis=0) + 1e-300
    return {"ca_jac": t_jac, "ca_setup": t_setup, "ca_solve": t_solve, "ca_solve_cpu": c_solve,
            "err_fwsens": float((np.abs(res.sensitivities[1:] - ref) / peak).max()),
            "err_casadi": float((np.abs(S_ca - ref) / peak).max())}


def exponent(rows: list[dict[str, float]], key: str) -> float:
    """e of cost ~ (n p)^e between the two largest rows."""
    if len(rows) < 2:
        return math.nan
    a, b = rows[-2], rows[-1]
    xa, xb = a["n"] * a["p"], b["n"] * b["p"]
    return math.log(b[key] / a[key]) / math.log(xb / xa) if a[key] > 0 and b[key] > 0 and xb != xa else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--max-seconds", type=float, default=300.0, help="stop growing after a build this long")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        os.environ.setdefault("FWSENS_CACHE", str(work / "cache"))
        docs = Path(fwsens.__file__).parents[1] / "docs" / "guide" / "models"  # user-written model files
        paths = [docs / "bicycle_relax.py", docs / "yaw_roll.py"]
        for k in args.masses:
            p = work / f"chain{k}.py"
            p.write_text(textwrap.dedent(CHAIN.format(k=k)))
            paths.append(p)
        rows = []
        header = (f"{'model':>18} {'n':>4} {'p':>4} {'derive s':>9} {'render s':>9} {'C lines':>9} {'cc s':>7} "
                  f"{'rhs us':>8} {'solve s':>8} {'steps':>6} {'sol MB':>7}")
        print(header)
        for path in paths:
            if not path.exists():
                continue
            r = measure(path, work / "gen")
            if path.stem.startswith("chain"):
                rows.append(r)
            print(f"{path.stem:>18} {r['n']:>4} {r['p']:>4} {r['derive']:>9.2f} {r['render']:>9.2f} "
                  f"{r['c_lines']:>9} {r['compile']:>7.2f} {r['rhs_us']:>8.2f} {r['solve']:>8.3f} "
                  f"{r['steps']:>6} {r['solution_mb']:>7.3f}", flush=True)
            if r["derive"] + r["render"] + r["compile"] > args.max_seconds:
                print(f"(stopping: that build took more than {args.max_seconds:g} s)")
                break
        if rows and "ca_solve" in rows[0]:
            print("CasADi 3.8 on the same chains (same rtol/atol; errors: largest over each sensitivity's peak, "
                  "against fwsens cvodes at rtol 1e-12):")
            print(f"{'model':>18} {'SX jac s':>9} {'setup s':>8} {'solve s':>8} {'fwsens s':>9} {'err fwsens':>11} "
                  f"{'err casadi':>11}")
            for path, r in zip([p for p in paths if p.stem.startswith("chain")], rows):
                print(f"{path.stem:>18} {r['ca_jac']:>9.3f} {r['ca_setup']:>8.3f} {r['ca_solve']:>8.3f} "
                      f"{r['solve']:>9.3f} {r['err_fwsens']:>11.1e} {r['err_casadi']:>11.1e}")
        print("growth exponents in n p between the two largest chains (cost ~ (n p)^e):")
        for key in ("derive", "render", "c_lines", "compile", "rhs_us", "solve"):
            print(f"  {key:>8}: {exponent(rows, key):.2f}")


if __name__ == "__main__":
    main()
