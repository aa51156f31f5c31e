"""Measured test runs: the data format, reading with one-line errors, and synthetic data from a model.

A **run** is one test drive at constant speed: a table with a time column, the steering input and any of
the channels the model can produce (its states and outputs: yaw rate ``r``, side slip ``beta``, lateral
acceleration ``a_y``, slip angles, ...). The format, CSV or Parquet::

    # comment lines start with '#'
    t [s],delta_f [deg],r [deg/s],a_y [m/s^2]
    0,0,0,0
    0.01,0.0417,0.0019,0.0032
    ...

- Every column name carries its unit in brackets, or the sidecar gives it (``units``). Accepted units:
  time ``s``, ``ms``; angles ``rad``, ``deg``; angular rates ``rad/s``, ``deg/s``; accelerations ``m/s^2``, ``g``;
  lengths ``m``; dimensionless ``-``. A unit that does not fit the channel (``r [m/s^2]``) is refused.
- The time column ``t`` (or ``time``) starts at 0 and increases strictly; the vehicle drives straight ahead
  at steady speed at ``t = 0`` (states at rest, as :func:`fwsens.simulate` starts).
- The input is the front wheel angle ``delta_f`` (or ``steer``), or the steering-wheel angle
  ``steering_wheel`` with the sidecar's ``steering_ratio``. It is the model's input between the samples by
  linear interpolation (:class:`fwsens.maneuvers.Tabulated`): sample fast enough for that to hold.
- Channel names are the model's state and output names (``fwsens.load_model(name).state_names``,
  ``output_names``) or the aliases ``yaw_rate``, ``side_slip``, ``lateral_acceleration``.
- Every cell is a finite number: a missing value, NaN or text is refused with its line (CSV: the file's line,
  counted from 1 with comments and blank lines; Parquet: the row, counted from 0).

The **sidecar** ``<file stem>.json`` beside the table holds what is constant over the run::

    {"speed_kmh": 80, "noise": {"r": 0.1, "a_y": 0.05}, "steering_ratio": 16, "units": {}, "description": ""}

``speed_kmh`` is required (here or where the run is named in a fit configuration); ``noise`` is the standard
deviation of each channel's measurement noise in the column's unit (channels without one have their noise
estimated by the fit); ``units`` gives the unit of a column whose name has none.

:func:`synthesize` writes such runs from a model with chosen "true" design variables, manoeuvres, sample
rate and seeded Gaussian noise (``fwsens synth``), so that identification can be tested against a known truth.

Examples
--------
>>> import fwsens
>>> from fwsens.maneuvers import StepSteer
>>> from fwsens import measurements
>>> plan = measurements.Experiment.planned(80, StepSteer(steering_wheel_deg=40, ratio=16, rate_deg_s=200),
...                                        t_end=3.0, sample_rate_hz=100, noise={"r": 0.002, "a_y": 0.05})
>>> run, = measurements.synthesize("bicycle_fws", {"Kf": 42000}, [plan], seed=1)
>>> run.t.shape, sorted(run.channels), round(run.speed_kmh)
((301,), ['a_y', 'r'], 80)
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fwsens._resources import require_extra
from fwsens.analysis import validity
from fwsens.model.core import load_model, speed_range
from fwsens.model.inputs import Maneuver, Tabulated
from fwsens.simulation.core import simulate
from fwsens.units import DEG

#: Largest table file [bytes] (a 10-minute run at 1 kHz with 10 channels is about 60 MB).
MAX_RUN_BYTES = 256 << 20
#: Largest magnitude of a measured value in SI units: its square (over a noise level) must stay finite.
MAX_MAGNITUDE = 1e100
#: Largest sidecar JSON file [bytes] and nesting depth of its values (the keys are flat; noise and units one deep).
MAX_SIDECAR_BYTES = 1 << 20
MAX_SIDECAR_DEPTH = 8
#: Longest line of a CSV run [characters] (Python's csv refuses fields beyond 128 KiB with its own error).
MAX_LINE_CHARS = 65536
#: Standard gravity [m/s^2], for accelerations in g.
G = 9.80665

#: SI unit of a kind -> {accepted unit: SI value of one unit}
UNITS: dict[str, dict[str, float]] = {
    "s": {"s": 1.0, "ms": 1e-3},
    "rad": {"rad": 1.0, "deg": DEG},
    "rad/s": {"rad/s": 1.0, "deg/s": DEG},
    "m/s^2": {"m/s^2": 1.0, "m/s2": 1.0, "g": G},
    "m": {"m": 1.0},
    "-": {"-": 1.0, "1": 1.0},
}
#: Other names of channels (used when the model has no channel of that name).
ALIASES = {"yaw_rate": "r", "side_slip": "beta", "sideslip": "beta", "lateral_acceleration": "a_y"}
TIME_NAMES = ("t", "time")
INPUT_NAMES = ("delta_f", "steer")
WHEEL_NAMES = ("steering_wheel",)
SIDECAR_KEYS = ("speed_kmh", "noise", "steering_ratio", "units", "description")

_HEADER = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")


class DataError(ValueError):
    """Bad measured data; the message is one line naming the file, the column and the line or row."""


@dataclass(frozen=True, repr=False)
class Experiment:
    """What a run measures, without the measurements: speed, steering input, sample times, channels and noise.

    ``noise`` is each channel's standard deviation in SI units (rad, rad/s, m/s^2); None where unknown.
    ``units`` are the units the channels are shown and written in (default SI).
    """

    speed_kmh: float
    steer: Maneuver
    t: np.ndarray
    noise: dict[str, float | None]
    units: dict[str, str] = field(default_factory=dict)
    source: str = ""

    @property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(self.noise)

    def __repr__(self) -> str:
        noise = ", ".join(f"{c} {'estimated' if s is None else f'+-{s:.3g}'}" for c, s in self.noise.items())
        what = "Run" if isinstance(self, Run) else "Experiment"
        speed = f"{self.speed_kmh:g} km/h"
        head = self.source if self.source.startswith(speed) else ", ".join(x for x in (self.source, speed) if x)
        return f"<fwsens {what} {head}; {len(self.t)} samples to {self.t[-1]:g} s; channels {noise} (SI)>"

    @classmethod
    def planned(cls, speed_kmh: float, steer: Maneuver, *, t_end: float, sample_rate_hz: float,
                noise: Mapping[str, float], units: Mapping[str, str] | None = None, source: str = "") -> Experiment:
        """A run still to be driven: ``steer`` sampled at ``sample_rate_hz`` from 0 to ``t_end`` [s].

        ``noise`` by channel, in ``units`` (default SI); the input between the samples is their linear
        interpolation, exactly as a measured run's.
        """
        if not (isinstance(sample_rate_hz, (int, float)) and math.isfinite(sample_rate_hz)
                and 0 < sample_rate_hz <= 1e5):
            raise ValueError(f"sample_rate_hz = {sample_rate_hz!r}; accepted (0, 1e5] Hz")
        if not (isinstance(t_end, (int, float)) and math.isfinite(t_end) and 0 < t_end <= 3600):
            raise ValueError(f"t_end = {t_end!r}; accepted (0, 3600] s")
        n = int(math.floor(t_end * sample_rate_hz + 1e-9)) + 1
        if n < 3:
            raise ValueError(f"t_end = {t_end:g} s at {sample_rate_hz:g} Hz gives {n} samples; accepted at least 3")
        t = np.arange(n) / float(sample_rate_hz)
        units = dict(units or {})
        si: dict[str, float | None] = {}
        for name, sigma in noise.items():
            unit = units.get(name)
            factor = 1.0 if unit is None else _unit_factor(unit)
            if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
                raise ValueError(f"noise[{name!r}] = {sigma!r}; accepted a standard deviation > 0")
            si[name] = float(sigma) * factor
        if not si:
            raise ValueError("noise: no channel; accepted at least one channel with its noise level")
        return cls(float(speed_kmh), Tabulated(t, steer(t)), t, si, units,
                   source or f"{float(speed_kmh):g} km/h, {steer.describe()}")


@dataclass(frozen=True, repr=False)
class Run(Experiment):
    """A measured run: an :class:`Experiment` and the measured ``channels`` (SI units, one value per time)."""

    channels: dict[str, np.ndarray] = field(default_factory=dict)

    def with_noise(self, noise: Mapping[str, float | None]) -> Run:
        return replace(self, noise={k: noise.get(k, v) for k, v in self.noise.items()})


# ---- units --------------------------------------------------------------------------------------------------

def _unit_factor(unit: str, kind: str | None = None) -> float:
    """SI value of one ``unit`` (of ``kind``, the SI unit of the channel, when given)."""
    kinds = (kind,) if kind is not None else tuple(UNITS)
    for k in kinds:
        if unit in UNITS.get(k, {}):
            return UNITS[k][unit]
    if kind is not None and kind in UNITS:
        raise ValueError(f"unit {unit!r} does not fit; accepted {', '.join(UNITS[kind])}")
    raise ValueError(f"unit {unit!r}; accepted {', '.join(u for us in UNITS.values() for u in us)}")


def unit_factor(unit: str) -> float:
    """SI value of one ``unit`` (any unit of :data:`UNITS`)."""
    return _unit_factor(unit)


def si_unit(model: Any, channel: str) -> str:
    """The SI unit of one of the model's channels."""
    return channel_kinds(model)[channel]


