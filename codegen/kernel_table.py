"""The one table of generated kernel functions.

Every row becomes a C function per model variant, an entry of the ``fn`` array
of the ``fws_kernel`` struct (``fwsens/include/fwsens_kernel.h``, generated from
this table), an index constant and size in the Cython declarations
(``fwsens/kernel_api.pxd``, generated too), and an entry of ``model.json``'s
``kernel_functions`` from which the runtime (``fwsens.Model.kernel_function``)
reads the output shape. Adding a kernel function is one row here; nothing else
is kept by hand.

All functions share one C signature ``(t, y, b, c, u, out)``; ``reads`` says how
much of ``y`` a function reads (the coupled state or only the states ``z``).
Sizes are products of ``n_z, n_b, n_u, n_c, n_y, n_o`` (n_o: the model's outputs); every output is
row-major.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import sympy as sp

from .derive import Derivation, SharedDiff

Exprs = Callable[[Derivation], list[sp.Expr]]


def _diff(d: Derivation) -> SharedDiff:
    """The derivation's memoised ``sp.diff`` (the same expressions, node for node; a new one if it has none)."""
    return d.diff if d.diff is not None else SharedDiff()


def _rowmajor(M: sp.Matrix) -> list[sp.Expr]:
    return [M[i, j] for i in range(M.rows) for j in range(M.cols)]


def _stack(mats: list[sp.Matrix]) -> list[sp.Expr]:
    return [e for M in mats for e in _rowmajor(M)]


def _outputs_sens_by(d: Derivation, wrt: tuple[sp.Symbol, ...]) -> list[sp.Expr]:
    """``d vec(g_z S + g_b) / d wrt``, the outputs' sensitivities differentiated: (n_o, n_b, len(wrt)).

    ``(g_z S + g_b)_ij`` is linear in the sensitivities: by ``S_qj`` its derivative is ``g_z[i, q]`` and by every
    other column's 0, written down rather than differentiated (n_o n_b n_y derivatives of which all but
    n_o n_b (n_z + n_u) are these)."""
    if not wrt or not len(d.g):
        return []
    n_z, n_b, diff = len(d.z), len(d.b), _diff(d)
    G = d.g_z * d.S + d.g_b
    column = {d.S[q, j]: (q, j) for q in range(n_z) for j in range(n_b)}
    out: list[sp.Expr] = []
    for i in range(len(d.g)):
        for j in range(n_b):
            for x in wrt:
                if x in column:
                    q, jj = column[x]
                    out.append(d.g_z[i, q] if jj == j else sp.S.Zero)
                else:
                    out.append(diff(G[i, j], x))
    return out


def _f_b_used_by(d: Derivation, wrt: tuple[sp.Symbol, ...]) -> list[sp.Expr]:
    """``d f_b_used[:, j] / d wrt`` stacked over design variables j: (n_b, n_z, len(wrt))."""
    if not wrt:
        return []
    diff = _diff(d)
    return _stack([diff.jacobian(d.f_b_used[:, j], wrt) for j in range(len(d.b))])


@dataclass(frozen=True)
class Blocks:
    """A kernel function as its small symbolic blocks and C loops over the design variables (issue 28, item 4).

    A sensitivity function's expanded entries hold a product with S for every (row, design variable): their
    derivation, CSE and C grow as (non-zeros of df/dz) x n_b, and the coupled Jacobian's as n_y^2 entries.
    As blocks, only the distinct coefficients are symbolic (df/dz, its derivatives, df/db, ...: what the
    expanded entries are made of) and the products with S are a loop over the design variables in C:

    * ``values``: C locals ``(name, expression)``, structural zeros dropped;
    * ``direct``: ``out[k] = expression`` (the entries that are no product with S; the renderer drops zeros);
    * ``body``: C statements after them, reading the values, ``y`` and ``out`` (``out`` zero-filled first).

    The same numbers as the expanded entries (``exprs``), summed in another order: tests/model compare the
    compiled kernels with the lambdified expanded entries.
    """

    values: tuple[tuple[str, sp.Expr], ...]
    direct: tuple[tuple[int, sp.Expr], ...]
    body: tuple[str, ...]


