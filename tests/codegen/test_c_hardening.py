"""The generated C under hostile conditions: a huge dt, a law undefined at a point, design
names that meet a user's headers and build system, external tools that never return."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import stat
import sys
import time
from pathlib import Path

import casadi
import mpmath
import numpy as np
import pytest
import sympy

import smc_design
from codegen import generate, printer, verify, write_package
from codegen.package import RETURN_CODES
from codegen.verify import _build_library, _Compiled, _compiler, strict_flags
from smc_design.core import TOOL_TIMEOUTS, run_tool
from smc_design.core.angles import wrap
from smc_design.core.errors import ToolchainError
from tests import DOUBLE_INTEGRATOR_MODEL

pytestmark = pytest.mark.slow

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
needs_cmake = pytest.mark.skipif(
    shutil.which("cmake") is None or shutil.which("gcc") is None, reason="needs cmake and gcc"
)
BUILDS = [(b, r) for b in ("native", "casadi") for r in ("double", "float")]
ERR_NONFINITE_OUTPUT = RETURN_CODES["ERR_NONFINITE_OUTPUT"]
ERR_BAD_DT = RETURN_CODES["ERR_BAD_DT"]


def compiled(law: smc_design.ControlLaw, real: str, backend: str, folder: Path) -> _Compiled:
    folder.mkdir(parents=True, exist_ok=True)
    package = generate(law, real, backend)
    return _Compiled(_build_library(package, folder), package)


# -- 1. the advanced controller state ---------------------------------------------------------

PENDULUM_GSTA = {
    "name": "pendulum_gsta",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "dynamics": ["e2", "-9.81/0.5*sin(e1) + u"],
    },
    "parameters": {"c": 3.0, "k1": 8.0, "k2": 30.0, "k3": 2.0},
    "surfaces": [
        {
            "expr": "e2 + c*e1",
            "reaching": {"law": "generalized_super_twisting", "k1": "k1", "k2": "k2", "k3": "k3"},
        }
    ],
}


def super_twisting_laws() -> dict[str, smc_design.ControlLaw]:
    return {
        "paper_nsmc_sta": smc_design.load_design("paper_nsmc_sta").derive(),
        "pendulum_gsta": smc_design.load_design(PENDULUM_GSTA).derive(),
    }


@needs_gcc
@pytest.mark.parametrize(("backend", "real"), BUILDS)
@pytest.mark.parametrize("name", ["paper_nsmc_sta", "pendulum_gsta"])
def test_a_dt_that_makes_the_state_infinite_is_refused_with_the_state_unchanged(
    tmp_path, name, backend, real
):
    """dt = 1e308 (the largest float in a float build) times a rate of -beta12 was an
    infinite z with code 0."""
    law = super_twisting_laws()[name]
    c = compiled(law, real, backend, tmp_path)
    nr = c.n_r
    largest = float(np.finfo(c.dtype).max)
    state = np.full(c.n_c, 0.5)
    x = np.full(c.n_x, 0.5)
    code, u, after = c(x, np.full(nr, 0.5), state, largest)
    assert code == ERR_NONFINITE_OUTPUT
    assert np.all(u == 0) and np.array_equal(after, state)
    # the rule at any dt, state and input: code 0 with every state finite, or a refusal
    rng = np.random.default_rng(3)
    for _ in range(300):
        dt = float(10.0 ** rng.uniform(-6, 38 if real == "float" else 308))
        state = rng.uniform(-1e3, 1e3, c.n_c)
        x, r = rng.uniform(-2, 2, c.n_x), rng.uniform(-2, 2, nr)
        code, u, after = c(x, r, state, dt)
        if code == 0:
            assert np.all(np.isfinite(after)) and np.all(np.isfinite(u))
        else:
            assert np.all(u == 0) and np.array_equal(after, state.astype(c.dtype))
    code, u, after = c(x, r, np.zeros(c.n_c), 1e-3)
    assert code == 0 and np.any(after != 0)  # a normal step advances the state


@needs_gcc
@pytest.mark.parametrize(("backend", "real"), BUILDS)
def test_a_dt_that_is_not_finite_and_positive_is_code_4(tmp_path, backend, real):
    law = super_twisting_laws()["paper_nsmc_sta"]
    c = compiled(law, real, backend, tmp_path)
    state = np.array([0.25, -0.5])
    for dt in (0.0, -0.0, -1e-3, -np.inf, np.inf, np.nan):
        code, u, after = c(np.full(3, 0.5), np.full(4, 0.5), state, dt)
        assert code == ERR_BAD_DT, dt
        assert np.all(u == 0) and np.array_equal(after, state)
    code, _, _ = c(np.full(3, 0.5), np.full(4, 0.5), state, 1e-30)  # tiny but positive
    assert code == 0
    package = generate(law, real, backend)
    header = package.files["paper_nsmc_sta.h"]
    assert "#define SMC_PAPER_NSMC_STA_ERR_BAD_DT 4" in header
    assert package.manifest["return_codes"]["ERR_BAD_DT"] == 4
    stateless = generate(smc_design.load_design("paper_nsmc").derive(), real, backend)
    assert "ERR_BAD_DT" not in stateless.files["paper_nsmc.h"]
    assert "ERR_BAD_DT" not in stateless.manifest["return_codes"]


# -- 2. every function the printer prints, at points where the law is undefined ------------

SLOT_STATES = 6
# each argument of a function is a "slot": a + sqrt(b) + k*log(c) + 1/d + exp(g) - exp(h),
# which is a + 2 at b = c = d = 1, g = h = 0, and NaN, infinite or overflowing at others
NEUTRAL = {"b": 1.0, "c": 1.0, "d": 1.0, "g": 0.0, "h": 0.0}
TAME = (0.0, 1.0, -1.0, 2.0, -2.0, 0.5, 3.0)
HOSTILE = (
    {"b": -1.0},  # sqrt(-1): NaN
    {"c": -1.0},  # log(-1): NaN
    {"c": 0.0},  # log(0): -inf, a pole
    {"d": 0.0},  # 1/+0: +inf
    {"d": -0.0},  # 1/-0: -inf
    {"g": 1000.0},  # exp(1000): beyond double (defined: the value is finite)
    {"h": 1000.0},
    {"g": 1000.0, "h": 1000.0},  # inf - inf in C
)
SETTINGS = [{**NEUTRAL, "a": v - 2.0} for v in TAME] + [{**NEUTRAL, "a": 0.0, **h} for h in HOSTILE]
TAME_SETTINGS = len(TAME)


def slot(symbols: list[sympy.Symbol], k: sympy.Symbol) -> sympy.Expr:
    a, b, c, d, g, h = symbols
    return a + sympy.sqrt(b) + k * sympy.log(c) + 1 / d + sympy.exp(g) - sympy.exp(h)


def hostile_base() -> smc_design.ControlLaw:
    states = [f"e{i}" for i in range(1, 2 * SLOT_STATES + 1)]
    document = {
        "name": "hostile_base",
        "model": {"states": states, "inputs": ["u"], "dynamics": ["u"] * len(states)},
        "parameters": {"k": 1.0},
        "law": {"u": "k*e1"},
    }
    return smc_design.load_design(document).derive()


def printed_cases() -> dict[str, sympy.Expr]:
    """A law for every row of the printer's table (and for its powers and Piecewise): each
    argument a slot. A new row is covered as soon as it is in `codegen.printer.FUNCTIONS`."""
    base = hostile_base()
    states = list(base.model.states)
    k = sympy.Symbol("k", real=True)
    one, two = slot(states[:SLOT_STATES], k), slot(states[SLOT_STATES:], k)
    cases: dict[str, sympy.Expr] = {}
    for function, row in printer.FUNCTIONS.items():
        if row.internal:  # the printer makes them of two powers of one |z|
            cases["shared_log"] = sympy.Abs(one) ** sympy.Rational(5, 9) + sympy.Abs(
                one
            ) ** sympy.Rational(9, 5)
        elif function is sympy.Pow:
            cases["pow"] = sympy.Pow(one, two)
            for p in (-1, -2, -5, sympy.S.Half, -sympy.S.Half, sympy.Rational(1, 3)):
                cases[f"pow_{p}"] = one**p
                cases[f"mul_pow_{p}"] = k * one**p  # the division of a product
            for p in (2, 5, sympy.Rational(5, 9), sympy.Rational(-4, 9), sympy.Rational(7, 3)):
                cases[f"pow_{p}"] = one**p
        else:
            cases[function.__name__] = function(*[one, two][: row.arity])
    # a Piecewise whose condition reads an undefined value (as the step of a derived clip)
    cases["piecewise"] = sympy.Piecewise((k, one > 0), (0, one < 0), (k / 2, True))
    cases["piecewise_other"] = sympy.Piecewise((one, two >= 0), (k, True))
    cases["quotient"] = k / (one * two)
    return cases


_EXACT = {
    sympy.sin: mpmath.sin,
    sympy.cos: mpmath.cos,
    sympy.tan: mpmath.tan,
    sympy.asin: lambda z: mpmath.asin(z) if abs(z) <= 1 else None,
    sympy.acos: lambda z: mpmath.acos(z) if abs(z) <= 1 else None,
    sympy.atan: mpmath.atan,
    sympy.atan2: lambda y, x: None if y == 0 and x == 0 else mpmath.atan2(y, x),
    sympy.sinh: mpmath.sinh,
    sympy.cosh: mpmath.cosh,
    sympy.tanh: mpmath.tanh,
    sympy.exp: mpmath.exp,
    sympy.log: lambda z: mpmath.log(z) if z > 0 else None,
    sympy.Abs: abs,
    sympy.sign: mpmath.sign,
    sympy.Min: min,
    sympy.Max: max,
    wrap: lambda z: z - 2 * mpmath.pi * mpmath.floor((z + mpmath.pi) / (2 * mpmath.pi)),
}
_RELATIONS = {
    sympy.StrictGreaterThan: lambda a, b: a > b,
    sympy.GreaterThan: lambda a, b: a >= b,
    sympy.StrictLessThan: lambda a, b: a < b,
    sympy.LessThan: lambda a, b: a <= b,
}


def exact(node: sympy.Basic, values: dict[sympy.Symbol, float]) -> mpmath.mpf | None:
    """The law's value in exact real arithmetic (mpmath, 40 digits, no overflow), or None
    where it is undefined: a function outside its domain or at a pole (1/0, log 0, a negative
    number to a fractional power, atan2(0, 0)), or an undefined argument."""
    if node.is_Symbol:
        return mpmath.mpf(values[node])
    if node in (sympy.nan, sympy.zoo, sympy.oo, -sympy.oo):
        return None
    if node.is_Number:
        return mpmath.mpf(node.p) / node.q if node.is_Rational else mpmath.mpf(float(node))
    if node.is_NumberSymbol:
        return mpmath.mpf(str(node.evalf(50)))
    if isinstance(node, sympy.Piecewise):
        for value, condition in node.args:
            test = truth(condition, values)
            if test is None:
                return None
            if test:
                return exact(value, values)
        return None
    args = [exact(a, values) for a in node.args]
    if any(a is None for a in args):
        return None
    if node.is_Add:
        return mpmath.fsum(args)
    if node.is_Mul:
        return mpmath.fprod(args)
    if node.is_Pow:
        b, e = args
        if b == 0 and e <= 0:
            return mpmath.mpf(1) if e == 0 else None
        if b < 0 and e != mpmath.floor(e):
            return None
        return mpmath.power(b, e)
    return _EXACT[type(node)](*args)


def truth(condition: sympy.Basic, values: dict[sympy.Symbol, float]) -> bool | None:
    if condition == sympy.true:
        return True
    lhs, rhs = exact(condition.lhs, values), exact(condition.rhs, values)
    if lhs is None or rhs is None:
        return None
    return _RELATIONS[type(condition)](lhs, rhs)


def test_every_helper_row_has_a_body_and_an_unknown_function_is_refused():
    for row in printer.FUNCTIONS.values():
        if row.helper:
            assert row.c_name in printer.HELPERS
    x = sympy.Symbol("x", real=True)
    with pytest.raises(smc_design.DesignError, match="erf has no C form"):
        printer.print_statements([sympy.erf(x)], {x: "v_x"}, printer.PRECISIONS["double"], "r")
    # a cube root is pow (NaN below 0, as in the Python law), never cbrt (finite there)
    _, [text] = printer.print_statements(
        [x ** sympy.Rational(1, 3)], {x: "v_x"}, printer.PRECISIONS["double"], "r"
    )
    assert text == "pow(v_x, 1.0/3.0)"


@needs_gcc
@pytest.mark.slow
@pytest.mark.parametrize(("backend", "real"), BUILDS)
def test_no_function_turns_an_undefined_value_into_a_command(tmp_path, backend, real):
    """For every function the printer prints, with NaN, infinite and overflowing arguments
    and at its branch points: wherever the law is undefined (in exact arithmetic, or NaN in
    the Python law), the C returns a nonzero code with u = 0; at the finite points where
    the law is defined it returns code 0 and the law's value."""
    base = hostile_base()
    cases = printed_cases()
    laws = {
        name: dataclasses.replace(base, name=f"h_{i}", inputs={"u": expression})
        for i, (name, expression) in enumerate(cases.items())
    }
    packages = {name: generate(law, real, backend) for name, law in laws.items()}
    for package in packages.values():
        for file_name, text in package.files.items():
            (tmp_path / file_name).write_text(text)
    library = tmp_path / "libhostile.so"
    built = run_tool(
        [_compiler(), *strict_flags(real), "-fPIC", "-shared", "-o", str(library)]
        + [str(tmp_path / f"{p.name}.c") for p in packages.values()]
        + ["-lm"]
    )
    assert built.returncode == 0, built.stderr
    import ctypes

    shared = ctypes.CDLL(str(library))
    mpmath.mp.dps = 40
    states = list(base.model.states)
    failures = []
    for name, law in laws.items():
        c = _Compiled(shared, packages[name])
        expression = law.inputs["u"]
        two_slots = bool(expression.free_symbols & set(states[SLOT_STATES:]))
        pairs = [
            (i, j) for i in range(len(SETTINGS)) for j in range(len(SETTINGS) if two_slots else 1)
        ]
        rows = []
        for i, j in pairs:
            one, two = SETTINGS[i], SETTINGS[j]
            rows.append([one[v] for v in "abcdgh"] + [two[v] for v in "abcdgh"])
        rows = np.array(rows)
        with np.errstate(all="ignore"):
            python = law.vectorized()(rows, np.zeros((len(rows), 0)))[:, 0]
        for (i, j), row, in_python in zip(pairs, rows, python):
            values = dict(zip(states, row.tolist()))
            values[sympy.Symbol("k", real=True)] = 1.0
            value = exact(expression, values)
            code, u, _ = c(row, np.zeros(0))
            where = f"{name} at slots {SETTINGS[i]} / {SETTINGS[j] if two_slots else '-'}"
            if value is None or not np.isfinite(in_python):
                if code == 0 or np.any(u != 0):
                    failures.append(f"{where}: undefined, but code {code} and u = {u[0]!r}")
            elif i < TAME_SETTINGS and j < TAME_SETTINGS:
                wanted = float(value)
                tolerance = 1e-12 if real == "double" else 2e-6
                if code != 0 or not abs(u[0] - wanted) <= tolerance * max(abs(wanted), 1):
                    failures.append(f"{where}: code {code}, u = {u[0]!r}, the law {wanted!r}")
            elif code != 0 and np.any(u != 0):
                failures.append(f"{where}: code {code} with u = {u[0]!r}")
    assert not failures, "\n".join(failures[:40]) + f"\n({len(failures)} failures)"


