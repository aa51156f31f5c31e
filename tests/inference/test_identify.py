"""Identification from test data (fwsens.identify): the DDM Jacobian, estimates and their intervals, coverage,
work budget, identifiability in words, estimated noise, profiles, experiment design and argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special, stats

import fwsens
from fwsens.inference import identify as ID
from fwsens.inference import measurements as M
from fwsens.model.inputs import StepSteer

STEP = StepSteer(steering_wheel_deg=40, ratio=16, rate_deg_s=200)
NOISE = {"r": 0.002, "a_y": 0.05}  # rad/s, m/s^2: a good gyro and accelerometer
TRUTH = {"I": 2200.0, "Kf": 42000.0, "Kr": 31000.0, "lf": 1.05, "lr": 1.62}  # m stays nominal (1300 kg)
SIX = ["m", "I", "Kf", "Kr", "lf", "lr"]
Z95 = stats.norm.ppf(0.975)


def planned(speed: float, noise: dict[str, float] = NOISE, *, t_end: float = 3.0, rate: float = 50.0,
            steer=STEP) -> M.Experiment:
    return M.Experiment.planned(speed, steer, t_end=t_end, sample_rate_hz=rate, noise=noise)


TWO_SPEEDS = [planned(60), planned(100)]


@pytest.fixture(scope="module")
def model() -> fwsens.Model:
    return fwsens.load_model("bicycle_fws")


@pytest.fixture(scope="module")
def fit(model) -> ID.Identification:
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=3)
    return ID.identify(model, runs, free=list(TRUTH))


# ---- (1) the fit's Jacobian is the derivative of its residuals ------------------------------------------------

def _fd_errors(fun, jac, b0: np.ndarray, h: float) -> np.ndarray:
    """Per free variable: max |Richardson central difference - DDM| / max |DDM| over the residual vector.

    Central differences of relative step h and 2h combined as (4 D(h) - D(2h)) / 3 cancel the h^2 truncation
    term, leaving O(h^4) (negligible at these steps) plus the solver's error amplified by about 1/h."""
    J = jac(b0)
    out = []
    for j in range(len(b0)):
        def central(step: float, j: int = j) -> np.ndarray:
            d = np.zeros_like(b0)
            d[j] = step * b0[j]
            return (fun(b0 + d) - fun(b0 - d)) / (2 * d[j])

        fd = (4 * central(h) - central(2 * h)) / 3
        out.append(np.abs(fd - J[:, j]).max() / np.abs(J[:, j]).max())
    return np.array(out)


@pytest.mark.parametrize("channels", [{"beta": 0.001, "r": 0.002}, {"a_y": 0.05}], ids=["states", "a_y"])
def test_jacobian_equals_finite_differences_linear(model, channels):
    runs = M.synthesize(model, TRUTH, [planned(60, channels), planned(100, channels)], seed=1)
    fun, jac, b0 = ID.residual_function(model, runs, free=SIX, params=TRUTH)
    # the exact backend is accurate to ~1e-13 relative (matrix exponentials in double precision), so the
    # differences carry ~1e-13 / h of rounding; h = 1e-4 keeps that at 1e-9 and the h^4 term at 1e-16
    h, accuracy = 1e-4, 1e-13
    err = _fd_errors(fun, jac, b0, h)
    assert err.max() < 10 * accuracy / h, dict(zip(SIX, err))


NONLINEAR_FREE = ["m", "I", "Kf", "Kr", "lf", "mu_f", "C_r", "E_f"]


@pytest.mark.parametrize("channels", [{"beta": 0.001, "r": 0.002}, {"a_y": 0.05, "sideslip": 0.001}],
                         ids=["states", "outputs"])
def test_jacobian_equals_finite_differences_nonlinear(channels):
    nonlinear = fwsens.load_model("bicycle_nonlinear")
    # 60 deg at the wheel at 80 km/h: ~0.6 g, where the tyres' Magic Formula curvature matters
    steer = StepSteer(steering_wheel_deg=60, ratio=16, rate_deg_s=300)
    runs = M.synthesize(nonlinear, None, [planned(80, channels, steer=steer)], seed=1, method="cvodes")
    rtol = 1e-10
    fun, jac, b0 = ID.residual_function(nonlinear, runs, free=NONLINEAR_FREE, method="cvodes", rtol=rtol,
                                        atol=1e-12)
    # a plain central difference balances its truncation h^2 against the solver's rtol / h at h = rtol^(1/3);
    # with the h^2 term removed (Richardson) what remains is the solver's error: ~rtol / h from the
    # differenced solutions plus the DDM sensitivities' own ~rtol; allowed 10x that
    h = rtol ** (1 / 3)
    err = _fd_errors(fun, jac, b0, h)
    assert err.max() < 10 * (rtol / h + rtol), dict(zip(NONLINEAR_FREE, err))


