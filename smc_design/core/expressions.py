"""A parser for design expressions that never evaluates them.

Design files are untrusted. Their expressions are read with :func:`ast.parse` (which only builds
a syntax tree) and the tree is translated node by node into sympy, accepting numbers, declared
names, arithmetic and a fixed set of mathematical functions. Nothing else is ever executed:
no ``eval``, no ``sympify`` of raw text, no attribute access, no calls of anything but the
whitelisted functions.
"""

from __future__ import annotations

import ast
import math
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import sympy

from .angles import wrap
from .errors import DesignError

__all__ = [
    "BASE_FUNCTIONS",
    "ExpressionContext",
    "FunctionSpec",
    "parse_condition",
    "parse_expression",
    "rsig",
    "sig",
    "tree_size",
]

MAX_LENGTH = 4000
MAX_DEPTH = 200  # syntax-tree depth: a flat sum of n terms is n deep
MAX_CALL_DEPTH = 16  # nested function calls: each one multiplies the work of differentiation
# The work of what follows the parse (derivatives, det G and where it vanishes, CasADi, the C
# printer, cppcheck) grows with these, each recursing along the expression or multiplying it:
MAX_TREE_DEPTH = 64  # depth of the sympy expression: 129 ended in a RecursionError
MAX_CALLS = 64  # function calls in one expression: a sum of 150 took minutes to derive
MAX_FACTORS = 32  # factors of one product: its derivative has n^2; 64 took minutes in codegen
MAX_SYMBOLIC_POWERS = 8  # x**y nested in x**y (x_e**x_e**...): 25 took 40 s to derive
MAX_SIGNED_POWER_NESTING = 3  # sig(sig(...)): 16 deep did not derive (2^16 terms)
_SIGNED_POWERS = frozenset({"sig", "rsig"})
# Integer literals and numeric powers beyond this are refused: sympy would compute them exactly
# (10**10**10 is a denial of service, not a gain).
MAX_INTEGER = 10**30
MAX_NUMERIC_EXPONENT = 1000


@dataclass(frozen=True)
class FunctionSpec:
    """A callable name of the expression language: how to build it and how many arguments."""

    build: Callable[..., sympy.Expr]
    arities: tuple[int, ...]


BASE_FUNCTIONS: Mapping[str, FunctionSpec] = {
    "sin": FunctionSpec(sympy.sin, (1,)),
    "cos": FunctionSpec(sympy.cos, (1,)),
    "tan": FunctionSpec(sympy.tan, (1,)),
    "asin": FunctionSpec(sympy.asin, (1,)),
    "acos": FunctionSpec(sympy.acos, (1,)),
    "atan": FunctionSpec(sympy.atan, (1,)),
    "atan2": FunctionSpec(sympy.atan2, (2,)),
    "sinh": FunctionSpec(sympy.sinh, (1,)),
    "cosh": FunctionSpec(sympy.cosh, (1,)),
    "tanh": FunctionSpec(sympy.tanh, (1,)),
    "exp": FunctionSpec(sympy.exp, (1,)),
    "log": FunctionSpec(sympy.log, (1,)),
    "sqrt": FunctionSpec(sympy.sqrt, (1,)),
    "abs": FunctionSpec(sympy.Abs, (1,)),
    "sign": FunctionSpec(sympy.sign, (1,)),
    "wrap": FunctionSpec(wrap, (1,)),  # an angle reduced to [-pi, pi): see smc_design.core.angles
    "sig": FunctionSpec(lambda x, p: sig(x, p), (2,)),
    "rsig": FunctionSpec(lambda x, p, w: rsig(x, p, w), (3,)),
    "min": FunctionSpec(lambda a, b: sympy.Min(a, b), (2,)),
    "max": FunctionSpec(lambda a, b: sympy.Max(a, b), (2,)),
}


