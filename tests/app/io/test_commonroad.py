"""CommonRoad's vehicles as presets, the importer, and the cross-check against CommonRoad's single-track model.

The first tests need nothing but fwsens; those marked by ``cr`` (the ``vehiclemodels`` fixture) run only
when ``commonroad-vehicle-models`` (the extra ``commonroad``) is installed.
"""

from __future__ import annotations

import sys
from importlib import import_module, resources
from types import SimpleNamespace

import numpy as np
import pytest

import fwsens
from fwsens.analysis.linear import from_model
from fwsens.app.cli import main as cli
from fwsens.app.io import commonroad
from fwsens.app.io.commonroad import VEHICLES, G, from_commonroad, preset_toml, vehicle_id
from fwsens.app.io.config import load_presets, preset_values
from fwsens.model.inputs import Tabulated

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

PRESETS = {k: f"{short}-commonroad" for k, (short, _) in VEHICLES.items()}
IDS = [PRESETS[k] for k in PRESETS]
DELTA = 0.01  # front wheel angle [rad] (0.57 deg): about 0.2 g at 80 km/h, inside linear tyres' range


@pytest.fixture(scope="module")
def model():
    return fwsens.load_model("bicycle_fws")


@pytest.fixture(scope="module")
def vehiclemodels():
    return pytest.importorskip("vehiclemodels", reason="commonroad-vehicle-models (fwsens[commonroad]) not installed")


# ---- without the package --------------------------------------------------------------------------

@pytest.mark.parametrize("k", PRESETS, ids=IDS)
def test_preset_names_its_source_and_mapping(k):
    p = load_presets()[PRESETS[k]]
    for text in ("commonroad-vehicle-models", f"parameters_vehicle{k}()", "CommonRoad: Vehicle Models",
                 "m = m", "I = I_z", "lf = a", "lr = b", "Kf = mu C_Sf m g lr / (2 L)",
                 "Kr = mu C_Sr m g lf / (2 L)", "L = a + b", "g = 9.81", "-tire.p_ky1 / tire.p_dy1"):
        assert text in p["source"], text
    assert VEHICLES[k][1] in p["description"]
    assert sorted(name for name, v in p.items() if isinstance(v, float)) == ["I", "Kf", "Kr", "lf", "lr", "m"]


def test_fwsens_presets_shows_source_and_mapping(capsys):
    assert cli.main(["presets"]) == 0
    out = capsys.readouterr().out
    for k, name in PRESETS.items():
        line = next(line for line in out.splitlines() if line.startswith(f"{name}:"))
        assert VEHICLES[k][1] in line
        source = out.split(line, 1)[1].splitlines()[1]
        assert source.strip().startswith("source: commonroad-vehicle-models") and "Kf = mu C_Sf m g lr" in source


@pytest.mark.parametrize("k", PRESETS, ids=IDS)
def test_preset_runs_stable_and_reaches_its_steady_state(model, k):
    b = preset_values(PRESETS[k], model.parameter_names)
    assert sorted(b) == sorted(model.parameter_names)
    eig = np.linalg.eigvals(from_model(model, b, 80.0).A)
    assert np.all(eig.real < 0), eig
    res = fwsens.simulate(model, b, speed_kmh=80, steer=Tabulated([0.0], [DELTA]), t=5.0, method="exact")
    assert np.all(np.isfinite(res.states)) and np.all(np.isfinite(res.sensitivities))
    # neutral steer (Kf lf = Kr lr): the steady yaw rate is V delta / L, Ackermann's, whatever the speed
    V, L = 80 / 3.6, b["lf"] + b["lr"]
    assert res.states[-1, 1] == pytest.approx(V * DELTA / L, rel=1e-6)


def _mapped_independently(m, I_z, a, b, mu, C_Sf, C_Sr):
    """fwsens's variables from CommonRoad's, through the static axle loads and a two-tyre axle."""
    load_front, load_rear = m * G * b / (a + b), m * G * a / (a + b)  # [N]
    axle_front, axle_rear = mu * C_Sf * load_front, mu * C_Sr * load_rear  # axle cornering stiffness [N/rad]
    return {"m": m, "I": I_z, "Kf": axle_front / 2, "Kr": axle_rear / 2, "lf": a, "lr": b}


def test_importer_maps_an_object_with_mu_and_cornering_stiffness():
    p = SimpleNamespace(m=1350.0, I_z=2200.0, a=1.05, b=1.6, mu=0.9, C_Sf=21.0, C_Sr=24.5)
    got = from_commonroad(p)
    want = _mapped_independently(1350.0, 2200.0, 1.05, 1.6, 0.9, 21.0, 24.5)
    assert list(got) == ["m", "I", "Kf", "Kr", "lf", "lr"]
    assert got == pytest.approx(want, rel=1e-15)