@needs_gcc
@pytest.mark.parametrize("backend", ["native", "casadi"])
def test_atan2_at_the_origin_is_refused_and_elsewhere_matches(tmp_path, backend):
    """atan2(0, 0) is 0 in C but the law -k*atan2(e2, e1) has no value there (the heading of
    the zero vector; its derivatives divide by e1^2 + e2^2)."""
    document = {
        "name": "heading",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"k": 2.0},
        "law": {"u": "-k*atan2(e2, e1) - e1"},
    }
    law = smc_design.load_design(document).derive()
    for real in ("double", "float"):
        c = compiled(law, real, backend, tmp_path / real)
        for origin in ([0.0, 0.0], [-0.0, 0.0], [0.0, -0.0]):
            code, u, _ = c(np.array(origin), np.zeros(0))
            assert code == ERR_NONFINITE_OUTPUT and np.all(u == 0)
        code, u, _ = c(np.array([-1.0, 0.0]), np.zeros(0))  # the branch cut: pi
        assert code == 0 and u[0] == pytest.approx(1 - 2 * np.pi)
        code, u, _ = c(np.array([1e-30, 1e-30]), np.zeros(0))  # near the origin: defined
        assert code == 0 and u[0] == pytest.approx(-np.pi / 2)


@needs_gcc
def test_the_verification_catches_a_c_that_launders_an_infinite_intermediate(monkeypatch):
    """The verification's Python law has the C's rule: a C tanh that gives 1 for tanh(1/0)
    (here wherever e1 >= 0, as e1 - |e1| = 0 there) fails it."""
    import codegen.package

    laundering = {**codegen.package.HELPERS, "tanh": "({R} z) {{ return tanh{f}(z); }}"}
    document = {
        "name": "pole",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"k": 2.0},
        "law": {"u": "-k*tanh(1/(e1 - abs(e1))) - e2"},
    }
    law = smc_design.load_design(document).derive()
    report = verify(law, "double", samples=400)
    assert report.passed, report.failures
    assert report.undefined > 100  # half the box
    monkeypatch.setattr(codegen.package, "HELPERS", laundering)
    report = verify(law, "double", samples=400)
    assert not report.passed
    assert any("where the law is undefined" in f for f in report.failures)


