"""Layer 4, analyses of results: events and rankings (:mod:`~fwsens.analysis.histories`: zero points, peaks, events,
rankings), equilibrium, linear systems, dynamics, metrics, test standards, frequency response, adjoint gradients,
validity, global sensitivity and distributed sweeps, one module each.

The names of :mod:`fwsens.analysis.histories` are re-exported here, where they were before the analyses
became a package (``from fwsens import analysis; analysis.rank(...)``).
"""

from fwsens.analysis.histories import (
    COUNT_SWING,
    CRITERIA,
    EVENT_DEFINITIONS,
    HUMP_EXCESS,
    SETTLING_BAND,
    VISIBLE,
    ZERO_FINAL,
    Event,
    Ranked,
    criterion_value,
    crossing_speed,
    events,
    extrema,
    is_zero_final,
    noise_floor,
    overshoot,
    peak,
    rank,
    rms,
    settling_time,
    zero_points,
)
from fwsens.simulation.results import normalized

__all__ = ["COUNT_SWING", "CRITERIA", "EVENT_DEFINITIONS", "HUMP_EXCESS", "SETTLING_BAND", "VISIBLE", "ZERO_FINAL",
           "Event", "Ranked",
           "criterion_value", "crossing_speed", "events", "extrema", "is_zero_final", "noise_floor", "normalized",
           "overshoot", "peak", "rank", "rms", "settling_time", "zero_points"]
