"""Generated C is judged against the conditioning of the law, in the design's own units.

A quadrotor's pitch torque is divided by cos(phi) and a polar robot's speed by cos(alpha):
near those zeros every correct float implementation loses digits. The verification predicts
the rounding error at each point (`codegen.rounding`), holds well-conditioned points to the
tolerance and the others to their predicted error, and says where it looked.
"""

from __future__ import annotations

import importlib
import json
import re
import shutil

import numpy as np
import pytest

import smc_design
from codegen import generate, verify
from codegen.verify import VerificationError
from smc_design.cli import main
from smc_design.output.toml_writer import toml_document
from tests import DOUBLE_INTEGRATOR_MODEL
from tests import POLAR as POLAR_ROBOT

pytestmark = pytest.mark.slow

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def attitude(inertia: float = 0.0082, ranges: dict | None = None) -> dict:
    """Roll and pitch of a quadrotor: det G = cos(phi) / inertia**2 (14872 cos(phi))."""
    document = {
        "name": "attitude",
        "model": {
            "states": ["phi", "theta", "p", "q"],
            "inputs": ["tau_x", "tau_y"],
            "dynamics": ["p", "cos(phi)*q", "tau_x/J", "tau_y/J"],
        },
        "parameters": {"J": inertia, "lam": 4.0, "k": 5.0},
        "smoothing": {"kind": "sat", "epsilon": 0.1},
        "surfaces": [
            {"expr": "lam*phi + p", "reaching": {"law": "exponential", "k": "k", "q": 2}},
            {
                "expr": "lam*theta + cos(phi)*q",
                "reaching": {"law": "exponential", "k": "k", "q": 2},
            },
        ],
    }
    if ranges is not None:
        document["codegen"] = {"ranges": ranges}
    return document


NEAR_VERTICAL = {"phi": [-1.5707, 1.5707], "p": [-5, 5], "q": [-5, 5]}
POLAR = {
    **POLAR_ROBOT,
    "smoothing": {"kind": "sat", "epsilon": 0.05},
    "codegen": {"ranges": {"alpha": [-1.5707, 1.5707], "rho": [0.01, 5.0]}},
}


@needs_gcc
@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("document", [attitude(ranges=NEAR_VERTICAL), POLAR], ids=["quad", "polar"])
def test_float_and_double_verify_up_to_the_singular_set(document, real):
    law = smc_design.load_design(document).derive()
    report = verify(law, real)
    assert report.passed, report.failures
    assert report.compared >= 9000
    assert report.ranges == {
        n: list(map(float, b)) for n, b in document["codegen"]["ranges"].items()
    }
    assert 0 < report.bound_ratio < 1  # the measured error stayed below the predicted one
    assert set(report.outputs) == set(law.inputs)
    for figures in report.outputs.values():
        assert figures["max_rel_err"] <= report.tolerance
        assert figures["max_rel_err"] <= figures["predicted_max_rel"]
    assert set(report.worst["point"]) == set(law.state_names)


@needs_gcc
def test_the_attitude_loop_needs_the_conditioning_to_be_judged():
    """Near cos(phi) = 0 the pitch torque of a correct float C is off by more than 1e-4 of
    itself: a fixed tolerance would refuse this law; the predicted error explains it."""
    report = verify(smc_design.load_design(attitude(ranges=NEAR_VERTICAL)).derive(), "float")
    assert report.passed, report.failures
    assert report.ill_conditioned > 0
    assert report.outputs["tau_y"]["ill_conditioned"] > 0
    assert max(f["max_rel_err_ill"] for f in report.outputs.values()) > report.tolerance


@needs_gcc
def test_units_do_not_decide_where_the_law_is_singular(tmp_path):
    """The same loop for a body 10^5 times heavier: det G = 1.5e-6 cos(phi), which an absolute
    |det G| < 0.05 never compared and an absolute 1e-6 refuses for |phi| > 0.84; it verifies
    in float, and the C refuses only at the singular set."""
    from codegen.verify import _build_library, _Compiled

    light = generate(smc_design.load_design(attitude()).derive(), "float")
    heavy_law = smc_design.load_design(attitude(inertia=820.0)).derive()
    assert verify(heavy_law, "float", samples=3000).passed
    heavy = generate(heavy_law, "float")
    ratio = heavy.manifest["determinant_scale"] / light.manifest["determinant_scale"]
    assert ratio == pytest.approx(1e-10, rel=1e-6)  # det G scales as 1/J**2
    for package in (light, heavy):
        folder = tmp_path / str(package.manifest["determinant_scale"])
        folder.mkdir()
        compiled = _Compiled(_build_library(package, folder), package)
        code, u, _ = compiled(np.array([0.5, 0.1, 0.2, 0.3]), np.zeros(0))
        assert code == 0 and np.all(np.isfinite(u))
        code, u, _ = compiled(np.array([np.pi / 2, 0.1, 0.2, 0.3]), np.zeros(0))
        assert code == 2 and np.all(u == 0)  # cos(float(pi/2)) = -4.4e-8 of its usual size


