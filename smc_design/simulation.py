"""Closed-loop simulation on the real plant: fixed-step RK4, compiled with CasADi.

For the unicycle the robot pose (eq. 1) and the reference pose are integrated and the error is
computed from them by eq. 4, with the heading error wrapped to [-pi, pi]; a custom model
integrates its error state. The plant receives sat(u) + d(t). The controller is continuous
(evaluated at every RK4 stage) or, with ``sample_time``, sampled and held. The whole rollout is
one CasADi ``mapaccum``: no Python loop per step.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import functools
import gc
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi
import numpy as np

from .backends import sympy_to_casadi
from .design import Design, load_design
from .errors import DesignError
from .files import atomic_path
from .law import ControlLaw
from .metrics import CONVERGENCE_TOLERANCE, METRIC_NAMES, compute_metrics, position_indices
from .native import NativeBatch, native_available
from .scenario import TIME, Scenario

__all__ = [
    "BLOW_UP",
    "BatchResult",
    "ClosedLoop",
    "SimulationError",
    "SimulationResult",
    "simulate",
    "simulate_batch",
]

BLOW_UP = 1e8  # |state| beyond this is divergence, not a result
RK4_STABILITY = 2.78  # RK4 is stable on the negative real axis for dt |lambda| up to 2.785


class SimulationError(RuntimeError):
    """A simulation that diverged; the message names the time and the state."""


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """One closed-loop run.

    Attributes
    ----------
    design
        The design name.
    scenario
        The scenario that was run.
    t
        Sample times, shape (N+1,).
    states
        Error states, shape (N+1, n_states), in `state_names` order (heading error wrapped).
    inputs
        Controller commands before saturation, (N+1, n_inputs).
    commands
        Commands after saturation, (N+1, n_inputs).
    applied
        What the plant received: saturated command plus disturbance.
    surfaces
        Sliding surfaces on the true error, (N+1, n_surfaces).
    poses
        Unicycle only: ``{"robot": (N+1, 3), "reference": (N+1, 3)}`` of [x, y, theta].
    metrics
        ``convergence_time`` (s, ``None`` if not converged), ``max_error`` (m),
        ``itae``, ``effort``, ``chattering`` (DESIGN.md section 5).

    Examples
    --------
    >>> import smc_design
    >>> r = smc_design.simulate("paper_nsmc")
    >>> r.states.shape, round(r.metrics["convergence_time"], 3) < 2
    ((10001, 3), True)
    """

    design: str
    scenario: Scenario
    t: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    commands: np.ndarray
    applied: np.ndarray
    surfaces: np.ndarray
    controller_states: np.ndarray
    poses: dict[str, np.ndarray] | None
    state_names: list[str]
    input_names: list[str]
    metrics: dict[str, float | None] = field(default_factory=dict)

    def columns(self) -> dict[str, np.ndarray]:
        """Every recorded signal by column name, as written to CSV."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        if self.poses is not None:
            for who, names in (
                ("robot", ("x", "y", "theta")),
                ("reference", ("x_r", "y_r", "theta_r")),
            ):
                for i, name in enumerate(names):
                    cols[name] = self.poses[who][:, i]
        for i, name in enumerate(self.state_names):
            cols[name] = self.states[:, i]
        for i, name in enumerate(self.input_names):
            cols[f"{name}_cmd"] = self.inputs[:, i]
            cols[f"{name}_applied"] = self.applied[:, i]
        for i in range(self.surfaces.shape[1]):
            cols[f"s{i + 1}"] = self.surfaces[:, i]
        return cols

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write every signal of `columns` as CSV, atomically; returns the path."""
        columns = self.columns()
        header = ",".join(columns)
        table = np.column_stack(list(columns.values()))
        with atomic_path(path) as temporary:
            np.savetxt(temporary, table, delimiter=",", header=header, comments="", fmt="%.10g")
        return Path(path)

    def plot(self, which: str = "all") -> Any:
        """Figures of the run (matplotlib); see `smc_design.plotting.plot_simulation`."""
        from .plotting import plot_simulation  # matplotlib only when a figure is asked for

        return plot_simulation(self, which)


def _reference_functions(scenario: Scenario, law: ControlLaw, t: Any) -> tuple[Any, Any]:
    """References and their rates at time ``t`` as CasADi vectors, in the law's order."""
    names = law.model.reference_names
    rates = scenario.reference_rates
    values = [sympy_to_casadi(scenario.references[n], {TIME: t}) for n in names]
    derivatives = [sympy_to_casadi(rates[n], {TIME: t}) for n in names]
    return casadi.vertcat(*values, *derivatives), casadi.vertcat(*values)


