"""What the pipeline costs as a model grows: states n, design variables p (issue 28, items 2 and 4).

A family of model files written as a user would (the public ``fwsens.codegen.spec`` API): the docs' bicycle with
tyre relaxation (n = 4, p = 8) and yaw-roll model, then a synthetic chain of masses with nonlinear (tanh) springs
and dampers (``chain_model.py``), 4 design variables per mass (mass, stiffness, damping, the spring's saturation),
driven by the steering input at its first mass: n = 2 per mass, p = 4 per mass, up to the size asked (50 masses:
n = 100, p = 200, a coupled system of 20,100 components). For each, in this process:

- derive: ``codegen.derive.derive`` (df/dz, df/db and the blocks the kernels are made of, symbolically);
- render: the kernels' C with common-subexpression elimination (``codegen.render.render_model``), and its lines;
- compile: the C compiler on the generated kernel (what ``fwsens build`` runs);
- rhs: the coupled right-hand side (state + all n p sensitivities) at one point, in C (1000 points per call);
- solve: one cvodes solve with forward sensitivities for every design variable (step steer, 0-3 s, 31 outputs),
  its steps, and ``dop853``'s solve of the same;
- adjoint: the gradient of one scalar objective (J = int z^T z dt + sum z(3)) by ``fwsens.adjoint.gradient``'s
  adjoint method;
- memory: the peak resident memory one cvodes solve adds, measured in a child process of its own (the solution
  of n (1 + p) doubles per output time included), against n (1 + p);

then the growth exponent of each (the slope of log cost over log n p, from the two largest sizes). Wall and CPU
time; sizes beyond ``--max-seconds`` of build are not attempted. With CasADi installed, the same chains in CasADi
(its SX Jacobians, its CVODES with forward sensitivities) side by side, with both errors against a tight reference.
``--figure memory.png`` draws the memory against n (1 + p) (matplotlib). The adjoint's cost against the forward
gradient: bench_adjoint_nonlinear.py. Not a test.

    OPENBLAS_NUM_THREADS=1 python bench/bench_growth.py [--masses 1 2 4 8 16 32 50] [--max-seconds 300]
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS threads inflate CPU time of tiny products

import numpy as np  # noqa: E402
from chain_model import CHAIN  # noqa: E402

import fwsens  # noqa: E402
from fwsens import _core  # noqa: E402
from fwsens.analysis import adjoint  # noqa: E402
from fwsens.model import build  # noqa: E402
from fwsens.model.inputs import StepSteer  # noqa: E402

RTOL, ATOL = 1e-8, 1e-10  # fwsens.simulate's defaults, given to both fwsens and CasADi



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
    rk, t_rk, c_rk = timed(lambda: fwsens.simulate(model, None, speed_kmh=72, steer=StepSteer(),
                                                   t=np.linspace(0.0, 3.0, 31), method="dop853", rtol=RTOL, atol=ATOL))
    objective = adjoint.Objective(W=np.eye(model.n_z), p=np.ones(model.n_z))
    _, t_adj, c_adj = timed(lambda: adjoint.gradient(model, objective, speed_kmh=72, steer=StepSteer(), t=3.0,
                                                     method="adjoint", rtol=RTOL, atol=ATOL))
    out = {"n": model.n_z, "p": model.n_b, "n_y": model.n_y, "derive": t_derive, "derive_cpu": c_derive,
           "render": t_render, "render_cpu": c_render, "c_lines": lines, "compile": t_cc, "compile_cpu": c_cc,
           "rhs_us": 1e6 * statistics.median(ts), "solve": t_solve, "solve_cpu": c_solve,
           "steps": res.stats["steps"], "dop853": t_rk, "dop853_cpu": c_rk, "dop853_steps": rk.stats["steps"],
           "adjoint": t_adj, "adjoint_cpu": c_adj, "solution_mb": res.coupled.nbytes / 2 ** 20,
           "solve_mb": solve_memory(path)}
    if path.stem.startswith("chain"):
        out.update(versus_casadi(model, int(path.stem[5:]), res))
    return out


MEMORY_CHILD = """
import sys
import numpy as np
import fwsens
from fwsens.model.inputs import StepSteer


def kib(field):
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(field))


