"""Custom models: a ``[model]`` table of states, inputs, references and dynamics, with the
plant that integrates its error state directly."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence

import sympy

from ..core.errors import DesignError
from ..core.expressions import ExpressionContext, parse_expression
from ..core.names import check_identifier, symbol
from .base import ErrorModel, affine_split, reference_rates
from .plants import Tracking, identity_plant

__all__ = ["MAX_SIGNALS", "custom_model"]


MAX_SIGNALS = {"states": 64, "inputs": 32, "references": 64}
"""Signals a custom model may declare: the exact derivation is symbolic in all of them (200
states and inputs took 7 s, 1000 did not end)."""


def _names(table: Mapping[str, object], key: str, seen: dict[str, str]) -> list[str]:
    field = f"model.{key}"
    raw = table.get(key)
    if not isinstance(raw, list) or not raw:
        raise DesignError(field, "expected a non-empty list of names")
    if len(raw) > MAX_SIGNALS[key]:
        raise DesignError(field, f"{len(raw)} {key}: at most {MAX_SIGNALS[key]}")
    names = []
    for i, item in enumerate(raw):
        name = check_identifier(item, f"{field}[{i}]")
        if name in seen:
            raise DesignError(f"{field}[{i}]", f"{name!r} is already declared in {seen[name]}")
        seen[name] = field
        names.append(name)
    return names


_UNIT = re.compile(r"[A-Za-z0-9/^*. _()-]{1,16}\Z")


def _units(table: object, names: Sequence[str]) -> dict[str, str]:
    """``[model] units = { name = "unit" }``: short plain text, for labels and messages."""
    if table is None:
        return {}
    if not isinstance(table, Mapping):
        raise DesignError("model.units", 'expected a table {name = "unit"}')
    units = {}
    for key, unit in table.items():
        if key not in names:
            raise DesignError(
                f"model.units.{key}",
                f"unknown name (states, inputs, references: {', '.join(names)})",
            )
        if not isinstance(unit, str) or not _UNIT.match(unit):
            raise DesignError(
                f"model.units.{key}", "expected up to 16 letters, digits, spaces or / ^ * . _ ( ) -"
            )
        units[key] = unit
    return units


def custom_model(
    table: Mapping[str, object], parameters: Mapping[str, sympy.Symbol], seen: dict[str, str]
) -> ErrorModel:
    """Build a control-affine error model from a design file's ``[model]`` table.

    Parameters
    ----------
    table
        The ``[model]`` table with ``states``, ``inputs``, ``references``, ``dynamics``.
    parameters
        Parameter symbols the dynamics may use.
    seen
        Names declared so far and where; extended with the model's names.

    Examples
    --------
    >>> m = custom_model({"states": ["e1", "e2"], "inputs": ["u"], "references": ["w"],
    ...                   "dynamics": ["e2", "-w**2*sin(e1) + u"]}, {}, {})
    >>> m.input_matrix
    Matrix([
    [0],
    [1]])
    """
    states = [symbol(n) for n in _names(table, "states", seen)]
    inputs = [symbol(n) for n in _names(table, "inputs", seen)]
    references = (
        [symbol(n) for n in _names(table, "references", seen)]
        if table.get("references") not in (None, [])
        else []
    )
    rates = reference_rates(references)
    # a tracking error model's rates hold the reference's second derivative (e2' = ... - yr_ddot)
    accelerations = tuple(symbol(f"{r.name}_ddot") for r in references)
    dynamics_raw = table.get("dynamics")
    if not isinstance(dynamics_raw, list) or len(dynamics_raw) != len(states):
        raise DesignError(
            "model.dynamics", f"expected a list of {len(states)} expressions, one per state"
        )
    names = {s.name: s for s in (*states, *inputs, *references, *rates)}
    context = ExpressionContext({**names, **{a.name: a for a in accelerations}, **parameters})
    dynamics = sympy.Matrix(
        [parse_expression(e, f"model.dynamics[{i}]", context) for i, e in enumerate(dynamics_raw)]
    )
    if not dynamics.free_symbols & set(accelerations):
        accelerations = ()
    drift, input_matrix = affine_split(dynamics, inputs, "model.dynamics")
    plant = identity_plant(states, inputs, (*references, *rates, *accelerations), dynamics)
    units = _units(table.get("units"), [*names])
    if units:
        tracked = {units.get(n, "") for n in plant.tracking.names}
        tracking = Tracking(plant.tracking.names, plant.tracking.tolerance, tracked.pop())
        plant = dataclasses.replace(
            plant, units=units, tracking=tracking if not tracked else plant.tracking
        )
    return ErrorModel(
        name="custom",
        states=tuple(states),
        inputs=tuple(inputs),
        references=tuple(references),
        reference_rates=rates,
        dynamics=dynamics,
        drift=drift,
        input_matrix=input_matrix,
        plant=plant,
        reference_accelerations=accelerations,
    )
