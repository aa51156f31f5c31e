"""The ``fwsens`` command line.

Examples
--------
    fwsens study --out study-out               # reproduce the study and replay its misprints (report, figures)
    fwsens run my-car.toml                     # your vehicle, manoeuvre and speeds (see fwsens run --help)
    fwsens synth synth.toml                    # synthetic test data from a model with known parameters
    fwsens fit examples/synth-out/fit.toml     # identify design variables from measured runs, with intervals
    fwsens optimize examples/optimize-4ws.toml # choose design variables: least side slip, within constraints
    fwsens presets                             # vehicle presets usable as [vehicle] preset = "..."
    fwsens freq --out freq-out --speeds 40 80  # Bode plots and frequency-domain sensitivities
    fwsens study --out o --as-printed A.5      # replay only printed Eq. A.5 (--no-replays: none)
    fwsens verify                              # the study's errata table
    fwsens latex                               # the model equations as LaTeX
    fwsens models                              # generated models
    fwsens info                                # versions, built backends (and why not), the model cache
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

# The command's work is matrices of 2x2 to 15x15, where BLAS threads only spin against each other (on 2
# busy cores they made `fwsens study` take 4x its CPU time); set before numpy loads, unless the user chose.
# Only the command does this: the API leaves the choice to the calling program.
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from fwsens.app.io import outputs# noqa: E402 (after the thread setting, before numpy loads)
from fwsens.errors import ModelBuildError, SolverError  # noqa: E402

EXIT_USAGE = 2
#: Figure formats of ``study`` and ``freq`` (as :data:`fwsens.study.FORMATS`, not imported: ``--help`` stays fast).
FIGURE_FORMATS = ("png", "svg", "pdf")
#: ``--method`` of ``study`` (as :func:`fwsens.solvers.method_choices`, not imported for the same reason).
METHOD_CHOICES = ("cvodes", "cvodes-sens", "lsoda", "vode-adams", "exact", "fd", "auto")
#: An interrupted run exits with 128 + the signal number (130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP).
EXIT_SIGNAL_BASE = 128
#: Signals handled like SIGINT: the partial output is removed and the run exits with one line.
SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


def _one_line(text: str) -> str:
    from fwsens.app.io.config import shorten

    return shorten(text.replace("\r", "\\r").replace("\n", "\\n"))


def _message(exc: BaseException) -> str:
    """The text of ``exc`` with its notes (e.g. a partial directory that could not be removed)."""
    notes = getattr(exc, "__notes__", None) or []
    return "; ".join([str(exc), *notes])


def _fail(msg: str) -> int:
    print(f"fwsens: error: {_one_line(msg)}", file=sys.stderr)
    return EXIT_USAGE


def _out(value: str) -> Path:
    """An --out value: a non-empty path."""
    if value == "":
        raise ValueError("--out '' is empty; accepted a directory name")
    return Path(value)


@contextlib.contextmanager
def _reported_warnings(method: str) -> Iterator[None]:
    """Warnings of a run (scipy's, numpy's) as one line each saying what they mean, once the run succeeded."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for quiet in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.simplefilter("ignore", quiet)  # as Python's default filters: for developers, not users
        yield
    for line in dict.fromkeys(_meaning(w, method) for w in caught):
        print(f"fwsens: warning: {_one_line(line)}", file=sys.stderr)


def _meaning(w: warnings.WarningMessage, method: str) -> str:
    import re

    text = str(w.message).strip().split("\n")[0]
    floor = re.search(r"`(rtol|atol)` is too small\. Setting `\w+ = np\.maximum\(\w+, ([-+0-9.eE]+)\)`", text)
    if floor:
        name, value = floor.group(1), float(floor.group(2))
        return (f"{method}: the integrator's local {name} ({name} x local_safety) is below scipy's smallest; "
                f"scipy used {name} = {value:.3g}, so the results are less accurate than requested")
    parts = Path(w.filename).parts
    origin = parts[parts.index("site-packages") + 1] if "site-packages" in parts[:-1] else Path(w.filename).stem
    return f"{method}: {origin} warned ({w.category.__name__}): {text}; the run finished, check its results"


