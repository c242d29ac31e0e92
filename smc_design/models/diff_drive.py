"""The torque-level differential-drive robot: the paper's future work.

The reduced dynamic model of Fierro and Lewis (1997) for a robot whose wheels are on one axle:
the pose kinematics of the unicycle (eq. 1 of the paper) for the axle midpoint, plus

    M v' + V(v) v + F v = B tau,    v = (v, omega),
    M = diag(m, J),  V(v) v = (-m d omega^2, m d omega v),  F = diag(c_v, c_omega),
    B = (1/r_w) [[1, 1], [b, -b]],  tau = (tau_R, tau_L),

with m the mass, J the yaw inertia about the axle midpoint, r_w the wheel radius, b half the
track, d the centre of mass ahead of the axle, c_v and c_omega viscous friction. With
``actuation = "voltage"`` each wheel is driven through a DC motor and gearbox (the inductance
neglected: its time constant is far below the mechanics'):

    tau = n_g k_t (u - n_g k_e w) / R_a,   w_R = (v + b omega) / r_w,   w_L = (v - b omega) / r_w.

The error states are the unicycle's (x_e, y_e, theta_e) followed by the velocities (v, omega):
the same error map, differentiated along this plant (derived, not typed). The model's
constants are design parameters (``[parameters]``), so ``[plant] parameters`` gives the
simulated robot other values (mass +30 %) and ``[tuning]`` never moves them by accident.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import sympy

from ..core.errors import DesignError, caller_stacklevel
from ..core.names import symbol
from .base import ErrorModel, ModelParameter, affine_split
from .plants import Plant
from .unicycle import unicycle

__all__ = [
    "ACTUATIONS",
    "DIFF_DRIVE_PARAMETERS",
    "ReferenceEffortWarning",
    "check_model_parameters",
    "diff_drive",
    "reference_inputs",
    "warn_reference_effort",
]


_MECHANICS = (
    ModelParameter("m", "mass", "kg"),
    ModelParameter("J", "yaw inertia about the axle midpoint", "kg m^2"),
    ModelParameter("r_w", "wheel radius", "m"),
    ModelParameter("b", "half-track (axle midpoint to wheel)", "m"),
    ModelParameter("d", "centre of mass ahead of the axle", "m", 0.0, None),
    ModelParameter("c_v", "viscous friction on v", "N s/m", 0.0, False),
    ModelParameter("c_omega", "viscous friction on omega", "N m s/rad", 0.0, False),
)
_MOTOR = (
    ModelParameter("k_t", "motor torque constant", "N m/A"),
    ModelParameter("k_e", "motor back-EMF constant", "V s/rad"),
    ModelParameter("R_a", "motor armature resistance", "ohm"),
    ModelParameter("n_g", "gear ratio (motor turns per wheel turn)", ""),
)
ACTUATIONS = {"torque": ("tau_R", "tau_L"), "voltage": ("u_R", "u_L")}
"""Actuation -> the input names (right wheel, left wheel)."""

DIFF_DRIVE_PARAMETERS = {
    "torque": _MECHANICS,
    "voltage": (*_MECHANICS, *_MOTOR),
}
"""Actuation -> the model's physical constants, in the order the docs list them."""

_UNITS = {
    **dict.fromkeys(("x", "y", "x_r", "y_r", "x_e", "y_e"), "m"),
    **dict.fromkeys(("theta", "theta_r", "theta_e", "phi_R", "phi_L"), "rad"),
    **dict.fromkeys(("v", "v_r"), "m/s"),
    **dict.fromkeys(("omega", "omega_r"), "rad/s"),
    **dict.fromkeys(ACTUATIONS["torque"], "N m"),
    **dict.fromkeys(ACTUATIONS["voltage"], "V"),
}


