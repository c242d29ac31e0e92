"""The output-feedback law: a state-feedback law evaluated on measurements and estimates.

`with_observers` takes the law the derivation made (which reads the whole error state) and the
design's sensors and observers, and returns the law the controller runs: its ``x`` vector is
the measured outputs (`ControlLaw.signal_names`); every state it does not measure is replaced
by the observer state that estimates it, in the commands, the surfaces, det G and the rates of
the other controller states; the observers' states join the controller states (origin
``"observer"``), and an observer's rate that uses a command gets the command's expression.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import sympy

from ..core.errors import DesignError
from ..core.names import symbol
from ..synthesis.law import ControlLaw
from ..synthesis.states import ControllerState

__all__ = ["formula_name", "with_observers"]


def with_observers(law: ControlLaw, sensing: Any) -> ControlLaw:
    """The law ``law`` run on the measurements and observers of ``sensing``.

    Parameters
    ----------
    law
        The state-feedback law (derived or explicit).
    sensing
        The design's `smc_design.schema.measurements.Sensing`.

    Returns
    -------
    ControlLaw
        The output-feedback law; its `ControlLaw.state_feedback` is ``law``.

    Raises
    ------
    DesignError
        When the law or an observer uses a state that is neither measured nor estimated.

    Examples
    --------
    >>> import smc_design
    >>> law = smc_design.load_design("pendulum_levant").derive()
    >>> law.signal_names, law.estimates
    (['e1'], {'e2': diff_z1})
    """
    measured = set(sensing.outputs)
    estimates = {name: state for name, state in sensing.estimates().items() if name not in measured}
    # a formula stands in the law as a named symbol, computed once: substituting it whole
    # would copy it into every use (and make sympy re-simplify every Min/Max around it)
    formulas = {formula_name(n): e for n, e in sensing.formulas.items()}
    estimates.update({n: symbol(formula_name(n)) for n in sensing.formulas})
    replace = {symbol(name): estimate for name, estimate in estimates.items()}
    unknown = {s for s in law.model.states if s.name not in measured and s not in replace}

    def controller(expr: sympy.Expr, field: str) -> sympy.Expr:
        out = _substituted(expr, replace)
        missing = sorted(s.name for s in out.free_symbols & unknown)
        if missing:
            raise DesignError(
                field,
                f"uses {missing[0]}, which is neither measured ([measurements] outputs) nor"
                " estimated by an observer ([[observers]] estimates)",
            )
        return out

    inputs = {n: controller(e, f"law.{n}") for n, e in law.inputs.items()}
    by_input = {symbol(n): e for n, e in inputs.items()}
    states = [
        ControllerState(s.name, controller(s.rate, f"controller.states.{s.name}"), s.origin)
        for s in law.states
    ]
    initial: dict[str, float] = {}
    starts: dict[str, str] = {}
    for observer in sensing.observers:
        starts.update(observer.starts)
        where = f"observers.{observer.name}"
        for name, rate, start in zip(observer.states, observer.rates, observer.initial):
            rate = _substituted(controller(rate, where), by_input)
            states.append(ControllerState(name, rate, "observer"))
            initial[name] = start
    matrix = law.decoupling_matrix
    return dataclasses.replace(
        law,
        inputs=inputs,
        surfaces=tuple(_substituted(s, replace) for s in law.surfaces),
        partials={k: _substituted(v, replace) for k, v in law.partials.items()},
        decoupling_matrix=None
        if matrix is None
        else matrix.applyfunc(lambda e: _substituted(e, replace)),
        determinant=None if law.determinant is None else _substituted(law.determinant, replace),
        singular_when=tuple(_substituted(f, replace) for f in law.singular_when),
        drift=None
        if law.drift is None
        else law.drift.applyfunc(lambda e: _substituted(e, replace)),
        controller_states={s.name: s.rate for s in states},
        states=tuple(states),
        measured=tuple(symbol(n) for n in sensing.outputs),
        estimates=estimates,
        initial_states=initial,
        measured_starts=starts,
        formulas=formulas,
        sensing=sensing,
        state_feedback=law,
    )


def formula_name(state: str) -> str:
    """The name a ``[measurements] estimates`` formula of ``state`` has in the law.

    Examples
    --------
    >>> formula_name("x_e")
    'x_e_hat'
    """
    return f"{state}_hat"


def _substituted(expr: sympy.Expr, replace: dict[sympy.Expr, sympy.Expr]) -> sympy.Expr:
    """``expr`` with ``replace`` applied, its nodes rebuilt unevaluated: the law is already
    simplified, and re-evaluating a cascade's Min/Max saturations costs sympy seconds."""
    if not replace or not (expr.free_symbols & set(replace)):
        return expr
    with sympy.evaluate(False):
        return expr.xreplace(replace)
