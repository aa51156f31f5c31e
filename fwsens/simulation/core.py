"""One entry point for every backend: :func:`simulate`, and :func:`simulate_batch` for sweeps."""

from __future__ import annotations

import copy
import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from fwsens._resources import check_memory
from fwsens._validation import Choice, Integer, Interval, real_array, show
from fwsens.errors import BatchSolverError, ImplausibleValueWarning, SolverError, TimeSpanWarning, UnstableRunWarning
from fwsens.model.core import PLAUSIBLE, Model, ParamsLike, load_model, speed_range
from fwsens.model.inputs import Maneuver, input_arrays
from fwsens.simulation.results import BatchResult, Result
from fwsens.solvers import METHODS, Backend, Problem, method_choices, resolve_method
from fwsens.solvers import exact as _exact
from fwsens.solvers.base import check_finite, snap_to_outputs
from fwsens.units import KMH

DEFAULT_N_OUT = 301
#: rtol [0, 1); atol (0, 1): the sensitivities start at 0, where a purely relative error test is undefined.
TOLERANCE = Interval(0, 1, lower_open=False)
ATOL = Interval(0, 1)
ATOL_NOTE = "the sensitivities start at 0, where a purely relative error test is undefined"
#: Largest ``n_threads`` accepted; at most the usable CPUs are used (:func:`threads_used`).
MAX_THREADS = 1024
END_TIME = Interval(0, unit="s")
#: Any time in seconds (the entries of an array of output times).
SECONDS = Interval(unit="s")
#: Largest front wheel angle of a manoeuvre [rad] (the models are written for |angle| < 90 deg).
MAX_FRONT_WHEEL = np.pi / 2



def _check_output_memory(n_t: int, n_y: int, what: str, hint: str) -> None:
    check_memory(8 * n_t * n_y, f"{what}: the output of {n_t} times x {n_y} values", hint)


#: Generated output grids by (end time, n_out), checked (a run asks for the same few again and again).
_GRIDS: dict[tuple[float, int], np.ndarray] = {}
_GRID_CACHE_SIZE, _GRID_CACHE_MAX_N = 32, 100_000


def _check_time(t: Any, n_out: Any, n_y: int) -> np.ndarray:
    """The output times: ``t`` itself (strictly increasing), or ``n_out`` equally spaced from 0 to ``t``.

    The generated grid is checked like a given one: an end time whose steps underflow (``t = 5e-324``)
    gives equal times, which no backend can write.
    """
    if isinstance(t, (str, bytes)):
        raise ValueError(f"t = {show(t)}: accepted an end time in {END_TIME} or an increasing array of times")
    if not isinstance(t, (list, tuple, np.ndarray)) or (isinstance(t, np.ndarray) and t.ndim == 0):
        t_end = END_TIME.check(t, "t", note="an end time, or an increasing array of times")
        n = Integer(2).check(n_out, "n_out")
        _check_output_memory(n, n_y, f"n_out = {n}", "lower n_out")
        grid = _GRIDS.get((t_end, n))
        if grid is None:
            grid = np.linspace(0.0, t_end, n)
            if np.any(np.diff(grid) <= 0):
                raise ValueError(f"t = {show(t)} with n_out = {n}: the output times are not distinct (steps of "
                                 f"{t_end / (n - 1):.3g} s underflow); accepted a longer end time or fewer outputs")
            if n <= _GRID_CACHE_MAX_N:
                grid.setflags(write=False)
                if len(_GRIDS) >= _GRID_CACHE_SIZE:
                    _GRIDS.pop(next(iter(_GRIDS)), None)  # the oldest (None: another thread was first)
                _GRIDS[(t_end, n)] = grid
        return grid.copy()
    if isinstance(t, np.ndarray) and t.dtype == np.float64 and t.ndim == 1 and t.size >= 2 \
            and math.isfinite(t[0]) and math.isfinite(t[-1]) and np.count_nonzero(t[1:] > t[:-1]) == t.size - 1:
        # the common case in one numpy pass: strictly increasing (NaN compares false) between finite ends
        _check_output_memory(t.size, n_y, f"t of {t.size} times", "fewer output times")
        return t.copy()
    arr = real_array(t, "t", accepted=f"times in {SECONDS}", shape="a 1-D array of at least 2 increasing times")
    if arr.ndim != 1 or arr.size < 2:
        raise ValueError(f"t: accepted a 1-D array of at least 2 times, got shape {arr.shape}")
    SECONDS.check_array(arr, "t")
    if np.any(np.diff(arr) <= 0):
        k = int(np.argmax(np.diff(arr) <= 0))
        raise ValueError(f"t: times must be strictly increasing (t[{k}] = {arr[k]:g} >= t[{k + 1}] = {arr[k + 1]:g})")
    _check_output_memory(arr.size, n_y, f"t of {arr.size} times", "fewer output times")
    return arr


