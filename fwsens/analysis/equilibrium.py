"""Steady states of linear models: the equilibrium of the state equations, and of the integrated coupled system.

Two routines for two different systems:

- :func:`steady_state`: the equilibrium ``z_ss = -A^-1 B u`` of the model's state equations and
  its exact derivatives ``dz_ss/db`` (implicit function theorem), with its stability. The
  metrics (:mod:`fwsens.metrics`) are built on it.
- :func:`coupled_steady_state`: the equilibrium of the coupled state + sensitivity system that
  a solver integrated, read off its kernel. Events of a run (overshoot, settling) are measured
  against it, because for a kernel variant that replays a misprinted sensitivity equation it is
  the final value actually approached, not the model's; it may then not exist at all.

For a model's own kernels the two agree to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fwsens.model.core import Model, ParamsLike
from fwsens.units import KMH, kmh_to_ms

#: Above this condition number of A the steady state is not computed (A is singular to working precision:
#: fewer than 3 correct digits would remain in the gains and their gradients).
SINGULAR_COND = 1e-3 / np.finfo(float).eps


@dataclass(frozen=True, eq=False)
class SteadyState:
    """Equilibrium of the state equations under a constant input.

    Attributes
    ----------
    z
        Steady state (n_z,), in ``model.state_names`` order.
    dz_db
        Its derivatives with respect to the design variables (n_z, n_b).
    stable
        True if every eigenvalue of ``A`` has a negative real part (the
        equilibrium is approached from any start).
    eigenvalues
        Eigenvalues of ``A`` (n_z,).
    """

    z: np.ndarray
    dz_db: np.ndarray
    stable: bool
    eigenvalues: np.ndarray


def speed_ms(model: Model, speed_kmh: float) -> float:
    """The forward speed in m/s, checked: a number in the model's range of V, its only fixed parameter."""
    if model.fixed_names != ("V",):
        raise ValueError(f"model {model.name}: metrics need the speed V as the only fixed parameter, "
                         f"it has {list(model.fixed_names)}")
    try:
        s = float(speed_kmh)
    except (TypeError, ValueError):
        raise ValueError(f"speed_kmh = {speed_kmh!r} is not a number") from None
    (q,) = model.fixed
    upper = "inf" if q.upper is None else f"{q.upper / KMH:g}"
    if not (math.isfinite(s) and s > 0 and (q.upper is None or s * KMH <= q.upper)):
        raise ValueError(f"speed_kmh = {speed_kmh!r} is out of range; accepted (0, {upper}] km/h")
    return s * KMH


def steady_state(model: Model, params: ParamsLike, speed_kmh: float, delta: ArrayLike) -> SteadyState:
    """Equilibrium ``z_ss`` under a constant input and its derivatives ``dz_ss/db``, in closed form.

    ``z_ss = -A^{-1} B u`` and, differentiating ``f(z_ss(b), b, u) = 0``,
    ``dz_ss/db = -A^{-1} f_b(z_ss, u)`` (``f_b`` at ``z_ss`` is ``dA/db z_ss + dB/db u``).

    Parameters
    ----------
    model
        A linear model (``model.linear``) with the speed V as its only fixed parameter.
    params
        Design variables by name (missing ones nominal), a sequence in model order, or None.
    speed_kmh
        Forward speed [km/h].
    delta
        Constant input: the front wheel angle [rad] (one value per model input).

    Raises
    ------
    ValueError
        The model is not linear, or ``A`` is singular to working precision
        (condition number above :data:`SINGULAR_COND`, e.g. an oversteering
        vehicle at its critical speed): no unique steady state.

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.equilibrium import steady_state
    >>> model = fwsens.load_model("bicycle_fws")
    >>> ss = steady_state(model, None, 80, 0.0698)
    >>> ss.z.shape, ss.dz_db.shape, ss.stable
    ((2,), (2, 6), True)
    """
    if not model.linear:
        raise ValueError(f"model {model.name} is not linear: the closed-form steady state z = -A^-1 B u "
                         "does not apply")
    V = speed_ms(model, speed_kmh)
    b = model.params_vector(params)
    u = np.atleast_1d(np.asarray(delta, dtype=float)).ravel()
    if u.shape != (len(model.inputs),) or not np.all(np.isfinite(u)):
        raise ValueError(f"delta: accepted {len(model.inputs)} finite value(s) for {list(model.input_names)}")
    A = model.A(b, V_mps=V)
    cond = np.linalg.cond(A)
    if not (np.isfinite(cond) and cond <= SINGULAR_COND):
        raise ValueError(f"model {model.name} at {speed_kmh:g} km/h: A is singular (condition number {cond:.3g}); "
                         "no unique steady state (an oversteering vehicle at its critical speed?)")
    z = -np.linalg.solve(A, model.B(b, V_mps=V) @ u)
    dz_db = -np.linalg.solve(A, model.f_b(z, b, V_mps=V, delta=u))
    eig = np.linalg.eigvals(A)
    for a in (z, dz_db, eig):
        a.setflags(write=False)
    return SteadyState(z, dz_db, bool(np.all(eig.real < 0)), eig)


def coupled_steady_state(model: Model, params: ParamsLike, speed_kmh: float, delta: ArrayLike) -> np.ndarray | None:
    """Equilibrium of the integrated coupled system ``y = [z, vec(dz/db)]`` under a constant input.

    Read off the coupled kernels (the Jacobian and the input matrix ``rhs_u``) instead of ``A``
    and ``f_b``: it is the equilibrium of exactly the system that was integrated. With a
    model's own kernels it is ``[z_ss, dz_ss/db]`` of :func:`steady_state` (to rounding: one
    solve of the coupled system instead of two of ``A``); with a kernel variant that replays a
    printed equation in the sensitivity equations (:meth:`fwsens.Model.with_variant`) it is
    not, and it may not exist.

    Returns
    -------
    numpy.ndarray or None
        ``y_ss`` (n_y,) in ``model.coupled_names`` order; None if the model is not linear,
        the coupled system is not asymptotically stable (no equilibrium is approached), or
        its Jacobian is singular.

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.equilibrium import coupled_steady_state
    >>> coupled_steady_state(fwsens.load_model("bicycle_fws"), None, 80, 0.0698).shape
    (14,)
    """
    if not model.linear:
        return None
    V = kmh_to_ms(speed_kmh)
    zero = np.zeros(model.n_y)
    M = model.jac(0.0, zero, params, V_mps=V, delta=0.0)
    if np.max(np.linalg.eigvals(M).real) >= 0:
        return None
    N = model.kernel_function("rhs_u", 0.0, None, params, V_mps=V)  # d rhs/du, generated
    try:
        return np.linalg.solve(M, -N @ np.atleast_1d(delta))
    except np.linalg.LinAlgError:
        return None
