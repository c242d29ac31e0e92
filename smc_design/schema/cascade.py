"""Cascade designs: an outer kinematic law whose commands the inner surfaces track.

A design with an ``[outer]`` table puts another design's law (the outer layer: the paper's NSMC
or BSMC on the unicycle, say) in front of its own model (the torque-level ``diff_drive``). The
outer law's inputs become names ``<input>_c`` (``v_c``, ``omega_c``) that the inner surfaces
use, for example ``s1 = v_c - v``. They are the outer law's expressions themselves, so the
derivation differentiates them along the inner closed loop with the same exact chain rule as
any surface (their partial derivatives, no numerical differentiation), the outer law's own
states (a super-twisting ``z``) become controller states of the cascade (``outer_z1``), and
one generated C step computes both layers.

The outer design's parameters join the cascade's (a value in the cascade's ``[parameters]``
replaces the outer one: gains retuned for the robot); its scenario, plant, metrics and tuning
are not used.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sympy

from ..core.errors import DesignError
from ..core.names import symbol
from .sources import BUILTIN_DESIGNS, DesignSource

if TYPE_CHECKING:
    from ..models import ErrorModel
    from ..synthesis.law import ControlLaw
    from .design import Design

__all__ = ["OUTER_STATE_PREFIX", "Outer", "command_name", "load_outer", "outer_design_file"]

OUTER_STATE_PREFIX = "outer_"
_OUTER_KEYS = {"design", "limits"}


def command_name(outer_input: str) -> str:
    """The name the inner surfaces use for an outer law's input.

    Examples
    --------
    >>> command_name("omega")
    'omega_c'
    """
    return f"{outer_input}_c"


@dataclass(frozen=True, eq=False)
class Outer:
    """The outer layer of a cascade.

    Attributes
    ----------
    design
        The outer design as loaded (``paper_nsmc``, or a unicycle design file).
    law
        Its derived (or explicit) law.
    commands
        ``"v_c"`` -> the outer law's expression for v, in the signals of the inner model and
        the renamed outer states, clipped to ``[outer] limits``; in the outer law's input
        order.
    limits
        Outer input name -> (low, high): the robot's speed range the commands are kept in.
    states
        The outer law's controller states, renamed ``outer_<name>``: name -> d/dt.
    """

    design: Design
    law: ControlLaw
    commands: dict[str, sympy.Expr]
    states: dict[str, sympy.Expr]
    limits: dict[str, tuple[float, float]]

    @property
    def command_symbols(self) -> dict[str, sympy.Symbol]:
        """``"v_c"`` -> the placeholder symbol the inner surfaces are parsed with."""
        return {name: symbol(name) for name in self.commands}

    @property
    def uses_reference_rates(self) -> bool:
        """Whether the outer law reads a reference's rate (then the inner law needs its
        second derivative)."""
        rates = set(self.law.model.reference_rates)
        expressions = (*self.commands.values(), *self.states.values())
        return any(e.free_symbols & rates for e in expressions)


def load_outer(
    table: Mapping[str, Any],
    model: ErrorModel,
    origin: DesignSource,
    outer_model: str | None,
    load: Callable[..., Design],
) -> Outer:
    """The ``[outer]`` table: load the outer design and check it fits ``model``.

    Parameters
    ----------
    table
        ``{"design": "<built-in name or path>"}``; a relative path is read from the folder of
        the cascade's own file.
    model
        The inner (cascade's) model.
    origin
        Where the cascade came from (`DesignSource`: a built-in, a file or a mapping); a
        relative outer path is read from its folder.
    outer_model
        The model an outer design must have for this inner model (``"unicycle"`` for
        ``diff_drive``); ``None``: the model takes no outer layer.
    load
        The design loader, ``load(source, field, allow_outer=False) -> Design`` (the schema
        is recursive: the design module passes its own loader in).

    Raises
    ------
    DesignError
        Naming ``outer.design`` (and the outer file's own field) when the outer design is
        invalid, is itself a cascade, is not a design of ``outer_model``, or its law is not
        differentiable.
    """
    if outer_model is None:
        raise DesignError("outer", f"the {model.name} model takes no outer layer (diff_drive does)")
    unknown = set(table) - _OUTER_KEYS
    if unknown:
        raise DesignError(f"outer.{sorted(unknown)[0]}", "unknown key (allowed: design, limits)")
    source = table.get("design")
    if not isinstance(source, str) or not source:
        raise DesignError("outer.design", "expected a built-in design name or a path")
    design = load(_resolve(source, origin), "outer.design", allow_outer=False)
    if design.model.name != outer_model:
        raise DesignError(
            "outer.design",
            f"{source} is not a {outer_model} design (its model is {design.model.name}): the"
            f" {model.name} model's outer law is a {outer_model} law",
        )
    if design.discretization != "explicit":
        raise DesignError(
            "outer.design",
            f"{source} is discretized implicitly (its law needs T_s): an outer law must be"
            " continuous in time",
        )
    law = design.derive()
    _require_continuous(law, source)
    renamed = {symbol(n): symbol(OUTER_STATE_PREFIX + n) for n in law.controller_states}
    limits = _limits(table.get("limits"), list(law.inputs))
    commands = {
        command_name(u): _clipped(e.xreplace(renamed), limits.get(u)) for u, e in law.inputs.items()
    }
    states = {OUTER_STATE_PREFIX + n: e.xreplace(renamed) for n, e in law.controller_states.items()}
    return Outer(design, law, commands, states, limits)


def _limits(raw: Any, inputs: list[str]) -> dict[str, tuple[float, float]]:
    """``[outer] limits = { v = [low, high] }``: the commands are clipped to the robot's
    speeds (min/max: Lipschitz, so the inner surfaces can still differentiate them)."""
    from ..core.numbers import named_intervals

    if raw is None:
        return {}
    return named_intervals(raw, inputs, "outer.limits", "an input of the outer law")


def _clipped(command: sympy.Expr, limits: tuple[float, float] | None) -> sympy.Expr:
    if limits is None:
        return command
    low, high = (sympy.Float(v) for v in limits)
    return sympy.Min(sympy.Max(command, low), high)


def outer_design_file(document: Mapping[str, Any], origin: DesignSource) -> Path | None:
    """The file that a relative ``[outer] design`` path of ``document`` names, as an absolute
    path (read from the folder of ``origin``, the design's own file), or ``None`` for a
    built-in name, an absolute path, or a design not read from a file. A copy of the design
    written elsewhere (a tuned file, a worst case) must name this file, not the relative path.
    """
    outer = document.get("outer")
    source = outer.get("design") if isinstance(outer, Mapping) else None
    if not isinstance(source, str) or origin.folder is None:
        return None
    if os.path.isabs(source) or source in BUILTIN_DESIGNS:
        return None
    # (a design named from the working folder, "jackal.toml", has the folder "."; its
    # resolved name was the relative path itself, taken for absolute: copies lost the outer)
    return Path(_resolve(source, origin)).resolve()


def _resolve(source: str, origin: DesignSource) -> str:
    if source in BUILTIN_DESIGNS or os.path.isabs(source):
        return source
    if origin.folder is None:  # a table given from Python: the working folder's
        return source
    # relative to the design file's own folder, as documented: a file of that name in the
    # working folder was read in its place where none stood beside the design
    return str(origin.folder / source)


def _require_continuous(law: ControlLaw, source: str) -> None:
    """The inner law differentiates the outer one: a jump (sign(s) without a vanishing factor,
    as in sig(s, p) = |s|^p sign(s)) would have an impulse for a derivative."""
    for name, expression in law.inputs.items():
        for jump in expression.atoms(sympy.sign):
            if not _vanishes_with(expression, jump):
                raise DesignError(
                    "outer.design",
                    f"the outer law {source} is discontinuous ({name} uses {jump}): the inner"
                    " surfaces differentiate it; give the outer design a continuous smoothing"
                    " (sat, tanh or sigmoid)",
                )


def _vanishes_with(expression: sympy.Expr, jump: sympy.sign) -> bool:
    """True when every occurrence of ``jump`` = sign(a) multiplies |a|^p with p > 0 (the
    product is continuous where a = 0)."""
    magnitude = sympy.Abs(jump.args[0])

    def continuous_product(node: sympy.Expr) -> bool:
        return (
            isinstance(node, sympy.Mul)
            and jump in node.args
            and any(f.is_Pow and f.base == magnitude and f.exp.is_positive for f in node.args)
        )

    kept = expression.replace(continuous_product, lambda node: node.xreplace({jump: 1}))
    return jump not in kept.atoms(sympy.sign)
