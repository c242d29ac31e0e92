"""Issue 26: the native driver draws each sample's measurement noise in C, with numpy's own
sampler (``libnpyrandom.a``) on the sample's numpy generator, instead of a (runs, samples,
n_noise) array drawn in Python. The per-sample numbers are those of the Python noise bit for
bit (a continuous and a sampled loop, drawn noise levels, quantization, several sample times,
the failure replay), and where numpy's library is missing or does not link the driver is
built without it and the noise is drawn in Python."""

from __future__ import annotations

import json
import subprocess
from importlib import resources

import numpy as np
import pytest

import smc_design
from smc_design.core.errors import ToolchainError
from smc_design.schema.design import tomllib
from smc_design.simulation import native
from smc_design.simulation.batch import Batch, simulate_batch
from smc_design.simulation.loop import ClosedLoop
from smc_design.simulation.native import NativeBatch, native_available, numpy_random_library
from smc_design.studies.robustness import robustness
from tests.smc_design.test_fail_tally import ESCAPING as FAIL_TALLY_ESCAPING

needs_gcc = pytest.mark.skipif(not native_available(), reason="needs a C compiler")
needs_numpy_library = pytest.mark.skipif(
    numpy_random_library() is None, reason="this numpy ships no libnpyrandom.a"
)


def pendulum(**uncertainty) -> dict:
    """pendulum_levant (a 1 kHz controller on a 0.5 ms step: each draw held for 2 samples;
    its encoder quantized), with an [uncertainty] table."""
    text = (resources.files("smc_design") / "designs" / "pendulum_levant.toml").read_text()
    document = tomllib.loads(text)
    document["scenario"]["duration"] = 2.0
    document["uncertainty"] = {"horizon": 1.5, **uncertainty}
    return document


SENSED = pendulum(
    initial={"e1": {"uniform": [-0.3, 0.3]}},
    noise={"e1": {"uniform": [0.0, 3e-4]}},
    quantization={"e1": {"uniform": [1e-4, 2e-3]}},
)

# e1'' = u + q e1^3 under |u| <= 2, read with noise by a controller at 250 Hz: a sample far
# from 0 escapes, and its fail_when condition is found by a replay of the stopped samples
ESCAPING = {
    **FAIL_TALLY_ESCAPING,
    "name": "escaping_noisy",
    "scenario": {
        **FAIL_TALLY_ESCAPING["scenario"],
        "noise": {"std": {"e1": 0.002}, "seed": 5},
    },
    "uncertainty": {
        **{k: v for k, v in FAIL_TALLY_ESCAPING["uncertainty"].items() if k != "samples"},
        "noise": {"e2": {"uniform": [0.0, 0.05]}},
        "sample_time": {"uniform": [0.002, 0.01]},  # five sample times: holds of 1 to 5
    },
}


def test_seeded_noise_is_the_loops_noise() -> None:
    """`SeededNoise.array` is `ClosedLoop.noise` of each run's seed and levels, bit for bit."""
    loop = ClosedLoop.of(smc_design.load_design(SENSED))
    levels = [{"e1": 1e-4}, {"e1": 3e-4}, {"e1": 0.0}]
    seeds = [7, 2**62 + 3, 0]
    noise = loop.seeded_noise(seeds, levels)
    assert noise.hold == 2 and len(noise) == 3
    drawn = noise.array()
    for r in range(3):
        assert np.array_equal(drawn[r], loop.noise(seeds[r], levels[r]).T)
    assert np.array_equal(noise[np.array([2, 0])].array(), drawn[[2, 0]])
    with pytest.raises(ValueError, match="levels of every run"):
        loop.seeded_noise([1], [{}])


@pytest.fixture(scope="module")
def sensed_batch() -> Batch:
    return Batch(ClosedLoop.of(smc_design.load_design(SENSED), compiled=True), threads=2)


def sensed_runs(batch: Batch, runs: int = 12):
    loop = batch.loop
    rng = np.random.default_rng(3)
    starts = np.tile(loop.metric_start(), (runs, 1))
    starts[:, 0] = rng.uniform(-0.3, 0.3, runs)
    parameters = np.tile(loop.parameter_vector(), (runs, 1))
    levels = [{"e1": float(s)} for s in rng.uniform(0.0, 3e-4, runs)]
    return starts, parameters, loop.seeded_noise(rng.integers(2**63 - 1, size=runs), levels)


@needs_gcc
@needs_numpy_library
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_the_driver_draws_what_python_draws(sensed_batch, threads) -> None:
    """`NativeBatch.run_drawn` against `NativeBatch.run` on the Python array: the same final
    states and probes, bit for bit, however many threads take the runs."""
    loop = sensed_batch.loop
    starts, parameters, noise = sensed_runs(sensed_batch)
    driver = NativeBatch(loop.step_with_probe(), loop.scenario.steps + 1, loop.scenario.dt)
    assert driver.draws_noise
    flags = loop.update_flags()
    drawn = driver.run_drawn(
        starts, parameters, flags, noise.seeds, noise.sigmas, noise.hold, threads, stride=7
    )
    given = driver.run(starts, parameters, flags, noise.array(), threads, stride=7)
    for a, b in zip(drawn, given):
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64))
    with pytest.raises(ValueError, match="12 seeds"):
        driver.run_drawn(starts, parameters, flags, noise.seeds[:3], noise.sigmas, 2)


