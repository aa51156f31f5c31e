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
class KernelFunction:
    name: str
    shape: tuple[str, ...]
    reads: str  # "n_y" or "n_z": the part of y the function reads
    doc: str
    exprs: Exprs
    linear_only: bool = False  # generated for linear coupled systems only (NULL otherwise)

    @property
    def enum(self) -> str:
        return "FWS_FN_" + self.name.upper()

    def c_size(self) -> str:
        return " * ".join(f"k->{s}" for s in self.shape)

    def as_json(self) -> dict[str, object]:
        return {"name": self.name, "shape": list(self.shape), "reads": self.reads, "doc": self.doc,
                "linear_only": self.linear_only}


KERNEL_FUNCTIONS: tuple[KernelFunction, ...] = (
    KernelFunction("rhs", ("n_y",), "n_y", "coupled right-hand side [z'; vec(S')], S = dz/db",
                   lambda d: list(d.coupled)),
    KernelFunction("jac", ("n_y", "n_y"), "n_y", "Jacobian of rhs with respect to y",
                   lambda d: _rowmajor(d.coupled_jac)),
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
                   lambda d: _rowmajor(_diff(d).jacobian(d.coupled, d.u)) if d.u else []),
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
                   lambda d: _outputs_sens_by(d, d.y)),
    KernelFunction("out_sens_u", ("n_o", "n_b", "n_u"), "n_y",
                   "d vec(g_z S + g_b)/du: the outputs' sensitivities differentiated by the inputs",
                   lambda d: _outputs_sens_by(d, d.u)),
)
