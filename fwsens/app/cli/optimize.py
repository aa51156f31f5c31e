"""``fwsens optimize CONFIG``: design optimisation from a TOML file; convergence, optimum, sensitivities, figures.

Example ``optimize.toml``: :data:`fwsens.app.cli.texts.OPTIMIZE_EXAMPLE` (``fwsens optimize --help`` prints it).

Every problem raises :class:`fwsens.config.ConfigError` of one line naming the file, the field,
the value and what is accepted; the command exits with code 2 for it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import fwsens
from fwsens._validation import Choice, Integer, Interval, check_bool
from fwsens.analysis import metrics, validity
from fwsens.app.cli.runner import EXIT_NOT_OPTIMUM
from fwsens.app.io.config import (
    MAX_N_OUT,
    MAX_SAMPLES,
    MAX_T_END,
    ConfigError,
    Section,
    _speeds,
    maneuver_of,
    model_of,
    output_of,
    preset_values,
    read_toml,
    vehicle_of,
)
from fwsens.app.io.outputs import atomic_directory, markdown_table, naming, write_table
from fwsens.app.products import figures as plots
from fwsens.inference.optimize import (
    GRADIENTS,
    METHODS,
    FinalState,
    MetricBound,
    MetricTerm,
    Run,
    Stability,
    StateRMS,
    Tracking,
    optimize,
)
from fwsens.model.core import available_models, load_model, speed_range
from fwsens.model.inputs import Maneuver, StepSteer
from fwsens.provenance import Provenance
from fwsens.simulation.core import check_tolerances
from fwsens.solvers import AUTO, method_choices, resolve_method

# fwsens.optimize (scipy, pandas) and the figures (matplotlib) load when the command runs, not when fwsens's
# parser adds this subcommand: `fwsens --help` stays fast (tests/app/cli/test_help_and_choices.py)
if TYPE_CHECKING:
    import pandas as pd

    from fwsens.inference.optimize import MetricBound, OptimizationResult, Run
    from fwsens.provenance import Provenance

FIGURE_FORMATS = ("png", "svg", "pdf")
OBJECTIVE_KINDS = ("rms", "tracking", "final", "metric")
#: Shorthands of ``objective = "..."``: one term each (fwsens.optimize.StateRMS or FinalState).
OBJECTIVE_NAMES = ("sideslip-rms", "yaw-rate-rms", "final-sideslip")


def _shorthand(name: str) -> Any:
    return {"sideslip-rms": StateRMS("beta"), "yaw-rate-rms": StateRMS("r"), "final-sideslip": FinalState()}[name]


@dataclass(frozen=True)
class OptimizeConfig:
    """A validated optimisation file: the arguments of :func:`fwsens.optimize.optimize` and the output."""

    model: str
    params: dict[str, float]
    preset: str | None
    free: tuple[str, ...]
    start: dict[str, float] | None
    bounds: dict[str, tuple[float, float]]
    objective: tuple[Any, ...]
    runs: tuple[Run, ...]
    constraints: tuple[Any, ...]
    method: str
    gradient: str
    fixed_wheelbase: bool
    max_iter: int
    tol: float
    sim_method: str
    rtol: float
    atol: float
    out_dir: Path
    formats: tuple[str, ...]
    source: str = ""
    text: str = field(default="", repr=False)


def load_optimize_config(path: str | Path) -> OptimizeConfig:
    """Read and validate an optimisation file (a regular file of at most 4 MiB of UTF-8 TOML)."""

    path = Path(path)
    data, text = read_toml(path)
    cfg = parse_optimize_config(data, fname=str(path), base=path.parent)
    return OptimizeConfig(**{**cfg.__dict__, "text": text})


def parse_optimize_config(data: dict[str, Any], *, fname: str = "config", base: Path | None = None) -> OptimizeConfig:
    """Validate a parsed TOML document (see the module docstring)."""

    base = base or Path.cwd()
    top = Section("", data, fname)
    top.check_keys(("model", "vehicle", "optimize", "maneuver", "run", "constraints", "output"))
    model_name, model = model_of(top, data, base)  # as fwsens run: a shipped model, or a model file
    names = model.parameter_names
    _, params, preset, _ = vehicle_of(data, fname, model, "[run] speeds_kmh or [[run]] speed_kmh")

    opt = Section("[optimize]", data.get("optimize", {}), fname)
    opt.check_keys(("free", "start", "bounds", "objective", "method", "gradient", "fixed_wheelbase", "max_iter",
                    "tol"))
    if "free" not in opt.data:
        raise ConfigError(f"{opt.prefix} free is missing; accepted a non-empty list of {', '.join(names)}")
    free = opt.string_list("free", (), names)
    fixed_wheelbase = opt.value("fixed_wheelbase", _Bool(), False)
    if fixed_wheelbase and ("lf" not in free or "lr" in free):
        raise opt.fail("fixed_wheelbase", True, "true only with lf free and lr not free (lr = L - lf)",
                       f" with free = {list(free)}")
    start = None
    if "start" in opt.data:
        st = Section("[optimize] start", opt.data["start"], fname)
        st.check_keys(free)
        start = {n: st.value(n, model.parameters[names.index(n)].interval) for n in st.data}
    bounds: dict[str, tuple[float, float]] = {}
    bd = Section("[optimize] bounds", opt.data.get("bounds", {}), fname)
    bd.check_keys(free)
    for n in free:
        q = model.parameters[names.index(n)]
        if n not in bd.data:
            if q.lower is None or q.upper is None or q.lower_open:
                raise ConfigError(f"{bd.prefix} {n} is missing; accepted [lower, upper] within {q.accepted()} "
                                  "(the model's range is not a closed interval)")
            bounds[n] = (float(q.lower), float(q.upper))
            continue
        pair = bd.data[n]
        if not isinstance(pair, list) or len(pair) != 2:
            raise bd.fail(n, pair, f"[lower, upper] within {q.accepted()}", ": wrong type")
        lo, hi = (bd.value(n, _Entry(q.interval, k), None) for k in (0, 1))
        if not lo < hi:
            raise bd.fail(n, pair, "lower < upper", " is empty")
        if fixed_wheelbase and n == "lf" and hi >= params["lf"] + params["lr"]:
            raise bd.fail(n, pair, f"an upper bound below the wheelbase L = {params['lf'] + params['lr']:g} m "
                          "(lr = L - lf > 0)")
        bounds[n] = (lo, hi)
    for n, v in (start or {}).items():
        if not bounds[n][0] <= v <= bounds[n][1]:
            raise ConfigError(f"{fname}: [optimize] start {n} = {v:g} is out of range; accepted its bounds "
                              f"[{bounds[n][0]:g}, {bounds[n][1]:g}]")
    for n in free:
        if start is None or n not in start:
            v = params[n]
            if not bounds[n][0] <= v <= bounds[n][1]:
                raise ConfigError(f"{fname}: [vehicle] {n} = {v:g} (the start) is out of range; accepted its "
                                  f"bounds [{bounds[n][0]:g}, {bounds[n][1]:g}], or give [optimize] start")
    method = opt.value("method", Choice(METHODS), "SLSQP")
    gradient = opt.value("gradient", Choice(GRADIENTS), "auto")
    max_iter = opt.value("max_iter", Integer(1, 100_000), 200)
    tol = opt.value("tol", Interval(0, 1), 1e-10)
    objective = _objective(opt, model, params, fname)

    runs = _runs(data, model, speed_range(model), fname, base)
    run_sec = Section("[run]", data["run"], fname) if isinstance(data.get("run"), dict) else None
    sim = run_sec.data if run_sec is not None else {}
    sim_method = resolve_method(run_sec.value("method", Choice(method_choices()), AUTO) if run_sec else AUTO, model)
    try:
        rtol, atol = check_tolerances(sim.get("rtol", 1e-8), sim.get("atol", 1e-10))
    except ValueError as exc:
        raise ConfigError(f"{fname}: [run] {exc}") from None
    for k, t in enumerate(objective):
        if isinstance(t, MetricTerm) and t.transient:
            bad = next((r for r in runs if not _is_step(r.steer)), None)
            if bad is not None:
                raise ConfigError(f"{fname}: [optimize] objective[{k}] name = {t.name!r} is a transient metric of "
                                  f"a step steer; accepted step-steer runs, got {bad.steer.describe()}")

    cons_sec = Section("[constraints]", data.get("constraints", {}), fname)
    cons_sec.check_keys(("stability_margin",) + metrics.STEADY_METRICS)
    constraints: list[Any] = []
    if "stability_margin" in cons_sec.data:
        constraints.append(Stability(cons_sec.value("stability_margin", Interval(0, lower_open=False, unit="1/s"))))
    for name in metrics.STEADY_METRICS:
        if name in cons_sec.data:
            constraints.append(_metric_bound(Section(f"[constraints] {name}", cons_sec.data[name], fname), name,
                                             speed_range(model)))
    if constraints and method not in ("SLSQP", "trust-constr"):
        raise opt.fail("method", method, "'SLSQP' or 'trust-constr' with [constraints]", " handles bounds only")

    out_dir, formats = output_of(data, fname, base, "out-optimize", ("csv",) + FIGURE_FORMATS, ("csv", "png"))
    return OptimizeConfig(model_name, params, preset, free, start, bounds, objective, runs, tuple(constraints),
                          method, gradient, fixed_wheelbase, max_iter, tol, sim_method, rtol, atol, out_dir, formats,
                          fname)


@dataclass(frozen=True)
class _Bool:
    def __str__(self) -> str:
        return "true or false"

    def check(self, value: Any, what: str) -> bool:
        return check_bool(value, what)


@dataclass(frozen=True)
class _Entry:
    """Entry ``k`` of a list, checked by ``inner`` and named ``key[k]``."""

    inner: Interval
    k: int

    def __str__(self) -> str:
        return str(self.inner)

    def check(self, value: Any, what: str) -> float:
        return self.inner.check(value[self.k], f"{what}[{self.k}]")


def _is_step(steer: Maneuver) -> bool:
    return isinstance(steer, StepSteer)


def _objective(opt: Section, model: Any, params: dict[str, float], fname: str) -> tuple[Any, ...]:
    raw = opt.data.get("objective", "sideslip-rms")
    if isinstance(raw, str):
        if raw not in OBJECTIVE_NAMES:
            raise opt.fail("objective", raw, f"{Choice(OBJECTIVE_NAMES)} or [[optimize.objective]] tables",
                           " is unknown")
        return (_shorthand(raw),)
    if not isinstance(raw, list) or not raw:
        raise opt.fail("objective", raw, f"{Choice(OBJECTIVE_NAMES)} or [[optimize.objective]] tables",
                       ": wrong type")
    terms: list[Any] = []
    states = Choice(model.state_names)
    for k, entry in enumerate(raw):
        sec = Section(f"[optimize] objective[{k}]", entry, fname)
        kind = sec.value("kind", Choice(OBJECTIVE_KINDS))
        weight = sec.value("weight", Interval(0), 1.0)
        if kind == "rms":
            sec.check_keys(("kind", "state", "weight"))
            terms.append(StateRMS(sec.value("state", states, "beta"), weight))
        elif kind == "final":
            sec.check_keys(("kind", "state", "weight"))
            terms.append(FinalState(sec.value("state", states, "beta"), weight))
        elif kind == "metric":
            sec.check_keys(("kind", "name", "target", "square", "state", "weight"))
            name = sec.value("name", Choice(metrics.STEADY_METRICS + ("response_time", "peak_response_time",
                                                                      "peak_value", "overshoot")))
            target = sec.value("target", Interval(), None)
            terms.append(MetricTerm(name, target, sec.value("square", _Bool(), False), sec.value("state", states, "r"),
                                    weight))
        else:
            sec.check_keys(("kind", "state", "weight", "reference", "reference_model", "reference_times",
                            "reference_values"))
            terms.append(Tracking(_reference(sec, model, params, fname), sec.value("state", states, "r"), weight))
    return tuple(terms)


def _reference(sec: Section, model: Any, params: dict[str, float], fname: str) -> Any:
    if "reference_times" in sec.data or "reference_values" in sec.data:
        if "reference" in sec.data or "reference_model" in sec.data:
            raise sec.fail("reference", sec.data.get("reference"), "either reference (a vehicle) or "
                           "reference_times and reference_values (a table)", " given with a table")
        times = sec.data.get("reference_times")
        values = sec.data.get("reference_values")
        try:
            t = Interval(0, lower_open=False, unit="s").check_array(times, "reference_times")
            v = Interval().check_array(values, "reference_values")
        except ValueError as exc:
            raise sec.error(exc) from None
        if t.ndim != 1 or t.size < 2 or t.shape != v.shape or np.any(np.diff(t) <= 0):
            raise sec.fail("reference_times", times, "at least 2 increasing times and as many reference_values",
                           ": wrong shape")
        return (t, v)
    other = model
    if "reference_model" in sec.data:
        other = load_model(sec.value("reference_model", Choice(available_models())))
        if other.state_names != model.state_names:
            raise sec.fail("reference_model", other.name, f"a model with states {', '.join(model.state_names)}",
                           f" has states {', '.join(other.state_names)}")
    ref = Section(f"{sec.where} reference", sec.data.get("reference", {}), fname)
    ref.check_keys(("preset",) + other.parameter_names)
    values = {k: v for k, v in params.items() if k in other.parameter_names} if other is model else dict(other.nominal)
    if "preset" in ref.data:
        try:
            values.update(preset_values(ref.data["preset"], other.parameter_names))
        except ValueError as exc:
            raise ref.error(exc) from None
    for q in other.parameters:
        if q.name in ref.data:
            values[q.name] = ref.value(q.name, q.interval)
    return values if other is model else (other, values)


def _metric_bound(sec: Section, name: str, speed: Interval) -> MetricBound:
    sec.check_keys(("lower", "upper", "speeds_kmh"))
    lo = sec.value("lower", Interval(), None)
    hi = sec.value("upper", Interval(), None)
    if lo is None and hi is None:
        raise ConfigError(f"{sec.prefix}: no bound; accepted lower, upper or both")
    if lo is not None and hi is not None and not lo < hi:
        raise sec.fail("upper", hi, f"a value above lower = {lo:g}")
    speeds = _speeds(sec, speed) if "speeds_kmh" in sec.data else None
    return MetricBound(name, lo, hi, speeds)


def _runs(data: dict[str, Any], model: Any, speed: Interval, fname: str, base: Path) -> tuple[Run, ...]:
    raw = data.get("run", {})
    t_range = Interval(0, MAX_T_END, upper_open=False, unit="s")
    n_range = Integer(2, MAX_N_OUT)
    if isinstance(raw, list):  # [[run]] tables
        if not raw:
            raise ConfigError(f"{fname}: [[run]] is empty; accepted at least one run")
        runs = []
        for k, entry in enumerate(raw):
            sec = Section(f"[[run]] {k}", entry, fname)
            sec.check_keys(("speed_kmh", "weight", "t_end", "n_out", "maneuver"))
            msec = Section(f"[[run]] {k} maneuver", entry.get("maneuver", data.get("maneuver", {})), fname)
            runs.append(Run(sec.value("speed_kmh", speed), maneuver_of(msec, base), sec.value("t_end", t_range, 3.0),
                            sec.value("n_out", n_range, 301), sec.value("weight", Interval(0), 1.0)))
        samples = sum(r.n_out for r in runs)
    else:
        sec = Section("[run]", raw, fname)
        sec.check_keys(("speeds_kmh", "weights", "t_end", "n_out", "method", "rtol", "atol"))
        speeds = _speeds(sec, speed)
        t_end = sec.value("t_end", t_range, 3.0)
        n_out = sec.value("n_out", n_range, 301)
        weights = sec.data.get("weights", [1.0] * len(speeds))
        if not isinstance(weights, list) or len(weights) != len(speeds):
            raise sec.fail("weights", weights, f"a list of {len(speeds)} weights in (0, inf), one per speed",
                           ": wrong length")
        try:
            w = [Interval(0).check(x, f"weights[{k}]") for k, x in enumerate(weights)]
        except ValueError as exc:
            raise sec.error(exc) from None
        man = maneuver_of(Section("[maneuver]", data.get("maneuver", {}), fname), base)
        runs = [Run(v, man, t_end, n_out, wk) for v, wk in zip(speeds, w)]
        samples = n_out * len(runs)
    if samples > MAX_SAMPLES:
        raise ConfigError(f"{fname}: [run] n_out x runs = {samples} samples; accepted at most {MAX_SAMPLES}")
    return tuple(runs)


# ---- the command -------------------------------------------------------------------------------------------
def execute(cfg: OptimizeConfig) -> OptimizationResult:
    """Run the optimisation of a validated configuration."""
    return optimize(cfg.model, free=cfg.free, objective=cfg.objective, runs=cfg.runs, bounds=cfg.bounds,
                    constraints=cfg.constraints, start=cfg.start, params=cfg.params, method=cfg.method,
                    gradient=cfg.gradient, fixed_wheelbase=cfg.fixed_wheelbase, max_iter=cfg.max_iter, tol=cfg.tol,
                    sim_method=cfg.sim_method, rtol=cfg.rtol, atol=cfg.atol)


def provenance(cfg: OptimizeConfig, res: OptimizationResult) -> Provenance:
    """Header lines of every file: version, file, model, method, objective, result; warnings where the optimiser
    did not converge, the result violates a constraint (whatever scipy's message says), or a baseline or optimum
    run leaves the model's range of validity."""

    warnings = [] if res.success else [f"the optimiser did not converge: {res.message}"]
    kkt = res.kkt()
    if not kkt["feasible"]:
        warnings.append(f"constraint violated at the result, which is therefore not an optimum: {_violation(kkt)}")
    for which, results in (("baseline", res.baseline), ("optimum", res.optimum)):
        for r in results:
            found = validity.excursions(r) if r is not None else []
            if r is not None and found:
                warnings.append(f"the {which} at {r.speed_kmh:g} km/h leaves the model's range of validity: "
                                f"{validity.summary(found)}")
    terms = " + ".join(f"{t.weight:g} x {t.describe()}" for t in cfg.objective)
    return Provenance(
        f"fwsens {fwsens.__version__} optimize of {Path(cfg.source).name}: model {cfg.model}, {res.method} with "
        f"gradient {res.gradient_method}, simulations {cfg.sim_method} (rtol {cfg.rtol:g}, atol {cfg.atol:g})",
        (f"objective: sum over runs of weight x ({terms})",
         "runs: " + "; ".join(f"{r.weight:g} x {r.label()}, 0-{r.t_end:g} s, {r.n_out} outputs" for r in cfg.runs),
         "vehicle at the start: " + ", ".join(f"{k}={v:g}" for k, v in res.baseline_params.items())
         + (f" (preset {cfg.preset}, free variables at [optimize] start)" if cfg.preset else ""),
         f"result: {res.message} after {res.iterations} iterations and {res.solves} model solves",
         "units: SI (rad, rad/s, s, design variables in their model units)"),
        tuple(warnings))


def _violation(kkt: dict[str, Any]) -> str:
    """The violated rows of :meth:`~fwsens.optimize.OptimizationResult.kkt`, worst first, in one clause."""
    rows = ", ".join(f"{n} (slack {s:.4g})" for n, s in zip(kkt["violated"], kkt["violations"]))
    n = len(kkt["violated"])
    return (f"{n} constraint row{'s' if n > 1 else ''} violated, worst {kkt['worst']} by "
            f"{kkt['max_violation']:.3g} of its scale: {rows}")


def tables(res: OptimizationResult) -> dict[str, pd.DataFrame]:
    """The result's tidy tables by file name (without extension)."""
    import pandas as pd
    model = res.model
    units = {q.name: q.unit for q in model.parameters}
    optimum = pd.DataFrame({"variable": list(res.free), "unit": [units[n] for n in res.free],
                            "start": [res.start[n] for n in res.free], "optimum": [res.x[n] for n in res.free],
                            "lower": [b[0] for b in res.bounds], "upper": [b[1] for b in res.bounds],
                            "gradient": res.gradient})
    rows = []
    for k, run in enumerate(res.runs):
        for which, results in (("baseline", res.baseline), ("optimum", res.optimum)):
            r = results[k]
            if r is None:
                continue
            for i, s in enumerate(model.state_names):
                rows.append(pd.DataFrame({"run": k, "speed_kmh": run.speed_kmh, "vehicle": which, "t": r.t,
                                          "state": s, "value": r.states[:, i]}))
    responses = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(
        columns=["run", "speed_kmh", "vehicle", "t", "state", "value"])
    return {"history": res.history, "optimum": optimum, "sensitivities": res.sensitivities,
            "constraints": res.constraints, "responses": responses}


def write_outputs(cfg: OptimizeConfig, res: OptimizationResult, directory: Path) -> list[str]:
    """Write the tables, figures, the configuration and ``summary.md`` into ``directory`` (new and empty)."""

    prov = provenance(cfg, res)
    written = []
    for name, frame in tables(res).items():
        write_table(directory / f"{name}.csv", frame, prov.lines())
        written.append(f"{name}.csv")
    figure_formats = [f for f in cfg.formats if f in FIGURE_FORMATS]
    if figure_formats:
        (directory / "figures").mkdir()
        for fmt in figure_formats:
            for name, fig in (("convergence", convergence_figure(res, prov)),
                              ("responses", responses_figure(res, prov))):
                plots.save(fig, directory / "figures" / f"{name}.{fmt}", fmt)
                written.append(f"figures/{name}.{fmt}")
    with naming(directory / "optimize.toml"):
        (directory / "optimize.toml").write_text(cfg.text)
    with naming(directory / "summary.md"):
        (directory / "summary.md").write_text(summary_markdown(cfg, res, prov, written))
    return written + ["optimize.toml", "summary.md"]


def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)  # no pyplot: no backend or global state is touched
    return fig


