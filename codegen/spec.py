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

    def all_quantities(self) -> tuple[Quantity, ...]:
        return self.states + self.design_variables + self.inputs + self.fixed
