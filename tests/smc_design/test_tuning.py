"""Gain tuning: it improves the objective on the real closed loop, the file it writes loads and
reproduces its figures, it is reproducible, and a bad [tuning] table is refused by field."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest
import tomllib

import smc_design
from smc_design.cli import main
from smc_design.studies.tuning import (
    SCREENING_POINTS,
    _gradient_objective,
    _Objective,
    _starting_points,
    tune,
    tuned_design_text,
    tuning_spec,
    write_tuned_design,
)

pytestmark = pytest.mark.slow


def nsmc_document() -> dict:
    text = (resources.files("smc_design") / "designs" / "paper_nsmc.toml").read_text()
    return tomllib.loads(text)


def test_tuning_improves_and_the_file_reproduces_the_figures(tmp_path):
    result = tune("paper_nsmc", budget=60, seed=2, generations=2)
    assert result.objective_after < result.objective_before
    assert set(result.parameters_after) == {"k1", "k2", "alpha11", "alpha12", "alpha21", "alpha22"}
    design = smc_design.load_design("paper_nsmc")
    path = tmp_path / "tuned.toml"
    path.write_text(tuned_design_text(design, result))
    tuned = smc_design.load_design(str(path))
    assert tuned.parameters["k1"] == pytest.approx(result.parameters_after["k1"], rel=1e-15)
    assert tuned.scenario.limits["v"] == (-4.0, 4.0)
    simulated = smc_design.simulate(tuned).metrics
    reported = result.metrics_after[0]
    for key in ("convergence_time", "itae", "effort"):
        assert simulated[key] == pytest.approx(reported[key], rel=1e-9)


def test_same_seed_same_generations_same_result():
    a = tune("paper_nsmc", seed=5, generations=1)
    b = tune("paper_nsmc", seed=5, generations=1)
    assert a.parameters_after == b.parameters_after
    assert a.objective_after == b.objective_after


def test_interruption_keeps_the_best_so_far():
    calls = []

    def interrupt(fraction: float, best: float, runs: int) -> None:
        calls.append(best)
        raise KeyboardInterrupt

    result = tune("paper_nsmc", seed=1, progress=interrupt)
    assert result.interrupted and len(calls) == 1
    assert result.objective_after <= result.objective_before


@pytest.mark.parametrize(
    ("tuning", "field"),
    [
        ({}, "tuning.parameters"),
        ({"parameters": {"nope": [1, 2]}}, "tuning.parameters.nope"),
        ({"parameters": {"k1": [5, 1]}}, "tuning.parameters.k1"),
        ({"parameters": {"k1": [0, 10]}}, "tuning.parameters.k1"),
        ({"parameters": {"alpha11": [-1, 10]}}, "tuning.parameters.alpha11"),
        ({"parameters": {"k1": [1, 10]}, "weights": {"speed": 1}}, "tuning.weights.speed"),
        ({"parameters": {"k1": [1, 10]}, "weights": {"itae": -1}}, "tuning.weights.itae"),
        ({"parameters": {"k1": [1, 10]}, "scenarios": [{"dt": 0}]}, "tuning.scenarios[0].dt"),
        ({"parameters": {"k1": [1, 10]}, "method": "x"}, "tuning.method"),
        # a range scipy cannot scale the design's gain into (an internal error), or one whose
        # width overflows (every gain then lay "at its lower bound")
        ({"parameters": {"k1": [1, 1.0000000000000002]}}, "tuning.parameters.k1"),
        ({"parameters": {"alpha11": [-1e308, 1e308]}}, "tuning.parameters.alpha11"),
    ],
)
def test_bad_tuning_tables_name_the_field(tuning, field):
    document = {**nsmc_document(), "tuning": tuning}
    with pytest.raises(smc_design.DesignError) as caught:
        tune(smc_design.load_design(document), budget=1)
    assert str(caught.value).startswith(f"{field}: ")


@pytest.mark.parametrize("budget", [0, -1, float("nan")])
def test_bad_budget_is_refused(budget):
    with pytest.raises(smc_design.DesignError, match=r"^budget: "):
        tune("paper_nsmc", budget=budget)


def test_cli_tune_json(tmp_path, capsys):
    out = tmp_path / "t.toml"
    assert main(["tune", "paper_nsmc", "--out", str(out), "--generations", "1", "--json"]) == 0
    captured = capsys.readouterr()
    payload = json.loads(captured.out)
    for key in (
        "method",
        "objective_before",
        "objective_after",
        "parameters_before",
        "parameters_after",
        "evaluations",
        "wall_s",
    ):
        assert key in payload
    assert captured.err == ""  # silent with --json
    assert smc_design.load_design(str(out)).name == "paper_nsmc"
    assert main(["tune", "paper_pid", "--out", str(tmp_path / "p.toml")]) == 2
    assert not (tmp_path / "p.toml").exists()


def test_gradient_method_improves_the_objective():
    result = tune("paper_nsmc", method="ipopt", budget=8)
    assert result.method == "ipopt"
    assert result.objective_after < 0.8 * result.objective_before
    assert result.evaluations > 0


def short_nsmc() -> smc_design.Design:
    document = nsmc_document()
    document["scenario"] = {**document["scenario"], "duration": 2.0}
    document["tuning"] = {**document["tuning"], "scenarios": document["tuning"]["scenarios"][:1]}
    return smc_design.load_design(document)


def test_gradient_method_is_reproducible_with_a_fixed_number_of_starts():
    a = tune(short_nsmc(), method="ipopt", seed=3, generations=1)
    b = tune(short_nsmc(), method="ipopt", seed=3, generations=1)
    assert a.parameters_after == b.parameters_after
    assert a.objective_after < a.objective_before


def test_gradient_starts_are_ranked_by_the_true_objective():
    design = smc_design.load_design("paper_nsmc")
    spec = tuning_spec(design)
    objective = _Objective(design, spec)
    start = objective.base[objective.index]
    points = _starting_points(objective, start, spec, seed=0)
    low, high = spec.box()
    values = objective(low + (high - low) * np.array(points))
    assert len(points) == SCREENING_POINTS + 1
    assert np.all(np.diff(values) >= 0)
    assert values[0] <= objective(start[None, :])[0]


def test_objective_gradient_is_finite_when_the_robot_starts_on_the_reference():
    # |position| = 0 for the whole run: the ITAE's norm must not give 0/0 in the gradient.
    import casadi

    document = nsmc_document()
    document["scenario"] = {**document["scenario"], "robot_pose": [2, 1, 2], "duration": 0.2}
    document["tuning"] = {**document["tuning"], "scenarios": [{}]}
    design = smc_design.load_design(document)
    spec = tuning_spec(design)
    z, total = _gradient_objective(_Objective(design, spec), spec)
    gradient = casadi.Function("g", [z], [casadi.gradient(total, z)])(0.5)
    assert np.all(np.isfinite(np.asarray(gradient)))


def test_convergence_time_can_be_the_objective():
    document = nsmc_document()
    document["tuning"] = {
        **document["tuning"],
        "weights": {"itae": 0, "effort": 0, "chattering": 0, "convergence_time": 1},
    }
    result = tune(smc_design.load_design(document), seed=0, generations=2)
    times = [m["convergence_time"] for m in result.metrics_after]
    assert result.objective_after == pytest.approx(sum(times) / len(times))
    assert result.objective_after < result.objective_before


@pytest.mark.parametrize("metric", ["convergence_time", "max_error"])
def test_gradient_method_refuses_metrics_without_a_gradient(metric):
    document = nsmc_document()
    document["tuning"] = {**document["tuning"], "weights": {metric: 1}}
    with pytest.raises(smc_design.DesignError, match=rf"^tuning\.weights\.{metric}: "):
        tune(smc_design.load_design(document), method="ipopt", budget=5)


def test_all_zero_weights_are_refused():
    document = nsmc_document()
    document["tuning"] = {
        **document["tuning"],
        "weights": {"itae": 0, "effort": 0, "chattering": 0},
    }
    with pytest.raises(smc_design.DesignError, match=r"^tuning\.weights: "):
        tune(smc_design.load_design(document), budget=5)


def test_ctrl_c_inside_ipopt_stops_and_keeps_the_best(monkeypatch):
    """The key press comes at IPOPT's first iteration (an event, not a timer: the test must
    hold on a loaded machine), from inside the solver as a user's Ctrl-C would."""
    import os
    import signal

    import casadi

    class PressCtrlC(casadi.Callback):
        def __init__(self, n_x: int) -> None:
            casadi.Callback.__init__(self)
            self.n_x, self.pressed = n_x, False
            self.construct("press_ctrl_c", {})

        def get_n_in(self) -> int:
            return casadi.nlpsol_n_out()

        def get_n_out(self) -> int:
            return 1

        def get_name_in(self, i: int) -> str:
            return casadi.nlpsol_out(i)

        def get_sparsity_in(self, i: int) -> casadi.Sparsity:
            name = casadi.nlpsol_out(i)
            if name in ("f",):
                return casadi.Sparsity.dense(1)
            if name in ("x", "lam_x"):
                return casadi.Sparsity.dense(self.n_x)
            return casadi.Sparsity(0, 0)

        def eval(self, arg: list) -> list:
            if not self.pressed:
                self.pressed = True
                os.kill(os.getpid(), signal.SIGINT)
            return [0]

    real_nlpsol = casadi.nlpsol
    callbacks = []

    def nlpsol(name, plugin, problem, options):
        callbacks.append(PressCtrlC(problem["x"].numel()))
        return real_nlpsol(name, plugin, problem, {**options, "iteration_callback": callbacks[-1]})

    monkeypatch.setattr(casadi, "nlpsol", nlpsol)
    result = tune(short_nsmc(), method="ipopt", budget=600)
    assert callbacks and callbacks[0].pressed
    assert len(callbacks) == 1  # no later start ran after the key press
    assert result.interrupted
    assert result.objective_after <= result.objective_before


