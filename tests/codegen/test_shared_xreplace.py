"""codegen.render.shared_xreplace is xreplace, walking each distinct subexpression once."""

from __future__ import annotations

import random

import sympy as sp

from codegen.render import shared_xreplace


def random_expr(rng: random.Random, syms: list[sp.Symbol], depth: int) -> sp.Expr:
    if depth == 0:
        return rng.choice(syms + [sp.Integer(rng.randint(1, 5)), sp.Rational(1, rng.randint(2, 7))])
    op = rng.choice([sp.Add, sp.Mul, sp.Pow, sp.atan, sp.sin, sp.exp])
    if op in (sp.atan, sp.sin, sp.exp):
        return op(random_expr(rng, syms, depth - 1))
    if op is sp.Pow:
        return sp.Pow(random_expr(rng, syms, depth - 1), rng.choice([2, -1, sp.Rational(1, 2)]))
    return op(*(random_expr(rng, syms, depth - 1) for _ in range(rng.randint(2, 3))))


def test_equals_xreplace_on_random_expressions_with_shared_subtrees():
    x, y, z = sp.symbols("x y z", real=True)
    cx, cy = sp.symbols("c_x c_y", real=True)
    rule = {x: cx, y: cy}
    rng = random.Random(1)
    memo: dict[sp.Basic, sp.Basic] = {}
    for _ in range(200):
        shared = random_expr(rng, [x, y, z], 3)
        e = random_expr(rng, [x, y, z, shared], 3) + shared * random_expr(rng, [x, shared], 2)
        assert shared_xreplace(e, rule, memo) == e.xreplace(rule)
    # the rule's keys are matched as subexpressions too, not only symbols
    assert shared_xreplace(sp.sin(x * y) + x * y, {x * y: z}, {}) == sp.sin(z) + z
