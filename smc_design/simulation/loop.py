"""Closed-loop simulation: a law, its plant and a scenario, compiled with CasADi.

The closed loop is the plant (`smc_design.models.Plant`: the unicycle integrates both poses
and reads the errors of eq. 4 from them, a custom model integrates its error state), the law fed
with the plant's error state (plus measurement noise), and the scenario: references, limits
and disturbances (the plant receives sat(u) + d(t)), a continuous controller (evaluated at
every stage) or a sampled one with zero-order hold. The integrator is a row of
`smc_design.core.integrators.METHODS`: an explicit method is one CasADi ``mapaccum`` over the whole
run (no Python loop per step); an adaptive method is CasADi's integrator on the dt grid.

The loop's vectors have named layouts (`smc_design.simulation.Layout`): `ClosedLoop.state_layout`
(plant, controller, held command), `ClosedLoop.record_layout` (errors, command, saturated,
applied, surfaces) and the metric accumulator of `smc_design.simulation.metrics`.
"""

from __future__ import annotations

import math
import shutil
import threading
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi
import numpy as np
import sympy

from ..core.backends import sympy_to_casadi
from ..core.errors import DesignError, caller_stacklevel
from ..core.integrators import METHODS, Adaptive
from ..core.names import symbol
from ..core.numbers import finite_number
from ..models.plants import Plant, Tracking
from ..schema.design import Design, as_design
from ..schema.scenario import TIME, Scenario
from ..synthesis.law import ControlLaw
from .compiled import compiled_function, loop_key, quiet_casadi
from .diagnostics import (
    SINGULAR_SET,
    ResolutionWarning,
    check_finite,
    error_did_not_fall,
    integrator_hint,
    unresolved_reaching,
)
from .layouts import Layout
from .metrics import (
    BLOW_UP,
    accumulator_layout,
    accumulator_start,
    accumulator_step,
    blown_up,
    compute_metrics,
)
from .native import PORTABLE_FLAGS
from .result import (
    SimulationError,
    SimulationResult,
    check_columns,
    column_sources,
    reference_signals,
    reference_vector,
)

ROLLOUT_CHUNK = 500  # steps per compiled call of `ClosedLoop.run`
# samples per call of an adaptive integrator (and of the record after it): a run of up to this
# many steps is one call over its grid; a longer one keeps no more than its arrays
ADAPTIVE_CHUNK = 100_000
MAX_TRAJECTORY_BYTES = 2 * 2**30  # what one run's trajectories may take in memory
TRAJECTORY_COPIES = 3  # the rollout's chunks, their joined arrays and the result's columns

__all__ = [
    "BLOW_UP",
    "ClosedLoop",
    "LoopInputs",
    "SeededNoise",
    "SimulationError",
    "SimulationResult",
    "cached_loop",
    "reference_signals",
    "reference_vector",
    "simulate",
]