def check_model_parameters(
    actuation: str, values: Mapping[str, float], where: str = "parameters"
) -> dict[str, float]:
    """The constants a design gives, checked; returns the defaults of the ones it omits.

    Raises
    ------
    DesignError
        A required constant is missing, or one is out of its range.

    Examples
    --------
    >>> check_model_parameters("torque", {"m": 1.0, "J": 0.01, "r_w": 0.033, "b": 0.08})
    {'d': 0.0, 'c_v': 0.0, 'c_omega': 0.0}
    >>> check_model_parameters("torque", {"m": -1.0, "J": 0.01, "r_w": 0.033, "b": 0.08})
    Traceback (most recent call last):
    ...
    smc_design.DesignError: parameters.m: the mass must be > 0 kg, got -1
    """
    omitted = {}
    for row in DIFF_DRIVE_PARAMETERS[actuation]:
        if row.name not in values:
            if row.default is None:
                raise DesignError(
                    f"{where}.{row.name}",
                    f"missing: the diff_drive model ({actuation} actuation) needs {row.name}"
                    f" ({row.meaning}, {row.unit})".replace(", )", ")"),
                )
            omitted[row.name] = row.default
            continue
        row.check(values[row.name], f"{where}.{row.name}")
    return omitted


def model_constraints(actuation: str) -> dict[str, ModelParameter]:
    """Parameter name -> its row, for checking values given elsewhere (``[plant]``)."""
    return {row.name: row for row in DIFF_DRIVE_PARAMETERS[actuation]}


def diff_drive(table: Mapping[str, object], parameters: Mapping[str, float]) -> ErrorModel:
    """The differential-drive error model for a design's ``[model]`` table and parameters.

    Parameters
    ----------
    table
        ``{"builtin": "diff_drive", "actuation": "torque" | "voltage"}`` (torque by default).
    parameters
        The design's parameter values: the model's constants must be among them
        (`DIFF_DRIVE_PARAMETERS`).

    Examples
    --------
    >>> m = diff_drive({}, {"m": 1.0, "J": 0.01, "r_w": 0.05, "b": 0.1})
    >>> [s.name for s in m.states], [u.name for u in m.inputs]
    (['x_e', 'y_e', 'theta_e', 'v', 'omega'], ['tau_R', 'tau_L'])
    >>> m.dynamics[3], m.dynamics[4]
    ((tau_L + tau_R)/(m*r_w), b*(-tau_L + tau_R)/(J*r_w))
    """
    actuation = table.get("actuation", "torque")
    if actuation not in ACTUATIONS:
        raise DesignError(
            "model.actuation",
            f"unknown actuation {actuation!r} (one of: {', '.join(ACTUATIONS)})",
        )
    omitted = check_model_parameters(actuation, parameters)
    kinematic = unicycle()
    p = {row.name: symbol(row.name) for row in DIFF_DRIVE_PARAMETERS[actuation]}
    v, omega = kinematic.inputs
    inputs = tuple(symbol(n) for n in ACTUATIONS[actuation])
    torques = _wheel_torques(actuation, inputs, v, omega, p)
    m, inertia, r_w, b, d = p["m"], p["J"], p["r_w"], p["b"], p["d"]
    force = (torques[0] + torques[1]) / r_w + m * d * omega**2 - p["c_v"] * v
    moment = b * (torques[0] - torques[1]) / r_w - m * d * omega * v - p["c_omega"] * omega
    velocity_rates = sympy.Matrix([force / m, moment / inertia])

    base = kinematic.plant
    poses, references = base.states[:3], base.states[3:]
    plant_rates = sympy.Matrix.vstack(base.rates[:3, :], velocity_rates, base.rates[3:, :])
    controller_model = {p[name]: value for name, value in omitted.items()}
    dynamics = sympy.Matrix.vstack(kinematic.dynamics, velocity_rates).xreplace(controller_model)
    drift, input_matrix = affine_split(dynamics, inputs, "model.dynamics")
    plant = Plant(
        name="diff_drive",
        states=(*poses, v, omega, *references),
        inputs=inputs,
        references=base.references,
        rates=plant_rates,
        errors=sympy.Matrix.vstack(base.errors, sympy.Matrix([v, omega])),
        error_names=(*kinematic.state_names, "v", "omega"),
        initial={
            "robot_pose": ("x", "y", "theta"),
            "robot_velocity": ("v", "omega"),
            "reference_pose": ("x_r", "y_r", "theta_r"),
        },
        initial_defaults={**base.initial_defaults, "robot_velocity": (0.0, 0.0)},
        poses=base.poses,
        angles=base.angles,
        tracking=base.tracking,
        units=_UNITS,
        parameters=omitted,
        # the encoders: each wheel's angle, from its speed (v +- b omega)/r_w
        sensors={"phi_R": (v + b * omega) / r_w, "phi_L": (v - b * omega) / r_w},
    )
    return ErrorModel(
        name="diff_drive",
        states=(*kinematic.states, v, omega),
        inputs=inputs,
        references=kinematic.references,
        reference_rates=kinematic.reference_rates,
        dynamics=dynamics,
        drift=drift,
        input_matrix=input_matrix,
        plant=plant,
        constraints=model_constraints(actuation),
    )


