"""The two symbolic backends, sympy and CasADi, behind one tiny set of operations.

Reaching laws and smoothing functions are written once against `Ops` and so exist in both
forms. :func:`sympy_to_casadi` translates any expression the toolkit derives into CasADi by
walking the sympy tree (no code is generated or evaluated on the way).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import casadi
import numpy as np
import sympy

from .angles import wrap

__all__ = [
    "CASADI",
    "COMPARISONS",
    "SYMPY",
    "MissingSymbolError",
    "Ops",
    "sympy_to_casadi",
    "translate_node",
]


class MissingSymbolError(ValueError):
    """An expression holds a symbol that the translation was given no CasADi value for
    (``symbol``): a caller that knows where the value comes from names that field."""

    def __init__(self, symbol: sympy.Symbol) -> None:
        super().__init__(f"no CasADi symbol given for {symbol}")
        self.symbol = symbol


@dataclass(frozen=True)
class Ops:
    """The operations a reaching law or smoothing function may use.

    Examples
    --------
    >>> import sympy
    >>> s = sympy.Symbol("s", real=True)
    >>> SYMPY.abs(s) ** sympy.Rational(1, 2) * SYMPY.sign(s)
    sqrt(Abs(s))*sign(s)
    """

    name: str
    abs: Callable[[Any], Any]
    sign: Callable[[Any], Any]
    tanh: Callable[[Any], Any]
    min: Callable[[Any, Any], Any]
    max: Callable[[Any, Any], Any]


def _keeping_nonfinite(combine: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    """``combine`` (fmin or fmax) that returns a non-finite argument as it is.

    fmin and fmax return the other argument for a NaN: a law undefined at a point (a NaN in
    sat(s) or a clip) would become a finite command. Kept, the NaN reaches the output check.

    Examples
    --------
    >>> import casadi
    >>> a, b = casadi.SX.sym("a"), casadi.SX.sym("b")
    >>> f = casadi.Function("f", [a, b], [_keeping_nonfinite(casadi.fmax)(a, b)])
    >>> float(f(float("nan"), 1.0)), float(f(0.5, 1.0))
    (nan, 1.0)
    """

    def combined(a: Any, b: Any) -> Any:
        result = combine(a, b)
        for z in (b, a):  # a is tested first
            if isinstance(z, (casadi.SX, casadi.MX)):
                result = casadi.if_else(casadi.fabs(z) < casadi.inf, result, z)
        return result

    return combined


_MIN, _MAX = _keeping_nonfinite(casadi.fmin), _keeping_nonfinite(casadi.fmax)
SYMPY = Ops("sympy", sympy.Abs, sympy.sign, sympy.tanh, sympy.Min, sympy.Max)
CASADI = Ops("casadi", casadi.fabs, casadi.sign, casadi.tanh, _MIN, _MAX)

_UNARY: Mapping[type, Callable[[Any], Any]] = {
    sympy.sin: casadi.sin,
    sympy.cos: casadi.cos,
    sympy.tan: casadi.tan,
    sympy.asin: casadi.asin,
    sympy.acos: casadi.acos,
    sympy.atan: casadi.atan,
    sympy.sinh: casadi.sinh,
    sympy.cosh: casadi.cosh,
    sympy.tanh: casadi.tanh,
    sympy.exp: casadi.exp,
    sympy.log: casadi.log,
    sympy.Abs: casadi.fabs,
    sympy.sign: casadi.sign,
}


# the relations a Piecewise condition may use, for CasADi (and for codegen.rounding)
COMPARISONS: Mapping[type, Callable[[Any, Any], Any]] = {
    sympy.LessThan: lambda a, b: a <= b,
    sympy.StrictLessThan: lambda a, b: a < b,
    sympy.GreaterThan: lambda a, b: a >= b,
    sympy.StrictGreaterThan: lambda a, b: a > b,
}


def sympy_to_casadi(expr: sympy.Expr, symbols: Mapping[sympy.Symbol, Any]) -> Any:
    """Translate a sympy expression into a CasADi expression.

    Parameters
    ----------
    expr
        An expression built from numbers, the keys of ``symbols``, arithmetic and the
        functions of the design whitelist (plus ``Min``/``Max``).
    symbols
        The CasADi expression (``SX``/``MX`` element) that stands for each sympy symbol.

    Returns
    -------
    casadi.SX or casadi.MX

    Examples
    --------
    >>> import casadi, sympy
    >>> x = sympy.Symbol("x", real=True)
    >>> cx = casadi.SX.sym("x")
    >>> sympy_to_casadi(sympy.sin(x) ** 2 + 1, {x: cx})
    SX((1+sq(sin(x))))
    """
    cache: dict[sympy.Basic, Any] = {}

    def walk(node: sympy.Basic) -> Any:
        if node in cache:
            return cache[node]
        result = translate_node(node, walk, symbols)
        cache[node] = result
        return result

    return walk(sympy.sympify(expr))


def _reciprocal(value: Any) -> Any:
    """1/value; of a number as in C (1/0 = inf, never Python's ZeroDivisionError)."""
    if isinstance(value, float):
        return (
            float(np.float64(1.0) / np.float64(value)) if value else math.copysign(math.inf, value)
        )
    return 1 / value


def _power(base: Any, exponent: Any) -> Any:
    """base ** exponent; of numbers as in C's pow (inf or nan, never an OverflowError)."""
    if isinstance(base, float) and isinstance(exponent, float):
        with np.errstate(all="ignore"):
            return float(np.power(np.float64(base), np.float64(exponent)))
    return base**exponent


def translate_node(node: sympy.Basic, walk: Callable[[sympy.Basic], Any], symbols: Mapping) -> Any:
    """One sympy node in CasADi, its arguments translated by ``walk``: the step of
    `sympy_to_casadi`, for translations that wrap it (the generated C's strict NaN rule,
    `codegen.strict`)."""
    if node.is_Symbol:
        try:
            return symbols[node]
        except KeyError:
            raise MissingSymbolError(node) from None
    if node in (sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
        # 1/0 of a piecewise expression (a zero branch of G): undefined there, as in C
        return float("nan") if node in (sympy.zoo, sympy.nan) else float(node)
    if node.is_Number or node.is_NumberSymbol:
        return float(node)
    if node.is_Add:
        return _fold(lambda a, b: a + b, [walk(arg) for arg in node.args])
    if node.is_Mul:
        return _fold(lambda a, b: a * b, [walk(arg) for arg in node.args])
    if node.is_Pow:
        base, exponent = node.args
        if exponent == -1:
            return _reciprocal(walk(base))
        if exponent == sympy.S.Half:
            return casadi.sqrt(walk(base))
        if exponent.is_Integer and exponent > 0:
            return casadi.power(walk(base), int(exponent))
        return _power(walk(base), walk(exponent))
    if isinstance(node, wrap):
        z = walk(node.args[0])
        return z - 2 * math.pi * casadi.floor((z + math.pi) / (2 * math.pi))
    if isinstance(node, sympy.atan2):
        return casadi.atan2(walk(node.args[0]), walk(node.args[1]))
    if isinstance(node, sympy.Piecewise):
        result = None
        for expression, condition in reversed(node.args):
            value = walk(expression)
            if result is None or condition == sympy.true:
                result = value
            else:
                result = casadi.if_else(walk(condition), value, result)
        return result
    comparison = COMPARISONS.get(type(node))
    if comparison is not None:
        return comparison(walk(node.lhs), walk(node.rhs))
    if isinstance(node, (sympy.Min, sympy.Max)):
        fold = _MIN if isinstance(node, sympy.Min) else _MAX
        return _fold(fold, [walk(arg) for arg in node.args])
    function = _UNARY.get(type(node))
    if function is not None:
        return function(walk(node.args[0]))
    raise ValueError(f"cannot translate {type(node).__name__} to CasADi: {node}")


def _fold(combine: Callable[[Any, Any], Any], items: list[Any]) -> Any:
    result = items[0]
    for item in items[1:]:
        result = combine(result, item)
    return result
