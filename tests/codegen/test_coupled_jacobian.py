"""The coupled Jacobian built from its structure equals sympy's Jacobian of the coupled system."""

from __future__ import annotations

import random

import pytest
import sympy as sp

from codegen.derive import derive
from codegen.models import bicycle_4ws, bicycle_fws, bicycle_nonlinear
from codegen.study import printed_A


@pytest.mark.parametrize("build, variant", [(bicycle_fws.build, None), (bicycle_fws.build, "printed_8"),
                                            (bicycle_4ws.build, None), (bicycle_nonlinear.build, None)])
@pytest.mark.slow
def test_structural_jacobian_is_the_jacobian(build, variant):
    spec = build()
    d = derive(spec, variant=variant or "", **({"f_z": printed_A(spec)} if variant else {}))
    n = len(d.y)
    rng = random.Random(3)
    symbols = sorted(set(d.y) | set(d.b) | set(d.u) | set(d.c), key=str)
    point = [rng.uniform(0.3, 1.7) for _ in symbols]
    # every row for the small models; for the nonlinear one a state's row and two sensitivity rows
    rows = list(range(n)) if n <= 14 else [0, len(d.z), n - 1]
    want = [[sp.diff(d.coupled[r], var) for var in d.y] for r in rows]
    got = [[d.coupled_jac[r, k] for k in range(n)] for r in rows]
    w = sp.lambdify(symbols, want, "math")(*point)  # nested lists: plain floats
    g = sp.lambdify(symbols, got, "math")(*point)
    for a in range(len(rows)):
        for k in range(n):
            assert abs(g[a][k] - w[a][k]) <= 1e-300 + 1e-12 * abs(w[a][k]), (rows[a], k, g[a][k], w[a][k])
