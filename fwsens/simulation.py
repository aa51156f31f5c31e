"""One entry point for every backend: :func:`simulate`, and :func:`simulate_batch` for sweeps."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fwsens.maneuvers import Maneuver
from fwsens.models import Model, ParamsLike, load_model
from fwsens.solvers import METHODS, Problem
from fwsens.solvers import exact as _exact
from fwsens.solvers.base import snap_to_outputs
from fwsens.units import KMH

DEFAULT_N_OUT = 301


@dataclass(frozen=True)
class Result:
    """States and sensitivities of one run, SI units.

    ``sensitivities[k, i, j]`` is ``d state_i / d b_j`` at ``t[k]``.
    """

    t: np.ndarray
    y: np.ndarray = field(repr=False)
    model: Model = field(repr=False)
    params: dict[str, float]
    speed_kmh: float
    method: str
    rtol: float
    atol: float
    stats: dict[str, Any]
    steer: Maneuver | None = field(default=None, repr=False)

    @property
    def states(self) -> np.ndarray:
        """(n_t, n_z)"""
        return self.y[:, : self.model.n_z]

    @property
    def sensitivities(self) -> np.ndarray:
        """(n_t, n_z, n_b): d state / d design variable."""
        return self.y[:, self.model.n_z:].reshape(len(self.t), self.model.n_z, self.model.n_b)

    def state(self, name: str) -> np.ndarray:
        return self.states[:, _index(self.model.state_names, name, "state")]

    def sensitivity(self, state: str, parameter: str) -> np.ndarray:
        i = _index(self.model.state_names, state, "state")
        j = _index(self.model.parameter_names, parameter, "parameter")
        return self.sensitivities[:, i, j]

    def normalized(self, fraction: float = 0.01) -> np.ndarray:
        """``fraction * b_j * dz_i/db_j``: the state change for a ``fraction`` change of each b_j."""
        b = np.array([self.params[n] for n in self.model.parameter_names])
        return fraction * self.sensitivities * b[None, None, :]


@dataclass(frozen=True)
class BatchResult:
    """Solutions of N vehicles on one time grid: ``y`` (N, n_t, n_y)."""

    t: np.ndarray
    y: np.ndarray = field(repr=False)
    model: Model = field(repr=False)
    params: np.ndarray
    speeds_kmh: np.ndarray

    @property
    def states(self) -> np.ndarray:
        return self.y[..., : self.model.n_z]

    @property
    def sensitivities(self) -> np.ndarray:
        return self.y[..., self.model.n_z:].reshape(*self.y.shape[:2], self.model.n_z, self.model.n_b)


def _index(names: Sequence[str], name: str, what: str) -> int:
    if name not in names:
        raise ValueError(f"{what} {name!r}: accepted {list(names)}")
    return list(names).index(name)


def _check_time(t: Any, n_out: int) -> np.ndarray:
    if isinstance(t, (str, bytes)):
        raise ValueError(f"t = {t!r}: accepted an end time in (0, inf) s or an increasing array of times")
    if np.ndim(t) == 0:
        t_end = float(t)
        if not (math.isfinite(t_end) and t_end > 0):
            raise ValueError(f"t = {t!r}: accepted an end time in (0, inf) s or an increasing array of times")
        if isinstance(n_out, bool) or not isinstance(n_out, (int, np.integer)) or n_out < 2:
            raise ValueError(f"n_out = {n_out!r}: accepted an integer >= 2")
        return np.linspace(0.0, t_end, n_out)
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1 or arr.size < 2:
        raise ValueError(f"t: accepted a 1-D array of at least 2 times, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("t: all times must be finite")
    if np.any(np.diff(arr) <= 0):
        k = int(np.argmax(np.diff(arr) <= 0))
        raise ValueError(f"t: times must be strictly increasing (t[{k}] = {arr[k]:g} >= t[{k + 1}] = {arr[k + 1]:g})")
    return arr


def _check_tolerances(rtol: float, atol: float) -> tuple[float, float]:
    for name, v in (("rtol", rtol), ("atol", atol)):
        if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and 0 <= v < 1):
            raise ValueError(f"{name} = {v!r} is out of range; accepted [0, 1)")
    if rtol == 0 and atol == 0:
        raise ValueError("rtol and atol are both 0; accepted: at least one in (0, 1)")
    return float(rtol), float(atol)


def _check_speed(model: Model, speed_kmh: Any) -> float:
    (v,) = [q for q in model.fixed if q.name == "V"] or [None]
    if v is None:
        raise ValueError(f"model {model.name} has no speed parameter V; pass fixed=... instead")
    try:
        s = float(speed_kmh)
    except (TypeError, ValueError):
        raise ValueError(f"speed_kmh = {speed_kmh!r} is not a number; accepted (0, {v.upper / KMH:g}] km/h") from None
    if not (math.isfinite(s) and s > 0 and s * KMH <= v.upper):
        raise ValueError(f"speed_kmh = {speed_kmh!r} is out of range; accepted (0, {v.upper / KMH:g}] km/h")
    return s


def _resolve_model(model: Model | str, variant: str) -> Model:
    if isinstance(model, str):
        model = load_model(model)
    if not isinstance(model, Model):
        raise ValueError(f"model: accepted a model name or fwsens.Model, got {type(model).__name__}")
    return model.with_variant(variant) if variant else model


_CVODES_OPTIONS = ("nonlinear", "max_steps", "max_order", "h_max", "local_safety")
#: Backend options each method reads (fd passes the rest on to its base backend).
OPTIONS = {
    "cvodes": _CVODES_OPTIONS,
    "cvodes-sens": _CVODES_OPTIONS,
    "lsoda": ("local_safety",),
    "vode-adams": ("max_steps", "max_order", "local_safety"),
    "exact": (),
    "fd": ("fd_base", "fd_step") + _CVODES_OPTIONS,
}


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: accepted {', '.join(METHODS)}")
    return method


def _check_options(method: str, options: dict[str, Any]) -> dict[str, Any]:
    accepted = OPTIONS.get(method, ())
    for key, value in options.items():
        if key not in accepted:
            raise ValueError(f"option {key!r} is not used by method {method!r}; accepted: "
                             f"{', '.join(accepted) if accepted else 'none'}")
        if key == "max_steps" and not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ValueError(f"max_steps = {value!r}: accepted an integer >= 1")
        if key == "max_order":
            hi = 12  # Adams-Moulton orders in CVODES and VODE
            if not (isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= hi):
                raise ValueError(f"max_order = {value!r}: accepted an integer in [1, {hi}]")
        if key == "h_max" and not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"h_max = {value!r}: accepted a step in [0, inf) s (0: no limit)")
    return options


def _check_steer(steer: Any) -> Maneuver:
    if not isinstance(steer, Maneuver):
        raise ValueError(
            f"steer: accepted a manoeuvre from fwsens.maneuvers (e.g. StepSteer()), got {type(steer).__name__}"
        )
    return steer


def _problem(model: Model, b: np.ndarray, c: np.ndarray, steer: Maneuver, t: np.ndarray, z0: Any,
             rtol: float, atol: float, options: dict[str, Any]) -> Problem:
    times, values = steer.table()
    if np.abs(values).max() > np.pi / 2:
        raise ValueError(f"steer: front wheel angle {np.rad2deg(np.abs(values).max()):.4g} deg; "
                         "accepted |angle| <= 90 deg at the front wheels")
    y0 = np.zeros(model.n_y)
    if z0 is not None:
        z = np.asarray(z0, dtype=float).ravel()
        if z.shape != (model.n_z,) or not np.all(np.isfinite(z)):
            raise ValueError(f"z0: accepted {model.n_z} finite values for {list(model.state_names)}")
        y0[: model.n_z] = z
    bps = steer.breakpoints(t[0], t[-1])
    if len(bps):
        bps = snap_to_outputs(bps, t)
        bps = np.unique(bps[(bps > t[0]) & (bps < t[-1])])
    return Problem(model, b, c, times, values, bps, t, y0, rtol, atol, options)


def simulate(
    model: Model | str,
    params: ParamsLike = None,
    *,
    speed_kmh: float,
    steer: Maneuver,
    t: Any = 3.0,
    method: str = "cvodes",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    z0: Sequence[float] | None = None,
    variant: str = "",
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
        Forward speed [km/h].
    steer
        Front-wheel steering input from :mod:`fwsens.maneuvers`.
    t
        Output times [s] (strictly increasing), or an end time for ``n_out``
        equally spaced outputs from 0.
    method
        A name in :data:`fwsens.solvers.METHODS`: ``cvodes``, ``cvodes-sens``,
        ``lsoda``, ``vode-adams``, ``exact`` (linear models) or ``fd``.
    rtol, atol
        Tolerances of the integrating backends, for states and sensitivities alike.
    z0
        Initial state (default at rest); sensitivities start at zero.
    variant
        Kernel variant, e.g. a printed-equation replay (``"printed_A5"``).
    **options
        Backend options (``nonlinear``, ``max_steps``, ``max_order``, ``h_max``,
        ``fd_base``, ``fd_step``).

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), t=3.0, method="exact")
    >>> res.sensitivities.shape
    (301, 2, 6)
    """
    model = _resolve_model(model, variant)
    b = model.params_vector(params)
    speed = _check_speed(model, speed_kmh)
    steer = _check_steer(steer)
    tt = _check_time(t, n_out)
    rtol, atol = _check_tolerances(rtol, atol)
    method = _check_method(method)
    options = _check_options(method, options)
    problem = _problem(model, b, np.array([speed * KMH]), steer, tt, z0, rtol, atol, options)
    sol = METHODS[method](problem)
    return Result(tt, sol.y, model, dict(zip(model.parameter_names, b.tolist())), speed, method,
                  rtol, atol, sol.stats, steer)


