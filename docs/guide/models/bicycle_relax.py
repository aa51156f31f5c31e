"""Linear bicycle model with tyre relaxation: axle forces lag the slip angles.

A tyre builds up its lateral force over a rolling distance, its relaxation
length sigma, so at speed V each axle force follows its steady-state value
with the time constant sigma / V (two tyres per axle):

    (sigma / V) F' + F = -2 K alpha

The states are the side slip, the yaw rate and the two axle forces; the force
and moment balances are the study's. As sigma -> 0 this is the study's Eq. (3).
"""

from __future__ import annotations

import sympy as sp
from fwsens.codegen.spec import ModelSpec, Output, Quantity, solve_derivatives

POSITIVE = {"lower": 0.0}  # open lower bound 0: every value must be > 0
DEG = sp.pi / 180  # exact: a float here (0.0174...) would print as a decimal in the model's LaTeX
G0 = 9.80665  # standard gravity [m/s^2]: the unit g of the lateral acceleration's display only


def build() -> ModelSpec:
    m, I, Kf, Kr, lf, lr = sp.symbols("m I K_f K_r l_f l_r", positive=True)
    sf, sr, V = sp.symbols("sigma_f sigma_r V", positive=True)
    beta, r, Ff, Fr = sp.symbols("beta r F_f F_r", real=True)
    delta_f, beta_dot, r_dot = sp.symbols("delta_f beta_dot r_dot", real=True)

    # small-angle slip angles of the front and rear axle
    alpha_f = beta + lf * r / V - delta_f
    alpha_r = beta - lr * r / V
    # force and moment balances (each = 0), solved for the state derivatives; balances that do not determine
    # them (a singular system) are refused with a line naming what they leave free
    beta_d, r_d = solve_derivatives([m * V * (beta_dot + r) - Ff - Fr,
                                     I * r_dot - lf * Ff + lr * Fr], [beta_dot, r_dot])
    # first-order lag of each axle force towards its linear-tyre value
    Ff_dot = V / sf * (-2 * Kf * alpha_f - Ff)
    Fr_dot = V / sr * (-2 * Kr * alpha_r - Fr)

    return ModelSpec(
        name="bicycle_relax",
        title="Linear bicycle model with tyre relaxation lengths",
        description="The study's model with lagged lateral axle forces.",
        states=(
            Quantity(beta, "beta", "rad", "side-slip angle at the c.g.",
                     latex=r"\beta"),
            Quantity(r, "r", "rad/s", "yaw rate"),
            Quantity(Ff, "Ff", "N", "lateral force of the front axle",
                     latex="F_f"),
            Quantity(Fr, "Fr", "N", "lateral force of the rear axle",
                     latex="F_r"),
        ),
        design_variables=(
            Quantity(m, "m", "kg", "vehicle mass", 1300.0, **POSITIVE),
            Quantity(I, "I", "kg m^2", "yaw moment of inertia", 2100.0,
                     **POSITIVE),
            Quantity(Kf, "Kf", "N/rad", "cornering stiffness, one front tyre",
                     40000.0, **POSITIVE),
            Quantity(Kr, "Kr", "N/rad", "cornering stiffness, one rear tyre",
                     30000.0, **POSITIVE),
            Quantity(lf, "lf", "m", "distance from c.g. to front axle", 1.01,
                     **POSITIVE),
            Quantity(lr, "lr", "m", "distance from c.g. to rear axle", 1.65,
                     **POSITIVE),
            Quantity(sf, "sigma_f", "m", "relaxation length, front tyres",
                     0.5, **POSITIVE, latex=r"\sigma_f"),
            Quantity(sr, "sigma_r", "m", "relaxation length, rear tyres",
                     0.5, **POSITIVE, latex=r"\sigma_r"),
        ),
        inputs=(
            Quantity(delta_f, "delta_f", "rad", "front wheel steer angle",
                     latex=r"\delta_f"),
        ),
        fixed=(
            Quantity(V, "V", "m/s", "forward speed", 80.0 / 3.6, lower=0.0,
                     upper=150.0),
        ),
        rhs=(beta_d, r_d, Ff_dot, Fr_dot),
        # outputs: computed from the states with their sensitivities (outputs.csv, accelerometer data, FMVSS 126);
        # a limit is the model's range of validity (fwsens run and fit warn beyond it)
        outputs=(
            Output(alpha_f, "alpha_f", "rad", "front axle slip angle", r"\alpha_f",
                   limit=float(4 * DEG), limit_note="linear tyres", display=("deg", float(DEG))),
            Output(alpha_r, "alpha_r", "rad", "rear axle slip angle", r"\alpha_r",
                   limit=float(4 * DEG), limit_note="linear tyres", display=("deg", float(DEG))),
            Output(V * (beta_d + r), "a_y", "m/s^2", "lateral acceleration", "a_y",
                   limit=0.4 * G0, limit_note="linear tyres", display=("g", G0)),
        ),
        reference="the study's Eq. (3) with first-order tyre force lag",
    )
