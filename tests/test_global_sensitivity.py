"""Global indices and uncertainty propagation against independent computations (DDM, Monte Carlo)."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens import global_sensitivity as gs
from fwsens.maneuvers import StepSteer

pytest.importorskip("SALib")
STEER = StepSteer()


def test_first_order_propagation_matches_monte_carlo(model, nominal):
    sigma = 0.01 * nominal  # 1% standard deviation on every design variable, independent normals
    p = gs.propagate(model, None, dict(zip(model.parameter_names, sigma)), speed_kmh=80, steer=STEER)
    rng = np.random.default_rng(1)
    N = 20000
    P = nominal + rng.standard_normal((N, 6)) * sigma
    mc = fwsens.simulate_batch(model, P, 80, STEER, 3.0).states.std(axis=0, ddof=1)
    k = slice(50, None)  # away from t = 0, where both are ~0
    # MC error of a std estimate: 1/sqrt(2N) = 0.5%; first-order truncation: O(sigma) = O(1%)
    assert np.abs(mc[k] / p.std[k] - 1).max() < 0.03
    np.testing.assert_allclose(p.contributions.sum(axis=2), p.std**2, rtol=1e-12)


def test_sobol_first_order_matches_the_linearised_model(model, nominal):
    """For +-2% ranges the response is nearly linear: S1_j = a_j^2 var_j / sum_k a_k^2 var_k with a = DDM."""
    prob = gs.problem(model, spread=0.02)
    idx = gs.sobol(model, prob, speed_kmh=80, steer=STEER, quantity="r_final", n_base=2048)
    assert idx.evaluations == 2048 * (2 * 6 + 2)
    a = fwsens.simulate(model, speed_kmh=80, steer=STEER, method="exact").sensitivities[-1, 1, :]
    var = (np.diff(np.array(prob["bounds"]), axis=1)[:, 0]) ** 2 / 12  # uniform
    pred = a**2 * var / np.sum(a**2 * var)
    S1, conf = idx.values["S1"], idx.values["S1_conf"]
    assert np.all(np.abs(S1 - pred) < 3 * conf + 0.01), (S1, pred, conf)
    assert np.all(np.abs(idx.values["ST"] - pred) < 3 * idx.values["ST_conf"] + 0.01)


def test_morris_ranks_like_the_normalised_ddm(model, nominal):
    prob = gs.problem(model, spread=0.05)
    idx = gs.morris(model, prob, speed_kmh=80, steer=STEER, quantity="r_final", trajectories=100)
    ddm = np.abs(0.05 * nominal * fwsens.simulate(model, speed_kmh=80, steer=STEER,
                                                   method="exact").sensitivities[-1, 1, :])
    order = list(np.argsort(-idx.values["mu_star"]))
    assert order[:4] == list(np.argsort(-ddm))[:4]


@pytest.mark.parametrize("kwargs, match", [
    ({"spread": 1.5}, "spread = 1.5 is out of range"),
    ({"names": ["mass"]}, "unknown design variable"),
    ({"bounds": {"m": (10.0, 5.0)}}, "accepted lower < upper"),
    ({"bounds": {"m": (-10.0, 5.0)}}, r"params\['m'\] = -10.0 is out of range"),
])
def test_problem_bad_input(model, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gs.problem(model, **kwargs)


@pytest.fixture(scope="module")
def nonlinear():
    return fwsens.load_model("bicycle_nonlinear")


NL_NAMES = ["Kf", "mu_f", "mu_r"]


def test_nonlinear_quantities_are_the_single_cvodes_solves(nonlinear):
    # method "auto" takes the nonlinear model to the CVODES batch in C: each value is its vehicle's own solve
    prob = gs.problem(nonlinear, spread=0.1, names=NL_NAMES)
    X = np.array(prob["bounds"]).mean(axis=1) * np.array([[0.95, 1.0, 1.05], [1.05, 0.95, 1.0]])
    Y = gs._evaluate(nonlinear, prob, X, 80.0, STEER, 3.0, "r_final", None)
    for i in range(len(X)):
        params = dict(zip(NL_NAMES, X[i]))
        r = fwsens.simulate(nonlinear, params, speed_kmh=80, steer=STEER, method="cvodes").states[-1, 1]
        assert Y[i] == r


def test_sobol_and_morris_on_the_nonlinear_model_match_its_linearisation(nonlinear):
    """+-2% ranges: S1_j = a_j^2 var_j / sum_k a_k^2 var_k with a = the DDM sensitivities of cvodes."""
    prob = gs.problem(nonlinear, spread=0.02, names=NL_NAMES)
    s = gs.sobol(nonlinear, prob, speed_kmh=80, steer=STEER, quantity="r_final", n_base=256)
    assert s.evaluations == 256 * (2 * 3 + 2)
    res = fwsens.simulate(nonlinear, speed_kmh=80, steer=STEER, method="cvodes")
    a = np.array([res.sensitivity("r", n)[-1] for n in NL_NAMES])
    var = (np.diff(np.array(prob["bounds"]), axis=1)[:, 0]) ** 2 / 12
    pred = a**2 * var / np.sum(a**2 * var)
    for key in ("S1", "ST"):
        assert np.all(np.abs(s.values[key] - pred) < 3 * s.values[key + "_conf"] + 0.01), (key, s.values, pred)
    m = gs.morris(nonlinear, prob, speed_kmh=80, steer=STEER, quantity="r_final", trajectories=20)
    assert m.evaluations == 20 * (3 + 1)
    # at 4 deg and 80 km/h the tyres saturate: friction, not the cornering stiffness, sets the final yaw rate
    assert np.argmin(pred) == np.argmin(s.values["ST"]) == np.argmin(m.values["mu_star"]) == 0


def test_exact_on_the_nonlinear_model_is_refused(nonlinear):
    prob = gs.problem(nonlinear, names=NL_NAMES)
    with pytest.raises(ValueError, match="method 'exact': model bicycle_nonlinear is nonlinear"):
        gs.sobol(nonlinear, prob, speed_kmh=80, steer=STEER, n_base=2, method="exact")


def test_propagate_on_the_nonlinear_model(nonlinear):
    p = gs.propagate(nonlinear, None, {"mu_f": 0.05}, speed_kmh=80, steer=STEER)
    res = fwsens.simulate(nonlinear, speed_kmh=80, steer=STEER, method="cvodes")
    np.testing.assert_array_equal(p.std[:, 1], np.abs(res.sensitivity("r", "mu_f")) * 0.05)
