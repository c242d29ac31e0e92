"""Property-based fuzzing of the input paths: the expression parser and the design schema.

Whatever a design file holds, loading and deriving it ends in a design or in a `DesignError`
(one line naming the field): never in another exception, which would be an internal error.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import re
import sys
from collections.abc import Callable

import pytest
import sympy
import tomlkit
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import smc_design
from codegen.package import MAX_C_PARAMETERS, MAX_LAW_NODES, check_law_size
from smc_design.cli import main
from smc_design.core import expressions as language
from smc_design.core.errors import DesignError
from smc_design.core.expressions import ExpressionContext, parse_expression
from smc_design.core.names import symbol
from smc_design.schema.design import MAX_DETERMINANT_FUNCTIONS, MAX_DETERMINANT_TERMS
from smc_design.schema.scenario import INITIAL_KEYS, SCENARIO_KEYS
from smc_design.schema.tuning_table import MAX_CANDIDATE_STEPS, ROBUST_KEYS, TUNING_KEYS
from smc_design.studies.tuning import tuning_spec
from tests.smc_design.test_robustness import LIMITED

SIGNALS = ("x_e", "y_e", "theta_e", "v_r", "omega_r", "k", "e1", "e2")
CONTEXT = ExpressionContext({n: symbol(n) for n in SIGNALS})


@dataclasses.dataclass(frozen=True)
class Limit:
    """One documented limit of the expression language (docs/schema.md, limits): an
    expression of size ``n`` (``build(n)``) is accepted up to ``limit`` and refused past it
    with ``words``."""

    build: Callable[[int], str]
    limit: int
    words: str


# the classes of the last round: depth (formula tree, syntax tree, calls, powers of powers),
# width (calls in a sum, factors of a product) and digit counts, each sized by n
LIMITS = {
    "formula-tree depth": Limit(
        lambda n: "(" * (n - 1) + "x_e" + "**1.01)" * (n - 1),  # a tree n deep
        language.MAX_TREE_DEPTH,
        f"nested more than {language.MAX_TREE_DEPTH} deep",
    ),
    "syntax-tree depth": Limit(
        lambda n: "-" * n + "x_e", language.MAX_DEPTH, "expression nested too deeply"
    ),
    "nested calls": Limit(
        lambda n: "sin(" * n + "x_e" + ")" * n,
        language.MAX_CALL_DEPTH,
        f"function calls nested more than {language.MAX_CALL_DEPTH} deep",
    ),
    "calls in a sum": Limit(
        lambda n: " + ".join(f"sin(x_e*{i})" for i in range(1, n + 1)),
        language.MAX_CALLS,
        f"more than {language.MAX_CALLS} function calls in one expression",
    ),
    "factors of a product": Limit(
        lambda n: "*".join(f"(sin({i}*k*x_e) + 2)" for i in range(1, n + 1)),
        language.MAX_FACTORS,
        f"a product of more than {language.MAX_FACTORS} factors",
    ),
    "towers of powers": Limit(
        lambda n: "**".join(["x_e"] * (n + 1)),  # n powers of a non-numeric exponent
        language.MAX_SYMBOLIC_POWERS,
        f"nested more than {language.MAX_SYMBOLIC_POWERS} deep",
    ),
    "integer digits": Limit(
        lambda n: "9" * n + "*x_e", len(str(language.MAX_INTEGER)) - 1, "integer literal too large"
    ),
    "numeric exponent": Limit(
        lambda n: f"x_e**{n}", language.MAX_NUMERIC_EXPONENT, "exponent out of range"
    ),
    "length": Limit(
        lambda n: "x_e" + " " * (n - 3),
        language.MAX_LENGTH,
        f"longer than {language.MAX_LENGTH} characters",
    ),
}
# an expression of a limit's class, at or past it (up to twice the limit)
SIZED = st.sampled_from(sorted(LIMITS)).flatmap(
    lambda name: st.integers(1, 2 * LIMITS[name].limit + 8).map(LIMITS[name].build)
)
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
    st.text(max_size=40), st.lists(st.sampled_from(TOKENS), max_size=20).map("".join), SIZED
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


def product_surface(factors: int) -> dict:
    """paper_nsmc whose second surface holds a product of ``factors`` factors (k1 one)."""
    product = "*".join(["x_e", *(f"(1 + x_e/{i})" for i in range(1, factors - 1))])
    return mutated("paper_nsmc", ("surfaces", 1, "expr"), f"k1*{product} - k2*y_e")


@pytest.mark.slow
def test_a_surface_of_the_largest_product_derives():
    """sympy's determinant expanded the product (30 factors: 2.6 s; 100 never ended) and the
    singular set factored it: neither happens now; 64 factors took minutes in codegen, and
    more than `MAX_FACTORS` are refused (below)."""
    law = smc_design.load_design(product_surface(language.MAX_FACTORS)).derive()
    assert law.derived and len(law.singular_when) >= 1


def test_a_surface_past_the_largest_product_is_refused():
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(product_surface(language.MAX_FACTORS + 1))
    assert str(caught.value) == (
        f"surfaces[1].expr: a product of more than {language.MAX_FACTORS} factors"
    )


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


# -- the classes of the last round, generated up to and past each documented limit -----------


def one_line_naming_a_field(message: str) -> bool:
    """A refusal as the command line prints it: one line, ``<field>: <reason>``."""
    return "\n" not in message and re.match(r"^[A-Za-z_][\w.\[\]]*: \S", message) is not None


@pytest.mark.parametrize("past", [0, 1, "far"])
@pytest.mark.parametrize("name", sorted(LIMITS))
def test_an_expression_at_a_limit_parses_and_one_past_it_is_refused(name, past):
    limit = LIMITS[name]
    size = limit.limit + (2 * limit.limit if past == "far" else past)
    source = limit.build(size)
    if past == 0:
        assert isinstance(parse_expression(source, "surfaces[1].expr", CONTEXT), sympy.Expr)
        return
    with pytest.raises(DesignError) as caught:
        parse_expression(source, "surfaces[1].expr", CONTEXT)
    message = str(caught.value)
    assert message.startswith("surfaces[1].expr: ") and limit.words in message
    assert one_line_naming_a_field(message)


@settings(max_examples=200, deadline=None, database=None, derandomize=True)
@given(st.sampled_from(sorted(LIMITS)), st.data())
def test_generated_sizes_parse_up_to_their_limit_and_are_refused_past_it(name, data):
    limit = LIMITS[name]
    size = data.draw(st.integers(1, 2 * limit.limit + 8), label="size")
    try:
        parse_expression(limit.build(size), "model.dynamics[1]", CONTEXT)
    except DesignError as exc:
        assert size > limit.limit, f"{name}: {size} is within the limit {limit.limit}: {exc}"
        assert limit.words in str(exc) and one_line_naming_a_field(str(exc))
    else:
        assert size <= limit.limit, f"{name}: {size} is past the limit {limit.limit}"


def test_the_sums_and_towers_of_the_last_round_are_refused_at_once():
    """Before: a tower of 30 x_e** ran past 120 s (100 ended in a RecursionError), a sum of
    150 calls took a minute to derive, a product of 120 calls half a minute."""
    cases = {
        "**".join(["x_e"] * 190): "nested more than",
        "(" * 189 + "x_e" + "**1.01)" * 189: "nested more than",
        " + ".join(f"sin(x_e*{i})" for i in range(1, 150)): "function calls",
        "*".join(f"(sin({i}*k*x_e) + 2)" for i in range(1, 121)): "a product of more than",
    }
    for source, words in cases.items():
        with pytest.raises(DesignError, match=words):
            parse_expression(source, "surfaces[1].expr", CONTEXT)


def coupled_model(inputs: int) -> dict:
    """A custom model whose every input acts on every state: det G has inputs! products."""
    document = big_custom(inputs, inputs)
    document["model"]["dynamics"] = [
        " + ".join(f"{1 + (i == j)}*u{j}" for j in range(inputs)) for i in range(inputs)
    ]
    return document


# the largest number of inputs all coupled whose det G stays within its bound
COUPLED = max(n for n in range(1, 12) if math.factorial(n) <= MAX_DETERMINANT_TERMS)


@pytest.mark.parametrize("inputs", [1, 2, COUPLED, COUPLED + 1, 8, 16, 32])
def test_coupled_inputs_load_up_to_the_bound_of_det_g(inputs):
    """Before: an 8x8 coupled model ran past 120 s in derive and codegen."""
    if inputs <= COUPLED:
        smc_design.load_design(coupled_model(inputs))
        return
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(coupled_model(inputs))
    assert str(caught.value).startswith("surfaces: the inputs are coupled through G")
    assert one_line_naming_a_field(str(caught.value))


def test_the_most_coupled_model_within_the_bound_derives():
    law = smc_design.load_design(coupled_model(COUPLED)).derive()
    assert law.derived and len(law.inputs) == COUPLED


def sines(first: int, second: int) -> dict:
    """paper_nsmc with ``first`` and ``second`` distinct sine terms in its two surfaces."""
    document = mutated(
        "paper_nsmc",
        ("surfaces", 0, "expr"),
        "theta_e + " + " + ".join(f"sin({i}*theta_e)/1000" for i in range(1, first + 1)),
    )
    terms = " + ".join(f"sin({i}*x_e)/1000" for i in range(1, second + 1))
    document["surfaces"][1]["expr"] = f"k1*x_e - k2*omega_r*y_e + {terms}"
    return document


@pytest.mark.parametrize("past", [0, 1, MAX_DETERMINANT_FUNCTIONS // 2])
def test_function_terms_of_det_g_are_bounded_over_all_surfaces(past):
    """Before: two surfaces of 64 sine terms each ran past 90 s in derive (each alone is
    within the limit of an expression)."""
    half = MAX_DETERMINANT_FUNCTIONS // 2
    document = sines(half, MAX_DETERMINANT_FUNCTIONS - half + past)
    if not past:
        smc_design.load_design(document)
        return
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(document)
    count = MAX_DETERMINANT_FUNCTIONS + past
    assert str(caught.value).startswith(f"surfaces: {count} distinct function terms")


@pytest.mark.slow
def test_surfaces_at_the_bound_of_function_terms_derive():
    half = MAX_DETERMINANT_FUNCTIONS // 2
    law = smc_design.load_design(sines(half, MAX_DETERMINANT_FUNCTIONS - half)).derive()
    assert law.derived


def with_parameters(count: int) -> dict:
    """The fuzzed custom design with ``count`` parameters in all."""
    document = json.loads(json.dumps(CUSTOM))
    extra = count - len(document["parameters"])
    document["parameters"].update({f"p{i}": float(i) for i in range(extra)})
    return document


@pytest.mark.parametrize("count", [MAX_C_PARAMETERS, MAX_C_PARAMETERS + 1, 2000, 10_000])
def test_generated_c_takes_parameters_up_to_its_bound(count):
    """Before: 2,000 parameters ran past 90 s in codegen (cppcheck on the step's test of each
    one), 10,000 were allowed by the docs."""
    law = smc_design.load_design(with_parameters(count)).derive()
    if count <= MAX_C_PARAMETERS:
        check_law_size(law)
        return
    with pytest.raises(DesignError) as caught:
        check_law_size(law)
    assert str(caught.value) == (
        f"parameters: {count} parameters: at most {MAX_C_PARAMETERS} in generated C (each is"
        " a member of the parameter struct the step tests)"
    )


def nodes(expressions: list) -> int:
    return sum(1 for e in expressions for _ in sympy.preorder_traversal(e))


@pytest.mark.parametrize("past", [0, 1])
def test_generated_c_takes_laws_up_to_its_bound_of_nodes(past):
    """Before: a law of 370,000 nodes (8 inputs, each on three surfaces) ran past 90 s."""
    law = smc_design.load_design(CUSTOM).derive()
    others = nodes([*law.controller_states.values(), law.determinant])
    wide = sympy.Add(*sympy.symbols(f"w0:{MAX_LAW_NODES - others - 1 + past}"))
    big = dataclasses.replace(law, inputs={"u": wide})
    assert nodes([wide]) + others == MAX_LAW_NODES + past
    if not past:
        check_law_size(big)
        return
    with pytest.raises(DesignError, match=r"^surfaces: the law's formulas have more than"):
        check_law_size(big)


def tuned(overrides: list, robust: dict | None = None) -> dict:
    """The fuzzed custom design (1 s at dt = 0.01 s) with a [tuning] of these scenarios."""
    document = json.loads(json.dumps(CUSTOM))
    document["tuning"] = {"parameters": {"k": [1.0, 5.0]}, "scenarios": overrides}
    if robust is not None:
        document["tuning"]["robust"] = robust
    return document


STEPS_AT_LIMIT = MAX_CANDIDATE_STEPS * CUSTOM["scenario"]["dt"]  # s of one scenario


@pytest.mark.parametrize(
    ("document", "field"),
    [
        (tuned([{"duration": STEPS_AT_LIMIT}]), None),
        (tuned([{"duration": STEPS_AT_LIMIT + 0.01}]), "tuning.scenarios[0].duration"),
        (tuned([{}, {"dt": 1e-9}]), "tuning.scenarios[1].dt"),
        (tuned([{"duration": 10_000.0, "dt": 0.001}]), "tuning.scenarios[0].duration"),
        (tuned([{"duration": 1e300}]), "tuning.scenarios[0].duration"),
        (tuned([{"duration": STEPS_AT_LIMIT / 4}], {"samples": 4}), None),
        (tuned([{"duration": STEPS_AT_LIMIT / 4 + 0.01}], {"samples": 4}), "tuning.scenarios"),
        (
            {**tuned([{}, {}]), "scenario": {**CUSTOM["scenario"], "duration": STEPS_AT_LIMIT}},
            "scenario.duration",
        ),
    ],
)
def test_a_tuning_candidate_runs_at_most_its_bound_of_steps(document, field):
    """Before: 10,000 s tuning scenarios gave no answer in 120 s."""
    if field is None:
        tuning_spec(smc_design.load_design(document))
        return
    design = smc_design.load_design(document)  # a long run still loads and simulates
    with pytest.raises(DesignError) as caught:
        tuning_spec(design)
    assert str(caught.value).startswith(field) and "a tuning candidate runs" in str(caught.value)
    assert one_line_naming_a_field(str(caught.value))


@pytest.mark.parametrize(
    "gain", [sys.float_info.min, math.nextafter(sys.float_info.min, 0), 5e-324, 0.0]
)
def test_a_gain_is_a_normal_double_or_refused(gain):
    """Before: a gain of 5e-324 ended in a ZeroDivisionError inside `bounds`."""
    document = json.loads(json.dumps(CUSTOM))
    document["parameters"]["k"] = gain
    if gain >= sys.float_info.min:
        smc_design.load_design(document)
        return
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(document)
    assert str(caught.value).startswith("surfaces[0].reaching.k: ")


def toml_with_integer(tmp_path, digits: int, key: tuple[str, ...] = ("parameters", "k")) -> str:
    """The fuzzed design as a TOML file whose ``key`` is an integer of ``digits`` digits (its
    text written by hand: Python will not print one of more than 4300 digits)."""
    document = json.loads(json.dumps(CUSTOM))
    parent = document
    for part in key[:-1]:
        parent = parent.setdefault(part, {})
    parent[key[-1]] = 424242
    path = tmp_path / "digits.toml"
    path.write_text(tomlkit.dumps(document).replace("424242", "1" + "0" * (digits - 1)))
    return str(path)


@pytest.mark.parametrize(
    ("digits", "words"),
    [
        (309, None),  # 1e308
        (310, "parameters.k: must be a finite number"),
        (4300, "parameters.k: must be a finite number"),
        (4301, "(k = 10000000...): an integer of 4301 digits: at most 4300"),
        (100_000, "an integer of 100000 digits"),
    ],
)
def test_an_integer_of_any_digit_count_is_a_number_or_refused_in_one_line(tmp_path, digits, words):
    """Before: 4301 digits hit Python's int-to-string limit (an internal ValueError)."""
    path = toml_with_integer(tmp_path, digits)
    if words is None:
        smc_design.load_design(path)
        return
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(path)
    assert words in str(caught.value) and one_line_naming_a_field(str(caught.value))