def check_tolerances(rtol: Any, atol: Any) -> tuple[float, float]:
    """``(rtol, atol)`` as floats: rtol in [0, 1), atol in (0, 1) (simulate, simulate_batch, config files).

    atol = 0 would always fail: the sensitivities (and a run from rest, the states) start at 0, where a
    purely relative error test has no scale (CVODES: "ewt has component(s) equal to zero").

    Examples
    --------
    >>> from fwsens.simulation.core import check_tolerances
    >>> check_tolerances(1e-6, 0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: atol = 0 is out of range; accepted (0, 1) (the sensitivities start at 0, where ... is undefined)
    """
    r, a = TOLERANCE.check(rtol, "rtol"), TOLERANCE.check(atol, "atol")
    if r == 0 and a == 0:
        raise ValueError("rtol and atol are both 0; accepted: at least one in (0, 1)")
    return r, ATOL.check(atol, "atol", note=ATOL_NOTE)


def _resolve_model(model: Model | str, variant: str) -> Model:
    if isinstance(model, str):
        model = load_model(model)
    if not isinstance(model, Model):
        raise ValueError(f"model: accepted a model name or fwsens.Model, got {type(model).__name__}")
    return model.with_variant(variant) if variant else model


def _backend(method: Any, model: Model) -> Backend:
    """The backend record ``method`` names (``auto`` resolved for ``model``), or a ValueError listing the
    accepted names."""
    if type(method) is str and method in METHODS:  # a backend's own name: what the Choice and resolve return
        return METHODS[method]
    return METHODS[resolve_method(Choice(method_choices()).check(method, "method"), model)]


_DEFAULT_OPTIONS: dict[tuple[str, type], Any] = {}  # (backend, options type) -> its default options (frozen)


def _options(backend: Backend, options: Mapping[str, Any]) -> Any:
    """``backend``'s options from keyword arguments; the defaults are validated once and shared (frozen)."""
    if options:
        return backend.parse_options(options)
    key = (backend.name, backend.options)
    opts = _DEFAULT_OPTIONS.get(key)
    if opts is None:
        opts = _DEFAULT_OPTIONS[key] = backend.parse_options(options)
    return opts


