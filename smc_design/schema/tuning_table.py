"""``[tuning]``: its keys, their types and ranges, defined and checked once, when the design
is loaded. What needs the law or a simulation (whether a bound keeps the design valid, whether
an integrator can be folded into the compiled objective) is checked by `smc_design.tune`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from ..core.errors import DesignError, reject_unknown_keys
from ..core.integrators import METHODS as INTEGRATORS
from ..core.numbers import finite_interval, finite_number
from ..models import ModelParameter, Plant

__all__ = [
    "DEFAULT_WEIGHTS",
    "MAX_CANDIDATE_STEPS",
    "MAX_ROBUST_SAMPLES",
    "ROBUST_KEYS",
    "TUNING_KEYS",
    "check_candidate_steps",
    "check_tuning_table",
    "merged_scenario",
]

TUNING_KEYS = frozenset({"parameters", "weights", "scenarios", "run", "robust"})
ROBUST_KEYS = frozenset({"samples", "risk"})
DEFAULT_WEIGHTS = {
    "itae": 1.0,
    "effort": 1e-3,
    "chattering": 1e-2,
    "convergence_time": 0.0,
    "max_error": 0.0,
}
"""The metrics the objective may weigh, and their weights when ``[tuning] weights`` does not
give them."""
MAX_ROBUST_SAMPLES = 1000  # per scenario and candidate: beyond, one generation takes minutes
MAX_CANDIDATE_STEPS = 5_000_000
"""Closed-loop steps of one tuning candidate (each scenario's duration/dt, times the robust
samples): about 2.5 s of one core here (robust tuning of 200 samples over two 10 s scenarios
is 4e6); a generation evaluates 15 candidates per tuned gain."""


def check_tuning_table(
    table: Mapping[str, Any],
    parameters: Mapping[str, float],
    plant: Plant,
    constraints: Mapping[str, ModelParameter],
    scenario: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``[tuning]`` table, checked: every key known and of its type, bounds of declared
    gains, weights of known metrics, scenarios a list of tables, ``robust`` a table; with the
    design's ``scenario`` table, a candidate's work within `MAX_CANDIDATE_STEPS`.

    Raises
    ------
    DesignError
        Naming the key (``tuning.weights.itae``, ``tuning.scenarios[1]``, ...).

    Examples
    --------
    >>> from smc_design.models import unicycle
    >>> check_tuning_table({"parameters": {"k": [1, 5]}}, {"k": 2.0}, unicycle().plant, {})
    {'parameters': {'k': [1, 5]}}
    >>> check_tuning_table({"weights": "x"}, {}, unicycle().plant, {})
    Traceback (most recent call last):
    ...
    smc_design.DesignError: tuning.weights: expected a table {metric = weight}...
    """
    if not table:
        return {}
    reject_unknown_keys(table, TUNING_KEYS, "tuning")
    if "run" in table and not isinstance(table["run"], bool):
        raise DesignError("tuning.run", "expected true or false (tune in `smc-design run`)")
    if "parameters" in table:
        _check_bounds(table["parameters"], parameters, plant, constraints)
    if "weights" in table:
        _check_weights(table["weights"])
    if "scenarios" in table:
        _check_scenarios(table["scenarios"])
    if "robust" in table:
        _check_robust(table["robust"])
    if isinstance(scenario, Mapping):
        check_candidate_steps(table, scenario)
    return dict(table)


