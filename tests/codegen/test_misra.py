"""The MISRA C:2012 report of the generated C (`codegen.misra`): in every manifest, no
undocumented finding for any built-in design in either precision, and a new finding reported
as undocumented."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import pytest

import smc_design
from codegen import generate
from codegen.build import build
from codegen.misra import (
    CASADI_DEVIATIONS,
    DEVIATIONS,
    Finding,
    MisraReport,
    check_files,
    check_package,
    describe,
    judge,
    parse_findings,
)
from smc_design.cli import main
from tests.codegen.test_codegen import HOSTILE_NAMES, hostile_design

PRECISIONS = ("double", "float")
DOCUMENTED = {row.rule for row in DEVIATIONS}  # the native printer's deviations
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def misra(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Skip unless cppcheck and its MISRA addon run here."""
    if shutil.which("cppcheck") is None:
        pytest.skip("needs cppcheck")
    folder = tmp_path_factory.mktemp("misra_probe")
    (folder / "a.c").write_text("int a(int x);\nint a(int x) { return x; }\n")
    status = check_files(folder, ["a.c"]).status
    if status != "checked":
        pytest.skip(f"needs cppcheck's MISRA addon ({status})")


def undocumented(report: MisraReport) -> list[str]:
    """The undocumented findings, one ``rule file:line`` each (for a failure's message)."""
    return [f"{f.rule} {f.at}" for f in report.undocumented]


# -- the generated C --------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("real", PRECISIONS)
@pytest.mark.parametrize("name", smc_design.BUILTIN_DESIGNS)
def test_every_built_in_has_no_undocumented_finding(misra, paper_laws, name, real):
    report = check_package(generate(paper_laws[name], real))
    assert report.status == "checked"
    assert report.rules_checked and "15.5" in report.rules_checked
    assert report.undocumented == (), undocumented(report)
    assert set(report.counts()) <= DOCUMENTED
    assert set(report.deviations) == set(report.counts())  # each present one with its reason


@pytest.mark.slow
@pytest.mark.parametrize("stateful", [False, True])
def test_a_hostile_design_has_no_undocumented_finding(misra, stateful):
    law = hostile_design(list(HOSTILE_NAMES), stateful).derive()
    for real in PRECISIONS:
        report = check_package(generate(law, real))
        assert report.undocumented == (), undocumented(report)


def _long_names(design: int, signal: int) -> dict:
    """A double integrator under super-twisting whose design name has ``design``
    characters and whose states and gains ``signal`` (each pair differing in its last)."""
    e1, e2 = "e" * (signal - 1) + "1", "e" * (signal - 1) + "2"
    k1, k2 = "k" * (signal - 1) + "1", "k" * (signal - 1) + "2"
    return {
        "name": "a" * design,
        "model": {"states": [e1, e2], "inputs": ["u"], "dynamics": [e2, "u"]},
        "parameters": {k1: 8.0, k2: 30.0},
        "surfaces": [
            {"expr": f"{e2} + 2*{e1}", "reaching": {"law": "super_twisting", "k1": k1, "k2": k2}}
        ],
    }


@pytest.mark.parametrize(
    ("design", "signal", "field"), [(63, 10, "name"), (20, 63, "model.states")]
)
def test_names_too_long_for_distinct_c_identifiers_are_refused_by_field(design, signal, field):
    """Names of 63 characters (the schema's most) made identifiers that agree in their first
    63 (SMC_<NAME>_ERR_NONFINITE_INPUT and _OUTPUT; v_<state>_): 9 undocumented MISRA
    findings (5.2, 5.4) of a valid design."""
    law = smc_design.load_design(_long_names(design, signal)).derive()
    with pytest.raises(smc_design.DesignError, match=f"^{field}: .* too long for the C"):
        generate(law)


@pytest.mark.slow
def test_the_longest_names_the_c_takes_have_no_misra_finding(misra):
    law = smc_design.load_design(_long_names(40, 60)).derive()
    for real in PRECISIONS:
        report = check_package(generate(law, real))
        assert report.status == "checked" and not report.counts(), undocumented(report)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_nsmc", "paper_nsmc_sta"])
