"""`smc-design robust --controller c`: the robustness study run by the generated C controller
gives the Python law's certificate, sample by sample (issue 23, "Certify what ships")."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

import smc_design
from codegen.certify import compare_controllers, controller_robustness, generated_controller
from smc_design.cli import main
from smc_design.simulation import GeneratedController
from smc_design.studies import ControllerComparison, SampleRunner, robustness, sampled_design
from tests.smc_design.test_robustness_drawn_noise import SENSED, runs_drawn

pytestmark = [
    pytest.mark.slow,  # C compilation and studies (docs/architecture.md, "Tests")
    pytest.mark.skipif(shutil.which("gcc") is None, reason="the C controller needs gcc"),
]

SAMPLES = 60
DOUBLE_CLOSE = 1e-9  # of a metric, |law - C| in double (measured: 1e-15 m, 0 s)


def assert_same_certificate(comparison: ControllerComparison) -> None:
    law, c = comparison.law, comparison.c
    assert np.array_equal(law.indices, c.indices)
    assert c.failures == law.failures
    assert c.failure_bound() == law.failure_bound()
    assert np.array_equal(c.converged, law.converged)
    assert np.array_equal(c.diverged, law.diverged)
    assert comparison.verdicts_differ == []
    assert comparison.agree


@pytest.fixture(scope="module")
def double() -> ControllerComparison:
    return compare_controllers("paper_nsmc", samples=SAMPLES)


def test_the_c_controller_gives_the_laws_certificate(double):
    assert double.c.controller == "C double" and double.law.controller == "law"
    assert_same_certificate(double)
    # the continuous law is compared sampled every dt, as the C runs
    assert double.law.design.scenario.sample_time == double.c.design.scenario.sample_time == 1e-3


def test_per_sample_metrics_agree_in_double(double):
    for name in smc_design.METRIC_NAMES:
        assert double.difference(name) <= DOUBLE_CLOSE * max(
            1.0, float(np.nanmax(np.abs(double.law.metrics[name])))
        ), name
        assert double.undefined_in_one(name) == [], name
    assert np.array_equal(double.law.bad_time, double.c.bad_time)


def test_the_c_refuses_only_where_a_run_diverged(double):
    refused = double.c.refused
    assert refused is not None and refused.shape == (SAMPLES,)
    assert not (refused > 0)[~double.c.diverged].any()
    assert double.law.refused is None


def test_the_comparison_summary_is_strict_json(double):
    summary = json.loads(json.dumps(double.summary(), allow_nan=False))
    assert summary["agree"] is True and summary["samples"] == SAMPLES
    assert summary["law"]["failures"] == summary["c"]["failures"]
    assert set(summary["max_difference"]) == set(smc_design.METRIC_NAMES)
    assert double.c.summary()["controller"]["kind"] == "C double"
    lines = double.describe()
    assert lines[0].startswith("  law ") and "the same verdict on 60 of 60 samples" in lines[1]


def test_float_precision_runs_and_agrees():
    comparison = compare_controllers("paper_nsmc", real="float", samples=40)
    assert comparison.c.controller == "C float"
    assert_same_certificate(comparison)
    assert comparison.difference("max_error") < 1e-6  # m: float rounding, not a wrong C
    assert comparison.difference("convergence_time") <= 0.01


def test_a_stateful_law_carries_its_state_in_the_loop():
    comparison = compare_controllers("paper_nsmc_sta", samples=40)
    assert generated_controller("paper_nsmc_sta").stateful
    assert_same_certificate(comparison)
    for name in ("convergence_time", "max_error", "itae"):
        assert comparison.difference(name) <= DOUBLE_CLOSE, name


def test_a_sampled_stateful_law_with_a_sample_time_per_sample():
    """Updates every few steps, the C's dt each sample's own period: its state between
    updates is the loop's, as the law's is."""
    document = json.loads(json.dumps(smc_design.load_design("paper_nsmc_sta").document))
    document["scenario"]["sample_time"] = 0.004
    document["uncertainty"]["sample_time"] = {"uniform": [0.002, 0.006]}
    comparison = compare_controllers(document, samples=20)
    periods = comparison.c.values[:, comparison.c.names.index("sample_time")]
    assert np.unique(periods).size > 1
    assert_same_certificate(comparison)
    for name in ("convergence_time", "max_error", "itae"):
        assert comparison.difference(name) <= DOUBLE_CLOSE, name


def test_law_parameters_of_each_run_reach_the_c_params():
    """Robust tuning's rows of law parameters: each row fills the C's _params struct."""
    design = sampled_design(smc_design.load_design("paper_nsmc"))
    law = design.derive()
    rows = np.tile(law.parameter_vector(), (2, 1))
    rows[1, list(law.parameters).index("k1")] = 20.0
    c = generated_controller(design)
    by_law = SampleRunner(design).evaluate(rows, seed=3, count=6)[0]
    by_c = SampleRunner(design, controller=c).evaluate(rows, seed=3, count=6)[0]
    assert not np.allclose(by_law["itae"][0], by_law["itae"][1])  # k1 changes the runs
    for name in smc_design.METRIC_NAMES:
        np.testing.assert_allclose(by_c[name], by_law[name], rtol=1e-9, atol=1e-12)


def test_refusals_are_one_line_and_name_the_field():
    c = generated_controller("paper_nsmc")
    cases = [
        (lambda: controller_robustness("paper_nsmc", "python"), "controller"),
        (lambda: controller_robustness("paper_nsmc", "law", real="float"), "real"),
        (lambda: generated_controller("paper_nsmc", "half"), "real"),
        (lambda: robustness("paper_nsmc", samples=2, controller=c, compiled=False), "compiled"),
        # a C generated for another design: its parameters are not the loop's
        (
            lambda: robustness(
                "paper_nsmc", samples=2, controller=generated_controller("paper_bsmc")
            ),
            "controller.parameters",
        ),
    ]
    for call, field in cases:
        with pytest.raises(smc_design.DesignError) as error:
            call()
        assert error.value.field == field
        assert "\n" not in str(error.value)


def test_a_continuous_only_integrator_is_refused_by_its_field():
    design = smc_design.load_design("paper_nsmc")
    document = json.loads(json.dumps(design.document))
    document["scenario"]["integrator"] = "cvodes"
    with pytest.raises(smc_design.DesignError) as error:
        controller_robustness(document, "c", samples=2)
    assert error.value.field == "scenario.integrator"
    assert "\n" not in str(error.value)


def test_a_controller_travels_as_plain_data():
    c = generated_controller("paper_nsmc", "float")
    assert (
        GeneratedController(**c.__dict__) == c
        and c.key() == GeneratedController(**c.__dict__).key()
    )
    with pytest.raises(smc_design.DesignError, match="real"):
        GeneratedController(**{**c.__dict__, "real": "long double"})


def test_the_command_line(tmp_path, capsys):
    out = tmp_path / "study"
    flags = ["--samples", "12", "--controller", "c", "--json", "--worst", "1"]
    assert main(["robust", "paper_nsmc", *flags, "--out", str(out)]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["controller"]["kind"] == "C double"
    assert payload["comparison"]["agree"] is True
    assert str(out / "comparison.json") in payload["files"]
    assert json.loads((out / "comparison.json").read_text())["samples"] == 12
    assert (
        main(["robust", "paper_nsmc", "--samples", "4", "--controller", "c", "--real", "float"])
        == 0
    )
    text = capsys.readouterr().out
    assert "(C float controller)" in text and "C vs law      the same verdict on 4 of 4" in text


def test_real_without_the_c_controller_is_refused(capsys):
    assert main(["robust", "paper_nsmc", "--samples", "4", "--real", "float"]) == 2
    error = capsys.readouterr().err.strip()
    assert error == "smc-design: error: --real: the C's precision: only with --controller c"


def test_a_local_cluster_runs_the_c_bit_for_bit():
    distributed = pytest.importorskip("distributed")
    c = generated_controller("paper_nsmc", "float")
    local = robustness("paper_nsmc", samples=16, seed=7, controller=c)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        remote = robustness(
            "paper_nsmc",
            samples=16,
            seed=7,
            controller=c,
            scheduler=cluster.scheduler_address,
            chunk=5,
        )
    for name in local.metrics:
        assert np.array_equal(local.metrics[name], remote.metrics[name], equal_nan=True), name
    assert np.array_equal(local.refused, remote.refused)
    assert remote.controller == "C float"


@pytest.mark.parametrize("real", ["double", "float"])
def test_the_c_controllers_noise_drawn_in_c_is_the_python_noise(monkeypatch, real):
    """Each sample's noise is drawn in the driver (numpy's sampler on the sample's own
    generator), not built as a (runs, samples, signals) array in Python: the study's numbers
    and refusals are those of the array, bit for bit (paper_nsmc_sta: a stateful C law;
    pendulum_levant: 1 kHz updates on a 0.5 ms step, its noise held, its encoder quantized)."""
    from smc_design.simulation import native
    from smc_design.simulation.native import NativeControllerBatch

    if native.numpy_random_library() is None:
        pytest.skip("this numpy ships no libnpyrandom.a: the noise is always drawn in Python")
    drawn_runs = runs_drawn(monkeypatch, NativeControllerBatch)
    for name, samples in (("paper_nsmc_sta", 12), (SENSED, 10)):
        study = {"real": real, "samples": samples, "seed": 4, "chunk": 5}
        drawn = controller_robustness(name, **study)
        assert sum(drawn_runs) >= samples
        monkeypatch.setattr(native, "DRAW_NOISE", False)
        given = controller_robustness(name, **study)
        monkeypatch.setattr(native, "DRAW_NOISE", True)
        for metric in drawn.metrics:
            assert np.array_equal(drawn.metrics[metric], given.metrics[metric], equal_nan=True)
        assert np.array_equal(drawn.bad_time, given.bad_time)
        assert np.array_equal(drawn.envelope, given.envelope, equal_nan=True)
        assert np.array_equal(drawn.refused, given.refused)
        drawn_runs.clear()
