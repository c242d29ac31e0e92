"""Malformed designs are refused with one line naming the field, and nothing in them is run.

Guarantees checked here (docs/schema.md and docs/cli.md):

* every malformed design of the table raises `smc_design.DesignError` whose message is one line
  starting with the offending field path and ": " (``surfaces[1].reaching.power[0]: ...``);
* ``smc-design derive`` on the same files exits 2 with exactly one line on stderr, nothing on
  stdout and no traceback (in-process for every row, as a real subprocess for a few);
* loading and deriving any design, valid or not, never creates the canary file the injection
  rows aim at, and never calls ``eval``/``exec``/``sympify``/``parse_expr`` on text (imports
  and the standard library's and sympy's own generated code aside);
* the built-in designs and the bases the table is made from load and derive, so the table
  cannot pass by refusing everything.
"""

from __future__ import annotations

import builtins
import contextlib
import importlib
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import pytest
import sympy

import smc_design
import smc_design.cli
from smc_design.schema.design import tomllib
from tests import DOUBLE_INTEGRATOR_MODEL, STATELESS_BUILTINS

PROJECT_ROOT = Path(__file__).resolve().parents[2]
CANARY = "@CANARY@"
NSMC = (
    (resources.files("smc_design") / "designs" / "paper_nsmc.toml")
    .read_text(encoding="utf-8")
    .split("\n[tuning]")[0]  # the rows below add their own [tuning] tables
)
CUSTOM = """\
name = "pendulum"

[model]
states = ["e1", "e2"]
inputs = ["u"]
references = ["w"]
dynamics = ["e2", "-w**2*sin(e1) + u"]

[parameters]
k = 3
lam = 2

[[surfaces]]
expr = "lam*e1 + e2"
reaching = { law = "exponential", k = "k", q = 1 }
"""
SECOND_SURFACE = (
    "[[surfaces]]                        # eq. 18\n"
    'expr = "k1*x_e - k2*omega_r*y_e"\n'
    'reaching = { law = "double_power", alpha = ["alpha21", "alpha22"], power = ["7/9", "13/5"] }\n'
)
THIRD_SURFACE = '[[surfaces]]\nexpr = "y_e"\nreaching = { law = "constant", k = 1 }\n'


def replaced_once(base: str, old: str, new: str) -> str:
    """``base`` with its single occurrence of ``old`` replaced (a stale table fails loudly)."""
    if base.count(old) != 1:
        raise ValueError(f"{old!r} occurs {base.count(old)} times in the base design, not once")
    return base.replace(old, new)


def nsmc(old: str, new: str) -> str:
    """paper_nsmc with one change."""
    return replaced_once(NSMC, old, new)


def nsmc_surface(index: int, expr: str) -> str:
    """paper_nsmc with the expression of surface ``index`` replaced (TOML-escaped by caller)."""
    original = ['expr = "theta_e"', 'expr = "k1*x_e - k2*omega_r*y_e"'][index]
    return nsmc(original, f'expr = "{expr}"')


def nsmc_with_law(v: str, omega: str | None, extra: str = "") -> str:
    """paper_nsmc with an explicit [law] table (``omega=None`` leaves omega out)."""
    rows = [f'v = "{v}"'] + ([f'omega = "{omega}"'] if omega is not None else []) + [extra]
    return NSMC + "\n[law]\n" + "\n".join(row for row in rows if row) + "\n"


def custom(old: str, new: str) -> str:
    """The custom pendulum design with one change."""
    return replaced_once(CUSTOM, old, new)


def custom_dynamics(second: str) -> str:
    """The custom design with d/dt e2 replaced."""
    return custom('"-w**2*sin(e1) + u"', f'"{second}"')


@dataclass(frozen=True)
class Malformed:
    """One row of the table: the field its error names, the design text, where it is found.

    ``bug`` is set when the library does not refuse the design as the contract requires; the
    row then runs as a strict xfail.
    """

    id: str
    field: str
    design: str
    found_by: Literal["load", "derive"] = "load"
    bug: str | None = None


