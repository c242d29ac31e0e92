"""Issue 25, budgets and limits: a tuning budget is kept inside a generation, a robustness
study past the documented work bound is refused before any work, a failing adaptive run
keeps only the samples it reached, and a worst case no design file can hold is not written.
Each test of a fix failed on the code before it; three guard what must not change (a
cvodes failure condition, a one-chunk cvodes run, the replay of a huge but representable
disturbance scale)."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

import smc_design
from smc_design.cli import main
from smc_design.output.toml_writer import toml_document
from smc_design.simulation import loop as loop_module
from smc_design.simulation.loop import ClosedLoop
from smc_design.studies import tuning as tuning_module
from smc_design.studies.robustness import robustness
from smc_design.studies.tuning import tune

# the module (the package's `robustness` is the function of the same name)
robustness_module = importlib.import_module("smc_design.studies.robustness")

# a double integrator under an actuator limit, tuned robustly over 40 samples of its
# [uncertainty]: small runs (501 steps), so one generation (24 candidates) is 960 runs
ROBUST = {
    "name": "robust_budget",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "gain*u"]},
    "parameters": {"c": 2.0, "k": 3.0, "gain": 1.0},
    "surfaces": [{"expr": "c*e1 + e2", "reaching": {"law": "constant", "k": "k"}}],
    "smoothing": {"kind": "tanh", "epsilon": 20.0},
    "plant": {"parameters": {"gain": 1.0}},
    "scenario": {
        "duration": 1.0,
        "dt": 0.002,
        "initial_state": [0.5, 0.0],
        "limits": {"u": [-2.0, 2.0]},
    },
    "uncertainty": {
        "initial": {"e1": {"uniform": [-1.0, 1.0]}},
        "plant": {"gain": {"uniform": [0.7, 1.3]}},
    },
    "tuning": {
        "parameters": {"c": [0.5, 4.0], "k": [1.0, 6.0]},
        "robust": {"samples": 40, "risk": "cvar90"},
    },
}
SAMPLES = ROBUST["tuning"]["robust"]["samples"]


# -- 1a: the budget of robust tuning is kept --------------------------------------------------


def test_a_tiny_budget_ends_robust_tuning_after_the_first_evaluation():
    """Before: the first generation (960 runs), a nominal tuning and the comparison ran,
    whatever the budget (a robustness-sized objective ran past 120 s with --budget 5)."""
    result = tune(smc_design.load_design(ROBUST), budget=1e-9, seed=0)
    assert result.budget_ended and not result.interrupted
    assert result.generations == 0
    assert result.evaluations == SAMPLES  # the design's own gains, evaluated once
    assert result.parameters_after == result.parameters_before
    assert result.objective_after == result.objective_before
    assert result.robust["comparison"] is None  # no generation: nothing to compare


class _Ticking:
    """A clock that advances one second each time the budget is read."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 1.0
        return self.now


def test_the_budget_is_checked_inside_a_generation_and_keeps_its_best(monkeypatch):
    """With one candidate per group, a budget of a few clock readings ends the first
    generation after a few candidates; the best of those is kept."""
    monkeypatch.setattr(tuning_module, "_clock", _Ticking())
    monkeypatch.setattr(tuning_module, "GROUP_STEPS", 1)  # one candidate per group
    result = tune(smc_design.load_design(ROBUST), budget=8.0, seed=0)
    assert result.budget_ended and result.generations == 0
    candidates = result.evaluations // SAMPLES - 1  # after the design's own evaluation
    assert 1 <= candidates < 24  # some of the first generation, not all of it
    assert result.objective_after <= result.objective_before


def test_without_a_deadline_the_objective_is_the_same_evaluated_in_groups(monkeypatch):
    """Splitting a generation into groups (to check the budget between them) changes no
    number: each run is on its own."""
    from smc_design.studies.tuning import _Objective, tuning_spec

    design = smc_design.load_design(ROBUST)
    spec = tuning_spec(design)
    objective = _Objective(design, spec, seed=0)
    x = np.array([[1.0, 2.0], [3.0, 5.0], [0.7, 1.5], [2.5, 4.0]])
    whole = objective(x)
    objective.deadline = np.inf
    monkeypatch.setattr(tuning_module, "GROUP_STEPS", 1)
    assert np.array_equal(objective(x), whole)


