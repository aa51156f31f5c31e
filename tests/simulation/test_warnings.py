"""What the API says when a run is computed as asked but is likely not what was meant (issue 26, conventions)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import fwsens
from fwsens.errors import FwsensWarning, TimeSpanWarning, UnstableRunWarning
from fwsens.model.inputs import StepSteer


def test_beyond_the_critical_speed_a_run_warns_with_its_growth_rate():
    """The study car with lf and lr swapped oversteers: its critical speed, from the closed form
    v_crit^2 = -2 K_f K_r L^2 / (m (K_r l_r - K_f l_f)) (two tyres per axle), separates quiet from warned runs."""
    model = fwsens.load_model("bicycle_fws")
    p = {**model.nominal, "lf": 1.65, "lr": 1.01}
    m, Kf, Kr, lf, lr = (p[k] for k in ("m", "Kf", "Kr", "lf", "lr"))
    L = lf + lr
    v_crit = np.sqrt(-2 * Kf * Kr * L**2 / (m * (Kr * lr - Kf * lf))) * 3.6  # km/h
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fwsens.simulate(model, p, speed_kmh=0.95 * v_crit, steer=StepSteer(), method="exact")
    with pytest.warns(UnstableRunWarning, match=r"unstable at .* km/h \(an eigenvalue of df/dz with real part \+"):
        res = fwsens.simulate(model, p, speed_kmh=1.05 * v_crit, steer=StepSteer(), method="exact")
    assert np.abs(res.states[-1]).max() > np.abs(res.states[len(res.t) // 2]).max()  # it does grow
    assert issubclass(UnstableRunWarning, FwsensWarning) and issubclass(FwsensWarning, UserWarning)


def test_a_two_element_tuple_of_times_is_not_taken_silently_for_a_span():
    with pytest.warns(TimeSpanWarning, match=r"outputs at these two times only; .* pass the end time \(t=2"):
        res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=(0, 2), method="exact")
    assert list(res.t) == [0.0, 2.0]  # still what was asked
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an array or an end time: no warning
        fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=np.array([0.0, 2.0]), method="exact")
        fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=2.0, method="exact")
