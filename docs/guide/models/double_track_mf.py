"""Double-track (four-wheel) model with roll, pitch, load transfer, Magic Formula tyres and wheel rotation.

The single-track drift model's tyres (docs/guide/models/single_track_mf.py: CommonRoad's ``vehicle_dynamics_std``,
Pacejka's Magic Formula with combined slip, camber 0) at each of four wheels, on a body that rolls and pitches on
its suspension, with CommonRoad's vehicle 2 (a BMW 320i, ``parameters_vehicle2``) for every number it has:

- states: the speed v = V + dv, the side slip beta and the yaw rate r at the centre of gravity, the roll angle phi
  (positive: the body leans to the right, as in a left turn) and its rate, the pitch angle theta (positive: nose
  down) and its rate, and the four wheel speeds w_i = V / R_w + dw_i (fl, fr, rl, rr);
- wheels at (l_f, +-T_f/2) and (-l_r, +-T_r/2) (x forward, y to the left), the front ones steered by delta; a
  wheel's contact point moves at (v cos beta - r y_i, v sin beta + r x_i); its slip angle is
  atan(v_y,i / v_x,i) - delta_i and its longitudinal slip s_i = 1 - R_w w_i / u_i, u_i the contact point's speed
  along the wheel (the single-track model's definitions at each wheel);
- wheel loads: the static m g l_r / (2 l) (front) and m g l_f / (2 l) (rear), then what the suspension's springs and
  dampers (K_sf, K_sdf at each front wheel, K_sr, K_sdr at each rear one) pass on when the body rolls and pitches:
  per side of an axle (K_s T phi + K_sd T phi') / 2 (the roll moment K_s T^2 / 2 phi of its two springs over the
  track T), per axle (K_theta theta + D_theta theta') / l to the front and as much from the rear
  (K_theta = 2 (K_sf l_f^2 + K_sr l_r^2), D_theta likewise): lateral and longitudinal load transfer through the
  suspension, which roll and pitch make dynamic (no algebraic loop between the loads and the accelerations);
  the roll centres at the ground (CommonRoad's vehicle 2: h_raf = h_rar = 0), so no geometric transfer;
- tyres as the single-track model's, at each wheel with its own load, the front and rear tyres with their own
  coefficients, and the friction's load dependence of MF 5.2: mu = p_d1 + p_d2 dF_z, dF_z = (F_z - F_z0) / F_z0
  (p_dx2 = p_dy2 = 0 in CommonRoad's tyre, so 0 here: design variables whose sensitivities say what a load-
  dependent friction would change);
- balances in the body frame: m v' = F_X cos beta + F_Y sin beta, m v (beta' + r) = -F_X sin beta + F_Y cos beta,
  I_z r' = sum (x_i F_Y,i - y_i F_X,i); the sprung body's roll and pitch about axes at the ground:
  I_x phi'' = m h a_y cos phi + m g h sin phi - (K_phi,f + K_phi,r) phi - (D_phi,f + D_phi,r) phi',
  I_y theta'' = -m h a_x cos theta + m g h sin theta - K_theta theta - D_theta theta', with the accelerations
  a_x = F_X / m, a_y = F_Y / m of the tyres' forces; each wheel I_w w_i' = -R_w F_x,i.

With h = 0 and T_f = T_r = 0 the body neither rolls nor pitches (phi, theta stay 0 from rest), both wheels of an
axle carry half its load at the same slip, and with half the single-track model's wheel inertia per wheel (and
its p_vx1 = 0, the one term of CommonRoad's tyre that is not proportional to the load) this is the single-track
model: tests/model/test_double_track_model.py compares the two, and this file's equations with a right-hand side
written apart from it in plain numpy. Forty-three design variables: the vehicle's mass, inertias, geometry and
suspension, the wheel, and per axle the tyre's main coefficients.
"""

from __future__ import annotations

import sympy as sp
from fwsens.codegen.spec import ModelSpec, Output, Quantity

