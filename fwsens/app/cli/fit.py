"""``fwsens synth CONFIG`` and ``fwsens fit CONFIG``: synthetic test data, and identification with its report.

``synth.toml`` (the truth, the runs to drive, the sensors): :data:`fwsens.app.cli.texts.SYNTH_EXAMPLE`; it writes
``run-1.csv``, ``run-1.json`` (sidecar), ... , ``truth.json`` and a ready ``fit.toml``
(:data:`fwsens.app.cli.texts.FIT_EXAMPLE`) into the directory (``fwsens synth --help`` and
``fwsens fit --help`` print both).

``fwsens fit`` writes ``estimates.csv`` (estimates, standard errors, intervals), ``covariance.csv``,
``correlation.csv``, ``residuals.csv`` (measured, fitted, residual per sample), ``channels.csv`` (residual
statistics), ``identifiability.txt`` (before and after the fit), ``profiles.csv``, ``design.csv`` (the
candidates ranked, measured like the first run: its channels, noise, sample rate and duration), ``summary.md``
and the figures (measured and fitted signals with residuals per run, the correlation matrix, the profiles). When the
data cannot determine the free variables it refuses (exit 2) with the combination and what to fix.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from tqdm import tqdm

import fwsens
from fwsens._validation import Choice, Integer, Interval, Text
from fwsens.app.cli.runner import EXIT_NOT_CONVERGED, out_path, reported_warnings
from fwsens.app.io.config import ConfigError, Section, maneuver_of, model_of, output_of, read_toml, vehicle_of
from fwsens.app.io.outputs import atomic_directory, markdown_table, naming, write_table
from fwsens.inference import identify, measurements
from fwsens.inference.measurements import UNITS, DataError, Experiment, Run
from fwsens.model.core import load_model, speed_range
from fwsens.simulation.core import check_tolerances
from fwsens.solvers import AUTO, INTEGRATORS, method_choices, resolve_method

Progress = Callable[[str], None]
FIGURE_FORMATS = ("png", "svg", "pdf")
FIT_FORMATS = ("csv", *FIGURE_FORMATS)
MAX_RUNS = 1000



def _opened(path: Path, tables: tuple[str, ...],
            speed_key: str) -> tuple[dict[str, Any], str, str, Any, dict[str, float], str | None]:
    """A configuration read, its top-level keys checked (model, vehicle, output and ``tables``), its model
    loaded and its [vehicle] validated: (data, text, model name, model, design variables, preset)."""
    data, text = read_toml(path)
    top = Section("", data, str(path))
    top.check_keys(("model", "vehicle", *tables, "output"))
    model_name, model = model_of(top, data, path.parent)
    _, params, preset, _ = vehicle_of(data, str(path), model, speed_key)
    return data, text, model_name, model, params, preset


def _names(sec: Section, key: str, accepted: Sequence[str], default: Any = None) -> tuple[str, ...]:
    v = sec.data.get(key, default)
    if v is None:
        raise ConfigError(f"{sec.prefix} {key} is missing; accepted a list of {Choice(tuple(accepted))}")
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list):
        raise sec.fail(key, v, f"a list of {Choice(tuple(accepted))}", ": wrong type")
    try:
        out = tuple(Choice(tuple(accepted)).check(x, f"{key}[{k}]") for k, x in enumerate(v))
    except ValueError as exc:
        raise sec.error(exc) from None
    if len(set(out)) != len(out):
        raise sec.fail(key, v, "each entry once", ": repeated entry")
    return out


def _tables(data: dict[str, Any], key: str, fname: str) -> list[Section]:
    v = data.get(key)
    if not isinstance(v, list) or not v or not all(isinstance(x, dict) for x in v):
        raise ConfigError(f"{fname}: [[{key}]] is missing or not a list of tables; accepted one [[{key}]] table "
                          "per run")
    if len(v) > MAX_RUNS:
        raise ConfigError(f"{fname}: {len(v)} [[{key}]] tables; accepted at most {MAX_RUNS}")
    return [Section(f"[[{key}]] {k + 1}", x, fname) for k, x in enumerate(v)]


def _method(sec: Section, model: Any) -> tuple[str, float, float]:
    method = resolve_method(sec.value("method", Choice(method_choices()), AUTO), model)
    if method == "exact" and not model.linear:
        raise sec.fail("method", method, f"an integrator ({', '.join(INTEGRATORS)}) for the nonlinear model "
                       f"{model.name}", ": needs a linear model")
    if method == "fd":
        raise sec.fail("method", method, "a backend that integrates (fd differentiates another)")
    try:
        rtol, atol = check_tolerances(sec.data.get("rtol", 1e-10), sec.data.get("atol", 1e-12))
    except ValueError as exc:
        raise sec.error(exc) from None
    return method, rtol, atol


# ---- fwsens synth ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SynthConfig:
    model: str
    params: dict[str, float]
    preset: str | None
    experiments: tuple[Experiment, ...]
    labels: tuple[str, ...]
    seed: int
    method: str
    fit: dict[str, Any]
    out_dir: Path
    source: str = ""
    text: str = field(default="", repr=False)


def load_synth_config(path: str | Path) -> SynthConfig:
    """Read and validate a ``synth.toml`` (see the module docstring); every problem is one ConfigError line."""
    path = Path(path)
    data, text, model_name, model, params, preset = _opened(path, ("synth", "run", "fit"), "[[run]] speed_kmh")
    fname, base = str(path), path.parent
    syn = Section("[synth]", data.get("synth", {}), fname)
    syn.check_keys(("seed", "sample_rate_hz", "t_end", "channels", "method", "rtol", "atol"))
    seed = syn.value("seed", Integer(0, 2**63 - 1), 0)
    rate = syn.value("sample_rate_hz", Interval(0, 1e5, upper_open=False, unit="Hz"), 100.0)
    t_end = syn.value("t_end", Interval(0, 3600, upper_open=False, unit="s"), 3.0)
    if int(t_end * rate) + 1 > 2_000_000:
        raise syn.fail("t_end", t_end, "at most 2,000,000 samples per run", f" at {rate:g} Hz")
    if int(t_end * rate) + 1 < 3:
        raise syn.fail("t_end", t_end, "at least 3 samples per run", f" at {rate:g} Hz")
    method, _, _ = _method(syn, model)
    kinds = measurements.channel_kinds(model)
    ch = Section("[synth] channels", syn.data.get("channels", {"r": {"noise": 0.002}}), fname)
    if not ch.data:
        raise ConfigError(f"{fname}: [synth] channels is empty; accepted channels of {', '.join(kinds)}")
    noise: dict[str, float] = {}
    units: dict[str, str] = {}
    for given in ch.data:
        name = measurements.channel_name(model, given)
        if name is None:
            raise ConfigError(f"{fname}: [synth] channels {given!r}: model {model.name} cannot produce it; accepted "
                              f"{', '.join(kinds)} (or the aliases {', '.join(measurements.ALIASES)})")
        if name in noise:
            raise ConfigError(f"{fname}: [synth] channels {given!r}: {name} appears twice; accepted each channel once")
        sec = Section(f"[synth] channels.{given}", ch.data[given], fname)
        sec.check_keys(("noise", "unit"))
        unit = sec.value("unit", Choice(tuple(UNITS[kinds[name]])), kinds[name])
        noise[name] = sec.value("noise", Interval(0, unit=unit))
        units[name] = unit
    experiments, labels = [], []
    for k, sec in enumerate(_tables(data, "run", fname)):
        sec.check_keys(("speed_kmh", "maneuver", "label"))

        speed = sec.value("speed_kmh", speed_range(model))
        man = maneuver_of(Section(f"{sec.where} maneuver", sec.data.get("maneuver", {}), fname), base)
        label = sec.value("label", Text(), f"run-{k + 1}")
        if not label or any(c in label for c in "/\\\0") or label.startswith("."):
            raise sec.fail("label", label, "a file name without /, \\ or a leading dot")
        experiments.append(Experiment.planned(speed, man, t_end=t_end, sample_rate_hz=rate, noise=noise, units=units,
                                              source=f"{label}: {speed:g} km/h, {man.describe()}"))
        labels.append(label)
    if len(set(labels)) != len(labels):
        raise ConfigError(f"{fname}: [[run]] label: {labels!r} repeats a label; accepted each label once")
    fit = data.get("fit", {})
    if not isinstance(fit, dict):
        raise ConfigError(f"{fname}: [fit] must be a table, got {type(fit).__name__}")
    out_dir, _ = output_of(data, fname, base, "synth-out", ("csv",), ("csv",))
    return SynthConfig(model_name, params, preset, tuple(experiments), tuple(labels), seed, method, dict(fit),
                       out_dir, fname, text)


def synth_warnings(cfg: SynthConfig) -> dict[str, list[str]]:
    """By run label: where the truth's response leaves the model's range of validity
    (:func:`fwsens.measurements.out_of_range`), one sentence each; runs inside it are left out."""

    found = {}
    for label, e in zip(cfg.labels, cfg.experiments):
        outside = measurements.out_of_range(cfg.model, cfg.params, e, method=cfg.method)
        if outside:
            found[label] = [f"{label} ({e.speed_kmh:g} km/h) leaves the model's range of validity: {w}; a fit of "
                            "this model to it is biased" for w in outside]
    return found


def write_synth(cfg: SynthConfig, directory: Path, warnings: Mapping[str, Sequence[str]] | None = None) -> list[str]:
    """Synthesize every run of ``cfg`` and write the data, ``truth.json`` and ``fit.toml`` into ``directory``;
    ``warnings`` (:func:`synth_warnings`) head the files of their runs."""

    runs = measurements.synthesize(cfg.model, cfg.params, cfg.experiments, seed=cfg.seed, method=cfg.method)
    written = []
    head = (f"fwsens {fwsens.__version__} synth of {Path(cfg.source).name}: model {Path(cfg.model).name}, seed "
            f"{cfg.seed}")
    for label, run in zip(cfg.labels, runs):
        notes = "".join(f"\nWARNING: {w}" for w in (warnings or {}).get(label, ()))
        for p in measurements.write_run(run, directory / f"{label}.csv", comment=f"{head}{notes}\n{run.source}"):
            written.append(p.name)
    (directory / "truth.json").write_text(json.dumps({"model": cfg.model, "params": cfg.params, "seed": cfg.seed},
                                                     indent=2) + "\n")
    (directory / "synth.toml").write_text(cfg.text)
    (directory / "fit.toml").write_text(_fit_toml(cfg))
    return written + ["truth.json", "synth.toml", "fit.toml"]


def _fit_toml(cfg: SynthConfig) -> str:
    """A fit configuration for the synthesized data: start from the preset (or nominal) vehicle, fit [fit] free
    (default every design variable but the mass, which lateral data cannot separate from I, Kf and Kr)."""
    model = load_model(cfg.model)
    fit = dict(cfg.fit)
    fit.setdefault("free", [n for n in model.parameter_names if n != "m"])
    free = fit["free"] if isinstance(fit["free"], list) else [fit["free"]]
    vehicle: dict[str, Any] = {"preset": cfg.preset} if cfg.preset else {}
    # the fixed ones at their true values (a user would measure them)
    vehicle.update({n: cfg.params[n] for n in model.parameter_names if n not in free})
    data = [{"file": f"{label}.csv"} for label in cfg.labels]
    doc = {"model": cfg.model, "vehicle": vehicle, "fit": fit, "data": data, "output": {"dir": "fit-out"}}
    return (f"# fit of the runs written by fwsens synth {Path(cfg.source).name}; the truth is in truth.json\n"
            "# [vehicle]: start values of the free variables, values of the fixed ones\n" + tomli_w.dumps(doc))


# ---- fwsens fit --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FitConfig:
    model: str
    params: dict[str, float]
    preset: str | None
    free: tuple[str, ...]
    bounds: dict[str, tuple[float, float]]
    profile: tuple[str, ...]
    confidence: float
    method: str
    rtol: float
    atol: float
    runs: tuple[Run, ...]
    out_dir: Path
    formats: tuple[str, ...]
    source: str = ""
    text: str = field(default="", repr=False)
    design: DesignConfig | None = None


@dataclass(frozen=True)
class DesignConfig:
    criterion: str
    target: str | None
    candidates: tuple[tuple[float, Any], ...]  # (speed, manoeuvre or None for the first run's input)


def _design(data: dict[str, Any], fname: str, base: Path, model: Any, free: Sequence[str]) -> DesignConfig | None:
    if "design" not in data:
        return None

    sec = Section("[design]", data["design"], fname)
    sec.check_keys(("criterion", "target", "candidates"))
    criterion = sec.value("criterion", Choice(("D", "A", "target")), "D")
    target = sec.value("target", Choice(tuple(free)), None)
    if criterion == "target" and target is None:
        raise ConfigError(f"{fname}: [design] target is missing for criterion = 'target'; accepted one of "
                          f"{Choice(tuple(free))}")
    cands = sec.data.get("candidates")
    if not isinstance(cands, list) or not cands or not all(isinstance(c, dict) for c in cands):
        raise sec.fail("candidates", cands, "[[design.candidates]] tables of speed_kmh and maneuver", ": wrong type")
    if len(cands) > MAX_RUNS:
        raise sec.fail("candidates", f"{len(cands)} candidates", f"at most {MAX_RUNS}")
    out = []
    for k, c in enumerate(cands):
        cs = Section(f"[design] candidates[{k}]", c, fname)
        cs.check_keys(("speed_kmh", "maneuver"))
        speed = cs.value("speed_kmh", speed_range(model))
        man = (maneuver_of(Section(f"{cs.where} maneuver", c["maneuver"], fname), base) if "maneuver" in c
               else None)
        out.append((float(speed), man))
    return DesignConfig(criterion, target, tuple(out))


def load_fit_config(path: str | Path) -> FitConfig:
    """Read and validate a ``fit.toml`` and its data files (see the module docstring); every problem is one
    line naming the file, the field or column, and the line of a data file (exit 2 on the command line)."""
    path = Path(path)
    data, text, model_name, model, params, preset = _opened(path, ("fit", "data", "design"), "[[data]] speed_kmh")
    fname, base = str(path), path.parent
    fit = Section("[fit]", data.get("fit", {}), fname)
    fit.check_keys(("free", "bounds", "profile", "confidence", "method", "rtol", "atol"))
    names = model.parameter_names
    free = _names(fit, "free", names)
    for k, n in enumerate(fit.data.get("profile", []) if isinstance(fit.data.get("profile"), list) else []):
        if n in names and n not in free:
            raise fit.fail(f"profile[{k}]", n, f"a free variable ({', '.join(free)})", ": not in free")
    profile = _names(fit, "profile", free, [])
    confidence = fit.value("confidence", Interval(0.5, 1, lower_open=False), 0.95)
    method, rtol, atol = _method(fit, model)
    bsec = Section("[fit] bounds", fit.data.get("bounds", {}), fname)
    bounds: dict[str, tuple[float, float]] = {}
    for n, pair in bsec.data.items():
        if n not in free:
            raise bsec.fail(n, pair, f"bounds of free variables ({', '.join(free)})", ": not free")
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in pair)):
            raise bsec.fail(n, pair, "[lower, upper]", ": wrong type")
        lo, hi = (float(x) for x in pair)
        q = next(q for q in model.parameters if q.name == n)
        if not lo < hi:
            raise bsec.fail(n, pair, "lower < upper")
        try:
            q.interval.check(min(max(params[n], lo), hi), n)
        except ValueError:
            raise bsec.fail(n, pair, f"a range overlapping {q.interval}") from None
        if not lo <= params[n] <= hi:
            raise bsec.fail(n, pair, f"a range containing the start {n} = {params[n]:g} ([vehicle])")
        bounds[n] = (lo, hi)
    runs = []
    files: dict[Path, str] = {}
    for sec in _tables(data, "data", fname):
        sec.check_keys(("file", "speed_kmh", "noise", "steering_ratio"))
        file = sec.value("file", Text())
        if not file:
            raise sec.fail("file", file, "a CSV or Parquet file", " is empty")
        p = Path(file).expanduser()
        p = p if p.is_absolute() else base / p
        key = p.resolve()
        if key in files:
            raise sec.fail("file", file, "each data file once", f": the same file as {files[key]}")
        files[key] = sec.where
        noise = sec.data.get("noise")
        if noise is not None and not isinstance(noise, dict):
            raise sec.fail("noise", noise, "a table of noise levels by column, in the column's unit", ": wrong type")
        speed = sec.data.get("speed_kmh")
        if speed is not None and (isinstance(speed, bool) or not isinstance(speed, (int, float))):
            raise sec.fail("speed_kmh", speed, "a speed in km/h", ": wrong type")
        try:
            runs.append(measurements.read_run(p, model, speed_kmh=speed, noise=noise,
                                              steering_ratio=sec.data.get("steering_ratio")))
        except DataError:
            raise
        except ValueError as exc:
            raise ConfigError(f"{sec.prefix} {exc}") from None
    design = _design(data, fname, base, model, free)
    out_dir, formats = output_of(data, fname, base, "fit-out", FIT_FORMATS, ("csv", "png"))
    return FitConfig(model_name, params, preset, free, bounds, profile, float(confidence), method, rtol, atol,
                     tuple(runs), out_dir, formats, fname, text, design)


@dataclass(frozen=True, eq=False)
class FitOutcome:
    """A finished ``fwsens fit``: the identification and, when asked, the ranked design candidates."""

    fit: Any  # fwsens.identify.Identification
    design: tuple[Any, ...] = ()  # fwsens.identify.DesignChoice, best first


def execute_fit(cfg: FitConfig, progress: Callable[[int, str], None] | None = None) -> FitOutcome:
    """The identification of ``cfg`` and its [design] ranking; raises :class:`fwsens.identify.Unidentifiable`
    with its explanation when the data cannot determine ``free``. ``progress`` as for ``identify``."""

    fit = identify.identify(cfg.model, list(cfg.runs), free=list(cfg.free), params=cfg.params, bounds=cfg.bounds,
                            profile=list(cfg.profile), confidence=cfg.confidence, method=cfg.method,
                            rtol=cfg.rtol, atol=cfg.atol, progress=progress)
    if cfg.design is None:
        return FitOutcome(fit)
    first = cfg.runs[0]
    noise = {c.channel: c.sigma for c in fit.channels if c.run == (first.source or "run 1")}
    rate = (len(first.t) - 1) / float(first.t[-1])
    cands, labels = [], []
    for speed, man in cfg.design.candidates:
        steer = first.steer if man is None else man
        what = "the first run's input" if man is None else man.describe()
        e = Experiment.planned(speed, steer, t_end=float(first.t[-1]), sample_rate_hz=rate, noise=noise,
                               source=f"{speed:g} km/h, {what}")
        cands.append(e)
        labels.append(e.source)
    ranked = identify.design(fit.model, cands, free=list(fit.free), current=list(cfg.runs), params=fit.params,
                             criterion=cfg.design.criterion, target=cfg.design.target, labels=labels,
                             method=cfg.method, rtol=cfg.rtol, atol=cfg.atol)
    return FitOutcome(fit, tuple(ranked))


def labels(runs: Sequence[Experiment]) -> list[str]:
    """A distinct file-name label per run: the file's stem, or more of its path where stems repeat."""
    stems = [Path(r.source).stem if r.source else f"run-{k + 1}" for k, r in enumerate(runs)]
    out = []
    for run, stem in zip(runs, stems):
        if stems.count(stem) > 1 and run.source:
            parts = Path(run.source).with_suffix("").parts[-3:]
            stem = "_".join(p for p in parts if p not in ("/", ".", ".."))
        out.append(stem)
    return [f"{lab}-{k + 1}" if out.count(lab) > 1 else lab for k, lab in enumerate(out)]


