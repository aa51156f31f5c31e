"""fwsens.analysis.dense.HermiteSpline is scipy's CubicHermiteSpline(x, y, dydx, axis=0) bit for bit: its coefficients, its
values and derivatives at knots, between them, at the ends and beyond (scipy stays a dependency; the spline only
saves importing scipy.interpolate on the study's path)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicHermiteSpline

import fwsens
from fwsens.analysis.dense import HermiteSpline, dense_solution
from fwsens.model.inputs import SineSteer, StepSteer
from fwsens.units import kmh_to_ms

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True, database=None)


def assert_bits(ours, theirs) -> None:
    """Same shape, dtype and bytes: -0.0 is not 0.0, every NaN is the same NaN."""
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    assert (ours.shape, ours.dtype) == (theirs.shape, theirs.dtype)
    assert ours.tobytes() == theirs.tobytes()


def queries(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Every knot, midpoints, points a few ulps either side of the knots, random points, and beyond both ends."""
    span = x[-1] - x[0]
    return np.concatenate([
        x, (x[1:] + x[:-1]) / 2, np.nextafter(x, -np.inf), np.nextafter(x, np.inf),
        rng.uniform(x[0], x[-1], 50), [x[0] - 0.3 * span, x[-1] + 0.3 * span, x[0] - 1e-300, -0.0, 0.0, np.nan],
    ])


def random_data(seed: int, n: int, trailing: tuple[int, ...], spread: float):
    rng = np.random.default_rng(seed)
    # uneven steps over several decades, a start anywhere
    dx = 10.0 ** rng.uniform(-spread, spread, n - 1)
    x = rng.normal() * 10 + np.concatenate([[0.0], np.cumsum(dx)])
    y = rng.normal(size=(n, *trailing)) * 10.0 ** rng.uniform(-3, 3)
    dydx = rng.normal(size=(n, *trailing)) * 10.0 ** rng.uniform(-3, 3)
    if y.size > 3:
        y.flat[:2] = [0.0, -0.0]  # signed zeros through the arithmetic
        dydx.flat[1:3] = [-0.0, 0.0]
    return rng, x, y, dydx


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 40),
       trailing=st.sampled_from([(), (1,), (3,), (18,), (2, 3)]), spread=st.floats(0.0, 4.0))
def test_coefficients_and_values_are_scipys(seed, n, trailing, spread):
    rng, x, y, dydx = random_data(seed, n, trailing, spread)
    ours, theirs = HermiteSpline(x, y, dydx), CubicHermiteSpline(x, y, dydx, axis=0)
    assert_bits(ours.c, theirs.c)
    assert_bits(ours.x, theirs.x)
    q = queries(x, rng)
    for nu in range(5):
        assert_bits(ours(q, nu), theirs(q, nu))  # an array of times
        assert_bits(ours(q[:6].reshape(2, 3), nu), theirs(q[:6].reshape(2, 3), nu))  # any shape of times
    for xq in q[:: max(1, len(q) // 25)].tolist() + [float(x[0]), float(x[-1]), float("nan")]:
        for nu in range(5):  # one time, as a float and as a numpy scalar: the events' calls
            assert_bits(ours(xq, nu), theirs(xq, nu))
            assert_bits(ours(np.float64(xq), nu), theirs(np.float64(xq), nu))


@pytest.mark.parametrize("shape", [(2,), (5,), (301, 18), (7, 2, 3)])
def test_default_is_the_value(shape):
    rng, x, y, dydx = random_data(7, shape[0], shape[1:], 1.0)
    ours, theirs = HermiteSpline(x, y, dydx), CubicHermiteSpline(x, y, dydx, axis=0)
    q = queries(x, rng)
    assert_bits(ours(q), theirs(q))
    assert_bits(ours(float(q[3])), theirs(float(q[3])))


def test_it_interpolates():
    x = np.array([0.0, 1.0, 3.0])
    y, dydx = np.array([1.0, 2.0, 0.0]), np.array([0.0, -1.0, 4.0])
    s = HermiteSpline(x, y, dydx)
    assert s(x).tolist() == y.tolist() and s(x, 1).tolist() == dydx.tolist()


@pytest.mark.parametrize("x, y, dydx", [
    ([0.0, 1.0, 1.0], [0.0, 1.0, 2.0], [0.0, 0.0, 0.0]),  # not increasing
    ([1.0, 0.0], [0.0, 1.0], [0.0, 0.0]),
    ([0.0], [1.0], [0.0]),  # one point
    ([0.0, 1.0], [0.0, np.inf], [0.0, 0.0]),  # not finite
    ([0.0, 1.0], [0.0, 1.0], [np.nan, 0.0]),
    ([0.0, np.nan], [0.0, 1.0], [0.0, 0.0]),
    ([0.0, 1.0], [0.0, 1.0], [0.0, 0.0, 1.0]),  # shapes
    ([0.0, 1.0, 2.0], [0.0, 1.0], [0.0, 0.0]),
    ([[0.0, 1.0]], [[0.0, 1.0]], [[0.0, 0.0]]),
])
def test_refuses_what_scipy_refuses(x, y, dydx):
    with pytest.raises(ValueError) as theirs:
        CubicHermiteSpline(np.array(x), np.array(y), np.array(dydx), axis=0)
    with pytest.raises(ValueError) as ours:
        HermiteSpline(np.array(x), np.array(y), np.array(dydx))
    assert str(ours.value) == str(theirs.value)


def test_negative_derivative_order_is_refused():
    with pytest.raises(ValueError, match="cannot be negative"):
        HermiteSpline([0.0, 1.0], [0.0, 1.0], [0.0, 0.0])(0.5, -1)


@pytest.mark.parametrize("method", ["exact", "cvodes", "lsoda"])
def test_dense_solution_of_a_sine_is_scipys_spline(model, method):
    """A run that is not a step from rest: the dense solution is the Hermite spline through the samples and the
    kernel's RHS there, as scipy built it."""
    steer = SineSteer(amplitude_deg=30, frequency_hz=0.7, ratio=15)
    res = fwsens.simulate(model, speed_kmh=80, steer=steer, t=3.0, n_out=301, method=method)
    sol = dense_solution(res)
    assert not sol.exact
    V = kmh_to_ms(80)
    dy = np.array([model.rhs(tk, yk, res.params, V_mps=V, delta=steer(tk)) for tk, yk in zip(res.t, res.y)])
    ref = CubicHermiteSpline(res.t, res.y, dy, axis=0)
    for tk in [0.0, 0.0123, float(res.t[57]), 1.23456, 2.999, 3.0]:
        y, dydt = sol(tk)
        assert_bits(y, ref(tk))
        assert_bits(dydt, ref(tk, 1))
    assert sol.interpolant(res.t) is sol.interpolant(res.t)


def test_interpolant_of_the_exact_solution_is_scipys_spline(model):
    """A step from rest (closed form): the interpolant, the events' first guess, through the exact samples."""
    res = fwsens.simulate(model, speed_kmh=80, steer=StepSteer(), method="exact")
    sol = dense_solution(res)
    assert sol.exact
    y = sol.samples(res.t)
    aug = sol._aug
    n = aug.shape[0] - 1
    ref = CubicHermiteSpline(res.t, y, y @ aug[:n, :n].T + aug[:n, n], axis=0)
    spline = sol.interpolant(res.t)
    rng = np.random.default_rng(3)
    q = queries(res.t, rng)
    for nu in (0, 1):
        assert_bits(spline(q, nu), ref(q, nu))
        for tq in q[::17].tolist():
            assert_bits(spline(tq, nu), ref(tq, nu))
