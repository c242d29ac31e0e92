"""Property: for surfaces drawn from a small grammar, the derived law gives sdot = R(s).

The check substitutes the law into the model's sdot in sympy and evaluates at random points
with 30 digits, independently of the CasADi path the toolkit verifies itself with.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import smc_design
from tests.conftest import design_from, reaching_residuals

UNICYCLE_SIGNALS = ["x_e", "y_e", "theta_e", "v_r", "omega_r"]
UNARY = ["sin", "cos", "atan", "tanh"]
REACHING = [
    {"law": "constant", "k": 2},
    {"law": "exponential", "k": 1.5, "q": 3},
    {"law": "power_rate", "k": 2, "power": "1/3"},
    {"law": "double_power", "alpha": [2, 4], "power": ["5/9", "9/5"]},
]
SMOOTHING = [
    {"kind": "sign"},
    {"kind": "sat", "epsilon": 0.1},
    {"kind": "sigmoid", "epsilon": 50},
    {"kind": "tanh", "epsilon": 8},
]


def terms(signals: list[str]) -> st.SearchStrategy[str]:
    """Small nonlinear expressions over the signals (the grammar)."""
    leaf = st.one_of(st.sampled_from(signals), st.integers(1, 3).map(str))
    return st.recursive(
        leaf,
        lambda inner: st.one_of(
            st.tuples(inner, st.sampled_from(["+", "-", "*"]), inner).map(
                lambda t: f"({t[0]} {t[1]} {t[2]})"
            ),
            st.tuples(st.sampled_from(UNARY), inner).map(lambda t: f"{t[0]}({t[1]})"),
            inner.map(lambda e: f"({e})**2"),
        ),
        max_leaves=4,
    )


@st.composite
def unicycle_surfaces(draw: st.DrawFn) -> list[str]:
    """Two surfaces, each a state with a nonzero coefficient plus a grammar term."""
    surfaces = []
    for state in draw(st.permutations(["x_e", "y_e", "theta_e"]))[:2]:
        coefficient = draw(st.integers(1, 5))
        extra = draw(terms(UNICYCLE_SIGNALS))
        scale = draw(st.sampled_from(["1/10", "1/3", "1"]))
        surfaces.append(f"{coefficient}*{state} + {scale}*{extra}")
    return surfaces


def derived_or_skip(document: dict) -> smc_design.ControlLaw:
    try:
        return design_from(document).derive()
    except smc_design.DesignError as exc:  # no authority, or not finite at the sampled points
        assume(False)
        raise AssertionError from exc


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    surfaces=unicycle_surfaces(),
    reaching=st.sampled_from(REACHING),
    smoothing=st.sampled_from(SMOOTHING),
)
def test_unicycle_law_enforces_the_reaching_law(surfaces, reaching, smoothing):
    law = derived_or_skip(
        {
            "name": "random_surfaces",
            "model": {"builtin": "unicycle"},
            "smoothing": smoothing,
            "surfaces": [{"expr": s, "reaching": reaching} for s in surfaces],
        }
    )
    residuals = reaching_residuals(law, points=6)
    assume(residuals)
    assert max(residuals) < 1e-9


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    drift=terms(["e1", "e2", "w"]),
    gain=terms(["e1", "w"]),
    surface=terms(["e1", "e2"]),
    reaching=st.sampled_from(REACHING),
)
def test_custom_single_input_law_enforces_the_reaching_law(drift, gain, surface, reaching):
    law = derived_or_skip(
        {
            "name": "random_model",
            "model": {
                "states": ["e1", "e2"],
                "inputs": ["u"],
                "references": ["w"],
                "dynamics": ["e2", f"{drift} + (3 + sin({gain}))*u"],
            },
            "surfaces": [{"expr": f"e2 + 2*e1 + {surface}/10", "reaching": reaching}],
        }
    )
    residuals = reaching_residuals(law, points=6)
    assume(residuals)
    assert max(residuals) < 1e-9