@pytest.mark.parametrize("key", [("scenario", "noise", "seed"), ("uncertainty", "seed")])
def test_a_seed_of_4301_digits_in_the_file_is_refused_in_one_line(tmp_path, key):
    with pytest.raises(DesignError, match="an integer of 4301 digits"):
        smc_design.load_design(toml_with_integer(tmp_path, 4301, key))


@pytest.mark.parametrize(("command", "digits"), [("tune", 4300), ("tune", 4301), ("robust", 4301)])
def test_a_seed_of_thousands_of_digits_on_the_command_line_is_one_line(
    tmp_path, capsys, command, digits
):
    """A seed the study cannot take is refused before any work: tune takes seeds below 2^32,
    the command line integers of at most 4300 digits (a robustness study takes any of
    those: `test_a_huge_seed_runs_a_study`)."""
    path = tmp_path / "design.toml"
    path.write_text(tomlkit.dumps({**CUSTOM, "tuning": {"parameters": {"k": [1.0, 5.0]}}}))
    arguments = [command, str(path), "--seed", "9" * digits]
    arguments += ["--out", str(tmp_path / "tuned.toml")] if command == "tune" else []
    assert main(arguments) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("smc-design: error: ") and "--seed" in error
    assert "\n" not in error and "internal error" not in error