def test_the_casadi_backend_deviates_only_inside_casadis_code(misra, paper_laws, name):
    package = generate(paper_laws[name], "float", "casadi")
    report = check_package(package)
    assert report.undocumented == (), undocumented(report)
    assert any(
        reason.startswith("CasADi's generated code") for reason in report.deviations.values()
    )
    # the toolkit's own code around it (the ABI, the checks) has the native deviations only
    source = package.files[f"{name}.c"].splitlines()
    end = next(i for i, line in enumerate(source, 1) if "end of CasADi code" in line)
    ours = {f.rule for f in report.findings if f.file.endswith(".h") or f.line > end}
    assert ours <= DOCUMENTED


def test_a_piecewise_with_two_operations_is_the_deviation_of_its_middle_operand():
    """cppcheck drops the parentheses of ?:'s middle operand: the deviation covers a finding
    at the ':' only where the C has them, a real 12.1 finding stays undocumented."""
    line = "    u[0] = ((v_e2_ > 0.0) ? (v_e1_*v_e5_) : (v_e3_*v_e4_));"
    colon = line.index(":") + 1
    sources = {"x.c": line + "\n    u[1] = v_a_ + v_b_*v_c_;\n"}
    found = [Finding("12.1", "x.c", 1, colon), Finding("12.1", "x.c", 2, 18)]
    deviated, rest = judge(found, sources)
    assert list(deviated) == ["12.1"]
    assert [f.line for f in rest] == [2]


def test_a_casadi_style_finding_outside_casadis_code_is_undocumented():
    text = (
        "int a;\n/* ---- generated by CasADi 3.8 ---- */\nx\n/* ---- end of CasADi code ---- */\n"
    )
    found = [Finding("15.5", "x.c", 3), Finding("15.5", "x.c", 6)]
    deviated, rest = judge(found, {"x.c": text + "y\nreturn 1;\n"})
    assert deviated == {"15.5": next(r.reason for r in CASADI_DEVIATIONS if r.rule == "15.5")}
    assert [f.at for f in rest] == ["x.c:6"]


def test_an_unused_macro_other_than_a_return_code_is_undocumented():
    header = "#define SMC_X_ERR_SINGULAR 2\n#define SMC_X_SPARE 3\n"
    deviated, rest = judge([Finding("2.5", "x.h", 1), Finding("2.5", "x.h", 2)], {"x.h": header})
    assert list(deviated) == ["2.5"] and [f.at for f in rest] == ["x.h:2"]


# -- a new finding ----------------------------------------------------------------------------

VIOLATING = """\
#include <math.h>
double law(double s, double k);
double law(double s, double k)
{
    double u = 0.0;
    if (s > 1) {
        return k;
    }
    u = k * s;
    return u;
}
"""  # 10.4: s > 1 compares a double with an int; 15.5: two returns


def test_a_new_finding_is_reported_as_undocumented(misra, tmp_path):
    (tmp_path / "law.c").write_text(VIOLATING)
    report = check_files(tmp_path, ["law.c"])
    assert report.status == "checked"
    assert {"10.4", "15.5"} <= {f.rule for f in report.undocumented}
    assert report.to_dict()["undocumented"]["15.5"]["at"] == ["law.c:7"]
    line = describe(report.to_dict())
    assert "NOT documented" in line and "15.5 x1" in line
    assert not (tmp_path / "law.c.dump").exists()  # cppcheck's own files are gone


def test_cppchecks_xml_is_read_and_anything_else_refused():
    text = (
        '<?xml version="1.0"?><results version="2"><cppcheck version="2.10"/><errors>'
        '<error id="misra-c2012-10.4" severity="style" msg="m"><location file="a.c" line="3"'
        ' column="9"/></error><error id="misra-c2012-2.5" severity="style" msg="m"/>'
        '<error id="nullPointer" severity="error" msg="n"><location file="a.c" line="1"/>'
        "</error></errors></results>"
    )
    assert parse_findings(text) == [
        Finding("10.4", "a.c", 3, 9, "m"),
        Finding("2.5", "", 0, 0, "m"),
    ]
    for bad in ("Checking a.c ...", "<results><error/></results>"):
        with pytest.raises(ValueError, match=r"^cppcheck output: "):
            parse_findings(bad)


