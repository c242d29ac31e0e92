"""The result of one closed-loop run: its trajectories, metrics and CSV, and the error of a
run that diverged."""

from __future__ import annotations

import errno
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi
import numpy as np
import sympy

from ..core.backends import sympy_to_casadi
from ..core.errors import DesignError
from ..models.plants import Tracking
from ..output.files import atomic_path
from ..schema.scenario import TIME, Scenario
from ..synthesis.law import ControlLaw

__all__ = [
    "Column",
    "SimulationError",
    "SimulationResult",
    "check_columns",
    "column_sources",
    "reference_signals",
    "reference_values",
    "reference_vector",
]


class SimulationError(RuntimeError):
    """A simulation that diverged; the message names the time and the state."""


@dataclass(frozen=True, eq=False, kw_only=True)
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
        Error states, shape (N+1, n_states), in `state_names` order (angle errors wrapped).
    inputs
        Controller commands before saturation, (N+1, n_inputs).
    commands
        Commands after saturation, (N+1, n_inputs).
    applied
        What the plant received: saturated command plus disturbance.
    surfaces
        Sliding surfaces on the true error, (N+1, n_surfaces).
    controller_states
        The law's own states, (N+1, n_controller_states).
    poses
        The plant's planar poses by label (the unicycle: ``{"robot": (N+1, 3), "reference":
        (N+1, 3)}`` of [x, y, theta]); ``None`` for a plant without poses.
    metrics
        ``convergence_time`` (s, ``None`` if not converged), ``max_error`` (in the tracking
        error's unit), ``itae``, ``effort``, ``chattering`` (`smc_design.simulation.metrics`).
    plant_states, plant_state_names
        The plant's own states, (N+1, n_plant), and their names.
    tracking
        What the metrics call the tracking error (`smc_design.models.plants.Tracking`).
    units
        Signal name -> unit, where the plant knows it.
    controller_state_names
        The names of `controller_states` (reaching-law states, integrals, observer states).
    measurements
        What an output-feedback controller read at each sample (noise and quantization
        included), (N+1, n_outputs); ``None`` for state feedback.
    measured_names
        The measured outputs, the columns of `measurements`.
    estimation_errors
        Estimate minus true value of each estimated state, (N+1, n_estimated).
    estimated_names
        The estimated states, the columns of `estimation_errors`.
    estimation
        Estimated state -> ``{"max": ..., "rms": ...}`` of its estimation error after the
        settling time (``[measurements] settling_time``, else a tenth of the run).

    Examples
    --------
    >>> import smc_design
    >>> r = smc_design.simulate("paper_nsmc")
    >>> r.states.shape, round(r.metrics["convergence_time"], 3) < 2
    ((10001, 3), True)
    >>> r.tracking.describe()
    'max(|x_e|, |y_e|) < 0.02 m'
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
    plant_states: np.ndarray | None = None
    plant_state_names: list[str] = field(default_factory=list)
    tracking: Tracking | None = None
    units: Mapping[str, str] = field(default_factory=dict)
    controller_state_names: list[str] = field(default_factory=list)
    measurements: np.ndarray | None = None
    measured_names: list[str] = field(default_factory=list)
    estimation_errors: np.ndarray | None = None
    estimated_names: list[str] = field(default_factory=list)
    estimation: dict[str, dict[str, float]] = field(default_factory=dict)

    def estimate(self, name: str) -> np.ndarray:
        """The controller's estimate of state ``name`` over the run (true value plus its
        estimation error).

        Examples
        --------
        >>> import smc_design
        >>> r = smc_design.simulate("pendulum_levant")
        >>> r.estimate("e2").shape
        (10001,)

        Raises
        ------
        DesignError
            Naming ``name`` when the run has no estimate of that state (a measured state, a
            state-feedback run).
        """
        if name not in self.estimated_names:
            known = ", ".join(self.estimated_names) or "none: the law reads every state"
            raise DesignError("name", f"{name!r} is not an estimated state (estimated: {known})")
        i = self.estimated_names.index(name)
        assert self.estimation_errors is not None
        return self.states[:, self.state_names.index(name)] + self.estimation_errors[:, i]

    def columns(self) -> dict[str, np.ndarray]:
        """Every recorded signal by column name, as written to CSV: the plant's own states
        (where they are not the error states), the errors, commands, surfaces."""
        plant = self.plant_state_names if self.plant_states is not None else []
        measured = self.measured_names if self.measurements is not None else []
        values: list[np.ndarray] = [self.t]
        values += [
            self.plant_states[:, i] for i, n in enumerate(plant) if n not in self.state_names
        ]  # type: ignore[index]
        values += list(self.states.T)
        for i in range(len(self.input_names)):
            values += [self.inputs[:, i], self.applied[:, i]]
        values += list(self.surfaces.T)
        values += list(self.controller_states.T)[: len(self.controller_state_names)]
        values += [self.measurements[:, i] for i in range(len(measured))]  # type: ignore[index]
        for i, name in enumerate(self.estimated_names):
            values += [self.estimate(name), self.estimation_errors[:, i]]  # type: ignore[index]
        names = column_sources(
            plant,
            self.state_names,
            self.input_names,
            self.surfaces.shape[1],
            self.controller_state_names,
            measured,
            self.estimated_names,
        )
        return {column.name: value for column, value in zip(names, values, strict=True)}

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write every signal of `columns` as CSV, atomically; returns the path.

        Raises
        ------
        DesignError
            Naming ``path`` when it cannot be written (a folder, a missing folder, no
            permission); nothing is left of the attempt.
        """
        columns = self.columns()
        header = ",".join(columns)
        table = np.column_stack(list(columns.values()))
        target = Path(path)
        if target.is_dir():
            raise DesignError("path", f"{target} is a folder: name a file for the CSV")
        try:
            with atomic_path(target) as temporary:
                np.savetxt(temporary, table, delimiter=",", header=header, comments="", fmt="%.10g")
        except OSError as exc:
            if exc.errno not in _CANNOT_WRITE_THERE:
                raise  # a full disk, an I/O error: the caller's to report (OutputWriteError)
            raise DesignError("path", f"cannot write {target}: {exc.strerror or exc}") from None
        return target

    def plot(self, which: str = "all") -> Any:
        """Figures of the run (matplotlib); see `smc_design.figures.plot_simulation`."""
        from ..figures.trajectories import (
            plot_simulation,  # matplotlib only when a figure is asked for
        )

        return plot_simulation(self, which)


_CANNOT_WRITE_THERE = frozenset(
    {errno.ENOENT, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR, errno.EROFS}
    | {errno.ENAMETOOLONG}
)
"""The errors of a path that cannot take a CSV at all (a `DesignError` naming it); others, a
full disk first, are raised as they came."""


@dataclass(frozen=True)
class Column:
    """A column of a simulation's CSV: its name, what it holds, and the design field that
    names it where the design declares the name (``None``: the toolkit derives it)."""

    name: str
    holds: str
    declared_in: str | None = None


def column_sources(
    plant_state_names: Sequence[str],
    state_names: Sequence[str],
    input_names: Sequence[str],
    surfaces: int,
    controller_state_names: Sequence[str],
    measured_names: Sequence[str],
    estimated_names: Sequence[str],
) -> list[Column]:
    """The columns of `SimulationResult.columns`, in order: the time, the plant's own states
    (where they are not error states), the states, each input's command and applied command,
    the surfaces, the controller states, the measurements, the estimates and their errors.

    Examples
    --------
    >>> [c.name for c in column_sources([], ["e1", "e2"], ["u"], 1, [], ["e1"], [])]
    ['t', 'e1', 'e2', 'u_cmd', 'u_applied', 's1', 'e1_measured']
    """
    columns = [Column("t", "the time")]
    columns += [
        Column(n, f"the plant's state {n}", "model")
        for n in plant_state_names
        if n not in state_names
    ]
    columns += [Column(n, f"the state {n}", "model.states") for n in state_names]
    for n in input_names:
        columns += [
            Column(f"{n}_cmd", f"input {n}'s command"),
            Column(f"{n}_applied", f"input {n}'s applied command"),
        ]
    columns += [Column(f"s{i + 1}", f"surface {i + 1}") for i in range(surfaces)]
    columns += [
        Column(n, f"the controller state {n}", "controller") for n in controller_state_names
    ]
    columns += [Column(f"{n}_measured", f"the measurement of {n}") for n in measured_names]
    for n in estimated_names:
        columns += [
            Column(f"{n}_estimate", f"the estimate of {n}"),
            Column(f"{n}_estimation_error", f"the estimation error of {n}"),
        ]
    return columns


def check_columns(columns: Sequence[Column]) -> None:
    """Refuse names that would give two signals one CSV column (a state named ``u_applied``
    beside input ``u``: its column held the applied command, silently), naming the field
    that declares the name."""
    seen: dict[str, Column] = {}
    for column in columns:
        first = seen.setdefault(column.name, column)
        if first is column:
            continue
        declared = column if column.declared_in is not None else first
        raise DesignError(
            declared.declared_in or "model",
            f"{column.name!r} would be both {first.holds} and {column.holds} in the"
            " simulation's CSV columns: name it otherwise",
        )


def reference_vector(scenario: Scenario, law: ControlLaw, t: Any) -> Any:
    """`reference_signals` at time ``t`` (a CasADi symbol or number), as one CasADi vector
    (0 x 1 for a law without references)."""
    return casadi.vertcat(
        *(sympy_to_casadi(e, {TIME: t}) for e in reference_signals(scenario, law))
    )


def reference_signals(scenario: Scenario, law: ControlLaw) -> list[sympy.Expr]:
    """The law's ``r`` vector as expressions in t: the scenario's references, their rates,
    then t itself for a law that uses the time (`ControlLaw.reference_symbols`).

    Examples
    --------
    >>> from smc_design import load_design
    >>> d = load_design("paper_nsmc")
    >>> reference_signals(d.scenario, d.derive())
    [2, 1, 0, 0]
    """
    names = law.model.reference_names
    signals = [scenario.references[n] for n in names]
    signals += [scenario.reference_rates[n] for n in names]
    if law.model.reference_accelerations:
        signals += [scenario.reference_accelerations[n] for n in names]
    return signals + ([TIME] if law.uses_time else [])


def reference_values(scenario: Scenario, law: ControlLaw, times: np.ndarray) -> np.ndarray:
    """The law's ``r`` vector (`reference_signals`) at each of ``times``: (len(times), n_r).

    Examples
    --------
    >>> from smc_design import load_design
    >>> d = load_design("paper_nsmc")
    >>> reference_values(d.scenario, d.derive(), np.array([0.0, 1.0])).tolist()
    [[2.0, 1.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0]]
    """
    times = np.asarray(times, dtype=float)
    signals = reference_signals(scenario, law)
    if not signals:
        return np.zeros((times.size, 0))
    t = casadi.SX.sym("t")
    values = casadi.vertcat(*(sympy_to_casadi(e, {TIME: t}) for e in signals))
    function = casadi.Function("references", [t], [values]).map(times.size)
    return np.asarray(function(times[None, :])).T.reshape(times.size, -1)
