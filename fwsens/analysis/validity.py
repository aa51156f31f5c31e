"""A model's outputs along a run (slip angles, lateral acceleration) with their sensitivities, and where the run
leaves the model's range of validity.

A model file declares outputs ``g(z, b, u; c)`` (``codegen.spec.Output``); the pipeline derives ``dg/dz`` and
``dg/db`` into the kernel (functions ``out``, ``out_z``, ``out_b``), so the outputs' sensitivities along a run are
``dg/db = dg/dz S + dg/db`` with the DDM sensitivities ``S``. An output may carry a limit, the model's range of
validity for it: the linear bicycle models hold for slip angles up to 4 deg and lateral accelerations up to
0.4 g (linear tyres, small angles); the nonlinear one for side slip up to 45 deg. :func:`excursions` says
where a run leaves that range, and by how much; ``fwsens run`` reports it in every output, its summary and on
stderr.

Examples
--------
>>> import fwsens
>>> from fwsens.maneuvers import StepSteer
>>> from fwsens import validity
>>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(steering_wheel_deg=60), method="exact")
>>> out = validity.outputs(res)
>>> out.names, out.values.shape, out.sensitivities.shape
(('alpha_f', 'alpha_r', 'a_y'), (301, 3), (301, 3, 6))
>>> print(validity.excursions(res)[-1].describe())  # doctest: +NORMALIZE_WHITESPACE
lateral acceleration reaches 0.986 g at t = 1.15 s, 2.5x its limit 0.4 g (linear tyres and small angles),
beyond it from t = 0 s
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fwsens import _core
from fwsens._resources import usable_cpus
from fwsens.model.inputs import evaluate_table, input_arrays
from fwsens.simulation.core import Result
from fwsens.units import KMH


@dataclass(frozen=True)
class Outputs:
    """A model's outputs along a run: ``values`` (n_t, n_o) and ``sensitivities`` (n_t, n_o, n_b), SI units."""

    t: np.ndarray
    values: np.ndarray
    sensitivities: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]
    parameter_names: tuple[str, ...]

    def output(self, name: str) -> np.ndarray:
        """The history of one output."""
        return self.values[:, self._index(name)]

    def sensitivity(self, name: str, parameter: str) -> np.ndarray:
        """d output / d parameter along the run."""
        if parameter not in self.parameter_names:
            raise ValueError(f"parameter {parameter!r}: accepted {list(self.parameter_names)}")
        return self.sensitivities[:, self._index(name), self.parameter_names.index(parameter)]

    def _index(self, name: str) -> int:
        if name not in self.names:
            raise ValueError(f"output {name!r}: accepted {list(self.names)}")
        return self.names.index(name)


#: Rows of a run whose outputs are evaluated at once: the kernels' whole-run arrays (n_t x outputs x design
#: variables) are never held for a long run, only the selection asked for.
OUTPUT_CHUNK = 1 << 16


def outputs(result: Result, *, names: Sequence[str] | None = None, wrt: Sequence[str] | None = None) -> Outputs:
    """The outputs of ``result``'s model along the run, and their sensitivities to the design variables.

    ``names`` selects outputs and ``wrt`` design variables (both in the order given; default: all): a fit asks
    only for its measured outputs and free variables.
    """
    model = result.model
    if result.steer is None:
        raise ValueError("result: no manoeuvre recorded (steer); accepted a Result of fwsens.simulate")
    sel = _indices("names", names, model.output_names)
    idx = _indices("wrt", wrt, model.parameter_names)
    n_o, n_z = len(model.outputs), model.n_z
    b = np.array([result.params[n] for n in model.parameter_names])
    c = np.array([result.speed_kmh * KMH])
    memo = input_arrays(result.steer)  # a built-in manoeuvre's arrays (a measured run's: not copied again)
    times, table = (memo.times, memo.values) if memo is not None else result.steer.table()
    cap = model.capsule()
    n_t = len(result.t)
    y, S = result.coupled, result.sensitivities
    threads = usable_cpus()
    values = np.empty((n_t, len(sel)))
    sens = np.empty((n_t, len(sel), len(idx)))
    for lo in range(0, n_t, OUTPUT_CHUNK):
        hi = min(lo + OUTPUT_CHUNK, n_t)
        t = result.t[lo:hi]
        # the input right-continuous, as the solvers see it; whole rows of the solution, of which the kernels read
        # the states (contiguous rows: no copy, where the states' columns would be copied for each kernel call)
        u = np.asarray(evaluate_table(times, table, t), dtype=float).reshape(hi - lo, -1)
        zc = y[lo:hi]
        values[lo:hi] = _core.call_kernel_many(cap, "out", t, zc, b, c, u, threads)[:, sel]
        if not idx:
            continue
        gz = _core.call_kernel_many(cap, "out_z", t, zc, b, c, u, threads).reshape(hi - lo, n_o, n_z)[:, sel]
        dg = _core.call_kernel_many(cap, "out_b", t, zc, b, c, u, threads).reshape(hi - lo, n_o, -1)[:, sel][:, :, idx]
        Sc = S[lo:hi][:, :, idx]
        for j in range(n_z):  # g_z S + g_b: n_z whole-array products (einsum of tiny matrices: 10x slower)
            dg += gz[:, :, j, None] * Sc[:, None, j, :]
        sens[lo:hi] = dg
    return Outputs(result.t, values, sens, tuple(model.output_names[k] for k in sel),
                   tuple(model.outputs[k]["unit"] for k in sel), tuple(model.parameter_names[k] for k in idx))


