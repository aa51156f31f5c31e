"""Ctrl-C stops a long computation (issue 27, item 2): a real SIGINT sent to a process that is inside a long
``simulate_batch`` (every backend with a compiled batch loop, one and two threads), a global sensitivity run, or
``fwsens fit``, ``fwsens optimize`` or a Dask sweep, raises KeyboardInterrupt in the caller within about a second, and
nothing goes on afterwards.

The compiled batch loops run without the GIL and check no signals; the batch is handed to them in slices of about
``SLICE_SECONDS`` each, and Python acts on the signal between two slices. Each case runs in its own process: a
signal that missed its target must not stop the test session."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from fwsens.solvers import METHODS

#: a batch long enough that the signal, sent 1 s in, finds it working; the child says how long the reaction took
CHILD = '''
import os, signal, sys, threading, time
import numpy as np
import fwsens
from fwsens.maneuvers import StepSteer
{setup}
sent = []

def interrupt():
    time.sleep(1.0)
    at = time.perf_counter()
    os.kill(os.getpid(), signal.SIGINT)
    sent.append(at)  # after the kill: "finished ... False" means the signal was not even sent during the work

threading.Thread(target=interrupt, daemon=True).start()
t0 = time.perf_counter()
try:
    {work}
except KeyboardInterrupt:
    while not sent:  # the handler can run before this thread appends
        time.sleep(0.001)
    late = time.perf_counter() - sent[0]
    busy = [t.name for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive()]
    print(f"interrupted {{late:.3f}} {{len(busy)}}")
    sys.exit(0)
print(f"finished {{time.perf_counter() - t0:.1f}} {{bool(sent)}}")
'''

BATCH = ('model = fwsens.load_model("{model}")\n'
         'P = np.tile(model.params_vector(), ({rows}, 1))\n'
         'P[:, 0] *= np.linspace(0.9, 1.1, len(P))')


def _run(setup: str, work: str) -> tuple[str, float, int]:
    code = CHILD.format(setup=setup, work=work)
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    what, *rest = proc.stdout.split()
    # the child's stderr too: a KeyboardInterrupt raised where Python cannot propagate it (a __del__, a callback)
    # is printed there as "Exception ignored in ..." and lost
    assert what == "interrupted", (f"the computation ran to its end ({proc.stdout.strip()}): make it longer, or "
                                   f"the signal was lost; its stderr: {proc.stderr.strip()[-2000:]!r}")
    return what, float(rest[0]), int(rest[1])


BATCH_PATHS = [name for name, b in METHODS.items() if b.batch is not None]


@pytest.mark.slow
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("method", BATCH_PATHS)
def test_sigint_stops_simulate_batch(method, threads):
    # one chunk of several seconds (memory bounded by reduce): the signal lands inside one compiled call
    model, rows, chunk, n_out = (("bicycle_fws", 4_000_000, 500_000, 2) if method == "exact"
                                 else ("bicycle_nonlinear", 200_000, 10_000, 31))
    setup = BATCH.format(model=model, rows=rows)
    work = (f"fwsens.simulate_batch(model, P, 80, StepSteer(), 3.0, method={method!r}, n_threads={threads}, "
            f"n_out={n_out}, chunk_size={chunk}, reduce=lambda c: float(c.states[:, -1, 1].max()))")
    _, late, busy = _run(setup, work)
    assert late < 1.0, f"{method}, {threads} thread(s): KeyboardInterrupt {late:.2f} s after the signal"
    assert busy == 0


@pytest.mark.slow
def test_sigint_stops_a_sobol_run():
    pytest.importorskip("SALib")
    setup = ('from fwsens.analysis import global_sensitivity as gs\n'
             'model = fwsens.load_model("bicycle_nonlinear")\nprob = gs.problem(model)')
    work = 'gs.sobol(model, prob, speed_kmh=80, steer=StepSteer(), n_base=8192, method="cvodes")'
    _, late, _ = _run(setup, work)
    assert late < 1.0, late


def test_batch_slices_give_the_same_solution_and_failures_as_one_call(monkeypatch):
    """Slicing is invisible: bit-identical solutions, and the failed rows of every slice in one BatchSolverError."""
    import numpy as np

    import fwsens
    from fwsens.errors import BatchSolverError
    from fwsens.maneuvers import StepSteer
    from fwsens.simulation import core

    model = fwsens.load_model("bicycle_nonlinear")
    P = np.tile(model.params_vector(), (40, 1))
    P[:, 0] *= np.linspace(0.9, 1.1, 40)
    whole = fwsens.simulate_batch(model, P, 80, StepSteer(), 1.0, method="cvodes", n_out=11)
    monkeypatch.setattr(core, "SLICE_SECONDS", 1e-9)  # a slice per thread's worth of rows
    sliced = fwsens.simulate_batch(model, P, 80, StepSteer(), 1.0, method="cvodes", n_out=11, n_threads=2)
    np.testing.assert_array_equal(sliced.coupled, whole.coupled)
    with pytest.raises(BatchSolverError) as info:  # a budget of 5 steps: every row fails, in every slice
        fwsens.simulate_batch(model, P, 80, StepSteer(), 1.0, method="cvodes", n_out=11, n_threads=2, max_steps=5)
    assert list(info.value.rows) == list(range(40))
    assert "row 0 of params failed (40 of 40 rows of this batch failed: 0, 1, 2" in str(info.value)


def _interrupt_cli(argv: list[str], after: float, out) -> None:
    """``python -m fwsens`` with ``argv`` writing to ``out``, SIGINT ``after`` s in: exit 130 within a second, the
    output directory neither written nor left partial."""
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "fwsens", *argv, "--out", str(out), "--quiet"],
                            stderr=subprocess.PIPE, text=True)
    time.sleep(after)
    assert proc.poll() is None, "the command finished before the signal: make it longer"
    sent = time.perf_counter()
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    late = time.perf_counter() - sent
    assert proc.returncode == 130 and late < 1.0, (proc.returncode, late, err)
    assert not out.exists() and not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]


@pytest.mark.slow
def test_sigint_stops_fwsens_fit_with_exit_130_and_no_partial_output(tmp_path):
    """``fwsens fit`` of the synth example (about 4 s), SIGINT 1.5 s in."""
    from tests.support import ROOT

    (tmp_path / "synth.toml").write_text((ROOT / "examples" / "synth.toml").read_text())
    subprocess.run([sys.executable, "-m", "fwsens", "synth", str(tmp_path / "synth.toml"), "--quiet"], check=True,
                   timeout=300)
    _interrupt_cli(["fit", str(tmp_path / "synth-out" / "fit.toml")], 1.5, tmp_path / "fit-out")


@pytest.mark.slow
def test_sigint_stops_fwsens_optimize_with_exit_130_and_no_partial_output(tmp_path):
    """``fwsens optimize`` of the 4WS example over 41 speeds and 10 s (about 9 s), SIGINT 3 s in."""
    from tests.support import ROOT

    text = (ROOT / "examples" / "optimize-4ws.toml").read_text()
    longer = (text.replace("speeds_kmh = [40, 80, 120]", f"speeds_kmh = {list(range(20, 141, 3))}")
              .replace("t_end = 3.0", "t_end = 10.0").replace("n_out = 301", "n_out = 2001"))
    assert longer.count("20, 23") == 1 and "t_end = 10.0" in longer  # the example still has those lines
    (tmp_path / "opt.toml").write_text(longer)
    _interrupt_cli(["optimize", str(tmp_path / "opt.toml")], 3.0, tmp_path / "opt-out")


#: a sweep (in this process or on its own LocalCluster of worker processes); the signal comes once the first
#: chunk is done, so that the cluster has started and is working
SWEEP = '''
import multiprocessing, os, signal, sys, threading, time
import numpy as np
import fwsens
from fwsens.analysis.distributed import sweep
from fwsens.maneuvers import StepSteer

def main():
    model = fwsens.load_model("bicycle_nonlinear")
    P = np.tile(model.params_vector(), (200_000, 1))
    P[:, 0] *= np.linspace(0.9, 1.1, len(P))
    sent, done = [], []

    def reduce(c):
        done.append(1)
        return c.states[:, -1, 1]

    def interrupt():
        while not done and time.perf_counter() - t0 < 60:
            time.sleep(0.05)
        time.sleep(0.5)
        sent.append(time.perf_counter())
        os.kill(os.getpid(), signal.SIGINT)

    t0 = time.perf_counter()
    threading.Thread(target=interrupt, daemon=True).start()
    try:
        sweep(model, P, 80, StepSteer(), 3.0, reduce=reduce, chunk_size=2000, method="cvodes", progress=False,
              client={client})
    except KeyboardInterrupt:
        late = time.perf_counter() - sent[0]
        # idle housekeeping threads of the libraries are no work: tqdm's monitor, distributed's offload pool
        busy = [t.name for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive()
                and t.name != "tqdm_monitor" and not t.name.startswith("Dask-Offload")]
        busy += [f"process {{p.pid}}" for p in multiprocessing.active_children()]  # the cluster's workers
        print(f"interrupted {{late:.3f}} {{len(busy)}} {{' '.join(n.replace(' ', '_') for n in busy)}}")
        return
    print(f"finished {{time.perf_counter() - t0:.1f}} {{bool(sent)}}")

if __name__ == "__main__":
    main()
'''


@pytest.mark.slow
@pytest.mark.parametrize("client", ['"inprocess"', "None"], ids=["inprocess", "cluster"])
def test_sigint_stops_a_dask_sweep(tmp_path, client):
    """in this process the chunk in the compiled loop stops within a slice; on the cluster, chunks run in the
    workers (reduce is called there, so the signal comes at a time, the first chunk's end in this process being
    unknown): the caller's wait stops, the chunks not done are cancelled and the cluster it made is closed"""
    pytest.importorskip("distributed")
    script = tmp_path / "sweep.py"  # a file: the cluster's spawned workers import the main module
    code = SWEEP.format(client=client)
    if client == "None":  # reduce runs in the workers: signal after 8 s, when the cluster works
        code = code.replace("while not done and time.perf_counter() - t0 < 60", "while time.perf_counter() - t0 < 8")
    script.write_text(textwrap.dedent(code))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    what, *rest = proc.stdout.split()
    assert what == "interrupted", f"the sweep ran to its end ({proc.stdout.strip()}): make it longer"
    late, busy = float(rest[0]), int(rest[1])
    limit = 1.0 if client == '"inprocess"' else 5.0  # (+ closing the cluster it started: its workers' exits)
    assert late < limit, f"KeyboardInterrupt {late:.2f} s after the signal"
    assert busy == 0, f"still running: {' '.join(rest[2:])}"