def _check_steer(steer: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``steer``'s table (times, values; the caller's own arrays) and, for a built-in manoeuvre, its hard
    breakpoints (else None: ask ``steer.breakpoints``); ValueError unless a manoeuvre within MAX_FRONT_WHEEL.

    A built-in manoeuvre's arrays are computed once per instance (:func:`fwsens.maneuvers.input_arrays`).
    """
    if not isinstance(steer, Maneuver):
        raise ValueError(
            f"steer: accepted a manoeuvre from fwsens.model.inputs (e.g. StepSteer()), got {type(steer).__name__}"
        )
    memo = input_arrays(steer)
    if memo is None:
        times, values = steer.table()
        hard, peak = None, np.abs(values).max()
    else:
        # copies: a backend may hold them in writable buffers (the scipy backends' kernel wrapper)
        times, values, hard, peak = memo.times.copy(), memo.values.copy(), memo.hard, memo.peak
    if peak > MAX_FRONT_WHEEL:
        raise ValueError(f"steer: front wheel angle {np.rad2deg(peak):.4g} deg; "
                         f"accepted |angle| <= {np.rad2deg(MAX_FRONT_WHEEL):g} deg at the front wheels")
    return times, values, hard


def _breakpoints(steer: Maneuver, hard: np.ndarray | None, tt: np.ndarray) -> np.ndarray:
    """The input breakpoints strictly inside the output times, snapped onto output times a few ulps away."""
    t0, t1 = tt[0], tt[-1]
    if hard is None:
        bps = steer.breakpoints(t0, t1)
    elif not len(hard) or hard[-1] <= t0 or hard[0] >= t1:  # sorted: none inside (a step at t = 0)
        return np.empty(0)
    else:  # Maneuver.breakpoints (no built-in manoeuvre overrides it) on the cached, already unique, hard ones
        bps = hard[(hard > t0) & (hard < t1)]
    if len(bps):
        bps = snap_to_outputs(bps, tt)
        bps = np.unique(bps[(bps > t0) & (bps < t1)])
    return bps


def _params_rows(model: Model, params: Any) -> Any:
    """Batch parameters given by name as an (N, n_b) array (not yet checked): a mapping of names to one value or N
    values each, or a sequence of mappings (one vehicle each); names left out are nominal. Anything else as
    given."""
    def known(names: Any, where: str) -> None:
        unknown = sorted(set(names) - set(model.parameter_names))
        if unknown:
            raise ValueError(f"{where}: unknown design variable(s) {unknown}; accepted {list(model.parameter_names)}")

    nominal = [q.nominal for q in model.parameters]
    if isinstance(params, Mapping):
        known(params, "params")
        cols = {k: real_array(v, f"params[{k!r}]", accepted="a number or a 1-D array of N numbers").ravel()
                for k, v in params.items()}
        lengths = sorted({len(c) for c in cols.values()} - {1})
        if len(lengths) > 1:
            raise ValueError(f"params: columns of {' and '.join(map(str, lengths))} values; accepted one value or "
                             "the same N values for each design variable")
        n = lengths[0] if lengths else 1
        return np.array([np.broadcast_to(cols[q.name], (n,)) if q.name in cols else np.full(n, nominal[j])
                         for j, q in enumerate(model.parameters)], dtype=float).T
    if isinstance(params, (list, tuple)) and params and all(isinstance(r, Mapping) for r in params):
        for i, row in enumerate(params):
            known(row, f"params[{i}]")
        return [[row.get(q.name, nominal[j]) for j, q in enumerate(model.parameters)] for row in params]
    return params


def _check_params_array(model: Model, params: Any) -> np.ndarray:
    params = _params_rows(model, params)
    shape = f"an array of numbers of shape (N, {model.n_b})"
    ranges = [q.accepted() for q in model.parameters]

    def label(k: tuple[int, ...]) -> str:
        name = f" ({model.parameter_names[k[1]]})" if len(k) == 2 and k[1] < model.n_b else ""
        return f"params[{', '.join(map(str, k))}]{name}"

    P = real_array(params, "params", accepted=shape, shape=shape, label=label,
                   accepted_at=lambda k: ranges[k[1]] if len(k) == 2 and k[1] < model.n_b else shape)
    if P.ndim != 2 or P.shape[1] != model.n_b or P.shape[0] < 1:
        raise ValueError(f"params: accepted an array of shape (N, {model.n_b}) in the order "
                         f"{list(model.parameter_names)}, got {P.shape}")
    for j, q in enumerate(model.parameters):
        q.interval.check_array(P[:, j], "params", label=_column_label(j, q.name))
    return P


def _column_label(j: int, name: str) -> Callable[[tuple[int, ...]], str]:
    return lambda k: f"params[{k[0]}, {j}] ({name})"


def _check_speeds(model: Model, P: np.ndarray, speeds_kmh: Any) -> np.ndarray:
    s = speed_range(model).check_array(speeds_kmh, "speeds_kmh")
    if s.ndim > 1 or (s.ndim == 1 and s.shape[0] not in (1, P.shape[0]) and P.shape[0] != 1):
        raise ValueError(f"speeds_kmh: accepted one speed or {P.shape[0]} (one per row of params), got shape {s.shape}")
    return np.broadcast_to(s, (max(P.shape[0], s.size),)).copy()


@dataclass(frozen=True)
class _Request:
    """A validated run of N >= 1 vehicles: ``problem`` holds the first; the others differ in b and c."""

    model: Model
    backend: Backend
    params: np.ndarray  # (N, n_b)
    speeds_kmh: np.ndarray  # (N,)
    fixed: np.ndarray  # (N, n_c)
    problem: Problem


def _validate(model: Model | str, params: Any, speed_kmh: Any, steer: Any, t: Any, *, n_out: Any, z0: Any,
              rtol: Any, atol: Any, method: Any, options: Mapping[str, Any], variant: str,
              batch: bool, stacklevel: int | None = None) -> _Request:
    """The one validation of simulate and simulate_batch (``batch``: params (N, n_b), N speeds or one)."""
    model = _resolve_model(model, variant)
    if batch:
        P = _check_params_array(model, params)
        speeds = _check_speeds(model, P, speed_kmh)
        if P.shape[0] == 1 and speeds.shape[0] > 1:  # one vehicle at each speed
            P = np.repeat(P, speeds.shape[0], axis=0)
    else:
        P = model.params_vector(params)[None, :]
        speeds = np.array([speed_range(model).check(speed_kmh, "speed_kmh")])
    times, values, hard = _check_steer(steer)
    tt = _check_time(t, n_out, model.n_y)
    rtol, atol = check_tolerances(rtol, atol)
    chosen = _backend(method, model)
    opts = _options(chosen, options)
    y0 = np.zeros(model.n_y)
    if z0 is not None:
        accepted = f"{model.n_z} finite values for {list(model.state_names)}"
        z = real_array(z0, "z0", accepted=accepted).ravel()
        if z.shape != (model.n_z,) or not np.all(np.isfinite(z)):
            raise ValueError(f"z0 = {show(z0)}: accepted {accepted}")
        y0[: model.n_z] = z
    bps = _breakpoints(steer, hard, tt)
    C = (speeds * KMH)[:, None]
    problem = Problem(model, P[0], C[0], times, values, bps, tt, y0, rtol, atol, opts)
    _warn_if_implausible(model, P, stacklevel=stacklevel or (5 if batch else 4))
    return _Request(model, chosen, P, speeds, C, problem)


def _warn_if_implausible(model: Model, P: np.ndarray, stacklevel: int) -> None:
    """An :class:`ImplausibleValueWarning` naming the first row of ``P`` with a value no road vehicle has
    (:meth:`Model.implausible`), and how many rows have one."""
    bad = np.zeros(P.shape[0], dtype=bool)
    for j, q in enumerate(model.parameters):
        if q.unit in PLAUSIBLE:
            lo, hi, _ = PLAUSIBLE[q.unit]
            size = np.abs(P[:, j])
            bad |= (size > 0) & ((size < lo) | (size > hi))
    rows = np.flatnonzero(bad)
    if rows.size:
        where = "" if P.shape[0] == 1 else f" (row {rows[0]} of params; {rows.size} of {P.shape[0]} rows have one)"
        warnings.warn("; ".join(model.implausible(P[rows[0]])) + where + ": accepted, but check the units (SI: kg, "
                      "m, kg m^2, N/rad)", ImplausibleValueWarning, stacklevel=stacklevel)


def simulate(
    model: Model | str,
    params: ParamsLike = None,
    *,
    speed_kmh: float | None = None,
    steer: Maneuver,
    t: Any = None,
    method: str = "auto",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    z0: Sequence[float] | None = None,
    variant: str = "",
    t_span: Sequence[float] | None = None,
    t_eval: Any = None,
    V_mps: float | None = None,
    **options: Any,
) -> Result:
    """Integrate states and their sensitivities to every design variable together.

    Parameters
    ----------
    model
        A model from :func:`fwsens.load_model` or its name.
    params
        Design variables by name (missing ones nominal), a sequence in
        ``model.parameter_names`` order, or None for the nominal vehicle. SI units.
    speed_kmh
        Forward speed [km/h], in :func:`speed_range` of the model; or give ``V_mps``.
    steer
        Front-wheel steering input from :mod:`fwsens.maneuvers`.
    t
        Output times [s] (strictly increasing), or an end time for ``n_out``
        equally spaced outputs from 0 (default 3 s). A tuple ``(t0, t1)`` means those two
        output times (a :class:`~fwsens.errors.TimeSpanWarning` says so): for a span, use ``t_span``.
    t_span, t_eval
        As in :func:`scipy.integrate.solve_ivp`, instead of ``t``: the run starts at ``t_span[0]``
        from ``z0`` and ends at ``t_span[1]``, with outputs at ``t_eval`` (strictly increasing,
        starting at ``t_span[0]``) or at ``n_out`` equally spaced times.
    V_mps
        Forward speed [m/s] instead of ``speed_kmh`` (as :meth:`Model.A` takes either).
    method
        ``auto`` (the default: ``exact`` for a linear model, ``cvodes`` for a nonlinear one,
        or ``lsoda`` when CVODES is not built; :func:`fwsens.solvers.resolve_method`) or a
        name in :data:`fwsens.solvers.METHODS`: ``cvodes``, ``cvodes-sens``, ``lsoda``,
        ``vode-adams``, ``exact`` (linear models) or ``fd``. The backend used is
        ``Result.method`` and ``Result.stats["method"]``.
    rtol, atol
        Tolerances of the integrating backends, for states and sensitivities alike.
    z0
        Initial state (default at rest); sensitivities start at zero.
    variant
        Kernel variant, e.g. a printed-equation replay (``"printed_A5"``).
    **options
        Options of the backend, the fields of its options type
        (``METHODS[method].options``): e.g. ``nonlinear``, ``max_steps``,
        ``max_order``, ``h_max``, ``local_safety`` (cvodes), ``fd_base``,
        ``fd_step`` (fd, which passes the others on to its base backend).

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=3.0, method="exact")
    >>> res.sensitivities.shape
    (301, 2, 6)
    """
    pair = t if isinstance(t, (tuple, list)) and len(t) == 2 else None
    t = output_times(t, t_span, t_eval, n_out)
    speed_kmh = _speed_kmh(speed_kmh, V_mps)
    req = _validate(model, params, speed_kmh, steer, t, n_out=n_out, z0=z0, rtol=rtol, atol=atol, method=method,
                    options=options, variant=variant, batch=False)
    if pair is not None and req.problem.t[0] == 0:  # two valid times from 0: perhaps meant as a span
        warnings.warn(f"t = {show(pair)} gives outputs at these two times only; for a span with outputs between, "
                      f"pass t_span={show(pair)} as for scipy's solve_ivp, the end time (t={pair[1]!r}, n_out=...) or "
                      "an array of output times", TimeSpanWarning, stacklevel=2)
    _warn_if_unstable(req)
    sol = req.backend.solve(req.problem)
    p = req.problem
    return Result(p.t, sol.y, req.model, dict(zip(req.model.parameter_names, p.b.tolist())),
                  float(req.speeds_kmh[0]), req.backend.name, p.rtol, p.atol, sol.stats, steer)


def _speed_kmh(speed_kmh: Any, V_mps: Any) -> Any:
    """The speed [km/h] from exactly one of ``speed_kmh`` and ``V_mps`` (checked against the model's range later)."""
    if (speed_kmh is None) == (V_mps is None):
        raise ValueError("give the speed once, as speed_kmh= (km/h) or V_mps= (m/s); got "
                         + ("both" if speed_kmh is not None else "neither"))
    if speed_kmh is not None:
        return speed_kmh
    return Interval(0, unit="m/s").check(V_mps, "V_mps") / KMH


def output_times(t: Any, t_span: Any, t_eval: Any, n_out: Any) -> Any:
    """The ``t`` of a run given as ``t`` (an end time or output times; default 3 s) or as scipy's ``solve_ivp``
    ``t_span`` / ``t_eval``: the outputs ``t_eval`` (from ``t_span[0]``, by ``t_span[1]``), or ``n_out`` equally
    spaced times over ``t_span``. The times themselves are checked later (:func:`_check_time`).

    Examples
    --------
    >>> output_times(None, (0, 2), None, 5)
    2.0
    >>> output_times(None, (1, 2), None, 3)
    array([1. , 1.5, 2. ])
    """
    if t_span is None and t_eval is None:
        return 3.0 if t is None else t
    if t is not None:
        raise ValueError("t together with t_span/t_eval: give the output times one way (t, or t_span and t_eval as "
                         "for scipy's solve_ivp)")
    if t_span is None:
        return t_eval
    span = real_array(t_span, "t_span", accepted="two times (t0, t1), 0 <= t0 < t1, in s").ravel()
    if span.shape != (2,) or not (math.isfinite(span[1]) and 0 <= span[0] < span[1]):
        raise ValueError(f"t_span = {show(t_span)}: accepted two finite times (t0, t1) with 0 <= t0 < t1, in s")
    t0, t1 = float(span[0]), float(span[1])
    if t_eval is None:
        return t1 if t0 == 0 else np.linspace(t0, t1, Integer(2).check(n_out, "n_out"))
    ev = real_array(t_eval, "t_eval", accepted="increasing times in s").ravel()
    if ev.size and (ev[0] != t0 or ev[-1] > t1):
        raise ValueError(f"t_eval from {ev[0]:g} to {ev[-1]:g} s in t_span = ({t0:g}, {t1:g}) s: accepted times "
                         f"from t_span[0] (the run starts there, from z0, and that is the first output) to t_span[1]")
    return ev


#: Real parts of eigenvalues of df/dz within this many n eps ||A||_1 of 0 are neutral (zero), not growth.
MARGINAL_EIGENVALUE = 100


def growth_rates(A: np.ndarray) -> np.ndarray:
    """The largest real part of the eigenvalues of each system matrix of ``A`` (..., n, n) that is growth, 0 where
    there is none: a neutral mode (the speed of a coasting car, a heading) has an eigenvalue 0, which the
    eigensolver returns as + or - a rounding of A's size, within :data:`MARGINAL_EIGENVALUE` n eps ||A||_1.

    Examples
    --------
    >>> import numpy as np
    >>> from fwsens.simulation.core import growth_rates
    >>> growth_rates(np.array([[[0.0, 1.0], [0.0, -2.0]], [[0.5, 0.0], [0.0, -2.0]]])).tolist()
    [0.0, 0.5]
    """
    A = np.asarray(A, dtype=float)
    out = np.zeros(A.shape[:-2])
    # a matrix that is not finite (m = 1e-300) has no rate here: the integrator says where the model is not finite
    finite = np.isfinite(A).all(axis=(-2, -1))
    if A.shape[-1] == 0 or not finite.any():
        return out
    M = A[finite]
    grow = np.linalg.eigvals(M).real.max(axis=-1)
    scale = np.maximum(np.abs(M).sum(axis=-2).max(axis=-1), 1e-300)  # ||A||_1
    out[finite] = np.where(grow > MARGINAL_EIGENVALUE * M.shape[-1] * np.finfo(float).eps * scale, grow, 0.0)
    return out


def _warn_if_unstable(req: _Request) -> None:
    """An :class:`UnstableRunWarning` when the run starts from a state where the model is unstable (an eigenvalue
    of ``df/dz`` there with a positive real part; for a linear model: beyond its critical speed)."""
    p = req.problem
    try:
        A = req.model.A(p.b, V_mps=float(p.c[0]) if len(p.c) else None, z=p.y0[: req.model.n_z])
    except (TypeError, ValueError):  # a model whose speed is not its first fixed quantity: no check
        return
    grow = float(growth_rates(A))
    if grow > 0:
        warnings.warn(f"{req.model.name} is unstable at {float(req.speeds_kmh[0]):g} km/h (an eigenvalue of df/dz "
                      f"with real part +{grow:.3g} 1/s): its states and sensitivities grow without bound, e^({grow:.3g}"
                      " t); beyond the critical speed the numbers describe no car that drives", UnstableRunWarning,
                      stacklevel=3)


def _solve_rows(req: _Request, rows: slice, target: np.ndarray, n_threads: int, first_row: int) -> BatchResult:
    """Rows ``rows`` of a validated batch solved into ``target``, checked finite (SolverError naming the row)."""
    p = req.problem
    if req.backend.batch is not None:  # checks finiteness itself, as it writes
        y = _batch_in_slices(req, rows, target, n_threads, first_row)
    else:
        for k, i in enumerate(range(rows.start, rows.stop)):
            try:
                target[k] = req.backend.solve(dataclasses.replace(p, b=req.params[i], c=req.fixed[i])).y
            except SolverError as exc:
                raise SolverError(f"{exc} (row {first_row + i} of params)") from exc
        y = check_finite(target, req.backend.name, first_row=first_row + rows.start)
    return BatchResult(p.t, y, req.model, req.params[rows], req.speeds_kmh[rows])


#: Seconds of work a backend's compiled batch loop runs before Python regains control: the loop runs without the
#: GIL and checks no signals, so Ctrl-C is acted on (KeyboardInterrupt in the caller) between two such slices.
SLICE_SECONDS = 0.2


def _batch_in_slices(req: _Request, rows: slice, target: np.ndarray, n_threads: int, first_row: int) -> np.ndarray:
    """Rows ``rows`` through the backend's batch path, one parallel region per slice of about
    :data:`SLICE_SECONDS` (sized from the rows' measured cost), so that a signal is acted on between slices; the
    failures of every slice are reported together, as one call reports them (:class:`BatchSolverError`)."""
    p, batch = req.problem, req.backend.batch
    assert batch is not None
    n = rows.stop - rows.start
    start, size = 0, min(n, 8 * max(1, n_threads))
    failed: list[np.ndarray] = []
    first: BatchSolverError | None = None
    nonfinite: SolverError | None = None
    while start < n:
        part = slice(start, min(start + size, n))
        t0 = time.perf_counter()
        try:
            batch(p, req.params[rows][part], req.fixed[rows][part], out=target[part], n_threads=n_threads,
                  first_row=first_row + rows.start + part.start)
        except BatchSolverError as exc:
            failed.append(np.asarray(exc.rows))
            first = first or exc
        except SolverError as exc:  # a non-finite row (exact): the other slices are solved, as one call solves them
            nonfinite = nonfinite or exc
        per_row = (time.perf_counter() - t0) / (part.stop - part.start)
        start = part.stop
        size = int(min(max(SLICE_SECONDS / max(per_row, 1e-9), max(1, n_threads)), 1 << 20))
    if first is not None:
        raise BatchSolverError.of(req.backend.name, np.concatenate(failed), n, first.detail)
    if nonfinite is not None:
        raise nonfinite
    return target


def _row_slices(n: int, chunk_size: int) -> Iterator[slice]:
    for start in range(0, n, chunk_size):
        yield slice(start, min(start + chunk_size, n))


def _chunks(req: _Request, chunk_size: int, n_threads: int) -> Iterator[tuple[slice, BatchResult]]:
    """Solve a validated batch chunk by chunk into one reused chunk buffer."""
    n = req.params.shape[0]
    buf = np.empty((min(chunk_size, n), len(req.problem.t), req.model.n_y))
    for rows in _row_slices(n, chunk_size):
        yield rows, _solve_rows(req, rows, buf[: rows.stop - rows.start], n_threads, 0)


def _detach(obj: Any, buf: np.ndarray) -> Any:
    """``obj`` with every ndarray that may share memory with ``buf`` copied, through dicts, lists, tuples
    (named or not) and dataclasses (a BatchResult); other objects are returned as they are."""
    if isinstance(obj, np.ndarray):
        return obj.copy() if np.may_share_memory(obj, buf) else obj
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: _detach(getattr(obj, f.name), buf) for f in dataclasses.fields(obj) if f.init}
        return dataclasses.replace(obj, **fields)
    if isinstance(obj, (dict, list)):
        new = copy.copy(obj)  # keeps the type (OrderedDict, defaultdict, a list subclass)
        for key in (new.keys() if isinstance(new, dict) else range(len(new))):
            new[key] = _detach(new[key], buf)
        return new
    if isinstance(obj, tuple):
        items = [_detach(x, buf) for x in obj]
        return type(obj)(*items) if hasattr(obj, "_fields") else type(obj)(items)
    return obj


