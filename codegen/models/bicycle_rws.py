"""Linear bicycle model steered by the rear wheels only (input ``delta_r``)."""

from __future__ import annotations

import sympy as sp

from ..spec import ModelSpec, Quantity
from . import _bicycle


def build() -> ModelSpec:
    s = _bicycle.symbols()
    delta_r = sp.Symbol("delta_r", real=True)
    alpha_f = s["beta"] + s["lf"] * s["r"] / s["V"]
    alpha_r = s["beta"] - s["lr"] * s["r"] / s["V"] - delta_r
    rhs = _bicycle.linear_balances(s, alpha_f, alpha_r)
    return ModelSpec(
        name="bicycle_rws",
        title="Linear bicycle model, rear-wheel steering",
        description="As bicycle_fws, with the rear wheels steered instead of the front wheels.",
        states=_bicycle.states(s),
        design_variables=_bicycle.table1(s),
        inputs=(Quantity(delta_r, "delta_r", "rad", "rear wheel steer angle", latex=r"\delta_r"),),
        fixed=(_bicycle.speed(s),),
        rhs=rhs,
        outputs=_bicycle.linear_outputs(s, alpha_f, alpha_r, rhs),
        reference="the study's model (Eq. 3) with rear instead of front steer",
    )
