"""The API contract (issue 16): every bad input is a one-line ValueError naming the field and the accepted
range; every solver failure a SolverError; no silent NaN and no overwritten reduce result on any path."""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import pytest

import fwsens
from fwsens.model.inputs import StepSteer
from fwsens.simulation.core import BatchResult
from fwsens.solvers import INTEGRATORS

STUDY = StepSteer(steering_wheel_deg=60, ratio=15)


def one_line_value_error(call, match: str) -> str:
    with pytest.raises(ValueError, match=match) as info:
        call()
    assert type(info.value) is ValueError and "\n" not in str(info.value)
    return str(info.value)


# ---- simulate --------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", INTEGRATORS)
@pytest.mark.parametrize("max_steps", [2 ** 63, 2 ** 31, 0, -5])
def test_max_steps_out_of_range(model, method, max_steps):
    one_line_value_error(
        lambda: fwsens.simulate(model, speed_kmh=80, steer=STUDY, method=method, max_steps=max_steps),
        rf"^max_steps = {max_steps} is out of range; accepted an integer in \[1, 2147483647\] or None",
    )


@pytest.mark.parametrize("z0", [[1j, 0.0], np.array([0.1 + 0j, 0.0]), {"beta": 0.1}, "ab", [True, 0.0], None],
                         ids=["complex", "complex-array", "dict", "str", "bool", "none-ok"])
def test_z0_must_be_real_numbers(model, z0):
    call = lambda: fwsens.simulate(model, speed_kmh=80, steer=STUDY, method="exact", z0=z0)  # noqa: E731
    if z0 is None:
        assert np.all(np.isfinite(call().coupled))
        return
    one_line_value_error(call, r"^z0.* is not a number; accepted 2 finite values for \['beta', 'r'\]$")


@pytest.mark.parametrize("method", ["exact", *INTEGRATORS])
def test_atol_zero_is_refused_with_the_reason(model, method):
    msg = one_line_value_error(
        lambda: fwsens.simulate(model, speed_kmh=80, steer=STUDY, method=method, atol=0),
        r"^atol = 0 is out of range; accepted \(0, 1\) ",
    )
    assert "start at 0" in msg


def test_rtol_zero_with_a_positive_atol_works(model):
    res = fwsens.simulate(model, speed_kmh=80, steer=STUDY, method="cvodes", rtol=0, atol=1e-10)
    assert np.all(np.isfinite(res.coupled))


@pytest.mark.parametrize("params, match", [
    ([True] * 6, r"^params\['m'\] = True is not a number; accepted \(0, inf\) kg$"),
    ({"m": True}, r"^params\['m'\] = True is not a number; accepted \(0, inf\) kg$"),
    ([1500 + 1j, 2100, 40000, 30000, 1.01, 1.65], r"^params\['m'\] = \(1500\+1j\) is not a number"),
    (np.array([1500, 2100, 40000, 30000, 1.01, 1.65], dtype=complex), r"^params\['m'\] = \(1500\+0j\) is not a number"),
    ([1500, 2100, 40000, 30000, 1.01, None], r"^params\['lr'\] = None is not a number; accepted \(0, inf\) m$"),
])
def test_params_must_be_real_numbers(model, params, match):
    one_line_value_error(lambda: fwsens.simulate(model, params, speed_kmh=80, steer=STUDY, method="exact"), match)


@pytest.mark.parametrize("speed", [True, np.bool_(True), 80j, [80], {"v": 80}, 10 ** 400])
def test_speed_must_be_a_real_number(model, speed):
    one_line_value_error(lambda: fwsens.simulate(model, speed_kmh=speed, steer=STUDY, method="exact"),
                         r"^speed_kmh = .* is (not a number|out of range); accepted \(0, 540\] km/h$")


def test_no_speed_is_one_line_naming_both_keywords(model):
    one_line_value_error(lambda: fwsens.simulate(model, speed_kmh=None, steer=STUDY, method="exact"),
                         r"^give the speed once, as speed_kmh= \(km/h\) or V_mps= \(m/s\); got neither$")


@pytest.mark.parametrize("t", [[0, 1j], [0.0, 1.0 + 0j], [0, True], {"end": 3}, [[0, 1], [2]]],
                         ids=["complex", "complex-float", "bool", "dict", "ragged"])
def test_output_times_must_be_real_numbers(model, t):
    one_line_value_error(lambda: fwsens.simulate(model, speed_kmh=80, steer=STUDY, t=t, method="exact"), r"^t")


# ---- simulate_batch / iter_batch ---------------------------------------------------------------------

@pytest.fixture()
def P(nominal):
    return np.tile(nominal, (3, 1))


@pytest.mark.parametrize("speeds", [{"a": 1}, 80j, [80, 80j, 80], True, [80, True, 80], "80", None],
                         ids=["dict", "complex", "complex-entry", "bool", "bool-entry", "str", "none"])
