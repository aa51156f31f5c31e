"""The study's findings as predicates, and the published rankings beside ours (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest

import fwsens
from fwsens.app.study import claims, study
from fwsens.model.inputs import StepSteer


@pytest.fixture(scope="module")
def full(full_study):
    return full_study[1]  # what the session's one `fwsens study` computed (conftest.py)


def test_every_finding_has_a_predicate_and_back(full):
    ids = list(claims.findings()["findings"])
    assert ids == [f"P{k}" for k in range(1, 52)]
    assert set(claims.PREDICATES) == set(ids)
    for run in full.runs:
        c = full.claims[full.claims.equations == run.label]
        assert list(c.finding) == ids
        assert set(c.verdict) <= {claims.REPRODUCED, claims.PARTLY, claims.NOT, claims.NOT_TESTED}
        assert all(c.value.str.len() > 0) and all(c.why.str.len() > 0)
        assert sum(claims.counts(c).values()) == 51


def _verdict(full, label, fid):
    c = full.claims
    return c[(c.equations == label) & (c.finding == fid)].verdict.iloc[0]


def test_verdicts_follow_the_numbers(full):
    derived, eq8, a5 = (r.label for r in full.runs)
    # the Eq. (8) misprint flips the sign of A(2,2) in the sensitivity equations: unstable, sensitivities explode
    assert _verdict(full, derived, "P4") == claims.REPRODUCED
    # ... so nothing about them is tested, though what they would give is kept
    c = full.claims
    (row,) = c[(c.equations == eq8) & (c.finding == "P4")].itertuples()
    assert row.verdict == claims.NOT_TESTED and "would be 'not reproduced'" in row.why
    assert (c[(c.equations == eq8) & c.finding.isin(["P1", "P2", "P3"])].verdict == claims.REPRODUCED).all()
    # the states do not depend on the sensitivity equations: P1-P3 hold for every replay
    for label in (derived, eq8, a5):
        assert _verdict(full, label, "P1") == _verdict(full, label, "P2") == claims.REPRODUCED
    # P51 is about the integrator; the replays are solved exactly, so it is not tested there
    assert _verdict(full, derived, "P51") == claims.REPRODUCED
    assert _verdict(full, a5, "P51") == claims.NOT_TESTED


def test_a_predicate_turns_when_the_data_turn():
    """Speeds listed from fast to slow: everything that "grows with speed" now falls, and the verdict says so."""
    run = study.run_study(speeds=tuple(reversed(study.SPEEDS_KMH)), sweep_step_kmh=None, method="exact")
    fin = claims.finite_rankings(run.model, next(iter(run.results.values())).params, [40.0, 80.0], study.STEER,
                                 study.T_END, study.N_OUT)
    c = claims.evaluate(run, fin).set_index("finding").verdict
    assert c["P1"] == claims.NOT and c["P2"] == claims.NOT  # steady beta now rises, r falls
    assert c["P21"] == claims.NOT and c["P12"] != claims.REPRODUCED


def _evaluate(run):
    fin = claims.finite_rankings(run.model, next(iter(run.results.values())).params, [40.0, 80.0], study.STEER,
                                 study.T_END, study.N_OUT)
    return claims.evaluate(run, fin).set_index("finding").verdict


def test_predicates_turn_when_the_signs_turn():
    """Steering the other way flips every state and sensitivity: each finding about a sign must then fail, those
    about sizes, shapes and rankings stay."""
    usual = _evaluate(study.run_study(sweep_step_kmh=None, method="exact"))
    flipped = _evaluate(study.run_study(sweep_step_kmh=None, method="exact", steer=StepSteer(-60, 15)))
    for fid in ("P12", "P17", "P20"):  # only a sign (P12: a signed peak that rises)
        assert usual[fid] == claims.REPRODUCED and flipped[fid] == claims.NOT, fid
    for fid in ("P4", "P6", "P22", "P25", "P29", "P33", "P35"):  # a sign and a growth: the growth still holds
        assert usual[fid] == claims.REPRODUCED and flipped[fid] == claims.PARTLY, fid
    for fid in ("P5", "P7", "P16", "P21", "P23", "P34", "P36", "P38", "P39", "P40", "P41", "P42", "P43", "P45",
                "P46", "P49", "P50"):  # about sizes, shapes and rankings: unchanged
        assert flipped[fid] == usual[fid], fid


def test_finite_perturbation_orders_recomputed(full, model, nominal):
    row = full.comparison[(full.comparison.figure == 18) & (full.comparison.reading == "finite +1%")
                          & (full.comparison.criterion == "end")].iloc[0]
    base = fwsens.simulate(model, speed_kmh=80, steer=study.STEER, method="exact").states[-1, 0]
    delta = []
    for j in range(6):
        b = nominal.copy()
        b[j] *= 1.01
        delta.append(fwsens.simulate(model, b, speed_kmh=80, steer=study.STEER, method="exact").states[-1, 0] - base)
    order = [model.parameter_names[j] for j in np.argsort(-np.abs(delta), kind="stable")]
    assert row.order == " > ".join(order)
    assert row.published == "lr > Kr > lf > Kf > m > I"
    assert row.matches == (order == ["lr", "Kr", "lf", "Kf", "m", "I"])


def test_near_tie_of_fig18_is_flagged_with_its_swap_speed(full):
    row = full.comparison[(full.comparison.figure == 18) & (full.comparison.equations == "as derived")
                          & (full.comparison.criterion == "settled")].iloc[0]
    assert row.order.endswith("m > Kf > I")
    assert "m/Kf 2." in row.near_ties and "swap at 8" in row.near_ties


def test_the_ranking_sentence_is_derived_from_the_table(full):
    sentence = claims.ranking_sentence(full.comparison)
    assert sentence.startswith("No combination") and "Eq. (A.5)" in sentence
    forged = full.comparison.copy()
    forged.loc[(forged.equations == "as derived") & (forged.criterion == "rms"), "matches"] = True
    assert claims.ranking_sentence(forged).startswith("All four published orders (Figs. 16-19) are reproduced by: "
                                                      "as derived, derivative, rms criterion")
    # the orders of the unstable Eq. (8) replay mean nothing: even if they matched, they are not a reproduction
    unstable = full.comparison.copy()
    eq8 = unstable.equations == "AS PRINTED replay of Eq. (8)"
    assert not unstable[eq8].meaningful.any() and unstable[~eq8].meaningful.all()
    unstable.loc[eq8, "matches"] = True
    assert claims.ranking_sentence(unstable) == sentence


def test_kendall_distance_and_its_random_baseline_against_every_permutation():
    import itertools

    names = ["a", "b", "c", "d", "e"]
    counts = np.zeros(11)
    for perm in itertools.permutations(names):
        # independent: count the discordant pairs by position
        d = sum(1 for i in range(5) for j in range(i + 1, 5) if names.index(perm[i]) > names.index(perm[j]))
        assert claims.kendall_distance(list(perm), names) == d
        counts[d] += 1
    np.testing.assert_allclose(claims.random_kendall(5), counts / counts.sum(), rtol=1e-15)
    with pytest.raises(ValueError, match="not orders of the same names"):
        claims.kendall_distance(["a", "b"], ["a", "c"])


def test_a_published_order_is_reproduced_or_not_with_its_closeness(full):
    c = full.claims[full.claims.equations == full.derived.label].set_index("finding")
    for fid in ("P39", "P40", "P41", "P42"):
        assert c.loc[fid, "verdict"] in (claims.REPRODUCED, claims.NOT, claims.PARTLY)
        assert "Kendall distance" in c.loc[fid, "value"] and "drawn at random: 7.5 on average" in c.loc[fid, "value"]


def test_the_findings_follow_the_study_s_words(full):
    """No added quantifiers: P10 and P14 name no speed, P24/P26/P32 only the high speeds; P17 and P19 can both hold;
    P49 holds in part when one of its two design variables leads."""
    c = full.claims[full.claims.equations == full.derived.label].set_index("finding")
    for fid in ("P10", "P14", "P17", "P19", "P24", "P26", "P32"):
        assert c.loc[fid, "verdict"] == claims.REPRODUCED, (fid, c.loc[fid, "why"])
    assert "read as every speed it would be" in c.loc["P19", "why"]  # the other reading, beside
    assert "the other speeds are not part of the finding" in c.loc["P26", "why"]
    assert c.loc["P49", "verdict"] == claims.PARTLY and "1 of 2" in c.loc["P49", "why"]


def test_another_vehicle_unstable_at_high_speed_is_read_at_its_stable_speeds():
    """The study car with lf and lr swapped oversteers: unstable at 100 and 120 km/h. Every finding evaluates or
    says why not (none raises); those about the high speeds are not tested, naming the instability."""
    s = study.run(params={"lf": 1.5, "lr": 1.16}, replays=(), sweep_step_kmh=1.0)
    assert s.derived.unstable_speeds == (100.0, 120.0)
    c = s.claims.set_index("finding")
    assert len(c) == 51 and c.loc["P3", "verdict"] == claims.NOT  # not an understeering, stable vehicle
    for fid in ("P24", "P26", "P32"):
        assert c.loc[fid, "verdict"] == claims.NOT_TESTED and "UNSTABLE" in c.loc[fid, "why"], fid
    tested = c[c.verdict != claims.NOT_TESTED]
    assert len(tested) > 40 and tested.why.str.contains("read at the stable speeds").sum() >= 30
