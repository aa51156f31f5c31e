"""The installed compiled kernels against independent computations.

* RHS, Jacobian, f, A, B, f_b vs sympy-lambdified expressions (1e-12 relative);
* the coupled Jacobian vs complex-step differentiation of the lambdified RHS;
* f_b and A vs central finite differences of the compiled f.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

import fwsens
from tests.support import random_vehicle

N_POINTS = 50


@pytest.fixture(scope="module")
def lambdified(derivation):
    d = derivation
    args = list(d.y) + list(d.b) + list(d.u) + list(d.c)
    return {
        "rhs": sp.lambdify(args, list(d.coupled), "numpy"),
        "jac": sp.lambdify(args, d.coupled_jac, "numpy"),
        "f": sp.lambdify(args, list(d.f), "numpy"),
        "A": sp.lambdify(args, d.A, "numpy"),
        "B": sp.lambdify(args, d.B, "numpy"),
        "f_b": sp.lambdify(args, d.f_b, "numpy"),
    }


def _points(nominal, seed):
    rng = np.random.default_rng(seed)
    for _ in range(N_POINTS):
        y = rng.normal(size=14) * np.r_[0.05, 0.3, rng.lognormal(0, 2, 12)]
        yield y, random_vehicle(rng, nominal), rng.uniform(1, 60), rng.normal() * 0.1


def _rel_close(got, want):
    got, want = np.asarray(got, float), np.asarray(want, float)
    scale = max(np.abs(want).max(), 1e-300)
    assert np.abs(got - want).max() <= 1e-12 * scale, np.abs(got - want).max() / scale


KERNELS = ["rhs", "jac", "f", "A", "B", "f_b"]


@pytest.mark.parametrize("name", KERNELS)
def test_compiled_matches_sympy(model, nominal, lambdified, name):
    for y, b, V, delta in _points(nominal, seed=KERNELS.index(name)):  # reproducible seeds
        want = np.array(lambdified[name](*y, *b, delta, V), dtype=float)
        if name == "rhs":
            got = model.rhs(0.0, y, b, V_mps=V, delta=delta)
        elif name == "jac":
            got = model.jac(0.0, y, b, V_mps=V, delta=delta)
        elif name == "f":
            got = model.f(y[:2], b, V_mps=V, delta=delta)
        elif name == "A":
            got = model.A(b, V_mps=V)
        elif name == "B":
            got = model.B(b, V_mps=V)
        else:
            got = model.f_b(y[:2], b, V_mps=V, delta=delta)
        _rel_close(got, want.reshape(np.shape(got)))


def test_jacobian_vs_complex_step(model, nominal, lambdified):
    h = 1e-30
    for y, b, V, delta in _points(nominal, seed=7):
        J = model.jac(0.0, y, b, V_mps=V, delta=delta)
        cs = np.empty((14, 14))
        for k in range(14):
            yc = y.astype(complex)
            yc[k] += 1j * h
            cs[:, k] = np.imag(np.array(lambdified["rhs"](*yc, *b, delta, V), dtype=complex)) / h
        _rel_close(J, cs)


def test_f_b_and_A_vs_finite_differences(model, nominal):
    rng = np.random.default_rng(11)
    for _ in range(N_POINTS):
        b = random_vehicle(rng, nominal)
        z = rng.normal(size=2) * [0.05, 0.3]
        V, delta = rng.uniform(1, 60), rng.normal() * 0.1
        fb = model.f_b(z, b, V_mps=V, delta=delta)
        A = model.A(b, V_mps=V)
        for j in range(6):
            e = np.zeros(6)
            e[j] = 1e-6 * b[j]
            fd = (model.f(z, b + e, V_mps=V, delta=delta) - model.f(z, b - e, V_mps=V, delta=delta)) / (2 * e[j])
            # central differences: truncation O(eps_rel^2) ~ 1e-12, rounding ~ 1e-16/1e-6 = 1e-10
            f0 = model.f(z, b, V_mps=V, delta=delta)
            np.testing.assert_allclose(fb[:, j], fd, rtol=1e-7, atol=1e-9 * np.abs(f0).max())
        for k in range(2):
            e = np.zeros(2)
            e[k] = 1e-7
            fd = (model.f(z + e, b, V_mps=V, delta=delta) - model.f(z - e, b, V_mps=V, delta=delta)) / 2e-7
            np.testing.assert_allclose(A[:, k], fd, rtol=1e-6, atol=1e-8 * np.abs(A).max())


@pytest.mark.parametrize("variant", ["", "printed_8", "printed_A5"])
def test_exact_blocks_vs_the_coupled_jacobian(model, nominal, variant):
    """f_z_sens, f_bz, f_bu are the blocks of the coupled system: read them off jac and rhs independently."""
    m = model.with_variant(variant)
    rng = np.random.default_rng(5)
    for _ in range(10):
        b, V = random_vehicle(rng, nominal), rng.uniform(1, 60)
        J = m.jac(0.0, np.zeros(14), b, V_mps=V, delta=0.0)
        sens_rows = 2 + np.arange(2)[:, None] * 6  # rows of d(dz_i/db_0)' for i = 0, 1
        _rel_close(m.kernel_function("f_z_sens", 0.0, None, b, V_mps=V), J[sens_rows[:, 0]][:, sens_rows[:, 0]])
        fbz = m.kernel_function("f_bz", 0.0, None, b, V_mps=V)
        fbu = m.kernel_function("f_bu", 0.0, None, b, V_mps=V)
        rhs_u = m.rhs(0.0, np.zeros(14), b, V_mps=V, delta=1.0)  # linear: d rhs/du = rhs at u = 1, y = 0
        for j in range(6):
            rows = 2 + np.arange(2) * 6 + j
            _rel_close(fbz[j], J[rows][:, :2])
            _rel_close(fbu[j][:, 0], rhs_u[rows])


def test_f_bz_f_bu_vs_finite_differences_of_A_and_B(model, nominal):
    """As derived, f_bz = dA/db and f_bu = dB/db: central differences of the A and B kernels."""
    rng = np.random.default_rng(13)
    for _ in range(10):
        b, V = random_vehicle(rng, nominal), rng.uniform(1, 60)
        fbz = model.kernel_function("f_bz", 0.0, None, b, V_mps=V)
        fbu = model.kernel_function("f_bu", 0.0, None, b, V_mps=V)
        for j in range(6):
            e = np.zeros(6)
            e[j] = 1e-6 * b[j]
            dA = (model.A(b + e, V_mps=V) - model.A(b - e, V_mps=V)) / (2 * e[j])
            dB = (model.B(b + e, V_mps=V) - model.B(b - e, V_mps=V)) / (2 * e[j])
            np.testing.assert_allclose(fbz[j], dA, rtol=1e-6, atol=1e-9 * np.abs(dA).max())
            np.testing.assert_allclose(fbu[j], dB, rtol=1e-6, atol=1e-9 * max(np.abs(dB).max(), 1e-300))


def test_linear_only_functions_are_absent_from_nonlinear_models():
    import fwsens

    nl = fwsens.load_model("bicycle_nonlinear")
    assert "f_bz" not in nl.kernel_functions and "rhs" in nl.kernel_functions
    with pytest.raises(ValueError, match="generated for linear models only"):
        nl.kernel_function("f_bz", 0.0, None, nl.nominal, V_mps=20.0)


@pytest.mark.parametrize("variant", ["", "printed_8"])
def test_rhs_u_vs_central_differences_in_the_input(model, nominal, variant):
    m = model.with_variant(variant)
    rng = np.random.default_rng(17)
    for _ in range(10):
        b, V = random_vehicle(rng, nominal), rng.uniform(1, 60)
        y = rng.normal(size=14) * 0.1
        h = 1e-3
        fd = (m.rhs(0.0, y, b, V_mps=V, delta=0.02 + h) - m.rhs(0.0, y, b, V_mps=V, delta=0.02 - h)) / (2 * h)
        np.testing.assert_allclose(m.kernel_function("rhs_u", 0.0, None, b, V_mps=V)[:, 0], fd, rtol=1e-8,
                                   atol=1e-10 * np.abs(fd).max())


@pytest.mark.parametrize("name", ["bicycle_fws", "bicycle_transient"])
def test_kernel_at_many_points_is_the_kernel_at_each(name):
    """call_kernel_many (the outputs along a long run in one C loop) gives bit for bit what call_kernel gives row
    by row, for every function that reads the states."""
    from fwsens import _core

    model = fwsens.load_model(name)
    rng = np.random.default_rng(3)
    n = 50
    t = np.linspace(0, 2, n)
    z = rng.normal(scale=0.05, size=(n, model.n_y))
    u = rng.normal(scale=0.02, size=(n, len(model.inputs)))
    b, c = model.params_vector(), np.array([20.0])
    for fn in ("f", "A", "B", "f_b", "out", "out_z", "out_b"):
        many = _core.call_kernel_many(model.capsule(), fn, t, z[:, : model.n_z], b, c, u)
        each = np.array([_core.call_kernel(model.capsule(), fn, t[k], z[k, : model.n_z], b, c, u[k])
                         for k in range(n)])
        assert many.shape == each.shape and np.array_equal(many, each), fn
    with pytest.raises(ValueError, match="expected rows of y of length"):
        _core.call_kernel_many(model.capsule(), "out", t, z[:, :1], b, c, u)


def test_kernel_at_many_points_on_threads_is_the_same():
    """The OpenMP loop (long arrays) gives bit for bit the one-thread result."""
    from fwsens import _core

    model = fwsens.load_model("bicycle_nonlinear")
    rng = np.random.default_rng(4)
    n = 20_000
    t, z = np.linspace(0, 5, n), rng.normal(scale=0.05, size=(n, model.n_z))
    u, b, c = rng.normal(scale=0.02, size=(n, 1)), model.params_vector(), np.array([25.0])
    for fn in ("out", "out_z", "out_b", "f_b"):
        one = _core.call_kernel_many(model.capsule(), fn, t, z, b, c, u, 1)
        two = _core.call_kernel_many(model.capsule(), fn, t, z, b, c, u, 2)
        assert np.array_equal(one, two), fn


@pytest.mark.parametrize("name", ["bicycle_fws", "bicycle_nonlinear", "bicycle_4ws", "bicycle_transient"])
def test_output_derivative_kernels_agree_with_central_differences(name):
    """out_u = dg/du, and out_sens_y / out_sens_u = d vec(g_z S + g_b)/dy, /du (an FMU's directional derivatives of
    its sensitivity outputs), against central differences of the out, out_z and out_b kernels."""
    from fwsens import _core

    model = fwsens.load_model(name)
    cap, n_z, n_b, n_y = model.capsule(), model.n_z, model.n_b, model.n_y
    rng = np.random.default_rng(11)
    y = rng.normal(scale=0.05, size=n_y) * np.r_[np.ones(n_z), np.tile(1 / model.params_vector(), n_z)]
    u, b, c = rng.normal(scale=0.02, size=len(model.inputs)), model.params_vector(), np.array([20.0])

    def sens_outputs(y: np.ndarray, u: np.ndarray) -> np.ndarray:
        gz = _core.call_kernel(cap, "out_z", 0.0, y[:n_z], b, c, u).reshape(-1, n_z)
        gb = _core.call_kernel(cap, "out_b", 0.0, y[:n_z], b, c, u).reshape(-1, n_b)
        return (gz @ y[n_z:].reshape(n_z, n_b) + gb).ravel()

    def central(f, x: np.ndarray, steps: np.ndarray) -> np.ndarray:
        cols = []
        for j, h in enumerate(steps):
            e = np.zeros_like(x)
            e[j] = h
            cols.append((f(x + e) - f(x - e)) / (2 * h))
        return np.column_stack(cols)

    n_o = len(model.outputs)
    y_steps = 1e-6 * np.maximum(np.abs(y), np.r_[np.ones(n_z), np.tile(1 / b, n_z)] * 1e-2)
    u_steps = np.full(len(u), 1e-6)
    checks = {
        "out_u": (_core.call_kernel(cap, "out_u", 0.0, y, b, c, u).reshape(n_o, -1),
                  central(lambda v: _core.call_kernel(cap, "out", 0.0, y[:n_z], b, c, v), u, u_steps)),
        "out_sens_y": (_core.call_kernel(cap, "out_sens_y", 0.0, y, b, c, u).reshape(n_o * n_b, n_y),
                       central(lambda v: sens_outputs(v, u), y, y_steps)),
        "out_sens_u": (_core.call_kernel(cap, "out_sens_u", 0.0, y, b, c, u).reshape(n_o * n_b, -1),
                       central(lambda v: sens_outputs(y, v), u, u_steps)),
    }
    for fn, (kernel, fd) in checks.items():
        scale = np.abs(fd).max(axis=1, keepdims=True)
        assert fn != "out_sens_y" or scale.max() > 0  # not vacuous (a relaxation model's outputs do not feed u through)
        assert np.all(np.abs(kernel - fd) <= 1e-6 * np.where(scale > 0, scale, 1.0) + 1e-300), fn
