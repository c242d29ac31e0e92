"""``[measurements]`` and ``[[observers]]``: what the controller's sensors give and what
estimates the rest.

A design without ``[measurements]`` is a state-feedback design (the whole error state is
measured exactly). With it, the controller reads only ``outputs`` (each with optional white
``noise`` and a ``quantization`` step), and every state the law uses that is not measured
must be estimated by one of the observers (`smc_design.synthesis.observers.OBSERVER_KINDS`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import sympy

from ..core.errors import DesignError, caller_stacklevel, reject_unknown_keys
from ..core.expressions import ExpressionContext, parse_expression
from ..core.names import MAX_NAME_LENGTH, check_identifier, symbol
from ..core.numbers import finite_number
from ..estimation.observers import (
    DISCRETIZATIONS,
    OBSERVER_KINDS,
    Observer,
    ObserverSpec,
    build_observer,
    kind_gains,
)
from ..estimation.output_feedback import formula_name
from ..models import ErrorModel

__all__ = ["ObserverGainWarning", "Sensing", "parse_sensing"]

MAX_OBSERVERS = 32
_MEASUREMENT_KEYS = {"outputs", "noise", "quantization", "settling_time", "estimates"}
_COMMON_KEYS = {"kind", "name", "signal", "order", "estimates", "initial"}
# these gains must be > 0; b0 only nonzero
_POSITIVE = ("L", "omega", "epsilon", "k1", "k2")


class ObserverGainWarning(UserWarning):
    """An observer's gains do not meet a condition its guarantee needs (the design still
    loads: the conditions are sufficient, not necessary)."""


@dataclass(frozen=True)
class Sensing:
    """The sensors and observers of an output-feedback design.

    Attributes
    ----------
    outputs
        The measured signals, in the order the controller (and its C ``x`` vector) reads them.
    noise
        Output -> standard deviation of its white noise, drawn at each controller sample.
    quantization
        Output -> the sensor's resolution: the measurement is rounded to a multiple of it.
    observers
        The observers, in file order.
    settling_time
        Estimation metrics are taken after this time (s); ``None``: a tenth of the run.
    formulas
        ``[measurements] estimates``: state -> its estimate as an expression of the
        measurements, the observers' states, the references and the parameters (an
        odometry pose from encoder angles, a speed from two wheel rates).

    Examples
    --------
    >>> import smc_design
    >>> d = smc_design.load_design("pendulum_levant")
    >>> d.sensing.outputs, [o.kind for o in d.sensing.observers]
    (('e1',), ['levant'])
    """

    outputs: tuple[str, ...]
    noise: dict[str, float]
    quantization: dict[str, float]
    observers: tuple[Observer, ...]
    settling_time: float | None = None
    formulas: dict[str, sympy.Expr] = field(default_factory=dict)

    def estimates(self) -> dict[str, sympy.Expr]:
        """Every estimated name -> its estimate: the observer state that holds it, or the
        expression of ``[measurements] estimates``."""
        out: dict[str, sympy.Expr] = {}
        for observer in self.observers:
            out.update({name: symbol(state) for name, state in observer.estimates.items()})
        out.update(self.formulas)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``derive --json``'s ``measurements``)."""
        return {
            "outputs": list(self.outputs),
            "noise": dict(self.noise),
            "quantization": dict(self.quantization),
            "estimates": {name: str(e) for name, e in self.formulas.items()},
            "observers": [
                {
                    "name": o.name,
                    "kind": o.kind,
                    "signal": o.signal,
                    "states": list(o.states),
                    "rates": [str(r) for r in o.rates],
                    "estimates": dict(o.estimates),
                    "checks": [{"condition": c.text, "holds": c.holds} for c in o.checks],
                }
                for o in self.observers
            ],
        }


