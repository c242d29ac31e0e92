"""The Python API keeps its documented contract on the arguments users pass by mistake or by
habit (a numpy integer, a [scenario] dict, a folder for a CSV): each ends in a DesignError
naming the argument or works, never in another exception or a wrong number."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest

import smc_design
from smc_design import DesignError
from tests import DOUBLE_INTEGRATOR_MODEL

PENDULUM = {
    "name": "pend",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "dynamics": ["e2", "g/l*sin(e1) - c*e2 + u/(m*l**2)"],
    },
    "parameters": {"g": 9.81, "l": 0.5, "m": 0.2, "c": 0.1, "lam": 4.0, "k": 3.0, "q": 8.0},
    "surfaces": [{"expr": "e2 + lam*e1", "reaching": {"law": "exponential", "k": "k", "q": "q"}}],
    "scenario": {"duration": 0.5, "dt": 0.001, "initial_state": [0.3, 0.0]},
}


@pytest.mark.parametrize(("k1", "k2"), [(-3.0, 6.0), (3.0, -6.0), (0.0, 6.0), (math.nan, 6.0)])
def test_a_reaching_time_of_gains_that_do_not_converge_is_infinite(k1, k2):
    """It was -0.86 s, -7e59 s or a ZeroDivisionError; the bounds beside it were inf."""
    from analysis.reaching_time import (
        generalized_super_twisting_reaching_time,
        super_twisting_reaching_time,
    )

    assert super_twisting_reaching_time(k1, k2, 1.0) == math.inf
    assert generalized_super_twisting_reaching_time(k1, k2, 0.5, 1.0) == math.inf


def test_a_result_csv_on_a_folder_or_in_a_missing_one_names_the_path(tmp_path):
    result = smc_design.simulate(smc_design.load_design(PENDULUM))
    for target in (tmp_path, tmp_path / "missing" / "run.csv"):
        with pytest.raises(DesignError) as caught:
            result.to_csv(target)
        assert caught.value.field == "path"
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no temporary left


@pytest.mark.parametrize("scenario", [{"duration": 1.0}, "fast", 3])
def test_simulate_refuses_a_scenario_that_is_not_one(scenario):
    with pytest.raises(DesignError, match="expected a Scenario") as caught:
        smc_design.simulate(smc_design.load_design(PENDULUM), scenario=scenario)
    assert caught.value.field == "scenario"


def test_an_estimate_of_a_state_that_is_not_estimated_names_it():
    result = smc_design.simulate("pendulum_levant")
    assert result.estimate("e2").shape == result.t.shape
    with pytest.raises(DesignError, match="not an estimated state") as caught:
        result.estimate("e1")
    assert caught.value.field == "name"


def test_law_values_beyond_a_double_or_not_numbers_name_the_argument():
    law = smc_design.load_design(PENDULUM).derive()
    with pytest.raises(DesignError) as caught:
        law.evaluate({"e1": 10**400, "e2": 0.0})
    assert caught.value.field == "values.e1"
    with pytest.raises(DesignError) as caught:
        law.vectorized()([["a", "b"]])
    assert caught.value.field == "x"


def test_surface_rates_and_singular_factors_take_what_a_design_gives():
    from smc_design.synthesis import singular_factors, surface_rates

    design = smc_design.load_design(PENDULUM)
    rates = surface_rates(design.model, design.surfaces)
    assert rates.decoupling_matrix.shape == (1, 1)
    e1 = design.model.states[0]
    for signals in (design.model.states, list(design.model.states), set(design.model.states)):
        assert singular_factors(e1 * (1 + e1**2), signals) == (e1,)
    with pytest.raises(DesignError) as caught:
        surface_rates(design.model, ["e1"])
    assert caught.value.field == "surfaces[0]"


def test_a_plant_system_without_the_parameters_its_rates_use_names_them():
    from smc_design.synthesis import plant_iosystem

    design = smc_design.load_design(PENDULUM)
    assert plant_iosystem(design.plant, parameters=design.parameters).nstates == 2
    with pytest.raises(DesignError, match="design parameter") as caught:
        plant_iosystem(design.plant)
    assert caught.value.field == "parameters"


def test_a_batch_takes_one_dict_for_every_run_and_refuses_a_nan_entry():
    design = smc_design.load_design(PENDULUM)
    scenarios = [design.scenario, design.scenario.replace(initial_state=(0.1, 0.0))]
    batch = smc_design.simulate_batch(design, scenarios, {"k": 5.0}, compiled=False)
    alone = smc_design.simulate(design, scenarios[1], {"k": 5.0})
    assert batch.metrics["itae"][1] == pytest.approx(alone.metrics["itae"], rel=1e-12)
    rows = np.tile(design.derive().parameter_vector(), (2, 1))
    rows[1, 5] = np.nan
    with pytest.raises(DesignError, match="k = nan") as caught:
        smc_design.simulate_batch(design, scenarios, rows, compiled=False)
    assert caught.value.field == "parameters[1][5]"


def test_a_loop_parameter_vector_takes_every_name_of_the_loop():
    from smc_design.simulation import ClosedLoop, LoopInputs

    design = smc_design.load_design(PENDULUM)
    loop = ClosedLoop.of(design, inputs=LoopInputs(plant=("m",), disturbance=("u",)))
    vector = loop.parameter_vector({"k": 2.0, "plant.m": 0.3, "disturbance.u": 0.5})
    named = dict(zip(loop.parameter_names, vector))
    assert (named["k"], named["plant.m"], named["disturbance.u"]) == (2.0, 0.3, 0.5)
    with pytest.raises(DesignError, match=r"unknown parameter 'plant\.g'"):
        loop.parameter_vector({"plant.g": 1.0})
    with pytest.raises(DesignError) as caught:
        loop.parameter_vector({"plant.m": math.inf})
    assert caught.value.field == "parameters.plant.m"


def test_designs_laws_and_studies_pickle():
    """Their reaching and smoothing rows held lambdas: a study could not be sent back from a
    user's own process pool."""
    from smc_design.studies import robustness

    design = smc_design.load_design({**PENDULUM, "model": DOUBLE_INTEGRATOR_MODEL})
    for thing in (design, design.derive(), smc_design.load_design("paper_nsmc_sta").derive()):
        again = pickle.loads(pickle.dumps(thing))
        assert type(again) is type(thing)
    study = robustness("paper_nsmc", samples=4, seed=0)
    assert pickle.loads(pickle.dumps(study)).probability() == study.probability()


def test_a_verification_of_a_numpy_sample_count_writes_as_json():
    from codegen import verify

    report = verify(smc_design.load_design(PENDULUM).derive(), "double", samples=np.int64(20))
    assert json.loads(json.dumps(report.to_dict()))["samples"] == 20
    json.dumps(report.figures())


def test_a_pipeline_step_that_returns_no_summary_dict_names_the_step(tmp_path):
    from analysis.report import run_pipeline

    report = run_pipeline(PENDULUM, tmp_path / "out", codegen=lambda design, folder: "done")
    step = {s.name: s for s in report.steps}["codegen"]
    assert not step.ok and "codegen: the step returned str" in step.error


def test_a_full_disk_under_a_csv_is_not_taken_for_a_bad_path(tmp_path, monkeypatch):
    """simulate --out on a full disk said "path: cannot write .simulation.csv.smc-tmp-...",
    exit 2 (bad input), where the folder's own rule says --out: no space left, exit 1."""
    import errno

    result = smc_design.simulate(smc_design.load_design(PENDULUM))

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savetxt", full)
    with pytest.raises(OSError) as caught:
        result.to_csv(tmp_path / "run.csv")
    assert not isinstance(caught.value, DesignError) and caught.value.errno == errno.ENOSPC
