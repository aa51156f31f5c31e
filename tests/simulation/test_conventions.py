"""Conventions a scipy or xarray user brings (issue 26, item 5): the coupled vector's name, solve_ivp's t_span and
t_eval, the speed as keyword on Model and simulate, batch parameters by name."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import fwsens
from fwsens.model.inputs import SineSteer, StepSteer

STEER = SineSteer(30.0, ratio=15, frequency_hz=0.5, cycles=1)


@pytest.fixture(scope="module")
def model():
    return fwsens.load_model("bicycle_fws")


def test_the_coupled_vector_is_named_and_y_is_deprecated(model):
    res = fwsens.simulate(model, speed_kmh=80, steer=STEER, t=2.0, method="exact")
    assert res.coupled.shape == (len(res.t), model.n_y)
    np.testing.assert_array_equal(res.coupled[:, : model.n_z], res.states)
    with pytest.warns(FutureWarning, match=r"\.y is deprecated .* use \.coupled .* res\.states\.T for scipy"):
        y = res.y
    assert y is res.coupled  # the same array during the deprecation period
    batch = fwsens.simulate_batch(model, model.params_vector()[None, :], 80, STEER, 2.0, method="exact")
    assert batch.coupled.shape == (1, len(res.t), model.n_y)
    with pytest.warns(FutureWarning, match=r"\.y is deprecated"):
        assert batch.y is batch.coupled


def test_t_span_and_t_eval_as_in_solve_ivp(model):
    """The same outputs as the time grid given directly, and solve_ivp's meaning where the span does not start
    at 0 (the run starts at t_span[0] from z0)."""
    ref = fwsens.simulate(model, speed_kmh=80, steer=STEER, t=2.0, n_out=41, method="exact")
    span = fwsens.simulate(model, speed_kmh=80, steer=STEER, t_span=(0, 2), n_out=41, method="exact")
    np.testing.assert_array_equal(span.t, ref.t)
    np.testing.assert_array_equal(span.coupled, ref.coupled)
    ev = [0.0, 0.25, 1.0, 1.5]
    both = fwsens.simulate(model, speed_kmh=80, steer=STEER, t_span=(0, 2), t_eval=ev, method="exact")
    alone = fwsens.simulate(model, speed_kmh=80, steer=STEER, t_eval=ev, method="exact")
    direct = fwsens.simulate(model, speed_kmh=80, steer=STEER, t=np.array(ev), method="exact")
    np.testing.assert_array_equal(both.coupled, direct.coupled)
    np.testing.assert_array_equal(alone.coupled, direct.coupled)
    later = fwsens.simulate(model, speed_kmh=80, steer=STEER, t_span=(0.5, 2), n_out=4, method="exact")
    np.testing.assert_allclose(later.t, [0.5, 1.0, 1.5, 2.0])
    assert np.all(later.coupled[0] == 0.0)  # at rest at t_span[0], as z0 says
    for kwargs, match in [({"t": 2.0, "t_span": (0, 2)}, "give the output times one way"),
                          ({"t_span": (2, 1)}, r"t_span = \(2, 1\): accepted two finite times"),
                          ({"t_span": (0, 2, 3)}, "t_span"),
                          ({"t_span": (0, 2), "t_eval": [0.5, 1.0]}, r"accepted times from t_span\[0\]"),
                          ({"t_span": (0, 2), "t_eval": [0.0, 3.0]}, r"to t_span\[1\]")]:
        with pytest.raises(ValueError, match=match):
            fwsens.simulate(model, speed_kmh=80, steer=STEER, method="exact", **kwargs)


def test_a_two_element_list_is_warned_about_as_a_tuple_is(model):
    with pytest.warns(fwsens.errors.TimeSpanWarning):
        fwsens.simulate(model, speed_kmh=80, steer=STEER, t=[0, 2], method="exact")


def test_the_speed_keywords_are_the_same_on_model_and_simulate(model):
    kmh = fwsens.simulate(model, speed_kmh=72, steer=STEER, t=1.0, method="exact")
    mps = fwsens.simulate(model, V_mps=20.0, steer=STEER, t=1.0, method="exact")
    np.testing.assert_array_equal(kmh.coupled, mps.coupled)
    assert mps.speed_kmh == 72.0
    np.testing.assert_array_equal(model.A(speed_kmh=72), model.A(V_mps=20.0))
    for kwargs, word in [({"speed_kmh": 72, "V_mps": 20.0}, "both"), ({}, "neither")]:
        with pytest.raises(ValueError,
                           match=rf"give the speed once, as speed_kmh= \(km/h\) or V_mps= \(m/s\); got {word}"):
            fwsens.simulate(model, steer=STEER, **kwargs)
    with pytest.raises(ValueError, match=r"V_mps = -1.0 is out of range; accepted \(0, inf\) m/s"):
        fwsens.simulate(model, V_mps=-1.0, steer=STEER)
    for f in (model.A, model.B):
        with pytest.raises(ValueError, match=r"the speed is keyword-only, \w+\(speed_kmh=80\)"):
            f(80)


def test_batch_parameters_by_name(model):
    """A dict of columns (one value or N each) and a list of dicts give the rows of the equivalent array."""
    lf = [0.9, 1.0, 1.1]
    P = np.tile(model.params_vector(), (3, 1))
    P[:, 4] = lf
    P[:, 0] = 1400.0
    ref = fwsens.simulate_batch(model, P, 80, STEER, 1.0, method="exact")
    by_columns = fwsens.simulate_batch(model, {"lf": lf, "m": 1400.0}, 80, STEER, 1.0, method="exact")
    by_rows = fwsens.simulate_batch(model, [{"lf": v, "m": 1400.0} for v in lf], 80, STEER, 1.0, method="exact")
    for got in (by_columns, by_rows):
        np.testing.assert_array_equal(got.params, P)
        np.testing.assert_array_equal(got.coupled, ref.coupled)
    one = fwsens.simulate_batch(model, {"lf": 1.2}, [60, 80], STEER, 1.0, method="exact")  # one vehicle, 2 speeds
    assert one.params.shape == (2, model.n_b) and np.all(one.params[:, 4] == 1.2)
    np.testing.assert_array_equal(one.coupled[1], fwsens.simulate(model, {"lf": 1.2}, speed_kmh=80, steer=STEER,
                                                                  t=1.0, method="exact").coupled)
    for params, match in [({"lf": [1, 2], "m": [1, 2, 3]}, "columns of 2 and 3 values"),
                          ({"q": 1.0}, r"unknown design variable\(s\) \['q'\]"),
                          ([{"lf": 1.0}, {"q": 2.0}], r"params\[1\]: unknown design variable\(s\) \['q'\]"),
                          ([{"lf": 1.0}, {"lf": -2.0}], r"params\[1, 4\] \(lf\) = -2.0 is out of range")]:
        with pytest.raises(ValueError, match=match):
            fwsens.simulate_batch(model, params, 80, STEER, 1.0, method="exact")


def test_no_warning_for_an_ordinary_run(model):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), t_span=(0, 3), t_eval=np.linspace(0, 3, 7))
