"""How much rounding a law's evaluation in float or double can cost, at each input.

The generated C and the Python law compute the same expression tree in different precisions:
the difference is rounding, and how large it may be depends on the point. Near cos(phi) = 0 a
quadrotor's pitch torque is divided by a small number, and where two large terms of a command
cancel, the command is small and its relative error large, in any correct implementation.
A fixed tolerance cannot judge both. This module computes a first-order running error bound
(Wilkinson's running error analysis) along the law's own expression tree: every operation
adds at most u |result| (u the unit roundoff), and every error already present is carried
through by the operation's partial derivatives, taken in absolute value. The bound is built
as a CasADi expression next to the value, so it is evaluated at 10,000 points at once.

Discontinuities (sign, wrap, a Piecewise condition) add their jump where the argument is
within `JUMP_MARGIN` times its own error bound of the jump: there either side is correct.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import casadi
import sympy

import smc_design
from smc_design.core import COMPARISONS, sympy_to_casadi, wrap
from smc_design.synthesis import SAMPLE_PERIOD

from .precision import precision_of

__all__ = ["FUNCTION_ULPS", "JUMP_MARGIN", "rounding_bound"]

# error of one library function call, in units of u|result| (glibc's are below 1 ulp; the
# margin covers other C libraries and the Cortex-M4's newlib)
FUNCTION_ULPS = 4.0
JUMP_MARGIN = 8.0

_Pair = tuple[Any, Any]  # (value, error bound) as CasADi SX


def _times(error: Any, factor: Any) -> Any:
    """error * |factor|, and 0 where error is 0 (an exact value times an infinite slope, as
    sqrt at 0, or a zero power times its infinite log, costs nothing). A NaN error stays NaN:
    no prediction there (the verification then allows anything at that point, and says so)."""
    return casadi.if_else(error == 0, 0, error * casadi.fabs(factor))


def _add(pairs: list[_Pair], u: float) -> _Pair:
    value = sum((v for v, _ in pairs), casadi.SX(0))
    error = sum((e for _, e in pairs), casadi.SX(0))
    # any order of the n - 1 additions: each partial sum is at most sum |v_i|
    magnitude = sum((casadi.fabs(v) for v, _ in pairs), casadi.SX(0))
    return value, error + (len(pairs) - 1) * u * magnitude


def _mul(pairs: list[_Pair], u: float) -> _Pair:
    values = [v for v, _ in pairs]
    n = len(values)
    prefix = [casadi.SX(1)]
    for v in values[:-1]:
        prefix.append(prefix[-1] * casadi.fabs(v))
    suffix = [casadi.SX(1)]
    for v in reversed(values[1:]):
        suffix.append(suffix[-1] * casadi.fabs(v))
    suffix.reverse()
    value = _product(values)
    carried = sum(
        (_times(e, prefix[i] * suffix[i]) for i, (_, e) in enumerate(pairs)), casadi.SX(0)
    )
    # two factors off at once: sign(s) |s|^r at s = 0 has no first-order error, but moves
    # by |s|^r when s is off by its error
    for i in range(n):
        for j in range(i + 1, min(n, MAX_PAIRED_FACTORS)):
            others = _product([casadi.fabs(v) for k, v in enumerate(values) if k not in (i, j)])
            carried += _times(pairs[i][1], pairs[j][1] * others)
    return value, carried + (n - 1) * u * casadi.fabs(value)


MAX_PAIRED_FACTORS = 8  # products of more factors keep first-order terms beyond the 8th


def _product(values: list[Any]) -> Any:
    if not values:
        return casadi.SX(1)
    result = values[0]
    for v in values[1:]:
        result = result * v
    return result


def _power(base: _Pair, exponent: sympy.Expr, walk: Callable, u: float) -> _Pair:
    b, eb = base
    if exponent.is_Integer and 0 < abs(int(exponent)) <= 4:
        k = int(exponent)
        value = casadi.power(b, k) if k > 0 else 1 / casadi.power(b, -k)
        slope = (
            k * (casadi.power(b, k - 1) if k > 1 else 1) if k > 0 else k / casadi.power(b, 1 - k)
        )
        operations = abs(k) - 1 + (1 if k < 0 else 0)
        return value, _times(eb, slope) + operations * u * casadi.fabs(value)
    if exponent == sympy.S.Half:
        value = casadi.sqrt(b)
        return value, _times(eb, 0.5 / value) + u * value
    if exponent.is_number:
        p = float(exponent)
        value = b**p
        # exp(p log|b|), the printer's form when |b| has several powers, rounds p, the log and
        # the product: each costs |p log|b|| ulps of the result
        growth = FUNCTION_ULPS + 3 * casadi.fabs(p * casadi.log(casadi.fabs(b)))
        return value, _carried_by_power(b, eb, p) + u * _times(casadi.fabs(value), growth)
    q, eq = walk(exponent)
    value = b**q
    log_b = casadi.log(casadi.fabs(b))
    growth = FUNCTION_ULPS + 3 * casadi.fabs(q * log_b)
    error = _carried_by_power(b, eb, q) + _times(eq, value * log_b)
    return value, error + u * _times(casadi.fabs(value), growth)


def _carried_by_power(b: Any, eb: Any, p: Any) -> Any:
    """How far |b|^p may move when b is off by at most eb. Where eb is small beside |b| the
    slope |p| |b|^(p-1) eb; near b = 0, where |b|^p has no slope (p < 1) or the first-order
    term vanishes, the exact spread of the monotone power over [|b| - eb, |b| + eb]."""
    a = casadi.fabs(b)
    slope = _times(eb, p * casadi.power(a, p - 1))
    low, high = casadi.fmax(a - eb, 0), a + eb
    rising = casadi.fmax(
        casadi.power(high, p) - casadi.power(a, p), casadi.power(a, p) - casadi.power(low, p)
    )
    falling = casadi.if_else(low > 0, casadi.power(low, p) - casadi.power(a, p), casadi.inf)
    spread = casadi.if_else(p > 0, rising, falling)
    return casadi.if_else(eb == 0, 0, casadi.if_else(eb < 1e-3 * a, slope, spread))


def _jump_near(argument: _Pair, at: Any) -> Any:
    """1 where ``argument`` may fall either side of ``at`` by rounding, else 0."""
    a, ea = argument
    return casadi.if_else(casadi.logic_and(ea > 0, casadi.fabs(a - at) <= JUMP_MARGIN * ea), 1, 0)


def _extremum(a: _Pair, b: _Pair, largest: bool) -> _Pair:
    """max (or min) of two values: the chosen one's error, or the larger of both where
    rounding may change which is chosen. A clip (sat) far from its edge is as exact as its
    bound, whatever the error of what it clipped."""
    (va, ea), (vb, eb) = a, b
    first = va >= vb if largest else va <= vb
    value = casadi.fmax(va, vb) if largest else casadi.fmin(va, vb)
    close = casadi.fabs(va - vb) <= JUMP_MARGIN * (ea + eb)
    error = casadi.if_else(close, casadi.fmax(ea, eb), casadi.if_else(first, ea, eb))
    return value, error


def _function(node: sympy.Basic, args: list[_Pair], u: float) -> _Pair:
    """A library function of the printer: the carried error through its partial derivatives
    (CasADi's own), and FUNCTION_ULPS roundings of the result."""
    dummies = [sympy.Dummy(real=True) for _ in args]
    symbols = casadi.SX.sym("a", len(args))
    expression = sympy_to_casadi(node.func(*dummies), dict(zip(dummies, casadi.vertsplit(symbols))))
    gradient = casadi.gradient(expression, symbols)
    values = casadi.vertcat(*(v for v, _ in args))
    value = casadi.substitute(expression, symbols, values)
    slopes = casadi.substitute(gradient, symbols, values)
    carried = sum((_times(e, slopes[i]) for i, (_, e) in enumerate(args)), casadi.SX(0))
    return value, carried + FUNCTION_ULPS * u * casadi.fabs(value)


def _piecewise(node: sympy.Piecewise, walk: Callable) -> _Pair:
    pieces = [(walk(e), None if c == sympy.true else _condition(c, walk)) for e, c in node.args]
    value = error = None
    for (v, e), test in reversed(pieces):
        if value is None or test is None:
            value, error = v, e
        else:
            value = casadi.if_else(test[0], v, value)
            error = casadi.if_else(test[0], e, error)
    # near a condition's boundary another piece may be taken: its own error, and the jump
    spread = largest = near = casadi.SX(0)
    for (v, e), test in pieces:
        spread = casadi.fmax(spread, casadi.fabs(v - value))
        largest = casadi.fmax(largest, e)
        if test is not None:
            near = casadi.fmax(near, test[1])
    return value, casadi.if_else(near > 0, largest + spread, error)


def _condition(condition: sympy.Basic, walk: Callable) -> tuple[Any, Any]:
    """(the condition in CasADi, 1 where rounding may flip it)."""
    if isinstance(condition, (sympy.And, sympy.Or)):
        parts = [_condition(c, walk) for c in condition.args]
        combine = casadi.logic_and if isinstance(condition, sympy.And) else casadi.logic_or
        test = parts[0][0]
        near = parts[0][1]
        for t, n in parts[1:]:
            test = combine(test, t)
            near = casadi.fmax(near, n)
        return test, near
    (lhs, el), (rhs, er) = walk(condition.lhs), walk(condition.rhs)
    test = COMPARISONS[type(condition)](lhs, rhs)
    return test, _jump_near((lhs - rhs, el + er), 0)


def _bound_walker(
    mapping: Mapping[sympy.Symbol, _Pair], u: float
) -> Callable[[sympy.Basic], _Pair]:
    cache: dict[sympy.Basic, _Pair] = {}

    def walk(node: sympy.Basic) -> _Pair:
        if node not in cache:
            cache[node] = _pair(node, walk, mapping, u)
        return cache[node]

    return walk


def _pair(
    node: sympy.Basic, walk: Callable, mapping: Mapping[sympy.Symbol, _Pair], u: float
) -> _Pair:
    if node.is_Symbol:
        return mapping[node]
    if node.is_Integer and abs(int(node)) < 2**24:
        return casadi.SX(float(node)), casadi.SX(0)
    if node.is_Number or node.is_NumberSymbol:
        value = float(node)
        # a rational p/q is printed as a division: one rounding beyond the literal's
        return casadi.SX(value), casadi.SX(2 * u * abs(value))
    if node.is_Add:
        return _add([walk(a) for a in node.args], u)
    if node.is_Mul:
        return _mul([walk(a) for a in node.args], u)
    if node.is_Pow:
        base, exponent = node.args
        if exponent == -1:
            b, eb = walk(base)
            value = 1 / b
            return value, _times(eb, value * value) + u * casadi.fabs(value)
        return _power(walk(base), exponent, walk, u)
    if isinstance(node, sympy.Abs):
        value, error = walk(node.args[0])
        return casadi.fabs(value), error
    if isinstance(node, sympy.sign):
        argument = walk(node.args[0])
        return casadi.sign(argument[0]), 2 * _jump_near(argument, 0)
    if isinstance(node, wrap):
        z, ez = walk(node.args[0])
        turns = casadi.floor((z + math.pi) / (2 * math.pi))
        value = z - 2 * math.pi * turns
        # the jump at z = pi (mod 2 pi), and the roundings of the reduction
        seam = math.pi + 2 * math.pi * turns
        near = casadi.fmax(_jump_near((z, ez), seam), _jump_near((z, ez), seam - 2 * math.pi))
        rounding = 4 * u * (casadi.fabs(z) + math.pi)
        return value, ez + rounding + 2 * math.pi * near
    if isinstance(node, (sympy.Min, sympy.Max)):
        pairs = [walk(a) for a in node.args]
        value, error = pairs[0]
        for pair in pairs[1:]:
            value, error = _extremum((value, error), pair, isinstance(node, sympy.Max))
        return value, error
    if isinstance(node, sympy.atan2):
        y, x = walk(node.args[0]), walk(node.args[1])
        value, error = _function(node, [y, x], u)
        # the branch cut: y within rounding of 0 where x is not positive, either side of pi
        cut = casadi.fmin(_jump_near(y, 0), casadi.if_else(x[0] <= JUMP_MARGIN * x[1], 1, 0))
        return value, error + 2 * math.pi * cut
    if isinstance(node, sympy.Piecewise):
        return _piecewise(node, walk)
    return _function(node, [walk(a) for a in node.args], u)


def rounding_bound(
    law: smc_design.ControlLaw, real: str, dt: float, parameters_rounded: bool = True
) -> casadi.Function:
    """A CasADi function (x, r, c) -> (u bound, advanced-state bound): the first-order bound
    on |C - exact| of each command, and of each controller state after one step of ``dt``,
    when the law is evaluated in ``real`` at the design's parameters.

    Parameters
    ----------
    law
        The law the C computes.
    real
        ``"double"`` or ``"float"``.
    dt
        The step a stateful law is advanced by.
    parameters_rounded
        Whether the C holds the parameters rounded to ``real`` (the Python law holds doubles).

    Examples
    --------
    >>> import numpy as np
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> bound = rounding_bound(law, "float", 1e-3)
    >>> x, r = np.array([0.1, -0.2, 0.3]), np.array([2.0, 1.0, 0.0, 0.0])
    >>> u_bound, _ = bound(x, r, np.zeros(0))
    >>> u = law.vectorized()(x[None, :], r[None, :])[0]
    >>> bool(np.all(np.asarray(u_bound).ravel() < 1e-5 * np.abs(u)))  # relative
    True
    """
    precision = precision_of(real)
    u = precision.unit_roundoff
    nx, nr, nc = len(law.signal_names), len(law.reference_names), len(law.controller_states)
    x, r, c = casadi.SX.sym("x", nx), casadi.SX.sym("r", nr), casadi.SX.sym("c", nc)
    zero = casadi.SX(0)
    mapping: dict[sympy.Symbol, _Pair] = {}
    for i, s in enumerate(law.signal_symbols):
        mapping[s] = (x[i], zero)
    for i, s in enumerate(law.reference_symbols):
        mapping[s] = (r[i], zero)
    dtype = precision.numpy_dtype
    for s, value in zip(law.parameter_symbols, law.parameters.values()):
        held = float(dtype(value)) if parameters_rounded else value
        mapping[s] = (casadi.SX(value), casadi.SX(abs(held - value)))
    for i, name in enumerate(law.controller_states):
        mapping[sympy.Symbol(name, real=True)] = (c[i], zero)
    mapping[SAMPLE_PERIOD] = (casadi.SX(dt), casadi.SX(abs(float(dtype(dt)) - dt)))
    walk = _bound_walker(mapping, u)
    for name, formula in law.formulas.items():  # the C's formula locals, in order
        mapping[sympy.Symbol(name, real=True)] = walk(formula)
    commands = [walk(e)[1] for e in law.inputs.values()]
    advanced = []
    for i, rate in enumerate(law.controller_states.values()):
        value, error = walk(rate)
        step = dt * value
        advanced.append(dt * error + 2 * u * (casadi.fabs(c[i]) + casadi.fabs(step)))
    empty = casadi.SX(0, 1)
    return casadi.Function(
        "rounding_bound",
        [x, r, c],
        [
            casadi.vertcat(*commands) if commands else empty,
            casadi.vertcat(*advanced) if advanced else empty,
        ],
    )
