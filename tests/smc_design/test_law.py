"""ControlLaw's numeric forms agree with each other and with the symbolic law."""

from __future__ import annotations

import casadi
import numpy as np
import pytest
import sympy

import smc_design


@pytest.mark.parametrize("name", ["paper_nsmc", "paper_bsmc", "paper_bsmc_eq41"])
def test_evaluate_vectorized_and_casadi_agree_with_sympy(paper_laws, name):
    law = paper_laws[name]
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (40, 3))
    r = np.column_stack([rng.uniform(0.5, 2, (40, 2)), rng.uniform(-1, 1, (40, 2))])
    batch = law.vectorized()(x, r)
    function = law.to_casadi()
    p = law.parameter_vector()
    for i in range(0, 40, 7):
        values = dict(zip(law.state_names + law.reference_names, [*x[i], *r[i]]))
        point = {sympy.Symbol(k, real=True): v for k, v in {**values, **law.parameters}.items()}
        exact = [float(e.xreplace(point).evalf(30)) for e in law.inputs.values()]
        assert list(law.evaluate(values).values()) == pytest.approx(exact, rel=1e-12)
        assert batch[i] == pytest.approx(exact, rel=1e-12)
        u, s = function(x[i], r[i], p)
        assert np.asarray(u).ravel() == pytest.approx(exact, rel=1e-12)
        surfaces = [float(e.xreplace(point)) for e in law.surfaces]
        assert np.asarray(s).ravel() == pytest.approx(surfaces, rel=1e-12, abs=1e-15)


def test_casadi_function_has_named_inputs(paper_laws):
    f = paper_laws["paper_nsmc"].to_casadi()
    assert isinstance(f, casadi.Function)
    assert f.name_in() == ["x", "r", "p"] and f.name_out() == ["u", "s"]
    assert f.size1_in(1) == 4 and f.size1_in(2) == len(paper_laws["paper_nsmc"].parameters)


def test_parameters_can_be_overridden(paper_laws):
    law = paper_laws["paper_nsmc"]
    point = {"x_e": 0.0, "y_e": 0.0, "theta_e": 0.2, "v_r": 2.0, "omega_r": 1.0}
    assert law.evaluate({**point, "alpha11": 30.0})["omega"] > law.evaluate(point)["omega"]
    with pytest.raises(smc_design.DesignError, match=r"^values: unknown name 'nope'"):
        law.evaluate({**point, "nope": 1.0})
    with pytest.raises(smc_design.DesignError, match=r"^values: missing theta_e"):
        law.evaluate({k: v for k, v in point.items() if k != "theta_e"})


def test_sigmoid_does_not_overflow(paper_laws):
    """The printed sigmoid is NaN for eps*s < -709; the toolkit's form stays finite."""
    law = paper_laws["paper_nsmc_eq41"]
    u = law.evaluate({"x_e": -40.0, "y_e": 0.0, "theta_e": -3.0, "v_r": 2.0, "omega_r": 1.0})
    assert all(np.isfinite(list(u.values())))


def test_latex_names_the_surfaces_and_inputs(paper_laws):
    text = paper_laws["paper_bsmc"].latex()
    assert text.startswith("\\begin{aligned}") and text.endswith("\\end{aligned}")
    assert r"s_{2} &= \theta_{e} + \operatorname{atan}{\left(v_{r} y_{e} \right)}" in text
    assert r"\omega &=" in text


def test_surfaces_are_named_in_the_law_whatever_sign_abs_stores():
    from importlib import resources

    import tomllib

    text = (resources.files("smc_design") / "designs" / "paper_nsmc.toml").read_text()
    document = tomllib.loads(text)
    document["surfaces"][1]["expr"] = "x_e - k1*sin(theta_e/2) - k2*omega_r*y_e"
    law = smc_design.load_design(document).derive()
    readable = law.inputs_in_surfaces()
    s2 = sympy.Symbol("s2", real=True)
    for name, expr in readable.items():
        assert all(a.args[0].is_Symbol for a in expr.atoms(sympy.Abs)), expr
        back = expr.xreplace({s2: law.surfaces[1]})
        assert sympy.simplify(back - law.inputs[name]) == 0


def _explicit(u: str) -> dict:
    return {
        "name": "explicit_sat",
        "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u"]},
        "parameters": {"kp": 4.0, "ki": 1.0},
        "surfaces": [{"expr": "e2 + 2*e1"}],
        "law": {"u": u},
    }


@pytest.mark.parametrize(
    ("u", "shown"),
    [
        ("-kp*e1 + sat(s1, -1)", "got -1"),
        ("-kp*e1 + sat(s1, 0)", "got 0"),
        ("-kp*e1 + sat(s1, ki - 1)", "got ki - 1 = 0"),
        ("-kp*e1 - sigmoid(s1, -50)", "got -50"),
    ],
)
def test_a_boundary_layer_constant_that_is_not_positive_is_refused(u, shown):
    """sat(s1, -1) derived Max(-1, Min(1, -s1)): the feedback's sign flipped silently; a zero
    constant divided by zero (u = inf at t = 0)."""
    with pytest.raises(smc_design.DesignError, match=rf"^law\.u: .* must be > 0 .*{shown}$"):
        smc_design.load_design(_explicit(u))


def test_a_positive_constant_named_by_a_parameter_is_the_laws_width():
    law = smc_design.load_design(_explicit("-kp*e1 - sat(s1, ki)")).derive()
    assert law.evaluate({"e1": 0.0, "e2": 0.5})["u"] == pytest.approx(-0.5)
