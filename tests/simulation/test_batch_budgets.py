"""Work budgets of the exact batch path: what a batch does once, not once per chunk."""

from __future__ import annotations

import numpy as np

import fwsens
from fwsens import _core
from fwsens.model.inputs import StepSteer

STUDY = StepSteer(steering_wheel_deg=60, ratio=15)


def test_a_reduce_batch_checks_its_grid_once(model, nominal, monkeypatch):
    """The grid's checks and conversions (ExactGrid, ~8 us) were paid by every chunk of a reduce= batch."""
    grids = []
    real = _core.ExactGrid

    def counting(*args):
        grids.append(args)
        return real(*args)

    monkeypatch.setattr(_core, "ExactGrid", counting)
    P = nominal * np.random.default_rng(2).uniform(0.8, 1.2, (23, model.n_b))
    parts = fwsens.simulate_batch(model, P, 80, STUDY, chunk_size=4, n_threads=2,
                                  reduce=lambda c: c.states[:, -1, 1].copy())
    assert len(parts) == 6 and len(grids) == 1
    whole = fwsens.simulate_batch(model, P, 80, STUDY, n_threads=1)
    np.testing.assert_array_equal(np.concatenate(parts), whole.states[:, -1, 1])
    assert len(grids) == 2  # a new batch, a new grid
    chunks = [c.states[:, -1, 1].copy() for _, c in fwsens.iter_batch(model, P, 80, STUDY, chunk_size=5)]
    np.testing.assert_array_equal(np.concatenate(chunks), whole.states[:, -1, 1])
    assert len(grids) == 3
