"""wrap(): the angle on the circle, the same in sympy, CasADi and the derived law."""

import math

import casadi
import numpy as np
import pytest
import sympy

import smc_design
from smc_design.core.angles import wrap
from smc_design.core.backends import sympy_to_casadi
from smc_design.core.expressions import ExpressionContext, parse_expression
from smc_design.core.names import symbol

ANGLES = [-10.0, -7.0, -3.0, -1.0, 0.0, 0.5, 3.0, 3.1, 4.0, 9.5, 100.0]  # not at the +-pi tie


def reference_wrap(z: float) -> float:
    return (z + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("z", ANGLES)
def test_numbers_reduce_to_the_half_open_interval(z):
    value = float(wrap(sympy.Float(z)))
    assert -math.pi <= value < math.pi
    assert value == pytest.approx(reference_wrap(z), abs=1e-12)
    assert math.cos(value) == pytest.approx(math.cos(z), abs=1e-12)


def test_casadi_translation_agrees_with_sympy():
    z = sympy.Symbol("z", real=True)
    cz = casadi.SX.sym("z")
    f = casadi.Function("f", [cz], [sympy_to_casadi(wrap(z), {z: cz})])
    for value in ANGLES:
        assert float(f(value)) == pytest.approx(float(wrap(sympy.Float(value))), abs=1e-12)


def test_derivative_is_one_so_the_law_keeps_the_unwrapped_partials():
    z = sympy.Symbol("z", real=True)
    assert sympy.diff(wrap(z**2), z) == 2 * z


def test_design_expression_parses_to_wrap():
    theta = symbol("theta_e")
    parsed = parse_expression(
        "wrap(theta_e + 1)", "surfaces[1].expr", ExpressionContext({"theta_e": theta})
    )
    assert parsed == wrap(theta + 1)


def test_wrap_takes_one_argument():
    ctx = ExpressionContext({"theta_e": symbol("theta_e")})
    with pytest.raises(smc_design.DesignError, match=r"surfaces\[1\]\.expr"):
        parse_expression("wrap(theta_e, 2)", "surfaces[1].expr", ctx)


@pytest.fixture(scope="module")
def bsmc_laws():
    return {n: smc_design.load_design(n).derive() for n in ("paper_bsmc", "paper_bsmc_wrapped")}


def law_at(law, theta_e, y_e=0.84, x_e=0.54):
    return law.evaluate({"x_e": x_e, "y_e": y_e, "theta_e": theta_e, "v_r": 2.0, "omega_r": 1.0})


@pytest.mark.parametrize("theta_e", [-2.0, -0.5, 0.0, 1.0, 2.0])
def test_wrapped_bsmc_is_the_paper_law_while_the_angle_is_below_pi(bsmc_laws, theta_e):
    assert abs(theta_e + math.atan(2.0 * 0.84)) < math.pi
    paper, wrapped = (law_at(bsmc_laws[n], theta_e) for n in ("paper_bsmc", "paper_bsmc_wrapped"))
    assert wrapped == pytest.approx(paper, rel=1e-12, abs=1e-12)


def test_wrapped_bsmc_turns_the_short_way_from_the_paper_pose(bsmc_laws):
    # theta_e = 3: theta_e + atan(v_r y_e) = 4.03 rad. Eq. 10 as a real number asks for
    # theta_e to fall by 4.03 rad (omega > omega_r); on the circle it is -2.25 rad: rise.
    paper, wrapped = (law_at(bsmc_laws[n], 3.0) for n in ("paper_bsmc", "paper_bsmc_wrapped"))
    omega_r = 1.0
    assert paper["omega"] > omega_r > wrapped["omega"]


def test_the_same_pose_gets_the_same_command_whatever_its_representative(bsmc_laws):
    law = bsmc_laws["paper_bsmc_wrapped"]
    for theta_e in (-2.5, 0.3, 3.0):
        one, other = law_at(law, theta_e), law_at(law, theta_e + 2 * math.pi)
        assert np.allclose(list(one.values()), list(other.values()), rtol=1e-9, atol=1e-9)
