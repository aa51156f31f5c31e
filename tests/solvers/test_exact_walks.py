"""The exact backend's compiled walks over the grid give the same bits (fwsens_exact.h: fws_exact_walk).

The walk for the shipped models' shape (n_z = 2, n_u = 1: the state in registers, n_b fixed at compile time for
6, 7 and 8), the same with a runtime n_b, and the generic one (the state in memory, any sizes) run the same
operations in the same order, as do the SSE2 and AVX versions of the walk and of the propagators. The exact
backend is the reference every integrator is tested against, so a difference in the last bit between them, or
between 1 and 2 threads, is a bug, not rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens import _core
from fwsens.model.inputs import SineWithDwell, StepSteer, Tabulated
from fwsens.solvers import exact

AVX = _core.exact_avx()  # as imported: where the processor has AVX, its versions run
ISAS = [pytest.param(False, id="sse2"),
        pytest.param(True, id="avx", marks=pytest.mark.skipif(not AVX, reason="no AVX on this processor"))]


@pytest.fixture(params=ISAS)
def isa(request):
    """Each test once with the AVX versions off, once on (where the processor has them)."""
    _core.exact_avx(request.param)
    yield request.param
    _core.exact_avx(AVX)


LINEAR = [(name, variant) for name in fwsens.available_models() for variant in fwsens.load_model(name).variants
          if fwsens.load_model(name, variant=variant).linear]


def logged_trace() -> Tabulated:
    """A steering log with timestamp jitter: a distinct step length per row (propagators computed when taken)."""
    rng = np.random.default_rng(3)
    t = np.concatenate([[0.0], np.cumsum(0.004 + rng.uniform(-4e-5, 4e-5, 300))])
    return Tabulated(t, 0.03 * np.sin(2 * np.pi * 0.8 * t))


MANEUVERS = {
    "step": (StepSteer(steering_wheel_deg=60, ratio=15), np.linspace(0.0, 3.0, 301)),
    "dwell": (SineWithDwell(90, 16), np.linspace(0.0, 2.0, 97)),
    "logged": (logged_trace(), np.linspace(0.0, 1.0, 41)),
}


def solve(model: fwsens.Model, maneuver: str, walk: int, n_threads: int = 1, n_store: int | None = None,
          P: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    steer, t = MANEUVERS[maneuver]
    p = exact.plan(t, *steer.table())
    stored, sidx = exact.propagator_slots(p, exact.stored_propagators(model, p) if n_store is None else n_store)
    if P is None:
        nominal = np.array([model.nominal[k] for k in model.parameter_names])
        P = nominal * np.random.default_rng(5).uniform(0.8, 1.2, (40, model.n_b))
    c = np.ascontiguousarray(np.random.default_rng(6).uniform(20, 120, (len(P), 1)) / 3.6)
    # a start away from rest: every walk loads the initial state and sensitivities itself
    y0 = np.random.default_rng(7).uniform(-0.01, 0.01, (len(P), model.n_y))
    out = np.full((len(P), len(t), model.n_y), -1.0)
    bad = _core.exact_propagate(model.capsule(), np.ascontiguousarray(P), c, p.hval, stored, sidx, p.u_start,
                                p.u_slope, p.out_slot, y0, out, n_threads, walk=walk)
    return out, bad


@pytest.mark.parametrize("maneuver", sorted(MANEUVERS))
@pytest.mark.parametrize("name, variant", LINEAR, ids=[f"{n}{':' + v if v else ''}" for n, v in LINEAR])
def test_every_walk_gives_the_same_bits(name, variant, maneuver):
    model = fwsens.load_model(name, variant=variant)
    _core.exact_avx(False)
    try:
        ref, bad = solve(model, maneuver, walk=0)
        assert np.all(bad == -1) and np.all(np.isfinite(ref))
        for avx in (False, True) if AVX else (False,):
            _core.exact_avx(avx)
            for walk in (0, 1, 2):
                np.testing.assert_array_equal(solve(model, maneuver, walk)[0], ref, err_msg=f"walk {walk}, avx {avx}")
            np.testing.assert_array_equal(solve(model, maneuver, walk=0, n_threads=2)[0], ref,
                                          err_msg=f"2 threads, avx {avx}")
    finally:
        _core.exact_avx(AVX)


@pytest.mark.parametrize("walk", [0, 1, 2])
@pytest.mark.parametrize("n_store", [0, 1, 3])
def test_propagators_computed_when_taken_give_the_same_bits(model, walk, n_store, isa):
    """Steps without a stored propagator compute theirs into the spare slot, inside the walk."""
    _core.exact_avx(False)
    ref, _ = solve(model, "logged", walk=0)
    _core.exact_avx(isa)
    np.testing.assert_array_equal(solve(model, "logged", walk, n_store=n_store)[0], ref)


@pytest.mark.parametrize("walk", [0, 1, 2])
def test_every_walk_reports_the_first_non_finite_row(model, nominal, walk, isa):
    """Non-finite values are absorbing in every walk: the check of the last state finds a vehicle whose
    yaw dynamics overflow part-way, and the row it names is the first non-finite one."""
    P = np.tile(nominal, (5, 1))
    P[3, 1] = 1e-250  # I
    out, bad = solve(model, "step", walk, P=P)
    first = np.argwhere(~np.isfinite(out[3]))[0][0]
    assert 0 < first < 300
    assert bad.tolist() == [-1, -1, -1, first, -1]


def test_walk_is_checked(model):
    with pytest.raises(ValueError, match="walk = 3: accepted 0, 1 or 2"):
        solve(model, "step", walk=3)


def test_a_grid_checked_once_solves_chunk_after_chunk_as_one_call(model, nominal, isa):
    """exact.batch checks the grid once per batch (ExactGrid) and solves each chunk with propagate."""
    steer, t = MANEUVERS["dwell"]
    p = exact.plan(t, *steer.table())
    stored, sidx = exact.propagator_slots(p, exact.stored_propagators(model, p))
    grid = _core.ExactGrid(model.capsule(), p.hval, stored, sidx, p.u_start, p.u_slope, p.out_slot, p.n_out)
    P = nominal * np.random.default_rng(8).uniform(0.8, 1.2, (7, model.n_b))
    P[5, 1] = 1e-250  # I: non-finite part-way
    c = np.full((7, 1), 70 / 3.6)
    y0 = np.zeros((7, model.n_y))
    whole = np.empty((7, len(t), model.n_y))
    bad = _core.exact_propagate(model.capsule(), P, c, p.hval, stored, sidx, p.u_start, p.u_slope, p.out_slot, y0,
                                whole, 2)
    assert np.flatnonzero(bad >= 0).tolist() == [5]
    chunks = np.empty_like(whole)
    firsts = [grid.propagate(P[i: i + 3], c[i: i + 3], y0[i: i + 3], chunks[i: i + 3], 2) for i in (0, 3, 6)]
    assert firsts == [-1, 2, -1]  # the first non-finite row of each chunk
    np.testing.assert_array_equal(chunks[:5], whole[:5])
    np.testing.assert_array_equal(chunks[6:], whole[6:])
    with pytest.raises(ValueError, match="inconsistent array shapes"):
        grid.propagate(P, c, y0, np.empty((7, len(t) + 1, model.n_y)))


def test_avx_is_used_where_the_processor_has_it():
    """Switched off and on again it is what import chose (the build is for any x86-64; AVX is chosen at run time)."""
    assert _core.exact_avx(False) is False
    assert _core.exact_avx(True) is AVX
