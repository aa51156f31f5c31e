"""Run configuration files (TOML) and vehicle presets, validated with precise one-line messages.

Example ``run.toml``: :data:`fwsens.app.cli.texts.RUN_EXAMPLE` (``fwsens run --help`` prints it).

Every problem raises :class:`ConfigError` (a ValueError) of one line naming the
file, the field, the value and what is accepted (long values shortened,
:func:`shorten`).

Limits: the file is UTF-8 text (a byte-order mark is allowed), a regular file of
at most :data:`MAX_CONFIG_BYTES` bytes (FIFOs and devices are refused unread);
``n_out`` x the number of speeds is at most :data:`MAX_SAMPLES`; manoeuvre times
(``t0``, a ramp's ``t_end``, ``dwell_s``) are at most :data:`MAX_T_END` s.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from fwsens._validation import Choice, Integer, Interval, Text, Validator, check_keys, show
from fwsens.model import inputs as maneuvers
from fwsens.model.core import available_models, load_model, speed_range, user_models
from fwsens.model.inputs import Maneuver, read_text_file
from fwsens.simulation.core import check_tolerances
from fwsens.solvers import AUTO, INTEGRATORS, method_choices, resolve_method

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FORMATS = ("csv", "netcdf", "parquet", "png", "svg", "pdf")
MAX_SPEEDS = 10_000
MAX_T_END = 3600.0
MAX_N_OUT = 1_000_000
#: Largest n_out x number of speeds: every sample is 14 rows of the tidy tables (about 1 kB of memory).
MAX_SAMPLES = 2_000_000
#: Largest configuration file [bytes].
MAX_CONFIG_BYTES = 4 << 20
#: Longest message; longer ones keep their start (file, field, value) and end (what is accepted).
MAX_MESSAGE = 600

# manoeuvre times a config may give (the run is at most MAX_T_END long)
_MANEUVER_TIME = Interval(0, MAX_T_END, lower_open=False, upper_open=False, unit="s")


def shorten(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text`` if at most ``limit`` characters, else its start and end around a note of what was left out.

    Examples
    --------
    >>> from fwsens.app.io.config import shorten
    >>> shorten("preset = '" + "a" * 1000 + "' is unknown; accepted 'study'", limit=100)
    "preset = 'aaaaaaaaaaaaaaaaa ... [980 characters left out] ... aaa' is unknown; accepted 'study'"
    """
    if len(text) <= limit:
        return text
    tail = min(limit // 3, 300)
    head = max(limit - tail - 40, 10)  # 40: the note
    return f"{text[:head]} ... [{len(text) - head - tail} characters left out] ... {text[-tail:]}"


class ConfigError(ValueError):
    """A bad configuration; the message is one line naming the field (shortened to :data:`MAX_MESSAGE`)."""

    def __init__(self, message: str) -> None:
        super().__init__(shorten(message))


def load_presets() -> dict[str, dict[str, Any]]:
    """The vehicle presets shipped in ``fwsens/data/presets.toml``."""
    text = resources.files("fwsens").joinpath("data", "presets.toml").read_text()
    return tomllib.loads(text)


def preset_values(name: str, parameter_names: tuple[str, ...], what: str = "preset") -> dict[str, float]:
    """Design variables of preset ``name`` that the model has (``what`` names the field in messages).

    Examples
    --------
    >>> from fwsens.app.io.config import preset_values
    >>> preset_values("study", ("m", "I"))
    {'m': 1300.0, 'I': 2100.0}
    """
    presets = load_presets()
    name = Choice(presets).check(name, what)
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
    #: The text that was validated (``fwsens run`` copies it into the output); "" when not read from a file.
    text: str = field(default="", repr=False)


_MISSING = object()


class Section:
    """One table of the file; its values are checked by the validators of :mod:`fwsens._validation`."""

    def __init__(self, where: str, data: Any, fname: str):
        if not isinstance(data, dict):
            raise ConfigError(f"{fname}: {where} must be a table, got {type(data).__name__}")
        self.where, self.data, self.fname = where, data, fname
        self.prefix = f"{fname}: {where}".rstrip()

    def error(self, exc: ValueError) -> ConfigError:
        """``exc`` (a message naming the key) as a ConfigError naming the file and the table."""
        return ConfigError(f"{self.prefix} {exc}")

    def fail(self, key: str, value: Any, accepted: str, problem: str = "") -> ConfigError:
        return ConfigError(f"{self.prefix} {key} = {show(value)}{problem}; accepted {accepted}")

    def check_keys(self, accepted: tuple[str, ...]) -> None:
        try:
            check_keys(self.data, accepted, where=self.prefix)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    def value(self, key: str, validator: Validator, default: Any = _MISSING) -> Any:
        """The value of ``key`` accepted by ``validator``, ``default`` when absent (required without one)."""
        if key not in self.data:
            if default is _MISSING:
                raise ConfigError(f"{self.prefix} {key} is missing; accepted {validator}")
            return default
        try:
            return validator.check(self.data[key], key)
        except ValueError as exc:
            raise self.error(exc) from None

    def string_list(self, key: str, default: tuple[str, ...], choices: tuple[str, ...]) -> tuple[str, ...]:
        v = self.data.get(key, list(default))
        if not isinstance(v, list) or not v:
            raise self.fail(key, v, f"a non-empty list of {Choice(choices)}", ": wrong type")
        try:
            entries = tuple(Choice(choices).check(x, f"{key}[{k}]") for k, x in enumerate(v))
        except ValueError as exc:
            raise self.error(exc) from None
        if len(set(entries)) != len(entries):
            raise self.fail(key, v, "each entry once", ": repeated entry")
        return entries


def _speeds(sec: Section, speed: Interval) -> tuple[float, ...]:
    key = "speeds_kmh"
    v = sec.data.get(key, [20, 40, 60, 80, 100, 120])
    if isinstance(v, dict):
        sub = Section(f"{sec.where} speeds_kmh", v, sec.fname)
        sub.check_keys(("start", "stop", "step"))
        start = sub.value("start", speed)
        stop = sub.value("stop", speed)
        step = sub.value("step", Interval(0, speed.upper, upper_open=False, unit=speed.unit))
        if stop < start:
            raise sub.fail("stop", stop, f"a speed >= start = {start:g} km/h")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > MAX_SPEEDS:
            raise sub.fail("step", step, f"at most {MAX_SPEEDS} speeds", f" gives {n} speeds")
        speeds = tuple(round(start + k * step, 12) for k in range(n))
        repeated = next((a for a, b in zip(speeds, speeds[1:]) if a == b), None)
        if repeated is not None:  # a step below the 12 decimals the speeds are rounded to
            raise sub.fail("step", step, "a step that gives distinct speeds at 12 decimals",
                           f" gives repeated speeds ({repeated!r} km/h)")
        return speeds
    if not isinstance(v, list) or not v:
        raise sec.fail(key, v, f"a list of speeds in {speed} or {{ start, stop, step }}", ": wrong type")
    try:
        out = [speed.check(s, f"{key}[{k}]") for k, s in enumerate(v)]
    except ValueError as exc:
        raise sec.error(exc) from None
    if len(set(out)) != len(out):
        raise sec.fail(key, v, "each speed once", ": repeated speed")
    return tuple(out)


def maneuver_of(sec: Section, base: Path) -> Maneuver:
    d = dict(sec.data)
    kind = d.get("kind", "step")
    # a config names the amplitude of a sine like the angle of a step
    if kind in ("sine", "sine-with-dwell") and "steering_wheel_deg" in d and "amplitude_deg" not in d:
        d["amplitude_deg"] = d.pop("steering_wheel_deg")
    try:
        if kind == "table" and "file" in d:
            path = Path(Text().check(d["file"], "file"))
            d["file"] = str(path if path.is_absolute() else base / path)
        for key in ("t0", "t_end", "dwell_s"):
            if key in d:
                _MANEUVER_TIME.check(d[key], key)
        d.setdefault("kind", kind)
        man = maneuvers.from_dict(d)
        man.table()  # sampled shapes: any problem of the table now, as a config error
    except (ValueError, TypeError, OverflowError) as exc:
        raise ConfigError(f"{sec.fname}: [maneuver] {exc}") from None
    return man


def parse_config(data: dict[str, Any], *, fname: str = "config", base: Path | None = None) -> RunConfig:
    """Validate a parsed TOML document (see the module docstring)."""

    base = base or Path.cwd()
    top = Section("", data, fname)
    top.check_keys(("model", "vehicle", "maneuver", "run", "output"))
    model_name, model = model_of(top, data, base)
    veh, params, preset, base_params = vehicle_of(data, fname, model, "[run] speeds_kmh")

    man = maneuver_of(Section("[maneuver]", data.get("maneuver", {}), fname), base)

    run = Section("[run]", data.get("run", {}), fname)
    run.check_keys(("speeds_kmh", "t_end", "n_out", "method", "design_variables", "rtol", "atol"))
    try:
        speed = speed_range(model)
    except ValueError as exc:
        raise run.error(exc) from None
    speeds = _speeds(run, speed)
    t_end = run.value("t_end", Interval(0, MAX_T_END, upper_open=False, unit="s"), 3.0)
    n_out = run.value("n_out", Integer(2, MAX_N_OUT), 301)
    if n_out * len(speeds) > MAX_SAMPLES:
        raise run.fail("n_out", n_out, f"at most {MAX_SAMPLES} samples (n_out x number of speeds)",
                       f" x {len(speeds)} speeds = {n_out * len(speeds)} samples")
    _check_finite_vehicle(veh, model, params, base_params, speeds)
    # auto (the default): exact for a linear model, cvodes (lsoda without CVODES) otherwise; the resolved name
    # is what the run uses and every output header records
    method = resolve_method(run.value("method", Choice(method_choices()), AUTO), model)
    if method == "exact" and not model.linear:
        raise run.fail("method", method, f"an integrator ({', '.join(INTEGRATORS)}) for the nonlinear model "
                       f"{model_name}", ": needs a linear model")
    try:
        rtol, atol = check_tolerances(run.data.get("rtol", 1e-8), run.data.get("atol", 1e-10))
    except ValueError as exc:
        raise run.error(exc) from None
    names = model.parameter_names
    design = run.string_list("design_variables", names, names)

    out_dir, formats = output_of(data, fname, base, "out", FORMATS, ("csv", "png"))
    return RunConfig(model_name, params, preset, man, speeds, t_end, n_out, method, rtol, atol, design,
                     out_dir, formats, fname, data)


def model_of(top: Section, data: dict[str, Any], base: Path) -> tuple[str, Any]:
    """The ``model`` key: a shipped or user model's name, or a model file beside the configuration."""

    raw_model = data.get("model", "bicycle_fws")
    if isinstance(raw_model, str) and raw_model.endswith(".py"):  # your own model file, beside the config
        path = Path(raw_model).expanduser()
        model_name = str(path if path.is_absolute() else (base / path).resolve())
        try:
            model = load_model(model_name)
        except ValueError as exc:
            raise top.error(exc) from None
    else:
        model_name = top.value("model", Choice((*available_models(), *user_models())), "bicycle_fws")
        model = load_model(model_name)
    return model_name, model


def vehicle_of(data: dict[str, Any], fname: str, model: Any,
               speed_key: str) -> tuple[Section, dict[str, float], str | None, dict[str, float]]:
    """The ``[vehicle]`` table: (section, design variables, preset, the preset's values before the table's)."""
    veh = Section("[vehicle]", data.get("vehicle", {}), fname)
    names = model.parameter_names
    if "V" in veh.data:
        raise ConfigError(f"{fname}: [vehicle] V: the speed is set by {speed_key}")
    veh.check_keys(("preset",) + names)
    preset = veh.data.get("preset")
    params = dict(model.nominal)
    if preset is not None:
        try:
            params.update(preset_values(preset, names))
        except ValueError as exc:
            raise veh.error(exc) from None
    base_params = dict(params)
    for q in model.parameters:
        if q.name in veh.data:
            params[q.name] = veh.value(q.name, q.interval)
    return veh, params, preset, base_params


def output_of(data: dict[str, Any], fname: str, base: Path, default_dir: str, accepted: tuple[str, ...],
              default_formats: tuple[str, ...]) -> tuple[Path, tuple[str, ...]]:
    """The ``[output]`` table: the directory (relative to the configuration) and the formats."""
    out = Section("[output]", data.get("output", {}), fname)
    out.check_keys(("dir", "formats"))
    out_name = out.value("dir", Text(), default_dir)
    if not out_name:
        raise out.fail("dir", out_name, "a directory name", " is empty")
    out_dir = Path(out_name)
    if not out_dir.is_absolute():
        out_dir = base / out_dir
    return out_dir, out.string_list("formats", default_formats, accepted)


def _check_finite_vehicle(veh: Section, model: Any, params: dict[str, float], base: dict[str, float],
                          speeds: tuple[float, ...]) -> None:
    """The vehicle's matrices are finite at every speed; else the design variable that makes them overflow."""

    def finite(p: dict[str, float]) -> float | None:
        for v in speeds:
            with np.errstate(all="ignore"):
                if not (np.isfinite(model.A(p, speed_kmh=v)).all() and np.isfinite(model.B(p, speed_kmh=v)).all()):
                    return v
        return None

    at = finite(params)
    if at is None:
        return
    given = [q for q in model.parameter_names if q in veh.data]
    culprits = [q for q in given if finite(base | {q: params[q]}) is not None] or given
    fields = ", ".join(f"{q} = {show(params[q])}" for q in culprits)
    raise ConfigError(f"{veh.prefix} {fields}: the equations of motion are not finite at {at:g} km/h; "
                      "accepted values for which they are (a design variable too large or too small)")


def read_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """A configuration file parsed, and its text with newlines as text mode reads them; every problem (not a
    regular file, too large, not UTF-8, not TOML) is a one-line ConfigError naming the file."""
    path = Path(path)
    try:
        text = read_text_file(path, limit=MAX_CONFIG_BYTES, where=str(path))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    text = text.replace("\r\n", "\n").replace("\r", "\n")  # as text mode reads it
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (nested too deeply)") from None


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a run configuration file; relative paths are relative to the file.

    The file must be a regular file of at most :data:`MAX_CONFIG_BYTES` bytes of UTF-8 text.
    """
    path = Path(path)
    data, text = read_toml(path)
    try:
        return dataclasses.replace(parse_config(data, fname=str(path), base=path.parent), text=text)
    except RecursionError:
        raise ConfigError(f"{path}: a value nested too deeply") from None
