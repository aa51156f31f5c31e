"""The vehicle's linear dynamics per speed, with the derivative of every number per design variable.

For a linear model with states beta and r (the study's bicycle models), at each
speed: the eigenvalues of ``A``, the natural frequency ``omega_n = sqrt(det A)``
and damping ratio ``zeta = -tr A / (2 omega_n)`` of its characteristic
polynomial ``s^2 + 2 zeta omega_n s + omega_n^2``, the steady-state gains, the
understeer gradient (also in deg/g) and the characteristic or critical speed
(:func:`fwsens.metrics.steady_state_metrics`). And once per vehicle: the speed
at which the steady side slip changes sign (:func:`sideslip_zero_speed`).

Derivatives are analytic: ``d det A = det A tr(A^-1 dA)``, ``d tr A = tr dA`` and
``d lambda = w^H dA v / (w^H v)`` (left and right eigenvectors) with the
generated ``dA/db`` (:mod:`fwsens.linear`).

Examples
--------
>>> import fwsens
>>> from fwsens import dynamics
>>> table = dynamics.summary(fwsens.load_model("bicycle_fws"), None, [40.0, 80.0])
>>> row = table[(table.speed_kmh == 80.0) & (table.quantity == "damping_ratio")]
>>> round(float(row.value.iloc[0]), 3)
0.867
>>> v0 = dynamics.sideslip_zero_speed(fwsens.load_model("bicycle_fws"), None)
>>> round(v0.value * 3.6, 2)   # km/h
50.98
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from fwsens.analysis import linear, metrics
from fwsens.analysis.metrics import Metric
from fwsens.model.core import Model, ParamsLike
from fwsens.units import DEG, kmh_to_ms

#: Standard gravity [m/s^2]: the understeer gradient in deg/g.
G0 = 9.80665
#: Columns of :func:`summary`: one row per speed and quantity, then ``d_<name>`` per design variable.
COLUMNS = ("speed_kmh", "quantity", "value", "unit", "description")


def _modal(model: Model, b: np.ndarray, speed_kmh: float) -> dict[str, Metric]:
    lin = linear.from_model(model, b, speed_kmh, "the dynamics summary")
    A, dA, names = lin.A, lin.dA, model.parameter_names
    out: dict[str, Metric] = {}
    lam, W, Vr = _eig(A)
    for k, lk in enumerate(lam):
        w, v = W[:, k], Vr[:, k]
        wv = w.conj() @ v
        if abs(wv) <= 1e-8 * np.linalg.norm(w) * np.linalg.norm(v):  # a double eigenvalue: not differentiable
            dl = np.full(len(names), complex("nan"))
        else:
            dl = np.array([(w.conj() @ dA[j] @ v) / wv for j in range(len(names))])
        out[f"eigenvalue_{k + 1}_real"] = Metric(f"eigenvalue_{k + 1}_real", float(lk.real), "1/s", dl.real,
                                                 f"real part of eigenvalue {k + 1} of A (negative: decaying)", names)
        out[f"eigenvalue_{k + 1}_imag"] = Metric(f"eigenvalue_{k + 1}_imag", float(lk.imag), "rad/s", dl.imag,
                                                 f"imaginary part of eigenvalue {k + 1} of A (0: no oscillation)",
                                                 names)
    if A.shape == (2, 2):
        det, tr = float(np.linalg.det(A)), float(np.trace(A))
        Ainv = np.linalg.inv(A)
        ddet = np.array([det * np.trace(Ainv @ dA[j]) for j in range(len(names))])
        dtr = np.array([np.trace(dA[j]) for j in range(len(names))])
        if det > 0:
            wn = math.sqrt(det)
            dwn = ddet / (2 * wn)
            zeta = -tr / (2 * wn)
            dzeta = -dtr / (2 * wn) + tr * dwn / (2 * wn**2)
            out["natural_frequency"] = Metric("natural_frequency", wn, "rad/s", dwn,
                                              "undamped natural frequency sqrt(det A)", names)
            out["damping_ratio"] = Metric("damping_ratio", zeta, "-", dzeta,
                                          "damping ratio -tr A / (2 sqrt(det A)); above 1: no oscillation", names)
    return out


def _eig(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues sorted (by real part, then imaginary part descending), left and right eigenvectors."""
    from scipy.linalg import eig

    lam, W, Vr = eig(A, left=True, right=True)
    order = np.lexsort((-lam.imag, -lam.real))  # least stable first; of a pair, +imag first
    return lam[order], W[:, order], Vr[:, order]


