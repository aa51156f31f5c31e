"""A linear model as matrices: ``z' = A z + B u`` and the parameter derivatives of A and B.

Shared by the frequency-domain and adjoint analyses. Every matrix is a generated
kernel: ``A``, ``B`` and, for linear models, ``f_bz`` = dA/db and ``f_bu`` = dB/db
(derived symbolically by codegen, not recovered numerically).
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


def from_model(model: Model, params: ParamsLike, speed_kmh: float, purpose: str = "this analysis") -> LinearSystem:
    """The linear system of a generated linear model with its generated parameter derivatives."""
    if not model.linear:
        raise ValueError(f"model {model.name} is nonlinear; {purpose} needs a linear model")
    if not (np.isfinite(speed_kmh) and speed_kmh > 0):
        raise ValueError(f"speed_kmh = {speed_kmh!r} is out of range; accepted (0, inf) km/h")
    b = model.params_vector(params)
    V = kmh_to_ms(speed_kmh)
    derived = model.with_variant("") if model.variant else model  # dA/db of the model as derived
    dA = derived.kernel_function("f_bz", 0.0, None, b, V_mps=V)
    dB = derived.kernel_function("f_bu", 0.0, None, b, V_mps=V)
    return LinearSystem(model.A(b, V_mps=V), model.B(b, V_mps=V), dA, dB, model.parameter_names)
