"""python-control interop: the law and the unicycle plant as ``control.NonlinearIOSystem``.

Signals are named as in the design (``x_e``, ``v``, ``v_r``, ``v_r_dot``, ...), so
``control.interconnect`` connects a law and a plant by name.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import casadi
import numpy as np

if TYPE_CHECKING:
    import control

    from .law import ControlLaw

__all__ = ["law_iosystem", "unicycle_plant_iosystem"]


def law_iosystem(
    law: ControlLaw, parameters: dict[str, float] | None = None
) -> control.NonlinearIOSystem:
    """The law as an I/O system: inputs are the states and references (with ``_dot`` rates),
    outputs the control inputs, states the law's controller states (none for an SMC).

    Examples
    --------
    >>> import smc_design
    >>> sys = smc_design.load_design("paper_nsmc").derive().to_iosystem()
    >>> sys.input_labels[:3], sys.output_labels
    (['x_e', 'y_e', 'theta_e'], ['v', 'omega'])
    """
    import control

    p = law.parameter_vector(parameters)
    nx, nr = len(law.state_names), len(law.reference_names)
    x = casadi.SX.sym("x", nx)
    r = casadi.SX.sym("r", nr)
    c = casadi.SX.sym("c", len(law.controller_states))
    u, _, c_rate = law.casadi_expressions(x, r, casadi.DM(p), c)
    function = casadi.Function("law", [x, r, c], [u, c_rate])

    def split(signals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return signals[:nx], signals[nx : nx + nr]

    def output(t: float, state: np.ndarray, signals: np.ndarray, params: Any) -> np.ndarray:
        xs, rs = split(np.asarray(signals, float))
        return np.asarray(function(xs, rs, np.asarray(state, float))[0]).ravel()

    def update(t: float, state: np.ndarray, signals: np.ndarray, params: Any) -> np.ndarray:
        xs, rs = split(np.asarray(signals, float))
        return np.asarray(function(xs, rs, np.asarray(state, float))[1]).ravel()

    inputs = law.state_names + law.reference_names
    outputs = list(law.inputs)
    if law.controller_states:
        return control.nlsys(
            update,
            output,
            inputs=inputs,
            outputs=outputs,
            states=list(law.controller_states),
            name=f"{law.name}_law",
        )
    return control.nlsys(None, output, inputs=inputs, outputs=outputs, name=f"{law.name}_law")


def unicycle_plant_iosystem(name: str = "unicycle") -> control.NonlinearIOSystem:
    """The robot (eq. 1) and the reference (same kinematics) with the errors of eq. 4 as outputs.

    Inputs ``v, omega, v_r, omega_r``; states ``x, y, theta, x_r, y_r, theta_r``; outputs
    ``x_e, y_e, theta_e`` (heading error wrapped to [-pi, pi]).
    """
    import control

    def update(t: float, z: np.ndarray, u: np.ndarray, params: Any) -> np.ndarray:
        theta, theta_r = z[2], z[5]
        v, omega, v_r, omega_r = u
        return np.array(
            [
                v * np.cos(theta),
                v * np.sin(theta),
                omega,
                v_r * np.cos(theta_r),
                v_r * np.sin(theta_r),
                omega_r,
            ]
        )

    def output(t: float, z: np.ndarray, u: np.ndarray, params: Any) -> np.ndarray:
        x, y, theta, x_r, y_r, theta_r = z
        c, s = np.cos(theta), np.sin(theta)
        heading = np.arctan2(np.sin(theta_r - theta), np.cos(theta_r - theta))
        return np.array([c * (x_r - x) + s * (y_r - y), -s * (x_r - x) + c * (y_r - y), heading])

    return control.nlsys(
        update,
        output,
        inputs=["v", "omega", "v_r", "omega_r"],
        outputs=["x_e", "y_e", "theta_e"],
        states=["x", "y", "theta", "x_r", "y_r", "theta_r"],
        name=name,
    )