def channel_kinds(model: Any) -> dict[str, str]:
    """The channels a model can produce (states, then outputs) and their SI units."""
    kinds = {q.name: q.unit for q in model.states}
    for o in model.outputs:
        kinds.setdefault(o["name"], o["unit"])
    return kinds


def channel_name(model: Any, name: str) -> str | None:
    """The model's channel ``name`` stands for (itself or through :data:`ALIASES`), or None."""
    kinds = channel_kinds(model)
    if name in kinds:
        return name
    alias = ALIASES.get(name)
    return alias if alias in kinds else None


# ---- reading -------------------------------------------------------------------------------------------------

def _read_sidecar(path: Path) -> dict[str, Any]:
    side = path.with_suffix(".json")
    if not side.exists():
        return {}
    accepted = f"accepted a JSON object with {', '.join(SIDECAR_KEYS)}"
    try:
        size = side.stat().st_size
        if size > MAX_SIDECAR_BYTES:
            raise DataError(f"{side}: {size} bytes; {accepted}, of at most {MAX_SIDECAR_BYTES} bytes")
        text = side.read_text(encoding="utf-8-sig")
        depth = _json_depth(text)
        if depth > MAX_SIDECAR_DEPTH:
            raise DataError(f"{side}: values nested {depth} deep; {accepted}, nested at most {MAX_SIDECAR_DEPTH} "
                            "deep")
        data = json.loads(text)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise DataError(f"{side}: not a readable JSON file ({type(exc).__name__}: {exc}); {accepted}") from None
    if not isinstance(data, dict):
        raise DataError(f"{side}: a {type(data).__name__}; accepted a JSON object with {', '.join(SIDECAR_KEYS)}")
    unknown = sorted(set(data) - set(SIDECAR_KEYS))
    if unknown:
        raise DataError(f"{side}: unknown key {unknown[0]!r}; accepted {', '.join(SIDECAR_KEYS)}")
    for key in ("noise", "units"):
        if key in data and not isinstance(data[key], dict):
            raise DataError(f"{side}: {key} = {data[key]!r}; accepted an object by column name")
    data["_path"] = str(side)
    return data


