"""Generated C equals the Python law, behaves on bad input, and carries nothing but validated
identifiers and numbers from the design."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

import smc_design
from codegen import generate, verify, write_package
from codegen.targets import cortex_m4, tools_available
from smc_design.cli import main
from smc_design.output.files import RECORD_NAME
from tests import DOUBLE_INTEGRATOR_MODEL, STATELESS_BUILTINS

pytestmark = pytest.mark.slow

STATELESS = list(STATELESS_BUILTINS)
ALL = [*STATELESS, "paper_pid"]
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@needs_gcc
@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("name", ALL)
def test_native_c_equals_python(name, real):
    report = verify(smc_design.load_design(name).derive(), real, "native")
    assert report.passed, report.failures
    assert report.compared >= 8000 and report.max_rel_err <= report.tolerance
    assert report.bad_inputs_refused
    assert report.sanitizers.startswith("clean")
    if shutil.which("cppcheck"):
        assert report.cppcheck == "clean"


@needs_gcc
@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("name", ["paper_nsmc", "paper_bsmc", "paper_pid"])
def test_casadi_backend_equals_python(name, real):
    report = verify(smc_design.load_design(name).derive(), real, "casadi")
    assert report.passed, report.failures


def test_manifest_lists_the_abi():
    package = generate(smc_design.load_design("paper_bsmc").derive(), "float")
    manifest = json.loads(package.files["paper_bsmc.json"])
    assert manifest["states"] == ["x_e", "y_e", "theta_e"]
    assert manifest["references"] == ["v_r", "omega_r", "v_r_dot", "omega_r_dot"]
    assert manifest["inputs"] == ["v", "omega"]
    assert list(manifest["parameters"]) == ["alpha11", "alpha12", "alpha21", "alpha22", "epsilon"]
    header = package.files["paper_bsmc.h"]
    fields = re.findall(r"paper_bsmc_real (\w+); /\* (\w+), default", header)
    assert fields == [(f"{n}_", n) for n in manifest["parameters"]]
    assert manifest["c_members"] == {n: f"{n}_" for n in manifest["parameters"]}
    assert "typedef float paper_bsmc_real;" in header


# names the schema accepts that are macros of the headers the C includes (math.h, stdio.h of
# the test harness), of headers a user's firmware includes (limits.h, stdlib.h), or keywords
# of C11, C++ and GNU C: each a gain of a small design
HOSTILE_NAMES = (
    "M_PI FP_NAN BUFSIZ SEEK_SET INT_MAX EXIT_FAILURE complex alignas noreturn new this"
    " template operator linux typeof"
).split()


def hostile_design(names: list[str], stateful: bool) -> smc_design.Design:
    document = {
        "name": "hostile",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {n: 1.0 + i for i, n in enumerate(names)},
        "surfaces": [
            {
                "expr": " + ".join([f"{n}*e1" for n in names[:-1]] + ["e2"]),
                "reaching": {"law": "constant", "k": names[-1]},
            }
        ],
        "smoothing": {"kind": "tanh", "epsilon": 10.0},
    }
    if stateful:  # an integral surface: a controller state of its own in the C state struct
        document["surfaces"][0]["expr"] += " + integral(e1)"
    return smc_design.load_design(document)


@pytest.mark.parametrize("stateful", [False, True])
def test_names_that_are_macros_or_keywords_give_c_that_verifies(stateful):
    law = hostile_design(HOSTILE_NAMES, stateful).derive()
    for real in ("double", "float"):
        report = verify(law, real)
        assert report.passed, report.failures


@pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++")
def test_the_header_compiles_as_cpp_with_the_standard_headers(tmp_path):
    """The header is for C++ too: included after the headers a firmware uses, with every
    name above a gain, it compiles with g++ -Wall -Wextra -Werror."""
    package = generate(hostile_design(HOSTILE_NAMES, True).derive(), "double")
    (tmp_path / "hostile.h").write_text(package.files["hostile.h"])
    (tmp_path / "main.cpp").write_text(
        "#include <climits>\n#include <cstdlib>\n#include <cstdio>\n#include <cmath>\n"
        '#include <cfloat>\n#include "hostile.h"\n'
        "int main() { hostile_params p; p.new_ = 2.0; p.M_PI_ = 1.0; return p.new_ > 1 ? 0 : 1; }\n"
    )
    built = subprocess.run(
        ["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", "-c", "main.cpp"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert built.returncode == 0, built.stderr


def test_float_source_has_no_double_literal_or_function():
    source = generate(smc_design.load_design("paper_nsmc").derive(), "float").files["paper_nsmc.c"]
    body = source.split("int paper_nsmc_step(")[1]
    assert not re.search(r"\b(sin|cos|tanh|exp|log|pow|fabs|sqrt|atan)\(", body)
    assert not re.search(r"\d\.\d+(?:e[+-]?\d+)?(?![\dFe])", body)  # every literal has F
    assert "powf" not in body  # the double power law shares one log per |s|
    assert body.count("logf(fabsf(") == 2


C_WORDS = set(
    """auto break case char const continue default do double else enum extern float for
