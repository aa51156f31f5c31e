"""Export a model with its sensitivities as a Functional Mock-up Unit (FMI 2.0 / 3.0, Model Exchange or
Co-Simulation).

An FMU's own derivative functions (``fmi2GetDirectionalDerivative``, ``fmi3GetAdjointDerivative``) are
instantaneous partials of the model's equations; an importer does not integrate sensitivity equations. The FMU
written here carries them: its continuous state is the coupled vector ``[z; vec(dz/db)]`` of the generated
kernel, so every state's trajectory sensitivity ``dz_i/db_j (t)`` is an output beside the state, and so is each
model output's ``dg/db = g_z S + g_b``. Everything comes from this project's templates
(``fwsens/export/templates``): the model header, the FMI functions, ``modelDescription.xml``; the C is compiled
here against the FMI headers that FMPy ships (the ``[fmu]`` extra).

Variables (one Real / Float64 each, names as in ``timeseries.csv``): the states and their sensitivities
``dz_db`` (outputs, continuous states in Model Exchange, start 0 and settable before initialisation), ``der(.)``
of each (Model Exchange), the model's outputs and ``dg_db``, the inputs (steer angles), the design variables and
fixed parameters (``parameter``, ``fixed``, start = the model's nominal value, min/max its accepted range; an
open lower bound is checked when initialisation ends). A Co-Simulation FMU integrates inside: a linear coupled
system by its exact propagator under the input held over each communication step, a nonlinear one by CVODES's
Adams method (linked into the FMU from the system's SUNDIALS 6), with parameters ``rtol`` and ``atol``.

The FMI 2.0 Model Exchange export of the study model, compiled, takes well under a second of the 10 s target;
see ``docs/guide/fmu.md``.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import importlib
import importlib.metadata
import importlib.resources
import json
import math
import numbers
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fwsens._resources import require_extra
from fwsens.errors import ModelBuildError, SolverError
from fwsens.model import Model, load_model
from fwsens.model.build import build_model, c_compiler
from fwsens.model.inputs import StepSteer
from fwsens.simulation.core import simulate
from fwsens.units import cf_unit, quotient_unit

#: The FMI versions and interfaces :func:`fmu` writes.
FMI_VERSIONS = ("2.0", "3.0")
KINDS = ("me", "cs")
#: C flags of the FMU's shared library: only the FMI functions are exported (the headers mark them visible).
FMU_CFLAGS = ("-O2", "-std=c99", "-fPIC", "-fvisibility=hidden", "-ffp-contract=off", "-Wall",
              "-Wno-unused-function")
#: A fixed timestamp for the archive's entries: the same model and options give the same bytes.
_ZIP_TIME = (2020, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class _Var:
    name: str
    vr: int
    description: str
    causality: str
    variability: str
    initial: str | None = None
    unit: str = ""
    start: str | None = None
    nominal: str | None = None
    min: str | None = None
    max: str | None = None
    derivative_of: int | None = None  # the state this is the derivative of: FMI 3.0 its value reference, 2.0 index


def fmu(model: Model | str | os.PathLike[str], path: str | os.PathLike[str] | None = None, *,
        fmi_version: str = "2.0", kind: str = "me", rtol: float = 1e-8, atol: float = 1e-10,
        stop_time: float = 3.0, step: float = 0.01, quiet: bool = True) -> Path:
    """Write ``model`` with its sensitivities as an FMU and return its path.

    Parameters
    ----------
    model
        A loaded model, a shipped model's name or a model file (built first, as :func:`fwsens.load_model` does).
    path
        The ``.fmu`` to write (default ``<model>-fmi<2|3>-<me|cs>.fmu`` in the working directory); written to a
        temporary file and renamed, so an interrupted export leaves no half-written FMU.
    fmi_version
        ``"2.0"`` or ``"3.0"`` (``"2"`` and ``"3"`` too).
    kind
        ``"me"`` (Model Exchange: the importer integrates the coupled system) or ``"cs"`` (Co-Simulation: the
        FMU integrates it over each communication step).
    rtol, atol
        Co-Simulation of a nonlinear model: the start values of the FMU's ``rtol`` and ``atol`` parameters
        (CVODES's relative tolerance, and the absolute one per unit of each state's nominal value).
    stop_time, step
        The ``DefaultExperiment`` written into ``modelDescription.xml`` [s].
    quiet
        No progress lines on stderr.

    Returns
    -------
    pathlib.Path
        The FMU written.

    Raises
    ------
    ValueError
        An option outside its accepted values.
    ModelBuildError
        The C compiler or (Co-Simulation of a nonlinear model) SUNDIALS CVODES is missing, or compiling failed.
    MissingDependencyError
        FMPy (whose FMI headers the FMU is compiled against) or jinja2 is not installed: ``pip install
        'fwsens[fmu]'``.

    Examples
    --------
    >>> import fwsens.export, tempfile, zipfile, pathlib
    >>> out = fwsens.export.fmu("bicycle_fws", pathlib.Path(tempfile.mkdtemp()) / "study.fmu")
    >>> sorted(n for n in zipfile.ZipFile(out).namelist() if not n.startswith("sources/"))
    ['binaries/linux64/bicycle_fws.so', 'modelDescription.xml']
    """
    version = _version(fmi_version)
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: accepted 'me' (Model Exchange) or 'cs' (Co-Simulation)")
    for name, value in (("rtol", rtol), ("atol", atol), ("stop_time", stop_time), ("step", step)):
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r}: accepted a finite number > 0")
    if rtol >= 1:
        raise ValueError(f"rtol = {rtol!r}: accepted a number in (0, 1)")
    require_extra("fmu", ("jinja2", "fmpy"), "exporting an FMU", ["fmpy>=0.3.20", "jinja2>=3.1"])
    m = model if isinstance(model, Model) else load_model(model)
    if m.variant:
        raise ValueError(f"model {m.name} variant {m.variant!r}: an FMU is exported from the model as derived "
                         "(variant '')")
    m.require_kernels(("jac", "rhs_u", "out_sens_y", "out_sens_u"), "an FMU (its directional derivatives)")
    missing = [q.name for q in (*m.parameters, *m.fixed) if q.nominal is None]
    if missing:
        raise ValueError(f"model {m.name}: {', '.join(missing)} {'has' if len(missing) == 1 else 'have'} no nominal "
                         "value, which an FMU's parameter starts at; give it one in the model file")
    stepper = "none" if kind == "me" else ("exact" if m.meta.get("coupled_linear") else "cvodes")
    identifier = _identifier(m.name)
    out = Path(path) if path is not None else Path(f"{m.name}-fmi{version[0]}-{kind}.fmu")
    if out.suffix != ".fmu":
        raise ValueError(f"path {str(out)!r}: an FMU's file name ends in .fmu")
    sources = _kernel_sources(m)
    context = _context(m, version, kind, stepper, identifier, rtol, atol, stop_time, step)
    with tempfile.TemporaryDirectory(prefix="fwsens-fmu-") as tmp:
        root = Path(tmp) / "fmu"
        src = root / "sources"
        src.mkdir(parents=True)
        for name in ("kernel.c", "kernel.h"):
            shutil.copyfile(sources / name, src / name)
        shutil.copyfile(Path(__file__).parents[1] / "include" / "fwsens_kernel.h", src / "fwsens_kernel.h")
        wrapper = f"fmi{version[0]}.c"
        rendered = {"fmu_model.h": "fmu_model.h.j2", "fmu_core.c": "fmu_core.c.j2", wrapper: f"{wrapper}.j2",
                    "modelDescription.xml": f"fmi{version[0]}.xml.j2"}
        for target, template in rendered.items():
            dest = root / target if target.endswith(".xml") else src / target
            dest.write_text(_render(template, context), encoding="utf-8")
        binary = root / "binaries" / _platform(version) / f"{identifier}{_library_suffix()}"
        binary.parent.mkdir(parents=True)
        if not quiet:
            print(f"fwsens: compiling the FMI {version} {'Co-Simulation' if kind == 'cs' else 'Model Exchange'} "
                  f"FMU of {m.name}", file=sys.stderr, flush=True)
        linked = _compile(src, [src / wrapper, src / "kernel.c"], binary, cvodes=stepper == "cvodes")
        if linked is not None:  # CVODES is in the binary: its licence goes with it (FMI 3.0: documentation/licenses)
            docs = root / "documentation" / ("licenses" if version == "3.0" else "")
            docs.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(linked, docs / "LICENSE-SUNDIALS.txt")
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
        partial = Path(name)
        try:
            with os.fdopen(fd, "wb") as fh:
                with zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as archive:
                    for file in sorted(p for p in root.rglob("*") if p.is_file()):
                        info = zipfile.ZipInfo(file.relative_to(root).as_posix(), _ZIP_TIME)
                        info.compress_type = zipfile.ZIP_DEFLATED
                        info.external_attr = 0o644 << 16
                        archive.writestr(info, file.read_bytes())
                fh.flush()
                os.fsync(fh.fileno())
            partial.chmod(0o644)
            os.replace(partial, out)
        finally:
            partial.unlink(missing_ok=True)
    return out


def _version(fmi_version: str) -> str:
    v = {"2": "2.0", "3": "3.0"}.get(str(fmi_version), str(fmi_version))
    if v not in FMI_VERSIONS:
        raise ValueError(f"fmi_version {fmi_version!r}: accepted '2.0' or '3.0'")
    return v


def _identifier(name: str) -> str:
    ident = re.sub(r"\W", "_", name, flags=re.ASCII)
    return ident if re.match(r"[A-Za-z_]", ident) else f"m_{ident}"


def _kernel_sources(m: Model) -> Path:
    """The folder of the generated C the loaded kernel was compiled from (checked by the kernel.c digest)."""
    if m.source:
        package = build_model(m.source)
        built = json.loads((package / "model.json").read_text(encoding="utf-8"))
        if built.get("source_sha256") != m.meta["source_sha256"]:
            raise ModelBuildError(f"model file {m.source} changed since it was loaded; load it again "
                                  "(fwsens.load_model) and export the model it is now")
        expected = _package_constant(package / "__init__.py", "KERNEL_C_SHA256")
    else:
        package = Path(str(importlib.resources.files("fwsens.generated") / m.name))
        expected = importlib.import_module(f"fwsens.generated.{m.name}").KERNEL_C_SHA256
    kernel_c = package / "kernel.c"
    if not kernel_c.is_file() or hashlib.sha256(kernel_c.read_bytes()).hexdigest() != expected:
        raise ModelBuildError(f"model {m.name}: the generated C at {package} is missing or not the source of the "
                              "compiled kernel; rebuild it (`make generate build`, or `fwsens build FILE --force`)")
    return package


def _package_constant(init: Path, name: str) -> str:
    found = re.search(rf'^{name} = "([0-9a-f]+)"$', init.read_text(encoding="utf-8"), re.M)
    return found.group(1) if found else ""


def _platform(version: str) -> str:
    machine = platform.machine().lower()
    arch = {"amd64": "x86_64", "arm64": "aarch64"}.get(machine, machine)
    system = {"linux": "linux", "darwin": "darwin"}.get(sys.platform)
    if system is None or arch not in ("x86_64", "aarch64"):
        raise ModelBuildError(f"exporting an FMU on {sys.platform}/{machine}: only Linux and macOS on x86_64 and "
                              "aarch64 are supported (the FMU's binary is compiled here)")
    if version == "3.0":
        return f"{arch}-{system}"
    if arch != "x86_64":  # FMI 2.0 names only 32/64-bit platforms
        raise ModelBuildError(f"FMI 2.0 has no binaries folder for {arch}; export FMI 3.0 (--fmi 3)")
    return f"{system}64"


def _library_suffix() -> str:
    return ".dylib" if sys.platform == "darwin" else ".so"


def _headers() -> Path:
    folder = Path(str(importlib.resources.files("fmpy") / "c-code"))  # the [fmu] extra, checked by require_extra
    if not (folder / "fmi2Functions.h").is_file() or not (folder / "fmi3Functions.h").is_file():
        raise ModelBuildError(f"FMPy at {folder.parent} ships no FMI 2.0/3.0 headers (c-code/fmi2Functions.h, "
                              "fmi3Functions.h); install FMPy >= 0.3.20")
    return folder


def sundials_prefix() -> Path | None:
    """The prefix of a SUNDIALS 6 installation with CVODES's headers and library (``$SUNDIALS_DIR``, ``/usr``,
    ``/usr/local``), or None."""
    for prefix in filter(None, [os.environ.get("SUNDIALS_DIR"), "/usr", "/usr/local"]):
        config = Path(prefix) / "include" / "sundials" / "sundials_config.h"
        if config.is_file():
            major = re.search(r"#define SUNDIALS_VERSION_MAJOR (\d+)", config.read_text(errors="replace"))
            if major and major.group(1) == "6":
                return Path(prefix)
    return None


def sundials_licence(prefix: Path) -> Path | None:
    """SUNDIALS's licence (BSD 3-clause) of the installation at ``prefix``: ``$SUNDIALS_LICENSE``, the Debian
    package's copyright file or the LICENSE of a source installation."""
    candidates = [os.environ.get("SUNDIALS_LICENSE", ""),
                  *sorted(str(p) for p in (prefix / "share" / "doc").glob("libsundials-cvodes*/copyright")),
                  str(prefix / "share" / "doc" / "sundials" / "LICENSE"), str(prefix / "LICENSE")]
    return next((Path(c) for c in candidates if c and Path(c).is_file()), None)


