"""The language and the numbers every layer uses: errors (`errors`), identifiers (`names`),
finite numbers and intervals (`numbers`), the safe expression language (`expressions`), angles
on the circle (`angles`), the sympy and CasADi backends (`backends`), the integrator
tableaux (`integrators`) and the external tools with their time limits (`tools`). Nothing
here imports another part of the toolkit.
"""

from __future__ import annotations

from .angles import wrap
from .backends import CASADI, COMPARISONS, SYMPY, Ops, sympy_to_casadi, translate_node
from .errors import (
    CheckFailedError,
    DesignError,
    Terminated,
    ToolchainError,
    caller_stacklevel,
    forget_signals,
    note_signal,
    raise_if_signalled,
    reject_unknown_keys,
    signalled,
)
from .expressions import (
    BASE_FUNCTIONS,
    ExpressionContext,
    FunctionSpec,
    parse_expression,
    sig,
    tree_size,
)
from .integrators import METHODS, Adaptive, ExplicitRungeKutta, Method
from .names import (
    C_KEYWORDS,
    EXPRESSION_FUNCTIONS,
    RESERVED_NAMES,
    check_identifier,
    json_locals,
    symbol,
)
from .numbers import (
    finite_interval,
    finite_number,
    is_real,
    named_intervals,
    sampling_range,
    whole_number,
)
from .tools import TIMEOUTS as TOOL_TIMEOUTS
from .tools import die_with_parent
from .tools import run as run_tool
from .tools import timeout_for as tool_timeout

__all__ = [
    "BASE_FUNCTIONS",
    "CASADI",
    "COMPARISONS",
    "C_KEYWORDS",
    "EXPRESSION_FUNCTIONS",
    "METHODS",
    "RESERVED_NAMES",
    "SYMPY",
    "TOOL_TIMEOUTS",
    "Adaptive",
    "CheckFailedError",
    "DesignError",
    "ExplicitRungeKutta",
    "ExpressionContext",
    "FunctionSpec",
    "Method",
    "Ops",
    "Terminated",
    "ToolchainError",
    "caller_stacklevel",
    "check_identifier",
    "die_with_parent",
    "finite_interval",
    "finite_number",
    "forget_signals",
    "is_real",
    "json_locals",
    "named_intervals",
    "note_signal",
    "parse_expression",
    "raise_if_signalled",
    "reject_unknown_keys",
    "run_tool",
    "sampling_range",
    "sig",
    "signalled",
    "symbol",
    "sympy_to_casadi",
    "tool_timeout",
    "translate_node",
    "tree_size",
    "whole_number",
    "wrap",
]
