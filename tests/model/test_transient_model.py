"""The model with tyre relaxation and load-sensitive cornering stiffness (issue 15.5): DDM against complex step,
its limits and the direction of its two effects."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import sympy as sp

import fwsens
from fwsens.analysis.standards import fmvss126
from fwsens.model.inputs import SineWithDwell, StepSteer
from tests.model.test_shipped_models import T, complex_step

NAME = "bicycle_transient"


@pytest.fixture(scope="module")
def transient():
    return fwsens.load_model(NAME)


@pytest.fixture(scope="module")
def rhs():
    spec = importlib.import_module(f"codegen.models.{NAME}").build()
    args = [q.symbol for q in spec.states + spec.design_variables + spec.inputs + spec.fixed]
    return sp.lambdify(args, list(spec.rhs), "numpy")


@pytest.mark.parametrize("seed", [0, 1])
def test_ddm_vs_complex_step(transient, rhs, seed):
    rng = np.random.default_rng(seed)
    nominal = np.array([transient.nominal[n] for n in transient.parameter_names])
    b = nominal * rng.uniform(0.85, 1.15, nominal.shape)
    speed = float(rng.uniform(30, 110))
    steer = StepSteer(steering_wheel_deg=float(rng.uniform(20, 60)), ratio=15)
    ddm = fwsens.simulate(transient, b, speed_kmh=speed, steer=steer, t=T, method="cvodes")
    for j, name in enumerate(transient.parameter_names):
        cs = complex_step(rhs, b, j, speed / 3.6, steer.front_wheel_rad, n_z=transient.n_z)
        e = np.abs(ddm.sensitivities[:, :, j] - cs) / (1e-10 + 1e-8 * np.maximum.accumulate(np.abs(cs), axis=0))
        assert e.max() < 5, (name, e.max())


def test_without_load_sensitivity_its_steady_state_is_the_linear_models(transient):
    for speed in (30, 60, 100):
        a = fwsens.simulate(transient, {"k_s": 0.0}, speed_kmh=speed, steer=StepSteer(), t=12.0, method="cvodes",
                            rtol=1e-10, atol=1e-12)
        b = fwsens.simulate("bicycle_fws", speed_kmh=speed, steer=StepSteer(), t=12.0, method="exact")
        np.testing.assert_allclose(a.states[-1, :2], b.states[-1], rtol=1e-7)
        # and the lagged slip angles end at the kinematic ones
        beta, r = a.states[-1, :2]
        V = speed / 3.6
        assert a.states[-1, 2] == pytest.approx(beta + 1.01 * r / V - StepSteer().front_wheel_rad, rel=1e-6)


def test_more_front_roll_stiffness_means_more_understeer(transient):
    steer = StepSteer(steering_wheel_deg=15, ratio=15)  # 1 deg at the wheels: 0.3 g at 80 km/h
    r = {e: fwsens.simulate(transient, {"e_f": e}, speed_kmh=80, steer=steer, t=8.0, method="cvodes").states[-1, 1]
         for e in (0.2, 0.8)}
    assert r[0.8] < r[0.2]


def test_a_longer_relaxation_length_delays_the_yaw_response(transient):
    early = {s: fwsens.simulate(transient, {"sigma_f": s, "sigma_r": s}, speed_kmh=80, steer=StepSteer(), t=0.1,
                                method="cvodes").states[-1, 1] for s in (0.2, 1.0)}
    assert 0 < early[1.0] < early[0.2]


def test_it_runs_through_the_standards_and_the_validity_check(transient):
    from fwsens.analysis import validity

    res = fwsens.simulate(transient, speed_kmh=80, steer=SineWithDwell(30, 16), t=4.0, method="cvodes")
    rated = fmvss126(res)
    assert set(rated.verdicts) == {"yaw_rate_ratio_1s", "yaw_rate_ratio_1_75s", "lateral_displacement"}
    assert {e.output for e in validity.excursions(res)} <= {"slip_f", "slip_r", "a_y", "transfer_f", "transfer_r"}
    # the study's 4 deg step corners at ~1 g: beyond the range of the load-transfer law, and flagged
    hard = fwsens.simulate(transient, speed_kmh=80, steer=StepSteer(), t=0.5, method="cvodes")
    assert "transfer_r" in {e.output for e in validity.excursions(hard)}
