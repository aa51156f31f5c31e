"""``fwsens presets``, ``verify``, ``latex``, ``models``, ``build`` and ``info``: what is installed and how
the models read."""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from importlib import resources
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import fwsens
from fwsens import export
from fwsens._validation import Choice
from fwsens.app.cli.runner import out_path, version_text
from fwsens.app.io.config import load_presets
from fwsens.app.io.outputs import atomic_directory
from fwsens.model import available_models, load_model, load_study_data, user_models
from fwsens.model import build as modelbuild
from fwsens.solvers import FALLBACK, METHODS, cvodes, status


def cmd_presets(args: argparse.Namespace) -> int:
    for name, p in load_presets().items():
        values = ", ".join(f"{k}={v:g}" for k, v in p.items() if isinstance(v, (int, float)))
        print(f"{name}: {p['description']} ({values})\n    source: {p['source']}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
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
    if str(args.model).endswith(".py") or str(args.model) in user_models():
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
    for name in available_models():
        print(_describe(name, load_model(name)))
    for name, path in user_models().items():
        if name not in available_models():
            print(f"{name}: model file {path} (fwsens build {path} compiles it; built on first use)")
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    path = modelbuild.model_file(args.file)
    cached = not args.force and (modelbuild.entry_dir(path) / modelbuild.COMPLETE).is_file()
    folder = modelbuild.build_model(path, force=args.force, quiet=args.quiet)
    model = load_model(path)
    print(_describe(model.name, model))
    how = "up to date in the cache, not built again (--force builds it anew):" if cached else \
        f"built in {time.perf_counter() - t0:.1f} s into"
    print(f"{how} {folder}; use it as load_model({str(args.file)!r}) or model = {str(args.file)!r} in a run "
          "configuration")
    return 0


def info_lines() -> list[str]:
    """What ``fwsens info`` prints: versions, every backend (built or why not), ``auto``, the model cache."""
    def dist(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    sundials = cvodes.version()
    lines = [f"fwsens {version_text()} ({Path(fwsens.__file__).parent})",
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
              f"model cache: {modelbuild.cache_root()} (your built models; $FWSENS_CACHE moves it)",
              f"FMU export (fwsens export-fmu): {export.availability()}"]
    return lines


def cmd_info(args: argparse.Namespace) -> int:
    print("\n".join(info_lines()))
    return 0


def shipped_examples() -> dict[str, str]:
    """The example configurations shipped with fwsens (``examples/`` of the repository, the package
    ``fwsens.examples`` of a wheel): file name -> text."""
    folder = resources.files("fwsens.examples")
    return {f.name: f.read_text() for f in sorted(folder.iterdir(), key=lambda f: f.name) if f.name.endswith(".toml")}


def cmd_examples(args: argparse.Namespace) -> int:
    out = out_path(args.out)
    found = shipped_examples()
    with atomic_directory(out, force=args.force, run="fwsens examples") as tmp:
        for name, text in found.items():
            (tmp / name).write_text(text)
    if not args.quiet:
        print(f"fwsens examples: wrote {len(found)} configurations to {args.out}/ ({', '.join(found)}); e.g. "
              f"fwsens run {args.out}/step-sweep.toml, fwsens synth {args.out}/synth.toml")
    return 0
