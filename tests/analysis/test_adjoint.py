"""Adjoint gradients against DDM (compiled exact backend and the numpy reference) and finite differences."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.analysis import adjoint as ad
from fwsens.model.inputs import StepSteer, Tabulated

STEER = StepSteer()
W_R = np.diag([0.0, 1.0])


def test_integral_of_r_squared_against_compiled_ddm(model):
    sys = ad.from_model(model, None, 80)
    res = ad.adjoint_gradient(sys, ad.Objective(W_R, np.zeros(2)), STEER, 3.0, 300)
    fine = fwsens.simulate(model, speed_kmh=80, steer=STEER, t=np.linspace(0, 3, 30001), method="exact")
    r = fine.state("r")
    want = np.trapezoid(2 * r[:, None] * fine.sensitivities[:, 1, :], fine.t, axis=0)
    # trapezoid on 1e-4 s steps: relative error ~ (1e-4)^2 |d2/dt2| ~ 1e-7 of the largest entry
    np.testing.assert_allclose(res.gradient, want, rtol=1e-6, atol=1e-7 * np.abs(want).max())
    assert res.value == pytest.approx(np.trapezoid(r**2, fine.t), rel=1e-8)
    assert res.checkpoints == 1 + 300 // 18


def test_final_side_slip_against_compiled_ddm(model):
    sys = ad.from_model(model, None, 60)
    res = ad.adjoint_gradient(sys, ad.Objective(np.zeros((2, 2)), np.array([1.0, 0.0])), STEER, 3.0, 300)
    ex = fwsens.simulate(model, speed_kmh=60, steer=STEER, method="exact")
    np.testing.assert_allclose(res.gradient, ex.sensitivities[-1, 0, :], rtol=1e-10,
                               atol=1e-12 * np.abs(ex.sensitivities[-1, 0]).max())
    assert res.value == pytest.approx(ex.states[-1, 0], rel=1e-12)


def test_tracking_error_against_finite_differences(model, nominal):
    ref = (np.array([0.0, 0.5, 3.0]), np.array([[0.0, 0.0], [0.0, 0.3], [0.0, 0.3]]))  # reference yaw rate
    obj = ad.Objective(W_R, np.zeros(2), ref)
    steer = Tabulated([0.0, 0.5], [0.0, 0.06])
    res = ad.adjoint_gradient(ad.from_model(model, nominal, 80), obj, steer, 3.0, 300)
    for j in range(6):
        h = 1e-5 * nominal[j]
        bp, bm = nominal.copy(), nominal.copy()
        bp[j] += h
        bm[j] -= h
        Jp = ad.adjoint_gradient(ad.from_model(model, bp, 80), obj, steer, 3.0, 300).value
        Jm = ad.adjoint_gradient(ad.from_model(model, bm, 80), obj, steer, 3.0, 300).value
        assert (Jp - Jm) / (2 * h) == pytest.approx(res.gradient[j], rel=1e-6, abs=1e-9 * abs(res.value) / nominal[j])


@pytest.mark.parametrize("n_b", [6, 20, 100])
def test_adjoint_equals_ddm_for_synthetic_systems(n_b):
    sys = ad.synthetic(n_b, seed=n_b)
    obj = ad.Objective(np.diag([1.0, 0.5]), np.array([0.3, -1.0]))
    a = ad.adjoint_gradient(sys, obj, STEER, 2.0, 200).gradient
    d = ad.ddm_gradient(sys, obj, STEER, 2.0, 200)
    np.testing.assert_allclose(a, d, rtol=1e-9, atol=1e-12 * np.abs(d).max())


def test_nonlinear_model_refused():
    with pytest.raises(ValueError, match="needs a linear model"):
        ad.from_model(fwsens.load_model("bicycle_nonlinear"), None, 80)


# ---- breakpoints off the grid (issue 15.3) -------------------------------------------------------

def test_step_off_the_grid_is_refused_with_a_grid_that_works(model):
    sys = ad.from_model(model, None, 80)
    obj = ad.Objective(W_R, np.zeros(2))
    steer = StepSteer(t0=0.503)
    with pytest.raises(ValueError) as err:
        ad.adjoint_gradient(sys, obj, steer, 3.0, 300)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("steer breakpoint t = 0.503 s is not on the grid of n_steps = 300")
    n = int(msg.split("e.g. n_steps = ")[1].rstrip(")"))
    assert n == 3000  # 0.503 s = 503 steps of 1 ms: the first grid from 300 steps on through it
    # the suggested grid works, and is right: the adjoint equals DDM of the compiled exact backend there
    res = ad.adjoint_gradient(sys, obj, steer, 3.0, n)
    fine = fwsens.simulate(model, speed_kmh=80, steer=steer, t=np.linspace(0, 3, 30001), method="exact")
    want = np.trapezoid(2 * fine.state("r")[:, None] * fine.sensitivities[:, 1, :], fine.t, axis=0)
    np.testing.assert_allclose(res.gradient, want, rtol=1e-6, atol=1e-7 * np.abs(want).max())


def test_the_error_the_check_prevents_is_real(model):
    """Off the grid, the smeared step gives a gradient wrong far beyond the quadrature's 1e-6 (why we refuse)."""
    sys = ad.from_model(model, None, 80)
    obj = ad.Objective(W_R, np.zeros(2))
    on = ad.adjoint_gradient(sys, obj, StepSteer(t0=0.503), 3.0, 3000).gradient
    steer = StepSteer(t0=0.503)
    ad.check_breakpoints_on_grid(steer, obj, 3.0, 3000)  # passes
    import unittest.mock as mock
    with mock.patch.object(ad, "check_breakpoints_on_grid"):
        off = ad.adjoint_gradient(sys, obj, steer, 3.0, 300).gradient
    assert np.abs(off - on).max() > 1e-5 * np.abs(on).max()


def test_reference_times_off_the_grid_are_refused(model):
    ref = (np.array([0.0, 0.55, 3.0]), np.array([[0.0, 0.0], [0.0, 0.3], [0.0, 0.3]]))
    obj = ad.Objective(W_R, np.zeros(2), ref)
    with pytest.raises(ValueError, match=r"^reference breakpoint t = 0\.55 s is not on the grid of n_steps = 12 .*"
                                         r"e\.g\. n_steps = 60\)$"):
        ad.ddm_gradient(ad.from_model(model, None, 80), obj, STEER, 3.0, 12)
