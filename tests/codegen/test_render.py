"""Render -> compile -> import -> compare, and byte-identical regeneration."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from codegen.__main__ import GENERATED, load, study_outputs
from codegen.render import render_model, write_if_changed
from fwsens._core import call_kernel
from tests.support import ROOT


def _compile(src: Path, build: Path):
    from setuptools import Distribution, Extension

    ext = Extension("_kernel", [str(src / "module.c"), str(src / "kernel.c")],
                    include_dirs=[str(src), str(ROOT / "fwsens" / "include")], extra_compile_args=["-O1"])
    dist = Distribution({"ext_modules": [ext]})
    cmd = dist.get_command_obj("build_ext")
    cmd.build_lib = str(build / "lib")
    cmd.build_temp = str(build / "tmp")
    dist.run_command("build_ext")
    (so,) = (build / "lib").glob("_kernel*.so")
    spec = importlib.util.spec_from_file_location("_kernel", so)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """The bicycle model rendered and compiled from scratch, outside the package."""
    base, source = load("bicycle_fws")
    variants, notes, extra = study_outputs(base)
    files = render_model(base, variants, source, notes, extra)
    out = tmp_path_factory.mktemp("render")
    write_if_changed(out / "bicycle_fws", files)
    return base, variants, files, _compile(out / "bicycle_fws", out / "build")


def test_rendered_files_equal_committed(fresh):
    _, _, files, _ = fresh
    for name, text in files.items():
        assert (GENERATED / "bicycle_fws" / name).read_text() == text, f"generated/bicycle_fws/{name} is stale"


def test_write_if_changed_is_idempotent(tmp_path, fresh):
    _, _, files, _ = fresh
    assert sorted(write_if_changed(tmp_path, files)) == sorted(files)
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    assert write_if_changed(tmp_path, files) == []
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("variant_index", [0, 1, 2])
def test_compiled_fresh_render_matches_sympy(fresh, variant_index):
    base, variants, _, module = fresh
    d = ([base] + variants)[variant_index]
    args = list(d.y) + list(d.b) + list(d.u) + list(d.c)
    rhs = sp.lambdify(args, list(d.coupled), "numpy")
    rng = np.random.default_rng(variant_index)
    for _ in range(20):
        y = rng.normal(size=14) * 0.1
        b = np.array([1300, 2100, 4e4, 3e4, 1.01, 1.65]) * rng.uniform(0.7, 1.3, 6)
        u = rng.normal(size=1) * 0.1
        c = rng.uniform(3, 50, 1)
        got = call_kernel(module.capsule(d.variant), "rhs", 0.0, y, b, c, u)
        want = np.array(rhs(*y, *b, *u, *c), dtype=float)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_generated_module_reports_its_source(fresh):
    _, _, files, module = fresh
    assert module.SOURCE_SHA256 in files["kernel.c"]
    assert module.VARIANTS == ("", "printed_8", "printed_A5")
    with pytest.raises(ValueError, match="variant 'nope' of model bicycle_fws: accepted '', 'printed_8'"):
        module.capsule("nope")


def test_seam_rendered_from_the_kernel_table_equals_committed():
    from codegen.kernel_table import KERNEL_FUNCTIONS
    from codegen.render import render_seam

    for path, text in render_seam().items():
        assert (ROOT / path).read_text() == text, f"{path} is stale: run `make generate`"
    header = (ROOT / "fwsens/include/fwsens_kernel.h").read_text()
    for k, fn in enumerate(KERNEL_FUNCTIONS):
        assert f"{fn.enum} = {k}," in header
    # the compiled core was built against the same table
    assert __import__("fwsens")._core.KERNEL_FUNCTIONS == tuple(fn.name for fn in KERNEL_FUNCTIONS)
