"""fwsens.export.fmu: the FMUs validate, reproduce fwsens.simulate in FMPy, and their partial derivatives and
open-loop sensitivities agree with finite differences of the FMU's own functions."""

from __future__ import annotations

import ctypes
import hashlib
import importlib.metadata
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import extract, instantiate_fmu, read_model_description
from fmpy.validation import validate_fmu

import fwsens
import fwsens.export
from fwsens.analysis.validity import outputs as model_outputs
from fwsens.errors import MissingDependencyError
from fwsens.maneuvers import Tabulated

DOCS_MODEL = Path(__file__).parents[2] / "docs" / "guide" / "models" / "yaw_roll.py"
#: A model file with two inputs and saturating tyres (no shipped model has two inputs): the index arithmetic of
#: the input columns in the FMU's partial derivatives, and CVODES inside a Co-Simulation FMU of a user's model.
TWO_INPUTS = """
import sympy as sp
from fwsens.codegen.spec import ModelSpec, Output, Quantity, solve_derivatives

def build():
    m, I, Kf, Kr, lf, lr, mu = sp.symbols("m I K_f K_r l_f l_r mu", positive=True)
    V = sp.Symbol("V", positive=True)
    beta, r, df, dr, bd, rd = sp.symbols("beta r delta_f delta_r beta_dot r_dot", real=True)
    af, ar = beta + lf * r / V - df, beta - lr * r / V - dr
    Ff, Fr = -2 * mu * Kf * sp.tanh(af / mu), -2 * mu * Kr * sp.tanh(ar / mu)
    beta_d, r_d = solve_derivatives([m * V * (bd + r) - Ff - Fr, I * rd - lf * Ff + lr * Fr], [bd, rd])
    pos = {"lower": 0.0}
    return ModelSpec(
        name="two_inputs", title="Bicycle with front and rear steer, saturating tyres", description="test model",
        states=(Quantity(beta, "beta", "rad", "side slip"), Quantity(r, "r", "rad/s", "yaw rate")),
        design_variables=(Quantity(m, "m", "kg", "mass", 1300.0, **pos),
                          Quantity(I, "I", "kg m^2", "inertia", 2100.0, **pos),
                          Quantity(Kf, "Kf", "N/rad", "front stiffness", 40000.0, **pos),
                          Quantity(Kr, "Kr", "N/rad", "rear stiffness", 30000.0, **pos),
                          Quantity(lf, "lf", "m", "front distance", 1.01, **pos),
                          Quantity(lr, "lr", "m", "rear distance", 1.65, **pos),
                          Quantity(mu, "mu", "rad", "slip of saturation", 0.1, **pos)),
        inputs=(Quantity(df, "delta_f", "rad", "front steer"), Quantity(dr, "delta_r", "rad", "rear steer")),
        fixed=(Quantity(V, "V", "m/s", "speed", 20.0, lower=0.0, upper=150.0),),
        rhs=(beta_d, r_d),
        outputs=(Output(af, "alpha_f", "rad", "front slip", r"\\alpha_f"),
                 Output(ar, "alpha_r", "rad", "rear slip", r"\\alpha_r")),
        reference="tests/export",
    )
"""
MODELS = {"bicycle_fws": "bicycle_fws", "bicycle_nonlinear": "bicycle_nonlinear", "yaw_roll": str(DOCS_MODEL)}
#: ... and the two-input model file, written by the `exported` fixture (simulate steers one input: not compared)
SOURCES = dict(MODELS)
ALL = [*MODELS, "two_inputs"]
VERSIONS = ("2.0", "3.0")
KINDS = ("me", "cs")
SPEED = 25.0  # m/s, not the FMU's start value of V (22.2): set as a parameter through FMPy
STOP = 3.0
OUTPUT = 1 / 64  # FMPy's output interval [s] (a binary fraction: see held_steer)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:  # the docs' model file builds into a cache of this module's own
        mp.setenv("FWSENS_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def exported(tmp_path_factory, cache):
    folder = tmp_path_factory.mktemp("fmus")
    (folder / "two_inputs.py").write_text(TWO_INPUTS)
    SOURCES["two_inputs"] = str(folder / "two_inputs.py")
    made: dict[tuple[str, str, str], Path] = {}

    def get(name: str, version: str, kind: str) -> Path:
        key = (name, version, kind)
        if key not in made:
            made[key] = fwsens.export.fmu(SOURCES[name], folder / f"{name}-{version}-{kind}.fmu",
                                          fmi_version=version, kind=kind)
        return made[key]

    return get


def held_steer(model: fwsens.Model) -> tuple[np.ndarray, np.ndarray]:
    """A sine steer held over 1/8 s intervals: a table with a jump at every sample, which FMPy hands to the FMU
    exactly (it stops at each jump) and fwsens integrates exactly (a breakpoint at each). Binary fractions of a
    second: FMPy's output times (multiples of the interval) and the jumps are the same numbers, so that an output
    at a jump is after it on both sides (FMPy takes times within ~1e-15 for equal)."""
    ts = np.arange(25) / 8.0
    vals = (0.02 if model.linear else 0.05) * np.sin(np.pi * ts)
    return np.repeat(ts, 2)[1:-1], np.repeat(vals[:-1], 2)


def fmpy_run(path: Path, model: fwsens.Model, interval: float, **kw) -> np.ndarray:
    tz, vz = held_steer(model)
    table = np.array(list(zip(tz, vz)), dtype=[("time", float), (model.input_names[0], float)])
    names = [*model.coupled_names, *model.output_names,
             *(f"d{o}_d{b}" for o in model.output_names for b in model.parameter_names)]
    res = fmpy.simulate_fmu(str(path), stop_time=STOP, output_interval=interval, input=table, output=names,
                            start_values={model.fixed_names[0]: SPEED, **kw.pop("start_values", {})}, **kw)
    # an event time is recorded before and after the event: keep the last (the input right-continuous, as fwsens)
    _, last = np.unique(res["time"][::-1], return_index=True)
    return res[::-1][last]


def reference(model: fwsens.Model, t: np.ndarray) -> tuple[fwsens.Result, object]:
    tz, vz = held_steer(model)
    r = fwsens.simulate(model, V_mps=SPEED, steer=Tabulated(tz, vz), t_eval=t,
                        method="exact" if model.linear else "cvodes", rtol=1e-12, atol=1e-15)
    return r, model_outputs(r)


def columns(res: np.ndarray) -> dict[str, np.ndarray]:
    return {n: np.asarray(res[n]) for n in res.dtype.names if n != "time"}


def expected_columns(model: fwsens.Model, r: fwsens.Result, out) -> dict[str, np.ndarray]:
    cols = {n: r.coupled[:, k] for k, n in enumerate(model.coupled_names)}
    cols |= {o: out.values[:, i] for i, o in enumerate(model.output_names)}
    cols |= {f"d{o}_d{b}": out.sensitivities[:, i, j] for i, o in enumerate(model.output_names)
             for j, b in enumerate(model.parameter_names)}
    return cols


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", ALL)
def test_fmpy_validate_finds_no_problem(exported, name, version, kind):
    path = exported(name, version, kind)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.fmiVersion == version
    assert (md.modelExchange is not None) == (kind == "me") and (md.coSimulation is not None) == (kind == "cs")
    names = zipfile.ZipFile(path).namelist()
    linked = kind == "cs" and not fwsens.load_model(SOURCES[name]).meta["coupled_linear"]  # CVODES inside
    licence = f"documentation/{'licenses/' if version == '3.0' else ''}LICENSE-SUNDIALS.txt"
    assert (licence in names) == linked
    if linked:
        assert "BSD" in zipfile.ZipFile(path).read(licence).decode(errors="replace")


@pytest.mark.parametrize(("version", "kind"), [("3.0", "me"), ("2.0", "cs")])
@pytest.mark.parametrize("name", sorted(set(fwsens.available_models()) - set(MODELS)))
def test_every_other_shipped_model_exports_a_valid_fmu(tmp_path, name, version, kind):
    model = fwsens.load_model(name)
    path = fwsens.export.fmu(model, tmp_path / "m.fmu", fmi_version=version, kind=kind)
    assert validate_fmu(str(path)) == []
    names = {v.name for v in read_model_description(str(path)).modelVariables}
    assert {*model.coupled_names, *model.input_names, *model.parameter_names, *model.fixed_names} <= names


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", MODELS)
def test_model_exchange_reproduces_simulate(exported, name, version):
    """States, every sensitivity, the outputs and theirs within 1e-7 of their peaks (FMPy's CVODE at 1e-10)."""
    model = fwsens.load_model(SOURCES[name])
    res = fmpy_run(exported(name, version, "me"), model, OUTPUT, relative_tolerance=1e-10)
    r, out = reference(model, res["time"])
    got, want = columns(res), expected_columns(model, r, out)
    assert set(got) == set(want) and len(want) == (model.n_y + len(model.outputs) * (1 + model.n_b))
    errors = {n: np.abs(got[n] - w).max() / np.abs(w).max() for n, w in want.items() if np.abs(w).max() > 0}
    assert len(errors) >= model.n_y  # not vacuous: the states and sensitivities move
    assert max(errors.values()) < 1e-7, sorted(errors.items(), key=lambda kv: -kv[1])[:3]


def kernel_outputs(model: fwsens.Model, res: np.ndarray, interval: float) -> dict[str, np.ndarray]:
    """The outputs and their sensitivities at the FMU's own states, from the model's kernels in numpy (the FMU
    assembles g_z S + g_b in its C). A Co-Simulation FMU's outputs after a step are those under the input it held
    over the step (FMPy sets the next one after reading them): the steer half a step earlier."""
    from fwsens import _core

    cap, n_z, n_b = model.capsule(), model.n_z, model.n_b
    b, c = model.params_vector(), np.array([SPEED])
    steer = Tabulated(*held_steer(model))
    cols: dict[str, list[float]] = {}
    for row in res:
        y = np.array([row[n] for n in model.coupled_names])
        u = np.asarray(steer(np.array([max(row["time"] - interval / 2, 0.0)])), dtype=float).ravel()
        g = _core.call_kernel(cap, "out", row["time"], y[:n_z], b, c, u)
        gz = _core.call_kernel(cap, "out_z", row["time"], y[:n_z], b, c, u).reshape(-1, n_z)
        gb = _core.call_kernel(cap, "out_b", row["time"], y[:n_z], b, c, u).reshape(-1, n_b)
        dg = gz @ y[n_z:].reshape(n_z, n_b) + gb
        for i, o in enumerate(model.output_names):
            cols.setdefault(o, []).append(g[i])
            for j, p in enumerate(model.parameter_names):
                cols.setdefault(f"d{o}_d{p}", []).append(dg[i, j])
    return {k: np.array(v) for k, v in cols.items()}


@pytest.mark.parametrize("interval", [OUTPUT, 1 / 8])
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", ["bicycle_fws", "yaw_roll"])
def test_co_simulation_of_a_linear_model_is_exact_under_the_held_input(exported, name, version, interval):
    """The exact propagator: the held input is the manoeuvre, so only rounding separates it from simulate."""
    model = fwsens.load_model(SOURCES[name])
    res = fmpy_run(exported(name, version, "cs"), model, interval)
    r, _ = reference(model, res["time"])
    got = np.column_stack([res[n] for n in model.coupled_names])
    rel = np.abs(got - r.coupled).max(axis=0) / np.abs(r.coupled).max(axis=0)
    assert rel.max() < 1e-10
    for n, want in kernel_outputs(model, res, interval).items():
        assert np.abs(res[n] - want).max() <= 1e-12 * max(np.abs(want).max(), 1e-300), n


@pytest.mark.parametrize("rtol", [1e-6, 1e-8, 1e-10])
@pytest.mark.parametrize("interval", [OUTPUT, 1 / 8])
@pytest.mark.parametrize("version", VERSIONS)
def test_co_simulation_by_cvodes_delivers_its_tolerances(exported, version, interval, rtol):
    """bicycle_nonlinear: every state and sensitivity within 5 x (atol x nominal + rtol x |value|) of simulate at
    1e-12 (the delivered error, as the cvodes backend's contract), and the outputs those of its states."""
    model = fwsens.load_model("bicycle_nonlinear")
    path = exported("bicycle_nonlinear", version, "cs")
    res = fmpy_run(path, model, interval, start_values={"rtol": rtol, "atol": rtol})
    r, _ = reference(model, res["time"])
    got = np.column_stack([res[n] for n in model.coupled_names])
    md = read_model_description(str(path))
    nominal = np.array([float(v.nominal) for v in md.modelVariables if v.name in model.coupled_names])
    assert len(nominal) == model.n_y
    e = np.abs(got - r.coupled) / (rtol * nominal + rtol * np.abs(r.coupled))
    assert e.max() < 5
    for n, want in kernel_outputs(model, res, interval).items():
        assert np.abs(res[n] - want).max() <= 1e-12 * max(np.abs(want).max(), 1e-300), n


class Lifecycle:
    """An FMU instantiated in FMPy and driven by FMI version: variables by name, the FMU's log messages kept."""

    def __init__(self, path: Path, kind: str) -> None:
        self.md = read_model_description(str(path))
        self.fmi3 = self.md.fmiVersion == "3.0"
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.nominal = {v.name: float(v.nominal) for v in self.md.modelVariables if v.nominal is not None}
        self.messages: list[str] = []
        if self.fmi3:
            def log(env, status, category, message):  # noqa: ANN001 (FMPy's ctypes callback)
                self.messages.append(message.decode())
        else:
            def log(env, name, status, category, message):  # noqa: ANN001
                self.messages.append(message.decode())
        self.fmu = instantiate_fmu(extract(str(path)), self.md, fmi_type="ModelExchange" if kind == "me"
                                   else "CoSimulation", logger=log)

    def enter(self, tolerance: float | None = None) -> None:
        kw = {} if tolerance is None else {"tolerance": tolerance}
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0, **kw)
        else:
            self.fmu.setupExperiment(startTime=0.0, **kw)
            self.fmu.enterInitializationMode()

    def continuous_time(self) -> None:
        """Initialised (at the start values) and in Model Exchange's continuous-time mode."""
        self.enter()
        self.fmu.exitInitializationMode()
        (self.fmu.updateDiscreteStates if self.fmi3 else self.fmu.newDiscreteStates)()
        self.fmu.enterContinuousTimeMode()

    def set(self, names: list[str], values: list[float]) -> None:
        (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)([self.vr[n] for n in names], list(values))

    def get(self, names: list[str]) -> np.ndarray:
        return np.array((self.fmu.getFloat64 if self.fmi3 else self.fmu.getReal)([self.vr[n] for n in names]))

    def set_states(self, x: np.ndarray) -> None:
        x = np.ascontiguousarray(x, dtype=float)
        self.fmu.setContinuousStates(x.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), len(x))

    def derivatives(self, n: int) -> np.ndarray:
        d = np.empty(n)
        fn = self.fmu.getContinuousStateDerivatives if self.fmi3 else self.fmu.getDerivatives
        fn(d.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), n)
        return d

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", ALL)
def test_partial_derivatives_agree_with_central_differences(exported, name, version):
    """Directional (and FMI 3.0 adjoint) derivatives of every derivative and output by every state and input,
    against central differences of the FMU's own derivative and output functions, to 1e-8 of each row's size."""
    model = fwsens.load_model(SOURCES[name])
    fmu = Lifecycle(exported(name, version, "me"), "me")
    fmu.continuous_time()
    states, inputs = list(model.coupled_names), list(model.input_names)
    outs = [*model.output_names, *(f"d{o}_d{b}" for o in model.output_names for b in model.parameter_names)]
    unknowns = [fmu.vr[n] for n in (*(f"der({n})" for n in states), *outs)]
    knowns = [fmu.vr[n] for n in (*states, *inputs)]
    nominal = np.array([fmu.nominal[n] for n in states])
    x0 = np.random.default_rng(7).normal(size=len(states)) * nominal * 0.05  # away from the equilibrium
    u0 = np.array([0.03, -0.02][: len(inputs)])
    n_y = len(states)

    def values(x: np.ndarray) -> np.ndarray:  # x: the states, then the inputs
        fmu.set_states(x[:n_y])
        fmu.set(inputs, x[n_y:])
        return np.concatenate([fmu.derivatives(n_y), fmu.get(outs)])

    x0 = np.concatenate([x0, u0])

    values(x0)
    eye = np.eye(len(knowns))
    J = np.column_stack([fmu.fmu.getDirectionalDerivative(unknowns, knowns, list(eye[j])) for j in range(len(knowns))])
    if fmu.fmi3:
        rows = np.eye(len(unknowns))
        adjoint = np.array([fmu.fmu.getAdjointDerivative(unknowns, knowns, list(rows[i]), nSensitivity=len(knowns))
                            for i in range(len(unknowns))])
        np.testing.assert_array_equal(adjoint, J)  # the same partials, summed the other way
    steps = np.concatenate([nominal, np.ones(len(inputs))]) * 1e-6
    fd = np.empty_like(J)
    for j in range(len(knowns)):
        e = eye[j] * steps[j]
        fd[:, j] = (values(x0 + e) - values(x0 - e)) / (2 * steps[j])
    fmu.close()
    scaled = np.abs(J) * steps  # each column in units of its step: rows comparable across knowns
    size = scaled.max(axis=1, keepdims=True)
    assert (size > 0).sum() >= model.n_y  # every derivative depends on something
    err = np.abs(J - fd) * steps / np.where(size > 0, size, 1.0)
    assert err.max() < 1e-8


