"""Generic derivation: any ModelSpec -> Jacobians, parameter derivatives, coupled DDM system.

Nothing here knows about vehicles. For ``z' = f(z, b, u; c)`` with states z,
design variables b, inputs u and fixed parameters c:

* ``A = df/dz``, ``B = df/du``, ``f_b = df/db``;
* the direct-differentiation system ``S' = f_z S + f_b`` for ``S = dz/db``
  (``S(0) = 0``), coupled with the states as ``y = [z; vec(S)]``, ``vec``
  row-major over (state, design variable);
* the Jacobian of that coupled system with respect to y;
* whether the model is linear in (z, u) with no constant term, which the
  exact (matrix exponential) backend relies on.

``f_z`` and ``f_b`` can be overridden, which is how the study's printed (and
partly misprinted) forms are replayed.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import sympy as sp

from .spec import ModelSpec


def sensitivity_name(state: str, parameter: str) -> str:
    """Name of ``d state / d parameter`` in arrays, C code and CSV columns."""
    return f"d{state}_d{parameter}"


@dataclass(frozen=True)
class Derivation:
    spec: ModelSpec
    variant: str
    z: tuple[sp.Symbol, ...]
    b: tuple[sp.Symbol, ...]
    u: tuple[sp.Symbol, ...]
    c: tuple[sp.Symbol, ...]
    S: sp.Matrix
    f: sp.Matrix
    A: sp.Matrix
    B: sp.Matrix
    f_b: sp.Matrix
    f_z_used: sp.Matrix
    f_b_used: sp.Matrix
    y: tuple[sp.Symbol, ...]
    y_names: tuple[str, ...]
    coupled: sp.Matrix
    coupled_jac: sp.Matrix
    linear: bool
    coupled_linear: bool
    replaces: tuple[str, ...] = ()  # which of "f_z", "f_b" the variant overrides in the sensitivity equations
    # the outputs (n_o), and their derivatives d g/dz (n_o, n_z), d g/db (n_o, n_b)
    g: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 1))
    g_z: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 0))
    g_b: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 0))

    @property
    def n_y(self) -> int:
        return len(self.y)


def _numerically_nonzero(e: sp.Expr, rng: random.Random) -> bool:
    """Cheap screen before simplify: a random evaluation that is clearly nonzero settles it."""
    syms = sorted(e.free_symbols, key=str)
    for _ in range(3):
        try:
            # xreplace, not subs: the same numbers, without subs's per-node matching (2 s of the nonlinear model)
            v = complex(e.xreplace({s: sp.Float(rng.uniform(0.3, 1.7), 30) for s in syms}).evalf(30))
        except (TypeError, ValueError, ZeroDivisionError):
            return False
        if abs(v) > 1e-12:
            return True
    return False


def _coupled_jacobian(A: sp.Matrix, fz: sp.Matrix, fb: sp.Matrix, S: sp.Matrix, z: tuple[sp.Symbol, ...]
                      ) -> sp.Matrix:
    """Jacobian of ``y' = [f; fz S + fb]`` with respect to ``y = [z, vec(S)]``, from its structure.

    ``d f/dz = A``, ``d f/dS = 0``; ``d (fz S + fb)_ij / dz_k = sum_m (d fz_im/dz_k) S_mj + d fb_ij/dz_k`` and
    ``d (fz S + fb)_ij / dS_kl = fz_ik [l = j]``. Differentiating the small entries of ``fz`` and ``fb`` once each
    instead of every entry of the coupled system with respect to every state is what keeps a nonlinear model's
    derivation short (the same matrix as ``coupled.jacobian(y)``: tests/codegen compare them).
    """
    nz, nb = S.shape
    dfz = [[[sp.diff(fz[i, m], z[k]) for k in range(nz)] for m in range(nz)] for i in range(nz)]
    dfb = [[[sp.diff(fb[i, j], z[k]) for k in range(nz)] for j in range(nb)] for i in range(nz)]
    J = sp.zeros(nz + nz * nb, nz + nz * nb)
    J[:nz, :nz] = A
    for i in range(nz):
        for j in range(nb):
            row = nz + i * nb + j
            for k in range(nz):
                J[row, k] = sum((dfz[i][m][k] * S[m, j] for m in range(nz)), sp.Integer(0)) + dfb[i][j][k]
                J[row, nz + k * nb + j] = fz[i, k]
    return J


def is_linear(exprs: sp.Matrix, variables: list[sp.Symbol]) -> bool:
    """True if every entry is homogeneous linear in ``variables`` (no constant term)."""
    zero = {v: 0 for v in variables}
    rng = random.Random(0)
    for e in exprs:
        for v in variables:
            d = sp.diff(e, v)
            if any(_numerically_nonzero(sp.diff(d, w), rng) for w in variables):
                return False
    for e in exprs:
        if sp.simplify(e.subs(zero)) != 0:
            return False
        for v in variables:
            d = sp.diff(e, v)
            if any(sp.simplify(sp.diff(d, w)) != 0 for w in variables):
                return False
    return True


def derive(
    spec: ModelSpec,
    *,
    variant: str = "",
    f_z: sp.Matrix | None = None,
    f_b: sp.Matrix | None = None,
) -> Derivation:
    """Derive everything the code generator and the verifier need from ``spec``.

    Parameters
    ----------
    spec
        The model.
    variant
        Label of an override set (empty for the model as derived).
    f_z, f_b
        Replace ``df/dz`` or ``df/db`` inside the sensitivity equations only;
        the state equations stay as derived.
    """
    z = tuple(q.symbol for q in spec.states)
    b = tuple(q.symbol for q in spec.design_variables)
    u = tuple(q.symbol for q in spec.inputs)
    c = tuple(q.symbol for q in spec.fixed)
    f = sp.Matrix(spec.rhs)
    A = f.jacobian(z)
    B = f.jacobian(u) if u else sp.zeros(len(z), 0)
    Fb = f.jacobian(b)
    fz_used = A if f_z is None else sp.Matrix(f_z)
    fb_used = Fb if f_b is None else sp.Matrix(f_b)
    if fz_used.shape != A.shape or fb_used.shape != Fb.shape:
        raise ValueError(f"override shapes {fz_used.shape}, {fb_used.shape} != {A.shape}, {Fb.shape}")

    names_z = [q.name for q in spec.states]
    names_b = [q.name for q in spec.design_variables]
    S = sp.Matrix(
        len(z),
        len(b),
        lambda i, j: sp.Symbol(sensitivity_name(names_z[i], names_b[j]), real=True),
    )
    dS = fz_used * S + fb_used
    y = z + tuple(S[i, j] for i in range(len(z)) for j in range(len(b)))
    y_names = tuple(names_z) + tuple(
        sensitivity_name(names_z[i], names_b[j]) for i in range(len(z)) for j in range(len(b))
    )
    coupled = sp.Matrix(list(f) + [dS[i, j] for i in range(len(z)) for j in range(len(b))])
    coupled_jac = _coupled_jacobian(A, fz_used, fb_used, S, z)
    g = sp.Matrix([sp.sympify(o.expr) for o in spec.outputs]) if spec.outputs else sp.zeros(0, 1)
    g_z = g.jacobian(z) if spec.outputs else sp.zeros(0, len(z))
    g_b = g.jacobian(b) if spec.outputs else sp.zeros(0, len(b))
    return Derivation(
        spec=spec,
        variant=variant,
        z=z,
        b=b,
        u=u,
        c=c,
        S=S,
        f=f,
        A=A,
        B=B,
        f_b=Fb,
        f_z_used=fz_used,
        f_b_used=fb_used,
        y=y,
        y_names=y_names,
        coupled=coupled,
        coupled_jac=coupled_jac,
        linear=is_linear(f, list(z) + list(u)),
        coupled_linear=is_linear(coupled, list(y) + list(u)),
        replaces=tuple(name for name, override in (("f_z", f_z), ("f_b", f_b)) if override is not None),
        g=g,
        g_z=g_z,
        g_b=g_b,
    )


def cse(exprs: list[sp.Expr], prefix: str = "t") -> tuple[list[tuple[sp.Symbol, sp.Expr]], list[sp.Expr]]:
    """Common-subexpression elimination with deterministic temporary names.

    Without sympy's "basic" pre-optimisations: on the nonlinear model's coupled Jacobian they took ~70 s of
    the ~80 s of `make generate` and gave kernels no faster (bench numbers in the issue-13 note).
    """
    symbols = sp.numbered_symbols(prefix)
    replacements, reduced = sp.cse(exprs, symbols=symbols, optimizations=None, order="canonical")
    return replacements, list(reduced)