def write_fit(outcome: FitOutcome, cfg: FitConfig, directory: Path) -> list[str]:
    """Write the identification's tables, figures and summary into ``directory`` (new and empty)."""
    import pandas as pd

    fit = outcome.fit

    head = [f"fwsens {fwsens.__version__} fit of {Path(cfg.source).name}: model {fit.model.name}, method "
            f"{cfg.method}, rtol {cfg.rtol:g}, atol {cfg.atol:g}",
            f"free: {', '.join(fit.free)}; fixed: "
            + ", ".join(f"{n}={v:g}" for n, v in fit.params.items() if n not in fit.free),
            "units: SI (" + ", ".join(u for u in dict.fromkeys(
                [q.unit for q in fit.model.parameters + fit.model.states] + [o["unit"] for o in fit.model.outputs]
                + ["s"]) if u not in ("", "-")) + ")"]
    written = []

    def table(name: str, frame: pd.DataFrame | Iterator[pd.DataFrame]) -> None:
        write_table(directory / f"{name}.csv", frame, head)
        written.append(f"{name}.csv")

    if "csv" in cfg.formats:
        table("estimates", fit.table())
        names = list(fit.free)
        table("covariance", pd.DataFrame(fit.covariance, columns=names).assign(parameter=names)[["parameter",
                                                                                                 *names]])
        table("correlation", pd.DataFrame(fit.correlation, columns=names).assign(parameter=names)[["parameter",
                                                                                                   *names]])
        table("residuals", residual_frames(fit))
        table("channels", pd.DataFrame([vars(c) for c in fit.channels]))
        if fit.profiles:
            table("profiles", pd.DataFrame([{"parameter": p.name, "value": v, "chi2": c, "threshold": p.threshold}
                                            for p in fit.profiles.values() for v, c in zip(p.values, p.chi2)]))
        if outcome.design:
            table("design", design_table(outcome, cfg))
    with naming(directory / "identifiability.txt"):
        (directory / "identifiability.txt").write_text(
            f"before the fit (at the start values):\n{fit.before.describe()}\n\n"
            f"after the fit (at the estimates):\n{fit.after.describe()}\n")
    written.append("identifiability.txt")
    figure_formats = [f for f in cfg.formats if f in FIGURE_FORMATS]
    if figure_formats:
        (directory / "figures").mkdir()
        written += [f"figures/{n}" for n in write_fit_figures(fit, directory / "figures", figure_formats)]
    with naming(directory / "summary.md"):
        (directory / "summary.md").write_text("\n".join(summary_lines(fit, head) + design_lines(outcome, cfg)) + "\n")
    (directory / "fit.toml").write_text(cfg.text)
    return written + ["summary.md", "fit.toml"]


