"""``fwsens run CONFIG``: your vehicle, manoeuvre and speeds; tidy tables, NetCDF, Parquet, figures.

:func:`execute` computes from a validated :class:`fwsens.config.RunConfig`;
:func:`write_outputs` writes the requested formats into a directory.
Outputs carry no timestamps: the same configuration gives identical files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import fwsens
from fwsens import analysis, plots
from fwsens.config import RunConfig
from fwsens.maneuvers import StepSteer
from fwsens.models import Model, load_model
from fwsens.outputs import write_csv
from fwsens.simulation import Result, simulate
from fwsens.units import kmh_to_ms

Progress = Callable[[str], None]


@dataclass(frozen=True)
class RunOutcome:
    config: RunConfig
    model: Model
    results: dict[float, Result]
    rankings: list[dict[str, Any]]
    metrics: list[dict[str, Any]]
    warnings: list[str] = field(default_factory=list)
    unstable: tuple[float, ...] = ()


def stability(model: Model, params: dict[str, float], speed_kmh: float) -> float:
    """Largest real part of the eigenvalues of A at rest [1/s]; >= 0 means not asymptotically stable."""
    return float(np.max(np.linalg.eigvals(model.A(params, kmh_to_ms(speed_kmh))).real))


def _metric_rows(model: Model, res: Result, step: bool, warnings: list[str]) -> list[dict[str, Any]]:
    """Metrics with their derivatives; a metric that cannot be computed is skipped with a warning."""
    from fwsens import metrics

    rows = []
    found: dict[str, Any] = {}
    if model.linear and {"lf", "lr"} <= set(model.parameter_names):
        try:
            found |= metrics.steady_state_metrics(model, res.params, res.speed_kmh)
            if step:
                found |= metrics.transient_metrics(res)
        except ValueError as exc:
            warnings.append(f"metrics at {res.speed_kmh:g} km/h skipped: {exc}")
    for name, m in found.items():
        for j, p in enumerate(model.parameter_names):
            rows.append({"speed_kmh": res.speed_kmh, "metric": name, "value": float(m.value), "unit": m.unit,
                         "parameter": p, "derivative": float(m.gradient[j])})
    return rows


def execute(cfg: RunConfig, progress: Progress | None = None) -> RunOutcome:
    """Simulate every speed and compute rankings and metrics (with their sensitivities)."""
    model = load_model(cfg.model)
    results, warnings, unstable = {}, [], []
    rankings: list[dict[str, Any]] = []
    metric_rows: list[dict[str, Any]] = []
    selected = [model.parameter_names.index(n) for n in cfg.design_variables]
    step = isinstance(cfg.maneuver, StepSteer) and cfg.maneuver.t0 == 0 and cfg.maneuver.rate_deg_s is None
    for v in cfg.speeds_kmh:
        lam = stability(model, cfg.params, v)
        if lam >= 0:
            unstable.append(v)
            warnings.append(f"the vehicle is unstable at {v:g} km/h (largest eigenvalue real part {lam:+.4g} 1/s);"
                            " results computed anyway")
        res = simulate(model, cfg.params, speed_kmh=v, steer=cfg.maneuver, t=cfg.t_end, n_out=cfg.n_out,
                       method=cfg.method, rtol=cfg.rtol, atol=cfg.atol)
        results[v] = res
        norm = res.normalized(0.01)[:, :, selected]
        names = [model.parameter_names[j] for j in selected]
        for i, state in enumerate(model.state_names):
            for crit in analysis.CRITERIA:
                for item in analysis.rank(res.t, norm[:, i, :], names, crit):
                    rankings.append({"speed_kmh": v, "state": state, "criterion": crit, "rank": item.rank,
                                     "parameter": item.parameter, "value": item.value})
        if v not in unstable:
            metric_rows += _metric_rows(model, res, step, warnings)
        if progress:
            progress(f"{v:g} km/h")
    return RunOutcome(cfg, model, results, rankings, metric_rows, warnings, tuple(unstable))


def provenance(out: RunOutcome) -> list[str]:
    c = out.config
    lines = [f"fwsens {fwsens.__version__} run of {Path(c.source).name}: model {c.model}, method {c.method}, "
             f"rtol {c.rtol:g}, atol {c.atol:g}",
             "vehicle: " + ", ".join(f"{k}={v:g}" for k, v in c.params.items())
             + (f" (preset {c.preset})" if c.preset else ""),
             f"manoeuvre: {c.maneuver.describe()}",
             "units: SI (rad, rad/s, kg, kg m^2, N/rad, m, s)"]
    return lines + [f"WARNING: {w}" for w in out.warnings]


def _tidy_states(out: RunOutcome) -> tuple[list[str], list[list[Any]]]:
    rows = []
    for v, r in out.results.items():
        for i, s in enumerate(out.model.state_names):
            rows += [[v, float(t), s, float(x)] for t, x in zip(r.t, r.states[:, i])]
    return ["speed_kmh", "t", "state", "value"], rows


def _tidy_sensitivities(out: RunOutcome) -> tuple[list[str], list[list[Any]]]:
    rows = []
    m = out.model
    for v, r in out.results.items():
        S, N = r.sensitivities, r.normalized(0.01)
        for i, s in enumerate(m.state_names):
            for j, p in enumerate(m.parameter_names):
                rows += [[v, float(t), s, p, float(a), float(b)] for t, a, b in zip(r.t, S[:, i, j], N[:, i, j])]
    return ["speed_kmh", "t", "state", "parameter", "sensitivity", "normalized"], rows


RANK_COLS = ["speed_kmh", "state", "criterion", "rank", "parameter", "value"]
METRIC_COLS = ["speed_kmh", "metric", "value", "unit", "parameter", "derivative"]


def _tables(out: RunOutcome) -> dict[str, tuple[list[str], list[list[Any]]]]:
    return {
        "states": _tidy_states(out),
        "sensitivities": _tidy_sensitivities(out),
        "rankings": (RANK_COLS, [[r[c] for c in RANK_COLS] for r in out.rankings]),
        "metrics": (METRIC_COLS, [[r[c] for c in METRIC_COLS] for r in out.metrics]),
    }


def planned_steps(cfg: RunConfig) -> int:
    """Progress steps of a run: one per speed, one per figure (as :func:`_figures` draws them)."""
    draws = any(f in cfg.formats for f in ("png", "svg", "pdf"))
    n_z = load_model(cfg.model).n_z
    return len(cfg.speeds_kmh) + (n_z * (1 + len(cfg.design_variables) + len(cfg.speeds_kmh)) if draws else 0)


def _figures(out: RunOutcome) -> list[plots.FigureSpec]:
    m, res = out.model, out.results
    speeds = list(res)
    lo, hi = min(speeds), max(speeds)
    t = next(iter(res.values())).t
    specs, n = [], 1
    for i, q in enumerate(m.states):
        unit, k = plots.edge_unit(q.unit)
        curves = {f"{v:g} km/h": (r.states[:, i] * k, plots.speed_color(v, lo, hi)) for v, r in res.items()}
        specs.append(plots.FigureSpec(n, q.name, f"{q.description} ({q.name})", f"{q.name} [{unit}]", t, curves,
                                      "speed", q.name))
        n += 1
    for name in out.config.design_variables:
        j = m.parameter_names.index(name)
        for i, q in enumerate(m.states):
            unit, k = plots.edge_unit(q.unit)
            curves = {f"{v:g} km/h": (r.sensitivities[:, i, j] * k, plots.speed_color(v, lo, hi))
                      for v, r in res.items()}
            specs.append(plots.FigureSpec(n, f"d{q.name}_d{name}", f"sensitivity d{q.name}/d{name}",
                                          f"d{q.name}/d{name} [{unit} / ({m.parameters[j].unit})]", t, curves,
                                          "speed", f"d{q.name}/d{name}"))
            n += 1
    for v, r in res.items():
        norm = r.normalized(0.01)
        for i, q in enumerate(m.states):
            unit, k = plots.edge_unit(q.unit)
            curves = {p: (norm[:, i, m.parameter_names.index(p)] * k, plots.parameter_color(m.parameter_names.index(p)))
                      for p in out.config.design_variables}
            specs.append(plots.FigureSpec(n, f"normalized_{q.name}_{v:g}kmh", f"0.01 b_j d{q.name}/db_j at {v:g} km/h",
                                          f"change of {q.name} per +1% of b_j [{unit}]", t, curves,
                                          "design variable", f"norm. {q.name}, {v:g} km/h"))
            n += 1
    return specs


def write_outputs(out: RunOutcome, directory: Path, progress: Progress | None = None) -> list[str]:
    """Write every requested format into ``directory`` (new and empty); returns the file names."""
    cfg = out.config
    comments = provenance(out)
    written = []
    tables = _tables(out)
    if "csv" in cfg.formats:
        for name, (header, rows) in tables.items():
            write_csv(directory / f"{name}.csv", header, rows, comments)
            written.append(f"{name}.csv")
    if "parquet" in cfg.formats:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ValueError("[output] formats: 'parquet' needs pyarrow (pip install 'fwsens[parquet]')") from None
        import pandas as pd

        for name, (header, rows) in tables.items():
            df = pd.DataFrame(rows, columns=header)
            df.attrs = {"provenance": "\n".join(comments)}
            df.to_parquet(directory / f"{name}.parquet", index=False)
            written.append(f"{name}.parquet")
    if "netcdf" in cfg.formats:
        from fwsens.datasets import to_dataset

        ds = to_dataset(list(out.results.values()), {"provenance": "\n".join(comments)})
        ds.to_netcdf(directory / "results.nc", engine="scipy")
        written.append("results.nc")
    figure_formats = [f for f in cfg.formats if f in ("png", "svg", "pdf")]
    if figure_formats:
        figdir = directory / "figures"
        figdir.mkdir()
        suptitle = "WARNING: " + "; ".join(out.warnings) if out.warnings else None
        for spec in _figures(out):
            fig = plots.render(spec, suptitle)
            for fmt in figure_formats:
                plots.save(fig, figdir / f"{spec.filename}.{fmt}", fmt)
                written.append(f"figures/{spec.filename}.{fmt}")
            if progress:
                progress(spec.filename)
    (directory / "run.toml").write_text(_config_text(cfg))
    (directory / "summary.txt").write_text("\n".join(comments + [""] + summary_lines(out)) + "\n")
    return written + ["run.toml", "summary.txt"]


def _config_text(cfg: RunConfig) -> str:
    src = Path(cfg.source)
    return src.read_text() if src.is_file() else ""


def summary_rows(out: RunOutcome) -> list[list[str]]:
    """One row per speed: stability, steady-state gain, understeer gradient, dominant design variables."""
    rows = []
    metric = {(r["speed_kmh"], r["metric"]): r["value"] for r in out.metrics}
    for v in out.results:
        tops = []
        for state in out.model.state_names:
            (top,) = [r for r in out.rankings if r["speed_kmh"] == v and r["state"] == state
                      and r["criterion"] == "peak" and r["rank"] == 1]
            tops.append(f"{state}: {top['parameter']}")
        gain = metric.get((v, "yaw_rate_gain"))
        kus = metric.get((v, "understeer_gradient"))
        rows.append([f"{v:g}", "UNSTABLE" if v in out.unstable else "stable",
                     "-" if gain is None else f"{gain:.4g}", "-" if kus is None else f"{kus * 1e3:.4g}",
                     ", ".join(tops)])
    return rows


SUMMARY_HEADER = ["speed [km/h]", "stability", "r/delta [1/s]", "K_us [mrad/(m/s^2)]", "dominant (peak, 1%)"]


def summary_lines(out: RunOutcome) -> list[str]:
    rows = [SUMMARY_HEADER] + summary_rows(out)
    widths = [max(len(r[k]) for r in rows) for k in range(len(SUMMARY_HEADER))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
