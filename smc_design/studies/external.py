"""The closed loop with a controller outside it: the plant, its sensors, disturbances and
saturation simulated here, the command computed elsewhere (the generated C on this machine, or
on a processor in an emulator) once per sample and held until the next.

The loop is the design's own `ClosedLoop` on its scenario made sampled (at ``sample_time``,
or at every step ``dt`` of a continuous scenario): at each update k it reads the measurement
y_k (noise and quantization included) and the reference vector r_k, hands them to the
controller, and holds the command it answers. The controller's state is written into the
loop's as the law's own loop keeps it (before the update at the update's sample, advanced from
the next step on), so the record (the surfaces of an integral surface, say) is that of the
controller that ran.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..core.errors import DesignError
from ..core.integrators import METHODS
from ..schema import Design, Scenario
from ..simulation import SimulationResult, cached_loop, reference_values

__all__ = ["ControllerReply", "ExternalController", "ExternalRun", "run_external", "sampled"]


@dataclass(frozen=True)
class ControllerReply:
    """What a controller answered at one update.

    Attributes
    ----------
    code
        Its return code (0: the command is valid; else the C ABI's code and a zero command).
    command
        (n_u,) the command, held until the next update.
    state
        (n_c,) its own state after the update.
    """

    code: int
    command: np.ndarray
    state: np.ndarray


class ExternalController(Protocol):
    """A controller that runs outside the loop (`run_external`)."""

    def start(self, reading: np.ndarray) -> np.ndarray:
        """Reset it from the sensors' first reading; its state (n_c,)."""
        ...

    def step(
        self, k: int, dt: float, reading: np.ndarray, reference: np.ndarray
    ) -> ControllerReply:
        """Update ``k``: the reading y_k, the reference vector r_k, the sample period."""
        ...


@dataclass(frozen=True)
class ExternalRun:
    """A run with an external controller.

    Attributes
    ----------
    result
        The run, as `smc_design.simulate` gives it (metrics included).
    times
        (K,) the time of each controller update.
    readings, references
        (K, n_x), (K, n_r): what the controller was given at each update.
    states
        (K, n_c): the controller's state before each update.
    codes
        (K,) each update's return code.
    commands
        (K, n_u): each update's command.
    sample_time
        The period of the updates.
    """

    result: SimulationResult
    times: np.ndarray
    readings: np.ndarray
    references: np.ndarray
    states: np.ndarray
    codes: np.ndarray
    commands: np.ndarray
    sample_time: float

    @property
    def refused(self) -> int:
        """How many updates returned a nonzero code (the loop applied u = 0 there)."""
        return int(np.count_nonzero(self.codes))


def sampled(scenario: Scenario) -> Scenario:
    """``scenario`` with a sampled controller: itself when it has ``sample_time``, else the same
    scenario updated at every step ``dt``.

    Examples
    --------
    >>> import smc_design
    >>> sampled(smc_design.load_design("paper_nsmc").scenario).sample_time
    0.001
    """
    if scenario.sample_time is not None:
        return scenario
    if METHODS[scenario.integrator].adaptive:
        raise DesignError(
            "scenario.integrator",
            f"{scenario.integrator} integrates a continuous controller; a controller outside"
            f" the loop (the generated C) is sampled (here every dt = {scenario.dt:g} s): use"
            " rk4, or give [scenario] sample_time with a fixed-step integrator",
        )
    return scenario.replace(sample_time=scenario.dt)


def run_external(
    design: Design,
    controller: ExternalController,
    scenario: Scenario | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ExternalRun:
    """Run ``design``'s scenario (made `sampled`) with ``controller`` computing the command.

    Parameters
    ----------
    design
        The design: its plant, scenario, sensors and metrics.
    controller
        Gets (k, T, y_k, r_k) at each update and answers a `ControllerReply`.
    scenario
        What to run; the design's own when ``None``.
    progress
        Called as ``progress(done, total)`` with the updates done, about a hundred times.

    Raises
    ------
    DesignError
        When there is no scenario, or it cannot be sampled.
    SimulationError
        When the run diverges.

    Examples
    --------
    >>> import smc_design
    >>> design = smc_design.load_design("paper_nsmc")
    >>> law = design.derive().vectorized()
    >>> class Law:
    ...     def start(self, reading):
    ...         return np.zeros(0)
    ...     def step(self, k, dt, reading, reference):
    ...         u = law(reading[None, :], reference[None, :])[0]
    ...         return ControllerReply(0, u, np.zeros(0))
    >>> short = design.scenario.replace(duration=0.5)
    >>> run = run_external(design, Law(), short)
    >>> run.readings.shape, run.refused
    ((501, 3), 0)
    """
    scenario = sampled(scenario or design.scenario or _missing())
    loop = cached_loop(design, scenario)  # its functions, not its state, are used: shared
    p = loop.parameter_vector()
    z = loop.initial_state()
    noise = loop.noise()
    times = loop.time_grid()
    hold = scenario.hold_steps
    updates = np.arange(0, times.size, hold)
    references = reference_values(scenario, loop.law, times[updates])
    held = loop.state_layout.slice("held")
    own = loop.state_layout.slice("controller")
    first = np.asarray(loop.measurement(z, 0.0, np.zeros(noise.shape[0]), p)).ravel()
    state = np.asarray(controller.start(first), dtype=float)
    n_u = held.stop - held.start
    readings = np.empty((updates.size, noise.shape[0]))
    commands = np.empty((updates.size, n_u))
    before = np.empty((updates.size, own.stop - own.start))
    codes = np.zeros(updates.size, dtype=int)
    states, records = np.empty((z.size, times.size)), None
    every = max(updates.size // 100, 1)
    for k, t in enumerate(times):
        if k % hold == 0:
            j = k // hold
            readings[j] = np.asarray(loop.measurement(z, t, noise[:, k], p)).ravel()
            reply = controller.step(j, float(scenario.sample_time), readings[j], references[j])
            codes[j], commands[j], before[j] = reply.code, reply.command, state
            z = z.copy()
            z[held], z[own] = reply.command, state
            state = np.asarray(reply.state, dtype=float)
            if progress is not None and (j % every == 0 or j == updates.size - 1):
                progress(j + 1, updates.size)
        states[:, k] = z
        z_next, record = loop.step(z, t, noise[:, k], 0.0, p)
        record = np.asarray(record).ravel()
        if records is None:
            records = np.empty((record.size, times.size))
        records[:, k] = record
        z = np.asarray(z_next).ravel()
        if k % hold == 0:
            z[own] = state  # as in the loop of the law: advanced at the update, held after it
    return ExternalRun(
        result=loop.result(states, records),
        times=times[updates],
        readings=readings,
        references=references,
        states=before,
        codes=codes,
        commands=commands,
        sample_time=float(scenario.sample_time),
    )


def _missing() -> Scenario:
    raise DesignError("scenario", "missing: the design has no [scenario] and none was given")