# ---- (2) one seeded dataset ---------------------------------------------------------------------------------------

def test_fit_recovers_truth_within_intervals(fit):
    assert fit.success and not fit.noise_estimated
    for n in TRUTH:
        # a 95 % Wald interval with known noise is estimate +- z se
        assert fit.ci_lower[n] == pytest.approx(fit.estimates[n] - Z95 * fit.std_errors[n], rel=1e-12)
        assert fit.ci_upper[n] == pytest.approx(fit.estimates[n] + Z95 * fit.std_errors[n], rel=1e-12)
        # within the 95 % interval for this seed
        assert fit.ci_lower[n] < TRUTH[n] < fit.ci_upper[n], n
        # the data determine every variable to better than 3 % (an overly wide interval would also "cover")
        assert fit.std_errors[n] < 0.03 * TRUTH[n], n
    # chi2 of dof degrees of freedom: reduced chi2 has standard deviation sqrt(2 / dof) (0.058 here)
    assert fit.dof == 2 * 2 * 151 - 5
    assert abs(fit.reduced_chi2 - 1) < 4 * math.sqrt(2 / fit.dof)
    for ch in fit.channels:  # every channel's residuals look like its noise
        assert ch.sigma == NOISE[ch.channel] and not ch.sigma_estimated
        assert abs(ch.normalized_rms - 1) < 4 / math.sqrt(2 * ch.n)
        assert abs(ch.mean) < 4 * ch.sigma / math.sqrt(ch.n)


def test_fit_result_is_consistent(fit):
    # chi2 recomputed from the predicted channels and the data
    chi2 = sum(float(np.sum(((p[c] - run.channels[c]) / run.noise[c]) ** 2))
               for run, p in zip(fit.runs, fit.predicted) for c in run.channel_names)
    assert fit.chi2 == pytest.approx(chi2, rel=1e-12)
    se = np.sqrt(np.diag(fit.covariance))
    np.testing.assert_allclose(se, [fit.std_errors[n] for n in fit.free], rtol=1e-12)
    np.testing.assert_allclose(np.diag(fit.correlation), 1.0, rtol=1e-12)
    assert np.all(np.abs(fit.correlation) <= 1 + 1e-12)
    assert fit.params["m"] == 1300.0 and all(fit.params[n] == fit.estimates[n] for n in TRUTH)
    # the covariance is the inverse Fisher information at the estimate: identifiability after the fit agrees
    rel = {n: fit.std_errors[n] / abs(fit.estimates[n]) for n in fit.free}
    assert fit.after.relative_se == pytest.approx(rel, rel=1e-8)
    table = fit.table()
    assert list(table["parameter"]) == list(TRUTH) and np.all(table["ci_lower"] < table["ci_upper"])


# ---- (3) coverage ------------------------------------------------------------------------------------------------

def test_wald_coverage_small_study(model):
    """40 seeded datasets x 5 variables = 200 intervals, each covering with probability 0.95 if the covariance
    is right. Were they independent, the count would be Binomial(200, 0.95): mean 190, sd 3.08; the intervals
    of one dataset are correlated (Kf, Kr, lf, lr are), which makes the count more variable, so the accepted
    range is wide on the side of that spread: [176, 199] = [-4.5, +2.9] binomial sd (under independence
    P(count >= 200) = 0.95^200 = 3.5e-5 and P(count < 176) < 1e-5). A covariance off by 1.4x in the standard
    errors (coverage 0.83 or 0.9995 per interval) falls outside with high probability."""
    covered = []
    for seed in range(40):
        runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=1000 + seed)
        fit = ID.identify(model, runs, free=list(TRUTH))
        covered.append([fit.ci_lower[n] <= TRUTH[n] <= fit.ci_upper[n] for n in TRUTH])
    count = int(np.sum(covered))
    assert 176 <= count <= 199, (count, np.mean(covered, axis=0))


# ---- (4) work budget ---------------------------------------------------------------------------------------------

def test_ddm_jacobian_needs_fewer_solves_than_fd(model):
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=5)
    ddm = ID.identify(model, runs, free=list(TRUTH), jacobian="ddm")
    fd = ID.identify(model, runs, free=list(TRUTH), jacobian="fd")
    assert ddm.start == fd.start and ddm.success and fd.success
    # one DDM solve gives the residuals and all 5 columns; "2-point" needs 5 more solves per Jacobian (per run)
    assert ddm.solves < fd.solves
    assert fd.solves >= fd.njev * len(TRUTH) * len(runs)
    # the same minimum: a 2-point Jacobian (error ~ sqrt(eps) ~ 1e-8 relative) moves the stationary point by
    # ~1e-8 ||r|| / ||J|| standard errors, far below 1e-4 of a standard error
    for n in TRUTH:
        assert abs(ddm.estimates[n] - fd.estimates[n]) < 1e-4 * ddm.std_errors[n], n
        assert fd.std_errors[n] == pytest.approx(ddm.std_errors[n], rel=1e-6)