def _indices(field: str, wanted: Sequence[str] | None, known: Sequence[str]) -> list[int]:
    if wanted is None:
        return list(range(len(known)))
    if isinstance(wanted, str):
        raise ValueError(f"{field} = {wanted!r}: accepted a sequence of names of {', '.join(known)}")
    out = []
    for k, n in enumerate(wanted):
        if n not in known:
            raise ValueError(f"{field}[{k}] = {n!r}: unknown; accepted {', '.join(known)}")
        out.append(list(known).index(n))
    return out


@dataclass(frozen=True)
class Excursion:
    """Where a run leaves the range of validity of one output: ``|value| > limit`` (SI units)."""

    output: str
    description: str
    limit: float
    peak: float  # the largest |value| (signed)
    t_peak: float
    t_first: float  # the first output time beyond the limit
    note: str
    display_unit: str
    display_factor: float  # SI value of one display unit

    @property
    def ratio(self) -> float:
        """How far: the peak over the limit."""
        return abs(self.peak) / self.limit

    def describe(self) -> str:
        """One line: which output, how far, where, and why the limit is there."""
        f, unit = self.display_factor, self.display_unit
        return (f"{self.description} reaches {abs(self.peak) / f:.3g} {unit} at t = {self.t_peak:.3g} s, "
                f"{self.ratio:.2g}x its limit {self.limit / f:g} {unit} ({self.note})"
                + (f", beyond it from t = {self.t_first:.3g} s" if self.t_first < self.t_peak else ""))


def excursions(result: Result, limits: Mapping[str, float | None] | None = None, *,
               computed: Outputs | None = None) -> list[Excursion]:
    """The outputs of ``result`` that leave the model's range of validity, in the model's output order.

    ``limits`` overrides the model's limits by output name (SI units; None: no limit for that output);
    ``computed``: ``outputs(result)`` when the caller has it already (it is not computed again).
    """
    model = result.model
    limits = dict(limits or {})
    unknown = sorted(set(limits) - set(model.output_names))
    if unknown:
        raise ValueError(f"limits: unknown output(s) {unknown}; accepted {list(model.output_names)}")
    wanted = {o["name"]: limits.get(o["name"], o.get("limit")) for o in model.outputs}
    for name, lim in wanted.items():
        if lim is not None and not (np.isfinite(lim) and lim > 0):
            raise ValueError(f"limits[{name!r}] = {lim!r}: accepted a positive number (SI units) or None")
    if not any(v is not None for v in wanted.values()):
        return []
    limited = [n for n, lim in wanted.items() if lim is not None]
    out = outputs(result, names=limited, wrt=()) if computed is None else computed  # values only
    found = []
    for meta in model.outputs:
        lim = wanted[meta["name"]]
        if lim is None:
            continue
        j = out.names.index(meta["name"])
        mag = np.abs(out.values[:, j])
        beyond = np.flatnonzero(mag > lim)
        if len(beyond):
            k = int(np.argmax(mag))
            found.append(Excursion(meta["name"], meta["description"], float(lim), float(out.values[k, j]),
                                   float(out.t[k]), float(out.t[beyond[0]]), meta.get("limit_note", ""),
                                   meta.get("display_unit", meta["unit"]), float(meta.get("display_factor", 1.0))))
    return found


def summary(excursions_: list[Excursion]) -> str:
    """One line for all excursions of a run: each output's peak, where, and how far beyond its limit.

    Examples
    --------
    >>> e = Excursion("a_y", "lateral acceleration", 3.9, 7.8, 1.2, 0.5, "linear tyres", "g", 9.80665)
    >>> summary([e])
    'lateral acceleration 0.795 g at t = 1.2 s (2x its limit 0.398 g) (linear tyres)'
    """
    parts = [f"{e.description} {abs(e.peak) / e.display_factor:.3g} {e.display_unit} at "
             f"t = {e.t_peak:.3g} s ({e.ratio:.2g}x its limit {e.limit / e.display_factor:.3g} {e.display_unit})"
             for e in excursions_]
    notes = list(dict.fromkeys(e.note for e in excursions_ if e.note))
    return ", ".join(parts) + (f" ({'; '.join(notes)})" if notes else "")
