"""Labelled results: an ``xarray.Dataset`` with dims (speed_kmh or sample, time, state, parameter).

Every variable and coordinate carries CF ``units`` and ``long_name`` attributes taken from the
model metadata (each quantity's ``unit`` and ``description``). The stacked arrays ``states``,
``sensitivities`` and ``normalized`` mix units (one per state, per state and design variable), so
they carry ``units`` only where all entries share one, and otherwise list them in
``units_by_state`` / ``units_by_element``; the per-quantity variables and coordinates (one data
variable per state, one coordinate per design variable) carry a single CF ``units`` each.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from fwsens.analysis import normalized
from fwsens.models import Model
from fwsens.simulation import BatchResult, Result

if TYPE_CHECKING:
    import xarray as xr


def _unit(unit: str) -> str:
    # the metadata writes dimensionless as "-"; CF (udunits) writes it "1"
    return "1" if unit in ("-", "") else unit


def _per(num: str, den: str) -> str:
    num, den = _unit(num), _unit(den)
    if den == "1":
        return num
    return f"({num})/({den})" if " " in den or "/" in den else f"{num}/{den}"


def _attrs(model: Model) -> dict[str, dict[str, str]]:
    """Attributes of the stacked variables (units only where uniform)."""
    su = [_unit(q.unit) for q in model.states]
    sens = [_per(s.unit, p.unit) for s in model.states for p in model.parameters]
    by_state = "; ".join(f"{q.name}: {_unit(q.unit)}" for q in model.states)
    by_elem = "; ".join(f"d{s.name}/d{p.name}: {_per(s.unit, p.unit)}" for s in model.states for p in model.parameters)
    out = {
        "states": {"long_name": "state histories"},
        "sensitivities": {"long_name": "derivative of each state with respect to each design variable"},
        "normalized": {"long_name": "state change per +1 % of each design variable (0.01 b_j d state / d b_j)"},
    }
    for key, units, note, name in (("states", su, by_state, "units_by_state"),
                                   ("sensitivities", sens, by_elem, "units_by_element"),
                                   ("normalized", su, by_state, "units_by_state")):
        if len(set(units)) == 1:
            out[key]["units"] = units[0]
        else:
            out[key][name] = note
    return out


def _coords(model: Model, t: np.ndarray) -> dict[str, Any]:
    return {
        "time": ("time", t, {"units": "s", "long_name": "time", "standard_name": "time"}),
        "state": ("state", list(model.state_names), {"long_name": "state"}),
        "parameter": ("parameter", list(model.parameter_names), {"long_name": "design variable"}),
    }


def _per_quantity(model: Model, dims: tuple[str, ...], states: np.ndarray, taken: set[str]) -> dict[str, Any]:
    """One data variable per state (its own CF units), skipping names that collide with a coordinate."""
    return {q.name: (dims, states[..., i], {"units": _unit(q.unit), "long_name": q.description})
            for i, q in enumerate(model.states) if q.name not in taken}


def _check_results(results: Sequence[Result]) -> Result:
    if not results or not all(isinstance(r, Result) for r in results):
        raise ValueError("results: accepted a non-empty sequence of fwsens.Result or a fwsens.BatchResult")
    first = results[0]
    for r in results[1:]:
        if r.model.name != first.model.name or r.t.shape != first.t.shape or np.any(r.t != first.t):
            raise ValueError("results: all runs must share the model and the time grid")
        if r.params != first.params:
            raise ValueError("results: all runs must share the vehicle (design variables)")
    return first


def to_dataset(results: Sequence[Result] | BatchResult, attrs: dict[str, Any] | None = None) -> xr.Dataset:
    """Stack runs into a labelled Dataset with CF ``units`` / ``long_name`` attributes.

    A sequence of :class:`~fwsens.Result` (one vehicle at several speeds: same model, time grid
    and input) gives dims (speed_kmh, time, state, parameter); a :class:`~fwsens.BatchResult`
    (N vehicles) gives dims (sample, time, state, parameter) with the speed and every design
    variable as coordinates along ``sample``.

    Data variables (SI units): ``states`` (speed_kmh | sample, time, state), ``sensitivities`` and
    ``normalized`` (= 0.01 b_j d state/d b_j) (speed_kmh | sample, time, state, parameter), one
    variable per state (e.g. ``beta``, ``r``) with its units, and ``steer`` (time), the front
    wheel angle, where the runs know their input. Coordinate ``value`` (parameter) holds b of a
    sequence of runs; each design variable is also a coordinate of its own (scalar for a
    sequence of runs, along ``sample`` for a batch) with its units.

    Parameters
    ----------
    results
        Runs of one vehicle at several speeds, or one batch.
    attrs
        Extra global attributes (e.g. provenance).

    Returns
    -------
    xarray.Dataset
        The labelled results.

    Raises
    ------
    ValueError
        If ``results`` is empty, not made of results, or the runs differ in model, time grid or vehicle.

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> from fwsens.datasets import to_dataset
    >>> runs = [fwsens.simulate("bicycle_fws", speed_kmh=v, steer=StepSteer(), method="exact") for v in (40, 80)]
    >>> ds = to_dataset(runs)
    >>> ds.sensitivities.sel(speed_kmh=80, state="r", parameter="Kf").shape
    (301,)
    >>> ds.r.attrs["units"], ds.Kf.attrs["units"]
    ('rad/s', 'N/rad')
    """
    import xarray as xr

    if isinstance(results, BatchResult):
        return _batch_dataset(results, attrs)
    if isinstance(results, Result):
        raise ValueError("results: accepted a sequence of fwsens.Result (use result.to_xarray() for one run)")
    first = _check_results(results)
    model = first.model
    speeds = np.array([r.speed_kmh for r in results], dtype=float)
    states = np.stack([r.states for r in results])
    sens = np.stack([r.sensitivities for r in results])
    b = np.array([first.params[n] for n in model.parameter_names])
    coords = _coords(model, first.t) | {
        "speed_kmh": ("speed_kmh", speeds, {"units": "km/h", "long_name": "forward speed"}),
        "value": ("parameter", b, {"long_name": "design variable value (SI; units on the coordinate of each)"}),
    }
    coords |= {q.name: ((), b[j], {"units": _unit(q.unit), "long_name": q.description})
               for j, q in enumerate(model.parameters) if q.name not in coords}
    at = _attrs(model)
    dims = ("speed_kmh", "time", "state", "parameter")
    data: dict[str, Any] = {
        "states": (dims[:3], states, at["states"]),
        "sensitivities": (dims, sens, at["sensitivities"]),
        "normalized": (dims, normalized(sens, b), at["normalized"]),
    }
    data |= _per_quantity(model, dims[:2], states, set(coords) | set(data) | {"steer"})
    if first.steer is not None:
        data["steer"] = (("time",), first.steer(first.t), {"units": "rad", "long_name": "front wheel angle"})
    base_attrs = {"model": model.name, "variant": model.variant, "method": first.method, "rtol": first.rtol,
                  "atol": first.atol, "maneuver": first.steer.describe() if first.steer is not None else "",
                  "Conventions": "CF-1.10"}
    return xr.Dataset(data, coords=coords, attrs=base_attrs | (attrs or {}))


def _batch_dataset(batch: BatchResult, attrs: dict[str, Any] | None) -> xr.Dataset:
    import xarray as xr

    model = batch.model
    P = np.asarray(batch.params, dtype=float)
    n = len(batch.y)
    coords = _coords(model, batch.t) | {
        "sample": ("sample", np.arange(n), {"long_name": "vehicle configuration (row of params)"}),
        "speed_kmh": ("sample", np.broadcast_to(np.asarray(batch.speeds_kmh, dtype=float), (n,)).copy(),
                      {"units": "km/h", "long_name": "forward speed"}),
    }
    coords |= {q.name: ("sample", P[:, j], {"units": _unit(q.unit), "long_name": q.description})
               for j, q in enumerate(model.parameters) if q.name not in coords}
    at = _attrs(model)
    dims = ("sample", "time", "state", "parameter")
    states, sens = batch.states, batch.sensitivities
    data: dict[str, Any] = {
        "states": (dims[:3], states, at["states"]),
        "sensitivities": (dims, sens, at["sensitivities"]),
        "normalized": (dims, normalized(sens, P[:, None, None, :]), at["normalized"]),
    }
    data |= _per_quantity(model, dims[:2], states, set(coords) | set(data))
    base_attrs = {"model": model.name, "variant": model.variant, "Conventions": "CF-1.10"}
    return xr.Dataset(data, coords=coords, attrs=base_attrs | (attrs or {}))
