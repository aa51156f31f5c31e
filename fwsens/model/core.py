"""Load generated models and handle their parameters.

A generated model is the folder ``generated/<name>/`` (installed as
``fwsens.generated.<name>``): ``model.json`` with names, units, nominal
values and the table of its kernel functions, and the compiled ``_kernel``
extension. The generated package itself refuses a compiled kernel built from
other sources or by another generator (``load_kernel``); kernels are evaluated
through one shared accessor, :func:`fwsens._core.call_kernel`.
"""

from __future__ import annotations

import ast
import importlib
import json
import math
import os
import sys
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fwsens import _core, _display
from fwsens._validation import Interval
from fwsens.errors import CacheRepairWarning, MissingDependencyError, ModelBuildError
from fwsens.model.build import build_model, import_package, model_file, package_module_name
from fwsens.units import kmh_to_ms, ms_to_kmh

#: Version of the generated-code layout this runtime understands (codegen.GENERATOR_VERSION).
GENERATOR_VERSION = "2.1"

ParamsLike = Mapping[str, float] | Sequence[float] | np.ndarray | None


#: Values no road vehicle has, by SI unit of a design variable: (lowest, highest) magnitude still plausible, a
#: factor of about ten beyond the extremes of road vehicles (a 100 kg microcar to a 60 t truck, a 0.2 m wheel
#: offset to a 12 m wheelbase). A value outside is accepted (it is in the model's range) and warned about
#: (:meth:`Model.implausible`): most often a unit slip, centimetres typed as metres or tonnes as kilograms.
PLAUSIBLE: dict[str, tuple[float, float, str]] = {
    "kg": (10.0, 1e6, "a mass"),
    "kg m^2": (1.0, 1e7, "a moment of inertia"),
    "m": (1e-3, 50.0, "a length"),
    "N/rad": (100.0, 1e8, "a cornering stiffness"),
}


def available_models() -> tuple[str, ...]:
    """Names of the generated models shipped with this installation (a folder with a package in it)."""
    root = resources.files("fwsens.generated")
    return tuple(sorted(p.name for p in root.iterdir() if p.is_dir() and (p / "__init__.py").is_file()))


@dataclass(frozen=True)
class Quantity:
    """A named quantity of a model (state, design variable, input, fixed parameter) with its range.

    ``lower``/``upper`` are None where unbounded; a finite upper bound is
    included, a finite lower bound excluded if ``lower_open``.
    """

    name: str
    unit: str
    description: str
    latex: str
    nominal: float | None = None
    lower: float | None = None
    lower_open: bool = True
    upper: float | None = None

    @cached_property
    def interval(self) -> Interval:
        """The accepted values as an :class:`~fwsens._validation.Interval` (unit ``-`` shown as none)."""
        return Interval(-math.inf if self.lower is None else self.lower,
                        math.inf if self.upper is None else self.upper,
                        lower_open=self.lower_open is not False, upper_open=False,
                        unit="" if self.unit == "-" else self.unit)

    def accepted(self) -> str:
        """The accepted range with its unit, e.g. ``(0, inf) kg``."""
        return str(self.interval)

    def check(self, value: Any, what: str) -> float:
        """``value`` as float if a finite number in range, else ValueError naming ``what``."""
        return self.interval.check(value, what)


