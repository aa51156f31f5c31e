"""The contract every backend implements.

1. A backend is one :class:`Backend` record, declared once in its module and
   listed in :data:`fwsens.solvers.METHODS` under its name: ``name``,
   ``solve(problem: Problem) -> Solution``, its ``options`` type, whether it
   ``integrates`` (its error is controlled by rtol/atol) and an optional
   ``batch`` path for many vehicles at once.
2. ``problem`` is already validated (by :func:`fwsens.simulate` and
   :func:`fwsens.simulate_batch`, one function for both): design variables
   ``b`` (n_b,), fixed parameters ``c`` (n_c,), the input table
   (``input_times`` (n_k,), ``input_values`` (n_k, n_u), front wheel angle in
   rad), input breakpoints strictly inside the time span, output times ``t``
   (strictly increasing; the initial condition ``y0`` holds at ``t[0]``),
   tolerances ``rtol``/``atol`` applied to states and sensitivities alike, and
   ``options``, an instance of the backend's options type.
   ``rtol``/``atol`` are targets for the *delivered* (global) error. Local error
   control does not bound the global error - Adams-Moulton at 20 km/h delivers up
   to 28x its local tolerance - so integrators run their error test at
   ``local_rtol``/``local_atol`` = target x ``local_safety`` (default 0.1, an
   option of every integrating backend), which keeps the delivered error within
   the targets. ``max_steps``, also an option of every integrating backend, is
   the step budget of the *whole run* (all output intervals and input segments
   together, not per output): :attr:`Problem.step_budget`; a run that needs
   more raises SolverError naming it (:func:`budget_exhausted`).
3. Options are a frozen dataclass (a subclass of :class:`Options`): each field
   is declared with :func:`option`, its default and its validator, so adding an
   option is one field in the backend's module. Constructing the options
   validates every field; :meth:`Options.from_dict` also refuses unknown names.
4. The backend returns the coupled solution ``y`` (n_t, n_y) in the model's
   layout ``[z; vec(dz/db)]`` row-major (state, design variable), and a stats
   dict with at least ``method``; integrators add ``steps`` and ``rhs_evals``.
   ``batch(problem, b, c, out=None, n_threads=1, first_row=0)`` returns the
   solutions (n, n_t, n_y) of the vehicles in the rows of ``b`` (n, n_b) and
   ``c`` (n, n_c), everything else as in ``problem``, and checks them finite
   itself (SolverError naming row ``first_row + i``, as :func:`check_finite`).
5. Failure raises :class:`fwsens.errors.SolverError` with what the integrator
   reported; a backend never returns non-finite values.
6. A backend that cannot handle the model (``exact`` for a nonlinear model)
   raises ValueError saying so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from fwsens._validation import Integer, Interval, OrNone, Validator, check_keys
from fwsens.errors import SolverError
from fwsens.model.core import Model

#: Integrators run their local error test this much tighter than the delivered-error targets.
DEFAULT_LOCAL_SAFETY = 0.1
#: Largest max_steps (every integrator's step counter holds it: VODE's is a 32-bit integer).
MAX_STEPS_LIMIT = 2 ** 31 - 1
#: Default step budget of a run (``max_steps=None``): this many steps ...
DEFAULT_MAX_STEPS = 100_000
#: ... plus this many for each input breakpoint, where integrators restart at order 1 with a small
#: step (measured: about 5 steps per restart for cvodes with a logged table of 1 ms rows), ...
STEPS_PER_RESTART = 20
#: ... and this many for each point of the input's table the integrators pass through: a sampled table's kinks
#: cost steps, few at moderate tolerances and as many as a restart at tight ones (cvodes, bicycle_nonlinear,
#: 1 ms rows of a 0.5 Hz sine: 0.2 steps per point at rtol 1e-8, 6.3 at 1e-10).
STEPS_PER_TABLE_POINT = 20

_O = TypeVar("_O", bound="Options")


def option(default: Any, validator: Validator, doc: str = "") -> Any:
    """A field of a backend's options: its default, its validator (see :mod:`fwsens._validation`), a doc line.

    Examples
    --------
    >>> from dataclasses import dataclass
    >>> from fwsens._validation import Integer
    >>> from fwsens.solvers.base import Options, option
    >>> @dataclass(frozen=True)
    ... class MyOptions(Options):
    ...     max_steps: int = option(1000, Integer(1), "step budget")
    >>> MyOptions(max_steps=0)
    Traceback (most recent call last):
    ...
    ValueError: max_steps = 0 is out of range; accepted an integer in [1, inf)
    """
    return field(default=default, metadata={"validator": validator, "doc": doc})


@dataclass(frozen=True)
class Options:
    """Base of every backend's options (a backend without options uses it as is).

    Subclasses are frozen dataclasses whose fields are declared with
    :func:`option`; construction validates (and normalises) every field.
    """

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            validator = f.metadata.get("validator")
            if validator is not None:
                object.__setattr__(self, f.name, validator.check(getattr(self, f.name), f.name))

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The option names, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls: type[_O], options: Mapping[str, Any], *, method: str) -> _O:
        """Options from keyword arguments; unknown names are refused, listing the accepted ones.

        Examples
        --------
        >>> from fwsens.solvers.base import IntegratorOptions
        >>> IntegratorOptions.from_dict({"h_max": 0.1}, method="lsoda")
        Traceback (most recent call last):
        ...
        ValueError: method 'lsoda': unknown option 'h_max'; accepted local_safety, max_steps
        """
        check_keys(options, cls.names(), where=f"method {method!r}:", noun="option")
        return cls(**options)

    def to_dict(self) -> dict[str, Any]:
        """The options as keyword arguments (the inverse of :meth:`from_dict`)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class IntegratorOptions(Options):
    """Options every integrating backend takes.

    ``max_steps`` is the step budget of the whole run (every output interval and input segment
    together); None: :data:`DEFAULT_MAX_STEPS` plus :data:`STEPS_PER_RESTART` per input breakpoint.

    Examples
    --------
    >>> from fwsens.solvers.base import IntegratorOptions
    >>> IntegratorOptions(max_steps=2 ** 63)
    Traceback (most recent call last):
    ...
    ValueError: max_steps = 9223372036854775808 is out of range; accepted an integer in [1, 2147483647] or None
    """

    local_safety: float = option(DEFAULT_LOCAL_SAFETY, Interval(0, 1, upper_open=False),
                                 "local error test = rtol/atol x local_safety")
    max_steps: int | None = option(None, OrNone(Integer(1, MAX_STEPS_LIMIT)),
                                   "steps allowed over the whole run; None: 100000 + 20 per input breakpoint")