@pytest.mark.slow
def test_a_huge_seed_runs_a_study(tmp_path, capsys):
    path = tmp_path / "design.toml"
    path.write_text(tomlkit.dumps(CUSTOM))
    assert main(["robust", str(path), "--samples", "2", "--seed", "9" * 4300, "--json"]) == 0


def test_a_reference_with_an_infinite_rate_at_t0_bounds_without_complex_numbers():
    """Before: 2 + sqrt(t) (rate 1/(2 sqrt(t)), infinite at t = 0) ended in a complex number
    inside `bounds`: the sliding phase is linearized at t = 0."""
    from analysis.bounds import compute_bounds

    document = json.loads(json.dumps(CUSTOM))
    document["model"]["references"] = ["w"]
    document["model"]["dynamics"] = ["e2", "gain*u - w*e1"]
    document["scenario"]["references"] = {"w": "2 + sqrt(t)"}
    document.pop("uncertainty")
    result = compute_bounds(smc_design.load_design(document))
    text = json.dumps(result.to_dict(), allow_nan=False)
    assert "j)" not in text  # no complex number anywhere
    assert result.sliding.note == (
        "not linearized at t = 0, where w_dot = 1/(2*sqrt(t)) is not a finite real number"
    )


# -- every TOML type in every [scenario] and [tuning] slot -----------------------------------

