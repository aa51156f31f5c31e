"""Shared fixtures: the compiled model and its sympy derivation (built once per session)."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens


@pytest.fixture(scope="session")
def model() -> fwsens.Model:
    return fwsens.load_model("bicycle_fws")


@pytest.fixture(scope="session")
def derivation():
    from codegen.derive import derive
    from codegen.models import bicycle_fws

    return derive(bicycle_fws.build())


@pytest.fixture(scope="session")
def nominal(model) -> np.ndarray:
    return np.array([model.nominal[n] for n in model.parameter_names])


def random_vehicle(rng: np.random.Generator, nominal: np.ndarray, spread: float = 0.3) -> np.ndarray:
    """A plausible vehicle: every design variable within +-spread of the study car."""
    return nominal * rng.uniform(1 - spread, 1 + spread, size=nominal.shape)