#: one line of a loop over the design variables j: ``out[base + j stride] += sum_m coef_m S[m, j]`` (products) or
#: ``out[base + j stride] = value`` (copies)
_Line = tuple[int, int, list[tuple[int, sp.Expr]]]
_Copy = tuple[int, int, sp.Expr]


def _times_j(stride: int) -> str:
    return "j" if stride == 1 else f"j * {stride}"


def _loop_blocks(d: Derivation, direct: list[tuple[int, sp.Expr]], products: list[_Line],
                 copies: list[_Copy] | None = None) -> Blocks:
    """Blocks of a function whose entries are ``direct`` plus, per design variable, products with S and copies."""
    nz, nb = len(d.z), len(d.b)
    values: list[tuple[str, sp.Expr]] = []
    lines: list[str] = []
    for base, stride, coefs in products:
        terms = []
        for m, e in coefs:
            name = f"p{len(values)}"
            values.append((name, e))
            terms.append(f"{name} * S[{m * nb}]")
        lines.append(f"out[{base} + {_times_j(stride)}] += {' + '.join(terms)};")
    for base, stride, e in copies or []:
        name = f"a{len(values)}"
        values.append((name, e))
        lines.append(f"out[{base} + {_times_j(stride)}] = {name};")
    body: tuple[str, ...] = ()
    if nb and lines:
        body = (f"for (size_t j = 0; j < {nb}; ++j) {{",
                *([f"    const double *S = y + {nz} + j; /* S[m * {nb}] = d z_m / d b_j */"] if products else []),
                *("    " + line for line in lines), "}")
    return Blocks(tuple(values), tuple(direct), body)


def _by(d: Derivation, e: sp.Expr, wrt: tuple[sp.Symbol, ...]) -> list[tuple[int, sp.Expr]]:
    """The nonzero ``(w, d e / d wrt[w])``, differentiating only by the variables ``e`` holds."""
    diff = _diff(d)
    held = diff.free_symbols(e)
    out = []
    for w, x in enumerate(wrt):
        if x in held and (de := diff(e, x)) != 0:
            out.append((w, de))
    return out


def _derivative_lines(d: Derivation, M: sp.Matrix, wrt: tuple[sp.Symbol, ...], base: Callable[[int, int], int],
                      stride: int) -> list[_Line]:
    """The lines ``out[base(r, w) + j stride] += sum_m (d M[r, m] / d wrt[w]) S[m, j]``, over the nonzero terms."""
    lines = []
    for r in range(M.rows):
        terms: dict[int, list[tuple[int, sp.Expr]]] = {}
        for m in range(M.cols):
            if M[r, m] != 0:
                for w, de in _by(d, M[r, m], wrt):
                    terms.setdefault(w, []).append((m, de))
        lines += [(base(r, w), stride, terms[w]) for w in sorted(terms)]
    return lines


def _constant_derivatives(d: Derivation, M: sp.Matrix, wrt: tuple[sp.Symbol, ...], first: int, row: int
                          ) -> list[tuple[int, sp.Expr]]:
    """``(k, d M[i, j] / d wrt[w])`` at row ``first + i n_b + j``, column w of a row-major matrix with rows of ``row``
    entries: the entries of the derivative of ``(. ) S + M`` that are no product with S (M is f_b or g_b)."""
    nb = len(d.b)
    return [((first + i * nb + j) * row + w, de)
            for i in range(M.rows) for j in range(nb) if M[i, j] != 0 for w, de in _by(d, M[i, j], wrt)]


def _rhs_blocks(d: Derivation) -> Blocks:
    """``[f; vec(f_z S + f_b)]``: f and f_b direct, f_z S as the loop."""
    nz, nb, fz = len(d.z), len(d.b), d.f_z_used
    direct = [(i, d.f[i]) for i in range(nz)]
    direct += [(nz + i * nb + j, d.f_b_used[i, j]) for i in range(nz) for j in range(nb)]
    products = [(nz + i * nb, 1, coefs) for i in range(nz)
                if (coefs := [(m, fz[i, m]) for m in range(nz) if fz[i, m] != 0])]
    return _loop_blocks(d, direct, products)