def test_batch_speeds_must_be_real_numbers(model, P, speeds):
    one_line_value_error(lambda: fwsens.simulate_batch(model, P, speeds, STUDY),
                         r"^speeds_kmh(\[\d\])? = .* is not a number; accepted \(0, 540\] km/h$")


@pytest.mark.parametrize("make, match", [
    (lambda P: P.astype(bool), r"^params\[0, 0\] \(m\) = True is not a number; accepted \(0, inf\) kg$"),
    (lambda P: P.astype(complex), r"^params\[0, 0\] \(m\) = \(1300\+0j\) is not a number"),
    (lambda P: np.where(np.arange(6) == 2, 1j, P), r"^params\[0, 2\] \(Kf\) = 1j is not a number"),
    (lambda P: [list(P[0]), list(P[1][:5])], r"^params: accepted an array of numbers of shape \(N, 6\)"),
    (lambda P: [[True] * 6] * 3, r"^params\[0, 0\] \(m\) = True is not a number"),
], ids=["bool-array", "complex-array", "complex-entry", "ragged", "bool-lists"])
def test_batch_params_must_be_real_numbers(model, P, make, match):
    one_line_value_error(lambda: fwsens.simulate_batch(model, make(P), 80, STUDY), match)


@pytest.mark.parametrize("entry", ["simulate_batch", "iter_batch"])
@pytest.mark.parametrize("chunk_size", [True, 0, 2.0, "8", None])
def test_chunk_size_must_be_a_positive_integer(model, P, entry, chunk_size):
    def call():
        out = getattr(fwsens, entry)(model, P, 80, STUDY, chunk_size=chunk_size)
        return out if entry == "simulate_batch" else list(out)

    one_line_value_error(call, r"^chunk_size = .* accepted an integer in \[1, inf\)$")


@pytest.mark.parametrize("reduce", [
    lambda c: c.states[:, -1, 1],
    lambda c: {"r": c.states[:, -1, 1], "beta": c.states[:, -1, 0]},
    lambda c: (c.states[:, -1, 1], c.sensitivities[:, -1]),
    lambda c: [c.states[:, -1, 1], {"nested": (c.coupled[:, -1, :2],)}],
    lambda c: collections.namedtuple("Final", "r beta")(c.states[:, -1, 1], c.states[:, -1, 0]),
    lambda c: c,
    lambda c: _Holder(c.states[:, -1]),
], ids=["array", "dict", "tuple", "nested", "namedtuple", "chunk", "object"])
def test_reduce_results_are_never_overwritten_by_later_chunks(model, nominal, reduce):
    """A dict or tuple of views into the chunk buffer was overwritten by later chunks (errors up to 0.34)."""
    P = nominal * np.linspace(0.8, 1.2, 7)[:, None]
    speeds = np.linspace(40, 120, 7)
    full = fwsens.simulate_batch(model, P, speeds, STUDY)
    parts = fwsens.simulate_batch(model, P, speeds, STUDY, chunk_size=2, reduce=reduce)
    assert len(parts) == 4
    final = full.coupled[:, -1]
    for k, part in enumerate(parts):
        want = final[2 * k: 2 * k + 2]
        got = _leaves(part)
        assert got, part
        for leaf in got:
            assert leaf.shape[0] == len(want)
            assert np.array_equal(leaf.reshape(len(want), -1), _expected(leaf, want, full, k))


@dataclasses.dataclass
class _Holder:
    """A dataclass of the user holding a view: its arrays are copied too."""

    final: np.ndarray


def _leaves(obj):
    if isinstance(obj, np.ndarray):
        return [obj]
    if isinstance(obj, BatchResult):
        return [obj.coupled]
    if isinstance(obj, _Holder):
        return [obj.final]
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _leaves(v)]
    if isinstance(obj, (list, tuple)):
        return [x for v in obj for x in _leaves(v)]
    return []


def _expected(leaf, want, full, k):
    """What the leaf of chunk k must hold, recomputed from the whole batch."""
    rows = slice(2 * k, 2 * k + len(want))
    flat = leaf.reshape(len(want), -1)
    for candidate in (full.coupled[rows], full.coupled[rows, -1], full.coupled[rows, -1, :2], full.states[rows, -1, 1],
                      full.states[rows, -1, 0], full.sensitivities[rows, -1]):
        c = candidate.reshape(len(want), -1)
        if c.shape == flat.shape and np.array_equal(c, flat):
            return c
    return full.coupled[rows].reshape(len(want), -1)[:, : flat.shape[1]]


class _Opaque:
    """Not a container or dataclass: the documented case where the reduction must copy what it keeps."""

    def __init__(self, final: np.ndarray) -> None:
        self.final = final


