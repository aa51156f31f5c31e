"""What a model file hands to the pipeline: symbols with metadata and the ODE right-hand side.

A model module in :mod:`codegen.models` defines ``build() -> ModelSpec``. Everything
after that (derivation, verification, code generation) is generic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp


@dataclass(frozen=True)
class Quantity:
    """A named symbol of a model.

    ``name`` is the identifier used everywhere outside sympy (arrays, CSV
    columns, config keys); it must be a valid C identifier. ``nominal`` is in
    SI units; ``lower``/``upper`` bound the values the runtime accepts
    (open interval when ``lower_open``).
    """

    symbol: sp.Symbol
    name: str
    unit: str
    description: str
    nominal: float | None = None
    lower: float | None = None
    upper: float | None = None
    lower_open: bool = True
    latex: str | None = None

    def latex_name(self) -> str:
        return self.latex if self.latex is not None else sp.latex(self.symbol)


@dataclass(frozen=True)
class Output:
    """A quantity computed from the states, inputs and parameters, e.g. a slip angle or the lateral acceleration.

    ``expr`` may use the states, design variables, inputs and fixed parameters. The pipeline derives its
    derivatives, so the runtime has the output's sensitivities ``d out/db = d out/dz S + d out/db``.
    ``limit`` (SI, optional) is the model's range of validity for it: ``|out| <= limit``; ``limit_note``
    says why, in a few words (e.g. "linear tyres"), and ``display`` how the limit is shown (unit, factor).
    """

    expr: sp.Expr
    name: str
    unit: str
    description: str
    latex: str | None = None
    limit: float | None = None
    limit_note: str = ""
    display: tuple[str, float] | None = None  # (unit, SI value of one display unit), e.g. ("deg", pi/180)


@dataclass(frozen=True)
class ModelSpec:
    """A model ready for derivation.

    ``rhs[i]`` is ``d states[i] / dt`` as an expression in the states, design
    variables, inputs and fixed parameters.
    """

    name: str
    title: str
    description: str
    states: tuple[Quantity, ...]
    design_variables: tuple[Quantity, ...]
    inputs: tuple[Quantity, ...]
    fixed: tuple[Quantity, ...]
    rhs: tuple[sp.Expr, ...]
    reference: str = ""
    extra: dict[str, str] = field(default_factory=dict)
    outputs: tuple[Output, ...] = ()
    #: generate the kernels of second derivatives too: the coupled Jacobian (cvodes's Newton on the coupled
    #: system, lsoda's stiff steps, linearisations' total dA/db), d rhs/du and the outputs' sensitivities
    #: differentiated (an FMU's directional derivatives). False builds a large model in a fraction of the time
    #: (the Magic Formula's second derivatives are most of its C); what needs them then says so.
    second_order: bool = True

    def __post_init__(self) -> None:
        if len(self.rhs) != len(self.states):
            raise ValueError(
                f"model {self.name}: {len(self.rhs)} right-hand sides for {len(self.states)} states"
            )
        names = [q.name for q in self.all_quantities()]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"model {self.name}: duplicate quantity names {sorted(dup)}")
        allowed = {q.symbol for q in self.all_quantities()}
        for i, e in enumerate(self.rhs):
            stray = e.free_symbols - allowed
            if stray:
                raise ValueError(
                    f"model {self.name}: rhs[{i}] uses undeclared symbols {sorted(map(str, stray))}"
                )
        for o in self.outputs:
            stray = sp.sympify(o.expr).free_symbols - allowed
            if stray:
                raise ValueError(f"model {self.name}: output {o.name} uses undeclared symbols "
                                 f"{sorted(map(str, stray))}")
            if o.name in names or [x.name for x in self.outputs].count(o.name) > 1:
                raise ValueError(f"model {self.name}: output name {o.name!r} is already used")
            if o.limit is not None and not o.limit > 0:
                raise ValueError(f"model {self.name}: output {o.name} limit {o.limit!r}; accepted > 0")

    def all_quantities(self) -> tuple[Quantity, ...]:
        return self.states + self.design_variables + self.inputs + self.fixed


def solve_derivatives(balances: list[sp.Expr] | tuple[sp.Expr, ...], derivatives: list[sp.Symbol] |
                      tuple[sp.Symbol, ...]) -> tuple[sp.Expr, ...]:
    """The balances (expressions equal to zero, e.g. ``m V (beta' + r) - F_f - F_r``) solved for the
    ``derivatives``, in their order: the right-hand side of a :class:`ModelSpec`.

    Balances linear in the derivatives (every mechanical model written from forces and moments) are solved as the
    linear system they are; one that does not determine every derivative (a singular system: a balance missing,
    or two that say the same) raises ValueError naming the derivatives it leaves free. Balances nonlinear in the
    derivatives go to ``sympy.solve``; none or several solutions raise ValueError.

    Examples
    --------
    >>> import sympy as sp
    >>> x_dot, x, k = sp.symbols("x_dot x k")
    >>> solve_derivatives([x_dot + k * x], [x_dot])
    (-k*x,)
    """
    eqs, unknowns = [sp.sympify(b) for b in balances], list(derivatives)
    if len(eqs) != len(unknowns):
        raise ValueError(f"solve_derivatives: {len(eqs)} balance(s) for {len(unknowns)} derivative(s) "
                         f"({', '.join(map(str, unknowns))}); accepted one balance per derivative")
    try:
        M, rhs = sp.linear_eq_to_matrix(eqs, unknowns)
    except sp.solvers.solveset.NonlinearError:
        found = sp.solve(eqs, unknowns, dict=True)
        if len(found) != 1 or set(found[0]) != set(unknowns):
            raise ValueError(f"solve_derivatives: the balances have {len(found)} solution(s) for "
                             f"{', '.join(map(str, unknowns))} (sympy.solve); accepted balances with exactly one"
                             ) from None
        return tuple(found[0][u] for u in unknowns)
    rank = M.rank(simplify=True)
    if rank < len(unknowns):
        free = [str(unknowns[j]) for j in range(len(unknowns))
                if j not in M.rref(simplify=True)[1]]
        raise ValueError(f"solve_derivatives: the balances are singular (rank {rank} of {len(unknowns)}): they do "
                         f"not determine {', '.join(free)}; each derivative needs a balance of its own")
    solution = M.LUsolve(rhs)
    return tuple(sp.cancel(e) for e in solution)
