"""fwsens.analysis.adjoint.gradient: J and dJ/db of any generated model by the adjoint method (DOP853 in C,
forward states kept as dense output, the adjoint backwards) and by direct differentiation (the coupled system
with J's quadratures), each against computations that share nothing with it: the coupled solution of cvodes
on a fine grid with Simpson's rule, central differences of J, and for a linear model the exact-propagator
adjoint of fwsens.analysis.adjoint.adjoint_gradient."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import simpson

import fwsens
from fwsens.analysis import adjoint as ad
from fwsens.model.inputs import StepSteer

STEER = StepSteer(steering_wheel_deg=60, ratio=15, t0=0.5, rate_deg_s=400)  # two breakpoints
W = np.array([[2.0, 0.3], [0.0, 1.0]])  # not symmetric: the gradient uses W + W^T
P = np.array([0.3, -0.2])
REF = (np.array([0.0, 1.0, 2.2, 3.0]), np.array([[0.0, 0.0], [0.01, 0.1], [0.02, 0.15], [0.02, 0.15]]))
OBJ = ad.Objective(W=W, p=P, ref=REF)


@pytest.fixture(scope="module")
def nonlinear():
    return fwsens.load_model("bicycle_nonlinear")


def ddm_by_quadrature(model, objective, speed, steer, t_end=3.0, n=12001):
    """J and dJ/db from cvodes's coupled solution (rtol 1e-12) on a fine grid, by Simpson's rule."""
    tt = np.linspace(0.0, t_end, n)
    method = "cvodes" if not fwsens.solvers.METHODS["cvodes"].unavailable() else "dop853"
    r = fwsens.simulate(model, speed_kmh=speed, steer=steer, t_eval=tt, method=method, rtol=1e-12, atol=1e-14)
    z = r.states
    S = r.coupled[:, model.n_z:].reshape(n, model.n_z, model.n_b)
    ref = np.zeros_like(z) if objective.ref is None else np.column_stack(
        [np.interp(tt, objective.ref[0], objective.ref[1][:, i]) for i in range(model.n_z)])
    e = z - ref
    Wsym = objective.W + objective.W.T
    J = simpson(np.einsum("ti,ij,tj->t", e, objective.W, e), x=tt) + objective.p @ z[-1]
    dJ = simpson(np.einsum("ti,ij,tjb->tb", e, Wsym, S), x=tt, axis=0) + objective.p @ S[-1]
    return J, dJ


@pytest.mark.parametrize("method", ["adjoint", "forward"])
def test_gradient_agrees_with_the_coupled_solution_by_quadrature(nonlinear, method):
    """Targets rtol 1e-8, atol 1e-10; the reference's own error (cvodes at 1e-12, Simpson on 12,000 steps of a
    function with kinks at the breakpoints and the reference's times, all on the grid) is below 1e-10."""
    J_ref, dJ_ref = ddm_by_quadrature(nonlinear, OBJ, 80, STEER)
    g = ad.gradient(nonlinear, OBJ, speed_kmh=80, steer=STEER, t=3.0, method=method)
    assert g.method == method and g.names == nonlinear.parameter_names
    assert abs(g.value - J_ref) <= 1e-8 * abs(J_ref)
    scale = np.abs(dJ_ref).max()
    assert np.abs(g.gradient - dJ_ref).max() <= 1e-7 * scale, np.abs(g.gradient - dJ_ref) / scale
    # every component, the small ones too, to its own size (or 1e-9 of the largest)
    assert (np.abs(g.gradient - dJ_ref) <= 1e-6 * np.abs(dJ_ref) + 1e-9 * scale).all()


def test_gradient_agrees_with_central_differences_of_j(nonlinear):
    g = ad.gradient(nonlinear, OBJ, speed_kmh=60, steer=STEER, t=3.0, method="adjoint", rtol=1e-11, atol=1e-13)
    b = nonlinear.params_vector(None)
    for j in (0, 2, 8):  # m, Kf, C_f
        h = 1e-5 * b[j]
        up, down = b.copy(), b.copy()
        up[j] += h
        down[j] -= h
        Jp = ad.gradient(nonlinear, OBJ, up, speed_kmh=60, steer=STEER, t=3.0, rtol=1e-12, atol=1e-14).value
        Jm = ad.gradient(nonlinear, OBJ, down, speed_kmh=60, steer=STEER, t=3.0, rtol=1e-12, atol=1e-14).value
        fd = (Jp - Jm) / (2 * h)
        assert abs(g.gradient[j] - fd) <= 1e-6 * abs(fd), (nonlinear.parameter_names[j], g.gradient[j], fd)


