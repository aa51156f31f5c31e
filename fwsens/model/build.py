"""Your own model without a fork: derive, generate and compile a model file into a per-user cache.

A model file is written like ``codegen/models/bicycle_fws.py`` of the repository: a
function ``build()`` returning a :class:`fwsens.codegen.spec.ModelSpec`. :func:`build_model`
runs the same pipeline as ``make generate build`` on it (sympy derivation, code
generation, C compilation) into a cache folder keyed by everything the compiled kernel
depends on - the model source (and the private ``_*.py`` helpers beside it), the
generator, the C compiler and the Python ABI - so a changed source builds anew and a
stale entry is never used. Concurrent builds of the same model serialise on a lock
and publish with an atomic rename: the cache is never seen half-written.

The cache is ``$FWSENS_CACHE`` if set, else ``$XDG_CACHE_HOME/fwsens`` (default
``~/.cache/fwsens``). Building needs the ``[codegen]`` extra (sympy, jinja2), setuptools
and a C compiler; loading a built model needs neither.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

from fwsens._resources import extra_requirements, require_extra
from fwsens.errors import CacheRepairWarning, ModelBuildError

#: Marker of a complete cache entry (written last, before the atomic rename).
COMPLETE = "build.json"


def cache_root() -> Path:
    """Where built user models live (``$FWSENS_CACHE``, else ``$XDG_CACHE_HOME/fwsens`` or ``~/.cache/fwsens``)."""
    if os.environ.get("FWSENS_CACHE"):
        return Path(os.environ["FWSENS_CACHE"]).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "fwsens"


def codegen_requirements() -> list[str]:
    """The requirements of the ``codegen`` extra as installed (``sympy>=1.12``, ``jinja2>=3.1``)."""
    return extra_requirements("codegen", ["sympy>=1.12", "jinja2>=3.1"])


def _codegen(generate: bool = True) -> ModuleType:
    """The build-time generator: ``fwsens.codegen`` when installed, ``codegen`` in a checkout. With ``generate``
    its dependencies (sympy, jinja2) are checked first, so that a missing one is one line naming the command that
    installs it; without (hashing a model file: the standard library only) they need not be there."""
    if generate:
        require_extra("codegen", ("sympy", "jinja2"), "building a model", codegen_requirements())
    try:  # deferred: the generator imports sympy and jinja2 (seconds), which only a model build needs
        import fwsens.codegen as codegen
    except ImportError:
        try:
            import codegen  # type: ignore[no-redef]
        except ImportError as exc:
            raise ModelBuildError(
                f"building a model needs the code generator ({exc}): reinstall fwsens from its wheel or sdist"
            ) from None
    return codegen


def c_compiler() -> list[str]:
    """The C compiler: ``$CC``, else the one Python was built with, else ``cc`` (as setuptools picks it)."""
    return (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()


def _compiler_id() -> str:
    cc = " ".join(c_compiler())
    try:
        out = subprocess.run([*c_compiler(), "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired):
        out = ""
    return f"{cc}\n{out.splitlines()[0] if out else '?'}"


def model_file(path: str | os.PathLike[str]) -> Path:
    """``path`` as a model file: an existing ``.py`` file whose stem is a valid model name."""
    p = Path(path).expanduser()
    if p.suffix != ".py":
        raise ValueError(f"model file {str(path)!r}: accepted a path to a .py file defining build()")
    if not p.is_file():
        raise ValueError(f"model file {str(path)!r} does not exist (or is not a regular file)")
    if not p.stem.isidentifier() or p.stem.startswith("_"):
        raise ValueError(f"model file {p}: its name {p.stem!r} must be a Python identifier not starting with '_' "
                         "(it becomes the model's name)")
    return p.resolve()


def build_key(path: str | os.PathLike[str]) -> str:
    """The cache key of a model file: sha256 over its sources, the generator, the compiler and the Python ABI."""
    p = model_file(path)
    hashing = importlib.import_module(_codegen(generate=False).__name__ + ".hashing")  # standard library only
    h = hashlib.sha256()
    h.update(hashing.source_sha256(p).encode())  # the model file, its _*.py helpers and the generator
    h.update(_compiler_id().encode())
    h.update((sysconfig.get_config_var("EXT_SUFFIX") or "").encode() + sys.version.encode())
    return h.hexdigest()


def entry_dir(path: str | os.PathLike[str]) -> Path:
    """The cache folder a model file builds into (it exists once built)."""
    p = model_file(path)
    return cache_root() / "models" / f"{p.stem}-{build_key(p)[:20]}"


@contextlib.contextmanager
def _locked(lock: Path) -> Iterator[None]:
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def build_model(path: str | os.PathLike[str], *, force: bool = False, quiet: bool = True) -> Path:
    """Derive, generate and compile the model file ``path`` into the cache; return its package folder.

    Parameters
    ----------
    path
        A ``.py`` file defining ``build() -> ModelSpec``; its stem is the model name.
    force
        Build again even if the cache holds a complete entry for the same key.
    quiet
        Do not print what is being built.

    Returns
    -------
    pathlib.Path
        The model's package folder (``model.json``, the generated C, the compiled kernel).

    Raises
    ------
    ValueError
        ``path`` is not a usable model file, or its ``build()`` does not return a valid model.
    fwsens.ModelBuildError
        The generator is not installed, or the C compiler failed (its output is quoted).
    """
    p = model_file(path)
    entry = entry_dir(p)
    package = entry / p.stem
    if (entry / COMPLETE).is_file() and not force and _intact(entry, package):
        return package
    with _locked(entry.parent / f".{entry.name}.lock"):
        if (entry / COMPLETE).is_file() and not force:  # built by a concurrent process meanwhile, or broken
            broken = _broken(entry, package)
            if broken is None:
                return package
            notice = f"the cached build of {p} is broken ({broken}); building it again"
            if quiet:  # the API
                warnings.warn(notice, CacheRepairWarning, stacklevel=3)
            else:
                print(f"fwsens: {notice}", file=sys.stderr)
        tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name}.partial-", dir=entry.parent))
        try:
            _generate(p, tmp / p.stem, quiet)
            _compile(tmp / p.stem, p.stem, quiet)
            record = {"source": str(p), "key": build_key(p), "files": _digests(tmp / p.stem)}
            (tmp / COMPLETE).write_text(json.dumps(record, indent=2) + "\n")
            if entry.exists():
                shutil.rmtree(entry)
            os.rename(tmp, entry)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return package


def _digests(package: Path) -> dict[str, str]:
    """sha256 of every file of a built package (the compiled kernel above all), recorded when it is complete."""
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(package.iterdir()) if f.is_file()}


def _broken(entry: Path, package: Path) -> str | None:
    """What is wrong with a complete cache entry (a file changed or gone since it was built: a truncated kernel
    would crash the process that loads it), or None. An entry recorded without digests is taken as it is."""
    try:
        recorded = json.loads((entry / COMPLETE).read_text()).get("files")
    except (OSError, ValueError, AttributeError):
        return f"its record {entry / COMPLETE} is unreadable"
    if not isinstance(recorded, dict):
        return None
    for name, digest in recorded.items():
        f = package / name
        try:
            if hashlib.sha256(f.read_bytes()).hexdigest() != digest:
                return f"{f} changed since it was built"
        except OSError:
            return f"{f} is missing"
    return None


def _intact(entry: Path, package: Path) -> bool:
    return _broken(entry, package) is None


def _load_spec(p: Path) -> Any:
    name = f"_fwsens_model_source_{p.stem}"
    spec = importlib.util.spec_from_file_location(name, p)
    if spec is None or spec.loader is None:
        raise ValueError(f"model file {p}: cannot be imported")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(p.parent))  # a model may import its private helpers beside it
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        raise ValueError(f"model file {p}: importing it failed: {type(exc).__name__}: {exc}") from None
    finally:
        sys.path.remove(str(p.parent))
    if not callable(getattr(module, "build", None)):
        raise ValueError(f"model file {p}: defines no build() function returning a ModelSpec")
    try:
        model_spec = module.build()
    except Exception as exc:
        raise ValueError(f"model file {p}: build() failed{_where(exc, p.parent)}: {type(exc).__name__}: {exc}"
                         + _hint(exc)) from None
    if getattr(model_spec, "name", None) != p.stem:
        raise ValueError(f"model file {p}: build() returns a model named {getattr(model_spec, 'name', None)!r}; "
                         f"accepted {p.stem!r} (the file's name)")
    return model_spec


def _where(exc: BaseException, folder: Path) -> str:
    """`` at FILE line N (`source`)``: the innermost frame of the traceback in the model's folder (the model file
    or a helper beside it); empty if none."""
    import traceback

    frames = [f for f in traceback.extract_tb(exc.__traceback__) if Path(f.filename).parent == folder]
    if not frames:
        return ""
    f = frames[-1]
    return f" at {Path(f.filename).name} line {f.lineno}" + (f" (`{f.line.strip()}`)" if f.line else "")


def _hint(exc: BaseException) -> str:
    """What a failure of a model's build() most likely means, where it says too little itself."""
    if isinstance(exc, (IndexError, KeyError)):
        return ("; if this takes the solution of the balances (sympy.solve(...)[0] or [derivative]), they cannot be "
                "solved for the derivatives: fwsens.codegen.spec.solve_derivatives(balances, derivatives) says why "
                "(a singular system names the derivatives it leaves free)")
    return ""