def reduce_chunks(req: _Request, chunk_size: int, n_threads: int, reduce: Callable[[BatchResult], Any],
             first_row: int = 0) -> list[Any]:
    """``reduce`` of each chunk of a validated batch; rows are named from ``first_row`` in errors.

    The chunk is valid during the call only: its buffer is reused for the next chunk. Arrays of the result that
    may share memory with it are copied (inside dicts, lists, tuples and dataclasses too); see
    :func:`simulate_batch` for what a reduction must copy itself.
    """
    n = req.params.shape[0]
    parts = []
    buf = None
    for start in range(0, n, chunk_size):
        rows = slice(start, min(start + chunk_size, n))
        if buf is None:
            buf = np.empty((min(chunk_size, n), len(req.problem.t), req.model.n_y))
        chunk = _solve_rows(req, rows, buf[: rows.stop - start], n_threads, first_row)
        result = _detach(reduce(chunk), buf)
        parts.append(result)
    return parts


def threads_used(n_threads: int) -> int:
    """The OpenMP threads a batch runs on: ``n_threads``, at most the CPUs this process may use."""
    return max(1, min(n_threads, _exact.default_threads()))


def validate_run(model: Model | str, params: Any, speed_kmh: Any, steer: Any, t: Any, *, rtol: Any, atol: Any,
                 method: str = "dop853", stacklevel: int = 1) -> Problem:
    """One run validated as :func:`simulate` validates it (the same messages), as a solver's problem: for
    analyses that integrate it their own way (:func:`fwsens.analysis.adjoint.gradient`). ``stacklevel``: whose
    line a warning about the vehicle names, as :func:`warnings.warn`'s, counted from the caller of this one."""
    return _validate(model, params, speed_kmh, steer, t, n_out=2, z0=None, rtol=rtol, atol=atol, method=method,
                     options={}, variant="", batch=False, stacklevel=stacklevel + 3).problem


