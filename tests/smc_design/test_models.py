"""Error models: eq. 5 is derived from eq. 1 and eq. 4; custom models must be control-affine."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy

import smc_design
from smc_design.core.names import symbol
from smc_design.models import unicycle
from tests.conftest import design_from


def test_unicycle_error_dynamics_are_eq5():
    x_e, y_e, theta_e, v, omega, v_r, omega_r = (
        symbol(n) for n in ("x_e", "y_e", "theta_e", "v", "omega", "v_r", "omega_r")
    )
    eq5 = sympy.Matrix(
        [
            y_e * omega + v_r * sympy.cos(theta_e) - v,
            -x_e * omega + v_r * sympy.sin(theta_e),
            omega_r - omega,
        ]
    )
    assert sympy.simplify(unicycle().dynamics - eq5) == sympy.zeros(3, 1)


def test_unicycle_error_rate_matches_finite_differences_of_the_plant():
    """Move both poses by eq. 1 for a tiny step and difference eq. 4 numerically."""
    plant = unicycle().plant
    rng = np.random.default_rng(5)
    for _ in range(5):
        pose, ref = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        v, omega, v_r, omega_r = rng.uniform(-2, 2, 4)

        def errors(p: np.ndarray, r: np.ndarray) -> np.ndarray:
            c, s = math.cos(p[2]), math.sin(p[2])
            dx, dy = r[0] - p[0], r[1] - p[1]
            return np.array([c * dx + s * dy, -s * dx + c * dy, r[2] - p[2]])

        def rates(p: np.ndarray, speed: float, turn: float) -> np.ndarray:
            return np.array([speed * math.cos(p[2]), speed * math.sin(p[2]), turn])

        h = 1e-6
        numeric = (
            errors(pose + h * rates(pose, v, omega), ref + h * rates(ref, v_r, omega_r))
            - errors(pose - h * rates(pose, v, omega), ref - h * rates(ref, v_r, omega_r))
        ) / (2 * h)
        e = errors(pose, ref)
        values = dict(
            zip(
                ("x_e", "y_e", "theta_e", "v", "omega", "v_r", "omega_r"),
                (*e, v, omega, v_r, omega_r),
            )
        )
        symbolic = unicycle().dynamics.xreplace({symbol(k): val for k, val in values.items()})
        assert np.allclose([float(z) for z in symbolic], numeric, atol=1e-6)
        assert plant.name == "unicycle"


def test_unicycle_affine_split_reassembles_the_dynamics():
    m = unicycle()
    assert sympy.expand(m.drift + m.input_matrix * sympy.Matrix(m.inputs) - m.dynamics) == (
        sympy.zeros(3, 1)
    )


@pytest.mark.parametrize("term", ["u**2", "sin(u)", "abs(u)", "u*exp(u)", "sign(u)"])
def test_non_affine_dynamics_are_refused(term):
    with pytest.raises(smc_design.DesignError, match=r"^model\.dynamics\[1\]: .*not affine"):
        design_from(
            {
                "name": "bad",
                "model": {
                    "states": ["e1", "e2"],
                    "inputs": ["u"],
                    "dynamics": ["e2", f"e1 + {term}"],
                },
            }
        )


def test_reference_rates_are_symbols_the_dynamics_may_use():
    design = design_from(
        {
            "name": "tracker",
            "model": {
                "states": ["e"],
                "inputs": ["u"],
                "references": ["r"],
                "dynamics": ["r_dot - u"],
            },
            "surfaces": [{"expr": "e", "reaching": {"law": "exponential", "k": 1, "q": 2}}],
        }
    )
    law = design.derive()
    assert law.reference_names == ["r", "r_dot"]
    assert law.evaluate({"e": 0.5, "r": 0.0, "r_dot": 3.0})["u"] == pytest.approx(
        3.0 + 1.0 + 2 * 0.5
    )


@pytest.mark.slow
def test_the_stateless_built_ins_are_those_without_controller_states(paper_laws):
    from tests import STATELESS_BUILTINS

    derived = tuple(n for n, law in sorted(paper_laws.items()) if not law.controller_states)
    assert derived == STATELESS_BUILTINS