def test_a_driver_in_the_loop_sees_open_loop_sensitivities(exported):
    """A yaw-rate PI controller (written here) steers the Co-Simulation FMU of bicycle_nonlinear through FMPy's
    step API. The FMU's d r/d Kr is the open-loop sensitivity (the steer history held): it agrees with a central
    difference of two runs replaying the nominal run's steering, and not with two closed-loop runs, in which the
    controller's integral action removes the effect of Kr on the settled yaw rate."""
    path = exported("bicycle_nonlinear", "2.0", "cs")
    md = read_model_description(str(path))
    unzipped = extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    h, n_steps, rtol = 0.01, 400, 1e-8

    def run(kr: float, steer: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        fmu = instantiate_fmu(unzipped, md, fmi_type="CoSimulation")
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr["Kr"], vr["rtol"]], [kr, rtol])
        fmu.exitInitializationMode()
        t, integral, rows, steers = 0.0, 0.0, [], []
        for k in range(n_steps):
            r, dr_dkr = fmu.getReal([vr["r"], vr["dr_dKr"]])
            demand = 0.3 * min(1.0, t / 0.5)  # [rad/s]: a ramp to 0.3 in 0.5 s, then held
            if steer is None:
                integral += (demand - r) * h
                delta = 0.05 * demand / 0.3 + 0.2 * (demand - r) + 1.0 * integral
            else:
                delta = steer[k]
            steers.append(delta)
            rows.append((r, dr_dkr))
            fmu.setReal([vr["delta_f"]], [delta])
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            t = (k + 1) * h
        rows.append(tuple(fmu.getReal([vr["r"], vr["dr_dKr"]])))
        fmu.terminate()
        fmu.freeInstance()
        return np.array(rows), np.array(steers)

    kr = fwsens.load_model("bicycle_nonlinear").nominal["Kr"]
    dk = 1e-4 * kr
    nominal, steer = run(kr)
    sens = nominal[:, 1]
    open_loop = (run(kr + dk, steer)[0][:, 0] - run(kr - dk, steer)[0][:, 0]) / (2 * dk)
    closed_loop = (run(kr + dk)[0][:, 0] - run(kr - dk)[0][:, 0]) / (2 * dk)
    peak = np.abs(sens).max()
    assert 0.25 < np.abs(nominal[:, 0]).max() < 0.4  # the controller tracks its demand
    # the difference quotient's error: the runs' integration errors (~rtol |r|) over the step, and its truncation
    bound = 10 * rtol * np.abs(nominal[:, 0]).max() / dk + 1e-6 * peak
    assert np.abs(open_loop - sens).max() < bound
    assert abs(closed_loop[-1]) < 0.01 * abs(sens[-1])  # closed loop: Kr no longer changes the settled yaw rate


