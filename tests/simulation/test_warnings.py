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
    with pytest.warns(TimeSpanWarning,
                      match=r"outputs at these two times only; .* pass t_span=\(0, 2\) .* the end time \(t=2"):
        res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=(0, 2), method="exact")
    assert list(res.t) == [0.0, 2.0]  # still what was asked
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an array or an end time: no warning
        fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=np.array([0.0, 2.0]), method="exact")
        fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=2.0, method="exact")


@pytest.mark.parametrize(("values", "match"), [
    ({"lf": 120.0}, r"lf = 120 m is far above a length of any road vehicle"),  # centimetres typed as metres
    ({"m": 0.01}, r"m = 0.01 kg is far below a mass of any road vehicle"),  # 10 g
    ({"I": 2.1e9}, r"I = 2.1e\+09 kg m\^2 is far above a moment of inertia"),
])
def test_values_no_road_vehicle_has_are_accepted_with_a_warning(values, match):
    with pytest.warns(fwsens.errors.ImplausibleValueWarning, match=match):
        res = fwsens.simulate("bicycle_fws", values, speed_kmh=20, steer=StepSteer(), t=0.5, method="exact")
    assert res.params == {**res.model.nominal, **values}  # computed as asked


def test_every_shipped_preset_and_nominal_vehicle_is_plausible():
    from fwsens.app.io.config import load_presets

    for name in fwsens.available_models():
        model = fwsens.load_model(name)
        assert model.implausible() == [], name
        for preset in load_presets():
            values = {k: v for k, v in load_presets()[preset].items() if k in model.parameter_names}
            assert model.implausible(values) == [], (name, preset)


def test_a_batch_names_the_first_implausible_row_and_counts_them():
    model = fwsens.load_model("bicycle_fws")
    P = np.tile(model.params_vector(), (4, 1))
    P[2, 4] = P[3, 5] = 150.0
    with pytest.warns(fwsens.errors.ImplausibleValueWarning, match=r"lf = 150 m .* \(row 2 of params; 2 of 4 rows"):
        fwsens.simulate_batch(model, P, 60, StepSteer(), 0.5, method="exact")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fwsens.simulate_batch(model, P[:2], 60, StepSteer(), 0.5, method="exact")


def test_a_neutral_mode_is_not_growth():
    """A coasting car's speed (or a heading) is a neutral mode: df/dz has an eigenvalue 0, which the eigensolver
    returns as + or - a rounding of A's size. That is no instability; a real part beyond the rounding is."""
    from types import SimpleNamespace

    from fwsens.simulation import core

    theta = 0.3
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])

    def request(eigenvalues):
        A = R @ np.diag(eigenvalues) @ R.T * 37.0  # not diagonal: eigvals rounds
        model = SimpleNamespace(name="m", n_z=2, A=lambda b, V_mps, z: A)
        return SimpleNamespace(model=model, problem=SimpleNamespace(b=None, c=np.array([20.0]), y0=np.zeros(2)),
                               speeds_kmh=np.array([72.0]))

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        core._warn_if_unstable(request([0.0, -2.0]))
    with pytest.warns(UnstableRunWarning, match=r"real part \+3.7e-0?6"):
        core._warn_if_unstable(request([1e-7, -2.0]))


def test_one_growth_rule_for_the_warning_and_the_global_sensitivity_samples(model, nominal):
    """growth_rates decides both: UnstableRunWarning and global_sensitivity.unstable_samples (which counted a
    neutral mode, real part exactly 0 up to rounding, as unstable: a coasting car's every sample)."""
    from fwsens.analysis.global_sensitivity import unstable_samples
    from fwsens.simulation.core import growth_rates

    theta = 0.3
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    stack = np.array([R @ np.diag(e) @ R.T * 37.0 for e in ([0.0, -2.0], [1e-7, -2.0], [-1.0, -2.0])])
    rates = growth_rates(stack)
    assert rates[0] == 0.0 and rates[2] == 0.0 and rates[1] == pytest.approx(3.7e-6, rel=1e-6)
    # a matrix that is not finite has no rate (its run fails in the integrator, which says where), beside others
    assert growth_rates(np.array([stack[1], np.full((2, 2), np.nan)])).tolist() == [rates[1], 0.0]
    # the study's car: stable at 60 and 120 km/h; an oversteering variant (Kr halved) is stable at 60, grows at 120
    oversteer = nominal.copy()
    oversteer[list(model.parameter_names).index("Kr")] *= 0.5
    P = np.array([nominal, oversteer])
    assert unstable_samples(model, P, 60.0).tolist() == [False, False]
    A = np.array([model.A(b, speed_kmh=120.0) for b in P])
    assert unstable_samples(model, P, 120.0).tolist() == (growth_rates(A) > 0).tolist() == [False, True]