def design_table(outcome: FitOutcome, cfg: FitConfig) -> Any:
    """The candidates, best first: criterion value and every free variable's relative 95 % half-width."""
    import pandas as pd

    fit = outcome.fit
    now = {n: 1.96 * fit.std_errors[n] / abs(fit.estimates[n]) for n in fit.free}
    rows = [{"rank": 0, "candidate": "(the runs fitted)", "criterion": math.nan,
             **{f"half_width_{n}": now[n] for n in fit.free}}]
    for k, c in enumerate(outcome.design, start=1):
        rows.append({"rank": k, "candidate": c.label, "criterion": c.criterion,
                     **{f"half_width_{n}": c.half_width[n] for n in fit.free}})
    return pd.DataFrame(rows)


def design_lines(outcome: FitOutcome, cfg: FitConfig) -> list[str]:
    if not outcome.design or cfg.design is None:
        return []
    fit, d = outcome.fit, cfg.design
    what = {"D": "the determinant of the Fisher information (D-optimal)", "A": "the sum of the relative variances "
            "(A-optimal)", "target": f"the confidence interval of {d.target}"}[d.criterion]
    out = ["", "## Which run to add", "", f"Candidates ranked by {what}, each measured like the first run; relative "
           "95 % half-widths with it added (first row: the runs fitted):", "",
           ]
    rows = [[row["rank"] or "-", row["candidate"], *(f"{100 * row[f'half_width_{n}']:.3g} %" for n in fit.free)]
            for row in design_table(outcome, cfg).to_dict("records")]
    return out + markdown_table(["rank", "candidate", *fit.free], rows).splitlines()


