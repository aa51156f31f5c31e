"""Render derivations into ``generated/<model>/``: C kernel, module, model.json, equations.tex.

It also renders the seam shared by every model (``fwsens/include/fwsens_kernel.h``,
``fwsens/kernel_api.pxd``) from the one table of kernel functions
(:mod:`codegen.kernel_table`).

All sympy work happens here in Python; the jinja2 templates (StrictUndefined)
only loop over prepared strings. Output is deterministic: no timestamps, sorted
and canonically ordered CSE, so a second run changes no byte.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jinja2
import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.latex import LatexPrinter

from . import GENERATOR_VERSION, KERNEL_ABI
from .derive import Derivation, cse
from .hashing import CODEGEN, TEMPLATES, generator_sha256, source_sha256
from .kernel_table import KERNEL_FUNCTIONS, Blocks
from .spec import ModelSpec, Output

#: The shared seam, rendered from the kernel table: (template, path relative to the repository root).
SEAM_FILES = (("fwsens_kernel.h.j2", "fwsens/include/fwsens_kernel.h"), ("kernel_api.pxd.j2", "fwsens/kernel_api.pxd"))


class _Printer(C99CodePrinter):
    """C99 printer that writes small integer powers as products (exact and fast)."""

    def _print_Pow(self, expr: sp.Pow) -> str:
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 1 < abs(int(exp)) <= 4:
            b = self.parenthesize(base, 100)
            prod = "*".join([b] * abs(int(exp)))
            return f"({prod})" if exp > 0 else f"(1.0/({prod}))"
        return super()._print_Pow(expr)


_C_PRINTER: list[_Printer] = []


def ccode(expr: sp.Expr) -> str:
    # one printer for every call: building one (its table of math macros) took a third of the printing time;
    # doprint resets what it keeps per call, and the header/macro sets it collects are not read back
    if not _C_PRINTER:
        _C_PRINTER.append(_Printer())
    return _C_PRINTER[0].doprint(sp.sympify(expr))


class _SharedLatexPrinter(LatexPrinter):
    """sympy's LaTeX printer, printing each distinct compound subexpression once.

    A nonlinear model's A and f_b repeat the tyre law's subtrees many times (printing them took 0.8 s of the
    nonlinear model's generation). A compound expression prints the same wherever it occurs: the printer's
    settings are fixed and its methods wrap the printed arguments, never look at the parent; only a
    Float's printing depends on its depth, and atoms are not memoised. Calls with keyword arguments (a
    function printed with an exponent) are not memoised either.
    """

    def __init__(self, settings: dict[str, object]) -> None:
        super().__init__(settings)
        self._memo: dict[sp.Basic, str] = {}

    def _print(self, expr: object, **kwargs: object) -> str:
        if kwargs or not isinstance(expr, sp.Basic) or not expr.args:
            return super()._print(expr, **kwargs)
        got = self._memo.get(expr)
        if got is None:
            got = self._memo[expr] = super()._print(expr)
        return got


class _Arrays:
    """Where each symbol lives in the C signature (y, b, c, u) and its local name."""

    def __init__(self, d: Derivation) -> None:
        self.d = d
        by_symbol = {q.symbol: q.name for q in d.spec.all_quantities()}
        prefix = {x: p for p, xs in (("z_", d.z), ("b_", d.b), ("u_", d.u), ("c_", d.c)) for x in xs}
        # sensitivity states are named like dbeta_dm already
        self._names = {s: prefix[s] + by_symbol[s] if s in by_symbol else "y_" + str(s)
                       for s in (*d.y, *d.b, *d.u, *d.c)}
        self._substitution = {s: sp.Symbol(name, real=True) for s, name in self._names.items()}

    def locals_for(self, used: set[sp.Symbol]) -> list[tuple[str, str]]:
        d = self.d
        out = []
        for arr, syms in (("y", d.y), ("b", d.b), ("u", d.u), ("c", d.c)):
            for k, s in enumerate(syms):
                if s in used:
                    out.append((self.c_name(s), f"{arr}[{k}]"))
        return out

    def c_name(self, s: sp.Symbol) -> str:
        return self._names[s]

    def substitution(self) -> dict[sp.Symbol, sp.Symbol]:
        return self._substitution


def shared_xreplace(e: sp.Basic, rule: dict[sp.Basic, sp.Basic], memo: dict[sp.Basic, sp.Basic]) -> sp.Basic:
    """``e.xreplace(rule)``, with each distinct subexpression replaced once.

    A coupled Jacobian repeats large subtrees across (and within) its entries; xreplace walks every
    occurrence (2 s of the nonlinear model's generation), this walks each distinct one. The result is
    the same expression: the replacement of a subtree depends only on the subtree.
    """
    done = memo.get(e)
    if done is not None:
        return done
    if e in rule:
        done = rule[e]
    elif not e.args:
        done = e
    else:
        args = tuple(shared_xreplace(a, rule, memo) if isinstance(a, sp.Basic) else a for a in e.args)
        done = e.func(*args) if any(x is not y for x, y in zip(args, e.args)) else e
    memo[e] = done
    return done


def _function(name: str, size: int, blocks: Blocks, arrays: _Arrays) -> dict[str, object]:
    """One C function's strings: its values, its direct outputs ``out[k] = ...`` and its loops."""
    sub = arrays.substitution()
    back = {v: k for k, v in sub.items()}
    memo: dict[sp.Basic, sp.Basic] = {}
    values, nonzero = list(blocks.values), [(k, e) for k, e in blocks.direct if e != 0]
    # one CSE over the values and the direct entries: a value is usually a subexpression of a direct entry
    todo = [shared_xreplace(sp.sympify(e), sub, memo) for _, e in values + nonzero]
    reps, reduced = cse(todo)
    used: set[sp.Symbol] = set()
    for _, e in reps:
        used |= e.free_symbols
    for e in reduced:
        used |= e.free_symbols
    used_model = {back[s] for s in used if s in back}
    return {
        "name": name,
        "size": size,
        "zero_fill": len(nonzero) < size,
        "locals": arrays.locals_for(used_model),
        "temps": [(str(t), ccode(e)) for t, e in reps],
        "named": [(v, ccode(e)) for (v, _), e in zip(values, reduced)],
        "outputs": [(k, ccode(e)) for (k, _), e in zip(nonzero, reduced[len(values):])],
        "body": list(blocks.body),
    }


def kernel_context(d: Derivation) -> dict[str, object]:
    """Strings for one variant's kernel functions (None for a linear-only function of a nonlinear model)."""
    arrays = _Arrays(d)
    functions: list[dict[str, object] | None] = []
    for fn in KERNEL_FUNCTIONS:
        if not fn.generated_for(d):
            functions.append(None)
        else:
            functions.append(_function(fn.name, fn.size(d), fn.rendered(d), arrays))
    return {
        "variant": d.variant,
        "suffix": d.spec.name + ("__" + d.variant if d.variant else ""),
        "linear": int(d.coupled_linear),
        "functions": functions,
    }


def latex_context(d: Derivation) -> dict[str, object]:
    spec = d.spec
    sym = [q.symbol for q in spec.states + spec.inputs]
    latex_names = {q.symbol: q.latex_name() for q in spec.all_quantities()}
    printer = _SharedLatexPrinter({"symbol_names": latex_names})  # sp.latex(e, symbol_names=...), memoised

    def L(e: sp.Expr) -> str:
        return printer.doprint(e)

    def L_lin(e: sp.Expr) -> str:
        if not d.linear:  # expand/collect/factor of saturating tyre laws takes minutes and reads worse
            return L(e)
        e = sp.collect(sp.expand(e), sym, evaluate=False)
        parts = [sp.factor(c) * k for k, c in e.items()]
        return L(sp.Add(*parts)) if parts else "0"

    def matrix(M: sp.Matrix) -> list[list[str]]:
        tidy = sp.factor if d.linear else (lambda e: e)  # noqa: E731
        return [[L(tidy(M[i, j])) for j in range(M.cols)] for i in range(M.rows)]

    return {
        "states": [latex_names[s] for s in d.z],
        "design": [(q.name, latex_names[q.symbol], q.description) for q in spec.design_variables],
        "f": [L_lin(e) for e in d.f],
        "A": matrix(d.A),
        "B": matrix(d.B),
        "f_b": [
            (q.name, latex_names[q.symbol], [L_lin(d.f_b[i, j]) for i in range(d.f_b.rows)])
            for j, q in enumerate(spec.design_variables)
        ],
        "n_z": len(d.z),
        "n_b": len(d.b),
        "title": spec.title,
    }


def _output_json(o: Output) -> dict[str, object]:
    out: dict[str, object] = {"name": o.name, "unit": o.unit, "description": o.description,
                              "latex": o.latex if o.latex is not None else o.name}
    if o.limit is not None:
        out["limit"] = o.limit
        out["limit_note"] = o.limit_note
    if o.display is not None:
        out["display_unit"], out["display_factor"] = o.display
    return out


def model_json(d: Derivation, source: Path, variants: list[Derivation], variant_notes: dict[str, str]) -> str:
    spec: ModelSpec = d.spec

    def q(x):  # noqa: ANN001, ANN202
        out = {"name": x.name, "unit": x.unit, "description": x.description, "latex": x.latex_name()}
        if x.nominal is not None:
            out["nominal"] = x.nominal
        if x.lower is not None:
            out["lower"] = x.lower
            out["lower_open"] = x.lower_open
        if x.upper is not None:
            out["upper"] = x.upper
        return out

    data = {
        "name": spec.name,
        "title": spec.title,
        "description": spec.description,
        "reference": spec.reference,
        "generator_version": GENERATOR_VERSION,
        "kernel_abi": KERNEL_ABI,
        "source": source_label(source),
        # a shipped model is generated by `make generate`, a user's model file by `fwsens build`; the study's
        # model (the one with the printed-equation variants) names the study's equations
        "shipped": Path(source).resolve().parent == CODEGEN / "models",
        "study": bool(variants),
        "source_sha256": source_sha256(source),
        "linear": d.linear,
        "coupled_linear": d.coupled_linear,
        "states": [q(x) for x in spec.states],
        "design_variables": [q(x) for x in spec.design_variables],
        "inputs": [q(x) for x in spec.inputs],
        "fixed": [q(x) for x in spec.fixed],
        "coupled_state_names": list(d.y_names),
        "outputs": [_output_json(o) for o in spec.outputs],
        "second_order": spec.second_order,
        "kernel_functions": [fn.as_json() | {"generated": fn.generated_for(d)} for fn in KERNEL_FUNCTIONS],
        "variants": [{"name": v.variant, "replaces": list(v.replaces), "note": variant_notes[v.variant]}
                     for v in variants],
    }
    return json.dumps(data, indent=2) + "\n"


def environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(TEMPLATES),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def render_model(
    base: Derivation,
    variants: list[Derivation],
    source: Path,
    variant_notes: dict[str, str],
    extra_json: dict[str, object] | None = None,
) -> dict[str, str]:
    """All files of ``generated/<model>/`` as {filename: text}."""
    env = environment()
    spec = base.spec
    sha = source_sha256(source)
    common = {
        "model": spec.name,
        "title": spec.title,
        "generator_version": GENERATOR_VERSION,
        "kernel_abi": KERNEL_ABI,
        "source": source_label(source),
        # a shipped model is generated by `make generate`, a user's model file by `fwsens build`; the study's
        # model (the one with the printed-equation variants) names the study's equations
        "shipped": Path(source).resolve().parent == CODEGEN / "models",
        "study": bool(variants),
        "sha256": sha,
        "n_z": len(base.z),
        "n_b": len(base.b),
        "n_u": len(base.u),
        "n_c": len(base.c),
        "n_y": base.n_y,
        "n_o": len(spec.outputs),
        "functions": KERNEL_FUNCTIONS,
        "kernels": [kernel_context(base)] + [kernel_context(v) for v in variants],
        "variant_notes": variant_notes,
        "variant_list": ", ".join(repr(v) for v in [""] + [v.variant for v in variants]),
    }
    kernel_c = env.get_template("kernel.c.j2").render(**common)
    # the compiled module and the package record the C they were generated with (hand edits are refused)
    common["kernel_c_sha256"] = hashlib.sha256(kernel_c.encode()).hexdigest()
    files = {
        "kernel.h": env.get_template("kernel.h.j2").render(**common),
        "kernel.c": kernel_c,
        "module.c": env.get_template("module.c.j2").render(**common),
        "__init__.py": env.get_template("__init__.py.j2").render(**common),
        "equations.tex": env.get_template("equations.tex.j2").render(**(common | latex_context(base))),
        "model.json": model_json(base, source, variants, variant_notes),
    }
    if extra_json:
        files.update({k: json.dumps(v, indent=2) + "\n" for k, v in extra_json.items()})
    return files


def source_label(source: Path) -> str:
    """How files name their model source: ``codegen/models/<file>`` for shipped models, else the path."""
    source = Path(source).resolve()
    return f"codegen/models/{source.name}" if source.parent == CODEGEN / "models" else str(source)


def render_seam() -> dict[str, str]:
    """The model-independent seam files as {path relative to the repository root: text}."""
    env = environment()
    ctx = {"generator_version": GENERATOR_VERSION, "kernel_abi": KERNEL_ABI, "source": "codegen/kernel_table.py",
           "sha256": generator_sha256(), "functions": KERNEL_FUNCTIONS, "shipped": True}
    return {path: env.get_template(template).render(**ctx) for template, path in SEAM_FILES}


def remove_stale(directory: Path, files: dict[str, str]) -> list[str]:
    """Delete files of an earlier generation that this one no longer writes (build outputs kept)."""
    stale = [p for p in sorted(directory.iterdir())
             if p.is_file() and p.name not in files and p.suffix not in (".so", ".pyd")]
    for p in stale:
        p.unlink()
    return [p.name for p in stale]


def write_if_changed(directory: Path, files: dict[str, str]) -> list[str]:
    """Write files that differ; return the names written. Never touches identical files."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in sorted(files.items()):
        path = directory / name
        if path.exists() and path.read_text() == text:
            continue
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
        written.append(name)
    return written
