"""Linear yaw-roll bicycle model: the study's car with a sprung mass that rolls.

The sprung mass m_s rolls by phi about a roll axis that lies h below its centre of
gravity, against a roll stiffness K_phi and a roll damping C_phi (both axles
together). Its lateral acceleration V (beta' + r) - h phi'' loads the roll axis,
and gravity acting on the displaced centre of gravity adds m_s g h phi. Small
angles, linear tyres, no roll steer (two tyres per axle, as in the study):

    m V (beta' + r) - m_s h p'             = F_f + F_r
    I_z r'                                 = l_f F_f - l_r F_r
    I_x p' - m_s h V (beta' + r)           = (m_s g h - K_phi) phi - C_phi p
    phi'                                   = p

with F_f = -2 K_f alpha_f and F_r = -2 K_r alpha_r. I_x is the sprung mass's roll
inertia about the roll axis. As h -> 0 the roll decouples and beta, r follow the
study's Eq. (3).
"""

from __future__ import annotations

import sympy as sp
from fwsens.codegen.spec import ModelSpec, Output, Quantity, solve_derivatives

POSITIVE = {"lower": 0.0}  # open lower bound 0: every value must be > 0
DEG = sp.pi / 180  # exact: a float here would print as a decimal in the model's LaTeX
GRAVITY = sp.Rational(981, 100)  # gravity [m/s^2], exact for the same reason (9.81 would print as 9.81000000000000)
G0 = 9.80665  # the unit g of the lateral acceleration's display (a number, not an expression)


def build() -> ModelSpec:
    m, ms, Iz, Ix, Kf, Kr, lf, lr = sp.symbols("m m_s I_z I_x K_f K_r l_f l_r", positive=True)
    h, Kphi, Cphi, V = sp.symbols("h K_phi C_phi V", positive=True)
    beta, r, phi, p = sp.symbols("beta r phi p", real=True)
    delta_f = sp.Symbol("delta_f", real=True)
    beta_dot, r_dot, p_dot = sp.symbols("beta_dot r_dot p_dot", real=True)

    alpha_f = beta + lf * r / V - delta_f  # small-angle slip angles of the axles
    alpha_r = beta - lr * r / V
    Ff, Fr = -2 * Kf * alpha_f, -2 * Kr * alpha_r
    a_y = V * (beta_dot + r)  # lateral acceleration of the vehicle's c.g. path
    # force and moment balances (each = 0), linear in the derivatives: solved as a linear system
    beta_d, r_d, p_d = solve_derivatives([
        m * a_y - ms * h * p_dot - Ff - Fr,
        Iz * r_dot - lf * Ff + lr * Fr,
        Ix * p_dot - ms * h * a_y - (ms * GRAVITY * h - Kphi) * phi + Cphi * p,
    ], [beta_dot, r_dot, p_dot])

    return ModelSpec(
        name="yaw_roll",
        title="Linear yaw-roll bicycle model",
        description="The study's car with a rolling sprung mass (roll stiffness and damping).",
        states=(
            Quantity(beta, "beta", "rad", "side-slip angle at the c.g.", latex=r"\beta"),
            Quantity(r, "r", "rad/s", "yaw rate"),
            Quantity(phi, "phi", "rad", "roll angle of the sprung mass", latex=r"\phi"),
            Quantity(p, "p", "rad/s", "roll rate"),
        ),
        design_variables=(
            Quantity(m, "m", "kg", "vehicle mass", 1300.0, **POSITIVE),
            Quantity(ms, "m_s", "kg", "sprung mass", 1150.0, **POSITIVE, latex="m_s"),
            Quantity(Iz, "Iz", "kg m^2", "yaw moment of inertia", 2100.0, **POSITIVE, latex="I_z"),
            Quantity(Ix, "Ix", "kg m^2", "roll inertia of the sprung mass about the roll axis", 500.0,
                     **POSITIVE, latex="I_x"),
            Quantity(Kf, "Kf", "N/rad", "cornering stiffness, one front tyre", 40000.0, **POSITIVE),
            Quantity(Kr, "Kr", "N/rad", "cornering stiffness, one rear tyre", 30000.0, **POSITIVE),
            Quantity(lf, "lf", "m", "distance from c.g. to front axle", 1.01, **POSITIVE),
            Quantity(lr, "lr", "m", "distance from c.g. to rear axle", 1.65, **POSITIVE),
            Quantity(h, "h", "m", "height of the sprung c.g. above the roll axis", 0.5, **POSITIVE),
            Quantity(Kphi, "K_phi", "N m/rad", "roll stiffness, both axles", 60000.0, **POSITIVE,
                     latex=r"K_\phi"),
            Quantity(Cphi, "C_phi", "N m s/rad", "roll damping, both axles", 4000.0, **POSITIVE,
                     latex=r"C_\phi"),
        ),
        inputs=(Quantity(delta_f, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(Quantity(V, "V", "m/s", "forward speed", 80.0 / 3.6, lower=0.0, upper=150.0),),
        rhs=(beta_d, r_d, p, p_d),
        outputs=(
            Output(alpha_f, "alpha_f", "rad", "front axle slip angle", r"\alpha_f",
                   limit=float(4 * DEG), limit_note="linear tyres", display=("deg", float(DEG))),
            Output(alpha_r, "alpha_r", "rad", "rear axle slip angle", r"\alpha_r",
                   limit=float(4 * DEG), limit_note="linear tyres", display=("deg", float(DEG))),
            Output(V * (beta_d + r), "a_y", "m/s^2", "lateral acceleration", "a_y",
                   limit=0.4 * G0, limit_note="linear tyres", display=("g", G0)),
            Output(phi, "roll", "rad", "roll angle", r"\phi", limit=float(6 * DEG),
                   limit_note="small roll angles", display=("deg", float(DEG))),
        ),
        reference="the study's Eq. (3) with a rolling sprung mass",
    )