def convergence_figure(res: OptimizationResult, prov: Provenance) -> Any:
    """Objective and gradient norm per iteration."""
    h = res.history
    fig = _figure(8, 3.6)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(h.iteration, h.objective, "o-")
    ax1.set_xlabel("iteration")
    ax1.set_ylabel("objective J")
    ax2.semilogy(h.iteration, np.maximum(h.gradient_norm, np.finfo(float).tiny), "o-")
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("|dJ/dx| x bound width")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{res.model.name}: convergence ({res.method}, gradient {res.gradient_method})", fontsize=10)
    return fig


def responses_figure(res: OptimizationResult, prov: Provenance) -> Any:
    """Baseline vs optimum states of every run (degrees and deg/s)."""
    model = res.model
    n = len(res.runs)
    fig = _figure(4 * model.n_z, 2.4 * n + 0.6)
    axes = np.atleast_2d(fig.subplots(n, model.n_z, squeeze=False))
    units = {"rad": "deg", "rad/s": "deg/s"}
    for k, run in enumerate(res.runs):
        for i, q in enumerate(model.states):
            ax = axes[k, i]
            factor = 180 / math.pi if q.unit in units else 1.0
            for which, results, style in (("baseline", res.baseline, "--"), ("optimum", res.optimum, "-")):
                r = results[k]
                if r is not None:
                    ax.plot(r.t, r.states[:, i] * factor, style, label=which)
            ax.set_ylabel(f"{q.name} [{units.get(q.unit, q.unit)}]")
            ax.set_title(f"{run.speed_kmh:g} km/h", fontsize=9)
            ax.grid(True, alpha=0.3)
            if k == n - 1:
                ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{model.name}: baseline vs optimum", fontsize=10)
    return fig


