"""The reference study's equations exactly as printed, and their comparison with the derivation.

The transcriptions below follow ``shared/study.md`` character for character
(misprints included). ``compare`` checks them entry by entry against
:func:`codegen.derive.derive`; the derivation is taken as right, so every
difference is an erratum of the study. ``variants`` builds the "as printed"
replays: one override set per printed equation.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .derive import Derivation
from .spec import ModelSpec

MODEL = "bicycle_fws"

# Eq. (3): the state equations. Rows are beta', r'.
EQ3 = (
    "-2*(K_f+K_r)/(m*V)*beta - (1 + 2*(l_f*K_f - l_r*K_r)/(m*V**2))*r + 2*K_f/(m*V)*delta_f",
    "-2*(l_f*K_f - l_r*K_r)/I*beta - 2*(l_f**2*K_f + l_r**2*K_r)/(I*V)*r + 2*l_f*K_f/I*delta_f",
)

# Eq. (8): the system matrix A = df/dz, row-major.
EQ8 = (
    ("-2*(K_f+K_r)/(m*V)", "-(1 + 2/(m*V**2)*(l_f*K_f - l_r*K_r))"),
    ("-2*(l_f*K_f - l_r*K_r)/I", "2/(I*V)*(l_f**2*K_f + l_r**2*K_r)"),
)

# Appendix A.1-A.6: columns f_b_j = df/db_j; rows are beta', r'.
APPENDIX = {
    "A.1": (  # m
        "2*(K_f+K_r)/(m**2*V)*beta + 2/(m**2*V**2)*(l_f*K_f - l_r*K_r)*r - 2*K_f/(m**2*V)*delta_f",
        "0",
    ),
    "A.2": (  # I
        "0",
        "2*(l_f*K_f - l_r*K_r)/I**2*beta + 2/(I**2*V)*(l_f**2*K_f + l_r**2*K_r)*r"
        " - 2*l_f*K_f/I**2*delta_f",
    ),
    "A.3": (  # K_f
        "-2/(m*V)*beta - 2*l_f/(m*V**2)*r + 2/(m*V)*delta_f",
        "-2*l_f/I*beta - 2*l_f**2/(I*V)*r + 2*l_f/I*delta_f",
    ),
    "A.4": (  # K_r
        "-2/(m*V)*beta + 2*l_r/(m*V**2)*r",
        "2*l_r/I*beta - 2*l_r**2/(I*V)*r",
    ),
    "A.5": (  # l_f
        "-2*K_f/(m*V**2)*r",
        "-2*K_f/I*beta - 2*l_f*K_f/(I*V)*r + 2*K_f/I*delta_f",
    ),
    "A.6": (  # l_r
        "2*K_r/(m*V**2)*r",
        "2*K_r/I*beta - 4*l_r*K_r/(I*V)*r",
    ),
}

#: Every printed equation that can be replayed, in the study's order.
EQUATION_IDS = ("8",) + tuple(APPENDIX)


@dataclass(frozen=True)
class Entry:
    """One entry of a printed equation next to its derived counterpart."""

    equation: str
    row: int
    col: int | None
    printed: sp.Expr
    derived: sp.Expr
    difference: sp.Expr  # printed - derived, simplified

    @property
    def ok(self) -> bool:
        return self.difference == 0

    def as_dict(self) -> dict[str, object]:
        # printed and derived both expanded into a sum of terms, so that they read side by side; the
        # difference factored (it is short)
        printed, derived = sp.expand(self.printed), sp.expand(self.derived)
        return {
            "equation": self.equation,
            "row": self.row,
            "col": self.col,
            "printed": sp.sstr(printed),
            "derived": sp.sstr(derived),
            "difference": sp.sstr(self.difference),
            "printed_latex": sp.latex(printed),
            "derived_latex": sp.latex(derived),
            "difference_latex": sp.latex(self.difference),
        }


def _namespace(spec: ModelSpec) -> dict[str, sp.Symbol]:
    return {str(q.symbol): q.symbol for q in spec.all_quantities()}


def parse(text: str, spec: ModelSpec) -> sp.Expr:
    """Parse a transcription with the model's own symbols (so assumptions match)."""
    ns = _namespace(spec)
    expr = sp.sympify(text, locals=ns)
    stray = expr.free_symbols - set(ns.values())
    if stray:
        raise ValueError(f"transcription uses unknown symbols {sorted(map(str, stray))}: {text}")
    return expr


