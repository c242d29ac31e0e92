"""Issue 25 (hardening, round 3): what engineers and hostile files found, each with a test
that failed before its fix."""

from __future__ import annotations

import shutil

import pytest

import smc_design
from tests import DOUBLE_INTEGRATOR_MODEL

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


def terminal(expr: str, initial: list[float], duration: float = 2.0) -> dict:
    return {
        "name": "terminal",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"a": 2.0, "beta": 1.0, "w": 0.01},
        "surfaces": [{"expr": expr, "reaching": {"law": "exponential", "k": 1, "q": 2}}],
        "scenario": {"duration": duration, "dt": 0.001, "initial_state": initial},
    }


@pytest.mark.parametrize(
    ("expr", "initial", "zero"),
    [
        ("e2 + a*e1 + beta*sig(e1, 3/5)", [0.0, 0.0], "e1 = 0"),  # fast terminal, at rest
        ("e1 + beta*sig(e2, 5/3)", [0.5, 0.0], "e2 = 0"),  # nonsingular terminal, e2 = 0
    ],
)
def test_a_run_that_starts_on_the_singular_set_says_so(expr, initial, zero):
    """It ended in 'diverged at t = 0 s: u = nan' or a dt hint before."""
    with pytest.raises(smc_design.SimulationError) as caught:
        smc_design.simulate(smc_design.load_design(terminal(expr, initial)))
    message = str(caught.value)
    assert f"the law is singular at the initial state: {zero} is in its singular set" in message
    assert "rsig(x, p, width)" in message and "dt <" not in message and "cvodes" not in message


@pytest.mark.parametrize(
    ("expr", "initial"),
    [("e2 + a*e1 + beta*rsig(e1, 3/5, w)", [0.0, 0.0]), ("e1 + beta*rsig(e2, 5/3, w)", [0.5, 0.0])],
)
def test_the_regularized_sig_keeps_the_law_finite(expr, initial):
    design = smc_design.load_design(terminal(expr, initial, duration=6.0))
    result = smc_design.simulate(design)
    assert result.metrics["convergence_time"] is not None


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_the_c_of_a_regularized_terminal_surface_is_defined_at_zero(tmp_path):
    import numpy as np

    from codegen import generate
    from codegen.build import build
    from codegen.cortex_m4 import host_outputs

    law = smc_design.load_design(terminal("e2 + a*e1 + beta*rsig(e1, 3/5, w)", [0, 0])).derive()
    assert build(law, "float", samples=1000).verification.passed
    points = [(0.0, 0.0), (0.0, 1.0), (1e-30, -1.0), (0.005, 0.3)]
    package = generate(law, "double", vectors=np.array(points))
    for name, text in package.files.items():
        (tmp_path / name).write_text(text)
    outputs = host_outputs(package, tmp_path)
    assert outputs[:, 0].tolist() == [0, 0, 0, 0]  # code 0 where sig's derivative is infinite
    expected = [law.evaluate({"e1": e1, "e2": e2})["u"] for e1, e2 in points]
    assert outputs[:, 1] == pytest.approx(expected, rel=1e-12, abs=1e-12)


FALLING = {
    "name": "falling",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "9.81/0.5*sin(e1) + u"]},
    "parameters": {"k": 0.5},
    "law": {"u": "-k*e1"},  # too weak: the pendulum falls
    "scenario": {
        "duration": 3.0,
        "dt": 0.001,
        "initial_state": [0.3, 0.0],
        "fail_when": "abs(e1) > 0.6",
    },
}


@pytest.mark.parametrize("integrator", ["rk4", "cvodes"])
def test_a_failure_condition_ends_the_run_with_its_reason(integrator):
    document = {**FALLING, "scenario": {**FALLING["scenario"], "integrator": integrator}}
    with pytest.raises(smc_design.SimulationError) as caught:
        smc_design.simulate(smc_design.load_design(document))
    assert str(caught.value) == (
        "simulation of falling failed at t = 0.305 s: abs(e1) > 0.6 ([scenario] fail_when)"
    )


def test_a_batch_counts_a_failed_run_and_tuning_sees_it_infeasible():
    from smc_design.simulation.batch import simulate_batch

    design = smc_design.load_design(FALLING)
    batch = simulate_batch(design, parameters=[{"k": 0.5}, {"k": 40.0}], compiled=False)
    assert batch.diverged.tolist() == [True, False]


