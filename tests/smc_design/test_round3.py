"""Issue 25 (hardening, round 3): what engineers and hostile files found, each with a test
that failed before its fix."""

from __future__ import annotations

import shutil

import pytest

import smc_design

TRACKING = {
    "name": "track",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "references": ["yr"],
        "dynamics": ["e2", "-g/l*sin(e1 + yr) + u - yr_ddot"],
    },
    "parameters": {"g": 9.81, "l": 0.5, "c": 5.0, "k": 2.0, "q": 10.0},
    "surfaces": [{"expr": "e2 + c*e1", "reaching": {"law": "exponential", "k": "k", "q": "q"}}],
    "smoothing": {"kind": "tanh", "epsilon": 0.05},
    "scenario": {
        "duration": 4.0,
        "dt": 0.001,
        "initial_state": [0.3, 0.0],
        "references": {"yr": "0.5*sin(2*t)"},
    },
}


def test_a_custom_model_names_the_references_second_derivative():
    """A relative-degree-2 tracking loop: yr_ddot in the error dynamics ("unknown name" before)
    reaches the derived law, the simulation and the C's r vector."""
    design = smc_design.load_design(TRACKING)
    law = design.derive()
    assert law.reference_names == ["yr", "yr_dot", "yr_ddot"]
    assert smc_design.core.symbol("yr_ddot") in law.inputs["u"].free_symbols
    result = smc_design.simulate(design)
    assert result.metrics["convergence_time"] is not None and result.metrics["max_error"] < 1e-3


def test_an_explicit_law_may_read_the_references_second_derivative():
    document = {
        "name": "feedforward",
        "model": {
            "states": ["e1", "e2"],
            "inputs": ["u"],
            "references": ["yr"],
            "dynamics": ["e2", "u - yr_ddot"],
        },
        "law": {"u": "yr_ddot - 4*e1 - 4*e2"},
        "scenario": {
            "duration": 3.0,
            "dt": 0.001,
            "initial_state": [0.3, 0.0],
            "references": {"yr": "sin(t)"},
        },
    }
    result = smc_design.simulate(smc_design.load_design(document))
    assert result.metrics["convergence_time"] is not None


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_the_c_reads_the_second_derivative_after_the_rates():
    from codegen.build import build

    built = build(smc_design.load_design(TRACKING).derive(), "double", samples=500)
    assert built.verification.passed
    assert built.package.manifest["references"] == ["yr", "yr_dot", "yr_ddot"]
    assert "r[2] = yr_ddot" in built.package.files["track.h"]
