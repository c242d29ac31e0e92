"""From a derived law to C statements: sympy's C99 printer with a data table per precision.

Decisions that matter on a microcontroller are made here, not in the templates:
- every function and literal in the chosen precision (``sinf``, ``1.5F``): no silent promotion;
- small integer powers as products, ``x**(1/2)`` as ``sqrt``;
- when one |s| is raised to several non-integer powers (the double power law), one shared
  ``log|s|`` and an ``exp`` per power: safe at s = 0 (log 0 = -inf, exp(-inf) = 0);
- common subexpressions shared (sympy's ``cse``);
- every function it prints is a row of `FUNCTIONS`, and nothing else is printed (a sympy
  function without a row is refused);
- the rule for undefined values: a NaN or infinite intermediate value never becomes a finite
  command. IEEE arithmetic keeps a non-finite operand in + - * and in most of libm, but C99
  Annex F gives finite results for some: tanh(+-inf) = +-1, atan(+-inf) = +-pi/2, exp(-inf) = 0,
  atan2 of an infinity, pow(x, -p) of an infinite x, pow(1, NaN) = 1, pow(NaN, 0) = 1,
  fmin/fmax(NaN, y) = y, a/inf = 0, and a comparison with NaN is false. Those functions, a
  division by a value the step has not checked, a negative or symbolic power and a Piecewise
  whose condition reads such a value are printed through helpers of the generated file
  (`HELPERS`) that return the non-finite argument instead, so that it reaches the output
  check. atan2(0, 0), which C defines as 0 but which has no value (the angle of the zero
  vector; every derivative of atan2 divides by x^2 + y^2), is NaN there. A cube root is
  ``pow(x, 1/3)``, NaN for x < 0 as in the Python law, never C's ``cbrt``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import sympy
from sympy.codegen.ast import real
from sympy.core.mul import _keep_coeff
from sympy.printing.c import C99CodePrinter
from sympy.printing.precedence import PRECEDENCE, precedence

from smc_design.core import DesignError, wrap

from .abi import literal
from .precision import PRECISIONS, Precision

__all__ = ["FUNCTIONS", "HELPERS", "PRECISIONS", "CFunction", "Precision", "print_statements"]


MAX_PRODUCT_POWER = 4
# The NaN-keeping helpers the printed code calls: name suffix -> C body, with {R} the real type,
# {f} the function suffix ("f" for float), {one} and {zero} the literals 1 and 0. A non-finite
# argument is returned as it is, so that it reaches the output check; atan2 is NaN at (0, 0).
# The generated file defines the ones its law calls. Every operand of ?: and && that is an
# operation is in parentheses, and last in a ?: (cppcheck drops the parentheses of the middle
# operand), and a comparison is with a real literal (MISRA C:2012 12.1, 10.4).
HELPERS: Mapping[str, str] = {
    "sign": "({R} z) {{ return (!isfinite(z)) ? z"
    " : ((z > {zero}) ? {one} : ((z < {zero}) ? -{one} : z)); }}",
    "fmin": "({R} a, {R} b) {{ return (!isfinite(a)) ? a"
    " : ((!isfinite(b)) ? b : fmin{f}(a, b)); }}",
    "fmax": "({R} a, {R} b) {{ return (!isfinite(a)) ? a"
    " : ((!isfinite(b)) ? b : fmax{f}(a, b)); }}",
    "tanh": "({R} z) {{ return isfinite(z) ? tanh{f}(z) : z; }}",
    "atan": "({R} z) {{ return isfinite(z) ? atan{f}(z) : z; }}",
    "exp": "({R} z) {{ return isfinite(z) ? exp{f}(z) : z; }}",
    "atan2": "({R} y, {R} x) {{ return (!isfinite(y)) ? y : ((!isfinite(x)) ? x"
    " : (((y == {zero}) && (x == {zero})) ? NAN : atan2{f}(y, x))); }}",
    "pow": "({R} b, {R} e) {{ return (!isfinite(b)) ? b : ((!isfinite(e)) ? e : pow{f}(b, e)); }}",
    "div": "({R} a, {R} b) {{ return (!isfinite(b)) ? b : (a / b); }}",
}


class LogAbs(sympy.Function):
    """log|z|, kept as its own function so that exp(r*log|z|) is not folded back into a pow."""

    nargs = 1


class ExpOfLog(sympy.Function):
    """exp(r*log|z|), the printer's form of |z|**r: plain ``exp``, as exp(-inf) = 0 = |0|**r
    is right here (the -inf is log|0|, the printer's own intermediate, not one of the law)."""

    nargs = 1


@dataclass(frozen=True)
class CFunction:
    """One row of `FUNCTIONS`: how a sympy function is printed.

    ``c_name`` is the math.h function (its double name; float adds ``f``), or with ``helper``
    the suffix of the `HELPERS` function of the generated file that is called instead (libm
    gives a finite result for a non-finite argument, or the function has no value there).
    ``internal`` rows never occur in a law: the printer's own rewriting makes them.
    """

    c_name: str
    arity: int
    helper: bool = False
    internal: bool = False


# Every function the printer prints (Piecewise and the arithmetic operators aside): a sympy
# function without a row is refused. Pow: products up to the 4th power, sqrt for 1/2, pow for
# other positive numbers, the pow helper for a negative or symbolic exponent.
FUNCTIONS: Mapping[type, CFunction] = {
    sympy.sin: CFunction("sin", 1),
    sympy.cos: CFunction("cos", 1),
    sympy.tan: CFunction("tan", 1),
    sympy.asin: CFunction("asin", 1),
    sympy.acos: CFunction("acos", 1),
    sympy.atan: CFunction("atan", 1, helper=True),  # atan(+-inf) = +-pi/2
    sympy.atan2: CFunction("atan2", 2, helper=True),  # finite for infinities; (0, 0) undefined
    sympy.sinh: CFunction("sinh", 1),
    sympy.cosh: CFunction("cosh", 1),
    sympy.tanh: CFunction("tanh", 1, helper=True),  # tanh(+-inf) = +-1
    sympy.exp: CFunction("exp", 1, helper=True),  # exp(-inf) = 0
    sympy.log: CFunction("log", 1),  # log(0) = -inf, log(x < 0) = NaN: both reach the check
    sympy.Abs: CFunction("fabs", 1),
    sympy.sign: CFunction("sign", 1, helper=True),  # (z > 0) - (z < 0) is 0 for NaN
    sympy.Min: CFunction("fmin", 2, helper=True),  # fmin(NaN, y) = y
    sympy.Max: CFunction("fmax", 2, helper=True),
    sympy.Pow: CFunction("pow", 2, helper=True),  # pow(inf, -p) = 0, pow(1, NaN) = 1
    wrap: CFunction("floor", 1),  # z - 2 pi floor((z + pi)/(2 pi)): NaN for an infinite z
    LogAbs: CFunction("log", 1, internal=True),  # log(fabs(z)), shared by the powers of |z|
    ExpOfLog: CFunction("exp", 1, internal=True),
}


class _Printer(C99CodePrinter):
    """C99 printer with the toolkit's power rules, the rows of `FUNCTIONS` and the rule for
    undefined values (the module's docstring)."""

    def __init__(
        self,
        precision: Precision,
        type_name: str,
        names: Mapping[sympy.Symbol, str],
        helper_prefix: str,
        checked: Iterable[sympy.Symbol] = (),
    ):
        super().__init__({"type_aliases": {real: precision.sympy_type}})
        self._type_name = type_name
        self._names = names
        self._helper_prefix = helper_prefix
        self._precision = precision
        # the symbols whose values the step has checked finite before the law (its inputs,
        # parameters, state and dt): no helper is needed to divide by one
        self._checked = frozenset(checked)

    def _print(self, expr: object, **kwargs: object) -> str:
        if (
            isinstance(expr, sympy.Function)
            and type(expr) not in FUNCTIONS
            and not isinstance(expr, sympy.Piecewise)
        ):
            raise DesignError("law", f"{type(expr).__name__} has no C form in the printer ({expr})")
        return super()._print(expr, **kwargs)

    def _print_Float(self, expr: sympy.Float) -> str:
        """The constant rounded once to the type, in the shortest digits that read back to
        it (`literal`): sympy's own digits were rounded again by the compiler."""
        self._precision.check_range(float(expr), "real", "the law holds the constant")
        return literal(self._precision.nearest(expr), self._precision, "real")

    def _print_Integer(self, expr: sympy.Integer) -> str:
        """An integer as a real literal (``10.0``, ``10.0F``): the value C converts ``10`` to
        before it multiplies a real, so the same number, but of the law's type (MISRA C:2012
        10.3, 10.4: no int operand of a real operation)."""
        if abs(int(expr)) > self._precision.largest:
            raise DesignError(
                "real",
                f"the law holds the integer {expr}, beyond a {self._precision.name}'s range"
                f" ({self._precision.largest:.2g}): generate it with --real double",
            )
        return f"{int(expr)}.0{self._get_literal_suffix(real)}"

    def _print_Add(self, expr: sympy.Add, order: str | None = None) -> str:
        """sympy's sum with every term that is itself an operation in parentheses,
        ``a + (b*c)``: the same expression tree, its precedence explicit (MISRA C:2012 12.1)."""
        text = ""
        for position, term in enumerate(self._as_ordered_terms(expr, order=order)):
            printed = self._print(term)
            sign = " + "
            if printed.startswith("-") and position > 0:
                sign, printed = " - ", printed[1:]
            if term.is_Add or _compound(printed.removeprefix("-")):
                printed = f"({printed})"
            text += printed if position == 0 else sign + printed
        return text

    def _print_Relational(self, expr: sympy.Expr) -> str:
        """``lhs op rhs`` with an operand that is an operation in parentheses."""
        lhs, rhs = (self._operand(side) for side in (expr.lhs, expr.rhs))
        return f"{lhs} {expr.rel_op} {rhs}"

    def _print_And(self, expr: sympy.Expr) -> str:
        return " && ".join(self._operand(a) for a in sorted(expr.args, key=sympy.default_sort_key))

    def _print_Or(self, expr: sympy.Expr) -> str:
        return " || ".join(self._operand(a) for a in sorted(expr.args, key=sympy.default_sort_key))

    def _operand(self, expr: sympy.Basic) -> str:
        """``expr`` printed as an operand: in parentheses when it is an operation itself."""
        printed = self._print(expr)
        return f"({printed})" if _compound(printed.removeprefix("-")) else printed

    def _print_Rational(self, expr: sympy.Rational) -> str:
        for part in (expr.p, expr.q):  # p/q is printed as p.0/q.0: each must be a real too
            if abs(part) > self._precision.largest:
                raise DesignError(
                    "real",
                    f"the law holds the rational {expr} whose terms exceed a"
                    f" {self._precision.name}'s range ({self._precision.largest:.2g}): generate"
                    " it with --real double",
                )
        return super()._print_Rational(expr)

    def _print_Symbol(self, expr: sympy.Symbol) -> str:
        return self._names.get(expr, super()._print_Symbol(expr))

    def _print_function(self, expr: sympy.Expr) -> str:
        """A row of `FUNCTIONS`: its libm function in the precision, or its helper."""
        row = FUNCTIONS[type(expr)]
        name = self._helper(row.c_name) if row.helper else f"{row.c_name}{self._suffix()}"
        return f"{name}({', '.join(self._print(a) for a in expr.args)})"

    def _helper(self, suffix: str) -> str:
        return f"{self._helper_prefix}{suffix}"

    def _checked_value(self, expr: sympy.Expr) -> bool:
        """Whether ``expr`` is a number or a value the step has checked finite."""
        return bool(expr.is_Number) or expr in self._checked

    def _divide(self, numerator: str, denominator: sympy.Expr) -> str:
        """numerator / denominator; through the div helper unless the denominator is a number
        or a checked value (a/inf is 0: an infinite intermediate must not vanish)."""
        if self._checked_value(denominator):
            return f"{numerator}/{self.parenthesize(denominator, PRECEDENCE['Atom'], strict=True)}"
        return f"{self._helper('div')}({numerator}, {self._print(denominator)})"

    def _print_Pow(self, expr: sympy.Pow) -> str:
        base, exponent = expr.args
        if exponent.is_Integer and 0 < abs(int(exponent)) <= MAX_PRODUCT_POWER:
            product = "*".join([self.parenthesize(base, 50)] * abs(int(exponent)))
            if exponent > 0:
                return f"({product})"
            if exponent == -1:
                return f"({self._divide(self._print(sympy.Float(1.0)), base)})"
            # the product may overflow to inf, and 1/inf is 0
            return f"{self._helper('div')}({self._print(sympy.Float(1.0))}, ({product}))"
        if exponent == sympy.S.Half:
            return f"{self._ns}sqrt{self._suffix()}({self._print(base)})"
        if exponent.is_number and exponent.is_positive:  # pow(+-inf, p > 0) is inf
            return f"pow{self._suffix()}({self._print(base)}, {self._print(exponent)})"
        # pow(inf, -p) = 0, pow(1, NaN) = pow(NaN, 0) = 1: the helper keeps the non-finite
        return f"{self._helper('pow')}({self._print(base)}, {self._print(exponent)})"

    def _print_Mul(self, expr: sympy.Mul) -> str:
        """sympy's product, with a division through `_divide` (sympy's own form otherwise)."""
        if not any(
            f.is_commutative and f.is_Pow and f.exp.is_Rational and f.exp.is_negative
            for f in expr.args
        ):
            return super()._print_Mul(expr)
        prec = precedence(expr)
        coefficient, rest = expr.as_coeff_Mul()
        sign = ""
        if coefficient < 0:
            expr, sign = _keep_coeff(-coefficient, rest), "-"
        numerator, denominator = [], []
        for item in expr.as_ordered_factors():
            if (
                item.is_commutative
                and item.is_Pow
                and item.exp.is_Rational
                and item.exp.is_negative
            ):
                denominator.append(
                    item.base if item.exp == -1 else sympy.Pow(item.base, -item.exp, evaluate=False)
                )
            else:
                numerator.append(item)
        numerator = numerator or [sympy.S.One]
        if len(numerator) == 1 and sign == "-":
            top = [self.parenthesize(numerator[0], 0.5 * (PRECEDENCE["Pow"] + PRECEDENCE["Mul"]))]
        else:
            top = [self.parenthesize(x, prec) for x in numerator]
        text = sign + "*".join(top)
        if len(denominator) == 1:
            return self._divide(text, denominator[0])
        below = "*".join(self.parenthesize(x, prec) for x in denominator)
        return f"{self._helper('div')}({text}, {below})"

    def _print_ComplexInfinity(self, expr: sympy.Expr) -> str:
        return "NAN"  # 1/0 in a branch of a piecewise law: undefined, refused at the output

    _print_NaN = _print_ComplexInfinity  # noqa: N815 - sympy's printer naming

    def _print_Piecewise(self, expr: sympy.Expr) -> str:
        """Nested ternaries, every branch real-typed (an integer branch would be an int). A
        condition that reads an unchecked value is false for NaN: NaN unless it is finite.

        A branch that is an operation is put last, ``(!(c)) ? b : (a*x)`` for ``c ? (a*x) :
        b`` (the same choice, NaN included), where the other branch is not one: cppcheck drops
        the parentheses of ?:'s middle operand and would report MISRA C:2012 12.1 there."""
        *cases, (last, _) = expr.args
        text, compound = self._branch(last), _compound(self._print(last))
        for value, condition in reversed(cases):
            branch, test = self._branch(value), self._print(condition)
            if _compound(self._print(value)) and not compound:
                text = f"((!({test})) ? {text} : {branch})"
            else:
                text = f"(({test}) ? {branch} : {text})"
            compound = False  # a ?: in the middle of another is not an operation of its own
        operands: list[str] = []
        for _, condition in cases:
            relations = condition.atoms(sympy.core.relational.Relational)
            if isinstance(condition, sympy.core.relational.Relational):
                relations = {condition}
            for relation in sorted(relations, key=sympy.default_sort_key):
                for side in relation.args:
                    printed = self._print(side)
                    if not self._checked_value(side) and printed not in operands:
                        operands.append(printed)
        if operands:
            finite = " && ".join(f"isfinite({o})" for o in operands)
            text = f"(({finite}) ? {text} : NAN)"
        return text

    def _branch(self, value: sympy.Expr) -> str:
        if value.is_Integer:
            return self._print(sympy.Float(value))
        return f"({self._print(value)})"

    def _print_Min(self, expr: sympy.Expr) -> str:
        return self._fold(self._helper("fmin"), expr.args)

    def _print_Max(self, expr: sympy.Expr) -> str:
        return self._fold(self._helper("fmax"), expr.args)

    def _fold(self, function: str, args: Sequence[sympy.Expr]) -> str:
        text = self._print(args[0])
        for arg in args[1:]:
            text = f"{function}({text}, {self._print(arg)})"
        return text

    def _print_wrap(self, expr: sympy.Expr) -> str:
        f = self._suffix()
        z = self._print(expr.args[0])
        two_pi = self._print(sympy.Float((2 * sympy.pi).evalf(30), 30))
        pi = self._print(sympy.Float(sympy.pi.evalf(30), 30))
        return f"(({z}) - ({two_pi}*floor{f}((({z}) + {pi})/{two_pi})))"

    def _print_LogAbs(self, expr: sympy.Expr) -> str:
        f = self._suffix()
        return f"log{f}(fabs{f}({self._print(expr.args[0])}))"

    def _suffix(self) -> str:
        return self._precision.function_suffix


_BINARY = (" + ", " - ", " < ", " > ", " <= ", " >= ", " == ", " != ", " && ", " || ", " ? ")


def _compound(text: str) -> bool:
    """Whether printed C ``text`` is an operation at its top level (outside parentheses): a
    product or quotient (``*``, ``/``), or a binary operator, which the printer writes
    between spaces (a leading unary minus is not one).

    Examples
    --------
    >>> _compound("a*b"), _compound("(a + b)"), _compound("f(a, b - c)"), _compound("-x")
    (True, False, False, False)
    """
    depth = 0
    for position, character in enumerate(text):
        if character == "(":
            depth += 1
        elif character == ")":
            depth -= 1
        elif depth == 0 and (character in "*/" or text.startswith(_BINARY, position)):
            return True
    return False


# every other row is printed as a call of its libm function or helper
_OWN_FORMS = (sympy.Min, sympy.Max, sympy.Pow, wrap, LogAbs)
for _function in FUNCTIONS:
    if _function not in _OWN_FORMS:
        setattr(_Printer, f"_print_{_function.__name__}", _Printer._print_function)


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
        base**exponent: ExpOfLog(exponent * LogAbs(base.args[0]))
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


def _inline_conditions(
    replacements: Sequence[tuple[sympy.Symbol, sympy.Basic]], reduced: Sequence[sympy.Basic]
) -> tuple[list[tuple[sympy.Symbol, sympy.Basic]], list[sympy.Basic]]:
    """``cse``'s output with every shared condition (a comparison, an And) put back where it
    is used: as a temporary it was a real holding 1.0 or 0.0 (MISRA C:2012 10.3), and the
    Piecewise that reads it lost the finite test of the values it compares.

    Examples
    --------
    >>> x, t = sympy.symbols("x t_0", real=True)
    >>> _inline_conditions([(t, x > 0)], [sympy.Piecewise((x, t), (0, True))])
    ([], [Piecewise((x, x > 0), (0, True))])
    """
    conditions: dict[sympy.Symbol, sympy.Basic] = {}
    kept = []
    for symbol, expression in replacements:
        expression = expression.xreplace(conditions)
        if isinstance(expression, sympy.logic.boolalg.Boolean) and not expression.is_Atom:
            conditions[symbol] = expression
        else:
            kept.append((symbol, expression))
    return kept, [e.xreplace(conditions) for e in reduced]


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
        C name of every free symbol (validated identifiers only). Each is a value the step
        has checked finite before the law (an input, a parameter, a controller state, dt):
        a division by one needs no helper.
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
    >>> print_statements([sympy.tanh(1/x) / (1 + x**2)], {x: "v_x"}, PRECISIONS["double"],
    ...                  "real_t", helper_prefix="demo_")[1]
    ['demo_div(demo_tanh((1.0/v_x)), (v_x*v_x) + 1.0)']
    """
    rewritten = _shared_logs([_numeric_constants(e) for e in outputs])
    symbols = sympy.numbered_symbols(temporary_prefix, real=True)
    # Listing each wrap() argument once more as an output makes cse name it: the printed wrap
    # uses its argument twice, and a temporary keeps that to one evaluation.
    extra = _wrap_arguments(rewritten)
    replacements, reduced = sympy.cse(rewritten + extra, symbols=symbols, optimizations="basic")
    replacements, reduced = _inline_conditions(replacements, reduced[: len(rewritten)])
    all_names = dict(names)
    declarations = []
    printer = _Printer(precision, type_name, all_names, helper_prefix, checked=names)
    for symbol, expression in replacements:
        all_names[symbol] = symbol.name
        declarations.append(f"const {type_name} {symbol.name} = {printer.doprint(expression)};")
    return declarations, [printer.doprint(e) for e in reduced]