def _generate(p: Path, out: Path, quiet: bool) -> None:
    cg = _codegen()
    derive = importlib.import_module(cg.__name__ + ".derive")
    render = importlib.import_module(cg.__name__ + ".render")
    if not quiet:
        print(f"fwsens: deriving and generating {p.stem} from {p}", file=sys.stderr, flush=True)
    base = derive.derive(_load_spec(p))
    files = render.render_model(base, [], p, {}, None)
    render.write_if_changed(out, files)


def _compile(package: Path, name: str, quiet: bool) -> None:
    from setuptools import Distribution, Extension

    include = Path(__file__).parents[1] / "include"  # fwsens/include, shipped as package data
    ext = Extension(f"{name}._kernel", [str(package / "module.c"), str(package / "kernel.c")],
                    include_dirs=[str(package), str(include)],
                    extra_compile_args=list(_codegen().KERNEL_CFLAGS))
    dist = Distribution({"ext_modules": [ext], "script_name": "fwsens-build"})
    cmd = dist.get_command_obj("build_ext")
    cmd.build_lib = str(package.parent)
    cmd.build_temp = str(package.parent / "build")
    if not quiet:
        print(f"fwsens: compiling {name}", file=sys.stderr, flush=True)
    log = package.parent / "compile.log"
    try:
        with open(log, "w") as fh, contextlib.redirect_stdout(fh), contextlib.redirect_stderr(fh):
            dist.run_command("build_ext")
    except (Exception, SystemExit) as exc:
        text = log.read_text(errors="replace")[-2000:] if log.exists() else ""
        raise ModelBuildError(f"model {name}: compiling the generated C failed ({exc}):\n{text}") from None
    shutil.rmtree(package.parent / "build", ignore_errors=True)


def package_module_name(package: Path) -> str:
    """The module name of a built model's package folder, private to its cache entry."""
    return f"fwsens_user_models.{package.name}_{hashlib.sha256(str(package).encode()).hexdigest()[:12]}"


def import_package(package: Path) -> ModuleType:
    """Import a built model's package folder under a name private to its cache entry."""
    name = package_module_name(package)
    if name in sys.modules:
        return sys.modules[name]
    if "fwsens_user_models" not in sys.modules:
        root = ModuleType("fwsens_user_models")
        root.__path__ = []
        sys.modules["fwsens_user_models"] = root
    spec = importlib.util.spec_from_file_location(name, package / "__init__.py",
                                                  submodule_search_locations=[str(package)])
    if spec is None or spec.loader is None:
        raise ModelBuildError(f"{package}: not a built model (no __init__.py)")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module
