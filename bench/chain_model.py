"""The synthetic chain of masses of the growth benchmarks, as the model file a user would write.

``CHAIN.format(k=k)`` is the text of a model file (the public ``fwsens.codegen.spec`` API) of ``k`` masses with tanh
springs and linear dampers, the steering input forcing the first: n = 2 k states, p = 4 k design variables.
bench_growth.py, bench_adjoint_nonlinear.py and tests/codegen/test_blocks.py write it out.
"""

CHAIN = '''
"""A chain of {k} masses with tanh springs and linear dampers, the steering input forcing the first."""

import sympy as sp
from fwsens.codegen.spec import ModelSpec, Quantity

K = {k}


def build() -> ModelSpec:
    V, delta = sp.symbols("V delta_f", real=True)
    x = sp.symbols(f"x0:{{K}}", real=True)
    v = sp.symbols(f"v0:{{K}}", real=True)
    m = sp.symbols(f"m0:{{K}}", positive=True)
    k = sp.symbols(f"k0:{{K}}", positive=True)
    c = sp.symbols(f"c0:{{K}}", positive=True)
    a = sp.symbols(f"a0:{{K}}", positive=True)

    def spring(i, stretch):  # force of link i: k tanh(a s) / a, linear (k s) for small stretches
        return k[i] * sp.tanh(a[i] * stretch) / a[i]

    rhs_x, rhs_v = [], []
    for i in range(K):
        left = spring(i, x[i] - (x[i - 1] if i else 0)) + c[i] * (v[i] - (v[i - 1] if i else 0))
        right = spring(i + 1, x[i + 1] - x[i]) + c[i + 1] * (v[i + 1] - v[i]) if i + 1 < K else 0
        drive = 1000 * V * delta if i == 0 else 0
        rhs_x.append(v[i])
        rhs_v.append((right - left + drive) / m[i])
    pos = {{"lower": 0.0}}
    return ModelSpec(
        name="chain{k}", title="A chain of {k} masses", description="Synthetic: pipeline growth.",
        states=tuple(Quantity(s, str(s), "m", "position") for s in x)
        + tuple(Quantity(s, str(s), "m/s", "velocity") for s in v),
        design_variables=tuple(Quantity(s, str(s), "kg", "mass", 100.0 + i, **pos) for i, s in enumerate(m))
        + tuple(Quantity(s, str(s), "N/m", "stiffness", 1.0e4 * (1 + 0.1 * i), **pos) for i, s in enumerate(k))
        + tuple(Quantity(s, str(s), "N s/m", "damping", 300.0, **pos) for s in c)
        + tuple(Quantity(s, str(s), "1/m", "saturation", 5.0, **pos) for s in a),
        inputs=(Quantity(delta, "delta_f", "rad", "steering input"),),
        fixed=(Quantity(V, "V", "m/s", "forward speed", 20.0, lower=0.0, upper=150.0),),
        rhs=tuple(rhs_x) + tuple(rhs_v),
    )
'''