GRAVITY = sp.Rational(981, 100)  # CommonRoad's g [m/s^2], exact
#: Magic Formula coefficients of CommonRoad's vehicle 2 kept fixed, at both axles (camber 0)
FIXED = {"p_hx1": 0.0012297, "p_vx1": -8.8098e-06, "r_cx1": 1.2568, "r_ex1": 0.65225, "r_hx1": 0.0050722,
         "r_by3": -0.027856, "r_cy1": 1.0719, "r_ey1": -0.27572, "r_hy1": 5.7448e-06, "r_vy1": -0.027825,
         "r_vy4": 12.12, "r_vy5": 1.9, "r_vy6": -10.704}
#: the nominal load of the friction's load dependence [N]: about a front wheel's static load
F_Z0 = 3000.0
#: CommonRoad's vehicle 2 tyre, the coefficients made design variables (the same tyre front and rear)
TYRE = {"p_cx1": 1.6411, "p_dx1": 1.1739, "p_dx2": 0.0, "p_ex1": 0.46403, "p_kx1": 22.303, "p_cy1": 1.3507,
        "p_dy1": 1.0489, "p_dy2": 0.0, "p_ey1": -0.0074722, "p_ky1": -21.92, "r_bx1": 13.276, "r_bx2": -13.778,
        "r_by1": 7.1433, "r_by2": 9.1916}
TYRE_TEXT = {"p_cx1": ("1", "shape factor C of F_x"), "p_dx1": ("1", "longitudinal friction at F_z0"),
             "p_dx2": ("1", "load dependence of the longitudinal friction"),
             "p_ex1": ("1", "curvature factor E of F_x"), "p_kx1": ("1", "longitudinal slip stiffness per load"),
             "p_cy1": ("1", "shape factor C of F_y"), "p_dy1": ("1", "lateral friction at F_z0"),
             "p_dy2": ("1", "load dependence of the lateral friction"),
             "p_ey1": ("1", "curvature factor E of F_y"),
             "p_ky1": ("1/rad", "cornering stiffness per load (negative: restoring)"),
             "r_bx1": ("1", "slope of the combined-slip reduction of F_x"),
             "r_bx2": ("1", "its variation with the slip angle"),
             "r_by1": ("1", "slope of the combined-slip reduction of F_y"),
             "r_by2": ("1", "its variation with the longitudinal slip")}
TYRE_BOUNDS = {"p_cx1": {"lower": 0.0}, "p_dx1": {"lower": 0.0}, "p_kx1": {"lower": 0.0}, "p_cy1": {"lower": 0.0},
               "p_dy1": {"lower": 0.0}, "r_bx1": {"lower": 0.0}, "r_by1": {"lower": 0.0}, "p_ex1": {"upper": 1.0},
               "p_ey1": {"upper": 1.0}, "p_ky1": {"upper": 0.0}}
POSITIVE = {"lower": 0.0}
NONNEGATIVE = {"lower": 0.0, "lower_open": False}
WHEELS = ("fl", "fr", "rl", "rr")


def magic(B: sp.Expr, C: sp.Expr, E: sp.Expr, x: sp.Expr) -> sp.Expr:
    """C atan(B x - E (B x - atan(B x))): the Magic Formula's argument of sin (pure) and cos (combined)."""
    return C * sp.atan(B * x - E * (B * x - sp.atan(B * x)))


