"""Global sensitivity over parameter ranges and first-order uncertainty propagation.

* :func:`sobol` and :func:`morris`: SALib's samplers and estimators (SALib problem
  definition: names, bounds, optional distributions) driven by the batched
  solver (``method="auto"``: exact for a linear model, the CVODES batch in C
  for a nonlinear one), for a scalar quantity of the response: any state or output reduced to one number, or a
  callable (:func:`quantity_function`).
* :func:`propagate`: the variance of every state from independent parameter
  variances through the DDM sensitivities, ``var z_i(t) = sum_j (dz_i/db_j)^2 sigma_j^2``
  (first order), checked against Monte Carlo in the tests.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fwsens import _core, _display
from fwsens._resources import require_extra
from fwsens._validation import Choice, Integer, Interval, check_keys, show
from fwsens.model.core import Model, ParamsLike
from fwsens.model.inputs import Maneuver, evaluate_table
from fwsens.simulation.core import BatchResult, growth_rates, simulate, simulate_batch
from fwsens.units import KMH

SPREAD = Interval(0, 1)
STD = Interval(0, lower_open=False)

#: Reductions of a state's or output's history to one number per vehicle (``"<name>_<reduction>"``; a time:
#: ``"<name>@<t>"``, linear between the output times).
REDUCTIONS = ("final", "peak", "rms")
#: Quantities of the study's model by their historic names (any state or output of any model works the same way).
QUANTITIES = ("r_final", "beta_final", "r_peak", "r_rms")


def _reduce(x: np.ndarray, t: np.ndarray, how: str) -> np.ndarray:
    """One number per row of ``x`` (N, n_t): the final value, the signed peak (largest magnitude), or the rms."""
    if how == "final":
        return x[:, -1].copy()
    if how == "peak":
        return x[np.arange(len(x)), np.argmax(np.abs(x), axis=1)]
    return np.sqrt(np.trapezoid(x**2, t, axis=1) / (t[-1] - t[0]))


def quantity_function(model: Model, quantity: str | Callable[[BatchResult], Any], steer: Maneuver | None = None
                      ) -> tuple[str, Callable[[BatchResult], np.ndarray]]:
    """``(label, reduce)``: the scalar quantity of the response that global indices are computed for, as a function
    of a batch (N vehicles at once; :func:`fwsens.simulate_batch`'s ``reduce=``).

    ``quantity`` is ``"<name>_<reduction>"`` with ``name`` a state (``"r"``, ``"phi"``) or an output (``"a_y"``,
    ``"alpha_f"``) of the model and a reduction of :data:`REDUCTIONS` (``"phi_peak"``, ``"a_y_rms"``), or
    ``"<name>@<t>"`` (the value at ``t`` seconds, linear between the output times), or a callable of a
    :class:`fwsens.BatchResult` that returns one finite number per vehicle (it must not keep the batch's
    arrays). Outputs are evaluated from the generated output kernel along every solution (slower than a state).
    """
    if callable(quantity):
        label = getattr(quantity, "__name__", "quantity")

        def custom(b: BatchResult) -> np.ndarray:
            out = np.array(quantity(b), dtype=float)  # a copy: the chunk's buffer is reused
            if out.shape != (len(b.coupled),):
                raise ValueError(f"quantity {label}: returned shape {out.shape}; accepted one number per vehicle "
                                 f"({len(b.coupled)},)")
            return out
        return label, custom
    if not isinstance(quantity, str):
        raise ValueError(f"quantity = {quantity!r}: accepted '<state or output>_<{'|'.join(REDUCTIONS)}>', "
                         "'<state or output>@<t>' or a callable of a BatchResult")
    names = (*model.state_names, *model.output_names)
    at: float | None = None
    if "@" in quantity:
        name, _, when = quantity.partition("@")
        try:
            at = float(when)
        except ValueError:
            raise ValueError(f"quantity = {quantity!r}: {when!r} is not a time in s") from None
        how = "at"
    else:
        name, _, how = quantity.rpartition("_")
    if name not in names or (how not in REDUCTIONS and at is None):
        raise ValueError(f"quantity = {quantity!r}: accepted '<name>_<{'|'.join(REDUCTIONS)}>' or '<name>@<t>' with "
                         f"name one of {', '.join(names)} (model {model.name}), or a callable of a BatchResult")

    def history(b: BatchResult) -> np.ndarray:
        if name in model.state_names:
            return b.states[:, :, model.state_names.index(name)]
        if steer is None:
            raise ValueError(f"quantity {quantity!r}: an output needs the manoeuvre")
        j = model.output_names.index(name)
        times, values = steer.table()
        u = evaluate_table(times, values, b.t)
        cap = model.capsule()
        out = np.empty((len(b.coupled), len(b.t)))
        for i in range(len(b.coupled)):
            c = np.array([b.speeds_kmh[i] * KMH])
            for k, tk in enumerate(b.t):
                out[i, k] = _core.call_kernel(cap, "out", float(tk), b.states[i, k], b.params[i], c, u[k])[j]
        return out

    def reduce(b: BatchResult) -> np.ndarray:
        x = history(b)
        if at is None:
            return _reduce(x, b.t, how)
        if not (b.t[0] <= at <= b.t[-1]):
            raise ValueError(f"quantity = {quantity!r}: t = {at:g} s is outside the run [{b.t[0]:g}, {b.t[-1]:g}] s")
        return np.array([np.interp(at, b.t, row) for row in x])
    return quantity, reduce


def problem(model: Model, *, spread: float = 0.1, bounds: Mapping[str, tuple[float, float]] | None = None,
            names: Sequence[str] | None = None) -> dict[str, Any]:
    """A SALib problem: uniform ranges ``nominal +- spread |nominal|`` unless ``bounds`` gives them (a negative
    nominal, a curvature factor E = -0.5, gives (-0.55, -0.45); a nominal of 0 needs its bounds).

    ``names`` selects the design variables that vary (the others stay nominal).
    """
    names = list(model.parameter_names if names is None else names)
    unknown = sorted(set(map(str, names)) - set(model.parameter_names)
                     | set(map(str, bounds or {})) - set(model.parameter_names))
    if unknown:
        raise ValueError(f"problem: unknown design variable(s) {unknown}; "
                         f"accepted {list(model.parameter_names)}")
    spread = SPREAD.check(spread, "spread")
    out = []
    for n in names:
        nominal = model.nominal[n]
        pair = (bounds or {}).get(n, (nominal - spread * abs(nominal), nominal + spread * abs(nominal)))
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            raise ValueError(f"bounds[{n!r}] = {show(pair)}: accepted a pair (lower, upper)")
        lo = Interval().check(pair[0], f"bounds[{n!r}][0]")
        hi = Interval().check(pair[1], f"bounds[{n!r}][1]")
        if not (lo < hi):
            raise ValueError(f"bounds[{n!r}] = ({lo}, {hi}): accepted lower < upper")
        model.params_vector({n: lo})
        model.params_vector({n: hi})  # both ends must be valid vehicles
        out.append([float(lo), float(hi)])
    return {"num_vars": len(names), "names": names, "bounds": out}


#: What :func:`sobol` and :func:`morris` do with samples that are unstable at the speed (a vehicle beyond its
#: critical speed: its response grows without bound, and a few such samples dominate every variance).
UNSTABLE = ("fail", "exclude", "keep")


def unstable_samples(model: Model, P: np.ndarray, speed_kmh: float) -> np.ndarray:
    """Mask of the rows of ``P`` (vehicles, (N, n_b)) whose system matrix at rest has an eigenvalue with a positive
    real part at ``speed_kmh`` (their states grow without bound: beyond the critical speed; for a nonlinear model:
    its linearisation at rest). A neutral mode (an eigenvalue 0, returned as rounding: a coasting car's speed) is
    not growth, by the rule of :class:`fwsens.UnstableRunWarning` (:func:`fwsens.simulation.core.growth_rates`)."""

    capsule, y, u = model.capsule(), np.zeros(model.n_y), np.zeros(len(model.inputs))
    c = np.array([speed_kmh * KMH])
    A = np.array([_core.call_kernel(capsule, "A", 0.0, y, b, c, u) for b in np.asarray(P, dtype=float)])
    A = A.reshape(len(P), model.n_z, model.n_z)
    return growth_rates(A) > 0


def _require_salib() -> None:
    require_extra("global", ("SALib",), "global sensitivity (Sobol, Morris)", ["SALib>=1.4"])


def _check_groups(prob: dict[str, Any], what: str) -> None:
    """Refuse SALib groups that join variables: the estimator units (which unstable='exclude' drops) would be of
    the groups' size. (SALib's Morris sampler writes one group per variable into the problem: that is fine.)"""
    groups = prob.get("groups")
    if groups is not None and len(set(groups)) != prob["num_vars"]:
        raise ValueError(f"{what}: problem 'groups' are not supported (the estimator units would be of the groups' "
                         "size); accepted a problem without groups, as problem() builds it")


@dataclass(frozen=True)
class _Evaluated:
    X: np.ndarray  # the samples solved (without an excluded group)
    Y: np.ndarray
    unstable: int  # samples of the design that are unstable
    excluded: int  # samples left out with their group


def _evaluate(model: Model, prob: dict[str, Any], X: np.ndarray, speed_kmh: float, steer: Maneuver, t: Any,
              quantity: str | Callable[[BatchResult], Any], base: ParamsLike, method: str, unstable: str, group: int,
              what: str,
              unit: str) -> _Evaluated:
    """Solve the samples ``X``; ``group``: rows of one estimator ``unit`` (a Saltelli block, a Morris trajectory)."""
    _, reduce = quantity_function(model, quantity, steer)
    unstable = Choice(UNSTABLE).check(unstable, "unstable")
    b0 = model.params_vector(base)
    P = np.tile(b0, (len(X), 1))
    for k, n in enumerate(prob["names"]):
        P[:, model.parameter_names.index(n)] = X[:, k]
    bad = unstable_samples(model, P, speed_kmh) if model.n_z else np.zeros(len(P), bool)
    n_bad, excluded = int(bad.sum()), 0
    if n_bad and unstable == "fail":
        first = P[int(np.argmax(bad))]
        example = ", ".join(f"{n}={first[model.parameter_names.index(n)]:.4g}" for n in prob["names"])
        raise ValueError(
            f"{what}: {n_bad} of {len(P)} samples ({100 * n_bad / len(P):.2g} %) are unstable at {speed_kmh:g} km/h "
            f"(e.g. {example}); their growing responses would dominate the indices; accepted: unstable='exclude' "
            f"(leave out each {unit} of {group} samples that holds one), unstable='keep' (use them, counted in the "
            "result), or narrower bounds")
    if n_bad and unstable == "exclude":
        drop = np.repeat(bad.reshape(-1, group).any(axis=1), group)
        excluded = int(drop.sum())
        if excluded == len(P):
            raise ValueError(f"{what}: every {unit} holds an unstable vehicle at {speed_kmh:g} km/h "
                             f"({n_bad} of {len(P)} samples); accepted: narrower bounds or another speed")
        P, X = P[~drop], X[~drop]
    parts = simulate_batch(model, P, speed_kmh, steer, t, method=method, reduce=reduce)
    return _Evaluated(X, np.concatenate(parts), n_bad, excluded)


@dataclass(frozen=True)
class Indices:
    """Global sensitivity indices of one scalar quantity, with SALib's own result kept.

    Attributes
    ----------
    names
        The design variables that vary (the problem's ``names``).
    values
        Index arrays by name: ``S1``, ``S1_conf``, ``ST``, ``ST_conf`` (Sobol) or ``mu``,
        ``mu_star``, ``sigma``, ``mu_star_conf`` (Morris).
    evaluations
        Number of model solves.
    method
        ``"sobol"`` or ``"morris"``.
    quantity
        The response quantity (:func:`quantity_function`: ``"r_final"``, ``"phi_peak"``, ``"a_y@1.5"``, or the
        label of a callable).
    unstable
        Samples of the design that were unstable at the speed (see :data:`UNSTABLE`).
    excluded
        Samples left out with their Saltelli block or Morris trajectory (``unstable="exclude"``); the
        indices are estimated from the others.
    salib
        SALib's ``ResultDict`` as its analyser returned it (all its keys, e.g. ``S2`` of Sobol);
        see :meth:`to_salib`.
    """

    names: tuple[str, ...]
    values: dict[str, np.ndarray]  # e.g. S1, S1_conf, ST, ST_conf or mu_star, mu_star_conf, sigma
    evaluations: int
    method: str = ""
    quantity: str = ""
    salib: Any = field(default=None, repr=False, compare=False)
    unstable: int = 0
    excluded: int = 0

    def to_salib(self) -> Any:
        """SALib's own ``SALib.util.results.ResultDict`` (a dict with ``to_df()`` and ``plot()``).

        Returns
        -------
        SALib.util.results.ResultDict
            The analyser's result; for Indices built by hand, one made from :attr:`values` and :attr:`names`.

        Raises
        ------
        ImportError
            If SALib is not installed (the ``[global]`` extra): :class:`fwsens.errors.MissingDependencyError`,
            naming the command that installs it.
        """
        if self.salib is not None:
            return self.salib
        _require_salib()
        from SALib.util.results import ResultDict

        out = ResultDict({k: np.asarray(v) for k, v in self.values.items()})
        out["names"] = list(self.names)
        return out

    def to_df(self) -> Any:
        """SALib's tables of the indices (``to_salib().to_df()``).

        Returns
        -------
        pandas.DataFrame or list of pandas.DataFrame
            One frame indexed by design variable (Morris), or SALib's list of frames (Sobol:
            total, first and second order).
        """
        return self.to_salib().to_df()

    def plot(self, ax: Any = None) -> Any:
        """SALib's bar chart of the indices (``to_salib().plot(ax)``).

        Parameters
        ----------
        ax
            A matplotlib Axes (or SALib's list of them for Sobol); None: a new figure.

        Returns
        -------
        matplotlib.axes.Axes or list
            What SALib's ``ResultDict.plot`` returns.
        """
        return self.to_salib().plot(ax=ax)

    def __repr__(self) -> str:
        """One line: method, quantity, solves and the main index per design variable.

        Returns
        -------
        str
            E.g. ``<fwsens Indices sobol of r_final, 28672 solves: S1 m=0.05, I=0.001, ...>``.
        """
        key = next((k for k in ("S1", "mu_star") if k in self.values), None)
        main = "" if key is None else ": " + key + " " + ", ".join(
            f"{n}={float(v):.3g}" for n, v in list(zip(self.names, self.values[key], strict=False))[:8])
        what = " ".join(filter(None, (self.method, f"of {self.quantity}" if self.quantity else "")))
        flag = ""
        if self.unstable:
            flag = f", {self.unstable} unstable samples" + (f" ({self.excluded} excluded)" if self.excluded else
                                                             " (kept)")
        return f"<fwsens Indices {what + ', ' if what else ''}{self.evaluations} solves{flag}{main}>"

    def _repr_html_(self) -> str:
        """A small HTML table: one row per design variable, one column per index.

        Returns
        -------
        str
            HTML (escaped).
        """

        keys = [k for k, v in self.values.items() if np.ndim(v) == 1 and len(v) == len(self.names)]
        body = [(n, *(_display.num(self.values[k][j]) for k in keys)) for j, n in enumerate(self.names)]
        return _display.table(f"Indices ({self.method or 'global'})",
                              [("quantity", self.quantity), ("solves", self.evaluations),
                               ("unstable samples", self.unstable), ("excluded", self.excluded)],
                              ("name", *keys), body)


def sobol(model: Model, prob: dict[str, Any], *, speed_kmh: float, steer: Maneuver, t: Any = 3.0,
          quantity: str | Callable[[BatchResult], Any] = "r_final", n_base: int = 1024, seed: int = 0,
          base: ParamsLike = None, method: str = "auto", unstable: str = "fail") -> Indices:
    """First-order and total Sobol indices (Saltelli sampling, n_base (2 d + 2) solves).

    The solves are one :func:`fwsens.simulate_batch` with ``method`` (as there; ``auto``: exact for a
    linear model, cvodes - vehicles in C on every CPU - for a nonlinear one). Samples unstable at the
    speed (beyond the critical speed) are counted first; ``unstable``: ``"fail"`` (a ValueError with
    the count and an example), ``"exclude"`` (each Saltelli block of 2 d + 2 samples that holds one is
    left out; the estimators use the other blocks: the kept (A, B) pairs are those whose every cross
    combination is stable, a sample biased toward the interior of the stable region and no longer a
    product of the ranges, so read such indices as indicative) or ``"keep"`` (solved as they are). The
    result records ``unstable`` and ``excluded``.

    Returns
    -------
    Indices
        ``values`` S1, S1_conf, ST, ST_conf; SALib's own ``ResultDict`` (with S2) via
        :meth:`Indices.to_salib` (``to_df()``, ``plot()``).

    Raises
    ------
    ValueError
        If a count, the seed or ``quantity`` is invalid.
    ImportError
        If SALib is not installed (the ``[global]`` extra): :class:`fwsens.errors.MissingDependencyError`,
        naming the command that installs it.
    """
    _require_salib()
    from SALib.analyze import sobol as analyze
    from SALib.sample import sobol as sample

    _check_groups(prob, "sobol")
    label, _ = quantity_function(model, quantity, steer)  # refused before any sample
    n_base = Integer(1).check(n_base, "n_base")
    seed = Integer(0).check(seed, "seed")
    X = sample.sample(prob, n_base, calc_second_order=True, seed=seed)
    ev = _evaluate(model, prob, X, speed_kmh, steer, t, quantity, base, method, unstable,
                   2 * prob["num_vars"] + 2, "sobol", "Saltelli block")
    r = analyze.analyze(prob, ev.Y, calc_second_order=True, seed=seed)
    keys = ("S1", "S1_conf", "ST", "ST_conf")
    return Indices(tuple(prob["names"]), {k: np.asarray(r[k]) for k in keys}, len(ev.Y), "sobol", label, r,
                   ev.unstable, ev.excluded)


def morris(model: Model, prob: dict[str, Any], *, speed_kmh: float, steer: Maneuver, t: Any = 3.0,
           quantity: str | Callable[[BatchResult], Any] = "r_final", trajectories: int = 200, levels: int = 4,
           seed: int = 0, base: ParamsLike = None, method: str = "auto", unstable: str = "fail") -> Indices:
    """Morris elementary effects: mu_star (importance) and sigma (interaction / nonlinearity).

    The solves are one :func:`fwsens.simulate_batch` with ``method``, unstable samples handled as by
    :func:`sobol` (``"exclude"`` leaves out each trajectory of d + 1 samples that holds one).

    Returns
    -------
    Indices
        ``values`` mu, mu_star, sigma, mu_star_conf; SALib's own ``ResultDict`` via
        :meth:`Indices.to_salib` (``to_df()``, ``plot()``).

    Raises
    ------
    ValueError
        If a count, the seed or ``quantity`` is invalid.
    ImportError
        If SALib is not installed (the ``[global]`` extra): :class:`fwsens.errors.MissingDependencyError`,
        naming the command that installs it.
    """
    _require_salib()
    from SALib.analyze import morris as analyze
    from SALib.sample import morris as sample

    _check_groups(prob, "morris")
    label, _ = quantity_function(model, quantity, steer)  # refused before any sample
    trajectories = Integer(2).check(trajectories, "trajectories")
    levels = Integer(2).check(levels, "levels")
    seed = Integer(0).check(seed, "seed")
    X = sample.sample(prob, trajectories, num_levels=levels, seed=seed)
    ev = _evaluate(model, prob, X, speed_kmh, steer, t, quantity, base, method, unstable, prob["num_vars"] + 1,
                   "morris", "trajectory")
    r = analyze.analyze(prob, ev.X, ev.Y, num_levels=levels, seed=seed)
    keys = ("mu", "mu_star", "sigma", "mu_star_conf")
    return Indices(tuple(prob["names"]), {k: np.asarray(r[k]) for k in keys}, len(ev.Y), "morris", label, r,
                   ev.unstable, ev.excluded)


@dataclass(frozen=True)
class Propagated:
    t: np.ndarray
    mean: np.ndarray  # (n_t, n_z): the nominal response (first order)
    std: np.ndarray  # (n_t, n_z)
    contributions: np.ndarray  # (n_t, n_z, n_b): (dz/db_j sigma_j)^2, sums to the variance

    def __repr__(self) -> str:
        """One line: grid and array shapes.

        Returns
        -------
        str
            The summary (no arrays).
        """

        n_t, n_z, n_b = self.contributions.shape
        return (f"<fwsens Propagated: n_t {n_t}, t {_display.span(self.t)}, {n_z} states, "
                f"{n_b} design variables; mean, std (n_t, n_z), contributions (n_t, n_z, n_b)>")

    def _repr_html_(self) -> str:
        """A small HTML table: the largest standard deviation of each state.

        Returns
        -------
        str
            HTML (escaped).
        """

        body = [(i, _display.num(np.max(self.std[:, i])) if len(self.t) else "") for i in range(self.std.shape[1])]
        return _display.table("Propagated", [("time", f"{_display.span(self.t)}, {len(self.t)} points")],
                              ("state #", "max std"), body)


def propagate(model: Model, params: ParamsLike, std: Mapping[str, float], *, speed_kmh: float, steer: Maneuver,
              t: Any = 3.0, method: str = "auto") -> Propagated:
    """First-order uncertainty of the states from independent design-variable standard deviations.

    One :func:`fwsens.simulate` with ``method`` (``auto``: exact for a linear model, cvodes otherwise).

    Examples
    --------
    >>> import fwsens
    >>> from fwsens.global_sensitivity import propagate
    >>> m = fwsens.load_model("bicycle_fws")
    >>> p = propagate(m, None, {"m": 13.0, "Kf": 400.0}, speed_kmh=80, steer=fwsens.maneuvers.StepSteer())
    >>> p.std.shape
    (301, 2)
    """
    if not isinstance(std, Mapping):
        raise ValueError(f"std = {show(std)}: accepted a mapping of design variable names to standard deviations")
    check_keys(std, model.parameter_names, where="std:", noun="design variable")
    sig = np.zeros(model.n_b)
    for n, s in std.items():
        sig[model.parameter_names.index(n)] = STD.check(s, f"std[{n!r}]")
    res = simulate(model, params, speed_kmh=speed_kmh, steer=steer, t=t, method=method)
    contrib = (res.sensitivities * sig) ** 2
    return Propagated(res.t, res.states, np.sqrt(contrib.sum(axis=2)), contrib)
