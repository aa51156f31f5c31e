"""Single-track model with Magic Formula tyres, combined slip and wheel rotation.

The single-track drift model of the CommonRoad vehicle models (``vehicle_dynamics_std``: Althoff, Koschi and
Manzinger, "CommonRoad: Vehicle Models", 2020, section 7), written from its equations with the same tyre
formulas (``vehiclemodels.utils.tire_model``: Pacejka's Magic Formula, pure and combined slip, camber 0) and
the parameters of its vehicle 2 (a BMW 320i, ``parameters_vehicle2``):

- speed v, side slip beta at the centre of gravity, yaw rate r, front and rear wheel speeds w_f, w_r; the
  tyres' slip angles from the contact points' velocities, their longitudinal slips s = 1 - R_w w / u_w from the
  wheels' speeds and the contact points' speeds u_w along the wheel;
- axle loads m g l_r / l and m g l_f / l (no longitudinal acceleration input here: CommonRoad's load transfer
  m a h_s / l and its drive and brake torques are zero with a = 0, so the car coasts);
- pure-slip forces F0 = D sin(C atan(B x - E (B x - atan(B x)))) with D = mu F_z and B = K / (C D), K = p_k F_z
  (the load dependence); combined slip by the cosine weighting functions; longitudinal force CommonRoad's way,
  with its vertical shift S_vx inside the sine (as ``formula_longitudinal`` writes it);
- force, moment and wheel balances: m v' = -F_yf sin(delta - beta) + F_yr sin(beta) + F_xr cos(beta) +
  F_xf cos(delta - beta), I_z r' = l_f (F_yf cos(delta) + F_xf sin(delta)) - l_r F_yr,
  m v (beta' + r) = F_yf cos(delta - beta) + F_yr cos(beta) - F_xr sin(beta) + F_xf sin(delta - beta),
  I_w w' = -R_w F_x.

CommonRoad's model blends into a kinematic one below 0.2 m/s (a weight 0.5 (tanh((v - 0.2)/0.05) + 1), exactly 1
in double precision above ~2 m/s), clips wheel speeds at 0 and integrates the steer from a steering rate; this
file is the model above walking pace, with the front wheel angle as its input. The states are deviations from
straight free rolling at the speed V (v = V + dv, w = V / R_w + dw), so the run starts from zero states.
Sixteen design variables: the vehicle's mass, inertias, axle distances and wheel radius, and the Magic Formula's
main coefficients; the other coefficients are CommonRoad's numbers, fixed here (promote any to a Quantity).
"""

from __future__ import annotations

import sympy as sp
from fwsens.codegen.spec import ModelSpec, Output, Quantity

GRAVITY = sp.Rational(981, 100)  # CommonRoad's g [m/s^2], exact
#: Magic Formula coefficients of CommonRoad's vehicle 2 kept fixed (camber 0: the camber terms vanish)
FIXED = {"p_hx1": 0.0012297, "p_vx1": -8.8098e-06, "r_bx2": -13.778, "r_cx1": 1.2568, "r_ex1": 0.65225,
         "r_hx1": 0.0050722, "r_by2": 9.1916, "r_by3": -0.027856, "r_cy1": 1.0719, "r_ey1": -0.27572,
         "r_hy1": 5.7448e-06, "r_vy1": -0.027825, "r_vy4": 12.12, "r_vy5": 1.9, "r_vy6": -10.704}
POSITIVE = {"lower": 0.0}


def magic(B: sp.Expr, C: sp.Expr, E: sp.Expr, x: sp.Expr) -> sp.Expr:
    """C atan(B x - E (B x - atan(B x))): the Magic Formula's argument of sin (pure) and cos (combined)."""
    return C * sp.atan(B * x - E * (B * x - sp.atan(B * x)))


