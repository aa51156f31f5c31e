"""Shared fixtures: the compiled model and its sympy derivation (built once per session)."""

from __future__ import annotations

from pathlib import Path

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


def pytest_terminal_summary(terminalreporter) -> None:  # noqa: ANN001
    """The fuzz tests' outcome counts (cases tried, outcomes by kind), for the record."""
    import sys

    fuzz = sys.modules.get("tests.test_fuzz")
    if fuzz is None:
        return
    for target, counts in fuzz.OUTCOMES.items():
        if counts:
            parts = ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))
            terminalreporter.write_line(f"fuzz {target}: {sum(counts.values())} cases ({parts})")


def run_examples() -> list[Path]:
    """The shipped examples that are ``fwsens run`` configurations (examples/ also holds synth, fit and
    optimize files, told apart by their own tables)."""
    from fwsens.app.io.config import tomllib

    folder = Path(__file__).resolve().parents[1] / "examples"
    other = ("synth", "fit", "optimize", "data")
    return [p for p in sorted(folder.glob("*.toml")) if not any(k in tomllib.loads(p.read_text()) for k in other)]
