"""The expression language accepts ordinary mathematics exactly, and nothing else."""

from __future__ import annotations

import pytest
import sympy

from smc_design import DesignError
from smc_design.core.expressions import ExpressionContext, parse_expression
from smc_design.core.names import symbol

x, y = symbol("x"), symbol("y")
CONTEXT = ExpressionContext({"x": x, "y": y})


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("2*sin(x) - y/3", 2 * sympy.sin(x) - y / 3),
        ("x**(5/9)", x ** sympy.Rational(5, 9)),
        ("atan2(y, x) + abs(x)*sign(y)", sympy.atan2(y, x) + sympy.Abs(x) * sympy.sign(y)),
        ("-(+x) + pi", -x + sympy.pi),
        ("sqrt(x**2 + 1) + exp(2) + log(3)", sympy.sqrt(x**2 + 1) + sympy.exp(2) + sympy.log(3)),
        ("2**-1 * x", x / 2),
        (3, sympy.Integer(3)),
        ("0.25*x", sympy.Float(0.25) * x),
    ],
)
def test_ordinary_mathematics_is_read_exactly(text, expected):
    assert sympy.simplify(parse_expression(text, "f", CONTEXT) - expected) == 0


def test_long_flat_sums_and_moderate_nesting_are_accepted():
    assert parse_expression(" + ".join(["x"] * 150), "f", CONTEXT) == 150 * x
    nested = "sin(" * 12 + "x" + ")" * 12
    assert parse_expression(nested, "f", CONTEXT).count(sympy.sin) == 12


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x^2", "write '\\*\\*'"),
        ("x.real", "attribute access not allowed"),
        ("[x][0]", "not allowed"),
        ("z + 1", "unknown name 'z'"),
        ("floor(x)", "unknown function 'floor'"),
        ("sin(x, y)", "takes 1 argument"),
        ("sin(x=1)", "no keyword arguments"),
        ("x/0", "division by zero"),
        ("x*sqrt(-1)", "not real"),
        ("x*exp(1000)", "not a finite real number"),
        ("", "empty expression"),
        ("x +", "invalid expression"),
        (True, "boolean"),
    ],
)
def test_everything_else_is_refused_naming_the_field(text, message):
    with pytest.raises(DesignError, match=rf"^surfaces\[0\]\.expr: .*{message}"):
        parse_expression(text, "surfaces[0].expr", CONTEXT)


@pytest.mark.parametrize("text", ["nan", "x + inf", "-Infinity*y", float("nan")])
def test_nan_and_inf_are_not_finite_numbers_not_unknown_names(text):
    """`w = nan` in [law] was 'unknown name 'nan'', as if a name were missing."""
    with pytest.raises(DesignError, match=r"^f: .*not (a )?finite"):
        parse_expression(text, "f", CONTEXT)