MALFORMED: tuple[Malformed, ...] = (
    # reaching laws
    Malformed(
        "double_power-power0-above-1",
        "surfaces[1].reaching.power[0]",
        nsmc('["7/9", "13/5"]', '["13/5", "13/5"]'),
    ),
    Malformed(
        "double_power-power0-equal-1",
        "surfaces[0].reaching.power[0]",
        nsmc('["5/9", "9/5"]', '["1", "9/5"]'),
    ),
    Malformed(
        "double_power-power1-below-1",
        "surfaces[1].reaching.power[1]",
        nsmc('["7/9", "13/5"]', '["7/9", "1/2"]'),
    ),
    Malformed(
        "double_power-power1-equal-1-number",
        "surfaces[0].reaching.power[1]",
        nsmc('["5/9", "9/5"]', '["5/9", 1]'),
    ),
    Malformed(
        "power-zero-denominator",
        "surfaces[0].reaching.power[0]",
        nsmc('["5/9", "9/5"]', '["5/0", "9/5"]'),
    ),
    Malformed(
        "power-not-numeric",
        "surfaces[0].reaching.power[0]",
        nsmc('["5/9", "9/5"]', '["five/nine", "9/5"]'),
    ),
    Malformed(
        "power-nan-string",
        "surfaces[0].reaching.power[0]",
        nsmc('["5/9", "9/5"]', '["nan", "9/5"]'),
    ),
    Malformed(
        "power-toml-inf", "surfaces[1].reaching.power[1]", nsmc('["7/9", "13/5"]', '["7/9", inf]')
    ),
    Malformed(
        "power-integer-too-long-for-int",
        "surfaces[0].reaching.power[0]",
        nsmc('["5/9", "9/5"]', f'["1{"0" * 5000}/1", "9/5"]'),
    ),
    Malformed(
        "power-list-wrong-length", "surfaces[0].reaching.power", nsmc('["5/9", "9/5"]', '["5/9"]')
    ),
    Malformed("power-missing", "surfaces[1].reaching.power", nsmc(', power = ["7/9", "13/5"]', "")),
    Malformed(
        "gain-negative-number",
        "surfaces[0].reaching.alpha[0]",
        nsmc('["alpha11", "alpha12"]', '[-15, "alpha12"]'),
    ),
    Malformed(
        "gain-negative-parameter",
        "surfaces[1].reaching.alpha[0]",
        nsmc("alpha21 = 15", "alpha21 = -15"),
    ),
    Malformed(
        "gain-zero-number",
        "surfaces[1].reaching.alpha[1]",
        nsmc('["alpha21", "alpha22"]', '["alpha21", 0]'),
    ),
    Malformed(
        "gain-zero-parameter", "surfaces[0].reaching.alpha[1]", nsmc("alpha12 = 15", "alpha12 = 0")
    ),
    Malformed(
        "gain-unknown-parameter",
        "surfaces[0].reaching.alpha[1]",
        nsmc('["alpha11", "alpha12"]', '["alpha11", "alpha13"]'),
    ),
    Malformed(
        "reaching-unknown-law",
        "surfaces[0].reaching.law",
        nsmc(
            'law = "double_power", alpha = ["alpha11"', 'law = "triple_power", alpha = ["alpha11"'
        ),
    ),
    Malformed(
        "reaching-unknown-key",
        "surfaces[1].reaching.beta",
        nsmc('power = ["7/9", "13/5"] }', 'power = ["7/9", "13/5"], beta = 1 }'),
    ),
    # surfaces
    Malformed("surface-unknown-symbol", "surfaces[0].expr", nsmc_surface(0, "theta_e + z_e")),
    Malformed(
        "surface-reference-derivative",
        "surfaces[1].expr",
        nsmc_surface(1, "k1*x_e - k2*omega_r*y_e + v_r_dot"),
    ),
    Malformed(
        "surface-unknown-key",
        "surfaces[0].weight",
        nsmc('expr = "theta_e"\n', 'expr = "theta_e"\nweight = 1\n'),
    ),
    Malformed("surface-count-1-for-2-inputs", "surfaces", nsmc(SECOND_SURFACE, "")),
    Malformed(
        "surface-count-3-for-2-inputs",
        "surfaces",
        nsmc(SECOND_SURFACE, SECOND_SURFACE + "\n" + THIRD_SURFACE),
    ),
    Malformed("surface-without-state", "surfaces[0].expr", nsmc_surface(0, "v_r")),
    Malformed(
        "surface-caret-power", "surfaces[1].expr", nsmc_surface(1, "k1*x_e^2 - k2*omega_r*y_e")
    ),
    Malformed(
        "surface-division-by-zero", "surfaces[0].expr", nsmc_surface(0, "theta_e/(x_e - x_e)")
    ),
    Malformed(
        "surface-complex-constant", "surfaces[0].expr", nsmc_surface(0, "theta_e + sqrt(-1)")
    ),
    Malformed("surface-complex-power", "surfaces[0].expr", nsmc_surface(0, "theta_e*(-8)**(1/3)")),
    Malformed(
        "no-authority-collinear-surfaces",
        "surfaces",
        replaced_once(nsmc_surface(1, "2*x_e"), 'expr = "theta_e"', 'expr = "x_e"'),
        found_by="derive",
    ),
    Malformed(
        "no-authority-custom-relative-degree-2",
        "surfaces",
        custom('expr = "lam*e1 + e2"', 'expr = "e1"'),
        found_by="derive",
    ),
    # smoothing
    Malformed(
        "smoothing-unknown-kind", "smoothing.kind", nsmc('kind = "sigmoid"', 'kind = "logistic"')
    ),
    Malformed("smoothing-missing-epsilon", "smoothing.epsilon", nsmc('epsilon = "epsilon"\n', "")),
    Malformed(
        "smoothing-unknown-key",
        "smoothing.width",
        nsmc('epsilon = "epsilon"\n', 'epsilon = "epsilon"\nwidth = 1\n'),
    ),
    Malformed(
        "smoothing-zero-epsilon",
        "smoothing.epsilon",
        nsmc('epsilon = "epsilon"\n', "epsilon = 0\n"),
    ),
    Malformed(
        "smoothing-sign-with-epsilon",
        "smoothing.epsilon",
        nsmc('kind = "sigmoid"', 'kind = "sign"'),
    ),
    # top level, model, scenario, tuning
    Malformed("top-level-unknown-key", "version", nsmc("[model]\n", "version = 2\n\n[model]\n")),
    Malformed("top-level-missing-model", "model", nsmc('[model]\nbuiltin = "unicycle"\n', "")),
    Malformed(
        "model-unknown-key",
        "model.states",
        nsmc('builtin = "unicycle"\n', 'builtin = "unicycle"\nstates = ["a"]\n'),
    ),
    Malformed(
        "model-unknown-builtin",
        "model.builtin",
        nsmc('builtin = "unicycle"', 'builtin = "bicycle"'),
    ),
    Malformed(
        "scenario-unknown-key", "scenario.speed", nsmc("dt = 0.001\n", "dt = 0.001\nspeed = 1\n")
    ),
    Malformed(
        "tuning-unknown-key",
        "tuning.paramters",
        NSMC + "\n[tuning]\nparamters = { k1 = [1, 100] }\n",
    ),
    Malformed(
        "tuning-unknown-parameter",
        "tuning.parameters.k9",
        NSMC + "\n[tuning]\nparameters = { k9 = [1, 100] }\n",
    ),
    Malformed(
        "tuning-bounds-reversed",
        "tuning.parameters.k1",
        NSMC + "\n[tuning]\nparameters = { k1 = [100, 1] }\n",
    ),
    # numbers
    Malformed("parameter-inf", "parameters.k1", nsmc("k1 = 10", "k1 = inf")),
    Malformed("parameter-minus-inf", "parameters.k1", nsmc("k1 = 10", "k1 = -inf")),
    Malformed("parameter-nan", "parameters.k2", nsmc("k2 = 15", "k2 = nan")),
    Malformed(
        "parameter-float-overflow", "parameters.epsilon", nsmc("epsilon = 50", "epsilon = 1e309")
    ),
    Malformed(
        "parameter-integer-overflows-float", "parameters.k1", nsmc("k1 = 10", f"k1 = 1{'0' * 400}")
    ),
    Malformed("parameter-string", "parameters.k1", nsmc("k1 = 10", 'k1 = "10"')),
    Malformed("parameter-boolean", "parameters.k1", nsmc("k1 = 10", "k1 = true")),
    # names
    Malformed("name-starts-with-digit", "name", nsmc('name = "paper_nsmc"', 'name = "1abc"')),
    Malformed("name-with-dash", "name", nsmc('name = "paper_nsmc"', 'name = "my-design"')),
    Malformed("name-with-space", "name", nsmc('name = "paper_nsmc"', 'name = "a b"')),
    Malformed("name-c-keyword-int", "name", nsmc('name = "paper_nsmc"', 'name = "int"')),
    Malformed("name-c-keyword-return", "name", nsmc('name = "paper_nsmc"', 'name = "return"')),
    Malformed("name-missing", "name", nsmc('name = "paper_nsmc"\n', "")),
    Malformed(
        "parameter-c-keyword-double", "parameters.double", nsmc("k1 = 10", "k1 = 10\ndouble = 1")
    ),
    Malformed(
        "parameter-c-keyword-while", "parameters.while", nsmc("k1 = 10", "k1 = 10\nwhile = 1")
    ),
    Malformed(
        "parameter-python-keyword", "parameters.lambda", nsmc("k1 = 10", "k1 = 10\nlambda = 1")
    ),
    Malformed("parameter-reserved-t", "parameters.t", nsmc("k1 = 10", "k1 = 10\nt = 1")),
    Malformed("parameter-named-like-state", "parameters.x_e", nsmc("k1 = 10", "k1 = 10\nx_e = 1")),
    Malformed(
        "parameter-named-like-input", "parameters.omega", nsmc("k1 = 10", "k1 = 10\nomega = 1")
    ),
    Malformed(
        "custom-input-named-like-state",
        "model.inputs[0]",
        custom('inputs = ["u"]', 'inputs = ["e1"]'),
    ),
    Malformed(
        "custom-state-c-keyword",
        "model.states[1]",
        custom('states = ["e1", "e2"]', 'states = ["e1", "float"]'),
    ),
    # custom dynamics
    Malformed(
        "custom-not-affine-square", "model.dynamics[1]", custom_dynamics("-w**2*sin(e1) + u**2")
    ),
    Malformed(
        "custom-not-affine-sin", "model.dynamics[1]", custom_dynamics("-w**2*sin(e1) + sin(u)")
    ),
    Malformed(
        "custom-not-affine-abs", "model.dynamics[1]", custom_dynamics("-w**2*sin(e1) + abs(u)")
    ),
    Malformed(
        "custom-dynamics-count", "model.dynamics", custom('dynamics = ["e2", ', "dynamics = [")
    ),
    Malformed(
        "custom-dynamics-missing",
        "model.dynamics",
        custom('dynamics = ["e2", "-w**2*sin(e1) + u"]\n', ""),
    ),
    # explicit [law]
    Malformed("law-missing-input", "law.omega", nsmc_with_law("v_r", None)),
    Malformed("law-unknown-input", "law.u3", nsmc_with_law("v_r", "omega_r", 'u3 = "0"')),
    Malformed("law-cycle", "law.v", nsmc_with_law("v_r + omega", "omega_r + v")),
    Malformed("law-unknown-surface", "law.omega", nsmc_with_law("v_r", "omega_r + s3")),
    Malformed(
        "law-sigmoid-without-epsilon",
        "law.v",
        replaced_once(
            nsmc_with_law("v_r + sigmoid(s2)", "omega_r"),
            '[smoothing]\nkind = "sigmoid"\nepsilon = "epsilon"\n',
            "",
        ),
    ),
    # TOML
    Malformed("toml-syntax", "design", nsmc("k1 = 10", "k1 = = 10")),
    Malformed("toml-deeply-nested-array", "design", NSMC + f"\nextra = {'[' * 5000}{']' * 5000}\n"),
    # expressions that try to run code
    Malformed(
        "code-import-os-system",
        "surfaces[0].expr",
        nsmc_surface(0, f"__import__('os').system('touch {CANARY}')"),
    ),
    Malformed("code-lambda-call", "surfaces[0].expr", nsmc_surface(0, "(lambda: 0)()")),
    Malformed("code-attribute", "surfaces[0].expr", nsmc_surface(0, "x_e.__class__")),
    Malformed(
        "code-subclasses-escape",
        "surfaces[0].expr",
        nsmc_surface(0, "().__class__.__bases__[0].__subclasses__()"),
    ),
    Malformed("code-open-file", "surfaces[0].expr", nsmc_surface(0, f"open('{CANARY}', 'w')")),
    Malformed("code-subscript", "surfaces[0].expr", nsmc_surface(0, "theta_e[0]")),
    Malformed("code-f-string", "surfaces[0].expr", nsmc_surface(0, "f'{theta_e}'")),
    Malformed("code-string-literal", "surfaces[0].expr", nsmc_surface(0, "'theta_e'")),
    Malformed(
        "code-list-comprehension",
        "surfaces[0].expr",
        nsmc_surface(0, "[theta_e for theta_e in (1, 2)]"),
    ),
    Malformed(
        "code-generator", "surfaces[0].expr", nsmc_surface(0, "sum(theta_e for theta_e in (1, 2))")
    ),
    Malformed("code-eval", "surfaces[0].expr", nsmc_surface(0, "eval('1')")),
    Malformed(
        "code-exec", "surfaces[0].expr", nsmc_surface(0, f"exec(\\\"open('{CANARY}', 'w')\\\")")
    ),
    Malformed("code-walrus", "surfaces[0].expr", nsmc_surface(0, "(theta_e := 1)")),
    Malformed("code-conditional", "surfaces[0].expr", nsmc_surface(0, "theta_e if x_e else 0")),
    Malformed("code-huge-power", "surfaces[0].expr", nsmc_surface(0, "theta_e + 10**10**10")),
    Malformed(
        "code-huge-symbolic-exponent", "surfaces[0].expr", nsmc_surface(0, "theta_e**(10**25)")
    ),
    Malformed(
        "code-deeply-nested-calls",
        "surfaces[0].expr",
        nsmc_surface(0, "sin(" * 80 + "theta_e" + ")" * 80),
    ),
    Malformed(
        "code-deeply-nested-parentheses",
        "surfaces[0].expr",
        nsmc_surface(0, "(" * 300 + "theta_e" + ")" * 300),
    ),
    Malformed("code-long-unary-chain", "surfaces[0].expr", nsmc_surface(0, "-" * 3000 + "theta_e")),
    Malformed(
        "code-very-long-expression",
        "surfaces[0].expr",
        nsmc_surface(0, " + ".join(["theta_e"] * 700)),
    ),
    Malformed(
        "code-in-law",
        "law.v",
        nsmc_with_law(f"__import__('os').system('touch {CANARY}')", "omega_r"),
    ),
    Malformed(
        "code-in-custom-dynamics",
        "model.dynamics[1]",
        custom_dynamics(f"open('{CANARY}', 'w') + u"),
    ),
)

