"""Compiled extensions; all other packaging lives in pyproject.toml.

* one plain C extension per folder of generated/ (the model kernels and a small module handing
  them out as capsules, output of `make generate`; no Cython, so each compiles in about a second);
* fwsens._core: input evaluation, compiled RHS adaptor, exact propagator (OpenMP);
* fwsens.solvers._cvodes: the SUNDIALS CVODES wrapper, built when CVODES headers exist
  (Debian: libsundials-dev; elsewhere set SUNDIALS_DIR to the install prefix).
"""

import os
import re
import sys
from pathlib import Path

import numpy as np
from Cython.Build import cythonize
from setuptools import find_namespace_packages, Extension, setup
from setuptools.command.build_ext import build_ext as _build_ext

try:
    from setuptools.modified import newer_group
except ImportError:  # setuptools < 69
    from distutils.dep_util import newer_group

ROOT = Path(__file__).parent
sys.path.insert(0, str(ROOT))
from codegen import KERNEL_CFLAGS  # noqa: E402 (the kernels' flags, shared with fwsens.modelbuild)

INCLUDE = "fwsens/include"
CPUS = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
CFLAGS = list(KERNEL_CFLAGS)
SEAM_HEADERS = sorted(str(p.relative_to(ROOT)) for p in (ROOT / INCLUDE).glob("*.h"))


class build_ext(_build_ext):
    """``--inplace`` compiles only the extensions whose in-place file is older than a source or header.

    setuptools builds in build/ first and decides there, so a tree without build/ (a fresh clone
    after ``pip install -e``, the add-a-model test's copy) recompiled every kernel for one new model.
    """

    def finalize_options(self) -> None:
        # the extensions compile in parallel on every CPU this process may use (the kernels are independent;
        # setup 38 s -> 22 s of compiling on 2 CPUs); -j / --parallel on the command line still decides
        if self.parallel is None:
            self.parallel = CPUS
        super().finalize_options()

    def run(self) -> None:
        if self.inplace and not self.force:
            build_py = self.get_finalized_command("build_py")
            stale = []
            for ext in self.extensions:
                fullname = self.get_ext_fullname(ext.name)
                package = ".".join(fullname.split(".")[:-1])
                target = os.path.join(build_py.get_package_dir(package),
                                      os.path.basename(self.get_ext_filename(fullname)))
                if not os.path.exists(target) or newer_group(list(ext.sources) + list(ext.depends), target):
                    stale.append(ext)
            self.extensions = stale
        super().run()


def model_extensions():
    for d in sorted((ROOT / "generated").iterdir()):
        if (d / "module.c").exists():
            yield Extension(
                f"fwsens.generated.{d.name}._kernel",
                [f"generated/{d.name}/module.c", f"generated/{d.name}/kernel.c"],
                include_dirs=[f"generated/{d.name}", INCLUDE],
                depends=[f"generated/{d.name}/kernel.h", *SEAM_HEADERS],
                extra_compile_args=CFLAGS,
            )


def sundials_prefix():
    """Prefix of a SUNDIALS 6 installation (the wrapper is written against the 6.x API), or None."""
    for prefix in filter(None, [os.environ.get("SUNDIALS_DIR"), "/usr", "/usr/local"]):
        config = Path(prefix) / "include" / "sundials" / "sundials_config.h"
        if (Path(prefix) / "include" / "cvodes" / "cvodes.h").exists() and config.exists():
            major = re.search(r"#define SUNDIALS_VERSION_MAJOR (\d+)", config.read_text())
            if major and major.group(1) == "6":
                return Path(prefix)
            print(f"fwsens: SUNDIALS at {prefix} is version {major.group(1) if major else '?'}, the wrapper needs 6.x",
                  file=sys.stderr)
    return None


extensions = list(model_extensions())
extensions.append(
    Extension(
        "fwsens._core",
        ["fwsens/_core.pyx"],
        include_dirs=[INCLUDE, np.get_include()],
        depends=[*SEAM_HEADERS, "fwsens/kernel_api.pxd"],
        extra_compile_args=CFLAGS + ["-fopenmp"],
        extra_link_args=["-fopenmp"],
    )
)
extensions.append(
    Extension(
        "fwsens.solvers._rk",
        ["fwsens/solvers/_rk.pyx"],
        include_dirs=[INCLUDE],
        depends=[*SEAM_HEADERS, "fwsens/kernel_api.pxd"],
        # Solver.solve_batch: the vehicles of a batch on OpenMP threads
        extra_compile_args=CFLAGS + ["-fopenmp"],
        extra_link_args=["-fopenmp"],
    )
)
# FWSENS_WITHOUT_CVODES=1 builds without the wrapper even where SUNDIALS is installed (how CI checks that
# every documented command works with the backends that remain)
prefix = None if os.environ.get("FWSENS_WITHOUT_CVODES") == "1" else sundials_prefix()
if prefix is not None:
    libdirs = [str(p) for p in (prefix / "lib", prefix / "lib64", prefix / "lib" / "x86_64-linux-gnu") if p.exists()]
    extensions.append(
        Extension(
            "fwsens.solvers._cvodes",
            ["fwsens/solvers/_cvodes.pyx"],
            include_dirs=[INCLUDE, str(prefix / "include")],
            depends=[*SEAM_HEADERS, "fwsens/kernel_api.pxd"],
            library_dirs=libdirs,
            runtime_library_dirs=libdirs,
            libraries=["sundials_cvodes"],
            # Solver.solve_batch: the vehicles of a batch on OpenMP threads, one CVODES memory per thread
            extra_compile_args=CFLAGS + ["-fopenmp"],
            extra_link_args=["-fopenmp"],
        )
    )
else:
    print("fwsens: no SUNDIALS 6 CVODES found; the 'cvodes' backends are not built "
          "(apt-get install libsundials-dev, or set SUNDIALS_DIR)", file=sys.stderr)

cython_extensions = [e for e in extensions if any(s.endswith(".pyx") for s in e.sources)]
# every package, data-only folders (fwsens.include, fwsens.data, the templates, the examples) included, so that
# setuptools ships nothing as a stray data file of a parent package (it warns about those, and will refuse them)
PACKAGES = sorted({*find_namespace_packages(include=["fwsens", "fwsens.*"], exclude=["*.__pycache__"]),
                   "fwsens.generated", "fwsens.codegen", "fwsens.codegen.models", "fwsens.codegen.templates",
                   "fwsens.examples",
                   *(f"fwsens.generated.{e.name.split('.')[2]}" for e in extensions
                     if e.name.startswith("fwsens.generated."))})
setup(
    packages=PACKAGES,
    ext_modules=[e for e in extensions if e not in cython_extensions]
    + cythonize(cython_extensions, language_level=3, compiler_directives={"embedsignature": True}, nthreads=CPUS),
    cmdclass={"build_ext": build_ext},
)
