"""Single-track model with tyre relaxation and load-sensitive cornering stiffness under lateral load transfer.

Written from first principles on the small-angle kinematics of :mod:`codegen.models.bicycle_fws`:

* **Tyre relaxation.** A tyre builds its slip angle over a rolling distance, its relaxation length sigma:
  ``sigma alpha' = V (alpha_kin - alpha)`` per axle, a first-order lag of the kinematic slip angle with time
  constant ``sigma / V``. The lagged slip angles are states; at steady state they equal the kinematic ones.
* **Load transfer and load sensitivity.** Cornering moves load from the inner to the outer tyre of each
  axle: ``dFz = e m a_y h / w`` for the front axle (``(1 - e) ...`` rear), with ``e`` the front share of
  the roll stiffness, ``h`` the height of the centre of gravity and ``w`` the track. A tyre's cornering
  stiffness grows less than in proportion to its load, ``K(Fz) = K0 [x - k_s (x - 1)^2]`` with
  ``x = Fz / Fz0``, so an axle with relative transfer ``d = dFz / Fz0`` has ``2 K0 (1 - k_s d^2)``: less
  grip the harder it corners, more so on the axle with the larger roll stiffness share. The transfer is
  taken from the quasi-steady lateral acceleration ``a_y ~ V r``, which keeps the equations explicit.

With ``k_s = 0`` the steady state is that of ``bicycle_fws``; the sensitivities are checked against complex
step in ``tests/model/test_transient_model.py``. The relative transfers are outputs with a limit of 0.5: at 1 the
inner tyre of an axle lifts (about 0.7 g for the nominal car's rear axle), and the quadratic law, whose
stiffness ``1 - k_s d^2`` then falls toward zero, has long stopped describing a tyre.
"""

from __future__ import annotations

import sympy as sp

from ..spec import ModelSpec, Output, Quantity
from . import _bicycle

G = sp.Rational(981, 100)  # gravity [m/s^2]


def build() -> ModelSpec:
    s = _bicycle.symbols()
    deg = float(_bicycle.DEG)
    m, I, V, lf, lr, beta, r = (s[k] for k in ("m", "I", "V", "lf", "lr", "beta", "r"))
    sigma_f, sigma_r, h, w, e_f = sp.symbols("sigma_f sigma_r h w e_f", positive=True)
    k_s = sp.Symbol("k_s", nonnegative=True)
    a_f, a_r = sp.symbols("alpha_f alpha_r", real=True)  # the lagged slip angles (states)
    delta_f = sp.Symbol("delta_f", real=True)
    L = lf + lr
    kin_f = beta + lf * r / V - delta_f
    kin_r = beta - lr * r / V
    a_y = V * r  # quasi-steady lateral acceleration for the load transfer
    Fz0_f, Fz0_r = m * G * lr / (2 * L), m * G * lf / (2 * L)  # static load of one tyre
    d_f = e_f * m * a_y * h / w / Fz0_f
    d_r = (1 - e_f) * m * a_y * h / w / Fz0_r
    F_f = -2 * s["Kf"] * (1 - k_s * d_f**2) * a_f
    F_r = -2 * s["Kr"] * (1 - k_s * d_r**2) * a_r
    beta_dot = (F_f + F_r) / (m * V) - r
    r_dot = (lf * F_f - lr * F_r) / I
    rhs = (beta_dot, r_dot, V / sigma_f * (kin_f - a_f), V / sigma_r * (kin_r - a_r))
    note = "linear tyres and small angles"
    return ModelSpec(
        name="bicycle_transient",
        title="Bicycle model with tyre relaxation and load-sensitive cornering stiffness",
        description=("Single-track model with first-order tyre relaxation (lagged slip angles as states) and "
                     "cornering stiffness that drops with the square of each axle's lateral load transfer."),
        states=_bicycle.states(s) + (
            Quantity(a_f, "alpha_f", "rad", "front axle slip angle, lagged by the relaxation length",
                     latex=r"\alpha_f"),
            Quantity(a_r, "alpha_r", "rad", "rear axle slip angle, lagged by the relaxation length",
                     latex=r"\alpha_r"),
        ),
        design_variables=_bicycle.table1(s) + (
            Quantity(sigma_f, "sigma_f", "m", "front tyre relaxation length", 0.5, **_bicycle.POSITIVE,
                     latex=r"\sigma_f"),
            Quantity(sigma_r, "sigma_r", "m", "rear tyre relaxation length", 0.5, **_bicycle.POSITIVE,
                     latex=r"\sigma_r"),
            Quantity(h, "h", "m", "height of the centre of gravity", 0.55, **_bicycle.POSITIVE),
            Quantity(w, "w", "m", "track width", 1.55, **_bicycle.POSITIVE),
            Quantity(e_f, "e_f", "-", "front share of the roll stiffness", 0.6, lower=0.0, upper=1.0,
                     latex="e_f"),
            Quantity(k_s, "k_s", "-", "load sensitivity of the cornering stiffness", 0.5, lower=0.0,
                     lower_open=False, upper=10.0, latex="k_s"),
        ),
        inputs=(Quantity(delta_f, "delta_f", "rad", "front wheel steer angle", latex=r"\delta_f"),),
        fixed=(_bicycle.speed(s),),
        rhs=rhs,
        outputs=(
            Output(a_f, "slip_f", "rad", "front tyre slip angle", r"\alpha_f", _bicycle.LINEAR_SLIP_LIMIT_DEG * deg,
                   note, ("deg", deg)),
            Output(a_r, "slip_r", "rad", "rear tyre slip angle", r"\alpha_r", _bicycle.LINEAR_SLIP_LIMIT_DEG * deg,
                   note, ("deg", deg)),
            Output((F_f + F_r) / m, "a_y", "m/s^2", "lateral acceleration", "a_y",
                   _bicycle.LINEAR_AY_LIMIT_G * _bicycle.G0, note, ("g", _bicycle.G0)),
            # at d = 1 the inner tyre of the axle carries no load (it lifts), and the quadratic law gives up
            Output(d_f, "transfer_f", "-", "front load transfer over the static tyre load", "d_f", 0.5,
                   "quadratic load sensitivity; the inner tyre lifts at 1", ("-", 1.0)),
            Output(d_r, "transfer_r", "-", "rear load transfer over the static tyre load", "d_r", 0.5,
                   "quadratic load sensitivity; the inner tyre lifts at 1", ("-", 1.0)),
        ),
        reference="relaxation length and load sensitivity: H. B. Pacejka, Tire and Vehicle Dynamics, ch. 1 and 7",
    )