def _speeds_for(P: np.ndarray, speeds_kmh: Any) -> np.ndarray:
    s = np.asarray(speeds_kmh, dtype=float)
    if s.ndim > 1 or (s.ndim == 1 and s.shape[0] not in (1, P.shape[0])):
        raise ValueError(f"speeds_kmh: accepted one speed or {P.shape[0]} (one per row of params), got shape {s.shape}")
    return np.broadcast_to(s, (P.shape[0],)).copy()


def _check_params_array(model: Model, params: Any) -> np.ndarray:
    try:
        P = np.asarray(params, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"params: accepted an array of numbers of shape (N, {model.n_b})") from None
    if P.ndim != 2 or P.shape[1] != model.n_b or P.shape[0] < 1:
        raise ValueError(f"params: accepted an array of shape (N, {model.n_b}) in the order "
                         f"{list(model.parameter_names)}, got {P.shape}")
    for j, q in enumerate(model.parameters):
        col = P[:, j]
        bad = ~np.isfinite(col)
        if q.lower is not None:
            bad |= (col <= q.lower) if q.lower_open else (col < q.lower)
        if q.upper is not None:
            bad |= col > q.upper
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(
                f"params[{k}, {j}] ({q.name}) = {float(col[k])!r} is out of range; accepted {q.accepted()} {q.unit}"
            )
    return P