def _cvodes_library(prefix: Path) -> list[str]:
    """How to link CVODES into the FMU: its static archive where it is position-independent, else the shared
    library (the FMU then needs SUNDIALS 6 where it runs)."""
    folders = [prefix / "lib", *sorted((prefix / "lib").glob("*-linux-gnu")), prefix / "lib64"]
    for lib in folders:
        if (lib / "libsundials_cvodes.a").is_file():
            # its symbols stay inside the FMU: an importer's own SUNDIALS (FMPy loads one) is another library
            hide = ["-Wl,--exclude-libs,ALL"] if sys.platform.startswith("linux") else []
            return [*hide, str(lib / "libsundials_cvodes.a")]
    lib = next((f for f in folders if any(f.glob("libsundials_cvodes.*"))), prefix / "lib")
    return _shared_cvodes(lib)


def _shared_cvodes(lib: Path) -> list[str]:
    return [f"-L{lib}", f"-Wl,-rpath,{lib}", "-lsundials_cvodes"]


def availability() -> str:
    """One line on what an export can do here (``fwsens info``): FMPy's headers, and how CVODES would be linked
    into a Co-Simulation FMU of a nonlinear model."""
    try:
        fmpy_version = importlib.metadata.version("fmpy")
    except importlib.metadata.PackageNotFoundError:
        return ("not available: FMPy (its FMI headers) is not installed; "
                f"{sys.executable} -m pip install 'fwsens[fmu]'")
    prefix = sundials_prefix()
    if prefix is None:
        cs = "nonlinear Co-Simulation needs SUNDIALS 6 (libsundials-dev or SUNDIALS_DIR)"
    else:
        how = "statically" if _cvodes_library(prefix)[-1].endswith(".a") else "as a shared library"
        cs = f"nonlinear Co-Simulation links CVODES from {prefix} {how}"
    return f"FMI 2.0 / 3.0, Model Exchange and Co-Simulation (FMPy {fmpy_version}'s headers); {cs}"