def plain_driver(monkeypatch, sensed_batch) -> None:
    """A driver built under ``monkeypatch`` draws no noise, and a batch on it gives the
    numbers of the batch whose driver draws the noise in C."""
    loop = sensed_batch.loop
    driver = NativeBatch(loop.step_with_probe(), loop.scenario.steps + 1, loop.scenario.dt)
    assert not driver.draws_noise
    batch = Batch(loop, threads=2)
    batch._native = driver
    starts, parameters, noise = sensed_runs(sensed_batch)
    without = batch.run_accumulated(starts, parameters, noise, stride=5)
    monkeypatch.undo()
    native._sampler_works.cache_clear()  # what the patched check found is forgotten
    with_c = sensed_batch.run_accumulated(starts, parameters, noise, stride=5)
    assert sensed_batch._native.draws_noise
    for name in without[0]:
        assert np.array_equal(without[0][name], with_c[0][name], equal_nan=True), name
    assert np.array_equal(without[1], with_c[1]) and np.array_equal(without[2], with_c[2])
    with pytest.raises(ToolchainError, match="draws no noise"):
        driver.run_drawn(starts, parameters, loop.update_flags(), [], noise.sigmas, 2)


@needs_gcc
@needs_numpy_library
def test_without_numpys_library_the_noise_is_drawn_in_python(monkeypatch, sensed_batch):
    monkeypatch.setattr(native, "numpy_random_library", lambda: None)
    plain_driver(monkeypatch, sensed_batch)


@needs_gcc
@needs_numpy_library
def test_a_library_without_the_sampler_is_not_linked(monkeypatch, sensed_batch, tmp_path):
    """An archive that lacks ``random_standard_normal_fill`` links into a shared library
    that does not load: the driver is built without it."""
    (tmp_path / "other.c").write_text("int other(void) { return 1; }\n")
    stand_in = tmp_path / "other.o"
    compiler = native._compiler()
    command = [compiler, "-c", "-fPIC", "-o", str(stand_in), str(tmp_path / "other.c")]
    subprocess.run(command, check=True)
    monkeypatch.setattr(native, "numpy_random_library", lambda: stand_in)
    plain_driver(monkeypatch, sensed_batch)


@needs_gcc
@needs_numpy_library
def test_a_sampler_that_draws_other_numbers_is_not_used(monkeypatch, sensed_batch):
    native._sampler_works.cache_clear()
    monkeypatch.setattr(native, "_draws_like_numpy", lambda library: False)
    plain_driver(monkeypatch, sensed_batch)


# -- whole studies, C noise against Python noise ------------------------------------------


def runs_drawn(monkeypatch, driver: type) -> list[int]:
    """The runs of each call of ``driver.run_drawn`` (the noise drawn in C), from now on."""
    calls: list[int] = []
    run_drawn = driver.run_drawn

    def counted(self, starts, *args, **kwargs):
        calls.append(len(starts))
        return run_drawn(self, starts, *args, **kwargs)

    monkeypatch.setattr(driver, "run_drawn", counted)
    return calls


@pytest.fixture
def drawn_in_c(monkeypatch) -> list[int]:
    """The runs of each call of `NativeBatch.run_drawn`."""
    return runs_drawn(monkeypatch, NativeBatch)


def assert_same(a, b) -> None:
    assert np.array_equal(a.indices, b.indices)
    assert np.array_equal(a.values, b.values)
    assert np.array_equal(a.noise_seeds, b.noise_seeds)
    for name in a.metrics:
        assert np.array_equal(a.metrics[name], b.metrics[name], equal_nan=True), name
    assert np.array_equal(a.bad_time, b.bad_time)
    assert np.array_equal(a.envelope, b.envelope, equal_nan=True)
    if a.failed_by is not None or b.failed_by is not None:
        assert np.array_equal(a.failed_by, b.failed_by)


@pytest.mark.slow
@needs_gcc
@needs_numpy_library
@pytest.mark.parametrize(
    ("design", "samples"),
    [("paper_nsmc", 60), (SENSED, 24), (ESCAPING, 40)],
    ids=["paper_nsmc", "pendulum_quantized", "sampled_failing"],
)
def test_a_study_with_c_noise_is_the_study_with_python_noise(
    monkeypatch, drawn_in_c, design, samples
):
    if isinstance(design, dict):
        design = json.loads(json.dumps(design))
    design = smc_design.load_design(design)
    drawn = robustness(design, samples=samples, seed=2, chunk=17)
    assert sum(drawn_in_c) >= samples  # every sample's noise (and the replays') drawn in C
    monkeypatch.setattr(native, "DRAW_NOISE", False)
    calls = len(drawn_in_c)
    given = robustness(design, samples=samples, seed=2, chunk=17)
    assert len(drawn_in_c) == calls  # none: the Python arrays
    assert_same(drawn, given)
    if design.scenario.fail_when:
        assert (drawn.failed_by >= 0).any()  # the replay ran, on seeded noise
        assert len(set(drawn.values[:, drawn.names.index("sample_time")])) == 5


@pytest.mark.slow
@needs_gcc
@needs_numpy_library
def test_a_batch_with_c_noise_is_the_batch_with_python_noise(monkeypatch, drawn_in_c):
    """`simulate_batch` (`Batch.run_metrics`): each scenario's noise seed drawn in C."""
    document = json.loads(json.dumps(ESCAPING))
    design = smc_design.load_design(document)
    scenarios = [design.scenario.replace(noise_seed=s) for s in range(9)]
    drawn = simulate_batch(design, scenarios=scenarios, compiled=True)
    assert drawn_in_c == [9]
    monkeypatch.setattr(native, "DRAW_NOISE", False)
    given = simulate_batch(design, scenarios=scenarios, compiled=True)
    for name in drawn.metrics:
        assert np.array_equal(drawn.metrics[name], given.metrics[name], equal_nan=True), name
    assert np.array_equal(drawn.diverged, given.diverged)
