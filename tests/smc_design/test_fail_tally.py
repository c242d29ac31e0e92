"""Issue 25: a robustness study tallies its failures by `[scenario] fail_when` condition, apart
from the samples that diverged otherwise and those that did not converge; the per-sample
results are those of the study without the tally. Each test failed before its fix."""

from __future__ import annotations

import json

import numpy as np
import pytest

import smc_design
from smc_design.cli import main
from smc_design.output.files import OutputFolder
from smc_design.output.toml_writer import toml_document
from smc_design.simulation.batch import Batch
from smc_design.studies.robustness import robustness, sample_document

# e1'' = u + q e1^3 with |u| <= 2: a sample far from 0 escapes. Escaping upwards, "e1 > 4"
# (from the start) or "e2 > 3" ends it; downwards it runs away, usually past 1e8 (diverged)
# between two samples, sometimes seen below -1e6 first
ESCAPING = {
    "name": "escaping",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u + q*e1**3"]},
    "parameters": {"c": 2.0, "k": 1.5, "q": 0.2},
    "surfaces": [{"expr": "c*e1 + e2", "reaching": {"law": "constant", "k": "k"}}],
    "smoothing": {"kind": "tanh", "epsilon": 20.0},
    "plant": {"parameters": {"q": 0.2}},
    "scenario": {
        "duration": 3.0,
        "dt": 0.002,
        "initial_state": [0.5, 0.0],
        "limits": {"u": [-2.0, 2.0]},
        "fail_when": ["e1 > 4", "e2 > 3", "e1 < -1e6"],
    },
    "uncertainty": {
        "samples": 40,
        "horizon": 2.5,
        "initial": {"e1": {"uniform": [-3.0, 4.5]}, "e2": {"normal": [0, 0.3]}},
        "plant": {"q": {"uniform": [0.0, 0.5]}},
    },
}
CONDITIONS = ESCAPING["scenario"]["fail_when"]


@pytest.fixture(scope="module")
def design():
    return smc_design.load_design(ESCAPING)


@pytest.fixture(scope="module")
def study(design):
    return robustness(design, samples=40, seed=1)


def replayed(design, result) -> list[str]:
    """What each sample's own design file simulates to: its condition, "diverged", or
    "ran" (to the end)."""
    outcomes = []
    for k in range(result.completed):
        document = sample_document(
            design, result.names, result.values[k], int(result.noise_seeds[k])
        )
        try:
            smc_design.simulate(smc_design.load_design(document))
        except smc_design.SimulationError as exc:
            text = str(exc)
            if "([scenario] fail_when)" in text:
                outcomes.append(text.split(" s: ", 1)[1].removesuffix(" ([scenario] fail_when)"))
            else:
                outcomes.append("diverged")
            continue
        outcomes.append("ran")
    return outcomes


def test_a_study_tallies_its_failures_by_condition(design, study):
    """Before: every stopped sample was only 'diverged'."""
    outcomes = replayed(design, study)
    tally = study.failure_tally()
    assert tally["fail_when"] == {c: outcomes.count(c) for c in CONDITIONS}
    assert tally["diverged"] == outcomes.count("diverged")
    assert tally["not_converged"] == int((~study.converged & ~study.diverged).sum())
    # every kind occurs in this study, and together they are the failures
    assert all(tally["fail_when"].values()) and tally["diverged"] and tally["not_converged"]
    assert sum(tally["fail_when"].values()) + tally["diverged"] + tally["not_converged"] == (
        study.failures
    )
    for k in range(study.completed):
        by = study.failed_by[k]
        assert (CONDITIONS[by] if by >= 0 else None) == (
            outcomes[k] if outcomes[k] in CONDITIONS else None
        )


def test_the_tally_is_in_the_summary_and_the_report(study):
    summary = json.loads(json.dumps(study.summary(), allow_nan=False))
    assert summary["failure_tally"] == study.failure_tally()
    text = study.describe()
    line = next(li for li in text.splitlines() if li.startswith("  failed when"))
    for condition, count in study.failure_tally()["fail_when"].items():
        assert f"{condition}: {count}" in line
    assert f"{study.failure_tally()['diverged']} diverged otherwise" in line


