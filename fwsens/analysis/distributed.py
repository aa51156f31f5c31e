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
with the batched solver of ``method`` (``auto``: exact for a linear model, the
CVODES batch in C for a nonlinear one) and returns only ``reduce(chunk)``, so
neither a worker nor the client ever holds more than a chunk of trajectories.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from fwsens._resources import usable_cpus
from fwsens._validation import check_bool, show
from fwsens.model.core import Model, load_model
from fwsens.model.inputs import Maneuver
from fwsens.simulation.core import DEFAULT_N_OUT, BatchResult, reduce_chunks, validate_batch


def final_yaw_rate(chunk: BatchResult) -> np.ndarray:
    """Example reduction: r at the end of the run for each vehicle of the chunk."""
    return chunk.states[:, -1, 1].copy()


def _solve_chunk(model_name: str, variant: str, P: np.ndarray, speeds: np.ndarray, steer: Maneuver, t: Any,
                 reduce: Callable[[BatchResult], Any], method: str, kwargs: dict[str, Any],
                 first_row: int = 0) -> list[Any]:
    # runs on a worker: models are loaded there (the compiled kernel is not picklable); rows are named
    # in errors as rows of the whole sweep (first_row on)

    model = load_model(model_name, variant)
    req, chunk_size, threads = validate_batch(model, P, speeds, steer, t, method, len(P), 1, variant="",
                                               **kwargs)
    return reduce_chunks(req, chunk_size, threads, reduce, first_row)


def _batch_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """``kwargs`` of sweep as validate_batch takes them: rtol, atol, n_out and the backend's options."""
    for name in ("n_threads", "chunk_size", "variant", "reduce", "method"):
        if name in kwargs:
            raise ValueError(f"{name}: not an option of sweep's kwargs (chunks run one thread each on the workers; "
                             "the variant is the model's); accepted rtol, atol, n_out and backend options")
    rest = dict(kwargs)
    return {"rtol": rest.pop("rtol", 1e-8), "atol": rest.pop("atol", 1e-10), "n_out": rest.pop("n_out", DEFAULT_N_OUT),
            "options": rest}


def sweep(model: Model, params: Any, speeds_kmh: Any, steer: Maneuver, t: Any = 3.0, *,
          reduce: Callable[[BatchResult], Any], chunk_size: int = 4096, client: Any = None,
          method: str = "auto", progress: bool | None = None, **kwargs: Any) -> Any:
    """``reduce`` of every vehicle (rows of ``params``), computed in chunks on Dask workers.

    Everything is validated here first, as :func:`fwsens.simulate_batch` validates it (one
    function for both); ``kwargs`` are its ``rtol``, ``atol``, ``n_out`` and the backend's
    options; ``method`` as there (default ``auto``: exact for a linear model, cvodes for a nonlinear
    one). A failed or non-finite solution raises :class:`fwsens.SolverError` naming the row of
    ``params`` (with cvodes a :class:`fwsens.errors.BatchSolverError`, its ``rows`` those of the
    failed chunk); results are protected from the chunk buffer's reuse as in simulate_batch.
    Results of the chunks are concatenated when they are arrays (else returned as a list),
    in row order. ``progress``: a bar over the chunks (default: when stderr is a terminal).
    """
    from tqdm import tqdm

    batch_kwargs = _batch_kwargs(kwargs)
    req, chunk_size, _ = validate_batch(model, params, speeds_kmh, steer, t, method, chunk_size, 1,
                                         variant="", **batch_kwargs)
    if not callable(reduce):
        raise ValueError(f"reduce = {show(reduce)} is not callable; accepted a function of a BatchResult")
    if progress is not None:
        progress = check_bool(progress, "progress")
    P, speeds = req.params, req.speeds_kmh
    chunks = [slice(s, min(s + chunk_size, P.shape[0])) for s in range(0, P.shape[0], chunk_size)]
    args = (req.model.name, req.model.variant)
    with tqdm(total=len(chunks), desc="fwsens sweep", unit="chunk", leave=False,
              disable=None if progress is None else not progress) as bar:  # closed on Ctrl-C too
        parts = _run_chunks(client, chunks, args, P, speeds, steer, t, reduce, method, batch_kwargs, bar)
    flat = [r for part in parts for r in part]
    if flat and all(isinstance(r, np.ndarray) for r in flat):
        return np.concatenate(flat)
    return flat


def _run_chunks(client: Any, chunks: list[slice], args: tuple[str, str], P: np.ndarray, speeds: np.ndarray,
                steer: Maneuver, t: Any, reduce: Callable[[BatchResult], Any], method: str,
                batch_kwargs: dict[str, Any], bar: Any) -> list[Any]:
    """The chunks' results in order: in this process, or on ``client``'s workers (a LocalCluster of this
    machine's CPUs when None); on an exception or Ctrl-C the chunks not yet solved are cancelled."""
    if isinstance(client, str) and client == "inprocess":
        parts = []
        for c in chunks:
            parts.append(_solve_chunk(*args, P[c], speeds[c], steer, t, reduce, method, batch_kwargs, c.start))
            bar.update()
    else:
        from dask.distributed import Client, LocalCluster

        own = None
        if client is None:

            n = usable_cpus()
            own = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(own)
        elif isinstance(client, str):
            client = Client(client)
        try:
            from dask.distributed import as_completed

            futures = [client.submit(_solve_chunk, *args, P[c], speeds[c], steer, t, reduce, method, batch_kwargs,
                                     c.start, pure=False) for c in chunks]
            try:
                for _ in as_completed(futures):
                    bar.update()
                parts = client.gather(futures)
            except BaseException:  # Ctrl-C or a failed chunk: the others do not go on running on the workers
                client.cancel(futures)
                raise
        finally:
            if own is not None:
                client.close()
                own.close()
    return parts