@dataclass(frozen=True)
class Model:
    """A compiled model: metadata plus numpy-level access to its kernels.

    Examples
    --------
    >>> import fwsens
    >>> model = fwsens.load_model("bicycle_fws")
    >>> model.parameter_names
    ('m', 'I', 'Kf', 'Kr', 'lf', 'lr')
    >>> model.A(model.nominal, speed_kmh=80).shape
    (2, 2)
    """

    name: str
    meta: dict[str, Any] = field(repr=False)
    kernel: Any = field(repr=False)
    variant: str = ""
    source: str = ""  # the model file of a user model built by fwsens.modelbuild ("" for shipped models)

    # ---- metadata -------------------------------------------------------
    @cached_property
    def states(self) -> tuple[Quantity, ...]:
        return tuple(Quantity(**q) for q in self.meta["states"])

    @cached_property
    def parameters(self) -> tuple[Quantity, ...]:
        return tuple(Quantity(**q) for q in self.meta["design_variables"])

    @cached_property
    def inputs(self) -> tuple[Quantity, ...]:
        return tuple(Quantity(**q) for q in self.meta["inputs"])

    @cached_property
    def fixed(self) -> tuple[Quantity, ...]:
        return tuple(Quantity(**q) for q in self.meta["fixed"])

    @property
    def title(self) -> str:
        return str(self.meta["title"])

    # names and sizes are cached like the quantities they come from: one simulate reads them about ten times
    @cached_property
    def state_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.states)

    @cached_property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.parameters)

    @cached_property
    def input_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.inputs)

    @cached_property
    def fixed_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.fixed)

    @property
    def coupled_names(self) -> tuple[str, ...]:
        return tuple(self.meta["coupled_state_names"])

    @property
    def nominal(self) -> dict[str, float]:
        return {q.name: float(q.nominal) for q in self.parameters if q.nominal is not None}

    @property
    def linear(self) -> bool:
        """True if the coupled system is linear in (y, u): the exact backend applies."""
        return bool(self.meta["coupled_linear"])

    @property
    def variants(self) -> tuple[str, ...]:
        """Kernel variants: ``""`` (the model as derived) and e.g. printed-equation replays."""
        return ("",) + tuple(v["name"] for v in self.meta["variants"])

    @property
    def replaces(self) -> tuple[str, ...]:
        """What this variant overrides in the sensitivity equations (``"f_z"``, ``"f_b"``); () as derived."""
        for v in self.meta["variants"]:
            if v["name"] == self.variant:
                return tuple(v["replaces"])
        return ()

    @property
    def kernel_functions(self) -> tuple[str, ...]:
        """Names of the generated kernel functions this model has (see :meth:`kernel_function`)."""
        return tuple(f["name"] for f in self.meta["kernel_functions"] if f["generated"])

    def require_kernels(self, names: tuple[str, ...], purpose: str) -> None:
        """Raise ValueError naming what ``purpose`` needs if this model lacks any of the kernel functions ``names``,
        and why it lacks it (a linear-only function, a model file with ``second_order=False``, an older build)."""
        missing = [n for n in names if n not in self.kernel_functions]
        if not missing:
            return
        table = {f["name"]: f for f in self.meta["kernel_functions"]}
        first = table.get(missing[0], {})
        if first.get("second_order") and self.meta.get("second_order") is False:
            why = (f"its model file leaves out (ModelSpec(second_order=False): no second derivatives); build it with "
                   f"second_order=True ({self.meta.get('source', 'the model file')})")
        elif first.get("linear_only"):
            why = "is generated for linear models only"
        else:
            why = "its build predates; build it again (fwsens build FILE --force)"
        raise ValueError(f"model {self.name}: {purpose} needs the kernel function{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(missing)}, which {why}")

    @cached_property
    def n_z(self) -> int:
        return len(self.states)

    @cached_property
    def n_b(self) -> int:
        return len(self.parameters)

    @cached_property
    def n_y(self) -> int:
        return self.n_z * (1 + self.n_b)

    @cached_property
    def speed_range(self) -> Interval:
        """The speeds [km/h] this model accepts: the range of its fixed quantity V, converted at the edge.

        Raises
        ------
        ValueError
            The model has no speed parameter V.

        Examples
        --------
        >>> import fwsens
        >>> str(fwsens.load_model("bicycle_fws").speed_range)
        '(0, 540] km/h'
        """
        v = next((q for q in self.fixed if q.name == "V"), None)
        if v is None:
            raise ValueError(f"model {self.name} has no speed parameter V (its fixed quantities: "
                             f"{', '.join(self.fixed_names) or 'none'}), so speed_kmh does not apply")
        iv = v.interval
        return Interval(ms_to_kmh(iv.lower), ms_to_kmh(iv.upper), iv.lower_open, iv.upper_open, "km/h")

    @property
    def outputs(self) -> tuple[dict[str, Any], ...]:
        """The model's outputs (e.g. slip angles, lateral acceleration): name, unit, description, latex and,
        where the model declares its range of validity, ``limit`` (SI: ``|output| <= limit``) and
        ``limit_note``; ``display_unit``/``display_factor`` show them (see :mod:`fwsens.validity`)."""
        return tuple(self.meta.get("outputs", ()))

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(o["name"] for o in self.outputs)

    def with_variant(self, variant: str) -> Model:
        """The same model with the kernels of ``variant`` (e.g. a printed-equation replay)."""
        if variant not in self.variants:
            raise ValueError(f"variant {variant!r} of model {self.name}: accepted {self.variants}")
        return Model(self.name, self.meta, self.kernel, variant, self.source)

    def capsule(self) -> Any:
        """The ``fws_kernel`` capsule handed to the compiled solvers."""
        return self.kernel.capsule(self.variant)

    def __reduce__(self) -> tuple[Any, ...]:
        # a compiled module cannot be pickled: the model is loaded anew by name (and variant)
        return (load_model, (self.source or self.name, self.variant))

    def __repr__(self) -> str:
        """One line: name, variant, linearity, states and design variables (no kernel, no metadata dump).

        Returns
        -------
        str
            E.g. ``<fwsens.Model bicycle_fws: linear, states (beta, r), design variables (m, ...)>``.

        Examples
        --------
        >>> import fwsens
        >>> fwsens.load_model("bicycle_fws")
        <fwsens.Model bicycle_fws: linear, states (beta, r), design variables (m, I, Kf, Kr, lf, lr)>
        """
        variant = f" (variant {self.variant})" if self.variant else ""
        source = f" from {self.source}" if self.source else ""
        return (f"<fwsens.Model {self.name}{variant}{source}: {'linear' if self.linear else 'nonlinear'}, "
                f"states ({_display.names(self.state_names)}), "
                f"design variables ({_display.names(self.parameter_names)})>")

    def _repr_html_(self) -> str:
        """A small HTML table for notebooks: the model, then every quantity with unit, nominal and description.

        Returns
        -------
        str
            HTML (escaped).
        """
        rows = [("model", self.name), ("title", self.title), ("variant", self.variant or "(as derived)"),
                ("linear", self.linear)]
        if self.source:
            rows.append(("source", self.source))
        body = [(kind, q.name, q.unit, "" if q.nominal is None else _display.num(q.nominal), q.description)
                for kind, qs in (("state", self.states), ("design variable", self.parameters),
                                 ("input", self.inputs), ("fixed", self.fixed)) for q in qs]
        return _display.table(f"fwsens.Model {self.name}", rows, ("kind", "name", "unit", "nominal", "description"),
                              body)

    # ---- parameters -----------------------------------------------------
    def params_vector(self, params: ParamsLike = None) -> np.ndarray:
        """Design variables as a vector in :attr:`parameter_names` order, validated.

        ``params`` is a mapping by name (missing names take the nominal value),
        a sequence in model order, or None for the nominal vehicle.
        """
        if params is None:
            return self._nominal_vector.copy()
        if isinstance(params, Mapping):
            unknown = set(params) - set(self.parameter_names)
            if unknown:
                raise ValueError(
                    f"params: unknown design variable(s) {sorted(unknown)}; accepted {list(self.parameter_names)}"
                )
            values = [params.get(q.name, q.nominal) for q in self.parameters]
        else:
            values = _entries(params, f"params: accepted a mapping by name or {self.n_b} numbers in the order "
                                      f"{list(self.parameter_names)}")
            if len(values) != self.n_b:
                raise ValueError(
                    f"params: {len(values)} values given; accepted {self.n_b} in the order "
                    f"{list(self.parameter_names)}"
                )
        return np.array([q.check(v, f"params[{q.name!r}]") for q, v in zip(self.parameters, values)])

    def implausible(self, params: ParamsLike = None) -> list[str]:
        """Design variables far outside any road vehicle (:data:`PLAUSIBLE`, by unit), one sentence each.

        Accepted values (in the model's range) that no road vehicle has: most often a unit slip. Zero and the
        sign are left to the model's range; the magnitude is compared.

        Examples
        --------
        >>> import fwsens
        >>> for line in fwsens.load_model("bicycle_fws").implausible({"lf": 120.0, "m": 0.01}):
        ...     print(line)
        m = 0.01 kg is far below a mass of any road vehicle (plausible 10 .. 1e+06 kg)
        lf = 120 m is far above a length of any road vehicle (plausible 0.001 .. 50 m)
        """
        found = []
        for q, v in zip(self.parameters, self.params_vector(params)):
            lo, hi, what = PLAUSIBLE.get(q.unit, (0.0, math.inf, ""))
            size = abs(float(v))
            if size and not lo <= size <= hi:
                side = "below" if size < lo else "above"
                found.append(f"{q.name} = {float(v):g} {q.unit} is far {side} {what} of any road vehicle "
                             f"(plausible {lo:g} .. {hi:g} {q.unit})")
        return found

    @cached_property
    def _nominal_vector(self) -> np.ndarray:
        """The nominal vehicle, validated like any other (once: every ``simulate`` without params asks for it)."""
        return self.params_vector({})

    def fixed_vector(self, fixed: Mapping[str, float] | Sequence[float] | float) -> np.ndarray:
        """Fixed parameters (the speed V [m/s]) as a vector in :attr:`fixed_names` order, validated.

        ``fixed`` is a mapping by name, a sequence in that order, or one number for a single fixed parameter.
        """
        accepted = f"fixed: accepted {len(self.fixed)} number(s) for {list(self.fixed_names)}"
        if isinstance(fixed, Mapping):
            missing = set(self.fixed_names) - set(fixed)
            if missing:
                raise ValueError(f"fixed parameters missing {sorted(missing)}")
            values = [fixed[n] for n in self.fixed_names]
        else:
            values = _entries(fixed, accepted)
        if len(values) != len(self.fixed):
            raise ValueError(accepted)
        return np.array([q.check(v, q.name) for q, v in zip(self.fixed, values)])

    def _u(self, u: ArrayLike) -> np.ndarray:
        v = np.atleast_1d(np.asarray(u, dtype=float))
        if v.shape != (len(self.inputs),):
            raise ValueError(f"inputs: expected {len(self.inputs)} value(s) for {list(self.input_names)}")
        return v

    def _z(self, y: ArrayLike, n: int) -> np.ndarray:
        v = np.zeros(self.n_y)
        y = np.asarray(y, dtype=float).ravel()
        if y.shape[0] != n:
            raise ValueError(f"state vector: expected length {n}, got {y.shape[0]}")
        v[:n] = y
        return v

    # ---- kernels (numpy in, numpy out) ----------------------------------
    def kernel_function(self, name: str, t: float = 0.0, y: ArrayLike | None = None, p: ParamsLike = None, *,
                        speed_kmh: float | None = None, V_mps: float | None = None, fixed: Any = None,
                        delta: Any = None) -> np.ndarray:
        """Evaluate generated kernel function ``name`` (see :attr:`kernel_functions`), shaped as generated.

        ``y`` holds as many values as the function reads (the coupled state for
        ``rhs``/``jac``, the states otherwise; None for zeros); ``p`` the design variables
        (None: nominal); the speed exactly one of ``speed_kmh`` [km/h] or ``V_mps`` [m/s]
        (or ``fixed``, every fixed parameter, for a model whose fixed parameters are not
        just the speed ``V``); ``delta`` the inputs (None for zeros).

        Raises
        ------
        ValueError
            An unknown function, a value out of range, or not exactly one speed given.
        """
        spec = next((f for f in self.meta["kernel_functions"] if f["name"] == name), None)
        if spec is None:
            raise ValueError(f"kernel function {name!r}: accepted {', '.join(self.kernel_functions)}")
        self.require_kernels((name,), f"kernel_function({name!r})")
        if isinstance(p, (int, float, np.number)) and not isinstance(p, bool) and self.n_b != 1:
            raise ValueError(f"{name}(..., {p!r}): the speed is keyword-only, {name}(speed_kmh={p!r}) or "
                             f"{name}(V_mps=...); the positional argument is the design variables (a mapping by name, "
                             f"{self.n_b} numbers in the order {list(self.parameter_names)}, or None for nominal)")
        n = self.n_y if spec["reads"] == "n_y" else self.n_z
        sizes = {"n_z": self.n_z, "n_b": self.n_b, "n_u": len(self.inputs), "n_c": len(self.fixed), "n_y": self.n_y,
                 "n_o": len(self.outputs)}
        y = np.zeros(n) if y is None else y
        delta = np.zeros(len(self.inputs)) if delta is None else delta
        out = _core.call_kernel(self.capsule(), name, t, self._z(y, n), self.params_vector(p),
                                self._fixed(speed_kmh, V_mps, fixed), self._u(delta))
        return out.reshape([sizes[s] for s in spec["shape"]])

    def _fixed(self, speed_kmh: Any, V_mps: Any, fixed: Any) -> np.ndarray:
        """The fixed-parameter vector from exactly one of ``speed_kmh``, ``V_mps`` or ``fixed``."""
        given = [k for k, v in (("speed_kmh", speed_kmh), ("V_mps", V_mps), ("fixed", fixed)) if v is not None]
        if len(given) != 1:
            raise ValueError(f"model {self.name}: give the speed once, as speed_kmh= (km/h) or V_mps= (m/s); "
                             f"got {', '.join(given) or 'neither'}")
        if fixed is not None:
            return self.fixed_vector(fixed)
        if speed_kmh is not None:
            return self.fixed_vector({"V": kmh_to_ms(self.speed_range.check(speed_kmh, "speed_kmh"))})
        if "V" not in self.fixed_names:
            raise ValueError(f"model {self.name} has no speed parameter V (fixed: {', '.join(self.fixed_names)}); "
                             "pass fixed=")
        return self.fixed_vector({"V": V_mps})

    def rhs(self, t: float, y: ArrayLike, p: ParamsLike = None, *, speed_kmh: float | None = None,
            V_mps: float | None = None, fixed: Any = None, delta: Any = None) -> np.ndarray:
        """Coupled RHS, ``y = [z, vec(dz/db)]`` row-major; speed as in :meth:`kernel_function`."""
        return self.kernel_function("rhs", t, y, p, speed_kmh=speed_kmh, V_mps=V_mps, fixed=fixed, delta=delta)

    def jac(self, t: float, y: ArrayLike, p: ParamsLike = None, *, speed_kmh: float | None = None,
            V_mps: float | None = None, fixed: Any = None, delta: Any = None) -> np.ndarray:
        """Jacobian of the coupled RHS with respect to y, (n_y, n_y)."""
        return self.kernel_function("jac", t, y, p, speed_kmh=speed_kmh, V_mps=V_mps, fixed=fixed, delta=delta)

    def f(self, z: ArrayLike, p: ParamsLike = None, *, speed_kmh: float | None = None, V_mps: float | None = None,
          fixed: Any = None, delta: Any = None) -> np.ndarray:
        """State RHS ``f(z, b, u)``."""
        return self.kernel_function("f", 0.0, z, p, speed_kmh=speed_kmh, V_mps=V_mps, fixed=fixed, delta=delta)

    def A(self, p: ParamsLike = None, *, speed_kmh: float | None = None, V_mps: float | None = None,
          fixed: Any = None, z: ArrayLike | None = None, delta: Any = None) -> np.ndarray:
        """System matrix ``df/dz`` (n_z, n_z) at ``z`` (default at rest).

        Examples
        --------
        >>> import fwsens
        >>> model = fwsens.load_model("bicycle_fws")
        >>> model.A(speed_kmh=80).shape
        (2, 2)
        """
        return self.kernel_function("A", 0.0, z, p, speed_kmh=speed_kmh, V_mps=V_mps, fixed=fixed, delta=delta)

    def B(self, p: ParamsLike = None, *, speed_kmh: float | None = None, V_mps: float | None = None,
          fixed: Any = None, z: ArrayLike | None = None, delta: Any = None) -> np.ndarray:
        """Input matrix ``df/du`` (n_z, n_u)."""
        return self.kernel_function("B", 0.0, z, p, speed_kmh=speed_kmh, V_mps=V_mps, fixed=fixed, delta=delta)

    def f_b(self, z: ArrayLike, p: ParamsLike = None, *, speed_kmh: float | None = None,
            V_mps: float | None = None, fixed: Any = None, delta: Any = None) -> np.ndarray:
        """Parameter derivatives ``df/db`` (n_z, n_b)."""
        return self.kernel_function("f_b", 0.0, z, p, speed_kmh=speed_kmh, V_mps=V_mps, fixed=fixed, delta=delta)


