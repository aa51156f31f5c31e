"""Linear 2-DOF single-track (bicycle) model of a front-wheel-steering car.

Written from first principles - slip angles here, linear tyres and the force
and moment balances in :func:`codegen.models._bicycle.linear_balances` - and
solved for the state derivatives by sympy. The result is the study's Eq. (3);
``tests/codegen/test_models.py`` checks that.
"""

from __future__ import annotations

import sympy as sp

from ..spec import ModelSpec, Quantity
from . import _bicycle

TITLE = "Linear bicycle model, front-wheel steering"


def build() -> ModelSpec:
    s = _bicycle.symbols()
    delta_f = sp.Symbol("delta_f", real=True)
    # Small-angle kinematics: slip angle of each axle (tyre velocity direction minus wheel heading).
    alpha_f = s["beta"] + s["lf"] * s["r"] / s["V"] - delta_f
    alpha_r = s["beta"] - s["lr"] * s["r"] / s["V"]
    rhs = _bicycle.linear_balances(s, alpha_f, alpha_r)
    return ModelSpec(
        name="bicycle_fws",
        title=TITLE,
        description=(
            "Linear single-track model: states side-slip angle and yaw rate, input front "
            "wheel steer angle, forward speed fixed per run."
        ),
        states=_bicycle.states(s),
        design_variables=_bicycle.table1(s),
        inputs=(Quantity(delta_f, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(_bicycle.speed(s),),
        rhs=rhs,
        outputs=_bicycle.linear_outputs(s, alpha_f, alpha_r, rhs),
        reference="the study's Eq. (3); nominal values from its Table 1",
    )