def parse_sensing(
    measurements: Mapping[str, Any],
    observers: Any,
    model: ErrorModel,
    parameters: Mapping[str, float],
    seen: dict[str, str],
) -> Sensing:
    """Validate ``[measurements]`` and ``[[observers]]`` against the model.

    Parameters
    ----------
    measurements
        The ``[measurements]`` table.
    observers
        The ``observers`` array of tables (or ``None``).
    model
        The design's error model.
    parameters
        The design's parameter values (observer gains may name them).
    seen
        Names declared so far (name -> where): observer states are added to it.

    Returns
    -------
    Sensing
    """
    reject_unknown_keys(measurements, _MEASUREMENT_KEYS, "measurements")
    outputs = _outputs(measurements.get("outputs"), model)
    noise = _per_output(measurements.get("noise"), outputs, "measurements.noise", zero_ok=True)
    quantization = _per_output(
        measurements.get("quantization"), outputs, "measurements.quantization", zero_ok=False
    )
    settling = measurements.get("settling_time")
    if settling is not None:
        settling = finite_number(settling, "measurements.settling_time")
        if settling < 0:
            raise DesignError("measurements.settling_time", f"must be >= 0, got {settling:g}")
    if observers is None:
        observers = []
    if not isinstance(observers, list) or not all(isinstance(o, Mapping) for o in observers):
        raise DesignError("observers", "expected an array of tables ([[observers]])")
    if len(observers) > MAX_OBSERVERS:
        raise DesignError("observers", f"{len(observers)} observers: at most {MAX_OBSERVERS}")
    built: list[Observer] = []
    estimated: dict[str, str] = {}
    for index, table in enumerate(observers):
        earlier = [state for o in built for state in o.states]
        observer = _observer(table, index, outputs, model, parameters, seen, earlier)
        for name in observer.estimates:
            if name in outputs:
                continue  # a filtered copy of a measured signal: the law uses the measurement
            if name in estimated:
                raise DesignError(
                    f"observers.{observer.name}.estimates",
                    f"{name!r} is already estimated by observer {estimated[name]!r}",
                )
            estimated[name] = observer.name
        built.append(observer)
    formulas = _formulas(
        measurements.get("estimates"), outputs, built, estimated, model, parameters, seen
    )
    return Sensing(outputs, noise, quantization, tuple(built), settling, formulas)


def _formulas(
    value: Any,
    outputs: tuple[str, ...],
    observers: list[Observer],
    estimated: Mapping[str, str],
    model: ErrorModel,
    parameters: Mapping[str, float],
    seen: dict[str, str],
) -> dict[str, sympy.Expr]:
    """``[measurements] estimates``: state -> expression, parsed and checked."""
    if value is None:
        return {}
    field = "measurements.estimates"
    if not isinstance(value, Mapping):
        raise DesignError(field, 'expected a table {state = "expression"}')
    names = {
        **{o: symbol(o) for o in outputs},
        **{state: symbol(state) for o in observers for state in o.states},
        **{s.name: s for s in (*model.references, *model.reference_rates)},
        **{n: symbol(n) for n in parameters},
        "t": symbol("t"),
    }
    context = ExpressionContext(names)
    out: dict[str, sympy.Expr] = {}
    for state, text in value.items():
        where = f"{field}.{state}"
        if state not in model.state_names:
            raise DesignError(where, f"not a state (states: {', '.join(model.state_names)})")
        if state in outputs:
            raise DesignError(where, f"{state} is measured: the law uses the measurement")
        if state in estimated:
            raise DesignError(
                where, f"{state!r} is already estimated by observer {estimated[state]!r}"
            )
        out[state] = parse_expression(text, where, context)
        name = formula_name(state)
        if name in names or name in seen:
            raise DesignError(
                where,
                f"its name in the law, {name!r}, is already declared in"
                f" {seen.get(name, 'the design')}",
            )
        seen[name] = where
    return out


def _outputs(value: Any, model: ErrorModel) -> tuple[str, ...]:
    field = "measurements.outputs"
    if not isinstance(value, list) or not value:
        raise DesignError(field, "expected a non-empty list of measured signals")
    offered = [*model.state_names, *model.plant.sensors]
    for i, name in enumerate(value):
        if not isinstance(name, str) or name not in offered:
            shown = name if isinstance(name, str) else type(name).__name__
            raise DesignError(
                f"{field}[{i}]",
                f"{shown!r} is neither a state nor a sensor of the model (one of:"
                f" {', '.join(offered)})",
            )
        if name in value[:i]:
            raise DesignError(f"{field}[{i}]", f"{name!r} is listed twice")
    return tuple(value)


def _per_output(value: Any, outputs: Sequence[str], field: str, zero_ok: bool) -> dict[str, float]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise DesignError(field, "expected a table {output = number}")
    out: dict[str, float] = {}
    for name, number in value.items():
        if name not in outputs:
            raise DesignError(
                f"{field}.{name}", f"not a measured output (outputs: {', '.join(outputs)})"
            )
        number = finite_number(number, f"{field}.{name}")
        if number < 0 or (number == 0 and not zero_ok):
            raise DesignError(
                f"{field}.{name}", f"must be {'>=' if zero_ok else '>'} 0, got {number:g}"
            )
        out[name] = number
    return out


