"""Control-affine error models: the built-in unicycle (derived, not typed) and custom models."""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import sympy

from .errors import DesignError
from .expressions import ExpressionContext, parse_expression
from .names import check_identifier, symbol

__all__ = ["BUILTIN_MODELS", "ErrorModel", "UnicycleGeometry", "custom_model", "unicycle"]


@dataclass(frozen=True)
class UnicycleGeometry:
    """The plant behind the unicycle error model, for simulation.

    Attributes
    ----------
    pose
        Robot pose symbols (x, y, theta).
    reference_pose
        Reference pose symbols (x_r, y_r, theta_r).
    pose_rates
        d/dt of the robot pose, eq. 1 (in v, omega).
    reference_pose_rates
        d/dt of the reference pose (the same kinematics driven by v_r, omega_r).
    error_map
        The error state as a function of both poses, eq. 4.
    """

    pose: tuple[sympy.Symbol, ...]
    reference_pose: tuple[sympy.Symbol, ...]
    pose_rates: sympy.Matrix
    reference_pose_rates: sympy.Matrix
    error_map: sympy.Matrix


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
    geometry
        The plant behind the error model, when the model has one (the unicycle).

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
    geometry: UnicycleGeometry | None = None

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
        return {s.name: s for s in symbols}


def _affine_split(
    dynamics: sympy.Matrix, inputs: Sequence[sympy.Symbol], field: str
) -> tuple[sympy.Matrix, sympy.Matrix]:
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
    dynamics = error_rates.xreplace(in_errors).applyfunc(
        lambda e: sympy.trigsimp(sympy.expand_trig(sympy.expand(e)))
    )
    leftover = dynamics.free_symbols & {x, y, theta}
    if leftover:  # pragma: no cover - a failure of the derivation itself
        raise RuntimeError(f"unicycle error model still depends on {leftover}")

    inputs = (v, omega)
    drift, input_matrix = _affine_split(dynamics, inputs, "model.dynamics")
    geometry = UnicycleGeometry(
        (x, y, theta), (x_r, y_r, theta_r), pose_rates, reference_rates, error_map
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
        geometry,
    )


BUILTIN_MODELS: Mapping[str, Callable[[], ErrorModel]] = {"unicycle": unicycle}


def _names(table: Mapping[str, object], key: str, seen: dict[str, str]) -> list[str]:
    field = f"model.{key}"
    raw = table.get(key)
    if not isinstance(raw, list) or not raw:
        raise DesignError(field, "expected a non-empty list of names")
    names = []
    for i, item in enumerate(raw):
        name = check_identifier(item, f"{field}[{i}]")
        if name in seen:
            raise DesignError(f"{field}[{i}]", f"{name!r} is already declared in {seen[name]}")
        seen[name] = field
        names.append(name)
    return names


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
    drift, input_matrix = _affine_split(dynamics, inputs, "model.dynamics")
    return ErrorModel(
        "custom",
        tuple(states),
        tuple(inputs),
        tuple(references),
        rates,
        dynamics,
        drift,
        input_matrix,
    )