@contextlib.contextmanager
def _jit_work_directory() -> Iterator[None]:
    """CasADi's JIT writes its C file and library to a global work directory, the current one
    by default, and a killed process leaves them there: use one temporary folder per process
    and restore the caller's setting afterwards."""
    previous = casadi.GlobalOptions.getTempWorkDir()
    casadi.GlobalOptions.setTempWorkDir(_jit_directory() + os.sep)
    try:
        yield
    finally:
        casadi.GlobalOptions.setTempWorkDir(previous)


@functools.cache
def _jit_directory() -> str:
    path = tempfile.mkdtemp(prefix="smc_design_jit_")
    atexit.register(_remove_if_empty, path)
    return path


def _remove_if_empty(path: str) -> None:
    # CasADi deletes its files when its functions die, which can be after atexit: a
    # non-empty folder is left to them (removing it would make CasADi warn on stderr).
    gc.collect()  # functions held only by reference cycles die now, with their files
    with contextlib.suppress(OSError):
        os.rmdir(path)


def _blown_up(states: np.ndarray) -> np.ndarray:
    """Where a state is NaN, infinite or beyond `BLOW_UP`."""
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(states) | (np.abs(states) > BLOW_UP)


def _norm_with_finite_gradient(v: casadi.SX) -> casadi.SX:
    """|v|, whose derivative at v = 0 is 0 rather than 0/0: the gradient method of `tune`
    differentiates the ITAE through runs that reach the reference to the last bit."""
    square = casadi.sumsqr(v)
    positive = square > 0
    return casadi.if_else(positive, casadi.sqrt(casadi.if_else(positive, square, 1.0)), 0.0)