def validate_batch(model: Model | str, params: Any, speeds_kmh: Any, steer: Any, t: Any, method: Any,
                    chunk_size: Any, n_threads: Any, rtol: Any, atol: Any, n_out: Any, variant: str,
                    options: Mapping[str, Any], *, whole: bool = False) -> tuple[_Request, int, int]:
    """The validated batch, chunk size and threads; ``whole``: the whole output is allocated (memory checked)."""
    req = _validate(model, params, speeds_kmh, steer, t, n_out=n_out, z0=None, rtol=rtol, atol=atol, method=method,
                    options=options, variant=variant, batch=True)
    chunk_size = Integer(1).check(chunk_size, "chunk_size")
    if n_threads is None:
        threads = _exact.default_threads()
    else:
        threads = threads_used(Integer(1, MAX_THREADS).check(n_threads, "n_threads"))
    n, n_t, n_y = req.params.shape[0], len(req.problem.t), req.model.n_y
    if whole:
        check_memory(8 * n * n_t * n_y, f"simulate_batch: the output of {n} vehicles x {n_t} times x "
                                 f"{n_y} values", "pass reduce= (memory bounded by one chunk) or use iter_batch")
    else:
        rows = min(chunk_size, n)
        check_memory(8 * rows * n_t * n_y, f"chunk_size = {chunk_size}: one chunk of {rows} vehicles x "
                                 f"{n_t} times x {n_y} values", "lower chunk_size")
    return req, chunk_size, threads


