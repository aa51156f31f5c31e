"""fwsens.analysis.dense: the solution of a run between its samples, to the accuracy the events need.

The contract, as tolerances against the exact solution of the integrated ODE (the ``exact`` backend at the
query times): a step from rest is the closed form to rounding at any time, before and after its samples are
propagated; any other run is a cubic Hermite interpolant through the samples and the kernel's RHS there,
fourth order in the output step, and off the exact solution by the solver's error plus that interpolation
error; event times located on the closed form are its roots to ~1e-12 s.
"""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.analysis import histories
from fwsens.analysis.dense import dense_solution
from fwsens.model.inputs import SineSteer, StepSteer
from fwsens.units import kmh_to_ms

SPEED = 80.0
#: Five whole cycles, longer than the 3 s runs: the input is smooth over every run (no kink at its end).
SINE = SineSteer(amplitude_deg=30, frequency_hz=0.7, ratio=15, cycles=5)
#: Query times between the samples (none on a knot of the output grids below).
QUERIES = np.sort(np.random.default_rng(1).uniform(0.001, 2.999, 200))


def exact_at(model, steer, times: np.ndarray) -> np.ndarray:
    """The exact solution of the coupled system at ``times`` (n, n_y)."""
    return fwsens.simulate(model, speed_kmh=SPEED, steer=steer, t=np.r_[0.0, times], method="exact").coupled[1:]


def rhs_at(model, res, steer, times: np.ndarray, y: np.ndarray) -> np.ndarray:
    V = kmh_to_ms(SPEED)
    return np.array([model.rhs(tk, yk, res.params, V_mps=V, delta=steer(tk)) for tk, yk in zip(times, y)])