def build(design: tuple[str, ...] | None = None, name: str = "single_track_mf",
          constants: dict[str, float] | None = None) -> ModelSpec:
    """The model; ``design`` keeps only those design variables (the others fixed at their nominal values), and
    ``name`` names it: a model file of your own can be ``from _single_track_mf import build as full`` and
    ``def build(): return full(("m", "p_ky1"), "my_file_name")`` (a copy of this file as a helper beside it);
    ``constants`` replaces some of :data:`FIXED`."""
    unknown_c = sorted(set(constants or ()) - set(FIXED))
    if unknown_c:
        raise ValueError(f"constants: {', '.join(unknown_c)} are not among the fixed coefficients {sorted(FIXED)}")
    m, Iz, lf, lr, Rw, Iw = sp.symbols("m I_z l_f l_r R_w I_w", positive=True)
    p_cx1, p_dx1, p_kx1, p_cy1, p_dy1, r_bx1, r_by1 = sp.symbols(
        "p_cx1 p_dx1 p_kx1 p_cy1 p_dy1 r_bx1 r_by1", positive=True)
    p_ex1, p_ey1, p_ky1 = sp.symbols("p_ex1 p_ey1 p_ky1", real=True)
    V = sp.Symbol("V", positive=True)
    dv, beta, r, dwf, dwr = sp.symbols("dv beta r dw_f dw_r", real=True)
    delta = sp.Symbol("delta_f", real=True)
    c = {k: sp.Float(v) for k, v in {**FIXED, **(constants or {})}.items()}

    v = V + dv
    w_f, w_r = V / Rw + dwf, V / Rw + dwr
    alpha_f = sp.atan((v * sp.sin(beta) + r * lf) / (v * sp.cos(beta))) - delta
    alpha_r = sp.atan((v * sp.sin(beta) - r * lr) / (v * sp.cos(beta)))
    Fz_f, Fz_r = m * GRAVITY * lr / (lf + lr), m * GRAVITY * lf / (lf + lr)
    u_wf = v * sp.cos(beta) * sp.cos(delta) + (v * sp.sin(beta) + lf * r) * sp.sin(delta)
    u_wr = v * sp.cos(beta)
    s_f, s_r = 1 - Rw * w_f / u_wf, 1 - Rw * w_r / u_wr

    def longitudinal(s: sp.Expr, alpha: sp.Expr, Fz: sp.Expr) -> sp.Expr:
        D = p_dx1 * Fz
        B = Fz * p_kx1 / (p_cx1 * D)
        F0 = D * sp.sin(magic(B, p_cx1, p_ex1, -s + c["p_hx1"]) + Fz * c["p_vx1"])
        Ba = r_bx1 * sp.cos(sp.atan(c["r_bx2"] * s))
        Da = F0 / sp.cos(magic(Ba, c["r_cx1"], c["r_ex1"], c["r_hx1"]))
        return Da * sp.cos(magic(Ba, c["r_cx1"], c["r_ex1"], alpha + c["r_hx1"]))

    def lateral(s: sp.Expr, alpha: sp.Expr, Fz: sp.Expr) -> sp.Expr:
        D = p_dy1 * Fz
        B = Fz * p_ky1 / (p_cy1 * D)
        F0 = D * sp.sin(magic(B, p_cy1, p_ey1, alpha))
        Bk = r_by1 * sp.cos(sp.atan(c["r_by2"] * (alpha - c["r_by3"])))
        Dk = F0 / sp.cos(magic(Bk, c["r_cy1"], c["r_ey1"], c["r_hy1"]))
        Svk = (p_dy1 * Fz * c["r_vy1"] * sp.cos(sp.atan(c["r_vy4"] * alpha))
               * sp.sin(c["r_vy5"] * sp.atan(c["r_vy6"] * s)))
        return Dk * sp.cos(magic(Bk, c["r_cy1"], c["r_ey1"], s + c["r_hy1"])) + Svk

    Fx_f, Fx_r = longitudinal(s_f, alpha_f, Fz_f), longitudinal(s_r, alpha_r, Fz_r)
    Fy_f, Fy_r = lateral(s_f, alpha_f, Fz_f), lateral(s_r, alpha_r, Fz_r)
    dv_dt = (-Fy_f * sp.sin(delta - beta) + Fy_r * sp.sin(beta) + Fx_r * sp.cos(beta)
             + Fx_f * sp.cos(delta - beta)) / m
    r_dt = (lf * (Fy_f * sp.cos(delta) + Fx_f * sp.sin(delta)) - lr * Fy_r) / Iz
    beta_dt = -r + (Fy_f * sp.cos(delta - beta) + Fy_r * sp.cos(beta) - Fx_r * sp.sin(beta)
                    + Fx_f * sp.sin(delta - beta)) / (m * v)
    a_y = (Fy_f * sp.cos(delta) + Fx_f * sp.sin(delta) + Fy_r) / m  # along the body's lateral axis
    deg = float(sp.pi / 180)
    every = (
        Quantity(m, "m", "kg", "vehicle mass", 1093.2952334674046, **POSITIVE),
        Quantity(Iz, "I_z", "kg m^2", "yaw moment of inertia", 1791.5995300122856, **POSITIVE),
        Quantity(lf, "lf", "m", "distance from c.g. to front axle", 1.1561957064, **POSITIVE),
        Quantity(lr, "lr", "m", "distance from c.g. to rear axle", 1.4227170936, **POSITIVE),
        Quantity(Rw, "R_w", "m", "effective wheel radius", 0.344, **POSITIVE),
        Quantity(Iw, "I_w", "kg m^2", "wheel spin inertia", 1.7, **POSITIVE),
        Quantity(p_cx1, "p_cx1", "1", "shape factor C of the longitudinal force", 1.6411, **POSITIVE),
        Quantity(p_dx1, "p_dx1", "1", "longitudinal friction coefficient", 1.1739, **POSITIVE),
        Quantity(p_ex1, "p_ex1", "1", "curvature factor E of the longitudinal force", 0.46403, upper=1.0),
        Quantity(p_kx1, "p_kx1", "1", "longitudinal slip stiffness per load", 22.303, **POSITIVE),
        Quantity(p_cy1, "p_cy1", "1", "shape factor C of the lateral force", 1.3507, **POSITIVE),
        Quantity(p_dy1, "p_dy1", "1", "lateral friction coefficient", 1.0489, **POSITIVE),
        Quantity(p_ey1, "p_ey1", "1", "curvature factor E of the lateral force", -0.0074722, upper=1.0),
        Quantity(p_ky1, "p_ky1", "1/rad", "cornering stiffness per load (negative: restoring)", -21.92, upper=0.0),
        Quantity(r_bx1, "r_bx1", "1", "slope of the combined-slip reduction of F_x", 13.276, **POSITIVE),
        Quantity(r_by1, "r_by1", "1", "slope of the combined-slip reduction of F_y", 7.1433, **POSITIVE),
    )
    unknown = sorted(set(design or ()) - {q.name for q in every})
    if unknown:
        raise ValueError(f"design: {', '.join(unknown)} are not design variables of this model")
    kept = tuple(q for q in every if design is None or q.name in design)
    held = {q.symbol: sp.Float(q.nominal) for q in every if q not in kept}  # the others at their nominal values
    rhs = tuple(sp.sympify(e).xreplace(held) for e in (dv_dt, beta_dt, r_dt, -Rw * Fx_f / Iw, -Rw * Fx_r / Iw))
    out = [(alpha_f, "alpha_f", "rad", "front tyre slip angle", r"\alpha_f", ("deg", deg)),
           (alpha_r, "alpha_r", "rad", "rear tyre slip angle", r"\alpha_r", ("deg", deg)),
           (s_f, "s_f", "1", "front tyre longitudinal slip", "s_f", None),
           (s_r, "s_r", "1", "rear tyre longitudinal slip", "s_r", None),
           (a_y, "a_y", "m/s^2", "lateral acceleration along the body's axis", "a_y", None)]

    return ModelSpec(
        name=name,
        title="Single-track model with Magic Formula tyres and wheel rotation",
        description="CommonRoad's single-track drift model above walking pace: combined-slip Magic Formula "
                    "tyres, static axle loads, wheel spin; states are deviations from free rolling at V.",
        states=(
            Quantity(dv, "dv", "m/s", "change of the speed from V", latex=r"\Delta v"),
            Quantity(beta, "beta", "rad", "side-slip angle at the centre of gravity", latex=r"\beta"),
            Quantity(r, "r", "rad/s", "yaw rate"),
            Quantity(dwf, "dw_f", "rad/s", "front wheel speed above free rolling at V", latex=r"\Delta\omega_f"),
            Quantity(dwr, "dw_r", "rad/s", "rear wheel speed above free rolling at V", latex=r"\Delta\omega_r"),
        ),
        design_variables=kept,
        inputs=(Quantity(delta, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(Quantity(V, "V", "m/s", "speed at the start (free rolling)", 80.0 / 3.6, lower=2.0, upper=70.0,
                        lower_open=False),),
        rhs=rhs,
        outputs=tuple(Output(sp.sympify(e).xreplace(held), n, unit, text, tex, display=shown)
                      for e, n, unit, text, tex, shown in out),
        reference="CommonRoad vehicle models 2020a, vehicle_dynamics_std (single-track drift model), vehicle 2",
    )
