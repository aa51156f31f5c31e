"""Global indices and uncertainty propagation against independent computations (DDM, Monte Carlo)."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.analysis import global_sensitivity as gs
from fwsens.analysis.validity import outputs
from fwsens.model.inputs import StepSteer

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
    Y = gs._evaluate(nonlinear, prob, X, 80.0, STEER, 3.0, "r_final", None, "auto", "fail", 1, "test", "sample").Y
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


# ---- unstable samples (issue 15.3) ------------------------------------------------------------------

WIDE = 0.3  # +-30 %: about 2 % of the vehicles are beyond their critical speed at 80 km/h


def _independent_unstable_count(model, prob, X):
    """Samples with an eigenvalue of A (the public Model.A) in the closed right half plane."""
    b0 = np.array([model.nominal[n] for n in model.parameter_names])
    count = 0
    for row in X:
        b = b0.copy()
        for k, n in enumerate(prob["names"]):
            b[model.parameter_names.index(n)] = row[k]
        count += np.linalg.eigvals(model.A(b, speed_kmh=80)).real.max() >= 0
    return int(count)


def test_unstable_samples_fail_by_default_with_the_count(model):
    from SALib.sample import sobol as sample

    prob = gs.problem(model, spread=WIDE)
    X = sample.sample(prob, 128, calc_second_order=True, seed=0)
    want = _independent_unstable_count(model, prob, X)
    assert want > 0
    with pytest.raises(ValueError) as err:
        gs.sobol(model, prob, speed_kmh=80, steer=STEER, n_base=128)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"sobol: {want} of {len(X)} samples")
    assert "unstable='exclude'" in msg and "unstable='keep'" in msg


@pytest.mark.parametrize("how", ["sobol", "morris"])
def test_exclude_leaves_out_whole_units_and_counts_them(model, how):
    prob = gs.problem(model, spread=WIDE)
    d = prob["num_vars"]
    if how == "sobol":
        res = gs.sobol(model, prob, speed_kmh=80, steer=STEER, n_base=128, unstable="exclude")
        total, unit = 128 * (2 * d + 2), 2 * d + 2
    else:
        res = gs.morris(model, prob, speed_kmh=80, steer=STEER, trajectories=60, unstable="exclude")
        total, unit = 60 * (d + 1), d + 1
    assert res.unstable > 0 and res.excluded >= res.unstable and res.excluded % unit == 0
    assert res.evaluations == total - res.excluded
    assert all(np.all(np.isfinite(v)) for v in res.values.values())
    assert f"{res.unstable} unstable samples ({res.excluded} excluded)" in repr(res)


def test_keep_solves_every_sample_and_says_so(model):
    prob = gs.problem(model, spread=WIDE)
    res = gs.sobol(model, prob, speed_kmh=80, steer=STEER, n_base=64, unstable="keep")
    assert res.evaluations == 64 * (2 * prob["num_vars"] + 2) and res.unstable > 0 and res.excluded == 0
    assert "(kept)" in repr(res)


def test_a_stable_design_is_the_same_under_every_policy(model):
    prob = gs.problem(model, spread=0.1)
    runs = [gs.sobol(model, prob, speed_kmh=80, steer=STEER, n_base=64, unstable=u) for u in gs.UNSTABLE]
    assert all(r.unstable == 0 and r.excluded == 0 for r in runs)
    for r in runs[1:]:
        for k in ("S1", "ST"):  # (SALib's bootstrap confidences are not reproducible even with its seed)
            np.testing.assert_array_equal(r.values[k], runs[0].values[k])


def test_unknown_policy_is_one_clear_line(model):
    with pytest.raises(ValueError, match=r"^unstable = 'drop'.*accepted"):
        gs.sobol(model, gs.problem(model), speed_kmh=80, steer=STEER, n_base=8, unstable="drop")


def test_problem_groups_are_refused(model):
    prob = dict(gs.problem(model), groups=["a", "a", "b", "b", "c", "c"])
    with pytest.raises(ValueError, match=r"^sobol: problem 'groups' are not supported"):
        gs.sobol(model, prob, speed_kmh=80, steer=STEER, n_base=8)


def test_any_state_or_output_by_name_or_a_callable_against_single_solves():
    """The quantity of the indices, for a state (alpha_f of the transient model, its third state), an output (a_y)
    and a time, equals what single solves give; a callable is taken as it is."""

    model = fwsens.load_model("bicycle_transient")
    rng = np.random.default_rng(3)
    b0 = model.params_vector(None)
    P = b0 * rng.uniform(0.95, 1.05, (4, model.n_b))
    steer = StepSteer(20, 16)  # inside what the transient model's tyres take
    batch = fwsens.simulate_batch(model, P, 60.0, steer, 2.0, n_out=201)
    singles = [fwsens.simulate(model, p, speed_kmh=60.0, steer=steer, t=np.linspace(0, 2, 201)) for p in P]
    k = model.state_names.index("alpha_f")
    cases = {
        "alpha_f_peak": [s.states[np.argmax(np.abs(s.states[:, k])), k] for s in singles],
        "r_final": [s.states[-1, model.state_names.index("r")] for s in singles],
        "a_y_rms": [np.sqrt(np.trapezoid(outputs(s).values[:, 2] ** 2, s.t) / 2.0) for s in singles],
        "beta@0.73": [np.interp(0.73, s.t, s.states[:, 0]) for s in singles],
    }
    for name, want in cases.items():
        label, f = gs.quantity_function(model, name, steer)
        assert label == name
        np.testing.assert_allclose(f(batch), want, rtol=1e-9, err_msg=name)
    label, f = gs.quantity_function(model, lambda b: b.states[:, -1, 2] * 2, steer)
    np.testing.assert_allclose(f(batch), [2 * s.states[-1, 2] for s in singles], rtol=1e-9)
    for bad, message in (("phi_peak", "name one of beta, r, alpha_f, alpha_r, slip_f"),
                         ("r_median", "accepted '<name>_<final|peak|rms>'"), ("r@soon", "'soon' is not a time"),
                         (3, "or a callable of a BatchResult")):
        with pytest.raises(ValueError, match=message):
            gs.quantity_function(model, bad, STEER)
    with pytest.raises(ValueError, match="returned shape"):
        gs.quantity_function(model, lambda b: b.states[:, -1], STEER)[1](batch)
    with pytest.raises(ValueError, match="outside the run"):
        gs.quantity_function(model, "r@9", STEER)[1](batch)


def test_sobol_of_a_state_that_is_not_column_one():
    """The historic names mean the state so named: r_final of a model whose r is not its second state."""
    model = fwsens.load_model("bicycle_transient")
    prob = gs.problem(model, spread=0.05)
    a = gs.sobol(model, prob, speed_kmh=60, steer=StepSteer(20, 16), t=2.0, quantity="alpha_r_final", n_base=64)
    assert a.quantity == "alpha_r_final" and a.evaluations == 64 * (2 * model.n_b + 2)
    assert np.isfinite(a.values["S1"]).all()


def test_without_salib_one_line_names_the_command(monkeypatch):
    """A wheel installed without the [global] extra: the command that installs SALib, not a traceback."""
    import importlib.util

    from fwsens.errors import MissingDependencyError

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "SALib" else real(name, *a))
    model = fwsens.load_model("bicycle_fws")
    prob = gs.problem(model)
    for run in (gs.sobol, gs.morris):
        with pytest.raises(MissingDependencyError, match=r'global sensitivity \(Sobol, Morris\) needs SALib \(not '
                                                         r'installed\); install it with '
                                                         r'`\S+ -m pip install "SALib>=1\.4"`'):
            run(model, prob, speed_kmh=80, steer=StepSteer(), n_base=8) if run is gs.sobol else \
                run(model, prob, speed_kmh=80, steer=StepSteer())
    assert issubclass(MissingDependencyError, ImportError)


def test_the_default_ranges_of_a_negative_nominal_are_ordered():
    """nominal (1 +- spread) turned a negative nominal's range around (E_f = -0.5 gave (-0.45, -0.55), refused):
    every shipped model's default problem is valid."""
    for name in fwsens.available_models():
        model = fwsens.load_model(name)
        prob = gs.problem(model, spread=0.1)
        for n, (lo, hi) in zip(prob["names"], prob["bounds"]):
            nominal = model.nominal[n]
            assert lo < nominal < hi and hi - lo == pytest.approx(0.2 * abs(nominal)), (name, n)
    prob = gs.problem(fwsens.load_model("bicycle_nonlinear"), spread=0.1)
    assert prob["bounds"][prob["names"].index("E_f")] == pytest.approx([-0.55, -0.45])