#: Rows of a run's channel in one frame of :func:`residual_frames`.
RESIDUAL_ROWS = 1 << 17


def residual_frames(fit: Any) -> Iterator[Any]:
    """One row per sample of every channel of every run (measured, fitted, residual and residual / noise), in
    frames of at most :data:`RESIDUAL_ROWS`: what ``residuals.csv`` is written from, never held whole."""
    import pandas as pd

    names = labels(fit.runs)
    for k, (run, pred) in enumerate(zip(fit.runs, fit.predicted)):
        stats = {c.channel: c for c in fit.channels if c.run == (run.source or f"run {k + 1}")}
        for c in run.channel_names:
            for lo in range(0, len(run.t), RESIDUAL_ROWS):
                sl = slice(lo, lo + RESIDUAL_ROWS)
                e = pred[c][sl] - run.channels[c][sl]
                yield pd.DataFrame({"run": names[k], "speed_kmh": run.speed_kmh, "channel": c, "t": run.t[sl],
                                    "measured": run.channels[c][sl], "fitted": pred[c][sl], "residual": e,
                                    "normalized": e / stats[c].sigma})


def summary_lines(fit: Any, head: Sequence[str]) -> list[str]:
    """``summary.md``: the estimates with intervals, the fit's quality, identifiability, correlations."""
    units = {q.name: q.unit for q in fit.model.parameters}
    pct = f"{100 * fit.confidence:g} %"
    out = [f"# Identification: {fit.model.name}", "", *(f"- {h}" for h in head), "",
           f"{len(fit.runs)} runs, {sum(len(r.t) * len(r.channel_names) for r in fit.runs)} samples; "
           f"chi2 = {fit.chi2:.6g} for {fit.dof} degrees of freedom (chi2/dof = {fit.reduced_chi2:.4g}); "
           f"{fit.solves} model solves ({fit.nfev} residual and {fit.njev} Jacobian evaluations, Jacobian from "
           f"{'the exact DDM sensitivities' if fit.jacobian == 'ddm' else 'finite differences'}); "
           f"{'converged' if fit.success else 'NOT converged'}: {fit.message}", ""]
    rows = []
    for n in fit.free:
        p = fit.profiles.get(n)
        rows.append([n, units[n], f"{fit.start[n]:.6g}", f"{fit.estimates[n]:.6g}",
                     f"{fit.std_errors[n]:.3g} ({100 * fit.std_errors[n] / abs(fit.estimates[n]):.3g} %)",
                     f"[{fit.ci_lower[n]:.6g}, {fit.ci_upper[n]:.6g}]"]
                    + ([f"[{p.lower:.6g}, {p.upper:.6g}]" if p else "-"] if fit.profiles else []))
    out += markdown_table(["parameter", "unit", "start", "estimate", "std. error", f"{pct} interval"]
                          + (["profile interval"] if fit.profiles else []), rows).splitlines()
    limited = [f"{n} in [{lo:.6g}, {hi:.6g}]" for n, (lo, hi) in fit.bounds.items()
               if math.isfinite(hi) or lo > 1e-6 * abs(fit.start[n])]
    out += ["", "Bounds used (the given ones within each variable's physical range): "
            + (", ".join(limited) if limited else "only the physical ranges") + "."]
    noise = ("estimated from the residuals (intervals from Student's t)" if fit.noise_estimated
             else "as given (intervals from the normal distribution)")
    out += ["", f"Noise levels {noise}.", "", "## Residuals", ""]
    shown = {(r.source or f"run {k + 1}", c): r.units.get(c, "") for k, r in enumerate(fit.runs) for c in r.units}
    rows = []
    for c in fit.channels:
        unit = shown.get((c.run, c.channel)) or measurements.si_unit(fit.model, c.channel)
        f = measurements.unit_factor(unit)
        est = " (estimated)" if c.sigma_estimated else ""
        rows.append([c.run, c.channel, unit, c.n, f"{c.mean / f:.3g}", f"{c.rms / f:.3g}", f"{c.sigma / f:.3g}{est}",
                     f"{c.normalized_rms:.3g}", f"{c.autocorrelation:.3g}"])
    out += markdown_table(["run", "channel", "unit", "n", "mean", "rms", "noise", "rms / noise",
                           "lag-1 autocorrelation"], rows).splitlines()
    strong = [(a, b, fit.correlation[i, j]) for i, a in enumerate(fit.free) for j, b in enumerate(fit.free)
              if i < j and abs(fit.correlation[i, j]) >= 0.9]
    out += ["", "## Identifiability", "", f"Before the fit: {fit.before.describe()}.", "",
            f"At the estimates: {fit.after.describe()}.", ""]
    if strong:
        out.append("Strongly correlated estimates (|correlation| >= 0.9): "
                   + ", ".join(f"{a}-{b} {r:+.3f}" for a, b, r in strong) + ".")
    if fit.warnings:
        out += [""] + [f"WARNING: {w}." for w in fit.warnings]
    return out