model = fwsens.load_model(sys.argv[1])  # the cache's build (FWSENS_CACHE is inherited)
kw = dict(speed_kmh=72, steer=StepSteer(), t=np.linspace(0.0, 3.0, 31), method="cvodes", rtol=1e-8, atol=1e-10)
fwsens.simulate(model, None, **{**kw, "t": np.linspace(0.0, 0.01, 2)})  # everything imported and allocated once
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # Linux: the peak resident size (VmHWM) starts again from the current one
before = kib("VmRSS:")
fwsens.simulate(model, None, **kw)
print(kib("VmHWM:") - before)
"""


def solve_memory(path: Path) -> float:
    """MiB of peak resident memory one cvodes solve adds (its work and the solution), in a child process.

    After a short solve of the same model (imports, the model's load and what a first call allocates are not
    counted), the child resets its peak resident size (Linux's ``/proc/self/clear_refs``) and reads how far the
    solve raises it above the resident size before it."""
    out = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(path)], capture_output=True, text=True,
                         check=True, env=os.environ | {"OPENBLAS_NUM_THREADS": "1"})
    return int(out.stdout.split()[-1]) / 1024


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
    # in units of the tolerance both were given, |e| / (atol + rtol |S_ref|) (a sensitivity far down the chain is
    # below atol: over its own peak its error would read as noise of order 1)
    scale = ATOL + RTOL * np.abs(ref)
    return {"ca_jac": t_jac, "ca_setup": t_setup, "ca_solve": t_solve, "ca_solve_cpu": c_solve,
            "err_fwsens": float((np.abs(res.sensitivities[1:] - ref) / scale).max()),
            "err_casadi": float((np.abs(S_ca - ref) / scale).max())}


def exponent(rows: list[dict[str, float]], key: str) -> float:
    """e of cost ~ (n p)^e between the two largest rows."""
    if len(rows) < 2:
        return math.nan
    a, b = rows[-2], rows[-1]
    xa, xb = a["n"] * a["p"], b["n"] * b["p"]
    return math.log(b[key] / a[key]) / math.log(xb / xa) if a[key] > 0 and b[key] > 0 and xb != xa else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32, 50])
    ap.add_argument("--figure", type=Path, help="draw the solve's memory against n (1 + p) into this image")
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
                  f"{'rhs us':>8} {'solve s':>8} {'steps':>6} {'dop853 s':>9} {'adjoint s':>10} {'sol MiB':>8} "
                  f"{'solve MiB':>10}")
        print(header)
        for path in paths:
            if not path.exists():
                continue
            r = measure(path, work / "gen")
            if path.stem.startswith("chain"):
                rows.append(r)
            print(f"{path.stem:>18} {r['n']:>4} {r['p']:>4} {r['derive']:>9.2f} {r['render']:>9.2f} "
                  f"{r['c_lines']:>9} {r['compile']:>7.2f} {r['rhs_us']:>8.2f} {r['solve']:>8.3f} "
                  f"{r['steps']:>6} {r['dop853']:>9.3f} {r['adjoint']:>10.4f} {r['solution_mb']:>8.3f} "
                  f"{r['solve_mb']:>10.2f}", flush=True)
            if r["derive"] + r["render"] + r["compile"] > args.max_seconds:
                print(f"(stopping: that build took more than {args.max_seconds:g} s)")
                break
        if rows and "ca_solve" in rows[0]:
            print("CasADi 3.8 on the same chains (same rtol/atol; errors against fwsens cvodes at rtol 1e-12, "
                  "the largest |e| / (atol + rtol |S|): 1 is the tolerance):")
            print(f"{'model':>18} {'SX jac s':>9} {'setup s':>8} {'solve s':>8} {'fwsens s':>9} {'err fwsens':>11} "
                  f"{'err casadi':>11}")
            for path, r in zip([p for p in paths if p.stem.startswith("chain")], rows):
                print(f"{path.stem:>18} {r['ca_jac']:>9.3f} {r['ca_setup']:>8.3f} {r['ca_solve']:>8.3f} "
                      f"{r['solve']:>9.3f} {r['err_fwsens']:>11.1f} {r['err_casadi']:>11.1f}")
        print("growth exponents in n p between the two largest chains (cost ~ (n p)^e):")
        for key in ("derive", "render", "c_lines", "compile", "rhs_us", "solve", "dop853", "adjoint", "solve_mb"):
            print(f"  {key:>8}: {exponent(rows, key):.2f}")
        if rows:
            per = [r["solve_mb"] * 2 ** 20 / (r["n_y"] * 8) for r in rows]
            print("solve memory per coupled component, in doubles: "
                  + ", ".join(f"{r['n_y']}: {x:.0f}" for r, x in zip(rows, per)))
        if args.figure and rows:
            figure(rows, args.figure)
            print(f"figure: {args.figure}")


def figure(rows: list[dict[str, float]], path: Path) -> None:
    """The solve's peak memory against n (1 + p), log-log, with the line of O(n p) through the largest."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([r["n_y"] for r in rows], float)
    y = np.array([r["solve_mb"] for r in rows], float)
    sol = np.array([r["solution_mb"] for r in rows], float)
    seen = y > 0  # a small solve fits in memory the process already had: its peak does not move
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.loglog(x[seen], y[seen], "o-", label="one cvodes solve: peak memory added")
    ax.loglog(x, sol, "s--", label="its solution (31 outputs x n (1 + p) doubles)")
    ax.loglog(x, y[-1] * x / x[-1], ":", color="grey", label="O(n (1 + p))")
    ax.set_xlabel("coupled components n (1 + p)")
    ax.set_ylabel("MiB")
    ax.set_title("Memory of a forward-sensitivity solve, chains of masses")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
