"""fwsens.analysis.roots.brentq is scipy.optimize.brentq to the last bit: the same points evaluated, the same root, the
same errors (scipy stays a dependency; the port only saves importing scipy.optimize)."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq as scipy_brentq

from fwsens.analysis.roots import RTOL, XTOL, brentq

EPS = sys.float_info.epsilon
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
# tolerances from a ulp to coarse, scipy's defaults among them
xtols = st.one_of(st.just(XTOL), st.just(1e-13), st.just(1e-14), st.floats(1e-300, 1.0))
rtols = st.one_of(st.just(RTOL), st.floats(RTOL, 0.1))
maxiters = st.one_of(st.just(100), st.integers(0, 120))
SETTINGS = settings(max_examples=300, deadline=None, derandomize=True, database=None)


def outcome(solver, f, a, b, **kw):
    """(root as hex, or the error's type and message; the points f was called at, in order)."""
    points: list[float] = []

    def g(x):
        points.append(x)
        return f(x)

    try:
        root = solver(g, a, b, **kw)
    except (ValueError, RuntimeError) as exc:
        return (type(exc), str(exc)), points
    assert type(root) is float
    return root.hex(), points


def assert_same(f, a, b, **kw):
    ours = outcome(brentq, f, a, b, **kw)
    theirs = outcome(scipy_brentq, f, a, b, **kw)
    assert ours == theirs
    return ours


def bracket(root: float, left: float, right: float) -> tuple[float, float]:
    return root - left, root + right


widths = st.floats(1e-6, 10.0)


@SETTINGS
@given(roots=st.lists(finite, min_size=1, max_size=5), scale=st.floats(-1e3, 1e3).filter(lambda s: s != 0),
       pick=st.integers(0, 4), left=widths, right=widths, xtol=xtols, rtol=rtols, maxiter=maxiters)
def test_polynomials(roots, scale, pick, left, right, xtol, rtol, maxiter):
    def f(x):
        p = scale
        for r in roots:
            p *= x - r
        return p

    a, b = bracket(roots[pick % len(roots)], left, right)
    assert_same(f, a, b, xtol=xtol, rtol=rtol, maxiter=maxiter)


@SETTINGS
@given(amp=st.floats(1e-6, 1e6), w=st.floats(0.01, 100.0), phase=st.floats(-4, 4), offset=st.floats(-0.99, 0.99),
       a=finite, width=st.floats(1e-3, 100.0), xtol=xtols, rtol=rtols, maxiter=maxiters)
def test_sines(amp, w, phase, offset, a, width, xtol, rtol, maxiter):
    def f(x):
        return amp * (math.sin(w * x + phase) + offset)

    assert_same(f, a, a + width, xtol=xtol, rtol=rtol, maxiter=maxiter)


@SETTINGS
@given(root=finite, k=st.floats(1.0, 1e12), kind=st.sampled_from(["tanh", "cube", "exp", "step", "atan"]),
       left=widths, right=widths, xtol=xtols, rtol=rtols)
def test_steep_and_flat_functions(root, k, kind, left, right, xtol, rtol):
    """Steep fronts (the interpolation overshoots and bisection takes over), flat roots, a jump."""
    f = {"tanh": lambda x: math.tanh(k * (x - root)),
         "cube": lambda x: (x - root) ** 3,
         "exp": lambda x: math.expm1(min(k * (x - root), 700.0)),
         "step": lambda x: -1.0 if x < root else 2.0,
         "atan": lambda x: math.atan(k * (x - root)) + 1e-3}[kind]
    a, b = bracket(root, left, right)
    assert_same(f, a, b, xtol=xtol, rtol=rtol)


@pytest.mark.parametrize("end", ["a", "b"])
@SETTINGS
@given(root=finite, width=widths, xtol=xtols)
def test_root_at_an_end(end, root, width, xtol):
    a, b = (root, root + width) if end == "a" else (root - width, root)
    outcome_ = assert_same(lambda x: x - root, a, b, xtol=xtol)
    assert outcome_ == ((a if end == "a" else b).hex(), [a, b])


@SETTINGS
@given(x=st.floats(-1e300, 1e300), ulps=st.integers(1, 8), xtol=st.floats(1e-320, 1e-10), rtol=rtols)
def test_tiny_brackets(x, ulps, xtol, rtol):
    """A bracket a few ulps wide: the step is delta, not the interpolated one."""
    a = x
    b = a
    for _ in range(ulps):
        b = math.nextafter(b, math.inf)
    mid = a + (b - a) / 2
    assert_same(lambda u: u - mid, a, b, xtol=xtol, rtol=rtol)


@SETTINGS
@given(c=finite, width=widths, same_sign=st.floats(0.1, 10.0))
def test_no_sign_change(c, width, same_sign):
    ours = assert_same(lambda x: same_sign + (x - c) ** 2, c - width, c + width)
    assert ours[0] == (ValueError, "f(a) and f(b) must have different signs") and len(ours[1]) == 2


@pytest.mark.parametrize("fa, fb", [
    (-0.0, -1.0), (0.0, 1.0), (1.0, -0.0), (-1.0, 0.0),  # a root at an end is checked before the signs
    (1e-200, 1e-200), (-1e-200, -1e-200), (1e-200, -1e-200),  # signs by signbit: the product underflows
    (math.inf, -1.0), (math.inf, 1.0), (-math.inf, math.inf), (5e-324, -5e-324),
])
def test_end_values(fa, fb):
    assert_same(lambda x: fa if x == 0.0 else (fb if x == 1.0 else x - 0.5), 0.0, 1.0)


@pytest.mark.parametrize("xtol", [1 - RTOL, math.nextafter(1 - RTOL, 0), 1.0])
def test_tolerance_at_half_the_bracket(xtol):
    """delta = (xtol + rtol |x|) / 2 equal to half the bracket exactly: not converged yet (scipy's ``<``)."""
    ours = assert_same(lambda x: -1.0 if x < 0.3 else 1.0, 0.0, 1.0, xtol=xtol, rtol=RTOL)
    assert len(ours[1]) == (2 if xtol == 1.0 else 3)


def test_no_convergence_after_maxiter():
    ours = assert_same(lambda x: (x - 1e-9) ** 3, -1.0, 2.0, maxiter=100)
    assert ours[0] == (RuntimeError, "Failed to converge after 100 iterations.") and len(ours[1]) == 102
    ours = assert_same(lambda x: x - 0.3, 0.0, 1.0, maxiter=0)
    assert ours[0] == (RuntimeError, "Failed to converge after 0 iterations.")


@pytest.mark.parametrize("at", [0, 1, 5])
def test_nan_is_refused_where_it_appears(at):
    def nan_after(n):
        """cos x for the first n calls, NaN after (a fresh count for each solver)."""
        calls = []

        def f(x):
            calls.append(x)
            return math.nan if len(calls) > n else math.cos(x)
        return f

    ours, theirs = outcome(brentq, nan_after(at), 1.0, 2.0), outcome(scipy_brentq, nan_after(at), 1.0, 2.0)
    assert ours == theirs
    assert ours[0][0] is ValueError and ours[0][1].endswith("is NaN; solver cannot continue.")
    assert len(ours[1]) == at + 1


def test_numpy_values_and_infinities():
    """What the callers pass and return: numpy scalars, a bracket given in numpy floats; an infinite f."""
    t = np.linspace(0.0, 1.0, 11)
    assert_same(lambda u: np.float64(u) ** 2 - np.float64(0.5), t[3], t[9], xtol=1e-14)
    assert_same(lambda u: -math.inf if u < 0.3 else 1.0, 0.0, 1.0)
    assert_same(lambda u: math.inf if u > 0.7 else u - 0.5, 0.0, 1.0)


@pytest.mark.parametrize("kw, error", [
    ({"xtol": 0.0}, ValueError), ({"xtol": -1.0}, ValueError), ({"rtol": RTOL / 2}, ValueError),
    ({"maxiter": -1}, ValueError), ({"maxiter": 1.5}, TypeError), ({"maxiter": 2**31}, RuntimeError),
])
def test_invalid_options_are_refused_as_scipy_refuses_them(kw, error):
    with pytest.raises(error) as theirs:
        scipy_brentq(lambda x: x, -1.0, 1.0, **kw)
    with pytest.raises(error) as ours:
        brentq(lambda x: x, -1.0, 1.0, **kw)
    assert str(ours.value) == str(theirs.value)


def test_defaults_are_scipys():
    import inspect

    p = inspect.signature(scipy_brentq).parameters
    assert (XTOL, RTOL) == (p["xtol"].default, p["rtol"].default) and p["maxiter"].default == 100
    assert RTOL == 4 * EPS