def test_parameters_that_end_on_a_bound_are_named(tmp_path):
    text = (resources.files("smc_design") / "designs" / "paper_nsmc.toml").read_text()
    line = next(x for x in text.splitlines() if x.startswith("parameters = { k1 = [1, 50]"))
    path = tmp_path / "narrow.toml"
    path.write_text(text.replace(line, "parameters = { k2 = [1, 2], alpha21 = [1, 60] }"))
    design = smc_design.load_design(str(path))
    result = tune(design, seed=0, generations=2)
    # more k2 is better on this scenario (the sliding pole is k2 omega_r^2 / k1): capped at 2
    assert result.at_bounds.get("k2") == "upper"
    assert result.to_dict()["at_bounds"] == result.at_bounds
    assert "k2 = " in tuned_design_text(design, result)
    assert "; at its upper bound" in tuned_design_text(design, result)


def test_a_tuned_file_keeps_tables_written_after_its_scenario(tmp_path):
    """[[surfaces]] after [scenario] and a [scenario.references] sub-table: the tuned file
    still has its surfaces and one scenario."""
    text = (resources.files("smc_design") / "designs" / "paper_nsmc.toml").read_text()
    head, rest = text.split("[[surfaces]]", 1)
    surfaces, scenario_and_tuning = "[[surfaces]]" + rest.split("[scenario]", 1)[0], rest
    scenario = "[scenario]" + scenario_and_tuning.split("[scenario]", 1)[1].split("[tuning]")[0]
    tuning = "[tuning]" + scenario_and_tuning.split("[tuning]", 1)[1]
    scenario = scenario.replace('references = { v_r = "2", omega_r = "1" }\n', "")
    scenario += '\n[scenario.references]\nv_r = "2"\nomega_r = "1"\n\n'
    path = tmp_path / "reordered.toml"
    path.write_text(head + scenario + surfaces + tuning)
    design = smc_design.load_design(str(path))
    assert len(design.surfaces) == 2
    result = tune(design, seed=0, generations=1)
    tuned = smc_design.load_design(str(write_tuned_design(design, result, tmp_path / "t.toml")))
    assert len(tuned.surfaces) == 2
    tuned_values = {k: tuned.parameters[k] for k in result.parameters_after}
    assert tuned_values == pytest.approx(result.parameters_after)


