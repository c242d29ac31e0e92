"""The C ABI's names and literals, shared by both backends (`package` prints the native law,
`casadi_backend` wraps CasADi's): struct members, macros, the CMake target, literals of a
precision, the refusals of ``_step`` and its one exit."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from smc_design.core import DesignError

from .precision import Precision

__all__ = [
    "C_NAME",
    "SIGNIFICANT_CHARACTERS",
    "Refusal",
    "c_member",
    "c_name",
    "check_significant",
    "cmake_target",
    "finite_or_fail",
    "literal",
    "macro_prefix",
    "nested",
]

C_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}\Z")  # a plain C identifier


SIGNIFICANT_CHARACTERS = 63
"""The initial characters of an identifier or macro name that C99 guarantees significant
(5.2.4.1); MISRA C:2012 rules 5.2, 5.4 and 5.5 want names distinct within them."""

_C_COMMENT_OR_STRING = re.compile(r'/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\\n])*"', re.DOTALL)
_C_IDENTIFIER = re.compile(r"\b[A-Za-z_][A-Za-z0-9_]*\b")


def check_significant(texts: Sequence[str], names: Mapping[str, str]) -> None:
    """Refuse generated C in which two identifiers agree in their first
    `SIGNIFICANT_CHARACTERS` characters (a compiler may take them as one), naming the
    longest design name both contain, from ``names`` (name -> its field).

    Examples
    --------
    >>> check_significant(["int a_step(void);"], {"a": "name"})
    >>> long = "e" * 62
    >>> check_significant([f"double v_{long}1_, v_{long}2_;"], {f"{long}1": "model.states"})
    ... # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: model.states: 'eeee...' (63 characters) is too long for the C: ...
    """
    seen: dict[str, str] = {}
    code = "\n".join(_C_COMMENT_OR_STRING.sub(" ", text) for text in texts)
    for identifier in sorted(set(_C_IDENTIFIER.findall(code))):
        head = identifier[:SIGNIFICANT_CHARACTERS]
        other = seen.setdefault(head, identifier)
        if other == identifier:
            continue
        # macros hold the names in upper case
        inside = [n for n in names if _holds(identifier, n) and _holds(other, n)] or [
            n for n in names if _holds(identifier, n) or _holds(other, n)
        ]
        culprit = max(inside, key=len, default="")
        field = names.get(culprit, "name")
        shown = culprit if len(culprit) <= 40 else culprit[:40] + "..."
        raise DesignError(
            field,
            f"{shown!r} ({len(culprit)} characters) is too long for the C: the generated"
            f" {_abridged(other)} and {_abridged(identifier)} agree in their first"
            f" {SIGNIFICANT_CHARACTERS} characters, which a C99 compiler may take as one name"
            " (MISRA C:2012 rules 5.2, 5.4): shorten it",
        )


def _holds(identifier: str, name: str) -> bool:
    return name in identifier or name.upper() in identifier


def _abridged(identifier: str) -> str:
    """A long identifier by its start and its end (where two that agree differ)."""
    return identifier if len(identifier) <= 40 else f"{identifier[:12]}...{identifier[-24:]}"


def literal(
    value: float, precision: Precision, field: str = "parameters", nonzero: bool = False
) -> str:
    """A C literal of ``value`` in the precision (``1.5F`` for float), always finite.

    A value below the type's smallest number is written as 0, or with ``nonzero`` (a gain,
    a period) refused naming ``field``: a gain of 1e-300 in float became 0.0F silently, and
    the check then compared no point.

    Examples
    --------
    >>> from codegen.precision import PRECISIONS
    >>> literal(2.0, PRECISIONS["float"]), literal(0.1, PRECISIONS["double"])
    ('2.0F', '0.1')
    >>> literal(1e-300, PRECISIONS["float"], "parameters.lam", nonzero=True)
    Traceback (most recent call last):
    ...
    smc_design.DesignError: parameters.lam: the value 1e-300 is below a float's smallest ...
    """
    if not math.isfinite(value):
        raise DesignError("parameters", f"{value!r} is not a finite number")
    precision.check_range(value, field, "the value")
    if nonzero and value and not precision.stored(value):
        raise DesignError(
            field,
            f"the value {value:g} is below a {precision.name}'s smallest number"
            f" ({precision.true_min:.2g}): it would be 0 in the C; generate the controller"
            " with --real double, or rescale",
        )
    value = precision.stored(value)
    # the shortest decimal of the value rounded once to the type: the compiler reads it back
    # to exactly that number (a double's digits were rounded again: 1 + 2^-24 became the
    # float above, not 1, round-half-even's)
    text = str(precision.numpy_dtype(value))
    if "e" not in text and "." not in text and "inf" not in text:
        text += ".0"
    return text + precision.literal_suffix


def c_name(name: str, field: str) -> str:
    """``name`` if it is a plain C identifier (defence in depth: the design core has already
    refused anything else), else `DesignError`."""
    if not isinstance(name, str) or not C_NAME.match(name):
        raise DesignError(field, f"{name!r} cannot appear in generated C")
    return name


def c_member(name: str, field: str) -> str:
    """The struct member of a parameter or controller state: its name and an underscore.

    A design name may be anything the schema accepts (``M_PI``, ``new``, ``complex``,
    ``linux``, ``FLT_MIN``, ...): a macro of a header the user's build includes, or a keyword
    of C11, C++ or GNU C, would break the header. No keyword and no macro of the C and C++
    standard headers ends in an underscore, and the schema refuses names with ``__`` or a
    final ``_``, so the member is safe without a list of what to avoid.

    Examples
    --------
    >>> c_member("M_PI", "parameters"), c_member("k1", "parameters")
    ('M_PI_', 'k1_')
    """
    return f"{c_name(name, field)}_"


def macro_prefix(name: str) -> str:
    """The prefix of the header's macros: ``SMC_`` and the design name in upper case.

    The design name alone would not do: a design ``X`` (or ``x``) defined ``X_OK``, which
    <unistd.h> defines too (as ``R_OK``, ``W_OK``, ``F_OK``; ``EX_OK`` in <sysexits.h>), and
    ``CONFIG_H`` is the include guard of many a project's own header. No C, C++ or POSIX
    header defines a name that starts with ``SMC_``.

    Examples
    --------
    >>> macro_prefix("X"), macro_prefix("paper_nsmc")
    ('SMC_X', 'SMC_PAPER_NSMC')
    """
    return f"SMC_{c_name(name, 'name').upper()}"


def cmake_target(name: str) -> str:
    """The CMake library target of a package: ``smc_<name>`` (also ``smc::<name>``).

    The design name alone would not do: CMake reserves ``all``, ``clean``, ``help``,
    ``install``, ``test``, ``package`` ..., and a target named ``m``, ``pthread`` or
    ``math`` would stand for the library of that name in the parent project's links.

    Examples
    --------
    >>> cmake_target("all")
    'smc_all'
    """
    return f"smc_{c_name(name, 'name')}"


@dataclass(frozen=True)
class Refusal:
    """A check inside ``_step``: where ``condition`` (C) holds, the step is refused with the
    return code ``code`` (``"ERR_SINGULAR"``: the macro without its prefix)."""

    condition: str
    code: str


def finite_or_fail(values: list[str]) -> list[Refusal]:
    """The refusal (ERR_NONFINITE_OUTPUT) unless every C expression of ``values`` is finite:
    the advanced controller states, c + dt * rate, each computed from the old state. With c
    and dt finite (and dt > 0) it is finite exactly when its rate is and the step does not
    overflow: checking the rates alone let dt = 1e308 make a state infinite.

    Examples
    --------
    >>> finite_or_fail(["next_0", "next_1"])
    [Refusal(condition='!isfinite(next_0) || !isfinite(next_1)', code='ERR_NONFINITE_OUTPUT')]
    """
    if not values:
        return []
    test = " || ".join(f"!isfinite({v})" for v in values)
    return [Refusal(test, "ERR_NONFINITE_OUTPUT")]


def nested(statements: Sequence[str | Refusal], upper: str, indent: str = "    ") -> list[str]:
    """C lines of ``statements`` in which each `Refusal` sets ``code`` and the statements after
    it run only where it does not hold: ``_step`` has one exit (MISRA C:2012 rule 15.5).

    Examples
    --------
    >>> print("\\n".join(nested(["a = 1;", Refusal("a > 2", "ERR_SINGULAR"), "b = a;"], "SMC_X")))
    a = 1;
    if (a > 2) {
        code = SMC_X_ERR_SINGULAR;
    } else {
        b = a;
    }
    """
    lines: list[str] = []
    depth = 0
    for position, statement in enumerate(statements):
        pad = indent * depth
        if not isinstance(statement, Refusal):
            lines.append(pad + statement)
            continue
        lines += [
            f"{pad}if ({statement.condition}) {{",
            f"{pad}{indent}code = {upper}_{statement.code};",
        ]
        if position == len(statements) - 1:
            lines.append(f"{pad}}}")
        else:
            lines.append(f"{pad}}} else {{")
            depth += 1
    lines += [indent * level + "}" for level in reversed(range(depth))]
    return lines
