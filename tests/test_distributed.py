"""Sweeps on a Dask LocalCluster give the in-process result."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.distributed import final_yaw_rate, sweep
from fwsens.maneuvers import StepSteer

pytest.importorskip("dask.distributed")


def test_local_cluster_sweep_equals_in_process(model, nominal):
    from dask.distributed import Client, LocalCluster

    rng = np.random.default_rng(0)
    P = nominal * rng.uniform(0.8, 1.2, (300, 6))
    speeds = rng.uniform(20, 120, 300)
    local = sweep(model, P, speeds, StepSteer(), 3.0, reduce=final_yaw_rate, chunk_size=64, client="inprocess")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        remote = sweep(model, P, speeds, StepSteer(), 3.0, reduce=final_yaw_rate, chunk_size=64, client=client)
    np.testing.assert_array_equal(remote, local)
    single = fwsens.simulate(model, P[17], speed_kmh=speeds[17], steer=StepSteer(), method="exact")
    assert remote[17] == single.states[-1, 1]


def test_sweep_bad_input(model):
    with pytest.raises(ValueError, match=r"params: accepted an array of shape \(N, 6\)"):
        sweep(model, np.ones((3, 5)), 80, StepSteer(), reduce=final_yaw_rate, client="inprocess")
    with pytest.raises(ValueError, match="chunk_size = 0"):
        sweep(model, np.ones((3, 6)) * 1000, 80, StepSteer(), reduce=final_yaw_rate, chunk_size=0,
              client="inprocess")
