"""Brent's root finder, bit for bit the one of :func:`scipy.optimize.brentq`.

Why a port: the study locates its events (zero points, peaks, settling, the side-slip
zero speed) with ``brentq``, and importing :mod:`scipy.optimize` for it alone cost
0.68-0.71 s of CPU (``time.process_time()`` around ``import scipy.optimize`` after numpy,
fresh interpreters, 3 runs, ``OPENBLAS_NUM_THREADS=1``), on the critical path of ``fwsens
study``: every module of the study imported it. The method itself is forty lines.

What "the same" means: :func:`brentq` here is a statement-by-statement translation of
scipy's C routine (``scipy/optimize/Zeros/brentq.c``, Charles Harris; BSD licensed; as in
scipy 1.17, which tests for a root at an end before the signs) and of the checks of its
Python wrapper (``scipy/optimize/_zeros_py.py``): the same floating-point operations in
the same order on IEEE doubles, so for the same ``f``, bracket and tolerances it
evaluates ``f`` at the same points, as many times, and returns the same root to the last
bit; it raises the same errors (no sign change, no convergence within ``maxiter``, ``f``
returning NaN, invalid options). ``tests/test_roots.py`` pins this against scipy itself
(exact equality of the root and of the sequence of points evaluated, on generated
polynomials, sines, steep and flat functions, roots at the ends, brackets a few ulps
wide, tolerances from 1e-300 to 1), so a scipy release that changes its method fails there.

Examples
--------
>>> from fwsens.analysis.roots import brentq
>>> brentq(lambda x: x**2 - 1, 0.0, 2.0)
1.0
>>> brentq(lambda x: x - 3.0, 0.0, 1.0)
Traceback (most recent call last):
...
ValueError: f(a) and f(b) must have different signs
"""

from __future__ import annotations

import math
import operator
import sys
from collections.abc import Callable
from typing import SupportsFloat, SupportsIndex

#: scipy's defaults (``scipy.optimize._zeros_py``): absolute and relative tolerance, iterations.
XTOL = 2e-12
RTOL = 4 * sys.float_info.epsilon
MAXITER = 100

_INT_MAX = 2**31 - 1  # maxiter is a C int in scipy


def brentq(f: Callable[[float], SupportsFloat], a: SupportsFloat, b: SupportsFloat, *, xtol: float = XTOL,
           rtol: float = RTOL, maxiter: SupportsIndex = MAXITER) -> float:
    """A root of ``f`` in ``[a, b]`` (``f(a)`` and ``f(b)`` of opposite signs) by Brent's method.

    The same method, arguments and results as :func:`scipy.optimize.brentq` (without its
    ``args``, ``full_output`` and ``disp``): the root ``x0`` with ``|x0 - root| <= xtol +
    rtol |x0|`` (up to rounding of ``f``), after the same evaluations of ``f``.

    Parameters
    ----------
    f
        Continuous on ``[a, b]``, called with a Python float, returning something ``float()`` takes.
    a, b
        The bracket (either order).
    xtol, rtol
        Absolute (> 0) and relative (at least ``4 eps``) tolerance of the root.
    maxiter
        Iterations before giving up.

    Returns
    -------
    float
        The root; ``a`` or ``b`` itself if ``f`` is zero there.

    Raises
    ------
    ValueError
        ``f(a)`` and ``f(b)`` have the same sign; ``f`` returned NaN; ``xtol <= 0``, ``rtol < 4 eps``
        or ``maxiter < 0``.
    RuntimeError
        No convergence within ``maxiter`` iterations; ``maxiter`` beyond a C int.

    Examples
    --------
    >>> import math
    >>> from fwsens.analysis.roots import brentq
    >>> x = brentq(math.cos, 1.0, 2.0, xtol=1e-15)
    >>> abs(x - math.pi / 2) < 1e-15
    True
    """
    # the checks of scipy's brentq (Python), then of its C entry point, in that order
    maxiter = operator.index(maxiter)
    if xtol <= 0:
        raise ValueError(f"xtol too small ({xtol:g} <= 0)")
    if rtol < RTOL:
        raise ValueError(f"rtol too small ({rtol:g} < {RTOL:g})")
    xa, xb, tol_x, tol_r = float(a), float(b), float(xtol), float(rtol)
    if not -_INT_MAX - 1 <= maxiter <= _INT_MAX:
        raise RuntimeError("Unable to parse arguments")  # scipy's words when maxiter is no C int
    if maxiter < 0:
        raise ValueError("maxiter must be >= 0")
    return _brentq(_nan_raising(f), xa, xb, tol_x, tol_r, maxiter)