class ClosedLoop:
    """The compiled closed loop of a law on one scenario structure.

    Parameters, initial conditions and measurement noise are inputs of the compiled rollout, so
    one `ClosedLoop` runs many of them (`run_batch`).

    Parameters
    ----------
    law
        The control law.
    scenario
        Gives dt, the number of steps, references, disturbances, limits, sampling.
    compiled
        Compile the step to machine code with CasADi's JIT (needs a C compiler); ``None`` picks
        it when gcc is on the PATH and a batch is run.
    """

    def __init__(self, law: ControlLaw, scenario: Scenario, compiled: bool | None = False) -> None:
        self.law = law
        self.scenario = scenario
        model = law.model
        self.unicycle = model.geometry is not None
        self.n_plant = 6 if self.unicycle else len(model.states)
        self.n_controller = len(law.controller_states)
        self.n_hold = len(model.inputs) if scenario.hold_steps else 0
        self.n_state = self.n_plant + self.n_controller + self.n_hold
        self.n_inputs = len(model.inputs)
        self.n_surfaces = len(law.surfaces)
        self._jit_options: dict[str, Any] = {}
        if compiled or (compiled is None and shutil.which("gcc")):
            self._jit_options = {
                "jit": True,
                "compiler": "shell",
                "jit_options": {"flags": ["-O2", "-march=native"], "verbose": False},
            }
        self.step = self._build_step()
        self._rollout = self._build_rollout(scenario.steps + 1)
        self._batches: dict[int, casadi.Function] = {}
        self._batches_meta: dict[str, casadi.Function] = {}

    def _function(self, name: str, inputs: list[Any], outputs: list[Any]) -> casadi.Function:
        """A CasADi function, compiled when the loop is; the JIT's files go to a private
        temporary folder, not the user's working directory."""
        if not self._jit_options:
            return casadi.Function(name, inputs, outputs)
        with _jit_work_directory():
            return casadi.Function(name, inputs, outputs, self._jit_options)

    # -- the step -----------------------------------------------------------------------------

    def _build_rollout(self, samples: int) -> casadi.Function:
        """All steps in one call. mapaccum maps every non-accumulated input over the steps, so
        the parameter vector is repeated inside the function rather than passed per step."""
        accumulate = self.step.mapaccum(samples)
        z0 = casadi.MX.sym("z0", self.n_state)
        t = casadi.MX.sym("t", 1, samples)
        w = casadi.MX.sym("w", len(self.law.state_names), samples)
        update = casadi.MX.sym("update", 1, samples)
        p = casadi.MX.sym("p", len(self.law.parameters))
        states, record = accumulate(z0, t, w, update, casadi.repmat(p, 1, samples))
        return self._function("rollout", [z0, t, w, update, p], [states, record])

    def _errors(self, z: Any) -> Any:
        if not self.unicycle:
            return z[: self.n_plant]
        x, y, theta, x_r, y_r, theta_r = (z[i] for i in range(6))
        c, s = casadi.cos(theta), casadi.sin(theta)
        dx, dy = x_r - x, y_r - y
        heading = theta_r - theta
        return casadi.vertcat(
            c * dx + s * dy,
            -s * dx + c * dy,
            casadi.atan2(casadi.sin(heading), casadi.cos(heading)),
        )

    def _plant_rates(self, z: Any, u: Any, r: Any, p: Any) -> Any:
        model = self.law.model
        if self.unicycle:
            theta, theta_r = z[2], z[5]
            v_r, omega_r = r[0], r[1]
            return casadi.vertcat(
                u[0] * casadi.cos(theta),
                u[0] * casadi.sin(theta),
                u[1],
                v_r * casadi.cos(theta_r),
                v_r * casadi.sin(theta_r),
                omega_r,
            )
        mapping: dict[Any, Any] = {s: z[i] for i, s in enumerate(model.states)}
        mapping.update({s: u[i] for i, s in enumerate(model.inputs)})
        signals = [*model.references, *model.reference_rates]
        mapping.update({s: r[i] for i, s in enumerate(signals)})
        mapping.update({s: p[i] for i, s in enumerate(self.law.parameter_symbols)})
        return casadi.vertcat(*(sympy_to_casadi(e, mapping) for e in model.dynamics))

    def _build_step(self) -> casadi.Function:
        sc, law = self.scenario, self.law
        dt = sc.dt
        zf = casadi.SX.sym("z", self.n_state)
        t = casadi.SX.sym("t")
        noise = casadi.SX.sym("w", len(law.state_names))
        update = casadi.SX.sym("update")
        p = casadi.SX.sym("p", len(law.parameters))
        low = casadi.DM([sc.limits.get(n, (-math.inf, math.inf))[0] for n in law.model.input_names])
        high = casadi.DM(
            [sc.limits.get(n, (-math.inf, math.inf))[1] for n in law.model.input_names]
        )

        def disturbance(tt: Any) -> Any:
            return casadi.vertcat(
                *(
                    sympy_to_casadi(sc.disturbance[n], {TIME: tt}) if n in sc.disturbance else 0.0
                    for n in law.model.input_names
                )
            )

        def command(z: Any, tt: Any) -> tuple[Any, Any]:
            r, _ = _reference_functions(sc, law, tt)
            c = z[self.n_plant : self.n_plant + self.n_controller]
            u, _, c_rate = law.casadi_expressions(self._errors(z) + noise, r, p, c)
            return u, c_rate

        held = zf[self.n_plant + self.n_controller :]
        fresh, c_rate_now = command(zf, t)
        hold = casadi.if_else(update, fresh, held) if self.n_hold else None

        def rates(z: Any, tt: Any) -> Any:
            u, c_rate = command(z, tt)
            if hold is not None:
                # sampled: the controller's own states move only at its updates, below
                u, c_rate = hold, casadi.SX.zeros(self.n_controller)
            applied = casadi.fmin(casadi.fmax(u, low), high) + disturbance(tt)
            r, _ = _reference_functions(sc, law, tt)
            plant = self._plant_rates(z[: self.n_plant], applied, r, p)
            parts = [plant, c_rate] if self.n_controller else [plant]
            if self.n_hold:
                parts.append(casadi.SX.zeros(self.n_hold))
            return casadi.vertcat(*parts)

        k1 = rates(zf, t)
        k2 = rates(zf + dt / 2 * k1, t + dt / 2)
        k3 = rates(zf + dt / 2 * k2, t + dt / 2)
        k4 = rates(zf + dt * k3, t + dt)
        advanced = zf + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if self.n_hold:
            # what the generated C does at each call: u from the current states, then one
            # explicit Euler step of the states over the sample period
            c_now = zf[self.n_plant : self.n_plant + self.n_controller]
            c_next = casadi.if_else(update, c_now + sc.sample_time * c_rate_now, c_now)
            advanced = casadi.vertcat(advanced[: self.n_plant], c_next, hold)

        errors = self._errors(zf)
        u_now = hold if hold is not None else fresh
        saturated = casadi.fmin(casadi.fmax(u_now, low), high)
        r_now, _ = _reference_functions(sc, law, t)
        c_now = zf[self.n_plant : self.n_plant + self.n_controller]
        _, surfaces, _ = law.casadi_expressions(errors, r_now, p, c_now)
        record = casadi.vertcat(errors, u_now, saturated, saturated + disturbance(t), surfaces)
        # the law appears in the record and in the first RK4 stage: share it
        advanced, record = casadi.cse([advanced, record])
        return casadi.Function(
            "closed_loop_step",
            [zf, t, noise, update, p],
            [advanced, record],
            ["z", "t", "w", "update", "p"],
            ["z_next", "record"],
        )

    # -- running ------------------------------------------------------------------------------

    def initial_state(self, scenario: Scenario | None = None) -> np.ndarray:
        """The full initial state (plant, controller states at 0, held command at 0)."""
        sc = scenario or self.scenario
        plant = [*sc.robot_pose, *sc.reference_pose] if self.unicycle else list(sc.initial_state)
        return np.array(plant + [0.0] * (self.n_controller + self.n_hold))

    def time_grid(self) -> np.ndarray:
        """Sample times 0, dt, ..., duration."""
        return np.arange(self.scenario.steps + 1) * self.scenario.dt

    def update_flags(self) -> np.ndarray:
        """1 where the sampled controller updates (every step when continuous)."""
        steps = np.arange(self.scenario.steps + 1)
        hold = self.scenario.hold_steps
        return (steps % hold == 0).astype(float) if hold else np.ones(steps.size)

    def noise(self, seed: int | None = None) -> np.ndarray:
        """Measurement noise per sample (held between controller updates), (n_states, N+1)."""
        sc = self.scenario
        n = sc.steps + 1
        out = np.zeros((len(self.law.state_names), n))
        if not sc.noise:
            return out
        rng = np.random.default_rng(sc.noise_seed if seed is None else seed)
        hold = max(sc.hold_steps, 1)
        draws = rng.standard_normal((out.shape[0], -(-n // hold)))
        sigma = np.array([sc.noise.get(name, 0.0) for name in self.law.state_names])[:, None]
        return np.repeat(draws * sigma, hold, axis=1)[:, :n]

    def run(
        self,
        parameters: np.ndarray | None = None,
        initial: np.ndarray | None = None,
        noise: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Raw rollout: (full states (n_state, N+1), records (n_record, N+1))."""
        p = self.law.parameter_vector() if parameters is None else np.asarray(parameters, float)
        z0 = self.initial_state() if initial is None else np.asarray(initial, float)
        w = self.noise() if noise is None else noise
        before, record = self._rollout(
            z0, self.time_grid()[None, :], w, self.update_flags()[None, :], p
        )
        states = np.hstack([z0[:, None], np.asarray(before)[:, :-1]])
        return states, np.asarray(record)

    # -- metrics accumulated inside the compiled loop (batches) ----------------------------------

    def _metric_step(self) -> casadi.Function:
        """One sample's contribution to the metrics of `compute_metrics`, as a CasADi update.

        Accumulator: [itae, effort, variation, last time above tolerance, max error over the
        second half, previous t*|pos|, previous |u|^2, previous u..., first bad time].
        """
        nx, nu = len(self.law.state_names), self.n_inputs
        n_acc = 8 + nu
        acc = casadi.SX.sym("acc", n_acc)
        record = casadi.SX.sym("record", self.step.size1_out(1))
        state = casadi.SX.sym("z", self.n_state)
        t = casadi.SX.sym("t")
        dt, end = self.scenario.dt, self.scenario.steps * self.scenario.dt
        position = casadi.vertcat(*(record[i] for i in self.position_indices()))
        error = casadi.mmax(casadi.fabs(position))
        commands = record[nx + nu : nx + 2 * nu]
        itae_now = t * _norm_with_finite_gradient(position)
        effort_now = casadi.sumsqr(commands)
        later = t > 0
        previous_u = acc[7 : 7 + nu]
        # NaN fails every comparison: |z| <= inf is false only for NaN
        not_a_number = casadi.logic_not(casadi.mmin(casadi.fabs(state) <= casadi.inf))
        bad = casadi.logic_or(casadi.mmax(casadi.fabs(state)) > BLOW_UP, not_a_number)
        bad = casadi.logic_or(bad, casadi.mmax(casadi.fabs(record)) > BLOW_UP * 1e3)
        updated = casadi.vertcat(
            acc[0] + casadi.if_else(later, (acc[5] + itae_now) / 2 * dt, 0),
            acc[1] + casadi.if_else(later, (acc[6] + effort_now) / 2 * dt, 0),
            acc[2] + casadi.if_else(later, casadi.sum1(casadi.fabs(commands - previous_u)), 0),
            casadi.if_else(error >= CONVERGENCE_TOLERANCE, t, acc[3]),
            casadi.if_else(t >= end / 2, casadi.fmax(acc[4], error), acc[4]),
            itae_now,
            effort_now,
            commands,
            casadi.if_else(casadi.logic_and(bad, acc[7 + nu] > end + 1), t, acc[7 + nu]),
        )
        return casadi.Function("metric_step", [acc, record, state, t], [updated])

    def step_with_metrics(self) -> casadi.Function:
        """One RK4 step that also updates the metric accumulator.

        Inputs ``(z_acc, t, w, update, p)``, output ``z_acc`` of the next sample, where ``z_acc``
        stacks the loop state and the accumulator (`metric_start`).
        """
        if "step_metrics" not in self._batches_meta:
            metric_step = self._metric_step()
            n_acc = metric_step.size1_in(0)
            zf = casadi.SX.sym("z", self.n_state)
            acc = casadi.SX.sym("acc", n_acc)
            t, update = casadi.SX.sym("t"), casadi.SX.sym("update")
            w = casadi.SX.sym("w", len(self.law.state_names))
            p = casadi.SX.sym("p", len(self.law.parameters))
            advanced, record = self.step(zf, t, w, update, p)
            self._batches_meta["step_metrics"] = casadi.Function(
                "step_metrics",
                [casadi.vertcat(zf, acc), t, w, update, p],
                [casadi.vertcat(advanced, metric_step(acc, record, zf, t))],
            )
        return self._batches_meta["step_metrics"]

    def metric_start(self, scenario: Scenario | None = None) -> np.ndarray:
        """The initial ``z_acc`` of `step_with_metrics` for a scenario."""
        end = self.scenario.steps * self.scenario.dt
        start = np.zeros(8 + self.n_inputs)
        start[3] = -self.scenario.dt  # "last time above tolerance": never yet
        start[-1] = end + 2  # "first bad time": none yet (a time beyond the run)
        return np.concatenate([self.initial_state(scenario), start])

    def _build_metric_rollout(self) -> casadi.Function:
        samples = self.scenario.steps + 1
        combined = self.step_with_metrics()
        n_acc = combined.size1_in(0) - self.n_state
        folded = combined.fold(samples)
        za = casadi.MX.sym("za", self.n_state + n_acc)
        ts = casadi.MX.sym("t", 1, samples)
        ws = casadi.MX.sym("w", len(self.law.state_names), samples)
        us = casadi.MX.sym("update", 1, samples)
        pm = casadi.MX.sym("p", len(self.law.parameters))
        final = folded(za, ts, ws, us, casadi.repmat(pm, 1, samples))
        return self._function("metric_rollout", [za, ts, ws, us, pm], [final[self.n_state :]])

    def run_metrics(
        self, parameters: np.ndarray, scenarios: Sequence[Scenario]
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Metrics of many runs without their trajectories: (metrics, first bad time or inf).

        Compiled loops run the generated step in a native C driver on every core; otherwise
        CasADi's folded rollout is mapped over the runs.
        """
        end = self.scenario.steps * self.scenario.dt
        za = np.column_stack([self.metric_start(sc) for sc in scenarios])
        if self._jit_options and native_available():
            acc = self._run_native(za, parameters, scenarios)
        else:
            acc = self._run_folded(za, parameters, scenarios)
        return self._metrics_from_accumulator(acc, end)

    def _run_folded(
        self, za: np.ndarray, parameters: np.ndarray, scenarios: Sequence[Scenario]
    ) -> np.ndarray:
        count = len(scenarios)
        if -count not in self._batches:
            if "metrics" not in self._batches_meta:
                self._batches_meta["metrics"] = self._build_metric_rollout()
            self._batches[-count] = self._batches_meta["metrics"].map(count, "thread", 2)
        noise = np.hstack([self.noise(sc.noise_seed) for sc in scenarios])
        return self._batches[-count](
            za,
            np.tile(self.time_grid(), count)[None, :],
            noise,
            np.tile(self.update_flags(), count)[None, :],
            np.asarray(parameters, float).T,
        ).full()

    def _run_native(
        self, za: np.ndarray, parameters: np.ndarray, scenarios: Sequence[Scenario]
    ) -> np.ndarray:
        if "native" not in self._batches_meta:
            self._batches_meta["native"] = NativeBatch(
                self.step_with_metrics(), self.scenario.steps + 1, self.scenario.dt
            )
        native = self._batches_meta["native"]
        noise = None
        if self.scenario.noise:
            noise = np.stack([self.noise(sc.noise_seed).T for sc in scenarios])
        finals = native.run(za.T, np.asarray(parameters, float), self.update_flags(), noise)
        return finals[:, self.n_state :].T

    def _metrics_from_accumulator(
        self, acc: np.ndarray, end: float
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        duration = self.time_grid()[-1]
        last_above = acc[3]
        last = self.time_grid()[-1]
        convergence = np.where(
            last_above >= last - 1e-12 * max(last, 1),
            np.nan,
            np.maximum(last_above + self.scenario.dt, 0.0),
        )
        metrics = {
            "convergence_time": convergence,
            "max_error": acc[4],
            "itae": acc[0],
            "effort": acc[1],
            "chattering": acc[2] / duration,
        }
        bad_time = np.where(acc[-1] > end + 1, np.inf, acc[-1])
        return metrics, bad_time

    def run_many(
        self, parameters: np.ndarray, scenarios: Sequence[Scenario]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Rollouts of several parameter sets and initial conditions in one compiled call."""
        count = len(scenarios)
        if count not in self._batches:
            self._batches[count] = self._rollout.map(count, "thread", 2)
        z0 = np.column_stack([self.initial_state(sc) for sc in scenarios])
        noise = np.hstack([self.noise(sc.noise_seed) for sc in scenarios])
        before, record = self._batches[count](
            z0,
            self.time_grid()[None, :],
            noise,
            self.update_flags()[None, :],
            np.asarray(parameters, float).T,
        )
        n = self.scenario.steps + 1
        before, record = np.asarray(before), np.asarray(record)
        out = []
        for k in range(count):
            states = np.hstack([z0[:, k : k + 1], before[:, k * n : (k + 1) * n - 1]])
            out.append((states, record[:, k * n : (k + 1) * n]))
        return out

    def check_finite(self, states: np.ndarray, record: np.ndarray) -> None:
        """Raise `SimulationError` naming the first time and state that blew up."""
        bad = _blown_up(states)
        bad_record = ~np.isfinite(record)
        if not bad.any() and not bad_record.any():
            return
        names = self._state_names()
        column = min(
            np.argmax(bad.any(axis=0)) if bad.any() else states.shape[1],
            np.argmax(bad_record.any(axis=0)) if bad_record.any() else states.shape[1],
        )
        t = self.time_grid()[column]
        if bad[:, column].any():
            row = int(np.argmax(bad[:, column]))
            what = f"{names[row]} = {states[row, column]:.3g}"
        else:
            row = int(np.argmax(bad_record[:, column]))
            what = f"{self._record_names()[row]} = {record[row, column]:.3g}"
        raise SimulationError(f"simulation of {self.law.name} diverged at t = {t:.4g} s: {what}")

    def _state_names(self) -> list[str]:
        plant = (
            ["x", "y", "theta", "x_r", "y_r", "theta_r"] if self.unicycle else self.law.state_names
        )
        held = [f"{n}_held" for n in self.law.model.input_names][: self.n_hold]
        return [*plant, *self.law.controller_states, *held]

    def integrator_hint(self, states: np.ndarray, parameters: np.ndarray) -> str:
        """Why a run blew up, when the step size is the reason: the first sample before the
        blow-up where the closed loop's fastest mode decays faster than RK4 can follow at this
        dt (dt |lambda| > `RK4_STABILITY`). '' when there is none (the loop itself runs away)
        or the controller is sampled (its period, not dt, then shapes the loop)."""
        if self.scenario.hold_steps:
            return ""
        bad = _blown_up(states).any(axis=0)
        last = int(np.argmax(bad)) - 1 if bad.any() else states.shape[1] - 1
        if last < 0:
            return ""
        modes = self._linearized_modes(parameters)
        dt = self.scenario.dt
        for k in np.unique(np.linspace(0, last, min(last + 1, 200)).astype(int)):
            t = float(self.time_grid()[k])
            eigenvalues = modes(states[:, k], t)
            if eigenvalues is None or not eigenvalues.size:
                continue
            fastest = eigenvalues[np.argmax(np.abs(eigenvalues))]
            if fastest.real < 0 and dt * abs(fastest) > RK4_STABILITY:
                return (
                    f"at t = {t:.4g} s the closed loop's fastest mode decays at |lambda| ="
                    f" {abs(fastest):.3g} 1/s, beyond what RK4 follows at dt = {dt:g} s"
                    f" (dt |lambda| < {RK4_STABILITY}): a numerical divergence; use dt <"
                    f" {RK4_STABILITY / abs(fastest):.2g} s"
                )
        return ""

    def _linearized_modes(
        self, parameters: np.ndarray
    ) -> Callable[[np.ndarray, float], np.ndarray | None]:
        """(z, t) -> eigenvalues of d(dz/dt)/dz of the continuous closed loop: one step of a
        probe loop with a tiny dt is z + h f(z), so its Jacobian is I + h A."""
        h = self.scenario.dt * 1e-6
        probe_scenario = dataclasses.replace(self.scenario, dt=h, duration=h, noise={})
        probe = ClosedLoop(self.law, probe_scenario, compiled=False)
        n = probe.n_plant + probe.n_controller
        zs, ts = casadi.SX.sym("z", probe.n_state), casadi.SX.sym("t")
        advanced, _ = probe.step(zs, ts, np.zeros(len(self.law.state_names)), 1.0, parameters)
        jacobian = casadi.Function("jacobian", [zs, ts], [casadi.jacobian(advanced, zs)])

        def modes(z: np.ndarray, t: float) -> np.ndarray | None:
            with np.errstate(all="ignore"):
                matrix = np.asarray(jacobian(z[:n], t))
                a = (matrix[:n, :n] - np.eye(n)) / h
                return np.linalg.eigvals(a) if np.isfinite(a).all() else None

        return modes

    def _record_names(self) -> list[str]:
        inputs = self.law.model.input_names
        return [
            *self.law.state_names,
            *inputs,
            *(f"{n}_sat" for n in inputs),
            *(f"{n}_applied" for n in inputs),
            *(f"s{i + 1}" for i in range(self.n_surfaces)),
        ]

    def result(self, states: np.ndarray, record: np.ndarray) -> SimulationResult:
        """Package a rollout as a `SimulationResult` with its metrics."""
        self.check_finite(states, record)
        nx, nu = len(self.law.state_names), self.n_inputs
        t = self.time_grid()
        errors = record[:nx].T
        commands = record[nx + nu : nx + 2 * nu].T
        metrics = compute_metrics(t, errors, commands, self.position_indices())
        poses = None
        if self.unicycle:
            poses = {"robot": states[:3].T, "reference": states[3:6].T}
        return SimulationResult(
            self.law.name,
            self.scenario,
            t,
            errors,
            record[nx : nx + nu].T,
            commands,
            record[nx + 2 * nu : nx + 3 * nu].T,
            record[nx + 3 * nu :].T,
            states[self.n_plant : self.n_plant + self.n_controller].T,
            poses,
            list(self.law.state_names),
            list(self.law.model.input_names),
            {k: _scalar(v) for k, v in metrics.items()},
        )

    def position_indices(self) -> list[int]:
        """The states whose magnitude is the tracking error (see `metrics.position_indices`)."""
        return position_indices(self.law.model)


def _scalar(value: np.ndarray) -> float | None:
    number = float(value)
    return None if math.isnan(number) else number


def _design(design: Design | str) -> Design:
    return design if isinstance(design, Design) else load_design(design)


def simulate(
    design: Design | str,
    scenario: Scenario | None = None,
    parameters: Mapping[str, float] | None = None,
) -> SimulationResult:
    """Simulate the design's law in closed loop on its plant.

    Parameters
    ----------
    design
        A `Design`, a path or a built-in name.
    scenario
        What to run; the design's own ``[scenario]`` when ``None``.
    parameters
        Overrides of the design's parameter values.

    Returns
    -------
    SimulationResult

    Raises
    ------
    DesignError
        When there is no scenario.
    SimulationError
        When the run diverges (the message names the time and the state).

    Examples
    --------
    >>> r = simulate("paper_bsmc")
    >>> r.metrics["max_error"] < 0.02
    True
    """
    design = _design(design)
    scenario = scenario or design.scenario
    if scenario is None:
        raise DesignError("scenario", "missing: the design has no [scenario] and none was given")
    law = design.derive()
    loop = ClosedLoop(law, scenario)
    p = law.parameter_vector(parameters)
    states, record = loop.run(p)
    try:
        return loop.result(states, record)
    except SimulationError as exc:
        hint = loop.integrator_hint(states, p)
        if hint:
            raise SimulationError(f"{exc}; {hint}") from None
        raise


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
        references, disturbances, limits, sampling and noise levels share one compiled loop.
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

    Examples
    --------
    >>> import numpy as np
    >>> law = load_design("paper_nsmc").derive()
    >>> p = np.tile(law.parameter_vector(), (4, 1)); p[:, 0] = [5, 10, 20, 40]  # k1
    >>> batch = simulate_batch("paper_nsmc", parameters=p, compiled=False)
    >>> len(batch), bool(batch.diverged.any())
    (4, False)
    """
    import time

    start = time.perf_counter()
    design = _design(design)
    law = design.derive()
    scenario_list = list(scenarios) if scenarios is not None else [design.scenario]
    if any(s is None for s in scenario_list):
        raise DesignError("scenario", "missing: the design has no [scenario] and none was given")
    p_rows = _parameter_rows(law, parameters)
    count = max(len(scenario_list), len(p_rows))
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
        loop = ClosedLoop(law, scenario_list[indices[0]], compiled=compiled)
        for first in range(0, len(indices), chunk):
            block = indices[first : first + chunk]
            if not keep:
                values, bad_time = loop.run_metrics(
                    p_rows[block], [scenario_list[i] for i in block]
                )
                for name in METRIC_NAMES:
                    metrics[name][block] = values[name]
                for j, i in enumerate(block):
                    if np.isfinite(bad_time[j]):
                        diverged[i] = True
                        messages[i] = (
                            f"simulation of {law.name} diverged at t = {bad_time[j]:.4g} s"
                        )
                        for name in METRIC_NAMES:
                            metrics[name][i] = np.nan
                continue
            outcome = loop.run_many(p_rows[block], [scenario_list[i] for i in block])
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


def _parameter_rows(law: ControlLaw, parameters: Any) -> np.ndarray:
    if parameters is None:
        return law.parameter_vector()[None, :]
    if isinstance(parameters, np.ndarray):
        rows = np.atleast_2d(parameters).astype(float)
        if rows.shape[1] != len(law.parameters):
            raise DesignError(
                "parameters",
                f"expected {len(law.parameters)} columns "
                f"({', '.join(law.parameters)}), got {rows.shape[1]}",
            )
        return rows
    return np.array([law.parameter_vector(overrides) for overrides in parameters])
