"""The kinematic unicycle (eq. 1 of the paper) and its error model (eq. 5), derived from the
plant, not typed."""

from __future__ import annotations

import functools

import sympy

from ..core.angles import wrap
from ..core.names import symbol
from .base import ErrorModel, affine_split, reference_rates
from .plants import Plant, Tracking

__all__ = ["unicycle"]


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
    reference_motion = sympy.Matrix([v_r * sympy.cos(theta_r), v_r * sympy.sin(theta_r), omega_r])
    error_map = rotation * sympy.Matrix([x_r - x, y_r - y, theta_r - theta])  # eq. 4
    error_rates = error_map.jacobian(poses) * sympy.Matrix.vstack(pose_rates, reference_motion)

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
    references = (v_r, omega_r, *reference_rates((v_r, omega_r)))
    plant = Plant(
        name="unicycle",
        states=tuple(poses),
        inputs=inputs,
        references=references,
        rates=sympy.Matrix.vstack(pose_rates, reference_motion),
        errors=sympy.Matrix([error_map[0], error_map[1], wrap(error_map[2])]),
        error_names=("x_e", "y_e", "theta_e"),
        initial={"robot_pose": ("x", "y", "theta"), "reference_pose": ("x_r", "y_r", "theta_r")},
        initial_defaults={"robot_pose": (0.0, 0.0, 0.0), "reference_pose": (0.0, 0.0, 0.0)},
        poses={"robot": ("x", "y", "theta"), "reference": ("x_r", "y_r", "theta_r")},
        angles=("theta_e",),
        tracking=Tracking(("x_e", "y_e"), 0.02, "m"),
        units=_UNICYCLE_UNITS,
    )
    return ErrorModel(
        name="unicycle",
        states=(x_e, y_e, theta_e),
        inputs=inputs,
        references=(v_r, omega_r),
        reference_rates=reference_rates((v_r, omega_r)),
        dynamics=dynamics,
        drift=drift,
        input_matrix=input_matrix,
        plant=plant,
    )


_UNICYCLE_UNITS = {
    **dict.fromkeys(("x", "y", "x_r", "y_r", "x_e", "y_e"), "m"),
    **dict.fromkeys(("theta", "theta_r", "theta_e"), "rad"),
    "v": "m/s",
    "omega": "rad/s",
    "v_r": "m/s",
    "omega_r": "rad/s",
}
