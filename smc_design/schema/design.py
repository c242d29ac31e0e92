"""Design files: the TOML schema of docs/schema.md, validated field by field."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy

from ..core.backends import SYMPY
from ..core.errors import DesignError, caller_stacklevel, reject_unknown_keys
from ..core.expressions import ExpressionContext, FunctionSpec, parse_expression
from ..core.names import check_identifier, symbol
from ..core.numbers import finite_number, named_intervals, sampling_range
from ..estimation.output_feedback import with_observers
from ..models import BUILTIN_MODELS, BuiltinModel, ErrorModel, custom_model
from ..models.plants import Plant, Tracking
from ..synthesis.derivation import DerivationProblem, derive
from ..synthesis.law import ControlLaw
from ..synthesis.reaching import (
    LAW_DISCRETIZATIONS,
    REACHING_LAWS,
    KeySpec,
    ReachingLaw,
    estimate_state_names,
)
from ..synthesis.smoothing import SMOOTHING_KINDS, Smoothing
from ..synthesis.states import states_of
from .cascade import Outer, load_outer, outer_design_file
from .measurements import Sensing, parse_sensing
from .scenario import TIME, Scenario, parse_scenario
from .sources import BUILTIN_DESIGNS, DesignSource, builtin_designs, read_source
from .tuning_table import check_tuning_table
from .uncertainty import Uncertainty, parse_uncertainty

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "BUILTIN_DESIGNS",
    "Design",
    "GainConditionWarning",
    "Surface",
    "as_design",
    "builtin_designs",
    "load_design",
]


class GainConditionWarning(UserWarning):
    """The gains of a reaching law do not meet a condition its guarantee needs (for example a
    super-twisting law against its stated perturbation bound ``L``); the design still loads."""


_TOP_KEYS = {
    "name",
    "description",
    "model",
    "parameters",
    "smoothing",
    "surfaces",
    "law",
    "controller",
    "scenario",
    "tuning",
    "plant",
    "metrics",
    "outer",
    "uncertainty",
    "codegen",
    "measurements",
    "observers",
}
_FRACTION = re.compile(r"\s*([+-]?\d{1,12})\s*/\s*([+-]?\d{1,12})\s*\Z")


@dataclass(frozen=True)
class Surface:
    """A sliding surface and its reaching law (``None`` for a surface of an explicit law that
    gives none: it is shown and simulated, the reaching analysis does not apply)."""

    expr: sympy.Expr
    reaching: ReachingLaw | None


@dataclass(frozen=True, eq=False, kw_only=True)
class Design:
    """A validated design file.

    Attributes
    ----------
    name
        The design name (a C identifier: prefix of the generated C symbols).
    description
        Free text.
    model
        The error model.
    parameters
        Parameter name -> value, in file order.
    smoothing
        Replaces sign(s) in the reaching laws.
    surfaces
        One `Surface` per input (possibly none when an explicit law is given).
    explicit_law
        Input name -> expression of an explicit ``[law]``, or ``None`` to derive the law.
    controller_states
        ``[controller] states``: internal states of an explicit law, name -> d/dt.
    scenario
        The validated ``[scenario]``, or ``None`` when the design has none.
    tuning
        The ``[tuning]`` table as read.
    source
        Where the design came from (a path or ``builtin:<name>``).
    document
        The whole TOML document as parsed.
    plant
        The simulated plant: the model's own, with the ``[plant]`` table's changes (other
        parameter values, other rates) applied.
    tracking
        What the metrics call the tracking error (``[metrics]``, or the plant's default).
    integrals
        The controller states that ``integral(...)`` in the surfaces introduced: name ->
        integrand (``integral1`` = the first, in surface order).
    discretization
        ``[controller] discretization``: ``"explicit"``, ``"implicit"`` or
        ``"implicit_estimate"`` (`LAW_DISCRETIZATIONS`).
    outer
        The outer layer of a cascade (``[outer]``, `smc_design.schema.cascade.Outer`), or ``None``.
    uncertainty
        What a robustness study varies (``[uncertainty]``,
        `smc_design.schema.uncertainty.Uncertainty`), or ``None``.
    codegen_ranges
        ``[codegen] ranges``: where the generated C is used and verified, name -> (low,
        high); the derived law carries them as `ControlLaw.operating_ranges`.
    sensing
        ``[measurements]`` and ``[[observers]]`` (`smc_design.schema.measurements.Sensing`):
        the law then runs on measurements and estimates; ``None`` for state feedback.

    Examples
    --------
    >>> d = load_design("paper_bsmc")
    >>> d.name, [str(s.expr) for s in d.surfaces]
    ('paper_bsmc', ['x_e', 'theta_e + atan(v_r*y_e)'])
    """

    name: str
    description: str
    model: ErrorModel
    parameters: dict[str, float]
    smoothing: Smoothing
    surfaces: tuple[Surface, ...]
    explicit_law: dict[str, sympy.Expr] | None
    controller_states: dict[str, sympy.Expr]
    scenario: Scenario | None
    tuning: dict[str, Any]
    source: DesignSource
    document: dict[str, Any] = field(repr=False)
    plant: Plant = field(repr=False)
    tracking: Tracking = field(repr=False)
    integrals: dict[str, sympy.Expr] = field(default_factory=dict)
    discretization: str = "explicit"
    outer: Outer | None = None
    uncertainty: Uncertainty | None = None
    codegen_ranges: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    sensing: Sensing | None = None
    _cache: dict[str, ControlLaw] = field(default_factory=dict, repr=False, init=False)

    def derivation_problem(self) -> DerivationProblem:
        """What the derivation of this design needs; its states are the design's own
        (``[controller]``, the outer law's, ``integral()``), in that order."""
        states = (
            *states_of(self.controller_states, "controller"),
            *states_of(self.outer.states if self.outer else {}, "outer"),
            *states_of(self.integrals, "integral"),
        )
        return DerivationProblem(
            name=self.name,
            model=self.model,
            parameters=self.parameters,
            surfaces=tuple(s.expr for s in self.surfaces),
            reaching=tuple(s.reaching for s in self.surfaces),
            smoothing=self.smoothing,
            explicit=self.explicit_law,
            states=states,
            discretization=self.discretization,
            limits=dict(self.scenario.limits) if self.scenario and self._predicts() else {},
        )

    def _predicts(self) -> bool:
        """Whether the law predicts s with the actuator's limits (the estimate's update)."""
        return LAW_DISCRETIZATIONS[self.discretization].estimate

    def derive(self) -> ControlLaw:
        """The control law: derived exactly, or the explicit ``[law]`` (computed once).

        Examples
        --------
        >>> law = load_design("paper_bsmc").derive()
        >>> law.singular_when
        (v_r**2*y_e**2 + v_r*x_e + 1,)
        """
        if "law" not in self._cache:
            law = derive(self.derivation_problem())
            if self.outer is not None:
                law = dataclasses.replace(law, commands=dict(self.outer.commands))
            if self.codegen_ranges:
                law = dataclasses.replace(law, operating_ranges=dict(self.codegen_ranges))
            if self.sensing is not None:
                law = with_observers(law, self.sensing)
            self._cache["law"] = law
        return self._cache["law"]


def load_design(source: str | os.PathLike[str] | Mapping[str, Any]) -> Design:
    """Read and validate a design: a built-in name, a path to a TOML file, or a parsed table.

    Parameters
    ----------
    source
        ``"paper_nsmc"`` (a built-in, see `builtin_designs`), ``"my_design.toml"``, or a
        mapping with the TOML structure.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        With the offending field, for anything the schema does not allow.

    Examples
    --------
    >>> load_design("paper_nsmc").parameters["k1"]
    10.0
    >>> load_design({"name": "x"})
    Traceback (most recent call last):
    ...
    smc_design.DesignError: model: missing (a [model] table is required)
    """
    if isinstance(source, Mapping):
        return _build(_plain(source), DesignSource.mapping())
    if not isinstance(source, (str, os.PathLike)):
        raise DesignError(
            "design",
            f"expected a built-in name, a path or a table (a mapping), got {type(source).__name__}",
        )
    document, origin = _read_document(source)
    return _build(document, origin)


def _plain(value: Any) -> Any:
    """A table given from Python as TOML would give it: numpy numbers as Python numbers
    (np.int64(3), np.float32(0.5) were refused as 'expected a number'), numpy arrays and
    tuples as lists, tables as dicts; anything else as it is (the schema judges it)."""
    if isinstance(value, Mapping):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def as_design(design: Design | str | os.PathLike[str] | Mapping[str, Any]) -> Design:
    """``design`` itself if it is a `Design`, else `load_design` of it: what every entry point
    that takes "a design or where to load it from" does first.

    Examples
    --------
    >>> as_design("paper_nsmc") is as_design(as_design("paper_nsmc"))
    False
    >>> design = as_design("paper_nsmc")
    >>> as_design(design) is design
    True
    """
    return design if isinstance(design, Design) else load_design(design)


def load_design_document(
    source: str | os.PathLike[str], field: str, allow_outer: bool = True
) -> Design:
    """`load_design` for a design named inside another one (``[outer] design``): its errors
    are reported under ``field`` (``outer.design: paper_x.toml: surfaces[0].expr: ...``), and
    with ``allow_outer=False`` it may not be a cascade itself (no ``[outer]`` table)."""
    try:
        document, origin = _read_document(source)
        if not allow_outer and "outer" in document:
            raise DesignError("outer", "a cascade cannot be the outer layer of another one")
        return _build(document, origin)
    except DesignError as exc:
        shown = os.fspath(source)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        raise DesignError(field, f"{shown}: {exc}") from None


MAX_KEY_PARTS = 64
"""The most parts a dotted key or table header may have (``a.b.c`` has 3): tomllib takes
time and memory quadratic in them (a 120 kB line of 60,000 parts took 82 s and 21 GB)."""


def _key_part(name: str) -> str:
    """A bare or quoted key part. The bare word is matched whole and never given back (an
    atomic group: a lookahead then its backreference, for Python 3.10), and a match starts
    only at a word's start: otherwise a long word without a dot cost its length squared."""
    bare = rf"(?=(?P<{name}>[A-Za-z0-9_-]+))(?P={name})"
    return rf"""(?:{bare}|"[^"\n]*"|'[^'\n]*')"""


_DOTTED = re.compile(
    rf"(?<![A-Za-z0-9_-]){_key_part('first')}(?:[ \t]*\.[ \t]*{_key_part('next')})+"
)


def _refuse_long_dotted_keys(text: str, origin: DesignSource) -> None:
    """Refuse, before the TOML parser sees it, a dotted key (bare or quoted parts, in a
    table, a header or an inline table) of more than `MAX_KEY_PARTS` parts; one pass over
    the text (a sentence of as many dotted words is refused too: no design has one)."""
    for chain in _DOTTED.finditer(text):
        parts = chain.group().count(".") + 1
        if parts > MAX_KEY_PARTS:
            line = text.count("\n", 0, chain.start()) + 1
            raise DesignError(
                "design",
                f"{origin}: line {line}: a dotted key of {parts} parts (at most {MAX_KEY_PARTS})",
            )


def _read_document(source: str | os.PathLike[str]) -> tuple[dict[str, Any], DesignSource]:
    text, origin = read_source(source)
    _refuse_long_dotted_keys(text, origin)
    try:
        return tomllib.loads(text), origin
    except tomllib.TOMLDecodeError as exc:
        raise DesignError("design", f"{origin}: invalid TOML ({exc})") from None
    except RecursionError:
        raise DesignError("design", f"{origin}: invalid TOML (nested too deeply)") from None
    except ValueError:  # tomllib converts integers with int(), which refuses 4301+ digits
        raise DesignError("design", f"{origin}: {_long_integer(text)}") from None


_DIGITS = re.compile(r"[0-9][0-9_]*")


def _long_integer(text: str) -> str:
    """Where ``text`` holds an integer of more digits than Python converts
    (`sys.get_int_max_str_digits`, 4300 by default), as a message naming its line and key.

    Examples
    --------
    >>> _long_integer("name = 'x'\\nk1 = " + "9" * 5000)  # doctest: +ELLIPSIS
    'line 2 (k1 = 99999999...): an integer of 5000 digits: at most 4300 (and beyond 309...'
    """
    limit = getattr(sys, "get_int_max_str_digits", lambda: 0)() or 4300
    for number, line in enumerate(text.splitlines(), 1):
        for match in _DIGITS.finditer(line):
            digits = len(match.group().replace("_", ""))
            if digits > limit:
                key = line[: match.start()].strip().rstrip("=").strip()[:40]
                return (
                    f"line {number} ({key} = {match.group()[:8]}...): an integer of {digits}"
                    f" digits: at most {limit} (and beyond 309 it is not a finite number)"
                )
    return "invalid TOML (a number that cannot be read)"


def _table(document: Mapping[str, Any], key: str, required: bool = False) -> dict[str, Any]:
    value = document.get(key)
    if value is None:
        if required:
            raise DesignError(key, f"missing (a [{key}] table is required)")
        return {}
    if not isinstance(value, Mapping):
        raise DesignError(key, f"expected a table, got {type(value).__name__}")
    return dict(value)


def _build(document: dict[str, Any], origin: DesignSource) -> Design:
    reject_unknown_keys(document, _TOP_KEYS, "")
    name = check_identifier(document.get("name"), "name") if "name" in document else None
    if name is None:
        raise DesignError("name", "missing (the design needs a name: a C identifier)")
    description = document.get("description", "")
    if not isinstance(description, str):
        raise DesignError("description", "expected a string")

    model_table = _table(document, "model", required=True)
    seen: dict[str, str] = {}
    parameters, parameter_symbols = _parameters(_table(document, "parameters"))
    model, row = _model(model_table, parameters, parameter_symbols, seen)
    outer = None
    if "outer" in document:
        outer_model = None if row is None else row.outer
        outer = load_outer(
            _table(document, "outer"), model, origin, outer_model, load_design_document
        )
        own = set(parameters)
        parameters, parameter_symbols = _with_outer_parameters(outer, parameters, model)
        model = _cascade_model(model, outer, seen)
    else:
        own = set(parameters)
    for pname in parameters:
        if pname in seen:
            if pname not in own:  # the outer design's parameter, not this file's
                raise DesignError(
                    "outer.design",
                    f"its parameter {pname!r} is also a name of this design (declared in"
                    f" {seen[pname]}): rename it in the outer design",
                )
            raise DesignError(
                f"parameters.{pname}", f"{pname!r} is already declared in {seen[pname]}"
            )

    if "observers" in document and "measurements" not in document:
        raise DesignError("observers", "observers need [measurements] outputs to read")
    sensing = None
    if "measurements" in document:
        sensing = parse_sensing(
            _table(document, "measurements"), document.get("observers"), model, parameters, seen
        )
    smoothing = _smoothing(_table(document, "smoothing"), parameters)
    signal_context = ExpressionContext({**model.signal_symbols(), **parameter_symbols})
    if sensing is not None:
        signal_context = signal_context.with_names(_observer_names(sensing))
    integrals: dict[str, sympy.Expr] = {}
    surface_context = ExpressionContext(
        {**{s.name: s for s in (*model.states, *model.references)}, **parameter_symbols, "t": TIME}
    ).with_functions({"integral": _integral_function(integrals, model, seen, parameters)})
    if outer is not None:
        surface_context = surface_context.with_names(outer.command_symbols)
    law_table = _table(document, "law") if "law" in document else None
    surfaces = _surfaces(
        document.get("surfaces"), model, surface_context, parameters, explicit=law_table is not None
    )
    if outer is not None:
        surfaces = _track_outer_commands(surfaces, outer)
    _check_derivation_size(surfaces, model)
    controller_names = _controller_names(
        _table(document, "controller"), law_table, seen, parameters
    )
    discretization = _discretization(
        _table(document, "controller"), surfaces, smoothing, law_table is not None
    )
    _check_generated_names(surfaces, integrals, seen, parameters, discretization)
    explicit, controller_states = None, {}
    if law_table is not None:
        law_context = _law_context(
            signal_context, model, surfaces, smoothing, controller_names, parameters
        )
        # a custom model's explicit law may read the references' second derivatives
        accelerations = model.with_reference_accelerations().reference_accelerations
        if row is None and not model.reference_accelerations:
            law_context = law_context.with_names({a.name: a for a in accelerations})
        explicit = _explicit_law(law_table, model, law_context)
        controller_states = {
            name: parse_expression(text, f"controller.states.{name}", law_context)
            for name, text in controller_names.items()
        }
        read = set().union(
            *(e.free_symbols for e in (*explicit.values(), *controller_states.values()))
        )
        if row is None and read & set(accelerations) and not model.reference_accelerations:
            model = model.with_reference_accelerations()
        for state, rate in controller_states.items():
            used = sorted(s.name for s in rate.free_symbols & set(model.inputs))
            if used:
                raise DesignError(
                    f"controller.states.{state}",
                    f"uses the input {used[0]}: a state's rate may use the states, references,"
                    " parameters, surfaces and other controller states, not the commands",
                )

    scenario = (
        parse_scenario(_table(document, "scenario"), model) if "scenario" in document else None
    )
    plant = _plant(_table(document, "plant"), model, parameter_symbols, seen)
    if scenario is not None and row is not None and row.check_scenario is not None:
        row.check_scenario(model, parameters, scenario)
    tuning = check_tuning_table(_table(document, "tuning"), parameters, plant, model.constraints)
    tracking = _tracking(_table(document, "metrics"), model)
    uncertainty = None
    if "uncertainty" in document:
        uncertainty = parse_uncertainty(
            _table(document, "uncertainty"),
            plant,
            parameters,
            list(sensing.outputs) if sensing else model.state_names,
            scenario,
            model.constraints,
            quantized=list(sensing.outputs) if sensing else (),
        )
    codegen_ranges = _codegen_ranges(_table(document, "codegen"), model)
    outer_file = outer_design_file(document, origin)
    if outer_file is not None:  # the document stands alone: copies of it load anywhere
        document = {**document, "outer": {**document["outer"], "design": str(outer_file)}}
    return Design(
        name=name,
        description=description,
        model=model,
        parameters=parameters,
        smoothing=smoothing,
        surfaces=surfaces,
        explicit_law=explicit,
        controller_states=controller_states,
        scenario=scenario,
        tuning=tuning,
        source=origin,
        document=document,
        plant=plant,
        tracking=tracking,
        integrals=integrals,
        discretization=discretization,
        outer=outer,
        uncertainty=uncertainty,
        codegen_ranges=codegen_ranges,
        sensing=sensing,
    )


def _observer_names(sensing: Sensing) -> dict[str, sympy.Expr]:
    """What an explicit law may read of the observers: every observer state by name, and
    ``disturbance_estimate`` when exactly one observer estimates the total disturbance."""
    names: dict[str, sympy.Expr] = {
        state: symbol(state) for o in sensing.observers for state in o.states
    }
    disturbances = [o.disturbance for o in sensing.observers if o.disturbance]
    if len(disturbances) == 1:
        names["disturbance_estimate"] = symbol(disturbances[0])
    return names


def _codegen_ranges(table: Mapping[str, Any], model: ErrorModel) -> dict[str, tuple[float, float]]:
    """``[codegen] ranges``: the signals' (low, high) where the generated C is verified."""
    reject_unknown_keys(table, {"ranges"}, "codegen")
    symbols = [
        *model.states,
        *model.references,
        *model.reference_rates,
        *model.reference_accelerations,
    ]
    known = [s.name for s in symbols] + ["t"]
    what = "a state or reference of the model"
    return named_intervals(table.get("ranges", {}), known, "codegen.ranges", what, sampling_range)


def _with_outer_parameters(
    outer: Outer, parameters: dict[str, float], model: ErrorModel
) -> tuple[dict[str, float], dict[str, sympy.Symbol]]:
    """The outer design's parameters, then the cascade's own (which replace outer values)."""
    for name in outer.law.parameters:
        if name in model.constraints:
            raise DesignError(
                "outer.design",
                f"its parameter {name!r} is also the {model.name} model's {name}"
                f" ({model.constraints[name].meaning}): rename it in the outer design",
            )
    merged = {**outer.law.parameters, **parameters}
    return merged, {k: symbol(k) for k in merged}


def _cascade_model(model: ErrorModel, outer: Outer, seen: dict[str, str]) -> ErrorModel:
    """Declare the outer commands and states; give r the second reference derivatives when
    the outer law reads the first."""
    for name in (*outer.commands, *outer.states):
        if name in seen:
            raise DesignError("outer.design", f"its {name!r} is already declared in {seen[name]}")
        seen[name] = "outer"
    return model.with_reference_accelerations() if outer.uses_reference_rates else model


def _track_outer_commands(surfaces: tuple[Surface, ...], outer: Outer) -> tuple[Surface, ...]:
    """Each inner surface must use an outer command; the placeholders become the outer law."""
    placeholders = outer.command_symbols
    values = {placeholders[n]: e for n, e in outer.commands.items()}
    tracked = []
    for i, surface in enumerate(surfaces):
        if not surface.expr.free_symbols & set(values):
            raise DesignError(
                f"surfaces[{i}].expr",
                f"does not use the outer commands ({', '.join(placeholders)}): the inner"
                f" surfaces track them, for example {next(iter(placeholders))} - "
                f"{next(iter(outer.law.inputs))}",
            )
        tracked.append(Surface(surface.expr.xreplace(values), surface.reaching))
    return tuple(tracked)


def _check_generated_names(
    surfaces: tuple[Surface, ...],
    integrals: Mapping[str, sympy.Expr],
    seen: Mapping[str, str],
    parameters: Mapping[str, float],
    discretization: str = "explicit",
) -> None:
    """The controller states the toolkit names (a super-twisting row's z1, integral1, the
    estimate's s1_pred) must not be names the design declares, such as a [controller]
    state."""
    generated = [(f"surfaces[{i}].expr", name) for i, name in enumerate(integrals)]
    for i, surface in enumerate(surfaces):
        if surface.reaching is not None:
            generated += [
                (f"surfaces[{i}].reaching.law", n) for n in surface.reaching.state_names(i)
            ]
        if LAW_DISCRETIZATIONS[discretization].estimate:
            generated += [("controller.discretization", n) for n in estimate_state_names(i)]
    for field_name, name in generated:
        if name in seen or name in parameters:
            where = seen.get(name, "parameters")
            raise DesignError(
                field_name, f"its controller state is named {name!r}, already declared in {where}"
            )


def _integral_function(
    integrals: dict[str, sympy.Expr],
    model: ErrorModel,
    seen: Mapping[str, str],
    parameters: Mapping[str, float],
) -> FunctionSpec:
    """``integral(e)`` in a surface: a new controller state ``integral<k>`` with rate ``e``,
    starting at 0 (integral sliding mode). ``e`` must depend on a state and contain no other
    integral (a causal, first-order integrator)."""

    def build(integrand: sympy.Expr) -> sympy.Expr:
        taken = {symbol(n) for n in integrals}
        if integrand.free_symbols & taken:
            raise ValueError("integral() may not contain another integral()")
        if not integrand.free_symbols & set(model.states):
            raise ValueError(
                f"integral({integrand}) must depend on a state (it integrates the error)"
            )
        name = f"integral{len(integrals) + 1}"
        if name in seen or name in parameters:
            raise ValueError(f"its state would be named {name!r}, which the design declares")
        integrals[name] = integrand
        return symbol(name)

    return FunctionSpec(build, (1,))


MAX_PARAMETERS = 10_000


def _parameters(table: Mapping[str, Any]) -> tuple[dict[str, float], dict[str, sympy.Symbol]]:
    if len(table) > MAX_PARAMETERS:
        raise DesignError("parameters", f"{len(table)} parameters: at most {MAX_PARAMETERS}")
    values: dict[str, float] = {}
    for key, value in table.items():
        check_identifier(key, f"parameters.{key}")
        values[key] = finite_number(value, f"parameters.{key}")
    return values, {k: symbol(k) for k in values}


def _model(
    table: dict[str, Any],
    values: Mapping[str, float],
    parameters: Mapping[str, sympy.Symbol],
    seen: dict[str, str],
) -> tuple[ErrorModel, BuiltinModel | None]:
    """The model of ``[model]``, with its row of `BUILTIN_MODELS` (``None`` for a custom one)."""
    if "builtin" in table:
        row = BUILTIN_MODELS.get(table["builtin"]) if isinstance(table["builtin"], str) else None
        if row is None:
            choices = ", ".join(BUILTIN_MODELS)
            raise DesignError(
                "model.builtin", f"unknown model {table['builtin']!r} (built-ins: {choices})"
            )
        reject_unknown_keys(table, row.keys, "model")
        model = row.build(table, values)
        for s in (*model.states, *model.inputs, *model.references):
            seen[s.name] = "model"
        return model, row
    reject_unknown_keys(table, {"states", "inputs", "references", "dynamics", "units"}, "model")
    for key in ("states", "inputs", "dynamics"):
        if key not in table:
            raise DesignError(
                f"model.{key}", "missing (custom models need states, inputs, references, dynamics)"
            )
    return custom_model(table, parameters, seen), None


def _number_or_parameter(
    value: Any, field: str, parameters: Mapping[str, float]
) -> tuple[sympy.Expr, float]:
    """A gain-like entry: a number, or the name of a parameter; returns (symbolic, value)."""
    if isinstance(value, str):
        if value not in parameters:
            known = ", ".join(parameters) or "none declared"
            raise DesignError(field, f"unknown parameter {value!r} (parameters: {known})")
        return symbol(value), parameters[value]
    number = finite_number(value, field)
    return sympy.Float(number) if not float(number).is_integer() else sympy.Integer(
        int(number)
    ), number


def _positive(value: Any, field: str, parameters: Mapping[str, float]) -> sympy.Expr:
    """A gain-like entry > 0, and at least the smallest normal double (2.2e-308): the
    reciprocal of a subnormal one (a reaching time, a boundary layer's slope) overflows."""
    expr, number = _number_or_parameter(value, field, parameters)
    shown = f"{value!r} = {number:g}" if isinstance(value, str) else f"{number:g}"
    if not number > 0:
        raise DesignError(field, f"must be > 0, got {shown}")
    if number < sys.float_info.min:
        raise DesignError(
            field,
            f"{shown} is below 2.2e-308, the smallest normal double: its reciprocal overflows",
        )
    return expr


def _non_negative(value: Any, field: str, parameters: Mapping[str, float]) -> sympy.Expr:
    expr, number = _number_or_parameter(value, field, parameters)
    if not number >= 0:
        raise DesignError(field, f"must be >= 0, got {number:g}")
    return expr


def _power(value: Any, field: str) -> sympy.Expr:
    if isinstance(value, str):
        match = _FRACTION.match(value)
        if match:
            p, q = int(match.group(1)), int(match.group(2))
            if q == 0:
                raise DesignError(field, f"zero denominator in {value!r}")
            return sympy.Rational(p, q)
        try:
            number = float(value) if len(value) <= 40 else math.nan
        except ValueError:
            number = math.nan
        if math.isnan(number):
            shown = value if len(value) <= 40 else value[:40] + "..."
            raise DesignError(
                field, f"expected a number or 'p/q' (at most 12 digits each), got {shown!r}"
            )
    else:
        number = finite_number(value, field)
    if not math.isfinite(number):
        raise DesignError(field, "must be a finite number")
    return sympy.Rational(repr(number))


def _smoothing(table: dict[str, Any], parameters: Mapping[str, float]) -> Smoothing:
    if not table:
        return Smoothing.ideal()
    reject_unknown_keys(table, {"kind", "epsilon"}, "smoothing")
    kind = SMOOTHING_KINDS.get(table.get("kind")) if isinstance(table.get("kind"), str) else None
    if kind is None:
        choices = ", ".join(SMOOTHING_KINDS)
        raise DesignError(
            "smoothing.kind", f"unknown smoothing {table.get('kind')!r} (one of: {choices})"
        )
    if not kind.needs_constant:
        if "epsilon" in table:
            raise DesignError("smoothing.epsilon", "sign takes no constant")
        return Smoothing(kind)
    if "epsilon" not in table:
        raise DesignError("smoothing.epsilon", f"missing ({kind.meaning})")
    return Smoothing(kind, _positive(table["epsilon"], "smoothing.epsilon", parameters))


def _surfaces(
    raw: Any,
    model: ErrorModel,
    context: ExpressionContext,
    parameters: Mapping[str, float],
    explicit: bool,
) -> tuple[Surface, ...]:
    count = len(model.inputs)
    if raw is None and explicit:
        return ()
    if not isinstance(raw, list):
        raise DesignError("surfaces", f"expected {count} [[surfaces]] tables, one per input")
    if len(raw) != count:
        raise DesignError(
            "surfaces",
            f"expected {count} surfaces (one per input: "
            f"{', '.join(model.input_names)}), got {len(raw)}",
        )
    surfaces = []
    for i, item in enumerate(raw):
        where = f"surfaces[{i}]"
        if not isinstance(item, Mapping):
            raise DesignError(where, "expected a table with expr and reaching")
        reject_unknown_keys(item, {"expr", "reaching"}, where)
        if "expr" not in item:
            raise DesignError(f"{where}.expr", "missing")
        expr = parse_expression(item["expr"], f"{where}.expr", context)
        if not expr.free_symbols & set(model.states):
            raise DesignError(f"{where}.expr", "does not depend on any state")
        if expr.is_extended_real is False:  # sympy proves it for every real value
            raise DesignError(
                f"{where}.expr",
                f"{expr} is not real for any real states and parameters (a root or a log of a"
                " negative number): a sliding surface is a real function of the states",
            )
        if explicit and "reaching" not in item:
            surfaces.append(Surface(expr, None))
            continue
        reaching = _reaching(item.get("reaching"), f"{where}.reaching", parameters)
        for name in reaching.state_names(i):
            if name in context.names:
                raise DesignError(
                    f"{where}.reaching.law",
                    f"{reaching.name} names its controller state {name!r}, which the design"
                    " already declares",
                )
        surfaces.append(Surface(expr, reaching))
    return tuple(surfaces)


MAX_DETERMINANT_TERMS = 120
"""Products in det G's expansion (Bregman's bound on the permanent of G's pattern): 5 inputs
acting on every surface give 5! = 120; 6 (720) took 40 s to derive, minutes to print as C."""
MAX_DETERMINANT_FUNCTIONS = 64
"""Distinct function terms (sin(x), abs(s), ...) of the surfaces and of the input matrix
rows they see: where det G vanishes is factored over them; 128 took minutes."""


def _check_derivation_size(surfaces: Sequence[Surface], model: ErrorModel) -> None:
    """Refuse, before the derivation, surfaces whose det G would take minutes: too many
    coupled inputs (`MAX_DETERMINANT_TERMS`) or function terms (`MAX_DETERMINANT_FUNCTIONS`)."""
    if not surfaces:
        return
    reached, functions = _pattern_of_g(surfaces, model)
    terms = math.prod(math.factorial(r) ** (1 / r) for r in reached if r)
    if terms > MAX_DETERMINANT_TERMS * (1 + 1e-9):  # 5!^(1/5) five times is 120 in floats
        raise DesignError(
            "surfaces",
            f"the inputs are coupled through G = ds/dx B ({max(reached)} on one surface): det G"
            f" has up to {terms:.0f} products, at most {MAX_DETERMINANT_TERMS} (the exact"
            " law grows with them): decouple the surfaces, or give fewer inputs to each",
        )
    if len(functions) > MAX_DETERMINANT_FUNCTIONS:
        raise DesignError(
            "surfaces",
            f"{len(functions)} distinct function terms in the surfaces and the input"
            f" matrix they see: at most {MAX_DETERMINANT_FUNCTIONS} (where det G vanishes is"
            " found over them)",
        )


def _pattern_of_g(
    surfaces: Sequence[Surface], model: ErrorModel
) -> tuple[list[int], set[sympy.Expr]]:
    """G = ds/dx B read structurally, without computing it: per surface the number of inputs
    it sees (those in the rows of B of the states it uses), and the function terms of the
    surfaces and of those rows."""
    rows = model.input_matrix.tolist()
    index = {s: k for k, s in enumerate(model.states)}
    reached: list[int] = []
    functions: set[sympy.Expr] = set()
    for surface in surfaces:
        used = [rows[index[s]] for s in surface.expr.free_symbols if s in index]
        reached.append(sum(1 for j in range(len(model.inputs)) if any(r[j] != 0 for r in used)))
        functions |= surface.expr.atoms(sympy.Function)
        functions |= {f for row in used for entry in row for f in entry.atoms(sympy.Function)}
    return reached, functions


def _reaching(raw: Any, where: str, parameters: Mapping[str, float]) -> ReachingLaw:
    if not isinstance(raw, Mapping):
        raise DesignError(where, "expected a table: { law = ..., ... }")
    kind = REACHING_LAWS.get(raw.get("law")) if isinstance(raw.get("law"), str) else None
    if kind is None:
        choices = ", ".join(REACHING_LAWS)
        raise DesignError(
            f"{where}.law", f"unknown reaching law {raw.get('law')!r} (one of: {choices})"
        )
    reject_unknown_keys(raw, {"law", *kind.keys}, where)
    values = {}
    for key, spec in kind.keys.items():
        if key not in raw:
            if spec.optional:
                continue
            raise DesignError(f"{where}.{key}", f"missing ({kind.name}: sdot = {kind.formula})")
        values[key] = _reaching_entries(raw[key], spec, f"{where}.{key}", parameters)
    law = ReachingLaw(kind, values)
    for condition in law.conditions(parameters):
        if not condition.holds:
            warnings.warn(
                GainConditionWarning(f"{where}: the gains do not meet {condition.text}"),
                stacklevel=caller_stacklevel(),
            )
    return law


def _reaching_entries(
    value: Any, spec: KeySpec, field: str, parameters: Mapping[str, float]
) -> tuple[sympy.Expr, ...]:
    if spec.count is None:
        if isinstance(value, list):
            raise DesignError(field, "expected a single value, not a list")
        items, fields = [value], [field]
    else:
        if not isinstance(value, list) or len(value) != spec.count:
            raise DesignError(field, f"expected a list of {spec.count} values")
        items, fields = value, [f"{field}[{i}]" for i in range(spec.count)]
    if spec.role == "gain":
        return tuple(_positive(v, f, parameters) for v, f in zip(items, fields))
    if spec.role == "bound":
        return tuple(_non_negative(v, f, parameters) for v, f in zip(items, fields))
    powers = []
    for v, f, (low, high) in zip(items, fields, spec.ranges):
        power = _power(v, f)
        if not low < float(power) < high:
            bound = f"({low:g}, {high:g})" if math.isfinite(high) else f"> {low:g}"
            raise DesignError(
                f,
                f"{power} must be in {bound}"
                if math.isfinite(high)
                else f"{power} must be {bound}",
            )
        powers.append(power)
    return tuple(powers)


def _law_functions(
    smoothing: Smoothing, parameters: Mapping[str, float]
) -> dict[str, FunctionSpec]:
    values = {symbol(name): sympy.Float(value) for name, value in parameters.items()}

    def smoothed(kind: str):
        row = SMOOTHING_KINDS[kind]

        def build(x: sympy.Expr, constant: sympy.Expr | None = None) -> sympy.Expr:
            if constant is None:
                if smoothing.constant is None:
                    raise ValueError(f"{kind}(x) needs [smoothing] epsilon, or write {kind}(x, c)")
                constant = smoothing.constant
            _check_smoothing_constant(kind, constant, values)
            return row.form(x, constant, SYMPY)

        return FunctionSpec(build, (1, 2))

    return {"sigmoid": smoothed("sigmoid"), "sat": smoothed("sat")}


def _check_smoothing_constant(
    kind: str, constant: sympy.Expr, values: Mapping[sympy.Symbol, sympy.Expr]
) -> None:
    """Refuse a boundary layer's constant that is not > 0 at the design's parameters: a
    negative one flipped the feedback's sign silently (sat(s1, -1) is sat(-s1, 1)), a zero
    one divided by zero."""
    value = sympy.sympify(constant).xreplace(values)
    if not value.is_number:
        return  # it reads a signal: the law's own evaluation judges it
    number = complex(value.evalf(30))
    if not (number.imag == 0 and number.real > 0 and math.isfinite(number.real)):
        shown = constant if value == constant else f"{constant} = {number.real:g}"
        raise ValueError(
            f"{kind}(x, c): the constant c must be > 0 (the boundary layer's width), got {shown}"
        )


def _controller_names(
    table: dict[str, Any],
    law: dict[str, Any] | None,
    seen: dict[str, str],
    parameters: Mapping[str, float],
) -> dict[str, Any]:
    """``[controller] states``: names checked and reserved; expressions parsed later."""
    if "states" not in table:
        return {}
    reject_unknown_keys(table, {"states", "discretization"}, "controller")
    if law is None:
        raise DesignError("controller", "controller states need an explicit [law] that uses them")
    states = table.get("states")
    if not isinstance(states, Mapping) or not states:
        raise DesignError("controller.states", 'expected a table {name = "d/dt expression"}')
    for name in states:
        field = f"controller.states.{name}"
        check_identifier(name, field)
        if name in seen or name in parameters:
            raise DesignError(
                field, f"{name!r} is already declared in {seen.get(name, 'parameters')}"
            )
        seen[name] = "controller.states"
    return dict(states)


DISCRETIZATIONS = tuple(LAW_DISCRETIZATIONS)


def _discretization(
    table: Mapping[str, Any], surfaces: tuple[Surface, ...], smoothing: Smoothing, explicit: bool
) -> str:
    """``[controller] discretization``: how the sampled law and the C step advance, a row of
    `LAW_DISCRETIZATIONS`. explicit (default): the continuous law evaluated at each sample,
    its states by explicit Euler. implicit: each reaching law's backward Euler update over the
    sample period T_s (no numerical chattering), for the ideal sign law of rows that have one;
    implicit_estimate: the same with the one-step estimate of the perturbation of s."""
    reject_unknown_keys(table, {"states", "discretization"}, "controller")
    value = table.get("discretization", "explicit")
    field = "controller.discretization"
    if not isinstance(value, str) or value not in LAW_DISCRETIZATIONS:
        raise DesignError(
            field, f"unknown discretization {value!r} (one of: {', '.join(DISCRETIZATIONS)})"
        )
    if value == "explicit":
        return value
    if explicit or not surfaces:
        raise DesignError(field, f"{value} is an update of the reaching laws: derive the law")
    if smoothing.kind.name != "sign":
        raise DesignError(
            field, f"{value} discretizes the ideal law: use sign, not {smoothing.kind.name}"
        )
    for i, surface in enumerate(surfaces):
        if surface.reaching is None or surface.reaching.kind.implicit is None:
            have = ", ".join(n for n, row in REACHING_LAWS.items() if row.implicit is not None)
            raise DesignError(
                f"surfaces[{i}].reaching.law",
                f"{surface.reaching.name if surface.reaching else 'none'} has no implicit"
                f" discretization (laws that have one: {have})",
            )
    return value


def _law_context(
    context: ExpressionContext,
    model: ErrorModel,
    surfaces: tuple[Surface, ...],
    smoothing: Smoothing,
    controller: Mapping[str, Any],
    parameters: Mapping[str, float],
) -> ExpressionContext:
    """What an explicit law may use: signals, parameters, s1.., other inputs, its own states."""
    names: dict[str, sympy.Expr] = {f"s{i + 1}": s.expr for i, s in enumerate(surfaces)}
    names.update({u.name: u for u in model.inputs})
    names.update({name: symbol(name) for name in controller})
    return context.with_names(names).with_functions(_law_functions(smoothing, parameters))


def _explicit_law(
    table: dict[str, Any], model: ErrorModel, context: ExpressionContext
) -> dict[str, sympy.Expr]:
    reject_unknown_keys(table, set(model.input_names), "law")
    for name in model.input_names:
        if name not in table:
            raise DesignError(f"law.{name}", "missing (an explicit law gives every input)")
    parsed = {
        name: parse_expression(table[name], f"law.{name}", context) for name in model.input_names
    }
    return _resolve_inputs(parsed, model)


def _resolve_inputs(parsed: dict[str, sympy.Expr], model: ErrorModel) -> dict[str, sympy.Expr]:
    """Substitute inputs used by other inputs' expressions (eq. 41's v uses omega)."""
    by_symbol = {u: parsed[u.name] for u in model.inputs}
    resolved: dict[sympy.Symbol, sympy.Expr] = {}

    def resolve(u: sympy.Symbol, stack: tuple[sympy.Symbol, ...]) -> sympy.Expr:
        if u in resolved:
            return resolved[u]
        if u in stack:
            cycle = " -> ".join(s.name for s in (*stack, u))
            raise DesignError(f"law.{u.name}", f"inputs depend on each other in a cycle ({cycle})")
        expr = by_symbol[u]
        used = [w for w in model.inputs if w in expr.free_symbols]
        expr = expr.xreplace({w: resolve(w, (*stack, u)) for w in used})
        resolved[u] = expr
        return expr

    return {u.name: resolve(u, ()) for u in model.inputs}


def _plant(
    table: Mapping[str, Any],
    model: ErrorModel,
    parameter_symbols: Mapping[str, sympy.Symbol],
    seen: Mapping[str, str],
) -> Plant:
    """The simulated plant: ``parameters`` gives the plant other values of the design's
    parameters (the controller keeps its own) or values of the plant's own parameters, used
    by ``dynamics``, which replaces the plant's rates (same states, inputs and references)."""
    plant = model.plant
    if not table:
        return plant
    reject_unknown_keys(table, {"parameters", "dynamics"}, "plant")
    values = table.get("parameters", {})
    if not isinstance(values, Mapping):
        raise DesignError("plant.parameters", "expected a table {name = value}")
    numbers = {}
    for key, value in values.items():
        check_identifier(key, f"plant.parameters.{key}")
        numbers[key] = finite_number(value, f"plant.parameters.{key}")
    own = {k: v for k, v in numbers.items() if k not in parameter_symbols}
    for key in own:
        if key in seen or key in plant.state_names:
            raise DesignError(f"plant.parameters.{key}", f"{key!r} is a signal, not a parameter")
    rates = None
    if "dynamics" in table:
        rates = _plant_rates(
            table["dynamics"], plant, {**parameter_symbols, **{k: symbol(k) for k in own}}
        )
    used = {s.name for s in (plant.rates if rates is None else rates).free_symbols}
    for key in own:
        if key not in used:
            known = ", ".join(parameter_symbols) or "none declared"
            raise DesignError(
                f"plant.parameters.{key}",
                f"unknown parameter {key!r}: neither a design parameter ({known}) nor used by"
                " plant.dynamics",
            )
    for key, value in numbers.items():
        if key in model.constraints:
            model.constraints[key].check(value, f"plant.parameters.{key}")
    overrides = {k: v for k, v in numbers.items() if k in parameter_symbols}
    for key in overrides:
        if key not in used:
            raise DesignError(
                f"plant.parameters.{key}",
                f"{key!r} does not appear in the plant's rates: a value for the plant changes"
                " nothing (the controller's parameters are in [parameters])",
            )
    return plant.with_changes(overrides=overrides, rates=rates, parameters=own)


def _plant_rates(
    raw: Any, plant: Plant, parameter_symbols: Mapping[str, sympy.Symbol]
) -> sympy.Matrix:
    count = len(plant.states)
    if not isinstance(raw, list) or len(raw) != count:
        raise DesignError(
            "plant.dynamics",
            f"expected a list of {count} expressions, d/dt of {', '.join(plant.state_names)}",
        )
    signals = {s.name: s for s in (*plant.states, *plant.inputs, *plant.references)}
    context = ExpressionContext({**signals, **parameter_symbols})
    return sympy.Matrix(
        [parse_expression(e, f"plant.dynamics[{i}]", context) for i, e in enumerate(raw)]
    )


def _tracking(table: Mapping[str, Any], model: ErrorModel) -> Tracking:
    """``[metrics]``: which error states make the tracking error, and its band."""
    default = model.plant.tracking
    if not table:
        return default
    reject_unknown_keys(table, {"errors", "tolerance"}, "metrics")
    names = default.names
    if "errors" in table:
        raw = table["errors"]
        if not isinstance(raw, list) or not raw:
            raise DesignError("metrics.errors", "expected a non-empty list of state names")
        for i, name in enumerate(raw):
            if name in raw[:i]:
                raise DesignError(f"metrics.errors[{i}]", f"{name!r} is listed twice")
            if name not in model.state_names:
                raise DesignError(
                    f"metrics.errors[{i}]",
                    f"{name!r} is not a state (states: {', '.join(model.state_names)})",
                )
        names = tuple(raw)
    tolerance = default.tolerance
    if "tolerance" in table:
        tolerance = finite_number(table["tolerance"], "metrics.tolerance")
        if not tolerance > 0:
            raise DesignError("metrics.tolerance", f"must be > 0, got {tolerance:g}")
    units = {model.plant.units.get(n, "") for n in names}
    return Tracking(names, tolerance, units.pop() if len(units) == 1 else "")
