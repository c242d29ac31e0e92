"""Robustness studies on a Dask distributed cluster: the same numbers as on this machine,
a worker that dies loses nothing, an unreachable scheduler is one line (issue 14)."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

import smc_design
from smc_design.cli import main
from smc_design.core.errors import DesignError
from smc_design.studies.robustness import robustness

pytestmark = pytest.mark.slow

distributed = pytest.importorskip("distributed")

SAMPLES = 60


def short_study() -> smc_design.Design:
    """paper_nsmc over 4 s: enough to converge, quick enough for many chunks."""
    design = smc_design.load_design("paper_nsmc")
    document = {**design.document, "scenario": {**design.document["scenario"], "duration": 4.0}}
    document["uncertainty"] = {**document["uncertainty"], "horizon": 4.0}
    return smc_design.load_design(document)


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as local_cluster:
        yield local_cluster


@pytest.fixture(scope="module")
def local():
    return robustness(short_study(), samples=SAMPLES, seed=7)


def assert_same(a, b) -> None:
    assert np.array_equal(a.indices, b.indices)
    assert np.array_equal(a.values, b.values)
    assert np.array_equal(a.noise_seeds, b.noise_seeds)
    for name in a.metrics:
        assert np.array_equal(a.metrics[name], b.metrics[name], equal_nan=True), name
    assert np.array_equal(a.bad_time, b.bad_time)
    assert np.array_equal(a.envelope, b.envelope, equal_nan=True)


def test_a_local_cluster_gives_the_same_numbers_bit_for_bit(cluster, local):
    remote = robustness(
        short_study(), samples=SAMPLES, seed=7, scheduler=cluster.scheduler_address, chunk=7
    )
    assert remote.scheduler == cluster.scheduler_address
    assert_same(remote, local)
    assert remote.summary()["p_converged"] == local.summary()["p_converged"]
    # each chunk's setup and run on its worker, for sizing chunks (the bench's overhead)
    chunks = -(-SAMPLES // 7)
    assert remote.chunk_seconds.shape == (chunks, 2) and local.chunk_seconds is None
    assert (remote.chunk_seconds >= 0).all() and (remote.chunk_seconds[:, 1] > 0).all()
    assert remote.chunk_seconds.sum() <= 2 * remote.wall_s  # two workers' time at most


def test_the_scheduler_comes_from_the_environment(cluster, local, monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", cluster.scheduler_address)
    remote = robustness(short_study(), samples=SAMPLES, seed=7, chunk=30)
    assert remote.scheduler == cluster.scheduler_address
    assert_same(remote, local)


def test_a_worker_that_dies_mid_run_loses_no_sample(cluster, local):
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    killed = []

    def progress(done: int, total: int) -> None:
        if not killed:  # the first chunk is in and the others are running: kill a worker
            killed.append(done)
            os.kill(victim, signal.SIGKILL)

    remote = robustness(
        short_study(),
        samples=SAMPLES,
        seed=7,
        scheduler=cluster.scheduler_address,
        chunk=4,
        progress=progress,
    )
    assert killed and killed[0] < SAMPLES
    assert remote.completed == SAMPLES and not remote.interrupted
    assert_same(remote, local)


def test_an_unreachable_scheduler_is_one_line():
    with pytest.raises(DesignError) as caught:
        robustness(short_study(), samples=2, scheduler="tcp://127.0.0.1:9")
    message = str(caught.value)
    assert message.startswith("scheduler: cannot reach a Dask scheduler at tcp://127.0.0.1:9")
    assert "\n" not in message


def test_an_unreachable_scheduler_on_the_command_line(capsys):
    code = main(["robust", "paper_nsmc", "--samples", "2", "--scheduler", "tcp://127.0.0.1:9"])
    assert code == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and err[0].startswith("smc-design: error: --scheduler: cannot reach")


def test_a_malformed_address_is_refused():
    with pytest.raises(DesignError, match="not a scheduler address"):
        robustness(short_study(), samples=2, scheduler="nowhere")