def test_tune_says_the_budget_ended_the_search(tmp_path, capsys):
    source = tmp_path / "design.toml"
    source.write_text(toml_document(ROBUST))
    out = tmp_path / "tuned.toml"
    assert main(["tune", str(source), "--budget", "1e-9", "--out", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["budget_ended"] is True and payload["generations"] == 0
    assert payload["evaluations"] == SAMPLES
    assert main(["tune", str(source), "--budget", "1e-9", "--out", str(out), "--force"]) == 0
    text = capsys.readouterr().out
    assert "the 1e-09 s budget ended the search after 0 generations" in text


# -- 1b: a study past the work bound is refused before any work -------------------------------

LONG = {
    "name": "long_runs",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u"]},
    "parameters": {"c": 2.0, "k": 3.0},
    "surfaces": [{"expr": "c*e1 + e2", "reaching": {"law": "constant", "k": "k"}}],
    "smoothing": {"kind": "tanh", "epsilon": 20.0},
    "scenario": {"duration": 10_000.0, "dt": 0.001, "initial_state": [0.5, 0.0]},  # 10^7 steps
    "uncertainty": {"samples": 100_000, "initial": {"e1": {"uniform": [-1.0, 1.0]}}},
}


@pytest.fixture
def no_runs(monkeypatch):
    """A study that starts its samples fails at once (the code before the fix started them
    and never finished)."""

    def refuse(*args, **kwargs):
        raise AssertionError("the study started its samples")

    monkeypatch.setattr(robustness_module, "_run_local", refuse)


@pytest.mark.parametrize(
    ("arguments", "field", "words"),
    [
        ({"samples": 100_000}, "samples", "100000 samples of 10000000 steps"),
        ({}, "uncertainty.samples", "100000 samples of 10000000 steps"),
        ({"risk": 1e-4}, "risk", "29956 samples of 10000000 steps"),
    ],
)
def test_a_study_past_the_work_bound_is_refused_before_any_work(no_runs, arguments, field, words):
    with pytest.raises(smc_design.DesignError) as caught:
        robustness(smc_design.load_design(LONG), **arguments)
    assert caught.value.field == field
    bound = robustness_module.MAX_STUDY_STEPS  # 10^9
    assert words in str(caught.value) and f"at most {bound:.0e}" in str(caught.value)


def test_the_command_line_refuses_the_study_in_one_line(no_runs, tmp_path, capsys):
    source = tmp_path / "long.toml"
    source.write_text(toml_document(LONG))
    assert main(["robust", str(source), "--samples", "100000", "--json"]) == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out)["error"]["exit"] == 2  # --json: the error is stdout's object
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("smc-design: error: --samples: 100000 samples")
    assert "at most 1e+09 closed-loop steps per study" in lines[0]


def test_the_default_study_at_the_sample_limit_is_within_the_bound():
    design = smc_design.load_design("paper_nsmc")  # 10 s at dt = 1 ms: 10^4 steps
    robustness_module.check_study_size(design, samples=100_000)
    with pytest.raises(smc_design.DesignError, match=r"^samples: 100001 samples: at most"):
        robustness_module.check_study_size(design, samples=100_001)


# -- 1c: a failing adaptive run keeps only what it reached ------------------------------------

# e1'' = e1^3: escapes to infinity at t = 0.85 s, long before the end of a 200 s run
ESCAPING = {
    "name": "escaping",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "e1**3 + u"]},
    "parameters": {"k": 0.5},
    "law": {"u": "-k*e1"},
    "scenario": {
        "duration": 200.0,
        "dt": 0.001,
        "initial_state": [2.0, 1.0],
        "integrator": "cvodes",
    },
}


def test_a_failing_cvodes_run_keeps_only_the_samples_it_reached():
    """Before: the whole grid of 200,001 samples was kept (NaN after the failure): 4.6 GB
    for the longest run the 2 GB cap allowed."""
    loop = ClosedLoop.of(smc_design.load_design(ESCAPING))
    states, record = loop.run()
    reached = np.flatnonzero(np.isfinite(states).all(axis=0))
    assert states.shape[1] == record.shape[1] == reached[-1] + 2  # one NaN sample after
    assert states.shape[1] < 1000 and np.isnan(states[:, -1]).all()
    assert states.nbytes + record.nbytes < 100_000
    with pytest.raises(smc_design.SimulationError, match=r"escaping diverged at t = 0\.8"):
        smc_design.simulate(smc_design.load_design(ESCAPING))


