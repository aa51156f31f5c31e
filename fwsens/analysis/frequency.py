"""Frequency-domain sensitivity of linear models: transfer functions and their exact derivatives.

For ``z' = A z + B u`` and outputs ``y = C z + D u`` (side slip, yaw rate and
lateral acceleration ``a_y = V (beta' + r)``):

    G(jw)     = C (jwI - A)^-1 B + D
    dG/db_j   = dC/db_j X + C R (dA/db_j X + dB/db_j) + dD/db_j,   R = (jwI - A)^-1, X = R B

with ``dA/db_j``, ``dB/db_j`` read off the generated ``f_b`` kernel (for a linear
model ``f_b(z, u) = dA/db z + dB/db u``). Magnitude and phase sensitivities
follow from ``d|G|/db = Re(conj(G) dG/db) / |G|`` and ``dphase/db = Im(dG/db / G)``.

A nonlinear model is linearised at its straight-running equilibrium (steer 0) at each speed
(:func:`fwsens.analysis.linear.linearised`): its transfer functions are those of small steering
inputs about straight running, with the total derivatives of the linearisation; the response says
so (``FrequencyResponse.operating_point``, and a line in the products' provenance).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from fwsens import _display
from fwsens.analysis.linear import LinearSystem, from_model
from fwsens.model.core import Model, ParamsLike
from fwsens.provenance import Provenance
from fwsens.units import kmh_to_ms

#: What the response of a nonlinear model is (the CLI prints it, the provenance carries it).
LINEARISED = ("{model} is nonlinear: these are the transfer functions of its linearisation at straight running "
              "(the equilibrium at steer 0, at each speed), for small steering inputs about it; the derivatives are "
              "those of the linearisation, with its equilibrium's dependence on the design variables")
OUTPUTS = ("beta", "r", "a_y")
OUTPUT_UNITS = {"beta": "rad/rad", "r": "1/s", "a_y": "m/s^2/rad"}


@dataclass(frozen=True)
class FrequencyResponse:
    """``G`` (n_w, n_out) and ``dG`` (n_w, n_out, n_b), complex, per unit steer input."""

    omega: np.ndarray
    outputs: tuple[str, ...]
    parameter_names: tuple[str, ...]
    G: np.ndarray
    dG: np.ndarray
    #: each output's unit per rad of the input (:func:`response_outputs`)
    units: dict[str, str] = field(default_factory=dict)
    #: None for a linear model; for a nonlinear one the equilibrium (states, steer 0) it is linearised at
    operating_point: tuple[float, ...] | None = None

    @property
    def magnitude(self) -> np.ndarray:
        return np.abs(self.G)

    @property
    def phase(self) -> np.ndarray:
        """Unwrapped along frequency [rad]."""
        return np.unwrap(np.angle(self.G), axis=0)

    @property
    def d_magnitude(self) -> np.ndarray:
        """d|G|/db (n_w, n_out, n_b); NaN where G = 0 (|G| has no derivative there: a roll rate at w = 0)."""
        G = np.broadcast_to(self.G[..., None], self.dG.shape)
        out = np.full(self.dG.shape, np.nan)
        return np.divide(np.real(np.conj(G) * self.dG), np.abs(G), out=out, where=G != 0)

    @property
    def d_phase(self) -> np.ndarray:
        """d(phase)/db [rad per unit of b] (n_w, n_out, n_b); NaN where G = 0 (no phase there)."""
        G = np.broadcast_to(self.G[..., None], self.dG.shape)
        out = np.full(self.dG.shape, complex(np.nan, np.nan))
        return np.imag(np.divide(self.dG, G, out=out, where=G != 0))

    def __repr__(self) -> str:
        """One line: number of frequencies, their range, outputs and design variables.

        Returns
        -------
        str
            The summary (no arrays).
        """

        return (f"<fwsens FrequencyResponse: {len(self.omega)} frequencies in {_display.span(self.omega, 'rad/s')}, "
                f"outputs ({_display.names(self.outputs)}), design variables ({_display.names(self.parameter_names)})>")

    def _repr_html_(self) -> str:
        """A small HTML table: the frequency grid, then each output's gain at the lowest and highest frequency.

        Returns
        -------
        str
            HTML (escaped).
        """

        rows = [("frequencies", f"{len(self.omega)} in {_display.span(self.omega, 'rad/s')}"),
                ("design variables", _display.names(self.parameter_names))]
        mag = self.magnitude
        body = [(o, self.units.get(o, OUTPUT_UNITS.get(o, "")), _display.num(mag[0, k]) if len(mag) else "",
                 _display.num(mag[-1, k]) if len(mag) else "") for k, o in enumerate(self.outputs)]
        return _display.table("FrequencyResponse", rows, ("output", "unit", "|G| first", "|G| last"), body)

    def output(self, name: str) -> int:
        if name not in self.outputs:
            raise ValueError(f"output {name!r}: accepted {', '.join(self.outputs)}")
        return self.outputs.index(name)


def response_outputs(model: Model) -> dict[str, str]:
    """The outputs of a model's frequency response and their units (per rad of the input): beta, r and the lateral
    acceleration ``a_y = V (beta' + r)`` for a vehicle model with states beta and r (:data:`OUTPUTS`), then its other
    states; else every
    state of the model (a user's model with other states)."""
    every = {q.name: f"{q.unit}/rad" for q in model.states}
    if {"beta", "r"} <= set(model.state_names):  # then its other states (a roll angle, tyre forces) as they are
        return dict(OUTPUT_UNITS) | {k: v for k, v in every.items() if k not in OUTPUT_UNITS}
    return every


def system_matrices(model: Model, params: ParamsLike, speed_kmh: float):  # noqa: ANN201
    """A, B, C, D and their derivatives dA (n_b, n_z, n_z), dB, dC, dD for the outputs of
    :func:`response_outputs` (beta, r, a_y; or every state)."""
    if len(model.inputs) != 1:
        raise ValueError(f"model {model.name}: the frequency response needs a single steer input, the model has "
                         f"{len(model.inputs)}")
    return _matrices(model, from_model(model, params, speed_kmh, "the frequency response", linearise=True),
                     speed_kmh)


def _matrices(model: Model, sys: LinearSystem, speed_kmh: float):  # noqa: ANN202
    A, B, dA, dB = sys.A, sys.B, sys.dA, sys.dB
    nz, nb = model.n_z, model.n_b
    names = list(response_outputs(model))
    if names[: len(OUTPUTS)] != list(OUTPUTS):  # every state, as it is
        return (A, B, np.eye(nz), np.zeros((nz, 1)), dA, dB, np.zeros((nb, nz, nz)), np.zeros((nb, nz, 1)))
    V = kmh_to_ms(speed_kmh)
    ib, ir = model.state_names.index("beta"), model.state_names.index("r")
    n_out = len(names)
    C = np.zeros((n_out, nz))
    for row, name in enumerate(names):
        if name != "a_y":
            C[row, model.state_names.index(name)] = 1.0
    # a_y = V (beta' + r) = V (A[beta] z + B[beta] u + r)
    C[2] = V * A[ib]
    C[2, ir] += V
    D = np.zeros((n_out, 1))
    D[2, 0] = V * B[ib, 0]
    dC = np.zeros((nb, n_out, nz))
    dC[:, 2, :] = V * dA[:, ib, :]
    dD = np.zeros((nb, n_out, 1))
    dD[:, 2, 0] = V * dB[:, ib, 0]
    return A, B, C, D, dA, dB, dC, dD


def frequency_response(model: Model, params: ParamsLike, speed_kmh: float, omega: ArrayLike) -> FrequencyResponse:
    """Transfer functions from front-wheel steer to beta, r, a_y (or, for a model without those states, to every
    state: :func:`response_outputs`) and their exact parameter derivatives.

    Examples
    --------
    >>> import numpy as np, fwsens
    >>> from fwsens.frequency import frequency_response
    >>> fr = frequency_response(fwsens.load_model("bicycle_fws"), None, 80, np.array([0.0, 1.0]))
    >>> fr.dG.shape
    (2, 3, 6)
    """
    w = np.asarray(omega, dtype=float).ravel()
    if w.size == 0 or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("omega: accepted a non-empty array of finite frequencies >= 0 rad/s")
    if len(model.inputs) != 1:
        raise ValueError(f"model {model.name}: the frequency response needs a single steer input, the model has "
                         f"{len(model.inputs)}")
    sys = from_model(model, params, speed_kmh, "the frequency response", linearise=True)
    A, B, C, D, dA, dB, dC, dD = _matrices(model, sys, speed_kmh)
    nz, n_out = A.shape[0], C.shape[0]
    eye = np.eye(nz)
    G = np.empty((len(w), n_out), dtype=complex)
    dG = np.empty((len(w), n_out, model.n_b), dtype=complex)
    for k, wk in enumerate(w):
        M = 1j * wk * eye - A
        X = np.linalg.solve(M, B)  # (n_z, 1)
        G[k] = (C @ X + D)[:, 0]
        # R (dA X + dB) for every j at once, then C and the explicit output derivatives
        rhs = np.einsum("jab,bc->jac", dA, X) + dB  # (n_b, n_z, 1)
        RX = np.linalg.solve(M[None], rhs)  # (n_b, n_z, 1)
        dG[k] = (np.einsum("oa,jac->joc", C, RX) + np.einsum("joa,ac->joc", dC, X) + dD)[:, :, 0].T
    units = response_outputs(model)
    at = None if sys.operating_point is None else tuple(float(x) for x in sys.operating_point)
    return FrequencyResponse(w, tuple(units), model.parameter_names, G, dG, units, at)


@dataclass(frozen=True)
class YawResonance:
    """Yaw-rate resonance (peak of ``|G_r|``) and -3 dB bandwidth, with their derivatives."""

    peak_omega: float
    peak_gain: float
    bandwidth: float
    d_peak_omega: np.ndarray
    d_peak_gain: np.ndarray
    d_bandwidth: np.ndarray

    def __repr__(self) -> str:
        """One line: peak frequency, peak gain and bandwidth (the derivatives are attributes).

        Returns
        -------
        str
            The summary (no arrays).
        """

        return (f"<fwsens YawResonance: peak {_display.num(self.peak_gain)} 1/s at {_display.num(self.peak_omega)} "
                f"rad/s, bandwidth {_display.num(self.bandwidth)} rad/s, derivatives over {len(self.d_peak_omega)} "
                "design variables>")

    def _repr_html_(self) -> str:
        """A small HTML table of the three values and their derivatives.

        Returns
        -------
        str
            HTML (escaped).
        """

        body = [(j, _display.num(a), _display.num(b), _display.num(c))
                for j, (a, b, c) in enumerate(zip(self.d_peak_omega, self.d_peak_gain, self.d_bandwidth, strict=True))]
        return _display.table("YawResonance", [("peak omega", f"{_display.num(self.peak_omega)} rad/s"),
                                               ("peak gain", f"{_display.num(self.peak_gain)} 1/s"),
                                               ("bandwidth", f"{_display.num(self.bandwidth)} rad/s")],
                              ("design variable #", "d peak_omega", "d peak_gain", "d bandwidth"), body)


def yaw_resonance(model: Model, params: ParamsLike, speed_kmh: float, *, w_max: float = 100.0) -> YawResonance:
    """Peak of the yaw-rate gain and its -3 dB bandwidth (relative to the steady-state gain).

    Located on a fine grid and refined by Newton steps on ``d|G|^2/dw = 0`` and on
    ``|G(w)|^2 = |G(0)|^2 / 2``; derivatives by the implicit function theorem, the
    w-derivatives of ``|G|^2`` by central differences in w (their error enters only at
    second order). NaN where there is no resonance (monotone gain) or no bandwidth
    below ``w_max``.
    """
    b = model.params_vector(params)

    def g2(w: float) -> tuple[float, np.ndarray]:
        fr = frequency_response(model, b, speed_kmh, [w])
        i = fr.output("r")
        G = fr.G[0, i]
        return float(abs(G) ** 2), 2 * np.real(np.conj(G) * fr.dG[0, i])  # |G|^2 and d|G|^2/db

    grid = np.linspace(0, w_max, 4001)
    grid_response = frequency_response(model, b, speed_kmh, grid)
    mags = grid_response.magnitude[:, grid_response.output("r")] ** 2
    h = 1e-4
    k = int(np.argmax(mags))
    nan = np.full(model.n_b, np.nan)
    if 0 < k < len(grid) - 1:
        w = grid[k]
        for _ in range(8):  # Newton on the slope of |G|^2
            s = (g2(w + h)[0] - g2(w - h)[0]) / (2 * h)
            c = (g2(w + h)[0] - 2 * g2(w)[0] + g2(w - h)[0]) / h**2
            w -= s / c
        c = (g2(w + h)[0] - 2 * g2(w)[0] + g2(w - h)[0]) / h**2
        dslope_db = (g2(w + h)[1] - g2(w - h)[1]) / (2 * h)
        peak_w, d_peak_w = w, -dslope_db / c
        val, dval = g2(w)
        peak, d_peak = np.sqrt(val), dval / (2 * np.sqrt(val))  # envelope theorem: d|G|_peak/db = d|G|/db
    else:
        peak_w, d_peak_w, peak, d_peak = np.nan, nan, np.nan, nan
    dc, d_dc = g2(0.0)
    below = np.flatnonzero(mags < dc / 2)
    if below.size:
        w = grid[below[0]]
        for _ in range(8):  # Newton on |G|^2 - |G(0)|^2 / 2
            f = g2(w)[0] - dc / 2
            w -= f / ((g2(w + h)[0] - g2(w - h)[0]) / (2 * h))
        slope = (g2(w + h)[0] - g2(w - h)[0]) / (2 * h)
        bw, d_bw = w, -(g2(w)[1] - d_dc / 2) / slope
    else:
        bw, d_bw = np.nan, nan
    return YawResonance(float(peak_w), float(peak), float(bw), d_peak_w, d_peak, d_bw)


@dataclass(frozen=True, eq=False)
class FrequencyProducts:
    """Everything ``fwsens freq`` writes, computed once.

    Attributes
    ----------
    model
        Model name.
    responses
        Frequency response by speed [km/h].
    table
        Tidy ``speed_kmh, omega, output, magnitude, phase, parameter, d_magnitude, d_phase`` (SI,
        phase in rad, per rad of front wheel angle).
    resonance
        Tidy ``speed_kmh, peak_omega, peak_gain, bandwidth, parameter, d_peak_omega, d_peak_gain,
        d_bandwidth`` (:func:`yaw_resonance`).
    provenance
        The header of every file.
    """

    model: str
    responses: dict[float, FrequencyResponse]
    table: pd.DataFrame
    resonance: pd.DataFrame
    provenance: Provenance

    def __repr__(self) -> str:
        """One line: model, speeds and the sizes of the two tables.

        Returns
        -------
        str
            The summary (no tables).
        """

        return (f"<fwsens FrequencyProducts {self.model}: speeds ({_display.names(map(_display.num, self.responses))}) "
                f"km/h, table {len(self.table)} rows, resonance {len(self.resonance)} rows>")

    def _repr_html_(self) -> str:
        """A small HTML table of the contents.

        Returns
        -------
        str
            HTML (escaped).
        """

        return _display.table(f"FrequencyProducts {self.model}",
                              [("speeds", _display.names(map(_display.num, self.responses)) + " km/h"),
                               ("table", f"{len(self.table)} rows: {', '.join(map(str, self.table.columns))}"),
                               ("resonance", f"{len(self.resonance)} rows")])


#: Header note of the resonance table.
RESONANCE_NOTE = "yaw-rate resonance (peak of |G_r|, nan if monotone) and -3 dB bandwidth [rad/s]"


def frequency_products(model: Model, params: ParamsLike, speeds_kmh: Sequence[float],
                       omega: ArrayLike) -> FrequencyProducts:
    """Frequency responses, their sensitivities and the yaw resonance at every speed, as tidy tables.

    Examples
    --------
    >>> import numpy as np, fwsens
    >>> from fwsens.frequency import frequency_products
    >>> fp = frequency_products(fwsens.load_model("bicycle_fws"), None, [80.0], np.array([0.0, 1.0]))
    >>> len(fp.table), list(fp.resonance.columns[:4])
    (36, ['speed_kmh', 'peak_omega', 'peak_gain', 'bandwidth'])
    """
    b = model.params_vector(params)
    responses, tables, res_rows = {}, [], []
    for v in speeds_kmh:
        fr = responses[v] = frequency_response(model, b, v, omega)
        n_w, n_out, n_b = fr.dG.shape
        shape = (n_w, n_out, n_b)  # rows: frequency, then output, then design variable
        tables.append(pd.DataFrame({
            "speed_kmh": np.full(n_w * n_out * n_b, v),
            "omega": np.broadcast_to(fr.omega[:, None, None], shape).ravel(),
            "output": np.broadcast_to(np.array(fr.outputs, dtype=object)[None, :, None], shape).ravel(),
            "magnitude": np.broadcast_to(fr.magnitude[:, :, None], shape).ravel(),
            "phase": np.broadcast_to(fr.phase[:, :, None], shape).ravel(),
            "parameter": np.broadcast_to(np.array(fr.parameter_names, dtype=object), shape).ravel(),
            "d_magnitude": fr.d_magnitude.ravel(),
            "d_phase": fr.d_phase.ravel(),
        }))
        if "r" not in fr.outputs:  # no yaw rate: no yaw resonance
            continue
        yr = yaw_resonance(model, b, v)
        res_rows += [(v, yr.peak_omega, yr.peak_gain, yr.bandwidth, p, float(yr.d_peak_omega[j]),
                      float(yr.d_peak_gain[j]), float(yr.d_bandwidth[j])) for j, p in enumerate(model.parameter_names)]
    resonance = pd.DataFrame(res_rows, columns=["speed_kmh", "peak_omega", "peak_gain", "bandwidth", "parameter",
                                                "d_peak_omega", "d_peak_gain", "d_bandwidth"])
    provenance = Provenance(f"fwsens frequency response of {model.name}: per rad of front wheel angle; SI units; "
                            "phase in rad; d_* are derivatives with respect to each design variable"
                            + ("" if model.linear else f"; {LINEARISED.format(model=model.name)}"))
    return FrequencyProducts(model.name, responses, pd.concat(tables, ignore_index=True), resonance, provenance)
