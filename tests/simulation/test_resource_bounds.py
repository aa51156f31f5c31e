"""Bounded resources (issue 16): the exact propagator's memory and sizes, step clustering, step budgets,
threads and output memory. Limits are exercised with small sizes or monkeypatched limits."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

import fwsens
from fwsens import _core, _resources
from fwsens.errors import ImplausibleValueWarning
from fwsens.model.inputs import SineSteer, SineWithDwell, StepSteer, Tabulated
from fwsens.simulation import core as simulation
from fwsens.solvers import INTEGRATORS, exact
from fwsens.solvers.base import snap_to_outputs

STUDY = StepSteer(steering_wheel_deg=60, ratio=15)


def jittered_table(n: int, dt: float = 1e-3, seed: int = 0) -> Tabulated:
    """A logged steering trace: n rows with timestamp jitter (every step length distinct)."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(dt + rng.uniform(-0.01 * dt, 0.01 * dt, n - 1))])
    return Tabulated(t, 0.02 * np.sin(2 * np.pi * 0.7 * t))


# ---- exact propagator: 64-bit sizes, bounded memory ---------------------------------------------

def test_scratch_size_is_64_bit(model):
    """51 M stored propagators wrapped the C int scratch size to a small buffer (a segfault)."""
    per = _core.exact_scratch_size(model.capsule(), 1) - _core.exact_scratch_size(model.capsule(), 0)
    m = model.n_z + 2  # one input: [z; u; du/dt]
    assert per == m * m + model.n_z ** 2 + model.n_b * model.n_z * m
    n = 51_000_000
    assert _core.exact_scratch_size(model.capsule(), n) == _core.exact_scratch_size(model.capsule(), 0) + n * per
    assert _core.exact_scratch_size(model.capsule(), n) > 2 ** 31


def test_stored_propagators_are_capped_by_memory(model):
    steer = jittered_table(4000)
    p = exact.plan(np.linspace(0, 3, 31), *steer.table())
    assert len(p.hval) > 3000  # every jittered step has its own length
    per_thread = 8 * _core.exact_scratch_size(model.capsule(), exact.stored_propagators(model, p))
    assert per_thread <= exact.PROPAGATOR_MEMORY + 8 * _core.exact_scratch_size(model.capsule(), 0)