@pytest.mark.parametrize(
    ("value", "field"),
    [
        ("e1", "scenario.fail_when"),
        ("abs(q) > 1", "scenario.fail_when"),
        ([], "scenario.fail_when"),
        (["e1 > 1", 3], "scenario.fail_when[1]"),
        ("e1 == 1", "scenario.fail_when"),
    ],
)
def test_a_bad_failure_condition_names_its_field(value, field):
    document = {**FALLING, "scenario": {**FALLING["scenario"], "fail_when": value}}
    with pytest.raises(smc_design.DesignError) as caught:
        smc_design.load_design(document)
    assert caught.value.field == field


def test_progress_under_generations_counts_generations():
    """The bar showed a fraction of the 60 s budget under --generations."""
    from smc_design.studies.tuning import tune

    document = {**FALLING, "tuning": {"parameters": {"k": [20.0, 50.0]}}}
    seen = []
    tune(
        smc_design.load_design(document),
        generations=3,
        seed=1,
        progress=lambda fraction, best, runs: seen.append(fraction),
    )
    assert seen == pytest.approx([1 / 3, 2 / 3, 1.0])


def test_a_tuning_scenario_may_simulate_another_plant():
    """`[tuning] scenarios` with `plant = { parameters = ... }`: that scenario's robot is
    heavier, the others keep the design's (it was refused as an unknown scenario key)."""
    from smc_design.studies.tuning import tuning_spec

    design = smc_design.load_design("turtlebot3_nsmc")
    document = {
        **design.document,
        "tuning": {
            **design.document["tuning"],
            "scenarios": [{}, {"plant": {"parameters": {"m": 1.3}}}],
        },
    }
    spec = tuning_spec(smc_design.load_design(document))
    assert [dict(p.overrides) for p in spec.plants] == [{}, {"m": 1.3}]
    heavier = dict(
        document, tuning={**document["tuning"], "scenarios": [{"plant": {"parameters": {"m": -1}}}]}
    )
    with pytest.raises(smc_design.DesignError) as caught:
        tuning_spec(smc_design.load_design(heavier))
    assert caught.value.field == "tuning.scenarios[0].plant.parameters.m"


def test_a_decoupling_matrix_singular_at_the_start_is_not_told_to_use_rsig():
    """det G = x_e = 0 at the start pose was told to 'regularize the singular term: rsig(x, p,
    width) in place of sig(x, p)' in a design without sig."""
    design = {
        "name": "uni_sing",
        "model": {"builtin": "unicycle"},
        "parameters": {"k": 1.0, "q": 2.0},
        "surfaces": [
            {"expr": "x_e", "reaching": {"law": "exponential", "k": "k", "q": "q"}},
            {"expr": "y_e", "reaching": {"law": "exponential", "k": "k", "q": "q"}},
        ],
        "smoothing": {"kind": "tanh", "epsilon": 20},
        "scenario": {
            "duration": 2.0,
            "dt": 0.001,
            "robot_pose": [0, 0, 0],
            "reference_pose": [0, 1, 0],
            "references": {"v_r": "1", "omega_r": "0"},
        },
    }
    with pytest.raises(smc_design.SimulationError) as caught:
        smc_design.simulate(smc_design.load_design(design))
    message = str(caught.value)
    assert "x_e = 0 is in its singular set" in message
    assert "rsig" not in message and "decoupling matrix G or the model" in message


def test_a_plain_fractional_power_of_a_surface_is_told_to_use_rsig():
    """e1**(1/3) in a surface is singular at e1 = 0 as sig(e1, 1/3) is: the message said
    the set came 'from the decoupling matrix G or the model, not a surface's power'."""
    design = smc_design.load_design(
        {
            "name": "cube_root",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "parameters": {"lam": 2.0},
            "surfaces": [
                {"expr": "e2 + lam*e1**(1/3)", "reaching": {"law": "exponential", "k": 2, "q": 3}}
            ],
            "scenario": {"duration": 0.5, "dt": 0.001, "initial_state": [0.0, 0.0]},
        }
    )
    with pytest.raises(smc_design.SimulationError) as caught:
        smc_design.simulate(design)
    message = str(caught.value)
    assert "singular at the initial state: e1 = 0" in message
    assert "rsig(x, p, width) in place of sig(x, p) or a fractional power x**p" in message
