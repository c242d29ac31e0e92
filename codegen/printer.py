"""From a derived law to C statements: sympy's C99 printer with a data table per precision.

Decisions that matter on a microcontroller are made here, not in the templates:
- every function and literal in the chosen precision (``sinf``, ``1.5F``): no silent promotion;
- small integer powers as products, ``x**(1/2)`` as ``sqrt``;
- when one |s| is raised to several non-integer powers (the double power law), one shared
  ``log|s|`` and an ``exp`` per power: safe at s = 0 (log 0 = -inf, exp(-inf) = 0);
- common subexpressions shared (sympy's ``cse``);
- ``sign``, ``Min`` and ``Max`` through helpers of the generated file (`HELPERS`) that keep a
  NaN (or an infinity) instead of dropping it as ``(z > 0) - (z < 0)`` and ``fmin``/``fmax``
  do: an undefined intermediate value reaches the output check and is refused, it never
  becomes a finite command.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import sympy
from sympy.codegen.ast import float32, float64, real
from sympy.printing.c import C99CodePrinter

from smc_design.core.angles import wrap
from smc_design.core.errors import DesignError

__all__ = ["HELPERS", "PRECISIONS", "Precision", "print_statements"]


@dataclass(frozen=True)
class Precision:
    """One row of the precision table."""

    name: str
    c_type: str
    sympy_type: object
    singular_ratio: float  # |det G| over its typical size below which the C refuses
    format: str


PRECISIONS: Mapping[str, Precision] = {
    "double": Precision("double", "double", float64, 1e-12, "%.17g"),
    "float": Precision("float", "float", float32, 1e-6, "%.9g"),
}
MAX_PRODUCT_POWER = 4
# The NaN-keeping helpers the printed code calls: name suffix -> C body, with {R} the real type,
# {f} the function suffix ("f" for float), {one} the literal 1. A non-finite argument is
# returned as it is, so that it reaches the output check.
HELPERS: Mapping[str, str] = {
    "sign": "({R} z) {{ return z > 0 ? {one} : (z < 0 ? -{one} : z); }}",
    "fmin": "({R} a, {R} b) {{ return !isfinite(a) ? a : (!isfinite(b) ? b : fmin{f}(a, b)); }}",
    "fmax": "({R} a, {R} b) {{ return !isfinite(a) ? a : (!isfinite(b) ? b : fmax{f}(a, b)); }}",
}


FLOAT_MAX = 3.4028234663852886e38
FLOAT_TRUE_MIN = 1.401298464324817e-45


def check_float_range(value: float, field: str, what: str) -> None:
    """Refuse (`DesignError` naming ``field``) a number a float build cannot hold.

    Examples
    --------
    >>> check_float_range(1e300, "parameters.big", "the value")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.core.errors.DesignError: parameters.big: the value 1e+300 is beyond a float's range...
    """
    if abs(value) > FLOAT_MAX:
        raise DesignError(
            field,
            f"{what} {value:g} is beyond a float's range (|x| <= {FLOAT_MAX:.2g}): generate the"
            " controller with --real double",
        )


class _Printer(C99CodePrinter):
    """C99 printer with the toolkit's power rules and a fixed type name for casts."""

    def __init__(
        self,
        precision: Precision,
        type_name: str,
        names: Mapping[sympy.Symbol, str],
        helper_prefix: str,
    ):
        super().__init__({"type_aliases": {real: precision.sympy_type}})
        self._type_name = type_name
        self._names = names
        self._helper_prefix = helper_prefix
        self._float = precision.name == "float"

    def _print_Float(self, expr: sympy.Float) -> str:
        if self._float:
            value = float(expr)
            check_float_range(value, "real", "the law holds the constant")
            if value and abs(value) < FLOAT_TRUE_MIN / 2:  # (float) of it is 0: say so
                return self._print(sympy.Float(0.0))
        return super()._print_Float(expr)

    def _print_Rational(self, expr: sympy.Rational) -> str:
        if self._float:  # p/q is printed as p.0F/q.0F: each must be a float too
            for part in (expr.p, expr.q):
                if abs(part) > FLOAT_MAX:
                    raise DesignError(
                        "real",
                        f"the law holds the rational {expr} whose terms exceed a float's range"
                        " (3.4e38): generate it with --real double",
                    )
        return super()._print_Rational(expr)

    def _print_Symbol(self, expr: sympy.Symbol) -> str:
        return self._names.get(expr, super()._print_Symbol(expr))

    def _print_Pow(self, expr: sympy.Pow) -> str:
        base, exponent = expr.args
        if exponent.is_Integer and 0 < abs(int(exponent)) <= MAX_PRODUCT_POWER:
            product = "*".join([self.parenthesize(base, 50)] * abs(int(exponent)))
            if exponent > 0:
                return f"({product})"
            return f"({self._print(sympy.Float(1.0))}/({product}))"
        if exponent == sympy.S.Half:
            return f"{self._ns}sqrt{self._suffix()}({self._print(base)})"
        return super()._print_Pow(expr)

    def _print_sign(self, expr: sympy.Expr) -> str:
        return f"{self._helper_prefix}sign({self._print(expr.args[0])})"

    def _print_ComplexInfinity(self, expr: sympy.Expr) -> str:
        return "NAN"  # 1/0 in a branch of a piecewise law: undefined, refused at the output

    _print_NaN = _print_ComplexInfinity  # noqa: N815 - sympy's printer naming

    def _print_Piecewise(self, expr: sympy.Expr) -> str:
        """Nested ternaries, every branch real-typed (an integer branch would be an int)."""
        *cases, (last, _) = expr.args
        text = self._branch(last)
        for value, condition in reversed(cases):
            text = f"(({self._print(condition)}) ? {self._branch(value)} : {text})"
        return text

    def _branch(self, value: sympy.Expr) -> str:
        if value.is_Integer:
            return self._print(sympy.Float(value))
        return f"({self._print(value)})"

    def _print_Min(self, expr: sympy.Expr) -> str:
        return self._fold(f"{self._helper_prefix}fmin", expr.args)

    def _print_Max(self, expr: sympy.Expr) -> str:
        return self._fold(f"{self._helper_prefix}fmax", expr.args)

    def _fold(self, function: str, args: Sequence[sympy.Expr]) -> str:
        text = self._print(args[0])
        for arg in args[1:]:
            text = f"{function}({text}, {self._print(arg)})"
        return text

    def _print_wrap(self, expr: sympy.Expr) -> str:
        f = self._suffix()
        z = self._print(expr.args[0])
        two_pi = self._print(sympy.Float(2 * math.pi, 17))
        pi = self._print(sympy.Float(math.pi, 17))
        return f"(({z}) - {two_pi}*floor{f}((({z}) + {pi})/{two_pi}))"

    def _print_LogAbs(self, expr: sympy.Expr) -> str:
        f = self._suffix()
        return f"log{f}(fabs{f}({self._print(expr.args[0])}))"

    def _suffix(self) -> str:
        return "f" if self.type_aliases[real] == float32 else ""


