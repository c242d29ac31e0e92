"""Reaching laws and smoothing functions: one table row, identical sympy and CasADi forms."""

from __future__ import annotations

import math

import casadi
import pytest
import sympy

from smc_design.core.backends import CASADI
from smc_design.synthesis.reaching import REACHING_LAWS, ReachingLaw
from smc_design.synthesis.smoothing import SMOOTHING_KINDS, Smoothing

VALUES = {
    "constant": {"k": (2,)},
    "exponential": {"k": (2,), "q": (sympy.Rational(3, 2),)},
    "power_rate": {"k": (2,), "power": (sympy.Rational(1, 3),)},
    "double_power": {"alpha": (3, 4), "power": (sympy.Rational(5, 9), sympy.Rational(13, 5))},
    "super_twisting": {"k1": (3,), "k2": (2,)},
    "generalized_super_twisting": {"k1": (3,), "k2": (2,), "k3": (sympy.Rational(1, 2),)},
}


def at_rest(law: ReachingLaw) -> list[int]:
    """The row's controller states at 0 (a super-twisting z before it has integrated)."""
    return [0] * len(law.kind.states)


SAMPLES = [-1e3, -2.5, -0.7, -1e-3, 0.0, 1e-6, 0.4, 1.0, 3.0, 50.0]


@pytest.mark.parametrize("law_name", sorted(REACHING_LAWS))
@pytest.mark.parametrize("smoothing_name", sorted(SMOOTHING_KINDS))
def test_sympy_and_casadi_forms_agree(law_name, smoothing_name):
    s = sympy.Symbol("s", real=True)
    smoothing = Smoothing(SMOOTHING_KINDS[smoothing_name], sympy.Integer(20))
    law = ReachingLaw(REACHING_LAWS[law_name], VALUES[law_name])
    symbolic = law.rate(s, smoothing, states=at_rest(law))
    cs = casadi.SX.sym("s")
    numeric = casadi.Function("f", [cs], [law.rate(cs, smoothing, CASADI, states=at_rest(law))])
    for value in SAMPLES:
        expected = float(symbolic.subs(s, value))
        assert float(numeric(value)) == pytest.approx(expected, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("law_name", sorted(REACHING_LAWS))
def test_every_law_pushes_s_towards_zero(law_name):
    s = sympy.Symbol("s", real=True)
    law = ReachingLaw(REACHING_LAWS[law_name], VALUES[law_name])
    rate = law.rate(s, states=at_rest(law))
    for value in SAMPLES:
        assert float(rate.subs(s, value)) * value <= 0
        if value != 0:
            assert float(rate.subs(s, value)) != 0


def test_sigmoid_is_the_papers_formula_in_a_form_that_cannot_overflow():
    s = sympy.Symbol("s", real=True)
    sigmoid = Smoothing(SMOOTHING_KINDS["sigmoid"], sympy.Integer(50))(s)
    for value in (-0.3, 0.01, 0.2, 1.5):
        printed = (1 - math.exp(-50 * value)) / (1 + math.exp(-50 * value))
        assert float(sigmoid.subs(s, value)) == pytest.approx(printed, rel=1e-12)
    assert float(sigmoid.subs(s, -20.0)) == -1.0  # printed form: exp(1000) overflows


def test_sat_is_linear_inside_the_boundary_layer():
    s = sympy.Symbol("s", real=True)
    sat = Smoothing(SMOOTHING_KINDS["sat"], sympy.Rational(1, 10))(s)
    assert [float(sat.subs(s, v)) for v in (-1, -0.05, 0, 0.02, 3)] == [-1, -0.5, 0, 0.2, 1]
