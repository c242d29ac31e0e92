"""Control-affine error models, each with the plant it is the error of: the built-in unicycle
(derived from its plant, not typed) and custom models (their own plant)."""

from __future__ import annotations

import dataclasses
import functools
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import sympy

from .angles import wrap
from .errors import DesignError
from .expressions import ExpressionContext, parse_expression
from .names import check_identifier, symbol
from .plants import Plant, Tracking, identity_plant

__all__ = [
    "BUILTIN_MODELS",
    "BuiltinModel",
    "ErrorModel",
    "ModelParameter",
    "affine_split",
    "custom_model",
    "unicycle",
]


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
        smc_design.errors.DesignError: plant.parameters.m: the mass must be > 0 kg, got -1
        """
        if self.positive is None:
            return
        if not (value > 0 if self.positive else value >= 0):
            sign = ">" if self.positive else ">="
            raise DesignError(
                field, f"the {self.meaning} must be {sign} 0 {self.unit}, got {value:g}"
            )


@dataclass(frozen=True)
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
        The plant the model is the error state of (`smc_design.plants.Plant`): what the closed
        loop integrates.
    reference_accelerations
        The symbols ``<ref>_ddot``, one per reference, when the dynamics or the surfaces use
        the references' rates (a cascade whose outer law reads ``omega_r_dot``); else empty.
    constraints
        Parameter name -> the range a physical constant of a built-in model must keep
        (`ModelParameter`); checked wherever a value is given.

    Examples
    --------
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


def _rates_of(references: Sequence[sympy.Symbol]) -> tuple[sympy.Symbol, ...]:
    return tuple(symbol(f"{r.name}_dot") for r in references)


@functools.cache
def unicycle() -> ErrorModel:
    """The unicycle error model: eq. 5 of the paper, derived from eq. 1 and eq. 4.

    The error e = Rot(theta)^T (p_r - p) is differentiated along the robot kinematics (eq. 1)
    and the reference kinematics, then written in the error coordinates; the result must not
    depend on the absolute poses, which is checked.
    """
    x, y, theta = (symbol(n) for n in ("x", "y", "theta"))
    x_r, y_r, theta_r = (symbol(n) for n in ("x_r", "y_r", "theta_r"))
    v, omega, v_r, omega_r = (symbol(n) for n in ("v", "omega", "v_r", "omega_r"))
    x_e, y_e, theta_e = (symbol(n) for n in ("x_e", "y_e", "theta_e"))

    rotation = sympy.Matrix(
        [
            [sympy.cos(theta), sympy.sin(theta), 0],
            [-sympy.sin(theta), sympy.cos(theta), 0],
            [0, 0, 1],
        ]
    )
    poses = sympy.Matrix([x, y, theta, x_r, y_r, theta_r])
    pose_rates = sympy.Matrix([v * sympy.cos(theta), v * sympy.sin(theta), omega])
    reference_rates = sympy.Matrix([v_r * sympy.cos(theta_r), v_r * sympy.sin(theta_r), omega_r])
    error_map = rotation * sympy.Matrix([x_r - x, y_r - y, theta_r - theta])  # eq. 4
    error_rates = error_map.jacobian(poses) * sympy.Matrix.vstack(pose_rates, reference_rates)

    offset = rotation.T * sympy.Matrix([x_e, y_e, 0])
    in_errors = {x_r: x + offset[0], y_r: y + offset[1], theta_r: theta + theta_e}
    # sin^2 + cos^2 = 1 is the only identity needed: 50 times faster than trigsimp, and the
    # check below proves the absolute pose has gone
    sin, cos = sympy.sin(theta), sympy.cos(theta)

    def in_error_coordinates(e: sympy.Expr) -> sympy.Expr:
        e = sympy.expand(sympy.expand_trig(sympy.expand(e)))
        return sympy.expand(e.subs(sin**2, 1 - cos**2))

    dynamics = error_rates.xreplace(in_errors).applyfunc(in_error_coordinates)
    leftover = dynamics.free_symbols & {x, y, theta}
    if leftover:  # pragma: no cover - a failure of the derivation itself
        raise RuntimeError(f"unicycle error model still depends on {leftover}")

    inputs = (v, omega)
    drift, input_matrix = affine_split(dynamics, inputs, "model.dynamics")
    references = (v_r, omega_r, *_rates_of((v_r, omega_r)))
    plant = Plant(
        "unicycle",
        tuple(poses),
        inputs,
        references,
        sympy.Matrix.vstack(pose_rates, reference_rates),
        sympy.Matrix([error_map[0], error_map[1], wrap(error_map[2])]),
        ("x_e", "y_e", "theta_e"),
        {"robot_pose": ("x", "y", "theta"), "reference_pose": ("x_r", "y_r", "theta_r")},
        initial_defaults={"robot_pose": (0.0, 0.0, 0.0), "reference_pose": (0.0, 0.0, 0.0)},
        poses={"robot": ("x", "y", "theta"), "reference": ("x_r", "y_r", "theta_r")},
        angles=("theta_e",),
        tracking=Tracking(("x_e", "y_e"), 0.02, "m"),
        units=_UNICYCLE_UNITS,
    )
    return ErrorModel(
        "unicycle",
        (x_e, y_e, theta_e),
        inputs,
        (v_r, omega_r),
        _rates_of((v_r, omega_r)),
        dynamics,
        drift,
        input_matrix,
        plant,
    )


_UNICYCLE_UNITS = {
    **dict.fromkeys(("x", "y", "x_r", "y_r", "x_e", "y_e"), "m"),
    **dict.fromkeys(("theta", "theta_r", "theta_e"), "rad"),
    "v": "m/s",
    "omega": "rad/s",
    "v_r": "m/s",
    "omega_r": "rad/s",
}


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
        The model an ``[outer]`` design must have (`smc_design.cascade`), or ``None``: the
        model takes no outer layer.
    check_scenario
        ``(model, parameters, scenario) -> None``: checks of a scenario that need the model's
        physics (warnings), or ``None``.
    """

    build: Callable[[Mapping[str, Any], Mapping[str, float]], ErrorModel]
    keys: frozenset[str]
    outer: str | None = None
    check_scenario: Callable[[ErrorModel, Mapping[str, float], Any], None] | None = None