def _jac_blocks(d: Derivation) -> Blocks:
    """The coupled Jacobian (``codegen.derive._coupled_jacobian``'s structure): A and d f_b/dz direct; per j, the z
    columns of the sensitivity rows ``sum_m (d f_z[i, m]/dz_k) S[m, j]`` and their S columns ``f_z[i, k]``."""
    nz, nb, ny, fz = len(d.z), len(d.b), d.n_y, d.f_z_used
    direct = [(i * ny + k, d.A[i, k]) for i in range(nz) for k in range(nz)]
    direct += _constant_derivatives(d, d.f_b_used, d.z, nz, ny)
    products = _derivative_lines(d, fz, d.z, lambda i, k: (nz + i * nb) * ny + k, ny)
    copies = [((nz + i * nb) * ny + nz + k * nb, ny + 1, fz[i, k])
              for i in range(nz) for k in range(nz) if fz[i, k] != 0]
    return _loop_blocks(d, direct, products, copies)


def _rhs_u_blocks(d: Derivation) -> Blocks:
    """``d rhs/du``: B and d f_b/du direct, ``sum_m (d f_z[i, m]/du_w) S[m, j]`` per j."""
    nz, nb, nu = len(d.z), len(d.b), len(d.u)
    direct = [(i * nu + w, d.B[i, w]) for i in range(nz) for w in range(nu)]
    direct += _constant_derivatives(d, d.f_b_used, d.u, nz, nu)
    return _loop_blocks(d, direct, _derivative_lines(d, d.f_z_used, d.u, lambda i, w: (nz + i * nb) * nu + w, nu))


def _out_sens_blocks(d: Derivation, wrt: tuple[sp.Symbol, ...], s_columns: bool) -> Blocks:
    """``d vec(g_z S + g_b)/d wrt`` (n_o, n_b, len(wrt)), wrt the states z (then the S columns: g_z) or inputs."""
    nz, nb, no = len(d.z), len(d.b), len(d.g)
    n_x = d.n_y if s_columns else len(wrt)  # the last axis: y (z then S) or u
    direct = _constant_derivatives(d, d.g_b, wrt, 0, n_x)
    products = _derivative_lines(d, d.g_z, wrt, lambda i, w: i * nb * n_x + w, n_x)
    copies = ([(i * nb * n_x + nz + q * nb, n_x + 1, d.g_z[i, q]) for i in range(no) for q in range(nz)
               if d.g_z[i, q] != 0] if s_columns else [])
    return _loop_blocks(d, direct, products, copies)


@dataclass(frozen=True)
class KernelFunction:
    name: str
    shape: tuple[str, ...]
    reads: str  # "n_y" or "n_z": the part of y the function reads
    doc: str
    exprs: Exprs  # the entries, expanded (what the blocks compute; tests compare the compiled kernel with them)
    linear_only: bool = False  # generated for linear coupled systems only (NULL otherwise)
    blocks: Callable[[Derivation], Blocks] | None = None  # how it is rendered, if not entry by entry
    second_order: bool = False  # holds second derivatives of f or g: not generated for ModelSpec(second_order=False)

    def generated_for(self, d: Derivation) -> bool:
        """Whether the model of ``d`` has this function (NULL in its kernel otherwise)."""
        return (not self.linear_only or d.coupled_linear) and (not self.second_order or d.spec.second_order)

    @property
    def enum(self) -> str:
        return "FWS_FN_" + self.name.upper()

    def rendered(self, d: Derivation) -> Blocks:
        """What the C function computes for ``d``: its blocks, or its nonzero entries as direct outputs."""
        if self.blocks is not None:
            return self.blocks(d)
        return Blocks((), tuple(enumerate(self.exprs(d))), ())

    def size(self, d: Derivation) -> int:
        """The number of entries for derivation ``d``."""
        dims = {"n_y": d.n_y, "n_z": len(d.z), "n_b": len(d.b), "n_u": len(d.u), "n_c": len(d.c), "n_o": len(d.g)}
        return math.prod(dims[s] for s in self.shape)

    def c_size(self) -> str:
        return " * ".join(f"k->{s}" for s in self.shape)

    def as_json(self) -> dict[str, object]:
        return {"name": self.name, "shape": list(self.shape), "reads": self.reads, "doc": self.doc,
                "linear_only": self.linear_only, "second_order": self.second_order}