def merged_scenario(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """A tuning scenario: ``override`` over the design's scenario. One that switches to a
    fixed-step integrator drops the adaptive method's tolerances (they have no meaning
    there, and no TOML value could unset them).

    Examples
    --------
    >>> merged_scenario({"integrator": "cvodes", "rtol": 1e-9, "dt": 0.01}, {"integrator": "rk4"})
    {'integrator': 'rk4', 'dt': 0.01}
    """
    merged = {**base, **override}
    method = INTEGRATORS.get(str(merged.get("integrator", "rk4")))
    if method is not None and not method.adaptive and "integrator" in override:
        for key in ("rtol", "atol"):
            if key not in override:
                merged.pop(key, None)
    return merged


def _check_bounds(
    bounds: Any,
    parameters: Mapping[str, float],
    plant: Plant,
    constraints: Mapping[str, ModelParameter],
) -> None:
    if not isinstance(bounds, Mapping) or not bounds:
        raise DesignError("tuning.parameters", "expected a non-empty table {name = [low, high]}")
    for key, pair in bounds.items():
        where = f"tuning.parameters.{key}"
        if key in plant.parameters:
            raise DesignError(
                where,
                f"{key!r} is a parameter of the simulated plant only ([plant] parameters):"
                " the controller has no such gain to tune",
            )
        if key not in parameters:
            raise DesignError(where, f"unknown parameter {key!r}")
        if key in constraints:
            raise DesignError(
                where,
                f"{key!r} is the model's {constraints[key].meaning}, not a gain: the"
                " controller's knowledge of the robot is not tuned (give the simulated"
                " robot other values in [plant] parameters)",
            )
        low, high = finite_interval(pair, where)
        _check_searchable(low, high, where)


_SEARCHABLE_WIDTH = 1e-9
"""The narrowest tuning range, relative to its largest end: narrower, a search cannot place
its candidates inside it (the floats there are a handful)."""


def _check_searchable(low: float, high: float, where: str) -> None:
    """Refuse a range whose width is not a finite number, or too narrow to search."""
    width = high - low
    if not math.isfinite(width):
        raise DesignError(
            where,
            f"[{low:g}, {high:g}]: its width overflows (wider than the largest float):"
            " name a range the search can scale",
        )
    if width < _SEARCHABLE_WIDTH * max(abs(low), abs(high)):
        raise DesignError(
            where,
            f"[{low!r}, {high!r}] is narrower than {_SEARCHABLE_WIDTH:g} of its ends: too few"
            " floats to search between; fix the parameter in [parameters] instead",
        )


def _check_weights(weights: Any) -> None:
    if not isinstance(weights, Mapping):
        raise DesignError(
            "tuning.weights",
            f"expected a table {{metric = weight}} (metrics: {', '.join(DEFAULT_WEIGHTS)})",
        )
    for key, value in weights.items():
        where = f"tuning.weights.{key}"
        if key not in DEFAULT_WEIGHTS:
            raise DesignError(where, f"unknown metric (one of: {', '.join(DEFAULT_WEIGHTS)})")
        if finite_number(value, where) < 0:
            raise DesignError(where, "must be >= 0")
    if not any(float(weights.get(k, w)) for k, w in DEFAULT_WEIGHTS.items()):
        raise DesignError("tuning.weights", "every weight is 0: the objective would be constant")


def _check_scenarios(scenarios: Any) -> None:
    if not isinstance(scenarios, list):
        raise DesignError(
            "tuning.scenarios",
            f"expected a list of scenario tables, got {type(scenarios).__name__}",
        )
    for i, override in enumerate(scenarios):
        if not isinstance(override, Mapping):
            raise DesignError(
                f"tuning.scenarios[{i}]",
                f"expected a table of [scenario] keys, got {type(override).__name__}",
            )


def check_candidate_steps(table: Mapping[str, Any], scenario: Mapping[str, Any]) -> None:
    """Refuse a tuning whose candidates each run more than `MAX_CANDIDATE_STEPS` steps,
    naming the longest scenario's field (a value that is not a number is left to the check
    of the scenario itself). Called when tuning starts (`smc_design.studies.tuning_spec`):
    a design with a long [scenario] still loads and simulates."""
    overrides = table.get("scenarios") or [{}]
    robust = table.get("robust")
    samples = robust.get("samples", 32) if isinstance(robust, Mapping) else 1
    steps = [_steps(merged_scenario(scenario, o)) for o in overrides]
    total = sum(steps) * samples
    if not total > MAX_CANDIDATE_STEPS:
        return
    longest = max(range(len(steps)), key=steps.__getitem__)
    override = overrides[longest]
    key = "duration" if "duration" in override or "dt" not in override else "dt"
    where = f"tuning.scenarios[{longest}].{key}" if key in override else f"scenario.{key}"
    times = f", times {samples} [tuning] robust samples" if robust is not None else ""
    shown = f"{total:.0f}" if total < 1e15 else f"{total:.3g}"
    raise DesignError(
        where,
        f"a tuning candidate runs {shown} closed-loop steps (its scenarios' duration/dt"
        f"{times}): at most {MAX_CANDIDATE_STEPS:.0e} (a shorter run or a larger dt"
        f"{', or fewer samples' if robust is not None else ''})",
    )


def _steps(scenario: Mapping[str, Any]) -> float:
    """duration/dt of a scenario table; 0 where either is not a positive finite number (the
    scenario's own check refuses it by name).

    Examples
    --------
    >>> _steps({"duration": 2, "dt": 0.01}), _steps({"duration": "x"}), _steps({"dt": 10**400})
    (200.0, 0.0, 0.0)
    """
    values = []
    for value in (scenario.get("duration", 10.0), scenario.get("dt", 1e-3)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return 0.0
        try:
            values.append(float(value))
        except OverflowError:  # an integer beyond a double
            return 0.0
    duration, dt = values
    if not (math.isfinite(duration) and math.isfinite(dt) and duration > 0 and dt > 0):
        return 0.0
    return duration / dt


def _check_robust(robust: Any) -> None:
    where = "tuning.robust"
    if not isinstance(robust, Mapping):
        raise DesignError(where, 'expected a table { samples = N, risk = "cvar90" }')
    reject_unknown_keys(robust, ROBUST_KEYS, where)
    samples = robust.get("samples", 32)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        shown = (
            repr(samples)
            if not isinstance(samples, int) or samples > -(10**18)
            else "a large negative number"
        )
        raise DesignError(f"{where}.samples", f"expected an integer >= 1, got {shown}")
    if samples > MAX_ROBUST_SAMPLES:
        shown = str(samples) if samples < 10**18 else "more than 10^18"
        raise DesignError(
            f"{where}.samples",
            f"{shown} samples per candidate and scenario: at most {MAX_ROBUST_SAMPLES}",
        )
    if not isinstance(robust.get("risk", "cvar90"), str):
        raise DesignError(f"{where}.risk", "expected the name of a risk measure")
