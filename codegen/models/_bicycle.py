"""Shared pieces of the single-track (bicycle) models: symbols and Table 1 metadata.

Private (leading underscore): not a model itself. Each model file builds its
own kinematics, tyre law and balances from these symbols.
"""

from __future__ import annotations

import sympy as sp

from ..spec import Output, Quantity

POSITIVE = {"lower": 0.0, "lower_open": True}


def symbols() -> dict[str, sp.Symbol]:
    names = "m I K_f K_r l_f l_r V"
    s = dict(zip(["m", "I", "Kf", "Kr", "lf", "lr", "V"], sp.symbols(names, positive=True)))
    s["beta"], s["r"] = sp.symbols("beta r", real=True)
    s["beta_dot"], s["r_dot"] = sp.symbols("beta_dot r_dot", real=True)
    return s


def states(s: dict[str, sp.Symbol]) -> tuple[Quantity, ...]:
    return (
        Quantity(s["beta"], "beta", "rad", "side-slip angle at the centre of gravity", latex=r"\beta"),
        Quantity(s["r"], "r", "rad/s", "yaw rate", latex="r"),
    )


def table1(s: dict[str, sp.Symbol]) -> tuple[Quantity, ...]:
    """The study's six design variables with Table 1 nominal values."""
    return (
        Quantity(s["m"], "m", "kg", "vehicle mass", 1300.0, **POSITIVE),
        Quantity(s["I"], "I", "kg m^2", "yaw moment of inertia", 2100.0, **POSITIVE),
        Quantity(s["Kf"], "Kf", "N/rad", "cornering stiffness of one front tyre", 40000.0, **POSITIVE),
        Quantity(s["Kr"], "Kr", "N/rad", "cornering stiffness of one rear tyre", 30000.0, **POSITIVE),
        Quantity(s["lf"], "lf", "m", "distance from c.g. to front axle", 1.01, **POSITIVE),
        Quantity(s["lr"], "lr", "m", "distance from c.g. to rear axle", 1.65, **POSITIVE),
    )


def speed(s: dict[str, sp.Symbol]) -> Quantity:
    return Quantity(s["V"], "V", "m/s", "forward speed", 80.0 / 3.6, lower=0.0, upper=150.0)


def linear_balances(s: dict[str, sp.Symbol], alpha_f: sp.Expr, alpha_r: sp.Expr) -> tuple[sp.Expr, sp.Expr]:
    """Linear tyres (two per axle), small-angle force and moment balances, solved for (beta', r')."""
    F_f = -2 * s["Kf"] * alpha_f
    F_r = -2 * s["Kr"] * alpha_r
    balances = [
        sp.Eq(s["m"] * s["V"] * (s["beta_dot"] + s["r"]), F_f + F_r),
        sp.Eq(s["I"] * s["r_dot"], s["lf"] * F_f - s["lr"] * F_r),
    ]
    sol = sp.solve(balances, [s["beta_dot"], s["r_dot"]], dict=True)[0]
    return sp.simplify(sol[s["beta_dot"]]), sp.simplify(sol[s["r_dot"]])


#: Standard gravity [m/s^2]: the unit g of lateral accelerations.
G0 = 9.80665
DEG = sp.pi / 180

#: Where linear tyres and small angles stop describing a car: |slip angle| <= 4 deg, |a_y| <= 0.4 g.
LINEAR_SLIP_LIMIT_DEG = 4.0
LINEAR_AY_LIMIT_G = 0.4


def linear_outputs(s: dict[str, sp.Symbol], alpha_f: sp.Expr, alpha_r: sp.Expr,
                   rhs: tuple[sp.Expr, sp.Expr]) -> tuple[Output, ...]:
    """Slip angles and lateral acceleration ``a_y = V (beta' + r)``, with the linear-tyre range as their limits."""
    note = "linear tyres and small angles"
    deg, g = float(DEG), G0
    return (
        Output(alpha_f, "alpha_f", "rad", "front axle slip angle", r"\alpha_f", LINEAR_SLIP_LIMIT_DEG * deg, note,
               ("deg", deg)),
        Output(alpha_r, "alpha_r", "rad", "rear axle slip angle", r"\alpha_r", LINEAR_SLIP_LIMIT_DEG * deg, note,
               ("deg", deg)),
        Output(sp.simplify(s["V"] * (rhs[0] + s["r"])), "a_y", "m/s^2", "lateral acceleration", "a_y",
               LINEAR_AY_LIMIT_G * g, note, ("g", g)),
    )