KERNEL_FUNCTIONS: tuple[KernelFunction, ...] = (
    KernelFunction("rhs", ("n_y",), "n_y", "coupled right-hand side [z'; vec(S')], S = dz/db",
                   lambda d: list(d.coupled), blocks=_rhs_blocks),
    KernelFunction("jac", ("n_y", "n_y"), "n_y", "Jacobian of rhs with respect to y",
                   lambda d: _rowmajor(d.coupled_jac), blocks=_jac_blocks, second_order=True),
    KernelFunction("f", ("n_z",), "n_z", "state right-hand side f(z, b, u; c)", lambda d: list(d.f)),
    KernelFunction("A", ("n_z", "n_z"), "n_z", "system matrix df/dz", lambda d: _rowmajor(d.A)),
    KernelFunction("B", ("n_z", "n_u"), "n_z", "input matrix df/du", lambda d: _rowmajor(d.B)),
    KernelFunction("f_b", ("n_z", "n_b"), "n_z", "parameter derivatives df/db", lambda d: _rowmajor(d.f_b)),
    KernelFunction("f_z_sens", ("n_z", "n_z"), "n_z",
                   "the df/dz of the sensitivity equations S' = f_z S + f_b (A unless the variant replaces it)",
                   lambda d: _rowmajor(d.f_z_used)),
    KernelFunction("f_bz", ("n_b", "n_z", "n_z"), "n_z",
                   "d f_b[:, j]/dz of the sensitivity equations per design variable j (dA/db_j as derived)",
                   lambda d: _f_b_used_by(d, d.z), linear_only=True),
    KernelFunction("f_bu", ("n_b", "n_z", "n_u"), "n_z",
                   "d f_b[:, j]/du of the sensitivity equations per design variable j (dB/db_j as derived)",
                   lambda d: _f_b_used_by(d, d.u), linear_only=True),
    KernelFunction("rhs_u", ("n_y", "n_u"), "n_y",
                   "input matrix d rhs/du of the coupled system (at an equilibrium with its sensitivities: the "
                   "total dB/db of a nonlinear model's linearisation, fwsens.analysis.linear.linearised)",
                   lambda d: _rowmajor(_diff(d).jacobian(d.coupled, d.u)) if d.u else [],
                   blocks=_rhs_u_blocks, second_order=True),
    KernelFunction("out", ("n_o",), "n_z", "the model's outputs g(z, b, u; c) (slip angles, lateral acceleration)",
                   lambda d: list(d.g)),
    KernelFunction("out_z", ("n_o", "n_z"), "n_z", "dg/dz: with S, the outputs' sensitivities g_z S + g_b",
                   lambda d: _rowmajor(d.g_z)),
    KernelFunction("out_b", ("n_o", "n_b"), "n_z", "dg/db, the explicit part of the outputs' sensitivities",
                   lambda d: _rowmajor(d.g_b)),
    KernelFunction("out_u", ("n_o", "n_u"), "n_z", "dg/du, the outputs' direct feed-through of the inputs",
                   lambda d: _rowmajor(_diff(d).jacobian(d.g, d.u)) if d.u and len(d.g) else []),
    KernelFunction("out_sens_y", ("n_o", "n_b", "n_y"), "n_y",
                   "d vec(g_z S + g_b)/dy: the outputs' sensitivities differentiated by the coupled state "
                   "(the FMU's directional derivatives, fwsens.export)",
                   lambda d: _outputs_sens_by(d, d.y),
                   blocks=lambda d: _out_sens_blocks(d, d.z, True),
                   second_order=True),
    KernelFunction("out_sens_u", ("n_o", "n_b", "n_u"), "n_y",
                   "d vec(g_z S + g_b)/du: the outputs' sensitivities differentiated by the inputs",
                   lambda d: _outputs_sens_by(d, d.u),
                   blocks=lambda d: _out_sens_blocks(d, d.u, False),
                   second_order=True),
)