# ---- (5) identifiability ------------------------------------------------------------------------------------------

def test_six_free_have_one_scale_direction(model):
    one = [planned(80, {"beta": 0.001, "r": 0.002})]
    idf = ID.identifiability(model, one, free=SIX)
    assert not idf.identifiable and idf.rank == 5
    d, = idf.unidentifiable
    assert d.structural and set(d.involved()) == {"m", "I", "Kf", "Kr"}
    assert d.common_factor()
    # equal relative weights 1/2 on m, I, Kf, Kr (a unit vector of four equal parts), none on lf, lr
    for n in ("m", "I", "Kf", "Kr"):
        assert d.weights[n] == pytest.approx(0.5, abs=1e-6)
    assert abs(d.weights["lf"]) < 1e-6 and abs(d.weights["lr"]) < 1e-6
    # scaling all four by 1 % changes no signal: the probe solves the model again
    assert d.signal_change is not None and d.signal_change < 1e-8
    text = idf.describe()
    assert text.startswith("1 direction cannot be determined")
    assert "m, I, Kf and Kr scaled together by one factor" in text
    assert "only their ratios (I/m, Kf/m, Kr/m)" in text and "Fix one of m, I, Kf or Kr" in text
    assert idf.fixable() == ["m", "I", "Kf", "Kr"]
    assert idf.relative_se["m"] == math.inf
    # its singular value is at the rounding level of the largest, others far above the threshold
    s = idf.singular_values
    assert s[-1] < ID.STRUCTURAL * s[0] and s[-2] > 1e3 * ID.STRUCTURAL * s[0]


def test_fitting_six_free_is_refused_and_fixing_m_works(model):
    runs = M.synthesize(model, TRUTH, [planned(80, {"beta": 0.001, "r": 0.002})], seed=2)
    with pytest.raises(ID.Unidentifiable) as err:
        ID.identify(model, runs, free=SIX)
    msg = str(err.value)
    assert "m, I, Kf and Kr scaled together" in msg and "Fix one of m, I, Kf or Kr" in msg
    assert "leave it out of free" in msg
    fit = ID.identify(model, runs, free=SIX, fixed=["m"])
    assert fit.free == tuple(TRUTH) and fit.success
    for n in TRUTH:
        assert abs(fit.estimates[n] - TRUTH[n]) < 4 * fit.std_errors[n], n


@pytest.mark.parametrize("experiment", [
    [planned(80, {"beta": 0.001, "r": 0.002})],
    [planned(60, {"r": 0.002, "a_y": 0.05}), planned(100, {"r": 0.002, "a_y": 0.05})],
], ids=["beta+r one speed", "r+a_y two speeds"])
def test_m_fixed_everything_identifiable(model, experiment):
    idf = ID.identifiability(model, experiment, free=list(TRUTH))
    assert idf.identifiable and idf.rank == 5 and idf.unidentifiable == ()
    assert idf.describe().startswith("every free design variable (I, Kf, Kr, lf, lr) is identifiable")
    assert all(0 < v < ID.POOR / 1.96 for v in idf.relative_se.values())
    # relative_se is the square root of the inverse information's diagonal
    np.testing.assert_allclose(list(idf.relative_se.values()), np.sqrt(np.diag(np.linalg.inv(idf.fim))), rtol=1e-10)


def test_yaw_rate_alone_at_one_speed_leaves_one_more_direction(model):
    # r / delta has 4 coefficients (2 numerator, 2 denominator) for 5 free variables
    idf = ID.identifiability(model, [planned(80, {"r": 0.002})], free=list(TRUTH))
    assert idf.rank == 4
    d, = idf.unidentifiable
    assert d.structural and not d.common_factor()
    assert set(d.involved()) == set(TRUTH)
    assert "changing I, Kf, Kr, lf and lr in the proportion" in idf.describe()
    # a second speed sees it
    assert ID.identifiability(model, [planned(80, {"r": 0.002}), planned(120, {"r": 0.002})],
                              free=list(TRUTH)).identifiable


def test_unidentifiable_direction_leaves_signals_unchanged(model):
    """The reported r-only direction, stepped by 1 %, changes r by a second-order amount only."""
    e = planned(80, {"r": 0.002})
    d, = ID.identifiability(model, [e], free=list(TRUTH)).unidentifiable
    w = np.array([d.weights[n] for n in TRUTH])
    b0 = np.array([1300.0, 2100.0, 40000.0, 30000.0, 1.01, 1.65])
    values = {}
    for eps in (0.0, 0.01, 0.02):
        b = b0.copy()
        b[1:] *= 1 + eps * w
        values[eps] = M.predict(model, b, e)[0]["r"]
    # first order vanishes: the change at 2 % is ~4x the change at 1 % (quadratic), not 2x (linear)
    c1 = np.abs(values[0.01] - values[0.0]).max()
    c2 = np.abs(values[0.02] - values[0.0]).max()
    assert c2 / c1 == pytest.approx(4, rel=0.1)
    # while a generic direction of the same size changes r to first order, by far more
    b = b0.copy()
    b[2] *= 1.01
    assert np.abs(M.predict(model, b, e)[0]["r"] - values[0.0]).max() > 20 * c1


