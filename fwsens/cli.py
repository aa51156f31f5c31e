"""The ``fwsens`` command line.

Examples
--------
    fwsens study --out study-out               # reproduce the study (Figs. 2-19, tables, report)
    fwsens run my-car.toml                     # your vehicle, manoeuvre and speeds (see fwsens run --help)
    fwsens presets                             # vehicle presets usable as [vehicle] preset = "..."
    fwsens freq --out freq-out --speeds 40 80  # Bode plots and frequency-domain sensitivities
    fwsens study --out o --as-printed 8 A.5    # plus replays with the printed (misprinted) equations
    fwsens verify                              # the study's errata table
    fwsens latex                               # the model equations as LaTeX
    fwsens models                              # generated models
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from importlib import resources

EXIT_USAGE = 2


def _fail(msg: str) -> int:
    print(f"fwsens: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def cmd_study(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from fwsens import report, study
    from fwsens.outputs import atomic_directory
    from fwsens.solvers import METHODS

    if args.method not in METHODS:  # the CLI's flag style, as study.replay_variant words --as-printed
        return _fail(f"--method {args.method!r}: accepted {', '.join(METHODS)}")
    replay_ids = list(dict.fromkeys(args.as_printed or []))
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

        with atomic_directory(args.out, force=args.force) as tmp:
            run = study.run_study(method=args.method, progress=progress)
            replays = []
            for eq in replay_ids:
                rp = study.run_study(method=args.method, as_printed=eq, progress=progress)
                folder = f"as-printed-{eq.replace('.', '')}"
                (tmp / folder).mkdir()
                report.write_run(rp, tmp / folder, args.format, progress)
                replays.append((eq, folder, rp))
            report.write_run(run, tmp, args.format, progress, replays)
    if not args.quiet:
        print(f"fwsens study: wrote {args.out}/ (report.md, report.html, timeseries.csv, rankings.csv, "
              f"events.csv, figures/) in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from fwsens.config import load_config
    from fwsens.outputs import atomic_directory
    from fwsens.run import SUMMARY_HEADER, execute, planned_steps, summary_rows, write_outputs

    cfg = load_config(args.config)
    out_dir = Path(args.out) if args.out else cfg.out_dir
    t0 = time.perf_counter()
    with tqdm(total=planned_steps(cfg), desc="fwsens run", unit="step", disable=args.quiet or None,
              leave=False) as bar:
        def progress(what: str) -> None:
            bar.set_postfix_str(what, refresh=False)
            bar.update()

        with atomic_directory(out_dir, force=args.force) as tmp:
            outcome = execute(cfg, progress)
            files = write_outputs(outcome, tmp, progress)
    for w in outcome.warnings:
        print(f"fwsens: warning: {w}", file=sys.stderr)
    if not args.quiet:
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"{cfg.model}: {cfg.maneuver.describe()}", title_justify="left")
        for h in SUMMARY_HEADER:
            table.add_column(h)
        for row in summary_rows(outcome):
            table.add_row(*row, style="bold red" if row[1] == "UNSTABLE" else None)
        Console().print(table)
        print(f"fwsens run: wrote {len(files)} files to {out_dir}/ in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_freq(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from fwsens._validation import Choice, Interval
    from fwsens.config import preset_values
    from fwsens.frequency import frequency_products
    from fwsens.models import available_models, load_model
    from fwsens.outputs import atomic_directory, write_frequency
    from fwsens.simulation import speed_range

    model = load_model(Choice(available_models()).check(args.model, "--model"))
    params = preset_values(args.preset, model.parameter_names, "--preset") if args.preset else None
    speed_range(model).check_array(args.speeds, "--speeds")
    Interval(0, unit="rad/s").check(args.w_max, "--w-max")
    omega = np.concatenate([[0.0], np.logspace(-1, np.log10(args.w_max), 200)])
    with atomic_directory(Path(args.out), force=args.force) as tmp:
        files = write_frequency(tmp, frequency_products(model, params, args.speeds, omega), args.format)
    if not args.quiet:
        print(f"fwsens freq: wrote {len(files)} files to {args.out}/")
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    from fwsens.config import load_presets

    for name, p in load_presets().items():
        values = ", ".join(f"{k}={v:g}" for k, v in p.items() if isinstance(v, (int, float)))
        print(f"{name}: {p['description']} ({values})\n    source: {p['source']}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from fwsens.models import load_study_data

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
    from fwsens.models import available_models

    Choice(available_models()).check(args.model, "model")
    sys.stdout.write(resources.files("fwsens.generated").joinpath(args.model, "equations.tex").read_text())
    return 0


def cmd_models(args: argparse.Namespace) -> int:
    from fwsens.models import available_models, load_model

    for name in available_models():
        m = load_model(name)
        kind = "linear" if m.linear else "nonlinear"
        print(f"{name}: {m.title} ({kind}; states {', '.join(m.state_names)}; "
              f"design variables {', '.join(m.parameter_names)})")
    return 0


def parser() -> argparse.ArgumentParser:
    from fwsens.study import FORMATS

    p = argparse.ArgumentParser(prog="fwsens", description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("Examples\n--------\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = sub.add_parser("study", help="reproduce the reference study end to end")
    s.add_argument("--out", default="study-out", help="output directory (default: study-out)")
    s.add_argument("--method", default="cvodes", help="backend (default: cvodes, the study's Adams method)")
    s.add_argument("--as-printed", nargs="+", metavar="ID",
                   help="also replay with printed equation ID substituted (8, A.1 ... A.6), one folder each")
    s.add_argument("--format", default="png", choices=FORMATS, help="figure format (default: png)")
    s.add_argument("--force", action="store_true", help="replace an existing output directory")
    s.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    s.set_defaults(func=cmd_study)
    r = sub.add_parser("run", help="run a configuration file (your vehicle, manoeuvre, speeds)",
                       description=_run_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("config", help="TOML configuration file")
    r.add_argument("--out", help="output directory (default: [output] dir of the file)")
    r.add_argument("--force", action="store_true", help="replace an existing output directory")
    r.add_argument("--quiet", action="store_true", help="no progress bar or summary table")
    r.set_defaults(func=cmd_run)
    fq = sub.add_parser("freq", help="frequency response and its sensitivities (linear models)")
    fq.add_argument("--model", default="bicycle_fws")
    fq.add_argument("--preset", help="vehicle preset (default: the model's nominal values)")
    fq.add_argument("--speeds", nargs="+", type=float, default=[40.0, 80.0, 120.0], metavar="KMH")
    fq.add_argument("--w-max", type=float, default=100.0, help="highest angular frequency [rad/s]")
    fq.add_argument("--out", default="freq-out")
    fq.add_argument("--format", default="png", choices=["png", "svg", "pdf"])
    fq.add_argument("--force", action="store_true", help="replace an existing output directory")
    fq.add_argument("--quiet", action="store_true")
    fq.set_defaults(func=cmd_freq)
    pr = sub.add_parser("presets", help="list the vehicle presets")
    pr.set_defaults(func=cmd_presets)
    v = sub.add_parser("verify", help="the study's printed equations against the derivation")
    v.add_argument("--json", action="store_true")
    v.add_argument("--all", action="store_true", help="every entry, not only the misprints")
    v.set_defaults(func=cmd_verify)
    latex = sub.add_parser("latex", help="print the model equations as LaTeX")
    latex.add_argument("model", nargs="?", default="bicycle_fws")
    latex.set_defaults(func=cmd_latex)
    m = sub.add_parser("models", help="list generated models")
    m.set_defaults(func=cmd_models)
    return p


def _run_help() -> str:
    from fwsens import config

    return "Run a configuration file. Example:\n" + config.__doc__.split("Example ``run.toml``::")[1].split(
        "Every problem")[0]


def main(argv: Sequence[str] | None = None) -> int:
    from fwsens.errors import ModelBuildError, SolverError

    args = parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileExistsError) as exc:
        return _fail(str(exc))
    except OSError as exc:  # unwritable output directory, full disk, ...
        return _fail(f"{exc.strerror or exc}: {exc.filename}" if exc.filename else str(exc))
    except (SolverError, ModelBuildError) as exc:
        print(f"fwsens: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return _fail("interrupted; no output was written")