def summary_markdown(cfg: OptimizeConfig, res: OptimizationResult, prov: Provenance, files: list[str]) -> str:
    """``summary.md``: the problem, the optimum, the active constraints, the sensitivities, the files."""
    kkt = res.kkt()
    lines = [f"# fwsens optimize: {Path(cfg.source).name}", ""] + [f"- {line}" for line in prov.lines()] + [""]
    lines += ["## Optimum", ""] + markdown_table(
        ["variable", "unit", "start", "optimum", "lower", "upper", "dJ/dx"],
        [[r.variable, r.unit, f"{r.start:.6g}", f"{r.optimum:.6g}", f"{r.lower:.6g}", f"{r.upper:.6g}",
          f"{r.gradient:.4g}"] for _, r in tables(res)["optimum"].iterrows()]).splitlines()
    change = (res.objective / res.objective_start - 1) * 100 if res.objective_start else math.nan
    lines += ["", f"Objective {res.objective_start:.6g} -> {res.objective:.6g} ({change:+.1f} %), "
              f"{res.iterations} iterations, {res.solves} model solves; {res.message}."]
    if kkt["feasible"]:
        lines.append(f"First-order optimality (computed here): remaining decrease {kkt['relative']:.2g} of J; "
                     f"active: {', '.join(kkt['active']) or 'none'}.")
    else:
        lines.append(f"**Infeasible: not an optimum** (computed here): {_violation(kkt)}. With the active bounds and "
                     f"satisfied constraints ({', '.join(kkt['active']) or 'none'}) a first-order decrease of "
                     f"{kkt['relative']:.2g} of J remains.")
    lines.append("")
    if len(res.constraints):
        where = "optimum" if kkt["feasible"] else "result"
        lines += [f"## Constraints at the {where}", ""] + markdown_table(
            ["constraint", "speed [km/h]", "value", "lower", "upper", "slack"],
            [[r["name"], f"{r.speed_kmh:g}", f"{r.value:.6g}", f"{r.lower:.6g}", f"{r.upper:.6g}", f"{r.slack:.3g}"]
             for _, r in res.constraints.iterrows()]).splitlines() + [""]
    lines += ["## Sensitivities of the objective at the optimum", ""] + markdown_table(
        ["design variable", "unit", "value", "dJ/db", "J change for +1 %"],
        [[r.parameter, r.unit, f"{r.value:.6g}", f"{r.dJ_db:.4g}", f"{r.normalized:.4g}"]
         for _, r in res.sensitivities.iterrows()]).splitlines()
    lines += ["", "## Files", ""] + [f"- `{f}`" for f in files + ["optimize.toml", "summary.md"]]
    return "\n".join(lines) + "\n"



