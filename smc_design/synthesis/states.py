"""Controller states: every state the controller carries, whatever made it, is one
`ControllerState` with its rate and its origin (a row of `ORIGINS`). The derivation collects
them once; simulation integrates them, codegen steps them and ``simulation.csv`` records
them by the same list."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import sympy

__all__ = ["ORIGINS", "ControllerState", "Origin", "rates_of", "states_of"]


@dataclass(frozen=True)
class Origin:
    """A row of `ORIGINS`: what makes a controller state.

    Attributes
    ----------
    name
        The row's name (``ControllerState.origin``).
    in_surfaces
        Whether the surfaces may contain the state: its rate then enters sdot by the chain
        rule (an ``integral()``, an outer law's state), so the derivation needs it.
    meaning
        What the state is, in words.
    """

    name: str
    in_surfaces: bool
    meaning: str


ORIGINS: Mapping[str, Origin] = {
    row.name: row
    for row in (
        Origin("reaching", False, "a state of a reaching law (z of super-twisting)"),
        Origin("integral", True, "an integral() inside a surface"),
        Origin("controller", False, "a [controller] state of an explicit [law]"),
        Origin("outer", True, "a state of a cascade's outer law (outer_<name>)"),
        Origin("observer", False, "a state of an observer or differentiator ([[observers]])"),
    )
}
"""Origin name -> its row. A new kind of controller state is a row here and the code that
makes its states (an observer's: `smc_design.estimation.observers`)."""


@dataclass(frozen=True)
class ControllerState:
    """One state the controller carries: its ``name`` (a symbol of the law), its ``rate``
    (d/dt, a sympy expression) and its ``origin`` (a key of `ORIGINS`).

    Examples
    --------
    >>> from smc_design.core import symbol
    >>> z = ControllerState("z1", -2 * sympy.sign(symbol("s")), "reaching")
    >>> z.in_surfaces
    False
    """

    name: str
    rate: sympy.Expr
    origin: str

    def __post_init__(self) -> None:
        if self.origin not in ORIGINS:
            raise ValueError(f"unknown origin {self.origin!r} (one of: {', '.join(ORIGINS)})")

    @property
    def in_surfaces(self) -> bool:
        """Whether the surfaces may contain this state (see `Origin.in_surfaces`)."""
        return ORIGINS[self.origin].in_surfaces


def states_of(rates: Mapping[str, sympy.Expr], origin: str) -> tuple[ControllerState, ...]:
    """The states name -> rate of one origin, as `ControllerState` rows.

    Examples
    --------
    >>> [s.name for s in states_of({"i1": sympy.Integer(1)}, "integral")]
    ['i1']
    """
    return tuple(ControllerState(name, rate, origin) for name, rate in rates.items())


def rates_of(states: Iterable[ControllerState]) -> dict[str, sympy.Expr]:
    """name -> rate of ``states``, in their order."""
    return {s.name: s.rate for s in states}
