"""A linear model as matrices: ``z' = A z + B u`` and the parameter derivatives of A and B.

Shared by the frequency-domain and adjoint analyses. Every matrix is a generated
kernel: ``A``, ``B`` and, for linear models, ``f_bz`` = dA/db and ``f_bu`` = dB/db
(derived symbolically by codegen, not recovered numerically). A nonlinear model is
linearised at its straight-running equilibrium (:func:`linearised`), with the total
derivatives of its A and B from the coupled system's generated Jacobian and input matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fwsens.model.core import Model, ParamsLike
from fwsens.units import kmh_to_ms


@dataclass(frozen=True)
class LinearSystem:
    """``z' = A z + B u`` and the parameter derivatives ``dA`` (n_b, n_z, n_z), ``dB`` (n_b, n_z, n_u)."""

    A: np.ndarray
    B: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    names: tuple[str, ...]
    #: None for a linear model; for a nonlinear one the equilibrium z* it is linearised at (steer 0)
    operating_point: np.ndarray | None = None


def from_model(model: Model, params: ParamsLike, speed_kmh: float, purpose: str = "this analysis", *,
               linearise: bool = False) -> LinearSystem:
    """The linear system of a generated linear model with its generated parameter derivatives; of a nonlinear one
    with ``linearise=True``, its linearisation at straight running (:func:`linearised`)."""
    if not (np.isfinite(speed_kmh) and speed_kmh > 0):
        raise ValueError(f"speed_kmh = {speed_kmh!r} is out of range; accepted (0, inf) km/h")
    b = model.params_vector(params)
    V = kmh_to_ms(speed_kmh)
    if not model.linear:
        if not linearise:
            raise ValueError(f"model {model.name} is nonlinear; {purpose} needs a linear model")
        return linearised(model, b, V, purpose)
    derived = model.with_variant("") if model.variant else model  # dA/db of the model as derived
    dA = derived.kernel_function("f_bz", 0.0, None, b, V_mps=V)
    dB = derived.kernel_function("f_bu", 0.0, None, b, V_mps=V)
    return LinearSystem(model.A(b, V_mps=V), model.B(b, V_mps=V), dA, dB, model.parameter_names)


def linearised(model: Model, b: np.ndarray, V: float, purpose: str = "this analysis") -> LinearSystem:
    """A nonlinear model linearised at its straight-running equilibrium: ``z*`` with ``f(z*, b, 0) = 0`` (Newton
    from rest), ``A = df/dz`` and ``B = df/du`` there.

    The derivatives are total: ``dA/db_j = d/db_j [df/dz(z*(b), b)] = f_zz s_j + f_zb_j`` with
    ``s_j = dz*/db_j = -A^-1 f_b_j``, and likewise ``dB/db_j = f_uz s_j + f_ub_j``. Both are read off the
    generated coupled system at ``[z*, S = dz*/db]``: its sensitivity rows are ``A(z) s_j + f_b_j(z)``, whose
    Jacobian (kernel ``jac``) and input matrix (kernel ``rhs_u``) in those rows are exactly these.

    Raises
    ------
    ValueError
        No equilibrium near rest, or a model built before the kernel ``rhs_u`` was generated for nonlinear models.
    """
    model.require_kernels(("jac", "rhs_u"), f"{purpose} of a nonlinear model")
    nz, nb = model.n_z, model.n_b
    z = np.zeros(nz)
    for _ in range(50):  # Newton on f(z, b, 0) = 0; straight running is z = 0 for a symmetric vehicle
        F = model.f(z, b, V_mps=V)
        A = model.A(b, V_mps=V, z=z)
        if np.all(np.abs(F) <= 1e-14 * (1.0 + np.abs(A) @ np.abs(z))):
            break
        z = z - np.linalg.solve(A, F)
    else:
        raise ValueError(f"model {model.name}: no straight-running equilibrium f(z, b, 0) = 0 found near rest; "
                         f"{purpose} linearises a nonlinear model there")
    S = -np.linalg.solve(A, model.f_b(z, b, V_mps=V))  # dz*/db (n_z, n_b)
    y = np.concatenate([z, S.ravel()])  # the coupled vector: states, then S row by row
    J = model.kernel_function("jac", 0.0, y, b, V_mps=V)
    Bu = model.kernel_function("rhs_u", 0.0, y, b, V_mps=V)
    rows = nz + np.arange(nz)[:, None] * nb + np.arange(nb)[None, :]  # rows[i, j]: the row of S[i, j]'
    dA = np.transpose(J[rows, :nz], (1, 0, 2))  # (n_b, n_z, n_z)
    dB = np.transpose(Bu[rows], (1, 0, 2))  # (n_b, n_z, n_u)
    return LinearSystem(A, model.B(b, V_mps=V, z=z), dA, dB, model.parameter_names, operating_point=z)
