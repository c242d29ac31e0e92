"""python-control interop: a law and a plant as ``control.NonlinearIOSystem``.

Signals are named as in the design (``x_e``, ``v``, ``v_r``, ``v_r_dot``, ...), so
``control.interconnect`` connects a law and a plant by name.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import casadi
import numpy as np
import sympy

from ..core.backends import MissingSymbolError
from ..core.errors import DesignError

if TYPE_CHECKING:
    import control

    from ..models.plants import Plant
    from .law import ControlLaw

__all__ = ["law_iosystem", "plant_iosystem", "unicycle_plant_iosystem"]


def law_iosystem(
    law: ControlLaw, parameters: dict[str, float] | None = None
) -> control.NonlinearIOSystem:
    """The law as an I/O system: inputs are the states (an output-feedback law's
    measurements) and references (with ``_dot`` rates), outputs the control inputs, states
    the law's controller states (none for an SMC; an observer's, run continuously). An
    implicit law (sampled by nature) is refused.

    Examples
    --------
    >>> import smc_design
    >>> sys = smc_design.load_design("paper_nsmc").derive().to_iosystem()
    >>> sys.input_labels[:3], sys.output_labels
    (['x_e', 'y_e', 'theta_e'], ['v', 'omega'])
    """
    import control

    if law.requires_sample_time:
        raise DesignError(
            "law",
            "to_iosystem() takes a continuous law; this one's update is implicit (it needs its"
            " sample period T_s): use to_casadi(), whose inputs are x, r, p, c and dt",
        )
    p = law.parameter_vector(parameters)
    nx, nr = len(law.signal_names), len(law.reference_names)
    x = casadi.SX.sym("x", nx)
    r = casadi.SX.sym("r", nr)
    c = casadi.SX.sym("c", len(law.controller_states))
    # a law with Taylor terms of its period (an observer's) runs continuously at T_s = 0
    dt = casadi.DM(0.0) if law.sampled else None
    u, _, c_rate = law.casadi_expressions(x, r, casadi.DM(p), c, dt=dt)
    function = casadi.Function("law", [x, r, c], [u, c_rate])

    def split(signals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return signals[:nx], signals[nx : nx + nr]

    def output(t: float, state: np.ndarray, signals: np.ndarray, params: Any) -> np.ndarray:
        xs, rs = split(np.asarray(signals, float))
        return np.asarray(function(xs, rs, np.asarray(state, float))[0]).ravel()

    def update(t: float, state: np.ndarray, signals: np.ndarray, params: Any) -> np.ndarray:
        xs, rs = split(np.asarray(signals, float))
        return np.asarray(function(xs, rs, np.asarray(state, float))[1]).ravel()

    inputs = law.signal_names + law.reference_names  # an output-feedback law's measurements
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


def plant_iosystem(
    plant: Plant, parameters: Mapping[str, float] | None = None, name: str | None = None
) -> control.NonlinearIOSystem:
    """A plant (`smc_design.models.plants.Plant`) as an I/O system, from its one sympy definition.

    Inputs are the plant's inputs then its references (with their ``_dot`` rates), states the
    plant's states, outputs the error state (angle errors wrapped). ``parameters`` gives the
    values of the design's parameters that the rates use (a design's ``parameters``); the
    plant's own and overridden parameters keep the plant's values.

    Examples
    --------
    >>> from smc_design.models import unicycle
    >>> sys = plant_iosystem(unicycle().plant)
    >>> sys.state_labels, sys.output_labels
    (['x', 'y', 'theta', 'x_r', 'y_r', 'theta_r'], ['x_e', 'y_e', 'theta_e'])
    """
    import control

    nz, nu = len(plant.states), len(plant.inputs)
    z = casadi.SX.sym("z", nz)
    u = casadi.SX.sym("u", nu)
    r = casadi.SX.sym("r", len(plant.references))
    values = dict(parameters or {})
    symbols = [sympy.Symbol(n, real=True) for n in values]
    try:
        plant_rates = plant.casadi_rates(z, u, r, list(values.values()), symbols)
    except MissingSymbolError as missing:
        raise DesignError(
            "parameters",
            f"the plant's rates use the design parameter {missing.symbol}: give its value"
            " (parameters={name: value}, a design's parameters)",
        ) from None
    rates = casadi.Function("rates", [z, u, r], [plant_rates])
    errors = casadi.Function("errors", [z, r], [plant.casadi_errors(z, r)])

    def update(t: float, state: np.ndarray, signals: np.ndarray, params: Any) -> np.ndarray:
        signals = np.asarray(signals, float)
        return np.asarray(rates(state, signals[:nu], signals[nu:])).ravel()

    def output(t: float, state: np.ndarray, signals: np.ndarray, params: Any) -> np.ndarray:
        return np.asarray(errors(state, np.asarray(signals, float)[nu:])).ravel()

    return control.nlsys(
        update,
        output,
        inputs=[s.name for s in (*plant.inputs, *plant.references)],
        outputs=list(plant.error_names),
        states=plant.state_names,
        name=name or plant.name,
    )


def unicycle_plant_iosystem(name: str = "unicycle") -> control.NonlinearIOSystem:
    """The robot (eq. 1) and the reference (same kinematics) with the errors of eq. 4 as outputs:
    `plant_iosystem` of the unicycle's plant.

    Inputs ``v, omega, v_r, omega_r, v_r_dot, omega_r_dot``; states ``x, y, theta, x_r, y_r,
    theta_r``; outputs ``x_e, y_e, theta_e`` (heading error wrapped to [-pi, pi)).
    """
    from ..models import unicycle

    return plant_iosystem(unicycle().plant, name=name)