def test_importer_maps_tyre_data_as_vehicle_dynamics_st_does():
    p = SimpleNamespace(m=1093.3, I_z=1791.6, a=1.156, b=1.423, tire=SimpleNamespace(p_dy1=1.0489, p_ky1=-21.92))
    got = from_commonroad(p)
    want = _mapped_independently(1093.3, 1791.6, 1.156, 1.423, 1.0489, 21.92 / 1.0489, 21.92 / 1.0489)
    assert got == pytest.approx(want, rel=1e-15)
    assert got["Kf"] * got["lf"] == pytest.approx(got["Kr"] * got["lr"], rel=1e-15)  # neutral steer


@pytest.mark.parametrize("bad, message", [
    (0, "CommonRoad vehicle 0 is unknown; accepted 1 or 'ford-escort'"),
    (4, "CommonRoad vehicle 4 is unknown"),
    (True, "CommonRoad vehicle True is unknown"),
    ("tank", "CommonRoad vehicle 'tank' is unknown"),
    (SimpleNamespace(m=1.0, a=1.0, b=1.0, mu=1.0, C_Sf=1.0, C_Sr=1.0), "object has no 'I_z'"),
    (SimpleNamespace(m=1.0, I_z=1.0, a=1.0, b=1.0), "object has no 'tire.p_dy1'"),
    (SimpleNamespace(m=float("nan"), I_z=1.0, a=1.0, b=1.0, mu=1.0, C_Sf=1.0, C_Sr=1.0), "m = nan is not finite"),
    (SimpleNamespace(m="heavy", I_z=1.0, a=1.0, b=1.0, mu=1.0, C_Sf=1.0, C_Sr=1.0), "m = 'heavy' is not a number"),
    (SimpleNamespace(m=1.0, I_z=1.0, a=1.0, b=1.0, mu=1.0, C_Sf=-1.0, C_Sr=1.0), "give Kf = -"),
    (SimpleNamespace(m=1.0, I_z=1.0, a=1.0, b=1.0, tire=SimpleNamespace(p_dy1=0.0, p_ky1=-1.0)), "p_dy1 = 0.0"),
], ids=["zero", "truck", "bool", "name", "no-I_z", "no-tyre", "nan", "text", "negative-C_Sf", "no-friction"])
def test_importer_refuses_in_one_line(bad, message):
    with pytest.raises(ValueError) as exc:
        from_commonroad(bad)
    assert message in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("name, k", [("ford-escort", 1), ("BMW-320i", 2), ("vw-vanagon-commonroad", 3), (2, 2)])
def test_vehicle_names(name, k):
    assert vehicle_id(name) == k


def test_importer_without_the_package_names_the_extra(monkeypatch):
    # a None entry in sys.modules makes the import fail as if the package were not installed
    monkeypatch.setitem(sys.modules, "vehiclemodels", None)
    monkeypatch.setitem(sys.modules, "vehiclemodels.parameters_vehicle2", None)
    with pytest.raises(ImportError, match=r' -m pip install "commonroad-vehicle-models>=3\.0"`$'):
        from_commonroad("bmw-320i")


def test_preset_toml_reads_back_whatever_its_text_holds(monkeypatch):
    nasty = 'v1 "quoted" C:\\path\\n\\" and\na newline, a tab\t, a bell\x07, a DEL\x7f, \u00e9'
    values = {"m": 1225.8878467253344, "I": 1538.85, "Kf": 0.1 + 0.2, "Kr": 4.8e4, "lf": 0.88392, "lr": 1.50876}
    monkeypatch.setattr(commonroad, "package_version", lambda: nasty)
    monkeypatch.setattr(commonroad, "from_commonroad", lambda k: dict(values))
    text = preset_toml(2)
    assert text.startswith("[bmw-320i-commonroad]\n") and text.count("\n") == 9  # one line a key
    table = tomllib.loads(text)["bmw-320i-commonroad"]
    assert f"{commonroad.PACKAGE} {nasty}, vehiclemodels.parameters_vehicle2()" in table["source"]
    assert {name: table[name] for name in values} == values  # floats exactly
    assert list(table) == ["description", "source", *values]


# ---- with the package -----------------------------------------------------------------------------