@dataclass(frozen=True)
class Problem:
    model: Model
    b: np.ndarray
    c: np.ndarray
    input_times: np.ndarray
    input_values: np.ndarray
    breakpoints: np.ndarray
    t: np.ndarray
    y0: np.ndarray
    rtol: float
    atol: float
    options: Options = field(default_factory=Options)

    def options_as(self, cls: type[_O]) -> _O:
        """``options``, checked to be the backend's options type ``cls`` (typed access for the backend)."""
        if not isinstance(self.options, cls):
            raise TypeError(f"problem.options is {type(self.options).__name__}; this backend reads {cls.__name__}")
        return self.options

    @property
    def local_rtol(self) -> float:
        """Relative tolerance of an integrator's local error test (``options.local_safety`` x rtol)."""
        return self.rtol * self.options_as(IntegratorOptions).local_safety

    @property
    def local_atol(self) -> float:
        """Absolute tolerance of an integrator's local error test (``options.local_safety`` x atol)."""
        return self.atol * self.options_as(IntegratorOptions).local_safety

    @property
    def step_budget(self) -> int:
        """Steps an integrator may take over the whole run: ``options.max_steps``, or the default for
        this input (:data:`DEFAULT_MAX_STEPS` + :data:`STEPS_PER_RESTART` per breakpoint +
        :data:`STEPS_PER_TABLE_POINT` per point of the input's table)."""
        max_steps = self.options_as(IntegratorOptions).max_steps
        if max_steps is not None:
            return max_steps
        return min(MAX_STEPS_LIMIT, DEFAULT_MAX_STEPS + STEPS_PER_RESTART * len(self.breakpoints)
                   + STEPS_PER_TABLE_POINT * len(self.input_times))