def dense_values(sol, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pairs = [sol(float(tk)) for tk in times]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


@pytest.fixture(scope="module")
def sine_reference(model) -> np.ndarray:
    return exact_at(model, SINE, QUERIES)


# --- a step from rest: the closed form ------------------------------------------------------------------------


@pytest.mark.parametrize("propagated", [False, True], ids=["matrix-exponential", "taylor-from-sample"])
def test_step_from_rest_is_the_closed_form_at_any_time(model, propagated):
    """Both ways of evaluating it (a matrix exponential per time; the series from the nearest propagated sample,
    once ``samples`` ran, as the events do) agree with the exact backend to rounding, and ``y'`` is the RHS."""
    res = fwsens.simulate(model, speed_kmh=SPEED, steer=StepSteer(), method="exact")
    sol = dense_solution(res)
    assert sol.exact
    if propagated:
        np.testing.assert_allclose(sol.samples(res.t), res.coupled, rtol=1e-11, atol=1e-15)
    y, dy = dense_values(sol, QUERIES)
    ref = exact_at(model, StepSteer(), QUERIES)
    scale = np.abs(res.coupled).max(axis=0)
    assert (np.abs(y - ref) / scale).max() < 1e-12
    f = rhs_at(model, res, StepSteer(), QUERIES, ref)
    assert (np.abs(dy - f) / np.abs(f).max(axis=0)).max() < 1e-11


def test_interpolant_of_the_closed_form_is_a_close_first_guess(model):
    """The events' first guess: through the exact samples and the RHS there, within the fourth-order
    interpolation error of the 10 ms step between them."""
    res = fwsens.simulate(model, speed_kmh=SPEED, steer=StepSteer(), method="exact")
    sol = dense_solution(res)
    y = sol.samples(res.t)
    spline = sol.interpolant(res.t)
    f = rhs_at(model, res, StepSteer(), res.t, y)
    np.testing.assert_allclose(spline(res.t), y, rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(spline(res.t, 1), f, rtol=1e-12, atol=1e-14 * np.abs(f).max())
    ref = exact_at(model, StepSteer(), QUERIES)
    scale = np.abs(y).max(axis=0)
    err = np.abs(spline(QUERIES) - ref) / scale
    assert 1e-13 < err.max() < 1e-6  # an interpolant (not the closed form), and a close one
    assert spline(float(QUERIES[0])).shape == spline(float(QUERIES[0]), 1).shape == (y.shape[1],)  # one time


@pytest.mark.parametrize("component", ["beta", "dbeta_dI", "dbeta_dKf", "dr_dI"])
def test_zero_points_are_roots_of_the_closed_form(model, component):
    """Zero points located as the events locate them (root finding on the closed form, narrowed by the
    interpolant) are its roots to 1e-12 s: far inside the 10 ms samples and the interpolant's error."""
    res = fwsens.simulate(model, speed_kmh=SPEED, steer=StepSteer(), method="exact")
    sol = dense_solution(res)
    k = res.model.coupled_names.index(component)
    x = sol.samples(res.t)[:, k]
    spline = sol.interpolant(res.t)
    zeros = histories.zero_points(res.t, x, accuracy=1e-10 * np.abs(x).max(), dense=lambda u: float(sol(u)[0][k]),
                                  guess=lambda u: float(spline(u)[k]))
    assert zeros
    times = np.array([tz for tz, _ in zeros])
    ref = exact_at(model, StepSteer(), times)
    slope = rhs_at(model, res, StepSteer(), times, ref)[:, k]
    assert np.all(np.abs(ref[:, k]) <= 1e-12 * np.abs(slope) + 1e-14 * np.abs(x).max())


# --- any other run: the Hermite interpolant -------------------------------------------------------------------


def test_hermite_dense_solution_is_fourth_order_in_the_output_step(model, sine_reference):
    """On exact samples the error is the interpolation's alone: at least ~8x smaller per halved step
    (16x for a cubic; linear interpolation, or derivatives from the wrong sample, would give 4x or less)."""
    scale = np.abs(sine_reference).max(axis=0)
    errors = []
    for n_out in (76, 151, 301, 601):
        res = fwsens.simulate(model, speed_kmh=SPEED, steer=SINE, t=3.0, n_out=n_out, method="exact")
        sol = dense_solution(res)
        assert not sol.exact
        errors.append((np.abs(dense_values(sol, QUERIES)[0] - sine_reference) / scale).max())
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 8), ratios
    assert errors[-1] < 1e-7


@pytest.mark.parametrize("method", ["exact", "cvodes", "vode-adams"])
def test_hermite_dense_solution_is_the_run_between_its_samples(model, method, sine_reference):
    """Through the run's samples and the kernel's RHS there; between them off the exact solution by the
    interpolation error (that of the exact samples) plus the solver's, a few tolerances."""
    res = fwsens.simulate(model, speed_kmh=SPEED, steer=SINE, t=3.0, n_out=301, method=method)
    sol = dense_solution(res)
    assert not sol.exact
    y, dy = dense_values(sol, res.t)
    np.testing.assert_allclose(y, res.coupled, rtol=1e-15, atol=0)
    f = rhs_at(model, res, SINE, res.t, res.coupled)
    np.testing.assert_allclose(dy, f, rtol=1e-13, atol=1e-15 * np.abs(f).max())

    exact_run = fwsens.simulate(model, speed_kmh=SPEED, steer=SINE, t=3.0, n_out=301, method="exact")
    interpolation = np.abs(dense_values(dense_solution(exact_run), QUERIES)[0] - sine_reference)
    err = np.abs(dense_values(sol, QUERIES)[0] - sine_reference)
    e = (err - interpolation) / (res.atol + res.rtol * np.abs(sine_reference))
    assert e.max() < 10
    assert sol.interpolant(res.t) is sol.interpolant(res.t)  # the spline itself, built once


@pytest.mark.parametrize("steer", [StepSteer(), SINE], ids=["closed-form", "hermite"])
def test_times_outside_the_run_are_refused(model, steer):
    res = fwsens.simulate(model, speed_kmh=SPEED, steer=steer, t=3.0, method="exact")
    sol = dense_solution(res)
    sol(0.0), sol(3.0)
    for t in (-1e-9, 3.0 + 1e-9, float("nan")):
        with pytest.raises(ValueError, match=r"accepted \[0, 3\] s"):
            sol(t)