def sig(x: sympy.Expr, power: sympy.Expr) -> sympy.Expr:
    """``sig(x, p)`` = |x|^p sgn(x), the signed power of terminal and fast terminal surfaces.

    Examples
    --------
    >>> x = sympy.Symbol("x", real=True)
    >>> sig(x, sympy.Rational(5, 7))
    Abs(x)**(5/7)*sign(x)
    >>> sig(x, x)
    Traceback (most recent call last):
    ...
    ValueError: sig(x, p): the power p must be a number, got x
    >>> sig(x, 1 - sympy.sin(1)**2 - sympy.cos(1)**2)
    Traceback (most recent call last):
    ...
    ValueError: sig(x, p): the power p must be > 0, got 0
    """
    if not power.is_number or not power.is_extended_real:
        raise ValueError(f"sig(x, p): the power p must be a number, got {power}")
    value = power
    if not isinstance(value, (sympy.Rational, sympy.Float)):
        # a number sympy cannot order as written (1 - sin(1)**2 - cos(1)**2 is 0): its
        # simplified form, else its value to 30 digits, decides; the power stays as written
        value = sympy.simplify(value)
        if not isinstance(value, (sympy.Rational, sympy.Float)):
            value = sympy.Float(value.evalf(30))
        if value == 0:
            power = sympy.Integer(0)
    if not value > 0:
        raise ValueError(f"sig(x, p): the power p must be > 0, got {power}")
    if value > MAX_NUMERIC_EXPONENT:
        raise ValueError(f"sig(x, p): the power p must be at most {MAX_NUMERIC_EXPONENT}")
    return sympy.Abs(x) ** power * sympy.sign(x)


def rsig(x: sympy.Expr, power: sympy.Expr, width: sympy.Expr) -> sympy.Expr:
    """``rsig(x, p, w)``: sig(x, p) regularized within the width w around 0, where it is the
    line w^(p-1) x through the same endpoints: continuous, and with the bounded slope
    w^(p-1) where sig(x, p) with p < 1 has an infinite one (a terminal surface's singular
    set, x = 0, is then no longer singular).

    Examples
    --------
    >>> x = sympy.Symbol("x", real=True)
    >>> f = rsig(x, sympy.Rational(1, 2), sympy.Rational(1, 100))
    >>> f.subs(x, sympy.Rational(1, 400)), f.subs(x, 4)
    (1/40, 2)
    >>> rsig(x, sympy.Rational(1, 2), -1)
    Traceback (most recent call last):
    ...
    ValueError: rsig(x, p, w): the width w must be > 0, got -1
    """
    if sympy.sympify(x).has(sympy.Piecewise):  # its condition would hold a Piecewise
        raise ValueError("rsig() may not contain another rsig()")
    signed = sig(x, power)
    width = sympy.sympify(width)
    if width.is_number and not (width.is_extended_real and width > 0):
        raise ValueError(f"rsig(x, p, w): the width w must be > 0, got {width}")
    return sympy.Piecewise((width ** (power - 1) * x, sympy.Abs(x) < width), (signed, True))


_CONSTANTS: Mapping[str, sympy.Expr] = {"pi": sympy.pi}

_FORBIDDEN_WORDS = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscripts",
    ast.Lambda: "lambda",
    ast.Compare: "comparisons",
    ast.BoolOp: "boolean operators",
    ast.IfExp: "conditional expressions",
    ast.NamedExpr: "assignment expressions",
    ast.Starred: "starred arguments",
    ast.List: "lists",
    ast.Tuple: "tuples",
    ast.Dict: "dicts",
    ast.Set: "sets",
    ast.ListComp: "comprehensions",
    ast.GeneratorExp: "comprehensions",
    ast.JoinedStr: "strings",
}


@dataclass(frozen=True)
class ExpressionContext:
    """What an expression may refer to.

    Parameters
    ----------
    names
        Declared names (states, inputs, references, ``<ref>_dot``, parameters, ``t``, ...) and
        the sympy object each stands for.
    functions
        Callable names; defaults to the mathematical whitelist `BASE_FUNCTIONS`.

    Examples
    --------
    >>> from smc_design.core.names import symbol
    >>> ctx = ExpressionContext({"x": symbol("x")})
    >>> parse_expression("2*sin(x)", "dynamics[0]", ctx)
    2*sin(x)
    """

    names: Mapping[str, sympy.Expr]
    functions: Mapping[str, FunctionSpec] = field(default_factory=lambda: dict(BASE_FUNCTIONS))

    def with_names(self, extra: Mapping[str, sympy.Expr]) -> ExpressionContext:
        """A copy that also knows ``extra``."""
        return ExpressionContext({**self.names, **extra}, self.functions)

    def with_functions(self, extra: Mapping[str, FunctionSpec]) -> ExpressionContext:
        """A copy that may also call ``extra``."""
        return ExpressionContext(self.names, {**self.functions, **extra})