# -- where cppcheck or its addon is missing ----------------------------------------------------


def fake_cppcheck(folder: Path, stdout: str, stderr: str) -> None:
    """A ``cppcheck`` on the PATH that prints ``stdout`` and ``stderr`` and exits 0."""
    folder.mkdir(exist_ok=True)
    (folder / "out.txt").write_text(stdout)
    (folder / "err.txt").write_text(stderr)
    script = folder / "cppcheck"
    script.write_text(f'#!/bin/sh\ncat "{folder}/out.txt"\ncat "{folder}/err.txt" >&2\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)


EMPTY_XML = (
    '<?xml version="1.0"?><results version="2"><cppcheck version="2.10"/><errors/></results>'
)


def test_no_cppcheck_is_said(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))
    (tmp_path / "a.c").write_text("int a;\n")
    report = check_files(tmp_path, ["a.c"])
    assert report.status == "not installed"
    assert describe(report.to_dict()) == "MISRA C:2012 not checked (cppcheck not installed)"


@pytest.mark.parametrize(
    ("stdout", "stderr", "status"),
    [
        ("Did not find addon misra.py\n", EMPTY_XML, "addon not installed"),
        ("", EMPTY_XML, "failed: the addon reported nothing on a probe that breaks 15.1"),
        ("", "Segmentation fault", "failed: cppcheck output: not XML"),
    ],
)
def test_an_addon_that_is_missing_or_did_not_run_is_not_clean(
    monkeypatch, tmp_path, stdout, stderr, status
):
    fake_cppcheck(tmp_path / "bin", stdout, stderr)
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}")
    (tmp_path / "a.c").write_text("int a;\n")
    report = check_files(tmp_path, ["a.c"])
    assert report.status.startswith(status)
    assert report.findings == () and describe(report.to_dict()).startswith("MISRA C:2012 not")


# -- the manifest and the reports -------------------------------------------------------------


# the report reaches the manifest in `build` for every package alike; two of each kind (a
# stateless and a stateful law, each precision) show it, the findings of all are checked above
@needs_gcc
@pytest.mark.slow
@pytest.mark.parametrize(("name", "real"), [("paper_nsmc", "double"), ("paper_nsmc_sta", "float")])
def test_every_manifest_holds_the_misra_report(misra, paper_laws, name, real):
    built = build(paper_laws[name], real, samples=200)
    manifest = json.loads(built.package.files[f"{name}.json"])
    entry = manifest["misra"]
    assert entry == built.verification.misra == built.package.manifest["misra"]
    assert entry["status"] == "checked" and entry["cppcheck"]
    assert entry["files"] == [f"{name}.c", f"{name}.h"]
    assert entry["undocumented"] == {}
    assert entry["count"] == sum(f["count"] for f in entry["findings"].values())
    assert set(entry["deviations"]) == set(entry["findings"])
    assert "MISRA C:2012 (cppcheck" in built.summary()


@needs_gcc
@pytest.mark.slow
def test_codegen_writes_the_report_and_says_it(misra, tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["codegen", "paper_pid", "--real", "float", "--out", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    manifest = json.loads((out / "paper_pid.json").read_text())
    assert payload["verification"]["misra"] == manifest["misra"]
    assert manifest["misra"]["deviations"].keys() == {"2.5"}  # ERR_SINGULAR: a law without G
    (at,) = manifest["misra"]["findings"]["2.5"]["at"]
    file, line = at.split(":")
    assert "_ERR_SINGULAR 2" in (out / file).read_text().splitlines()[int(line) - 1]
    assert main(["codegen", "paper_pid", "--out", str(tmp_path / "d")]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert "MISRA C:2012 (cppcheck" in line and "a documented deviation (2.5 x1)" in line
