"""The derived law is exact: substituted back it enforces sdot = R(s); G and its singular set."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import sympy

import smc_design
from smc_design.core.names import symbol
from tests import DOUBLE_INTEGRATOR_MODEL, POLAR
from tests.conftest import design_from, reaching_residuals

x_e, y_e, theta_e, v_r, omega_r = (symbol(n) for n in ("x_e", "y_e", "theta_e", "v_r", "omega_r"))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_nsmc", "paper_bsmc"])
def test_exact_paper_laws_enforce_the_reaching_law(paper_laws, name):
    residuals = reaching_residuals(paper_laws[name], points=25)
    assert len(residuals) >= 40
    assert max(residuals) < 1e-12


@pytest.mark.parametrize("name", ["paper_nsmc_eq41", "paper_bsmc_eq41"])
def test_printed_laws_only_approximate_the_reaching_law(paper_laws, name):
    printed = paper_laws[name]
    exact = smc_design.load_design(name.removesuffix("_eq41")).derive()
    law = smc_design.derive_law(
        name,
        printed.model,
        printed.parameters,
        printed.surfaces,
        printed.reaching,
        printed.smoothing,
        None,
    )
    assert max(reaching_residuals(law)) < 1e-12  # same surfaces, derived: exact again
    assert max(reaching_residuals(dataclasses.replace(law, inputs=printed.inputs))) > 1e-3
    assert printed.decoupling_matrix == exact.decoupling_matrix


def test_bsmc_exact_omega_has_the_factor_eq15_drops(paper_laws):
    exact, printed = paper_laws["paper_bsmc"], paper_laws["paper_bsmc_eq41"]
    factor = 1 + x_e * v_r / (1 + (v_r * y_e) ** 2)
    assert sympy.simplify(exact.inputs["omega"] * factor - printed.inputs["omega"]) == 0
    assert "/(v_r*x_e/(v_r**2*y_e**2 + 1) + 1)" in str(exact.inputs["omega"])
    point = {"x_e": 0.5, "y_e": 0.2, "theta_e": 0.1, "v_r": 2.0, "omega_r": 1.0}
    ratio = printed.evaluate(point)["omega"] / exact.evaluate(point)["omega"]
    assert ratio == pytest.approx(1 + 0.5 * 2.0 / (1 + 0.4**2), rel=1e-12)
    on_axis = {**point, "x_e": 0.0}
    assert printed.evaluate(on_axis)["omega"] == pytest.approx(exact.evaluate(on_axis)["omega"])


def test_bsmc_partials_are_those_of_eq14(paper_laws):
    partials = paper_laws["paper_bsmc"].partials
    assert sympy.simplify(partials["ds2/dy_e"] - v_r / (1 + (v_r * y_e) ** 2)) == 0
    assert sympy.simplify(partials["ds2/dv_r"] - y_e / (1 + (v_r * y_e) ** 2)) == 0


def test_nsmc_exact_v_reduces_to_eq24_where_its_assumptions_hold(paper_laws):
    exact, printed = paper_laws["paper_nsmc"], paper_laws["paper_nsmc_eq41"]
    assert exact.determinant == -symbol("k1")
    assert exact.singular_when == ()
    aligned = {"x_e": 0.3, "y_e": -0.2, "theta_e": 0.0, "v_r": 2.0, "omega_r": 1.0}
    assert exact.evaluate(aligned)["v"] == pytest.approx(printed.evaluate(aligned)["v"], rel=1e-12)
    turned = {**aligned, "theta_e": 0.5}
    assert abs(exact.evaluate(turned)["v"] - printed.evaluate(turned)["v"]) > 0.1


def test_bsmc_singular_set(paper_laws):
    (factor,) = paper_laws["paper_bsmc"].singular_when
    assert sympy.expand(factor - (1 + (v_r * y_e) ** 2 + x_e * v_r)) == 0


def test_polar_model_is_singular_where_cos_alpha_or_rho_vanishes():
    law = design_from(POLAR).derive()
    # det G = cos(alpha); the law's w also has k sign(rho)/rho, unbounded at rho = 0 (the model
    # has 1/rho); its 0/0 in sin(alpha) is removable and not listed
    assert law.singular_when == (sympy.cos(symbol("alpha")), symbol("rho"))
    assert max(reaching_residuals(law)) < 1e-12


def test_custom_model_with_references_and_parameters():
    design = design_from(
        {
            "name": "pendulum",
            "model": {
                "states": ["e1", "e2"],
                "inputs": ["u"],
                "references": ["w"],
                "dynamics": ["e2", "-w**2*sin(e1) - c*e2 + (2 + cos(e1))*u"],
            },
            "parameters": {"c": 0.3, "lam": 2.0, "eta": 20.0},
            "smoothing": {"kind": "tanh", "epsilon": "eta"},
            "surfaces": [{"expr": "e2 + lam*e1 + w*e1", "reaching": {"law": "constant", "k": 4}}],
        }
    )
    law = design.derive()
    assert law.singular_when == ()  # 2 + cos(e1) >= 1: never singular
    assert max(reaching_residuals(law)) < 1e-12


def test_no_control_authority_is_refused():
    bad = {**POLAR, "surfaces": [POLAR["surfaces"][0], {**POLAR["surfaces"][0], "expr": "2*rho"}]}
    with pytest.raises(smc_design.DesignError, match=r"^surfaces: no control authority"):
        design_from(bad).derive()


def test_verification_is_recorded(paper_laws):
    check = paper_laws["paper_bsmc"].verification
    assert check.points >= 32 and check.max_relative_error <= check.tolerance == 1e-9
    assert paper_laws["paper_bsmc_eq41"].verification is None


def test_explicit_law_may_use_other_inputs_and_surfaces(paper_laws):
    law = paper_laws["paper_bsmc_eq41"]
    assert symbol("omega") not in law.inputs["v"].free_symbols
    point = {"x_e": 0.1, "y_e": 0.2, "theta_e": -0.3, "v_r": 2.0, "omega_r": 1.0}
    u = law.evaluate(point)
    s1 = 0.1
    sig = math.tanh(50 * s1 / 2)
    expected_v = (
        0.2 * u["omega"]
        + 2.0 * math.cos(-0.3)
        + 15 * abs(s1) ** (5 / 9) * sig
        + 15 * abs(s1) ** (9 / 5) * sig
    )
    assert u["v"] == pytest.approx(expected_v, rel=1e-12)


def test_a_heavy_body_derives_whatever_the_units_of_g():
    """Three-axis attitude with inertias of 1000 kg m^2: det G = 6.7e-10 / cos(theta). The
    check used to call every point near-singular (an absolute 1e-6) and refused the design."""
    euler = [
        "p + sin(phi)*tan(theta)*q + cos(phi)*tan(theta)*r",
        "cos(phi)*q - sin(phi)*r",
        "sin(phi)/cos(theta)*q + cos(phi)/cos(theta)*r",
    ]
    law = design_from(
        {
            "name": "heavy",
            "model": {
                "states": ["phi", "theta", "psi", "p", "q", "r"],
                "inputs": ["tx", "ty", "tz"],
                "dynamics": [*euler, "tx/Jx", "ty/Jy", "tz/Jz"],
            },
            "parameters": {"Jx": 1000.0, "Jy": 1000.0, "Jz": 1500.0},
            "smoothing": {"kind": "tanh", "epsilon": 20},
            "surfaces": [
                {"expr": f"4*{angle} + {rate}", "reaching": {"law": "exponential", "k": 5, "q": 2}}
                for angle, rate in zip(["phi", "theta", "psi"], euler)
            ],
        }
    ).derive()
    assert law.verification.points >= 60
    assert law.verification.max_relative_error <= 1e-9
    jx, jy, jz, theta = (symbol(n) for n in ("Jx", "Jy", "Jz", "theta"))
    assert sympy.simplify(law.determinant * jx * jy * jz * sympy.cos(theta)) == 1


def test_a_factor_that_cannot_vanish_is_not_a_singular_set():
    """sin(phi)^2 + cos(phi)^2 is 1: simplified before it is reported (it was a singular set)."""
    design = smc_design.load_design(
        {
            "name": "trig",
            "model": {
                "states": ["e1", "phi"],
                "inputs": ["u", "w"],
                "dynamics": ["u*(sin(phi)**2 + cos(phi)**2)", "w*(1 + e1**2)*cos(phi)"],
            },
            "surfaces": [
                {"expr": "e1", "reaching": {"law": "constant", "k": 1}},
                {"expr": "phi", "reaching": {"law": "constant", "k": 1}},
            ],
        }
    )
    assert [str(f) for f in design.derive().singular_when] == ["cos(phi)"]


def test_dependent_surfaces_are_one_line_with_the_rank_and_the_advice():
    """A large det G that vanishes everywhere is not printed whole (it was 5 KB)."""
    terms = " + ".join(f"sin({k}*e1)*w" for k in range(1, 40))
    design = smc_design.load_design(
        {
            "name": "dependent",
            "model": {
                "states": ["e1", "e2"],
                "inputs": ["u", "w"],
                "dynamics": [f"u + {terms}", f"u + {terms}"],
            },
            "surfaces": [
                {"expr": "e1", "reaching": {"law": "constant", "k": 1}},
                {"expr": "e2", "reaching": {"law": "constant", "k": 1}},
            ],
        }
    )
    with pytest.raises(smc_design.DesignError) as caught:
        design.derive()
    message = str(caught.value)
    assert "has rank 1 at most" in message and "one surface per input" in message
    assert len(message) < 300 and "\n" not in message


def test_a_model_undefined_at_most_states_is_named_not_the_surfaces():
    """sqrt(e1 - 2) in the dynamics, undefined over the points the law is checked at, was
    'surfaces: the derived law could not be verified'."""
    design = {
        "name": "undefined_model",
        "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2 + sqrt(e1 - 2)", "u"]},
        "surfaces": [{"expr": "e2 + e1", "reaching": {"law": "exponential", "k": 1, "q": 2}}],
    }
    with pytest.raises(smc_design.DesignError, match=r"^model\.dynamics\[0\]: .* is not finite"):
        smc_design.load_design(design).derive()


@pytest.mark.parametrize("method", ["evaluate", "vectorized"])
def test_a_law_with_controller_states_is_sent_to_to_casadi_by_name(method):
    """evaluate() and vectorized() of a super-twisting law leaked CasADi's 'Incorrect number
    of inputs: Expected 4, got 3'."""
    law = smc_design.load_design("paper_nsmc_sta").derive()
    with pytest.raises(smc_design.DesignError, match=r"^law: .*has z1, z2: use to_casadi\(\)"):
        law.evaluate({}) if method == "evaluate" else law.vectorized()


