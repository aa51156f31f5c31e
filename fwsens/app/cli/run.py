"""``fwsens run CONFIG``: your vehicle, manoeuvre and speeds; tidy tables, NetCDF, Parquet, figures.

:func:`execute` computes from a validated :class:`fwsens.config.RunConfig`: the
runs and, once, every product (:mod:`fwsens.products`) in a :class:`RunOutcome`;
:func:`write_outputs` only writes the requested formats of those products into a
directory. Outputs carry no timestamps: the same configuration gives identical files.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

import fwsens
from fwsens.analysis import validity
from fwsens.app.cli.runner import out_path, reported_warnings
from fwsens.app.io.config import RunConfig, load_config
from fwsens.app.io.outputs import atomic_directory, naming, text_table, write_parquet, write_table
from fwsens.app.products import figures as plots
from fwsens.app.products import tables as products
from fwsens.errors import FwsensWarning
from fwsens.model.core import Model, load_model
from fwsens.model.inputs import StepSteer
from fwsens.provenance import Provenance
from fwsens.simulation.core import Result, simulate
from fwsens.simulation.results import to_dataset
from fwsens.solvers import AUTO

Progress = Callable[[str], None]


@dataclass(frozen=True, eq=False)
class RunOutcome:
    """A finished run: the results by speed and every product written from them.

    ``states``, ``sensitivities``, ``outputs`` (the model's outputs such as the lateral
    acceleration, with their sensitivities), ``rankings`` and ``metrics`` are tidy tables
    (:mod:`fwsens.products`); ``figures`` the figure specifications; ``warnings``
    what went wrong (also in ``provenance``); ``unstable`` the speeds where the
    vehicle is not asymptotically stable.
    """

    config: RunConfig
    model: Model
    results: dict[float, Result]
    states: pd.DataFrame
    sensitivities: pd.DataFrame
    rankings: pd.DataFrame
    metrics: pd.DataFrame
    figures: tuple[plots.FigureSpec, ...]
    provenance: Provenance
    warnings: tuple[str, ...] = ()
    unstable: tuple[float, ...] = ()
    outputs: pd.DataFrame | None = None
    ratings: dict[float, Any] = field(default_factory=dict)  # FMVSS 126 by speed (products.fmvss126_of)

    @property
    def tables(self) -> dict[str, pd.DataFrame]:
        """The tidy tables by file name (without extension), in the order they are written."""
        tables = {"states": self.states, "sensitivities": self.sensitivities}
        if self.outputs is not None and not self.outputs.empty:
            tables["outputs"] = self.outputs
        return tables | {"rankings": self.rankings, "metrics": self.metrics}


def stability(model: Model, params: dict[str, float], speed_kmh: float, z: Any = None, delta: Any = None) -> float:
    """Largest real part of the eigenvalues of A [1/s] at rest, or at the state ``z`` and input ``delta`` (a
    nonlinear model's operating point); >= 0 means not asymptotically stable there."""
    return float(np.max(np.linalg.eigvals(model.A(params, speed_kmh=speed_kmh, z=z, delta=delta)).real))


def execute(cfg: RunConfig, progress: Progress | None = None) -> RunOutcome:
    """Simulate every speed, then compute every product (rankings, metrics with their sensitivities, figures)."""
    model = load_model(cfg.model)
    results: dict[float, Result] = {}
    unstable: list[float] = []
    warn: dict[float, list[str]] = {}
    step = isinstance(cfg.maneuver, StepSteer) and cfg.maneuver.t0 == 0 and cfg.maneuver.rate_deg_s is None
    first = [f"[vehicle] {line}; results computed anyway" for line in model.implausible(cfg.params)]
    for v in cfg.speeds_kmh:
        with warnings.catch_warnings():  # what the API warns about (unstable, implausible), this command words
            warnings.simplefilter("ignore", FwsensWarning)  # itself below, per speed and with the operating point
            results[v] = simulate(model, cfg.params, speed_kmh=v, steer=cfg.maneuver, t=cfg.t_end, n_out=cfg.n_out,
                                  method=cfg.method, rtol=cfg.rtol, atol=cfg.atol)
        warn[v] = []
        if model.linear:
            lam, where = stability(model, cfg.params, v), ""
        else:  # at the operating point the run reached (its last state and input), not at rest
            res = results[v]
            lam = stability(model, cfg.params, v, z=res.states[-1], delta=cfg.maneuver(res.t[-1:]))
            where = f" at the operating point reached at t = {res.t[-1]:g} s"
        if lam >= 0:
            unstable.append(v)
            warn[v].append(f"the vehicle is unstable at {v:g} km/h{where} (largest eigenvalue real part {lam:+.4g} "
                           "1/s); results computed anyway")
        found = validity.excursions(results[v])
        if found:
            warn[v].append(f"{v:g} km/h leaves the model's range of validity: {validity.summary(found)}; "
                           "results computed anyway")
        if progress:
            progress(f"{v:g} km/h")
    ratings = {v: products.fmvss126_of(r) for v, r in results.items()}  # for metrics.csv and the summary
    metrics, skipped = products.metrics(results, step=step, skip=unstable, ratings=ratings)
    lines = tuple(first + [w for v in results for w in warn.get(v, []) + skipped.get(v, [])])
    return RunOutcome(cfg, model, results,
                      states=products.states_table(results),
                      sensitivities=products.sensitivities_table(results),
                      rankings=products.rankings(results, cfg.design_variables),
                      metrics=metrics,
                      figures=tuple(_figure_specs(results, cfg.design_variables)),
                      provenance=provenance(cfg, lines),
                      warnings=lines, unstable=tuple(unstable),
                      outputs=products.outputs_table(results), ratings=ratings)


def provenance(cfg: RunConfig, warnings: Sequence[str] = ()) -> Provenance:
    """Header of a run's files: version, configuration file, model, method, vehicle, manoeuvre, warnings."""
    return Provenance(
        f"fwsens {fwsens.__version__} run of {Path(cfg.source).name}: model {cfg.model}, method {_method(cfg)}, "
        f"rtol {cfg.rtol:g}, atol {cfg.atol:g}",
        ("vehicle: " + ", ".join(f"{k}={v:g}" for k, v in cfg.params.items())
         + (f" (preset {cfg.preset})" if cfg.preset else ""),
         f"manoeuvre: {cfg.maneuver.describe()}",
         f"units: SI ({', '.join(_units(cfg.model))})"),
        tuple(warnings))


def _units(model_name: str) -> list[str]:
    """The model's units of states and design variables in order of appearance (dimensionless left out), and s."""
    m = load_model(model_name)
    units = [q.unit for q in m.states + m.parameters if q.unit not in ("", "-")] + ["s"]
    return list(dict.fromkeys(units))


def _method(cfg: RunConfig) -> str:
    """The backend of a run, and "(auto)" when ``[run] method`` left the choice to fwsens."""
    run = cfg.raw.get("run")
    asked = run.get("method", AUTO) if isinstance(run, dict) else AUTO
    return f"{cfg.method} (auto)" if cfg.raw and asked == AUTO else cfg.method


def _figure_specs(results: dict[float, Result], design_variables: Sequence[str]) -> list[plots.FigureSpec]:
    return products.figure_specs(results, parameters=design_variables, labels=products.RUN_LABELS)


def planned_steps(cfg: RunConfig) -> int:
    """Progress steps of a run: one per speed, one per figure (as :func:`_figures` lists them)."""
    draws = any(f in cfg.formats for f in ("png", "svg", "pdf"))
    n_z = load_model(cfg.model).n_z
    return len(cfg.speeds_kmh) + (n_z * (1 + len(cfg.design_variables) + len(cfg.speeds_kmh)) if draws else 0)


def _figures(out: RunOutcome) -> tuple[plots.FigureSpec, ...]:
    return out.figures


def write_outputs(out: RunOutcome, directory: Path, progress: Progress | None = None) -> list[str]:
    """Write every requested format of the products into ``directory`` (new and empty); returns the file names."""
    cfg = out.config
    comments = out.provenance.lines()
    written = []
    if "csv" in cfg.formats:
        for name, frame in out.tables.items():
            write_table(directory / f"{name}.csv", frame, comments)
            written.append(f"{name}.csv")
    if "parquet" in cfg.formats:
        for name, frame in out.tables.items():
            write_parquet(directory / f"{name}.parquet", frame, comments)
            written.append(f"{name}.parquet")
    if "netcdf" in cfg.formats:
        ds = to_dataset(list(out.results.values()), {"provenance": out.provenance.text()})
        with naming(directory / "results.nc"):
            ds.to_netcdf(directory / "results.nc", engine="scipy")
        written.append("results.nc")
    figure_formats = [f for f in cfg.formats if f in ("png", "svg", "pdf")]
    if figure_formats:
        figdir = directory / "figures"
        figdir.mkdir()
        suptitle = "WARNING: " + "; ".join(out.warnings) if out.warnings else None
        names = plots.write_figures(out.figures, figdir, figure_formats, suptitle, progress)
        written += [f"figures/{n}" for n in names]
    with naming(directory / "run.toml"):
        (directory / "run.toml").write_text(_config_text(cfg))
    with naming(directory / "summary.txt"):
        (directory / "summary.txt").write_text("\n".join(comments + [""] + summary_lines(out)) + "\n")
    return written + ["run.toml", "summary.txt"]


def _config_text(cfg: RunConfig) -> str:
    """The configuration as it was validated (not the file re-read: it may have changed since)."""
    return cfg.text


def summary_rows(out: RunOutcome) -> list[list[str]]:
    """One row per speed: stability, steady-state gain, understeer gradient, dominant design variables."""
    rk, mt = out.rankings, out.metrics
    top = rk[(rk.criterion == "peak") & (rk["rank"] == 1)]
    dominant = {(v, s): p for v, s, p in zip(top.speed_kmh.tolist(), top.state.tolist(), top.parameter.tolist())}
    metric = {(v, m): x for v, m, x in zip(mt.speed_kmh.tolist(), mt.metric.tolist(), mt.value.tolist())}
    rows = []
    label = products.speed_labels(out.results)
    for v in out.results:
        tops = [f"{state}: {dominant[v, state]}" for state in out.model.state_names]
        gain = metric.get((v, "yaw_rate_gain"))
        kus = metric.get((v, "understeer_gradient"))
        deg_g = metric.get((v, "understeer_gradient_deg_g"))
        rows.append([label[v], "UNSTABLE" if v in out.unstable else "stable",
                     "-" if gain is None else f"{gain:.4g}", "-" if kus is None else f"{kus * 1e3:.4g}",
                     "-" if deg_g is None else f"{deg_g:.4g}", ", ".join(tops)])
    return rows


SUMMARY_HEADER = ["speed [km/h]", "stability", "r/delta [1/s]", "K_us [mrad/(m/s^2)]", "K_us [deg/g]",
                  "dominant (peak, 1%)"]


def summary_lines(out: RunOutcome) -> list[str]:
    """The summary table as aligned text (``summary.txt``), then the FMVSS 126 rating of a sine with dwell."""
    lines = text_table(SUMMARY_HEADER, summary_rows(out))
    for v in out.results:
        rated = out.ratings.get(v)
        if rated is not None and not isinstance(rated, str):
            lines += ["", f"FMVSS 126 at {v:g} km/h (the standard's limits, displacement for a gross vehicle weight "
                          "rating of at most 3,500 kg; its test conditions are the run's):"]
            lines += ["  " + line for line in rated.lines()]
    return lines


def cmd_run(args: argparse.Namespace) -> int:
    out_dir = None if args.out is None else out_path(args.out)
    cfg = load_config(args.config)
    out_dir = cfg.out_dir if out_dir is None else out_dir
    t0 = time.perf_counter()
    with tqdm(total=planned_steps(cfg), desc="fwsens run", unit="step", disable=args.quiet or None,
              leave=False) as bar:
        def progress(what: str) -> None:
            bar.set_postfix_str(what, refresh=False)
            bar.update()

        with (reported_warnings(cfg.method),
              atomic_directory(out_dir, force=args.force, run=f"fwsens run {Path(args.config).name}") as tmp):
            outcome = execute(cfg, progress)
            files = write_outputs(outcome, tmp, progress)
    for w in outcome.warnings:
        print(f"fwsens: warning: {w}", file=sys.stderr)
    if not args.quiet:
        from rich.console import Console

        Console().print(summary_table(cfg, SUMMARY_HEADER, summary_rows(outcome)))
        print(f"fwsens run: wrote {len(files)} files to {out_dir}/ in {time.perf_counter() - t0:.1f} s")
    return 0


def summary_table(cfg: Any, header: Sequence[str], rows: Sequence[Sequence[str]]) -> Any:
    """The rich table of ``fwsens run``; every text is escaped (``[km/h]`` is a unit, not rich markup)."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(f"{cfg.model}: {cfg.maneuver.describe()} (method {cfg.method})"), title_justify="left")
    for h in header:
        table.add_column(escape(h))
    for row in rows:
        table.add_row(*(escape(c) for c in row), style="bold red" if row[1] == "UNSTABLE" else None)
    return table
