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
