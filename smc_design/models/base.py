"""The model base: a control-affine error model (`ErrorModel`), its parameters with their
ranges (`ModelParameter`), the affine split and the row type of the built-in models."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import sympy

from ..core.errors import DesignError
from ..core.names import symbol
from .plants import Plant

__all__ = ["BuiltinModel", "ErrorModel", "ModelParameter", "affine_split", "reference_rates"]


@dataclass(frozen=True)
class ModelParameter:
    """A physical constant of a built-in model.

    Attributes
    ----------
    name
        Its parameter name in the design file.
    meaning
        What it is, for messages and docs.
    unit
        Its SI unit.
    default
        ``None``: the design must give it; a number: its value when the design does not
        (the controller's model then omits the effect; the simulated plant keeps it as a
        parameter of its own, so ``[plant] parameters`` can add it).
    positive
        True: must be > 0; False: must be >= 0; ``None``: any sign.
    """

    name: str
    meaning: str
    unit: str
    default: float | None = None
    positive: bool | None = True

    def check(self, value: float, field: str) -> None:
        """Refuse ``value`` (`DesignError` naming ``field``) outside this constant's range.

        Examples
        --------
        >>> ModelParameter("m", "mass", "kg").check(-1.0, "plant.parameters.m")
        Traceback (most recent call last):
        ...
        smc_design.DesignError: plant.parameters.m: the mass must be > 0 kg, got -1
        """
        if self.positive is None:
            return
        if not (value > 0 if self.positive else value >= 0):
            sign = ">" if self.positive else ">="
            raise DesignError(
                field, f"the {self.meaning} must be {sign} 0 {self.unit}, got {value:g}"
            )


@dataclass(frozen=True, kw_only=True)
class ErrorModel:
    """An error model xdot = f0(x, r) + B(x, r) u.

    Attributes
    ----------
    name
        ``"unicycle"`` or ``"custom"``.
    states, inputs, references
        The model's symbols, in declaration order.
    reference_rates
        The symbols ``<ref>_dot``, one per reference.
    dynamics
        xdot as a column matrix.
    drift, input_matrix
        f0 and B of the affine split (``dynamics == drift + input_matrix * u``).
    plant
        The plant the model is the error state of (`smc_design.models.Plant`): what the
        closed loop integrates.
    reference_accelerations
        The symbols ``<ref>_ddot``, one per reference, when the dynamics or the surfaces use
        the references' rates (a cascade whose outer law reads ``omega_r_dot``); else empty.
    constraints
        Parameter name -> the range a physical constant of a built-in model must keep
        (`ModelParameter`); checked wherever a value is given.

    Examples
    --------
    >>> from smc_design.models import unicycle
    >>> m = unicycle()
    >>> list(m.dynamics)
    [omega*y_e - v + v_r*cos(theta_e), -omega*x_e + v_r*sin(theta_e), -omega + omega_r]
    >>> m.input_matrix
    Matrix([
    [-1,  y_e],
    [ 0, -x_e],
    [ 0,   -1]])
    """

    name: str
    states: tuple[sympy.Symbol, ...]
    inputs: tuple[sympy.Symbol, ...]
    references: tuple[sympy.Symbol, ...]
    reference_rates: tuple[sympy.Symbol, ...]
    dynamics: sympy.Matrix
    drift: sympy.Matrix
    input_matrix: sympy.Matrix
    plant: Plant
    reference_accelerations: tuple[sympy.Symbol, ...] = ()
    constraints: Mapping[str, ModelParameter] = dataclasses.field(default_factory=dict)

    @property
    def state_names(self) -> list[str]:
        """State names in order."""
        return [s.name for s in self.states]

    @property
    def input_names(self) -> list[str]:
        """Input names in order."""
        return [s.name for s in self.inputs]

    @property
    def reference_names(self) -> list[str]:
        """Reference names in order (without the ``_dot`` derivatives)."""
        return [s.name for s in self.references]

    def signal_symbols(self) -> dict[str, sympy.Symbol]:
        """Every symbol a surface may use: states, references and their rates, by name."""
        symbols = (*self.states, *self.references, *self.reference_rates)
        return {s.name: s for s in (*symbols, *self.reference_accelerations)}

    def with_reference_accelerations(self) -> ErrorModel:
        """The same model whose ``r`` also carries the references' second derivatives."""
        accelerations = tuple(symbol(f"{r.name}_ddot") for r in self.references)
        return dataclasses.replace(self, reference_accelerations=accelerations)


def affine_split(
    dynamics: sympy.Matrix, inputs: Sequence[sympy.Symbol], field: str
) -> tuple[sympy.Matrix, sympy.Matrix]:
    """f0 and B of dynamics = f0 + B u, or `DesignError` naming ``field`` when the dynamics
    are not affine in an input."""
    input_matrix = dynamics.jacobian(sympy.Matrix(inputs))
    for i, row in enumerate(input_matrix.tolist()):
        for entry, u in zip(row, inputs):
            if entry.free_symbols & set(inputs) or entry.has(sympy.DiracDelta):
                raise DesignError(f"{field}[{i}]", f"dynamics are not affine in the input {u}")
    drift = dynamics.xreplace({u: 0 for u in inputs})
    return drift, input_matrix


def reference_rates(references: Sequence[sympy.Symbol]) -> tuple[sympy.Symbol, ...]:
    """The rate symbol ``<name>_dot`` of each reference.

    Examples
    --------
    >>> reference_rates((symbol("v_r"),))
    (v_r_dot,)
    """
    return tuple(symbol(f"{r.name}_dot") for r in references)


@dataclass(frozen=True)
class BuiltinModel:
    """A row of `BUILTIN_MODELS`: how ``[model] builtin = "<name>"`` builds its model.

    Attributes
    ----------
    build
        ``(table, parameters) -> ErrorModel`` from the ``[model]`` table and the design's
        parameter values.
    keys
        The ``[model]`` keys it accepts.
    outer
        The model an ``[outer]`` design must have (`smc_design.schema.cascade`), or ``None``: the
        model takes no outer layer.
    check_scenario
        ``(model, parameters, scenario) -> None``: checks of a scenario that need the model's
        physics (warnings), or ``None``.
    """

    build: Callable[[Mapping[str, Any], Mapping[str, float]], ErrorModel]
    keys: frozenset[str]
    outer: str | None = None
    check_scenario: Callable[[ErrorModel, Mapping[str, float], Any], None] | None = None
