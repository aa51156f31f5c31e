"""What an FMU export costs (issue 29's target: the study model under 10 s, compile included), and what a
Co-Simulation step costs an importer.

For each model and FMU kind: the export (render, compile, zip) against compiling the model's generated
kernel.c alone with the same compiler (the baseline, in the same process: the part no export can avoid), wall
and CPU time (the compiler's CPU counted: it runs as a child process). Then 300 communication steps of 0.01 s
of each Co-Simulation FMU through FMPy's step API, against the same 3 s by ``fwsens.simulate`` (exact or cvodes)
with 301 outputs. Not a test.

    python bench/bench_fmu.py [--repeat 3]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only inflate CPU time

import argparse  # noqa: E402
import functools  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from fmpy import extract, instantiate_fmu, read_model_description  # noqa: E402

import fwsens  # noqa: E402
import fwsens.export  # noqa: E402
from fwsens.export.fmu import FMU_CFLAGS  # noqa: E402
from fwsens.maneuvers import StepSteer  # noqa: E402
from fwsens.model.build import c_compiler  # noqa: E402


def cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def timed(fn, repeat: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``fn()`` over ``repeat`` runs (after one warm-up)."""
    fn()
    walls, cpus = [], []
    for _ in range(repeat):
        c0, t0 = cpu(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(cpu() - c0)
    return statistics.median(walls), statistics.median(cpus)


def kernel_dir(name: str) -> Path:
    return Path(fwsens.__file__).parents[1] / "generated" / name


def compile_kernel(src: Path, include: Path, out: Path) -> None:
    subprocess.run([*c_compiler(), *FMU_CFLAGS, f"-I{src}", f"-I{include}", "-c", str(src / "kernel.c"), "-o",
                    str(out)], check=True)


def co_simulate(folder: str, md, vr: dict[str, int]) -> None:  # noqa: ANN001 (FMPy's ModelDescription)
    """300 communication steps of 0.01 s under a 4 deg front-wheel step, reading r and dr_dKr after each."""
    fmu = instantiate_fmu(folder, md, fmi_type="CoSimulation")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.setReal([vr["delta_f"]], [np.radians(4.0)])
    for k in range(300):
        fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        fmu.getReal([vr["r"], vr["dr_dKr"]])
    fmu.terminate()
    fmu.freeInstance()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    tmp = Path(tempfile.mkdtemp(prefix="bench-fmu-"))
    include = Path(fwsens.__file__).parent / "include"
    print(f"{'model':18s} {'FMU':8s} {'export wall':>12s} {'CPU':>7s} {'kernel.c alone':>15s} {'ratio':>6s}")
    for name in ("bicycle_fws", "bicycle_nonlinear"):
        src = kernel_dir(name)
        base = timed(functools.partial(compile_kernel, src, include, tmp / "k.o"), args.repeat)
        for version in ("2.0", "3.0"):
            for kind in ("me", "cs"):
                export = functools.partial(fwsens.export.fmu, name, tmp / f"{name}.fmu", fmi_version=version,
                                           kind=kind)
                wall, used = timed(export, args.repeat)
                print(f"{name:18s} {version[0]}-{kind:6s} {wall:11.2f}s {used:6.2f}s {base[0]:14.2f}s "
                      f"{wall / base[0]:6.2f}")
    print(f"\n{'model':18s} {'300 CS steps (FMPy)':>20s} {'fwsens.simulate 3 s':>20s} {'ratio':>6s}")
    for name in ("bicycle_fws", "bicycle_nonlinear"):
        path = fwsens.export.fmu(name, tmp / f"{name}-cs.fmu", kind="cs")
        md, folder = read_model_description(str(path)), extract(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}

        model = fwsens.load_model(name)
        method = "exact" if model.meta["coupled_linear"] else "cvodes"
        fmu_t = timed(functools.partial(co_simulate, folder, md, vr), args.repeat)
        sim_t = timed(functools.partial(fwsens.simulate, model, speed_kmh=80, steer=StepSteer(), t=3.0, n_out=301,
                                        method=method), args.repeat)
        print(f"{name:18s} {fmu_t[0] * 1e3:14.1f} ms wall {sim_t[0] * 1e3:14.1f} ms wall {fmu_t[0] / sim_t[0]:6.1f}"
              f"   (CPU {fmu_t[1] * 1e3:.1f} / {sim_t[1] * 1e3:.1f} ms; {method})")


if __name__ == "__main__":
    main()