TOML_TYPES = {
    "string": "x",
    "integer": 7,
    "float": 0.25,
    "boolean": True,
    "array": [1, "a"],
    "inline table": {"a": 1},
    "offset datetime": datetime.datetime(2024, 5, 1, 12, 0, tzinfo=datetime.timezone.utc),
    "local datetime": datetime.datetime(2024, 5, 1, 12, 0),
    "local date": datetime.date(2024, 5, 1),
    "local time": datetime.time(12, 0),
}
# the fuzzed design with every [tuning] key, so that each has a value to replace
TUNED = {
    **CUSTOM,
    "tuning": {
        "parameters": {"k": [1.0, 5.0]},
        "weights": {"itae": 1.0},
        "scenarios": [{"dt": 0.01}],
        "run": False,
        "robust": {"samples": 4, "risk": "mean"},
    },
}


def schema_slots() -> list[tuple]:
    """Every slot of [scenario] and [tuning], read from the schema's key sets (a key added to
    them is fuzzed too), and every key below them in the fuzzed design."""
    plant = smc_design.load_design(TUNED).model.plant
    scenario_keys = sorted(SCENARIO_KEYS | set(INITIAL_KEYS) | set(plant.initial))
    slots = [("scenario", k) for k in scenario_keys]
    slots += [("tuning", k) for k in sorted(TUNING_KEYS)]
    slots += [("tuning", "robust", k) for k in sorted(ROBUST_KEYS)]
    # a tuning scenario takes the [scenario] keys, and its own plant (studies.tuning)
    slots += [("tuning", "scenarios", 0, k) for k in [*scenario_keys, "plant"]]
    nested = [p for table in ("scenario", "tuning") for p in _paths(TUNED[table], (table,))]
    return sorted(set(slots) | {p for p in nested if len(p) > 1}, key=str)


