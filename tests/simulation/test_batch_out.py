"""Batches into a caller's array (``out=``), one parallel region, and the finiteness check done as it solves."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

import fwsens
from fwsens.model.inputs import SineSteer, StepSteer

STUDY = StepSteer()
SINE = SineSteer(30, 0.7, 15)


@pytest.fixture(scope="module")
def vehicles(model, nominal):
    rng = np.random.default_rng(3)
    n = 37  # not a multiple of the dynamic schedule's 4-vehicle chunks
    return nominal * rng.uniform(0.8, 1.2, (n, len(nominal))), rng.uniform(20, 120, n)


def test_out_receives_the_batch_bit_for_bit(model, vehicles):
    P, v = vehicles
    ref = fwsens.simulate_batch(model, P, v, STUDY)
    out = np.full((len(P), 301, model.n_y), np.nan)
    res = fwsens.simulate_batch(model, P, v, STUDY, out=out)
    assert res.coupled is out
    np.testing.assert_array_equal(out, ref.coupled)
    # reused for other vehicles: nothing of the first batch is left
    res2 = fwsens.simulate_batch(model, P[::-1].copy(), v[::-1].copy(), SINE, out=out)
    again = fwsens.simulate_batch(model, P[::-1].copy(), v[::-1].copy(), SINE)
    np.testing.assert_array_equal(res2.coupled, again.coupled)


def test_threads_batch_and_single_solves_agree_to_the_last_bit(model, vehicles):
    P, v = vehicles
    one = fwsens.simulate_batch(model, P, v, STUDY, n_threads=1)
    two = fwsens.simulate_batch(model, P, v, STUDY, n_threads=2)
    np.testing.assert_array_equal(one.coupled, two.coupled)
    reduced = np.concatenate(fwsens.simulate_batch(model, P, v, STUDY, n_threads=2, chunk_size=5,
                                                   reduce=lambda c: c.coupled.copy()))
    np.testing.assert_array_equal(reduced, one.coupled)
    for i in (0, 17, 36):
        single = fwsens.simulate(model, P[i], speed_kmh=v[i], steer=STUDY, method="exact")
        np.testing.assert_array_equal(single.coupled, one.coupled[i])


@pytest.mark.parametrize("make, match", [
    (lambda s: np.empty(s[:2] + (s[2] + 1,)), r"shape \(37, 301, 15\)"),
    (lambda s: np.empty(s, dtype=np.float32), r"dtype float32"),
    (lambda s: np.asfortranarray(np.empty(s)), r"not C-contiguous"),
    (lambda s: np.empty(s)[..., ::-1], r"not C-contiguous"),
    (lambda s: np.broadcast_to(np.empty(s[1:]), s), r"not C-contiguous, read-only|read-only"),
    (lambda s: np.empty(s).tolist(), r"expected a numpy array of shape \(37, 301, 14\)"),
])
def test_bad_out_is_one_clear_line(model, vehicles, make, match):
    P, v = vehicles
    with pytest.raises(ValueError, match=match) as err:
        fwsens.simulate_batch(model, P, v, STUDY, out=make((len(P), 301, model.n_y)))
    assert "\n" not in str(err.value) and str(err.value).startswith("out: ")


def test_out_with_reduce_is_refused(model, vehicles):
    P, v = vehicles
    with pytest.raises(ValueError, match=r"^out: accepted only without reduce"):
        fwsens.simulate_batch(model, P, v, STUDY, out=np.empty((len(P), 301, model.n_y)), reduce=len)


@pytest.mark.parametrize("n_threads", [1, 2])
def test_non_finite_names_the_first_non_finite_output(model, nominal, n_threads):
    """The C check looks at each vehicle's last state only (non-finite values are absorbing); the output it
    names must be the first non-finite one a full scan of the written array finds."""
    P = np.tile(nominal, (9, 1))
    P[6, 1] = 1e-250  # I: the yaw dynamics overflow part-way through the run, not at once
    out = np.full((9, 301, model.n_y), np.nan)  # a row not written stays NaN: every other row must be solved
    with pytest.raises(fwsens.SolverError) as err:
        fwsens.simulate_batch(model, P, 80, STUDY, out=out, n_threads=n_threads)
    first = np.argwhere(~np.isfinite(out[6]))[0]
    assert 0 < first[0] < 300, first  # part-way: the check must not only look at the first or last row
    assert re.search(rf"\brow 6 at output {first[0]} \(component {first[1]}\)", str(err.value)), str(err.value)
    assert np.all(np.isfinite(out[:6])) and np.all(np.isfinite(out[7:]))


def test_openmp_threads_wait_passively_unless_the_user_chose():
    code = "import os, fwsens; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in __import__("os").environ.items() if k != "OMP_WAIT_POLICY"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert run.stdout.strip() == "PASSIVE", run.stderr
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(env, OMP_WAIT_POLICY="ACTIVE"), timeout=60)
    assert run.stdout.strip() == "ACTIVE", run.stderr
