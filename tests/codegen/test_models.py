"""The first-principles model equals the study's Eq. (3); the derivation is generic and right."""

import sympy as sp

from codegen import study
from codegen.derive import derive, is_linear


def test_model_from_first_principles_equals_eq3(derivation):
    spec = derivation.spec
    for i, text in enumerate(study.EQ3):
        assert sp.simplify(derivation.f[i] - study.parse(text, spec)) == 0


def test_jacobians_are_derivatives_of_f(derivation):
    d = derivation
    assert d.A == d.f.jacobian(d.z)
    assert d.f_b == d.f.jacobian(d.b)
    assert d.B.shape == (2, 1)


def test_coupled_system_layout(derivation):
    d = derivation
    assert d.n_y == 14
    assert d.y_names[:4] == ("beta", "r", "dbeta_dm", "dbeta_dI")
    assert d.y_names[8] == "dr_dm"
    # row-major (state, parameter): d(dbeta/dKf)/dt = A[0,:] S[:,Kf] + f_b[0,Kf]
    S = d.S
    expected = d.A[0, 0] * S[0, 2] + d.A[0, 1] * S[1, 2] + d.f_b[0, 2]
    assert sp.simplify(d.coupled[2 + 2] - expected) == 0
    assert d.coupled_jac.shape == (14, 14)


def test_linearity_is_detected(derivation):
    assert derivation.linear and derivation.coupled_linear
    x, y, k = sp.symbols("x y k")
    assert not is_linear(sp.Matrix([x * y]), [x, y])
    assert not is_linear(sp.Matrix([x + 1]), [x])
    assert is_linear(sp.Matrix([k * x - 3 * y]), [x, y])


def test_overrides_change_only_the_sensitivity_equations(derivation):
    d = derivation
    v = derive(d.spec, variant="x", **study.variant_overrides(d.spec, "8", d.f_b))
    assert v.f == d.f
    assert v.coupled[:2, 0] == d.coupled[:2, 0]
    assert v.coupled[2:, 0] != d.coupled[2:, 0]