def _read_json(path: Any, name: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelBuildError(f"model {name}: {path} is missing; run `make generate`") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelBuildError(f"model {name}: {path} is not valid JSON ({exc}); run `make generate`") from None
    if not isinstance(data, dict):
        raise ModelBuildError(f"model {name}: {path} is not a JSON object; run `make generate`")
    return data


def _entries(values: Any, message: str) -> list[Any]:
    """The entries of a number or a (nested) sequence as the objects given, for checking one by one: no
    conversion to float first, which would accept True as 1.0 and drop imaginary parts."""
    if isinstance(values, (str, bytes)):
        raise ValueError(message)
    try:
        return list(np.asarray(values, dtype=object).ravel())
    except (TypeError, ValueError):
        raise ValueError(message) from None


def _read_meta(name: str, filename: str) -> dict[str, Any]:
    return _read_json(resources.files("fwsens.generated").joinpath(name, filename), name)


def load_study_data(name: str = "bicycle_fws") -> dict[str, Any]:
    """``study.json`` of a model: the errata table and the printed-equation replay variants."""
    return _read_meta(name, "study.json")


def model_dirs() -> tuple[Path, ...]:
    """Folders searched for user model files ``<name>.py``: ``$FWSENS_MODELS`` (``os.pathsep``-separated)."""
    return tuple(Path(d).expanduser() for d in os.environ.get("FWSENS_MODELS", "").split(os.pathsep) if d)


def defines_model(path: Path) -> bool:
    """Whether the Python file ``path`` defines a model: a top-level ``def build(...)`` (read, not run)."""
    try:
        tree = ast.parse(path.read_text(encoding="utf-8", errors="replace"), filename=str(path))
    except (SyntaxError, ValueError, OSError):
        return False
    return any(isinstance(n, ast.FunctionDef) and n.name == "build" for n in tree.body)


def user_models() -> dict[str, Path]:
    """User model files found in :func:`model_dirs`, by name (shipped names take precedence): the ``.py`` files
    that define a model (:func:`defines_model`; helpers and other scripts in the folder are not models)."""
    found: dict[str, Path] = {}
    for d in model_dirs():
        for p in sorted(d.glob("*.py")) if d.is_dir() else []:
            if p.stem.isidentifier() and not p.stem.startswith("_") and p.stem not in found and defines_model(p):
                found[p.stem] = p
    return found


def _is_path(name: str | os.PathLike[str]) -> bool:
    return isinstance(name, os.PathLike) or str(name).endswith(".py") or os.sep in str(name)


def load_model(name: str | os.PathLike[str], variant: str = "") -> Model:
    """Load a compiled model: a shipped one by name, or your own model file (built on first use).

    Parameters
    ----------
    name
        A shipped model (:func:`available_models`), the name of a model file in a folder of
        ``$FWSENS_MODELS``, or a path to a model file ``my_model.py`` written like
        ``codegen/models/bicycle_fws.py``: it is derived, generated and compiled into the
        per-user cache by :func:`fwsens.modelbuild.build_model` unless an up-to-date build is
        there already.
    variant
        Kernel variant (e.g. a printed-equation replay of the study model).

    Raises
    ------
    ValueError
        ``name`` is neither a shipped model nor a usable model file.
    ModelBuildError
        The compiled kernel is missing or stale (built from other sources, another generator
        version or ABI), or building a model file failed.
    """
    if not _is_path(name) and str(name) not in available_models() and str(name) in user_models():
        name = user_models()[str(name)]
    if _is_path(name):
        path = model_file(name)
        folder = build_model(path)
        try:
            return _load_built(path, folder, variant)
        except (ModelBuildError, ValueError, OSError) as exc:  # a cache entry broken since it was built
            if isinstance(exc, MissingDependencyError):
                raise
            warnings.warn(f"the cached build of {path} at {folder} is broken ({exc}); building it again",
                          CacheRepairWarning, stacklevel=2)
            for module in [m for m in sys.modules if m.startswith(package_module_name(folder))]:
                del sys.modules[module]
            folder = build_model(path, force=True)
            try:
                return _load_built(path, folder, variant)
            except (ModelBuildError, ValueError, OSError) as again:
                raise ModelBuildError(f"model file {path}: its fresh build at {folder} does not load either "
                                      f"({again}); check the C compiler and `fwsens build {path} --force`") from None
    models = available_models()
    if name not in models:
        extra = f"; or a model file (.py) or a name in $FWSENS_MODELS ({', '.join(user_models()) or 'none'})"
        raise ValueError(f"model {name!r} is unknown; accepted: {', '.join(models)}{extra}")
    meta = _read_meta(str(name), "model.json")
    return _checked(str(name), meta, importlib.import_module(f"fwsens.generated.{name}"), variant, "")


def _load_built(path: Path, folder: Path, variant: str) -> Model:
    meta = _read_json(folder / "model.json", path.stem)
    return _checked(path.stem, meta, import_package(folder), variant, str(path))


def _checked(name: str, meta: dict[str, Any], package: Any, variant: str, source: str) -> Model:
    if meta.get("generator_version") != GENERATOR_VERSION:
        raise ModelBuildError(
            f"model {name}: generated by codegen {meta.get('generator_version')}, this runtime reads "
            f"{GENERATOR_VERSION}; run `make generate build`"
        )
    if package.SOURCE_SHA256 != meta["source_sha256"]:
        raise ModelBuildError(
            f"model {name}: model.json records sources sha256 {meta['source_sha256'][:12]}..., its package "
            f"{package.SOURCE_SHA256[:12]}...; regenerate and rebuild with `make generate build`"
        )
    model = Model(name, meta, package.load_kernel(), "", source)
    return model.with_variant(variant) if variant else model


def speed_range(model: Model) -> Interval:
    """The speeds [km/h] ``model`` accepts (:attr:`Model.speed_range`).

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.model import speed_range
    >>> str(speed_range(fwsens.load_model("bicycle_fws")))
    '(0, 540] km/h'
    """
    return model.speed_range
