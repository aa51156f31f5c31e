"""codegen.derive.SharedDiff is sp.diff, node for node, differentiating each distinct subexpression once.

Node for node (sympy's ``==`` is structural), not only mathematically: the generated kernels are printed from these
expressions, so a different but equal form would change generated code.
"""

from __future__ import annotations

import importlib
import random

import pytest
import sympy as sp

from codegen.__main__ import model_names
from codegen.derive import SharedDiff
from tests.codegen.test_shared_xreplace import random_expr


def same(a: sp.Basic, b: sp.Basic) -> bool:
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("name", model_names())
def test_first_and_second_derivatives_of_every_model(name):
    spec = importlib.import_module(f"codegen.models.{name}").build()
    z = [q.symbol for q in spec.states]
    b = [q.symbol for q in spec.design_variables]
    u = [q.symbol for q in spec.inputs]
    if name == "bicycle_nonlinear":  # sympy takes ~30 s for all of them: three design variables here
        b = b[:3]
    diff = SharedDiff()
    for e in list(spec.rhs) + [sp.sympify(o.expr) for o in spec.outputs]:
        for v in z + b + u:
            want = sp.diff(e, v)
            assert same(diff(e, v), want), (name, e, v)
            for w in z if e in spec.rhs else []:  # the coupled Jacobian's second derivatives, by the states
                assert same(diff(diff(e, v), w), sp.diff(want, w)), (name, e, v, w)


def test_random_expressions_with_shared_subtrees():
    x, y, k = sp.symbols("x y k", real=True)
    p = sp.Symbol("p", positive=True)
    rng = random.Random(2)
    diff = SharedDiff()
    for _ in range(60):
        shared = random_expr(rng, [x, y, p], 3)
        e = random_expr(rng, [x, y, k, shared], 3) + shared * random_expr(rng, [x, shared], 2)
        for v in (x, y, p):
            assert same(diff(e, v), sp.diff(e, v)), (e, v)


def test_rules_it_does_not_transcribe_go_to_sympy():
    x, y = sp.symbols("x y", real=True)
    f = sp.Function("f")
    cases = [x**y, sp.exp(x * y), sp.log(x**2 + 1), sp.Abs(x) * y, sp.atan2(y, x), sp.Max(x, y**2),
             sp.Piecewise((x**2, x > 0), (y, True)), f(x * y) + x, sp.Derivative(f(x), x) * x, sp.Integer(3),
             sp.sqrt(x**2 + y**2), sp.tan(x) * sp.cos(x * y), sp.Float(1.5) * x**2]
    diff = SharedDiff()
    for e in cases:
        for v in (x, y):
            assert same(diff(e, v), sp.diff(e, v)), (e, v)
    assert diff(x * y, f(x)) == sp.diff(x * y, f(x))  # not a symbol: sympy's own handling