def test_the_tally_is_in_summary_json_and_the_json_output(design, tmp_path, capsys):
    source = tmp_path / "escaping.toml"
    source.write_text(toml_document(ESCAPING))
    out = tmp_path / "out"
    arguments = ["robust", str(source), "--samples", "40", "--seed", "1", "--worst", "2"]
    assert main([*arguments, "--out", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    written = json.loads((out / "summary.json").read_text())
    tally = payload["failure_tally"]
    assert written["failure_tally"] == tally
    assert set(tally["fail_when"]) == set(CONDITIONS)
    assert (
        sum(tally["fail_when"].values()) + tally["diverged"] + tally["not_converged"]
        == (payload["failures"])
    )


def test_the_per_sample_results_are_those_without_the_tally(design, study, monkeypatch):
    """The tally replays the samples that stopped on their own: it changes no per-sample
    number (the same study with the replay turned off gives the same bits)."""

    def untold(self, starts, parameters, noise=None):
        return np.full(len(starts), -1)

    monkeypatch.setattr(Batch, "failure_conditions", untold)
    plain = robustness(design, samples=40, seed=1)
    assert (plain.failed_by == -1).all()
    for name, values in study.metrics.items():
        assert np.array_equal(values, plain.metrics[name], equal_nan=True), name
    assert np.array_equal(study.bad_time, plain.bad_time)
    assert np.array_equal(study.envelope, plain.envelope, equal_nan=True)
    assert np.array_equal(study.values, plain.values)


def test_the_worst_cases_still_replay_with_their_condition(design, study, tmp_path):
    files = study.write(OutputFolder(tmp_path), worst=3)
    assert len([f for f in files if f.suffix == ".toml"]) == 3
    for rank, k in enumerate(study.worst(3), 1):
        assert study.diverged[k]  # stopped samples come first
        path = tmp_path / "worst" / f"worst_{rank:02d}.toml"
        with pytest.raises(smc_design.SimulationError) as caught:
            smc_design.simulate(str(path))
        by = study.failed_by[k]
        if by >= 0:
            assert f": {CONDITIONS[by]} ([scenario] fail_when)" in str(caught.value)
            assert CONDITIONS[by] in study.outcome(k)
        else:
            assert "fail_when" not in str(caught.value)


def test_a_study_without_conditions_tallies_none():
    document = json.loads(json.dumps(ESCAPING))
    del document["scenario"]["fail_when"]
    result = robustness(smc_design.load_design(document), samples=10, seed=1)
    assert result.failure_tally()["fail_when"] == {}
    assert result.failure_tally()["diverged"] == int(result.diverged.sum())
    assert "failed when" not in result.describe()


def test_a_failed_sample_stops_where_its_own_run_says_and_is_called_failed(design, study):
    """A batch put a fail_when stop one dt late (the first sample whose state is not a
    number), and a study's line read 'diverged at t = 0.001 s (simulation of pend failed at
    t = 0 s ...)'. The time is the condition's, and the outcome says failed."""
    failed = [k for k in range(study.completed) if study.failed_by[k] >= 0]
    assert failed
    for k in failed[:5]:
        document = sample_document(design, study.names, study.values[k], int(study.noise_seeds[k]))
        with pytest.raises(smc_design.SimulationError) as caught:
            smc_design.simulate(smc_design.load_design(document))
        alone = float(str(caught.value).split("failed at t = ")[1].split(" s")[0])
        assert study.bad_time[k] == pytest.approx(alone, abs=1e-3 * design.scenario.dt)
        assert study.outcome(k).startswith(f"failed at t = {study.bad_time[k]:.4g} s: ")
    stopped = int(study.diverged.sum())
    line = (
        f"({len(failed)} failed a fail_when condition, {stopped - len(failed)} diverged otherwise)"
    )
    assert line in study.describe()
    assert "max, stopped" not in study.describe() and ", max stopped" in study.describe()


@pytest.mark.parametrize(
    ("condition", "start", "at"),
    [
        ("e1 >= 0.5", 0.5, "0"),  # holds at the start, with equality
        ("e1 > 0.5", 0.5, None),  # does not
        ("t >= 0.25", 0.0, "0.25"),  # on the grid exactly, not a step later
        ("t > 0.25", 0.0, "0.252"),
        ("0.5 <= e1", 0.5, "0"),
    ],
)
def test_a_non_strict_condition_holds_at_equality(condition, start, at):
    """fail_when read >= and <= as > and <: 'e1 >= 0.5' from e1 = 0.5 ran to the end."""
    design = smc_design.load_design(
        {
            **ESCAPING,
            "scenario": {
                "duration": 0.5,
                "dt": 0.002,
                "initial_state": [start, 0.0],
                "fail_when": condition,
            },
        }
    )
    if at is None:
        smc_design.simulate(design)
        return
    with pytest.raises(smc_design.SimulationError, match=rf"failed at t = {at} s: {condition} "):
        smc_design.simulate(design)
    batch = smc_design.simulate_batch(design, parameters=[{}])
    assert batch.diverged[0] and f"at t = {at} s" in batch.messages[0]


def test_a_c_study_cut_short_is_compared_on_the_samples_both_finished(study):
    """A Ctrl-C in the C's study (after the law's had finished) printed 'DIFFERENT verdict
    on 13250 of 13250 samples': the law's failures were counted over all its samples."""
    from smc_design.studies.comparison import ControllerComparison, _restricted

    first = study.indices[:15]
    cut = _restricted(study, first)
    assert cut.completed == 15 and cut.failures < study.failures  # failures were dropped
    comparison = ControllerComparison(law=study, c=cut)
    summary = comparison.summary()
    assert comparison.agree and summary["agree"]
    assert summary["law"]["failures"] == summary["c"]["failures"] == cut.failures
    assert summary["law"]["completed"] == 15
    lines = comparison.describe()
    assert lines[0].startswith(f"  law           failures {cut.failures} (")
    assert "the same verdict on 15 of 15 samples" in lines[1]


def test_a_studys_divergences_say_what_each_samples_own_run_says(design, study):
    """divergences kept only what followed the first '; ' of the sample's own message, which
    dropped the fail_when condition wherever a step-size hint followed it."""
    assert study.divergences
    for sample, reason in study.divergences.items():
        k = int(np.flatnonzero(study.indices == sample)[0])
        assert reason.startswith(("diverged at t = ", "failed at t = ")), reason
        if study.failed_by[k] >= 0:
            assert reason.startswith(f"failed at t = {study.bad_time[k]:.4g} s: ")
            assert CONDITIONS[study.failed_by[k]] in reason