def iter_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "auto",
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
    **options: Any,
) -> Iterator[tuple[slice, BatchResult]]:
    """Solve N vehicles chunk by chunk; yields ``(rows, chunk result)``.

    Validated exactly like :func:`simulate` (one function for both); ``method``
    as there, default ``auto`` (``exact`` for a linear model, ``cvodes`` for a
    nonlinear one). Memory is
    bounded by one chunk (``chunk_size * n_t * n_y`` doubles, checked against
    the available memory); the chunk's arrays are reused, so copy what you
    keep. A backend with a batch path (``exact``, ``cvodes``, ``cvodes-sens``)
    solves a chunk at once in compiled code,
    OpenMP over ``n_threads`` (an integer in [1, :data:`MAX_THREADS`]; at most
    the CPUs this process may use run, see :func:`threads_used`; default all
    of them); the others solve row by row. A non-finite solution raises
    :class:`fwsens.SolverError` naming the row of ``params``; with ``cvodes`` a
    failed vehicle does not stop the others: :class:`fwsens.BatchSolverError`
    names the first and lists all in ``rows``.

    Examples
    --------
    >>> import numpy as np, fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> m = fwsens.load_model("bicycle_fws")
    >>> P = np.tile([m.nominal[n] for n in m.parameter_names], (3, 1))
    >>> [rows.stop for rows, _ in fwsens.iter_batch(m, P, 80, StepSteer(), chunk_size=2)]
    [2, 3]
    """
    req, chunk_size, threads = validate_batch(model, params, speeds_kmh, steer, t, method, chunk_size, n_threads,
                                               rtol, atol, n_out, variant, options)
    return _chunks(req, chunk_size, threads)


