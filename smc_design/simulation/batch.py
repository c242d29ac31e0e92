"""Many runs of one closed loop in compiled batches: the folded CasADi rollout mapped over
runs, or the generated step in a native C driver on every core; metrics only, or the runs.
With a `GeneratedController`, the generated C controller runs the loop instead of the Python
law (`Batch` with ``controller``, always in the native driver).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi
import numpy as np

from ..core.errors import DesignError, ToolchainError
from ..core.integrators import Adaptive
from ..core.numbers import whole_number
from ..schema.design import Design, as_design
from ..schema.scenario import Scenario
from ..synthesis.law import ControlLaw
from . import native
from .loop import (
    MAX_TRAJECTORY_BYTES,
    ClosedLoop,
    SeededNoise,
    SimulationError,
    SimulationResult,
    reference_vector,
)
from .metrics import METRIC_NAMES, metrics_from_accumulator
from .native import GeneratedController, NativeBatch, NativeControllerBatch, native_available

Noise = np.ndarray | SeededNoise | None
"""The noise of runs: none, an array (runs, samples, n_signals), or seeded
(`ClosedLoop.seeded_noise`: the native driver draws it in C, any other path as an array)."""

__all__ = ["Batch", "BatchResult", "simulate_batch"]


class Batch:
    """The batch runners of one `ClosedLoop` (compiled once, reused for every call).

    Parameters
    ----------
    loop
        The closed loop; its integrator must be foldable (an explicit method).
    threads
        Threads of the native driver (every core when ``None``).
    controller
        A generated C controller that computes the command at each controller update in
        place of the Python law (``None``: the law); the loop must be sampled, and its
        arrays in the loop's order (`GeneratedController.check_signals`).
    """

    def __init__(
        self,
        loop: ClosedLoop,
        threads: int | None = None,
        controller: GeneratedController | None = None,
    ) -> None:
        self.loop = loop
        self.threads = threads
        self.controller = controller
        self._mapped: dict[tuple[str, int], casadi.Function] = {}
        self._native: NativeBatch | None = None
        self._controlled: NativeControllerBatch | None = None
        self._conditions: casadi.Function | None = None
        self._conditions_native: NativeBatch | None = None
        if controller is not None:
            _check_controller(loop, controller)

    def run_metrics(
        self, parameters: np.ndarray, scenarios: Sequence[Scenario]
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Metrics of many runs without their trajectories: (metrics, first bad time or inf).

        Compiled loops run the generated step in a native C driver on every core; otherwise
        CasADi's folded rollout is mapped over the runs.
        """
        loop = self.loop
        starts = np.stack([loop.metric_start(sc) for sc in scenarios])
        noise = None
        if levels := loop.noise_levels():
            noise = loop.seeded_noise([sc.noise_seed for sc in scenarios], [levels] * len(starts))
        values, bad_time, _ = self.run_accumulated(starts, parameters, noise)
        return values, bad_time

    def run_accumulated(
        self,
        starts: np.ndarray,
        parameters: np.ndarray,
        noise: Noise = None,
        stride: int = 0,
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray | None]:
        """(metrics, first bad time or inf, tracking errors) of runs given as arrays.

        Parameters
        ----------
        starts
            (runs, metric_layout size): `ClosedLoop.metric_start` of each run.
        parameters
            (runs, n_parameters) in the order of `ClosedLoop.parameter_names`.
        noise
            ``None`` (no measurement noise), (runs, samples, n_states), or a `SeededNoise`:
            the native driver draws each run's in C where it can
            (`NativeBatch.draws_noise`), otherwise it is drawn here as the array, the same
            numbers.
        stride
            With ``stride`` > 0, also the tracking error at samples 0, stride, 2 stride, ...
            of each run (runs, count); ``None`` otherwise.

        With a `controller`, the metrics also hold ``refused_updates``: per run, the
        controller updates at which the C returned a nonzero code on finite inputs (its
        command all zeros there, as the C ABI says).
        """
        loop = self.loop
        parameters = np.atleast_2d(np.asarray(parameters, float))
        refused = None
        if self.controller is not None:
            finals, probes, refused = self._run_controller(
                self.controller, starts, parameters, noise, stride
            )
        elif loop.jit_options and native_available():
            finals, probes = self._run_native(starts, parameters, noise, stride)
        else:
            finals, probes = self._run_folded(starts, parameters, _noise_array(noise), stride)
        values, bad_time = metrics_from_accumulator(
            loop.accumulator_layout, loop.accumulator(finals.T), loop.time_grid()
        )
        if refused is not None:
            values["refused_updates"] = refused
        return values, bad_time, probes

    def failure_conditions(
        self, starts: np.ndarray, parameters: np.ndarray, noise: Noise = None
    ) -> np.ndarray:
        """Per run (given as the arrays of `run_accumulated`), the position in the
        scenario's ``fail_when`` of the condition that ended it, -1 where none did (it ran to
        its end, or blew up before a condition held), as `ClosedLoop.check_finite` judges a
        single run: the runs again, with a step that also keeps the first condition that held
        and when (`_condition_step`). Their other numbers are not touched. The Python law's
        loop only: not with a `controller`."""
        loop = self.loop
        count = len(starts)
        if not loop.scenario.fail_when or not count:
            return np.full(count, -1)
        if self.controller is not None:
            raise DesignError(
                "controller", "the failure conditions of a C controller's runs are not replayed"
            )
        kept = np.tile([0.0, np.inf], (count, 1))  # no condition yet, held at no time
        extended = np.hstack([np.asarray(starts, float), kept])
        parameters = np.atleast_2d(np.asarray(parameters, float))
        finals = self._condition_finals(extended, parameters, noise)
        size = loop.metric_layout.size
        _, bad_time = metrics_from_accumulator(
            loop.accumulator_layout, loop.accumulator(finals[:, :size].T), loop.time_grid()
        )
        which, held = finals[:, size], finals[:, size + 1]
        return np.where((which > 0) & (held <= bad_time), which - 1, -1).astype(int)

    def _condition_step(self) -> casadi.Function:
        """`ClosedLoop.step_with_probe` on ``(z_acc, which, when)``: also keeps the first
        ``fail_when`` condition that held (1 + its position; 0: none yet) and the time it
        did. The loop's own numbers are those of its step."""
        if self._conditions is None:
            loop = self.loop
            step = loop.step_with_probe()
            z_acc = casadi.SX.sym("z", loop.metric_layout.size)
            kept = casadi.SX.sym("kept", 2)
            t, update = casadi.SX.sym("t"), casadi.SX.sym("update")
            w = casadi.SX.sym("w", len(loop.signal_names))
            p = casadi.SX.sym("p", loop.n_parameters)
            advanced, probe = step(z_acc, t, w, update, p)
            values = loop.fail_values(z_acc[: loop.n_state], t)
            which: Any = casadi.SX(0)
            for i in reversed(range(values.numel())):  # the first in order that holds
                which = casadi.if_else(values[i] > 0, i + 1, which)
            fresh = casadi.logic_and(kept[0] == 0, which > 0)
            now = casadi.vertcat(
                casadi.if_else(fresh, which, kept[0]), casadi.if_else(fresh, t, kept[1])
            )
            self._conditions = casadi.Function(
                "step_metrics",
                [casadi.vertcat(z_acc, kept), t, w, update, p],
                [casadi.vertcat(advanced, now), probe],
            )
        return self._conditions

    def _condition_finals(
        self, starts: np.ndarray, parameters: np.ndarray, noise: Noise
    ) -> np.ndarray:
        """The final ``(z_acc, which, when)`` of runs of `_condition_step`: in the native
        driver when the loop is compiled, else CasADi's fold mapped over the runs."""
        loop, step = self.loop, self._condition_step()
        samples = loop.scenario.steps + 1
        if loop.jit_options and native_available():
            if self._conditions_native is None:
                self._conditions_native = NativeBatch(step, samples, loop.scenario.dt)
            finals, _ = _on_native(
                self._conditions_native, loop, starts, parameters, noise, self.threads, 0
            )
            return finals
        noise = _noise_array(noise)
        count = len(starts)
        key = ("conditions", count)
        if key not in self._mapped:
            inputs = [casadi.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(5)]
            one = casadi.Function("conditions", inputs, [step(*inputs)[0]])
            za = casadi.MX.sym("za", step.size1_in(0))
            ts = casadi.MX.sym("t", 1, samples)
            ws = casadi.MX.sym("w", len(loop.signal_names), samples)
            us = casadi.MX.sym("update", 1, samples)
            pm = casadi.MX.sym("p", loop.n_parameters)
            final = one.fold(samples)(za, ts, ws, us, casadi.repmat(pm, 1, samples))
            rollout = loop.function("condition_rollout", [za, ts, ws, us, pm], [final])
            self._mapped[key] = rollout.map(count, "thread", 2)
        out = self._mapped[key](*self._mapped_arguments(starts, parameters, noise))
        return out.full().T

    def _mapped_arguments(
        self, starts: np.ndarray, parameters: np.ndarray, noise: np.ndarray | None
    ) -> tuple[np.ndarray, ...]:
        """The arguments of a rollout mapped over the runs: each run's samples side by side."""
        loop, count = self.loop, len(starts)
        if noise is None:
            noise_row = np.zeros((len(loop.signal_names), count * (loop.scenario.steps + 1)))
        else:
            noise_row = np.hstack(list(np.transpose(noise, (0, 2, 1))))
        return (
            starts.T,
            np.tile(loop.time_grid(), count)[None, :],
            noise_row,
            np.tile(loop.update_flags(), count)[None, :],
            parameters.T,
        )

    def _build_metric_rollout(self, probes: bool) -> casadi.Function:
        loop = self.loop
        samples = loop.scenario.steps + 1
        za = casadi.MX.sym("za", loop.metric_layout.size)
        ts = casadi.MX.sym("t", 1, samples)
        ws = casadi.MX.sym("w", len(loop.signal_names), samples)
        us = casadi.MX.sym("update", 1, samples)
        pm = casadi.MX.sym("p", loop.n_parameters)
        repeated = casadi.repmat(pm, 1, samples)
        if not probes:
            final = loop.step_with_metrics().fold(samples)(za, ts, ws, us, repeated)
            return loop.function("metric_rollout", [za, ts, ws, us, pm], [final])
        every, probe = loop.step_with_probe().mapaccum(samples)(za, ts, ws, us, repeated)
        return loop.function("probe_rollout", [za, ts, ws, us, pm], [every[:, samples - 1], probe])

    def _run_folded(
        self,
        starts: np.ndarray,
        parameters: np.ndarray,
        noise: np.ndarray | None,
        stride: int,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        loop, count = self.loop, len(starts)
        samples = loop.scenario.steps + 1
        key = ("probes" if stride > 0 else "metrics", count)
        if key not in self._mapped:
            rollout = self._build_metric_rollout(stride > 0)
            self._mapped[key] = rollout.map(count, "thread", 2)
        out = self._mapped[key](*self._mapped_arguments(starts, parameters, noise))
        if stride <= 0:
            return out.full().T, None
        finals, probes = out
        probes = np.asarray(probes).reshape(count, samples)[:, ::stride]
        return np.asarray(finals).T, probes

    def _run_native(
        self,
        starts: np.ndarray,
        parameters: np.ndarray,
        noise: Noise,
        stride: int,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        loop = self.loop
        if self._native is None:
            self._native = NativeBatch(
                loop.step_with_probe(), loop.scenario.steps + 1, loop.scenario.dt
            )
        return _on_native(self._native, loop, starts, parameters, noise, self.threads, stride)

    def _run_controller(
        self,
        controller: GeneratedController,
        starts: np.ndarray,
        parameters: np.ndarray,
        noise: Noise,
        stride: int,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        loop = self.loop
        if self._controlled is None:
            if not native_available():
                raise ToolchainError(
                    "the C controller runs in the native driver: no C compiler (gcc or cc) on"
                    " the PATH"
                )
            layout = loop.state_layout
            self._controlled = NativeControllerBatch(
                _controller_read(loop),
                _held_step(loop),
                controller,
                loop.scenario.steps + 1,
                loop.scenario.dt,
                float(loop.scenario.sample_time),  # type: ignore[arg-type]
                {
                    "controller": layout.slice("controller").start,
                    "held": layout.slice("held").start,
                },
            )
        driver, flags = self._controlled, loop.update_flags()
        if isinstance(noise, SeededNoise) and driver.draws_noise and native.DRAW_NOISE:
            return driver.run_drawn(
                starts,
                parameters,
                flags,
                noise.seeds,
                noise.sigmas,
                noise.hold,
                self.threads,
                stride,
            )
        return driver.run(starts, parameters, flags, _noise_array(noise), self.threads, stride)

    def run_many(
        self, parameters: np.ndarray, scenarios: Sequence[Scenario]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Rollouts of several parameter sets and initial conditions in one compiled call
        (one after the other for an adaptive integrator)."""
        if self.controller is not None:
            raise DesignError(
                "controller", "a C controller runs metrics only (run_accumulated), not rollouts"
            )
        loop, count = self.loop, len(scenarios)
        p = np.asarray(parameters, float)
        if isinstance(loop.method, Adaptive):
            return [
                loop.run(p[k], loop.initial_state(sc), loop.noise(sc.noise_seed))
                for k, sc in enumerate(scenarios)
            ]
        key = ("rollout", count)
        if key not in self._mapped:
            self._mapped[key] = loop.full_rollout().map(count, "thread", 2)
        z0 = np.column_stack([loop.initial_state(sc) for sc in scenarios])
        noise = np.hstack([loop.noise(sc.noise_seed) for sc in scenarios])
        before, record = self._mapped[key](
            z0, loop.time_grid()[None, :], noise, loop.update_flags()[None, :], p.T
        )
        n = loop.scenario.steps + 1
        before, record = np.asarray(before), np.asarray(record)
        out = []
        for k in range(count):
            states = np.hstack([z0[:, k : k + 1], before[:, k * n : (k + 1) * n - 1]])
            out.append((states, record[:, k * n : (k + 1) * n]))
        return out


def _noise_array(noise: Noise) -> np.ndarray | None:
    """The noise as an array (runs, samples, n_signals), drawn here when seeded."""
    return noise.array() if isinstance(noise, SeededNoise) else noise


def _on_native(
    driver: NativeBatch,
    loop: ClosedLoop,
    starts: np.ndarray,
    parameters: np.ndarray,
    noise: Noise,
    threads: int | None,
    stride: int,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Runs on a native driver: seeded noise drawn in its C where it draws noise (and
    `native.DRAW_NOISE`), else handed over as an array."""
    flags = loop.update_flags()
    if isinstance(noise, SeededNoise) and driver.draws_noise and native.DRAW_NOISE:
        return driver.run_drawn(
            starts, parameters, flags, noise.seeds, noise.sigmas, noise.hold, threads, stride
        )
    return driver.run(starts, parameters, flags, _noise_array(noise), threads, stride)


def _check_controller(loop: ClosedLoop, controller: GeneratedController) -> None:
    """Refuse a C controller the loop cannot run: a continuous loop (the C is sampled), an
    integrator that does not fold, arrays in another order than the loop's."""
    if not loop.state_layout.count("held"):
        raise DesignError(
            "scenario.sample_time",
            "the C controller is sampled: give [scenario] sample_time (a robustness study"
            " samples a continuous controller every dt)",
        )
    loop.step_with_probe()  # refuses an adaptive integrator, naming it
    law = loop.law
    controller.check_signals(
        {
            "states": law.signal_names,
            "references": law.reference_names,
            "inputs": list(law.inputs),
            "parameters": list(law.parameters),
            "controller_states": list(law.controller_states),
        }
    )


def _controller_read(loop: ClosedLoop) -> casadi.Function:
    """``smc_loop_read(z_acc, t, w, p) -> (y, r)``: what the controller reads at an update,
    the measurement (`ClosedLoop.measurement`: noise and quantization included) and the
    reference vector (`reference_vector`)."""
    z_acc = casadi.SX.sym("z", loop.metric_layout.size)
    t = casadi.SX.sym("t")
    w = casadi.SX.sym("w", len(loop.signal_names))
    p = casadi.SX.sym("p", loop.n_parameters)
    y = loop.measurement(z_acc[: loop.n_state], t, w, p)
    r = casadi.vertcat(casadi.SX(0, 1), reference_vector(loop.scenario, loop.law, t))
    return casadi.Function("smc_loop_read", [z_acc, t, w, p], [y, r])


def _held_step(loop: ClosedLoop) -> casadi.Function:
    """``smc_loop_held(z_acc, t, w, p) -> (z_acc, probe)``: `ClosedLoop.step_with_probe` with
    ``update`` = 0, so the command held in ``z_acc`` drives the plant and the law itself is
    not evaluated (CasADi drops it from the function)."""
    step = loop.step_with_probe()
    z_acc, t, w, _, p = (casadi.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(5))
    advanced, probe = step(z_acc, t, w, 0.0, p)
    return casadi.Function("smc_loop_held", [z_acc, t, w, p], [advanced, probe])


@dataclass(frozen=True, eq=False)
class BatchResult:
    """Many runs of one design: metrics per run, and the runs themselves when kept.

    Attributes
    ----------
    metrics
        Metric name -> array with one entry per run (NaN where a run diverged or, for
        ``convergence_time``, did not converge).
    diverged
        True where a run blew up; `messages` says where and when.
    messages
        The divergence message of each run ('' for the others).
    runs
        The full `SimulationResult` of each run that did not diverge, with ``keep=True``.
    wall_s
        Seconds spent simulating (compilation included).
    """

    metrics: dict[str, np.ndarray]
    diverged: np.ndarray
    messages: list[str]
    runs: list[SimulationResult | None]
    wall_s: float

    def __len__(self) -> int:
        return self.diverged.size


def _structure(scenario: Scenario) -> tuple[Any, ...]:
    """What a compiled closed loop depends on (initial conditions and seeds excluded)."""
    return (
        scenario.duration,
        scenario.dt,
        scenario.sample_time,
        scenario.integrator,
        scenario.rtol,
        scenario.atol,
        tuple(sorted((k, str(v)) for k, v in scenario.references.items())),
        tuple(sorted((k, str(v)) for k, v in scenario.disturbance.items())),
        tuple(sorted(scenario.limits.items())),
        tuple(sorted(scenario.noise.items())),
    )


def simulate_batch(
    design: Design | str,
    scenarios: Sequence[Scenario] | None = None,
    parameters: Sequence[Mapping[str, float]] | np.ndarray | None = None,
    keep: bool = False,
    compiled: bool | None = None,
    chunk: int = 100,
) -> BatchResult:
    """Simulate many scenarios and/or parameter sets of one design in compiled batches.

    Parameters
    ----------
    design
        A `Design`, a path or a built-in name.
    scenarios
        One scenario per run (the design's own when ``None``); runs that share dt, duration,
        integrator, references, disturbances, limits, sampling and noise levels share one
        compiled loop.
    parameters
        One parameter set per run: dicts of overrides, or an array (runs, n_parameters) in the
        law's parameter order. If one of ``scenarios``/``parameters`` has a single entry it is
        used for every run.
    keep
        Keep every run's full trajectories (memory: about 100 kB per second simulated).
    compiled
        JIT-compile the step (needs gcc); ``None``: when gcc is on the PATH.
    chunk
        Runs per compiled call (bounds the memory of one call).

    Divergence is judged by one criterion (`smc_design.simulation.metrics.blown_up`) with or without
    ``keep``; an adaptive integrator runs each run on its own, with the trajectories.

    Examples
    --------
    >>> import numpy as np
    >>> from smc_design import load_design
    >>> law = load_design("paper_nsmc").derive()
    >>> p = np.tile(law.parameter_vector(), (4, 1)); p[:, 0] = [5, 10, 20, 40]  # k1
    >>> batch = simulate_batch("paper_nsmc", parameters=p, compiled=False)
    >>> len(batch), bool(batch.diverged.any())
    (4, False)
    """
    start = time.perf_counter()
    design = as_design(design)
    law = design.derive()
    if isinstance(scenarios, Scenario):  # one scenario where a list of them is asked
        scenarios = [scenarios]
    scenario_list = list(scenarios) if scenarios is not None else [design.scenario]
    if any(s is None for s in scenario_list):
        raise DesignError("scenario", "missing: the design has no [scenario] and none was given")
    if not all(isinstance(s, Scenario) for s in scenario_list):
        raise DesignError("scenarios", "expected Scenario objects (smc_design.parse_scenario)")
    chunk = whole_number(chunk, "chunk", 1)
    p_rows = _parameter_rows(law, parameters)
    count = max(len(scenario_list), len(p_rows))
    if not len(scenario_list) or not len(p_rows):
        raise DesignError(
            "scenarios" if not len(scenario_list) else "parameters",
            "empty: give at least one run (one scenario or one set of parameters)",
        )
    for what, items in (("scenarios", scenario_list), ("parameters", p_rows)):
        if len(items) not in (1, count):
            raise DesignError(what, f"{len(items)} entries, expected 1 or {count}")
    scenario_list = scenario_list * count if len(scenario_list) == 1 else scenario_list
    p_rows = np.repeat(p_rows, count, axis=0) if len(p_rows) == 1 else p_rows

    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, sc in enumerate(scenario_list):
        groups.setdefault(_structure(sc), []).append(i)
    metrics = {name: np.full(count, np.nan) for name in METRIC_NAMES}
    diverged = np.zeros(count, dtype=bool)
    messages = [""] * count
    runs: list[SimulationResult | None] = [None] * count
    for indices in groups.values():
        loop = ClosedLoop.of(design, scenario_list[indices[0]], compiled=compiled)
        batch = Batch(loop)
        trajectories = keep or isinstance(loop.method, Adaptive)
        if trajectories:  # one chunk's runs at a time, and every kept run
            loop.check_trajectory_memory()
            _check_kept_memory(loop, len(indices) if keep else min(chunk, len(indices)))
        for first in range(0, len(indices), chunk):
            block = indices[first : first + chunk]
            block_scenarios = [scenario_list[i] for i in block]
            if not trajectories:
                values, bad_time = batch.run_metrics(p_rows[block], block_scenarios)
                for name in METRIC_NAMES:
                    metrics[name][block] = values[name]
                for j, i in enumerate(block):
                    if np.isfinite(bad_time[j]):
                        diverged[i] = True
                        messages[i] = (
                            f"simulation of {law.name} diverged at t = {bad_time[j]:.4g} s"
                            + _failure_hint(block_scenarios[j])
                        )
                        for name in METRIC_NAMES:
                            metrics[name][i] = np.nan
                continue
            outcome = batch.run_many(p_rows[block], block_scenarios)
            for i, (states, record) in zip(block, outcome):
                try:
                    result = loop.result(states, record)
                except SimulationError as exc:
                    diverged[i], messages[i] = True, str(exc)
                    continue
                for name in METRIC_NAMES:
                    value = result.metrics[name]
                    metrics[name][i] = np.nan if value is None else value
                if keep:
                    runs[i] = result
    return BatchResult(metrics, diverged, messages, runs, time.perf_counter() - start)


def _check_kept_memory(loop: ClosedLoop, runs: int) -> None:
    need = runs * loop.trajectory_bytes()
    if need > MAX_TRAJECTORY_BYTES:
        raise DesignError(
            "keep",
            f"{runs} runs of {loop.scenario.steps} steps keep about {need / 2**30:.1f} GB of"
            f" trajectories: at most {MAX_TRAJECTORY_BYTES / 2**30:g} GB (keep=False keeps"
            " only the metrics)",
        )


def _parameter_rows(law: ControlLaw, parameters: Any) -> np.ndarray:
    """One row of law parameters per entry: a single dict of overrides is one entry (used for
    every run), as a single vector is; every value finite, as `simulate` requires."""
    if parameters is None:
        return law.parameter_vector()[None, :]
    if isinstance(parameters, Mapping):
        parameters = [parameters]
    if isinstance(parameters, np.ndarray):
        try:
            rows = np.atleast_2d(parameters).astype(float)
        except (TypeError, ValueError) as exc:
            raise DesignError("parameters", f"expected an array of numbers ({exc})") from None
        if rows.ndim != 2 or rows.shape[1] != len(law.parameters):
            raise DesignError(
                "parameters",
                f"expected {len(law.parameters)} columns "
                f"({', '.join(law.parameters)}), got an array of shape {rows.shape}",
            )
        bad = np.argwhere(~np.isfinite(rows))
        if bad.size:
            row, column = (int(i) for i in bad[0])
            raise DesignError(
                f"parameters[{row}][{column}]",
                f"{list(law.parameters)[column]} = {rows[row, column]}: must be a finite number",
            )
        return rows
    return np.array([law.parameter_vector(overrides) for overrides in parameters])


def _failure_hint(scenario: Scenario) -> str:
    """What a metrics-only batch knows of why a run stopped where it has failure conditions:
    one held, or the run diverged (simulate the run alone for which)."""
    if not scenario.fail_when:
        return ""
    held = " or ".join(scenario.fail_when)
    return f" (or failed: {held}, [scenario] fail_when)"