def with_value(path: tuple, value: object) -> dict:
    document = json.loads(json.dumps(TUNED))
    parent = document
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    return document


@pytest.mark.parametrize("kind", sorted(TOML_TYPES))
@pytest.mark.parametrize("slot", schema_slots(), ids=lambda p: ".".join(map(str, p)))
def test_every_toml_type_in_every_scenario_and_tuning_slot_is_clean(tmp_path, slot, kind):
    """Before: [tuning] weights = "x", scenarios = [1, 2] and scenarios = 3 were internal
    errors. The file goes through TOML, so its values are what tomllib gives."""
    path = tmp_path / "slot.toml"
    path.write_text(tomlkit.dumps(with_value(slot, TOML_TYPES[kind])))
    try:
        design = smc_design.load_design(str(path))
        if slot[0] == "tuning":
            tuning_spec(design)
    except DesignError as exc:
        assert one_line_naming_a_field(str(exc)), str(exc)


@pytest.mark.parametrize(
    ("slot", "value", "words"),
    [
        (("tuning", "weights"), "x", "tuning.weights: expected a table {metric = weight}"),
        (("tuning", "scenarios"), [1, 2], "tuning.scenarios[0]: expected a table of [scenario]"),
        (("tuning", "scenarios"), 3, "tuning.scenarios: expected a list of scenario tables"),
    ],
)
def test_the_tuning_slots_of_the_last_round_name_their_field(slot, value, words):
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(with_value(slot, value))
    assert str(caught.value).startswith(words)
