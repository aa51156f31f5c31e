"""Labelled results: an ``xarray.Dataset`` with dims (speed, time, state, parameter)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fwsens.analysis import normalized
from fwsens.simulation import Result


def to_dataset(results: Sequence[Result], attrs: dict[str, Any] | None = None):  # noqa: ANN201
    """Stack runs of one vehicle at several speeds (same model, time grid and input) into a Dataset.

    Data variables (SI units): ``states`` (speed, time, state), ``sensitivities`` and
    ``normalized`` (= 0.01 b_j d state/d b_j) (speed, time, state, parameter),
    ``steer`` (time) front wheel angle; coordinate ``value`` (parameter) holds b.

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.maneuvers import StepSteer
    >>> from fwsens.datasets import to_dataset
    >>> runs = [fwsens.simulate("bicycle_fws", speed_kmh=v, steer=StepSteer(), method="exact") for v in (40, 80)]
    >>> to_dataset(runs).sensitivities.sel(speed_kmh=80, state="r", parameter="Kf").shape
    (301,)
    """
    import xarray as xr

    if not results:
        raise ValueError("results: accepted a non-empty sequence of fwsens.Result")
    first = results[0]
    model = first.model
    for r in results[1:]:
        if r.model.name != model.name or r.t.shape != first.t.shape or np.any(r.t != first.t):
            raise ValueError("results: all runs must share the model and the time grid")
        if r.params != first.params:
            raise ValueError("results: all runs must share the vehicle (design variables)")
    speeds = np.array([r.speed_kmh for r in results])
    states = np.stack([r.states for r in results])
    sens = np.stack([r.sensitivities for r in results])
    b = np.array([first.params[n] for n in model.parameter_names])
    coords = {
        "speed_kmh": ("speed_kmh", speeds, {"units": "km/h"}),
        "time": ("time", first.t, {"units": "s"}),
        "state": ("state", list(model.state_names)),
        "parameter": ("parameter", list(model.parameter_names)),
        "value": ("parameter", b, {"description": "design variable values (SI, see parameter_unit)"}),
        "state_unit": ("state", [q.unit for q in model.states]),
        "parameter_unit": ("parameter", [q.unit for q in model.parameters]),
    }
    data = {
        "states": (("speed_kmh", "time", "state"), states, {"description": "state histories (SI)"}),
        "sensitivities": (("speed_kmh", "time", "state", "parameter"), sens,
                          {"description": "d state / d design variable (SI)"}),
        "normalized": (("speed_kmh", "time", "state", "parameter"), normalized(sens, b),
                       {"description": "0.01 * b_j * d state / d b_j: state change per +1% of b_j"}),
    }
    if first.steer is not None:
        data["steer"] = (("time",), first.steer(first.t), {"units": "rad", "description": "front wheel angle"})
    base_attrs = {"model": model.name, "method": first.method, "rtol": first.rtol, "atol": first.atol,
                  "maneuver": first.steer.describe() if first.steer is not None else ""}
    return xr.Dataset(data, coords=coords, attrs=base_attrs | (attrs or {}))