def _diff_drive(table: Mapping[str, Any], parameters: Mapping[str, float]) -> ErrorModel:
    from .diff_drive import diff_drive  # it builds on the unicycle defined here

    return diff_drive(table, parameters)


def _diff_drive_scenario(model: ErrorModel, parameters: Mapping[str, float], scenario: Any) -> None:
    from .diff_drive import warn_reference_effort

    warn_reference_effort(model, parameters, scenario)


BUILTIN_MODELS: Mapping[str, BuiltinModel] = {
    "unicycle": BuiltinModel(lambda table, parameters: unicycle(), frozenset({"builtin"})),
    "diff_drive": BuiltinModel(
        _diff_drive, frozenset({"builtin", "actuation"}), "unicycle", _diff_drive_scenario
    ),
}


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
    rates = _rates_of(references)
    dynamics_raw = table.get("dynamics")
    if not isinstance(dynamics_raw, list) or len(dynamics_raw) != len(states):
        raise DesignError(
            "model.dynamics", f"expected a list of {len(states)} expressions, one per state"
        )
    names = {s.name: s for s in (*states, *inputs, *references, *rates)}
    context = ExpressionContext({**names, **parameters})
    dynamics = sympy.Matrix(
        [parse_expression(e, f"model.dynamics[{i}]", context) for i, e in enumerate(dynamics_raw)]
    )
    drift, input_matrix = affine_split(dynamics, inputs, "model.dynamics")
    plant = identity_plant(states, inputs, (*references, *rates), dynamics)
    units = _units(table.get("units"), [*names])
    if units:
        tracked = {units.get(n, "") for n in plant.tracking.names}
        tracking = Tracking(plant.tracking.names, plant.tracking.tolerance, tracked.pop())
        plant = dataclasses.replace(
            plant, units=units, tracking=tracking if not tracked else plant.tracking
        )
    return ErrorModel(
        "custom",
        tuple(states),
        tuple(inputs),
        tuple(references),
        rates,
        dynamics,
        drift,
        input_matrix,
        plant,
    )