_COMPARISONS = {ast.Gt: 1, ast.GtE: 1, ast.Lt: -1, ast.LtE: -1}


def parse_condition(source: object, field: str, context: ExpressionContext) -> sympy.Expr:
    """A condition ``a > b`` (or ``<``, ``>=``, ``<=``) as the expression g that is > 0
    exactly where it holds: a - b or b - a for a strict one; for ``>=`` and ``<=``, 1 where
    a - b (or b - a) is >= 0 and -1 elsewhere, so that equality holds too. Each side goes
    through `parse_expression`.

    Examples
    --------
    >>> from smc_design.core.names import symbol
    >>> ctx = ExpressionContext({"x": symbol("x")})
    >>> parse_condition("abs(x) > 0.5", "fail_when", ctx)
    Abs(x) - 0.5
    >>> parse_condition("x < -1", "fail_when", ctx)
    -x - 1
    >>> parse_condition("x >= 0.5", "fail_when", ctx)
    Piecewise((1, x - 0.5 >= 0), (-1, True))
    """
    if not isinstance(source, str):
        raise DesignError(field, 'expected a condition such as "abs(e1) > 0.5" (a string)')
    if len(source) > MAX_LENGTH:
        raise DesignError(field, f"longer than {MAX_LENGTH} characters")
    try:
        tree = ast.parse(source.strip(), mode="eval").body
    except SyntaxError:
        raise DesignError(field, f"not a condition: {source[:60]!r}") from None
    except (RecursionError, MemoryError, ValueError):  # as parse_expression: 3900 minus signs
        raise DesignError(field, "condition nested too deeply") from None
    if not (
        isinstance(tree, ast.Compare) and len(tree.ops) == 1 and type(tree.ops[0]) in _COMPARISONS
    ):
        raise DesignError(
            field, "expected one comparison, a > b, a < b, a >= b or a <= b (e.g. abs(e1) > 0.5)"
        )
    text = source.strip()
    left = ast.get_source_segment(text, tree.left)
    right = ast.get_source_segment(text, tree.comparators[0])
    a = parse_expression(left, field, context)
    b = parse_expression(right, field, context)
    operator = type(tree.ops[0])
    g = a - b if _COMPARISONS[operator] > 0 else b - a
    if operator in (ast.GtE, ast.LtE):
        return sympy.Piecewise((1, sympy.GreaterThan(g, 0)), (-1, True))
    return g