def _compile(include: Path, sources: list[Path], binary: Path, *, cvodes: bool) -> Path | None:
    """Compile the FMU's library; with ``cvodes``, link SUNDIALS CVODES and return its licence file."""
    flags = [*FMU_CFLAGS, f"-I{include}", f"-I{_headers()}"]
    libs = ["-lm"]
    licence = None
    if cvodes:
        prefix = sundials_prefix()
        if prefix is None:
            raise ModelBuildError("the Co-Simulation FMU of a nonlinear model integrates with CVODES: SUNDIALS 6 "
                                  "was not found (Debian/Ubuntu: apt-get install libsundials-dev; elsewhere set "
                                  "SUNDIALS_DIR to its prefix)")
        licence = sundials_licence(prefix)
        if licence is None:
            raise ModelBuildError(f"SUNDIALS at {prefix}: no licence file found to ship with CVODES in the FMU; set "
                                  "SUNDIALS_LICENSE to its LICENSE file")
        flags.append(f"-I{prefix / 'include'}")
        libs = [*_cvodes_library(prefix), "-lm"]
    # run in the sources' folder with their bare names: the library records the names it was compiled from, and a
    # temporary folder's path would make every export's bytes differ
    command = [*c_compiler(), *flags, "-shared", "-o", str(binary), *(s.name for s in sources), *libs]
    done = _run(command, include)
    if done.returncode != 0 and cvodes and libs[-2].endswith(".a"):  # an archive not built -fPIC: link the library
        command = [*command[:-len(libs)], *_shared_cvodes(Path(libs[-2]).parent), "-lm"]
        done = _run(command, include)
    if done.returncode != 0:
        raise ModelBuildError(f"compiling the FMU failed ({' '.join(command)}):\n{done.stderr[-3000:]}")
    return licence


