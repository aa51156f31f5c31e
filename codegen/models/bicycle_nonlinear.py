"""Single-track model with saturating tyres and exact slip-angle kinematics.

Tyres: a simplified magic formula per axle (two tyres each),
``F = -2 D sin(C atan(B a - E (B a - atan(B a))))`` with peak force
``D = mu Fz`` from the static axle load and ``B = K / (C D)``, so ``K`` stays
the cornering stiffness of one tyre and the small-slip limit is the linear
model. Kinematics without the small-angle simplification: lateral velocity
``v = V tan(beta)`` at constant forward speed ``V``, slip angles
``atan((v + l_f r)/V) - delta_f`` and ``atan((v - l_r r)/V)``, front force
rotated by the steer angle. Nonlinear: only the integrating backends apply.
"""

from __future__ import annotations

import sympy as sp

from ..spec import ModelSpec, Output, Quantity
from . import _bicycle

G = sp.Rational(981, 100)  # gravity [m/s^2]


def magic_formula(alpha: sp.Expr, K: sp.Expr, D: sp.Expr, C: sp.Expr, E: sp.Expr) -> sp.Expr:
    """Lateral force of one tyre; slope at zero slip is -K."""
    B = K / (C * D)
    x = B * alpha
    return -D * sp.sin(C * sp.atan(x - E * (x - sp.atan(x))))


#: Beyond this side slip the car is spinning: a single-track model at constant forward speed says little there.
SIDESLIP_LIMIT_DEG = 45.0


def build() -> ModelSpec:
    deg = float(_bicycle.DEG)
    s = _bicycle.symbols()
    mu_f, mu_r, C_f, C_r = sp.symbols("mu_f mu_r C_f C_r", positive=True)
    E_f, E_r = sp.symbols("E_f E_r", real=True)
    delta_f = sp.Symbol("delta_f", real=True)
    m, I, V, lf, lr, beta, r = (s[k] for k in ("m", "I", "V", "lf", "lr", "beta", "r"))
    L = lf + lr
    Fz_f, Fz_r = m * G * lr / (2 * L), m * G * lf / (2 * L)  # static load of one tyre
    alpha_f = sp.atan(sp.tan(beta) + lf * r / V) - delta_f
    alpha_r = sp.atan(sp.tan(beta) - lr * r / V)
    F_f = 2 * magic_formula(alpha_f, s["Kf"], mu_f * Fz_f, C_f, E_f)
    F_r = 2 * magic_formula(alpha_r, s["Kr"], mu_r * Fz_r, C_r, E_r)
    # m (v' + V r) = F_f cos(delta_f) + F_r with v = V tan(beta): v' = V beta' / cos^2(beta)
    beta_dot = sp.cos(beta) ** 2 * ((F_f * sp.cos(delta_f) + F_r) / (m * V) - r)
    r_dot = (lf * F_f * sp.cos(delta_f) - lr * F_r) / I
    shape = {"lower": 1.0, "upper": 2.0, "lower_open": True}
    return ModelSpec(
        name="bicycle_nonlinear",
        title="Nonlinear bicycle model, magic-formula tyres, exact slip kinematics",
        description="Saturating tyres (simplified magic formula per axle) and no small-angle kinematics.",
        states=_bicycle.states(s),
        design_variables=_bicycle.table1(s) + (
            Quantity(mu_f, "mu_f", "-", "front tyre friction coefficient (peak force / load)", 0.9,
                     **_bicycle.POSITIVE, latex=r"\mu_f"),
            Quantity(mu_r, "mu_r", "-", "rear tyre friction coefficient", 0.9, **_bicycle.POSITIVE,
                     latex=r"\mu_r"),
            Quantity(C_f, "C_f", "-", "front magic-formula shape factor", 1.3, **shape),
            Quantity(C_r, "C_r", "-", "rear magic-formula shape factor", 1.3, **shape),
            Quantity(E_f, "E_f", "-", "front magic-formula curvature factor", -0.5, lower=-10.0, upper=1.0,
                     lower_open=False),
            Quantity(E_r, "E_r", "-", "rear magic-formula curvature factor", -0.5, lower=-10.0, upper=1.0,
                     lower_open=False),
        ),
        inputs=(Quantity(delta_f, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(_bicycle.speed(s),),
        rhs=(beta_dot, r_dot),
        outputs=(
            Output(alpha_f, "alpha_f", "rad", "front axle slip angle", r"\alpha_f", display=("deg", deg)),
            Output(alpha_r, "alpha_r", "rad", "rear axle slip angle", r"\alpha_r", display=("deg", deg)),
            Output((F_f * sp.cos(delta_f) + F_r) / m, "a_y", "m/s^2", "lateral acceleration (F_f cos delta_f + F_r)/m",
                   "a_y", display=("g", _bicycle.G0)),
            # tan(beta) in the kinematics is singular at 90 deg, and the forward speed is held constant
            Output(beta, "sideslip", "rad", "side-slip angle at the centre of gravity", r"\beta",
                   SIDESLIP_LIMIT_DEG * deg, "constant forward speed, tan(beta) kinematics", ("deg", deg)),
        ),
        reference="magic formula: H. B. Pacejka, Tire and Vehicle Dynamics (simplified, no offsets)",
    )
