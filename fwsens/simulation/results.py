"""What a simulation returns: :class:`Result`, :class:`BatchResult`, and their labelled xarray form.

:func:`to_dataset` stacks runs into an ``xarray.Dataset`` with dims (speed_kmh or sample, time, state,
parameter). Every variable and coordinate carries CF ``units`` and ``long_name`` attributes taken from the
model metadata (each quantity's ``unit`` and ``description``). The stacked arrays ``states``,
``sensitivities`` and ``normalized`` mix units (one per state, per state and design variable), so
they carry ``units`` only where all entries share one, and otherwise list them in
``units_by_state`` / ``units_by_element``; the per-quantity variables and coordinates (one data
variable per state, one coordinate per design variable) carry a single CF ``units`` each.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from fwsens import _display
from fwsens._validation import Choice, Interval
from fwsens.model.core import Model
from fwsens.model.inputs import Maneuver
from fwsens.units import cf_unit, parenthesised, quotient_unit

if TYPE_CHECKING:
    import xarray as xr


def normalized(sensitivities: ArrayLike, params: ArrayLike, fraction: float = 0.01) -> np.ndarray:
    """``fraction * b_j * dz_i/db_j``: the state change for a ``fraction`` change of b_j.

    ``sensitivities`` has the design variables on its last axis.
    """
    return fraction * np.asarray(sensitivities) * np.asarray(params, dtype=float)


def _deprecated_y(coupled: np.ndarray, shape: str, instead: str) -> np.ndarray:
    warnings.warn(f".y is deprecated and will be removed: it is the coupled vector {shape}, time first, not scipy's "
                  f"y (states, time); use .coupled for it, .states / .sensitivities, or {instead} for scipy's layout",
                  FutureWarning, stacklevel=3)
    return coupled


@dataclass(frozen=True)
class Result:
    """States and sensitivities of one run, SI units.

    ``sensitivities[k, i, j]`` is ``d state_i / d b_j`` at ``t[k]``; ``coupled`` (n_t, n_y) is the coupled
    vector the integrators solve, the states then ``vec(dz/db)`` row by row (``model.coupled_names``).
    """

    t: np.ndarray
    coupled: np.ndarray = field(repr=False)
    model: Model = field(repr=False)
    params: dict[str, float]
    speed_kmh: float
    method: str
    rtol: float
    atol: float
    stats: dict[str, Any]
    steer: Maneuver | None = field(default=None, repr=False)

    @property
    def y(self) -> np.ndarray:
        """Deprecated name of :attr:`coupled` (a FutureWarning): scipy's ``y`` is (n_states, n_t), this is not."""
        return _deprecated_y(self.coupled, "(n_t, n_y)", "res.states.T")

    @property
    def states(self) -> np.ndarray:
        """(n_t, n_z)"""
        return self.coupled[:, : self.model.n_z]

    @property
    def sensitivities(self) -> np.ndarray:
        """(n_t, n_z, n_b): d state / d design variable."""
        return self.coupled[:, self.model.n_z:].reshape(len(self.t), self.model.n_z, self.model.n_b)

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

    # ---- notebooks ------------------------------------------------------
    def __repr__(self) -> str:
        """One short line: model, variant, speed, method, grid, states, design variables, tolerances.

        Returns
        -------
        str
            The summary (no arrays).

        Examples
        --------
        >>> import fwsens
        >>> from fwsens.maneuvers import StepSteer
        >>> fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")  # doctest: +ELLIPSIS
        <fwsens.Result bicycle_fws at 80 km/h, method exact, n_t 301, t [0, 3] s, states (beta, r), design ...>
        """
        variant = f" (variant {self.model.variant})" if self.model.variant else ""
        return (f"<fwsens.Result {self.model.name}{variant} at {_display.num(self.speed_kmh)} km/h, "
                f"method {self.method}, n_t {len(self.t)}, t {_display.span(self.t)}, "
                f"states ({_display.names(self.model.state_names)}), "
                f"design variables ({_display.names(self.model.parameter_names)}), "
                f"rtol {self.rtol:g}, atol {self.atol:g}>")

    def _repr_html_(self) -> str:
        """A small HTML table for notebooks (the fields of :meth:`__repr__`, the input and the design variables).

        Returns
        -------
        str
            HTML (escaped).
        """
        m = self.model
        rows = [("model", m.name + (f" (variant {m.variant})" if m.variant else "")),
                ("speed", f"{_display.num(self.speed_kmh)} km/h"), ("method", self.method),
                ("time", f"{_display.span(self.t)}, {len(self.t)} points"),
                ("states", ", ".join(f"{q.name} [{q.unit}]" for q in m.states)),
                ("tolerances", f"rtol {self.rtol:g}, atol {self.atol:g}")]
        if self.steer is not None:
            rows.append(("input", self.steer.describe()))
        body = [(q.name, _display.num(self.params[q.name]), q.unit, q.description) for q in m.parameters]
        return _display.table("fwsens.Result", rows, ("design variable", "value", "unit", "description"), body)

    def to_xarray(self):  # noqa: ANN201 (xarray is imported lazily)
        """This run as a labelled ``xarray.Dataset``: dims (time, state, parameter), scalar ``speed_kmh``.

        The Dataset of :func:`fwsens.datasets.to_dataset` for this one run, with CF ``units`` and
        ``long_name`` attributes from the model metadata.

        Returns
        -------
        xarray.Dataset
            Variables ``states``, ``sensitivities``, ``normalized``, one per state, and ``steer``.

        Examples
        --------
        >>> import fwsens
        >>> from fwsens.maneuvers import StepSteer
        >>> ds = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact").to_xarray()
        >>> dict(ds.sensitivities.sizes), ds.r.attrs["units"]
        ({'time': 301, 'state': 2, 'parameter': 6}, 'rad/s')
        """
        return to_dataset([self]).isel(speed_kmh=0)

    def to_dataframe(self, fraction: float = 0.01):  # noqa: ANN201 (pandas is imported lazily)
        """The sensitivities as a tidy table: one row per (time, state, parameter).

        Columns ``time`` [s], ``state``, ``parameter``, ``value`` (``d state / d parameter``, SI)
        and ``normalized`` (``fraction * b_j * d state / d b_j``, in the state's unit). The
        units of each column are in ``frame.attrs["units"]``.

        Parameters
        ----------
        fraction
            Relative change of the design variable for ``normalized`` (0.01: +1 %).

        Returns
        -------
        pandas.DataFrame
            ``n_t * n_z * n_b`` rows, time varying slowest, then state, then parameter.

        Raises
        ------
        ValueError
            If ``fraction`` is not a finite number.

        Examples
        --------
        >>> import fwsens
        >>> from fwsens.maneuvers import StepSteer
        >>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")
        >>> df = res.to_dataframe()
        >>> list(df.columns), len(df)
        (['time', 'state', 'parameter', 'value', 'normalized'], 3612)
        >>> row = df[(df.state == "r") & (df.parameter == "Kf")].iloc[-1]
        >>> bool(row.value == res.sensitivity("r", "Kf")[-1])
        True
        """
        import pandas as pd

        fraction = Interval().check(fraction, "fraction")
        m = self.model
        n_t, n_z, n_b = len(self.t), m.n_z, m.n_b
        shape = (n_t, n_z, n_b)
        frame = pd.DataFrame({
            "time": np.broadcast_to(self.t[:, None, None], shape).ravel(),
            "state": np.broadcast_to(np.array(m.state_names, dtype=object)[None, :, None], shape).ravel(),
            "parameter": np.broadcast_to(np.array(m.parameter_names, dtype=object)[None, None, :], shape).ravel(),
            "value": self.sensitivities.ravel(),
            "normalized": self.normalized(fraction).ravel(),
        })
        frame.attrs["units"] = {"time": "s", "value": "state unit / parameter unit", "normalized": "state unit"} | {
            f"d{s.name}/d{p.name}": f"{s.unit} / {parenthesised(p.unit)}" for s in m.states for p in m.parameters}
        frame.attrs |= {"model": m.name, "speed_kmh": self.speed_kmh, "method": self.method}
        return frame

    def plot(self, ax: Any = None, kind: str = "states", states: Sequence[str] | str | None = None,
             parameters: Sequence[str] | str | None = None, fraction: float = 0.01) -> Any:
        """Plot states, sensitivities or normalized sensitivities against time, one panel per state.

        Axis labels and legends carry the units of the model metadata; no axis mixes units. Each label
        fits its panel: the y-label is the quantity and its unit, the panel title its description, the
        legend sits beside the panel, the time axis is labelled once, under the lowest panel.
        matplotlib is imported here, not when fwsens is imported.

        Parameters
        ----------
        ax
            A matplotlib Axes (one panel) or a sequence of Axes (one per state); None: a new figure.
        kind
            ``"states"``; ``"sensitivities"``: ``d state / d b_j`` in SI units where the design
            variables shown share one unit, else (rad/kg beside rad/m on one axis compares nothing)
            the normalized kind, which the panel title says; ``"normalized"``:
            ``fraction * b_j * d state / d b_j``, in the state's unit, comparable across b_j.
        states, parameters
            Names to show (default all); one name or a sequence.
        fraction
            Relative change for the normalized kind.

        Returns
        -------
        matplotlib.axes.Axes or numpy.ndarray
            The Axes for one state, else an array of Axes (one per state).

        Raises
        ------
        ValueError
            If ``kind`` or a name is unknown, or ``ax`` does not give one Axes per state.

        Examples
        --------
        >>> import matplotlib
        >>> matplotlib.use("Agg")
        >>> import fwsens
        >>> from fwsens.maneuvers import StepSteer
        >>> res = fwsens.simulate("bicycle_fws", speed_kmh=80, steer=StepSteer(), method="exact")
        >>> res.plot(kind="normalized", states="r").get_ylabel()
        'change of r [rad/s]'
        >>> res.plot(kind="sensitivities", states="r", parameters=["lf", "lr"]).get_ylabel()
        'dr/db [rad/s / m]'
        """
        kind = Choice(("states", "sensitivities", "normalized")).check(kind, "kind")
        m = self.model
        sel_s = [m.state_names[_index(m.state_names, s, "states")] for s in _names(states, m.state_names)]
        sel_p = [m.parameter_names[_index(m.parameter_names, p, "parameters")]
                 for p in _names(parameters, m.parameter_names)]
        qs = {q.name: q for q in m.states}
        qp = {q.name: q for q in m.parameters}
        units = list(dict.fromkeys(qp[p].unit for p in sel_p))
        mixed = kind == "sensitivities" and len(units) > 1
        if kind == "normalized" or mixed:
            fraction = Interval().check(fraction, "fraction")
        import matplotlib.pyplot as plt

        n = len(sel_s)
        ylabels = {s: _ylabel(s, qs[s].unit, kind, norm_shown=kind == "normalized" or mixed, unit=units[0])
                   for s in sel_s}
        # each panel as tall as its legend beside and its y-label (about 0.085 in a character at 10 pt) need
        panel = max(2.0, 0.5 + 0.19 * len(sel_p) * (kind != "states"),
                    0.7 + 0.085 * max(len(t) for t in ylabels.values()))
        fig = None
        if ax is None:
            fig, axes = plt.subplots(n, 1, sharex=True, squeeze=False, figsize=(7.2, 0.6 + panel * n),
                                     layout="constrained")
            axes = axes[:, 0]
        else:
            axes = np.atleast_1d(np.asarray(ax, dtype=object)).ravel()
            if len(axes) != n:
                raise ValueError(f"ax: {len(axes)} Axes given for {n} state(s) ({', '.join(sel_s)}); "
                                 "accepted one Axes per state")
        norm = self.normalized(fraction) if kind == "normalized" or mixed else None
        pct = f"{_num(100 * fraction)} %"
        for k, (a, s) in enumerate(zip(axes, sel_s, strict=True)):
            i, q = m.state_names.index(s), qs[s]
            title = f"{s}: {q.description}"
            if kind == "states":
                a.plot(self.t, self.states[:, i], label=f"{s} [{q.unit}]")
            else:
                for p in sel_p:
                    j = m.parameter_names.index(p)
                    if norm is not None:
                        a.plot(self.t, norm[:, i, j], label=f"{p} ({qp[p].description})")
                    else:
                        a.plot(self.t, self.sensitivities[:, i, j],
                               label=f"d{s}/d{p} [{q.unit} / {parenthesised(qp[p].unit)}]")
                if norm is not None:
                    title += (f"; normalized, the design variables' units differ ({', '.join(units)})" if mixed
                              else f"; change for +{pct} of each design variable")
                a.legend(fontsize="small", title="b: +" + pct if norm is not None else None, loc="upper left",
                         bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
            a.set_ylabel(ylabels[s])
            a.set_title(title, fontsize="medium", loc="left", wrap=True)
            if fig is None or k == n - 1:  # a shared time axis is labelled once, under the lowest panel
                a.set_xlabel("time [s]")
        if fig is not None:
            fig.suptitle(f"{m.name} at {_num(self.speed_kmh)} km/h ({self.method})", fontsize="medium")
        return axes[0] if n == 1 else axes


def _ylabel(state: str, state_unit: str, kind: str, norm_shown: bool, unit: str) -> str:
    """The y-label of a :meth:`Result.plot` panel: the quantity and its unit only (the title describes it)."""
    if kind == "states":
        return f"{state} [{state_unit}]"
    if norm_shown:
        return f"change of {state} [{state_unit}]"
    return f"d{state}/db [{state_unit} / {parenthesised(unit)}]"


@dataclass(frozen=True)
class BatchResult:
    """Solutions of N vehicles on one time grid: ``coupled`` (N, n_t, n_y), the coupled vector of each."""

    t: np.ndarray
    coupled: np.ndarray = field(repr=False)
    model: Model = field(repr=False)
    params: np.ndarray
    speeds_kmh: np.ndarray

    @property
    def y(self) -> np.ndarray:
        """Deprecated name of :attr:`coupled` (a FutureWarning)."""
        return _deprecated_y(self.coupled, "(N, n_t, n_y)", "batch.states")

    @property
    def states(self) -> np.ndarray:
        """(N, n_t, n_z)"""
        return self.coupled[..., : self.model.n_z]

    @property
    def sensitivities(self) -> np.ndarray:
        """(N, n_t, n_z, n_b): d state / d design variable."""
        return self.coupled[..., self.model.n_z:].reshape(*self.coupled.shape[:2], self.model.n_z, self.model.n_b)

    def __repr__(self) -> str:
        """One short line: model, number of vehicles, speed range, grid, states and design variables.

        Returns
        -------
        str
            The summary (no arrays).
        """
        m = self.model
        variant = f" (variant {m.variant})" if m.variant else ""
        return (f"<fwsens.BatchResult {m.name}{variant}: {len(self.coupled)} vehicles, speed "
                f"{_display.span(np.asarray(self.speeds_kmh), 'km/h')}, n_t {len(self.t)}, t {_display.span(self.t)}, "
                f"states ({_display.names(m.state_names)}), design variables ({_display.names(m.parameter_names)})>")

    def _repr_html_(self) -> str:
        """A small HTML table for notebooks: the fields of :meth:`__repr__` and the range of each design variable.

        Returns
        -------
        str
            HTML (escaped).
        """
        m = self.model
        P = np.asarray(self.params, dtype=float).reshape(-1, m.n_b)
        rows = [("model", m.name + (f" (variant {m.variant})" if m.variant else "")), ("vehicles", len(self.coupled)),
                ("speed", _display.span(np.asarray(self.speeds_kmh), "km/h")),
                ("time", f"{_display.span(self.t)}, {len(self.t)} points"),
                ("states", ", ".join(f"{q.name} [{q.unit}]" for q in m.states))]
        body = [(q.name, _display.num(P[:, j].min()) if len(P) else "", _display.num(P[:, j].max()) if len(P) else "",
                 q.unit) for j, q in enumerate(m.parameters)]
        return _display.table("fwsens.BatchResult", rows, ("design variable", "min", "max", "unit"), body)

    def to_dataset(self, attrs: dict[str, Any] | None = None):  # noqa: ANN201 (xarray is imported lazily)
        """The batch as a labelled ``xarray.Dataset``: dims (sample, time, state, parameter).

        The speed (``speed_kmh``) and every design variable (``m``, ``I``, ...) are coordinates
        along ``sample``; CF ``units`` / ``long_name`` attributes as in :func:`fwsens.datasets.to_dataset`.

        Parameters
        ----------
        attrs
            Extra global attributes.

        Returns
        -------
        xarray.Dataset
            Variables ``states``, ``sensitivities``, ``normalized`` and one per state.

        Examples
        --------
        >>> import numpy as np, fwsens
        >>> from fwsens.maneuvers import StepSteer
        >>> m = fwsens.load_model("bicycle_fws")
        >>> P = np.tile(m.params_vector(), (3, 1)) * [[1.0], [1.1], [1.2]]
        >>> ds = fwsens.simulate_batch(m, P, 80.0, StepSteer(), 3.0).to_dataset()
        >>> ds.sensitivities.dims, ds.m.dims
        (('sample', 'time', 'state', 'parameter'), ('sample',))
        """
        return to_dataset(self, attrs)


def _names(names: Sequence[str] | str | None, default: Sequence[str]) -> list[str]:
    if names is None:
        return list(default)
    if isinstance(names, str):
        return [names]
    return list(names)


def _num(x: float) -> str:
    return f"{x:.4g}"


def _index(names: Sequence[str], name: str, what: str) -> int:
    return list(names).index(Choice(names).check(name, what))




def _attrs(model: Model) -> dict[str, dict[str, str]]:
    """Attributes of the stacked variables (units only where uniform)."""
    su = [cf_unit(q.unit) for q in model.states]
    sens = [quotient_unit(s.unit, p.unit) for s in model.states for p in model.parameters]
    by_state = "; ".join(f"{q.name}: {cf_unit(q.unit)}" for q in model.states)
    by_elem = "; ".join(f"d{s.name}/d{p.name}: {quotient_unit(s.unit, p.unit)}"
                        for s in model.states for p in model.parameters)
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
    return {q.name: (dims, states[..., i], {"units": cf_unit(q.unit), "long_name": q.description})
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
    coords |= {q.name: ((), b[j], {"units": cf_unit(q.unit), "long_name": q.description})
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
    n = len(batch.coupled)
    coords = _coords(model, batch.t) | {
        "sample": ("sample", np.arange(n), {"long_name": "vehicle configuration (row of params)"}),
        "speed_kmh": ("sample", np.broadcast_to(np.asarray(batch.speeds_kmh, dtype=float), (n,)).copy(),
                      {"units": "km/h", "long_name": "forward speed"}),
    }
    coords |= {q.name: ("sample", P[:, j], {"units": cf_unit(q.unit), "long_name": q.description})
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
