"""The study's findings as predicates over computed results, and its rankings side by side with ours.

Each finding P1-P51 of the study (``fwsens/data/study_findings.toml``, paraphrased
from the paper) has a predicate here, registered under its ID, that reads a
finished :class:`fwsens.study.StudyRun` and returns a :class:`Verdict`: reproduced,
partly, not, or not tested, with the computed value and why. Nothing is typed in:
each verdict follows from the numbers. Where the study's wording is vague
("grows", "about 0.7 s", "much longer"), the predicate states the reading it
tests in its ``why``.

:func:`ranking_comparison` puts the published orders of Figs. 16-19 next to the
computed ones under every criterion, for the DDM sensitivities of the derived
equations and of each replay, and for finite +-1 % perturbations of the model.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
import pandas as pd

from fwsens.analysis import histories as analysis
from fwsens.analysis.equilibrium import steady_state
from fwsens.app.products.tables import EXACT_ACCURACY, RANKING_COLUMNS
from fwsens.app.study.record import StudyRun
from fwsens.simulation.core import simulate_batch

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover (Python 3.10)
    import tomli as tomllib


REPRODUCED, PARTLY, NOT, NOT_TESTED = "reproduced", "partly", "not reproduced", "not tested"
#: An overshoot or hump is visible in a figure when it exceeds this fraction of the curve's largest magnitude (the
#: events' own threshold: smaller excursions are no event).
VISIBLE = analysis.VISIBLE
#: Two design variables are a near-tie when their magnitudes differ by less than this fraction.
NEAR_TIE = 0.05
#: Orders are compared under these readings of the study's "1 % normalisation".
READINGS = ("derivative", "finite +1%", "finite -1%")
#: How every finding is read (the report prints these): the study's sentence, no more and no less.
RULES = (
    "A finding that names no speed (P10, P14) holds when the figures show it at a study speed; one that places "
    "an effect at some speeds (P24 'at about 120 km/h', P26 and P32 'above 100 km/h') is tested at those speeds "
    "and says nothing about the others.",
    "The study does not name its ranking criterion (settled value, peak, rms): every ranking finding (P38-P47, "
    "P49, P50) is reproduced when it holds under every criterion, partly when it holds under some (named), and "
    "not reproduced under none.",
    "A published order (P39-P42) holds under a criterion when it is the computed order exactly; how close the "
    "closest computed order comes is its Kendall distance (pairs in the other order), beside what an order drawn "
    "at random gives.",
    "A two-part finding (P49: lr and lf) holds in part when one part holds.",
)


@cache
def findings() -> dict[str, Any]:
    """The study's findings, published rankings and text misprints (``study_findings.toml``)."""
    text = resources.files("fwsens").joinpath("data", "study_findings.toml").read_text()
    return tomllib.loads(text)


@dataclass(frozen=True)
class Verdict:
    verdict: str  # REPRODUCED | PARTLY | NOT | NOT_TESTED
    value: str  # the computed numbers the verdict rests on
    why: str  # the reading tested and the reason


Predicate = Callable[["Evidence"], Verdict]
PREDICATES: dict[str, Predicate] = {}


def finding(*ids: str) -> Callable[[Predicate], Predicate]:
    def register(f: Predicate) -> Predicate:
        for i in ids:
            PREDICATES[i] = f
        return f
    return register


# ---- evidence: what the predicates read ---------------------------------------------------------------
def _order_index(rankings: pd.DataFrame) -> dict[tuple[float, str, str], list[tuple[str, float]]]:
    """(speed, state, criterion) -> [(design variable, value)], rank 1 first."""
    ordered = rankings.sort_values(["speed_kmh", "state", "criterion", "rank"], kind="stable")
    keys = zip(ordered.speed_kmh.tolist(), ordered.state.tolist(), ordered.criterion.tolist())
    index: dict[tuple[float, str, str], list[tuple[str, float]]] = {}
    for key, p, x in zip(keys, ordered.parameter.tolist(), ordered.value.tolist()):
        index.setdefault(key, []).append((p, x))
    return index


@dataclass(frozen=True, eq=False)
class _Index:
    """Lookups of one run, built once (the predicates ask thousands of times)."""

    events: dict[tuple[float, str, str], pd.DataFrame]
    orders: dict[str, dict[tuple[float, str, str], list[tuple[str, float]]]]  # by reading
    zeros: dict[tuple[float, str], list[tuple[float, float]]]  # (time, swing) of the zero points, in table order

    @classmethod
    def of(cls, run: StudyRun, finite: pd.DataFrame) -> _Index:
        events = {k: g for k, g in run.events.groupby(["speed_kmh", "quantity", "kind"], sort=False)}
        orders = {"derivative": _order_index(run.rankings)}
        orders |= {r: _order_index(g) for r, g in finite.groupby("reading", sort=False)} if len(finite) else {}
        zeros: dict[tuple[float, str], list[tuple[float, float]]] = {}
        ev = run.events
        for v, q, kind, t, rel in zip(ev.speed_kmh.tolist(), ev.quantity.tolist(), ev.kind.tolist(), ev.t.tolist(),
                                      ev.relative.tolist()):
            if kind == "zero":
                zeros.setdefault((v, q), []).append((t, rel))
        return cls(events, orders, zeros)