@pytest.mark.parametrize("version", VERSIONS)
def test_parameters_are_checked_and_fixed_after_initialisation(exported, version):
    fmu = Lifecycle(exported("bicycle_fws", version, "me"), "me")
    fmu.enter()
    fmu.set(["Kf"], [0.0])
    with pytest.raises(fmpy.fmi1.FMICallException):
        fmu.fmu.exitInitializationMode()
    assert any("parameter Kf = 0 is outside its accepted range (0, inf)" in m for m in fmu.messages), fmu.messages
    fmu.set(["Kf"], [42000.0])
    fmu.fmu.exitInitializationMode()
    with pytest.raises(fmpy.fmi1.FMICallException):
        fmu.set(["m"], [1500.0])
    assert "SetReal: m (value reference" in fmu.messages[-1].replace("SetFloat64", "SetReal")
    assert "fixed after initialisation" in fmu.messages[-1]
    fmu.set(["delta_f"], [0.01])  # an input is set at any time
    fmu.fmu.freeInstance()


@pytest.mark.parametrize("version", VERSIONS)
def test_co_simulation_tolerances_reset_and_a_second_run(exported, version):
    """The importer's experiment tolerance is CVODES's rtol unless rtol is set; bad tolerances are refused at
    initialisation; after a reset the FMU runs again from its start values and gives the same numbers."""
    path = exported("bicycle_nonlinear", version, "cs")
    fmu = Lifecycle(path, "cs")

    def run(**set_first: float) -> list[float]:
        fmu.enter(tolerance=1e-6)
        if set_first:
            fmu.set(list(set_first), list(set_first.values()))
        fmu.fmu.exitInitializationMode()
        fmu.set(["delta_f"], [0.05])
        for k in range(100):
            fmu.step(k * 0.01, 0.01)
        return list(fmu.get(["rtol", "r", "dr_dKr"]))

    with pytest.raises(fmpy.fmi1.FMICallException):  # before initialisation
        fmu.step(0.0, 0.01)
    first = run()
    assert first[0] == 1e-6
    fmu.fmu.reset()
    assert run() == first
    fmu.fmu.reset()
    tighter = run(rtol=1e-9)
    nominal_r = next(float(v.nominal) for v in fmu.md.modelVariables if v.name == "r")
    assert tighter[0] == 1e-9 and abs(tighter[1] - first[1]) < 5 * 1e-6 * (abs(first[1]) + 1e-10 / 1e-6 * nominal_r)
    fmu.fmu.reset()
    fmu.enter()
    fmu.set(["atol"], [0.0])
    with pytest.raises(fmpy.fmi1.FMICallException):
        fmu.fmu.exitInitializationMode()
    assert "rtol = 1e-08 must be in (0, 1) and atol = 0 in (0, inf)" in fmu.messages[-1]
    fmu.fmu.freeInstance()


