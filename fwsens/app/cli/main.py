"""fwsens: time-domain state sensitivity analysis of vehicle lateral dynamics (direct differentiation).

Examples
--------
    fwsens study --out study-out               # reproduce the study and replay its misprints (report, figures)
    fwsens run my-car.toml                     # your vehicle, manoeuvre and speeds (see fwsens run --help)
    fwsens examples ex && fwsens synth ex/synth.toml   # the shipped examples; synthetic test data from them
    fwsens fit ex/synth-out/fit.toml           # identify design variables from measured runs, with intervals
    fwsens optimize examples/optimize-4ws.toml # choose design variables: least side slip, within constraints
    fwsens presets                             # vehicle presets usable as [vehicle] preset = "..."
    fwsens freq --out freq-out --speeds 40 80  # Bode plots and frequency-domain sensitivities
    fwsens study --out o --as-printed A.5      # replay only printed Eq. A.5 (--no-replays: none)
    fwsens study --out o --set lf=1.5 --set lr=1.16   # the study's findings for another car (--preset, --steer-deg)
    fwsens verify                              # the study's errata table
    fwsens latex                               # the model equations as LaTeX
    fwsens models                              # generated models
    fwsens info                                # versions, built backends (and why not), the model cache
    fwsens export-fmu bicycle_fws --fmi 3      # the model and its sensitivities as an FMU for other tools
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

# The command's work is matrices of 2x2 to 15x15, where BLAS threads only spin against each other (on 2
# busy cores they made `fwsens study` take 4x its CPU time); set before numpy loads, unless the user chose.
# Only the command does this: the API leaves the choice to the calling program.
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# below: numpy and the configuration readers only (no scipy, pandas or matplotlib), so that `fwsens --help` is fast
from fwsens.app.cli.runner import (  # noqa: E402 (after the thread setting, before numpy loads)
    EXIT_SIGNAL_BASE,
    EXIT_STATUS_HELP,
    FIGURE_FORMATS,
    METHOD_CHOICES,
    ArgumentParser,
    UsageError,
    config_command,
    fail,
    interrupt_exit,
    message,
    one_line,
    signals_handled,
    version_text,
)
from fwsens.app.cli.texts import FIT_HELP, OPTIMIZE_HELP, RUN_HELP, SYNTH_HELP  # noqa: E402
from fwsens.errors import MissingDependencyError, ModelBuildError, SolverError  # noqa: E402
from fwsens.model import load_study_data  # noqa: E402

#: Every command's function, as ``module:function``: the module of the command that runs is imported then, so
#: that a command (and ``--help``) never loads what only another one needs (the study's figures and report:
#: matplotlib, pandas, scipy; about 1.5 s of CPU).
COMMANDS = {
    "study": "fwsens.app.cli.study:cmd_study",
    "run": "fwsens.app.cli.run:cmd_run",
    "synth": "fwsens.app.cli.fit:cmd_synth",
    "fit": "fwsens.app.cli.fit:cmd_fit",
    "optimize": "fwsens.app.cli.optimize:cmd_optimize",
    "freq": "fwsens.app.cli.freq:cmd_freq",
    "presets": "fwsens.app.cli.models:cmd_presets",
    "verify": "fwsens.app.cli.models:cmd_verify",
    "latex": "fwsens.app.cli.models:cmd_latex",
    "models": "fwsens.app.cli.models:cmd_models",
    "build": "fwsens.app.cli.models:cmd_build",
    "info": "fwsens.app.cli.models:cmd_info",
    "examples": "fwsens.app.cli.models:cmd_examples",
    "export-fmu": "fwsens.app.cli.export:cmd_export_fmu",
}


def command(name: str):  # noqa: ANN201 (a command function: Namespace -> int)
    """The function of command ``name`` (:data:`COMMANDS`), its module imported now."""
    module, func = COMMANDS[name].split(":")
    return getattr(importlib.import_module(module), func)


def parser() -> argparse.ArgumentParser:
    """The argument parser (imports neither scipy nor matplotlib: ``fwsens --help`` is fast)."""
    p = ArgumentParser(prog="fwsens", description=__doc__.split("\n\n")[0],
                        epilog=__doc__.split("Examples\n--------\n")[1] + "\n" + textwrap.fill(EXIT_STATUS_HELP, 79),
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"fwsens {version_text()}",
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
    s.add_argument("--preset", metavar="NAME",
                   help="another vehicle: a preset of `fwsens presets` (default: the study's car); every finding is "
                        "then evaluated for it, or says why it is not tested")
    s.add_argument("--set", metavar="NAME=VALUE", action="append", default=[], dest="values",
                   help="a design variable of the vehicle, SI units (repeatable; e.g. --set lf=1.5 --set lr=1.16; "
                        "default: the preset's values)")
    s.add_argument("--steer-deg", type=float, metavar="DEG",
                   help="another step: its steering-wheel angle [deg] (default: the study's 60; negative: to the "
                        "right)")
    s.add_argument("--ratio", type=float, metavar="R",
                   help="steering ratio of that step (default: the study's 15)")
    s.add_argument("--force", action="store_true",
                   help="replace an existing output directory written by fwsens (default: refuse)")
    s.add_argument("--quiet", action="store_true", help="no progress bar or summary (default: both)")
    config_command(sub, "run", help="run a configuration file (your vehicle, manoeuvre, speeds)",
                   description=RUN_HELP, config="TOML configuration file (the example above)",
                   quiet="no progress bar or summary table (default: both)",
                   formatter_class=argparse.RawDescriptionHelpFormatter)
    config_command(sub, "synth", help="synthetic test data from a model with known design variables",
                   description=SYNTH_HELP,
                   config="TOML file: model, [vehicle] (the truth), [synth], [[run]], [output]",
                   quiet="no summary line (default: print it)", formatter_class=argparse.RawDescriptionHelpFormatter)
    config_command(sub, "fit", help="identify design variables from measured runs, with confidence intervals",
                   description=FIT_HELP,
                   config="TOML file: model, [vehicle] (start and fixed values), [fit], [[data]], [output]",
                   quiet="no summary table (default: print it)", formatter_class=argparse.RawDescriptionHelpFormatter)
    config_command(sub, "optimize", help="design optimisation from a configuration file", description=OPTIMIZE_HELP,
                   config="TOML configuration file (the example above)", quiet="no summary line (default: print it)",
                   formatter_class=argparse.RawDescriptionHelpFormatter)
    fq = sub.add_parser("freq", help="frequency response and its sensitivities",
                        description="Bode figures, frequency.csv and resonance.csv of a linear model, or of a "
                                    "nonlinear model's linearisation at straight running (the equilibrium at steer 0, "
                                    "at each speed; the command says so).")
    fq.add_argument("--model", default="bicycle_fws", metavar="MODEL",
                    help="a model: a shipped one (fwsens models), one of your model files in --models DIR, "
                         "or the path of a model file my_model.py (default: %(default)s)")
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
    sub.add_parser("presets", help="list the vehicle presets", description="The vehicle presets and sources.")
    v = sub.add_parser("verify", help="the study's printed equations against the derivation",
                       description="The study's printed equations against the derivation (the errata table).")
    v.add_argument("--json", action="store_true", help="print JSON instead of text (default: text)")
    v.add_argument("--all", action="store_true", help="every entry, not only the misprints (default: misprints)")
    latex = sub.add_parser("latex", help="print the model equations as LaTeX",
                           description="A model's state equations, A, every f_b column and the sensitivity "
                                       "equations as LaTeX (for the study's model: its Eq. (3), Eq. (8) and Appendix)."
                           )
    latex.add_argument("model", nargs="?", default="bicycle_fws",
                       help="a shipped model (fwsens models lists them), a model file my_model.py or the name of "
                            "one in --models / $FWSENS_MODELS (default: %(default)s)")
    sub.add_parser("models", help="list generated models (and model files in --models / $FWSENS_MODELS)",
                       description="The shipped models and the model files in --models / $FWSENS_MODELS.")
    b = sub.add_parser("build", help="derive, generate and compile your own model file into the per-user cache",
                       description="Derive, generate and compile a model file into the per-user cache.")
    b.add_argument("file", help="a model file my_model.py defining build() -> fwsens.codegen.spec.ModelSpec")
    b.add_argument("--force", action="store_true",
                   help="build again even if an up-to-date build is cached (default: reuse it)")
    b.add_argument("--quiet", action="store_true", help="do not say what is being built (default: say it)")
    fm = sub.add_parser("export-fmu", help="the model with its sensitivities as an FMU (FMI 2.0/3.0) for other tools",
                        description="Write a Functional Mock-up Unit whose outputs are the model's states, their "
                                    "trajectory sensitivities to every design variable (open loop) and the model's "
                                    "outputs with theirs; compiled here against FMPy's FMI headers (the [fmu] "
                                    "extra). See docs/guide/fmu.md.")
    fm.add_argument("model", help="a shipped model (fwsens models), one of your model files in --models DIR, or the "
                                  "path of a model file my_model.py")
    fm.add_argument("--fmi", choices=("2", "3"), default="2", help="FMI version 2.0 or 3.0 (default: %(default)s)")
    fm.add_argument("--kind", choices=("me", "cs"), default="me",
                    help="me: Model Exchange (the importer integrates); cs: Co-Simulation (the FMU integrates over "
                         "each communication step: exact for a linear model, CVODES Adams otherwise) "
                         "(default: %(default)s)")
    fm.add_argument("--out", metavar="FILE.fmu",
                    help="the FMU to write (default: <model>-fmi<2|3>-<me|cs>.fmu here)")
    fm.add_argument("--rtol", type=float, default=1e-8,
                    help="Co-Simulation of a nonlinear model: the FMU's integrator rtol start value "
                         "(default: %(default)g)")
    fm.add_argument("--atol", type=float, default=1e-10,
                    help="... and atol, per unit of each state's nominal value (default: %(default)g)")
    fm.add_argument("--force", action="store_true", help="replace an existing FILE.fmu (default: refuse)")
    fm.add_argument("--quiet", action="store_true", help="no summary line (default: print it)")
    ex = sub.add_parser("examples", help="copy the shipped example configurations into a folder",
                        description="The example configurations of run, synth, fit and optimize (examples/ of the "
                                    "repository, shipped in the wheel) copied into DIR, to run or edit.")
    ex.add_argument("out", metavar="DIR", nargs="?", default="fwsens-examples",
                    help="the folder to write (default: %(default)s)")
    ex.add_argument("--force", action="store_true",
                    help="replace an existing folder written by fwsens (default: refuse)")
    ex.add_argument("--quiet", action="store_true", help="no summary (default: one line)")
    sub.add_parser("info", help="versions, which backends are built (and why not), the model cache",
                       description="Versions of fwsens, Python, numpy, scipy and SUNDIALS; every backend and "
                                   "whether it is built here (if not, why and how to get it); what method "
                                   "'auto' picks; the cache folder of your built models.")
    return p



def main(argv: Sequence[str] | None = None) -> int:
    """The ``fwsens`` command; returns the exit code.

    0 on success; 2 for bad input or a refused output directory, with one line on stderr
    naming the file, field and value; 1 for a solver failure; 128 + the signal number when
    interrupted (130 for Ctrl-C), with the partial output removed.
    """
    try:
        with signals_handled():
            try:
                args = parser().parse_args(argv)
                if args.models:  # folders of model files, searched before $FWSENS_MODELS
                    os.environ["FWSENS_MODELS"] = os.pathsep.join(
                        [str(Path(d).resolve()) for d in args.models] + [os.environ.get("FWSENS_MODELS", "")])
                return int(command(args.command)(args))
            except UsageError as exc:
                return fail(str(exc))
            except (ValueError, FileExistsError) as exc:
                return fail(message(exc))
            except BrokenPipeError:  # the reader of stdout left (`fwsens info | head -1`): stop quietly, as
                # a tool killed by SIGPIPE does; stdout to /dev/null so the interpreter's last flush cannot fail
                with contextlib.suppress(OSError, ValueError):
                    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return EXIT_SIGNAL_BASE + 13
            except OSError as exc:  # unwritable output directory, full disk, ...
                text = f"{exc.strerror or exc}: {exc.filename}" if exc.filename else str(exc)
                return fail("; ".join([text, *(getattr(exc, "__notes__", None) or [])]))
            except MissingDependencyError as exc:  # the user's to fix, with the command it names: as bad input
                return fail(one_line(message(exc)))
            except (SolverError, ModelBuildError) as exc:
                print(f"fwsens: error: {one_line(message(exc))}", file=sys.stderr)
                return 1
    except KeyboardInterrupt as exc:
        return interrupt_exit(exc)
