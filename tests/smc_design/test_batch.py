"""Batch simulation gives, run by run, exactly what simulate() gives."""

from __future__ import annotations

import numpy as np
import pytest

import smc_design
from smc_design.simulation.batch import Batch, simulate_batch
from smc_design.simulation.native import native_available

RICH = {
    "limits": {"v": [-4, 4], "omega": [-6.2832, 6.2832]},
    "disturbance": {"v": "0.2*sin(t)", "omega": "0.1*sin(t)"},
    "noise": {"std": {"x_e": 0.002, "theta_e": 0.004}, "seed": 11},
    "sample_time": 0.002,
    "duration": 3.0,
}


def scenarios(design: smc_design.Design, count: int) -> list[smc_design.Scenario]:
    rng = np.random.default_rng(1)
    out = []
    for i in range(count):
        pose = [float(v) for v in rng.uniform([0.5, 0.5, -1.5], [1.5, 1.5, -0.5])]
        table = {
            **design.document["scenario"],
            **RICH,
            "robot_pose": pose,
            "noise": {**RICH["noise"], "seed": i},
        }
        out.append(smc_design.parse_scenario(table, design.model))
    return out


@pytest.mark.parametrize(
    "compiled",
    [
        False,
        pytest.param(
            True,
            marks=pytest.mark.skipif(
                not native_available(), reason="needs gcc for the compiled path"
            ),
        ),
    ],
)
@pytest.mark.parametrize("name", ["paper_nsmc", "paper_pid"])
def test_batch_metrics_equal_single_runs(name, compiled):
    design = smc_design.load_design(name)
    law = design.derive()
    runs = scenarios(design, 4)
    p = np.tile(law.parameter_vector(), (4, 1)) * np.linspace(0.8, 1.2, 4)[:, None]
    batch = simulate_batch(design, runs, p, compiled=compiled)
    assert not batch.diverged.any()
    for i, sc in enumerate(runs):
        single = smc_design.simulate(design, sc, dict(zip(law.parameters, p[i])))
        for metric, value in single.metrics.items():
            if value is None:  # not converged
                assert np.isnan(batch.metrics[metric][i]), metric
            else:
                assert batch.metrics[metric][i] == pytest.approx(value, rel=1e-9, abs=1e-12), metric


def test_kept_runs_are_full_results():
    batch = simulate_batch(
        "paper_bsmc", parameters=[{}, {"alpha11": 30.0}], keep=True, compiled=False
    )
    assert len(batch) == 2 and batch.runs[0].states.shape == (10001, 3)
    assert batch.runs[1].metrics["itae"] != batch.runs[0].metrics["itae"]


def test_a_diverging_run_is_reported_not_raised():
    design = smc_design.load_design(
        {
            "name": "runaway",
            "parameters": {"a": 1.0},
            "model": {"states": ["e"], "inputs": ["u"], "dynamics": ["a*e**2 + u"]},
            "law": {"u": "0"},
            "scenario": {"duration": 2.0, "dt": 0.001, "initial_state": [1.0]},
        }
    )
    batch = simulate_batch(design, parameters=[{"a": 0.0}, {"a": 1.0}])
    assert list(batch.diverged) == [False, True]
    assert "diverged at t = 1.00" in batch.messages[1]
    assert np.isnan(batch.metrics["itae"][1]) and np.isfinite(batch.metrics["itae"][0])


def test_mismatched_batch_sizes_are_refused():
    design = smc_design.load_design("paper_nsmc")
    with pytest.raises(smc_design.DesignError, match=r"^parameters: 2 entries, expected 1 or 3"):
        simulate_batch(design, [design.scenario] * 3, [{}, {}])


def test_a_run_that_turns_nan_is_reported_as_diverged():
    design = smc_design.load_design(
        {
            "name": "nan_run",
            "parameters": {"a": 1.0},
            "model": {"states": ["e"], "inputs": ["u"], "dynamics": ["-a*sqrt(e) + u"]},
            "law": {"u": "0"},
            "scenario": {"duration": 3.0, "dt": 0.001, "initial_state": [1.0]},
        }
    )
    for compiled in (False, True) if native_available() else (False,):
        batch = simulate_batch(design, parameters=[{"a": 0.0}, {"a": 1.0}], compiled=compiled)
        assert list(batch.diverged) == [False, True], compiled
        assert np.isnan(batch.metrics["itae"][1])


@pytest.mark.skipif(not native_available(), reason="needs a C compiler")
def test_compiling_leaves_nothing_in_the_working_directory(tmp_path, monkeypatch):
    import casadi

    from smc_design.simulation.loop import ClosedLoop

    monkeypatch.chdir(tmp_path)
    before = casadi.GlobalOptions.getTempWorkDir()
    design = smc_design.load_design("paper_nsmc")
    scenario = smc_design.parse_scenario(
        {**design.document["scenario"], "duration": 0.1}, design.model
    )
    loop = ClosedLoop(design.derive(), scenario, compiled=True)
    Batch(loop).run_metrics(design.derive().parameter_vector()[None, :], [scenario])
    assert list(tmp_path.iterdir()) == []
    assert casadi.GlobalOptions.getTempWorkDir() == before


@pytest.mark.parametrize("runs", [0, 1, 3, 64, 1001])
@pytest.mark.parametrize("threads", [1, 2, 5])
def test_the_threads_take_every_run_once_in_small_slices(runs, threads):
    """Runs differ in cost (a blown-up run steps through NaN fast): the native driver's runs
    are handed out in slices to whichever thread is free, each run in exactly one slice, so
    a batch's numbers do not depend on the threads."""
    import threading

    from smc_design.simulation import native

    taken, lock = [], threading.Lock()

    def part(lo: int, hi: int) -> int:
        with lock:
            taken.append((lo, hi))
        return 0

    native._over_threads(runs, threads, part, "test")
    covered = sorted(i for lo, hi in taken for i in range(lo, hi))
    assert covered == list(range(runs))
    if threads > 1 and runs >= 64:
        assert len(taken) >= 2 * threads  # more slices than threads: none waits on the other