@overload
def simulate_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "auto",
    reduce: None = None,
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
    out: np.ndarray | None = None,
    **options: Any,
) -> BatchResult: ...


@overload
def simulate_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "auto",
    reduce: Callable[[BatchResult], Any],
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
    out: None = None,
    **options: Any,
) -> list[Any]: ...


def simulate_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "auto",
    reduce: Callable[[BatchResult], Any] | None = None,
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
    out: np.ndarray | None = None,
    **options: Any,
) -> BatchResult | list[Any]:
    """Solve N vehicles (rows of ``params``, shape (N, n_b)) at ``speeds_kmh`` (N,) or one speed.

    ``params`` may also name the design variables: a mapping of names to one value or N values each,
    or a list of N mappings (one vehicle each); names left out take their nominal values
    (``model.nominal``; ``model.params_vector(d)`` gives one row in order). One vehicle and N speeds
    solve that vehicle at each speed.

    Without ``reduce`` returns every solution as one :class:`BatchResult`
    (memory grows with N: ``N * n_t * n_y`` doubles, refused with a ValueError
    when that exceeds the available memory), solved in one OpenMP parallel
    region over all N vehicles by a backend with a batch path (``exact``,
    ``cvodes``, ``cvodes-sens``; ``method`` defaults to ``auto``: ``exact``
    for a linear model, ``cvodes`` for a nonlinear one).
    ``out``, a C-contiguous float64 array of shape ``(N, n_t, n_y)``, receives
    them instead of a new array (the result's ``coupled`` is ``out``): a sweep that
    solves batch after batch into one array skips allocating and first
    touching the output memory each time, which costs about as much as
    solving into memory already touched. After a SolverError its contents are
    unspecified, but for a :class:`fwsens.BatchSolverError` (cvodes): its
    ``rows`` are NaN and every other row is solved. With ``reduce`` calls it on each
    chunk and returns the list of its results, so memory stays bounded by one
    chunk. The chunk is valid during the call only (its buffer is reused for
    the next chunk): arrays in what ``reduce`` returns that share memory with
    the chunk are copied, inside dicts, lists, tuples, named tuples and
    dataclasses too; a reduction that keeps a view of the chunk in any other
    object (a class of your own that is not a dataclass) must copy it itself.
    Arguments as for :func:`iter_batch`.

    Examples
    --------
    >>> import numpy as np, fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> m = fwsens.load_model("bicycle_fws")
    >>> P = np.tile([m.nominal[n] for n in m.parameter_names], (4, 1))
    >>> fwsens.simulate_batch(m, P, [20, 40, 60, 80], StepSteer(), 3.0).sensitivities.shape
    (4, 301, 2, 6)
    """
    req, chunk_size, threads = validate_batch(model, params, speeds_kmh, steer, t, method, chunk_size, n_threads,
                                               rtol, atol, n_out, variant, options,
                                               whole=reduce is None and out is None)
    if reduce is not None:
        if out is not None:
            raise ValueError("out: accepted only without reduce (with reduce, memory is one reused chunk buffer)")
        if not callable(reduce):
            raise ValueError(f"reduce = {show(reduce)} is not callable; accepted a function of a BatchResult or None")
        return reduce_chunks(req, chunk_size, threads, reduce)
    n, shape = req.params.shape[0], (req.params.shape[0], len(req.problem.t), req.model.n_y)
    if out is None:
        out = np.empty(shape)
    else:
        _check_out(out, shape)  # validation copied params: out may even overlap the caller's
    if req.backend.batch is not None:  # one parallel region over every vehicle, straight into out
        _solve_rows(req, slice(0, n), out, threads, 0)
    else:
        for rows in _row_slices(n, chunk_size):
            _solve_rows(req, rows, out[rows], threads, 0)
    return BatchResult(req.problem.t, out, req.model, req.params, req.speeds_kmh)


def _check_out(out: Any, shape: tuple[int, int, int]) -> None:
    """ValueError unless ``out`` can receive a batch of ``shape`` in place."""
    if not isinstance(out, np.ndarray):
        raise ValueError(f"out: expected a numpy array of shape {shape} (float64, C-contiguous), got {show(out)}")
    problems = [what for bad, what in (
        (out.shape != shape, f"shape {out.shape}"), (out.dtype != np.float64, f"dtype {out.dtype}"),
        (not out.flags.c_contiguous, "not C-contiguous"), (not out.flags.writeable, "read-only")) if bad]
    if problems:
        raise ValueError(f"out: {', '.join(problems)}; accepted a writeable C-contiguous float64 array of shape "
                         f"{shape} (vehicles, output times, n_y)")