def cmd_study(args: argparse.Namespace) -> int:
    _out(args.out)  # what can be refused without the study's modules is refused before the workers start
    if args.no_replays and args.as_printed:
        return _fail("--no-replays and --as-printed: accepted one of them")
    from fwsens.app.products.figures import FigurePool
    # the figure workers start first: they import the drawing modules and warm up on the second core while this
    # process imports the study's modules and computes its first run (~1 s less before the last figure)
    with FigurePool([args.format], warm=True) as pool:
        code = _study(args, pool)
        if code:  # refused before any figure: the workers are not waited for through their warm-up
            pool.abandon()
        return code


def _study(args: argparse.Namespace, pool: Any) -> int:
    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: the figures are written by forked processes

    from fwsens.app.study import report
    from fwsens.app.study import study
    from fwsens.app.io.outputs import atomic_directory
    from fwsens.solvers import method_choices

    choices = method_choices()
    if args.method not in choices:  # the CLI's flag style, as study.replay_variant words --as-printed
        return _fail(f"--method {args.method!r}: accepted {', '.join(choices)}")
    method = study.study_method(args.method)  # auto: the study's cvodes, or the same method in scipy
    out = Path(args.out)  # checked by cmd_study
    replay_ids = [] if args.no_replays else list(dict.fromkeys(args.as_printed or study.replays_that_differ()))
    for eq in replay_ids:
        study.replay_variant(eq)  # validates the ID before any work
    n_runs = 1 + len(replay_ids)
    per_run = len(study.SPEEDS_KMH) + 18 + 1
    t0 = time.perf_counter()
    with tqdm(total=n_runs * per_run, desc="fwsens study", unit="step", disable=args.quiet or None,
              leave=False) as bar:
        def progress(what: str) -> None:
            bar.set_postfix_str(what, refresh=False)
            bar.update()

        what = "fwsens study" + ("".join(f" --as-printed {eq}" for eq in replay_ids) if args.as_printed else
                                 " --no-replays" if args.no_replays else "")
        # warnings printed only once the output is published: a failure is one line
        with _reported_warnings(method), atomic_directory(out, force=args.force, run=what) as tmp, \
                report.StudyWriter(tmp, args.format, progress, pool=pool) as writer:  # figures drawn as runs end
            result = study.run(method=args.method, replays=replay_ids, progress=progress, on_run=writer.add)
            writer.finish(result)
    if not args.quiet:
        fell_back = study.FALLBACK_NOTE if args.method == "auto" and method != study.STUDY_METHOD else ""
        replays = ", ".join(f"{report.folder_of(r)}/ (Eq. {r.replay}, exact{', UNSTABLE' if r.unstable_speeds else ''})"
                            for r in result.replays)
        print(f"fwsens study: wrote {args.out}/ (report.md, report.html, claims.csv, comparison.csv, rankings.csv, "
              f"events.csv, dynamics.csv, timeseries.csv, figures/"
              + (f"; replays {replays}" if replays else "") + f") in {time.perf_counter() - t0:.1f} s "
              f"with method {method}{fell_back}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from fwsens.app.io.config import load_config
    from fwsens.app.io.outputs import atomic_directory
    from fwsens.app.cli.run import SUMMARY_HEADER, execute, planned_steps, summary_rows, write_outputs

    out_dir = None if args.out is None else _out(args.out)
    cfg = load_config(args.config)
    out_dir = cfg.out_dir if out_dir is None else out_dir
    t0 = time.perf_counter()
    with tqdm(total=planned_steps(cfg), desc="fwsens run", unit="step", disable=args.quiet or None,
              leave=False) as bar:
        def progress(what: str) -> None:
            bar.set_postfix_str(what, refresh=False)
            bar.update()

        with (_reported_warnings(cfg.method),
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


def cmd_synth(args: argparse.Namespace) -> int:
    from fwsens.app.cli.fit import load_synth_config, write_synth
    from fwsens.app.io.outputs import atomic_directory

    cfg = load_synth_config(args.config)
    out_dir = cfg.out_dir if args.out is None else _out(args.out)
    t0 = time.perf_counter()
    with atomic_directory(out_dir, force=args.force, run=f"fwsens synth {Path(args.config).name}") as tmp:
        files = write_synth(cfg, tmp)
    if not args.quiet:
        print(f"fwsens synth: wrote {len(cfg.experiments)} runs ({len(files)} files, fit.toml to fit them) to "
              f"{out_dir}/ in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    from fwsens.app.cli.fit import execute_fit, load_fit_config, write_fit
    from fwsens.app.io.outputs import atomic_directory

    cfg = load_fit_config(args.config)
    out_dir = cfg.out_dir if args.out is None else _out(args.out)
    t0 = time.perf_counter()
    with _reported_warnings(cfg.method), \
            atomic_directory(out_dir, force=args.force, run=f"fwsens fit {Path(args.config).name}") as tmp:
        outcome = execute_fit(cfg)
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


def cmd_freq(args: argparse.Namespace) -> int:
    import numpy as np

    from fwsens._validation import Choice, Interval
    from fwsens.app.io.config import preset_values
    from fwsens.analysis.frequency import frequency_products
    from fwsens.model.core import available_models, load_model
    from fwsens.app.io.outputs import atomic_directory, write_frequency
    from fwsens.model.core import speed_range

    model = load_model(Choice(available_models()).check(args.model, "--model"))
    params = preset_values(args.preset, model.parameter_names, "--preset") if args.preset else None
    speed_range(model).check_array(args.speeds, "--speeds")
    repeated = [v for k, v in enumerate(args.speeds) if v in args.speeds[:k]]
    if repeated:
        raise ValueError(f"--speeds {repeated[0]:g} is repeated; accepted each speed once")
    Interval(0, unit="rad/s").check(args.w_max, "--w-max")
    omega = np.concatenate([[0.0], np.logspace(-1, np.log10(args.w_max), 200)])
    out = _out(args.out)
    with _reported_warnings("freq"), atomic_directory(out, force=args.force, run="fwsens freq") as tmp:
        files = write_frequency(tmp, frequency_products(model, params, args.speeds, omega), args.format)
    if not args.quiet:
        print(f"fwsens freq: wrote {len(files)} files to {args.out}/")
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    from fwsens.app.io.config import load_presets

    for name, p in load_presets().items():
        values = ", ".join(f"{k}={v:g}" for k, v in p.items() if isinstance(v, (int, float)))
        print(f"{name}: {p['description']} ({values})\n    source: {p['source']}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from fwsens.model.core import load_study_data

    data = load_study_data()
    rows = data["checked"] if args.all else data["errata"]
    if args.json:
        print(json.dumps([{k: r[k] for k in ("equation", "row", "col", "printed", "derived", "difference")}
                          for r in rows], indent=2))
        return 0
    for r in rows:
        col = "" if r["col"] is None else f", col {r['col']}"
        print(f"Eq. ({r['equation']}) row {r['row']}{col}: printed {r['printed']}  derived {r['derived']}  "
              f"difference {r['difference']}")
    print(f"{len(data['errata'])} misprint(s) in {len(data['checked'])} printed entries")
    return 0


def cmd_latex(args: argparse.Namespace) -> int:
    from fwsens._validation import Choice
    from fwsens.model.core import available_models, user_models

    if str(args.model).endswith(".py") or str(args.model) in user_models():
        from fwsens.model import build as modelbuild

        path = user_models().get(args.model) or args.model
        sys.stdout.write((modelbuild.build_model(path) / "equations.tex").read_text())
        return 0
    Choice(available_models()).check(args.model, "model")
    sys.stdout.write(resources.files("fwsens.generated").joinpath(args.model, "equations.tex").read_text())
    return 0


def _describe(name: str, m: Any) -> str:
    kind = "linear" if m.linear else "nonlinear"
    return (f"{name}: {m.title} ({kind}; states {', '.join(m.state_names)}; "
            f"design variables {', '.join(m.parameter_names)})")


def cmd_models(args: argparse.Namespace) -> int:
    from fwsens.model.core import available_models, load_model, user_models

    for name in available_models():
        print(_describe(name, load_model(name)))
    for name, path in user_models().items():
        if name not in available_models():
            print(f"{name}: model file {path} (fwsens build {path} compiles it; built on first use)")
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    from fwsens.model import build as modelbuild
    from fwsens.model.core import load_model

    t0 = time.perf_counter()
    folder = modelbuild.build_model(args.file, force=args.force, quiet=args.quiet)
    model = load_model(args.file)
    print(_describe(model.name, model))
    print(f"built in {folder} ({time.perf_counter() - t0:.1f} s); use it as load_model({str(args.file)!r}) "
          f"or model = {str(args.file)!r} in a run configuration")
    return 0


def info_lines() -> list[str]:
    """What ``fwsens info`` prints: versions, every backend (built or why not), ``auto``, the model cache."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    import fwsens
    from fwsens.model import build as modelbuild
    from fwsens.model.core import available_models
    from fwsens.solvers import FALLBACK, METHODS, cvodes, status

    def dist(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    sundials = cvodes.version()
    lines = [f"fwsens {_version()} ({Path(fwsens.__file__).parent})",
             f"python {platform.python_version()} ({sys.executable})",
             f"numpy {dist('numpy')}, scipy {dist('scipy')}",
             f"SUNDIALS {sundials} (CVODES)" if sundials
             else f"SUNDIALS: not available: {cvodes.unavailable_reason()}; to get it: {cvodes.FIX}",
             "backends:"]
    width = max(map(len, METHODS))
    for name, why in status().items():
        lines.append(f"  {name:<{width}}  " + ("built" if not why else "NOT BUILT (no SUNDIALS, see above)"))
    nonlinear = "cvodes" if cvodes.available() else f"{FALLBACK} (cvodes is not built)"
    lines += [f"  {'auto':<{width}}  exact for linear models, {nonlinear} for nonlinear ones",
              f"models: {', '.join(available_models())}",
              f"model cache: {modelbuild.cache_root()} (your built models; $FWSENS_CACHE moves it)"]
    return lines


def cmd_info(args: argparse.Namespace) -> int:
    print("\n".join(info_lines()))
    return 0


class _UsageError(Exception):
    """A command line argparse refuses (its message is one line)."""


class _ArgumentParser(argparse.ArgumentParser):
    """argparse with usage errors as one line (``fwsens: error: ...``) instead of usage text and exit, and a
    ``description`` that may be a function, called when the help is shown (one that imports what only that
    command needs: every other command starts without it)."""

    @property  # type: ignore[override]
    def description(self) -> str | None:
        text = self.__dict__.get("_description")
        return text() if callable(text) else text

    @description.setter
    def description(self, text: Any) -> None:
        self.__dict__["_description"] = text

    def error(self, message: str) -> NoReturn:
        where = "" if self.prog == "fwsens" else f"{self.prog}: "  # a subcommand: "fwsens run: ..."
        raise _UsageError(f"{where}{message}; see {self.prog} --help")

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        """A value outside ``choices`` as the other messages word it: ``--format 'gif': accepted png, svg, pdf``."""
        if action.choices is not None and value not in action.choices:
            flag = action.option_strings[-1] if action.option_strings else (action.metavar or action.dest)
            raise argparse.ArgumentError(None, f"{flag} {value!r}: accepted {', '.join(map(str, action.choices))}")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fwsens")
    except PackageNotFoundError:
        return "unknown (not installed)"


def parser() -> argparse.ArgumentParser:
    """The argument parser (imports neither scipy nor matplotlib: ``fwsens --help`` is fast)."""
    from fwsens.model.core import available_models, load_study_data

    p = _ArgumentParser(prog="fwsens", description=__doc__.split("\n\n")[0],
                        epilog=__doc__.split("Examples\n--------\n")[1],
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"fwsens {_version()}",
                   help="print the version of fwsens and exit")
    p.add_argument("--models", metavar="DIR", action="append", default=[],
                   help="a folder of your model files <name>.py, usable by name (as $FWSENS_MODELS; repeatable; "
                        "default: none)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = sub.add_parser("study", help="reproduce the reference study end to end",
                       description="Reproduce the reference study: Figs. 2-19, tables, report.md and report.html.")
    s.add_argument("--out", default="study-out", metavar="DIR", help="output directory (default: %(default)s)")
    s.add_argument("--method", default="auto", choices=METHOD_CHOICES,
                   help="backend; auto: cvodes (the study's Adams-Moulton method) when it is built, else "
                        "vode-adams, the same method in scipy (default: %(default)s)")
    s.add_argument("--as-printed", nargs="+", metavar="ID", choices=tuple(load_study_data()["replay_variants"]),
                   help="replay these printed equations (substituted one at a time, one folder each; ID one of "
                        "%(choices)s) instead of the default: every printed equation that differs from the "
                        "derivation")
    s.add_argument("--no-replays", action="store_true",
                   help="only the derived study, no as-printed replays (default: replay every misprint)")
    s.add_argument("--format", default="png", choices=FIGURE_FORMATS, help="figure format (default: %(default)s)")
    s.add_argument("--force", action="store_true",
                   help="replace an existing output directory written by fwsens (default: refuse)")
    s.add_argument("--quiet", action="store_true", help="no progress bar or summary (default: both)")
    s.set_defaults(func=cmd_study)
    config_command(sub, "run", cmd_run, help="run a configuration file (your vehicle, manoeuvre, speeds)",
                   description=_run_help, config="TOML configuration file (the example above)",
                   quiet="no progress bar or summary table (default: both)",
                   formatter_class=argparse.RawDescriptionHelpFormatter)
    config_command(sub, "synth", cmd_synth, help="synthetic test data from a model with known design variables",
                   description=lambda: _fitting_help("synth"),
                   config="TOML file: model, [vehicle] (the truth), [synth], [[run]], [output]",
                   quiet="no summary line (default: print it)", formatter_class=argparse.RawDescriptionHelpFormatter)
    config_command(sub, "fit", cmd_fit, help="identify design variables from measured runs, with confidence intervals",
                   description=lambda: _fitting_help("fit"),
                   config="TOML file: model, [vehicle] (start and fixed values), [fit], [[data]], [output]",
                   quiet="no summary table (default: print it)", formatter_class=argparse.RawDescriptionHelpFormatter)
    from fwsens.app.cli import optimize as optimize_cli

    optimize_cli.add_parser(sub)
    fq = sub.add_parser("freq", help="frequency response and its sensitivities (linear models)",
                        description="Bode figures, frequency.csv and resonance.csv of a linear model.")
    fq.add_argument("--model", default="bicycle_fws", choices=available_models(),
                    help="a shipped model, one of %(choices)s (default: %(default)s)")
    fq.add_argument("--preset", help="vehicle preset, see fwsens presets (default: the model's nominal values)")
    fq.add_argument("--speeds", nargs="+", type=float, default=[40.0, 80.0, 120.0], metavar="KMH",
                    help="forward speeds [km/h], one figure each (default: 40 80 120)")
    fq.add_argument("--w-max", type=float, default=100.0, metavar="RAD_S",
                    help="highest angular frequency [rad/s] (default: %(default)s)")
    fq.add_argument("--out", default="freq-out", metavar="DIR", help="output directory (default: %(default)s)")
    fq.add_argument("--format", default="png", choices=FIGURE_FORMATS, help="figure format (default: %(default)s)")
    fq.add_argument("--force", action="store_true",
                    help="replace an existing output directory written by fwsens (default: refuse)")
    fq.add_argument("--quiet", action="store_true", help="no summary line (default: print it)")
    fq.set_defaults(func=cmd_freq)
    pr = sub.add_parser("presets", help="list the vehicle presets", description="The vehicle presets and sources.")
    pr.set_defaults(func=cmd_presets)
    v = sub.add_parser("verify", help="the study's printed equations against the derivation",
                       description="The study's printed equations against the derivation (the errata table).")
    v.add_argument("--json", action="store_true", help="print JSON instead of text (default: text)")
    v.add_argument("--all", action="store_true", help="every entry, not only the misprints (default: misprints)")
    v.set_defaults(func=cmd_verify)
    latex = sub.add_parser("latex", help="print the model equations as LaTeX",
                           description="Eq. (3), A, every f_b column and the sensitivity equations as LaTeX.")
    latex.add_argument("model", nargs="?", default="bicycle_fws",
                       help="a shipped model (fwsens models lists them), a model file my_model.py or the name of "
                            "one in --models / $FWSENS_MODELS (default: %(default)s)")
    latex.set_defaults(func=cmd_latex)
    m = sub.add_parser("models", help="list generated models (and model files in --models / $FWSENS_MODELS)",
                       description="The shipped models and the model files in --models / $FWSENS_MODELS.")
    m.set_defaults(func=cmd_models)
    b = sub.add_parser("build", help="derive, generate and compile your own model file into the per-user cache",
                       description="Derive, generate and compile a model file into the per-user cache.")
    b.add_argument("file", help="a model file my_model.py defining build() -> fwsens.codegen.spec.ModelSpec")
    b.add_argument("--force", action="store_true",
                   help="build again even if an up-to-date build is cached (default: reuse it)")
    b.add_argument("--quiet", action="store_true", help="do not say what is being built (default: say it)")
    b.set_defaults(func=cmd_build)
    i = sub.add_parser("info", help="versions, which backends are built (and why not), the model cache",
                       description="Versions of fwsens, Python, numpy, scipy and SUNDIALS; every backend and "
                                   "whether it is built here (if not, why and how to get it); what method "
                                   "'auto' picks; the cache folder of your built models.")
    i.set_defaults(func=cmd_info)
    return p


def config_command(sub: Any, name: str, func: Any, *, help: str, description: str | Callable[[], str], config: str,
                   quiet: str, **kwargs: Any) -> argparse.ArgumentParser:
    """A subcommand that reads one configuration file and writes an output directory: ``CONFIG``, ``--out``,
    ``--force``, ``--quiet`` (run, synth, fit, optimize). ``description``: the text, or a function that makes it
    when the help is shown."""
    c = sub.add_parser(name, help=help, description=description, **kwargs)
    c.add_argument("config", help=config)
    c.add_argument("--out", metavar="DIR", help="output directory (default: [output] dir of the file)")
    c.add_argument("--force", action="store_true",
                   help="replace an existing output directory written by fwsens (default: refuse)")
    c.add_argument("--quiet", action="store_true", help=quiet)
    c.set_defaults(func=func)
    return c


def _fitting_help(command: str) -> str:
    from fwsens.app.cli import fit as fitting# numpy and the config readers only (no scipy or matplotlib): --help stays fast

    return fitting.help_text(command)


def _run_help() -> str:
    from fwsens.app.io import config

    return "Run a configuration file. Example:\n" + config.__doc__.split("Example ``run.toml``::")[1].split(
        "Every problem")[0]


_interrupted = threading.Event()


def _on_signal(signum: int, frame: object) -> None:
    if _interrupted.is_set():
        return  # already stopping: let the clean-up finish
    if outputs.in_critical_section():
        outputs.defer(signum)  # publishing: acted on once the output directory is consistent
        return
    _interrupted.set()
    raise outputs.Interrupted(signum)


@contextlib.contextmanager
def _signals_handled() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise :class:`fwsens.outputs.Interrupted` (main thread only), restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _on_signal) for s in SIGNALS}
    _interrupted.clear()
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _interrupted.clear()


def _interrupt(exc: KeyboardInterrupt) -> int:
    signum = getattr(exc, "signum", signal.SIGINT)
    published = getattr(exc, "published", None)
    done = (f"the output in {published} was complete before it" if published else "no output was written")
    print(f"fwsens: interrupted by {signal.Signals(signum).name}; {done}", file=sys.stderr)
    return EXIT_SIGNAL_BASE + int(signum)


def main(argv: Sequence[str] | None = None) -> int:
    """The ``fwsens`` command; returns the exit code.

    0 on success; 2 for bad input or a refused output directory, with one line on stderr
    naming the file, field and value; 1 for a solver failure; 128 + the signal number when
    interrupted (130 for Ctrl-C), with the partial output removed.
    """
    try:
        with _signals_handled():
            try:
                args = parser().parse_args(argv)
                if args.models:  # folders of model files, searched before $FWSENS_MODELS
                    os.environ["FWSENS_MODELS"] = os.pathsep.join(
                        [str(Path(d).resolve()) for d in args.models] + [os.environ.get("FWSENS_MODELS", "")])
                return int(args.func(args))
            except _UsageError as exc:
                return _fail(str(exc))
            except (ValueError, FileExistsError) as exc:
                return _fail(_message(exc))
            except BrokenPipeError:  # the reader of stdout left (`fwsens info | head -1`): stop quietly, as
                # a tool killed by SIGPIPE does; stdout to /dev/null so the interpreter's last flush cannot fail
                with contextlib.suppress(OSError, ValueError):
                    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return EXIT_SIGNAL_BASE + 13
            except OSError as exc:  # unwritable output directory, full disk, ...
                text = f"{exc.strerror or exc}: {exc.filename}" if exc.filename else str(exc)
                return _fail("; ".join([text, *(getattr(exc, "__notes__", None) or [])]))
            except (SolverError, ModelBuildError) as exc:
                print(f"fwsens: error: {_one_line(_message(exc))}", file=sys.stderr)
                return 1
    except KeyboardInterrupt as exc:
        return _interrupt(exc)