@dataclass(frozen=True)
class Solution:
    y: np.ndarray
    stats: dict[str, Any]


#: ``batch(problem, b (n, n_b), c (n, n_c), out=None, n_threads=1, first_row=0) -> y (n, n_t, n_y)``
BatchSolve = Callable[..., np.ndarray]


@dataclass(frozen=True)
class Backend:
    """One backend: its name, its solver, its options type, whether it integrates, its batch path.

    Examples
    --------
    >>> from fwsens.solvers import METHODS
    >>> backend = METHODS["vode-adams"]
    >>> backend.integrates, backend.options.names()
    (True, ('local_safety', 'max_steps', 'max_order'))
    >>> backend.parse_options({"max_order": 5}).max_order
    5
    """

    name: str
    solve: Callable[[Problem], Solution]
    options: type[Options] = Options
    integrates: bool = False
    batch: BatchSolve | None = None
    #: what ``method="auto"`` picks this backend for: "linear", "nonlinear", "nonlinear-fallback" (when no
    #: "nonlinear" backend can run here) or "" (never)
    auto_for: str = ""
    #: why it cannot run here ("" when it can)
    unavailable: Callable[[], str] = field(default=lambda: "", compare=False)
    #: called once ``auto`` falls back from this backend, with what it uses instead (says so on stderr)
    on_fallback: Callable[[str], None] | None = field(default=None, compare=False)

    def parse_options(self, options: Mapping[str, Any]) -> Options:
        """This backend's options from keyword arguments, validated."""
        return self.options.from_dict(options, method=self.name)


def check_finite(y: np.ndarray, method: str, first_row: int = 0) -> np.ndarray:
    """``y`` if every value is finite, else SolverError naming where.

    ``y`` is one solution (n_t, n_y) or a batch (n, n_t, n_y) whose rows are
    rows ``first_row ...`` of the caller's parameter array.
    """
    if not np.all(np.isfinite(y)):
        bad = np.argwhere(~np.isfinite(y))[0]
        row = f" in row {first_row + bad[0]}" if y.ndim == 3 else ""
        raise SolverError(f"{method}: non-finite solution{row} at output {bad[-2]} (component {bad[-1]})")
    return y


def budget_exhausted(method: str, budget: int, t: float, t_end: float, detail: str = "") -> SolverError:
    """The SolverError of an integrator that used up its step budget (``max_steps``) at ``t``."""
    extra = f" ({detail})" if detail else ""
    return SolverError(f"{method}: max_steps = {budget} (the step budget of the whole run) used up at t = {t:g} "
                       f"of {t_end:g} s{extra}; raise max_steps, or check the vehicle and its inputs (a stiff "
                       "vehicle needs far more steps with Adams methods)")


def snap_to_outputs(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``x`` with every time a few ulps from an output time moved onto it (a copy).

    An input time on a sample lattice ``m * dt`` and a linspace output time can differ by an
    ulp: kept apart, integrators would be asked for a step of 1e-17 s (CVODES: CV_TOO_CLOSE) and
    the exact backend would add a propagator for it.
    """
    x = np.array(x, dtype=float)
    tol = 64 * np.finfo(float).eps * max(1.0, float(np.abs(t).max()))
    pos = np.searchsorted(t, x)
    for side in (pos - 1, pos):
        ok = (side >= 0) & (side < len(t))
        near = ok.copy()
        near[ok] = np.abs(t[side[ok]] - x[ok]) <= tol
        x[near] = t[side[near]]
    return x


def segments(t: np.ndarray, breakpoints: np.ndarray) -> list[tuple[float, float, np.ndarray]]:
    """Split the span at breakpoints: (start, end, output times inside (start, end]) per segment."""
    edges = np.concatenate([[t[0]], breakpoints, [t[-1]]])
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        mask = (t > a) & (t <= b)
        out.append((float(a), float(b), t[mask]))
    return out
