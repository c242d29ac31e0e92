"""Robustness studies: Monte Carlo over a design's ``[uncertainty]``, with exact certificates.

`robustness` runs the samples of `smc_design.schema.uncertainty.Uncertainty` on the compiled batch
(the native C driver on every core), locally or on a Dask distributed cluster, and returns a
`RobustnessResult`: per-sample metrics, P(converged by the horizon) with its exact
Clopper-Pearson interval, the zero-failure certificate, quantiles, the error envelope and the
worst samples as runnable design files.

With a `smc_design.simulation.GeneratedController` (``controller``), the generated C controller
computes the command at each controller update instead of the Python law: the same samples,
plant, disturbances, saturation, noise, sampling and metrics (a continuous controller is then
sampled every dt, `sampled_design`).

Reproducibility: sample ``i`` draws its values and its noise seed from
``SeedSequence(seed, spawn_key=(i,))`` and runs on its own in the compiled loop, so the same
seed gives bit-identical per-sample results however the samples are chunked and whichever
scheduler or worker runs them (on machines of one platform: the loop is compiled for the
machine it runs on).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import DesignError, caller_stacklevel, forget_signals
from ..core.numbers import plain_number, whole_number
from ..output.files import OutputFolder, signals_held
from ..output.toml_writer import toml_document
from ..schema.design import Design, as_design, load_design
from ..schema.scenario import Scenario
from ..schema.uncertainty import MAX_SAMPLES, Draws, Uncertainty
from ..simulation.batch import Batch
from ..simulation.compiled import loop_key
from ..simulation.loop import ClosedLoop, LoopInputs, SeededNoise, noise_levels
from ..simulation.metrics import METRIC_NAMES
from ..simulation.native import GeneratedController
from .certificates import (
    check_probability,
    clopper_pearson,
    failure_upper_bound,
    zero_failure_samples,
)
from .external import sampled
from .interrupts import handling_ctrl_c

__all__ = [
    "DEFAULT_CHUNK",
    "ENVELOPE_POINTS",
    "MAX_SAMPLES",
    "MAX_STUDY_STEPS",
    "ROBUSTNESS_FILES",
    "RobustnessResult",
    "SampleRunner",
    "WorstCaseWarning",
    "check_study_size",
    "check_worst",
    "robustness",
    "sampled_design",
]

DEFAULT_CHUNK = 250  # samples per task: ~1 s of work, so progress and Ctrl-C stay responsive
ENVELOPE_POINTS = 400  # tracking-error samples kept per run for the envelope figure
MAX_WORST = 100
EXPLAINED_DIVERGENCES = 10  # diverged samples simulated again to say why
CHUNK_BYTES = 128 * 2**20  # the noise of one chunk: long runs get smaller chunks
TUNING_NOISE_BYTES = 2**30  # the noise robust tuning keeps for its samples
MAX_STUDY_STEPS = 10**9  # closed-loop steps of a study (samples x steps per run): minutes here
ROBUSTNESS_FILES = (
    "summary.json",
    "samples.csv",
    "envelope.png",
    "convergence_cdf.png",
    "failures.png",
)
"""What `RobustnessResult.write` puts in its folder (and ``worst/worst_NN.toml``)."""

Progress = Callable[[int, int], None]  # (samples done, samples asked)


class WorstCaseWarning(UserWarning):
    """A worst sample whose values no design file the loader reads can hold (a disturbance
    scale whose product with the scenario's disturbance is beyond a double): its file is not
    written."""


@dataclass(frozen=True)
class StudySpec:
    """What a worker needs to run samples of a study (plain data: it travels to workers)."""

    document: dict[str, Any]
    seed: int
    compiled: bool | None = None
    controller: GeneratedController | None = None

    def key(self) -> str:
        """A content key: workers build one runner per study."""
        c = None if self.controller is None else self.controller.key()
        return loop_key(self.document, self.compiled, c)


def envelope_grid(scenario: Scenario) -> tuple[int, np.ndarray]:
    """(stride, times): the samples of a run whose tracking error a study keeps."""
    samples = scenario.steps + 1
    # ceil(steps / points): when it divides the steps, the last sample is kept
    stride = max(1, -(-scenario.steps // ENVELOPE_POINTS))
    return stride, (np.arange(samples) * scenario.dt)[::stride]


class SampleRunner:
    """Runs samples of one design's uncertainty: one compiled loop per sample time.

    Parameters
    ----------
    design
        The design; its ``[uncertainty]`` says what varies.
    compiled
        JIT-compile the loop (``None``: when gcc is on the PATH).
    threads
        Threads of the native driver per call (every core when ``None``).
    scenario
        The scenario the samples vary (the design's when ``None``; robust tuning passes each
        of its scenarios).
    controller
        A generated C controller that runs the samples in place of the Python law (``None``:
        the law); the scenario must be sampled (`sampled_design`).

    Examples
    --------
    >>> runner = SampleRunner(load_design("paper_nsmc"), compiled=False)
    >>> out = runner.run(seed=0, indices=[0, 1])
    >>> sorted(out)[:3], out["max_error"].shape
    (['bad_time', 'chattering', 'convergence_time'], (2,))
    """

    def __init__(
        self,
        design: Design,
        compiled: bool | None = None,
        threads: int | None = None,
        scenario: Scenario | None = None,
        controller: GeneratedController | None = None,
    ) -> None:
        if design.uncertainty is None:
            raise DesignError(
                "uncertainty",
                "missing: a robustness study needs an [uncertainty] table (docs/schema.md)",
            )
        if design.scenario is None:  # pragma: no cover - parse_uncertainty refuses it
            raise DesignError("scenario", "missing")
        self.scenario: Scenario = scenario or design.scenario
        self.design = design
        self.uncertainty: Uncertainty = design.uncertainty.for_scenario(
            self.scenario, study=scenario is None
        )
        if not self._varies(design):
            fixed = self.uncertainty.names
            what = (
                f"its entries ({', '.join(fixed)}) are fixed values or have no spread"
                if fixed
                else "no initial, plant, disturbance, noise, quantization or sample_time entry"
            )
            if "sample_time" in fixed:
                what += (
                    f"; sample_time rounds to one multiple of dt = {self.scenario.dt:g} s"
                    " over its range"
                )
            raise DesignError(
                "uncertainty",
                f"varies nothing ({what}, and no measurement noise): every sample would be"
                " the same run, which an interval would count as independent ones",
            )
        self.compiled, self.threads, self.controller = compiled, threads, controller
        self.inputs = LoopInputs(
            tuple(self.uncertainty.group("plant")),
            tuple(self.uncertainty.group("disturbance")),
            tuple(self.uncertainty.group("quantization")),
        )
        self._batches: dict[float | None, Batch] = {}
        self._prepared: dict[tuple[int, int, str], list[_Prepared]] = {}
        self.stride, self.time_grid = envelope_grid(self.scenario)

    def _varies(self, design: Design) -> bool:
        """Whether the samples differ: a distribution with some spread, or measurement
        noise (the scenario's, or an uncertain noise level that can be > 0)."""
        quantities = self.uncertainty.quantities
        noisy = bool(noise_levels(self.scenario, design.sensing)) or any(
            quantities[f"noise.{n}"].support()[1] > 0 for n in self.uncertainty.group("noise")
        )
        # a sample time is snapped to the dt grid: a range within one step of it is one value
        # (uniform [1, 1.3] ms at dt = 1 ms certified ten copies of one run)
        snapped = {"sample_time": self.uncertainty.sample_time_count() > 1}
        return noisy or any(snapped.get(n, d.varies) for n, d in quantities.items())

    def bytes_per_sample(self) -> int:
        """Memory of one sample's noise (0 without noise) and recorded error in a chunk."""
        nominal = noise_levels(self.scenario, self.design.sensing)
        noisy = bool(nominal or self.uncertainty.group("noise"))
        states = len(self.design.derive().signal_names) if noisy else 0
        return 8 * ((self.scenario.steps + 1) * states + self.time_grid.size)

    def chunk_size(self, asked: int) -> int:
        """Samples per chunk: ``asked``, fewer when a chunk's noise would pass `CHUNK_BYTES`."""
        return max(1, min(asked, CHUNK_BYTES // max(self.bytes_per_sample(), 1)))

    def batch(self, sample_time: float | None) -> Batch:
        """The compiled batch of one sample time (built on first use)."""
        if sample_time not in self._batches:
            scenario = self.scenario
            if sample_time is not None:
                scenario = scenario.replace(sample_time=sample_time)
            loop = ClosedLoop.of(self.design, scenario, compiled=self.compiled, inputs=self.inputs)
            self._batches[sample_time] = Batch(loop, self.threads, self.controller)
        return self._batches[sample_time]

    def _groups(self, draws: Draws) -> dict[float | None, np.ndarray]:
        """Rows of the draws per sample time (one compiled loop each)."""
        names = self.uncertainty.names
        if "sample_time" not in names:
            return {None: np.arange(len(draws.indices))}
        times = draws.column("sample_time", names)
        return {float(t): np.flatnonzero(times == t) for t in np.unique(times)}

    def evaluate(
        self,
        law_rows: np.ndarray,
        seed: int,
        count: int,
        block: int = 256,
        stream: str = "tuning",
        between: Callable[[], None] | None = None,
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Metrics and first bad times, each (candidates, count), of every row of law
        parameters on samples 0 .. count-1 of ``stream`` (the tuning stream: what robust
        tuning minimizes over; the samples' arrays are built once per seed and count).
        ``between`` is called before each block of runs (robust tuning checks its time
        budget there: it may raise to stop the evaluation)."""
        law_rows = np.atleast_2d(np.asarray(law_rows, float))
        key = (seed, count, stream)
        if key not in self._prepared and count * self.bytes_per_sample() > TUNING_NOISE_BYTES:
            need = count * self.bytes_per_sample() / 2**30
            raise DesignError(
                "tuning.robust.samples",
                f"{count} samples of {self.scenario.steps} steps keep {need:.1f} GB of noise"
                f" per scenario: at most {TUNING_NOISE_BYTES / 2**30:g} GB (fewer samples or a"
                " shorter scenario)",
            )
        block = self.chunk_size(block)
        if key not in self._prepared:
            draws = self.uncertainty.draw(seed, range(count), stream=stream)
            prepared = self._prepared[key] = []
            for t, rows in self._groups(draws).items():
                batch = self.batch(t)
                starts, parameters, noise = self._arrays(batch.loop, draws, rows)
                # drawn once, here: every candidate reads the same noise of a sample
                array = None if noise is None else noise.array()
                prepared.append(_Prepared(batch, rows, starts, parameters, array))
        candidates = law_rows.shape[0]
        metrics = {n: np.full((candidates, count), np.nan) for n in METRIC_NAMES}
        bad_time = np.full((candidates, count), np.inf)
        n_law = law_rows.shape[1]
        for group in self._prepared[key]:
            size = group.rows.size
            for lo in range(0, candidates * size, block):
                if between is not None:
                    between()
                pairs = np.arange(lo, min(lo + block, candidates * size))
                who, which = pairs // size, pairs % size
                parameters = group.parameters[which].copy()
                parameters[:, :n_law] = law_rows[who]
                noise = None if group.noise is None else group.noise[which]
                values, bad, _ = group.batch.run_accumulated(group.starts[which], parameters, noise)
                blew_up = np.isfinite(bad)
                for name in METRIC_NAMES:
                    metrics[name][who, group.rows[which]] = np.where(blew_up, np.nan, values[name])
                bad_time[who, group.rows[which]] = bad
        return metrics, bad_time

    def run(self, seed: int, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        """Metrics, first bad time (inf: none), values and tracking errors of samples
        ``indices``: keys `METRIC_NAMES`, ``bad_time``, ``values``, ``noise_seeds``,
        ``envelope``, ``indices``, ``failed_by`` (the position in the scenario's
        ``fail_when`` of the condition that ended the sample, -1 where none did; the law's
        samples that stopped are run again for it, `Batch.failure_conditions`, which
        changes no other number); with a C controller also ``refused_updates`` (see
        `smc_design.simulation.batch.Batch.run_accumulated`)."""
        draws = self.uncertainty.draw(seed, indices)
        groups = self._groups(draws)
        count = len(draws.indices)
        out: dict[str, np.ndarray] = {n: np.full(count, np.nan) for n in METRIC_NAMES}
        out["bad_time"] = np.full(count, np.inf)
        out["envelope"] = np.full((count, self.time_grid.size), np.nan)
        out["failed_by"] = np.full(count, -1)
        if self.controller is not None:
            out["refused_updates"] = np.zeros(count, dtype=int)
        for sample_time, rows in groups.items():
            batch = self.batch(sample_time)
            starts, parameters, noise = self._arrays(batch.loop, draws, rows)
            values, bad, probes = batch.run_accumulated(starts, parameters, noise, self.stride)
            blew_up = np.isfinite(bad)
            for name in METRIC_NAMES:
                out[name][rows] = np.where(blew_up, np.nan, values[name])
            out["bad_time"][rows] = bad
            out["envelope"][rows] = probes
            out["failed_by"][rows] = self._failed_by(batch, starts, parameters, noise, bad)
            if self.controller is not None:
                out["refused_updates"][rows] = values["refused_updates"]
        out["values"] = draws.values
        out["noise_seeds"] = draws.noise_seeds
        out["indices"] = draws.indices
        return out

    def _failed_by(
        self,
        batch: Batch,
        starts: np.ndarray,
        parameters: np.ndarray,
        noise: SeededNoise | None,
        bad: np.ndarray,
    ) -> np.ndarray:
        """Per sample, the ``fail_when`` condition that ended it (its position, -1: none): the
        samples that stopped run again (`Batch.failure_conditions`); none for a C
        controller (the replay would be the Python law's)."""
        which = np.full(bad.size, -1)
        stopped = np.flatnonzero(np.isfinite(bad))
        if not self.scenario.fail_when or self.controller is not None or not stopped.size:
            return which
        again = None if noise is None else noise[stopped]
        which[stopped] = batch.failure_conditions(starts[stopped], parameters[stopped], again)
        return which

    def _arrays(
        self, loop: ClosedLoop, draws: Draws, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, SeededNoise | None]:
        """The start vectors, parameter rows and noise of some samples (seeded: each
        sample's seed and levels, drawn by the native driver in C or as an array,
        `Batch.run_accumulated`)."""
        names = self.uncertainty.names
        starts = np.tile(loop.metric_start(self.scenario), (rows.size, 1))
        plant_states = loop.plant.state_names
        parameters = np.tile(loop.parameter_vector(), (rows.size, 1))
        for k, name in enumerate(names):
            group, _, item = name.partition(".")
            column = draws.values[rows, k]
            if group == "initial":
                starts[:, plant_states.index(item)] = column
            elif group in ("plant", "disturbance", "quantization"):
                parameters[:, loop.parameter_names.index(name)] = column

        # an observer that starts from its sensor's reading reads the drawn initial state
        # (and the drawn resolution)
        starts[:, : loop.n_state] = loop.with_measured_starts(starts[:, : loop.n_state], parameters)
        nominal = loop.noise_levels()
        if not (nominal or self.uncertainty.group("noise")):
            return starts, parameters, None
        noise_columns = {
            name.partition(".")[2]: k for k, name in enumerate(names) if name.startswith("noise.")
        }
        levels = [
            {**nominal, **{n: float(draws.values[row, k]) for n, k in noise_columns.items()}}
            for row in rows
        ]
        return starts, parameters, loop.seeded_noise(draws.noise_seeds[rows], levels)


@dataclass(frozen=True, eq=False)
class _Prepared:
    """The arrays of some samples on one compiled batch (one sample time)."""

    batch: Batch
    rows: np.ndarray
    starts: np.ndarray
    parameters: np.ndarray
    noise: np.ndarray | None


# -- workers: the same runner, built once per process ---------------------------------------

_RUNNERS: dict[str, SampleRunner] = {}


def run_chunk(spec: StudySpec, indices: Sequence[int], threads: int | None = None) -> dict:
    """Run samples ``indices`` of a study in this process (a Dask task calls it on a
    worker); the compiled runner is cached per study."""
    start = time.perf_counter()
    key = spec.key()
    runner = _RUNNERS.get(key)
    if runner is None:
        runner = SampleRunner(
            load_design(spec.document), spec.compiled, threads, controller=spec.controller
        )
        _RUNNERS.clear()  # one study at a time: compiled loops are large
        _RUNNERS[key] = runner
    ready = time.perf_counter()
    result = runner.run(spec.seed, indices)
    result[CHUNK_SECONDS] = np.array([ready - start, time.perf_counter() - ready])
    return result


CHUNK_SECONDS = "chunk_seconds"
"""The key of a worker's chunk result that holds its seconds of setup (loading the design, on
the worker's first chunk of a study) and of running the samples (the first chunk's includes
compiling the loop)."""


# -- results ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class RobustnessResult:
    """The outcome of `robustness` (the JSON keys of ``smc-design robust --json`` come from
    `summary`).

    Attributes
    ----------
    design
        The design that was studied.
    seed
        The study's seed.
    asked
        Samples asked for; `completed` of them ran (fewer after a Ctrl-C).
    indices
        The sample numbers that ran, in order.
    names
        The uncertain quantities (columns of `values`).
    values
        (completed, quantities): each sample's values.
    noise_seeds
        Each sample's measurement-noise seed.
    metrics
        Metric name -> one value per sample (NaN: diverged, or for ``convergence_time`` not
        converged by the end of the run).
    bad_time
        The time each sample blew up (inf: it did not).
    time
        The times of `envelope`.
    envelope
        (completed, len(time)): each sample's tracking error, every few samples.
    horizon
        Converged means: inside the band from this time on.
    confidence
        Of the intervals and bounds.
    risk
        The risk a zero-failure certificate was asked for (``None``: a sample count was).
    interrupted
        A Ctrl-C stopped the study; the samples that finished are kept.
    wall_s
        Seconds spent.
    scheduler
        ``"local"`` or the Dask scheduler's address.
    divergences
        Sample number -> why it diverged, for the first `EXPLAINED_DIVERGENCES` diverged
        samples (each simulated again on its own): a numerical divergence of the integrator
        says so and names a dt that works. Empty for a C controller's study (the replay is
        the Python law's).
    controller
        What computed the commands: ``"law"`` (the Python law) or ``"C double"``,
        ``"C float"`` (the generated C, `smc_design.simulation.GeneratedController.label`).
    refused
        With a C controller: per sample, the controller updates at which the C refused
        finite inputs (nonzero code, command all zeros); ``None`` for the law.
    failed_by
        Per sample, the position in `conditions` (the scenario's ``fail_when``) of the
        condition that ended it, -1 where none did; ``None`` for a C controller's study (its
        samples are not run again by the law). See `failure_tally`.
    chunk_seconds
        On a Dask cluster, (chunks, 2) in the order they finished: each chunk's seconds of
        setup on its worker (loading the design: its first chunk of the study only) and of
        running its samples (compiling the loop included in the worker's first); ``None``
        for a local study.
    """

    design: Design = field(repr=False)
    seed: int
    asked: int
    indices: np.ndarray
    names: list[str]
    values: np.ndarray
    noise_seeds: np.ndarray
    metrics: dict[str, np.ndarray]
    bad_time: np.ndarray
    time: np.ndarray
    envelope: np.ndarray
    horizon: float
    confidence: float
    risk: float | None
    interrupted: bool
    wall_s: float
    scheduler: str
    divergences: dict[int, str] = field(default_factory=dict)
    controller: str = "law"
    refused: np.ndarray | None = None
    failed_by: np.ndarray | None = None
    chunk_seconds: np.ndarray | None = None

    @property
    def completed(self) -> int:
        """Samples that ran."""
        return int(self.indices.size)

    @property
    def diverged(self) -> np.ndarray:
        """Where a sample blew up."""
        return np.isfinite(self.bad_time)

    @property
    def converged(self) -> np.ndarray:
        """Where a sample's tracking error stays in the band from the horizon on."""
        settle = self.metrics["convergence_time"]
        with np.errstate(invalid="ignore"):
            return ~self.diverged & np.isfinite(settle) & (settle <= self.horizon + 1e-12)

    @property
    def failures(self) -> int:
        """Samples that did not converge by the horizon (diverged ones included)."""
        return int(self.completed - self.converged.sum())

    @property
    def conditions(self) -> list[str]:
        """The scenario's ``fail_when`` conditions, in order (what `failed_by` counts)."""
        scenario = self.design.scenario
        return list(scenario.fail_when) if scenario is not None else []

    def failure_tally(self) -> dict[str, Any]:
        """The failures by cause, adding up to `failures`: ``fail_when`` (condition -> the
        samples it ended, every condition of the scenario; ``None`` for a C controller's
        study), ``diverged`` (the other samples that stopped: they blew up; for a C
        controller every stopped sample) and ``not_converged`` (ran to the end, outside the
        band at the horizon).

        Examples
        --------
        >>> r = robustness("paper_nsmc", samples=4, compiled=False)
        >>> r.failure_tally()["fail_when"]
        {}
        """
        stopped = int(self.diverged.sum())
        not_converged = int((~self.converged & ~self.diverged).sum())
        if self.failed_by is None:
            return {"fail_when": None, "diverged": stopped, "not_converged": not_converged}
        counts = {c: int((self.failed_by == i).sum()) for i, c in enumerate(self.conditions)}
        return {
            "fail_when": counts,
            "diverged": stopped - sum(counts.values()),
            "not_converged": not_converged,
        }

    def probability(self) -> tuple[float, float, float]:
        """P(converged by the horizon): (estimate, Clopper-Pearson low, high)."""
        n, k = self.completed, int(self.converged.sum())
        low, high = clopper_pearson(k, n, self.confidence)
        return k / n, low, high

    def failure_bound(self) -> float:
        """The exact one-sided upper bound of P(fail) at the confidence."""
        return failure_upper_bound(self.failures, self.completed, self.confidence)

    def certified(self) -> bool | None:
        """With a risk asked: whether the study certifies P(fail) <= risk at the confidence
        (``None`` without one)."""
        if self.risk is None:
            return None
        return self.failure_bound() <= self.risk * (1 + 1e-9)

    def quantiles(self, levels: Sequence[float] = (0.5, 0.9, 0.95, 0.99, 1.0)) -> dict:
        """Quantiles of convergence time (inf where not converged by the end) and max error
        (inf where diverged) over the samples."""
        settle = np.where(np.isfinite(self.metrics["convergence_time"]), 0, np.inf)
        settle = np.nan_to_num(self.metrics["convergence_time"], nan=0.0) + settle
        settle[self.diverged] = np.inf
        error = np.where(self.diverged, np.inf, self.metrics["max_error"])
        out: dict[str, dict[str, float | None]] = {}
        for name, values in (("convergence_time", settle), ("max_error", error)):
            out[name] = {
                f"q{round(100 * q):g}": _finite_or_none(
                    float(np.quantile(values, q, method="inverted_cdf"))
                )
                for q in levels
            }
        return out

    def worst(self, count: int = 5) -> list[int]:
        """Positions (in `indices`) of the worst samples: diverged first (earliest), then
        those not converged by the horizon (never converged first, then the latest to settle;
        ties by the largest max error), then the converged ones (slowest first)."""
        settle = np.nan_to_num(self.metrics["convergence_time"], nan=np.inf)
        error = np.nan_to_num(self.metrics["max_error"], nan=np.inf)
        # lexsort's last key is the primary one
        key = np.lexsort(
            (-error, -settle, self.converged, np.where(self.diverged, self.bad_time, np.inf))
        )
        return [int(i) for i in key[:count]]

    def worst_design(self, position: int) -> dict[str, Any]:
        """The design document of one sample: its initial state, plant values, disturbance
        scales, noise and sample time written into ``[scenario]`` and ``[plant]``, the
        ``[uncertainty]`` removed. `smc_design.simulate` of it reproduces the sample."""
        return sample_document(
            self.design, self.names, self.values[position], int(self.noise_seeds[position])
        )

    def summary(self) -> dict[str, Any]:
        """The study's figures as plain data (``smc-design robust --json``)."""
        estimate, low, high = self.probability()
        certificate: dict[str, Any] = {
            "failure_upper_bound": self.failure_bound(),
            "confidence": self.confidence,
        }
        if self.risk is not None:
            certificate.update(
                risk=self.risk,
                certified=self.certified(),
                samples_for_zero_failures=zero_failure_samples(self.risk, self.confidence),
            )
        return {
            "design": self.design.name,
            "seed": self.seed,
            "samples": self.asked,
            "completed": self.completed,
            "interrupted": self.interrupted,
            "horizon_s": self.horizon,
            "converged": int(self.converged.sum()),
            "diverged": int(self.diverged.sum()),
            "divergences": {str(k): v for k, v in self.divergences.items()},
            "failures": self.failures,
            "failure_tally": self.failure_tally(),
            "p_converged": {"estimate": estimate, "low": low, "high": high},
            "certificate": certificate,
            "quantiles": self.quantiles(),
            "uncertainty": {
                n: self.design.uncertainty.quantities[n].describe()  # type: ignore[union-attr]
                for n in self.names
            },
            "wall_s": self.wall_s,
            "scheduler": self.scheduler,
            "controller": self.controller_summary(),
        }

    def controller_summary(self) -> dict[str, Any]:
        """What computed the commands: ``kind`` (`controller`), and for a C controller
        ``refused_samples`` and ``refused_updates`` (samples where, and updates at which,
        the C refused finite inputs: see `refused`) and ``refused_diverged`` (how many of
        those samples diverged: a run that blew up is refused at every update after)."""
        if self.refused is None:
            return {"kind": self.controller}
        refused = self.refused > 0
        return {
            "kind": self.controller,
            "refused_samples": int(refused.sum()),
            "refused_updates": int(self.refused.sum()),
            "refused_diverged": int((refused & self.diverged).sum()),
        }

    def describe(self) -> str:
        """The study in a few lines (what ``smc-design robust`` prints)."""
        estimate, low, high = self.probability()
        percent = 100 * self.confidence
        run_by = "" if self.refused is None else f" ({self.controller} controller)"
        lines = [
            f"robust {self.design.name}{run_by}: {self.completed} of {self.asked} samples"
            f" (seed {self.seed}, {self.scheduler}, {self.wall_s:.1f} s)"
            + (" - interrupted" if self.interrupted else ""),
            "  uncertain     "
            + "; ".join(
                f"{n} {self.design.uncertainty.quantities[n].describe()}"  # type: ignore[union-attr]
                for n in self.names
            ),
            f"  converged     {int(self.converged.sum())} of {self.completed} by"
            f" {self.horizon:g} s ({self.design.tracking.describe()} from then on):"
            f" P = {100 * estimate:.2f} %, {percent:g} % Clopper-Pearson interval"
            f" [{100 * low:.2f} %, {100 * high:.2f} %]",
            f"  failures      {self.failures} ({self._stopped()}):"
            f" P(fail) <= {100 * self.failure_bound():.3g} % at {percent:g} % confidence",
        ]
        lines += self._tally_lines()
        if self.refused is not None:
            refused = self.controller_summary()
            lines.append(
                f"  C refused     {refused['refused_updates']} updates in"
                f" {refused['refused_samples']} samples, {refused['refused_diverged']} of them"
                " diverged (a nonzero code on finite inputs: the command zeros)"
            )
        if self.risk is not None:
            needed = zero_failure_samples(self.risk, self.confidence)
            verdict = (
                "certified"
                if self.certified()
                else f"NOT certified ({self.failures} failures in {self.completed} runs)"
            )
            lines.append(
                f"  certificate   P(fail) <= {self.risk:g} at {percent:g} %: zero failures in"
                f" N = ceil(ln(1/{1 - self.confidence:.3g}) / ln(1/(1 - {self.risk:g}))) ="
                f" {needed} runs prove it: {verdict}"
            )
        quantiles = self.quantiles()
        scale, unit = self.design.tracking.display

        def seconds(v: float | None) -> str:
            return "not converged" if v is None else f"{v:.3g} s"

        lost = "stopped" if self.conditions else "diverged"  # a fail_when stop is no blow-up

        def error(v: float | None) -> str:
            return lost if v is None else f"{v * scale:.3g} {unit}".strip()

        for name, show in (("convergence_time", seconds), ("max_error", error)):
            row = quantiles[name]
            lines.append(
                f"  {name.replace('_', ' '):<13} median {show(row['q50'])}, q95"
                f" {show(row['q95'])}, q99 {show(row['q99'])}, max {show(row['q100'])}"
            )
        for rank, k in enumerate(self.worst(3), 1):
            lines.append(f"  worst {rank}       sample {int(self.indices[k])}: {self.outcome(k)}")
        return "\n".join(lines)

    def _tally_lines(self) -> list[str]:
        """The report's line of the ``fail_when`` tally ([] without conditions)."""
        tally = self.failure_tally()
        if not self.conditions:
            return []
        if tally["fail_when"] is None:
            return [
                "  failed when   not told apart from divergence in a C controller's study"
                " ([scenario] fail_when)"
            ]
        counts = ", ".join(f"{c}: {n}" for c, n in tally["fail_when"].items())
        return [
            f"  failed when   {counts} ([scenario] fail_when); {tally['diverged']} diverged"
            f" otherwise, {tally['not_converged']} not converged"
        ]

    def _stopped(self) -> str:
        """How many runs stopped early, and why where that is known: ``7 diverged``, or
        ``5 failed a fail_when condition, 2 diverged otherwise``."""
        stopped = int(self.diverged.sum())
        if self.failed_by is None or not self.conditions:
            return f"{stopped} diverged"
        failed = int((self.failed_by >= 0).sum())
        return f"{failed} failed a fail_when condition, {stopped - failed} diverged otherwise"

    def outcome(self, k: int) -> str:
        """What became of the sample at position ``k``, in words (a diverged sample's reason
        when it was examined, see `divergences`, or the ``fail_when`` condition that ended
        it)."""
        if self.diverged[k]:
            when = f"t = {self.bad_time[k]:.4g} s"
            if self.failed_by is not None and self.failed_by[k] >= 0:
                condition = self.conditions[self.failed_by[k]]
                return f"failed at {when}: {condition} ([scenario] fail_when)"
            reason = self.divergences.get(int(self.indices[k]), "")
            if reason.startswith(("diverged at ", "failed at ")):
                return reason  # the sample's own run, which says when and what
            return f"diverged at {when}" + (f" ({reason})" if reason else "")
        scale, unit = self.design.tracking.display
        error = f"max error {self.metrics['max_error'][k] * scale:.3g} {unit}".strip()
        settle = self.metrics["convergence_time"][k]
        if not self.converged[k]:
            return f"not converged by {self.horizon:g} s, {error}"
        return f"converged at {settle:.3g} s, {error}"

    def write(self, out: OutputFolder | str | os.PathLike[str], worst: int = 5) -> list[Path]:
        """Write `ROBUSTNESS_FILES` and the ``worst`` worst samples as design files
        (``worst/worst_01.toml``, ...) into ``out`` (an `OutputFolder`, or a folder's path:
        its files of those names that smc-design did not write are refused); returns the
        paths.

        A worst sample whose design file the loader would refuse (a value no design file
        holds: a disturbance scale whose product with the scenario's disturbance is beyond a
        double) is not written: a `WorstCaseWarning` says so, and its row in
        ``summary.json`` has ``file`` null and ``not_written`` the loader's reason."""
        worst = check_worst(worst)
        if not isinstance(out, OutputFolder):
            out = OutputFolder(out)
        # the files belong together: a Ctrl-C waits for the last (one had left nothing of a
        # finished study, or a summary naming worst files never written); and the summary
        # comes last, after what it names
        with signals_held():
            return self._write(out, worst)

    def _write(self, out: OutputFolder, worst: int) -> list[Path]:
        from ..figures.robustness import plot_robustness
        from ..figures.trajectories import save_figure

        folder = out.folder("worst") if worst else None
        if folder is not None:
            folder.check(f"worst_{k:02d}.toml" for k in range(1, worst + 1))
        out.check(ROBUSTNESS_FILES)
        positions = self.worst(worst)
        refusals = [self.worst_refusal(k) for k in positions]
        summary = {**self.summary(), "worst": self._worst_rows(worst, refusals)}
        files = []
        files.append(out.write_text("samples.csv", self._csv()))
        for rank, (k, refusal) in enumerate(zip(positions, refusals), 1):
            if folder is None:
                break
            name = f"worst_{rank:02d}.toml"
            if refusal:
                warnings.warn(
                    WorstCaseWarning(
                        f"worst/{name} not written: sample {int(self.indices[k])}'s values"
                        f" do not fit in a design file ({refusal}); they are in summary.json"
                    ),
                    stacklevel=caller_stacklevel(),
                )
                continue
            files.append(folder.write_text(name, self.worst_text(k, rank)))
        for name, figure in plot_robustness(self).items():
            files.append(out.save(f"{name}.png", lambda path, f=figure: save_figure(f, path)))
        text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
        files.insert(0, out.write_text("summary.json", text))
        return files

    def worst_refusal(self, position: int) -> str:
        """Why the loader refuses the design file of the sample at ``position``
        (`worst_design`), '' when it reads it: a value no design file holds (a disturbance
        scale times a disturbance beyond a double) cannot be written faithfully."""
        try:
            load_design(self.worst_design(position))
        except DesignError as exc:
            return str(exc)
        return ""

    def _worst_rows(self, count: int, refusals: Sequence[str] = ()) -> list[dict[str, Any]]:
        rows = []
        for rank, k in enumerate(self.worst(count), 1):
            refusal = refusals[rank - 1] if rank <= len(refusals) else ""
            row = {
                "rank": rank,
                "sample": int(self.indices[k]),
                "outcome": self.outcome(k),
                "values": {n: float(self.values[k, j]) for j, n in enumerate(self.names)},
                "noise_seed": int(self.noise_seeds[k]),
                "file": None if refusal else f"worst/worst_{rank:02d}.toml",
            }
            if refusal:
                row["not_written"] = refusal
            rows.append(row)
        return rows

    def worst_text(self, position: int, rank: int = 1) -> str:
        """The design file of one sample, with a header saying where it came from."""
        values = ", ".join(
            f"{n} = {self.values[position, j]:.6g}" for j, n in enumerate(self.names)
        )
        header = (
            f"# Sample {int(self.indices[position])} (worst {rank}) of the robustness study of"
            f" {self.design.name}, seed {self.seed}: {self.outcome(position)}.\n"
            f"# Its values: {values}.\n"
            "# `smc-design simulate` of this file reproduces the sample.\n"
        )
        return header + toml_document(self.worst_design(position))

    def _csv(self) -> str:
        table = self.samples_table()
        rows = [",".join(table)]
        for i in range(self.completed):
            rows.append(",".join(_csv_cell(column[i]) for column in table.values()))
        return "\n".join(rows) + "\n"

    def samples_table(self) -> dict[str, np.ndarray]:
        """Per-sample columns: index, values, noise seed, metrics, diverged, converged."""
        columns: dict[str, np.ndarray] = {"sample": self.indices}
        columns.update({n: self.values[:, k] for k, n in enumerate(self.names)})
        columns["noise_seed"] = self.noise_seeds
        columns.update(self.metrics)
        columns["diverged"] = self.diverged
        columns["converged"] = self.converged
        if self.refused is not None:
            columns["refused_updates"] = self.refused
        return columns


def check_worst(worst: Any) -> int:
    """``worst`` as a count of worst samples to write, or a `DesignError` naming it."""
    worst = plain_number(worst)
    if isinstance(worst, bool) or not isinstance(worst, int) or not 0 <= worst <= MAX_WORST:
        raise DesignError("worst", f"expected an integer in [0, {MAX_WORST}], got {worst!r}")
    return worst


def _csv_cell(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    return "" if math.isnan(value) else repr(value)


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def sample_document(
    design: Design, names: Sequence[str], values: Sequence[float], noise_seed: int
) -> dict[str, Any]:
    """The design document of one sample of its ``[uncertainty]`` (see
    `RobustnessResult.worst_design`)."""
    document = _document_copy(design)
    document.pop("uncertainty", None)
    scenario = document.setdefault("scenario", {})
    plant = design.plant
    given = design.scenario.initial_blocks() if design.scenario else {}
    blocks = {k: list(v) for k, v in {**plant.initial_defaults, **given}.items()}
    noise = dict(design.scenario.noise) if design.scenario else {}
    sensors = design.sensing
    measured_noise = dict(sensors.noise) if sensors else {}
    for name, value in zip(names, values):
        group, _, item = name.partition(".")
        value = float(value)
        if group == "initial":
            for key, entries in plant.initial.items():
                if item in entries:
                    blocks[key][entries.index(item)] = value
                    scenario[key] = blocks[key]
        elif group == "plant":
            document.setdefault("plant", {}).setdefault("parameters", {})[item] = value
        elif group == "disturbance":
            scenario["disturbance"] = dict(scenario.get("disturbance", {}))
            scenario["disturbance"][item] = f"{value!r}*({scenario['disturbance'][item]})"
        elif group == "noise" and sensors is not None and item in measured_noise:
            measured_noise[item] = value  # the sensors' own noise is what the loop uses
        elif group == "noise":
            noise[item] = value
        elif group == "quantization":
            document["measurements"]["quantization"] = {
                **document["measurements"].get("quantization", {}),
                item: value,
            }
        elif name == "sample_time":
            scenario["sample_time"] = value
    if sensors is not None and measured_noise:
        document["measurements"]["noise"] = measured_noise
    if noise or (sensors is not None and measured_noise):
        scenario["noise"] = {"std": noise, "seed": noise_seed}
    return document


# -- running ---------------------------------------------------------------------------------


def _chunks(count: int, size: int) -> list[np.ndarray]:
    return [np.arange(lo, min(lo + size, count)) for lo in range(0, count, size)]


def _run_local(
    runner: SampleRunner,
    seed: int,
    chunks: list[np.ndarray],
    done: Callable[[dict], None],
    stop: list[bool],
) -> None:
    for indices in chunks:
        if stop:
            return
        done(runner.run(seed, indices))


def _run_dask(
    spec: StudySpec,
    chunks: list[np.ndarray],
    done: Callable[[dict], None],
    stop: list[bool],
    address: str,
) -> None:
    from .cluster import connect, each_completed

    with connect(address) as client:
        threads = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
        samples = sum(len(c) for c in chunks)
        # at least a few tasks per worker thread, so that a small study uses every worker
        size = min(len(chunks[0]), max(10, -(-samples // (4 * max(threads, 1)))))
        for result in each_completed(client, run_chunk, spec, _chunks(samples, size), stop):
            done(result)


def robustness(
    design: Design | str,
    samples: int | None = None,
    seed: int | None = None,
    scheduler: str | None = None,
    risk: float | None = None,
    confidence: float = 0.95,
    chunk: int = DEFAULT_CHUNK,
    progress: Progress | None = None,
    compiled: bool | None = None,
    controller: GeneratedController | None = None,
) -> RobustnessResult:
    """A Monte Carlo robustness study of a design over its ``[uncertainty]``.

    Parameters
    ----------
    design
        A `Design`, a path or a built-in name, with an ``[uncertainty]`` table.
    samples
        How many samples (``[uncertainty] samples`` when ``None``); not with ``risk``.
    seed
        The study's seed (``[uncertainty] seed`` when ``None``).
    scheduler
        The address of a Dask distributed scheduler (``tcp://host:8786``), or ``None`` for
        the local machine (also when ``DASK_SCHEDULER_ADDRESS`` is unset).
    risk
        Certify P(fail) <= ``risk`` at ``confidence``: the sample count is the fewest whose
        zero failures prove it, N = ceil(ln(1/delta) / ln(1/(1 - risk))), delta =
        1 - confidence.
    confidence
        Of the Clopper-Pearson interval, the failure bound and the certificate.
    chunk
        Samples per task.
    progress
        Called with (samples done, samples asked) after each chunk.
    compiled
        JIT-compile the loop (``None``: when gcc is on the PATH).
    controller
        A generated C controller (`smc_design.simulation.GeneratedController`, from
        ``codegen.certify.generated_controller``) that computes the command at each
        controller update instead of the Python law, in the native driver (gcc needed;
        ``compiled=False`` is refused). A continuous controller is sampled every dt
        (`sampled_design`): compare it with the law's study of that design.

    Returns
    -------
    RobustnessResult
        On Ctrl-C, what finished (``interrupted`` true).

    Examples
    --------
    >>> r = robustness("paper_nsmc", samples=4, compiled=False)
    >>> r.completed, r.summary()["samples"]
    (4, 4)
    """
    start = time.perf_counter()
    design = as_design(design)
    if controller is not None:
        if compiled is False:
            raise DesignError(
                "compiled", "a C controller runs in the native driver: not with compiled=False"
            )
        design = sampled_design(design)
    runner = SampleRunner(design, compiled, controller=controller)  # refuses no [uncertainty]
    uncertainty = runner.uncertainty
    confidence = check_probability(confidence, "confidence")
    if risk is not None:
        risk = check_probability(risk, "risk")
    samples, where = _study_samples(uncertainty, samples, risk, confidence)
    seed = whole_number(uncertainty.seed if seed is None else seed, "seed", 0)
    chunk = whole_number(chunk, "chunk", 1)
    _check_work(samples, runner.scenario.steps, where)
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        # an empty address ran the study here, as if none had been given
        raise DesignError("scheduler", f"{scheduler!r}: give the address host:port (or none)")
    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    spec = StudySpec(_document_copy(design), seed, compiled, controller)
    results: list[dict] = []
    finished = [0]

    timings: list[np.ndarray] = []

    def done(result: dict) -> None:
        if CHUNK_SECONDS in result:
            timings.append(result.pop(CHUNK_SECONDS))
        results.append(result)
        finished[0] += len(result["indices"])
        if progress is not None:
            progress(finished[0], samples)

    stop: list[bool] = []
    interrupted = False
    chunks = _chunks(samples, runner.chunk_size(chunk))
    try:
        with _stopping_on_ctrl_c(stop):
            if address:
                _run_dask(spec, chunks, done, stop, address)
            else:
                _run_local(runner, seed, chunks, done, stop)
    except KeyboardInterrupt:
        interrupted = True
    interrupted = interrupted or bool(stop)
    if not results:
        if interrupted:
            raise KeyboardInterrupt
        raise DesignError("samples", "no sample ran")  # pragma: no cover
    late: list[bool] = []
    # every sample has finished: a Ctrl-C now is noted, and the study still returned whole
    # (one here had lost 4000 finished samples); a second one stops at once
    with _stopping_on_ctrl_c(late):
        merged = _merge(results)
        divergences = {}
        if controller is None:  # the replay of a sample is the Python law's
            divergences = _explain_divergences(design, uncertainty.names, merged)
    interrupted = interrupted or bool(late)
    if interrupted:
        forget_signals()  # handled: the finished samples are the result
    return RobustnessResult(
        design=design,
        seed=seed,
        asked=samples,
        indices=merged["indices"],
        names=uncertainty.names,
        values=merged["values"],
        noise_seeds=merged["noise_seeds"],
        metrics={n: merged[n] for n in METRIC_NAMES},
        bad_time=merged["bad_time"],
        time=runner.time_grid,
        envelope=merged["envelope"],
        horizon=uncertainty.horizon,
        confidence=confidence,
        risk=risk,
        interrupted=interrupted,
        wall_s=time.perf_counter() - start,
        scheduler=address or "local",
        divergences=divergences,
        controller="law" if controller is None else controller.label,
        refused=merged.get("refused_updates"),
        failed_by=merged["failed_by"] if controller is None else None,
        chunk_seconds=np.array(timings) if timings else None,
    )


def check_study_size(
    design: Design | str,
    samples: int | None = None,
    risk: float | None = None,
    confidence: float = 0.95,
) -> None:
    """Refuse, before any work, a study of ``design`` that `robustness` would refuse for its
    size: more than `MAX_SAMPLES` samples, or more than `MAX_STUDY_STEPS` closed-loop steps
    (samples x steps per run); the `DesignError` names ``samples``, ``risk`` (which set
    the count) or ``uncertainty.samples``. What `smc-design robust` checks before it
    generates a C controller.

    Examples
    --------
    >>> check_study_size("paper_nsmc", samples=100_000)  # 10^4 steps each: within the bound
    >>> check_study_size("paper_nsmc", samples=200_000)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: samples: 200000 samples: at most 100000 per study ...
    """
    design = as_design(design)
    if design.uncertainty is None or design.scenario is None:
        raise DesignError(
            "uncertainty",
            "missing: a robustness study needs an [uncertainty] table (docs/schema.md)",
        )
    confidence = check_probability(confidence, "confidence")
    if risk is not None:
        risk = check_probability(risk, "risk")
    count, where = _study_samples(design.uncertainty, samples, risk, confidence)
    _check_work(count, design.scenario.steps, where)


def _study_samples(
    uncertainty: Uncertainty, samples: int | None, risk: float | None, confidence: float
) -> tuple[int, str]:
    """The study's sample count and the field that set it (``samples``, ``risk`` or
    ``uncertainty.samples``), checked against `MAX_SAMPLES`."""
    if risk is not None:
        if samples is not None:
            raise DesignError("samples", "give samples or risk (which sets the count), not both")
        count = zero_failure_samples(risk, confidence)
        if count > MAX_SAMPLES:
            raise DesignError(
                "risk",
                f"certifying P(fail) <= {risk:g} at {confidence:g} takes {float(count):.3g} runs:"
                " at most"
                f" {MAX_SAMPLES} per study",
            )
        return count, "risk"
    if samples is None:
        return uncertainty.samples, "uncertainty.samples"
    samples = whole_number(samples, "samples", 1)
    if samples > MAX_SAMPLES:
        raise DesignError(
            "samples",
            f"{samples} samples: at most {MAX_SAMPLES} per study (each keeps its error"
            " envelope); run several studies with different seeds",
        )
    return samples, "samples"


def _check_work(samples: int, steps: int, where: str) -> None:
    """Refuse a study of more than `MAX_STUDY_STEPS` closed-loop steps, naming the field that
    set its sample count."""
    if samples * steps > MAX_STUDY_STEPS:
        raise DesignError(
            where,
            f"{samples} samples of {steps} steps are {samples * steps:.3g} closed-loop steps:"
            f" at most {MAX_STUDY_STEPS:.0e} closed-loop steps per study (fewer samples, a"
            " shorter [scenario] duration or a larger dt; or several studies with different"
            " seeds)",
        )


def sampled_design(design: Design) -> Design:
    """The design with its controller sampled every dt where its ``[scenario]`` has no
    ``sample_time`` (the design itself otherwise): how a generated C controller runs (one
    command per update, held until the next), and so the law it is compared with.

    Examples
    --------
    >>> sampled_design(load_design("paper_nsmc")).scenario.sample_time
    0.001
    """
    scenario = design.scenario
    if scenario is None or scenario.sample_time is not None:
        return design
    document = _document_copy(design)
    document.setdefault("scenario", {})["sample_time"] = sampled(scenario).sample_time
    return load_design(document)


def _explain_divergences(
    design: Design, names: list[str], merged: dict[str, np.ndarray]
) -> dict[int, str]:
    """Why the earliest diverged samples diverged: each simulated on its own, whose error
    names the state that ran away and, for a numerical divergence, the dt that works."""
    from ..simulation.loop import SimulationError, simulate

    diverged = np.flatnonzero(np.isfinite(merged["bad_time"]))
    earliest = diverged[np.argsort(merged["bad_time"][diverged], kind="stable")]
    out = {}
    for k in earliest[:EXPLAINED_DIVERGENCES]:
        seed = int(merged["noise_seeds"][k])
        document = sample_document(design, names, merged["values"][k], seed)
        try:
            simulate(load_design(document))
        except SimulationError as exc:  # "diverged at ...: x = ...; why" without the name
            out[int(merged["indices"][k])] = str(exc).removeprefix(f"simulation of {design.name} ")
        except DesignError as exc:  # best effort: the study's results stand without it
            out[int(merged["indices"][k])] = f"its design file does not load: {exc}"
    return out


def _merge(results: list[dict]) -> dict[str, np.ndarray]:
    """The chunks' results in sample order (each sample once)."""
    order = np.argsort(np.concatenate([r["indices"] for r in results]), kind="stable")
    merged = {}
    for key in results[0]:
        merged[key] = np.concatenate([r[key] for r in results])[order]
    if np.unique(merged["indices"]).size != merged["indices"].size:  # pragma: no cover
        raise RuntimeError("a sample was counted twice")
    return merged


def _document_copy(design: Design) -> dict[str, Any]:
    """A deep copy of the design's document; its ``[outer] design`` path is already absolute
    (`load_design`), so a worker in another folder reads the same file."""
    return json.loads(json.dumps(design.document))


def _stopping_on_ctrl_c(stop: list[bool]) -> contextlib.AbstractContextManager[None]:
    """Turn a Ctrl-C into a request to stop after the chunk that is running (the native
    driver cannot be interrupted inside a chunk); a second Ctrl-C stops at once."""

    def press(count: int) -> None:
        if count > 1:
            raise KeyboardInterrupt
        stop.append(True)

    return handling_ctrl_c(press)
