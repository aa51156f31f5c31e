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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cached_property

import sympy as sp
from sympy.core.basic import Basic
from sympy.core.function import ArgumentIndexError, Function
from sympy.core.sorting import _nodes as _sympy_nodes
from sympy.core.sorting import default_sort_key
from sympy.core.sorting import ordered as _sympy_ordered
from sympy.ntheory.multinomial import multinomial_coefficients_iterator
from sympy.simplify import cse_main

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
    linear: bool
    coupled_linear: bool
    replaces: tuple[str, ...] = ()  # which of "f_z", "f_b" the variant overrides in the sensitivity equations
    # the outputs (n_o), and their derivatives d g/dz (n_o, n_z), d g/db (n_o, n_b)
    g: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 1))
    g_z: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 0))
    g_b: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 0))
    # the derivation's memoised derivatives: the kernel table's further derivatives (d rhs/du, the outputs' second
    # derivatives) reuse the first ones and share their subexpressions
    diff: SharedDiff | None = field(default=None, repr=False, compare=False)

    @property
    def n_y(self) -> int:
        return len(self.y)

    @cached_property
    def coupled(self) -> sp.Matrix:
        """The coupled right-hand side ``[f; vec(f_z S + f_b)]``, expanded (n_y entries).

        Built on first use: the kernels are rendered from blocks (``codegen.kernel_table``), so a large model's
        build never expands it; tests, the linearity check of a linear model and ``d rhs/du`` read it."""
        return coupled_rhs(self.f, self.f_z_used, self.f_b_used, self.S)

    @cached_property
    def coupled_jac(self) -> sp.Matrix:
        """The Jacobian of :attr:`coupled` by y, expanded (n_y^2 entries; built on first use, for tests)."""
        return _coupled_jacobian(self.A, self.f_z_used, self.f_b_used, self.S, self.z,
                                 self.diff if self.diff is not None else SharedDiff())


class SharedDiff:
    """``sp.diff(e, x)``, with each distinct subexpression differentiated once per variable.

    sympy's ``diff`` re-enters ``Derivative`` for every node of the tree, recomputing its free symbols and
    walking its result again, and differentiates a subtree anew wherever it occurs; second derivatives of
    the tyre laws repeat large subtrees (the nonlinear model's derivation took 4.9 s CPU, 0.7 s with this).
    This applies sympy's own rules (the same constructors, in the same order) once per distinct
    (subexpression, variable), so the result is the same expression, node for node; anything but Add, Mul,
    Pow, a symbol or a function with its own ``fdiff`` under sympy's chain rule goes to ``sp.diff`` itself.
    tests/codegen compare it with ``sp.diff`` on every model.
    """

    def __init__(self) -> None:
        self._free: dict[sp.Basic, set[sp.Basic]] = {}
        self._memo: dict[tuple[sp.Basic, sp.Basic], sp.Expr] = {}

    def free_symbols(self, e: sp.Basic) -> set[sp.Basic]:
        got = self._free.get(e)
        if got is None:
            if e.args and type(e).free_symbols is Basic.free_symbols:  # the union over the arguments
                got = set().union(*(self.free_symbols(a) for a in e.args))
            else:
                got = e.free_symbols
            self._free[e] = got
        return got

    def __call__(self, e: sp.Expr, x: sp.Symbol) -> sp.Expr:
        key = (e, x)
        got = self._memo.get(key)
        if got is None:
            got = self._memo[key] = self._diff(sp.sympify(e), x)
        return got

    def jacobian(self, exprs: sp.Matrix, wrt: tuple[sp.Symbol, ...] | list[sp.Symbol]) -> sp.Matrix:
        """``exprs.jacobian(wrt)`` for a column or row vector."""
        flat = list(exprs)
        return sp.Matrix(len(flat), len(wrt), lambda i, j: self(flat[i], wrt[j]))

    def _diff(self, e: sp.Expr, x: sp.Symbol) -> sp.Expr:
        # the branches transcribe Derivative.__new__ (zero when x is not free) and sympy's _eval_derivative
        # of each class; Derivative.__new__ returns that result unchanged when it holds no Derivative
        if not isinstance(x, sp.Symbol) or not isinstance(e, sp.Expr):
            return sp.diff(e, x)
        if x not in self.free_symbols(e):
            return sp.S.Zero
        t = type(e)
        if isinstance(e, sp.Symbol):
            return sp.S.One  # e is x, its only free symbol
        if t is sp.Add:  # Add._eval_derivative
            return e.func(*[self(a, x) for a in e.args])
        if t is sp.Mul:  # Mul._eval_derivative_n_times(x, 1): the Leibniz rule
            args = e.args
            terms = [c * sp.Mul(*[self(a, x) if k else a for k, a in zip(kvals, args)])
                     for kvals, c in multinomial_coefficients_iterator(len(args), sp.S.One)]
            return sp.Add(*terms)
        if t is sp.Pow:  # Pow._eval_derivative
            dbase, dexp = self(e.base, x), self(e.exp, x)
            return e * (dexp * sp.log(e.base) + dbase * e.exp / e.base)
        if (isinstance(e, Function) and t._eval_derivative is Function._eval_derivative
                and t._eval_derivative_n_times is Basic._eval_derivative_n_times
                and t.fdiff is not Function.fdiff):  # the chain rule of a function that knows its derivative
            terms = []
            for i, a in enumerate(e.args, 1):
                da = self(a, x)
                if da.is_zero:
                    continue
                try:
                    df = e.fdiff(i)
                except ArgumentIndexError:  # sympy writes a Derivative object then: its own diff
                    return sp.diff(e, x)
                terms.append(df * da)
            return sp.Add(*terms)
        return sp.diff(e, x)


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