def build(design: tuple[str, ...] | None = None, name: str = "double_track_mf",
          constants: dict[str, float] | None = None, second_order: bool = False) -> ModelSpec:
    """The model; ``design`` keeps only those design variables (the others fixed at their nominal values),
    ``name`` names it (as single_track_mf.build's), ``constants`` replaces some of :data:`FIXED`.

    ``second_order=False`` (this file's choice): no kernels of second derivatives, which are most of this model's
    C (its build: about a minute without them, several with them; docs/guide/performance.md). Every solver runs
    without them except cvodes's Newton on the coupled system (``cvodes-sens`` with Newton needs only df/dz);
    linearised sensitivities and FMU export need them: ``build(second_order=True)`` in a file of your own."""
    unknown_c = sorted(set(constants or ()) - set(FIXED))
    if unknown_c:
        raise ValueError(f"constants: {', '.join(unknown_c)} are not among the fixed coefficients {sorted(FIXED)}")
    c = {k: sp.Float(v) for k, v in {**FIXED, **(constants or {})}.items()}
    m, Iz, Ix, Iy, lf, lr, Tf, Tr, h = sp.symbols("m I_z I_x I_y l_f l_r T_f T_r h", positive=True)
    Ksf, Ksr, Kdf, Kdr, Rw, Iw = sp.symbols("K_sf K_sr K_sdf K_sdr R_w I_w", positive=True)
    tyre = {axle: {k: sp.Symbol(f"{k}_{axle}", real=True) for k in TYRE} for axle in "fr"}
    V = sp.Symbol("V", positive=True)
    dv, beta, r, phi, phid, theta, thetad = sp.symbols("dv beta r phi phi_dot theta theta_dot", real=True)
    dw = dict(zip(WHEELS, sp.symbols("dw_fl dw_fr dw_rl dw_rr", real=True)))
    delta = sp.Symbol("delta_f", real=True)

    v = V + dv
    l = lf + lr
    u, w = v * sp.cos(beta), v * sp.sin(beta)
    x = {"fl": lf, "fr": lf, "rl": -lr, "rr": -lr}
    y = {"fl": Tf / 2, "fr": -Tf / 2, "rl": Tr / 2, "rr": -Tr / 2}
    steer = {"fl": delta, "fr": delta, "rl": 0, "rr": 0}
    # suspension: roll moment per axle K_s T^2 / 2 phi, pitch moment K_theta theta (and their dampers)
    K_theta = 2 * (Ksf * lf ** 2 + Ksr * lr ** 2)
    D_theta = 2 * (Kdf * lf ** 2 + Kdr * lr ** 2)
    pitch = (K_theta * theta + D_theta * thetad) / l  # load to the front axle, from the rear one
    roll = {"f": (Ksf * Tf * phi + Kdf * Tf * phid) / 2, "r": (Ksr * Tr * phi + Kdr * Tr * phid) / 2}  # per side
    side = {"fl": -1, "fr": 1, "rl": -1, "rr": 1}  # phi > 0 (leaning right) loads the right wheels
    Fz = {}
    for k in WHEELS:
        axle = k[0]
        static = m * GRAVITY * (lr if axle == "f" else lf) / (2 * l)
        Fz[k] = static + (pitch if axle == "f" else -pitch) / 2 + side[k] * roll[axle]

    def longitudinal(s: sp.Expr, alpha: sp.Expr, Fz: sp.Expr, t: dict[str, sp.Symbol]) -> sp.Expr:
        D = (t["p_dx1"] + t["p_dx2"] * (Fz - F_Z0) / F_Z0) * Fz
        B = Fz * t["p_kx1"] / (t["p_cx1"] * D)
        F0 = D * sp.sin(magic(B, t["p_cx1"], t["p_ex1"], -s + c["p_hx1"]) + Fz * c["p_vx1"])
        Ba = t["r_bx1"] * sp.cos(sp.atan(t["r_bx2"] * s))
        Da = F0 / sp.cos(magic(Ba, c["r_cx1"], c["r_ex1"], c["r_hx1"]))
        return Da * sp.cos(magic(Ba, c["r_cx1"], c["r_ex1"], alpha + c["r_hx1"]))

    def lateral(s: sp.Expr, alpha: sp.Expr, Fz: sp.Expr, t: dict[str, sp.Symbol]) -> sp.Expr:
        mu = t["p_dy1"] + t["p_dy2"] * (Fz - F_Z0) / F_Z0
        D = mu * Fz
        B = Fz * t["p_ky1"] / (t["p_cy1"] * D)
        F0 = D * sp.sin(magic(B, t["p_cy1"], t["p_ey1"], alpha))
        Bk = t["r_by1"] * sp.cos(sp.atan(t["r_by2"] * (alpha - c["r_by3"])))
        Dk = F0 / sp.cos(magic(Bk, c["r_cy1"], c["r_ey1"], c["r_hy1"]))
        Svk = (mu * Fz * c["r_vy1"] * sp.cos(sp.atan(c["r_vy4"] * alpha))
               * sp.sin(c["r_vy5"] * sp.atan(c["r_vy6"] * s)))
        return Dk * sp.cos(magic(Bk, c["r_cy1"], c["r_ey1"], s + c["r_hy1"])) + Svk

    alpha, slip, FX, FY, Fx = {}, {}, {}, {}, {}
    for k in WHEELS:
        vx, vy = u - r * y[k], w + r * x[k]
        alpha[k] = sp.atan(vy / vx) - steer[k]
        u_k = vx * sp.cos(steer[k]) + vy * sp.sin(steer[k])
        slip[k] = 1 - Rw * (V / Rw + dw[k]) / u_k
        t = tyre[k[0]]
        Fx[k] = longitudinal(slip[k], alpha[k], Fz[k], t)
        Fy = lateral(slip[k], alpha[k], Fz[k], t)
        FX[k] = Fx[k] * sp.cos(steer[k]) - Fy * sp.sin(steer[k])
        FY[k] = Fx[k] * sp.sin(steer[k]) + Fy * sp.cos(steer[k])
    F_X, F_Y = sum(FX.values()), sum(FY.values())
    M_z = sum(x[k] * FY[k] - y[k] * FX[k] for k in WHEELS)
    a_x, a_y = F_X / m, F_Y / m
    K_phi = (Ksf * Tf ** 2 + Ksr * Tr ** 2) / 2
    D_phi = (Kdf * Tf ** 2 + Kdr * Tr ** 2) / 2
    rhs = [
        (F_X * sp.cos(beta) + F_Y * sp.sin(beta)) / m,
        -r + (-F_X * sp.sin(beta) + F_Y * sp.cos(beta)) / (m * v),
        M_z / Iz,
        phid,
        (m * h * a_y * sp.cos(phi) + m * GRAVITY * h * sp.sin(phi) - K_phi * phi - D_phi * phid) / Ix,
        thetad,
        (-m * h * a_x * sp.cos(theta) + m * GRAVITY * h * sp.sin(theta) - K_theta * theta - D_theta * thetad) / Iy,
        *(-Rw * Fx[k] / Iw for k in WHEELS),
    ]
    every = [
        Quantity(m, "m", "kg", "vehicle mass", 1093.2952334674046, **POSITIVE),
        Quantity(Iz, "I_z", "kg m^2", "yaw moment of inertia", 1791.5995300122856, **POSITIVE),
        Quantity(Ix, "I_x", "kg m^2", "roll moment of inertia (CommonRoad's sprung mass's)", 207.26524557936952,
                 **POSITIVE),
        Quantity(Iy, "I_y", "kg m^2", "pitch moment of inertia (CommonRoad's sprung mass's)", 1565.8178787125541,
                 **POSITIVE),
        Quantity(lf, "lf", "m", "distance from c.g. to front axle", 1.1561957064, **POSITIVE),
        Quantity(lr, "lr", "m", "distance from c.g. to rear axle", 1.4227170936, **POSITIVE),
        Quantity(Tf, "T_f", "m", "front track width", 1.38684, **NONNEGATIVE),
        Quantity(Tr, "T_r", "m", "rear track width", 1.36398, **NONNEGATIVE),
        Quantity(h, "h", "m", "height of the centre of gravity (above the roll and pitch axes)", 0.5748689544,
                 **NONNEGATIVE),
        Quantity(Ksf, "K_sf", "N/m", "suspension spring rate at each front wheel", 24453.137879749014, **POSITIVE),
        Quantity(Ksr, "K_sr", "N/m", "suspension spring rate at each rear wheel", 19635.504745231297, **POSITIVE),
        Quantity(Kdf, "K_sdf", "N s/m", "suspension damping at each front wheel", 1786.2441002440723, **POSITIVE),
        Quantity(Kdr, "K_sdr", "N s/m", "suspension damping at each rear wheel", 1649.0833034887382, **POSITIVE),
        Quantity(Rw, "R_w", "m", "effective wheel radius", 0.344, **POSITIVE),
        Quantity(Iw, "I_w", "kg m^2", "spin inertia of each wheel", 1.7, **POSITIVE),
    ]
    for axle, where in (("f", "front"), ("r", "rear")):
        for k, nominal in TYRE.items():
            unit, text = TYRE_TEXT[k]
            every.append(Quantity(tyre[axle][k], f"{k}_{axle}", unit, f"{where} tyre: {text}", nominal,
                                  **TYRE_BOUNDS.get(k, {})))
    unknown = sorted(set(design or ()) - {q.name for q in every})
    if unknown:
        raise ValueError(f"design: {', '.join(unknown)} are not design variables of this model")
    kept = tuple(q for q in every if design is None or q.name in design)
    held = {q.symbol: sp.Float(q.nominal) for q in every if q not in kept}  # the others at their nominal values
    deg = float(sp.pi / 180)
    out = [(a_y, "a_y", "m/s^2", "lateral acceleration along the body's axis", "a_y", None)]
    out += [(alpha[k], f"alpha_{k}", "rad", f"{k} tyre slip angle", rf"\alpha_{{{k}}}", ("deg", deg)) for k in WHEELS]
    out += [(Fz[k], f"F_z{k}", "N", f"{k} wheel load", rf"F_{{z,{k}}}", None) for k in WHEELS]
    states = [
        Quantity(dv, "dv", "m/s", "change of the speed from V", latex=r"\Delta v"),
        Quantity(beta, "beta", "rad", "side-slip angle at the centre of gravity", latex=r"\beta"),
        Quantity(r, "r", "rad/s", "yaw rate"),
        Quantity(phi, "phi", "rad", "roll angle (positive: leaning to the right)", latex=r"\phi"),
        Quantity(phid, "phi_dot", "rad/s", "roll rate", latex=r"\dot\phi"),
        Quantity(theta, "theta", "rad", "pitch angle (positive: nose down)", latex=r"\theta"),
        Quantity(thetad, "theta_dot", "rad/s", "pitch rate", latex=r"\dot\theta"),
        *(Quantity(dw[k], f"dw_{k}", "rad/s", f"{k} wheel speed above free rolling at V",
                   latex=rf"\Delta\omega_{{{k}}}") for k in WHEELS),
    ]
    return ModelSpec(
        name=name,
        title="Double-track model with roll, pitch, Magic Formula tyres and wheel rotation",
        description="Four combined-slip Magic Formula tyres (CommonRoad's), roll and pitch on the suspension with "
                    "the load transfer they pass on, wheel spin; states are deviations from free rolling at V.",
        states=tuple(states),
        design_variables=kept,
        inputs=(Quantity(delta, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(Quantity(V, "V", "m/s", "speed at the start (free rolling)", 80.0 / 3.6, lower=2.0, upper=70.0,
                        lower_open=False),),
        rhs=tuple(sp.sympify(e).xreplace(held) for e in rhs),
        outputs=tuple(Output(sp.sympify(e).xreplace(held), n, unit, text, tex, display=shown)
                      for e, n, unit, text, tex, shown in out),
        reference="CommonRoad vehicle models 2020a (vehicle 2, its tyre and suspension); this file's equations",
        second_order=second_order,
    )
