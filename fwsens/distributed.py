"""Sweeps and Monte-Carlo runs on Dask: chunks solved and reduced on the workers.

>>> import numpy as np, fwsens
>>> from fwsens.distributed import sweep
>>> m = fwsens.load_model("bicycle_fws")
>>> P = np.tile([m.nominal[n] for n in m.parameter_names], (8, 1))
>>> out = sweep(m, P, 80.0, fwsens.maneuvers.StepSteer(), 3.0, reduce=final_yaw_rate, client="inprocess")
>>> out.shape
(8,)

Without a client, a local multi-process cluster (one worker per core, one
thread each) is started and closed again; pass ``client=`` a
``dask.distributed.Client`` (or an address string such as
``"tcp://scheduler:8786"``) to run the same code on a cluster, or
``"inprocess"`` for no Dask at all. Each task solves ``chunk_size`` vehicles
with the batched exact solver and returns only ``reduce(chunk)``, so neither a
worker nor the client ever holds more than a chunk of trajectories.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from fwsens.maneuvers import Maneuver
from fwsens.models import Model
from fwsens.simulation import BatchResult, simulate_batch


def final_yaw_rate(chunk: BatchResult) -> np.ndarray:
    """Example reduction: r at the end of the run for each vehicle of the chunk."""
    return chunk.states[:, -1, 1].copy()


def _solve_chunk(model_name: str, variant: str, P: np.ndarray, speeds: np.ndarray, steer: Maneuver, t: Any,
                 reduce: Callable[[BatchResult], Any], method: str, kwargs: dict[str, Any]) -> list[Any]:
    # runs on a worker: models are loaded there (the compiled kernel is not picklable)
    from fwsens.models import load_model

    model = load_model(model_name, variant)
    return simulate_batch(model, P, speeds, steer, t, method=method, reduce=reduce, n_threads=1, **kwargs)


def sweep(model: Model, params: Any, speeds_kmh: Any, steer: Maneuver, t: Any = 3.0, *,
          reduce: Callable[[BatchResult], Any], chunk_size: int = 4096, client: Any = None,
          method: str = "exact", progress: bool | None = None, **kwargs: Any) -> Any:
    """``reduce`` of every vehicle (rows of ``params``), computed in chunks on Dask workers.

    Results of the chunks are concatenated when they are arrays (else returned as a list),
    in row order. ``kwargs`` go to :func:`fwsens.simulate_batch` (``n_out``, ``rtol``, ...).
    ``progress``: a bar over the chunks (default: when stderr is a terminal).
    """
    from tqdm import tqdm

    P = np.asarray(params, dtype=float)
    if P.ndim != 2 or P.shape[1] != model.n_b or P.shape[0] < 1:
        raise ValueError(f"params: accepted an array of shape (N, {model.n_b}), got {P.shape}")
    speeds = np.broadcast_to(np.asarray(speeds_kmh, dtype=float), (P.shape[0],))
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size = {chunk_size!r}: accepted an integer >= 1")
    chunks = [slice(s, min(s + chunk_size, P.shape[0])) for s in range(0, P.shape[0], chunk_size)]
    args = (model.name, model.variant)
    bar = tqdm(total=len(chunks), desc="fwsens sweep", unit="chunk", disable=None if progress is None else not progress,
               leave=False)
    if isinstance(client, str) and client == "inprocess":
        parts = []
        for c in chunks:
            parts.append(_solve_chunk(*args, P[c], speeds[c], steer, t, reduce, method, kwargs))
            bar.update()
    else:
        from dask.distributed import Client, LocalCluster

        own = None
        if client is None:
            import os

            n = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
            own = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(own)
        elif isinstance(client, str):
            client = Client(client)
        try:
            from dask.distributed import as_completed

            futures = [client.submit(_solve_chunk, *args, P[c], speeds[c], steer, t, reduce, method, kwargs,
                                     pure=False) for c in chunks]
            for _ in as_completed(futures):
                bar.update()
            parts = client.gather(futures)
        finally:
            if own is not None:
                client.close()
                own.close()
    bar.close()
    flat = [r for part in parts for r in part]
    if flat and all(isinstance(r, np.ndarray) for r in flat):
        return np.concatenate(flat)
    return flat
