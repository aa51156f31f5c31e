"""Identification from synthetic test data: coverage of the Wald intervals, and DDM vs finite-difference work.

(a) Coverage: ``--datasets`` seeded synthetic datasets of bicycle_fws (truth I, Kf, Kr, lf, lr off nominal by
2-7 %, m fixed at nominal), each a 40 deg step steer (ratio 16, 200 deg/s) at 60 and 100 km/h, 0-3 s at 100 Hz,
r with noise 0.002 rad/s and a_y with 0.05 m/s^2; every dataset fitted from nominal (5 free). Prints each
variable's and the pooled coverage of the 95 % Wald intervals with the binomial standard error
sqrt(0.95 x 0.05 / n) of the observed fraction, the mean and sd of (estimate - truth) / se (0 and 1 if the
covariance is right), and whether the pooled coverage is within 92-98 %. The 5 intervals of one dataset are
correlated (Kf, Kr, lf, lr are), so the pooled count varies more than a binomial of 5 x datasets would.

(b) Work: the first ``--timed`` datasets fitted again with ``jacobian="ddm"`` and ``"fd"`` (scipy's 2-point
differences) from the same starts (nominal, and 20 % off), interleaved so that a change in the machine's load
hits both: model solves, nfev, CPU (``time.process_time``) and wall time, medians over datasets, with ratios
fd / ddm, and the largest difference of the estimates in standard errors. Not a test (the tests keep the work
budget); about 2 min.

    python bench/bench_identify.py [--datasets 200] [--timed 8]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only inflate CPU time

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's fwsens

import fwsens  # noqa: E402
from fwsens.inference import (
    identify,
    measurements,  # noqa: E402
)
from fwsens.model.inputs import StepSteer  # noqa: E402

TRUTH = {"I": 2200.0, "Kf": 42000.0, "Kr": 31000.0, "lf": 1.05, "lr": 1.62}
NOISE = {"r": 0.002, "a_y": 0.05}
SPEEDS = (60.0, 100.0)
STEER = StepSteer(steering_wheel_deg=40, ratio=16, rate_deg_s=200)
FAR = {"I": 2100 * 1.2, "Kf": 40000 * 0.8, "Kr": 30000 * 1.2, "lf": 1.01, "lr": 1.65}  # nominal, 20 % off


def coverage(model: fwsens.Model, plan: list[measurements.Experiment], n: int) -> None:
    covered, z, solves = [], [], []
    c0, w0 = time.process_time(), time.perf_counter()
    for seed in range(n):
        runs = measurements.synthesize(model, TRUTH, plan, seed=seed)
        fit = identify.identify(model, runs, free=list(TRUTH))
        covered.append([fit.ci_lower[k] <= TRUTH[k] <= fit.ci_upper[k] for k in TRUTH])
        z.append([(fit.estimates[k] - TRUTH[k]) / fit.std_errors[k] for k in TRUTH])
        solves.append(fit.solves)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    cov, zz = np.array(covered), np.array(z)
    print(f"\n(a) coverage of the 95 % Wald intervals over {n} datasets ({n * cov.shape[1]} intervals; "
          f"{cpu:.1f} s CPU, {wall:.1f} s wall, median {statistics.median(solves):.0f} model solves per fit)")
    # the binomial standard error of an observed fraction of n intervals that each cover with probability 0.95
    print(f"{'variable':<10}{'coverage':>10}{'binomial se':>13}{'mean z':>9}{'sd z':>8}")
    for j, k in enumerate(TRUTH):
        p = cov[:, j].mean()
        print(f"{k:<10}{100 * p:>9.1f}%{100 * math.sqrt(0.95 * 0.05 / n):>12.1f}%{zz[:, j].mean():>9.3f}"
              f"{zz[:, j].std(ddof=1):>8.3f}")
    p = cov.mean()
    se = math.sqrt(0.95 * 0.05 / cov.size)
    verdict = "within" if 0.92 <= p <= 0.98 else "OUTSIDE"
    print(f"{'pooled':<10}{100 * p:>9.1f}%{100 * se:>12.1f}%{zz.mean():>9.3f}{zz.std(ddof=1):>8.3f}   "
          f"{verdict} 92-98 % (the se treats the {cov.size} intervals as independent; they are not)")


def work(model: fwsens.Model, plan: list[measurements.Experiment], n: int) -> None:
    print(f"\n(b) work of one fit, DDM Jacobian vs finite differences ('fd', 2-point), medians over {n} datasets")
    print(f"{'start':<16}{'jacobian':<10}{'solves':>8}{'nfev':>6}{'njev':>6}{'CPU ms':>9}{'wall ms':>9}"
          f"{'max |d est| / se':>18}")
    for label, start in (("nominal", None), ("20 % off", FAR)):
        rows: dict[str, dict[str, list[float]]] = {j: {"solves": [], "nfev": [], "njev": [], "cpu": [], "wall": []}
                                                   for j in ("ddm", "fd")}
        diff = 0.0
        for seed in range(n):
            runs = measurements.synthesize(model, TRUTH, plan, seed=seed)
            fits = {}
            for jac in ("ddm", "fd"):
                c, w = time.process_time(), time.perf_counter()
                fits[jac] = identify.identify(model, runs, free=list(TRUTH), params=start, jacobian=jac)
                rows[jac]["cpu"].append(time.process_time() - c)
                rows[jac]["wall"].append(time.perf_counter() - w)
                for key in ("solves", "nfev", "njev"):
                    rows[jac][key].append(getattr(fits[jac], key))
            diff = max(diff, max(abs(fits["ddm"].estimates[k] - fits["fd"].estimates[k]) / fits["ddm"].std_errors[k]
                                 for k in TRUTH))
        med = {j: {k: statistics.median(v) for k, v in r.items()} for j, r in rows.items()}
        for jac in ("ddm", "fd"):
            m = med[jac]
            print(f"{label:<16}{jac:<10}{m['solves']:>8.0f}{m['nfev']:>6.0f}{m['njev']:>6.0f}{1e3 * m['cpu']:>9.0f}"
                  f"{1e3 * m['wall']:>9.0f}" + (f"{diff:>18.1e}" if jac == "fd" else ""))
        r = {k: med["fd"][k] / med["ddm"][k] for k in ("solves", "cpu", "wall")}
        print(f"{label:<16}{'fd / ddm':<10}{r['solves']:>7.2f}x{'':>12}{r['cpu']:>8.2f}x{r['wall']:>8.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", type=int, default=200, help="datasets in the coverage study (>= 200 for the record)")
    ap.add_argument("--timed", type=int, default=8, help="datasets fitted with both Jacobians per start")
    args = ap.parse_args()
    start = os.getloadavg()
    print(f"fwsens {fwsens.__version__} from {Path(fwsens.__file__).parent}; {os.cpu_count()} CPUs; "
          f"load average {start[0]:.2f} {start[1]:.2f} {start[2]:.2f} (start)", flush=True)
    model = fwsens.load_model("bicycle_fws")
    plan = [measurements.Experiment.planned(v, STEER, t_end=3.0, sample_rate_hz=100, noise=NOISE) for v in SPEEDS]
    print(f"bicycle_fws, truth {TRUTH} (m = {model.nominal['m']:g} kg fixed), {STEER.describe()} at "
          f"{', '.join(f'{v:g}' for v in SPEEDS)} km/h, 0-3 s at 100 Hz, noise r {NOISE['r']} rad/s, "
          f"a_y {NOISE['a_y']} m/s^2", flush=True)
    coverage(model, plan, args.datasets)
    work(model, plan, args.timed)
    end = os.getloadavg()
    print(f"\nload average {end[0]:.2f} {end[1]:.2f} {end[2]:.2f} (end)")


if __name__ == "__main__":
    main()