def test_reduce_chunk_is_valid_during_the_call_only(model, nominal):
    """The documented contract: a view kept in an object fwsens does not know is overwritten by the next chunk
    (the buffer is reused), and the same reduction with a copy keeps every chunk's values."""
    P = nominal * np.linspace(0.8, 1.2, 4)[:, None]
    full = fwsens.simulate_batch(model, P, 80, STUDY)
    views = fwsens.simulate_batch(model, P, 80, STUDY, chunk_size=2, reduce=lambda c: _Opaque(c.states[:, -1]))
    copies = fwsens.simulate_batch(model, P, 80, STUDY, chunk_size=2,
                                   reduce=lambda c: _Opaque(c.states[:, -1].copy()))
    assert np.array_equal(np.concatenate([o.final for o in copies]), full.states[:, -1])
    assert np.array_equal(views[0].final, views[1].final)  # one buffer: the first chunk's view shows the last


def test_reduce_buffer_is_reused_when_results_are_copies(model, nominal, monkeypatch):
    """Memory stays bounded by one chunk when the reduction keeps no view (the common case)."""
    allocations = []
    real_empty = np.empty

    def counting_empty(shape, *args, **kwargs):
        if isinstance(shape, tuple) and len(shape) == 3:
            allocations.append(shape)
        return real_empty(shape, *args, **kwargs)

    monkeypatch.setattr(fwsens.simulation.core.np, "empty", counting_empty)
    P = np.tile(nominal, (10, 1))
    fwsens.simulate_batch(model, P, 80, STUDY, chunk_size=2, reduce=lambda c: c.states[:, -1, 1].copy())
    assert allocations == [(2, 301, 14)]


# ---- no silent NaN on any path ----------------------------------------------------------------------

@pytest.fixture()
def P_bad(nominal):
    P = np.tile(nominal, (9, 1))
    P[6, 0] = 1e-300  # m: the exact propagator overflows
    return P


@pytest.mark.parametrize("method", ["exact", "fd"])
@pytest.mark.parametrize("how", ["whole", "reduce", "iter"])
def test_batch_non_finite_row_is_named(model, P_bad, method, how):
    def call():
        if how == "iter":
            return [c for _, c in fwsens.iter_batch(model, P_bad, 80, STUDY, chunk_size=4, method=method)]
        return fwsens.simulate_batch(model, P_bad, 80, STUDY, chunk_size=4, method=method,
                                     reduce=(lambda c: c.states[:, -1].copy()) if how == "reduce" else None)

    with pytest.raises(fwsens.SolverError, match=r"non-finite solution.*\brow 6\b"):
        call()


# ---- global sensitivity: the same layer -------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    ({"spread": 1j}, r"^spread = 1j is not a number; accepted \(0, 1\)$"),
    ({"spread": True}, r"^spread = True is not a number; accepted \(0, 1\)$"),
    ({"bounds": {"m": (1j, 5.0)}}, r"^bounds\['m'\]\[0\] = 1j is not a number"),
    ({"bounds": {"m": 5.0}}, r"^bounds\['m'\] = 5.0: accepted a pair \(lower, upper\)$"),
    ({"bounds": {"m": (True, 2000.0)}}, r"^bounds\['m'\]\[0\] = True is not a number"),
])
def test_global_problem_refuses_non_numbers(model, kwargs, match):
    from fwsens.analysis import global_sensitivity as gs

    one_line_value_error(lambda: gs.problem(model, **kwargs), match)


@pytest.mark.parametrize("std, match", [
    ({"m": "13"}, r"^std\['m'\] = '13' is not a number; accepted \[0, inf\)$"),
    ({"m": True}, r"^std\['m'\] = True is not a number"),
    ({"m": -1.0}, r"^std\['m'\] = -1.0 is out of range; accepted \[0, inf\)$"),
    ({"mass": 1.0}, r"^std: unknown design variable 'mass'; accepted m, I, Kf, Kr, lf, lr$"),
    ([13.0], r"^std = \[13.0\]: accepted a mapping"),
])
def test_global_propagate_refuses_bad_std(model, std, match):
    from fwsens.analysis import global_sensitivity as gs

    one_line_value_error(lambda: gs.propagate(model, None, std, speed_kmh=80, steer=STUDY), match)


@pytest.mark.parametrize("call, match", [
    (lambda gs, m, p: gs.sobol(m, p, speed_kmh=80, steer=STUDY, n_base=0), r"^n_base = 0 is out of range"),
    (lambda gs, m, p: gs.sobol(m, p, speed_kmh=80, steer=STUDY, n_base=True), r"^n_base = True is not an integer"),
    (lambda gs, m, p: gs.morris(m, p, speed_kmh=80, steer=STUDY, levels=1.5), r"^levels = 1.5 is not an integer"),
    (lambda gs, m, p: gs.sobol(m, p, speed_kmh=80, steer=STUDY, quantity="r_max", n_base=8),
     r"^quantity = 'r_max': accepted '<name>_<final\|peak\|rms>' or '<name>@<t>' with name one of beta, r, "),
])
def test_global_indices_refuse_bad_counts(model, call, match):
    pytest.importorskip("SALib")
    from fwsens.analysis import global_sensitivity as gs

    one_line_value_error(lambda: call(gs, model, gs.problem(model)), match)