def parse_expression(source: object, field: str, context: ExpressionContext) -> sympy.Expr:
    """Translate one design expression into sympy without executing it.

    Parameters
    ----------
    source
        The expression text (a TOML string), or a plain int/float.
    field
        Where it came from, for error messages (``surfaces[0].expr``).
    context
        The names and functions it may use.

    Returns
    -------
    sympy.Expr

    Raises
    ------
    DesignError
        On a syntax error, an unknown name, a forbidden construct or a non-finite value.

    Examples
    --------
    >>> from smc_design.core.names import symbol
    >>> ctx = ExpressionContext({"y_e": symbol("y_e"), "v_r": symbol("v_r")})
    >>> parse_expression("atan(v_r*y_e)", "surfaces[1].expr", ctx)
    atan(v_r*y_e)
    >>> parse_expression("__import__('os').system('ls')", "surfaces[1].expr", ctx)
    Traceback (most recent call last):
    ...
    smc_design.DesignError: surfaces[1].expr: attribute access not allowed
    """
    if isinstance(source, bool):
        raise DesignError(field, "expected an expression, got a boolean")
    if isinstance(source, (int, float)):
        source = repr(source)
    if not isinstance(source, str):
        raise DesignError(field, f"expected an expression (string), got {type(source).__name__}")
    if len(source) > MAX_LENGTH:
        raise DesignError(field, f"expression longer than {MAX_LENGTH} characters")
    if not source.strip():
        raise DesignError(field, "empty expression")
    foreign = next((c for c in source if ord(c) > 127), None)
    if foreign is not None:  # Python would read a fullwidth x as x (NFKC): refuse, not guess
        raise DesignError(
            field,
            f"character {foreign!r} (U+{ord(foreign):04X}) is not ASCII: expressions are written"
            " in ASCII",
        )
    if "#" in source:  # Python would read the rest as a comment and drop it silently
        raise DesignError(
            field,
            "'#' is not part of the expression language (a TOML comment goes after the"
            " closing quote)",
        )
    try:
        with warnings.catch_warnings():  # "invalid decimal literal" and the like: the parse
            warnings.simplefilter("ignore")  # itself decides, in one line
            text = source.strip()
            tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise DesignError(field, f"invalid expression ({exc.msg})") from None
    except (RecursionError, MemoryError, ValueError):
        raise DesignError(field, "expression nested too deeply") from None
    expr = _Translator(field, context, text).visit(tree.body, 0)
    if tree_depth(expr) > MAX_TREE_DEPTH:
        raise DesignError(
            field, f"expression nested more than {MAX_TREE_DEPTH} deep (as a formula tree)"
        )
    if expr.has(sympy.zoo, sympy.oo, -sympy.oo, sympy.nan):
        raise DesignError(field, "expression is not finite (division by zero?)")
    _check_constants(expr, field)
    return expr


def tree_depth(expr: sympy.Basic) -> int:
    """The depth of ``expr`` as a tree (a symbol or a number is 1).

    Examples
    --------
    >>> x = sympy.Symbol("x")
    >>> tree_depth(x), tree_depth(x + 1), tree_depth(sympy.sin(x + 1) * 2)
    (1, 2, 4)
    """
    return _longest_path(expr, lambda node: 1)


def symbolic_power_height(expr: sympy.Basic) -> int:
    """How many powers whose exponent is not a number are nested in one another in ``expr``
    (``x**y``: 1, ``x**(y**x)``: 2): the towers whose derivatives grow without bound.

    Examples
    --------
    >>> x, y = sympy.symbols("x y", positive=True)
    >>> symbolic_power_height(x**2 + y), symbolic_power_height(x ** (y**x) + x**y)
    (0, 2)
    """
    return _longest_path(expr, lambda node: int(node.is_Pow and not node.exp.is_number))


def _longest_path(expr: sympy.Basic, weight: Callable[[sympy.Basic], int]) -> int:
    """The largest sum of ``weight`` along a path from ``expr`` down to a leaf, found without
    recursion (a deep tree is what this guards against) and visiting a shared subexpression
    once."""
    found: dict[sympy.Basic, int] = {}
    stack: list[tuple[sympy.Basic, bool]] = [(expr, False)]
    while stack:
        node, below_done = stack.pop()
        if node in found:
            continue
        if below_done or not node.args:
            found[node] = weight(node) + max((found[a] for a in node.args), default=0)
        else:
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if a not in found)
    return found[expr]


def _check_constants(expr: sympy.Expr, field: str) -> None:
    """Every constant subexpression must be a real number that fits in a double."""
    if expr.is_number:
        shown = _shown_constant(expr)
        try:  # (wrap(1e308): its floor needs more digits than sympy's evaluation will take)
            not_real = expr.is_extended_real is False or expr.has(sympy.I)
            value = 0j if not_real else complex(expr)
        except (TypeError, ValueError, OverflowError, ArithmeticError, sympy.PrecisionExhausted):
            raise DesignError(field, f"constant {shown} cannot be evaluated") from None
        if not_real:
            raise DesignError(field, f"constant {shown} is not real")
        if not (math.isfinite(value.real) and abs(value.imag) <= 1e-12 * (1 + abs(value.real))):
            raise DesignError(field, f"constant {shown} is not a finite real number")
        return
    for arg in expr.args:
        _check_constants(arg, field)