@needs_gcc
def test_a_wrong_c_is_caught_and_the_error_names_the_worst_point(monkeypatch):
    """C built from a gain 0.1 % off: well inside what a fixed 1e-4 of max(|u|, 1) would let
    through for small commands, far outside the predicted rounding."""
    checking = importlib.import_module("codegen.verify")  # codegen.verify is also the function
    law = smc_design.load_design(attitude(ranges=NEAR_VERTICAL)).derive()
    off = smc_design.load_design(
        {**attitude(ranges=NEAR_VERTICAL), "parameters": {"J": 0.0082, "lam": 4.0, "k": 5.001}}
    ).derive()
    real_generate = checking.generate
    monkeypatch.setattr(checking, "generate", lambda _law, *a: real_generate(off, *a))
    report = verify(law, "float", samples=2000)
    assert not report.passed
    with pytest.raises(VerificationError) as caught:
        report.raise_if_failed("float C")
    message = str(caught.value)
    assert "\n" not in message
    assert "differs by" in message and "at (phi=" in message
    assert report.worst["error"] > report.worst["allowed"]


def test_codegen_ranges_are_validated_by_name():
    for ranges, field in [
        ({"speed": [0, 1]}, "codegen.ranges.speed"),
        ({"phi": [1, -1]}, "codegen.ranges.phi"),
        ({"phi": [0, float("inf")]}, "codegen.ranges.phi"),
        ({"phi": "wide"}, "codegen.ranges.phi"),
    ]:
        with pytest.raises(smc_design.DesignError, match=rf"^{re.escape(field)}(: |\[)"):
            smc_design.load_design(attitude(ranges=ranges))
    with pytest.raises(smc_design.DesignError, match=r"^codegen\.samples: unknown key"):
        smc_design.load_design({**attitude(), "codegen": {"samples": 10}})
    law = smc_design.load_design(attitude(ranges={"phi": [-1, 1]})).derive()
    assert law.operating_ranges == {"phi": (-1.0, 1.0)}
    with pytest.raises(smc_design.DesignError, match=r"^ranges\.speed: "):
        verify(law, ranges={"speed": (0, 1)})


@needs_gcc
def test_the_manifest_records_the_measured_and_predicted_errors(tmp_path, capsys):
    path = tmp_path / "attitude.toml"
    path.write_text(toml_document(attitude(ranges=NEAR_VERTICAL)))
    assert main(["codegen", str(path), "--real", "float", "--out", str(tmp_path / "c")]) == 0
    assert "ill-conditioned points (where the worst-case rounding" in capsys.readouterr().out
    manifest = json.loads((tmp_path / "c" / "attitude.json").read_text())
    figures = manifest["verification"]
    assert figures["ranges"]["phi"] == [-1.5707, 1.5707]
    assert set(figures["outputs"]) == {"tau_x", "tau_y"}
    for entry in figures["outputs"].values():
        assert {"max_abs_err", "max_rel_err", "predicted_max_rel", "ill_conditioned"} <= set(entry)
    assert figures["max_rel_err"] <= figures["tolerance"] == 1e-4
    header = (tmp_path / "c" / "attitude.h").read_text()
    assert "typical size" in header


@pytest.mark.skipif(shutil.which("cppcheck") is None, reason="needs cppcheck")
def test_cppcheck_style_remarks_are_notes_and_warnings_fail(tmp_path):
    from codegen.package import CPackage
    from codegen.verify import _cppcheck

    package = CPackage("demo", "double", "native", {}, {})
    (tmp_path / "demo.h").write_text("int demo(int *a);\n")
    style = "int demo(int *a) {\n    return *a;\n}\n"  # correct; 'a' could point to const
    (tmp_path / "demo.c").write_text('#include "demo.h"\n' + style)
    outcome, notes = _cppcheck(package, tmp_path)
    assert outcome == "clean"
    assert notes.startswith("style: demo.c:2: constParameter")
    (tmp_path / "demo.c").write_text(
        '#include "demo.h"\nint demo(int a) {\n    int v[2] = {0, 0};\n    (void)a;\n'
        "    return v[2];\n}\n"
    )
    outcome, _ = _cppcheck(package, tmp_path)
    assert outcome.startswith("findings: error: demo.c:")


def pendulum(**changes: object) -> dict:
    """e1'' = -sin(e1) + u with s = c e1 + e2; ``changes`` replace top-level tables."""
    document = {
        "name": "pendulum",
        "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "-sin(e1) + u"]},
        "parameters": {"c": 2.0},
        "smoothing": {"kind": "sat", "epsilon": 0.1},
        "surfaces": [{"expr": "c*e1 + e2", "reaching": {"law": "exponential", "k": 2, "q": 1}}],
    }
    return {**document, **changes}