# ---- (6) estimated noise --------------------------------------------------------------------------------------------

def test_noise_estimated_with_student_t(model):
    plan = [planned(60, rate=100, t_end=5.0), planned(100, rate=100, t_end=5.0)]
    runs = [r.with_noise({"r": None, "a_y": None}) for r in M.synthesize(model, TRUTH, plan, seed=9)]
    assert all(s is None for r in runs for s in r.noise.values())
    fit = ID.identify(model, runs, free=list(TRUTH))
    assert fit.noise_estimated
    for ch in fit.channels:
        # 501 samples: the relative standard error of a noise estimate is 1 / sqrt(2 n) = 3.2 %; 10 % is 3 of them
        assert ch.sigma_estimated and ch.sigma == pytest.approx(NOISE[ch.channel], rel=0.10), ch
    assert fit.reduced_chi2 == pytest.approx(1.0, abs=0.02)  # the weights carry the residual variance
    q = special.stdtrit(fit.dof, 0.975)
    assert q > Z95
    for n in TRUTH:
        assert fit.ci_upper[n] - fit.estimates[n] == pytest.approx(q * fit.std_errors[n], rel=1e-12)
        assert abs(fit.estimates[n] - TRUTH[n]) < 4 * fit.std_errors[n], n
    # the same data with the true noise levels: standard errors agree to about the noise estimates' accuracy
    known = ID.identify(model, M.synthesize(model, TRUTH, plan, seed=9), free=list(TRUTH))
    for n in TRUTH:
        assert fit.std_errors[n] == pytest.approx(known.std_errors[n], rel=0.10), n
        assert fit.estimates[n] == pytest.approx(known.estimates[n], abs=0.2 * known.std_errors[n]), n


# ---- (7) profile likelihood ------------------------------------------------------------------------------------------