def test_export_is_byte_identical_and_carries_its_sources(exported, tmp_path):
    first = exported("bicycle_fws", "3.0", "cs")
    again = fwsens.export.fmu("bicycle_fws", tmp_path / "again.fmu", fmi_version="3", kind="cs")
    assert hashlib.sha256(first.read_bytes()).digest() == hashlib.sha256(again.read_bytes()).digest()
    names = set(zipfile.ZipFile(first).namelist())
    assert {"modelDescription.xml", "binaries/x86_64-linux/bicycle_fws.so", "sources/fmi3.c", "sources/kernel.c",
            "sources/fmu_core.c", "sources/fmu_model.h"} <= names
    assert not any(n.startswith("sources/fmi3Functions") for n in names)  # the FMI headers are FMPy's, not ours


@pytest.mark.parametrize(("kw", "match"), [
    ({"kind": "both"}, "kind 'both': accepted 'me'"),
    ({"fmi_version": "1.0"}, "fmi_version '1.0': accepted '2.0' or '3.0'"),
    ({"rtol": 0.0}, "rtol = 0.0: accepted a finite number > 0"),
])
def test_bad_options_are_one_line(tmp_path, kw, match):
    with pytest.raises(ValueError, match=match) as info:
        fwsens.export.fmu("bicycle_fws", tmp_path / "x.fmu", **kw)
    assert "\n" not in str(info.value)
    assert not list(tmp_path.iterdir())