def test_a_design_that_cannot_be_written_back_is_refused_before_the_budget(monkeypatch):
    import smc_design.studies.tuning as tuning

    design = smc_design.load_design(
        {**smc_design.load_design("paper_nsmc").document, "name": "from_a_dict"}
    )
    with pytest.raises(smc_design.DesignError, match="load the design from a file"):
        tuning.check_tuned_design(design)


def test_a_cvodes_design_is_tuned_through_a_fixed_step_tuning_scenario():
    document = smc_design.load_design("paper_nsmc").document
    scenario = {**document["scenario"], "integrator": "cvodes", "rtol": 1e-6}
    tuning_table = {**document["tuning"], "scenarios": [{"integrator": "rk4", "duration": 2.0}]}
    design = smc_design.load_design({**document, "scenario": scenario, "tuning": tuning_table})
    spec = tuning_spec(design)
    assert [s.integrator for s in spec.scenarios] == ["rk4"]


def test_ipopt_on_a_long_scenario_is_refused_by_its_memory_before_any_work(monkeypatch):
    """IPOPT's reverse-mode gradient keeps every step of the rollout (4.6 kB a step for
    paper_nsmc, measured): 10^6 steps would take about 8.5 GB. Refused by name up front; the
    compiled objective is never built."""
    import smc_design.studies.tuning as tuning

    def never(*args, **kwargs):
        raise AssertionError("the objective was built")

    monkeypatch.setattr(tuning, "_Objective", never)
    document = nsmc_document()
    document["scenario"]["duration"] = 1000.0
    with pytest.raises(smc_design.DesignError) as caught:
        tuning.tune(smc_design.load_design(document), method="ipopt", budget=10)
    message = str(caught.value)
    # the tuning scenarios keep [scenario]'s duration: that is the field to change
    assert message.startswith("scenario.duration: IPOPT keeps every step")
    assert "about 8.5 GB (1000000 steps here), at most 2 GB" in message
    design = smc_design.load_design(nsmc_document())
    sizes = tuning.gradient_memory(design, tuning.tuning_spec(design))
    assert all(40e6 < size < 50e6 for size in sizes)  # 10^4 steps: about 46 MB measured


