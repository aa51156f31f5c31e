"""The help texts and example configurations of the commands, as constants: ``fwsens <command> --help``
prints them and the documentation includes them (nothing is cut out of a docstring)."""

from __future__ import annotations

from textwrap import fill, indent

#: An example ``run.toml``.
RUN_EXAMPLE = """\
model = "bicycle_fws"
[vehicle]                       # any design variable; missing = preset or nominal
preset = "study"
m = 1650
[maneuver]
kind = "sine-with-dwell"        # step | ramp | sine | sine-with-dwell | table
steering_wheel_deg = 90
ratio = 16
[run]
speeds_kmh = [40, 80, 120]      # or { start = 20, stop = 140, step = 10 }
t_end = 5.0
n_out = 501
method = "auto"                 # exact (linear model) or cvodes; or a backend's name
design_variables = ["m", "Kf", "Kr"]
[output]
dir = "out"
formats = ["csv", "netcdf", "png"]
"""

#: An example ``synth.toml``.
SYNTH_EXAMPLE = """\
model = "bicycle_fws"
[vehicle]                        # the "true" design variables (preset, then values)
preset = "study"
Kf = 42000
[synth]
seed = 1
sample_rate_hz = 100
t_end = 3.0
channels = { r = { noise = 0.1, unit = "deg/s" }, a_y = { noise = 0.05, unit = "m/s^2" } }
[[run]]                          # one table per run: its speed and manoeuvre (as in fwsens run)
speed_kmh = 60
maneuver = { kind = "step", steering_wheel_deg = 40, ratio = 16, rate_deg_s = 200 }
[[run]]
speed_kmh = 100
maneuver = { kind = "step", steering_wheel_deg = 40, ratio = 16, rate_deg_s = 200 }
[fit]                            # optional: the [fit] table of the fit.toml written beside the data
free = ["I", "Kf", "Kr", "lf", "lr"]
[output]
dir = "synth-out"
"""

#: An example ``fit.toml``.
FIT_EXAMPLE = """\
model = "bicycle_fws"
[vehicle]                        # start values of the free variables, values of the fixed ones
preset = "study"
[fit]
free = ["I", "Kf", "Kr", "lf", "lr"]
bounds = { Kf = [10000, 200000] }  # optional; each variable's physical range applies as well
profile = ["Kr"]                 # optional: profile-likelihood intervals
confidence = 0.95
method = "auto"                  # exact (linear model) or cvodes; rtol, atol
[[data]]
file = "run-1.csv"               # relative to this file; CSV or Parquet (fwsens.measurements)
speed_kmh = 60                   # unless the sidecar gives it
noise = { r = 0.1 }              # in the column's unit, unless the sidecar gives it; else estimated
# steering_ratio = 16            # for a steering_wheel column, unless the sidecar gives it
[design]                         # optional: which further run would help most (after the fit)
criterion = "target"             # D (log det of the information), A (sum of variances) or target
target = "Kr"
[[design.candidates]]            # one table per candidate run
speed_kmh = 120
maneuver = { kind = "sine", steering_wheel_deg = 30, ratio = 16, frequency_hz = 1.0 }
[[design.candidates]]
speed_kmh = 40                   # no maneuver: the first run's input
[output]
dir = "fit-out"
formats = ["csv", "png"]
"""

#: An example ``optimize.toml``.
OPTIMIZE_EXAMPLE = """\
    model = "bicycle_4ws_speed"
    [vehicle]                           # the vehicle; missing = preset or nominal
    preset = "study"
    [optimize]
    free = ["k_r0", "k_r1"]             # the design variables to choose
    start = { k_r0 = 0.0, k_r1 = 0.0 }  # default: the vehicle's values
    bounds = { k_r0 = [-0.5, 0.5], k_r1 = [-0.05, 0.05] }
    objective = "sideslip-rms"          # yaw-rate-rms | final-sideslip, or [[optimize.objective]] (below)
    method = "SLSQP"                    # trust-constr | L-BFGS-B | Nelder-Mead | Powell
    gradient = "auto"                   # ddm | adjoint | fd
    fixed_wheelbase = false             # true: lf free, lr = L - lf
    max_iter = 200
    tol = 1e-10
    [maneuver]                          # as fwsens run
    kind = "step"
    steering_wheel_deg = 30
    ratio = 16
    [run]                               # or [[run]] tables with speed_kmh, weight, t_end, n_out, maneuver
    speeds_kmh = [40, 80, 120]
    weights = [1, 1, 1]                 # default 1 each
    t_end = 3.0
    n_out = 301
    [constraints]
    yaw_rate_gain = { lower = 3.0 }     # any steady metric: { lower, upper, speeds_kmh }, at every run speed
    stability_margin = 0.5              # max Re(eig A) <= -0.5 1/s at every run speed
    [output]
    dir = "out-optimize"
    formats = ["csv", "png"]            # csv is always written; figures png | svg | pdf

An objective table: kind = "rms" | "tracking" | "final" | "metric" with state (default beta,
r for tracking), weight; a metric's name, target or square; a tracking term's
reference (design variables of a reference vehicle of the same model, preset allowed, or
of reference_model) or reference_times / reference_values (the state in SI units).
"""

def _with_example(head: str, example: str, tail: str = "") -> str:
    text = f"{fill(head, 80)}\n\nExample:\n{indent(example, '    ')}"
    return text + (f"\n{fill(tail, 80, break_on_hyphens=False, break_long_words=False)}" if tail else "")


_FORMATS = ("The measured-run format (CSV or Parquet, units in the column names, a JSON sidecar): python -m pydoc "
            "fwsens.measurements; both files: python -m pydoc fwsens.fitting.")

#: ``fwsens run --help``.
RUN_HELP = _with_example("Run a configuration file: your vehicle, manoeuvre and speeds; every problem in the file is "
                         "reported with the file, field, value and accepted range.", RUN_EXAMPLE)
#: ``fwsens synth --help``.
SYNTH_HELP = _with_example("Write measured-run files (CSV + JSON sidecar) from a model with chosen true design "
                           "variables, manoeuvres, sample rate and seeded noise, and a fit.toml to identify them "
                           "again.", SYNTH_EXAMPLE, _FORMATS)
#: ``fwsens fit --help``.
FIT_HELP = _with_example("Fit design variables to measured runs by weighted least squares with the exact DDM "
                         "Jacobian: estimates, standard errors, covariance, intervals, identifiability, residuals "
                         "and figures.", FIT_EXAMPLE, _FORMATS)
#: ``fwsens optimize --help``.
OPTIMIZE_HELP = _with_example("Design optimisation with exact gradients.", OPTIMIZE_EXAMPLE)