def _run(command: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=cwd)
    except FileNotFoundError:
        raise ModelBuildError(f"no C compiler {command[0]!r} (set CC, or install gcc/clang)") from None
    except subprocess.TimeoutExpired:
        raise ModelBuildError(f"compiling the FMU took more than 600 s ({command[0]})") from None


@functools.lru_cache(maxsize=1)
def _environment() -> Any:
    import jinja2  # the [fmu] extra, checked by require_extra; only an export needs it

    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(Path(__file__).parent / "templates")),
        undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
        autoescape=lambda name: bool(name and name.endswith(".xml.j2")))


def _render(template: str, context: Mapping[str, Any]) -> str:
    return str(_environment().get_template(template).render(**context))


def _num(x: float) -> str:
    return repr(float(x))


def _c_num(x: float | None, missing: str) -> str:
    return missing if x is None or math.isinf(x) else repr(float(x))


def _unit(unit: str) -> str:
    """A model's unit as the FMU declares it: none for dimensionless."""
    unit = cf_unit(unit)
    return "" if unit == "1" else unit


def _per(num: str, den: str) -> str:
    return _unit(quotient_unit(num, den))


def _context(m: Model, version: str, kind: str, stepper: str, identifier: str, rtol: float, atol: float,
             stop_time: float, step: float) -> dict[str, Any]:
    n_z, n_b = m.n_z, m.n_b
    outputs = m.outputs
    n_o, n_u, n_c = len(outputs), len(m.inputs), len(m.fixed)
    n_y = n_z * (1 + n_b)
    params = m.parameters
    y_nominal = _nominals(m)
    every = _variables(m, stepper, y_nominal, rtol, atol)
    names = [v.name for v in every]
    assert [v.vr for v in every] == list(range(len(every)))  # fws_names is indexed by value reference
    repeated = sorted(n for n, count in collections.Counter(names).items() if count > 1)
    if repeated:
        raise ValueError(f"model {m.name}: the FMU's variable names {', '.join(repeated)} occur twice (a state's "
                         "sensitivity d<state>_d<variable> is named like another state or output's); rename one")
    templates = sorted((Path(__file__).parent / "templates").glob("*.j2"))
    digest = hashlib.sha256(json.dumps([m.meta["source_sha256"], m.meta.get("kernel_abi"), version, kind,
                                        stepper, rtol, atol, stop_time, step, _fwsens_version(), c_compiler(),
                                        [hashlib.sha256(t.read_bytes()).hexdigest() for t in templates]]).encode())
    token = "{" + str(uuid.UUID(bytes=digest.digest()[:16])) + "}"
    variables = [v for v in every if (v.vr or version == "3.0") and (kind == "me" or v.derivative_of is None)]
    pars = [*params, *m.fixed]
    context: dict[str, Any] = {
        "version": _fwsens_version(), "model": m.name, "title": m.title, "sha256": m.meta["source_sha256"],
        "identifier": identifier, "token": token, "kind": kind, "stepper": stepper,
        "n_z": n_z, "n_b": n_b, "n_u": n_u, "n_c": n_c, "n_y": n_y, "n_o": n_o,
        "b_start": [_num(p.nominal or 0.0) for p in params] or ["0.0"],  # (fmu() refused a missing nominal)
        "c_start": [_num(q.nominal or 0.0) for q in m.fixed] or ["0.0"],
        "par_lower": [_c_num(q.lower, "-HUGE_VAL") for q in pars] or ["0.0"],
        "par_lower_open": [str(int(q.lower is not None and q.lower_open is not False)) for q in pars] or ["0"],
        "par_upper": [_c_num(q.upper, "HUGE_VAL") for q in pars] or ["0.0"],
        "y_nominal": [_num(v) for v in y_nominal],
        "names": names, "rtol": _num(rtol), "atol": _num(atol),
        "variables": variables, "units": sorted({v.unit for v in variables if v.unit}),
        # the sources an importer can compile with the FMI headers alone (not a CVODES one: it links SUNDIALS)
        "compiled": [f"fmi{version[0]}.c", "kernel.c"] if stepper != "cvodes" else [],
        "stop_time": _num(stop_time), "step": _num(step),
        "tolerance": _num(rtol),
    }
    # FMI 2.0 refers to a variable by its 1-based index among the declared ones, FMI 3.0 by its value reference
    index = {v.vr: i + 1 for i, v in enumerate(variables)}

    def ref(vr: int) -> int:
        return index[vr] if version == "2.0" else vr

    context["variables"] = [replace(v, derivative_of=ref(v.derivative_of)) if v.derivative_of else v
                            for v in variables]
    context["outputs"] = [ref(v.vr) for v in variables if v.causality == "output"]
    context["derivatives"] = [ref(v.vr) for v in variables if v.derivative_of]
    context["initial_unknowns"] = [ref(v.vr) for v in variables
                                   if (v.causality == "output" and v.initial != "exact") or v.derivative_of]
    return context