# -- 3. names that meet a user's headers and build system ------------------------------------

# X_OK, R_OK, W_OK, F_OK (unistd.h), EX_OK (sysexits.h); CMake's reserved target names; a
# library every parent links (m, pthread); names of the C library's headers (math.h, stdio.h
# in an include path replaced the system's); a project name that sets CMAKE_SOURCE_DIR
HOSTILE_DESIGN_NAMES = (
    "X x R W F EX all install help clean test package depend m pthread math stdio stdlib unistd"
    " time string CMAKE config"
).split()


def tiny_design(name: str, stateful: bool) -> dict:
    document = {
        "name": name,
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"k": 2.0, "c": 3.0},
        "surfaces": [{"expr": "e2 + c*e1", "reaching": {"law": "constant", "k": "k"}}],
        "smoothing": {"kind": "tanh", "epsilon": 10.0},
    }
    if stateful:
        document["surfaces"][0]["expr"] += " + integral(e1)"
    return document


PARENT_MAIN = """\
#define _POSIX_C_SOURCE 200809L
#include <unistd.h>
#include <stdio.h>
#include <math.h>
#include <stdlib.h>
#include <errno.h>
#include <string.h>
#include <time.h>
#include "%(name)s.h"

#if X_OK != 1 || R_OK != 4 || W_OK != 2 || F_OK != 0
#error "a POSIX macro was redefined"
#endif
#if %(P)s_OK != 0 || %(P)s_N_STATES != 2 || %(P)s_N_INPUTS != 1
#error "the controller's macros are wrong"
#endif

int main(void) {
    %(name)s_params p;
    %(name)s_real x[%(P)s_N_STATES] = {0.5, -0.25}, u[%(P)s_N_INPUTS];
    %(state)s
    int code;
    %(name)s_default_params(&p);
    code = %(call)s;
    printf("%%d %%.17g %%d\\n", code, (double)u[0], (int)(sqrt(4.0) + (access(".", F_OK) == 0)));
    return code == %(P)s_OK && isfinite(u[0]) && strlen("ok") == 2 ? EXIT_SUCCESS : EXIT_FAILURE;
}
"""


