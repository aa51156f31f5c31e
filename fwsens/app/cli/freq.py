"""``fwsens freq``: Bode figures, ``frequency.csv`` and ``resonance.csv`` of a linear model, or of a nonlinear
model's linearisation at straight running."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from fwsens._validation import Interval
from fwsens.analysis.frequency import LINEARISED, RESONANCE_NOTE, FrequencyProducts, frequency_products
from fwsens.app.cli.runner import out_path, reported_warnings
from fwsens.app.io.config import preset_values
from fwsens.app.io.outputs import atomic_directory, write_table
from fwsens.app.products import figures as plots
from fwsens.app.products.tables import speed_labels
from fwsens.model import available_models, load_model, user_models


def cmd_freq(args: argparse.Namespace) -> int:
    name = args.model
    if not (str(name).endswith(".py") or name in available_models() or name in user_models()):
        mine = f" ({', '.join(user_models())})" if user_models() else ""
        raise ValueError(f"--model {name!r} is unknown; accepted a shipped model ({', '.join(available_models())}),"
                         f" a model file in --models DIR{mine}, or the path of a model file my_model.py")
    model = load_model(name)
    if not model.linear and not args.quiet:
        print(f"fwsens freq: {LINEARISED.format(model=model.name)}", file=sys.stderr)
    params = preset_values(args.preset, model.parameter_names, "--preset") if args.preset else None
    model.speed_range.check_array(args.speeds, "--speeds")
    repeated = [v for k, v in enumerate(args.speeds) if v in args.speeds[:k]]
    if repeated:
        raise ValueError(f"--speeds {repeated[0]:g} is repeated; accepted each speed once")
    Interval(0, unit="rad/s").check(args.w_max, "--w-max")
    omega = np.concatenate([[0.0], np.logspace(-1, np.log10(args.w_max), 200)])
    out = out_path(args.out)
    with reported_warnings("freq"), atomic_directory(out, force=args.force, run="fwsens freq") as tmp:
        files = write_frequency(tmp, frequency_products(model, params, args.speeds, omega), args.format)
    if not args.quiet:
        print(f"fwsens freq: wrote {len(files)} files to {args.out}/")
    return 0

def write_frequency(directory: Path, freq: FrequencyProducts, fmt: str = "png") -> list[str]:
    """``fwsens freq``: one Bode figure per speed, ``frequency.csv`` and ``resonance.csv``; returns the names."""
    files = []
    label = speed_labels(freq.responses)
    for v, fr in freq.responses.items():
        name = f"bode_{label[v]}kmh.{fmt}"
        title = f"{freq.model} at {label[v]} km/h: steer -> output (per rad of front wheel angle)"
        plots.save(plots.bode(fr, title, fr.units), directory / name, fmt)
        files.append(name)
    write_table(directory / "frequency.csv", freq.table, freq.provenance.lines())
    write_table(directory / "resonance.csv", freq.resonance, freq.provenance.lines(RESONANCE_NOTE))
    return files + ["frequency.csv", "resonance.csv"]