def test_a_failed_compile_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "false")  # a "compiler" that fails
    with pytest.raises(fwsens.ModelBuildError, match="compiling the FMU failed"):
        fwsens.export.fmu("bicycle_fws", tmp_path / "x.fmu")
    assert not list(tmp_path.iterdir())


def test_without_fmpy_the_export_names_the_install_command(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "fmpy", None)
    with pytest.raises(MissingDependencyError, match=r"exporting an FMU needs fmpy .*-m pip install .*fmpy"):
        fwsens.export.fmu("bicycle_fws", tmp_path / "x.fmu")


def test_cli_exports_refuses_to_overwrite_and_reports(tmp_path, cache):
    out = tmp_path / "model.fmu"
    run = [sys.executable, "-m", "fwsens", "export-fmu", str(DOCS_MODEL), "--fmi", "3", "--kind", "cs",
           "--out", str(out)]
    done = subprocess.run(run, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "FMI 3.0 Co-Simulation FMU of yaw_roll" in done.stdout and "exact propagator" in done.stdout
    assert validate_fmu(str(out)) == []
    again = subprocess.run(run, capture_output=True, text=True)
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "--force replaces it" in again.stderr
    bad = subprocess.run([sys.executable, "-m", "fwsens", "export-fmu", "nosuch"], capture_output=True, text=True,
                         cwd=tmp_path)
    assert bad.returncode == 2 and "model 'nosuch' is unknown" in bad.stderr


def test_fwsens_info_says_what_an_export_can_do(monkeypatch):
    from fwsens.app.cli.models import info_lines

    line = next(x for x in info_lines() if x.startswith("FMU export"))
    assert "FMI 2.0 / 3.0" in line and f"FMPy {fmpy.__version__}" in line and "links CVODES from" in line

    def missing(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)
    assert fwsens.export.availability().startswith("not available: FMPy (its FMI headers) is not installed")