@needs_cmake
@pytest.mark.slow
def test_any_design_name_builds_in_a_parent_cmake_project_with_the_posix_headers(tmp_path):
    """Each package is add_subdirectory'd into one parent project, linked by its documented
    target (smc_<name> or the alias smc::<name>), and used from a C file that includes the
    POSIX headers first, compiled with -Wall -Wextra -Werror; the program and the package's
    test-vector program run."""
    lines = [
        "cmake_minimum_required(VERSION 3.15)",
        "project(parent C)",
        "add_compile_options(-Wall -Wextra -Werror)",
    ]
    for i, name in enumerate(HOSTILE_DESIGN_NAMES):
        stateful = i % 2 == 1
        law = smc_design.load_design(tiny_design(name, stateful)).derive()
        package = generate(law, "double" if i % 3 else "float")
        write_package(package, tmp_path / f"pkg_{i}")
        manifest = package.manifest
        prefix = manifest["macro_prefix"]
        assert prefix == f"SMC_{name.upper()}" and manifest["cmake_target"] == f"smc_{name}"
        call = f"{name}_step(&p, &c, x, 0, 1e-3, u)" if stateful else f"{name}_step(&p, x, 0, u)"
        state = f"{name}_state c; {name}_init_state(&c);" if stateful else ""
        (tmp_path / f"main_{i}.c").write_text(
            PARENT_MAIN % {"name": name, "P": prefix, "call": call, "state": state}
        )
        target = manifest["cmake_target"] if i % 2 else f"smc::{name}"
        lines += [
            f"add_subdirectory(pkg_{i})",
            f"add_executable(app_{i} main_{i}.c)",
            f"target_link_libraries(app_{i} PRIVATE {target})",
        ]
    (tmp_path / "CMakeLists.txt").write_text("\n".join(lines) + "\n")
    build = tmp_path / "build"
    configured = run_tool(["cmake", "-S", str(tmp_path), "-B", str(build)])
    assert configured.returncode == 0, configured.stdout[-2000:] + configured.stderr[-3000:]
    built = run_tool(["cmake", "--build", str(build), "-j", "2"])
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-2000:]
    for i, name in enumerate(HOSTILE_DESIGN_NAMES):
        ran = run_tool([str(build / f"app_{i}")], tool="program")
        assert ran.returncode == 0, (name, ran.stdout, ran.stderr)
        vectors = run_tool([str(build / f"pkg_{i}" / f"{name}_test_vectors")], tool="program")
        assert vectors.returncode == 0 and len(vectors.stdout.splitlines()) == 64, name


