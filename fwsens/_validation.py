"""One validation layer for every edge: the API, config files, the CLI, manoeuvres and backend options.

Every check raises a ValueError of one line that names the field, shows the
value and says what is accepted, in one format::

    speed_kmh = 0 is out of range; accepted (0, 540] km/h
    ratio = '15' is not a number; accepted (0, inf)
    max_order = 13 is out of range; accepted an integer in [1, 12]
    nonlinear = 'anderson' is unknown; accepted 'fixedpoint', 'newton'
    method 'lsoda': unknown option 'h_max'; accepted local_safety

A range is an :class:`Interval` that knows its bounds, their openness and its
unit and formats itself once; an infinite bound is always open, so "(0, inf]"
cannot be written. :class:`Integer` and :class:`Choice` are the same idea for
integers and for names. All three are *validators*: objects with
``check(value, what)`` returning the normalised value, and a ``str()`` that is
the accepted set (backend options declare their fields with one, see
:func:`fwsens.solvers.base.option`).

Modelled on scipy ``integrate/_ivp/common.py`` (``validate_tol``,
``validate_max_step``): small functions that return the value they accept.

Examples
--------
>>> from fwsens._validation import Interval
>>> speed = Interval(0, 540, upper_open=False, unit="km/h")
>>> str(speed)
'(0, 540] km/h'
>>> speed.check(80, "speed_kmh")
80.0
>>> speed.check(0, "speed_kmh")
Traceback (most recent call last):
...
ValueError: speed_kmh = 0 is out of range; accepted (0, 540] km/h
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

#: Longest value shown back in a message (a 100 kB value is not echoed whole).
SHOW_MAX = 80


class Validator(Protocol):
    """Anything with ``check(value, what) -> accepted value`` whose ``str()`` is the accepted set."""

    def check(self, value: Any, what: str) -> Any: ...


def show(value: Any) -> str:
    """``repr`` of a value as the user wrote it (numpy scalars shown as Python numbers), at most SHOW_MAX characters.

    Examples
    --------
    >>> from fwsens._validation import SHOW_MAX, show
    >>> show(1.5), show("x" * 100).endswith("... (102 characters)"), len(show("x" * 100)) <= SHOW_MAX
    ('1.5', True, True)
    """
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, np.generic):
        value = value.item()
    try:
        text = repr(value)
    except Exception:  # a user object whose repr fails: the message must still be written
        text = f"<{type(value).__name__}>"
    if len(text) > SHOW_MAX:
        text = f"{text[: SHOW_MAX - 20]}... ({len(text)} characters)"
    return text


def is_real(value: Any) -> bool:
    """True for a real number (Python or numpy, int or float); False for bool, strings, arrays, None."""
    kind = type(value)
    if kind is float or kind is int:  # the common case, without the ABC check (a single solve makes ~20 of these)
        return True
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _entry_name(what: str, k: tuple[int, ...], label: Callable[[tuple[int, ...]], str] | None) -> str:
    if label is not None:
        return label(k)
    return f"{what}[{', '.join(map(str, k))}]" if k else what


def real_array(values: Any, what: str, *, accepted: str, shape: str | None = None,
               label: Callable[[tuple[int, ...]], str] | None = None,
               accepted_at: Callable[[tuple[int, ...]], str] | None = None) -> np.ndarray:
    """``values`` as a float array if every entry is a real number; else a ValueError naming the first bad one.

    Booleans, complex numbers, strings, None and mappings are refused, never converted (numpy would turn
    True into 1.0 and drop an imaginary part). An entry is named ``what[i, j]`` (or ``label((i, j))``) and
    its message ends in ``accepted`` (or ``accepted_at((i, j))``); values that do not form an array (ragged
    lists) give ``"{what}: accepted {shape}"`` (default: numbers in ``accepted``). Range checks are the
    caller's (:meth:`Interval.check_array`).

    Examples
    --------
    >>> from fwsens._validation import real_array
    >>> real_array([1, 2.5], "t", accepted="times in s").tolist()
    [1.0, 2.5]
    >>> real_array([80, True], "speeds_kmh", accepted="(0, 540] km/h")
    Traceback (most recent call last):
    ...
    ValueError: speeds_kmh[1] = True is not a number; accepted (0, 540] km/h
    >>> real_array([[1, 2], [3]], "params", accepted="(0, inf)", shape="an array of shape (N, 2)")
    Traceback (most recent call last):
    ...
    ValueError: params: accepted an array of shape (N, 2)
    """
    at = accepted_at or (lambda k: accepted)

    def bad(k: tuple[int, ...], value: Any) -> ValueError:
        return ValueError(f"{_entry_name(what, k, label)} = {show(value)} is not a number; accepted {at(k)}")

    if values is None or isinstance(values, (str, bytes, Mapping, set, frozenset)):
        raise ValueError(f"{what} = {show(values)} is not a number; accepted {at(())}")
    try:
        arr = np.asarray(values)
    except (TypeError, ValueError, OverflowError):  # ragged, or not array-like
        raise ValueError(f"{what}: accepted {shape or f'numbers in {accepted}'}") from None
    if arr.dtype.kind in "iuf" and not isinstance(values, np.ndarray):
        # numpy turns [80, True] into [80, 1]: look at the objects themselves (cheap: their types)
        objects = np.asarray(values, dtype=object)
        if objects.shape == arr.shape and any(t in (bool, np.bool_) for t in set(map(type, objects.flat))):
            arr = objects
    if arr.dtype.kind in "iuf":
        return arr.astype(float)
    if arr.dtype.kind != "O":  # bool, complex, strings, dates: every entry is refused, the first is named
        if arr.size == 0:
            return arr.astype(float) if arr.dtype.kind == "b" else np.zeros(arr.shape)
        first = 0
        if arr.dtype.kind == "c":  # name an entry with an imaginary part, if there is one
            first = int(np.argmax(arr.imag.ravel() != 0))
        k = tuple(int(i) for i in np.unravel_index(first, arr.shape))
        raise bad(k, arr[k])
    out = np.empty(arr.shape)
    for k in np.ndindex(arr.shape):
        v = arr[k]
        if not is_real(v):
            if arr.ndim == 0:
                raise ValueError(f"{what} = {show(v)} is not a number; accepted {at(())}")
            raise bad(k, v)
        try:
            out[k] = float(v)
        except OverflowError:  # an integer beyond the float range: out of any finite range
            out[k] = math.inf if v > 0 else -math.inf
    return out


def _bound(x: float, inside: Callable[[float], bool] | None = None) -> str:
    """A bound in at most 6 significant digits where that is exact or shows a value ``inside`` accepts (a lower
    bound rounded up, an upper one down); more digits where 6 would show a refused value (0.001 for a lower
    bound of 0.001000003)."""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    for digits in (6, 9, 12, 17):
        text = f"{x:.{digits}g}"
        v = float(text)
        if v == x or (inside is not None and inside(v)):
            return text
    return repr(float(x))


@dataclass(frozen=True)
class Interval:
    """A range of real numbers with its openness and unit; every accepted value is finite.

    Parameters
    ----------
    lower, upper
        Bounds; ``-inf``/``inf`` for none (an infinite bound is always open).
    lower_open, upper_open
        Whether the finite bound itself is excluded.
    unit
        Unit shown after the range ("" for none).

    Examples
    --------
    >>> from fwsens._validation import Interval
    >>> str(Interval(1, 12, lower_open=False, upper_open=False))
    '[1, 12]'
    >>> str(Interval(0, unit="s"))
    '(0, inf) s'
    """

    lower: float = -math.inf
    upper: float = math.inf
    lower_open: bool = True
    upper_open: bool = True
    unit: str = ""

    def __post_init__(self) -> None:
        lower, upper = float(self.lower), float(self.upper)
        if math.isnan(lower) or math.isnan(upper) or lower > upper:
            raise ValueError(f"Interval: lower = {self.lower!r}, upper = {self.upper!r}; accepted lower <= upper")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def __str__(self) -> str:
        left = "(" if self.lower_open or math.isinf(self.lower) else "["
        right = ")" if self.upper_open or math.isinf(self.upper) else "]"
        text = f"{left}{_bound(self.lower, self.contains)}, {_bound(self.upper, self.contains)}{right}"
        return f"{text} {self.unit}" if self.unit else text

    def contains(self, value: float) -> bool:
        """True if ``value`` is finite and inside."""
        try:
            v = float(value)
        except OverflowError:  # an integer beyond the float range
            return False
        if not math.isfinite(v):
            return False
        above = v > self.lower if self.lower_open else v >= self.lower
        below = v < self.upper if self.upper_open else v <= self.upper
        return above and below  # the same tests as outside(), without an array for one number

    def outside(self, values: np.ndarray) -> np.ndarray:
        """Boolean mask of the entries of a float array that are not finite or not inside."""
        v = np.asarray(values, dtype=float)
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(v)
            bad |= (v <= self.lower) if self.lower_open else (v < self.lower)
            bad |= (v >= self.upper) if self.upper_open else (v > self.upper)
        return bad

    def accepted(self, note: str = "") -> str:
        """The accepted set as shown in messages, with an optional note in parentheses."""
        return f"{self} ({note})" if note else str(self)

    def out_of_range(self, what: str, value: Any, note: str = "") -> ValueError:
        """The error for ``value`` of field ``what`` outside this interval."""
        return ValueError(f"{what} = {show(value)} is out of range; accepted {self.accepted(note)}")

    def check(self, value: Any, what: str, *, note: str = "") -> float:
        """``value`` as a float if it is a real number inside, else a ValueError naming ``what``.

        Examples
        --------
        >>> from fwsens._validation import Interval
        >>> Interval(0, 1, upper_open=False).check(2, "local_safety")
        Traceback (most recent call last):
        ...
        ValueError: local_safety = 2 is out of range; accepted (0, 1]
        """
        if not is_real(value):
            raise ValueError(f"{what} = {show(value)} is not a number; accepted {self.accepted(note)}")
        if not self.contains(value):
            raise self.out_of_range(what, value, note)
        return float(value)

    def check_array(self, values: Any, what: str, *, label: Callable[[tuple[int, ...]], str] | None = None,
                    note: str = "") -> np.ndarray:
        """``values`` as a float array if every entry is inside; else a ValueError for the first bad entry.

        The entry is named ``what[i, j]``, or ``label((i, j))`` when given; entries that are not real
        numbers (bool, complex, strings) are refused as in :func:`real_array`.

        Examples
        --------
        >>> from fwsens._validation import Interval
        >>> Interval(0, unit="km/h").check_array([80, -1], "speeds_kmh")
        Traceback (most recent call last):
        ...
        ValueError: speeds_kmh[1] = -1.0 is out of range; accepted (0, inf) km/h
        """
        arr = real_array(values, what, accepted=self.accepted(note), label=label)
        bad = self.outside(arr)
        if bad.any():
            k = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), arr.shape))
            raise self.out_of_range(_entry_name(what, k, label), float(arr[k]), note)
        return arr


@dataclass(frozen=True)
class Integer:
    """Integers in ``[lower, upper]`` (``upper`` may be ``inf``); bool and floats are refused.

    Examples
    --------
    >>> from fwsens._validation import Integer
    >>> str(Integer(2))
    'an integer in [2, inf)'
    >>> Integer(1, 12).check(13, "max_order")
    Traceback (most recent call last):
    ...
    ValueError: max_order = 13 is out of range; accepted an integer in [1, 12]
    """

    lower: float = -math.inf
    upper: float = math.inf

    def __str__(self) -> str:
        lo = "(-inf" if self.lower == -math.inf else f"[{int(self.lower)}"
        hi = "inf)" if self.upper == math.inf else f"{int(self.upper)}]"
        return f"an integer in {lo}, {hi}"

    def check(self, value: Any, what: str) -> int:
        """``value`` as an int if it is an integer inside, else a ValueError naming ``what``."""
        if isinstance(value, np.ndarray) and value.ndim == 0:
            value = value[()]
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{what} = {show(value)} is not an integer; accepted {self}")
        if not self.lower <= int(value) <= self.upper:
            raise ValueError(f"{what} = {show(value)} is out of range; accepted {self}")
        return int(value)


@dataclass(frozen=True)
class Choice:
    """One of a fixed set of values (names); shown quoted as a user would write them.

    Examples
    --------
    >>> from fwsens._validation import Choice
    >>> Choice(("fixedpoint", "newton")).check("anderson", "nonlinear")
    Traceback (most recent call last):
    ...
    ValueError: nonlinear = 'anderson' is unknown; accepted 'fixedpoint', 'newton'
    """

    values: tuple[Any, ...]

    def __init__(self, values: Iterable[Any]) -> None:
        object.__setattr__(self, "values", tuple(values))

    def __str__(self) -> str:
        return ", ".join(repr(v) for v in self.values)

    def check(self, value: Any, what: str) -> Any:
        """``value`` if it is one of the values, else a ValueError naming ``what``."""
        try:
            ok = not isinstance(value, (bool, np.bool_)) and value in self.values
        except (TypeError, ValueError):  # an array: no single truth value
            ok = False
        if not ok:
            raise ValueError(f"{what} = {show(value)} is unknown; accepted {self}")
        return value


@dataclass(frozen=True)
class OrNone:
    """``None`` (a default decided later, e.g. from the model) or a value accepted by ``inner``.

    Examples
    --------
    >>> from fwsens._validation import Interval, OrNone
    >>> OrNone(Interval(0, 0.1)).check(0, "fd_step")
    Traceback (most recent call last):
    ...
    ValueError: fd_step = 0 is out of range; accepted (0, 0.1) or None
    """

    inner: Validator

    def __str__(self) -> str:
        return f"{self.inner} or None"

    def check(self, value: Any, what: str) -> Any:
        """None, or ``inner.check(value, what)`` (its message ends in the accepted set: "or None" follows)."""
        if value is None:
            return None
        try:
            return self.inner.check(value, what)
        except ValueError as exc:
            raise ValueError(f"{exc} or None") from None


@dataclass(frozen=True)
class Text:
    """Any string (a file or directory name)."""

    def __str__(self) -> str:
        return "a string"

    def check(self, value: Any, what: str) -> str:
        """``value`` if it is a string, else a ValueError naming ``what``."""
        if not isinstance(value, str):
            raise ValueError(f"{what} = {show(value)} is not a string; accepted {self}")
        return value


def check_bool(value: Any, what: str) -> bool:
    """``value`` if it is True or False, else a ValueError naming ``what``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{what} = {show(value)} is not a boolean; accepted True or False")
    return bool(value)


def check_keys(keys: Iterable[str], accepted: Sequence[str], *, where: str, noun: str = "key") -> None:
    """ValueError for the first key not in ``accepted``: ``"{where} unknown {noun} 'k'; accepted a, b"``."""
    for key in keys:
        if key not in accepted:
            names = ", ".join(accepted) if accepted else "none"
            raise ValueError(f"{where} unknown {noun} {key!r}; accepted {names}".lstrip())


# ---- memory -----------------------------------------------------------------------------------------

def format_bytes(n: float) -> str:
    """``n`` bytes in decimal units, 3 significant digits.

    Examples
    --------
    >>> from fwsens._validation import format_bytes
    >>> format_bytes(6742400), format_bytes(1.2e13)
    ('6.74 MB', '12 TB')
    """
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size or unit == "MB":
            return f"{n / size:.3g} {unit}"
    raise AssertionError("unreachable")
