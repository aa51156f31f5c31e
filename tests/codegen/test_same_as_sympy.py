"""The generator's shortcuts give sympy's own results: CSE with memoised ordering, the memoised LaTeX
printer and the one C printer reused for every expression (generated code must not change by a byte)."""

from __future__ import annotations

import contextlib
import functools
import importlib

import pytest
import sympy as sp
from sympy.printing.latex import LatexPrinter

from codegen import derive as derive_module
from codegen import render
from codegen.__main__ import model_names
from codegen.derive import Derivation, cse, derive
from codegen.kernel_table import KERNEL_FUNCTIONS


@functools.cache
def derivation(name: str) -> Derivation:
    return derive(importlib.import_module(f"codegen.models.{name}").build())


def kernel_exprs(d: Derivation, only: str = "") -> dict[str, list[sp.Expr]]:
    """The nonzero expressions of each kernel function as render hands them to cse."""
    sub, memo = render._Arrays(d).substitution(), {}
    def handed(fn):  # noqa: ANN001, ANN202
        blocks = fn.rendered(d)
        return [e for _, e in blocks.values + blocks.direct]

    return {fn.name: [e for e in (render.shared_xreplace(sp.sympify(x), sub, memo) for x in handed(fn)) if e != 0]
            for fn in KERNEL_FUNCTIONS if fn.generated_for(d) and fn.name.startswith(only)}


@pytest.mark.parametrize("name", model_names())
def test_cse_orders_as_sympy(name, monkeypatch):
    exprs = kernel_exprs(derivation(name))
    got = {k: cse(v) for k, v in exprs.items()}
    monkeypatch.setattr(derive_module, "_canonical_order_memoised", contextlib.nullcontext)
    want = {k: cse(v) for k, v in exprs.items()}
    assert got == want
    assert sp.cse.__module__ == "sympy.simplify.cse_main" and derive_module.cse_main.ordered is sp.ordered


@pytest.mark.parametrize("name", model_names())
def test_latex_printed_as_sympy(name, monkeypatch):
    d = derivation(name)
    got = render.latex_context(d)
    monkeypatch.setattr(render, "_SharedLatexPrinter", LatexPrinter)
    assert got == render.latex_context(d)


def test_reused_c_printer_prints_as_a_fresh_one():
    d = derivation("bicycle_nonlinear")
    reps, reduced = cse(kernel_exprs(d, "rhs")["rhs"])
    exprs = [e for _, e in reps] + reduced + [sp.Float(0.25) * sp.Symbol("x") ** 3, sp.pi * sp.sqrt(2)]
    assert [render.ccode(e) for e in exprs] == [render._Printer().doprint(e) for e in exprs]