def test_profile_interval_close_to_wald(model):
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=3)
    fit = ID.identify(model, runs, free=["Kf", "Kr"], params=TRUTH, profile=["Kf", "Kr"])
    for n in ("Kf", "Kr"):
        p = fit.profiles[n]
        est, se = fit.estimates[n], fit.std_errors[n]
        assert p.threshold == pytest.approx(stats.chi2.ppf(0.95, 1), rel=1e-12)
        # a linear problem's profile is the parabola ((b - est) / se)^2; its bounds from linear interpolation on
        # the profile's grid are then off the Wald bounds by the interpolation error alone: compute it
        x = (p.values - est) / se
        parabola = x ** 2
        d = p.chi2 - p.chi2.min()
        # nearly linear: the cubic term of the model in b bends the profile by ~ x^3 se / b (1 % at 4 se here)
        np.testing.assert_allclose(d, parabola, rtol=0.05, atol=1e-9)
        lo_lin = np.interp(p.threshold, parabola[: len(x) // 2 + 1][::-1], x[: len(x) // 2 + 1][::-1])
        hi_lin = np.interp(p.threshold, parabola[len(x) // 2:], x[len(x) // 2:])
        half = fit.ci_upper[n] - est
        # remaining difference: the model's curvature in b, of order the relative standard error (~0.5 %)
        tol = 0.02 * half
        assert p.lower == pytest.approx(est + lo_lin * se, abs=tol)
        assert p.upper == pytest.approx(est + hi_lin * se, abs=tol)
        assert p.lower == pytest.approx(fit.ci_lower[n], abs=0.02 * half)
        assert p.upper == pytest.approx(fit.ci_upper[n], abs=0.02 * half)


def test_profile_work_does_not_depend_on_the_start(model):
    """Regression (xfail until fixed): the refits' warm start was scaled by _scale(est) but solve() works in
    _scale(start), so every refit started from the fit's start: ~2.9x the solves from a start 30 % off."""
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=3)
    free = ["I", "Kf", "Kr", "lf", "lr"]
    work = []
    for start in (TRUTH, {"I": 2200 * 1.3, "Kf": 42000 * 0.7, "Kr": 31000 * 1.3, "lf": 1.05, "lr": 1.62}):
        plain = ID.identify(model, runs, free=free, params=start)
        profiled = ID.identify(model, runs, free=free, params=start, profile=["Kf"])
        assert profiled.estimates["Kf"] == pytest.approx(plain.estimates["Kf"], rel=1e-9)
        work.append(profiled.solves - plain.solves)
    # the profile is computed around the estimate, which both fits reach: its work should be about the same
    assert work[1] <= 1.25 * work[0], work


# ---- (8) experiment design -----------------------------------------------------------------------------------------

CANDIDATES = {
    "repeat 60 km/h": planned(60),
    "100 km/h": planned(100),
    "120 km/h": planned(120),
    "60 km/h, beta": planned(60, {"beta": 0.001}),
    "80 km/h, a_y only": planned(80, {"a_y": 0.05}),
}


@pytest.fixture(scope="module")
def current_fim(model) -> ID.Identifiability:
    idf = ID.identifiability(model, [planned(60)], free=list(TRUTH))
    assert idf.identifiable  # r and a_y at one speed see beta through a_y = V (beta' + r): finite intervals
    return idf


@pytest.mark.parametrize("criterion", ["D", "A", "target"])
def test_design_criteria_are_what_they_say(model, current_fim, criterion):
    choices = ID.design(model, list(CANDIDATES.values()), free=list(TRUTH), current=[planned(60)],
                        criterion=criterion, target="Kr" if criterion == "target" else None,
                        labels=list(CANDIDATES))
    assert sorted(c.label for c in choices) == sorted(CANDIDATES)
    assert all(a.criterion >= b.criterion for a, b in zip(choices, choices[1:]))  # best first
    for c in choices:
        # the criterion from the Fisher information of current + candidate, computed independently
        F = current_fim.fim + ID.identifiability(model, [c.candidate], free=list(TRUTH)).fim
        cov = np.linalg.inv(F)
        expected = {"D": np.linalg.slogdet(F)[1], "A": -np.trace(cov), "target": -cov[2, 2]}[criterion]
        assert c.criterion == pytest.approx(expected, rel=1e-9)
        np.testing.assert_allclose([c.half_width[n] for n in TRUTH], 1.96 * np.sqrt(np.diag(cov)), rtol=1e-9)
        # information only adds: no half width grows when a run is added
        for n in TRUTH:
            assert c.half_width[n] <= 1.96 * current_fim.relative_se[n] * (1 + 1e-12), (c.label, n)
    if criterion == "target":  # the best candidate indeed has the smallest interval of Kr
        assert choices[0].half_width["Kr"] == min(c.half_width["Kr"] for c in choices)
    if criterion == "D":
        # repeating a run doubles the information: log det grows by exactly p log 2
        rep = next(c for c in choices if c.label == "repeat 60 km/h")
        assert rep.criterion == pytest.approx(np.linalg.slogdet(current_fim.fim)[1] + 5 * math.log(2), rel=1e-9)
        # and a second speed adds what one speed cannot see: it beats the repeat
        assert next(c for c in choices if c.label == "100 km/h").criterion > rep.criterion


def test_design_from_nothing_refuses_a_blind_candidate(model):
    # without a current experiment, an r-only run at one speed leaves a direction: it cannot rank above any
    # identifying candidate, and its intervals are infinite
    choices = ID.design(model, [planned(80, {"r": 0.002}), planned(80)], free=list(TRUTH), labels=["r", "r+a_y"])
    assert [c.label for c in choices] == ["r+a_y", "r"]
    assert choices[1].criterion == -math.inf and all(h == math.inf for h in choices[1].half_width.values())
    assert all(math.isfinite(h) for h in choices[0].half_width.values())


@pytest.mark.parametrize("noise", [{"beta": 0.001, "r": 0.002}, {"r": 0.002}, {"r": 0.002, "a_y": 0.05}],
                         ids=["beta+r", "r", "r+a_y"])
@pytest.mark.parametrize("speed", [40, 80, 120])
def test_design_six_free_is_singular(model, speed, noise):
    """Six free leave the m, I, Kf, Kr scale undetermined: no candidate may get a finite criterion or interval.

    (xfail until cda718c: a log det test not consistent in scale let a singular FIM through whenever rounding
    made its determinant positive; 120 km/h r-only then raised 'math domain error'.)"""
    choice, = ID.design(model, [planned(speed, noise, rate=100)], free=SIX)
    assert choice.criterion == -math.inf and all(h == math.inf for h in choice.half_width.values())


# ---- (9) argument checks --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def runs(model) -> list[M.Run]:
    return M.synthesize(model, TRUTH, TWO_SPEEDS, seed=4)


@pytest.mark.parametrize("kwargs, text", [
    ({"free": ["I", "Kz"]}, r"free\[1\] = 'Kz': not a design variable of bicycle_fws"),
    ({"free": ["I", "I"]}, r"free\[1\] = 'I' is repeated"),
    ({"free": ["I"], "fixed": ["mass"]}, r"fixed\[0\] = 'mass'"),
    ({"free": ["I"], "fixed": ["I"]}, "nothing left to fit"),
    ({"free": ["Kf", "Kr"], "bounds": {"Kf": (-20, -10)}}, r"bounds\['Kf'\] = \[-20, -10\] is outside the range"),
    ({"free": ["Kf", "Kr"], "bounds": {"Kf": (5e4, 4e4)}}, r"bounds\['Kf'\] = \[50000, 40000\]; accepted lower <"),
    ({"free": ["Kf", "Kr"], "bounds": {"lf": (1, 2)}}, r"bounds\['lf'\]: not a free design variable"),
    ({"free": ["Kf", "Kr"], "bounds": {"Kf": (1, 2, 3)}}, r"bounds\['Kf'\] = \(1, 2, 3\); accepted \[lower, upper\]"),
    ({"free": ["Kf", "Kr"], "bounds": {"Kf": (45000, 50000)}}, r"params\['Kf'\] = 40000 \(the start\) is outside"),
    ({"free": ["Kf"], "params": {"Kf": -1.0}}, r"params\['Kf'\] = -1.0 is out of range; accepted \(0, inf\)"),
    ({"free": ["Kf"], "confidence": 1.0}, r"confidence = 1.0; accepted \[0.5, 1\)"),
    ({"free": ["Kf"], "confidence": 0.3}, r"confidence = 0.3"),
    ({"free": ["Kf"], "confidence": 95}, r"confidence = 95"),
    ({"free": ["Kf"], "jacobian": "cs"}, r"jacobian = 'cs'; accepted 'ddm' or 'fd'"),
    ({"free": ["Kf"], "profile": ["Kr"]}, r"profile\[0\] = 'Kr': not a free design variable"),
], ids=["unknown free", "repeated free", "unknown fixed", "all fixed", "bounds outside range", "bounds reversed",
        "bounds not free", "bounds three", "start outside bounds", "start outside range", "confidence 1",
        "confidence low", "confidence percent", "jacobian", "profile not free"])
def test_identify_refuses_bad_arguments(model, runs, kwargs, text):
    with pytest.raises(ValueError, match=text):
        ID.identify(model, runs, **kwargs)


def test_identify_refuses_planned_experiments_and_bad_data(model, runs):
    with pytest.raises(ValueError, match=r"data\[1\]: a planned Experiment without measurements"):
        ID.identify(model, [runs[0], TWO_SPEEDS[1]], free=["Kf"])
    with pytest.raises(ValueError, match="data: no run"):
        ID.identify(model, [], free=["Kf"])
    with pytest.raises(ValueError, match=r"data\[0\]: a dict"):
        ID.identify(model, [{"r": 1}], free=["Kf"])
    odd = M.Experiment(80.0, STEP, np.linspace(0, 1, 11), {"yaw": 0.1})
    with pytest.raises(ValueError, match=r"channel 'yaw': model bicycle_fws cannot produce it"):
        ID.identifiability(model, [odd], free=["Kf"])


@pytest.mark.parametrize("kwargs, text", [
    ({"criterion": "E"}, "criterion = 'E'; accepted 'D', 'A' or 'target'"),
    ({"criterion": "target"}, "target = None; accepted one of the free variables"),
    ({"criterion": "target", "target": "m"}, "target = 'm'"),
    ({"labels": ["one"]}, "labels: 1 for 2 candidates"),
    ({"free": ["Kf", "x"]}, r"free\[1\] = 'x'"),
])
def test_design_refuses_bad_arguments(model, kwargs, text):
    args = {"free": ["Kf", "Kr"]} | kwargs
    with pytest.raises(ValueError, match=text):
        ID.design(model, TWO_SPEEDS, **args)


# ---- (10) what a fit and an analysis say about themselves (regressions of an outside review) -------------------

def test_a_profile_that_reaches_the_physical_range_is_cut_there_not_a_crash(model):
    short = [planned(80, t_end=0.1)]  # six samples: Kr is barely determined, its profile grid would go below 0
    runs = M.synthesize(model, TRUTH, short, seed=3)
    fit = ID.identify(model, runs, free=["Kf", "Kr", "I"], params=TRUTH, profile=["Kr"])
    p = fit.profiles["Kr"]
    assert p.values.min() > 0 and np.isfinite(p.chi2).all()
    assert "reaches a bound" in p.note or "does not rise" in p.note
    assert any("leaves its physical range" in w for w in fit.warnings)  # the Wald interval does: it says so
    assert fit.ci_lower["Kr"] < 0


def test_a_planned_direction_is_checked_by_solving_again(model):
    gyro = [planned(80, {"r": 0.002})]
    found = ID.identifiability(model, gyro, free=["I", "Kf", "Kr", "lf", "lr"])
    d, = found.unidentifiable
    # re-solve by hand along the direction: the reported change is that of the predicted signals
    b = model.params_vector(None)
    idx = [model.parameter_names.index(n) for n in found.free]
    moved = b.copy()
    moved[idx] = b[idx] * np.exp(0.01 * np.array([d.weights[n] for n in found.free]))
    y0, _ = M.predict(model, b, gyro[0])
    y1, _ = M.predict(model, moved, gyro[0])
    by_hand = math.sqrt(np.mean(((y1["r"] - y0["r"]) / 0.002) ** 2))
    assert d.signal_change == pytest.approx(by_hand, rel=1e-6)
    assert 0 < d.signal_change < 1e-2 * d.reference_change  # second order: tiny against a first-order step


def test_the_scale_symmetry_is_named_even_among_several_directions(model):
    found = ID.identifiability(model, [planned(80, {"r": 0.002})], free=SIX)
    assert len(found.unidentifiable) == 2
    scale = [d for d in found.unidentifiable if d.common_factor()]
    assert len(scale) == 1 and set(scale[0].involved()) == {"m", "I", "Kf", "Kr"}
    assert scale[0].signal_change < 1e-10
    fix = found.suggested_fix()
    assert len(fix) == 2
    rest = [n for n in SIX if n not in fix]
    assert ID.identifiability(model, [planned(80, {"r": 0.002})], free=rest,
                              params=dict(zip(model.parameter_names, model.params_vector(None)))).identifiable
    assert f"e.g. {fix[0]} and {fix[1]}" in found.describe()


def test_an_active_bound_is_reported(model):
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=7)
    fit = ID.identify(model, runs, free=["Kf", "Kr"], params={**TRUTH, "Kf": 35000}, bounds={"Kf": (30000, 41000)})
    assert fit.at_bounds == (("Kf", "upper", 41000.0),)
    assert any("on its upper bound" in w and "conditional" in w for w in fit.warnings)
    free_fit = ID.identify(model, runs, free=["Kf", "Kr"], params=TRUTH)
    assert free_fit.at_bounds == () and not any("bound" in w for w in free_fit.warnings)


def test_noise_given_too_small_is_flagged_by_chi2(model):
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=7)
    fine = ID.identify(model, runs, free=["Kf", "Kr"], params=TRUTH)
    assert not any("chi2/dof" in w for w in fine.warnings)
    bad = [r.with_noise({c: s / 5 for c, s in r.noise.items()}) for r in runs]
    fit = ID.identify(model, bad, free=["Kf", "Kr"], params=TRUTH)
    assert fit.reduced_chi2 == pytest.approx(25 * fine.reduced_chi2, rel=0.05)
    assert any("above its 99.9 % range" in w for w in fit.warnings)


def test_profile_threshold_matches_the_t_interval_with_estimated_noise(model):
    runs = [r.with_noise({"r": None}) for r in M.synthesize(model, TRUTH, [planned(80, {"r": 0.002}, t_end=0.1)],
                                                             seed=5)]
    fit = ID.identify(model, runs, free=["Kf"], params=TRUTH, profile=["Kf"])
    q = special.stdtrit(fit.dof, 0.975)
    p = fit.profiles["Kf"]
    assert p.threshold == pytest.approx(q * q)
    half = fit.ci_upper["Kf"] - fit.estimates["Kf"]
    # one nearly linear parameter: the profile interval is the t interval up to the model's curvature
    assert p.lower == pytest.approx(fit.ci_lower["Kf"], abs=0.05 * half)
    assert p.upper == pytest.approx(fit.ci_upper["Kf"], abs=0.05 * half)


def test_a_run_without_steering_says_so(model):
    from fwsens.model.inputs import Tabulated

    still = Tabulated([0.0, 3.0], [0.0, 0.0])
    found = ID.identifiability(model, [planned(80, steer=still)], free=["Kf", "Kr"])
    assert found.unexcited and "do not excite the model" in found.describe()


def test_a_variable_without_effect_is_named_alone():
    d = ID.Direction({"Kf": 1.0, "Kr": 1e-9}, 0.0, math.inf, True)
    assert d.describe() == "Kf has no effect on the measured signals"
    assert ID.Direction({"Kf": 0.6, "Kr": 0.8}, 0.0, math.inf, True).describe().startswith(
        "changing Kf and Kr in the proportion 0.75 dKf/Kf + 1.00 dKr/Kr")


def test_a_repeated_run_is_flagged(model):
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=7)
    fit = ID.identify(model, runs + runs[:1], free=["Kf", "Kr"], params=TRUTH)
    assert any("data[2] repeats data[0]" in w for w in fit.warnings)