def _observer(
    table: Mapping[str, Any],
    index: int,
    outputs: tuple[str, ...],
    model: ErrorModel,
    parameters: Mapping[str, float],
    seen: dict[str, str],
    earlier: list[str],
) -> Observer:
    where = f"observers[{index}]"
    kind_name = table.get("kind")
    row = OBSERVER_KINDS.get(kind_name) if isinstance(kind_name, str) else None
    if row is None:
        raise DesignError(
            f"{where}.kind",
            f"unknown observer {kind_name!r} (one of: {', '.join(OBSERVER_KINDS)})",
        )
    name = table.get("name", f"{row.name}{index + 1}")
    name = check_identifier(name, f"{where}.name")
    where = f"observers.{name}"
    order = _order(table, row, where)
    gain_names = kind_gains(row, order)
    allowed = {*_COMMON_KEYS, *gain_names, *row.options}
    allowed -= {"order"} if not row.orders else set()
    allowed -= {"signal"} if row.name == "custom" else set()
    reject_unknown_keys(table, allowed, where)
    signal = None
    if row.name != "custom":
        signal = table.get("signal")
        if not isinstance(signal, str) or signal not in outputs:
            raise DesignError(
                f"{where}.signal",
                f"{signal!r} is not a measured output (outputs: {', '.join(outputs)})",
            )
    gains, values = _gains(table, row, order, gain_names, where, parameters)
    options = _options(table, row, where, _Known(model, outputs, parameters, seen, earlier))
    count = row.states(order or 0) if row.name != "custom" else len(options["names"])
    estimates = _estimates(table.get("estimates"), count, model, where)
    if row.name == "sta_observer" and len(estimates) != 2:
        raise DesignError(f"{where}.estimates", "expected [position, velocity]")
    spec = ObserverSpec(name, row.name, signal, order, estimates, gains, values, options)
    initial = _initial(table.get("initial"), count, where)
    observer = build_observer(spec, model, initial)
    for state in observer.states:
        if row.name != "custom":
            if len(state) > MAX_NAME_LENGTH:
                raise DesignError(
                    f"{where}.name",
                    f"a name of {len(name)} characters: its state {state[:12]}...{state[-8:]}"
                    f" would have {len(state)} (at most {MAX_NAME_LENGTH}); use at most"
                    f" {MAX_NAME_LENGTH - (len(state) - len(name))}",
                )
            check_identifier(state, f"{where}.name")
            if state in seen or state in parameters:
                raise DesignError(
                    f"{where}.name",
                    f"its state {state!r} is already declared in {seen.get(state, 'parameters')}",
                )
        seen[state] = where
    for check in observer.checks:
        if not check.holds:
            warnings.warn(
                f"{where}: {check.text} does not hold ({check.source})",
                ObserverGainWarning,
                stacklevel=caller_stacklevel(),
            )
    return observer


def _order(table: Mapping[str, Any], row: Any, where: str) -> int | None:
    if not row.orders:
        if "order" in table:
            raise DesignError(f"{where}.order", f"{row.name} has no order")
        return None
    value = table.get("order", row.default_order)
    if value is None:
        raise DesignError(f"{where}.order", f"missing (one of {', '.join(map(str, row.orders))})")
    if isinstance(value, bool) or not isinstance(value, int) or value not in row.orders:
        raise DesignError(
            f"{where}.order",
            f"{value!r} is not an order of {row.name} (one of {', '.join(map(str, row.orders))})",
        )
    return value


def _gains(
    table: Mapping[str, Any],
    row: Any,
    order: int | None,
    names: list[str],
    where: str,
    parameters: Mapping[str, float],
) -> tuple[dict[str, sympy.Expr], dict[str, float]]:
    context = ExpressionContext({n: symbol(n) for n in parameters})
    values_of = {symbol(n): v for n, v in parameters.items()}
    gains: dict[str, sympy.Expr] = {}
    values: dict[str, float] = {}
    for name in names:
        field = f"{where}.{name}"
        if name in table:
            raw = table[name]
            if isinstance(raw, bool):
                raise DesignError(field, "expected a number or a parameter name")
            if isinstance(raw, str):
                expr = parse_expression(raw, field, context)
            else:
                number = finite_number(raw, field)
                expr = sympy.Integer(int(number)) if number.is_integer() else sympy.Float(number)
        else:
            default = row.gains[name]
            if default is None:
                raise DesignError(field, f"missing ({row.name} needs {name})")
            expr = default(gains, order or 0)
        value = float(expr.xreplace(values_of))
        if not math.isfinite(value):
            raise DesignError(field, f"must be a finite number, got {value}")
        if (name in _POSITIVE or name.startswith(("lambda", "alpha"))) and not value > 0:
            raise DesignError(field, f"must be > 0, got {value:g}")
        if name == "b0" and value == 0:
            raise DesignError(
                field, "must not be 0 (the input gain of the extended state observer)"
            )
        gains[name], values[name] = expr, value
    return gains, values


