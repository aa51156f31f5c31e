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
from setuptools import Extension, setup

ROOT = Path(__file__).parent
INCLUDE = "fwsens/include"
CFLAGS = ["-O3", "-std=c99", "-Wno-unused-function"]


def model_extensions():
    for d in sorted((ROOT / "generated").iterdir()):
        if (d / "module.c").exists():
            yield Extension(
                f"fwsens.generated.{d.name}._kernel",
                [f"generated/{d.name}/module.c", f"generated/{d.name}/kernel.c"],
                include_dirs=[f"generated/{d.name}", INCLUDE],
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
        extra_compile_args=CFLAGS + ["-fopenmp"],
        extra_link_args=["-fopenmp"],
    )
)
prefix = sundials_prefix()
if prefix is not None:
    libdirs = [str(p) for p in (prefix / "lib", prefix / "lib64", prefix / "lib" / "x86_64-linux-gnu") if p.exists()]
    extensions.append(
        Extension(
            "fwsens.solvers._cvodes",
            ["fwsens/solvers/_cvodes.pyx"],
            include_dirs=[INCLUDE, str(prefix / "include")],
            library_dirs=libdirs,
            runtime_library_dirs=libdirs,
            libraries=["sundials_cvodes"],
            extra_compile_args=CFLAGS,
        )
    )
else:
    print("fwsens: no SUNDIALS 6 CVODES found; the 'cvodes' backends are not built "
          "(apt-get install libsundials-dev, or set SUNDIALS_DIR)", file=sys.stderr)

cython_extensions = [e for e in extensions if any(s.endswith(".pyx") for s in e.sources)]
setup(
    packages=["fwsens", "fwsens.solvers", "fwsens.generated"]
    + [f"fwsens.generated.{e.name.split('.')[2]}" for e in extensions if e.name.startswith("fwsens.generated.")],
    ext_modules=[e for e in extensions if e not in cython_extensions]
    + cythonize(cython_extensions, language_level=3, compiler_directives={"embedsignature": True}),
)
