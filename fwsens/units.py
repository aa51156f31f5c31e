"""Unit conversions at the edges (CLI, config, figure axes). SI everywhere inside."""

import math

KMH = 1.0 / 3.6  # m/s per km/h
DEG = math.pi / 180.0  # rad per degree


def kmh_to_ms(v_kmh: float) -> float:
    return v_kmh * KMH


def ms_to_kmh(v_ms: float) -> float:
    return v_ms / KMH


def deg_to_rad(x: float) -> float:
    return x * DEG


def rad_to_deg(x: float) -> float:
    return x / DEG
