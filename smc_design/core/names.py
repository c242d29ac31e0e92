"""Which names a design may declare: valid C identifiers that collide with nothing.

Every declared name (states, inputs, references, parameters, the design name) ends up as a
sympy symbol, in JSON strings, and as a field of a generated C struct. A name is accepted only
if it is safe in the design language and in C. Names that sympy defines (``beta``, ``gamma``,
``E``, ``I``, ``S``, ...) are ordinary symbols here: nothing reads design text with sympy, and
a JSON expression is read back with the design's names as ``locals`` (`json_locals`).
"""

from __future__ import annotations

import keyword
import re
from collections.abc import Iterable

import sympy

from .errors import DesignError
from .expressions import BASE_FUNCTIONS

__all__ = [
    "C_KEYWORDS",
    "EXPRESSION_FUNCTIONS",
    "JSON_TEXT_NAMES",
    "RESERVED_NAMES",
    "check_identifier",
    "json_locals",
    "symbol",
]

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while".split()
)

# Object-like macros of the C headers the generated code includes, and the generated code's own
# type name: as struct fields they would be replaced by the preprocessor.
_C_MACROS = frozenset(
    "errno NULL NAN INFINITY HUGE_VAL HUGE_VALF HUGE_VALL EDOM ERANGE EOF true false bool "
    "real assert FLT_MAX DBL_MAX FLT_EPSILON DBL_EPSILON".split()
)

# Names with a meaning of their own inside design expressions.
RESERVED_NAMES = frozenset({"t", "pi", "sigmoid", "sat", "T_s"})  # T_s: the sample period
# The functions of the expression language (`smc_design.core.expressions`): a parameter of the
# same name would make "sin" and "sin(x)" mean two things.
EXPRESSION_FUNCTIONS = frozenset(BASE_FUNCTIONS) | {"sigmoid", "sat", "integral"}
# What the law's JSON text calls or what sympy's parser inserts when it reads it back
# (`json_locals`): a parameter named Abs, Max or Integer made the text unreadable.
JSON_TEXT_NAMES = frozenset(
    "Abs Max Min Piecewise Heaviside DiracDelta clip floor ceiling Mod Integer Float Rational"
    " Symbol Function".split()
)

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_SURFACE_NAME = re.compile(r"s[0-9]+\Z")
MAX_NAME_LENGTH = 63


def check_identifier(name: object, field: str) -> str:
    """Return ``name`` if it may be declared in a design, else raise `DesignError`.

    Parameters
    ----------
    name
        The candidate name, as read from the design file.
    field
        The field it came from, used in the error message.

    Returns
    -------
    str
        The validated name.

    Examples
    --------
    >>> check_identifier("alpha11", "parameters")
    'alpha11'
    >>> check_identifier("int", "parameters")
    Traceback (most recent call last):
    ...
    smc_design.DesignError: parameters: 'int' is a C keyword
    """
    if not isinstance(name, str):
        raise DesignError(field, f"expected a name (string), got {type(name).__name__}")
    if not _IDENTIFIER.match(name) or len(name) > MAX_NAME_LENGTH:
        shown = name if len(name) <= 40 else name[:40] + "..."
        raise DesignError(
            field,
            f"{shown!r} is not a valid C identifier (a letter, then letters, digits or '_',"
            f" at most {MAX_NAME_LENGTH} characters)",
        )
    if "__" in name or name.endswith("_"):
        raise DesignError(
            field,
            f"{name!r}: a name may not contain '__' or end in '_' (C and C++ reserve the first;"
            " the generated C appends '_' to member names)",
        )
    if name in C_KEYWORDS:
        raise DesignError(field, f"{name!r} is a C keyword")
    if name in _C_MACROS:
        raise DesignError(field, f"{name!r} is a C macro or type name of the generated code")
    if keyword.iskeyword(name) or keyword.issoftkeyword(name):
        raise DesignError(field, f"{name!r} is a Python keyword")
    if name in RESERVED_NAMES or _SURFACE_NAME.match(name) or name.endswith(("_dot", "_ddot")):
        raise DesignError(
            field, f"{name!r} is reserved (t, pi, s1, s2, ..., *_dot, *_ddot, sigmoid, sat, T_s)"
        )
    if name in EXPRESSION_FUNCTIONS:
        raise DesignError(field, f"{name!r} is a function of the expression language")
    if name in JSON_TEXT_NAMES:
        raise DesignError(
            field,
            f"{name!r} is a name of sympy's text of the law (a function or a number:"
            " Abs, Max, Min, Piecewise, Integer, Float, ...): the JSON law could not be read"
            " back",
        )
    return name


def json_locals(names: Iterable[str]) -> dict[str, sympy.Symbol]:
    """What ``sympy.sympify`` needs to read a JSON expression of a design back as the same
    symbols: its names (``law.state_names``, ``reference_names``, ``parameters``, ...) as real
    symbols, so that a gain called ``beta`` or ``E`` is not read as sympy's beta or e.

    Examples
    --------
    >>> sympy.sympify("beta*E", locals=json_locals(["beta", "E"])).free_symbols == {
    ...     symbol("beta"), symbol("E")}
    True
    """
    return {name: symbol(name) for name in names}


def symbol(name: str) -> sympy.Symbol:
    """The one sympy symbol used for ``name`` everywhere in the toolkit (real-valued).

    Examples
    --------
    >>> symbol("x_e") == symbol("x_e")
    True
    """
    return sympy.Symbol(name, real=True)