goto if inline int long register restrict return short signed sizeof static struct switch typedef
union unsigned void volatile while include define ifndef endif ifdef cplusplus extern isfinite
sinf cosf tanhf expf logf fabsf sqrtf atanf atan2f fminf fmaxf sin cos tanh exp log fabs sqrt
atan atan2 fmin fmax powf pow tan tanf asin asinf acos acosf sinh sinhf cosh coshf math h i x r u
p det_g code C __cplusplus z a b y e NAN""".split()
)


def identifiers(text: str) -> set[str]:
    code = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    code = re.sub(r"(?<![A-Za-z0-9_])\d+(\.\d*)?(e[+-]?\d+)?F?", " ", code)
    return set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", code))


def test_only_validated_names_and_numbers_reach_the_c_code(tmp_path):
    document = {
        "name": "crafted",
        "model": {
            "states": ["a1", "b_2"],
            "inputs": ["u"],
            "references": ["w"],
            "dynamics": ["b_2", "-w*sin(a1) + (2 + cos(a1))*u"],
        },
        "parameters": {"gain": 1e-300, "tiny": 5e-324, "big": 1.7976931348623157e308},
        "surfaces": [
            {
                "expr": "b_2 + 3*a1 + tiny*a1 + 0.1e-2*w",
                "reaching": {"law": "exponential", "k": "gain", "q": 2},
            }
        ],
    }
    # in float: gains the type holds (1e-300 and 5e-324 would be 0: refused by name)
    floats = {**document["parameters"], "gain": 1e-30, "tiny": 1e-40}
    law = smc_design.load_design({**document, "parameters": floats}).derive()
    with pytest.raises(smc_design.DesignError, match=r"^parameters.big: .* beyond a float's"):
        generate(law, "float")
    in_float = {**document, "parameters": {**floats, "big": 3.0e38}}
    for real, design in (("double", document), ("float", in_float)):
        package = generate(smc_design.load_design(design).derive(), real)
        for file_name in ("crafted.c", "crafted.h"):
            words = identifiers(package.files[file_name])
            allowed = C_WORDS | {"v_a1_", "v_b_2_", "v_w_", "v_w_dot_", "gain_", "tiny_", "big_"}
            unexpected = {
                w
                for w in words
                if w not in allowed and not w.startswith(("crafted", "SMC_CRAFTED", "t_"))
            }
            assert not unexpected, unexpected
            code = re.sub(r"/\*.*?\*/", " ", package.files[file_name], flags=re.S)
            code = code.replace('#include "crafted.h"', "").replace('extern "C"', "")
            assert '"' not in code  # no string literal from the design
    for bad in ('x"; system("rm -rf /"); //', "a*/b", "__evil", "int"):
        with pytest.raises(smc_design.DesignError):
            smc_design.load_design({**document, "name": bad})
        with pytest.raises(smc_design.DesignError):
            smc_design.load_design({**document, "parameters": {bad: 1.0}})


@pytest.mark.skipif(
    shutil.which("cmake") is None or shutil.which("gcc") is None, reason="needs cmake and gcc"
)
def test_package_builds_with_cmake_and_matches_python(tmp_path):
    law = smc_design.load_design("paper_bsmc").derive()
    package = generate(law, "double")
    source = tmp_path / "paper_bsmc"
    write_package(package, source)
    build = tmp_path / "build"
    subprocess.run(
        ["cmake", "-S", str(source), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"],
        check=True,
        capture_output=True,
    )
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True)
    run = subprocess.run(
        [str(build / "paper_bsmc_test_vectors")], check=True, capture_output=True, text=True
    )
    rows = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    text = (source / "paper_bsmc_test_vectors.c").read_text()
    stored = re.findall(r"\{ ([^{}]+) \},", text)
    inputs = np.array([[float(v) for v in row.split(",")] for row in stored])
    expected = law.vectorized()(inputs[:, :3], inputs[:, 3:])
    ok = rows[:, 0] == 0
    assert ok.mean() > 0.9
    assert np.allclose(rows[ok, 1:], expected[ok], rtol=1e-12, atol=1e-12)


def test_write_package_writes_only_its_own_files(tmp_path):
    package = generate(smc_design.load_design("paper_nsmc").derive())
    out = tmp_path / "pkg"
    out.mkdir()
    (out / "stale.txt").write_text("old")
    write_package(package, out)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([*package.files, "stale.txt", RECORD_NAME])
    assert (out / "stale.txt").read_text() == "old"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_cli_codegen_refuses_bad_arguments_and_writes_nothing(tmp_path, capsys):
    assert main(["codegen", "paper_nsmc", "--out", str(tmp_path / "x"), "--real", "half"]) == 2
    assert main(["codegen", "paper_pid", "--out", str(tmp_path / "y"), "--backend", "acados"]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    assert "argument --backend: invalid choice: 'acados'" in capsys.readouterr().err


@needs_gcc
def test_cli_codegen_json(tmp_path, capsys):
    assert main(["codegen", "paper_nsmc", "--out", str(tmp_path / "c"), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["real"] == "double" and payload["backend"] == "native"
    assert payload["verification"]["passed"] and payload["target"]["name"] == "host"
    assert len(payload["files"]) == 5


@pytest.mark.skipif(
    bool(tools_available()),
    reason=f"missing {', '.join(tools_available())}"
    " (CI installs gcc-arm-none-eabi, libnewlib-arm-none-eabi, qemu-system-arm)",
)
@pytest.mark.parametrize("name", ALL)
def test_cortex_m4_float_runs_on_qemu_without_double_routines(name):
    law = smc_design.load_design(name).derive()
    report = cortex_m4(generate(law, "float"), law)
    assert report["double_routines"] == []
    # the largest built-in, turtlebot3_nsmc_voltage, is 4,132 B (float's own tanh included)
    assert 0 < report["text_bytes"] < 4608 and report["data_bytes"] == 0
    assert report["bss_bytes"] == 0  # no mutable static state
    assert report["qemu"]["ran"] and report["qemu"]["codes_match"]
    assert report["qemu"]["max_rel_err"] < 1e-4


def test_stateful_law_has_a_state_struct_and_dt():
    package = generate(smc_design.load_design("paper_pid").derive(), "float")
    header = package.files["paper_pid.h"]
    assert (
        "} paper_pid_state;" in header
        and "void paper_pid_init_state(paper_pid_state *c);" in header
    )
    assert "paper_pid_real dt, paper_pid_real *u);" in header
    assert package.manifest["controller_states"] == ["ix", "iy", "fx", "ftheta"]


@needs_gcc
def test_verification_crosses_the_jump_of_wrap(monkeypatch):
    # a C wrap() printed as the identity must be caught: the test vectors reach |z| > pi
    from codegen import printer

    monkeypatch.setattr(printer._Printer, "_print_wrap", lambda self, e: self._print(e.args[0]))
    report = verify(smc_design.load_design("paper_bsmc_wrapped").derive(), "double", "native")
    assert not report.passed


def undefined_where_e1_negative(smoothing: dict) -> dict:
    """A law that is NaN for e1 < 0 (log of a negative number) inside sign() or sat()."""
    return {
        "name": "log_surface",
        "model": {
            "states": ["e1", "e2"],
            "inputs": ["u"],
            "references": ["w"],
            "dynamics": ["e2", "w + u"],
        },
        "parameters": {"k": 2.0},
        "smoothing": smoothing,
        "surfaces": [{"expr": "e2 + log(e1)", "reaching": {"law": "constant", "k": "k"}}],
        "scenario": {
            "duration": 1.0,
            "dt": 0.001,
            "initial_state": [1.0, 0.0],
            "references": {"w": "0"},
        },
    }


@needs_gcc
@pytest.mark.parametrize("smoothing", [{"kind": "sign"}, {"kind": "sat", "epsilon": 0.1}])
@pytest.mark.parametrize("backend", ["native", "casadi"])
def test_an_undefined_law_is_never_a_command(tmp_path, smoothing, backend):
    from codegen.verify import _build_library, _Compiled

    law = smc_design.load_design(undefined_where_e1_negative(smoothing)).derive()
    report = verify(law, "double", backend, samples=2000)
    assert report.passed, report.failures
    assert report.undefined > 500  # half the box has e1 < 0: refused there, not compared
    package = generate(law, "double", backend)
    compiled = _Compiled(_build_library(package, tmp_path), package)
    code, u, _ = compiled(np.array([-0.5, 0.2]), np.array([1.0, 0.0]))
    assert code == 3 and np.all(u == 0)
    code, u, _ = compiled(np.array([0.5, 0.2]), np.array([1.0, 0.0]))
    assert code == 0 and np.all(np.isfinite(u)) and np.any(u != 0)


@needs_gcc
def test_verification_fails_a_c_law_that_launders_nan(monkeypatch):
    import codegen.package

    laundering = {  # the forms printed before: sign(NaN) = 0, fmin/fmax drop the NaN
        **codegen.package.HELPERS,
        "sign": "({R} z) {{ return z > 0 ? {one} : (z < 0 ? -{one} : {one} - {one}); }}",
    }
    monkeypatch.setattr(codegen.package, "HELPERS", laundering)
    law = smc_design.load_design(undefined_where_e1_negative({"kind": "sign"})).derive()
    report = verify(law, "double", samples=500)
    assert not report.passed
    assert any("where the law is undefined" in f for f in report.failures)


def test_numbers_a_float_build_cannot_hold_are_refused_by_name(tmp_path, capsys):
    """1e300 as a float literal did not compile (-Werror=overflow); 5e-324 F was 'truncated to
    zero' (an error too): both are refused naming the parameter (a gain written as 0.0F
    silently changed the law: lam = 1e-300 in e1/lam divided by zero), and the double build
    keeps both; a constant of the expression below a float's range is the 0 a float makes."""
    from smc_design.cli import main
    from smc_design.output.toml_writer import toml_document

    document = {
        "name": "literals",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"c": 2.0, "k": 3.0, "huge": 1e300, "tiny": 5e-324},
        "surfaces": [
            {
                "expr": "c*e1 + e2 + e1/huge + tiny*e2 + 1e-50*e1",
                "reaching": {"law": "constant", "k": "k"},
            }
        ],
        "smoothing": {"kind": "tanh", "epsilon": 10.0},
    }
    law = smc_design.load_design(document).derive()
    assert verify(law, "double").passed
    with pytest.raises(smc_design.DesignError, match=r"^parameters.huge: the value 1e\+300 is"):
        generate(law, "float")
    del document["parameters"]["huge"]
    document["surfaces"][0]["expr"] = "c*e1 + e2 + tiny*e2 + 1e-50*e1"
    with pytest.raises(smc_design.DesignError, match=r"^parameters.tiny: the value 4.94066e-324"):
        generate(smc_design.load_design(document).derive(), "float")
    del document["parameters"]["tiny"]
    document["surfaces"][0]["expr"] = "c*e1 + e2 + 1e-50*e1"
    assert verify(smc_design.load_design(document).derive(), "float").passed
    document["parameters"]["huge"] = -1e39
    path = tmp_path / "literals.toml"
    path.write_text(toml_document(document))
    assert main(["codegen", str(path), "--real", "float", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "smc-design: error: parameters.huge: the value -1e+39 is beyond a float's range"
        " (|x| <= 3.4e+38): generate the controller with --real double"
    ]


@needs_gcc
@pytest.mark.parametrize("real", ["double", "float"])
def test_constants_and_names_that_meet_the_generated_identifiers_compile(real):
    """pi/4, E and log(2) were printed as M_PI_4, M_E and M_LN2, which strict C99 does not
    define; a design named v with states fmin and fail had locals v_fmin, v_fail, the names of
    the file's own functions."""
    document = {
        "name": "v",
        "model": {
            "states": ["fmin", "fail"],
            "inputs": ["u"],
            "dynamics": ["fail", "-sin(fmin + pi/4) - exp(1)*fmin + log(2)*u"],
        },
        "parameters": {"c": 2.0},
        "smoothing": {"kind": "sat", "epsilon": 0.1},
        "surfaces": [{"expr": "c*fmin + fail", "reaching": {"law": "exponential", "k": 2, "q": 1}}],
    }
    law = smc_design.load_design(document).derive()
    report = verify(law, real, samples=2000)
    assert report.passed, report.failures
    body = generate(law, real).files["v.c"]
    assert "M_PI" not in body and "M_E" not in body and "M_LN2" not in body


@pytest.mark.parametrize(
    ("arguments", "field"),
    [
        ({"package": "float"}, "package"),  # a float package checked as double passed
        ({"package": "casadi"}, "package"),
        ({"samples": 0}, "samples"),
        ({"samples": 1.5}, "samples"),
        ({"seed": -1}, "seed"),
    ],
)
def test_verify_refuses_what_it_cannot_check_as_asked(arguments, field):
    """verify(law, package=generate(law, real="float")) passed with max error nan, every
    point counted ill-conditioned, and reported the package as double; samples=0 was a
    CasADi 'Degenerate map'."""
    law = smc_design.load_design("paper_pid").derive()
    if "package" in arguments:
        made = arguments["package"]
        arguments = {
            "package": generate(law, **({"real": made} if made == "float" else {"backend": made}))
        }
    with pytest.raises(smc_design.DesignError) as caught:
        verify(law, **arguments)
    assert caught.value.field == field


@pytest.mark.parametrize(
    "vectors",
    [np.zeros((3, 1)), np.zeros((0, 7)), np.zeros(7), [[float("nan")] * 7], "rows"],
    ids=["narrow", "empty", "one-dimensional", "nan", "text"],
)
def test_generate_refuses_test_vectors_of_the_wrong_shape(vectors):
    """A row of 1 number for a law of 7 inputs made the test program read past its rows; an
    empty array made a C array of length 0; NaN named 'parameters'."""
    law = smc_design.load_design("paper_pid").derive()
    with pytest.raises(smc_design.DesignError) as caught:
        generate(law, vectors=vectors)
    assert caught.value.field == "vectors"
    generate(law, vectors=[tuple(range(7)), tuple(range(7))])  # rows as documented


def test_generate_and_write_package_name_an_argument_of_the_wrong_kind(tmp_path):
    """A Design given for its law, or a dict for a package, raised AttributeError inside."""
    design = smc_design.load_design("paper_pid")
    with pytest.raises(smc_design.DesignError, match=r"^law: expected a ControlLaw"):
        generate(design)
    with pytest.raises(smc_design.DesignError, match=r"^package: expected a CPackage"):
        write_package({}, tmp_path)
    with pytest.raises(smc_design.DesignError, match=r"^out: expected a folder"):
        write_package(generate(design.derive()), None)


def test_a_float_parameter_literal_is_the_value_rounded_once():
    """1 + 2^-24 (halfway between two floats) was written with a double's digits,
    1.0000000596046448F, which the compiler rounds up: 1 ulp from float32(1 + 2^-24) = 1."""
    from codegen.abi import literal
    from codegen.precision import PRECISIONS

    halfway = 1.0000000596046448
    assert float(np.float32(halfway)) == 1.0
    assert literal(halfway, PRECISIONS["float"]) == "1.0F"
    assert literal(1 / 3, PRECISIONS["float"]) == "0.33333334F"  # the float's shortest digits
    assert literal(1 / 3, PRECISIONS["double"]) == repr(1 / 3)
    law = smc_design.load_design(
        {
            "name": "halfway",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "parameters": {"odd": halfway},
            "surfaces": [{"expr": "e2 + odd*e1", "reaching": {"law": "constant", "k": 1}}],
        }
    ).derive()
    assert "p->odd_ = 1.0F;" in generate(law, "float").files["halfway.c"]


@pytest.mark.parametrize(
    ("text", "real", "expected"),
    [
        # just below the midpoint between 1 and the float above it: 1 (sympy's nine digits,
        # 1.00000006, made the compiler round up)
        ("1.00000005960464", "float", "1.0F"),
        ("1.0000000596046448", "float", "1.0000001F"),  # just above it
        ("0.1", "float", "0.1F"),
        ("0.1", "double", "0.1"),
        ("0.10000000000000002", "double", "0.10000000000000002"),
    ],
)
def test_a_constant_is_rounded_once_to_the_build_type(text, real, expected):
    import sympy

    from codegen import printer
    from codegen.precision import PRECISIONS

    x = sympy.Symbol("x", real=True)
    c_text = printer._Printer(PRECISIONS[real], "r", {x: "x"}, "h").doprint(
        sympy.Float(text, 30) * x
    )
    assert c_text == f"{expected}*x"