def cmd_optimize(args: argparse.Namespace) -> int:
    """``fwsens optimize CONFIG``: validate, optimise, write the output directory atomically; 0 for an optimum,
    :data:`~fwsens.app.cli.runner.EXIT_NOT_OPTIMUM` for a result that is not one (written all the same).

    Bad input raises :class:`~fwsens.config.ConfigError` (``fwsens.cli.main`` exits 2 with its one line).
    """

    if args.out == "":
        raise ValueError("--out '' is empty; accepted a directory name")
    cfg = load_optimize_config(args.config)
    out_dir = cfg.out_dir if args.out is None else Path(args.out)
    t0 = time.perf_counter()
    with atomic_directory(out_dir, force=args.force, run=f"fwsens optimize {Path(args.config).name}") as tmp:
        res = execute(cfg)
        files = write_outputs(cfg, res, tmp)
    for w in provenance(cfg, res).warnings:
        print(f"fwsens: warning: {w}", file=sys.stderr)
    if not args.quiet:
        xs = ", ".join(f"{n} = {v:.6g}" for n, v in res.x.items())
        print(f"fwsens optimize: {xs}; J {res.objective_start:.6g} -> {res.objective:.6g} in {res.iterations} "
              f"iterations, {res.solves} solves; wrote {len(files)} files to {out_dir}/ in "
              f"{time.perf_counter() - t0:.1f} s")
    optimum = res.success and res.kkt()["feasible"]
    if not optimum:
        print(f"fwsens optimize: not an optimum (exit status {EXIT_NOT_OPTIMUM}); the files hold the last point",
              file=sys.stderr)
    return 0 if optimum else EXIT_NOT_OPTIMUM