def summary(model: Model, params: ParamsLike, speeds_kmh: Sequence[float]) -> pd.DataFrame:
    """Eigenvalues, natural frequency, damping ratio and steady-state metrics at each speed, with derivatives.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COLUMNS`, then ``d_<design variable>`` (SI per SI unit of the design
        variable). ``understeer_gradient_deg_per_g`` is the understeer gradient in deg/g.
    """
    b = model.params_vector(params)
    rows = []
    for v in speeds_kmh:
        found = _modal(model, b, float(v))
        ss = metrics.steady_state_metrics(model, b, float(v))
        found |= ss
        K = ss["understeer_gradient"]
        k = G0 / DEG  # rad/(m/s^2) -> deg/g
        found["understeer_gradient_deg_per_g"] = Metric("understeer_gradient_deg_per_g", K.value * k, "deg/g",
                                                        K.gradient * k, "understeer gradient in deg/g",
                                                        model.parameter_names)
        for name, m in found.items():
            rows.append({"speed_kmh": float(v), "quantity": name, "value": float(m.value), "unit": m.unit,
                         "description": m.description,
                         **{f"d_{p}": float(g) for p, g in zip(model.parameter_names, m.gradient)}})
    return pd.DataFrame(rows)


def _sideslip_gain(model: Model, b: np.ndarray, V: float) -> float:
    return float(metrics.steady_state(model, b, V / kmh_to_ms(1.0), 1.0).z[model.state_names.index("beta")])


def sideslip_zero_speed(model: Model, params: ParamsLike, lo_kmh: float = 1.0, hi_kmh: float = 300.0
                        ) -> Metric:
    """The speed at which the steady side slip ``beta_ss`` changes sign, with its gradient.

    The root of the steady side-slip gain in speed (brentq to rounding on the closed-form
    steady state); NaN if it keeps its sign over ``lo_kmh``-``hi_kmh``. Gradient by the
    implicit function theorem, ``dV0/db = -(d beta_ss/db) / (d beta_ss/dV)``: ``d beta_ss/db`` is
    the analytic steady-state sensitivity; ``d beta_ss/dV`` (V is not a design variable, so no
    generated derivative exists) a fourth-order central difference, accurate to ~1e-10 relative.
    For the linear bicycle model the root is ``sqrt(2 K_r L l_r / (m l_f))`` (tested).
    """
    b = model.params_vector(params)
    names = model.parameter_names
    desc = "speed at which the steady side slip changes sign"
    lo, hi = kmh_to_ms(lo_kmh), kmh_to_ms(hi_kmh)
    g_lo, g_hi = _sideslip_gain(model, b, lo), _sideslip_gain(model, b, hi)
    if g_lo * g_hi > 0:
        return Metric("sideslip_zero_speed", math.nan, "m/s", np.full(len(names), math.nan), desc, names)
    V0 = float(brentq(lambda V: _sideslip_gain(model, b, V), lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps))
    h = 1e-3 * V0
    gV = (-_sideslip_gain(model, b, V0 + 2 * h) + 8 * _sideslip_gain(model, b, V0 + h)
          - 8 * _sideslip_gain(model, b, V0 - h) + _sideslip_gain(model, b, V0 - 2 * h)) / (12 * h)
    gb = metrics.steady_state(model, b, V0 / kmh_to_ms(1.0), 1.0).dz_db[model.state_names.index("beta")]
    return Metric("sideslip_zero_speed", V0, "m/s", -gb / gV, desc, names)
