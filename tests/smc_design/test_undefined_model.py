"""A model that is undefined where the run starts, or where it goes, is named as the model's,
not as a law that blew up or a step that was too large."""

from __future__ import annotations

import pytest

import smc_design
from smc_design.simulation.diagnostics import undefined_model


def log_model(start: float, duration: float = 1.0) -> smc_design.Design:
    """A double integrator whose drift is log(e1 - 1): undefined for e1 <= 1."""
    return smc_design.load_design(
        {
            "name": "log_model",
            "model": {
                "states": ["e1", "e2"],
                "inputs": ["u"],
                "dynamics": ["e2", "log(e1 - 1) + u"],
            },
            "parameters": {"lam": 4.0},
            "surfaces": [
                {"expr": "e2 + lam*e1", "reaching": {"law": "exponential", "k": 3, "q": 8}}
            ],
            "scenario": {"duration": duration, "dt": 0.001, "initial_state": [start, 0.0]},
        }
    )


@pytest.mark.parametrize(("start", "value"), [(1.0, "-inf"), (0.5, "nan")])
def test_a_model_undefined_at_the_initial_state_is_named_with_the_state(start, value):
    words = (
        r"the model is undefined at the initial state \(scenario.initial_state\):"
        rf" model.dynamics\[1\] = u \+ log\(e1 - 1\) is {value} at e1 = {start:g}, e2 = 0"
    )
    with pytest.raises(smc_design.SimulationError, match=words):
        smc_design.simulate(log_model(start))


def test_a_model_defined_at_the_state_is_not_blamed():
    design = log_model(2.0)
    loop = smc_design.ClosedLoop(design.derive(), design.scenario, compiled=False)
    assert undefined_model(loop, loop.initial_state(), 0.0) == ""


def test_an_output_feedback_model_is_evaluated_at_the_true_state_not_the_estimate():
    design = smc_design.load_design("pendulum_levant")
    loop = smc_design.ClosedLoop(design.derive(), design.scenario, compiled=False)
    assert undefined_model(loop, loop.initial_state(), 0.0) == ""


def test_a_reference_undefined_at_the_start_is_named_not_the_initial_state():
    """A reference sqrt(t) has infinite rates at t = 0: the run blamed the model at the
    initial state, where the field at fault is scenario.references.w."""
    design = smc_design.load_design(
        {
            "name": "tracking",
            "model": {
                "states": ["e1", "e2"],
                "inputs": ["u"],
                "references": ["w"],
                "dynamics": ["e2", "u - w_ddot"],
            },
            "parameters": {"lam": 4.0},
            "surfaces": [
                {"expr": "e2 + lam*e1", "reaching": {"law": "exponential", "k": 3, "q": 8}}
            ],
            "scenario": {
                "duration": 1.0,
                "dt": 0.001,
                "initial_state": [0.4, 0.0],
                "references": {"w": "sqrt(t)"},
            },
        }
    )
    words = (
        r"at t = 0 s, where a reference is undefined: .*w_ddot = -?inf \(scenario.references.w\)"
    )
    with pytest.raises(smc_design.SimulationError, match=words):
        smc_design.simulate(design)


def test_a_model_undefined_between_two_samples_is_named_at_the_stage():
    """From e1 = 2 the loop drives e1 through 1, where log(e1 - 1) ends: the samples before
    are finite, and the run only said "diverged at t = 0.294 s: e2 = nan"."""
    words = (
        r"diverged at t = 0.294 s \(e2 = nan\): the model is undefined at a stage of the"
        r" integrator's step from t = 0.293 s: model.dynamics\[1\] = u \+ log\(e1 - 1\) is nan"
        r" at e1 = 0.99\d+, e2 = -3.5\d+"
    )
    with pytest.raises(smc_design.SimulationError, match=words):
        smc_design.simulate(log_model(2.0, duration=3.0))