class LogAbs(sympy.Function):
    """log|z|, kept as its own function so that exp(r*log|z|) is not folded back into a pow."""

    nargs = 1


def _shared_logs(expressions: list[sympy.Expr]) -> list[sympy.Expr]:
    """Rewrite |z|**r1, |z|**r2 (non-integer r > 0, same z) as exp(r*log|z|); common
    subexpression elimination then computes log|z| once."""
    powers: dict[sympy.Expr, set[sympy.Expr]] = {}
    for expression in expressions:
        for node in sympy.preorder_traversal(expression):
            if (
                node.is_Pow
                and isinstance(node.base, sympy.Abs)
                and node.exp.is_number
                and not node.exp.is_Integer
                and node.exp > 0
            ):
                powers.setdefault(node.base, set()).add(node.exp)
    replacements = {
        base**exponent: sympy.exp(exponent * LogAbs(base.args[0]))
        for base, exponents in powers.items()
        if len(exponents) >= 2
        for exponent in exponents
    }
    return [e.xreplace(replacements) for e in expressions] if replacements else expressions


def _wrap_arguments(expressions: list[sympy.Expr]) -> list[sympy.Expr]:
    """The compound arguments of every wrap() in ``expressions``."""
    return sorted(
        {
            node.args[0]
            for expression in expressions
            for node in sympy.preorder_traversal(expression)
            if isinstance(node, wrap) and not node.args[0].is_Atom
        },
        key=sympy.default_sort_key,
    )