def iter_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "exact",
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
    _out: np.ndarray | None = None,
    **options: Any,
) -> Iterator[tuple[slice, BatchResult]]:
    """Solve N vehicles chunk by chunk; yields ``(rows, chunk result)``.

    Memory is bounded by one chunk (``chunk_size * n_t * n_y`` doubles); the
    chunk's arrays are reused, so copy what you keep.
    """
    model = _resolve_model(model, variant)
    P = _check_params_array(model, params)
    speeds = _speeds_for(P, speeds_kmh)
    for k, s in enumerate(speeds):
        try:
            _check_speed(model, float(s))
        except ValueError as exc:
            raise ValueError(f"speeds_kmh[{k}]: {exc}") from None
    steer = _check_steer(steer)
    tt = _check_time(t, n_out)
    rtol, atol = _check_tolerances(rtol, atol)
    method = _check_method(method)
    options = _check_options(method, options)
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size = {chunk_size!r}: accepted an integer >= 1")
    N = P.shape[0]
    C = (speeds * KMH)[:, None]
    threads = _exact.default_threads() if n_threads is None else int(n_threads)
    if threads < 1:
        raise ValueError(f"n_threads = {n_threads!r}: accepted an integer >= 1")
    if method == "exact":
        times, values = steer.table()
        plan = _exact.plan(tt, times, values)
        buf = np.empty((min(chunk_size, N), len(tt), model.n_y)) if _out is None else None
        for start in range(0, N, chunk_size):
            rows = slice(start, min(start + chunk_size, N))
            n = rows.stop - rows.start
            target = buf[:n] if _out is None else _out[rows]
            out = _exact.propagate(model, P[rows], C[rows], plan, np.zeros(model.n_y), target, threads)
            yield rows, BatchResult(tt, out, model, P[rows], speeds[rows])
        return
    for start in range(0, N, chunk_size):
        rows = slice(start, min(start + chunk_size, N))
        ys = []
        for i in range(rows.start, rows.stop):
            problem = _problem(model, P[i], C[i], steer, tt, None, rtol, atol, options)
            ys.append(METHODS[method](problem).y)
        yield rows, BatchResult(tt, np.stack(ys), model, P[rows], speeds[rows])


def simulate_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "exact",
    reduce: Callable[[BatchResult], Any] | None = None,
    **kwargs: Any,
) -> BatchResult | list[Any]:
    """Solve N vehicles (rows of ``params``, shape (N, n_b)) at ``speeds_kmh`` (N,) or one speed.

    Without ``reduce`` returns every solution as one :class:`BatchResult`
    (memory grows with N). With ``reduce`` calls it on each chunk and returns
    the list of its results, so memory stays bounded by one chunk.

    Examples
    --------
    >>> import numpy as np, fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> m = fwsens.load_model("bicycle_fws")
    >>> P = np.tile([m.nominal[n] for n in m.parameter_names], (4, 1))
    >>> fwsens.simulate_batch(m, P, [20, 40, 60, 80], StepSteer(), 3.0).sensitivities.shape
    (4, 301, 2, 6)
    """
    if reduce is not None:
        out = []
        for _, chunk in iter_batch(model, params, speeds_kmh, steer, t, method=method, **kwargs):
            r = reduce(chunk)
            # a view into the chunk buffer would be overwritten by the next chunk
            out.append(r.copy() if isinstance(r, np.ndarray) and np.shares_memory(r, chunk.y) else r)
        return out
    model = _resolve_model(model, kwargs.pop("variant", ""))
    P = _check_params_array(model, params)
    speeds = _speeds_for(P, speeds_kmh)
    tt = _check_time(t, kwargs.pop("n_out", DEFAULT_N_OUT))
    out = np.empty((P.shape[0], len(tt), model.n_y))
    # exact: chunks are written straight into the final array (no copies)
    direct = {"_out": out} if method == "exact" else {}
    for rows, chunk in iter_batch(model, P, speeds, steer, tt, method=method, **direct, **kwargs):
        if not direct:
            out[rows] = chunk.y
    return BatchResult(tt, out, model, P, speeds)