def coupled_rhs(f: sp.Matrix, fz: sp.Matrix, fb: sp.Matrix, S: sp.Matrix) -> sp.Matrix:
    """``[f; vec(fz S + fb)]``, row-major over (state, design variable)."""
    dS = fz * S + fb
    return sp.Matrix(list(f) + [dS[i, j] for i in range(S.rows) for j in range(S.cols)])


def _coupled_jacobian(A: sp.Matrix, fz: sp.Matrix, fb: sp.Matrix, S: sp.Matrix, z: tuple[sp.Symbol, ...],
                      diff: SharedDiff) -> sp.Matrix:
    """Jacobian of ``y' = [f; fz S + fb]`` with respect to ``y = [z, vec(S)]``, from its structure.

    ``d f/dz = A``, ``d f/dS = 0``; ``d (fz S + fb)_ij / dz_k = sum_m (d fz_im/dz_k) S_mj + d fb_ij/dz_k`` and
    ``d (fz S + fb)_ij / dS_kl = fz_ik [l = j]``. Differentiating the small entries of ``fz`` and ``fb`` once each
    instead of every entry of the coupled system with respect to every state is what keeps a nonlinear model's
    derivation short (the same matrix as ``coupled.jacobian(y)``: tests/codegen compare them).
    """
    nz, nb = S.shape
    dfz = [[[diff(fz[i, m], z[k]) for k in range(nz)] for m in range(nz)] for i in range(nz)]
    dfb = [[[diff(fb[i, j], z[k]) for k in range(nz)] for j in range(nb)] for i in range(nz)]
    J = sp.zeros(nz + nz * nb, nz + nz * nb)
    J[:nz, :nz] = A
    for i in range(nz):
        for j in range(nb):
            row = nz + i * nb + j
            for k in range(nz):
                J[row, k] = sum((dfz[i][m][k] * S[m, j] for m in range(nz)), sp.Integer(0)) + dfb[i][j][k]
                J[row, nz + k * nb + j] = fz[i, k]
    return J


