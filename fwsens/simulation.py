"""One entry point for every backend: :func:`simulate`, and :func:`simulate_batch` for sweeps."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, overload

import numpy as np

from fwsens._validation import Choice, Integer, Interval
from fwsens.maneuvers import Maneuver
from fwsens.models import Model, ParamsLike, load_model
from fwsens.solvers import METHODS, Backend, Problem
from fwsens.solvers import exact as _exact
from fwsens.solvers.base import check_finite, snap_to_outputs
from fwsens.units import KMH, ms_to_kmh

DEFAULT_N_OUT = 301
#: rtol and atol, each; at least one of them positive.
TOLERANCE = Interval(0, 1, lower_open=False)
#: Largest front wheel angle of a manoeuvre [rad] (the models are written for |angle| < 90 deg).
MAX_FRONT_WHEEL = np.pi / 2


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
    return list(names).index(Choice(names).check(name, what))


def speed_range(model: Model) -> Interval:
    """The speeds [km/h] ``model`` accepts: the range of its fixed quantity V, converted at the edge.

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.simulation import speed_range
    >>> str(speed_range(fwsens.load_model("bicycle_fws")))
    '(0, 540] km/h'
    """
    v = next((q for q in model.fixed if q.name == "V"), None)
    if v is None:
        raise ValueError(f"model {model.name} has no speed parameter V (its fixed quantities: "
                         f"{', '.join(model.fixed_names) or 'none'}), so speed_kmh does not apply")
    iv = v.interval
    return Interval(ms_to_kmh(iv.lower), ms_to_kmh(iv.upper), iv.lower_open, iv.upper_open, "km/h")


def _check_time(t: Any, n_out: Any) -> np.ndarray:
    if isinstance(t, (str, bytes)):
        raise ValueError(f"t = {t!r}: accepted an end time in {Interval(0, unit='s')} or an increasing array of times")
    if np.ndim(t) == 0:
        t_end = Interval(0, unit="s").check(t, "t", note="an end time, or an increasing array of times")
        return np.linspace(0.0, t_end, Integer(2).check(n_out, "n_out"))
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1 or arr.size < 2:
        raise ValueError(f"t: accepted a 1-D array of at least 2 times, got shape {arr.shape}")
    Interval(unit="s").check_array(arr, "t")
    if np.any(np.diff(arr) <= 0):
        k = int(np.argmax(np.diff(arr) <= 0))
        raise ValueError(f"t: times must be strictly increasing (t[{k}] = {arr[k]:g} >= t[{k + 1}] = {arr[k + 1]:g})")
    return arr


def check_tolerances(rtol: Any, atol: Any) -> tuple[float, float]:
    """``(rtol, atol)`` as floats, each in [0, 1) and not both 0 (simulate, simulate_batch, config files)."""
    rtol, atol = TOLERANCE.check(rtol, "rtol"), TOLERANCE.check(atol, "atol")
    if rtol == 0 and atol == 0:
        raise ValueError("rtol and atol are both 0; accepted: at least one in (0, 1)")
    return rtol, atol


def _resolve_model(model: Model | str, variant: str) -> Model:
    if isinstance(model, str):
        model = load_model(model)
    if not isinstance(model, Model):
        raise ValueError(f"model: accepted a model name or fwsens.Model, got {type(model).__name__}")
    return model.with_variant(variant) if variant else model


def _backend(method: Any) -> Backend:
    """The backend record named ``method``, or a ValueError listing the accepted names."""
    return METHODS[Choice(METHODS).check(method, "method")]


def _check_steer(steer: Any) -> Maneuver:
    if not isinstance(steer, Maneuver):
        raise ValueError(
            f"steer: accepted a manoeuvre from fwsens.maneuvers (e.g. StepSteer()), got {type(steer).__name__}"
        )
    _, values = steer.table()
    if np.abs(values).max() > MAX_FRONT_WHEEL:
        raise ValueError(f"steer: front wheel angle {np.rad2deg(np.abs(values).max()):.4g} deg; "
                         f"accepted |angle| <= {np.rad2deg(MAX_FRONT_WHEEL):g} deg at the front wheels")
    return steer


def _check_params_array(model: Model, params: Any) -> np.ndarray:
    try:
        P = np.asarray(params, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"params: accepted an array of numbers of shape (N, {model.n_b})") from None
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
    if s.ndim > 1 or (s.ndim == 1 and s.shape[0] not in (1, P.shape[0])):
        raise ValueError(f"speeds_kmh: accepted one speed or {P.shape[0]} (one per row of params), got shape {s.shape}")
    return np.broadcast_to(s, (P.shape[0],)).copy()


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
              batch: bool) -> _Request:
    """The one validation of simulate and simulate_batch (``batch``: params (N, n_b), N speeds or one)."""
    model = _resolve_model(model, variant)
    if batch:
        P = _check_params_array(model, params)
        speeds = _check_speeds(model, P, speed_kmh)
    else:
        P = model.params_vector(params)[None, :]
        speeds = np.array([speed_range(model).check(speed_kmh, "speed_kmh")])
    steer = _check_steer(steer)
    tt = _check_time(t, n_out)
    rtol, atol = check_tolerances(rtol, atol)
    chosen = _backend(method)
    opts = chosen.parse_options(options)
    y0 = np.zeros(model.n_y)
    if z0 is not None:
        z = np.asarray(z0, dtype=float).ravel()
        if z.shape != (model.n_z,) or not np.all(np.isfinite(z)):
            raise ValueError(f"z0: accepted {model.n_z} finite values for {list(model.state_names)}")
        y0[: model.n_z] = z
    times, values = steer.table()
    bps = steer.breakpoints(tt[0], tt[-1])
    if len(bps):
        bps = snap_to_outputs(bps, tt)
        bps = np.unique(bps[(bps > tt[0]) & (bps < tt[-1])])
    C = (speeds * KMH)[:, None]
    problem = Problem(model, P[0], C[0], times, values, bps, tt, y0, rtol, atol, opts)
    return _Request(model, chosen, P, speeds, C, problem)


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
        Forward speed [km/h], in :func:`speed_range` of the model.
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
    req = _validate(model, params, speed_kmh, steer, t, n_out=n_out, z0=z0, rtol=rtol, atol=atol, method=method,
                    options=options, variant=variant, batch=False)
    sol = req.backend.solve(req.problem)
    p = req.problem
    return Result(p.t, sol.y, req.model, dict(zip(req.model.parameter_names, p.b.tolist())),
                  float(req.speeds_kmh[0]), req.backend.name, p.rtol, p.atol, sol.stats, steer)


def _chunks(req: _Request, chunk_size: int, n_threads: int,
            out: np.ndarray | None) -> Iterator[tuple[slice, BatchResult]]:
    """Solve a validated batch chunk by chunk, into ``out`` when given, else into one reused chunk buffer."""
    p, N = req.problem, req.params.shape[0]
    buf = np.empty((min(chunk_size, N), len(p.t), req.model.n_y)) if out is None else out
    for start in range(0, N, chunk_size):
        rows = slice(start, min(start + chunk_size, N))
        target = buf[: rows.stop - rows.start] if out is None else buf[rows]
        if req.backend.batch is not None:
            y = req.backend.batch(p, req.params[rows], req.fixed[rows], out=target, n_threads=n_threads)
        else:
            for k, i in enumerate(range(rows.start, rows.stop)):
                target[k] = req.backend.solve(dataclasses.replace(p, b=req.params[i], c=req.fixed[i])).y
            y = target
        check_finite(y, req.backend.name, first_row=rows.start)
        yield rows, BatchResult(p.t, y, req.model, req.params[rows], req.speeds_kmh[rows])


def _validate_batch(model: Model | str, params: Any, speeds_kmh: Any, steer: Any, t: Any, method: Any,
                    chunk_size: Any, n_threads: Any, rtol: Any, atol: Any, n_out: Any, variant: str,
                    options: Mapping[str, Any]) -> tuple[_Request, int, int]:
    req = _validate(model, params, speeds_kmh, steer, t, n_out=n_out, z0=None, rtol=rtol, atol=atol, method=method,
                    options=options, variant=variant, batch=True)
    chunk_size = Integer(1).check(chunk_size, "chunk_size")
    threads = _exact.default_threads() if n_threads is None else Integer(1).check(n_threads, "n_threads")
    return req, chunk_size, threads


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
    **options: Any,
) -> Iterator[tuple[slice, BatchResult]]:
    """Solve N vehicles chunk by chunk; yields ``(rows, chunk result)``.

    Validated exactly like :func:`simulate` (one function for both). Memory is
    bounded by one chunk (``chunk_size * n_t * n_y`` doubles); the chunk's
    arrays are reused, so copy what you keep. A backend with a batch path
    (``exact``) solves a chunk at once, OpenMP over ``n_threads``; the others
    solve row by row. A non-finite solution raises :class:`fwsens.SolverError`
    naming the row.

    Examples
    --------
    >>> import numpy as np, fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> m = fwsens.load_model("bicycle_fws")
    >>> P = np.tile([m.nominal[n] for n in m.parameter_names], (3, 1))
    >>> [rows.stop for rows, _ in fwsens.iter_batch(m, P, 80, StepSteer(), chunk_size=2)]
    [2, 3]
    """
    req, chunk_size, threads = _validate_batch(model, params, speeds_kmh, steer, t, method, chunk_size, n_threads,
                                               rtol, atol, n_out, variant, options)
    return _chunks(req, chunk_size, threads, None)


@overload
def simulate_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "exact",
    reduce: None = None,
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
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
    method: str = "exact",
    reduce: Callable[[BatchResult], Any],
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
    **options: Any,
) -> list[Any]: ...


def simulate_batch(
    model: Model | str,
    params: Any,
    speeds_kmh: Any,
    steer: Maneuver,
    t: Any = 3.0,
    *,
    method: str = "exact",
    reduce: Callable[[BatchResult], Any] | None = None,
    chunk_size: int = 128,
    n_threads: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    n_out: int = DEFAULT_N_OUT,
    variant: str = "",
    **options: Any,
) -> BatchResult | list[Any]:
    """Solve N vehicles (rows of ``params``, shape (N, n_b)) at ``speeds_kmh`` (N,) or one speed.

    Without ``reduce`` returns every solution as one :class:`BatchResult`
    (memory grows with N). With ``reduce`` calls it on each chunk and returns
    the list of its results, so memory stays bounded by one chunk. Arguments
    as for :func:`iter_batch`.

    Examples
    --------
    >>> import numpy as np, fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> m = fwsens.load_model("bicycle_fws")
    >>> P = np.tile([m.nominal[n] for n in m.parameter_names], (4, 1))
    >>> fwsens.simulate_batch(m, P, [20, 40, 60, 80], StepSteer(), 3.0).sensitivities.shape
    (4, 301, 2, 6)
    """
    req, chunk_size, threads = _validate_batch(model, params, speeds_kmh, steer, t, method, chunk_size, n_threads,
                                               rtol, atol, n_out, variant, options)
    if reduce is not None:
        parts = []
        for _, chunk in _chunks(req, chunk_size, threads, None):
            r = reduce(chunk)
            # a view into the chunk buffer would be overwritten by the next chunk
            parts.append(r.copy() if isinstance(r, np.ndarray) and np.shares_memory(r, chunk.y) else r)
        return parts
    out = np.empty((req.params.shape[0], len(req.problem.t), req.model.n_y))
    for _ in _chunks(req, chunk_size, threads, out):  # chunks are written straight into out (no copies)
        pass
    return BatchResult(req.problem.t, out, req.model, req.params, req.speeds_kmh)
