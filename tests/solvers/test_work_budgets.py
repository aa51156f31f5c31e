"""Work budgets of the backends, beside their accuracy (scipy's ``nfev < N`` habit).

A change that keeps the answers but makes an integrator work harder (a looser
local error test, a lost restart, a Jacobian that stopped being used) fails here,
without timing anything. Budgets are the counts measured when this file was
written (CVODES 6.4, scipy 1.x, study car) plus 25% for platform-dependent
rounding in the step-size controller; the delivered error must stay within the
backend tests' bound (normalised error below 5) at the same time. (A 10x tighter local
error test, ``local_safety=0.01``, raises cvodes' steps at 80 km/h from 303 to 416: over budget.)
"""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.model.inputs import SineWithDwell, StepSteer
from fwsens.solvers import cvodes

RTOL, ATOL = 1e-8, 1e-10
MARGIN = 1.25
STEP = StepSteer(steering_wheel_deg=60, ratio=15)
DWELL = SineWithDwell(amplitude_deg=90, ratio=16)
MANEUVERS = {"step": (STEP, 3.0), "dwell": (DWELL, 5.0)}

# (manoeuvre, method, options, speed km/h): measured (steps, rhs_evals); steps None where not reported
MEASURED = {
    ("step", "cvodes", "fixedpoint", 20): (418, 648),
    ("step", "cvodes", "fixedpoint", 80): (303, 440),
    ("step", "cvodes", "fixedpoint", 140): (180, 266),
    ("step", "cvodes", "newton", 20): (180, 221),
    ("step", "cvodes", "newton", 80): (143, 183),
    ("step", "cvodes", "newton", 140): (110, 128),
    ("step", "cvodes-sens", "fixedpoint", 20): (956, 1210),
    ("step", "cvodes-sens", "fixedpoint", 80): (247, 372),
    ("step", "cvodes-sens", "newton", 80): (161, 202),
    ("step", "lsoda", None, 20): (None, 329),
    ("step", "lsoda", None, 80): (None, 297),
    ("step", "lsoda", None, 140): (None, 277),
    ("step", "vode-adams", None, 20): (None, 650),
    ("step", "vode-adams", None, 80): (None, 440),
    ("step", "vode-adams", None, 140): (None, 267),
    ("dwell", "cvodes", "fixedpoint", 20): (688, 1021),
    ("dwell", "cvodes", "fixedpoint", 80): (485, 749),
    ("dwell", "cvodes", "newton", 80): (362, 462),
    ("dwell", "cvodes-sens", "fixedpoint", 80): (569, 818),
    ("dwell", "lsoda", None, 80): (None, 768),
    ("dwell", "vode-adams", None, 80): (None, 756),
}


@pytest.fixture(scope="module")
def reference():
    cache: dict[tuple[str, int], fwsens.Result] = {}

    def get(maneuver: str, speed: int) -> fwsens.Result:
        if (maneuver, speed) not in cache:
            steer, t = MANEUVERS[maneuver]
            cache[maneuver, speed] = fwsens.simulate("bicycle_fws", speed_kmh=speed, steer=steer, t=t,
                                                     method="exact")
        return cache[maneuver, speed]

    return get


@pytest.mark.parametrize(("maneuver", "method", "nonlinear", "speed"), list(MEASURED))
def test_work_within_budget_at_delivered_accuracy(reference, maneuver, method, nonlinear, speed):
    if method.startswith("cvodes") and not cvodes.available():
        pytest.skip("CVODES not built")
    steer, t = MANEUVERS[maneuver]
    options = {"nonlinear": nonlinear} if nonlinear else {}
    res = fwsens.simulate("bicycle_fws", speed_kmh=speed, steer=steer, t=t, method=method, rtol=RTOL, atol=ATOL,
                          **options)
    steps, rhs = MEASURED[maneuver, method, nonlinear, speed]
    assert res.stats["rhs_evals"] <= MARGIN * rhs, res.stats
    if steps is not None:
        assert res.stats["steps"] <= MARGIN * steps, res.stats
    ref = reference(maneuver, speed).coupled
    # kinks and jumps (sine with dwell): error relative to each component's largest magnitude
    scale = np.abs(ref) if maneuver == "step" else np.abs(ref).max(axis=0)
    e = np.abs(res.coupled - ref) / (ATOL + RTOL * scale)
    assert e.max() < 5, e.max()


def test_exact_uses_one_propagator_per_distinct_step():
    steer, t = MANEUVERS["dwell"]
    res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=steer, t=t, method="exact")
    # the sine is sampled every 2e-5 s (about 10^5 steps over its 1.9 s) but the grid has only a handful of
    # distinct step lengths (measured 7): one matrix exponential each, not one per step
    assert res.stats["propagators"] <= 8, res.stats
    assert res.stats["steps"] > 1000 * res.stats["propagators"], res.stats
