"""The simulated plant, written once in sympy: its states, rates, and map to the error state.

A `Plant` is what the closed loop integrates. The controller sees the plant only through its
error map e = h(z, r): the unicycle integrates both poses (eq. 1) and reads the errors of
eq. 4 from them; a custom error model is its own plant (`identity_plant`). Simulation,
python-control interop and C verification all evaluate this one definition, translated to
CasADi by `smc_design.core.backends.sympy_to_casadi`; nothing here is written twice.

A design's ``[plant]`` table makes the simulated plant differ from the controller's model
(`with_changes`): other values of named parameters (model mismatch), or other rates
(an unmodelled effect).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi
import sympy

from ..core.backends import sympy_to_casadi
from ..core.errors import DesignError

__all__ = ["Plant", "Tracking", "identity_plant"]


@dataclass(frozen=True)
class Tracking:
    """Which error states make the tracking error, its band and its unit.

    The tracking error of a sample is max |e_i| over `names`; a run has converged when it stays
    below `tolerance` to the end (see `smc_design.simulation.metrics`).

    Examples
    --------
    >>> Tracking(("x_e", "y_e"), 0.02, "m").describe()
    'max(|x_e|, |y_e|) < 0.02 m'
    """

    names: tuple[str, ...]
    tolerance: float
    unit: str = ""

    @property
    def display(self) -> tuple[float, str]:
        """(scale, unit) in which errors are shown: metres as millimetres, others as they are.

        Examples
        --------
        >>> Tracking(("x_e",), 0.02, "m").display, Tracking(("q",), 0.01, "rad").display
        ((1000.0, 'mm'), (1.0, 'rad'))
        """
        return (1e3, "mm") if self.unit == "m" else (1.0, self.unit)

    def show(self, value: float) -> str:
        """An error value in its display unit.

        Examples
        --------
        >>> Tracking(("x_e",), 0.02, "m").show(0.0123), Tracking(("q",), 0.01, "rad").show(0.5)
        ('12.3 mm', '0.5 rad')
        >>> Tracking(("x_e",), 0.02, "m").show(3.2e-9)  # significant digits, not "0.000 mm"
        '3.2e-06 mm'
        """
        scale, unit = self.display
        return f"{value * scale:.4g} {unit}".rstrip()

    def describe(self) -> str:
        """The convergence criterion in words."""
        error = (
            f"|{self.names[0]}|"
            if len(self.names) == 1
            else (f"max({', '.join(f'|{n}|' for n in self.names)})")
        )
        return f"{error} < {self.tolerance:g}{' ' + self.unit if self.unit else ''}"


@dataclass(frozen=True, kw_only=True)
class Plant:
    """A plant z' = f(z, u, r) whose error state is e = h(z, r).

    Attributes
    ----------
    name
        ``"unicycle"``, or ``"custom"`` for the identity plant of a custom error model.
    states
        The plant's state symbols z, in order.
    inputs
        The input symbols u (the error model's inputs, same order).
    references
        The reference symbols r, then their ``_dot`` rates (the error model's order).
    rates
        z' as a column matrix in states, inputs, references and `parameters`.
    errors
        e = h(z, r), one entry per error state of the controller's model; angle errors are
        wrapped (`smc_design.core.angles.wrap`).
    error_names
        The error states' names.
    initial
        Scenario key -> names of the plant states it gives, in plant-state order: the initial
        state is these blocks concatenated (``robot_pose``, ``reference_pose`` for the
        unicycle; ``initial_state`` for a custom model).
    initial_defaults
        Scenario key -> the value used when the scenario does not give it.
    poses
        Label -> plant-state names of a planar pose [x, y, theta] (figures draw them).
    angles
        Names of the error states that are angles.
    tracking
        The default tracking error (`Tracking`); a design's ``[metrics]`` table may change it.
    units
        State or input name -> unit (absent: no unit known).
    overrides
        Parameter name -> value the plant uses instead of the controller's (model mismatch).
    parameters
        Parameter symbols that only the plant has (from ``[plant]``), with their values.
    sensors
        Sensor outputs the plant offers beyond its error states (``[measurements]`` may
        measure them): name -> d/dt of the signal (an expression of the plant states and
        parameters); each starts at 0. The differential drive's wheel angles (its encoders)
        are ``phi_R``, ``phi_L``.
    """

    name: str
    states: tuple[sympy.Symbol, ...]
    inputs: tuple[sympy.Symbol, ...]
    references: tuple[sympy.Symbol, ...]
    rates: sympy.Matrix
    errors: sympy.Matrix
    error_names: tuple[str, ...]
    initial: Mapping[str, tuple[str, ...]]
    initial_defaults: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    poses: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    angles: tuple[str, ...] = ()
    tracking: Tracking = Tracking((), 0.02)
    units: Mapping[str, str] = field(default_factory=dict)
    overrides: Mapping[str, float] = field(default_factory=dict)
    parameters: Mapping[str, float] = field(default_factory=dict)
    sensors: Mapping[str, sympy.Expr] = field(default_factory=dict)

    @property
    def state_names(self) -> list[str]:
        """Plant-state names in order."""
        return [s.name for s in self.states]

    def with_changes(
        self,
        overrides: Mapping[str, float] | None = None,
        rates: sympy.Matrix | None = None,
        parameters: Mapping[str, float] | None = None,
    ) -> Plant:
        """The same plant with other parameter values, other rates, or own parameters.

        Examples
        --------
        >>> from smc_design.models import unicycle
        >>> p = unicycle().plant.with_changes(overrides={"k": 2.0})
        >>> dict(p.overrides), p.name
        ({'k': 2.0}, 'unicycle')
        """
        return dataclasses.replace(
            self,
            overrides={**self.overrides, **(overrides or {})},
            rates=self.rates if rates is None else rates,
            parameters={**self.parameters, **(parameters or {})},
        )

    def initial_state(self, blocks: Mapping[str, Sequence[float]]) -> list[float]:
        """z(0) from the scenario's initial blocks (`initial`)."""
        missing = [key for key in self.initial if key not in blocks]
        if missing:
            raise DesignError(
                f"scenario.{missing[0]}",
                f"missing: the scenario was not made for the {self.name} plant (it starts from"
                f" {', '.join(self.initial)})",
            )
        return [float(v) for key in self.initial for v in blocks[key]]

    def _mapping(
        self,
        z: Any,
        r: Any,
        u: Any = None,
        p: Any = None,
        parameter_symbols: Sequence[sympy.Symbol] = (),
        given: Mapping[sympy.Symbol, Any] | None = None,
    ) -> dict[sympy.Symbol, Any]:
        mapping: dict[sympy.Symbol, Any] = {s: z[i] for i, s in enumerate(self.states)}
        mapping.update({s: r[i] for i, s in enumerate(self.references)})
        if u is not None:
            mapping.update({s: u[i] for i, s in enumerate(self.inputs)})
        if p is not None:
            mapping.update({s: p[i] for i, s in enumerate(parameter_symbols)})
        mapping.update({sympy.Symbol(n, real=True): v for n, v in self.parameters.items()})
        mapping.update({sympy.Symbol(n, real=True): v for n, v in self.overrides.items()})
        mapping.update(given or {})
        return mapping

    def casadi_rates(
        self,
        z: Any,
        u: Any,
        r: Any,
        p: Any,
        parameter_symbols: Sequence[sympy.Symbol],
        given: Mapping[sympy.Symbol, Any] | None = None,
    ) -> Any:
        """z' on CasADi values: ``p`` holds the design's parameters in the order of
        ``parameter_symbols``; overridden and plant-only parameters are constants unless
        ``given`` (symbol -> value) supplies them."""
        mapping = self._mapping(z, r, u, p, parameter_symbols, given)
        return casadi.vertcat(*(sympy_to_casadi(e, mapping) for e in self.rates))

    def casadi_sensor_rates(
        self,
        z: Any,
        r: Any,
        p: Any,
        parameter_symbols: Sequence[sympy.Symbol],
        given: Mapping[sympy.Symbol, Any] | None = None,
    ) -> Any:
        """d/dt of each of `sensors` on CasADi values (as `casadi_rates`)."""
        mapping = self._mapping(z, r, None, p, parameter_symbols, given)
        return casadi.vertcat(
            casadi.SX(0, 1), *(sympy_to_casadi(e, mapping) for e in self.sensors.values())
        )

    def casadi_errors(self, z: Any, r: Any) -> Any:
        """The error state e = h(z, r) on CasADi values."""
        mapping = self._mapping(z, r)
        return casadi.vertcat(*(sympy_to_casadi(e, mapping) for e in self.errors))


def identity_plant(
    states: Sequence[sympy.Symbol],
    inputs: Sequence[sympy.Symbol],
    references: Sequence[sympy.Symbol],
    dynamics: sympy.Matrix,
) -> Plant:
    """The plant of a custom error model: its own error state, integrated as written.

    Examples
    --------
    >>> e1, u = sympy.Symbol("e1", real=True), sympy.Symbol("u", real=True)
    >>> identity_plant([e1], [u], [], sympy.Matrix([u])).tracking.describe()
    '|e1| < 0.02'
    """
    names = tuple(s.name for s in states)
    return Plant(
        name="custom",
        states=tuple(states),
        inputs=tuple(inputs),
        references=tuple(references),
        rates=dynamics,
        errors=sympy.Matrix(list(states)),
        error_names=names,
        initial={"initial_state": names},
        tracking=Tracking(names, 0.02),
    )