#: The run whose peaks are the continuous states' nominal values: a 1 deg front-wheel step at the nominal speed.
NOMINAL_STEP_DEG = 1.0
NOMINAL_RUN_S = 3.0


def _nominals(m: Model) -> list[float]:
    """Each continuous state's typical magnitude (its ``nominal``: an importer's absolute tolerance is its relative
    tolerance times this): the peak of |y_i| over a :data:`NOMINAL_STEP_DEG` front-wheel step of
    :data:`NOMINAL_RUN_S` at the model's nominal values, to two digits. A sensitivity's unit guess
    ``1 / |b_j|`` (its state's unit per unit of the design variable) would make a weak coupling's tolerance
    thousands of times its size (the docs' yaw-roll model: d r/d I_x); where the run cannot be made (no nominal
    speed ``V``) or a component stays ~0, the guess is used (at least 1e-6 of it)."""
    guess = np.array([1.0] * m.n_z + [1.0 / abs(p.nominal) if p.nominal else 1.0
                                      for _ in m.states for p in m.parameters])
    speed = {q.name: q.nominal for q in m.fixed}.get("V")
    if m.fixed_names != ("V",) or not speed or len(m.inputs) != 1:
        return [float(f"{g:.2g}") for g in guess]
    try:
        run = simulate(m, V_mps=speed, steer=StepSteer(NOMINAL_STEP_DEG, 1.0), t=NOMINAL_RUN_S,
                       method="exact" if m.meta.get("coupled_linear") else "auto")
    except (SolverError, ValueError):  # a model that does not survive the step: its nominals are the guesses
        return [float(f"{g:.2g}") for g in guess]
    peak = np.abs(run.coupled).max(axis=0)
    return [float(f"{v:.2g}") for v in np.where(peak > 1e-6 * guess, peak, guess)]