def inline_outer(text: str) -> str:
    """The design text with its [outer] table written as an inline table at the top."""
    lines = text.splitlines()
    start = lines.index("[outer]")
    design, limits = (line.split("#")[0].strip() for line in lines[start + 1 : start + 3])
    rest = lines[:start] + lines[start + 3 :]
    return "\n".join([f"outer = {{ {design}, {limits} }}", *rest]) + "\n"


@pytest.mark.parametrize("form", ["table", "inline"])
def test_a_cascade_whose_outer_design_is_a_relative_file_tunes_and_its_tuned_file_loads_anywhere(
    tmp_path, monkeypatch, form
):
    """[outer] design = "outer.toml" next to the design: tuning re-loaded the bound corners
    from a mapping and could not find outer.toml; the tuned file written in another folder
    named a path that no longer led to it."""
    from smc_design.studies.tuning import TuningResult

    designs = resources.files("smc_design") / "designs"
    project, elsewhere, third = (tmp_path / n for n in ("project", "elsewhere", "third"))
    for folder in (project, elsewhere, third):
        folder.mkdir()
    (project / "outer.toml").write_text((designs / "paper_nsmc.toml").read_text())
    inner = (designs / "turtlebot3_nsmc.toml").read_text()
    assert 'design = "paper_nsmc"' in inner
    inner = inner.replace('"paper_nsmc"', '"outer.toml"', 1)
    (project / "inner.toml").write_text(inline_outer(inner) if form == "inline" else inner)
    monkeypatch.chdir(third)
    design = smc_design.load_design(str(project / "inner.toml"))
    assert design.document["outer"]["design"] == str((project / "outer.toml").resolve())
    assert "k2" in tuning_spec(design).bounds  # the corners load
    tuned = dict(design.parameters, k2=design.parameters["k2"] * 1.1)
    result = TuningResult(
        method="differential_evolution",
        objective_before=2.0,
        objective_after=1.0,
        parameters_before=design.parameters,
        parameters_after=tuned,
        evaluations=10,
        wall_s=1.0,
        seed=0,
    )
    path = write_tuned_design(design, result, elsewhere / "tuned.toml")
    assert 'design = "../project/outer.toml"' in path.read_text()
    assert '"outer.toml"' not in path.read_text()
    monkeypatch.chdir(tmp_path)
    again = smc_design.load_design(str(path))
    assert again.parameters["k2"] == pytest.approx(tuned["k2"])