def _wheel_torques(
    actuation: str,
    inputs: tuple[sympy.Symbol, ...],
    v: sympy.Symbol,
    omega: sympy.Symbol,
    p: Mapping[str, sympy.Symbol],
) -> tuple[sympy.Expr, sympy.Expr]:
    if actuation == "torque":
        return inputs[0], inputs[1]
    wheel_speeds = ((v + p["b"] * omega) / p["r_w"], (v - p["b"] * omega) / p["r_w"])
    gain = p["n_g"] * p["k_t"] / p["R_a"]
    right, left = (gain * (u - p["n_g"] * p["k_e"] * w) for u, w in zip(inputs, wheel_speeds))
    return right, left


class ReferenceEffortWarning(UserWarning):
    """The reference trajectory itself needs more torque (or voltage) than the scenario's
    limits allow: no controller can track it there."""


def reference_inputs(
    model: ErrorModel,
    parameters: Mapping[str, float],
    references: Mapping[str, sympy.Expr],
    rates: Mapping[str, sympy.Expr],
    times: Sequence[float],
) -> dict[str, list[float]]:
    """The inputs that keep the robot on the reference (zero error, v = v_r, omega = omega_r,
    accelerating as the reference does), at each of ``times``: the feedforward effort.

    Examples
    --------
    >>> m = diff_drive({}, {"m": 2.0, "J": 0.1, "r_w": 0.05, "b": 0.1, "c_v": 1.0})
    >>> t = symbol("t")
    >>> u = reference_inputs(m, {"m": 2.0, "J": 0.1, "r_w": 0.05, "b": 0.1, "c_v": 1.0},
    ...                      {"v_r": t, "omega_r": 0}, {"v_r": 1, "omega_r": 0}, [0.0, 1.0])
    >>> {name: [round(x, 9) for x in values] for name, values in u.items()}
    {'tau_R': [0.05, 0.075], 'tau_L': [0.05, 0.075]}
    """
    v, omega = (symbol(n) for n in ("v", "omega"))
    targets = sympy.Matrix([symbol("v_r_dot"), symbol("omega_r_dot")])
    # the velocity rows of the affine split: v' = f0 + B u
    solution = model.input_matrix[3:, :].LUsolve(targets - model.drift[3:, :])
    values = {symbol(n): sympy.Float(x) for n, x in parameters.items()}
    out: dict[str, list[float]] = {u.name: [] for u in model.inputs}
    t = symbol("t")
    for time in times:
        point = {
            **values,
            v: sympy.sympify(references["v_r"]).subs(t, time),
            omega: sympy.sympify(references["omega_r"]).subs(t, time),
            symbol("v_r_dot"): sympy.sympify(rates["v_r"]).subs(t, time),
            symbol("omega_r_dot"): sympy.sympify(rates["omega_r"]).subs(t, time),
        }
        for u, expression in zip(model.inputs, solution):
            out[u.name].append(float(expression.xreplace(point).evalf()))
    return out


def warn_reference_effort(
    model: ErrorModel, parameters: Mapping[str, float], scenario: Any, where: str = "scenario"
) -> None:
    """Warn (`ReferenceEffortWarning`, naming the limit and the number) when the scenario's
    limits are below what the reference itself needs."""
    if not scenario.limits:
        return
    times = [scenario.duration * k / 200 for k in range(201)]
    needed = reference_inputs(
        model, parameters, scenario.references, scenario.reference_rates, times
    )
    for name, (low, high) in scenario.limits.items():
        values = needed.get(name, [])
        # the sample furthest outside [low, high] (the limits need not be symmetric)
        outside = [max(low - x, x - high) for x in values]
        worst = max(range(len(values)), key=outside.__getitem__, default=None)
        if worst is None or outside[worst] <= 0:
            continue
        unit = _UNITS.get(name, "")
        warnings.warn(
            f"{where}.limits.{name}: the reference itself needs {values[worst]:.4g} {unit} at"
            f" t = {times[worst]:g} s, outside the limits [{low:g}, {high:g}]: no controller"
            " tracks it there",
            ReferenceEffortWarning,
            stacklevel=caller_stacklevel(),
        )