_NOT_FINITE = (sympy.zoo, sympy.oo, -sympy.oo, sympy.nan)


def _numeric_constants(expr: sympy.Expr) -> sympy.Expr:
    """``expr`` with every constant that is not a rational (pi/4, E, log(2), sqrt(2)) as its
    value to 20 digits: sympy's printer would write M_PI_4, M_E or M_LN2, which strict C99
    does not define, or call a double function on a number in a float build.

    Examples
    --------
    >>> x = sympy.Symbol("x", real=True)
    >>> _numeric_constants(x * sympy.pi / 4 + sympy.log(2))
    0.78539816339744830962*x + 0.69314718055994530942
    """

    def constant(node: sympy.Basic) -> bool:
        return (
            isinstance(node, sympy.Expr)
            and node.is_number
            and not node.is_Rational
            and not node.is_Float
            and node not in _NOT_FINITE
            and not node.has(*_NOT_FINITE)
        )

    return expr.replace(constant, lambda node: sympy.Float(node.evalf(20), 20))


def print_statements(
    outputs: Sequence[sympy.Expr],
    names: Mapping[sympy.Symbol, str],
    precision: Precision,
    type_name: str,
    temporary_prefix: str = "t_",
    helper_prefix: str = "",
) -> tuple[list[str], list[str]]:
    """C declarations of the shared subexpressions, and one C expression per output.

    Parameters
    ----------
    outputs
        The expressions to print.
    names
        C name of every free symbol (validated identifiers only).
    precision
        A row of `PRECISIONS`.
    type_name
        The C type name of reals in the generated code.
    temporary_prefix
        The prefix of the shared subexpressions' names.
    helper_prefix
        The prefix of the `HELPERS` functions' names in the generated file.

    Returns
    -------
    (declarations, expressions)
        ``const <type> t_0 = ...;`` lines, and the C text of each output.

    Examples
    --------
    >>> import sympy
    >>> x = sympy.Symbol("x", real=True)
    >>> decls, exprs = print_statements([x**2 + sympy.sin(x)**2], {x: "v_x"},
    ...                                 PRECISIONS["float"], "real_t")
    >>> exprs
    ['(v_x*v_x) + (sinf(v_x)*sinf(v_x))']
    """
    rewritten = _shared_logs([_numeric_constants(e) for e in outputs])
    symbols = sympy.numbered_symbols(temporary_prefix, real=True)
    # Listing each wrap() argument once more as an output makes cse name it: the printed wrap
    # uses its argument twice, and a temporary keeps that to one evaluation.
    extra = _wrap_arguments(rewritten)
    replacements, reduced = sympy.cse(rewritten + extra, symbols=symbols, optimizations="basic")
    reduced = reduced[: len(rewritten)]
    all_names = dict(names)
    declarations = []
    printer = _Printer(precision, type_name, all_names, helper_prefix)
    for symbol, expression in replacements:
        all_names[symbol] = symbol.name
        declarations.append(f"const {type_name} {symbol.name} = {printer.doprint(expression)};")
    return declarations, [printer.doprint(e) for e in reduced]