VALID_BASES = {"paper_nsmc-text": NSMC, "custom-pendulum": CUSTOM}
SUBPROCESS_ROWS = (
    "code-import-os-system",
    "double_power-power0-above-1",
    "no-authority-collinear-surfaces",
)
# Library code that legitimately compiles its own source text while sympy works.
LIBRARY_CODE_GENERATORS = ("collections/__init__.py", "sympy/polys/monomials.py")


def rows_as_params(*, strict_bugs: bool) -> list[Any]:
    """The table as pytest params; known library bugs become strict xfails when asked."""
    params = []
    for row in MALFORMED:
        marks = [pytest.mark.xfail(strict=True, reason=row.bug)] if strict_bugs and row.bug else []
        params.append(pytest.param(row, id=row.id, marks=marks))
    return params


def write_design(tmp_path: Path, text: str) -> Path:
    """The design written to a file, with the canary placeholder pointing into ``tmp_path``."""
    path = tmp_path / "design.toml"
    path.write_text(text.replace(CANARY, str(tmp_path / "CANARY")), encoding="utf-8")
    return path


def refusal_of(path: Path, found_by: Literal["load", "derive"]) -> smc_design.DesignError:
    """The DesignError of loading (or, for ``found_by="derive"``, deriving) the design."""
    if found_by == "load":
        with pytest.raises(smc_design.DesignError) as caught:
            smc_design.load_design(path)
    else:
        design = smc_design.load_design(path)
        with pytest.raises(smc_design.DesignError) as caught:
            design.derive()
    return caught.value