def test_design_labels_keep_the_manoeuvre(model):
    ranked = ID.design(model, [planned(120)], free=["Kf", "Kr"])
    assert ranked[0].label.startswith("120 km/h, step steer")


def test_a_fit_beyond_the_memory_is_refused_before_any_solve(model, monkeypatch):
    """(issue 27) a run beyond what fits in memory is refused up front, with the estimate and how to resample"""
    import dataclasses

    from fwsens import _resources

    (run,) = M.synthesize(model, TRUTH, TWO_SPEEDS[:1], seed=3)
    t = np.linspace(0, run.t[-1], 200_000)
    big = [dataclasses.replace(run, t=t, channels={c: np.zeros(len(t)) for c in run.channels})]
    monkeypatch.setattr(_resources, "available_memory", lambda: 64 * 2 ** 20)  # 64 MiB left
    solves = []
    monkeypatch.setattr(ID, "predicted_channels", lambda *a, **k: solves.append(1))
    with pytest.raises(ValueError, match=r"a fit of 200000 measured samples \(1 run\(s\)\) needs .* more than the "
                                         r"67.1 MB of memory available; resample the runs to a lower rate"):
        ID.identify(model, big, free=["Kf", "Kr"])
    assert solves == []


def test_progress_is_reported_after_every_solve_with_its_stage(model):
    """(issue 27) a long fit says how far it is: identify calls progress once per model solve; fwsens fit shows it
    on stderr (a terminal only)."""
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=3)
    seen: list[tuple[int, str]] = []
    fit = ID.identify(model, runs, free=list(TRUTH), profile=["Kf"], progress=lambda n, stage: seen.append((n, stage)))
    assert [n for n, _ in seen] == list(range(1, fit.solves + 1))
    stages = list(dict.fromkeys(stage for _, stage in seen))
    assert stages[0] == "fit" and stages[-1] == "profile Kf", stages