def test_a_linear_model_agrees_with_the_exact_propagator_adjoint(model, nominal):
    """Two adjoints that share no code: DOP853 on the kernels, and the matrix exponential on the linear system."""
    steer = StepSteer(steering_wheel_deg=60, ratio=15)
    obj = ad.Objective(W=np.diag([1.0, 4.0]), p=np.array([0.5, 0.1]))
    exact = ad.adjoint_gradient(ad.from_model(model, nominal, 80.0), obj, steer, 3.0, 600)
    g = ad.gradient(model, obj, speed_kmh=80, steer=steer, t=3.0, method="adjoint", rtol=1e-10, atol=1e-12)
    assert abs(g.value - exact.value) <= 1e-9 * abs(exact.value)
    scale = np.abs(exact.gradient).max()
    assert np.abs(g.gradient - exact.gradient).max() <= 1e-8 * scale


def test_the_adjoint_keeps_the_states_not_the_sensitivities(nonlinear):
    g = ad.gradient(nonlinear, OBJ, speed_kmh=80, steer=STEER, t=3.0, method="adjoint")
    f = ad.gradient(nonlinear, OBJ, speed_kmh=80, steer=STEER, t=3.0, method="forward")
    assert g.forward["stored_steps"] == g.forward["accepted"] > 0
    assert g.forward["segments"] == g.backward["segments"] == 5  # 2 breakpoints and 2 reference times inside
    assert f.backward["steps"] == 0 and f.forward["stored_steps"] == 0
    # work budget: one vehicle's two passes (measured ~1,200 right-hand sides at these tolerances)
    assert g.forward["rhs_evals"] + g.backward["rhs_evals"] < 2500


def test_auto_picks_by_the_size_of_the_coupled_system(nonlinear, monkeypatch):
    obj = ad.Objective(W=np.eye(2), p=np.zeros(2))
    assert nonlinear.n_y < ad.ADJOINT_FROM_N_Y
    assert ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER).method == "forward"
    monkeypatch.setattr(ad, "ADJOINT_FROM_N_Y", nonlinear.n_y)
    assert ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER).method == "adjoint"


def test_bad_arguments_are_refused_in_one_line(nonlinear, model):
    obj = ad.Objective(W=np.eye(2), p=np.zeros(2))
    with pytest.raises(ValueError, match=r"^method = 'newton': accepted 'auto', 'adjoint', 'forward'$"):
        ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER, method="newton")
    with pytest.raises(ValueError, match=r"^objective: W must be finite of shape \(2, 2\) and p of shape \(2,\)"):
        ad.gradient(nonlinear, ad.Objective(W=np.eye(3), p=np.zeros(2)), speed_kmh=80, steer=STEER)
    with pytest.raises(ValueError, match="speed_kmh"):
        ad.gradient(nonlinear, obj, speed_kmh=-5, steer=STEER)
    with pytest.raises(ValueError, match=r"^gradient: kernel variant 'printed_8' replaces f_z"):
        ad.gradient(model.with_variant("printed_8"), obj, speed_kmh=80, steer=STEER)
    with pytest.raises(fwsens.SolverError, match=r"^adjoint gradient, forward pass \(DOP853\): max_steps = 3 "):
        ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER, method="adjoint", max_steps=3)


def test_a_reference_with_a_jump(nonlinear):
    """The reference jumps at t = 1: both passes restart there; the quadrature reference is split there too."""
    times = np.array([0.0, 1.0, 1.0, 3.0])
    values = np.array([[0.0, 0.0], [0.01, 0.1], [-0.01, 0.2], [0.0, 0.2]])
    obj = ad.Objective(W=W, p=P, ref=(times, values))
    J, dJ = 0.0, 0.0
    for lo, hi, rows in ((0.0, 1.0, [0, 1]), (1.0, 3.0, [2, 3])):
        piece = ad.Objective(W=W, p=np.zeros(2), ref=(times[rows], values[rows]))
        J_part, dJ_part = _quadrature_between(nonlinear, piece, lo, hi)
        J, dJ = J + J_part, dJ + dJ_part
    end = _quadrature_between(nonlinear, ad.Objective(W=np.zeros((2, 2)), p=P), 0.0, 3.0)
    J, dJ = J + end[0], dJ + end[1]
    for method in ("adjoint", "forward"):
        g = ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER, method=method)
        assert abs(g.value - J) <= 1e-8 * abs(J)
        assert np.abs(g.gradient - dJ).max() <= 1e-7 * np.abs(dJ).max()