def _nan_raising(f: Callable[[float], SupportsFloat]) -> Callable[[float], float]:
    """``f`` as a float function that refuses NaN with scipy's message (its ``_wrap_nan_raise``)."""
    def g(x: float) -> float:
        fx = float(f(x))
        if math.isnan(fx):
            raise ValueError(f"The function value at x={x} is NaN; solver cannot continue.")
        return fx
    return g


def _div(num: float, den: float) -> float:
    """``num / den`` as C divides doubles: a zero ``den`` gives an infinity or NaN, not ZeroDivisionError."""
    if den != 0:
        return num / den
    if num == 0 or math.isnan(num):
        return math.nan
    return math.copysign(math.inf, num) * math.copysign(1.0, den)


def _brentq(f: Callable[[float], float], xa: float, xb: float, xtol: float, rtol: float, iter: int) -> float:
    """scipy's ``brentq.c``, statement for statement (its comments on the method apply).

    At the top of the loop: the root is bracketed by ``xcur`` and ``xblk``; ``xcur`` is the
    newest estimate, ``xpre`` the one before; ``|fcur| <= |fblk|``. Python floats are C
    doubles and every operation below is the C one (``fabs`` -> ``abs``, ``MIN(a, b)`` ->
    ``a if a < b else b``, ``signbit`` of the nonzero, non-NaN values here -> ``< 0``, a
    division that may meet a zero divisor -> :func:`_div`; a Python float overflows to an
    infinity as a C double does).
    """
    xpre, xcur = xa, xb
    xblk = fblk = spre = scur = 0.0
    fpre = f(xpre)
    fcur = f(xcur)
    # a root at an end first, then the signs by signbit (not by the product, which underflows to 0 for two tiny
    # values of one sign): the order of scipy 1.17's routine (earlier ones tested the product first; the tests
    # pin this one on f(a), f(b) = -0.0, -1 and 1e-200, 1e-200)
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if (fpre < 0) == (fcur < 0):
        raise ValueError("f(a) and f(b) must have different signs")
    iterations = 0
    for _ in range(iter):
        iterations += 1
        if fpre != 0 and fcur != 0 and (fpre < 0) != (fcur < 0):
            xblk = xpre
            fblk = fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre = xcur
            xcur = xblk
            xblk = xpre

            fpre = fcur
            fcur = fblk
            fblk = fpre

        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur

        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:
                # interpolate
                stry = _div(-fcur * (xcur - xpre), fcur - fpre)
            else:
                # extrapolate
                dpre = _div(fpre - fcur, xpre - xcur)
                dblk = _div(fblk - fcur, xblk - xcur)
                stry = _div(-fcur * (fblk * dblk - fpre * dpre), dblk * dpre * (fblk - fpre))
            bound = 3 * abs(sbis) - delta
            if 2 * abs(stry) < (abs(spre) if abs(spre) < bound else bound):
                # good short step
                spre = scur
                scur = stry
            else:
                # bisect
                spre = sbis
                scur = sbis
        else:
            # bisect
            spre = sbis
            scur = sbis

        xpre = xcur
        fpre = fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta

        fcur = f(xcur)
    raise RuntimeError(f"Failed to converge after {iterations} iterations.")
