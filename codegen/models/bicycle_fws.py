"""Linear 2-DOF single-track (bicycle) model of a front-wheel-steering car.

Written from first principles - slip angles, linear tyres, force and moment
balances - and solved for the state derivatives by sympy. The result is the
study's Eq. (3); ``tests/codegen/test_models.py`` checks that.
"""

from __future__ import annotations

import sympy as sp

from codegen.spec import ModelSpec, Quantity

TITLE = "Linear bicycle model, front-wheel steering"


def build() -> ModelSpec:
    m, I, Kf, Kr, lf, lr = sp.symbols("m I K_f K_r l_f l_r", positive=True)
    V = sp.Symbol("V", positive=True)
    beta, r = sp.symbols("beta r", real=True)
    delta_f = sp.Symbol("delta_f", real=True)
    beta_dot, r_dot = sp.symbols("beta_dot r_dot", real=True)

    # Small-angle kinematics: slip angle of each axle (tyre velocity direction minus wheel heading).
    alpha_f = beta + lf * r / V - delta_f
    alpha_r = beta - lr * r / V
    # Linear tyres, two per axle; a positive slip angle gives a negative lateral force.
    F_f = -2 * Kf * alpha_f
    F_r = -2 * Kr * alpha_r
    # Lateral force balance (centripetal acceleration V (beta' + r)) and yaw moment balance.
    balances = [
        sp.Eq(m * V * (beta_dot + r), F_f + F_r),
        sp.Eq(I * r_dot, lf * F_f - lr * F_r),
    ]
    sol = sp.solve(balances, [beta_dot, r_dot], dict=True)[0]

    positive = {"lower": 0.0, "lower_open": True}
    return ModelSpec(
        name="bicycle_fws",
        title=TITLE,
        description=(
            "Linear single-track model: states side-slip angle and yaw rate, input front "
            "wheel steer angle, forward speed fixed per run."
        ),
        states=(
            Quantity(beta, "beta", "rad", "side-slip angle at the centre of gravity", latex=r"\beta"),
            Quantity(r, "r", "rad/s", "yaw rate", latex="r"),
        ),
        design_variables=(
            Quantity(m, "m", "kg", "vehicle mass", 1300.0, **positive),
            Quantity(I, "I", "kg m^2", "yaw moment of inertia", 2100.0, **positive),
            Quantity(Kf, "Kf", "N/rad", "cornering stiffness of one front tyre", 40000.0, **positive),
            Quantity(Kr, "Kr", "N/rad", "cornering stiffness of one rear tyre", 30000.0, **positive),
            Quantity(lf, "lf", "m", "distance from c.g. to front axle", 1.01, **positive),
            Quantity(lr, "lr", "m", "distance from c.g. to rear axle", 1.65, **positive),
        ),
        inputs=(Quantity(delta_f, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(
            Quantity(V, "V", "m/s", "forward speed", 80.0 / 3.6, lower=0.0, upper=150.0),
        ),
        rhs=(sp.simplify(sol[beta_dot]), sp.simplify(sol[r_dot])),
        reference="the study's Eq. (3); nominal values from its Table 1",
    )