def _variables(m: Model, stepper: str, y_nominal: list[float], rtol: float, atol: float) -> list[_Var]:
    """Every variable of the FMU's C, in value-reference order from 0 (fmu_model.h's layout); a description declares
    those of its FMI version and interface (no time in FMI 2.0, no derivatives in Co-Simulation)."""
    n_z, n_b = m.n_z, m.n_b
    outputs = m.outputs
    n_y = n_z * (1 + n_b)
    states, params = m.states, m.parameters
    vs = [_Var("time", 0, "simulation time", "independent", "continuous", unit="s")]
    coupled: list[tuple[str, str, str]] = [(s.name, _unit(s.unit), s.description) for s in states]
    coupled += [(f"d{s.name}_d{p.name}", _per(s.unit, p.unit),
                 f"sensitivity of the {s.description} to the {p.description} (open loop)")
                for s in states for p in params]
    for i, (name, unit, desc) in enumerate(coupled):
        vs.append(_Var(name, 1 + i, desc, "output", "continuous", "exact", unit, "0.0", _num(y_nominal[i])))
    for i, (name, unit, _) in enumerate(coupled):
        vs.append(_Var(f"der({name})", 1 + n_y + i, f"time derivative of {name}", "local", "continuous",
                       None, _per(unit, "s"), derivative_of=1 + i))
    vr = 1 + 2 * n_y
    for o in outputs:
        vs.append(_Var(o["name"], vr, o.get("description", ""), "output", "continuous", None, _unit(o["unit"])))
        vr += 1
    for o in outputs:
        for p in params:
            vs.append(_Var(f"d{o['name']}_d{p.name}", vr, f"sensitivity of the {o.get('description', '')} to the "
                           f"{p.description} (open loop)", "output", "continuous", None, _per(o["unit"], p.unit)))
            vr += 1
    for q in m.inputs:
        vs.append(_Var(q.name, vr, q.description, "input", "continuous", None, _unit(q.unit), "0.0"))
        vr += 1
    for q, what in [(p, "design variable") for p in params] + [(c, "fixed parameter") for c in m.fixed]:
        vs.append(_Var(q.name, vr, f"{q.description} ({what}; range {q.accepted()})", "parameter", "fixed",
                       "exact", _unit(q.unit), _num(q.nominal or 0.0), None,
                       None if q.lower is None else _num(q.lower), None if q.upper is None else _num(q.upper)))
        vr += 1
    if stepper == "cvodes":
        vs.append(_Var("rtol", vr, "relative tolerance of the FMU's integrator (CVODES Adams)", "parameter",
                       "fixed", "exact", "", _num(rtol), None, "0.0"))
        vs.append(_Var("atol", vr + 1, "absolute tolerance of the FMU's integrator per unit of a state's nominal",
                       "parameter", "fixed", "exact", "", _num(atol), None, "0.0"))
    return vs


def _fwsens_version() -> str:
    try:
        return importlib.metadata.version("fwsens")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"
