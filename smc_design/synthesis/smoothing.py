"""Smoothing functions that replace sign(s) in a reaching law, as rows of one table."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import sympy

from ..core.backends import SYMPY, Ops

__all__ = ["SMOOTHING_KINDS", "Smoothing", "SmoothingKind"]


@dataclass(frozen=True)
class SmoothingKind:
    """One row of the smoothing table.

    Attributes
    ----------
    name
        The design-file name (``[smoothing] kind``).
    needs_constant
        Whether ``[smoothing] epsilon`` is required.
    form
        ``form(s, c, ops)``: the function of ``s`` with constant ``c``, written with ``ops`` so
        that it exists for sympy and for CasADi.
    meaning
        What the constant is, for messages and documentation.
    """

    name: str
    needs_constant: bool
    form: Callable[[Any, Any, Ops], Any]
    meaning: str


# the forms are named functions, not lambdas, so that a design (which holds its row) pickles
def _sign(s: Any, c: Any, ops: Ops) -> Any:
    return ops.sign(s)


def _saturation(s: Any, c: Any, ops: Ops) -> Any:
    return ops.max(-1, ops.min(1, s / c))


def _sigmoid(s: Any, c: Any, ops: Ops) -> Any:
    return ops.tanh(c * s / 2)


def _tanh(s: Any, c: Any, ops: Ops) -> Any:
    return ops.tanh(c * s)


SMOOTHING_KINDS: Mapping[str, SmoothingKind] = {
    row.name: row
    for row in (
        SmoothingKind("sign", False, _sign, "none: the ideal switching"),
        SmoothingKind(
            "sat",
            True,
            _saturation,
            "boundary layer width delta: sat(s) = clip(s/delta, -1, 1)",
        ),
        # The paper's (1-exp(-eps s))/(1+exp(-eps s)) is exactly tanh(eps s/2); this form
        # cannot overflow, the printed one is NaN for eps*s < -709 in double.
        SmoothingKind(
            "sigmoid",
            True,
            _sigmoid,
            "slope eps: (1-exp(-eps s))/(1+exp(-eps s)) = tanh(eps s/2)",
        ),
        SmoothingKind("tanh", True, _tanh, "slope eta: tanh(eta s)"),
    )
}


@dataclass(frozen=True)
class Smoothing:
    """A configured smoothing function: a table row and its constant.

    Examples
    --------
    >>> import sympy
    >>> s = sympy.Symbol("s", real=True)
    >>> Smoothing(SMOOTHING_KINDS["sigmoid"], sympy.Symbol("epsilon", real=True))(s)
    tanh(epsilon*s/2)
    >>> Smoothing.ideal()(s)
    sign(s)
    """

    kind: SmoothingKind
    constant: sympy.Expr | None = None

    @classmethod
    def ideal(cls) -> Smoothing:
        """The sign function itself."""
        return cls(SMOOTHING_KINDS["sign"])

    def __call__(self, s: Any, ops: Ops = SYMPY, constant: Any = None) -> Any:
        """Apply the function to ``s`` with ``ops`` (sympy unless told otherwise)."""
        return self.kind.form(s, self.constant if constant is None else constant, ops)
