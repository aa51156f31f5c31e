"""Linear bicycle model with four-wheel steering: rear wheels steered by ``delta_r = k_r delta_f``.

The study's stated future work. ``k_r`` (rear-to-front steer ratio, positive
= in phase) is an extra design variable; with ``k_r = 0`` the model is the
front-wheel-steering one (tests check the runs agree exactly).
"""

from __future__ import annotations

import sympy as sp

from ..spec import ModelSpec, Quantity
from . import _bicycle


def build() -> ModelSpec:
    s = _bicycle.symbols()
    k_r = sp.Symbol("k_r", real=True)
    delta_f = sp.Symbol("delta_f", real=True)
    delta_r = k_r * delta_f
    alpha_f = s["beta"] + s["lf"] * s["r"] / s["V"] - delta_f
    alpha_r = s["beta"] - s["lr"] * s["r"] / s["V"] - delta_r
    rhs = _bicycle.linear_balances(s, alpha_f, alpha_r)
    return ModelSpec(
        name="bicycle_4ws",
        title="Linear bicycle model, four-wheel steering (rear = k_r x front)",
        description="As bicycle_fws, with the rear wheels steered in proportion to the front wheels.",
        states=_bicycle.states(s),
        design_variables=_bicycle.table1(s) + (
            Quantity(k_r, "k_r", "-", "rear-to-front steer ratio (positive: in phase)", 0.1,
                     lower=-1.0, upper=1.0, lower_open=False),
        ),
        inputs=(Quantity(delta_f, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(_bicycle.speed(s),),
        rhs=rhs,
        outputs=_bicycle.linear_outputs(s, alpha_f, alpha_r, rhs),
        reference="the study's model (Eq. 3) with rear steer, its future work",
    )
