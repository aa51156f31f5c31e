"""The double-track model's right-hand side in plain numpy, written from the equations of its docstring
(docs/guide/models/double_track_mf.py) and not from its sympy code: the wheels as arrays, the tyre as one
vectorised function, the loads from the suspension's spring and damper forces at each corner.

``rhs(x, p, delta, V)``: ``x`` the 11 states (dv, beta, r, phi, phi_dot, theta, theta_dot, dw_fl, dw_fr, dw_rl,
dw_rr), ``p`` a dict of every design variable by name (tyre coefficients as ``p_ky1_f``...) and fixed coefficient
(``p_vx1``...), ``delta`` the front wheel angle, ``V`` the speed of free rolling.
"""

from __future__ import annotations

import numpy as np

G = 9.81
FZ0 = 3000.0


def mf_argument(B, C, E, x):
    bx = B * x
    return C * np.arctan(bx - E * (bx - np.arctan(bx)))


def tyre_forces(s, a, fz, q, k):
    """Longitudinal and lateral force of tyres with slips s, slip angles a, loads fz; q holds the axle's
    coefficient arrays (one entry per wheel), k the fixed ones."""
    dfz = (fz - FZ0) / FZ0
    mux = q["p_dx1"] + q["p_dx2"] * dfz
    bx = q["p_kx1"] / (q["p_cx1"] * mux)  # K / (C D) with K = p_kx1 fz and D = mux fz
    fx0 = mux * fz * np.sin(mf_argument(bx, q["p_cx1"], q["p_ex1"], k["p_hx1"] - s) + k["p_vx1"] * fz)
    bxa = q["r_bx1"] * np.cos(np.arctan(q["r_bx2"] * s))
    fx = (fx0 * np.cos(mf_argument(bxa, k["r_cx1"], k["r_ex1"], a + k["r_hx1"]))
          / np.cos(mf_argument(bxa, k["r_cx1"], k["r_ex1"], k["r_hx1"])))
    muy = q["p_dy1"] + q["p_dy2"] * dfz
    by = q["p_ky1"] / (q["p_cy1"] * muy)
    fy0 = muy * fz * np.sin(mf_argument(by, q["p_cy1"], q["p_ey1"], a))
    byk = q["r_by1"] * np.cos(np.arctan(q["r_by2"] * (a - k["r_by3"])))
    svk = (muy * fz * k["r_vy1"] * np.cos(np.arctan(k["r_vy4"] * a)) * np.sin(k["r_vy5"] * np.arctan(k["r_vy6"] * s)))
    fy = (fy0 * np.cos(mf_argument(byk, k["r_cy1"], k["r_ey1"], s + k["r_hy1"]))
          / np.cos(mf_argument(byk, k["r_cy1"], k["r_ey1"], k["r_hy1"])) + svk)
    return fx, fy


def rhs(x, p, delta, V):
    dv, beta, r, phi, phid, theta, thetad = x[:7]
    w = V / p["R_w"] + np.asarray(x[7:11])
    v = V + dv
    m, lf, lr, tf, tr, h = p["m"], p["lf"], p["lr"], p["T_f"], p["T_r"], p["h"]
    wheelbase = lf + lr
    # corners fl, fr, rl, rr: position, steer, spring and damper
    px = np.array([lf, lf, -lr, -lr])
    py = np.array([tf, -tf, tr, -tr]) / 2
    steer = np.array([delta, delta, 0.0, 0.0])
    ks = np.array([p["K_sf"], p["K_sf"], p["K_sr"], p["K_sr"]])
    ds = np.array([p["K_sdf"], p["K_sdf"], p["K_sdr"], p["K_sdr"]])
    # suspension: a corner at (px, py) sinks by py phi to the right (phi > 0) and px theta at the front
    # (theta > 0): spring and damper forces at the corners; the roll part of each axle's pair passes straight to
    # its wheels, the pitch part as the moment it makes over the wheelbase (no heave)
    sink_roll, rate_roll = -py * phi, -py * phid
    roll_load = ks * sink_roll + ds * rate_roll  # per corner: (K_s T phi + K_sd T phi')/2, sign by side
    pitch_moment = np.sum((ks * px * theta + ds * px * thetad) * px)  # K_theta theta + D_theta theta'
    pitch_load = np.where(px > 0, 1.0, -1.0) * pitch_moment / wheelbase / 2
    static = m * G * np.array([lr, lr, lf, lf]) / (2 * wheelbase)
    fz = static + pitch_load + roll_load
    # kinematics of the contact points
    vx = v * np.cos(beta) - r * py
    vy = v * np.sin(beta) + r * px
    alpha = np.arctan(vy / vx) - steer
    u = vx * np.cos(steer) + vy * np.sin(steer)
    s = 1.0 - p["R_w"] * w / u
    k = {name: p[name] for name in ("p_hx1", "p_vx1", "r_cx1", "r_ex1", "r_hx1", "r_by3", "r_cy1", "r_ey1", "r_hy1",
                                    "r_vy1", "r_vy4", "r_vy5", "r_vy6")}
    names = ("p_cx1", "p_dx1", "p_dx2", "p_ex1", "p_kx1", "p_cy1", "p_dy1", "p_dy2", "p_ey1", "p_ky1", "r_bx1",
             "r_bx2", "r_by1", "r_by2")
    q = {n: np.array([p[f"{n}_f"], p[f"{n}_f"], p[f"{n}_r"], p[f"{n}_r"]]) for n in names}
    fx, fy = tyre_forces(s, alpha, fz, q, k)
    FXi = fx * np.cos(steer) - fy * np.sin(steer)
    FYi = fx * np.sin(steer) + fy * np.cos(steer)
    FX, FY = FXi.sum(), FYi.sum()
    Mz = np.sum(px * FYi - py * FXi)
    k_phi = 0.5 * (p["K_sf"] * tf ** 2 + p["K_sr"] * tr ** 2)
    d_phi = 0.5 * (p["K_sdf"] * tf ** 2 + p["K_sdr"] * tr ** 2)
    k_theta = 2.0 * (p["K_sf"] * lf ** 2 + p["K_sr"] * lr ** 2)
    d_theta = 2.0 * (p["K_sdf"] * lf ** 2 + p["K_sdr"] * lr ** 2)
    out = np.empty(11)
    out[0] = (FX * np.cos(beta) + FY * np.sin(beta)) / m
    out[1] = (FY * np.cos(beta) - FX * np.sin(beta)) / (m * v) - r
    out[2] = Mz / p["I_z"]
    out[3] = phid
    out[4] = (h * FY * np.cos(phi) + m * G * h * np.sin(phi) - k_phi * phi - d_phi * phid) / p["I_x"]
    out[5] = thetad
    out[6] = (-h * FX * np.cos(theta) + m * G * h * np.sin(theta) - k_theta * theta - d_theta * thetad) / p["I_y"]
    out[7:] = -p["R_w"] * fx / p["I_w"]
    return out, {"fz": fz, "alpha": alpha, "s": s, "a_y": FY / m}