def _real_number(number: sympy.Expr) -> bool:
    """Whether a numeric sympy expression is a real number (sqrt(-1), acos(2), log(-1) are
    not: float() of them raised TypeError)."""
    try:
        float(number)
    except (TypeError, ValueError, OverflowError, ArithmeticError):
        return False
    return True


def _shown_constant(expr: sympy.Expr) -> str:
    """A constant as a message shows it: sympy's text, short (sinh(1e300) evaluates to a
    Float whose formatting raised decimal.InvalidOperation)."""
    try:
        text = str(expr)
    except (ArithmeticError, ValueError):
        text = "the constant"
    return text if len(text) <= 60 else text[:57] + "..."


def _nonzero_literal(source: str, node: ast.Constant) -> bool:
    """Whether the literal of ``node`` in ``source`` writes a nonzero number (``1e-400``,
    which a double holds as 0)."""
    text = ast.get_source_segment(source, node) or ""
    return any(c in "123456789" for c in text.lower().split("e")[0])


class _Translator:
    def __init__(self, field: str, context: ExpressionContext, source: str = "") -> None:
        self.field = field
        self.context = context
        self.source = source
        self.calls = 0  # the calls open around the node being read (their nesting)
        self.signed_powers = 0  # the sig() and rsig() calls open around it
        self.total_calls = 0  # every call read so far

    def fail(self, message: str) -> DesignError:
        return DesignError(self.field, message)

    def visit(self, node: ast.AST, depth: int) -> sympy.Expr:
        if depth > MAX_DEPTH:
            raise self.fail("expression nested too deeply")
        handler = getattr(self, f"visit_{type(node).__name__}", None)
        if handler is None:
            word = _FORBIDDEN_WORDS.get(type(node), type(node).__name__)
            raise self.fail(f"{word} not allowed")
        return handler(node, depth + 1)

    def visit_Constant(self, node: ast.Constant, depth: int) -> sympy.Expr:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(f"literal {value!r} is not a number")
        if isinstance(value, int):
            if abs(value) > MAX_INTEGER:
                raise self.fail("integer literal too large")
            return sympy.Integer(value)
        if not math.isfinite(value):
            raise self.fail("number is not finite")
        if value == 0 and _nonzero_literal(self.source, node):
            raise self.fail("number is below a double's smallest (it would be 0)")
        return sympy.Float(value)

    def visit_Name(self, node: ast.Name, depth: int) -> sympy.Expr:
        name = node.id
        if name in self.context.names:
            return self.context.names[name]
        if name in _CONSTANTS:
            return _CONSTANTS[name]
        if name in self.context.functions:
            raise self.fail(f"function {name!r} used without arguments")
        if name.lower() in ("nan", "inf", "infinity"):  # TOML's nan and inf, written as text
            raise self.fail(f"{name} is not a finite number: an expression holds finite ones")
        known = ", ".join(sorted(self.context.names)) or "none"
        raise self.fail(f"unknown name {name!r} (known: {known})")

    def visit_UnaryOp(self, node: ast.UnaryOp, depth: int) -> sympy.Expr:
        operand = self.visit(node.operand, depth)
        if isinstance(node.op, ast.USub):
            return -operand
        if isinstance(node.op, ast.UAdd):
            return operand
        raise self.fail(f"operator {type(node.op).__name__} is not allowed")

    def visit_BinOp(self, node: ast.BinOp, depth: int) -> sympy.Expr:
        if isinstance(node.op, ast.BitXor):
            raise self.fail("'^' is not a power here; write '**'")
        left = self.visit(node.left, depth)
        right = self.visit(node.right, depth)
        op = node.op
        if isinstance(op, ast.Add):
            return left + right
        if isinstance(op, ast.Sub):
            return left - right
        if isinstance(op, ast.Mult):
            return self.product(left * right)
        if isinstance(op, ast.Div):
            if right.is_zero:
                raise self.fail("division by zero")
            return self.product(left / right)
        if isinstance(op, ast.Pow):
            return self.product(self.power(left, right))
        raise self.fail(f"operator {type(op).__name__} is not allowed")

    def product(self, expr: sympy.Expr) -> sympy.Expr:
        """``expr``, if it is not a product of more than `MAX_FACTORS` factors that are not
        numbers (sympy flattens (a*b)*(c*d), and a power of a product distributes)."""
        if expr.is_Mul:
            factors = sum(1 for f in expr.args if not f.is_number)
            if factors > MAX_FACTORS:
                raise self.fail(f"a product of more than {MAX_FACTORS} factors")
        return expr

    def power(self, base: sympy.Expr, exponent: sympy.Expr) -> sympy.Expr:
        if exponent.is_number and base.is_number:
            try:
                magnitude = abs(float(exponent)) * math.log10(max(abs(complex(base)), 1e-300))
            except (TypeError, ValueError, OverflowError):
                raise self.fail("power of numbers could not be evaluated") from None
            if abs(float(exponent)) > MAX_NUMERIC_EXPONENT or abs(magnitude) > 300:
                raise self.fail("numeric power out of range")
            if base.is_zero and exponent.is_negative:
                raise self.fail("division by zero")
        elif exponent.is_number and not _real_number(exponent):
            raise self.fail(f"the exponent {exponent} is not a real number")
        elif exponent.is_number and abs(float(exponent)) > MAX_NUMERIC_EXPONENT:
            raise self.fail("exponent out of range")
        elif not exponent.is_number:
            height = 1 + max(symbolic_power_height(base), symbolic_power_height(exponent))
            if height > MAX_SYMBOLIC_POWERS:
                raise self.fail(
                    "powers with a non-numeric exponent (x**y**z...) nested more than"
                    f" {MAX_SYMBOLIC_POWERS} deep"
                )
        return base**exponent

    def visit_Call(self, node: ast.Call, depth: int) -> sympy.Expr:
        if not isinstance(node.func, ast.Name):
            word = _FORBIDDEN_WORDS.get(type(node.func), "calling this")
            raise self.fail(f"{word} not allowed")
        name = node.func.id
        function = self.context.functions.get(name)
        if function is None:
            allowed = ", ".join(sorted(self.context.functions))
            raise self.fail(f"unknown function {name!r} (allowed: {allowed})")
        if node.keywords:
            raise self.fail(f"{name}() takes no keyword arguments")
        if len(node.args) not in function.arities:
            counts = " or ".join(str(n) for n in function.arities)
            raise self.fail(f"{name}() takes {counts} argument(s), got {len(node.args)}")
        self.calls += 1
        self.total_calls += 1
        signed = name in _SIGNED_POWERS
        self.signed_powers += signed
        if self.calls > MAX_CALL_DEPTH:
            raise self.fail(f"function calls nested more than {MAX_CALL_DEPTH} deep")
        if self.signed_powers > MAX_SIGNED_POWER_NESTING:
            raise self.fail(
                f"sig() and rsig() nested more than {MAX_SIGNED_POWER_NESTING} deep (each level"
                " doubles the terms of the law's derivatives)"
            )
        if self.total_calls > MAX_CALLS:
            raise self.fail(f"more than {MAX_CALLS} function calls in one expression")
        args = [self.visit(arg, depth) for arg in node.args]
        self.calls -= 1
        self.signed_powers -= signed
        try:
            return function.build(*args)
        except ValueError as exc:  # a builder's refusal (e.g. a missing smoothing constant)
            raise self.fail(str(exc)) from None


def tree_size(expressions: sympy.Basic | Iterable[sympy.Basic], limit: int) -> int:
    """Nodes of one expression tree or of several, counted only until past ``limit`` (the
    size checks ask whether a tree is too large, and a huge one is not walked whole).

    Examples
    --------
    >>> x = sympy.Symbol("x")
    >>> tree_size(x + 1, 100), tree_size([x + 1, x], 100), tree_size(x + 1, 1)
    (3, 4, 2)
    """
    if isinstance(expressions, sympy.Basic):
        expressions = [expressions]
    count = 0
    for expression in expressions:
        for _ in sympy.preorder_traversal(expression):
            count += 1
            if count > limit:
                return count
    return count
