"""Four-wheel steering with a speed-dependent ratio ``k_r(V) = k_r0 + k_r1 V``.

Counter-phase rear steer at low speed (agility), in phase at high speed
(stability), as production 4WS systems do; both coefficients are design variables.
"""

from __future__ import annotations

import sympy as sp

from ..spec import ModelSpec, Quantity
from . import _bicycle


def build() -> ModelSpec:
    s = _bicycle.symbols()
    k0, k1 = sp.symbols("k_r0 k_r1", real=True)
    delta_f = sp.Symbol("delta_f", real=True)
    delta_r = (k0 + k1 * s["V"]) * delta_f
    alpha_f = s["beta"] + s["lf"] * s["r"] / s["V"] - delta_f
    alpha_r = s["beta"] - s["lr"] * s["r"] / s["V"] - delta_r
    rhs = _bicycle.linear_balances(s, alpha_f, alpha_r)
    return ModelSpec(
        name="bicycle_4ws_speed",
        title="Linear bicycle model, four-wheel steering with k_r = k_r0 + k_r1 V",
        description="As bicycle_4ws, with a rear-to-front steer ratio linear in the speed.",
        states=_bicycle.states(s),
        design_variables=_bicycle.table1(s) + (
            Quantity(k0, "k_r0", "-", "rear-to-front steer ratio at standstill", -0.2,
                     lower=-1.0, upper=1.0, lower_open=False),
            Quantity(k1, "k_r1", "s/m", "increase of the steer ratio with speed", 0.01,
                     lower=-0.1, upper=0.1, lower_open=False),
        ),
        inputs=(Quantity(delta_f, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(_bicycle.speed(s),),
        rhs=rhs,
        outputs=_bicycle.linear_outputs(s, alpha_f, alpha_r, rhs),
        reference="the study's model (Eq. 3) with speed-dependent rear steer",
    )