@dataclass(frozen=True, eq=False)
class Evidence:
    """A study run (derived or replay) and what else the predicates read: the rankings of finite perturbations
    and the vehicle's dynamics per speed (:func:`fwsens.dynamics.summary`)."""

    run: StudyRun
    finite: pd.DataFrame  # rankings of finite +-1% perturbations (columns as rankings + reading)
    dynamics: pd.DataFrame | None = None
    finding_id: str = ""
    index_: _Index | None = None

    def __post_init__(self) -> None:
        if self.index_ is None:
            object.__setattr__(self, "index_", _Index.of(self.run, self.finite))

    @property
    def speeds(self) -> tuple[float, ...]:
        return self.run.speeds

    def index(self, q: str) -> int:
        return self.run.model.coupled_names.index(q)

    def history(self, q: str, v: float) -> np.ndarray:
        return self.run.results[v].coupled[:, self.index(q)]

    def accuracy(self, x: np.ndarray) -> float:
        """The accuracy the events use for a history (relative to its own peak; see :func:`fwsens.products.events`)."""
        return EXACT_ACCURACY * float(np.abs(x).max(initial=0.0))

    def final(self, q: str, v: float) -> float:
        """Settled value (the steady state; the value at the end where there is none), 0 below rounding."""
        x = self.history(q, v)
        f = self.run.final(v, self.index(q))
        return 0.0 if analysis.is_zero_final(f, x, self.accuracy(x)) else f

    def final_word(self, v: float) -> str:
        return "settled" if v in self.run.steady else "end"

    def unit(self, q: str) -> str:
        """SI unit of a coupled component (``rad/kg`` for dbeta_dm)."""
        m = self.run.model
        i = self.index(q)
        if i < m.n_z:
            return m.states[i].unit
        s, p = m.states[(i - m.n_z) // m.n_b], m.parameters[(i - m.n_z) % m.n_b]
        return f"{s.unit}/({p.unit})" if " " in p.unit or "/" in p.unit else f"{s.unit}/{p.unit}"

    def size(self, q: str, v: float) -> float:
        """Largest magnitude over the run (what a figure shows)."""
        return float(np.abs(self.history(q, v)).max())

    def events(self, q: str, v: float, kind: str) -> pd.DataFrame:
        assert self.index_ is not None
        return self.index_.events.get((v, q, kind), _NO_EVENTS)

    def zeros(self, q: str, v: float, swing: float = analysis.COUNT_SWING) -> list[float]:
        assert self.index_ is not None
        return [t for t, rel in self.index_.zeros.get((v, q), ()) if rel >= swing]  # ~600 calls a run: no frames

    def excess(self, q: str, v: float) -> float:
        """The overshoot beyond the final value (fraction of it), 0 if none; a hump is not an overshoot."""
        o = self.events(q, v, "overshoot")
        return float(o.relative.iloc[0]) if len(o) else 0.0

    def peak(self, q: str, v: float) -> float:
        """The signed peak (interior largest magnitude), NaN for a monotone history."""
        p = self.events(q, v, "peak")
        return float(p.value.iloc[0]) if len(p) else float("nan")

    def order(self, state: str, v: float, criterion: str, reading: str = "derivative") -> list[tuple[str, float]]:
        assert self.index_ is not None
        return self.index_.orders.get(reading, {}).get((v, state, criterion), [])

    def criteria(self) -> tuple[str, ...]:
        return tuple(c for c in analysis.CRITERIA if (self.run.rankings.criterion == c).any())


_NO_EVENTS = pd.DataFrame({"t": [], "value": [], "relative": []})


def _missing(ev: Evidence, speeds: Sequence[float]) -> Verdict | None:
    """NOT_TESTED when the finding is about speeds that were not run."""
    lost = [v for v in speeds if v not in ev.run.results]
    if not lost:
        return None
    return Verdict(NOT_TESTED, "-", "the finding is about " + ", ".join(f"{v:g}" for v in lost)
                   + " km/h, which this run does not include")


def _count(ok: Sequence[bool], what: str) -> Verdict:
    n, k = len(ok), int(sum(ok))
    return Verdict(REPRODUCED if k == n else PARTLY if k else NOT, f"{k} of {n} {what}", "")


def _v(x: float, digits: int = 3) -> str:
    return "none" if isinstance(x, float) and np.isnan(x) else f"{x:.{digits}g}"


def _speeds(ev: Evidence, values: Sequence[float] | np.ndarray, unit: str = "") -> str:
    return ", ".join(f"{_v(x)}{unit} at {v:g}" for v, x in zip(ev.speeds, values)) + " km/h"


def _monotone(values: Sequence[float] | np.ndarray, rising: bool = True) -> bool:
    d = np.diff(np.asarray(values, dtype=float))
    return bool(np.all(d > 0) if rising else np.all(d < 0))


def _combine(*parts: Verdict, value: str, why: str) -> Verdict:
    kinds = [p.verdict for p in parts]
    if all(k == REPRODUCED for k in kinds):
        verdict = REPRODUCED
    elif all(k == NOT for k in kinds):
        verdict = NOT
    else:
        verdict = PARTLY
    return Verdict(verdict, value, why)


def _sign_everywhere(ev: Evidence, q: str, v: float, sign: int) -> bool:
    """The history has the given sign wherever it is above the accuracy of the run's events (no zero point);
    False for a history that is zero throughout."""
    x = ev.history(q, v)
    big = np.abs(x) > ev.accuracy(x)
    return bool(big.any() and np.all(np.sign(x[big]) == sign)) and not ev.zeros(q, v, swing=0.0)


def _signed_growth(ev: Evidence, q: str, sign: int, speeds: Sequence[float] | None = None) -> Verdict:
    """"q is <sign> and grows in magnitude with speed": settled value of that sign at every speed, size rising."""
    speeds = tuple(ev.speeds if speeds is None else speeds)
    if not speeds:
        return Verdict(NOT_TESTED, "-", "none of the speeds the finding is about was run")
    finals = [ev.final(q, v) for v in speeds]
    sizes = [ev.size(q, v) for v in speeds]
    signed = [np.sign(f) == sign for f in finals]
    everywhere = [_sign_everywhere(ev, q, v, sign) for v in speeds]
    grows = _monotone(sizes)
    word = "positive" if sign > 0 else "negative"
    part_sign = _count(signed, "speeds with a settled value of that sign")
    part_grow = Verdict(REPRODUCED if grows else (PARTLY if sizes[-1] > sizes[0] else NOT), "", "")
    value = (f"{ev.final_word(speeds[-1])} {', '.join(_v(f) for f in finals)}; largest magnitude "
             f"{', '.join(_v(s) for s in sizes)} [{ev.unit(q)}] at {', '.join(f'{v:g}' for v in speeds)} km/h; "
             f"{word} over the whole run at {sum(everywhere)} of {len(speeds)} speeds")
    why = (f"reading: the settled value is {word} at every speed and the largest magnitude rises with speed"
           + ("" if grows else " (it does not rise monotonically)"))
    return _combine(part_sign, part_grow, value=value, why=why)


def _no_zero(ev: Evidence, q: str) -> Verdict:
    found = {v: ev.zeros(q, v, swing=0.0) for v in ev.speeds}
    with_zero = [v for v, z in found.items() if z]
    value = ("no sign change at any speed" if not with_zero else
             "sign changes at " + ", ".join(f"{v:g} km/h (t = {', '.join(_v(t) for t in found[v])} s)"
                                            for v in with_zero))
    ok = [not found[v] for v in ev.speeds]
    out = _count(ok, "speeds without a zero point")
    return Verdict(out.verdict, value, "reading: no sign change of the history (above the accuracy) at any speed")


def _overshoot_at(ev: Evidence, q: str, where: Callable[[float], bool], words: str) -> Verdict:
    """A visible overshoot at the speeds the finding names (``where``); the other speeds are reported, not tested."""
    exc = [ev.excess(q, v) for v in ev.speeds]
    value = "overshoot beyond the settled value " + _speeds(ev, [100 * e for e in exc], "%")
    humps = [v for v in ev.speeds if len(ev.events(q, v, "hump"))]
    if humps:
        value += "; humps (not overshoots) at " + ", ".join(f"{v:g}" for v in humps) + " km/h"
    named = [k for k, v in enumerate(ev.speeds) if where(v)]
    if not named:
        return Verdict(NOT_TESTED, value, f"no speed {words} among the speeds read")
    out = _count([exc[k] > 0 for k in named], f"speeds {words} with a visible overshoot")
    return Verdict(out.verdict, value,
                   f"reading: a visible overshoot (beyond the settled value by more than {100 * VISIBLE:g}% of the "
                   f"curve's largest magnitude) {words}: "
                   f"{out.value}; the other speeds are not part of the finding")


def _settling(ev: Evidence, q: str) -> list[float]:
    out = []
    for v in ev.speeds:
        s = ev.events(q, v, "settling")
        out.append(float(s.t.iloc[0]) if len(s) else float("nan"))
    return out


def _opposite(ev: Evidence, pairs: Sequence[tuple[str, str]]) -> Verdict:
    ok, parts = [], []
    for a, b in pairs:
        for v in ev.speeds:
            fa, fb = ev.final(a, v), ev.final(b, v)
            ok.append(bool(np.sign(fa) == -np.sign(fb) != 0))
        same = [v for v in ev.speeds if np.sign(ev.final(a, v)) == np.sign(ev.final(b, v))]
        parts.append(f"{a} vs {b}: opposite settled signs " + (
            "at every speed" if not same else "except at " + ", ".join(f"{v:g}" for v in same) + " km/h"))
    out = _count(ok, "(pair, speed) with opposite settled signs")
    return Verdict(out.verdict, "; ".join(parts), "reading: 'opposite trends' = opposite signs of the settled values")


# ---- the findings --------------------------------------------------------------------------------------
@finding("P1")
def _p1(ev: Evidence) -> Verdict:
    f = [ev.final("beta", v) for v in ev.speeds]
    ok = _monotone(f, rising=False)
    return Verdict(REPRODUCED if ok else NOT, "steady beta " + _speeds(ev, np.rad2deg(f), " deg"),
                   "reading: the steady side slip decreases strictly from each speed to the next")


@finding("P2")
def _p2(ev: Evidence) -> Verdict:
    f = [ev.final("r", v) for v in ev.speeds]
    ok = _monotone(f)
    return Verdict(REPRODUCED if ok else NOT, "steady r " + _speeds(ev, np.rad2deg(f), " deg/s"),
                   "reading: the steady yaw rate increases strictly from each speed to the next")


@finding("P3")
def _p3(ev: Evidence) -> Verdict:
    d = ev.dynamics
    if d is None or not len(d):
        return Verdict(NOT_TESTED, "-", "no dynamics summary (a linear model with states beta and r)")
    K = d[d.quantity == "understeer_gradient"].value.to_numpy()
    lam = d[d.quantity.str.match(r"eigenvalue_\d+_real")].value.to_numpy()
    under, stable = bool(np.all(K > 0)), bool(np.all(lam < 0))
    verdict = REPRODUCED if under and stable else PARTLY if under or stable else NOT
    return Verdict(verdict, f"K_us {_v(K.min())} to {_v(K.max())} rad/(m/s^2) over the study's speeds; largest real "
                            f"part of an eigenvalue of A {_v(lam.max())} 1/s",
                   "reading: positive understeer gradient and every eigenvalue of A in the left half-plane at every "
                   "study speed (the vehicle, Eq. 3: misprints in the sensitivity equations do not apply)")


@finding("P4")
def _p4(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dbeta_dm", -1)


@finding("P5")
def _p5(ev: Evidence) -> Verdict:
    ts = _settling(ev, "dbeta_dm")
    ratio = ts[-1] / ts[0] if ts[0] > 0 else float("nan")
    verdict = REPRODUCED if ratio >= 2 else PARTLY if ratio > 1 else NOT
    return Verdict(verdict, "2% settling time " + _speeds(ev, ts, " s") + f" ({_v(ratio)}x)",
                   "reading: 'much longer' = at least twice the lowest speed's settling time at the highest speed")


@finding("P6")
def _p6(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dr_dm", -1)


@finding("P7")
def _p7(ev: Evidence) -> Verdict:
    ts = _settling(ev, "dr_dm")
    ok = _monotone(ts)
    verdict = REPRODUCED if ok else PARTLY if ts[-1] > ts[0] else NOT
    return Verdict(verdict, "2% settling time " + _speeds(ev, ts, " s"),
                   "reading: the settling time rises from each speed to the next")


def _final_crossings(ev: Evidence, q: str, v: float) -> int:
    """Crossings of the settled value that swing beyond 0.1% of the deviation's own largest magnitude."""
    x = ev.history(q, v) - ev.final(q, v)
    return sum(1 for _, s in analysis.zero_points(ev.run.t, x, accuracy=ev.accuracy(x)) if s >= analysis.COUNT_SWING)


@finding("P8")
def _p8(ev: Evidence) -> Verdict:
    n = [_final_crossings(ev, "dr_dm", v) for v in ev.speeds]
    ok = [k <= 1 for k in n]
    out = _count(ok, "speeds without oscillation")
    return Verdict(out.verdict, "crossings of the settled value " + _speeds(ev, n),
                   "reading: oscillatory = crosses its settled value at least twice (overshoot and undershoot), "
                   "each swing beyond 0.1% of the largest deviation")


def _first_swing(ev: Evidence, q: str, v: float) -> float:
    z = ev.events(q, v, "zero")
    return float(z.relative.iloc[0]) if len(z) else 0.0


@finding("P9")
def _p9(ev: Evidence) -> Verdict:
    sw = [_first_swing(ev, "dbeta_dI", v) for v in ev.speeds]
    grows = _monotone(sw)
    value = "swing of the first oscillation (second lobe / peak) " + _speeds(ev, sw)
    verdict = REPRODUCED if grows and sw[-1] >= analysis.COUNT_SWING else PARTLY if sw[-1] > sw[0] else NOT
    return Verdict(verdict, value, "reading: dbeta/dI settles at zero, so its overshoot is the swing through zero; "
                                   "the swing rises from each speed to the next")


@finding("P10")
def _p10(ev: Evidence) -> Verdict:
    z = {v: ev.zeros("dbeta_dI", v) for v in ev.speeds}
    found = [v for v in ev.speeds if z[v]]
    return Verdict(REPRODUCED if found else NOT, "first zero point " + ", ".join(
        f"{z[v][0]:.3f} s at {v:g}" if z[v] else f"none at {v:g}" for v in ev.speeds) + " km/h",
        f"reading: a sign change swinging beyond {100 * analysis.COUNT_SWING:g}% of the peak at a study speed "
        f"(the study names none); found at {len(found)} of {len(ev.speeds)} speeds")


def _extremum_times(ev: Evidence, q: str, v: float, kind: str | None = None) -> list[float]:
    """Sample times of the interior maxima (``kind`` 'max'), minima ('min') or both (None) of a history."""
    x = ev.history(q, v)
    turns = analysis.extrema(x, ev.accuracy(x))
    sel = [j for j in turns if kind is None or (x[j] > x[j - 1]) == (kind == "max")]
    return [float(ev.run.t[j]) for j in sel]


def _coincide(ev: Evidence, zero_q: str, state: str, kind: Callable[[float], str]) -> Verdict:
    """An interior extremum of ``state`` (kind(v): 'max' or 'min') near the first zero point of ``zero_q``."""
    rows, ok = [], []
    for v in ev.speeds:
        z = ev.zeros(zero_q, v)
        k = kind(v)
        ext = _extremum_times(ev, state, v, k)
        if not z:  # the finding is about "that zero point": a speed without one is not part of it
            rows.append(f"no zero point at {v:g}")
            continue
        if not ext:
            rows.append(f"zero {z[0]:.3f} s, no interior {k}imum of {state} at {v:g}")
            ok.append(False)
            continue
        near = min(ext, key=lambda te: abs(te - z[0]))
        rows.append(f"zero {z[0]:.3f} s vs {state} {k}imum {near:.2f} s at {v:g}")
        ok.append(abs(near - z[0]) <= 0.1 * z[0])
    if not ok:
        return Verdict(NOT_TESTED, "; ".join(rows) + " km/h", f"{zero_q} has no zero point at any speed read")
    out = _count(ok, "speeds with a zero point where they coincide")
    return Verdict(out.verdict, "; ".join(rows) + " km/h",
                   f"reading: an interior extremum of {state} within 10% of the first zero time of {zero_q}, at the "
                   f"speeds where it has one ({out.value})")


@finding("P11")
def _p11(ev: Evidence) -> Verdict:
    # the side slip's maximum in magnitude: beta is negative above the speed where it changes sign
    return _coincide(ev, "dbeta_dI", "beta", lambda v: "max" if ev.final("beta", v) > 0 else "min")


@finding("P12")
def _p12(ev: Evidence) -> Verdict:
    pk = [ev.peak("dbeta_dI", v) for v in ev.speeds]
    ok_sign = all(p > 0 for p in pk)
    grows = _monotone(pk)
    verdict = REPRODUCED if ok_sign and grows else PARTLY if ok_sign or grows else NOT
    return Verdict(verdict, "peak " + _speeds(ev, pk) + f" [{ev.unit('dbeta_dI')}]",
                   "reading: the peak is positive and rises from each speed to the next")


@finding("P13")
def _p13(ev: Evidence) -> Verdict:
    both = [bool(ev.zeros("dr_dI", v)) == bool(ev.zeros("dbeta_dI", v)) for v in ev.speeds]
    pk = [ev.peak("dr_dI", v) for v in ev.speeds]
    neg = all(p < 0 for p in pk)
    grows = _monotone(np.abs(pk))
    like = _count(both, "speeds where dr/dI and dbeta/dI agree on having a zero point")
    peak_part = Verdict(REPRODUCED if neg and grows else PARTLY if neg or grows else NOT, "", "")
    return _combine(like, peak_part, value=f"{like.value}; peak " + _speeds(ev, pk) + f" [{ev.unit('dr_dI')}]",
                    why="reading: zero points at the same speeds as dbeta/dI, and a negative peak whose magnitude "
                        "rises from each speed to the next")


@finding("P14")
def _p14(ev: Evidence) -> Verdict:
    z = [ev.zeros("dr_dI", v) for v in ev.speeds]
    first = [x[0] if x else float("nan") for x in z]
    found = [f for f in first if not np.isnan(f)]
    near = [f for f in found if 0.6 <= f <= 0.8]
    verdict = NOT if not near else REPRODUCED if len(near) == len(found) else PARTLY
    return Verdict(verdict, "first zero point " + _speeds(ev, first, " s"),
                   f"reading: the zero points of dr/dI lie at 'about 0.7 s' (0.6-0.8 s); the study names no speed, "
                   f"so speeds without a zero point do not count; {len(near)} of {len(found)} zero points in range")


@finding("P15")
def _p15(ev: Evidence) -> Verdict:
    out = _coincide(ev, "dr_dI", "r", lambda v: "min")
    return Verdict(out.verdict, out.value,
                   out.why + " (the yaw rate dips after its overshoot only where it overshoots)")


@finding("P16")
def _p16(ev: Evidence) -> Verdict:
    frac = []
    for v in ev.speeds:
        a, b = ev.history("dbeta_dI", v), ev.history("dr_dI", v)
        w = np.abs(a) / np.abs(a).max() * np.abs(b) / np.abs(b).max()
        frac.append(float(w[np.sign(a) == -np.sign(b)].sum() / w.sum()))
    ok = [f >= 0.9 for f in frac]
    out = _count(ok, "speeds with opposite signs")
    return Verdict(out.verdict, "magnitude-weighted share of the run with opposite signs " + _speeds(ev, frac),
                   "reading: opposite signs over at least 90% of the run, weighted by both magnitudes")


@finding("P17")
def _p17(ev: Evidence) -> Verdict:
    low = [v for v in ev.speeds if v <= 40]
    if not low:
        return Verdict(NOT_TESTED, "-", "no speed up to 40 km/h was run")
    ok = [_sign_everywhere(ev, "dbeta_dKf", v, +1) for v in low]
    out = _count(ok, "speeds up to 40 km/h positive over the whole run")
    finals = [ev.final("dbeta_dKf", v) for v in low]
    return Verdict(out.verdict, out.value + "; settled " + ", ".join(f"{_v(f)} at {v:g}" for v, f in zip(low, finals))
                   + " km/h", "reading: positive over the whole run at every study speed up to 40 km/h")


@finding("P18")
def _p18(ev: Evidence) -> Verdict:
    high = [v for v in ev.speeds if v > 40]
    return _signed_growth(ev, "dbeta_dKf", -1, high)


@finding("P19")
def _p19(ev: Evidence) -> Verdict:
    # "every curve" follows P17 (the 0-40 km/h curves stay positive) and P18 (above 40 km/h they turn negative):
    # the curves that change sign, those above 40 km/h; the literal reading (every speed) is reported beside it
    z = {v: ev.zeros("dbeta_dKf", v, swing=0.0) for v in ev.speeds}
    early = {v: any(t < 0.5 for t in z[v]) for v in ev.speeds}
    high = [v for v in ev.speeds if v > 40]
    if not high:
        return Verdict(NOT_TESTED, "-", "no speed above 40 km/h was run (the curves that turn negative, P18)")
    out = _count([early[v] for v in high], "speeds above 40 km/h with a zero point before 0.5 s")
    literal = _count([early[v] for v in ev.speeds], "speeds")
    return Verdict(out.verdict, "zero points " + ", ".join(
        (", ".join(f"{t:.3f} s" for t in z[v]) or "none") + f" at {v:g}" for v in ev.speeds) + " km/h",
        "reading: every curve that turns negative (above 40 km/h, P18; the 0-40 km/h ones stay positive, P17) "
        f"changes sign in 0-0.5 s: {out.value}; read as every speed it would be '{literal.verdict}' "
        f"({literal.value})")


@finding("P20")
def _p20(ev: Evidence) -> Verdict:
    ok = [_sign_everywhere(ev, "dr_dKf", v, +1) for v in ev.speeds]
    out = _count(ok, "speeds positive over the whole run without a zero point")
    return Verdict(out.verdict, out.value, "reading: positive wherever above the accuracy, no sign change")


@finding("P21")
def _p21(ev: Evidence) -> Verdict:
    s = [ev.size("dr_dKf", v) for v in ev.speeds]
    ok = _monotone(s)
    return Verdict(REPRODUCED if ok else PARTLY if s[-1] > s[0] else NOT,
                   "largest magnitude " + _speeds(ev, s) + f" [{ev.unit('dr_dKf')}]",
                   "reading: the largest magnitude rises from each speed to the next")


@finding("P22")
def _p22(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dbeta_dKr", +1)


@finding("P23")
def _p23(ev: Evidence) -> Verdict:
    return _no_zero(ev, "dbeta_dKr")


@finding("P24")
def _p24(ev: Evidence) -> Verdict:
    return _overshoot_at(ev, "dbeta_dKr", lambda v: v >= 110, "at about 120 km/h (110 km/h and above)")


@finding("P25")
def _p25(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dr_dKr", -1)


@finding("P26")
def _p26(ev: Evidence) -> Verdict:
    return _overshoot_at(ev, "dr_dKr", lambda v: v > 100, "above 100 km/h")


@finding("P27")
def _p27(ev: Evidence) -> Verdict:
    speeds = [v for v in ev.speeds if ev.excess("dr_dKr", v) > 0]  # overshoots are visible ones
    if not speeds:
        return Verdict(NOT, "no visible overshoot of dr/dKr at any speed", "the claim presupposes an overshoot")
    ok, rows = [], []
    for v in speeds:
        over = abs(float(ev.events("dr_dKr", v, "overshoot").value.iloc[0]))
        top = ev.size("dr_dKr", v)
        ok.append(over >= top * (1 - 1e-12))
        rows.append(f"{v:g} km/h: overshoot {_v(over)}, largest magnitude {_v(top)}")
    out = _count(ok, "speeds with a visible overshoot where it is the largest magnitude")
    return Verdict(out.verdict, out.value + f" ({'; '.join(rows)} [{ev.unit('dr_dKr')}])",
                   "reading: where dr/dKr overshoots visibly, no other part of the history (an earlier hump, "
                   "the end) is larger than the overshoot")


@finding("P28")
def _p28(ev: Evidence) -> Verdict:
    return _opposite(ev, [("dbeta_dKr", "dbeta_dKf"), ("dr_dKr", "dr_dKf")])


@finding("P29")
def _p29(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dbeta_dlf", -1)


@finding("P30")
def _p30(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dr_dlf", +1)


@finding("P31")
def _p31(ev: Evidence) -> Verdict:
    # the study's point: dr/dlf rises positively with speed while dbeta/dlf grows negatively (P29, P30)
    r_f = [ev.final("dr_dlf", v) for v in ev.speeds]
    b_f = [ev.final("dbeta_dlf", v) for v in ev.speeds]
    ok = [x > 0 > y for x, y in zip(r_f, b_f)]
    out = _count(ok, "speeds where dr/dlf settles positive and dbeta/dlf negative")
    grow = _monotone(np.abs(r_f)) and _monotone(np.abs(b_f))
    value = (f"settled dr/dlf {', '.join(_v(x) for x in r_f)}; dbeta/dlf {', '.join(_v(y) for y in b_f)} at "
             f"{', '.join(f'{v:g}' for v in ev.speeds)} km/h; both magnitudes {'rise' if grow else 'do not both rise'}"
             " with speed")
    return Verdict(out.verdict, value,
                   "reading: the direction of the trends differs: dr/dlf positive, dbeta/dlf negative, at every "
                   f"speed ({out.value})")


@finding("P32")
def _p32(ev: Evidence) -> Verdict:
    return _overshoot_at(ev, "dr_dlf", lambda v: v > 100, "above 100 km/h")


@finding("P33")
def _p33(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dbeta_dlr", +1)


@finding("P34")
def _p34(ev: Evidence) -> Verdict:
    return _no_zero(ev, "dbeta_dlr")


@finding("P35")
def _p35(ev: Evidence) -> Verdict:
    return _signed_growth(ev, "dr_dlr", -1)


@finding("P36")
def _p36(ev: Evidence) -> Verdict:
    return _no_zero(ev, "dr_dlr")


@finding("P37")
def _p37(ev: Evidence) -> Verdict:
    return _opposite(ev, [("dbeta_dlr", "dbeta_dlf"), ("dr_dlr", "dr_dlf")])


# ---- rankings --------------------------------------------------------------------------------------------
def _published() -> dict[int, dict[str, Any]]:
    return {int(k): v for k, v in findings()["rankings"].items()}


def _names(order: Sequence[tuple[str, float]]) -> list[str]:
    return [p for p, _ in order]


@finding("P38")
def _p38(ev: Evidence) -> Verdict:
    rows, ok = [], []
    for crit in ev.criteria():
        changes = []
        for state in ev.run.model.state_names:
            orders = [_names(ev.order(state, v, crit)) for v in ev.speeds]
            changes.append(any(a != b for a, b in zip(orders[:-1], orders[1:])))
        ok.append(all(changes))
        rows.append(f"{crit}: changes for " + (", ".join(s for s, c in zip(ev.run.model.state_names, changes) if c)
                                               or "neither state"))
    out = _count(ok, "criteria under which both states' orders change")
    return Verdict(out.verdict, "; ".join(rows), "reading: the order at the study's speeds is not the same at every "
                                                 "speed, for both states")


def kendall_distance(a: Sequence[str], b: Sequence[str]) -> int:
    """The number of pairs that ``a`` and ``b`` (orders of the same names) put the other way round: 0 for the same
    order, ``n (n - 1) / 2`` for the reverse.

    Examples
    --------
    >>> kendall_distance(["a", "b", "c"], ["a", "b", "c"]), kendall_distance(["a", "b", "c"], ["c", "b", "a"])
    (0, 3)
    """
    if sorted(a) != sorted(b):
        raise ValueError(f"kendall_distance: {list(a)} and {list(b)} are not orders of the same names")
    pos = {x: i for i, x in enumerate(b)}
    r = [pos[x] for x in a]
    return sum(1 for i in range(len(r)) for j in range(i + 1, len(r)) if r[i] > r[j])


def random_kendall(n: int) -> np.ndarray:
    """The distribution of the Kendall distance of an order of ``n`` drawn at random from a given one: element k is
    the probability of distance k (the Mahonian numbers over n!)."""
    counts = np.array([1.0])
    for m in range(2, n + 1):  # inserting the m-th element adds 0 .. m-1 inversions
        counts = np.convolve(counts, np.ones(m))
    return counts / counts.sum()


def _unranked(ev: Evidence, cases: Sequence[tuple[str, float]]) -> Verdict | None:
    """NOT_TESTED when a (state, speed) the finding ranks was not run or has no ranking (an unstable speed)."""
    if (missing := _missing(ev, sorted({v for _, v in cases}))) is not None:
        return missing
    empty = sorted({v for state, v in cases for c in ev.criteria() if not ev.order(state, v, c)})
    if empty or not ev.criteria():
        where = ", ".join(f"{v:g}" for v in empty) or "any speed"
        unstable = [v for v in empty if v in ev.run.unstable_speeds]
        return Verdict(NOT_TESTED, "-", f"no ranking at {where} km/h"
                       + (" (the vehicle is unstable there)" if unstable else ""))
    return None


@finding("P39", "P40", "P41", "P42")
def _published_order(ev: Evidence) -> Verdict:
    fig = next(n for n, r in _published().items() if r["finding"] == ev.finding_id)
    pub = _published()[fig]
    state, v, published = pub["state"], float(pub["speed_kmh"]), list(pub["order"])
    if (untested := _unranked(ev, [(state, v)])) is not None:
        return untested
    rows, dist = [], {}
    for crit in ev.criteria():
        got = _names(ev.order(state, v, crit))
        dist[crit] = kendall_distance(got, published)
        rows.append(f"{crit}: {' > '.join(got)} (Kendall distance {dist[crit]})")
    out = _count([d == 0 for d in dist.values()], "criteria give the published order")
    n = len(published)
    best = min(dist.values())
    chance = random_kendall(n)
    closeness = (f"closest: {best} of {n * (n - 1) // 2} pairs the other way round; an order drawn at random: "
                 f"{float(np.arange(len(chance)) @ chance):.1f} on average, {best} or fewer with probability "
                 f"{float(chance[:best + 1].sum()):.3g}")
    return Verdict(out.verdict, "; ".join(rows) + "; " + closeness,
                   f"reading: the published order exactly, under each criterion ({out.value})")


def _agreement(a: Sequence[str], b: Sequence[str]) -> int:
    return sum(x == y for x, y in zip(a, b))


def _ranks(ev: Evidence, state: str, v: float, names: Sequence[str]) -> dict[str, list[int]]:
    """Ranks of ``names`` under every criterion."""
    out: dict[str, list[int]] = {n: [] for n in names}
    for crit in ev.criteria():
        order = _names(ev.order(state, v, crit))
        for n in names:
            out[n].append(order.index(n) + 1)
    return out


def _under_criteria(ev: Evidence, ok: Sequence[bool], what: str, ranks: str, reading: str) -> Verdict:
    out = _count(ok, "criteria")
    return Verdict(out.verdict, f"{what} under {out.value} ({', '.join(ev.criteria())}): {ranks}", reading)


@finding("P43")
def _p43(ev: Evidence) -> Verdict:
    if (missing := _unranked(ev, [("beta", 40.0)])) is not None:
        return missing
    r = _ranks(ev, "beta", 40.0, ["Kf", "I"])
    ok = [a >= 5 and b >= 5 for a, b in zip(r["Kf"], r["I"])]
    return _under_criteria(ev, ok, "Kf and I in the last two places", f"Kf ranks {r['Kf']}, I ranks {r['I']}",
                           "reading: 'minor' = the two lowest ranks of beta at 40 km/h")


@finding("P44")
def _p44(ev: Evidence) -> Verdict:
    if (missing := _missing(ev, [40.0])) is not None:
        return missing
    rows, ok = [], []
    for q in ("dbeta_dKf", "dbeta_dI"):
        ext = [tt for tt in _extremum_times(ev, q, 40.0) if tt <= 0.5]
        zeros = [tt for tt in ev.zeros(q, 40.0, swing=0.0) if tt <= 0.5]
        ok.append(len(ext) >= 2 or (len(ext) >= 1 and len(zeros) >= 1))
        rows.append(f"{q}: extrema at {', '.join(f'{tt:.2f}' for tt in ext) or 'none'} s, zero points at "
                    f"{', '.join(f'{tt:.2f}' for tt in zeros) or 'none'} s")
    out = _count(ok, "sensitivities")
    return Verdict(out.verdict, "in 0-0.5 s at 40 km/h: " + "; ".join(rows),
                   "reading: 'oscillate in the first 0.5 s' = at least two extrema, or an extremum and a zero point, "
                   "in 0-0.5 s at 40 km/h; that this makes them matter is an interpretation, not tested")


@finding("P45")
def _p45(ev: Evidence) -> Verdict:
    if (missing := _unranked(ev, [("r", 40.0)])) is not None:
        return missing
    r = _ranks(ev, "r", 40.0, ["I"])
    ok = [x == 6 for x in r["I"]]
    return _under_criteria(ev, ok, "I last for r at 40 km/h", f"I ranks {r['I']}", "reading: rank 6 of 6")


@finding("P46")
def _p46(ev: Evidence) -> Verdict:
    if (missing := _unranked(ev, [(p["state"], float(p["speed_kmh"])) for p in _published().values()])) is not None:
        return missing
    ok, rows = [], []
    for crit in ev.criteria():
        firsts = [_names(ev.order(p["state"], p["speed_kmh"], crit))[0] for p in _published().values()]
        ok.append(all(f == "lr" for f in firsts))
        rows.append(f"{crit}: {', '.join(firsts)}")
    out = _count(ok, "criteria")
    return Verdict(out.verdict, f"rank 1 in Figs. 16-19 under {out.value}: " + "; ".join(rows),
                   "reading: lr has rank 1 in all four figures")


@finding("P47")
def _p47(ev: Evidence) -> Verdict:
    run = ev.run
    if not len(run.sweep_speeds):
        return Verdict(NOT_TESTED, "no speed sweep", "the run has no rank-change sweep (a nonlinear model, or "
                                                     "sweep_step_kmh=None)")
    rows, ok = [], []
    for crit in ev.criteria():
        sp = sorted(c.speed_kmh for c in run.rank_changes if c.criterion == crit and 40 <= c.speed_kmh <= 80)
        ok.append(any(35 <= s <= 65 for s in sp))
        rows.append(f"{crit}: swaps between 40 and 80 km/h at {', '.join(f'{s:.1f}' for s in sp) or 'none'}")
    out = _count(ok, "criteria")
    return Verdict(out.verdict, "; ".join(rows) + " km/h",
                   "reading: the order changes at 'about 40-60 km/h' (a swap of two design variables at 35-65 "
                   f"km/h) on the way from Figs. 16/17 (40 km/h) to 18/19 (80 km/h), under {out.value}")


@finding("P48")
def _p48(ev: Evidence) -> Verdict:
    sens = ev.run.model.coupled_names[ev.run.model.n_z:]
    n = {v: sum(1 for q in sens if ev.zeros(q, v)) for v in ev.speeds}
    total = sum(n.values())
    return Verdict(REPRODUCED if total else NOT, "sensitivities with zero points " + _speeds(ev, list(n.values())),
                   f"reading: sign changes swinging beyond {100 * analysis.COUNT_SWING:g}% of the peak exist; "
                   "that they "
                   "are critical for design is an interpretation, not tested")


def _mean_ranks(ev: Evidence, crit: str) -> dict[str, float]:
    """Mean rank of each design variable over Figs. 16-19 (their speeds must have been run)."""
    names = ev.run.model.parameter_names
    out = {n: 0.0 for n in names}
    for p in _published().values():
        order = _names(ev.order(p["state"], p["speed_kmh"], crit))
        for n in names:
            out[n] += (order.index(n) + 1) / len(_published())
    return out


@finding("P49", "P50")
def _p49(ev: Evidence) -> Verdict:
    # P49: lr and lf lead; P50: Kf and Kr lead the rest (the "second" group, whatever P49's verdict)
    lead, among = (("lr", "lf"), None) if ev.finding_id == "P49" else (("Kf", "Kr"), {"lr", "lf"})
    if (missing := _unranked(ev, [(p["state"], float(p["speed_kmh"])) for p in _published().values()])) is not None:
        return missing
    held, rows = [], []
    for crit in ev.criteria():
        mr = _mean_ranks(ev, crit)
        order = [n for n in sorted(mr, key=mr.__getitem__) if among is None or n not in among]
        held.append(sum(n in order[:2] for n in lead))
        rows.append(f"{crit}: " + ", ".join(f"{n} {mr[n]:.2f}" for n in sorted(mr, key=mr.__getitem__)))
    parts = len(lead) if ev.finding_id == "P49" else 1  # P49 holds in part with one of the two; P50 is one group
    full = [h == len(lead) for h in held]
    some = [h >= len(lead) - parts + 1 for h in held]
    verdict = REPRODUCED if all(full) else PARTLY if any(some) else NOT
    where = "the first two places" if among is None else "the first two places after lr and lf"
    got = ", ".join(f"{c}: {h} of {len(lead)}" for c, h in zip(ev.criteria(), held))
    return Verdict(verdict, "mean rank over Figs. 16-19: " + "; ".join(rows),
                   f"reading: {' and '.join(lead)} take {where} of the mean rank over the four figures ({got})")


@finding("P51")
def _p51(ev: Evidence) -> Verdict:
    run = ev.run
    if run.method not in ("cvodes", "vode-adams", "cvodes-sens"):
        return Verdict(NOT_TESTED, f"method {run.method}",
                       "this run is not integrated by an Adams method (the replays use the exact solution)")
    stats = [r.stats for r in run.results.values()]
    orders = [int(s["max_order_used"]) for s in stats if s.get("max_order_used") is not None]
    steps = [int(s["steps"]) for s in stats]
    # a fixed step would be the mean step; CVODES reports its last one
    varied = [abs(s["last_step"] - run.t[-1] / s["steps"]) > 0.01 * run.t[-1] / s["steps"]
              for s in stats if s.get("last_step")]
    variable_order = bool(orders) and max(orders) > 1
    step_text = (f"; last step differs from the mean step at {sum(varied)} of {len(varied)} speeds" if varied
                 else "; step sizes not reported")
    value = (f"{run.method}: one coupled system of {run.model.n_y} equations; steps {', '.join(map(str, steps))}; "
             f"largest order used {max(orders) if orders else 'not reported'}{step_text}")
    verdict = REPRODUCED if variable_order and varied and all(varied) else PARTLY
    return Verdict(verdict, value, "reading: states and sensitivities in one system, Adams-Moulton, with a largest "
                                   "order above 1 and a last step unlike the mean step (both observed)")


# ---- evaluation ----------------------------------------------------------------------------------------
CLAIM_COLUMNS = ("finding", "text", "equations", "verdict", "value", "why")


def evaluate(run: StudyRun, finite: pd.DataFrame, dynamics: pd.DataFrame | None = None) -> pd.DataFrame:
    """Every finding's verdict for one run: columns :data:`CLAIM_COLUMNS` (``equations`` is the run's label).

    A run whose sensitivity system is unstable gets NOT_TESTED for every finding about sensitivities (its
    sensitivities grow without bound: nothing about them means anything); its computed value is kept.
    """
    from dataclasses import replace

    texts = findings()["findings"]
    unstable = set(run.unstable_speeds)
    stable = [v for v in run.speeds if v not in unstable]
    # unstable at some speeds only (another vehicle): the findings about sensitivities are read at the stable
    # speeds; one about an unstable speed is not tested, and says so
    partial = bool(unstable) and bool(stable)
    base = Evidence(run, finite, dynamics)
    sens_base = Evidence(_at_speeds(run, stable), finite, dynamics) if partial else base
    rows = []
    for fid in texts:
        v = PREDICATES[fid](replace(sens_base if _reads_sensitivities(fid) else base, finding_id=fid))
        if not _reads_sensitivities(fid) or v.verdict == NOT_TESTED and not partial:
            pass
        elif partial:
            why = v.why.replace("which this run does not include", "where the vehicle is UNSTABLE (its "
                                "sensitivities grow without bound)")
            v = Verdict(v.verdict, v.value, f"{why}; read at the stable speeds: "
                        + ", ".join(f"{x:g}" for x in sorted(unstable)) + " km/h are UNSTABLE and left out")
        elif unstable:
            v = Verdict(NOT_TESTED, v.value, "not meaningful: the sensitivity system is UNSTABLE (its "
                                             f"sensitivities grow without bound); would be '{v.verdict}' ({v.why})")
        rows.append((fid, texts[fid], run.label, v.verdict, v.value, v.why))
    return pd.DataFrame(rows, columns=list(CLAIM_COLUMNS))


def _at_speeds(run: StudyRun, speeds: Sequence[float]) -> StudyRun:
    """``run`` restricted to ``speeds`` (results, steady states, tables, and the sweep between the lowest and the
    highest of them)."""
    from dataclasses import replace

    keep = set(speeds)
    lo, hi = min(keep), max(keep)
    sweep = np.asarray(run.sweep_speeds, dtype=float)
    return replace(run, results={v: r for v, r in run.results.items() if v in keep},
                   steady={v: x for v, x in run.steady.items() if v in keep},
                   growth={v: g for v, g in run.growth.items() if v in keep},
                   reference_error={v: e for v, e in run.reference_error.items() if v in keep},
                   rankings=run.rankings[run.rankings.speed_kmh.isin(keep)],
                   events=run.events[run.events.speed_kmh.isin(keep)],
                   sweep_speeds=sweep[(sweep >= lo) & (sweep <= hi)],
                   rank_changes=tuple(c for c in run.rank_changes if lo <= c.speed_kmh <= hi))


def _reads_sensitivities(fid: str) -> bool:
    return fid not in ("P1", "P2", "P3", "P51")


def counts(claims: pd.DataFrame) -> dict[str, int]:
    """Number of findings per verdict, in the order reproduced, partly, not, not tested."""
    return {k: int((claims.verdict == k).sum()) for k in (REPRODUCED, PARTLY, NOT, NOT_TESTED)}


# ---- finite perturbations ----------------------------------------------------------------------------
def finite_rankings(model: Any, params: Mapping[str, float], speeds: Sequence[float], steer: Any, t_end: float,
                    n_out: int, fraction: float = 0.01) -> pd.DataFrame:
    """Rankings of finite +-``fraction`` perturbations of each design variable (exact solution of Eq. 3).

    ``finite +1%``: ``z(b_j (1 + fraction)) - z(b)``; ``finite -1%``: ``z(b) - z(b_j (1 - fraction))`` (both signed
    like ``fraction b_j dz/db_j``). Finite perturbations integrate the state equations only, so the study's
    misprints in the sensitivity equations do not enter them. Columns as
    :func:`fwsens.products.rankings`, plus ``reading``.
    """

    derived = model.with_variant("") if model.variant else model
    b = np.array([params[n] for n in derived.parameter_names])
    nb = len(b)
    rows = []
    for v in speeds:
        P = np.tile(b, (2 * nb + 1, 1))
        for j in range(nb):
            P[1 + j, j] *= 1 + fraction
            P[1 + nb + j, j] *= 1 - fraction
        batch = simulate_batch(derived, P, np.full(len(P), float(v)), steer, t_end, n_out=n_out, method="exact")
        z = batch.states  # (n_vehicle, n_t, n_z)
        zs = np.array([steady_state(derived, p, float(v), steer.front_wheel_rad).z for p in P])
        t = batch.t
        for reading, d, ds in (("finite +1%", z[1:1 + nb] - z[0], zs[1:1 + nb] - zs[0]),
                               ("finite -1%", z[0] - z[1 + nb:], zs[0] - zs[1 + nb:])):
            hist = np.moveaxis(d, 0, -1)  # (n_t, n_z, n_b)
            for i, state in enumerate(derived.state_names):
                for crit in analysis.CRITERIA:
                    ranked = analysis.rank(t, hist[:, i, :], derived.parameter_names, crit, ds[:, i])
                    rows += [(float(v), state, crit, item.rank, item.parameter, item.value, reading)
                             for item in ranked]

    return pd.DataFrame(rows, columns=[*RANKING_COLUMNS, "reading"])


# ---- rankings side by side ---------------------------------------------------------------------------
COMPARISON_COLUMNS = ("figure", "state", "speed_kmh", "published", "equations", "reading", "criterion", "order",
                      "matches", "places", "near_ties", "meaningful")


def swap_speed(changes: Sequence[Any], state: str, criterion: str, a: str, b: str, near_kmh: float,
               within_kmh: float = 20.0) -> float | None:
    """The speed where design variables ``a`` and ``b`` swap places (a :class:`fwsens.study.RankChange`) in the
    ranking of ``state`` by ``criterion``, the first within ``within_kmh`` of ``near_kmh``; None if none."""
    for c in changes:
        if (c.state == state and c.criterion == criterion and {c.faster, c.slower} == {a, b}
                and abs(c.speed_kmh - near_kmh) <= within_kmh):
            return float(c.speed_kmh)
    return None


def near_ties(order: Sequence[tuple[str, float]]) -> list[tuple[str, str, float]]:
    """Adjacent entries of a ranking ``(name, value)`` whose magnitudes differ by less than :data:`NEAR_TIE`,
    as ``(a, b, relative difference)``."""
    out = []
    for (a, va), (b, vb) in zip(order[:-1], order[1:]):
        big = max(abs(va), abs(vb))
        if big > 0 and (abs(va) - abs(vb)) / big < NEAR_TIE:
            out.append((a, b, (abs(va) - abs(vb)) / big))
    return out


def ranking_comparison(runs: Sequence[StudyRun], finite: pd.DataFrame) -> pd.DataFrame:
    """Published vs computed order of Figs. 16-19 for each run (DDM) and each finite reading, under every criterion.

    ``matches``: the computed order is the published one; ``places``: how many of the six places agree;
    ``near_ties``: adjacent design variables within :data:`NEAR_TIE` of each other, as ``a/b d%`` with the
    speed where they swap (from the run's fine sweep) when it lies within 20 km/h; ``meaningful``: False for the
    DDM orders of a run whose sensitivity system is unstable (sensitivities that grow without bound).
    """
    rows = []
    evidence = [Evidence(r, finite) for r in runs]
    for fig, pub in _published().items():
        state, v, published = pub["state"], float(pub["speed_kmh"]), list(pub["order"])
        sources: list[tuple[str, str, Evidence]] = [(r.label, "derivative", evidence[i]) for i, r in enumerate(runs)]
        sources += [("Eq. 3 (no sensitivity equations)", reading, evidence[0]) for reading in READINGS[1:]]
        for label, reading, ev in sources:
            for crit in ev.criteria():
                order = ev.order(state, v, crit, reading)
                if not order:
                    continue
                names = _names(order)
                ties = []
                for a, b, d in near_ties(order):
                    swap = swap_speed(ev.run.rank_changes, state, crit, a, b, v) if reading == "derivative" else None
                    ties.append(f"{a}/{b} {100 * d:.1f}%" + (f" (swap at {swap:.1f} km/h)" if swap is not None else ""))
                meaningful = reading != "derivative" or not ev.run.unstable_speeds
                rows.append((fig, state, v, " > ".join(published), label, reading, crit, " > ".join(names),
                             names == published, _agreement(names, published), "; ".join(ties), meaningful))
    return pd.DataFrame(rows, columns=list(COMPARISON_COLUMNS))


def ranking_sentence(comparison: pd.DataFrame) -> str:
    """One sentence, derived from the comparison: which combination reproduces all four published orders (orders of
    an unstable sensitivity system are left out: they mean nothing)."""
    n_fig = comparison.figure.nunique()
    by = comparison[comparison.meaningful].groupby(["equations", "reading", "criterion"], sort=False).matches.sum()
    full = [k for k, n in by.items() if n == n_fig]
    if full:
        return ("All four published orders (Figs. 16-19) are reproduced by: "
                + "; ".join(f"{e}, {r}, {c} criterion" for e, r, c in full) + ".")
    best = by.max()
    tops = [k for k, n in by.items() if n == best]
    return (f"No combination of equations, reading and criterion reproduces all four published orders; "
            f"the closest reproduce {int(best)} of {n_fig}: " + "; ".join(f"{e}, {r}, {c}" for e, r, c in tops) + ".")