#: Samples of a run drawn at most per signal in a fit's figure: a long run's million points show no more than
#: these at a figure's resolution, and would take matplotlib half a minute (the legend's placement alone)
PLOT_SAMPLES = 20_000


def write_fit_figures(fit: Any, directory: Path, formats: Sequence[str]) -> list[str]:
    """Measured and fitted signals with the residuals (one figure per run), the correlation heat map and the
    profile likelihoods."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []

    def save(fig: Any, stem: str) -> None:
        for f in formats:
            fig.savefig(directory / f"{stem}.{f}", dpi=110, metadata={"Software": None} if f == "png" else
                        {"Creator": None, "Producer": None, "CreationDate": None} if f == "pdf" else {"Date": None})
            names.append(f"{stem}.{f}")
        plt.close(fig)

    run_names = labels(fit.runs)
    for k, (run, pred) in enumerate(zip(fit.runs, fit.predicted)):
        chans = run.channel_names
        step = max(1, math.ceil(len(run.t) / PLOT_SAMPLES))  # a long run: every step-th sample is drawn
        sl = slice(None, None, step)
        fig, axes = plt.subplots(2, len(chans), figsize=(4.2 * len(chans), 5.2), squeeze=False, sharex=True,
                                 gridspec_kw={"height_ratios": [3, 1.3]})
        for j, c in enumerate(chans):
            unit = run.units.get(c) or measurements.si_unit(fit.model, c)
            f = measurements.unit_factor(unit)
            ax, axr = axes[0, j], axes[1, j]
            ax.plot(run.t[sl], run.channels[c][sl] / f, ".", ms=2.5, color="0.55", label="measured")
            ax.plot(run.t[sl], pred[c][sl] / f, "-", lw=1.4, color="C0", label="fitted")
            ax.set_ylabel(f"{c} [{unit}]")
            ax.legend(loc="best", fontsize=8)
            axr.plot(run.t[sl], (pred[c][sl] - run.channels[c][sl]) / f, ".", ms=2, color="C3")
            axr.axhline(0, color="0.3", lw=0.8)
            axr.set_ylabel("fitted - measured")
            axr.set_xlabel("t [s]")
        fig.suptitle(f"{run_names[k]}: {run.speed_kmh:g} km/h"
                     + (f" (1 sample in {step} of {len(run.t)} drawn)" if step > 1 else ""), fontsize=10)
        fig.tight_layout()
        save(fig, f"fit_{run_names[k]}")
    n = len(fit.free)
    fig, ax = plt.subplots(figsize=(1.0 + 0.8 * n, 0.6 + 0.8 * n))
    im = ax.imshow(fit.correlation, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(n), fit.free)
    ax.set_yticks(range(n), fit.free)
    for i in range(n):
        for j in range(n):
            ax.text(j, i, f"{fit.correlation[i, j]:.2f}", ha="center", va="center", fontsize=8,
                    color="white" if abs(fit.correlation[i, j]) > 0.6 else "black")
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation of the estimates")
    fig.tight_layout()
    save(fig, "correlation")
    for p in fit.profiles.values():
        fig, ax = plt.subplots(figsize=(5, 3.4))
        ax.plot(p.values, p.chi2 - np.min(p.chi2), "o-", ms=3)
        ax.axhline(p.threshold, color="C3", lw=0.9, label=f"{100 * fit.confidence:g} % threshold")
        for x in (p.lower, p.upper):
            if math.isfinite(x):
                ax.axvline(x, color="C3", ls=":", lw=0.9)
        ax.axvline(fit.estimates[p.name], color="0.3", lw=0.8)
        ax.set_xlabel(p.name)
        ax.set_ylabel("chi2 - minimum")
        ax.legend(fontsize=8)
        fig.tight_layout()
        save(fig, f"profile_{p.name}")
    return names


def cmd_synth(args: argparse.Namespace) -> int:
    cfg = load_synth_config(args.config)
    out_dir = cfg.out_dir if args.out is None else out_path(args.out)
    t0 = time.perf_counter()
    warnings = synth_warnings(cfg)
    with atomic_directory(out_dir, force=args.force, run=f"fwsens synth {Path(args.config).name}") as tmp:
        files = write_synth(cfg, tmp, warnings)
    for w in (w for ws in warnings.values() for w in ws):
        print(f"fwsens: warning: {w}", file=sys.stderr)
    if not args.quiet:
        print(f"fwsens synth: wrote {len(cfg.experiments)} runs ({len(files)} files, fit.toml to fit them) to "
              f"{out_dir}/ in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    cfg = load_fit_config(args.config)
    out_dir = cfg.out_dir if args.out is None else out_path(args.out)
    t0 = time.perf_counter()
    samples = sum(len(r.t) for r in cfg.runs)
    with reported_warnings(cfg.method), \
            atomic_directory(out_dir, force=args.force, run=f"fwsens fit {Path(args.config).name}") as tmp, \
            tqdm(desc=f"fwsens fit ({samples} samples)", unit=" solves", disable=args.quiet or None, leave=False,
                 file=sys.stderr) as bar:
        def progress(solves: int, stage: str) -> None:  # on stderr while the fit goes (a terminal only)
            bar.set_postfix_str(stage, refresh=False)
            bar.update(solves - bar.n)

        outcome = execute_fit(cfg, progress)
        files = write_fit(outcome, cfg, tmp)
    fit = outcome.fit
    for w in fit.warnings:
        print(f"fwsens: warning: {w}", file=sys.stderr)
    if not args.quiet:
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table

        units = {q.name: q.unit for q in fit.model.parameters}
        table = Table(title=escape(f"fwsens fit {Path(args.config).name}: {fit.model.name}, "
                                   f"chi2/dof = {fit.reduced_chi2:.3g}"))
        for h in ("parameter", "estimate", "std. error", f"{100 * fit.confidence:g} % interval"):
            table.add_column(escape(h))
        for n in fit.free:
            table.add_row(escape(f"{n} [{units[n]}]"), f"{fit.estimates[n]:.6g}",
                          f"{fit.std_errors[n]:.3g} ({100 * fit.std_errors[n] / abs(fit.estimates[n]):.2g} %)",
                          f"[{fit.ci_lower[n]:.6g}, {fit.ci_upper[n]:.6g}]")
        Console().print(table)
        print(f"fwsens fit: wrote {len(files)} files to {out_dir}/ in {time.perf_counter() - t0:.1f} s "
              f"({fit.solves} model solves)")
    if not fit.success:
        print(f"fwsens fit: the fit did not converge (exit status {EXIT_NOT_CONVERGED}): {fit.message}",
              file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return 0
