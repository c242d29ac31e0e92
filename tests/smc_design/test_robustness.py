"""Robustness studies: the [uncertainty] table, per-sample reproducibility, certificates,
worst cases that reproduce, Ctrl-C, the robust command (issue 14)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest

import smc_design
from smc_design.cli import main
from smc_design.core.errors import DesignError
from smc_design.output.files import OutputFolder
from smc_design.output.toml_writer import toml_document
from smc_design.schema.design import tomllib
from smc_design.studies.certificates import (
    clopper_pearson,
    failure_upper_bound,
    risk_measure,
    zero_failure_samples,
)
from smc_design.studies.robustness import SampleRunner, robustness, sample_document

pytestmark = pytest.mark.slow

# a double integrator under an actuator limit, a disturbance and noise: the further e1(0) is
# from 0, the later it settles, so whether it settles by the horizon depends on e1(0)
LIMITED = {
    "name": "limited_double_integrator",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "references": [],
        "dynamics": ["e2", "gain*u"],
    },
    "parameters": {"c": 2.0, "k": 3.0, "gain": 1.0},
    "surfaces": [{"expr": "c*e1 + e2", "reaching": {"law": "constant", "k": "k"}}],
    "smoothing": {"kind": "tanh", "epsilon": 20.0},
    "plant": {"parameters": {"gain": 1.0}},
    "scenario": {
        "duration": 6.0,
        "dt": 0.002,
        "initial_state": [0.5, 0.0],
        "limits": {"u": [-2.0, 2.0]},
        "disturbance": {"u": "0.3*sin(3*t)"},
    },
    "uncertainty": {
        "samples": 40,
        "horizon": 3.5,
        "initial": {"e1": {"uniform": [-3.0, 3.0]}, "e2": {"normal": [0, 0.3]}},
        "plant": {"gain": {"uniform": [0.7, 1.3]}},
        "disturbance": {"u": {"uniform": [0.0, 1.0]}},
        "noise": {"e1": 0.0005, "e2": {"uniform": [0.0, 0.002]}},
        "sample_time": {"uniform": [0.002, 0.01]},
    },
}


def limited(**changes) -> dict:
    document = json.loads(json.dumps(LIMITED))
    for key, value in changes.items():
        document["uncertainty"][key] = value
    return document


@pytest.fixture(scope="module")
def study():
    return robustness(smc_design.load_design(limited()), samples=40, seed=3)


def builtin(name: str) -> dict:
    text = (resources.files("smc_design") / "designs" / f"{name}.toml").read_text()
    return tomllib.loads(text)


# -- the table ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "field", "words"),
    [
        ({"spread": 1}, "uncertainty.spread", "unknown key"),
        ({"initial": {"q": 1.0}}, "uncertainty.initial.q", "unknown plant state"),
        ({"plant": {"c": {"uniform": [1, 2]}}}, "uncertainty.plant.c", "unknown parameter"),
        ({"noise": {"x": 0.1}}, "uncertainty.noise.x", "unknown error state"),
        ({"disturbance": {"v": {"uniform": [0, 1]}}}, "uncertainty.disturbance.v", "unknown"),
        ({"plant": {"gain": {"uniform": [2, 1]}}}, "uncertainty.plant.gain.uniform", "lower 2"),
        ({"plant": {"gain": {"normal": [1, -0.1]}}}, "uncertainty.plant.gain.normal", "negative"),
        ({"plant": {"gain": {"normal": [1, 0.1], "within": [2, 1]}}}, "within", "lower 2"),
        ({"plant": {"gain": {"uniform": [1, 2], "within": [1, 2]}}}, "within", "only a normal"),
        ({"plant": {"gain": {"uniform": [1, 2], "normal": [1, 1]}}}, "gain", "expected one of"),
        ({"plant": {"gain": {"beta": [1, 2]}}}, "gain.beta", "unknown key"),
        ({"plant": {"gain": {"uniform": [1, "x"]}}}, "uniform[1]", ""),
        ({"noise": {"e1": -0.1}}, "uncertainty.noise.e1", "can fall below 0"),
        ({"noise": {"e1": {"normal": [0.01, 0.01]}}}, "uncertainty.noise.e1", "below 0"),
        ({"sample_time": {"uniform": [0.001, 0.01]}}, "uncertainty.sample_time", "below dt"),
        ({"sample_time": {"uniform": [0.0, 0.01]}}, "uncertainty.sample_time", "below dt"),
        ({"sample_time": {"normal": [0.005, 0.001]}}, "uncertainty.sample_time", "below dt"),
        ({"sample_time": {"uniform": [0.002, 7.0]}}, "uncertainty.sample_time", "duration"),
        ({"sample_time": {"uniform": [0.002, 1.0]}}, "uncertainty.sample_time", "at most 64"),
        ({"samples": 0}, "uncertainty.samples", ">= 1"),
        ({"samples": 2.5}, "uncertainty.samples", "integer"),
        ({"seed": -1}, "uncertainty.seed", ">= 0"),
        ({"horizon": 0}, "uncertainty.horizon", "must be > 0"),
        ({"initial": [1, 2]}, "uncertainty.initial", "expected a table"),
    ],
)
def test_bad_uncertainty_is_refused_naming_the_field(changes, field, words):
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(limited(**changes))
    message = str(caught.value)
    assert field in message and words in message and "\n" not in message


def test_bad_uncertainty_is_one_line_on_the_command_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    document = limited(plant={"gain": {"uniform": [2, 1]}})
    path.write_text(toml_document(document))
    assert main(["robust", str(path), "--samples", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "uncertainty.plant.gain.uniform: lower 2 > upper 1" in err[0]


def test_a_horizon_beyond_the_run_is_refused_by_a_study():
    document = limited(horizon=7.0)
    design = smc_design.load_design(document)  # it loads: only a study reads the horizon
    with pytest.raises(DesignError, match=r"^uncertainty.horizon: 7 s is beyond .* 6 s$"):
        robustness(design, samples=2)


def test_a_design_without_the_table_is_refused():
    document = limited()
    del document["uncertainty"]
    with pytest.raises(DesignError, match="missing: a robustness study needs an"):
        robustness(smc_design.load_design(document), samples=2)


@pytest.mark.parametrize(
    ("arguments", "field"),
    [
        ({"samples": 0}, "samples"),
        ({"samples": True}, "samples"),
        ({"seed": -2}, "seed"),
        ({"risk": 1.5}, "risk"),
        ({"risk": 0.0}, "risk"),
        ({"confidence": 1.0}, "confidence"),
        ({"risk": 0.1, "samples": 10}, "samples"),
        ({"chunk": 0}, "chunk"),
        ({"samples": 100_001}, "samples"),
        ({"risk": 1e-7, "confidence": 0.99}, "risk"),
    ],
)
def test_bad_arguments_name_the_parameter(arguments, field):
    with pytest.raises(DesignError) as caught:
        robustness(smc_design.load_design(limited()), **arguments)
    assert caught.value.field == field


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--samples", "0"], "--samples: expected an integer >= 1"),
        (["--risk", "2"], "--risk: must be in (0, 1)"),
        (["--confidence", "0"], "--confidence: must be in (0, 1)"),
        (["--samples", "3", "--risk", "0.1"], "not allowed with argument"),
        (["--worst", "-1", "--samples", "2", "--out", "OUT"], "--worst: expected an integer"),
    ],
)
def test_bad_options_are_one_line(flags, words, tmp_path, capsys):
    flags = [str(tmp_path / "o") if f == "OUT" else f for f in flags]
    assert main(["robust", "paper_nsmc", *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


# -- draws ----------------------------------------------------------------------------------


def test_distributions_draw_what_they_say():
    document = limited(
        samples=1,
        initial={"e1": {"uniform": [-1.0, 2.0]}, "e2": {"normal": [0.5, 0.2]}},
        plant={"gain": {"normal": [1.0, 0.5], "within": [0.9, 1.0]}},
    )
    u = smc_design.load_design(document).uncertainty
    values = u.draw(seed=11, indices=range(20_000)).values
    e1, e2, gain = (values[:, u.names.index(n)] for n in ("initial.e1", "initial.e2", "plant.gain"))
    assert e1.min() >= -1.0 and e1.max() <= 2.0 and abs(e1.mean() - 0.5) < 0.03
    assert abs(e2.mean() - 0.5) < 0.01 and abs(e2.std() - 0.2) < 0.01
    assert gain.min() >= 0.9 and gain.max() <= 1.0
    # a normal of std 0.5 cut to [0.9, 1.0]: nearly uniform, slightly heavier towards the mean
    assert 0.9495 < gain.mean() < 0.952
    times = values[:, u.names.index("sample_time")]
    steps = times / 0.002
    assert np.allclose(steps, np.round(steps), atol=1e-9) and set(np.round(steps)) == {
        1,
        2,
        3,
        4,
        5,
    }


def test_a_sample_draws_the_same_values_whatever_else_is_drawn():
    u = smc_design.load_design(limited()).uncertainty
    together = u.draw(seed=5, indices=range(10))
    for index in (0, 7, 9):
        alone = u.draw(seed=5, indices=[index])
        assert np.array_equal(alone.values[0], together.values[index])
        assert alone.noise_seeds[0] == together.noise_seeds[index]
    assert not np.array_equal(u.draw(seed=6, indices=[0]).values, together.values[:1])


def test_results_do_not_depend_on_the_chunks(study):
    design = smc_design.load_design(limited())
    for chunk in (1, 7):
        other = robustness(design, samples=40, seed=3, chunk=chunk)
        for name in study.metrics:
            assert np.array_equal(other.metrics[name], study.metrics[name], equal_nan=True)
        assert np.array_equal(other.envelope, study.envelope, equal_nan=True)
        assert np.array_equal(other.values, study.values)


def test_the_cmake_free_folded_runner_agrees_with_the_native_one(study):
    design = smc_design.load_design(limited())
    folded = SampleRunner(design, compiled=False).run(3, range(8))
    for name in ("convergence_time", "max_error", "itae"):
        np.testing.assert_allclose(folded[name], study.metrics[name][:8], rtol=1e-9, atol=1e-12)


# -- what a study finds ---------------------------------------------------------------------


def test_every_sample_is_what_its_design_file_simulates(study):
    """The per-sample metrics are those of an ordinary simulation of the sample's design file
    (initial state, plant gain, disturbance scale, noise seed and level, sample time)."""
    assert 0 < study.failures < study.completed  # the study has both outcomes
    for k in range(0, study.completed, 4):
        document = tomllib.loads(study.worst_text(k))
        try:
            result = smc_design.simulate(smc_design.load_design(document))
        except smc_design.SimulationError:
            assert study.diverged[k]
            continue
        assert not study.diverged[k]
        for name in ("max_error", "itae", "effort", "chattering"):
            assert result.metrics[name] == pytest.approx(study.metrics[name][k], rel=1e-9)
        settle = result.metrics["convergence_time"]
        if settle is None:
            assert math.isnan(study.metrics["convergence_time"][k])
        else:
            assert settle == pytest.approx(study.metrics["convergence_time"][k], abs=1e-12)
            at = np.searchsorted(result.t, study.time - 1e-9)
            error = np.abs(result.states[at, :]).max(axis=1)
            np.testing.assert_allclose(study.envelope[k], error, rtol=1e-9, atol=1e-12)


def test_failures_follow_the_initial_error(study):
    e1 = study.values[:, study.names.index("initial.e1")]
    assert study.converged[np.abs(e1) < 1.2].all()
    assert study.converged[np.abs(e1) > 2.2].mean() < 0.25


def test_worst_cases_come_first_and_are_ranked(study):
    order = study.worst(study.completed)
    converged = study.converged[order]
    assert not converged[: study.failures].any() and converged[study.failures :].all()
    settle = study.metrics["convergence_time"][order][study.failures :]
    assert np.all(np.diff(settle) <= 0)


def test_certificate_numbers():
    assert zero_failure_samples(0.01, 0.99) == 459
    assert zero_failure_samples(0.01, 0.95) == 299
    assert zero_failure_samples(0.5, 0.5) == 1
    # zero failures: the one-sided bound is 1 - delta^(1/n)
    assert failure_upper_bound(0, 459, 0.99) == pytest.approx(1 - 0.01 ** (1 / 459), rel=1e-9)
    assert failure_upper_bound(0, 459, 0.99) <= 0.01 < failure_upper_bound(0, 458, 0.99)
    low, high = clopper_pearson(7, 10, 0.95)  # the textbook interval
    assert (round(low, 4), round(high, 4)) == (0.3475, 0.9333)
    assert clopper_pearson(0, 20)[0] == 0.0 and clopper_pearson(20, 20)[1] == 1.0
    costs = np.arange(1.0, 101.0)
    assert risk_measure(costs, "cvar90") == pytest.approx(95.5)
    assert risk_measure(costs, "mean") == pytest.approx(50.5)


def test_risk_mode_runs_the_zero_failure_count_and_certifies():
    document = limited(initial={"e1": {"uniform": [-0.5, 0.5]}})
    result = robustness(smc_design.load_design(document), risk=0.05, confidence=0.9, seed=1)
    assert result.completed == zero_failure_samples(0.05, 0.9) == 45
    assert result.failures == 0 and result.certified() is True
    summary = result.summary()
    assert summary["certificate"]["certified"] is True
    assert summary["certificate"]["failure_upper_bound"] <= 0.05


def test_failures_refuse_the_certificate(study):
    result = robustness(smc_design.load_design(limited()), risk=0.05, confidence=0.9, seed=3)
    assert result.failures > 0 and result.certified() is False


def test_diverged_samples_have_no_metrics():
    document = limited(plant={"gain": {"uniform": [-3.0, -2.0]}})  # the wrong sign: it runs away
    document["scenario"].pop("limits")
    result = robustness(smc_design.load_design(document), samples=6)
    assert result.diverged.all() and result.failures == 6
    assert np.isnan(result.metrics["max_error"]).all()
    assert result.summary()["quantiles"]["max_error"]["q50"] is None


# -- interruption ---------------------------------------------------------------------------


def test_ctrl_c_keeps_the_chunks_that_finished():
    pressed = []

    def progress(done: int, total: int) -> None:
        if not pressed:  # the first chunk is in: press Ctrl-C
            pressed.append(done)
            os.kill(os.getpid(), signal.SIGINT)

    design = smc_design.load_design(limited())
    result = robustness(design, samples=40, seed=3, chunk=10, progress=progress)
    assert result.interrupted and result.completed == 10 and result.asked == 40
    assert result.summary()["interrupted"] is True


def test_ctrl_c_on_the_command_line_writes_what_finished(tmp_path):
    out = tmp_path / "out"
    process = subprocess.Popen(
        [sys.executable, "-m", "smc_design", "robust", "paper_nsmc", "--samples", "5000",
         "--out", str(out)],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    assert process.stderr is not None
    for line in iter(process.stderr.readline, ""):
        if "samples" in line:  # the first progress line: a chunk has finished
            process.send_signal(signal.SIGINT)
            break
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 130, stderr
    assert "interrupted: kept the" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and 0 < summary["completed"] < 5000


# -- the command and its files --------------------------------------------------------------


def test_robust_writes_summary_samples_figures_and_worst_cases(tmp_path, capsys):
    out = tmp_path / "study"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["robust", "paper_nsmc", "--samples", "30", "--out", str(out), "--worst", "3"]) == 0
    printed = capsys.readouterr().out
    assert "converged" in printed and "Clopper-Pearson" in printed
    assert (out / "notes.txt").read_text() == "mine"
    for name in ("summary.json", "samples.csv", "envelope.png", "convergence_cdf.png"):
        assert (out / name).stat().st_size > 0
    worst = sorted((out / "worst").glob("*.toml"))
    assert [p.name for p in worst] == ["worst_01.toml", "worst_02.toml", "worst_03.toml"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"] == 30 and len(summary["worst"]) == 3
    rows = (out / "samples.csv").read_text().splitlines()
    assert len(rows) == 31 and rows[0].startswith("sample,initial.x")
    # again into the same folder: the toolkit replaces its own files, nothing else
    assert main(["robust", "paper_nsmc", "--samples", "30", "--out", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["completed"] == 30 and (out / "notes.txt").exists()


def test_robust_does_not_replace_a_users_file(tmp_path, capsys):
    (tmp_path / "summary.json").write_text("{}")
    assert main(["robust", "paper_nsmc", "--samples", "3", "--out", str(tmp_path)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "summary.json").read_text() == "{}"


def test_worst_case_files_of_the_paper_design_reproduce(tmp_path):
    result = robustness("paper_nsmc", samples=60, seed=2)
    files = result.write(OutputFolder(tmp_path), worst=2)
    assert len(files) == 7
    k = result.worst(1)[0]
    path = tmp_path / "worst" / "worst_01.toml"
    assert f"Sample {int(result.indices[k])}" in path.read_text()
    if result.diverged[k]:
        with pytest.raises(smc_design.SimulationError):
            smc_design.simulate(str(path))
    else:
        again = smc_design.simulate(str(path))
        assert again.metrics["max_error"] == pytest.approx(result.metrics["max_error"][k])


@pytest.mark.parametrize("name", ["paper_nsmc", "paper_bsmc", "paper_pid"])
def test_paper_designs_carry_an_uncertainty_table(name):
    design = smc_design.load_design(name)
    assert {"plant.k_v", "plant.k_omega", "initial.theta"} <= set(design.uncertainty.names)
    result = robustness(design, samples=8, seed=0)
    assert result.completed == 8 and 0.0 <= result.probability()[0] <= 1.0


# -- robust tuning --------------------------------------------------------------------------


def robust_tuning(**robust) -> dict:
    document = limited()
    document["tuning"] = {
        "parameters": {"c": [0.5, 4.0], "k": [1.0, 6.0]},
        "weights": {"itae": 1.0, "convergence_time": 1.0},
        "robust": {"samples": 6, "risk": "cvar90", **robust},
    }
    return document


def test_robust_tuning_minimizes_the_risk_over_fixed_samples(tmp_path):
    from smc_design.studies.tuning import tune, write_tuned_design

    source = tmp_path / "design.toml"
    source.write_text(toml_document(robust_tuning()))
    design = smc_design.load_design(str(source))
    result = tune(design, generations=2, seed=4)
    assert result.robust["samples"] == 6 and result.robust["risk"] == "cvar90"
    assert result.objective_after <= result.objective_before
    assert result.robust["after"]["risk"] == pytest.approx(result.objective_after)
    # the objective of the design's gains, recomputed by simulating each tuning sample's own
    # design file (the tuning stream: not the samples a study with this seed meets)
    u = design.uncertainty
    draws = u.draw(4, range(6), stream="tuning")
    assert not np.array_equal(draws.values, u.draw(4, range(6)).values)
    costs = []
    for values, seed in zip(draws.values, draws.noise_seeds):
        document = sample_document(design, u.names, values, int(seed))
        try:
            m = smc_design.simulate(smc_design.load_design(document)).metrics
        except smc_design.SimulationError:
            costs.append(1e3)
            continue
        settle = 6.0 if m["convergence_time"] is None else m["convergence_time"]
        # the weights given, and the default ones of effort and chattering
        costs.append(m["itae"] + settle + 1e-3 * m["effort"] + 1e-2 * m["chattering"])
    expected = risk_measure(np.array(costs), "cvar90")
    assert result.objective_before == pytest.approx(expected, rel=1e-9)
    path = write_tuned_design(design, result, tmp_path / "tuned.toml")
    text = path.read_text()
    assert "# Robust: minimized the cvar90 of the cost over 6 [uncertainty] samples" in text
    assert "#   tuned nominally  converged" in text and "#   tuned robustly " in text
    again = smc_design.load_design(str(path))
    assert again.parameters["c"] == result.parameters_after["c"]


@pytest.mark.parametrize(
    ("robust", "method", "words"),
    [
        ({"risk": "worst"}, "differential_evolution", "tuning.robust.risk: unknown risk measure"),
        ({"samples": 0}, "differential_evolution", "tuning.robust.samples: expected an integer"),
        ({"samples": 5000}, "differential_evolution", "at most 1000"),
        ({"spread": 1}, "differential_evolution", "tuning.robust.spread: unknown key"),
        ({}, "ipopt", "tuning.robust: robust tuning evaluates many samples"),
    ],
)
def test_bad_robust_tuning_is_refused(robust, method, words):
    from smc_design.studies.tuning import tune

    with pytest.raises(DesignError) as caught:
        tune(smc_design.load_design(robust_tuning(**robust)), method=method, generations=1)
    assert words in str(caught.value)


def test_robust_tuning_needs_the_uncertainty_table():
    from smc_design.studies.tuning import tune

    document = robust_tuning()
    del document["uncertainty"]
    with pytest.raises(DesignError, match=r"^tuning.robust: needs the design's \[uncertainty\]"):
        tune(smc_design.load_design(document), generations=1)


def test_robust_tuning_compares_with_nominal_tuning_on_fresh_samples():
    from smc_design.studies.tuning import robust_comparison_lines, tune

    design = smc_design.load_design(robust_tuning())
    result = tune(design, generations=2, seed=4)
    comparison = result.robust["comparison"]
    assert comparison["samples"] == 200 and comparison["stream"] == "study"
    # the nominal gains are what a nominal tuning with the same search finds
    document = robust_tuning()
    del document["tuning"]["robust"]
    nominal = tune(smc_design.load_design(document), generations=2, seed=4)
    assert comparison["nominal"]["parameters"] == nominal.parameters_after
    # each row's P(converged) is that of an ordinary study of the same fresh samples
    for key, parameters in (("design", {}), ("robust", result.parameters_after)):
        changed = robust_tuning()
        changed["parameters"].update(parameters)
        study = robustness(smc_design.load_design(changed), samples=200, seed=4)
        assert comparison[key]["p_converged"] == pytest.approx(study.converged.mean())
        low, high = study.probability()[1:]
        assert comparison[key]["p_converged_interval"] == pytest.approx([low, high])
    lines = robust_comparison_lines(result)
    assert len(lines) == 4 and "not the tuning's" in lines[0]


# -- what a review found (each failed before its fix) ----------------------------------------


def turtlebot_with(uncertainty: dict) -> dict:
    document = json.loads(json.dumps(smc_design.load_design("turtlebot3_nsmc").document))
    document["uncertainty"] = uncertainty
    return document


@pytest.mark.parametrize(
    ("quantity", "words"),
    [
        ({"c_v": {"normal": [0.05, 200]}}, "can leave the range of the viscous friction"),
        ({"m": {"uniform": [-1.0, 2.0]}}, "the mass must be > 0 kg, got -1"),
        ({"m": {"uniform": [-1e308, 1e308]}}, "cannot be sampled in floating point"),
        ({"m": {"normal": [1, 1e-300], "within": [1.5, 2]}}, "cannot be sampled"),
    ],
)
def test_a_plant_value_must_stay_a_valid_constant(quantity, words):
    with pytest.raises(DesignError) as caught:
        smc_design.load_design(turtlebot_with({"plant": quantity}))
    assert words in str(caught.value) and str(caught.value).startswith("uncertainty.plant.")


def test_too_many_samples_are_refused_when_the_table_is_read():
    with pytest.raises(DesignError, match=r"^uncertainty.samples: .* at most 100000"):
        smc_design.load_design(limited(samples=2**63 - 1))


def test_a_huge_sample_time_grid_is_refused_by_its_count():
    document = limited(sample_time={"uniform": [0.002, 5.0]})
    document["scenario"]["dt"] = 1e-6  # 5 million values: counted, not listed
    with pytest.raises(DesignError, match="takes 4998001 values on the dt grid"):
        smc_design.load_design(document)


def test_a_tiny_risk_is_refused_by_name(capsys):
    assert zero_failure_samples(1e-17, 0.95) == pytest.approx(2.9957e17, rel=1e-4)
    assert main(["robust", "paper_nsmc", "--risk", "1e-17"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("smc-design: error: --risk: certifying")


def test_a_hash_in_an_expression_is_refused():
    document = limited()
    document["scenario"]["disturbance"] = {"u": "0.3*sin(3*t)  # D1"}
    with pytest.raises(DesignError, match=r"scenario.disturbance.u: '#' is not part of"):
        smc_design.load_design(document)


def test_worst_case_files_keep_any_text_toml_can_hold(tmp_path):
    document = limited()
    document["description"] = 'rocket \U0001f680, tab\t, del \x7f, quote " and \\ backslash'
    result = robustness(smc_design.load_design(document), samples=2)
    text = result.worst_text(0)
    assert tomllib.loads(text)["description"] == document["description"]


def test_worst_cases_of_a_cascade_load_from_any_folder(tmp_path, monkeypatch):
    folder = tmp_path / "designs"
    folder.mkdir()
    outer = smc_design.load_design("paper_nsmc").document
    outer = {k: v for k, v in outer.items() if k not in ("tuning", "plant", "uncertainty")}
    (folder / "outer.toml").write_text(toml_document(outer))
    inner = json.loads(json.dumps(smc_design.load_design("turtlebot3_nsmc").document))
    inner["outer"]["design"] = "outer.toml"
    inner["scenario"]["duration"] = 2.0
    inner.pop("tuning", None)
    inner["uncertainty"] = {"plant": {"m": {"uniform": [0.9, 1.1]}}}
    (folder / "inner.toml").write_text(toml_document(inner))
    monkeypatch.chdir(tmp_path)
    result = robustness("designs/inner.toml", samples=2)
    out = tmp_path / "elsewhere"
    out.mkdir()
    (out / "worst.toml").write_text(result.worst_text(0))
    monkeypatch.chdir(out)
    again = smc_design.simulate("worst.toml")
    assert again.metrics["max_error"] == pytest.approx(result.metrics["max_error"][0])


def test_a_tuning_scenario_with_its_own_dt_snaps_the_sample_time_to_it():
    document = limited(sample_time={"uniform": [0.002, 0.004]})
    design = smc_design.load_design(document)
    coarse = design.scenario.replace(dt=0.004)
    with pytest.raises(DesignError, match=r"below dt = 0\.004 s"):
        SampleRunner(design, scenario=coarse)
    fine = design.scenario.replace(dt=0.001)
    runner = SampleRunner(design, scenario=fine)
    times = runner.uncertainty.draw(0, range(50)).column("sample_time", runner.uncertainty.names)
    assert np.allclose(times / 0.001, np.round(times / 0.001)) and times.min() >= 0.002


def test_a_disturbance_scale_needs_a_disturbance_in_the_study():
    document = limited()
    del document["scenario"]["disturbance"]
    design = smc_design.load_design(document)  # loads: a tuning scenario may disturb u
    with pytest.raises(DesignError, match=r"^uncertainty.disturbance.u: the scenario has no"):
        robustness(design, samples=2)


@pytest.mark.parametrize(
    "uncertain",
    [
        {"plant": {"m": 10.0}},  # a fixed value
        {"initial": {"x": {"uniform": [0.3, 0.3]}}},  # no width
        {"initial": {"x": {"normal": [0.3, 0.0]}}},  # no spread
        {"plant": {"m": {"uniform": [2.0, 2.0]}}, "noise": {"x_e": 0}},  # and no noise
    ],
    ids=["fixed", "zero-width", "zero-std", "no-noise"],
)
def test_an_uncertainty_whose_entries_have_no_spread_is_refused(uncertain):
    """An [uncertainty] of fixed values or zero-width distributions certified 459 copies of
    one run as if they were independent samples."""
    from smc_design.studies import robustness

    document = json.loads(json.dumps(smc_design.load_design("turtlebot3_nsmc").document))
    document["uncertainty"] = {"samples": 4, **uncertain}
    with pytest.raises(smc_design.DesignError, match=r"^uncertainty: varies nothing \(its entries"):
        robustness(smc_design.load_design(document), samples=4)


def test_long_noisy_runs_get_smaller_chunks():
    document = limited()
    document["scenario"]["duration"] = 200.0  # 100,001 steps of 2 states: 1.6 MB per sample
    document["uncertainty"]["horizon"] = 100.0
    runner = SampleRunner(smc_design.load_design(document))
    assert runner.chunk_size(250) * runner.bytes_per_sample() <= 128 * 2**20
    assert 1 <= runner.chunk_size(250) < 250


def test_an_uncertainty_that_varies_nothing_is_refused_unless_noise_varies_the_runs():
    """An empty [uncertainty] ran N identical samples and gave a Clopper-Pearson interval as
    if they were independent; with measurement noise each sample is its own run."""
    from smc_design.studies import robustness

    document = json.loads(json.dumps(smc_design.load_design("paper_nsmc").document))
    document["uncertainty"] = {"samples": 4}
    with pytest.raises(smc_design.DesignError, match=r"^uncertainty: varies nothing"):
        robustness(smc_design.load_design(document), samples=4)
    document["scenario"]["noise"] = {"std": {"x_e": 0.001}, "seed": 1}
    study = robustness(smc_design.load_design(document), samples=4, compiled=False)
    assert len(set(study.metrics["itae"].tolist())) == 4


def test_the_worst_folder_is_made_only_when_worst_cases_are_written(tmp_path, capsys):
    """`--worst 0` (and a study stopped before it wrote) left an empty worst/ behind: the
    folder was made by the check before any work."""
    out = tmp_path / "study"
    assert main(["robust", "paper_nsmc", "--samples", "3", "--worst", "0", "--out", str(out)]) == 0
    assert out.is_dir() and not (out / "worst").exists()
    (out / "worst").mkdir()
    (out / "worst" / "worst_01.toml").write_text("# mine\n")
    capsys.readouterr()
    assert main(["robust", "paper_nsmc", "--samples", "3", "--out", str(out)]) == 2
    assert "worst_01.toml exists and smc-design did not write it" in capsys.readouterr().err
    assert (out / "worst" / "worst_01.toml").read_text() == "# mine\n"


def test_a_study_writes_into_a_folder_given_by_its_path(tmp_path):
    """write('folder') raised AttributeError: 'str' object has no attribute 'folder'."""
    from smc_design.studies import robustness

    study = robustness(smc_design.load_design("paper_nsmc"), samples=2, compiled=False)
    files = study.write(str(tmp_path / "study"), worst=1)
    assert (tmp_path / "study" / "summary.json").exists() and len(files) >= 2


def test_a_ctrl_c_after_the_last_sample_keeps_and_writes_the_whole_study(
    tmp_path, monkeypatch, capsys
):
    """A Ctrl-C while the finished study was explained or written had left nothing of 4000
    samples, or a summary naming worst files never written."""
    import os
    import signal
    import sys

    from smc_design.cli import main

    module = sys.modules["smc_design.studies.robustness"]  # (the package exports the function)
    explain = module._explain_divergences

    def pressed_then_explained(*args):  # the event: every sample has finished
        os.kill(os.getpid(), signal.SIGINT)
        return explain(*args)

    monkeypatch.setattr(module, "_explain_divergences", pressed_then_explained)
    out = tmp_path / "out"
    assert main(["robust", "paper_nsmc", "--samples", "40", "--out", str(out), "--json"]) == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] == 40 and summary["interrupted"] is True
    assert all((out / row["file"]).is_file() for row in summary["worst"] if row["file"])
    assert json.loads(capsys.readouterr().out)["completed"] == 40  # one JSON object


def test_a_sample_time_range_within_one_step_varies_nothing():
    """uniform [1, 1.3] ms at dt = 1 ms snaps every draw to 1 ms: ten copies of one run were
    certified as independent samples."""
    document = smc_design.load_design("paper_nsmc").document
    document = {
        **document,
        "uncertainty": {"sample_time": {"uniform": [0.001, 0.0013]}, "horizon": 8.0},
        "scenario": {k: v for k, v in document["scenario"].items() if k != "noise"},
    }
    with pytest.raises(smc_design.DesignError, match="rounds to one multiple of dt"):
        robustness(smc_design.load_design(document), samples=10)
