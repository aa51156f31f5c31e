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