def test_a_profile_refit_starts_where_the_covariance_points(model):
    """Work budget (issue 27: the profile was 83 % of a long fit): each grid point's refit starts from its neighbour
    moved along the estimate's covariance (the exact minimiser of a quadratic chi2) and the centre is the fit
    itself, and a refit stops at PROFILE_TOL (below it, steps are rejected in the solver's noise). 5 free
    variables, the profile of Kf: 86 solves for its 12 refits (it took 214 from the neighbour's solution alone,
    16.5 a point; 124 at the fit's own 1e-12)."""
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=3)
    free = ["I", "Kf", "Kr", "lf", "lr"]
    plain = ID.identify(model, runs, free=free)
    profiled = ID.identify(model, runs, free=free, profile=["Kf"])
    per_point = (profiled.solves - plain.solves) / (len(profiled.profiles["Kf"].values) - 1)
    assert per_point <= 10, per_point
    p = profiled.profiles["Kf"]
    assert p.chi2[len(p.values) // 2] == profiled.chi2 and p.lower < profiled.estimates["Kf"] < p.upper


def test_the_factor_carries_the_gram_matrix_and_gradient_of_the_whole_jacobian(model, monkeypatch):
    """(issue 27) the fit works on R of [J | r] = QR, built in chunks: against the whole residuals and Jacobian
    (an independent product), R's columns give J^T J, J^T r and |r|, for all free variables and any subset"""
    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=3)
    monkeypatch.setattr(ID, "FACTOR_ROWS", 17)  # many chunks, one ending inside each channel
    problem = ID._Problem(model, runs, list(TRUTH), model.params_vector(None),
                          [dict(r.noise) for r in runs], "exact", 1e-10, 1e-12)
    b = model.params_vector(None)[problem.idx] * 1.01
    r, J, _ = problem.evaluate(b)
    r2, R, _ = problem.factor(b)
    p = len(TRUTH)
    assert R.shape == (p + 1, p + 1) and np.array_equal(r, r2) and problem.n_residuals == len(r)
    scale = np.sqrt(np.diag(J.T @ J))
    for mask in (np.ones(p, bool), np.array([True, False, True, False, True])):
        Jm, Rm = J[:, mask] / scale[mask], R[:, :-1][:, mask] / scale[mask]
        np.testing.assert_allclose(Rm.T @ Rm, Jm.T @ Jm, rtol=0, atol=1e-12 * len(r))
        np.testing.assert_allclose(Rm.T @ R[:, -1], Jm.T @ r, rtol=1e-10, atol=1e-10 * np.linalg.norm(r))
    assert np.linalg.norm(R[:, -1]) == pytest.approx(np.linalg.norm(r), rel=1e-13)


def test_the_fit_on_the_factor_is_the_fit_on_the_residuals(model):
    """scipy's least squares on the whole residuals and Jacobian (residual_function) reaches the estimates the
    fit reaches on the factor, to the optimiser's tolerance"""
    from scipy import optimize

    runs = M.synthesize(model, TRUTH, TWO_SPEEDS, seed=3)
    fit = ID.identify(model, runs, free=list(TRUTH))
    fun, jac, start = ID.residual_function(model, runs, free=list(TRUTH))
    ref = optimize.least_squares(lambda x: fun(x * start), np.ones(len(start)),
                                 jac=lambda x: jac(x * start) * start, xtol=1e-12, ftol=1e-12, gtol=1e-10)
    for j, n in enumerate(TRUTH):
        assert fit.estimates[n] == pytest.approx(ref.x[j] * start[j], abs=1e-4 * fit.std_errors[n])
    assert fit.chi2 == pytest.approx(2 * ref.cost, rel=1e-12)