def test_weights_whose_sum_overflows_are_refused_not_taken_for_a_divergence():
    """Weights of 1e308 made the cost of finite runs inf, which counted as a diverged run:
    "objective 1000 -> 1000" with nothing tuned."""
    document = nsmc_document()
    document["tuning"] = {
        **document["tuning"],
        "weights": {"itae": 1e308, "effort": 1e308},
        "scenarios": [{"duration": 1.0}],
    }
    with pytest.raises(smc_design.DesignError, match=r"^tuning.weights: .* overflows"):
        tune(smc_design.load_design(document), generations=1)


def test_a_ctrl_c_after_a_robust_search_keeps_its_best_without_the_comparison(monkeypatch):
    """A Ctrl-C in the comparison on fresh samples, after the search, threw the whole
    tuning away (9252 runs)."""
    import sys

    module = sys.modules["smc_design.studies.tuning"]

    def pressed(*args, **kwargs):  # the event: the search is over
        raise KeyboardInterrupt

    monkeypatch.setattr(module, "_nominal_optimum", pressed)
    document = nsmc_document()
    document["tuning"] = {**document["tuning"], "robust": {"samples": 2, "risk": "mean"}}
    document["scenario"] = {**document["scenario"], "duration": 1.0}
    document["uncertainty"] = {**document["uncertainty"], "horizon": 1.0}
    result = tune(smc_design.load_design(document), seed=0, generations=1)
    assert result.interrupted and result.robust["comparison"] is None
    assert result.objective_after <= result.objective_before


def test_a_search_on_a_flat_objective_says_so():
    """Every run failing at t = 0 whatever the gains scored the cost of a diverged run: the
    search stopped after one generation and said 'done', the design's gains unchanged."""
    from smc_design.studies.tuning import FlatObjectiveWarning
    from tests import DOUBLE_INTEGRATOR_MODEL

    design = smc_design.load_design(
        {
            "name": "flat",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "parameters": {"lam": 2.0, "k": 3.0},
            "smoothing": {"kind": "sat", "epsilon": 0.1},
            "surfaces": [
                {"expr": "e2 + lam*e1", "reaching": {"law": "exponential", "k": "k", "q": 2}}
            ],
            "scenario": {
                "duration": 0.5,
                "dt": 0.001,
                "initial_state": [1.2, 0.0],
                "fail_when": "abs(e1) > 1.0",  # holds from the start
            },
            "tuning": {"parameters": {"k": [1, 10], "lam": [1, 5]}},
        }
    )
    with pytest.warns(FlatObjectiveWarning, match="every candidate scored 1000"):
        result = tune(design, seed=0, generations=1)
    assert result.objective_after == result.objective_before == 1000.0
