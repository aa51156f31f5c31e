"""``fwsens export-fmu``: a model with its sensitivities as an FMU for another tool (FMI 2.0 / 3.0, Model Exchange
or Co-Simulation)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fwsens.export import fmu
from fwsens.model import load_model


def cmd_export_fmu(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    model = load_model(args.model)
    version = "3.0" if args.fmi == "3" else "2.0"
    out = Path(args.out) if args.out else Path(f"{model.name}-fmi{version[0]}-{args.kind}.fmu")
    if out.exists() and not args.force:
        raise FileExistsError(f"{out}: exists; --force replaces it (default: refuse)")
    written = fmu(model, out, fmi_version=version, kind=args.kind, rtol=args.rtol, atol=args.atol,
                  quiet=args.quiet)
    if not args.quiet:
        interface = "Co-Simulation" if args.kind == "cs" else "Model Exchange"
        n_y = model.n_z * (1 + model.n_b)
        integrator = "" if args.kind == "me" else (
            "; inside: the exact propagator under the input held over each communication step"
            if model.meta.get("coupled_linear") else
            f"; inside: CVODES Adams, rtol {args.rtol:g}, atol {args.atol:g} per unit of a state's nominal")
        print(f"{written}: FMI {version} {interface} FMU of {model.name}, {n_y} states and sensitivities, "
              f"{len(model.outputs) * (1 + model.n_b)} outputs and their sensitivities, "
              f"{written.stat().st_size / 1024:.0f} KiB, {time.perf_counter() - t0:.1f} s{integrator}")
    return 0