@needs_gcc
def test_a_clip_far_from_its_edge_is_exact_whatever_it_clipped():
    """sat(s/1e-4) with gains of 1e5 and an inertia of 1e-6: s/eps carries a large rounding
    error, but the clipped command is exactly +-1 there. Judged as ill-conditioned at every
    point, the float build used to be refused ('too ill-conditioned at 100 %')."""
    model = {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "dynamics": ["e2", "-(g/l)*sin(e1) - bf*e2 + u/Jm"],
    }
    parameters = {"g": 9.81, "l": 0.01, "bf": 1e-3, "Jm": 1e-6, "c": 1e3, "k": 1e5, "q": 1e5}
    document = pendulum(
        model=model,
        parameters=parameters,
        smoothing={"kind": "sat", "epsilon": 1e-4},
        surfaces=[{"expr": "c*e1 + e2", "reaching": {"law": "exponential", "k": "k", "q": "q"}}],
    )
    report = verify(smc_design.load_design(document).derive(), "float", samples=3000)
    assert report.passed, report.failures
    assert report.ill_conditioned < 300


@needs_gcc
def test_no_well_conditioned_point_is_a_null_figure_not_nan(tmp_path, capsys):
    """Every point ill-conditioned in double (a command that cancels to 1e-9 of its terms):
    the figures that cannot be measured are null in the manifest and in --json (NaN is not
    JSON: --json ended in an internal error after writing the package)."""
    document = pendulum(
        model={
            "states": ["e1", "e2"],
            "inputs": ["u"],
            "dynamics": ["e2", "(1 - cos(e1))/e1**2 + k2/(e1 - sin(e1)) + u"],
        },
        parameters={"k2": 1e-9, "c": 1.0},
        smoothing={"kind": "tanh", "epsilon": 10},
        codegen={"ranges": {"e1": [6e-4, 1.2e-3]}},
    )
    path = tmp_path / "cancel.toml"
    path.write_text(toml_document(document))
    assert main(["codegen", str(path), "--json", "--out", str(tmp_path / "c")]) == 0
    payload = json.loads(capsys.readouterr().out)  # strict: NaN would not parse
    assert payload["verification"]["ill_conditioned"] == payload["verification"]["compared"]
    assert payload["verification"]["max_rel_err"] is None
    text = (tmp_path / "c" / "pendulum.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in the manifest"))


def test_the_branch_cut_of_atan2_is_part_of_the_predicted_error():
    from codegen.rounding import rounding_bound

    document = pendulum(
        model={
            "states": ["th", "om"],
            "inputs": ["u"],
            "references": ["thr"],
            "dynamics": ["om", "u"],
        },
        surfaces=[
            {
                "expr": "om + c*atan2(sin(th - thr), cos(th - thr))",
                "reaching": {"law": "exponential", "k": 1, "q": 1},
            }
        ],
    )
    law = smc_design.load_design(document).derive()
    bound = rounding_bound(law, "float", 1e-3)
    r = np.array([0.0, 0.0])
    at_cut, _ = bound(np.array([np.pi, 0.1]), r, np.zeros(0))
    away, _ = bound(np.array([2.0, 0.1]), r, np.zeros(0))
    assert float(at_cut) > 2 * np.pi  # either side of pi: c * 2 pi apart
    assert float(away) < 1e-5


def test_ranges_a_build_cannot_draw_from_are_refused_by_name():
    huge = pendulum(codegen={"ranges": {"e1": [-1e308, 1e308]}})
    with pytest.raises(smc_design.DesignError, match=r"^codegen\.ranges\.e1: the width"):
        smc_design.load_design(huge)
    beyond_float = smc_design.load_design(pendulum(codegen={"ranges": {"e1": [-1e39, 1e39]}}))
    with pytest.raises(smc_design.DesignError, match=r"^codegen\.ranges\.e1: the bound -1e\+39"):
        generate(beyond_float.derive(), "float")
    held = smc_design.load_design(pendulum(codegen={"ranges": {"e2": [0.5, 0.5]}}))
    assert held.derive().operating_ranges == {"e2": (0.5, 0.5)}


@needs_gcc
@pytest.mark.parametrize("law", ["-k*e1", "max(0, 3*e1)"], ids=["zero_gain", "one_sided"])
def test_commands_that_are_exactly_zero_still_tell_a_wrong_c(law):
    """A gain of 0, or a one-sided command (a thrust, a dead zone): where the command is
    exactly 0 nothing but 0 is allowed, which tells a wrong C as well as any point. Such
    points used to count as unable to, and the float build was refused as ill-conditioned."""
    document = {
        "name": "zeros",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"k": 0.0},
        "law": {"u": law},
    }
    for real in ("float", "double"):
        report = verify(smc_design.load_design(document).derive(), real, samples=1000)
        assert report.passed, report.failures
