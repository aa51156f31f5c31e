"""Run configuration files (TOML) and vehicle presets, validated with precise one-line messages.

Example ``run.toml``::

    model = "bicycle_fws"
    [vehicle]                       # any design variable; missing = preset or nominal
    preset = "study"
    m = 1650
    [maneuver]
    kind = "sine-with-dwell"        # step | ramp | sine | sine-with-dwell | table
    steering_wheel_deg = 90
    ratio = 16
    [run]
    speeds_kmh = [40, 80, 120]      # or { start = 20, stop = 140, step = 10 }
    t_end = 5.0
    n_out = 501
    method = "cvodes"
    design_variables = ["m", "Kf", "Kr"]
    [output]
    dir = "out"
    formats = ["csv", "netcdf", "png"]

Every problem raises :class:`ConfigError` (a ValueError) naming the file, the
field, the value and what is accepted.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from fwsens.maneuvers import Maneuver
from fwsens.units import ms_to_kmh

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FORMATS = ("csv", "netcdf", "parquet", "png", "svg", "pdf")
MAX_SPEEDS = 10_000
MAX_T_END = 3600.0
MAX_N_OUT = 1_000_000


class ConfigError(ValueError):
    """A bad configuration; the message is one line naming the field."""


def load_presets() -> dict[str, dict[str, Any]]:
    """The vehicle presets shipped in ``fwsens/data/presets.toml``."""
    text = resources.files("fwsens").joinpath("data", "presets.toml").read_text()
    return tomllib.loads(text)


def preset_values(name: str, parameter_names: tuple[str, ...]) -> dict[str, float]:
    """Design variables of preset ``name`` that the model has."""
    presets = load_presets()
    if name not in presets:
        raise ConfigError(f"[vehicle] preset = {name!r}: unknown; accepted {', '.join(presets)}")
    return {k: float(v) for k, v in presets[name].items() if k in parameter_names}


@dataclass(frozen=True)
class RunConfig:
    model: str
    params: dict[str, float]
    preset: str | None
    maneuver: Maneuver
    speeds_kmh: tuple[float, ...]
    t_end: float
    n_out: int
    method: str
    rtol: float
    atol: float
    design_variables: tuple[str, ...]
    out_dir: Path
    formats: tuple[str, ...]
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False)


class _Section:
    """Typed access to one table of the file, recording which keys were used."""

    def __init__(self, where: str, data: Any, fname: str):
        if not isinstance(data, dict):
            raise ConfigError(f"{fname}: {where} must be a table, got {type(data).__name__}")
        self.where, self.data, self.fname = where, data, fname

    def fail(self, key: str, value: Any, accepted: str, problem: str = "") -> ConfigError:
        return ConfigError(f"{self.fname}: {self.where} {key} = {value!r}{problem}; accepted {accepted}")

    def check_keys(self, accepted: tuple[str, ...]) -> None:
        for key in self.data:
            if key not in accepted:
                raise ConfigError(f"{self.fname}: {self.where} unknown key {key!r}; accepted {', '.join(accepted)}")

    def number(self, key: str, default: float | None, lo: float, hi: float, unit: str = "",
               lo_open: bool = True) -> float:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self.fname}: {self.where} {key} is missing; accepted a number in "
                                  f"{'(' if lo_open else '['}{lo:g}, {hi:g}] {unit}".rstrip())
            return default
        v = self.data[key]
        acc = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}] {unit}".rstrip()
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(key, v, acc, ": wrong type")
        if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or v > hi:
            raise self.fail(key, v, acc, " is out of range")
        return float(v)

    def integer(self, key: str, default: int, lo: int, hi: int) -> int:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, v, f"an integer in [{lo}, {hi}]", ": wrong type")
        if not lo <= v <= hi:
            raise self.fail(key, v, f"an integer in [{lo}, {hi}]", " is out of range")
        return v

    def string(self, key: str, default: str | None, choices: tuple[str, ...] | None = None) -> str:
        if key not in self.data and default is not None:
            return default
        if key not in self.data:
            raise ConfigError(f"{self.fname}: {self.where} {key} is missing")
        v = self.data[key]
        if not isinstance(v, str):
            raise self.fail(key, v, "a string" if not choices else ", ".join(choices), ": wrong type")
        if choices is not None and v not in choices:
            raise self.fail(key, v, ", ".join(choices), ": unknown")
        return v

    def string_list(self, key: str, default: tuple[str, ...], choices: tuple[str, ...]) -> tuple[str, ...]:
        v = self.data.get(key, list(default))
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v) or not v:
            raise self.fail(key, v, f"a non-empty list of {', '.join(choices)}", ": wrong type")
        for x in v:
            if x not in choices:
                raise self.fail(key, x, ", ".join(choices), ": unknown entry")
        if len(set(v)) != len(v):
            raise self.fail(key, v, "each entry once", ": repeated entry")
        return tuple(v)


def _speeds(sec: _Section, upper_kmh: float) -> tuple[float, ...]:
    key = "speeds_kmh"
    acc = f"a list of speeds in (0, {upper_kmh:g}] km/h or {{ start, stop, step }}"
    v = sec.data.get(key, [20, 40, 60, 80, 100, 120])
    if isinstance(v, dict):
        sub = _Section(f"{sec.where} speeds_kmh", v, sec.fname)
        sub.check_keys(("start", "stop", "step"))
        start = sub.number("start", None, 0, upper_kmh, "km/h")
        stop = sub.number("stop", None, 0, upper_kmh, "km/h")
        step = sub.number("step", None, 0, upper_kmh, "km/h")
        if stop < start:
            raise sub.fail("stop", stop, f"a speed >= start = {start:g} km/h")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > MAX_SPEEDS:
            raise sub.fail("step", step, f"at most {MAX_SPEEDS} speeds", f" gives {n} speeds")
        return tuple(round(start + k * step, 12) for k in range(n))
    if not isinstance(v, list) or not v:
        raise sec.fail(key, v, acc, ": wrong type")
    out = []
    for k, s in enumerate(v):
        if isinstance(s, bool) or not isinstance(s, (int, float)):
            raise ConfigError(f"{sec.fname}: {sec.where} speeds_kmh[{k}] = {s!r}: wrong type; accepted {acc}")
        if not (math.isfinite(s) and 0 < s <= upper_kmh):
            raise ConfigError(f"{sec.fname}: {sec.where} speeds_kmh[{k}] = {s!r} is out of range; accepted {acc}")
        out.append(float(s))
    if len(set(out)) != len(out):
        raise sec.fail(key, v, "each speed once", ": repeated speed")
    return tuple(out)


def _maneuver(sec: _Section, base: Path) -> Maneuver:
    from fwsens import maneuvers

    d = dict(sec.data)
    kind = d.get("kind", "step")
    # a config names the amplitude of a sine like the angle of a step
    if kind in ("sine", "sine-with-dwell") and "steering_wheel_deg" in d and "amplitude_deg" not in d:
        d["amplitude_deg"] = d.pop("steering_wheel_deg")
    if kind == "table" and "file" in d:
        path = Path(d["file"]) if isinstance(d["file"], str) else d["file"]
        d["file"] = str(path if Path(path).is_absolute() else base / path)
    d.setdefault("kind", kind)
    try:
        return maneuvers.from_dict(d)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{sec.fname}: [maneuver] {exc}") from None


def parse_config(data: dict[str, Any], *, fname: str = "config", base: Path | None = None) -> RunConfig:
    """Validate a parsed TOML document (see the module docstring)."""
    from fwsens.models import available_models, load_model
    from fwsens.solvers import METHODS

    base = base or Path.cwd()
    top = _Section("", data, fname)
    top.check_keys(("model", "vehicle", "maneuver", "run", "output"))
    models = available_models()
    model_name = top.string("model", "bicycle_fws", models)
    model = load_model(model_name)

    veh = _Section("[vehicle]", data.get("vehicle", {}), fname)
    names = model.parameter_names
    for key in veh.data:
        if key == "V":
            raise ConfigError(f"{fname}: [vehicle] V: the speed is set by [run] speeds_kmh")
        if key not in names and key != "preset":
            raise ConfigError(f"{fname}: [vehicle] unknown key {key!r}; accepted preset, {', '.join(names)}")
    preset = veh.data.get("preset")
    if preset is not None and not isinstance(preset, str):
        raise veh.fail("preset", preset, f"one of {', '.join(load_presets())}", ": wrong type")
    params = dict(model.nominal)
    if preset is not None:
        try:
            params.update(preset_values(preset, names))
        except ConfigError as exc:
            raise ConfigError(f"{fname}: {exc}") from None
    for q in model.parameters:
        if q.name in veh.data:
            hi = q.upper if q.upper is not None else math.inf
            lo = q.lower if q.lower is not None else -math.inf
            params[q.name] = veh.number(q.name, None, lo, hi, q.unit, lo_open=q.lower_open)

    man = _maneuver(_Section("[maneuver]", data.get("maneuver", {}), fname), base)

    run = _Section("[run]", data.get("run", {}), fname)
    run.check_keys(("speeds_kmh", "t_end", "n_out", "method", "design_variables", "rtol", "atol"))
    (V,) = [q for q in model.fixed if q.name == "V"]
    speeds = _speeds(run, ms_to_kmh(V.upper))
    t_end = run.number("t_end", 3.0, 0.0, MAX_T_END, "s")
    n_out = run.integer("n_out", 301, 2, MAX_N_OUT)
    method = run.string("method", "cvodes", tuple(METHODS))
    if method == "exact" and not model.linear:
        raise run.fail("method", method, "an integrator (cvodes, lsoda, vode-adams) for the nonlinear model "
                       f"{model_name}", ": needs a linear model")
    # below 1e-14 the integrators cannot deliver (CVODES stops with "tolerances too small")
    rtol = run.number("rtol", 1e-8, 1e-14, 0.1, lo_open=False)
    atol = run.number("atol", 1e-10, 0.0, 0.1)
    design = run.string_list("design_variables", names, names)

    out = _Section("[output]", data.get("output", {}), fname)
    out.check_keys(("dir", "formats"))
    out_dir = Path(out.string("dir", "out"))
    if not out_dir.is_absolute():
        out_dir = base / out_dir
    formats = out.string_list("formats", ("csv", "png"), FORMATS)
    return RunConfig(model_name, params, preset, man, speeds, t_end, n_out, method, rtol, atol, design,
                     out_dir, formats, fname, data)


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a run configuration file; relative paths are relative to the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return parse_config(data, fname=str(path), base=path.parent)
