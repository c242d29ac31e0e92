"""Surfaces engineers write: terminal, nonsingular terminal and integral sliding surfaces."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import sympy

import smc_design
from smc_design.core.names import symbol
from tests import DOUBLE_INTEGRATOR_MODEL

DOUBLE_INTEGRATOR = {
    "name": "terminal",
    "model": DOUBLE_INTEGRATOR_MODEL,
    "parameters": {"b": 2.0},
    "smoothing": {"kind": "tanh", "epsilon": 50},
    "scenario": {"duration": 3.0, "dt": 0.001, "initial_state": [1.0, 0.0]},
}


def design(expr: str, law: str = "exponential", **changes: object) -> smc_design.Design:
    reaching = {"law": law, "k": 2, "q": 3}
    return smc_design.load_design(
        {**DOUBLE_INTEGRATOR, "surfaces": [{"expr": expr, "reaching": reaching}], **changes}
    )


@pytest.mark.parametrize(
    "expr",
    ["e2 + b*abs(e1)**(5/7)*sign(e1)", "e2 + b*sig(e1, 5/7)"],
)
def test_a_terminal_surface_derives_and_is_singular_where_its_law_is(expr):
    law = design(expr).derive()
    assert not law.decoupling_matrix.has(sympy.DiracDelta)
    assert not any(e.has(sympy.DiracDelta) for e in law.inputs.values())
    assert law.singular_when == (symbol("e1"),)  # |e1|^(-2/7) in the law; det G = 1
    assert law.partials["ds1/de1"] == 5 * symbol("b") * sympy.sign(symbol("e1")) ** 2 / (
        7 * sympy.Abs(symbol("e1")) ** sympy.Rational(2, 7)
    )
    result = smc_design.simulate(design(expr))
    assert result.metrics["convergence_time"] is not None


def test_a_nonsingular_terminal_surface_is_singular_where_its_rate_error_vanishes():
    law = design("e1 + b*sig(e2, 7/5)").derive()
    assert law.singular_when == (symbol("e2"),)
    singular = r"singular at the initial state: e2 = 0 is in its singular set"
    with pytest.raises(smc_design.SimulationError, match=singular):
        smc_design.simulate(design("e1 + b*sig(e2, 7/5)"))  # it starts at e2 = 0


def test_the_sign_of_a_surface_has_derivative_zero_away_from_its_jump():
    from smc_design.synthesis.derivation import piecewise_derivative

    x = symbol("x")
    assert piecewise_derivative(sympy.diff(sympy.sign(x) * 3, x)) == 0


@pytest.mark.parametrize(
    ("expr", "message"),
    [
        ("e2 + sig(e1, b)", "the power p must be a number"),
        ("e2 + sig(e1, -1)", "the power p must be > 0"),
        ("e2 + sig(e1, 0)", "the power p must be > 0"),
        ("e2 + sig(e1)", r"sig\(\) takes 2 argument"),
        ("e2 + integral(e1 + integral(e1))", "may not contain another integral"),
        ("e2 + integral(b)", "must depend on a state"),
        ("sqrt(-e1**2 - 1)", "is not real for any real states"),  # was an internal error
        ("e2 + log(-abs(e1) - 1)", "is not real for any real states"),
    ],
)
def test_bad_surface_functions_are_one_line_naming_the_field(expr, message):
    with pytest.raises(smc_design.DesignError, match=message) as err:
        design(expr)
    assert err.value.field == "surfaces[0].expr" and "\n" not in str(err.value)


INTEGRAL = "e2 + 3*e1 + 2*integral(e1)"


def test_an_integral_surface_adds_a_controller_state_and_removes_a_constant_offset():
    integral = design(
        INTEGRAL,
        scenario={**DOUBLE_INTEGRATOR["scenario"], "duration": 10.0, "disturbance": {"u": "1.5"}},
    )
    law = integral.derive()
    assert law.controller_states == {"integral1": symbol("e1")}
    assert law.verification.max_relative_error < 1e-12  # the chain rule through integral1
    result = smc_design.simulate(integral)
    assert abs(result.states[-1, 0]) < 2e-4
    plain = design("e2 + 3*e1", scenario=integral.document["scenario"])
    # without the integral the boundary layer of tanh keeps an offset under the constant load
    assert abs(smc_design.simulate(plain).states[-1, 0]) > 10 * abs(result.states[-1, 0])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("expr", [INTEGRAL, "e2 + b*sig(e1, 5/7)"])
@pytest.mark.parametrize("real", ["double", "float"])
def test_terminal_and_integral_surfaces_verify_in_c(expr, real):
    from codegen import verify

    report = verify(design(expr).derive(), real, samples=2000)
    assert report.passed, report.failures
    assert np.isfinite(report.max_rel_err)


@pytest.mark.slow
def test_min_and_max_in_surfaces_and_piecewise_references():
    piecewise = smc_design.load_design(
        {
            **DOUBLE_INTEGRATOR,
            "name": "piecewise",
            "model": {
                "states": ["e1", "e2"],
                "inputs": ["u"],
                "references": ["w"],
                "dynamics": ["e2", "u - w"],
            },
            "surfaces": [
                {
                    "expr": "e2 + max(2*e1, e1 + 0.5) + min(e1, 0)",
                    "reaching": {"law": "exponential", "k": 2, "q": 3},
                }
            ],
            "scenario": {**DOUBLE_INTEGRATOR["scenario"], "references": {"w": "min(t, 1)"}},
        }
    )
    law = piecewise.derive()
    assert not any(e.has(sympy.Heaviside) for e in law.inputs.values())
    rate = str(piecewise.scenario.reference_rates["w"])
    assert rate == "Piecewise((1, t < 1), (0, t > 1), (1/2, True))"  # the mean at the kink
    result = smc_design.simulate(piecewise)
    assert np.isfinite(result.inputs).all()
    if shutil.which("gcc"):
        from codegen import verify

        for real in ("double", "float"):
            report = verify(law, real, samples=1000)
            assert report.passed, report.failures


@pytest.mark.parametrize(
    "expr", ["e2 + b*sig(e1, 5/7)", "max(e1, 2*e1) + e2", "e1 + min(e2, 1)", "max(e2, 2*e2) + e1"]
)
def test_bounds_and_derive_of_piecewise_and_terminal_surfaces_end_in_no_internal_error(expr):
    """Review findings: bounds linearized a terminal surface with DiracDelta, a zero branch of
    G reached CasADi as zoo."""
    from analysis.bounds import compute_bounds

    d = design(expr)
    law = d.derive()
    assert law.verification is not None
    bounds = compute_bounds(d)
    assert bounds.surfaces[0].values["t_exact"] is not None


def test_a_generated_state_name_may_not_replace_a_declared_one():
    document = {
        **DOUBLE_INTEGRATOR,
        "surfaces": [{"expr": "e2 + e1 + integral(e1)"}],
        "law": {"u": "-s1"},
        "controller": {"states": {"integral1": "e2"}},
    }
    with pytest.raises(smc_design.DesignError, match=r"^surfaces\[0\]\.expr: .*'integral1'"):
        smc_design.load_design(document)


def test_sig_powers_and_metric_lists_are_bounded():
    with pytest.raises(smc_design.DesignError, match="at most 1000"):
        design("e2 + sig(e1, 10**30)")
    with pytest.raises(
        smc_design.DesignError, match=r"^metrics\.errors\[1\]: 'e1' is listed twice"
    ):
        design("e2 + e1", metrics={"errors": ["e1", "e1"]})


@pytest.mark.slow
def test_a_time_varying_surface_derives_and_its_c_step_reads_t_last():
    """s = e2 + c e1 - c exp(-t/tau): s(0) = 0 from e = (1, 0), so the law holds s at 0 from
    the start and e1 follows the prescribed decay."""
    timed = smc_design.load_design(
        {
            **DOUBLE_INTEGRATOR,
            "parameters": {"c": 3.0, "tau": 0.2},
            "surfaces": [
                {
                    "expr": "e2 + c*e1 - c*exp(-t/tau)",
                    "reaching": {"law": "exponential", "k": 2, "q": 5},
                }
            ],
        }
    )
    law = timed.derive()
    assert law.uses_time and law.reference_names == ["t"]
    assert law.verification.max_relative_error < 1e-12  # ds/dt is in sdot
    result = smc_design.simulate(timed)
    assert np.abs(result.surfaces).max() < 1e-6
    if shutil.which("gcc"):
        from codegen import generate, verify

        assert generate(law).manifest["references"] == ["t"]
        for real in ("double", "float"):
            report = verify(law, real, samples=1000)
            assert report.passed, report.failures


@pytest.mark.parametrize(
    ("source", "origins"),
    [
        ("paper_nsmc", {}),
        ("paper_nsmc_sta", {"z1": "reaching", "z2": "reaching"}),
        ("paper_pid", "controller"),
    ],
)
def test_every_controller_state_is_one_kind_with_its_origin(source, origins):
    law = smc_design.load_design(source).derive()
    assert [s.name for s in law.states] == list(law.controller_states)
    assert {s.name: s.rate for s in law.states} == law.controller_states
    wanted = origins if isinstance(origins, dict) else dict.fromkeys(law.controller_states, origins)
    assert {s.name: s.origin for s in law.states} == wanted


def test_an_integral_and_a_reaching_state_are_collected_once_in_order():
    document = {
        **DOUBLE_INTEGRATOR,
        "surfaces": [
            {
                "expr": "e2 + 2*e1 + integral(e1)",
                "reaching": {"law": "super_twisting", "k1": 6, "k2": 20},
            }
        ],
    }
    law = smc_design.load_design(document).derive()
    assert [(s.origin, s.in_surfaces) for s in law.states] == [
        ("integral", True),
        ("reaching", False),
    ]