def is_linear(exprs: sp.Matrix, variables: list[sp.Symbol], diff: SharedDiff | None = None) -> bool:
    """True if every entry is homogeneous linear in ``variables`` (no constant term).

    ``diff`` may carry derivatives already taken (``derive`` passes the one its Jacobians used).
    """
    diff = SharedDiff() if diff is None else diff
    zero = {v: 0 for v in variables}
    rng = random.Random(0)
    wanted = set(variables)

    def among(e: sp.Expr) -> list[sp.Symbol]:  # the variables e holds, in their order (d/dw of the others is 0)
        held = e.free_symbols & wanted
        return [v for v in variables if v in held]

    for e in exprs:
        for v in among(e):
            d = diff(e, v)
            # a second derivative that is 0 as built is zero: no evaluation (nor simplify below) needed
            if any(_numerically_nonzero(dd, rng) for w in among(d) if (dd := diff(d, w)) != 0):
                return False
    for e in exprs:
        if sp.simplify(e.subs(zero)) != 0:
            return False
        for v in among(e):
            d = diff(e, v)
            if any(sp.simplify(dd) != 0 for w in among(d) if (dd := diff(d, w)) != 0):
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
    diff = SharedDiff()  # the first and second derivatives below share most of their subexpressions
    A = diff.jacobian(f, z)
    B = diff.jacobian(f, u) if u else sp.zeros(len(z), 0)
    Fb = diff.jacobian(f, b)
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
    y = z + tuple(S[i, j] for i in range(len(z)) for j in range(len(b)))
    y_names = tuple(names_z) + tuple(
        sensitivity_name(names_z[i], names_b[j]) for i in range(len(z)) for j in range(len(b))
    )
    g = sp.Matrix([sp.sympify(o.expr) for o in spec.outputs]) if spec.outputs else sp.zeros(0, 1)
    g_z = diff.jacobian(g, z) if spec.outputs else sp.zeros(0, len(z))
    g_b = diff.jacobian(g, b) if spec.outputs else sp.zeros(0, len(b))
    linear = is_linear(f, list(z) + list(u), diff)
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
        linear=linear,
        # the coupled system holds f itself: not linear in (y, u) unless f is in (z, u); its own check (second
        # derivatives of n (1 + p) entries) is what a large nonlinear model's derivation would spend most on
        coupled_linear=linear and is_linear(coupled_rhs(f, fz_used, fb_used, S), list(y) + list(u), diff),
        replaces=tuple(name for name, override in (("f_z", f_z), ("f_b", f_b)) if override is not None),
        diff=diff,
        g=g,
        g_z=g_z,
        g_b=g_b,
    )


class _CanonicalOrder:
    """``sympy.ordered(seq)`` with default keys, with the node counts of the subexpressions memoised.

    ``sp.cse(order="canonical")`` orders the arguments of every Add and Mul it rebuilds by their node count,
    then ``default_sort_key``; sympy counts the nodes by walking each argument's whole tree, at every level
    (on the nonlinear model's coupled Jacobian that was half of its CSE time). This sorts by the same keys,
    applied the same way: groups by node count in increasing order, ties split by ``default_sort_key`` only
    within a group, remaining ties in their given order.
    """

    def __init__(self) -> None:
        self._nodes: dict[sp.Basic, float] = {}

    def count(self, e: sp.Basic) -> float:
        got = self._nodes.get(e)
        if got is None:  # sympy.core.sorting._node_count
            got = self._nodes[e] = 0.5 if e.is_Float else 1 + sum(map(self.count, e.args))
        return got

    def nodes(self, e: object) -> float:
        if isinstance(e, sp.Basic) and not isinstance(e, sp.Derivative):
            return self.count(e)
        return _sympy_nodes(e)

    def __call__(self, seq, keys=None, default=True, warn=False):  # noqa: ANN001, ANN204 (sympy's signature)
        if keys is not None or not default or warn:
            return _sympy_ordered(seq, keys, default, warn)
        seq = list(seq)
        if len(seq) < 2:
            return iter(seq)
        out = []
        for _, group in sorted(_groups(seq, self.nodes).items()):
            if len(group) > 1:
                for _, tied in sorted(_groups(group, default_sort_key).items()):
                    out.extend(tied)
            else:
                out.extend(group)
        return iter(out)


def _groups(seq: list[object], key: Callable[[object], object]) -> dict[object, list[object]]:
    out: dict[object, list[object]] = {}
    for a in seq:
        out.setdefault(key(a), []).append(a)
    return out


@contextmanager
def _canonical_order_memoised() -> Iterator[None]:
    """Within the block, sympy's CSE orders arguments through :class:`_CanonicalOrder` (same order, faster).

    Only if ``sympy.simplify.cse_main`` orders with ``sympy.ordered`` as this was written for; otherwise
    sympy stays as it is. tests/codegen compare the CSE of every model's kernels with and without it.
    """
    if getattr(cse_main, "ordered", None) is not _sympy_ordered:
        yield
        return
    cse_main.ordered = _CanonicalOrder()
    try:
        yield
    finally:
        cse_main.ordered = _sympy_ordered


def cse(exprs: list[sp.Expr], prefix: str = "t") -> tuple[list[tuple[sp.Symbol, sp.Expr]], list[sp.Expr]]:
    """Common-subexpression elimination with deterministic temporary names.

    Without sympy's "basic" pre-optimisations: on the nonlinear model's coupled Jacobian they took ~70 s of
    the ~80 s of `make generate` and gave kernels no faster (bench numbers in the issue-13 note).
    """
    symbols = sp.numbered_symbols(prefix)
    with _canonical_order_memoised():
        replacements, reduced = sp.cse(exprs, symbols=symbols, optimizations=None, order="canonical")
    return replacements, list(reduced)
