"""Property-based fuzzing of the input paths: the expression parser and the design schema.

Whatever a design file holds, loading and deriving it ends in a design or in a `DesignError`
(one line naming the field): never in another exception, which would be an internal error.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import smc_design
from smc_design.core.errors import DesignError
from smc_design.core.expressions import ExpressionContext, parse_expression
from smc_design.core.names import symbol
from tests.smc_design.test_robustness import LIMITED

SIGNALS = ("x_e", "y_e", "theta_e", "v_r", "omega_r", "k", "e1", "e2")
CONTEXT = ExpressionContext({n: symbol(n) for n in SIGNALS})
# pieces of valid and of hostile expressions: deep nesting, huge and tiny literals, names of
# Python and of C, characters the language does not have
TOKENS = [
    *SIGNALS, "1", "0", "2.5", "1e300", "5e-324", "10**400", "9" * 500, "x_e**1000",
    "(", ")", "+", "-", "*", "/", "**", ",", " ", "sin(", "log(", "sqrt(", "abs(", "sign(",
    "atan2(", "min(", "max(", "sig(", "wrap(", "integral(", "pi", "E", "I", "beta", "M_PI",
    "__import__", ".", "[", "]", "{", "}", "'", '"', "#", "\\", "\n", "\uff58", "lambda",
    "(" * 120, ")" * 120, "not", "if", "@", "%", "//", "<", "==", ";", "=", "nan", "inf",
]  # fmt: skip
EXPRESSIONS = st.one_of(
    st.text(max_size=40), st.lists(st.sampled_from(TOKENS), max_size=20).map("".join)
)
VALUES = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**63), 2**63 - 1),
        st.floats(allow_nan=True, allow_infinity=True),
        EXPRESSIONS,
        st.sampled_from(["5/9", "1/3", "-1", "0", "999999999999/1", "rk4", "sat", "tanh"]),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=8,
)
# the limited double integrator of the robustness tests, shorter, with one uncertain state
CUSTOM = {
    **{k: v for k, v in LIMITED.items() if k not in ("plant", "scenario", "uncertainty")},
    "name": "fuzzed",
    "scenario": {"duration": 1.0, "dt": 0.01, "initial_state": [0.5, 0.0]},
    "uncertainty": {"initial": {"e1": {"uniform": [-1, 1]}}},
}
BASES = {
    "custom": CUSTOM,
    **{
        n: smc_design.load_design(n).document for n in ("paper_nsmc", "paper_pid", "paper_nsmc_sta")
    },
}
FUZZ = settings(
    max_examples=300,
    deadline=None,
    database=None,
    derandomize=True,  # the same examples in every run: CI does not flake; widen by hand
    suppress_health_check=list(HealthCheck),
)


def _paths(document: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(document, dict):
        for key, value in document.items():
            out += _paths(value, (*prefix, key))
    elif isinstance(document, list):
        for index, value in enumerate(document):
            out += _paths(value, (*prefix, index))
    return out


@pytest.mark.slow
@FUZZ
@given(EXPRESSIONS)
def test_an_expression_parses_or_is_refused_in_one_line(source):
    try:
        parse_expression(source, "surfaces[0].expr", CONTEXT)
    except DesignError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("surfaces[0].expr: ")


@pytest.mark.slow
@FUZZ
@given(st.sampled_from(sorted(BASES)), st.data())
def test_a_mutated_design_loads_and_derives_or_is_refused_in_one_line(base, data):
    document = json.loads(json.dumps(BASES[base]))
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from([p for p in _paths(document) if p]))
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        action = data.draw(st.sampled_from(["set", "set", "delete", "add"]))
        if action == "set":
            parent[path[-1]] = data.draw(VALUES)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[data.draw(st.text(min_size=1, max_size=6))] = data.draw(VALUES)
    try:
        smc_design.load_design(document).derive()
    except DesignError as exc:
        assert "\n" not in str(exc)


# -- what the fuzzing found (each raised something other than a DesignError before) ----------


def mutated(name: str, path: tuple, value: object) -> dict:
    document = json.loads(json.dumps(smc_design.load_design(name).document))
    parent = document
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    return document


@pytest.mark.parametrize(
    ("name", "path", "value", "words"),
    [
        ("paper_nsmc", ("scenario", "robot_pose"), 1, "scenario.robot_pose: expected a list"),
        ("turtlebot3_nsmc", ("parameters", "k1"), 0, "surfaces: the derived law could not be"),
        ("paper_nsmc", ("tuning", "x\ny"), 1, r"tuning.x\ny: unknown key"),
        ("paper_nsmc", ("surfaces", 0, "expr"), "theta_\uff45", "is not ASCII"),
        ("paper_nsmc", ("surfaces", 0, "expr"), "theta_e # + x_e", "'#' is not part"),
        ("paper_nsmc", ("surfaces", 0, "expr"), "1theta_e", "invalid decimal literal"),
    ],
)
def test_found_by_fuzzing_is_one_line(name, path, value, words):
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(mutated(name, path, value)).derive()
    assert words in str(caught.value) and "\n" not in str(caught.value)


def test_a_gain_of_1e308_is_a_number_not_an_overflow():
    design = smc_design.load_design(mutated("paper_nsmc_sta", ("parameters", "beta11"), 1e308))
    assert design.derive().parameters["beta11"] == 1e308


@pytest.mark.slow
def test_a_surface_of_sixty_factors_derives():
    """sympy's determinant expanded the product (30 factors: 2.6 s; 100 never ended) and the
    singular set factored it: neither happens now."""
    factors = "*".join(f"(1 + x_e/{i})" for i in range(1, 61))
    document = mutated("paper_nsmc", ("surfaces", 1, "expr"), f"k1*x_e*{factors} - k2*y_e")
    law = smc_design.load_design(document).derive()
    assert law.derived and len(law.singular_when) >= 1


def big_custom(states: int, inputs: int) -> dict:
    document = json.loads(json.dumps(CUSTOM))
    names = [f"e{i}" for i in range(states)]
    document["model"] = {
        "states": names,
        "inputs": [f"u{i}" for i in range(inputs)],
        "dynamics": [f"u{i}" if i < inputs else "0" for i in range(states)],
    }
    document["surfaces"] = [
        {"expr": f"e{i}", "reaching": {"law": "constant", "k": "k"}} for i in range(inputs)
    ]
    document["scenario"]["initial_state"] = [0.1] * states
    document.pop("uncertainty")
    return document


@pytest.mark.parametrize(
    ("document", "words"),
    [
        (big_custom(1000, 1000), "model.states: 1000 states: at most 64"),
        (big_custom(40, 40), "model.inputs: 40 inputs: at most 32"),
        (
            {**CUSTOM, "parameters": {f"p{i}": 1.0 for i in range(10_001)}},
            "parameters: 10001 parameters: at most 10000",
        ),
        (
            {**CUSTOM, "scenario": {**CUSTOM["scenario"], "sample_time": 1e300}},
            "scenario.sample_time: 1e+300 s is longer than the run (1 s)",
        ),
    ],
)
def test_sizes_past_the_limits_are_refused(document, words):
    """1000 states and inputs did not derive in minutes; a sample time of 1e300 s ended in an
    OverflowError."""
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(document)
    assert str(caught.value) == words or words in str(caught.value)