@pytest.mark.parametrize("cap_bytes", [1, 3 * 544, 100 * 544], ids=["one", "three", "hundred"])
def test_propagators_above_the_cap_are_computed_when_needed(model, nominal, monkeypatch, cap_bytes):
    """Above the memory cap a step's propagator is computed when it is needed: the same numbers."""
    steer = jittered_table(600)
    t = np.linspace(0, 0.5, 51)
    P = nominal * np.linspace(0.9, 1.1, 3)[:, None]
    ref = fwsens.simulate_batch(model, P, 80, steer, t)
    monkeypatch.setattr(exact, "PROPAGATOR_MEMORY", cap_bytes)
    capped = fwsens.simulate_batch(model, P, 80, steer, t, n_threads=2)
    np.testing.assert_array_equal(capped.coupled, ref.coupled)
    single = fwsens.simulate(model, P[1], speed_kmh=80, steer=steer, t=t, method="exact")
    np.testing.assert_array_equal(single.coupled, ref.coupled[1])
    assert single.stats["stored_propagators"] == max(1, cap_bytes // 544) < single.stats["propagators"]


def test_repeated_step_lengths_are_the_ones_stored(model, monkeypatch):
    """With a cap, the most frequent step lengths keep their propagators (a sine's lattice step)."""
    p = exact.plan(np.linspace(0, 5, 501), *SineWithDwell(90, 16).table())
    counts = np.bincount(p.hidx, minlength=len(p.hval))
    monkeypatch.setattr(exact, "PROPAGATOR_MEMORY", 544)
    stored, sidx = exact.propagator_slots(p, exact.stored_propagators(model, p))
    assert stored.tolist() == [np.argmax(counts)]
    np.testing.assert_array_equal(sidx, np.where(p.hidx == stored[0], 0, -1 - p.hidx))


def test_exact_propagate_refuses_output_rows_it_would_not_write(model, nominal):
    """A grid that misses an output row left it uninitialised (t = 5e-324 did)."""
    p = exact.plan(np.linspace(0, 1, 5), *STUDY.table())
    slot = p.out_slot.copy()
    slot[2] = -1  # output row 2 is never written
    out = np.empty((1, 5, model.n_y))
    with pytest.raises(ValueError, match="output row 2 is not written"):
        _core.exact_propagate(model.capsule(), nominal[None, :], np.array([[80 / 3.6]]), p.hval,
                              *exact.propagator_slots(p, len(p.hval)), p.u_start, p.u_slope, slot,
                              np.zeros((1, model.n_y)), out, 1)


def test_exact_propagate_clamps_threads_to_the_machine(model, nominal):
    """n_threads = 2000 killed the process through libgomp; the C entry clamps to the processors."""
    code = (
        "import numpy as np, fwsens\n"
        "from fwsens import _core\n"
        "from fwsens.solvers import exact\n"
        "from fwsens.model.inputs import StepSteer\n"
        "m = fwsens.load_model('bicycle_fws')\n"
        "b = np.tile([m.nominal[n] for n in m.parameter_names], (2000, 1))\n"
        "p = exact.plan(np.linspace(0, 1, 3), *StepSteer().table())\n"
        "out = np.empty((2000, 3, m.n_y))\n"
        "_core.exact_propagate(m.capsule(), b, np.full((2000, 1), 80 / 3.6), p.hval,\n"
        "                      *exact.propagator_slots(p, len(p.hval)), p.u_start, p.u_slope, p.out_slot,\n"
        "                      np.zeros((2000, m.n_y)), out, 2000)\n"
        "print(bool(np.all(out[0] == out[-1])))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip() == "True", run.stderr[-2000:]


# ---- step clustering in O(n log n) --------------------------------------------------------------

def _cluster_reference(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The original (quadratic) clustering, for bit-for-bit comparison on small grids."""
    h = np.diff(grid)
    order = np.argsort(h, kind="stable")
    hs = h[order]
    groups = np.concatenate([[0], np.cumsum(np.diff(hs) > 1e-9 * hs[1:])])
    reps = np.array([hs[groups == g].mean() for g in range(groups[-1] + 1)])
    idx = np.empty(len(h), dtype=np.intp)
    idx[order] = groups
    drift = np.abs(np.cumsum(reps[idx] - h))
    if drift.max() > 64 * np.finfo(float).eps * max(1.0, np.abs(grid).max()):
        uniq, inv = np.unique(h, return_inverse=True)
        return uniq, inv
    return reps, idx


T4 = np.linspace(0, 4, 301)
GRIDS = {
    "linspace": np.linspace(0, 3, 301),
    "linspace-long": np.linspace(0, 1000, 100001),
    "sine-with-dwell": np.union1d(np.linspace(0, 5, 501), SineWithDwell(90, 16).table()[0]),
    # a group of 192 output steps: its mean is numpy's pairwise sum, not a sequential one (np.add.reduceat)
    "sine": np.union1d(T4, snap_to_outputs(SineSteer(30, 0.7, 15).table()[0], T4)),
    "jitter": np.asarray(jittered_table(3000).times),
    "mixed": np.union1d(np.linspace(0, 2, 201), np.asarray(jittered_table(500, 2e-3, seed=1).times)),
}


@pytest.mark.parametrize("grid", list(GRIDS.values()), ids=list(GRIDS))
def test_cluster_steps_matches_the_original_bit_for_bit(grid):
    reps, idx = exact._cluster_steps(grid)
    ref_reps, ref_idx = _cluster_reference(grid)
    np.testing.assert_array_equal(reps, ref_reps)
    np.testing.assert_array_equal(idx, ref_idx)


def test_cluster_steps_is_fast_on_a_jittered_log():
    """4e5 rows of a logged trace with timestamp jitter did not finish in 60 s (a loop over groups)."""
    grid = np.asarray(jittered_table(400_000).times)
    start = time.perf_counter()
    reps, idx = exact._cluster_steps(grid)
    assert time.perf_counter() - start < 5.0
    assert len(idx) == len(grid) - 1 and np.all(reps[idx] > 0)


# ---- the time grid ------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["exact", "cvodes", "lsoda"])
@pytest.mark.parametrize("t, n_out", [(5e-324, 301), (1e-321, 301), (1e-320, 10 ** 4)])
def test_time_grid_with_underflowing_steps_is_refused(model, method, t, n_out):
    with pytest.raises(ValueError, match=r"^t = .* with n_out = \d+: .*not distinct"):
        fwsens.simulate(model, speed_kmh=80, steer=STUDY, t=t, n_out=n_out, method=method)
    with pytest.raises(ValueError, match=r"^t = .* with n_out = \d+: .*not distinct"):
        fwsens.simulate_batch(model, np.tile(list(model.nominal.values()), (2, 1)), 80, STUDY, t, n_out=n_out)


# ---- step budgets over the whole run ------------------------------------------------------------

RAMP = StepSteer(steering_wheel_deg=60, ratio=15, t0=0.2, rate_deg_s=400)  # two breakpoints: three segments


@pytest.mark.parametrize("method", INTEGRATORS)
def test_max_steps_is_the_budget_of_the_whole_run(model, method):
    """max_steps applied per output interval (total max_steps x n_out); now it is the run's budget, exactly."""
    full = fwsens.simulate(model, speed_kmh=80, steer=RAMP, method=method)
    steps = full.stats["steps"]
    assert steps > (40 if method == "dop853" else 100)  # a run of many steps (dop853, order 8: 47)
    exact_budget = fwsens.simulate(model, speed_kmh=80, steer=RAMP, method=method, max_steps=steps)
    np.testing.assert_array_equal(exact_budget.coupled, full.coupled)
    with pytest.raises(fwsens.SolverError, match=rf"max_steps = {steps - 1} .*whole run"):
        fwsens.simulate(model, speed_kmh=80, steer=RAMP, method=method, max_steps=steps - 1)


@pytest.mark.parametrize("method", INTEGRATORS)
def test_small_budget_fails_fast_with_many_outputs(model, method):
    budget = 10 if method == "dop853" else 50  # (dop853 needs ~30 steps for the whole run)
    with pytest.raises(fwsens.SolverError, match=f"max_steps = {budget} "):
        fwsens.simulate(model, speed_kmh=80, steer=STUDY, t=np.linspace(0, 3, 3001), method=method, max_steps=budget)


@pytest.mark.parametrize("method", INTEGRATORS)
def test_a_vehicle_whose_model_overflows_gets_a_solver_error(method):
    """m = 1e-300: df/dz is not finite at the start; the stability check once raised numpy's LinAlgError."""
    model = fwsens.load_model("bicycle_nonlinear")
    p = model.params_vector({"m": 1e-300})
    with pytest.raises(fwsens.SolverError):  # (each backend says it its way; none raises LinAlgError)
        with pytest.warns(ImplausibleValueWarning, match="m = 1e-300 kg is far below"):
            fwsens.simulate(model, p, speed_kmh=80, steer=STUDY, method=method)


@pytest.mark.parametrize("method", INTEGRATORS)
@pytest.mark.parametrize("kwargs", [{"t": [0.0, 1e-300]}, {"z0": [1e300, 1e300]}], ids=["tiny-span", "huge-z0"])
def test_hostile_runs_return(model, method, kwargs):
    """lsoda never returned for these (no step limit); every integrator now ends within its budget."""
    start = time.perf_counter()
    try:
        res = fwsens.simulate(model, speed_kmh=80, steer=STUDY, method=method, max_steps=2000, **kwargs)
    except fwsens.SolverError as exc:
        assert str(exc)
    else:
        assert np.all(np.isfinite(res.coupled))
    assert time.perf_counter() - start < 10


def test_default_budget_allows_restarts_at_every_breakpoint(model):
    """A logged table is a breakpoint per row; each restart costs a few steps, which the default allows."""
    steer = jittered_table(30_000, dt=1e-4)
    res = fwsens.simulate(model, speed_kmh=80, steer=steer, t=2.9, method="cvodes")
    assert res.stats["steps"] > 100_000 and np.all(np.isfinite(res.coupled))


# ---- threads ------------------------------------------------------------------------------------

@pytest.mark.parametrize("n_threads", [2000, 0, True, 2.0])
def test_n_threads_out_of_range_is_refused(model, nominal, n_threads):
    with pytest.raises(ValueError, match=r"^n_threads = .*; accepted an integer in \[1, 1024\]$"):
        fwsens.simulate_batch(model, np.tile(nominal, (2, 1)), 80, STUDY, n_threads=n_threads)


def test_n_threads_above_the_cores_is_clamped(model, nominal):
    P = nominal * np.linspace(0.9, 1.1, 9)[:, None]
    ref = fwsens.simulate_batch(model, P, 80, STUDY, n_threads=1)
    many = fwsens.simulate_batch(model, P, 80, STUDY, n_threads=1024)
    np.testing.assert_array_equal(many.coupled, ref.coupled)
    assert simulation.threads_used(1024) == exact.default_threads()


# ---- output memory ------------------------------------------------------------------------------

def test_batch_output_larger_than_memory_is_refused(model, nominal, monkeypatch):
    """simulate_batch allocated N x n_t x n_y doubles whatever the memory (then the OOM killer)."""
    monkeypatch.setattr(_resources, "available_memory", lambda: 4 * 2 ** 20)
    monkeypatch.setattr(_resources, "MEMORY_CHECK_FROM", 0)
    P = np.tile(nominal, (200, 1))  # 200 x 301 x 14 doubles: 6.7 MB
    with pytest.raises(ValueError, match=r"^simulate_batch: the output of 200 vehicles .* needs 6.74 MB, more "
                                         r"than the 4.19 MB of memory available; pass reduce="):
        fwsens.simulate_batch(model, P, 80, STUDY)
    parts = fwsens.simulate_batch(model, P, 80, STUDY, chunk_size=50, reduce=lambda c: c.states[:, -1, 1])
    assert np.concatenate(parts).shape == (200,)
    with pytest.raises(ValueError, match=r"chunk_size = 200: one chunk .* needs 6.74 MB.*lower chunk_size"):
        fwsens.simulate_batch(model, P, 80, STUDY, chunk_size=200, reduce=lambda c: c.states[:, -1, 1])


@pytest.mark.parametrize("n_out", [2 ** 40, 2 ** 70])
def test_output_times_larger_than_memory_are_refused(model, n_out):
    with pytest.raises(ValueError, match=rf"^n_out = {n_out}: the output .* needs .* more than the .* available"):
        fwsens.simulate(model, speed_kmh=80, steer=STUDY, method="exact", n_out=n_out)


def test_available_memory_is_read_from_the_system():
    avail = _resources.available_memory()
    assert avail is None or 0 < avail < 2 ** 60
