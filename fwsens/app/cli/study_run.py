"""The work of ``fwsens study`` (:mod:`fwsens.app.cli.study`, which starts the figure workers first): the
derived study and its replays, written into one output directory as their runs end."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fwsens.app.cli.runner import fail, reported_warnings
from fwsens.app.io.config import preset_values
from fwsens.app.io.outputs import atomic_directory
from fwsens.app.study import report, study
from fwsens.model.core import load_model
from fwsens.model.inputs import StepSteer
from fwsens.solvers import method_choices


def vehicle_and_steer(args: argparse.Namespace) -> tuple[dict[str, float] | None, StepSteer, str]:
    """The vehicle (``--preset``, then ``--set``; None: the study's car) and the step (``--steer-deg``,
    ``--ratio``) of ``fwsens study``, checked against the model's ranges, and the flags as the output's marker
    records them. Raises ValueError with one line naming the flag."""
    model = load_model(study.MODEL)
    params: dict[str, float] | None = None
    if args.preset is not None or args.values:
        params = dict(preset_values(args.preset, model.parameter_names, "--preset")) if args.preset else {}
        for item in args.values:
            name, sep, value = item.partition("=")
            if not sep:
                raise ValueError(f"--set {item!r}: accepted NAME=VALUE, NAME one of {', '.join(model.parameter_names)}")
            try:
                params[name.strip()] = float(value)
            except ValueError:
                raise ValueError(f"--set {item!r}: {value!r} is not a number") from None
        try:
            model.params_vector(params)
        except ValueError as exc:
            raise ValueError(f"--preset/--set: {exc}") from None
    steer = study.STEER
    if args.steer_deg is not None or args.ratio is not None:
        deg = study.STEER.steering_wheel_deg if args.steer_deg is None else args.steer_deg
        ratio = study.STEER.ratio if args.ratio is None else args.ratio
        try:
            steer = StepSteer(steering_wheel_deg=deg, ratio=ratio)
        except ValueError as exc:
            raise ValueError(f"--steer-deg/--ratio: {exc}") from None
        if steer.front_wheel_rad == 0.0:
            raise ValueError("--steer-deg 0: accepted a non-zero steering-wheel angle (a step to steer)")
    what = (f" --preset {args.preset}" if args.preset else "") + "".join(f" --set {v}" for v in args.values)
    what += (f" --steer-deg {args.steer_deg:g}" if args.steer_deg is not None else "")
    what += (f" --ratio {args.ratio:g}" if args.ratio is not None else "")
    return params, steer, what


def run_study_command(args: argparse.Namespace, pool: Any) -> int:
    """``fwsens study`` with the figure pool ``pool`` (:class:`fwsens.app.products.figures.FigurePool`, entered):
    the exit status."""
    tqdm.monitor_interval = 0  # no monitor thread: the figures are written by forked processes

    choices = method_choices()
    if args.method not in choices:  # the CLI's flag style, as study.replay_variant words --as-printed
        return fail(f"--method {args.method!r}: accepted {', '.join(choices)}")
    method = study.study_method(args.method)  # auto: the study's cvodes, or the same method in scipy
    out = Path(args.out)  # checked by cmd_study
    try:
        params, steer, vehicle_what = vehicle_and_steer(args)
    except ValueError as exc:
        return fail(str(exc))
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

        what = "fwsens study" + vehicle_what + ("".join(f" --as-printed {eq}" for eq in replay_ids)
                                                if args.as_printed else " --no-replays" if args.no_replays else "")
        # warnings printed only once the output is published: a failure is one line
        with reported_warnings(method), atomic_directory(out, force=args.force, run=what) as tmp, \
                report.StudyWriter(tmp, args.format, progress, pool=pool) as writer:  # figures drawn as runs end
            result = study.run(method=args.method, replays=replay_ids, progress=progress, on_run=writer.add,
                               params=params, steer=steer)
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
