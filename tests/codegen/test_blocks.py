"""Kernels rendered as blocks (issue 28, item 4): the generated C grows with the non-zeros, not with n_y^2.

The numbers the blocks compute are checked elsewhere (tests/model/test_kernels.py: every shipped model's compiled
rhs and jac against the lambdified expanded entries and complex steps); these tests check the size.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from codegen import render
from codegen.derive import derive
from codegen.kernel_table import KERNEL_FUNCTIONS
from codegen.models import bicycle_nonlinear

ROOT = Path(__file__).resolve().parents[2]


def _chain_spec(k: int, tmp_path: Path):
    spec = importlib.util.spec_from_file_location("chain_model", ROOT / "bench" / "chain_model.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    path = tmp_path / f"chain{k}.py"
    path.write_text(mod.CHAIN.format(k=k))
    spec = importlib.util.spec_from_file_location(f"chain{k}", path)
    model = importlib.util.module_from_spec(spec)
    sys.modules.pop(f"chain{k}", None)
    spec.loader.exec_module(model)
    return model.build()


def _functions(d):
    return {f["name"]: f for f in render.kernel_context(d)["functions"] if f}


def _lines(f) -> int:
    return len(f["temps"]) + len(f["named"]) + len(f["outputs"]) + len(f["body"])


def _blocks_size(d) -> int:
    """The symbolic blocks' entries: f, the non-zeros of f_z and f_b, and of their derivatives by z."""
    nz = [e for e in list(d.f) + list(d.f_z_used) + list(d.f_b_used) if e != 0]
    second = [x for e in list(d.f_z_used) + list(d.f_b_used) if e != 0 for x in d.z if d.diff(e, x) != 0]
    return len(nz) + len(second)


def test_rhs_loops_once_per_state_row():
    """The products f_z S are one loop over the design variables: one line per row of f_z, whatever n_b."""
    d = derive(bicycle_nonlinear.build())
    rhs = _functions(d)["rhs"]
    products = [line for line in rhs["body"] if "S[" in line and "+=" in line]
    assert rhs["body"][0].startswith(f"for (size_t j = 0; j < {len(d.b)}; ++j)")
    assert len(products) == len(d.z)
    assert len(rhs["outputs"]) <= len(d.z) * (1 + len(d.b))  # f and f_b direct, no product with S among them
    assert "coupled_jac" not in vars(d) and "coupled" not in vars(d)  # nothing expanded on the way


@pytest.mark.slow
def test_generated_size_grows_with_the_blocks(tmp_path):
    """From 8 to 16 masses (n p x 4, the blocks' non-zeros x 2) the C grows with the blocks (it grew x 3.6
    when every sensitivity entry was expanded), and the 100-state, 200-variable chain renders without ever
    building its expanded coupled Jacobian of 20,100^2 entries."""
    sizes = {}
    for k in (8, 16):
        d = derive(_chain_spec(k, tmp_path))
        fns = _functions(d)
        sizes[k] = (sum(_lines(f) for f in fns.values()), _blocks_size(d))
        assert "coupled_jac" not in vars(d)
    growth_c, growth_blocks = sizes[16][0] / sizes[8][0], sizes[16][1] / sizes[8][1]
    assert growth_blocks < 2.5 and growth_c < 1.15 * growth_blocks, (sizes, growth_c, growth_blocks)
    d = derive(_chain_spec(50, tmp_path))
    assert (len(d.z), len(d.b), d.n_y) == (100, 200, 20100)
    jac = _functions(d)["jac"]
    assert "coupled_jac" not in vars(d) and "coupled" not in vars(d)
    assert _lines(jac) < 3 * _blocks_size(d)
    assert KERNEL_FUNCTIONS[1].name == "jac" and KERNEL_FUNCTIONS[1].size(d) == 20100 ** 2