def _quadrature_between(model, objective, lo, hi, n=6001):
    """J and dJ/db of ``objective`` restricted to [lo, hi] (its p-term at hi = 3 only), by Simpson's rule."""
    tt = np.linspace(0.0, 3.0, 3 * (n - 1) + 1)
    method = "cvodes" if not fwsens.solvers.METHODS["cvodes"].unavailable() else "dop853"
    r = fwsens.simulate(model, speed_kmh=80, steer=STEER, t_eval=tt, method=method, rtol=1e-12, atol=1e-14)
    keep = (tt >= lo) & (tt <= hi)
    t, z = tt[keep], r.states[keep]
    S = r.coupled[keep, model.n_z:].reshape(len(t), model.n_z, model.n_b)
    ref = np.column_stack([np.interp(t, objective.ref[0], objective.ref[1][:, i]) for i in range(model.n_z)]) \
        if objective.ref is not None else np.zeros_like(z)
    e = z - ref
    J = simpson(np.einsum("ti,ij,tj->t", e, objective.W, e), x=t) + objective.p @ z[-1]
    dJ = simpson(np.einsum("ti,ij,tjb->tb", e, objective.W + objective.W.T, S), x=t, axis=0) + objective.p @ S[-1]
    return J, dJ


def test_a_reference_time_an_ulp_from_a_breakpoint_is_that_breakpoint(nonlinear):
    """The ramp ends at 0.65 s; a reference time one ulp later must not make a segment of one ulp."""
    base = ad.gradient(nonlinear, OBJ, speed_kmh=80, steer=STEER, method="adjoint")
    times = np.array([0.0, np.nextafter(0.65, 1.0), 3.0])
    values = np.interp(times, REF[0], REF[1][:, 0])[:, None] * np.ones((1, 2))
    for t_ref in (times, np.array([0.0, np.nextafter(3.0, 0.0), 3.0])):
        obj = ad.Objective(W=W, p=P, ref=(t_ref, values))
        g = ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER, method="adjoint")
        assert np.isfinite(g.gradient).all() and g.forward["segments"] == base.forward["segments"] - 2


def test_a_failing_backward_pass_says_so_and_where(nonlinear):
    obj = ad.Objective(W=W, p=P)
    g = ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER, method="adjoint")
    forward_steps, backward_steps = g.forward["steps"], g.backward["steps"]
    assert backward_steps > forward_steps  # (so that a budget of the forward pass's steps stops only the backward)
    with pytest.raises(fwsens.SolverError, match=r"^adjoint gradient, backward pass \(DOP853\): max_steps = "
                                                 rf"{forward_steps} .* used up at t=(?P<t>[0-9.e-]+) of 3") as info:
        ad.gradient(nonlinear, obj, speed_kmh=80, steer=STEER, method="adjoint", max_steps=forward_steps)
    # the time is the model's t (the backward pass runs from 3 to 0), not the integration's tau = 3 - t
    t_stop = float(str(info.value).split("used up at t=")[1].split(" ")[0])
    assert 0.0 <= t_stop < 3.0 * (1 - forward_steps / backward_steps) + 0.5


@pytest.mark.parametrize("kwargs, match", [
    ({"objective": None}, r"^objective = None: accepted an fwsens.adjoint.Objective"),
    ({"objective": ad.Objective(W="a", p=np.zeros(2))}, r"^objective.W"),
    ({"objective": ad.Objective(W=np.eye(2), p=np.zeros(2), ref=([0.0, 1.0, 2.0], np.zeros((2, 2))))},
     r"^objective.ref: 3 times and values of shape \(2, 2\); accepted"),
    ({"max_steps": 2.5}, r"^max_steps = 2.5"),
    ({"t": [1.0, 3.0]}, r"^t = "),
])
def test_bad_objectives_and_options_are_refused_in_one_line(nonlinear, kwargs, match):
    args = {"objective": ad.Objective(W=np.eye(2), p=np.zeros(2))} | kwargs
    objective = args.pop("objective")
    with pytest.raises(ValueError, match=match):
        ad.gradient(nonlinear, objective, speed_kmh=80, steer=STEER, **args)


def test_a_warning_about_the_vehicle_names_the_callers_line(nonlinear):
    from fwsens.errors import ImplausibleValueWarning

    b = nonlinear.params_vector({"m": 5.0})
    with pytest.warns(ImplausibleValueWarning) as record:
        ad.gradient(nonlinear, ad.Objective(W=np.eye(2), p=np.zeros(2)), b, speed_kmh=80, steer=STEER)
    assert record[0].filename == __file__
