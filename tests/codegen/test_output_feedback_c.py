"""The C of an output-feedback design: the measurement vector in, the observers in the state
struct, equal to the simulation step by step along its run."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

import smc_design
from codegen import generate
from codegen.build import build
from codegen.targets import tools_available
from codegen.trajectory import run_points
from codegen.verify import VerificationError

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def design() -> smc_design.Design:
    return smc_design.load_design("pendulum_levant")


@pytest.fixture(scope="module")
def points(design: smc_design.Design):  # type: ignore[no-untyped-def]
    return run_points(design)


def test_the_abi_reads_the_measurements(design: smc_design.Design) -> None:
    package = generate(design.derive(), "double")
    manifest = package.manifest
    assert manifest["states"] == ["e1"] and manifest["measured"] is True
    assert manifest["estimates"] == {"e2": "diff_z1"}
    assert manifest["controller_states"] == ["diff_z0", "diff_z1", "diff_z2"]
    assert manifest["measured_starts"] == {"diff_z0": "e1"}
    header = package.files["pendulum_levant.h"]
    assert "x, the measurements" in header and "e2: c.diff_z1_" in header
    assert "void pendulum_levant_start_state(pendulum_levant_state *c," in header
    assert "c->diff_z0_ = x[0];" in package.files["pendulum_levant.c"]


def test_a_state_feedback_design_keeps_its_abi() -> None:
    manifest = generate(smc_design.load_design("paper_nsmc_sta").derive(), "double").manifest
    assert manifest["measured"] is False and manifest["estimates"] == {}
    assert manifest["states"] == ["x_e", "y_e", "theta_e"]
    assert "measured_starts" in manifest and manifest["measured_starts"] == {}


def test_the_run_points_are_the_simulation(design: smc_design.Design, points) -> None:  # type: ignore[no-untyped-def]
    result = smc_design.simulate(design)
    assert points.dt == 0.001 and len(points.inputs) == 500
    assert points.inputs[0, 0] == result.measurements[0, 0]
    assert np.array_equal(points.states[0], result.controller_states[0])
    assert points.sequence.shape == (64, 1)


@pytest.mark.parametrize("real", ["double", "float"])
def test_the_c_equals_the_simulation_step_by_step(
    design: smc_design.Design,
    points,
    real: str,  # type: ignore[no-untyped-def]
) -> None:
    built = build(design.derive(), real, samples=1000, run=points)
    run = built.verification.run
    assert built.verification.passed and run["compared"] == 500
    assert run["bound_ratio"] < 1  # within the predicted rounding
    if real == "double":
        assert run["max_rel_err"] <= 1e-9
    assert run["python_vs_simulation"] <= 1e-12
    assert "step by step along the simulated run: 500 of 500 updates" in built.summary()


def test_a_run_the_c_does_not_reproduce_fails(design: smc_design.Design, points) -> None:  # type: ignore[no-untyped-def]
    wrong = dataclasses.replace(points, commands=points.commands * (1 + 1e-6))
    with pytest.raises(VerificationError) as caught:
        build(design.derive(), "double", samples=500, run=wrong)
    failures = caught.value.verification.failures
    assert any("the Python law differs from the simulation" in f for f in failures)


@pytest.mark.slow
@pytest.mark.skipif(bool(tools_available()), reason="needs arm-none-eabi-gcc and qemu-system-arm")
def test_the_observer_runs_on_the_cortex_m4f(design: smc_design.Design, points) -> None:  # type: ignore[no-untyped-def]
    built = build(design.derive(), "float", target="cortex-m4", samples=500, run=points)
    qemu = built.report["qemu"]
    assert qemu["ran"] and qemu["vectors"] == 64 and qemu["codes_match"]
    assert qemu["max_rel_err"] < 1e-5  # the run's first 64 updates, against the host build


def test_an_undefined_estimate_formula_is_refused_by_the_c() -> None:
    """A formula estimate is a checked local of the step: where it is not finite (log of a
    negative number here) the C returns code 3, as the Python law is undefined there."""
    document = {
        "name": "formula",
        "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u"]},
        "parameters": {"k": 2.0},
        "law": {"u": "-k*e1 - e2"},
        "measurements": {"outputs": ["e1"], "estimates": {"e2": "log(1 + e1)"}},
    }
    law = smc_design.load_design(document).derive()
    assert list(law.formulas) == ["e2_hat"]
    built = build(law, "double", samples=2000)
    assert built.verification.passed
    assert built.verification.undefined > 100  # e1 <= -1 of the range [-1.5, 1.5]
    source = built.package.files["formula.c"]
    assert "v_e2_hat_" in source and "!isfinite(v_e2_hat_)" in source
