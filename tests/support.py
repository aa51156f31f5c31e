"""What several test modules share: the repository's root, a random vehicle, the shipped run examples."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover (Python 3.10)
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]  # the checkout: examples/, docs/, codegen/, fwsens/


def random_vehicle(rng: np.random.Generator, nominal: np.ndarray, spread: float = 0.3) -> np.ndarray:
    """A plausible vehicle: every design variable within +-spread of the study car."""
    return nominal * rng.uniform(1 - spread, 1 + spread, size=nominal.shape)


def run_examples() -> list[Path]:
    """The shipped examples that are ``fwsens run`` configurations (examples/ also holds synth, fit and
    optimize files, told apart by their own tables)."""
    folder = ROOT / "examples"
    other = ("synth", "fit", "optimize", "data")
    return [p for p in sorted(folder.glob("*.toml")) if not any(k in tomllib.loads(p.read_text()) for k in other)]
