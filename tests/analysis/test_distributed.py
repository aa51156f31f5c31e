"""Sweeps on a Dask LocalCluster give the in-process result; the same contract as simulate_batch."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.analysis.distributed import final_yaw_rate, sweep
from fwsens.errors import BatchSolverError
from fwsens.model.inputs import StepSteer

pytest.importorskip("dask.distributed")


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as c:
        yield c


def test_local_cluster_sweep_equals_in_process(model, nominal, client):
    rng = np.random.default_rng(0)
    P = nominal * rng.uniform(0.8, 1.2, (300, 6))
    speeds = rng.uniform(20, 120, 300)
    local = sweep(model, P, speeds, StepSteer(), 3.0, reduce=final_yaw_rate, chunk_size=64, client="inprocess")
    remote = sweep(model, P, speeds, StepSteer(), 3.0, reduce=final_yaw_rate, chunk_size=64, client=client)
    np.testing.assert_array_equal(remote, local)
    single = fwsens.simulate(model, P[17], speed_kmh=speeds[17], steer=StepSteer(), method="exact")
    assert remote[17] == single.states[-1, 1]


@pytest.mark.parametrize("where", ["inprocess", "cluster"])
def test_sweep_non_finite_row_is_named_in_the_whole_sweep(model, nominal, client, where):
    """Each task solved its chunk as rows 0.. so an error named the row within the chunk, not the sweep's."""
    P = np.tile(nominal, (200, 1))
    P[150, 0] = 1e-300  # m: the exact propagator overflows
    with pytest.raises(fwsens.SolverError, match=r"non-finite solution in row 150 "):
        sweep(model, P, 80, StepSteer(), 3.0, reduce=final_yaw_rate, chunk_size=64,
              client="inprocess" if where == "inprocess" else client)


def test_sweep_reduce_returning_views_in_a_dict(model, nominal):
    P = nominal * np.linspace(0.8, 1.2, 10)[:, None]
    parts = sweep(model, P, 80, StepSteer(), 3.0, chunk_size=3, client="inprocess",
                  reduce=lambda c: {"r": c.states[:, -1, 1]})
    full = fwsens.simulate_batch(model, P, 80, StepSteer(), 3.0)
    np.testing.assert_array_equal(np.concatenate([p["r"] for p in parts]), full.states[:, -1, 1])


@pytest.mark.parametrize("kwargs, match", [
    ({"params": np.ones((3, 5))}, r"^params: accepted an array of shape \(N, 6\)"),
    ({"chunk_size": 0}, r"^chunk_size = 0 is out of range; accepted an integer in \[1, inf\)$"),
    ({"chunk_size": True}, r"^chunk_size = True is not an integer; accepted an integer in \[1, inf\)$"),
    ({"speeds_kmh": {"a": 1}}, r"^speeds_kmh = \{'a': 1\} is not a number; accepted \(0, 540\] km/h$"),
    ({"speeds_kmh": 80j}, r"^speeds_kmh = 80j is not a number; accepted \(0, 540\] km/h$"),
    ({"speeds_kmh": [80, True, 80]}, r"^speeds_kmh\[1\] = True is not a number"),
    ({"params": "bool"}, r"^params\[0, 0\] \(m\) = True is not a number; accepted \(0, inf\) kg$"),
    ({"reduce": 3}, r"^reduce = 3 is not callable"),
    ({"progress": 5}, r"^progress = 5 is not a boolean"),
    ({"atol": 0}, r"^atol = 0 is out of range; accepted \(0, 1\)"),
    ({"method": "cvodes", "max_steps": 2 ** 63}, r"^max_steps = 9223372036854775808 is out of range"),
    ({"n_threads": 4}, r"^n_threads: not an option of sweep's kwargs"),
], ids=lambda x: "-".join(map(str, x)) if isinstance(x, dict) else None)
def test_sweep_bad_input(model, nominal, kwargs, match):
    args = {"params": np.tile(nominal, (3, 1)), "speeds_kmh": 80, "reduce": final_yaw_rate} | kwargs
    if isinstance(args["params"], str):
        args["params"] = np.ones((3, 6), dtype=bool)
    with pytest.raises(ValueError, match=match):
        sweep(model, args.pop("params"), args.pop("speeds_kmh"), StepSteer(), client="inprocess", **args)


@pytest.fixture(scope="module")
def nonlinear():
    return fwsens.load_model("bicycle_nonlinear")


def test_nonlinear_sweep_on_the_cluster_equals_single_cvodes_solves(nonlinear, client):
    # method "auto": the CVODES batch in C on each worker; every value is its vehicle's own solve
    rng = np.random.default_rng(1)
    P = nonlinear.params_vector(None) * rng.uniform(0.9, 1.1, (10, nonlinear.n_b))
    speeds = rng.uniform(40, 120, 10)
    remote = sweep(nonlinear, P, speeds, StepSteer(), 3.0, reduce=final_yaw_rate, chunk_size=4, client=client)
    single = [fwsens.simulate(nonlinear, P[i], speed_kmh=speeds[i], steer=StepSteer(), method="cvodes").states[-1, 1]
              for i in range(10)]
    np.testing.assert_array_equal(remote, single)


@pytest.mark.parametrize("where", ["inprocess", "cluster"])
def test_nonlinear_sweep_failed_row_is_named_with_its_rows(nonlinear, client, where):
    P = np.tile(nonlinear.params_vector(None), (12, 1))
    P[9, 0] = 1e-300  # m: the RHS overflows at t = 0
    with pytest.raises(BatchSolverError, match=r"^cvodes: row 9 of params failed \(1 of 4 rows") as info:
        sweep(nonlinear, P, 80, StepSteer(), 3.0, reduce=final_yaw_rate, chunk_size=4,
              client="inprocess" if where == "inprocess" else client)
    assert list(info.value.rows) == [9]  # kept through the worker's pickling