def test_a_determinant_below_a_doubles_range_names_the_scale_not_the_surfaces():
    """l = 1e200 makes det G = 1/(l**2 m) = 8e-401: 'vanishes everywhere ... give one
    surface per input' blamed the surfaces."""
    design = smc_design.load_design(
        {
            "name": "long_arm",
            "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u/(m*l**2)"]},
            "parameters": {"m": 1.2, "l": 1e200, "lam": 2.0},
            "surfaces": [{"expr": "e2 + lam*e1", "reaching": {"law": "constant", "k": 1}}],
        }
    )
    with pytest.raises(smc_design.DesignError, match="in double precision: det G = ") as caught:
        design.derive()
    assert "8.33E-401" in str(caught.value) and "one surface per input" not in str(caught.value)


@pytest.mark.parametrize(
    ("arguments", "field"),
    [
        ((np.zeros((5, 2)), np.zeros((5, 4))), "x"),
        ((np.zeros((5, 3)), np.zeros((4, 4))), "r"),
        ((np.zeros((0, 3)), np.zeros((0, 4))), "x"),
        ((np.zeros((5, 3)), np.zeros((5, 4)), np.zeros(3)), "p"),
    ],
    ids=["x-columns", "r-rows", "no-rows", "p-length"],
)
def test_the_vectorized_law_names_a_wrong_shape(arguments, field):
    """Wrong shapes reached CasADi ('dimension mismatch', 'Degenerate map')."""
    f = smc_design.load_design("paper_nsmc").derive().vectorized()
    with pytest.raises(smc_design.DesignError) as caught:
        f(*arguments)
    assert caught.value.field == field


@pytest.mark.parametrize(
    ("values", "field"),
    [(None, "values"), ([0.1, 0.0], "values"), ({"e1": None, "e2": 0.0}, "values.e1")],
)
def test_evaluate_names_values_that_are_not_numbers_by_name(values, field):
    law = smc_design.load_design(
        {
            "name": "di",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "surfaces": [{"expr": "e2 + e1", "reaching": {"law": "constant", "k": 1}}],
        }
    ).derive()
    with pytest.raises(smc_design.DesignError) as caught:
        law.evaluate(values)
    assert caught.value.field == field
    assert law.vectorized()([[0.5, 0.0]]).shape == (1, 1)  # r may be left out without references
