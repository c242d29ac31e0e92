"""The law in CasADi with the generated C's rule for undefined values.

`smc_design.core.backends.sympy_to_casadi` evaluates as C99's libm does: tanh(inf) = 1,
atan2(0, 0) = 0, 1/inf = 0. The generated C refuses instead (`codegen.printer`: a NaN or
infinite intermediate value never becomes a finite command, atan2 has no value at (0, 0)).
This translation applies the same rule to the same sympy tree, node for node: where the
printer calls a NaN-keeping helper, the value here is NaN unless the arguments the helper
tests are finite. The CasADi backend generates its C from it, and the verification takes it
as the Python law, so that a C that launders an undefined value into a command fails there.

Where every intermediate value is finite it is the law of `sympy_to_casadi` exactly: the
value is multiplied by 1 (not added to 0, which would turn -0.0 into +0.0).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import casadi
import sympy

import smc_design
from smc_design.core import translate_node

from .printer import FUNCTIONS

__all__ = ["strict_casadi", "strict_law_function"]


def _finite(value: Any) -> Any:
    return casadi.fabs(value) < casadi.inf


def _defined_if(value: Any, condition: Any) -> Any:
    """``value`` where ``condition`` holds, else NaN."""
    return value * casadi.if_else(condition, 1, math.nan)


def _all(conditions: list[Any]) -> Any:
    result = conditions[0]
    for c in conditions[1:]:
        result = casadi.logic_and(result, c)
    return result


def strict_casadi(
    expressions: Iterable[sympy.Expr],
    symbols: Mapping[sympy.Symbol, Any],
    checked: Iterable[sympy.Symbol] | None = None,
) -> list[Any]:
    """CasADi expressions of ``expressions`` with the generated C's rule for undefined values.

    Parameters
    ----------
    expressions
        sympy expressions of the law.
    symbols
        The CasADi value of each free symbol.
    checked
        The symbols whose values the C step checks finite before the law (a division by one
        needs no test); by default every key of ``symbols``.

    Examples
    --------
    >>> x, y = sympy.symbols("x y", real=True)
    >>> cx, cy = casadi.SX.sym("x"), casadi.SX.sym("y")
    >>> f = casadi.Function("f", [cx, cy], strict_casadi([sympy.tanh(1 / x), sympy.atan2(y, x)],
    ...                                                    {x: cx, y: cy}))
    >>> [float(v) for v in f(0.0, 0.0)], [float(v) for v in f(2.0, 0.0)]
    ([nan, nan], [0.46211715726000974, 0.0])
    """
    safe = frozenset(symbols if checked is None else checked)
    cache: dict[sympy.Basic, Any] = {}

    def checked_value(node: sympy.Basic) -> bool:
        return bool(node.is_Number) or node in safe

    def walk(node: sympy.Basic) -> Any:
        if node not in cache:
            cache[node] = _strict(node, walk, symbols, checked_value)
        return cache[node]

    return [walk(sympy.sympify(e)) for e in expressions]


def _strict(
    node: sympy.Basic,
    walk: Callable[[sympy.Basic], Any],
    symbols: Mapping[sympy.Symbol, Any],
    checked_value: Callable[[sympy.Basic], bool],
) -> Any:
    value = translate_node(node, walk, symbols)
    if isinstance(node, sympy.Pow):
        base, exponent = node.args
        if exponent.is_number and exponent.is_positive:  # pow(inf, p > 0) is inf
            return value
        if exponent.is_number and checked_value(base) and exponent == -1:
            return value  # 1/x of a checked x: inf at 0, reaches the check
        tested = [base] if exponent.is_number else [base, exponent]
        return _defined_if(value, _all([_finite(walk(a)) for a in tested]))
    if isinstance(node, sympy.atan2):
        y, x = walk(node.args[0]), walk(node.args[1])
        origin = casadi.logic_and(y == 0, x == 0)
        return _defined_if(value, _all([_finite(y), _finite(x), casadi.logic_not(origin)]))
    if isinstance(node, sympy.Piecewise):
        operands = [
            side
            for _, condition in node.args[:-1]
            for relation in (
                [condition]
                if isinstance(condition, sympy.core.relational.Relational)
                else condition.atoms(sympy.core.relational.Relational)
            )
            for side in relation.args
            if not checked_value(side)
        ]
        if not operands:
            return value
        return _defined_if(value, _all([_finite(walk(o)) for o in operands]))
    row = FUNCTIONS.get(type(node))
    if row is not None and row.helper and not isinstance(node, (sympy.Min, sympy.Max)):
        # tanh, atan, exp, sign: a finite value of a non-finite argument (Min and Max keep
        # a non-finite argument in sympy_to_casadi already)
        return _defined_if(value, _all([_finite(walk(a)) for a in node.args]))
    return value


def strict_law_function(law: smc_design.ControlLaw) -> casadi.Function:
    """``(x, r, p, c, dt) -> (u, det G, dc/dt)``, the law with the C's rule (`strict_casadi`);
    ``det G`` is 0 for a law without it, ``c`` and ``dc/dt`` empty for a stateless law, and
    ``dt`` is read by a sampled law only."""
    nx, nr, npar = len(law.signal_names), len(law.reference_names), len(law.parameters)
    nc = len(law.controller_states)
    x, r = casadi.SX.sym("x", nx), casadi.SX.sym("r", nr)
    p, c = casadi.SX.sym("p", npar), casadi.SX.sym("c", nc)
    dt = casadi.SX.sym("dt")
    symbols = law.casadi_symbols(x, r, p, c=c if nc else None, dt=dt)  # dt: SAMPLE_PERIOD
    # the estimate formulas, by the same rule: the C refuses the step where one is not finite
    defined: Any = casadi.SX(1)
    for name, formula in law.formulas.items():
        value = strict_casadi([formula], symbols)[0]
        symbols[sympy.Symbol(name, real=True)] = value
        defined = casadi.logic_and(defined, _finite(value))
    singular = law.determinant is not None and law.derived
    outputs = strict_casadi(
        [
            *law.inputs.values(),
            *law.controller_states.values(),
            *([law.determinant] if singular else []),
        ],
        symbols,
    )
    if law.formulas:
        outputs = [casadi.if_else(defined, o, casadi.SX(math.nan)) for o in outputs]
    m = len(law.inputs)
    u, rates = outputs[:m], outputs[m : m + nc]
    det = outputs[-1] if singular else casadi.SX(0)
    return casadi.Function(
        f"{law.name}_strict",
        [x, r, p, c, dt],
        [casadi.vertcat(*u), det, casadi.vertcat(*rates) if rates else casadi.SX(0, 1)],
        ["x", "r", "p", "c", "dt"],
        ["u", "det", "c_dot"],
    )
