"""A linear model as matrices: ``z' = A z + B u`` and the parameter derivatives of A and B.

Shared by the frequency-domain and adjoint analyses. For a linear generated model
``f_b(z, u) = dA/db z + dB/db u``, so both derivatives are read off the ``f_b`` kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fwsens.models import Model, ParamsLike
from fwsens.units import kmh_to_ms


@dataclass(frozen=True)
class LinearSystem:
    """``z' = A z + B u`` and the parameter derivatives ``dA`` (n_b, n_z, n_z), ``dB`` (n_b, n_z, n_u)."""

    A: np.ndarray
    B: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    names: tuple[str, ...]


def from_model(model: Model, params: ParamsLike, speed_kmh: float, purpose: str = "this analysis") -> LinearSystem:
    """The linear system of a generated linear model; ``dA``, ``dB`` read off its ``f_b`` kernel."""
    if not model.linear:
        raise ValueError(f"model {model.name} is nonlinear; {purpose} needs a linear model")
    if not (np.isfinite(speed_kmh) and speed_kmh > 0):
        raise ValueError(f"speed_kmh = {speed_kmh!r} is out of range; accepted (0, inf) km/h")
    b = model.params_vector(params)
    V = kmh_to_ms(speed_kmh)
    nz, nu = model.n_z, len(model.inputs)
    dA = np.empty((model.n_b, nz, nz))
    for k in range(nz):
        e = np.zeros(nz)
        e[k] = 1.0
        dA[:, :, k] = model.f_b(e, b, V, np.zeros(nu)).T
    dB = np.empty((model.n_b, nz, nu))
    for q in range(nu):
        u = np.zeros(nu)
        u[q] = 1.0
        dB[:, :, q] = model.f_b(np.zeros(nz), b, V, u).T
    return LinearSystem(model.A(b, V), model.B(b, V), dA, dB, model.parameter_names)