@dataclass(frozen=True)
class _Known:
    """What an observer table may refer to: the model, the measured outputs, the
    parameters, the names declared so far and the states of the observers before it."""

    model: ErrorModel
    outputs: tuple[str, ...]
    parameters: Mapping[str, float]
    seen: dict[str, str]
    earlier: list[str]


def _options(table: Mapping[str, Any], row: Any, where: str, known: _Known) -> dict[str, Any]:
    options: dict[str, Any] = {}
    model = known.model
    if "discretization" in row.options:
        value = table.get("discretization", "taylor")
        if value not in DISCRETIZATIONS:
            raise DesignError(
                f"{where}.discretization",
                f"unknown discretization {value!r} (one of: {', '.join(DISCRETIZATIONS)})",
            )
        options["discretization"] = value
    if "input" in row.options:
        inputs = model.input_names
        value = table.get("input", inputs[0] if len(inputs) == 1 else None)
        if value not in inputs:
            raise DesignError(
                f"{where}.input",
                f"{value!r} is not an input of the model (inputs: {', '.join(inputs)})",
            )
        options["input"] = value
    if "use_model" in row.options:
        value = table.get("use_model", True)
        if not isinstance(value, bool):
            raise DesignError(f"{where}.use_model", "expected true or false")
        options["use_model"] = value
    if "states" in row.options:
        options.update(_custom_states(table.get("states"), where, known))
    return options


def _custom_states(value: Any, where: str, known: _Known) -> dict[str, Any]:
    model, outputs, parameters, seen = known.model, known.outputs, known.parameters, known.seen
    field = f"{where}.states"
    if not isinstance(value, Mapping) or not value:
        raise DesignError(field, 'expected a table {name = "d/dt expression"}')
    names = []
    for name in value:
        check_identifier(name, f"{field}.{name}")
        if name in seen or name in parameters:
            raise DesignError(
                f"{field}.{name}", f"{name!r} is already declared in {seen.get(name, 'parameters')}"
            )
        names.append(name)
    known = {
        # a state stands for what the controller has of it: its measurement or its estimate
        **{s.name: s for s in model.states},
        **{o: symbol(o) for o in outputs},
        **{s.name: s for s in (*model.inputs, *model.references, *model.reference_rates)},
        **{n: symbol(n) for n in parameters},
        **{n: symbol(n) for n in known.earlier},  # the observers' declared before it
        **{n: symbol(n) for n in names},
    }
    context = ExpressionContext(known)
    rates = tuple(parse_expression(value[n], f"{field}.{n}", context) for n in names)
    return {"names": tuple(names), "rates": rates}


def _estimates(value: Any, count: int, model: ErrorModel, where: str) -> tuple[str, ...]:
    field = f"{where}.estimates"
    if value is None:
        return ()  # its states serve [measurements] estimates or an explicit law
    if not isinstance(value, list):
        raise DesignError(field, "expected a list of the states it estimates (z0 first)")
    if len(value) > count:
        raise DesignError(field, f"{len(value)} names for {count} observer states")
    states = model.state_names
    for i, name in enumerate(value):
        if name == "":
            continue  # z_i left internal
        if not isinstance(name, str) or name not in states:
            shown = name if isinstance(name, str) else type(name).__name__
            raise DesignError(
                f"{field}[{i}]", f"{shown!r} is not a state (states: {', '.join(states)})"
            )
        if name in value[:i]:
            raise DesignError(f"{field}[{i}]", f"{name!r} is listed twice")
    return tuple(value)


def _initial(value: Any, count: int, where: str) -> tuple[float, ...] | None:
    if value is None:
        return None
    field = f"{where}.initial"
    if not isinstance(value, list) or len(value) != count:
        raise DesignError(field, f"expected a list of {count} numbers (one per observer state)")
    return tuple(finite_number(v, f"{field}[{i}]") for i, v in enumerate(value))
