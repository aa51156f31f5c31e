"""Unit conversions at the edges (CLI, config, figure axes). SI everywhere inside."""

import math
from typing import TypeVar

import numpy as np

#: a float or an array of them: conversions keep the type
F = TypeVar("F", float, np.ndarray)

KMH = 1.0 / 3.6  # m/s per km/h
DEG = math.pi / 180.0  # rad per degree


def kmh_to_ms(v_kmh: F) -> F:
    return v_kmh * KMH


def ms_to_kmh(v_ms: F) -> F:
    return v_ms / KMH


def deg_to_rad(x: F) -> F:
    return x * DEG


def rad_to_deg(x: F) -> F:
    return x / DEG


def parenthesised(unit: str) -> str:
    """``unit`` in parentheses where it is compound (a space or a slash): ``(kg m^2)``, ``(N/rad)``, ``kg``."""
    return f"({unit})" if " " in unit or "/" in unit else unit


def cf_unit(unit: str) -> str:
    """A model's unit as CF (udunits) writes it: the metadata's dimensionless ``-`` (or nothing) is ``1``."""
    return "1" if unit in ("-", "") else unit


def quotient_unit(num: str, den: str) -> str:
    """The unit of ``num`` per ``den`` (a sensitivity's: the state's per the design variable's), e.g.
    ``rad/kg``, ``(rad/s)/(N/rad)``; dimensionless as ``1``."""
    num, den = cf_unit(num), cf_unit(den)
    if den == "1":
        return num
    return f"({num})/({den})" if " " in den or "/" in den else f"{num}/{den}"