def printed_A(spec: ModelSpec) -> sp.Matrix:
    return sp.Matrix([[parse(e, spec) for e in row] for row in EQ8])


def printed_f_b_column(spec: ModelSpec, equation: str) -> sp.Matrix:
    return sp.Matrix([parse(e, spec) for e in APPENDIX[equation]])


def _entry(equation: str, row: int, col: int | None, printed: sp.Expr, derived: sp.Expr) -> Entry:
    diff = sp.simplify(sp.expand(printed - derived))
    return Entry(equation, row, col, printed, sp.simplify(derived), sp.factor(diff))


def compare(d: Derivation) -> list[Entry]:
    """Every printed entry against the derivation, in the study's order."""
    spec = d.spec
    entries = [_entry("3", i + 1, None, parse(e, spec), d.f[i]) for i, e in enumerate(EQ3)]
    PA = printed_A(spec)
    entries += [
        _entry("8", i + 1, j + 1, PA[i, j], d.A[i, j])
        for i in range(PA.rows)
        for j in range(PA.cols)
    ]
    for j, eq in enumerate(APPENDIX):
        col = printed_f_b_column(spec, eq)
        entries += [_entry(eq, i + 1, None, col[i], d.f_b[i, j]) for i in range(col.rows)]
    return entries


def errata(d: Derivation) -> list[Entry]:
    """Only the entries where the printed form differs from the derivation."""
    return [e for e in compare(d) if not e.ok]


def variant_overrides(spec: ModelSpec, equation: str, f_b: sp.Matrix) -> dict[str, sp.Matrix]:
    """Overrides that replay the study with printed equation ``equation`` substituted.

    ``"8"`` replaces ``f_z`` in the sensitivity equations by the printed A;
    ``"A.j"`` replaces column j of ``f_b``. The state equations (Eq. 3, printed
    correctly) are never touched.
    """
    if equation == "8":
        return {"f_z": printed_A(spec)}
    if equation in APPENDIX:
        j = list(APPENDIX).index(equation)
        fb = sp.Matrix(f_b)
        fb[:, j] = printed_f_b_column(spec, equation)
        return {"f_b": fb}
    raise ValueError(f"equation {equation!r}: accepted {', '.join(EQUATION_IDS)}")


def printed_equation_latex(spec: ModelSpec, equation: str) -> str:
    """LaTeX of printed equation ``equation`` as a whole (the matrix or column a replay substitutes)."""
    if equation == "8":
        return r"A_\text{printed} = " + sp.latex(printed_A(spec), mat_delim="[")
    j = list(APPENDIX).index(equation)
    b = spec.design_variables[j]
    return (r"\left.\frac{\partial f}{\partial " + b.latex_name() + r"}\right|_\text{printed} = "
            + sp.latex(printed_f_b_column(spec, equation), mat_delim="["))


def sideslip_zero_speed(d: Derivation) -> dict[str, str] | None:
    """The speed at which the steady side slip changes sign, in closed form (None if sympy finds none).

    The steady state per unit steer is ``z_ss = -A^{-1} B``; the speed is the positive root of the
    numerator of its side-slip entry.
    """
    spec = d.spec
    V = next(q.symbol for q in spec.fixed if q.name == "V")
    beta = -(d.A.inv() * d.B)[0, 0]
    num = sp.numer(sp.together(sp.simplify(beta)))
    roots = [r for r in sp.solve(num, V) if r.is_positive is not False and not r.is_zero]
    positive = [r for r in roots if r.is_positive]
    if len(positive) != 1:
        return None
    square = sp.factor(sp.simplify(positive[0] ** 2))  # one root sign: sympy splits sqrt of positive products
    return {"expr": f"sqrt({sp.sstr(square)})", "latex": r"\sqrt{" + sp.latex(square) + "}"}


def variant_name(equation: str) -> str:
    """C-safe label of the replay of ``equation`` (``"A.5"`` -> ``"printed_A5"``)."""
    return "printed_" + equation.replace(".", "")