class ClosedLoop:
    """The compiled closed loop of a law and a plant on one scenario structure.

    Parameters, initial conditions and measurement noise are inputs of the compiled rollout, so
    one `ClosedLoop` runs many of them (`smc_design.simulation.batch.Batch`).

    Parameters
    ----------
    law
        The control law.
    scenario
        Gives dt, the number of steps, the integrator, references, disturbances, limits,
        sampling.
    compiled
        Compile the step to machine code with CasADi's JIT (needs a C compiler); ``None`` picks
        it when gcc is on the PATH and a batch is run.
    plant
        The simulated plant; the law's model's own plant when ``None`` (no mismatch).
    tracking
        What the metrics call the tracking error; the plant's default when ``None``.
    inputs
        Plant values and disturbance scales given at run time (`LoopInputs`); none when
        ``None``.
    """

    def __init__(
        self,
        law: ControlLaw,
        scenario: Scenario,
        compiled: bool | None = False,
        plant: Plant | None = None,
        tracking: Tracking | None = None,
        inputs: LoopInputs | None = None,
    ) -> None:
        self.law = law
        self.scenario = scenario
        self.inputs = inputs or LoopInputs()
        if law.requires_sample_time and scenario.sample_time is None:
            raise DesignError(
                "controller.discretization",
                "an implicit law is a sampled controller: give [scenario] sample_time",
            )
        self.plant = law.model.plant if plant is None else plant
        self.tracking = self.plant.tracking if tracking is None else tracking
        self.parameter_names = [*law.parameters, *self.inputs.names()]
        self.method = METHODS[scenario.integrator]
        inputs = law.model.input_names
        self.state_layout = Layout.of(
            plant=self.plant.state_names,
            sensors=[n for n in self.plant.sensors if n in law.signal_names],
            controller=list(law.controller_states),
            held=[f"{n}_held" for n in inputs] if scenario.hold_steps else [],
        )
        self.signal_names = law.signal_names
        self.estimated = [n for n in law.state_names if n in law.estimates]
        self.record_layout = Layout.of(
            errors=law.state_names,
            command=inputs,
            saturated=[f"{n}_sat" for n in inputs],
            applied=[f"{n}_applied" for n in inputs],
            surfaces=[f"s{i + 1}" for i in range(len(law.surfaces))],
            measured=[f"{n}_measured" for n in self.signal_names] if law.output_feedback else [],
            estimation_error=[f"{n}_estimation_error" for n in self.estimated],
        )
        feedback = law.output_feedback
        check_columns(
            column_sources(
                self.plant.state_names,
                law.state_names,
                inputs,
                len(law.surfaces),
                law.controller_states,
                self.signal_names if feedback else [],
                self.estimated if feedback else [],
            )
        )
        self._check_noise()
        self.accumulator_layout = accumulator_layout(inputs)
        # the vector that `step_with_metrics` advances: the loop state, then the accumulator
        self.metric_layout = Layout(self.state_layout.blocks + self.accumulator_layout.blocks)
        self.tracked = [law.state_names.index(n) for n in self.tracking.names]
        self._jit_options: dict[str, Any] = {}
        if compiled or (compiled is None and shutil.which("gcc")):
            self._jit_options = {
                "jit": True,
                "compiler": "shell",
                "jit_options": {"flags": list(PORTABLE_FLAGS), "verbose": False},
            }
        self.step, self.rates, self.record = self._build_functions()
        self._rollout: casadi.Function | None = None
        self._chunks: dict[int, casadi.Function] = {}
        self._buffers: dict[int, tuple[Any, Callable[[], None]]] = {}
        # runs from several threads take turns: a chunk's CasADi buffer is bound to one
        # run's numpy memory at a time (two at once mixed their numbers, or crashed)
        self._running = threading.RLock()
        self._adaptive: dict[int, casadi.Function] = {}  # samples of a call -> integrator
        self._record_maps: dict[int, casadi.Function] = {}
        self._step_metrics: casadi.Function | None = None
        self._step_metrics_only: casadi.Function | None = None

    @classmethod
    def of(
        cls,
        design: Design,
        scenario: Scenario | None = None,
        compiled: bool | None = False,
        inputs: LoopInputs | None = None,
    ) -> ClosedLoop:
        """The closed loop of a design: its law, its ``[plant]`` and ``[metrics]``."""
        scenario = scenario or design.scenario
        if scenario is None:
            raise DesignError(
                "scenario", "missing: the design has no [scenario] and none was given"
            )
        return cls(design.derive(), scenario, compiled, design.plant, design.tracking, inputs)

    @property
    def law_period(self) -> float | None:
        """The law's T_s: the sample time for a sampled law (an implicit update, an observer's
        Taylor terms), 0 for such a law run continuously, ``None`` for a law without T_s."""
        return (self.scenario.sample_time or 0.0) if self.law.sampled else None

    @property
    def n_state(self) -> int:
        """Length of the loop state (`state_layout`)."""
        return self.state_layout.size

    @property
    def n_parameters(self) -> int:
        """Length of the loop's parameter vector (`parameter_names`)."""
        return len(self.parameter_names)

    def trajectory_bytes(self) -> int:
        """About what one run's trajectories take in memory (`run` and `result`)."""
        per_step = self.state_layout.size + self.record_layout.size + len(self.signal_names)
        return 8 * TRAJECTORY_COPIES * per_step * (self.scenario.steps + 1)

    def check_trajectory_memory(self) -> None:
        """Refuse, before any work, a run whose trajectories would pass
        `MAX_TRAJECTORY_BYTES` (batches and studies keep no trajectory: they are not
        limited)."""
        need = self.trajectory_bytes()
        if need > MAX_TRAJECTORY_BYTES:
            raise DesignError(
                "scenario.duration",
                f"{self.scenario.steps} steps of dt = {self.scenario.dt:g} s keep about"
                f" {need / 2**30:.1f} GB of trajectories: at most"
                f" {MAX_TRAJECTORY_BYTES / 2**30:g} GB per simulated run (a larger dt, a shorter"
                " duration; `smc-design robust` and tuning keep only metrics)",
            )

    def parameter_vector(self, overrides: Mapping[str, float] | None = None) -> np.ndarray:
        """The loop's parameter vector (`parameter_names`): the law's, then the plant's
        nominal values, disturbance scales 1 and sensor resolutions of `inputs`; ``overrides``
        may set any of them by its name there (``k``, ``plant.m``, ``disturbance.u``,
        ``quantization.e1``).

        Raises
        ------
        DesignError
            Naming ``parameters`` for a name that is not in `parameter_names`, or
            ``parameters.<name>`` for a value that is not a finite number.
        """
        plant = self.plant
        nominal = [
            plant.overrides.get(n, plant.parameters.get(n, self.law.parameters.get(n, math.nan)))
            for n in self.inputs.plant
        ]
        scales = [1.0] * len(self.inputs.disturbance)
        steps = self.law.sensing.quantization if self.law.sensing else {}
        resolution = [steps.get(n, 0.0) for n in self.inputs.quantization]
        overrides = dict(overrides or {})
        run_time = {n: overrides.pop(n) for n in list(overrides) if n not in self.law.parameters}
        vector = np.concatenate([self.law.parameter_vector(overrides), nominal, scales, resolution])
        for name, value in run_time.items():
            if name not in self.parameter_names:
                raise DesignError(
                    "parameters",
                    f"unknown parameter {name!r} (one of: {', '.join(self.parameter_names)})",
                )
            vector[self.parameter_names.index(name)] = finite_number(value, f"parameters.{name}")
        return vector

    @property
    def jit_options(self) -> dict[str, Any]:
        """CasADi's JIT options of this loop ({} when it is not compiled)."""
        return self._jit_options

    def function(self, name: str, inputs: list[Any], outputs: list[Any]) -> casadi.Function:
        """A CasADi function, compiled when the loop is (`compiled_function`)."""
        return compiled_function(name, inputs, outputs, self._jit_options)

    # -- the loop ---------------------------------------------------------------------------

    def _build_functions(self) -> tuple[casadi.Function, casadi.Function, casadi.Function]:
        """The step (z, t, w, update, p) -> (z_next, record), the continuous rates
        (z, t, p) -> dz/dt, and the record (z, t, w, update, p) -> record."""
        sc, law, plant, part = self.scenario, self.law, self.plant, self.state_layout.part
        z = casadi.SX.sym("z", self.n_state)
        t = casadi.SX.sym("t")
        noise = casadi.SX.sym("w", len(self.signal_names))
        update = casadi.SX.sym("update")
        p = casadi.SX.sym("p", self.n_parameters)
        p_law = p[: len(law.parameters)]
        given = {
            symbol(name): p[self.parameter_names.index(f"plant.{name}")]
            for name in self.inputs.plant
        }
        scale = {
            name: p[self.parameter_names.index(f"disturbance.{name}")]
            for name in self.inputs.disturbance
        }
        bounds = [sc.limits.get(n, (-math.inf, math.inf)) for n in law.model.input_names]
        low, high = casadi.DM([b[0] for b in bounds]), casadi.DM([b[1] for b in bounds])
        n_controller = self.state_layout.count("controller")
        period = self.law_period
        sensors = list(self.state_layout.part(self.state_layout.names, "sensors"))
        steps: list[Any] = [
            law.sensing.quantization.get(n) if law.sensing else None for n in self.signal_names
        ]
        for name in self.inputs.quantization:  # a resolution the loop takes at run time
            steps[self.signal_names.index(name)] = p[
                self.parameter_names.index(f"quantization.{name}")
            ]

        def disturbance(tt: Any) -> Any:
            return casadi.vertcat(
                *(
                    scale.get(n, 1.0) * sympy_to_casadi(sc.disturbance[n], {TIME: tt})
                    if n in sc.disturbance
                    else 0.0
                    for n in law.model.input_names
                )
            )

        def errors(zz: Any, tt: Any) -> Any:
            return plant.casadi_errors(part(zz, "plant"), reference_vector(sc, law, tt))

        def measure(zz: Any, tt: Any, w: Any) -> Any:
            """What the controller reads: its outputs of the error state, plus noise, rounded
            to each sensor's resolution."""
            e, s = errors(zz, tt), part(zz, "sensors")
            y = [
                (s[sensors.index(n)] if n in sensors else e[law.state_names.index(n)]) + w[k]
                for k, n in enumerate(self.signal_names)
            ]
            y = [v if q is None else _quantized(v, q) for v, q in zip(y, steps)]
            return casadi.vertcat(*y)

        def command(zz: Any, tt: Any, w: Any) -> tuple[Any, Any]:
            r = reference_vector(sc, law, tt)
            u, _, c_rate = law.casadi_expressions(
                measure(zz, tt, w), r, p_law, part(zz, "controller"), dt=period
            )
            return u, c_rate

        def loop_rates(zz: Any, tt: Any, u: Any, c_rate: Any) -> Any:
            applied = casadi.fmin(casadi.fmax(u, low), high) + disturbance(tt)
            r = reference_vector(sc, law, tt)
            plant_rates = plant.casadi_rates(
                part(zz, "plant"), applied, r, p_law, law.parameter_symbols, given
            )
            sensor_rates = self.plant.casadi_sensor_rates(
                part(zz, "plant"), r, p_law, law.parameter_symbols, given
            )
            read = [i for i, n in enumerate(self.plant.sensors) if n in sensors]
            sensor_rates = sensor_rates[read] if read else casadi.SX(0, 1)
            held = casadi.SX.zeros(self.state_layout.count("held"))
            return casadi.vertcat(plant_rates, sensor_rates, c_rate, held)

        def continuous(zz: Any, tt: Any) -> Any:
            return loop_rates(zz, tt, *command(zz, tt, casadi.SX.zeros(noise.shape[0])))

        self.measurement = casadi.Function("measurement", [z, t, noise, p], [measure(z, t, noise)])
        fresh, c_rate_now = command(z, t, noise)
        held_now = part(z, "held")
        hold = casadi.if_else(update, fresh, held_now) if self.state_layout.count("held") else None

        def stage_rates(zz: Any, tt: Any) -> Any:
            if hold is not None:
                # sampled: the controller's own states move only at its updates, below
                return loop_rates(zz, tt, hold, casadi.SX.zeros(n_controller))
            return loop_rates(zz, tt, *command(zz, tt, noise))

        if isinstance(self.method, Adaptive):
            advanced = z  # an adaptive method does not step on the grid: see `run`
        else:
            advanced = self.method.step(stage_rates, z, t, sc.dt)
        if hold is not None:
            # what the generated C does at each call: u from the current states, then one
            # explicit Euler step of the states over the sample period
            c_now = part(z, "controller")
            c_next = casadi.if_else(update, c_now + sc.sample_time * c_rate_now, c_now)
            advanced = casadi.vertcat(
                part(advanced, "plant"), part(advanced, "sensors"), c_next, hold
            )

        failing = self._failing(z, t)
        if failing is not None:  # a failed run stops: its next state is not a number
            advanced = casadi.if_else(failing > 0, casadi.DM.nan(self.n_state, 1), advanced)
        u_now = hold if hold is not None else fresh
        saturated = casadi.fmin(casadi.fmax(u_now, low), high)
        r_now = reference_vector(sc, law, t)
        e_now = errors(z, t)
        # the surfaces on the true states (an output-feedback law's own are on its estimates)
        truth = law.on_true_state
        c_truth = part(z, "controller")[: len(truth.controller_states)]
        mapping = truth.casadi_symbols(e_now, r_now, p_law, c=c_truth, dt=period)
        surfaces = casadi.vertcat(
            casadi.SX(0, 1), *(sympy_to_casadi(s, mapping) for s in truth.surfaces)
        )
        observed = []
        if law.output_feedback:
            y_now = measure(z, t, noise)
            seen = law.casadi_symbols(y_now, r_now, p_law, c=part(z, "controller"), dt=period)
            observed = [y_now] + [
                sympy_to_casadi(law.estimates[n], seen) - e_now[law.state_names.index(n)]
                for n in self.estimated
            ]
        record = casadi.vertcat(
            e_now, u_now, saturated, saturated + disturbance(t), surfaces, *observed
        )
        # the law appears in the record and in the first stage: share it
        shared_advanced, shared_record = casadi.cse([advanced, record])
        step = casadi.Function(
            "closed_loop_step",
            [z, t, noise, update, p],
            [shared_advanced, shared_record],
            ["z", "t", "w", "update", "p"],
            ["z_next", "record"],
        )
        rates = casadi.Function("closed_loop_rates", [z, t, p], [continuous(z, t)])
        record_function = casadi.Function("closed_loop_record", [z, t, noise, update, p], [record])
        return step, rates, record_function

    def _build_rollout(self, samples: int) -> casadi.Function:
        """All steps in one call. mapaccum maps every non-accumulated input over the steps, so
        the parameter vector is repeated inside the function rather than passed per step."""
        accumulate = self.step.mapaccum(samples)
        z0 = casadi.MX.sym("z0", self.n_state)
        t = casadi.MX.sym("t", 1, samples)
        w = casadi.MX.sym("w", len(self.signal_names), samples)
        update = casadi.MX.sym("update", 1, samples)
        p = casadi.MX.sym("p", self.n_parameters)
        states, record = accumulate(z0, t, w, update, casadi.repmat(p, 1, samples))
        return self.function("rollout", [z0, t, w, update, p], [states, record])

    # -- running ------------------------------------------------------------------------------

    def initial_state(self, scenario: Scenario | None = None) -> np.ndarray:
        """The full initial state (plant, controller states at 0, held command at 0)."""
        sc = scenario or self.scenario
        plant = self.plant.initial_state(sc.initial_blocks())
        controller = self.law.initial_controller_states()
        sensors = [0.0] * self.state_layout.count("sensors")
        z0 = np.array(plant + sensors + controller + [0.0] * self.state_layout.count("held"))
        return self.with_measured_starts(z0)

    def with_measured_starts(
        self, z0: np.ndarray, parameters: np.ndarray | None = None
    ) -> np.ndarray:
        """``z0`` (loop states, one per row or a single one) with each observer state that
        starts from a measurement set to the first reading of its sensor (quantized, before
        noise), read from the plant states in ``z0``; ``parameters`` are the loop's parameter
        vector (one, or one per row; the nominal one when ``None``)."""
        starts = self.law.measured_starts
        if not starts:
            return z0
        rows = np.atleast_2d(np.array(z0, dtype=float))
        p = self.parameter_vector() if parameters is None else np.asarray(parameters, float)
        p = np.broadcast_to(np.atleast_2d(p), (rows.shape[0], self.n_parameters))
        zeros = np.zeros((len(self.signal_names), rows.shape[0]))
        y = np.asarray(self.measurement.map(rows.shape[0])(rows.T, 0.0, zeros, p.T)).T
        offset = self.state_layout.slice("controller").start
        names = list(self.law.controller_states)
        for state, signal in starts.items():
            rows[:, offset + names.index(state)] = y[:, self.signal_names.index(signal)]
        return rows.reshape(np.shape(z0))

    def time_grid(self) -> np.ndarray:
        """Sample times 0, dt, ..., duration."""
        return np.arange(self.scenario.steps + 1) * self.scenario.dt

    def update_flags(self) -> np.ndarray:
        """1 where the sampled controller updates (every step when continuous)."""
        steps = np.arange(self.scenario.steps + 1)
        hold = self.scenario.hold_steps
        return (steps % hold == 0).astype(float) if hold else np.ones(steps.size)

    def noise(
        self, seed: int | None = None, levels: Mapping[str, float] | None = None
    ) -> np.ndarray:
        """Measurement noise per sample (held between controller updates), (n_signals, N+1):
        standard deviations ``levels`` (signal name -> std), the scenario's and the
        ``[measurements]`` noise when ``None``."""
        sc = self.scenario
        levels = self.noise_levels() if levels is None else levels
        n = sc.steps + 1
        if not levels:
            return np.zeros((len(self.signal_names), n))
        seed = sc.noise_seed if seed is None else seed
        return held_noise(seed, self._noise_sigma(levels), max(sc.hold_steps, 1), n)

    def seeded_noise(
        self, seeds: Sequence[int] | np.ndarray, levels: Sequence[Mapping[str, float]]
    ) -> SeededNoise:
        """The noise of runs as `noise` draws it, not drawn yet: run r's is
        ``noise(seeds[r], levels[r])`` (each ``levels[r]`` non-empty). `SeededNoise.array`
        draws it here; the native driver draws each run's in C, the same numbers."""
        if not all(levels):
            raise ValueError("seeded noise needs the levels of every run (noise() draws none)")
        sigmas = np.array([self._noise_sigma(row) for row in levels], dtype=float)
        return SeededNoise(
            np.asarray(seeds, dtype=np.int64),
            sigmas.reshape(len(levels), len(self.signal_names)),
            max(self.scenario.hold_steps, 1),
            self.scenario.steps + 1,
        )

    def _noise_sigma(self, levels: Mapping[str, float]) -> np.ndarray:
        """The standard deviation of each signal's noise (0 where ``levels`` has none)."""
        return np.array([levels.get(name, 0.0) for name in self.signal_names], dtype=float)

    def noise_levels(self) -> dict[str, float]:
        """Signal name -> the standard deviation of its noise (`noise_levels`)."""
        return noise_levels(self.scenario, self.law.sensing)

    def _check_noise(self) -> None:
        """A scenario may only add noise to what the controller reads."""
        for name in self.scenario.noise:
            if name not in self.signal_names:
                raise DesignError(
                    f"scenario.noise.std.{name}",
                    f"{name} is not measured (the controller reads {', '.join(self.signal_names)})",
                )

    def run(
        self,
        parameters: np.ndarray | None = None,
        initial: np.ndarray | None = None,
        noise: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Raw rollout: (loop states (n_state, N+1), records (n_record, N+1)); the compiled
        rollout is built on the first call and reused. A run that an adaptive integrator
        gives up on ends one sample (of NaN) after the last it reached."""
        p = self.parameter_vector() if parameters is None else np.asarray(parameters, float)
        z0 = self.initial_state() if initial is None else np.asarray(initial, float)
        w = self.noise() if noise is None else noise
        with self._running:
            if isinstance(self.method, Adaptive):
                return self._run_adaptive(z0, w, p)
            return self._run_fixed(z0, w, p)

    def _run_fixed(
        self, z0: np.ndarray, w: np.ndarray, p: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        t, flags = self.time_grid(), self.update_flags()
        # sample-major (samples, n) blocks are what CasADi reads and writes column-major for
        # an (n, samples) matrix: each chunk reads and fills its rows in place
        noise_rows = np.ascontiguousarray(np.asarray(w, dtype=float).T)
        after = np.empty((t.size, self.n_state))
        records = np.empty((t.size, self.record_layout.size))
        parameters = np.ascontiguousarray(p, dtype=float)
        z = np.ascontiguousarray(z0, dtype=float)
        for start in range(0, t.size, ROLLOUT_CHUNK):
            stop = min(start + ROLLOUT_CHUNK, t.size)
            buffer, evaluate = self._chunk_buffer(stop - start)
            arguments = (z, t[start:stop], noise_rows[start:stop], flags[start:stop], parameters)
            for i, argument in enumerate(arguments):
                buffer.set_arg(i, memoryview(argument))
            buffer.set_res(0, memoryview(after[start:stop]))
            buffer.set_res(1, memoryview(records[start:stop]))
            evaluate()
            z = after[stop - 1].copy()
        states = np.empty((self.n_state, t.size))
        states[:, 0] = z0
        states[:, 1:] = after[:-1].T
        return states, np.ascontiguousarray(records.T)

    def _chunk_buffer(self, samples: int) -> tuple[Any, Callable[[], None]]:
        """`_chunk` of ``samples`` with its CasADi buffer (arguments and results bound to
        numpy memory: no conversion through CasADi matrices), built once per length."""
        if samples not in self._buffers:
            self._buffers[samples] = self._chunk(samples).buffer()
        return self._buffers[samples]

    def _chunk(self, samples: int) -> casadi.Function:
        """The rollout of ``samples`` steps, built once per length: CasADi builds a mapaccum of
        a few hundred steps in a millisecond and one of 10,000 in a tenth of a second, so a run
        is a sequence of chunks."""
        if samples not in self._chunks:
            self._chunks[samples] = self._build_rollout(samples)
        return self._chunks[samples]

    def full_rollout(self) -> casadi.Function:
        """The whole run as one function (z0, t, w, update, p) -> (states, records): what the
        batch runners map over runs."""
        if self._rollout is None:
            self._rollout = self._build_rollout(self.scenario.steps + 1)
        return self._rollout

    def _run_adaptive(
        self, z0: np.ndarray, noise: np.ndarray, p: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The continuous loop through CasADi's integrator, reported on the dt grid, in calls
        of at most `ADAPTIVE_CHUNK` samples (a run of one call is the integrator's single call
        over its grid). A run the integrator gives up on is kept to the last sample it
        reached and one sample of NaN after it (a divergence, named by `check_finite`):
        nothing of the grid beyond is stored."""
        grid = self.time_grid()
        states = np.empty((self.n_state, grid.size))
        states[:, 0] = z0
        reached, failed = 0, False
        while reached < grid.size - 1 and not failed:
            count = min(ADAPTIVE_CHUNK, grid.size - 1 - reached)
            try:
                with quiet_casadi():
                    step = self._adaptive_call(count)(
                        x0=states[:, reached], p=np.append(p, grid[reached])
                    )
                states[:, reached + 1 : reached + 1 + count] = np.asarray(step["xf"])
                reached += count
            except RuntimeError:
                reached, failed = self._adaptive_steps(states, p, grid, reached, count)
        if failed:
            states = states[:, : reached + 2].copy()
            states[:, -1] = np.nan
            last = np.flatnonzero(np.isfinite(states[:, 1:]).all(axis=0))
            stop = grid[last[-1] + 1] if last.size else grid[0]
            if last.size and not self._escaping(states[:, last[-1] + 1], stop, p):
                # it stopped on a state that is not running away: the step it needed vanished
                raise SimulationError(
                    f"simulation of {self.law.name}: {self.method.name} could not continue"
                    f" past t = {stop:.4g} s with a bounded state (a discontinuous law, such"
                    " as sign() on a sliding surface, stops an error-controlled method):"
                    " use a fixed-step integrator (rk4)"
                ) from None
        return states, self._adaptive_record(states, noise, p)

    def _adaptive_call(self, count: int) -> casadi.Function:
        """The integrator over ``count`` samples of dt from a start time (built once)."""
        if count not in self._adaptive:
            self._adaptive[count] = self._adaptive_integrator(self.time_grid()[1 : count + 1])
        return self._adaptive[count]

    def _adaptive_steps(
        self, states: np.ndarray, p: np.ndarray, grid: np.ndarray, reached: int, count: int
    ) -> tuple[int, bool]:
        """Samples ``reached + 1 .. reached + count`` one dt at a time into ``states``, until
        the integrator gives up: (the last sample reached, whether it gave up)."""
        one_step = self._adaptive_call(1)
        for k in range(reached + 1, reached + count + 1):
            try:
                with quiet_casadi():
                    step = one_step(x0=states[:, k - 1], p=np.append(p, grid[k - 1]))
            except RuntimeError:
                return k - 1, True
            states[:, k] = np.asarray(step["xf"]).ravel()
        return reached + count, False

    def _adaptive_record(self, states: np.ndarray, noise: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The record of the samples in ``states``, `ADAPTIVE_CHUNK` samples a call."""
        columns = states.shape[1]
        grid, flags = self.time_grid(), self.update_flags()
        record = np.empty((self.record_layout.size, columns))
        for lo in range(0, columns, ADAPTIVE_CHUNK):
            hi = min(lo + ADAPTIVE_CHUNK, columns)
            if hi - lo not in self._record_maps:
                self._record_maps[hi - lo] = self.record.map(hi - lo)
            record[:, lo:hi] = np.asarray(
                self._record_maps[hi - lo](
                    states[:, lo:hi], grid[None, lo:hi], noise[:, lo:hi], flags[None, lo:hi], p
                )
            )
        return record

    def _escaping(self, z: np.ndarray, t: float, p: np.ndarray) -> bool:
        """Whether the loop at z runs away within a few steps: |z| / |dz/dt| below 10 dt."""
        rate = np.asarray(self.rates(z, t, p)).ravel()
        scale, speed = float(np.max(np.abs(z))), float(np.max(np.abs(rate)))
        return blown_up(rate).any() or speed * 10 * self.scenario.dt > max(scale, 1.0)

    def _adaptive_integrator(self, offsets: np.ndarray) -> casadi.Function:
        """CasADi's integrator of the continuous loop from a start time (the last entry of its
        parameter vector) to the start plus each of ``offsets``."""
        z, tau = casadi.SX.sym("z", self.n_state), casadi.SX.sym("tau")
        p = casadi.SX.sym("p", self.n_parameters + 1)
        ode = self.rates(z, p[-1] + tau, p[:-1])
        sc = self.scenario
        # at most this many internal steps per dt: a loop that escapes to infinity stops the
        # integrator quickly instead of shrinking its step for minutes
        options = {"reltol": sc.rtol, "abstol": sc.atol, "max_num_steps": 20_000}
        dae = {"x": z, "t": tau, "p": p, "ode": ode}
        return casadi.integrator(
            "closed_loop", self.method.plugin, dae, 0.0, list(offsets), options
        )

    # -- metrics accumulated inside the compiled loop (batches, tuning) ---------------------

    def step_with_metrics(self) -> casadi.Function:
        """One step that also updates the metric accumulator.

        Inputs ``(z_acc, t, w, update, p)``, output ``z_acc`` of the next sample, where ``z_acc``
        is laid out by `metric_layout` (the loop state, then the accumulator); `metric_start`
        gives its first value, `accumulator` reads the result.
        """
        if self._step_metrics_only is None:
            step = self.step_with_probe()
            inputs = [casadi.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(5)]
            self._step_metrics_only = casadi.Function("step_metrics", inputs, [step(*inputs)[0]])
        return self._step_metrics_only

    def step_with_probe(self) -> casadi.Function:
        """`step_with_metrics` with a second output: the tracking error of this sample (what
        `smc_design.studies.robustness` records for its error envelope)."""
        if isinstance(self.method, Adaptive):
            raise DesignError(
                "scenario.integrator",
                f"{self.method.name} cannot be folded into a compiled batch (tune with rk4)",
            )
        if self._step_metrics is None:
            layout = self.accumulator_layout
            zf = casadi.SX.sym("z", self.n_state)
            acc = casadi.SX.sym("acc", layout.size)
            t, update = casadi.SX.sym("t"), casadi.SX.sym("update")
            w = casadi.SX.sym("w", len(self.signal_names))
            p = casadi.SX.sym("p", self.n_parameters)
            advanced, record = self.step(zf, t, w, update, p)
            part = self.record_layout.part
            tracked = casadi.vertcat(*(part(record, "errors")[i] for i in self.tracked))
            updated = accumulator_step(
                layout,
                acc,
                part(record, "errors"),
                part(record, "saturated"),
                zf,
                record,
                t,
                self.scenario.dt,
                self.scenario.steps * self.scenario.dt,
                self.tracked,
                self.tracking.tolerance,
                self._failing(zf, t),
            )
            self._step_metrics = casadi.Function(
                "step_metrics",
                [casadi.vertcat(zf, acc), t, w, update, p],
                [casadi.vertcat(advanced, updated), casadi.mmax(casadi.fabs(tracked))],
            )
        return self._step_metrics

    def metric_start(self, scenario: Scenario | None = None) -> np.ndarray:
        """The initial ``z_acc`` of `step_with_metrics` for a scenario."""
        end = self.scenario.steps * self.scenario.dt
        start = accumulator_start(self.accumulator_layout, self.scenario.dt, end)
        return np.concatenate([self.initial_state(scenario), start])

    def accumulator(self, z_acc: Any) -> Any:
        """The accumulator part of ``z_acc`` values (`metric_layout`)."""
        return z_acc[self.state_layout.size :]

    # -- results ------------------------------------------------------------------------------

    def _failing(self, z: Any, t: Any) -> Any:
        """The largest of the scenario's ``fail_when`` expressions at (z, t) (> 0: failed), or
        ``None`` without conditions."""
        if not self.scenario.fail_when:
            return None
        return casadi.mmax(self.fail_values(z, t))

    def fail_values(self, z: Any, t: Any) -> Any:
        """Each ``fail_when`` expression at (z, t), of the plant's states, the errors and t."""
        part = self.state_layout.part
        r = reference_vector(self.scenario, self.law, t)
        errors = self.plant.casadi_errors(part(z, "plant"), r)
        mapping: dict[Any, Any] = {s: part(z, "plant")[i] for i, s in enumerate(self.plant.states)}
        mapping.update({s: errors[i] for i, s in enumerate(self.law.model.states)})
        mapping[symbol("t")] = t
        conditions = self.scenario.fail_when.values()
        return casadi.vertcat(*(sympy_to_casadi(g, mapping) for g in conditions))

    def failed_conditions(self, states: np.ndarray) -> tuple[int, str] | None:
        """(the first sample, the condition) where a ``fail_when`` condition holds along the
        recorded ``states`` (the first samples of the grid: a failed adaptive run keeps only
        those it reached), or ``None``; `ADAPTIVE_CHUNK` samples at a time."""
        conditions = self.scenario.fail_when
        if not conditions:
            return None
        z, t = casadi.SX.sym("z", self.n_state), casadi.SX.sym("t")
        function = casadi.Function("fail_when", [z, t], [self.fail_values(z, t)])
        grid = self.time_grid()
        for lo in range(0, states.shape[1], ADAPTIVE_CHUNK):
            hi = min(lo + ADAPTIVE_CHUNK, states.shape[1])
            with np.errstate(invalid="ignore"):
                held = np.asarray(function.map(hi - lo)(states[:, lo:hi], grid[None, lo:hi])) > 0
            if held.any():
                column = int(np.argmax(held.any(axis=0)))
                return lo + column, list(conditions)[int(np.argmax(held[:, column]))]
        return None

    def law_terms(self, terms: list[Any]) -> casadi.Function:
        """(z, t, p) -> the value of each sympy expression of ``terms`` in the law's signals
        at the loop state z, as the controller sees it (its measurements, noise-free)."""
        return self._terms("law_terms", terms, true_states=False)

    def model_terms(self, terms: list[Any]) -> casadi.Function:
        """(z, t, p) -> the value of each sympy expression of ``terms`` at the loop state z,
        with the model's states at their true values (the plant's errors), not as the
        controller estimates them."""
        return self._terms("model_terms", terms, true_states=True)

    def _terms(self, name: str, terms: list[Any], true_states: bool) -> casadi.Function:
        law = self.law
        z, t = casadi.SX.sym("z", self.n_state), casadi.SX.sym("t")
        p = casadi.SX.sym("p", self.n_parameters)
        y = self.measurement(z, t, casadi.SX.zeros(len(self.signal_names)), p)
        r = reference_vector(self.scenario, law, t)
        c = self.state_layout.part(z, "controller")
        mapping = law.casadi_symbols(y, r, p[: len(law.parameters)], c=c, dt=self.law_period)
        if true_states:
            errors = self.plant.casadi_errors(self.state_layout.part(z, "plant"), r)
            mapping.update({s: errors[i] for i, s in enumerate(law.model.states)})
        values = [sympy_to_casadi(term, mapping) for term in terms]
        return casadi.Function(name, [z, t, p], [casadi.vertcat(*values)])

    def check_finite(self, states: np.ndarray, record: np.ndarray) -> None:
        """Raise `SimulationError` naming the first time and signal that blew up
        (`smc_design.simulation.diagnostics.check_finite`)."""
        check_finite(self, states, record)

    def integrator_hint(self, states: np.ndarray, parameters: np.ndarray) -> str:
        """Why a run blew up when the step size is the reason, or ''
        (`smc_design.simulation.diagnostics.integrator_hint`)."""
        return integrator_hint(self, states, parameters)

    def result(self, states: np.ndarray, record: np.ndarray) -> SimulationResult:
        """Package a rollout as a `SimulationResult` with its metrics."""
        self.check_finite(states, record)
        part, t = self.record_layout.part, self.time_grid()
        errors = part(record, "errors").T
        commands = part(record, "saturated").T
        metrics = compute_metrics(t, errors, commands, self.tracked, self.tracking.tolerance)
        plant_states = self.state_layout.part(states, "plant").T
        names = self.plant.state_names
        poses = {
            label: plant_states[:, [names.index(n) for n in entries]]
            for label, entries in self.plant.poses.items()
        }
        return SimulationResult(
            design=self.law.name,
            scenario=self.scenario,
            t=t,
            states=errors,
            inputs=part(record, "command").T,
            commands=commands,
            applied=part(record, "applied").T,
            surfaces=part(record, "surfaces").T,
            controller_states=self.state_layout.part(states, "controller").T,
            poses=poses or None,
            state_names=list(self.law.state_names),
            input_names=list(self.law.model.input_names),
            metrics={k: _scalar(v) for k, v in metrics.items()},
            plant_states=plant_states,
            plant_state_names=names,
            tracking=self.tracking,
            units=dict(self.plant.units),
            controller_state_names=list(self.law.controller_states),
            **self._observed(record, t),
        )

    def estimation_bound(self, name: str) -> float | None:
        """The documented bound on the estimation error of state ``name`` where a Levant
        differentiator with Taylor terms estimates it (`Observer.accuracy_bound`): at the
        controller's period (dt when continuous) and eps = half the sensor's quantization
        step plus 3 standard deviations of its noise; ``None`` elsewhere."""
        sensing = self.law.sensing
        estimate = self.law.estimates.get(name)
        if sensing is None or not isinstance(estimate, sympy.Symbol):
            return None
        levels = self.noise_levels()
        for observer in sensing.observers:
            if estimate.name in observer.states and observer.signal is not None:
                signal = observer.signal
                eps = sensing.quantization.get(signal, 0.0) / 2 + 3 * levels.get(signal, 0.0)
                period = self.scenario.sample_time or self.scenario.dt
                return observer.accuracy_bound(estimate.name, period, eps)
        return None

    def _observed(self, record: np.ndarray, t: np.ndarray) -> dict[str, Any]:
        """The result's fields of an output-feedback run: what was measured, the estimation
        errors and their max and RMS after the settling time."""
        if not self.law.output_feedback:
            return {}
        part = self.record_layout.part
        errors = part(record, "estimation_error").T
        settling = self.law.sensing.settling_time
        start = t[-1] / 10 if settling is None else settling
        after = errors[t >= start]
        estimation = {
            name: {
                # None: the settling time is beyond the run (a shortened one), nothing after it
                "max": float(np.max(np.abs(after[:, i]))) if after.size else None,
                "rms": float(np.sqrt(np.mean(after[:, i] ** 2))) if after.size else None,
                "bound": self.estimation_bound(name),
            }
            for i, name in enumerate(self.estimated)
        }
        return {
            "measurements": part(record, "measured").T,
            "measured_names": list(self.signal_names),
            "estimation_errors": errors,
            "estimated_names": list(self.estimated),
            "estimation": estimation,
        }


@dataclass(frozen=True)
class LoopInputs:
    """Plant values and disturbance scales that are inputs of the compiled loop rather than
    constants in it, so that one compiled loop runs many of them (`smc_design.studies.robustness`).

    They follow the law's parameters in the loop's parameter vector
    (`ClosedLoop.parameter_names`): ``plant.<name>`` for each of `plant`,
    ``disturbance.<input>`` for each of `disturbance`.

    Attributes
    ----------
    plant
        Parameter names in the plant's rates: a plant-only parameter, or a design parameter
        whose value the plant then takes from the vector (the controller keeps its own).
    disturbance
        Input names whose scenario disturbance d(t) becomes scale * d(t).
    quantization
        Measured outputs whose sensor resolution is ``quantization.<output>`` in the vector
        (an output-feedback design; 0 there: not quantized).
    """

    plant: tuple[str, ...] = ()
    disturbance: tuple[str, ...] = ()
    quantization: tuple[str, ...] = ()

    def names(self) -> list[str]:
        """Their names in the loop's parameter vector."""
        return [
            *(f"plant.{n}" for n in self.plant),
            *(f"disturbance.{n}" for n in self.disturbance),
            *(f"quantization.{n}" for n in self.quantization),
        ]


@dataclass(frozen=True, eq=False)
class SeededNoise:
    """The measurement noise of runs given by what draws it (`ClosedLoop.seeded_noise`).

    Run r's noise is `held_noise` of ``seeds[r]`` and ``sigmas[r]``: numpy's
    ``default_rng(seeds[r]).standard_normal((n_signals, ceil(samples / hold)))`` times the
    signals' standard deviations, each draw held for ``hold`` samples. `array` draws it in
    Python; the native driver draws each run's in C with numpy's own sampler on the same
    generator (`smc_design.simulation.native.NativeBatch.run_drawn`): the same numbers
    without the (runs, samples, n_signals) array.

    Attributes
    ----------
    seeds
        (runs,) the noise seed of each run.
    sigmas
        (runs, n_signals) the standard deviation of each signal's noise (0: none).
    hold
        Samples per draw (the scenario's steps per controller update, 1 when continuous).
    samples
        Samples per run.
    """

    seeds: np.ndarray
    sigmas: np.ndarray
    hold: int
    samples: int

    def __len__(self) -> int:
        return self.seeds.size

    def __getitem__(self, rows: Any) -> SeededNoise:
        """The noise of some runs (an index array or a slice)."""
        return SeededNoise(self.seeds[rows], self.sigmas[rows], self.hold, self.samples)

    def array(self) -> np.ndarray:
        """(runs, samples, n_signals): every run's noise, drawn here."""
        out = np.empty((len(self), self.samples, self.sigmas.shape[1]))
        for r in range(len(self)):
            out[r] = held_noise(int(self.seeds[r]), self.sigmas[r], self.hold, self.samples).T
        return out


def held_noise(seed: int, sigma: np.ndarray, hold: int, samples: int) -> np.ndarray:
    """(n_signals, samples) measurement noise: ``standard_normal((n_signals, draws))`` of
    ``default_rng(seed)``, draws = ceil(samples / hold), times ``sigma`` (one standard
    deviation per signal), each draw held for ``hold`` samples (what the native driver's
    ``smc_batch_drawn`` computes, operation for operation)."""
    rng = np.random.default_rng(seed)
    draws = rng.standard_normal((sigma.size, -(-samples // hold)))
    return np.repeat(draws * sigma[:, None], hold, axis=1)[:, :samples]


def noise_levels(scenario: Scenario, sensing: Any) -> dict[str, float]:
    """Signal name -> the standard deviation of its noise: the scenario's ``noise`` and the
    sensors' (``[measurements] noise``, which wins where both name a signal)."""
    return {**scenario.noise, **(sensing.noise if sensing else {})}


def _quantized(value: Any, step: Any) -> Any:
    """``value`` rounded to the nearest multiple of ``step`` (a run-time step of 0: as is)."""
    if isinstance(step, float):
        return step * casadi.floor(value / step + 0.5)
    return casadi.if_else(step > 0, step * casadi.floor(value / step + 0.5), value)


def _scalar(value: np.ndarray) -> float | None:
    number = float(value)
    return None if math.isnan(number) else number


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
        Overrides of the design's parameter values (the controller's and the plant's, except
        where the design's ``[plant]`` fixes a value for the plant).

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
    design = as_design(design)
    if scenario is not None and not isinstance(scenario, Scenario):
        raise DesignError(
            "scenario",
            f"expected a Scenario (smc_design.parse_scenario), got {type(scenario).__name__}",
        )
    loop = cached_loop(design, scenario or design.scenario)
    loop.check_trajectory_memory()
    p = loop.law.parameter_vector(parameters)
    states, record = loop.run(p)
    try:
        result = loop.result(states, record)
    except SimulationError as exc:
        hint = "" if SINGULAR_SET in str(exc) else loop.integrator_hint(states, p)
        if hint:
            raise SimulationError(f"{exc}; {hint}") from None
        raise
    if error_did_not_fall(result):  # only then can the step be what the numbers show
        period = loop.scenario.sample_time or loop.scenario.dt
        for message in unresolved_reaching(design, loop.law, result.surfaces[0], p, period):
            warnings.warn(ResolutionWarning(message), stacklevel=caller_stacklevel())
    return result


_LOOPS: dict[str, ClosedLoop] = {}
_LOOP_CACHE_SIZE = 8
_LOOPS_LOCK = threading.Lock()


def cached_loop(design: Design, scenario: Scenario | None) -> ClosedLoop:
    """The closed loop of a design and scenario, built once per content in this process: a
    repeated `simulate` of the same design (the same file, even loaded again) reuses the
    compiled rollout, and a run with a controller outside the loop
    (`smc_design.studies.run_external`) its functions.

    Examples
    --------
    >>> from smc_design.schema import load_design
    >>> design = load_design("paper_nsmc")
    >>> cached_loop(design, design.scenario) is cached_loop(design, design.scenario)
    True
    """
    if scenario is None:
        raise DesignError("scenario", "missing: the design has no [scenario] and none was given")
    key = loop_key(design.document, scenario)
    with _LOOPS_LOCK:  # one build per content, also when threads ask at once
        loop = _LOOPS.get(key)
        if loop is None:
            loop = ClosedLoop.of(design, scenario)
            if len(_LOOPS) >= _LOOP_CACHE_SIZE:
                _LOOPS.pop(next(iter(_LOOPS)))
            _LOOPS[key] = loop
    return loop