def _json_depth(text: str) -> int:
    """The deepest nesting of brackets in JSON ``text`` outside its strings (without parsing it: json.loads of a
    deep nesting raises RecursionError, or exhausts the C stack)."""
    depth = deepest = 0
    inside = escaped = False
    for ch in text:
        if inside:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                inside = False
        elif ch == '"':
            inside = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _check_size(path: Path) -> None:
    try:
        st = path.stat()
    except OSError as exc:
        raise DataError(f"{path}: cannot be read ({exc.strerror or exc}); accepted a CSV or Parquet file") from None
    import stat

    if not stat.S_ISREG(st.st_mode):
        raise DataError(f"{path}: not a regular file; accepted a CSV or Parquet file")
    if st.st_size > MAX_RUN_BYTES:
        raise DataError(f"{path}: {st.st_size} bytes; accepted at most {MAX_RUN_BYTES} bytes")


def _read_csv(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Header, values (rows x columns) and the file line of each row."""
    fast = _read_csv_fast(path)
    return fast if fast is not None else _read_csv_checked(path)


def _read_csv_fast(path: Path) -> tuple[list[str], np.ndarray, np.ndarray] | None:
    """The common file at the speed of numpy's C reader: ASCII, comment and blank lines above the header only,
    then one row of finite numbers per line, each line within the limit. ``None`` for anything else, which the
    checked reader reads (or refuses, with the file, column and line)."""
    raw = path.read_bytes()
    start = 3 if raw.startswith(b"\xef\xbb\xbf") else 0
    buf = np.frombuffer(raw, dtype=np.uint8)[start:]
    if buf.size == 0 or int(buf.max()) >= 128 or raw.count(b"\r") != raw.count(b"\r\n"):
        return None  # not ASCII, or a carriage return other than a Windows line end: the checked reader
    ends = np.flatnonzero(buf == 10)
    bounds = np.concatenate(([-1], ends, [buf.size] if buf[-1] != 10 else [])).astype(np.int64)
    if int(np.diff(bounds).max()) - 1 > MAX_LINE_CHARS:
        return None
    header_line = None
    for k in range(min(len(bounds) - 1, 1000)):  # the header: the first line neither blank nor a comment
        line = raw[start + bounds[k] + 1:start + bounds[k + 1]].decode("ascii")
        if line.strip() and not line.lstrip().startswith("#"):
            header_line = k
            break
    if header_line is None:
        return None
    header = [c.strip() for c in next(csv.reader([line]))]
    n_rows = len(bounds) - 2 - header_line
    if n_rows < 1 or len(header) < 2:
        return None
    body = raw[start + bounds[header_line + 1] + 1:]
    try:
        values = np.loadtxt(io.BytesIO(body), delimiter=",", comments=None, dtype=float, ndmin=2, encoding="ascii")
    except ValueError:
        return None
    del body, raw
    if values.shape != (n_rows, len(header)) or not np.isfinite(values).all():
        return None  # a blank line in the body (its line numbers would shift), a missing cell, NaN or infinity
    return header, values, np.arange(header_line + 2, header_line + 2 + n_rows)


def _read_csv_checked(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The reader of every CSV file, cell by cell with the file, column and line of anything refused."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); accepted a CSV file") from None
    header: list[str] | None = None
    rows: list[list[float]] = []
    lines: list[int] = []
    # comment lines are no CSV (a quote in one must not open a field, a long one must not hit the field limit):
    # each becomes an empty line, so that the line numbers stay those of the file
    lines_in = [("" if line.lstrip().startswith("#") else line) for line in text.split("\n")]
    long = next((k for k, line in enumerate(lines_in) if len(line) > MAX_LINE_CHARS), None)
    if long is not None:
        raise DataError(f"{path}: line {long + 1} has {len(lines_in[long])} characters; accepted lines of at most "
                        f"{MAX_LINE_CHARS} (a row of numbers, one per column)")
    for lineno, cells in enumerate(csv.reader(lines_in), start=1):
        if not cells or (len(cells) == 1 and not cells[0].strip()) or cells[0].lstrip().startswith("#"):
            continue  # a blank line or a comment (a line of separators only is a row of missing values)
        if header is None:
            header = [c.strip() for c in cells]
            if len(header) == 1 and (";" in header[0] or "\t" in header[0]):
                sep = "';'" if ";" in header[0] else "a tab"
                raise DataError(f"{path}: line {lineno}: the columns are separated by {sep}; accepted comma-separated "
                                "values (with '.' as the decimal point)")
            continue
        if len(cells) != len(header):
            raise DataError(f"{path}: line {lineno} has {len(cells)} cells; accepted {len(header)}, one per column "
                            f"({', '.join(header)})")
        row = []
        for c, name in zip(cells, header):
            try:
                x = float(c)
            except ValueError:
                shown = c.strip() or "an empty cell"
                raise DataError(f"{path}: column {name!r}, line {lineno}: {shown!r} is not a number; accepted "
                                "finite numbers (no missing values)") from None
            if not math.isfinite(x):
                raise DataError(f"{path}: column {name!r}, line {lineno}: {c.strip()}; accepted finite numbers "
                                "(no NaN or infinity)")
            row.append(x)
        rows.append(row)
        lines.append(lineno)
    if header is None:
        raise DataError(f"{path}: no header line; accepted a first line naming the columns, e.g. 't [s],delta_f "
                        "[deg],r [deg/s]'")
    return header, np.array(rows, dtype=float).reshape(len(rows), len(header)), np.array(lines, dtype=np.int64)


def _read_parquet(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    require_extra("parquet", ("pyarrow",), f"{path}: reading Parquet", ["pyarrow>=14"])
    import pyarrow.parquet as pq  # deferred: pyarrow is an optional extra, and large
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises its own error types
        raise DataError(f"{path}: not a readable Parquet file ({exc}); accepted a Parquet table") from None
    header = [str(n) for n in table.column_names]
    cols = []
    for name in header:
        col = table.column(name)
        try:
            values = np.asarray(col.to_numpy(zero_copy_only=False), dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"{path}: column {name!r} of type {col.type}; accepted numbers") from None
        bad = ~np.isfinite(values)
        if bad.any():
            k = int(np.argmax(bad))
            raise DataError(f"{path}: column {name!r}, row {k}: {values[k]}; accepted finite numbers "
                            "(no missing values, NaN or infinity)")
        cols.append(values)
    values = np.column_stack(cols) if cols else np.empty((0, 0))
    return header, values, np.arange(len(values))


def read_run(path: str | Path, model: Any, *, speed_kmh: float | None = None,
             noise: Mapping[str, float] | None = None, steering_ratio: float | None = None) -> Run:
    """Read one measured run (CSV, or Parquet by the suffix ``.parquet``) and its sidecar for ``model``.

    ``speed_kmh``, ``noise`` (by column name, in the column's unit) and ``steering_ratio`` are taken from the
    sidecar unless given here; giving one in both places is refused when they differ. Every problem is a
    :class:`DataError` (a ValueError) of one line naming the file, the column and the line (CSV) or row (Parquet).

    The steering column becomes a ``Tabulated(..., sampled=True)`` input: the samples of a smooth signal, which
    the integrators pass through under their error control (at rtol 1e-8 a restart at each sample of a 1 kHz run
    took 14 to 48 times the steps; at the fit's 1e-10 the points cost almost as many steps as restarts); replace
    ``run.steer`` by ``Tabulated(t, delta)`` to have them restart at each.
    """

    model = load_model(model) if isinstance(model, (str, Path)) else model
    path = Path(path)
    _check_size(path)
    side = _read_sidecar(path)
    where = place = "row" if path.suffix.lower() == ".parquet" else "line"  # (the noise loop reuses where)
    header, values, lines = (_read_parquet if where == "row" else _read_csv)(path)
    kinds = channel_kinds(model)
    units = side.get("units", {})
    parsed = {h: _HEADER.match(h) for h in header}
    bases = {(m.group(1) if m else h): h for h, m in parsed.items()}
    for key, unit in units.items():
        column = bases.get(key) or (key if key in header else None)
        if column is None:
            raise DataError(f"{side['_path']}: units of {key!r}: no such column; accepted {', '.join(bases)}")
        match = parsed[column]
        given = match.group(2) if match else None
        if given and given != unit:
            raise DataError(f"{side['_path']}: units of {key!r} = {unit!r}, but the header says {column!r}; accepted "
                            "one unit")
    cols: dict[str, tuple[str, str, float]] = {}  # channel -> (column, unit, SI factor)
    time_col = input_col = None
    for name in header:
        m = _HEADER.match(name)
        if not m:
            raise DataError(f"{path}: column {name!r}: not 'name [unit]'; accepted a name of letters, digits and _ "
                            "with its unit in brackets")
        base, unit = m.group(1), m.group(2) or units.get(m.group(1)) or units.get(name)
        if base in TIME_NAMES:
            kind, target = "s", "t"
        elif base in INPUT_NAMES or base in WHEEL_NAMES:
            kind, target = "rad", str(base)
        else:
            ch = channel_name(model, base)
            if ch is None:
                raise DataError(f"{path}: column {name!r}: model {model.name} cannot produce {base!r}; accepted "
                                f"{', '.join(TIME_NAMES + INPUT_NAMES + WHEEL_NAMES + tuple(kinds))} (or the "
                                f"aliases {', '.join(ALIASES)})")
            kind, target = kinds[ch], ch
        if not unit:
            raise DataError(f"{path}: column {name!r} has no unit; accepted {base} [{'|'.join(UNITS[kind])}] in the "
                            "header or in the sidecar's units")
        if kind not in UNITS:  # pragma: no cover - a model with an unusual unit
            raise DataError(f"{path}: column {name!r}: the model's unit {kind!r} has no conversions here")
        if unit not in UNITS[kind]:
            raise DataError(f"{path}: column {name!r}: unit {unit!r} does not fit {target}; accepted "
                            f"{', '.join(UNITS[kind])}")
        if target in cols:
            raise DataError(f"{path}: column {name!r}: {target} appears twice (as {cols[target][0]!r}); accepted "
                            "each channel once")
        if target == "t":
            time_col = name
        elif target in INPUT_NAMES + WHEEL_NAMES:
            if input_col is not None:
                raise DataError(f"{path}: column {name!r}: a second steering input (after {input_col!r}); accepted "
                                "one of delta_f, steer, steering_wheel")
            input_col = name
        cols[target] = (name, unit, UNITS[kind][unit])
    if time_col is None:
        raise DataError(f"{path}: no time column; accepted a column t [s] (or time [s])")
    if input_col is None:
        raise DataError(f"{path}: no steering input; accepted a column delta_f [deg|rad] (front wheel angle) or "
                        "steering_wheel [deg|rad] with steering_ratio in the sidecar")
    channels = [c for c in cols if c not in ("t", *INPUT_NAMES, *WHEEL_NAMES)]
    if not channels:
        raise DataError(f"{path}: no measured channel; accepted at least one of {', '.join(kinds)}")
    if len(values) < 3:
        raise DataError(f"{path}: {len(values)} data rows; accepted at least 3")
    idx = {name: k for k, name in enumerate(header)}
    t = values[:, idx[time_col]] * cols["t"][2]
    if t[0] != 0.0:
        raise DataError(f"{path}: column {time_col!r}, {where} {lines[0]}: first time {t[0]:g} s; accepted 0 (the "
                        "run starts from straight-ahead driving at t = 0: shift the times)")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise DataError(f"{path}: column {time_col!r}, {where} {lines[k]}: time {t[k]:g} s after {t[k - 1]:g} s; "
                        "accepted strictly increasing times")
    if t[-1] > 3600:
        raise DataError(f"{path}: column {time_col!r}: last time {t[-1]:g} s; accepted at most 3600 s")
    key = next(c for c in cols if c in INPUT_NAMES + WHEEL_NAMES)
    delta = values[:, idx[cols[key][0]]] * cols[key][2]
    ratio = _merge(path, side, "steering_ratio", steering_ratio)
    where_ratio = side.get("_path", path.with_suffix(".json")) if steering_ratio is None else path
    if key in WHEEL_NAMES:
        if ratio is None:
            raise DataError(f"{where_ratio}: steering_ratio is missing (the column {cols[key][0]!r} is a "
                            "steering-wheel angle); accepted a ratio with 1 <= |ratio| <= 100 in the sidecar or "
                            "where the run is named" + _no_sidecar(path, side))
        if not (isinstance(ratio, (int, float)) and not isinstance(ratio, bool) and math.isfinite(ratio)
                and 1 <= abs(ratio) <= 100):
            raise DataError(f"{where_ratio}: steering_ratio = {ratio!r} (the column {cols[key][0]!r} is a "
                            "steering-wheel angle); accepted a ratio with 1 <= |ratio| <= 100")
        delta = delta / float(ratio)
    elif ratio is not None:
        raise DataError(f"{where_ratio}: steering_ratio = {ratio!r}, but the input {cols[key][0]!r} is the front "
                        "wheel angle; accepted steering_ratio only with a steering_wheel column")
    speed = _merge(path, side, "speed_kmh", speed_kmh)
    where_speed = side.get("_path", path) if speed_kmh is None else path
    if speed is None:
        raise DataError(f"{where_speed}: speed_kmh is missing; accepted a speed in {speed_range(model)} in the "
                        "sidecar or where the run is named" + _no_sidecar(path, side))
    try:
        speed = speed_range(model).check(speed, "speed_kmh")
    except ValueError as exc:
        raise DataError(f"{where_speed}: {exc}") from None
    by_column = {cols[c][0]: c for c in channels}
    by_base = {_HEADER.match(cols[c][0]).group(1): c for c in channels}  # type: ignore[union-attr]
    sigma: dict[str, float | None] = {c: None for c in channels}
    named: dict[str, tuple[str, str, Any]] = {}  # channel -> (where, key, level)
    for where, said, levels in ((side.get("_path", str(path)), "the sidecar", side.get("noise", {})),
                                (str(path), "where the run is named", noise or {})):
        for key, level in levels.items():
            ch = by_column.get(key) or by_base.get(key) or (key if key in channels else None)
            if ch is None:
                raise DataError(f"{where}: noise of {key!r}: no such measured column; accepted {', '.join(by_base)}")
            if ch in named and named[ch][2] != level:
                raise DataError(f"{path}: noise of {ch!r} is {named[ch][2]!r} {named[ch][0]} and {level!r} {said}; "
                                "accepted one value")
            if not (isinstance(level, (int, float)) and not isinstance(level, bool) and math.isfinite(level)
                    and level > 0):
                raise DataError(f"{where}: noise of {key!r} = {level!r}; accepted a standard deviation > 0 in "
                                f"{cols[ch][1]}")
            named[ch] = ("in " + said if said == "the sidecar" else said, key, level)
            sigma[ch] = float(level) * cols[ch][2]
    data = {c: values[:, idx[cols[c][0]]] * cols[c][2] for c in channels}
    for c, column in [(key, delta)] + list(data.items()):  # finite, and their squares too: before any solve
        big = ~(np.abs(column) <= MAX_MAGNITUDE)
        if big.any():
            k = int(np.argmax(big))
            raise DataError(f"{path}: column {cols[c][0]!r}, {place} {lines[k]}: {values[k, idx[cols[c][0]]]:g}; "
                            f"accepted values of magnitude at most {MAX_MAGNITUDE:g} in SI units (beyond, the fit's "
                            "sums of squares overflow; no vehicle measures that)")
    # a logger's samples of the steering: the integrators stop at its jumps only, not at every sample
    return Run(float(speed), Tabulated(t, delta, sampled=True), t, sigma, {c: cols[c][1] for c in channels},
               str(path), data)


def _no_sidecar(path: Path, side: dict[str, Any]) -> str:
    return "" if side else f" (there is no sidecar {path.with_suffix('.json').name} beside the file)"


def _merge(path: Path, side: dict[str, Any], key: str, given: Any) -> Any:
    if given is None:
        return side.get(key)
    if key in side and side[key] != given:
        raise DataError(f"{side['_path']}: {key} = {side[key]!r}, but {given!r} where the run is named; accepted "
                        "one value")
    return given


# ---- writing and synthetic data -------------------------------------------------------------------------------

def write_run(run: Run, path: str | Path, *, comment: str = "") -> list[Path]:
    """Write ``run`` as ``path`` (CSV) and its sidecar ``<stem>.json``; values in the run's units (every channel
    of a run read by :func:`read_run` or made by :func:`synthesize` has one)."""
    path = Path(path)
    missing = [c for c in run.channels if not run.units.get(c)]
    if missing:
        raise ValueError(f"run.units: no unit for {', '.join(missing)}; accepted a unit for every channel")
    units = {c: run.units[c] for c in run.channels}
    header = ["t [s]", "delta_f [deg]"] + [f"{c} [{units[c]}]" for c in run.channels]
    cols = [run.t, np.asarray(run.steer(run.t)) / DEG] + [run.channels[c] / _unit_factor(units[c]) for c in
                                                           run.channels]
    buf = io.StringIO()
    if comment:
        buf.write("".join(f"# {line}\n" for line in comment.splitlines()))
    buf.write(",".join(header) + "\n")
    for row in zip(*cols):
        buf.write(",".join(f"{x:.17g}" for x in row) + "\n")
    path.write_text(buf.getvalue(), encoding="utf-8")
    noise = {c: s / _unit_factor(units[c]) for c, s in run.noise.items() if s is not None}
    side = path.with_suffix(".json")
    side.write_text(json.dumps({"speed_kmh": run.speed_kmh, "noise": noise,
                                "description": run.source}, indent=2) + "\n", encoding="utf-8")
    return [path, side]


def predict(model: Any, params: Any, experiment: Experiment, *, method: str = "auto", rtol: float = 1e-10,
            atol: float = 1e-12,
            wrt: Sequence[str] | None = None) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The model's values of the experiment's channels at its times, and their sensitivities (n_t, n_b), or
    (n_t, len(wrt)) to the design variables ``wrt`` only, in its order.

    States come straight from the DDM solution; outputs (``a_y``, ...) through their derived derivatives
    (:func:`fwsens.validity.outputs`), evaluated for the channels only. SI units.
    """
    values: dict[str, np.ndarray] = {}
    sens: dict[str, np.ndarray] = {}
    for c, v, s in predicted_channels(model, params, experiment, method=method, rtol=rtol, atol=atol, wrt=wrt):
        values[c], sens[c] = v, s
    return values, sens


def predicted_channels(model: Any, params: Any, experiment: Experiment, *, method: str = "auto",
                       rtol: float = 1e-10, atol: float = 1e-12,
                       wrt: Sequence[str] | None = None) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """:func:`predict` one channel at a time, (name, values, sensitivities), from one solve: a long run's
    consumer holds one channel's sensitivities at once. Each array is the caller's own (no view of another)."""
    model = load_model(model) if isinstance(model, (str, Path)) else model
    names = model.parameter_names
    if isinstance(wrt, str) or (wrt is not None and any(n not in names for n in wrt)):
        raise ValueError(f"wrt = {wrt!r}: accepted a sequence of design variables of {', '.join(names)}")
    idx = list(range(len(names))) if wrt is None else [names.index(n) for n in wrt]
    res = simulate(model, params, speed_kmh=experiment.speed_kmh, steer=experiment.steer, t=experiment.t,
                   method=method, rtol=rtol, atol=atol)
    states = res.model.state_names
    for c in experiment.channel_names:
        if c in states:
            k = states.index(c)
            yield c, res.states[:, k].copy(), res.sensitivities[:, k, :][:, idx]
        else:  # one output at a time (its kernels run again for each, ~0.2 s per 1e6 rows; one channel's
            # sensitivities held): its (n_t, 1) values and (n_t, 1, p) sensitivities are already the columns
            out = validity.outputs(res, names=[c], wrt=[names[j] for j in idx])
            yield c, out.values[:, 0], out.sensitivities[:, 0, :]
            del out


def out_of_range(model: Any, params: Any, experiment: Experiment, *, method: str = "auto", rtol: float = 1e-10,
                 atol: float = 1e-12) -> list[str]:
    """Where ``experiment`` leaves the model's range of validity, one sentence each (empty inside it): the
    model's response with ``params`` (:func:`fwsens.validity.excursions`), and every measured channel that is an
    output with a limit (a measured lateral acceleration beyond 0.4 g of a linear model), in SI units.

    A model fitted to a run outside its range gives biased estimates with intervals that do not show it.
    """

    model = load_model(model) if isinstance(model, (str, Path)) else model
    res = simulate(model, params, speed_kmh=experiment.speed_kmh, steer=experiment.steer, t=experiment.t,
                   method=method, rtol=rtol, atol=atol)
    found = []
    predicted = validity.excursions(res)
    if predicted:
        found.append(f"the predicted response {validity.summary(predicted)}")
    if isinstance(experiment, Run):
        for meta in model.outputs:
            name, lim = meta["name"], meta.get("limit")
            if lim is None or name not in experiment.channels:
                continue
            values = np.asarray(experiment.channels[name], dtype=float)
            k = int(np.argmax(np.abs(values)))
            if abs(values[k]) > lim:
                f, unit = float(meta.get("display_factor", 1.0)), meta.get("display_unit", meta["unit"])
                found.append(f"the measured {meta['description']} reaches {abs(values[k]) / f:.3g} {unit} at "
                             f"t = {experiment.t[k]:.3g} s ({abs(values[k]) / lim:.2g}x its limit {lim / f:.3g} "
                             f"{unit}{'; ' + meta['limit_note'] if meta.get('limit_note') else ''})")
    return found


def synthesize(model: Any, params: Any, experiments: Sequence[Experiment], *, seed: int = 0,
               method: str = "auto") -> list[Run]:
    """Measured runs from ``model`` with design variables ``params`` (the truth): each experiment's channels
    at its times plus Gaussian noise of its standard deviation, from one seeded generator.

    The steering input is the experiment's (sampled) input, noise-free: what the model sees is what is written.
    """

    model = load_model(model) if isinstance(model, (str, Path)) else model
    rng = np.random.default_rng(seed)
    runs = []
    for e in experiments:
        for c, s in e.noise.items():
            if channel_name(model, c) != c:
                raise ValueError(f"noise[{c!r}]: model {model.name} has no channel {c!r}; accepted "
                                 f"{', '.join(channel_kinds(model))}")
            if s is None:
                raise ValueError(f"noise[{c!r}] is None; accepted a standard deviation > 0 to synthesize")
        values, _ = predict(model, params, e, method=method)
        noisy = {c: values[c] + rng.normal(0.0, e.noise[c], size=len(e.t)) for c in e.channel_names}  # type: ignore
        units = {c: e.units.get(c) or si_unit(model, c) for c in e.channel_names}
        runs.append(Run(e.speed_kmh, e.steer, e.t, dict(e.noise), units, e.source, noisy))
    return runs


def estimate_noise(t: np.ndarray, y: np.ndarray) -> float:
    """A model-free estimate of the standard deviation of white noise on a smooth signal sampled at ``t``.

    Each inner sample is compared with the straight line through its two neighbours,
    ``e_k = y_k - (w_k y_{k-1} + (1 - w_k) y_{k+1})`` with ``w_k = (t_{k+1} - t_k) / (t_{k+1} - t_{k-1})``, whose
    variance for white noise is ``sigma^2 (1 + w_k^2 + (1 - w_k)^2)`` (on a uniform grid the second difference
    over 6, up to a factor). The signal's own curvature adds to it, so it is an upper estimate for coarse
    sampling; the fit re-estimates the noise from its residuals.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    w = (t[2:] - t[1:-1]) / (t[2:] - t[:-2])
    e = y[1:-1] - (w * y[:-2] + (1 - w) * y[2:])
    return float(np.sqrt(np.mean(e ** 2 / (1 + w ** 2 + (1 - w) ** 2))))
