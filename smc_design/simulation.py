"""Closed-loop simulation on the real plant: fixed-step RK4, compiled with CasADi.

For the unicycle the robot pose (eq. 1) and the reference pose are integrated and the error is
computed from them by eq. 4, with the heading error wrapped to [-pi, pi]; a custom model
integrates its error state. The plant receives sat(u) + d(t). The controller is continuous
(evaluated at every RK4 stage) or, with ``sample_time``, sampled and held. The whole rollout is
one CasADi ``mapaccum``: no Python loop per step.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Mapping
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
from .metrics import compute_metrics
from .scenario import TIME, Scenario

__all__ = ["BLOW_UP", "ClosedLoop", "SimulationError", "SimulationResult", "simulate"]

BLOW_UP = 1e8  # |state| beyond this is divergence, not a result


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
        self.step = self._build_step(compiled)
        self._rollout = self.step.mapaccum(scenario.steps + 1)
        self._batches: dict[int, casadi.Function] = {}

    # -- the step -----------------------------------------------------------------------------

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

    def _build_step(self, compiled: bool | None) -> casadi.Function:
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
        fresh, _ = command(zf, t)
        hold = casadi.if_else(update, fresh, held) if self.n_hold else None

        def rates(z: Any, tt: Any) -> Any:
            u, c_rate = command(z, tt)
            if hold is not None:
                u = hold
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
            advanced = casadi.vertcat(advanced[: self.n_plant + self.n_controller], hold)

        errors = self._errors(zf)
        u_now = hold if hold is not None else fresh
        saturated = casadi.fmin(casadi.fmax(u_now, low), high)
        r_now, _ = _reference_functions(sc, law, t)
        c_now = zf[self.n_plant : self.n_plant + self.n_controller]
        _, surfaces, _ = law.casadi_expressions(errors, r_now, p, c_now)
        record = casadi.vertcat(errors, u_now, saturated, saturated + disturbance(t), surfaces)
        options: dict[str, Any] = {}
        if compiled or (compiled is None and shutil.which("gcc")):
            options = {
                "jit": True,
                "compiler": "shell",
                "jit_options": {"flags": ["-O2"], "verbose": False},
            }
        return casadi.Function(
            "closed_loop_step",
            [zf, t, noise, update, p],
            [advanced, record],
            ["z", "t", "w", "update", "p"],
            ["z_next", "record"],
            options,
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

    def check_finite(self, states: np.ndarray, record: np.ndarray) -> None:
        """Raise `SimulationError` naming the first time and state that blew up."""
        bad = ~np.isfinite(states) | (np.abs(states) > BLOW_UP)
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
        """The states whose magnitude is the tracking error (x_e, y_e; all for custom models)."""
        return [0, 1] if self.unicycle else list(range(len(self.law.state_names)))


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
    states, record = loop.run(law.parameter_vector(parameters))
    return loop.result(states, record)