def test_the_macros_and_the_target_are_prefixed():
    package = generate(smc_design.load_design(tiny_design("X", False)).derive())
    header, cmake = package.files["X.h"], package.files["CMakeLists.txt"]
    assert "#define SMC_X_OK 0" in header and "#ifndef SMC_X_H" in header
    assert "X_OK" not in header.replace("SMC_X_OK", "")
    assert "add_library(smc_X STATIC X.c)" in cmake and "add_library(smc::X ALIAS smc_X)" in cmake
    assert json.loads(package.files["X.json"])["macro_prefix"] == "SMC_X"


# -- 4. external tools that never return -----------------------------------------------------


def fake_tool(folder: Path, name: str, pid_file: Path) -> None:
    """A program ``name`` that starts a child which sleeps, records its pid, and waits."""
    folder.mkdir(exist_ok=True)
    script = folder / name
    script.write_text(f'#!/bin/sh\nsleep 1000 &\necho $! > "{pid_file}"\nwait\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


def assert_gone(pid_file: Path) -> None:
    """The fake tool's child was killed with it (its whole process group)."""
    pid = int(pid_file.read_text())
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    pytest.fail(f"the tool's child {pid} is still running")


@pytest.fixture
def hanging(tmp_path, monkeypatch):
    """hanging(tool): put a ``tool`` that never returns first on the PATH, with a 1 s limit."""
    folder = tmp_path / "bin"

    def install(tool: str) -> Path:
        pid_file = tmp_path / f"{tool}.pid"
        fake_tool(folder, tool, pid_file)
        monkeypatch.setenv("PATH", f"{folder}{os.pathsep}{os.environ['PATH']}")
        monkeypatch.setitem(TOOL_TIMEOUTS, tool, 1.0)
        return pid_file

    return install


@pytest.mark.parametrize("tool", ["gcc", "cppcheck"])
def test_a_compiler_or_cppcheck_that_never_returns_is_killed_and_named(hanging, tool):
    if tool == "cppcheck" and shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    pid_file = hanging(tool)
    law = smc_design.load_design("paper_nsmc").derive()
    with pytest.raises(ToolchainError) as caught:
        verify(law, "double", samples=50)
    message = str(caught.value)
    assert message.startswith(f"{tool} did not finish in 1 s") and "\n" not in message
    assert_gone(pid_file)


def test_codegen_reports_a_hanging_compiler_in_one_line(hanging, tmp_path, capsys):
    from smc_design.cli import main

    hanging("gcc")
    assert main(["codegen", "paper_nsmc", "--out", str(tmp_path / "c")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gcc did not finish in 1 s" in err[0]
    assert not list(tmp_path.glob("c/**/paper_nsmc.c"))  # nothing shipped


def test_the_native_batch_compiler_has_a_time_limit(hanging, monkeypatch):
    from smc_design.simulation.native import NativeBatch

    pid_file = hanging("gcc")
    z, t, w, f, p = (casadi.SX.sym(n) for n in "ztwfp")
    step = casadi.Function("step_metrics", [z, t, w, f, p], [z + t * w * f * p, z])
    with pytest.raises(ToolchainError, match=r"^gcc did not finish in 1 s"):
        NativeBatch(step, samples=10, dt=1e-3)
    assert_gone(pid_file)


@pytest.mark.parametrize("tool", ["arm-none-eabi-gcc", "qemu-system-arm"])
def test_the_cortex_m4_tools_have_time_limits(hanging, tool):
    from codegen.targets import TOOLS, cortex_m4

    if any(shutil.which(t) is None for t in TOOLS if t != tool):
        pytest.skip("needs the ARM tools")
    if tool == "qemu-system-arm" and shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    pid_file = hanging(tool)
    law = smc_design.load_design("paper_nsmc").derive()
    package = generate(law, "float")
    if tool == "arm-none-eabi-gcc":
        with pytest.raises(ToolchainError, match=r"^arm-none-eabi-gcc did not finish in 1 s"):
            cortex_m4(package, law)
    else:  # QEMU is information: a run that did not finish is reported, not raised
        report = cortex_m4(package, law)
        assert not report["qemu"]["ran"]
        assert report["qemu"]["reason"].startswith("qemu-system-arm did not finish in 1 s")
    assert_gone(pid_file)


def test_every_tool_the_toolkit_runs_has_a_time_limit():
    from codegen.targets import TOOLS

    for tool in (*TOOLS, "gcc", "cc", "cppcheck", "program"):
        assert 0 < TOOL_TIMEOUTS[tool] <= 120


def test_a_terminated_codegen_kills_its_compiler_and_leaves_no_temporary(tmp_path):
    """SIGTERM (``timeout``, a job scheduler) unwinds like Ctrl-C: the tool running in its own
    process group is killed (an orphaned cppcheck ran on for 50 minutes before), exit 143."""
    import signal
    import subprocess
    import sys

    folder, pid_file = tmp_path / "bin", tmp_path / "gcc.pid"
    fake_tool(folder, "gcc", pid_file)
    env = {**os.environ, "PATH": f"{folder}{os.pathsep}{os.environ['PATH']}"}
    out = tmp_path / "c"
    process = subprocess.Popen(
        [sys.executable, "-m", "smc_design", "codegen", "paper_nsmc", "--out", str(out)],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120  # the event is the fake compiler's start
    while not (pid_file.exists() and pid_file.read_text().strip()):
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline, "the compiler never started"
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 128 + signal.SIGTERM
    assert err.strip().splitlines()[-1] == "smc-design: terminated"
    assert_gone(pid_file)
    assert not [p for p in out.rglob("*") if p.name.startswith(".")]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_codegen_takes_its_running_tool_with_it(tmp_path):
    """SIGKILL (an out-of-memory kill, ``kill -9``) reaches no handler of the toolkit: the
    tool it runs is killed by the system with it instead of running on, orphaned."""
    import signal
    import subprocess

    folder, pid_file = tmp_path / "bin", tmp_path / "gcc.pid"
    folder.mkdir()
    tool = folder / "gcc"  # the tool itself (not a child of it) waits for ever
    tool.write_text(f'#!/bin/sh\necho $$ > "{pid_file}"\nexec sleep 1000\n')
    tool.chmod(tool.stat().st_mode | stat.S_IXUSR)
    env = {**os.environ, "PATH": f"{folder}{os.pathsep}{os.environ['PATH']}"}
    process = subprocess.Popen(
        [sys.executable, "-m", "smc_design", "codegen", "paper_nsmc", "--out", str(tmp_path / "c")],
        env=env,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120  # the event is the fake compiler's start
    while not (pid_file.exists() and pid_file.read_text().strip()):
        assert process.poll() is None, "codegen ended before its compiler started"
        assert time.monotonic() < deadline, "the compiler never started"
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=60)
    assert_gone(pid_file)


def _scaled(lam: float, surface: str = "e2 + e1/lam") -> smc_design.ControlLaw:
    return smc_design.load_design(
        {
            "name": "scaled",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "parameters": {"lam": lam},
            "surfaces": [{"expr": surface, "reaching": {"law": "exponential", "k": 1, "q": 2}}],
        }
    ).derive()


def test_a_gain_a_float_would_hold_as_zero_is_refused_by_name():
    """lam = 1e-300 was written 0.0F: the float C divided by zero, and the check compared
    none of its points without naming the parameter."""
    law = _scaled(1e-300)
    with pytest.raises(smc_design.DesignError, match=r"^parameters\.lam: .* below a float's"):
        generate(law, "float")
    assert "1e-300" in generate(law, "double").files["scaled.c"]


@pytest.mark.slow
@pytest.mark.parametrize("law_kind", ["stateless", "super_twisting"])
def test_the_headers_usage_of_a_design_without_references_is_iso_c_and_r_may_be_null(
    tmp_path, law_kind
):
    """The usage comment declared r[<PREFIX>_N_REFERENCES], an array of length 0 that
    gcc -std=c99 -pedantic rejects, and said r must not be NULL where c_abi.md says a
    design without references may pass a null pointer."""
    if _compiler() is None:
        pytest.skip("no C compiler")
    reaching = (
        {"law": "constant", "k": 2}
        if law_kind == "stateless"
        else {"law": "super_twisting", "k1": 3, "k2": 2}
    )
    law = smc_design.load_design(
        {
            "name": "norefs",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "parameters": {"lam": 2.0},
            "surfaces": [{"expr": "e2 + lam*e1", "reaching": reaching}],
        }
    ).derive()
    write_package(generate(law), tmp_path)
    header = (tmp_path / "norefs.h").read_text()
    assert "r[1], u[SMC_NOREFS_N_INPUTS]" in header and "r[SMC_NOREFS_N_REFERENCES]" not in header
    stateful = bool(law.controller_states)
    call = (
        "norefs_state c; norefs_init_state(&c); code = norefs_step(&p, &c, x, NULL, 0.001, u);"
        if stateful
        else "code = norefs_step(&p, x, NULL, u);"
    )
    (tmp_path / "main.c").write_text(
        '#include "norefs.h"\n#include <stddef.h>\n#include <stdio.h>\n'
        "int main(void) {\n  norefs_params p; norefs_real x[SMC_NOREFS_N_STATES] = {0.5, 0.0};"
        " norefs_real r[1]; norefs_real u[SMC_NOREFS_N_INPUTS]; int code;\n"
        f"  (void)r; norefs_default_params(&p); {call}\n"
        '  printf("%d %.17g\\n", code, (double)u[0]); return code;\n}\n'
    )
    program = tmp_path / "main"
    built = run_tool(
        [
            _compiler(),
            "-std=c99",
            "-pedantic",
            "-Wall",
            "-Werror",
            "-o",
            str(program),
            str(tmp_path / "main.c"),
            str(tmp_path / "norefs.c"),
            "-lm",
        ]
    )
    assert built.returncode == 0, built.stderr
    ran = run_tool([str(program)])
    assert ran.returncode == 0, ran.stdout
    expected = law.to_casadi()(
        [0.5, 0.0],
        [],
        law.parameter_vector(),
        *([[0.0] * len(law.controller_states)] if stateful else []),
    )[0]
    assert float(ran.stdout.split()[1]) == pytest.approx(float(expected), rel=1e-12)


def _named(name: str) -> dict:
    from tests import DOUBLE_INTEGRATOR_MODEL

    return {
        "name": name,
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"lam": 2.0},
        "smoothing": {"kind": "sat", "epsilon": 0.1},
        "surfaces": [{"expr": "e2 + lam*e1", "reaching": {"law": "exponential", "k": 2, "q": 3}}],
        "scenario": {"duration": 0.2, "dt": 0.001, "sample_time": 0.002, "initial_state": [1, 0]},
    }


@pytest.mark.parametrize(
    "name", ["pil_port", "pil_main", "pil_config", "cortex_m_vectors", "startup"]
)
def test_a_design_named_like_a_board_builds_own_file_is_refused_for_boards_before_any_work(
    name, tmp_path, capsys
):
    """Its <name>.c and <name>.h were the build's own pil_port.h ..., in one folder: the
    build ended in "unknown type name 'pil_port_real'" from the toolkit's temporary files."""
    from codegen.targets import TARGETS
    from smc_design.cli import main

    path = tmp_path / f"{name}.toml"
    path.write_text(json_to_toml(_named(name)))
    for target in ("cortex-m4", "cortex-m0", "avr"):
        with pytest.raises(smc_design.DesignError, match="cannot be built for a board"):
            TARGETS[target].refuse("float", name)
    TARGETS["host"].refuse("float", name)  # the host C is fine
    out = tmp_path / "new" / "out"
    assert (
        main(["codegen", str(path), "--out", str(out), "--target", "avr", "--real", "float"]) == 2
    )
    assert "cannot be built for a board" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()  # a refused command leaves no empty folders
    assert main(["pil", str(path), "--target", "host", "--duration", "0.1"]) == 2


def json_to_toml(document: dict) -> str:
    from smc_design.output.toml_writer import toml_document

    return toml_document(document)


def test_an_observer_name_too_long_for_its_states_says_so():
    design = json.loads(json.dumps(smc_design.load_design("pendulum_levant").document))
    design["observers"][0]["name"] = "o" * 61
    with pytest.raises(
        smc_design.DesignError, match=r"its state .* would have 64 \(at most 63\); use at most 60"
    ):
        smc_design.load_design(design)


def test_an_fmu_variable_named_time_is_refused_naming_its_field():
    from codegen.build import build

    document = _named("timed")
    document["model"] = {"states": ["time", "e2"], "inputs": ["u"], "dynamics": ["e2", "u"]}
    document["surfaces"][0]["expr"] = "e2 + lam*time"
    law = smc_design.load_design(document).derive()
    with pytest.raises(
        smc_design.DesignError, match="'time' cannot name a variable of the fmu"
    ) as caught:
        build(law, "double", target="fmu")
    assert caught.value.field == "model.states"