def load_and_derive_ignoring_refusal(source: str | Path) -> None:
    """Load and derive; any exception counts as a refusal (the guard checks the rest)."""
    with contextlib.suppress(Exception):
        smc_design.load_design(source).derive()


def _is_tolerated_library_exec(first_argument: object) -> bool:
    """Whether the eval/exec being recorded is an import or a library's own generated code."""
    caller = sys._getframe(2).f_code.co_filename.replace(os.sep, "/")
    if caller.startswith("<frozen importlib") and not isinstance(first_argument, str):
        return True
    return caller.endswith(LIBRARY_CODE_GENERATORS)


@contextlib.contextmanager
def recorded_code_execution(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """Record eval/exec of anything but imports and sympy's own code generation, and every
    sympify/parse_expr of a string, while the block runs."""
    recorded: list[str] = []

    def exec_recorder(name: str, original: Callable[..., Any]) -> Callable[..., Any]:
        def record(*args: Any, **kwargs: Any) -> Any:
            first = args[0] if args else None
            if not _is_tolerated_library_exec(first):
                recorded.append(f"{name}({first!r:.80})")
            return original(*args, **kwargs)

        return record

    def text_recorder(name: str, original: Callable[..., Any]) -> Callable[..., Any]:
        def record(*args: Any, **kwargs: Any) -> Any:
            if args and isinstance(args[0], str):
                recorded.append(f"{name}({args[0]!r:.80})")
            return original(*args, **kwargs)

        return record

    sympify_module = importlib.import_module("sympy.core.sympify")
    parser_module = importlib.import_module("sympy.parsing.sympy_parser")
    # the libraries the toolkit imports only when a design needs them (scipy.optimize for a
    # super-twisting certificate), imported before the block: their first import execs their
    # own code, which is neither the design's nor sympy's (a worker of `pytest -n` that
    # reached this test first recorded it, and its exec ran in the recorder's frame)
    importlib.import_module("scipy.optimize")
    with monkeypatch.context() as patch:
        patch.setattr(builtins, "eval", exec_recorder("eval", builtins.eval))
        patch.setattr(builtins, "exec", exec_recorder("exec", builtins.exec))
        patch.setattr(sympy, "sympify", text_recorder("sympy.sympify", sympy.sympify))
        patch.setattr(sympify_module, "sympify", text_recorder("sympify", sympify_module.sympify))
        patch.setattr(sympy, "parse_expr", text_recorder("sympy.parse_expr", sympy.parse_expr))
        patch.setattr(
            parser_module, "parse_expr", text_recorder("parse_expr", parser_module.parse_expr)
        )
        yield recorded


def cli_subprocess_env() -> dict[str, str]:
    """The environment of a real ``python -m smc_design``: the project importable, no debug."""
    env = {k: v for k, v in os.environ.items() if k != "SMC_DESIGN_DEBUG"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PROJECT_ROOT), env.get("PYTHONPATH")]))
    return env


