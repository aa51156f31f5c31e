"""``fwsens study``: reproduce the study into an output directory (report, figures, tables, replays).

This module starts the figure workers and nothing else: the study itself (:mod:`fwsens.app.cli.study_run`, with
the study's modules: pandas, scipy, ~1 s of imports) is imported once they are starting.
"""

from __future__ import annotations

import argparse
import importlib

from fwsens.app.cli.runner import fail, out_path
from fwsens.app.products.figures import FigurePool


def cmd_study(args: argparse.Namespace) -> int:
    out_path(args.out)  # what can be refused without the study's modules is refused before the workers start
    if args.no_replays and args.as_printed:
        return fail("--no-replays and --as-printed: accepted one of them")
    # the figure workers start first: the fork server imports the drawing modules on the second core while this
    # process imports the study's modules and computes its first run
    with FigurePool([args.format], warm=True) as pool:
        # imported now, as the CLI imports every command's module when it runs (main.COMMANDS)
        code: int = importlib.import_module("fwsens.app.cli.study_run").run_study_command(args, pool)
        if code:  # refused before any figure: the workers are not waited for through their warm-up
            pool.abandon()
        return code