@pytest.mark.parametrize("k", PRESETS, ids=IDS)
def test_preset_values_are_the_importers(vehiclemodels, k):
    preset = load_presets()[PRESETS[k]]
    mapped = from_commonroad(k)
    assert {name: preset[name] for name in mapped} == mapped  # exactly: written with repr
    text = resources.files("fwsens").joinpath("data", "presets.toml").read_text()
    assert preset_toml(k) in text, f"presets.toml is out of date for vehicle {k}: paste preset_toml({k})"


def _st(vehiclemodels, k):
    from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

    p = getattr(import_module(f"vehiclemodels.parameters_vehicle{k}"), f"parameters_vehicle{k}")()
    # inputs: steering velocity 0 and longitudinal acceleration 0, so delta and v stay constant, the
    # load-transfer terms (u[1] h) vanish and the yaw-rate and side-slip equations are linear in (r, beta, delta)
    return p, lambda t, x: vehicle_dynamics_st(x, [0.0, 0.0], p)


@pytest.mark.parametrize("speed_kmh", [30.0, 80.0, 150.0])
@pytest.mark.parametrize("k", PRESETS, ids=IDS)
def test_vector_fields_agree_to_rounding(vehiclemodels, model, k, speed_kmh):
    """CommonRoad's (beta', r') at arbitrary states equals A z + B delta of bicycle_fws with the preset."""
    p, f = _st(vehiclemodels, k)
    b = preset_values(PRESETS[k], model.parameter_names)
    assert from_commonroad(p) == b  # the importer on the very object vehicle_dynamics_st reads
    lin = from_model(model, b, speed_kmh)
    rng = np.random.default_rng(k)
    for beta, r, delta in rng.uniform(-0.05, 0.05, size=(5, 3)):
        x = [3.0, -2.0, delta, speed_kmh / 3.6, 0.4, r, beta]
        d = f(0.0, x)
        want = lin.A @ [beta, r] + lin.B[:, 0] * delta
        terms = np.abs(lin.A) @ np.abs([beta, r]) + np.abs(lin.B[:, 0] * delta)  # the size of what is summed
        assert abs(d[6] - want[0]) <= 1e-14 * terms[0] and abs(d[5] - want[1]) <= 1e-14 * terms[1]


RTOL = 1e-12


@pytest.mark.parametrize("k", PRESETS, ids=IDS)
def test_single_track_model_agrees_with_bicycle_fws(vehiclemodels, model, k):
    """CommonRoad's vehicle_dynamics_st integrated by Radau agrees with the exact backend to the integrator's tolerance.

    At constant speed (80 km/h, u = [0, 0]) and a constant front wheel angle the side-slip and yaw-rate
    equations of vehicle_dynamics_st are exactly linear (its only nonlinear terms, in x and y, do not feed
    back; the steering/acceleration constraints and the kinematic switch below 0.1 m/s stay inactive), so
    any difference is the integrator's error: Radau controls the local error to atol + rtol |y|, and for
    this stable system the global error stays of the order of rtol max|y| (measured 0.16-0.37 rtol); the
    bound is 2 rtol max|y| per state. The exact backend's own error is rounding (~1e-16 relative). The
    difference shrinks in proportion to rtol (a model mismatch would stay).
    """
    from scipy.integrate import solve_ivp

    p, f = _st(vehiclemodels, k)
    b = preset_values(PRESETS[k], model.parameter_names)
    assert from_commonroad(p) == b
    t = np.linspace(0.0, 3.0, 301)
    ref = fwsens.simulate(model, b, speed_kmh=80, steer=Tabulated([0.0], [DELTA]), t=t, method="exact").states
    x0 = [0.0, 0.0, DELTA, 80 / 3.6, 0.0, 0.0, 0.0]
    errors = {}
    for rtol in (RTOL, 100 * RTOL):
        sol = solve_ivp(f, (0.0, 3.0), x0, method="Radau", t_eval=t, rtol=rtol, atol=1e-15)
        assert sol.success, sol.message
        assert np.all(sol.y[2] == DELTA) and np.all(sol.y[3] == 80 / 3.6)  # constraints inactive
        # relative to each state's peak: beta (state 0 of fwsens) is x7, r is x6
        errors[rtol] = np.array([np.max(np.abs(sol.y[6] - ref[:, 0])) / np.max(np.abs(ref[:, 0])),
                                 np.max(np.abs(sol.y[5] - ref[:, 1])) / np.max(np.abs(ref[:, 1]))])
    assert np.all(errors[RTOL] <= 2 * RTOL), errors[RTOL] / RTOL
    assert np.all(errors[100 * RTOL] > 10 * errors[RTOL]), errors