def test_a_failure_condition_of_a_cvodes_run_is_found_in_what_it_kept():
    document = json.loads(json.dumps(ESCAPING))
    document["scenario"]["fail_when"] = "e1 > 5"
    with pytest.raises(smc_design.SimulationError, match=r"failed at t = 0\.\d+ s: e1 > 5"):
        smc_design.simulate(smc_design.load_design(document))


PENDULUM = {
    "name": "pendulum",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "-9.81*sin(e1) + u"]},
    "parameters": {"k": 2.0},
    "law": {"u": "-k*e1 - e2"},
    "scenario": {
        "duration": 3.0,
        "dt": 0.001,
        "initial_state": [1.0, 0.0],
        "integrator": "cvodes",
    },
}


def test_a_run_of_one_chunk_is_the_integrators_single_call():
    """Within one chunk (up to ADAPTIVE_CHUNK samples) the run is exactly the single call
    of CasADi's integrator over the whole grid that it was before."""
    loop = ClosedLoop.of(smc_design.load_design(PENDULUM))
    states, _ = loop.run()
    grid = loop.time_grid()
    whole = loop._adaptive_integrator(grid[1:])(
        x0=loop.initial_state(), p=np.append(loop.law.parameter_vector(), 0.0)
    )
    assert np.array_equal(states[:, 1:], np.asarray(whole["xf"]))


def test_a_run_of_many_chunks_agrees_with_one_to_the_tolerance(monkeypatch):
    design = smc_design.load_design(PENDULUM)
    one, _ = ClosedLoop.of(design).run()
    monkeypatch.setattr(loop_module, "ADAPTIVE_CHUNK", 700)
    loop = ClosedLoop.of(design)
    many, record = loop.run()
    assert many.shape == one.shape and record.shape[1] == one.shape[1]
    assert np.abs(many - one).max() < 1e-6


# -- 3: the worst-case file of a study with a huge disturbance ---------------------------------


def huge(disturbance: str, high: float) -> dict:
    document = json.loads(json.dumps(LONG))
    document["name"] = "huge"
    document["scenario"] = {
        "duration": 1.0,
        "dt": 0.002,
        "initial_state": [0.5, 0.0],
        "disturbance": {"u": disturbance},
    }
    document["uncertainty"] = {"disturbance": {"u": {"uniform": [0.0, high]}}}
    return document


def test_a_huge_disturbance_scale_replays_from_its_file(tmp_path):
    """A factor of up to 1e200 on 0.3 sin(3t): the file loads and diverges as the sample."""
    from smc_design.output.files import OutputFolder

    result = robustness(smc_design.load_design(huge("0.3*sin(3*t)", 1e200)), samples=3)
    result.write(OutputFolder(tmp_path), worst=3)
    for rank, k in enumerate(result.worst(3), 1):
        assert result.diverged[k]
        with pytest.raises(smc_design.SimulationError) as caught:
            smc_design.simulate(str(tmp_path / "worst" / f"worst_{rank:02d}.toml"))
        assert f"diverged at t = {result.bad_time[k]:.4g} s" in str(caught.value)


@pytest.mark.filterwarnings("default::UserWarning")  # the command line prints it
def test_a_sample_no_design_file_can_hold_is_not_written_and_the_study_says_so(tmp_path, capsys):
    """A factor of up to 1e200 on 1e200 sin(3t): the study's loop multiplies the two (and
    overflows), but a design file holds their product, 1e400, which no double holds: the
    loader refuses it. Before, the study wrote the file and said it reproduced the sample."""
    document = huge("1e200*sin(3*t)", 1e200)
    source = tmp_path / "huge.toml"
    source.write_text(toml_document(document))
    out = tmp_path / "out"
    assert main(["robust", str(source), "--samples", "3", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert not (out / "worst").exists() or not list((out / "worst").glob("*.toml"))
    warnings = [li for li in captured.err.splitlines() if li.startswith("smc-design: warning:")]
    assert len(warnings) == 3
    assert "worst/worst_01.toml not written" in warnings[0]
    assert "scenario.disturbance.u: constant" in warnings[0]
    summary = json.loads((out / "summary.json").read_text())
    for row in summary["worst"]:
        assert row["file"] is None and "not a finite real number" in row["not_written"]
    assert "worst_01.toml" not in captured.out
