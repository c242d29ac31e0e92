"""Scenarios: what a closed-loop simulation runs (the ``[scenario]`` table), validated."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy

from ..core.errors import DesignError, reject_unknown_keys
from ..core.expressions import ExpressionContext, parse_condition, parse_expression
from ..core.integrators import METHODS
from ..core.names import symbol
from ..core.numbers import finite_number, whole_number
from ..models import ErrorModel

__all__ = ["INITIAL_KEYS", "MAX_STEPS", "RTOL_RANGE", "SCENARIO_KEYS", "Scenario", "parse_scenario"]

MAX_STEPS = 10_000_000
SCENARIO_KEYS = frozenset(
    {
        "duration",
        "dt",
        "references",
        "disturbance",
        "limits",
        "sample_time",
        "noise",
        "integrator",
        "rtol",
        "atol",
        "fail_when",
    }
)
MAX_FAIL_CONDITIONS = 16
TIME = symbol("t")
INITIAL_KEYS = ("robot_pose", "reference_pose", "robot_velocity", "initial_state")
"""The initial-condition keys of the built-in plants. A scenario takes the keys of its own
plant (`smc_design.models.Plant.initial`), whatever they are; one of these that its plant
does not take is refused by name."""


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A validated closed-loop scenario.

    Attributes
    ----------
    duration, dt
        Length of the run and the integration step (the output grid of an adaptive
        method), in seconds.
    initial
        The start of the plant, by its own initial-condition keys
        (`smc_design.models.Plant.initial`): ``robot_pose`` and ``reference_pose`` (initial
        [x, y, theta] of the robot and of the reference) for the unicycle and diff_drive,
        ``robot_velocity`` (initial [v, omega], at rest by default) for diff_drive,
        ``initial_state`` (the error state, required) for a custom model. Each is also an
        attribute (``scenario.robot_pose``; ``None`` where the plant does not take it).
    references
        Reference name -> expression in ``t``; `reference_rates` holds their derivatives.
    disturbance
        Input name -> expression in ``t`` added to the (saturated) command.
    limits
        Input name -> (low, high) actuator saturation.
    sample_time
        Controller period (zero-order hold), a multiple of ``dt``; ``None`` for a continuous
        controller evaluated at every RK4 stage. A sampled controller's own states advance
        by one explicit Euler step of this period per update, as the generated C does.
    noise
        State name -> standard deviation of Gaussian measurement noise, drawn per controller
        update; `noise_seed` seeds it.
    integrator
        A row of `smc_design.core.integrators.METHODS` (``"rk4"`` by default).
    fail_when
        Conditions that end a run as failed, condition text -> the expression g of the
        states (plant and error) and t that is > 0 where it holds (`parse_condition`): a
        ball touching its magnet, a joint at its stop.
    rtol, atol
        Relative and absolute tolerances of an adaptive integrator.

    Examples
    --------
    >>> from smc_design.models import unicycle
    >>> table = {"duration": 2, "dt": 0.01, "references": {"v_r": "2", "omega_r": "sin(t)"}}
    >>> sc = parse_scenario(table, unicycle())
    >>> sc.steps, sc.reference_rates["omega_r"]
    (200, cos(t))
    """

    duration: float = 10.0
    dt: float = 1e-3
    initial: dict[str, tuple[float, ...]] = field(default_factory=dict)
    references: dict[str, sympy.Expr] = field(default_factory=dict)
    disturbance: dict[str, sympy.Expr] = field(default_factory=dict)
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)
    sample_time: float | None = None
    noise: dict[str, float] = field(default_factory=dict)
    noise_seed: int = 0
    integrator: str = "rk4"
    rtol: float = 1e-8
    atol: float = 1e-10
    fail_when: dict[str, sympy.Expr] = field(default_factory=dict)

    def initial_blocks(self) -> dict[str, tuple[float, ...]]:
        """The initial-condition keys that are set, by name."""
        return dict(self.initial)

    robot_pose = property(lambda self: self.initial.get("robot_pose"))
    reference_pose = property(lambda self: self.initial.get("reference_pose"))
    robot_velocity = property(lambda self: self.initial.get("robot_velocity"))
    initial_state = property(lambda self: self.initial.get("initial_state"))

    @property
    def steps(self) -> int:
        """Number of steps of dt."""
        return round(self.duration / self.dt)

    @property
    def hold_steps(self) -> int:
        """Steps of dt per controller update (0: continuous controller)."""
        return 0 if self.sample_time is None else round(self.sample_time / self.dt)

    @functools.cached_property
    def reference_rates(self) -> dict[str, sympy.Expr]:
        """d/dt of every reference expression."""
        from ..synthesis.derivation import (
            piecewise_derivative,  # min/max/sign in a reference: no deltas
        )

        return {
            name: piecewise_derivative(sympy.diff(expr, TIME))
            for name, expr in self.references.items()
        }

    @functools.cached_property
    def reference_accelerations(self) -> dict[str, sympy.Expr]:
        """d^2/dt^2 of every reference expression (a cascade's law reads them)."""
        from ..synthesis.derivation import piecewise_derivative

        return {
            name: piecewise_derivative(sympy.diff(expr, TIME))
            for name, expr in self.reference_rates.items()
        }

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields or initial-condition keys changed, its numbers checked as
        `parse_scenario` checks them.

        Raises
        ------
        DesignError
            Naming the field (``scenario.dt``): a step or duration that is not > 0 or not a
            whole number of steps, a sample time that is not a multiple of dt, limits out
            of order, a negative noise level, an initial condition of another length than
            the one it replaces, and so on.

        Examples
        --------
        >>> Scenario(initial={"robot_pose": (0.0, 0.0, 0.0)}).replace(
        ...     robot_pose=(1.0, 0.0, 0.0), dt=0.01).robot_pose
        (1.0, 0.0, 0.0)
        >>> Scenario().replace(dt=0)
        Traceback (most recent call last):
        ...
        smc_design.DesignError: scenario.dt: must be > 0
        """
        fields = {f.name for f in dataclasses.fields(self)}
        starts = {k: v for k, v in changes.items() if k not in fields}
        own = {k: v for k, v in changes.items() if k in fields}
        if starts:
            own["initial"] = {**own.get("initial", self.initial), **starts}
        return _checked(dataclasses.replace(self, **own), self)


def _vector(value: Any, length: int, field: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != length:
        raise DesignError(field, f"expected a list of {length} numbers")
    return tuple(finite_number(v, f"{field}[{i}]") for i, v in enumerate(value))


def _time_expressions(
    table: Any, names: Sequence[str], field: str, context: ExpressionContext, required: bool
) -> dict[str, sympy.Expr]:
    if table is None:
        table = {}
    if not isinstance(table, Mapping):
        raise DesignError(field, 'expected a table {name = "expression in t"}')
    for key in table:
        if key not in names:
            raise DesignError(f"{field}.{key}", f"unknown name (one of: {', '.join(names)})")
    if required:
        missing = [n for n in names if n not in table]
        if missing:
            raise DesignError(f"{field}.{missing[0]}", "missing (every reference needs a signal)")
    return {k: parse_expression(v, f"{field}.{k}", context) for k, v in table.items()}


def parse_scenario(
    table: Mapping[str, Any], model: ErrorModel, where: str = "scenario"
) -> Scenario:
    """Validate a ``[scenario]`` table for ``model``.

    Parameters
    ----------
    table
        The table as read from the design file.
    model
        The design's error model (names of states, inputs, references).
    where
        The field path of the table, for messages.

    Raises
    ------
    DesignError
        For unknown keys or names, non-finite numbers, dt <= 0, a sample time that is not a
        multiple of dt, more than `MAX_STEPS` steps, and so on.
    """
    if not isinstance(table, Mapping):
        raise DesignError(where, f"expected a table, got {type(table).__name__}")
    allowed = SCENARIO_KEYS | set(INITIAL_KEYS) | set(model.plant.initial)
    reject_unknown_keys(table, allowed, where)
    duration, dt = _timing(table.get("duration", 10.0), table.get("dt", 1e-3), where)

    initial = _initial_blocks(table, model, where)
    context = ExpressionContext({"t": TIME})
    references = _time_expressions(
        table.get("references"),
        model.reference_names,
        f"{where}.references",
        context,
        required=True,
    )
    disturbance = _time_expressions(
        table.get("disturbance"), model.input_names, f"{where}.disturbance", context, required=False
    )
    limits = _limits(table.get("limits"), model, f"{where}.limits")
    sample_time = _sample_time(table.get("sample_time"), dt, duration, f"{where}.sample_time")
    noise, seed = _noise(table.get("noise"), model, f"{where}.noise")
    integrator, rtol, atol = _integrator(table, where, sample_time, noise)
    fail_when = _fail_when(table.get("fail_when"), model, f"{where}.fail_when")
    return Scenario(
        fail_when=fail_when,
        duration=duration,
        dt=dt,
        initial=initial,
        references=references,
        disturbance=disturbance,
        limits=limits,
        sample_time=sample_time,
        noise=noise,
        noise_seed=seed,
        integrator=integrator,
        rtol=rtol,
        atol=atol,
    )


def _timing(duration: Any, dt: Any, where: str) -> tuple[float, float]:
    """The run's duration and step: finite, > 0, a whole number of at most `MAX_STEPS`
    steps."""
    duration = finite_number(duration, f"{where}.duration")
    dt = finite_number(dt, f"{where}.dt")
    if not duration > 0:
        raise DesignError(f"{where}.duration", "must be > 0")
    if not dt > 0:
        raise DesignError(f"{where}.dt", "must be > 0")
    steps = duration / dt
    if steps > MAX_STEPS:
        raise DesignError(f"{where}.dt", f"{steps:.3g} steps: at most {MAX_STEPS} per run")
    if abs(steps - round(steps)) > 1e-6 * steps:
        raise DesignError(
            f"{where}.duration", f"{duration:g} s is not a whole number of dt = {dt:g} s"
        )
    return duration, dt


def _checked(scenario: Scenario, before: Scenario, where: str = "scenario") -> Scenario:
    """``scenario`` (``before`` with fields replaced) when its numbers are what
    `parse_scenario` accepts; the initial conditions keep their lengths (the plant, which
    says them, is not known here)."""
    _timing(scenario.duration, scenario.dt, where)
    if scenario.sample_time is not None:
        _sample_time(scenario.sample_time, scenario.dt, scenario.duration, f"{where}.sample_time")
    initial = {}
    for key, vector in scenario.initial.items():
        length = len(before.initial[key]) if key in before.initial else None
        values = list(vector) if np.ndim(vector) == 1 else None  # a list, tuple or array
        if values is None or length not in (None, len(values)):
            raise DesignError(f"{where}.{key}", f"expected a list of {length or 'some'} numbers")
        initial[key] = _vector(values, len(values), f"{where}.{key}")
    for key, pair in scenario.limits.items():
        _limit_pair(list(pair), f"{where}.limits.{key}")
    for key, sigma in scenario.noise.items():
        _noise_level(sigma, f"{where}.noise.std.{key}")
    whole_number(scenario.noise_seed, f"{where}.noise.seed", 0)
    table = {"integrator": scenario.integrator}
    if METHODS.get(scenario.integrator) is not None and METHODS[scenario.integrator].adaptive:
        table.update(rtol=scenario.rtol, atol=scenario.atol)
    _integrator(table, where, scenario.sample_time, scenario.noise)
    for group in ("references", "disturbance", "fail_when"):
        for key, expr in getattr(scenario, group).items():
            if not isinstance(expr, sympy.Basic):
                raise DesignError(
                    f"{where}.{group}.{key}",
                    f"expected a sympy expression, got {type(expr).__name__}",
                )
    return dataclasses.replace(scenario, initial=initial)  # tuples, as parse_scenario gives


def _fail_when(value: Any, model: ErrorModel, field: str) -> dict[str, sympy.Expr]:
    """``fail_when``: one condition or a list of them, of the plant's states, the error states
    and t."""
    if value is None:
        return {}
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items or len(items) > MAX_FAIL_CONDITIONS:
        raise DesignError(
            field,
            f'expected a condition ("abs(e1) > 0.5") or a list of 1 to {MAX_FAIL_CONDITIONS}',
        )
    names = {s.name: s for s in (*model.plant.states, *model.states)}
    context = ExpressionContext({**names, "t": TIME})
    out: dict[str, sympy.Expr] = {}
    for i, text in enumerate(items):
        where = field if isinstance(value, str) else f"{field}[{i}]"
        out[text if isinstance(text, str) else str(text)] = parse_condition(text, where, context)
    return out


def _initial_blocks(
    table: Mapping[str, Any], model: ErrorModel, where: str
) -> dict[str, tuple[float, ...]]:
    """The plant's initial-condition keys (`smc_design.models.plants.Plant.initial`): each required
    unless the plant has a default for it (a custom model's loop that silently started from
    zero is not what anyone asked for)."""
    plant = model.plant
    for key in INITIAL_KEYS:
        if key in table and key not in plant.initial:
            raise DesignError(
                f"{where}.{key}",
                f"not an initial condition of the {plant.name} plant"
                f" (it starts from {', '.join(plant.initial)})",
            )
    blocks = {}
    for key, names in plant.initial.items():
        value = table.get(key, plant.initial_defaults.get(key))
        if value is None:
            raise DesignError(
                f"{where}.{key}", f"missing: the initial {', '.join(names)} of the run"
            )
        value = list(value) if isinstance(value, tuple) else value  # a default is a tuple
        blocks[key] = _vector(value, len(names), f"{where}.{key}")
    return blocks


RTOL_RANGE = (1e-14, 0.1)
"""The relative tolerances an adaptive integrator is given: above a tenth its steps mean
nothing (rtol = 1e300 ran and reported a max error 40 times the true one), below 1e-14 no
double can meet them."""


def _integrator(
    table: Mapping[str, Any], where: str, sample_time: float | None, noise: Mapping[str, float]
) -> tuple[str, float, float]:
    name = table.get("integrator", "rk4")
    if not isinstance(name, str) or name not in METHODS:
        raise DesignError(
            f"{where}.integrator", f"unknown method {name!r} (one of: {', '.join(METHODS)})"
        )
    method = METHODS[name]
    tolerances = []
    for key, default in (("rtol", 1e-8), ("atol", 1e-10)):
        if key in table and not method.adaptive:
            raise DesignError(
                f"{where}.{key}", f"only for an adaptive integrator; {name} has a fixed step"
            )
        value = finite_number(table.get(key, default), f"{where}.{key}")
        if not value > 0:
            raise DesignError(f"{where}.{key}", f"must be > 0, got {value:g}")
        if key == "rtol" and not RTOL_RANGE[0] <= value <= RTOL_RANGE[1]:
            raise DesignError(
                f"{where}.rtol",
                f"must be within [{RTOL_RANGE[0]:g}, {RTOL_RANGE[1]:g}], got {value:g}: above,"
                " the integrator accepts steps off by more than a tenth (a meaningless run);"
                " below, more digits than a double holds (the run stops at its first step)",
            )
        tolerances.append(value)
    if method.adaptive and sample_time is not None:
        raise DesignError(
            f"{where}.integrator",
            f"{name} integrates a continuous controller: not with sample_time (use rk4)",
        )
    if method.adaptive and noise:
        raise DesignError(
            f"{where}.integrator", f"{name} integrates a continuous loop: not with noise (use rk4)"
        )
    return name, tolerances[0], tolerances[1]


def _limits(table: Any, model: ErrorModel, field: str) -> dict[str, tuple[float, float]]:
    if table is None:
        return {}
    if not isinstance(table, Mapping):
        raise DesignError(field, "expected a table {input = [low, high]}")
    limits = {}
    for key, pair in table.items():
        if key not in model.input_names:
            raise DesignError(
                f"{field}.{key}", f"unknown input (one of: {', '.join(model.input_names)})"
            )
        limits[key] = _limit_pair(pair, f"{field}.{key}")
    return limits


def _sample_time(value: Any, dt: float, duration: float, field: str) -> float | None:
    if value is None:
        return None
    sample = finite_number(value, field)
    if sample > duration:
        raise DesignError(field, f"{sample:g} s is longer than the run ({duration:g} s)")
    ratio = sample / dt
    if not sample > 0 or round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise DesignError(field, f"must be a positive multiple of dt = {dt:g} s, got {sample:g}")
    return sample


def _noise(table: Any, model: ErrorModel, field: str) -> tuple[dict[str, float], int]:
    if table is None:
        return {}, 0
    if not isinstance(table, Mapping):
        raise DesignError(field, "expected a table { std = { state = sigma }, seed = N }")
    for key in table:
        if key not in ("std", "seed"):
            raise DesignError(f"{field}.{key}", "unknown key (allowed: seed, std)")
    seed = whole_number(table.get("seed", 0), f"{field}.seed", 0)
    std = table.get("std", {})
    if not isinstance(std, Mapping):
        raise DesignError(f"{field}.std", "expected a table {state = sigma}")
    out = {}
    for key, value in std.items():
        if key not in model.state_names:
            raise DesignError(
                f"{field}.std.{key}", f"unknown state (one of: {', '.join(model.state_names)})"
            )
        out[key] = _noise_level(value, f"{field}.std.{key}")
    return out, seed


def _limit_pair(pair: Any, field: str) -> tuple[float, float]:
    """An actuator's [low, high]: two finite numbers, low below high."""
    low, high = _vector(pair, 2, field)
    if not low < high:
        raise DesignError(field, f"lower limit {low:g} is not below upper limit {high:g}")
    return low, high


def _noise_level(value: Any, field: str) -> float:
    """A noise standard deviation: a finite number >= 0."""
    sigma = finite_number(value, field)
    if sigma < 0:
        raise DesignError(field, "must be >= 0")
    return sigma
