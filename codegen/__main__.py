"""``python -m codegen generate|verify|latex``: the build-time pipeline's command line."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import KERNEL_CFLAGS, study
from . import models as models_pkg
from .derive import Derivation, derive
from .render import latex_context, remove_stale, render_model, render_seam, write_if_changed

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated"


def model_names() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(models_pkg.__path__) if not m.name.startswith("_"))


def load(name: str) -> tuple[Derivation, Path]:
    if name not in model_names():
        raise SystemExit(f"codegen: unknown model {name!r}; accepted: {', '.join(model_names())}")
    module = importlib.import_module(f"{models_pkg.__name__}.{name}")
    spec = module.build()
    if spec.name != name:
        raise SystemExit(f"codegen: codegen/models/{name}.py builds a model named {spec.name!r}")
    return derive(spec), Path(module.__file__)


def study_outputs(base: Derivation) -> tuple[list[Derivation], dict[str, str], dict[str, object]]:
    """Replay variants and study.json for the model the study is about (nothing for others)."""
    if base.spec.name != study.MODEL:
        return [], {}, {}
    entries = study.compare(base)
    wrong = {e.equation for e in entries if not e.ok}
    variants, notes, replay = [], {}, {}
    for eq in study.EQUATION_IDS:
        if eq not in wrong:
            replay[eq] = ""  # printed form equals the derivation: the replay is the model itself
            continue
        name = study.variant_name(eq)
        variants.append(derive(base.spec, variant=name, **study.variant_overrides(base.spec, eq, base.f_b)))
        notes[name] = f"Eq. ({eq}) as printed in the study, in the sensitivity equations"
        replay[eq] = name
    data = {
        "errata": [e.as_dict() for e in entries if not e.ok],
        "checked": [e.as_dict() | {"ok": e.ok} for e in entries],
        "replay_variants": replay,
        "printed_equations": {eq: study.printed_equation_latex(base.spec, eq) for eq in study.EQUATION_IDS},
        "sideslip_zero_speed": study.sideslip_zero_speed(base),
    }
    return variants, notes, {"study.json": data}


PACKAGE_INIT = '''"""Generated models of fwsens (output of `make generate`; do not edit)."""
'''


def cmd_generate(args: argparse.Namespace) -> int:
    if not (ROOT / "setup.py").is_file() or not GENERATED.is_dir():
        raise SystemExit(f"codegen: generate writes a checkout's generated/ (none at {ROOT}); "
                         "to build your own model file use `fwsens build FILE`")
    write_if_changed(GENERATED, {"__init__.py": PACKAGE_INIT})
    seam = write_if_changed(ROOT, render_seam())
    print(f"generate seam: {', '.join(seam) if seam else 'unchanged'}", flush=True)
    for name in args.models or model_names():
        t0 = time.perf_counter()
        base, source = load(name)
        variants, notes, extra = study_outputs(base)
        files = render_model(base, variants, source, notes, extra)
        written = write_if_changed(GENERATED / name, files)
        written += [f"removed {f}" for f in remove_stale(GENERATED / name, files)]
        dt = time.perf_counter() - t0
        what = ", ".join(written) if written else "unchanged"
        print(f"generate {name}: {len(files)} files, {1 + len(variants)} kernel variant(s), {dt:.1f} s ({what})"
              + _compile_time(GENERATED / name), flush=True)
    return 0


def _compile_time(directory: Path) -> str:
    """Compile the C kernel alone (what `make build` will do for it) and report the time."""
    cc = shutil.which(os.environ.get("CC", "cc"))
    if cc is None:
        return ""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run([cc, *KERNEL_CFLAGS, "-c", str(directory / "kernel.c"), "-I", str(directory),
                               "-I", str(ROOT / "fwsens" / "include"), "-o", str(Path(tmp) / "kernel.o")],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"codegen: {directory}/kernel.c does not compile:\n{proc.stderr}")
        return f"; kernel.c compiles in {time.perf_counter() - t0:.1f} s"


def _table(rows: list[dict[str, object]]) -> str:
    cols = ["equation", "row", "col", "printed", "derived", "difference"]
    cells = [[str("-" if r[c] is None else r[c]) for c in cols] for r in rows]
    widths = [max(len(c), *(len(x[i]) for x in cells)) if cells else len(c) for i, c in enumerate(cols)]
    line = lambda xs: "  ".join(x.ljust(w) for x, w in zip(xs, widths)).rstrip()  # noqa: E731
    return "\n".join([line(cols), line(["-" * w for w in widths])] + [line(x) for x in cells])


def cmd_verify(args: argparse.Namespace) -> int:
    base, _ = load(study.MODEL)
    entries = study.compare(base)
    rows = [e.as_dict() for e in entries if args.all or not e.ok]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        n_bad = sum(not e.ok for e in entries)
        print(f"{len(entries)} printed entries checked against the derivation; {n_bad} misprint(s):\n")
        print(_table(rows))
        print("\ndifference = printed - derived; the derivation follows from Eq. (3) by differentiation.")
    return 0


def latex_document(base: Derivation) -> str:
    from .render import environment

    ctx = latex_context(base)
    return environment().get_template("equations.tex.j2").render(
        **ctx, generator_version="", source=f"codegen/models/{base.spec.name}.py", sha256="", model=base.spec.name,
        shipped=True, study=base.spec.name == study.MODEL,
    )


def cmd_latex(args: argparse.Namespace) -> int:
    for name in args.models or [study.MODEL]:
        path = GENERATED / name / "equations.tex"
        if path.exists() and not args.fresh:
            sys.stdout.write(path.read_text())
        else:
            base, _ = load(name)
            sys.stdout.write(latex_document(base))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m codegen", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    g = sub.add_parser("generate", help="rebuild generated/<model>/ from codegen/models/")
    g.add_argument("models", nargs="*", help=f"models (default all: {', '.join(model_names())})")
    g.set_defaults(func=cmd_generate)
    v = sub.add_parser("verify", help="compare the study's printed equations with the derivation")
    v.add_argument("--json", action="store_true", help="JSON list of objects instead of a table")
    v.add_argument("--all", action="store_true", help="list every entry, not only the misprints")
    v.set_defaults(func=cmd_verify)
    latex = sub.add_parser("latex", help="print the model equations as LaTeX")
    latex.add_argument("models", nargs="*")
    latex.add_argument("--fresh", action="store_true", help="derive anew instead of reading generated/")
    latex.set_defaults(func=cmd_latex)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