@pytest.mark.slow
@pytest.mark.parametrize("name", list(STATELESS_BUILTINS))
def test_builtin_design_loads_and_derives(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    design = smc_design.load_design(name)
    law = design.derive()
    assert list(law.inputs) == design.model.input_names
    assert law.verification is not None or not law.derived
    assert smc_design.cli.main(["derive", name]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("text", list(VALID_BASES.values()), ids=list(VALID_BASES))
def test_base_of_the_table_is_valid(text: str, tmp_path: Path) -> None:
    law = smc_design.load_design(write_design(tmp_path, text)).derive()
    assert law.derived


@pytest.mark.parametrize("row", rows_as_params(strict_bugs=True))
def test_malformed_design_error_names_the_field(row: Malformed, tmp_path: Path) -> None:
    error = refusal_of(write_design(tmp_path, row.design), row.found_by)
    message = str(error)
    assert "\n" not in message and "\r" not in message
    assert message.startswith(f"{row.field}: "), message[:200]
    assert error.field == row.field


@pytest.mark.parametrize("row", rows_as_params(strict_bugs=True))
def test_cli_derive_refuses_with_one_line_and_exit_2(
    row: Malformed, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = smc_design.cli.main(["derive", str(write_design(tmp_path, row.design))])
    out, err = capsys.readouterr()
    assert (code, out) == (2, "")
    assert err.endswith("\n") and err.count("\n") == 1, err[:500]
    assert "Traceback" not in err
    assert err.startswith(f"smc-design: error: {row.field}: "), err[:200]


@pytest.mark.slow
@pytest.mark.parametrize(
    "row", [p for p in rows_as_params(strict_bugs=True) if p.values[0].id in SUBPROCESS_ROWS]
)
def test_real_process_exits_2_with_one_stderr_line(row: Malformed, tmp_path: Path) -> None:
    path = write_design(tmp_path, row.design)
    done = subprocess.run(
        [sys.executable, "-m", "smc_design", "derive", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=cli_subprocess_env(),
        check=False,
    )
    assert (done.returncode, done.stdout) == (2, "")
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr[:500]
    assert done.stderr.startswith(f"smc-design: error: {row.field}: ")
    assert not (tmp_path / "CANARY").exists()


@pytest.mark.parametrize("row", rows_as_params(strict_bugs=False))
def test_malformed_design_executes_nothing(
    row: Malformed, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_design(tmp_path, row.design)
    with recorded_code_execution(monkeypatch) as recorded:
        load_and_derive_ignoring_refusal(path)
    assert recorded == []
    assert not (tmp_path / "CANARY").exists()


@pytest.mark.slow
@pytest.mark.parametrize("name", [*smc_design.BUILTIN_DESIGNS, *VALID_BASES])
def test_valid_design_executes_nothing(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = write_design(tmp_path, VALID_BASES[name]) if name in VALID_BASES else name
    with recorded_code_execution(monkeypatch) as recorded:
        smc_design.load_design(source).derive()
    assert recorded == []


def test_the_guard_sees_text_being_run(monkeypatch: pytest.MonkeyPatch) -> None:
    with recorded_code_execution(monkeypatch) as recorded:
        sympy.sympify("x + 1")
        builtins.eval("1 + 1")
        builtins.exec("pass")
    assert recorded[0].startswith("sympy.sympify('x + 1'")
    assert {call.split("(")[0] for call in recorded} >= {"sympy.sympify", "eval", "exec"}


def test_a_controller_state_whose_rate_uses_a_command_is_refused_by_name():
    design = {
        "name": "filtered",
        "model": {"states": ["e"], "inputs": ["u"], "dynamics": ["u"]},
        "law": {"u": "-e - c1"},
        "controller": {"states": {"c1": "u - c1"}},
    }
    with pytest.raises(smc_design.DesignError, match=r"^controller\.states\.c1: uses the input u"):
        smc_design.load_design(design)


@pytest.mark.slow
@pytest.mark.parametrize("name", smc_design.BUILTIN_DESIGNS)
def test_every_built_in_keeps_its_name_through_derivation(name):
    design = smc_design.load_design(name)
    assert design.name == name and design.derive().name == name


@pytest.mark.parametrize(
    ("tuning", "message"),
    [
        ({"weights": "x"}, "tuning.weights: expected a table {metric = weight}"),
        ({"weights": {"itae": "a"}}, "tuning.weights.itae:"),
        (
            {"weights": {"itae": 0, "effort": 0, "chattering": 0}},
            "tuning.weights: every weight is 0",
        ),
        ({"scenarios": 3}, "tuning.scenarios: expected a list of scenario tables, got int"),
        (
            {"scenarios": [1, 2]},
            "tuning.scenarios[0]: expected a table of [scenario] keys, got int",
        ),
        ({"robust": {"samples": 10**5000}}, "tuning.robust.samples: more than 10^18 samples"),
        ({"robust": {"samples": -(10**5000)}}, "tuning.robust.samples: expected an integer >= 1"),
        ({"robust": {"risk": 3}}, "tuning.robust.risk: expected the name of a risk measure"),
        ({"robust": "yes"}, "tuning.robust: expected a table"),
        ({"run": 1}, "tuning.run: expected true or false"),
    ],
)
def test_every_tuning_slot_refuses_a_wrong_type_in_one_line(tuning, message):
    """[tuning] is checked when the design loads, once, whatever the type in each slot."""
    document = {**tomllib.loads(NSMC), "tuning": {"parameters": {"k1": [1, 10]}, **tuning}}
    with pytest.raises(smc_design.DesignError) as caught:
        smc_design.load_design(document)
    assert str(caught.value).startswith(message)
    assert "\n" not in str(caught.value)


def test_a_design_argument_that_is_not_a_design_file_says_what_it_is(tmp_path, monkeypatch):
    """A folder or a FIFO was 'no such file or built-in design'; a local file named like a
    built-in was ignored for the built-in; a byte order mark was 'invalid TOML (line 1,
    column 1)'."""
    import os

    from smc_design.schema.sources import builtin_text

    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "paper_nsmc").write_text(builtin_text("paper_nsmc"))
    (tmp_path / "bom.toml").write_text("\ufeff" + builtin_text("paper_pid"), encoding="utf-8")
    for name, words in (
        ("adir", "design: adir is a folder, not a design file"),
        ("fifo", "design: fifo is not a regular file"),
        ("paper_nsmc", "design: 'paper_nsmc' is a built-in design and a file here"),
    ):
        with pytest.raises(smc_design.DesignError) as caught:
            smc_design.load_design(name)
        assert str(caught.value).startswith(words)
    assert smc_design.load_design("./paper_nsmc").name == "paper_nsmc"
    assert smc_design.load_design("bom.toml").name == "paper_pid"


def test_a_design_file_with_a_byte_order_mark_is_tuned(tmp_path):
    """`tune` read the file again for the tuned copy without the loader's care for the mark:
    'internal error: TOMLDecodeError: Invalid statement (at line 1, column 1)'."""
    from smc_design.schema.sources import builtin_text
    from smc_design.studies.tuning import check_tuned_design, tune, tuned_design_text

    (tmp_path / "bom.toml").write_text("\ufeff" + builtin_text("paper_nsmc"), encoding="utf-8")
    design = smc_design.load_design(str(tmp_path / "bom.toml"))
    check_tuned_design(design)
    result = tune(design, generations=1, seed=1)
    text = tuned_design_text(design, result)
    assert not text.startswith("\ufeff")
    (tmp_path / "tuned.toml").write_text(text, encoding="utf-8")
    assert smc_design.load_design(str(tmp_path / "tuned.toml")).name == "paper_nsmc"


@pytest.mark.parametrize("name", ["Abs", "Max", "Min", "Integer", "Float", "clip", "rsig"])
def test_a_name_the_json_law_uses_is_refused(name):
    """A parameter named Abs, Max or Min broke reading the JSON law back where the law calls
    them, and Integer or Float always (sympy's parser inserts them); rsig, a function of the
    expression language, was accepted as a name although the docs refused it."""
    document = {
        "name": "clash",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {name: 2.0},
        "surfaces": [{"expr": f"e2 + {name}*e1", "reaching": {"law": "constant", "k": 1}}],
    }
    with pytest.raises(smc_design.DesignError) as caught:
        smc_design.load_design(document)
    assert caught.value.field == f"parameters.{name}"


@pytest.mark.parametrize("name", ["paper_nsmc", "pendulum_levant", "paper_nsmc_sta"])
def test_the_json_law_reads_back_as_the_same_expressions(name):
    import json

    import sympy

    from smc_design.core import json_locals

    law = smc_design.load_design(name).derive()
    data = json.loads(json.dumps(law.to_dict()))
    names = [*data["states"], *data["references"], *data["parameters"]]
    names += [*data["controller_states"], *law.signal_names]
    for key, text in data["inputs"].items():
        back = sympy.sympify(text, locals=json_locals(names))
        assert back == law.inputs[key]


def test_numpy_numbers_are_numbers_in_a_table_and_in_arguments():
    """np.int64 and np.float32 parameter values were refused as 'expected a number, got
    float32', and generations=np.int64(1) as 'must be a positive integer'."""
    import json

    import numpy as np

    from smc_design.studies.robustness import robustness

    document = json.loads(json.dumps(smc_design.load_design("paper_pid").document))
    document["parameters"]["kp_x"] = np.float32(30.5)
    document["scenario"]["duration"] = np.int64(1)
    document["scenario"]["robot_pose"] = np.array(document["scenario"]["robot_pose"])
    design = smc_design.load_design(document)
    assert design.parameters["kp_x"] == 30.5 and design.scenario.duration == 1.0
    result = smc_design.simulate(design, parameters={"kp_x": np.int64(31)})
    assert result.metrics["itae"] > 0
    study = robustness(
        smc_design.load_design("paper_nsmc"), samples=np.int64(2), seed=np.int64(1), compiled=False
    )
    assert study.completed == 2 and json.dumps(study.summary(), allow_nan=False)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: smc_design.load_design([1]), "design"),
        (lambda: smc_design.load_design(None), "design"),
        (lambda: smc_design.simulate("paper_pid", parameters={"kp_x": None}), "parameters.kp_x"),
        (lambda: smc_design.simulate("paper_pid", parameters={"kp_x": "5"}), "parameters.kp_x"),
        (lambda: smc_design.simulate("paper_pid", parameters=[1.0]), "parameters"),
    ],
    ids=["list", "none", "none-value", "text-value", "list-of-values"],
)
def test_misused_entry_points_raise_a_design_error_naming_the_argument(call, field):
    """A list or None as a design, None or a list as a parameter value raised TypeError or
    AttributeError from inside; a string value was taken silently."""
    with pytest.raises(smc_design.DesignError) as caught:
        call()
    assert caught.value.field == field


@pytest.mark.parametrize(
    ("field", "text", "words"),
    [
        ("surface", "e2 + e1**sqrt(-1)", "the exponent I is not a real number"),
        ("surface", "e2 + e1**acos(2)", "is not a real number"),
        ("surface", "e2 + sinh(1e300)*e1", "is not a finite real number"),
        ("surface", "e2 + wrap(1e308) + e1", "cannot be evaluated"),
        ("fail_when", "-" * 3900 + "e1 > 0.6", "condition nested too deeply"),
    ],
    ids=["complex-exponent", "acos-exponent", "huge-sinh", "huge-wrap", "deep-condition"],
)
def test_hostile_constants_and_conditions_are_one_line_refusals(field, text, words):
    """Each was an internal error: TypeError (complex to float), decimal.InvalidOperation
    (formatting the message), PrecisionExhausted, RecursionError."""
    document = {
        "name": "hostile",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "surfaces": [{"expr": "e2 + e1", "reaching": {"law": "constant", "k": 1}}],
        "scenario": {"duration": 1.0, "dt": 0.001, "initial_state": [0.1, 0.0]},
    }
    if field == "surface":
        document["surfaces"][0]["expr"] = text
    else:
        document["scenario"]["fail_when"] = text
    with pytest.raises(smc_design.DesignError, match=words) as caught:
        smc_design.load_design(document)
    assert "\n" not in str(caught.value)


def test_an_outer_design_is_found_beside_the_design_file_not_in_the_working_folder(
    tmp_path, monkeypatch
):
    """An [outer] design missing beside the design file was read from the working folder
    (a file of that name there was taken in its place); the docs say relative to the file."""
    from smc_design.schema.sources import builtin_text

    text = builtin_text("turtlebot3_nsmc")
    assert 'design = "paper_nsmc"' in text
    (tmp_path / "designs").mkdir()
    (tmp_path / "work").mkdir()
    design = tmp_path / "designs" / "robot.toml"
    design.write_text(text.replace('design = "paper_nsmc"', 'design = "outer.toml"', 1))
    (tmp_path / "work" / "outer.toml").write_text(builtin_text("paper_nsmc"))
    monkeypatch.chdir(tmp_path / "work")
    with pytest.raises(smc_design.DesignError, match=r"^outer.design: .*no such file"):
        smc_design.load_design(str(design))
    (tmp_path / "designs" / "outer.toml").write_text(builtin_text("paper_nsmc"))
    assert smc_design.load_design(str(design)).name == "turtlebot3_nsmc"


def test_a_path_longer_than_the_system_allows_is_a_one_line_refusal(tmp_path):
    """'a' * 300 + '.toml' was 'internal error: OSError: [Errno 36] File name too long'."""
    with pytest.raises(
        smc_design.DesignError, match=r"^design: .*\.\.\.: cannot be read \(File name too long\)"
    ):
        smc_design.load_design(str(tmp_path / ("a" * 300 + ".toml")))


@pytest.mark.parametrize(
    ("surface", "words"),
    [
        ("e2 + rsig(rsig(e1, 0.5, 0.1), 0.5, 0.1)", r"rsig\(\) may not contain another rsig"),
        ("e2 + sig(sig(sig(sig(e1, 0.7), 0.7), 0.7), 0.7)", "nested more than 3 deep"),
    ],
    ids=["rsig-in-rsig", "sig-4-deep"],
)
def test_signed_powers_nested_past_what_derives_are_refused(surface, words):
    """rsig(rsig(...)) was 'internal error: cannot translate ITE to CasADi' (4 deep: no end);
    sig nested 16 deep did not derive (each level doubles the derivative's terms)."""
    document = {
        "name": "nested",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "surfaces": [{"expr": surface, "reaching": {"law": "constant", "k": 1}}],
    }
    with pytest.raises(smc_design.DesignError, match=words) as caught:
        smc_design.load_design(document)
    assert caught.value.field == "surfaces[0].expr"


@pytest.mark.slow
@pytest.mark.parametrize(
    "surface",
    [
        "e2*((e1 + 1)**1000 + 1) + e1",  # det G of degree 1000: factoring did not end
        "e2*(e1**999 + e1**998 + 3) + e1",
        "e2*atan2(atan2(atan2(atan2(atan2(e1, e2 + 2), e2 + 2), e2 + 2), e2 + 2), e2 + 2) + e1",
    ],
    ids=["degree-1000", "degree-999", "nested-atan2"],
)
def test_a_determinant_hard_to_factor_is_kept_whole_and_the_law_derives(surface):
    document = {
        "name": "hard",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "surfaces": [{"expr": surface, "reaching": {"law": "constant", "k": 1}}],
    }
    law = smc_design.load_design(document).derive()
    assert law.verification is not None and law.verification.points > 0


def test_a_cascade_named_from_its_own_folder_keeps_its_outer_path_absolute(tmp_path, monkeypatch):
    """Named 'robot.toml' from its folder (origin '.'), a relative [outer] design was kept
    relative in the document: worst cases and tuned files written elsewhere lost it."""
    from smc_design.schema.sources import builtin_text

    text = builtin_text("turtlebot3_nsmc").replace('design = "paper_nsmc"', 'design = "outer.toml"')
    (tmp_path / "robot.toml").write_text(text)
    (tmp_path / "outer.toml").write_text(builtin_text("paper_nsmc"))
    monkeypatch.chdir(tmp_path)
    design = smc_design.load_design("robot.toml")
    assert design.document["outer"]["design"] == str((tmp_path / "outer.toml").resolve())


def test_an_outer_parameter_named_like_a_cascade_name_is_blamed_on_the_outer_design(tmp_path):
    """An outer design's parameter tau_R (the cascade's input) was reported as the cascade's
    own 'parameters.tau_R: already declared in model', a table that does not declare it."""
    from smc_design.schema.sources import builtin_text

    outer = builtin_text("paper_nsmc").replace("k1 = 10", "tau_R = 1.0\nk1 = 10", 1)
    (tmp_path / "outer.toml").write_text(outer)
    robot = builtin_text("turtlebot3_nsmc").replace(
        'design = "paper_nsmc"', 'design = "outer.toml"'
    )
    (tmp_path / "robot.toml").write_text(robot)
    with pytest.raises(smc_design.DesignError, match=r"^outer.design: its parameter 'tau_R'"):
        smc_design.load_design(str(tmp_path / "robot.toml"))


@pytest.mark.parametrize(
    "line",
    [
        ".".join(["a"] * 5000) + " = 1",  # a bare dotted key
        ".".join(['"a"'] * 5000) + " = 1",  # quoted parts
        "x = {" + " . ".join(["a"] * 5000) + " = 1}",  # inside an inline table, spaced
        "[" + ".".join(["a"] * 5000) + "]",  # a table header
    ],
)
def test_a_dotted_key_of_thousands_of_parts_is_refused_before_the_toml_parser(tmp_path, line):
    """tomllib takes time and memory quadratic in a key's parts: 60,000 of them (a 120 kB
    file, within the size limit) took 82 s and 21 GB."""
    path = tmp_path / "d.toml"
    path.write_text(f'name = "d"\n[parameters]\n{line}\n')
    with pytest.raises(smc_design.DesignError, match=r"line 3: a dotted key of 5000 parts"):
        smc_design.load_design(path)


def test_dotted_keys_of_a_few_parts_still_read(tmp_path):
    text = (
        'name = "d"\nmodel.builtin = "unicycle"\n'
        '[[surfaces]]\nexpr = "theta_e"\nreaching.law = "constant"\nreaching.k = 2\n'
        '[[surfaces]]\nexpr = "x_e"\nreaching = { law = "exponential", k = 1, q = 2 }\n'
    )
    path = tmp_path / "d.toml"
    path.write_text(text)
    assert smc_design.load_design(path).surfaces[0].reaching.name == "constant"


def test_a_long_word_in_a_design_is_read_in_one_pass(tmp_path):
    """The first form of the dotted-key check restarted at every character of a word: a
    20 kB token in a description took 14 s, 1 MB would take hours (a hang here)."""
    from smc_design.schema.sources import builtin_text

    text = builtin_text("paper_nsmc").replace(
        "description = ", 'description = "' + "a" * 100_000 + '"\nnotes = ', 1
    )
    path = tmp_path / "d.toml"
    path.write_text(text)
    with pytest.raises(smc_design.DesignError, match="notes"):  # an unknown key, read in time
        smc_design.load_design(path)
