"""Gain tuning by optimization on the real closed loop (limits, disturbances, several scenarios).

The ``[tuning]`` table of a design names the parameters that may move and their bounds, the
objective weights and the scenarios (each the design's ``[scenario]`` with some fields
overridden). The objective is the mean over the scenarios of the weighted metrics,
by default ``ITAE + 1e-3 effort + 1e-2 chattering`` (convergence time and max error may be
weighted too, for the derivative-free method); a run that diverges costs `DIVERGED_COST`.
Method ``differential_evolution`` evaluates each generation as one compiled batch on every
core; method ``ipopt`` differentiates the symbolic rollout.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, MutableMapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomlkit
from tomlkit.exceptions import ParseError
from tomlkit.items import InlineTable, Item

from ..core.errors import DesignError, caller_stacklevel, forget_signals
from ..core.integrators import METHODS as INTEGRATORS
from ..core.numbers import finite_number, plain_number
from ..models.plants import Plant
from ..output.files import output_file
from ..output.toml_writer import toml_item
from ..schema.cascade import outer_design_file
from ..schema.design import Design, GainConditionWarning, as_design, load_design
from ..schema.scenario import Scenario, parse_scenario
from ..schema.sources import DesignSource, builtin_text
from ..schema.tuning_table import DEFAULT_WEIGHTS, check_candidate_steps, merged_scenario
from ..schema.uncertainty import plant_parameter_names
from ..simulation.batch import Batch
from ..simulation.loop import ClosedLoop
from .certificates import RISK_MEASURES, clopper_pearson, risk_measure
from .interrupts import handling_ctrl_c

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "COMPARISON_SAMPLES",
    "GROUP_STEPS",
    "METHODS",
    "FlatObjectiveWarning",
    "RobustSpec",
    "TuningResult",
    "TuningSpec",
    "check_tuned_design",
    "robust_comparison_lines",
    "tune",
    "tuning_spec",
    "write_tuned_design",
]

METHODS = ("differential_evolution", "ipopt")
ABS_SMOOTHING = 1e-4  # |z| -> sqrt(z^2 + eps^2) in the gradient method: bounded derivatives
# Piecewise constant or a max over the run: no gradient worth following.
WITHOUT_GRADIENT = ("convergence_time", "max_error")
DIVERGED_COST = 1e3


class FlatObjectiveWarning(UserWarning):
    """Every candidate the search evaluated scored the cost of a diverged run: the objective
    was flat, and the search had nothing to follow."""


SCREENING_POINTS = 128  # quasi-random points ranked to choose the gradient method's starts
ITERATIONS_PER_START = 100  # then the gradient method restarts from the next-ranked point
COMPARISON_SAMPLES = 200  # fresh samples per scenario on which robust tuning's report compares
# closed-loop steps of one group of candidates: under a time budget a generation is evaluated
# in groups of about this many steps (a second or two here), the budget checked between them
# and between the blocks of runs inside one, and the best of the groups done is kept
GROUP_STEPS = 2**22
_clock = time.perf_counter  # what the budget is measured with (a test gives its own)

Progress = Callable[[float, float, int], None]  # (fraction of budget, best objective, evaluations)


class _BudgetSpentError(Exception):
    """The time budget ran out inside the search (between two groups or blocks of runs of an
    objective evaluation): `tune` stops and returns the best found so far."""


@dataclass(frozen=True)
class RobustSpec:
    """``[tuning] robust``: minimize a risk measure of the cost over uncertainty samples.

    Attributes
    ----------
    samples
        Samples of the design's ``[uncertainty]`` per scenario, drawn once per tuning run
        (from the tuning seed), so every candidate meets the same ones.
    risk
        ``"mean"`` or ``"cvar90"`` (the mean of the worst 10 % of the samples' costs), see
        `smc_design.studies.certificates.risk_measure`.
    """

    samples: int
    risk: str


@dataclass(frozen=True)
class TuningSpec:
    """What may move (bounds), what counts (weights), on which scenarios, and whether over
    uncertainty samples (`robust`)."""

    bounds: dict[str, tuple[float, float]]
    weights: dict[str, float]
    scenarios: list[Scenario]
    robust: RobustSpec | None = None
    plants: list[Plant] = field(default_factory=list)  # per scenario: its `plant` changes

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """The lower and the upper bounds as arrays, in the order of `bounds`."""
        return (
            np.array([low for low, _ in self.bounds.values()]),
            np.array([high for _, high in self.bounds.values()]),
        )


@dataclass(kw_only=True)
class TuningResult:
    """The outcome of `tune` (the JSON keys of ``smc-design tune --json``)."""

    method: str
    objective_before: float
    objective_after: float
    parameters_before: dict[str, float]
    parameters_after: dict[str, float]
    evaluations: int
    wall_s: float
    seed: int
    interrupted: bool = False
    metrics_before: list[dict[str, float | None]] = field(default_factory=list)
    metrics_after: list[dict[str, float | None]] = field(default_factory=list)
    at_bounds: dict[str, str] = field(default_factory=dict)  # name -> "lower" | "upper"
    # robust tuning: samples, risk, and before/after the risk and P(converged) on its samples
    robust: dict[str, Any] | None = None
    # the time budget ended the search (at a generation's end or inside one), after this many
    # generations (differential evolution) or starts (IPOPT) completed
    budget_ended: bool = False
    generations: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return dict(self.__dict__)


def _invalid_at(design: Design, name: str, value: float) -> str:
    """Why the design is invalid with parameter ``name`` set to ``value`` ('' if it is valid):
    a gain that must be positive, a decoupling matrix that loses authority, ..."""
    document = {**design.document, "parameters": {**design.parameters, name: value}}
    try:
        with warnings.catch_warnings():  # a bound is not the design: no gain warnings for it
            warnings.simplefilter("ignore", GainConditionWarning)
            load_design(document).derive()
    except DesignError as exc:
        return str(exc)
    return ""


def tuning_spec(design: Design) -> TuningSpec:
    """Validate the design's ``[tuning]`` table.

    Raises
    ------
    DesignError
        For a missing or empty table, an unknown key or parameter, bounds out of order or
        violating validity (a gain's lower bound <= 0), non-positive weights, bad scenarios.
    """
    table = design.tuning
    if not table or not table.get("parameters"):
        raise DesignError(
            "tuning.parameters",
            "missing: name the parameters that may move,"
            " e.g. [tuning] parameters = { k1 = [1, 100] }",
        )
    bounds = {}
    for name, pair in table["parameters"].items():
        low, high = (float(v) for v in pair)  # checked finite and ordered at load
        for value in (low, high, *((0.0,) if low < 0 < high else ())):
            reason = _invalid_at(design, name, value)
            if reason:
                raise DesignError(
                    f"tuning.parameters.{name}",
                    f"{name} = {value:g} (a point of"
                    f" the bounds) makes the design invalid: {reason}",
                )
        bounds[name] = (low, high)
    weights = {**DEFAULT_WEIGHTS, **{k: float(v) for k, v in (table.get("weights") or {}).items()}}
    if design.scenario is None:
        raise DesignError("scenario", "missing: tuning runs the design's [scenario]")
    base = dict(design.document.get("scenario", {}))
    check_candidate_steps(table, base)
    overrides = table.get("scenarios") or [{}]
    scenarios = [
        parse_scenario(
            merged_scenario(base, {k: v for k, v in o.items() if k != "plant"}),
            design.model,
            f"tuning.scenarios[{i}]",
        )
        for i, o in enumerate(overrides)
    ]
    plants = [_scenario_plant(design, o.get("plant"), i) for i, o in enumerate(overrides)]
    robust = _robust_spec(design, table.get("robust"))
    changed = [i for i, o in enumerate(overrides) if "plant" in o]
    if robust is not None and changed:
        raise DesignError(
            f"tuning.scenarios[{changed[0]}].plant",
            "not with [tuning] robust: robust tuning varies the plant by [uncertainty] plant",
        )
    for i, scenario in enumerate(scenarios):
        method = INTEGRATORS[scenario.integrator]
        if not method.foldable:
            where = "scenario" if i == 0 and overrides == [{}] else f"tuning.scenarios[{i}]"
            raise DesignError(
                f"{where}.integrator",
                f"{method.name} cannot be folded into the compiled tuning objective:"
                " tune with a fixed-step method (rk4, heun, euler)",
            )
    return TuningSpec(bounds, weights, scenarios, robust, plants)


def _scenario_plant(design: Design, table: Any, index: int) -> Plant:
    """The plant of one tuning scenario: the design's, with the scenario's ``plant =
    { parameters = { name = value } }`` (a heavier robot, a weaker motor) applied."""
    if table is None:
        return design.plant
    where = f"tuning.scenarios[{index}].plant"
    if not isinstance(table, Mapping) or set(table) - {"parameters"} or "parameters" not in table:
        raise DesignError(where, "expected { parameters = { name = value } }")
    values = table["parameters"]
    if not isinstance(values, Mapping) or not values:
        raise DesignError(f"{where}.parameters", "expected a non-empty table { name = value }")
    plant = design.plant
    known = plant_parameter_names(plant, design.parameters)
    changes: dict[str, float] = {}
    for name, value in values.items():
        field_name = f"{where}.parameters.{name}"
        if name not in known:
            raise DesignError(
                field_name,
                "not a parameter of the simulated plant's rates"
                f" (one of: {', '.join(known) or 'none'})",
            )
        changes[name] = finite_number(value, field_name)
        constant = design.model.constraints.get(name)
        if constant is not None:
            constant.check(changes[name], field_name)
    own = {n: v for n, v in changes.items() if n in plant.parameters}
    shared = {n: v for n, v in changes.items() if n not in plant.parameters}
    return plant.with_changes(overrides=shared, parameters=own)


def _robust_spec(design: Design, table: Any) -> RobustSpec | None:
    """``[tuning] robust`` (its keys and types checked at load) against the design."""
    if table is None:
        return None
    field_name = "tuning.robust"
    if design.uncertainty is None:
        raise DesignError(
            field_name, "needs the design's [uncertainty] table: it says what the samples vary"
        )
    samples = table.get("samples", 32)
    risk = table.get("risk", "cvar90")
    if risk not in RISK_MEASURES:
        raise DesignError(
            f"{field_name}.risk", f"unknown risk measure {risk!r} (one of: mean, cvar90)"
        )
    return RobustSpec(samples, risk)


class _Objective:
    """The objective over all scenarios for many candidate parameter vectors at once; with
    `TuningSpec.robust`, the risk measure of each scenario's cost over the uncertainty
    samples drawn from ``seed``."""

    def __init__(self, design: Design, spec: TuningSpec, seed: int = 0) -> None:
        self.law = design.derive()
        self.spec = spec
        self.names = list(self.law.parameters)
        self.index = [self.names.index(n) for n in spec.bounds]
        self.base = self.law.parameter_vector()
        self.plant, self.tracking = design.plant, design.tracking
        plants = spec.plants or [design.plant] * len(spec.scenarios)
        self.loops = [
            Batch(ClosedLoop(self.law, sc, None, plant, design.tracking))
            for sc, plant in zip(spec.scenarios, plants)
        ]
        self.seed = seed
        self.runners = []
        if spec.robust is not None:
            from .robustness import SampleRunner

            self.runners = [SampleRunner(design, scenario=sc) for sc in spec.scenarios]
        self.evaluations = 0
        self.best_value = math.inf
        self.best_x: np.ndarray | None = None
        self.deadline: float | None = None  # the budget's end (`check_budget`); None: none

    def check_budget(self) -> None:
        """Raise `_BudgetSpentError` once the deadline has passed (nothing without one)."""
        if self.deadline is not None and _clock() >= self.deadline:
            raise _BudgetSpentError

    def group_size(self) -> int:
        """Candidates per group under a deadline: about `GROUP_STEPS` closed-loop steps (one
        candidate is a run per scenario, per sample with ``[tuning] robust``), and enough
        runs per compiled call for every core."""
        samples = self.spec.robust.samples if self.spec.robust is not None else 1
        per_candidate = samples * sum(sc.steps + 1 for sc in self.spec.scenarios)
        every_core = -(-(os.cpu_count() or 1) // samples)
        return max(1, every_core, GROUP_STEPS // per_candidate)

    def nominal(self) -> _Objective:
        """The same objective without the uncertainty samples, on the same compiled loops
        (robust tuning's comparison), with its own count and best point."""
        other = copy.copy(self)
        other.spec = dataclasses.replace(self.spec, robust=None)
        other.runners = []
        other.evaluations, other.best_value, other.best_x = 0, math.inf, None
        other.deadline = None
        return other

    def full(self, x: np.ndarray) -> np.ndarray:
        rows = np.tile(self.base, (x.shape[0], 1))
        rows[:, self.index] = x
        return rows

    def metrics(self, x: np.ndarray) -> list[dict[str, np.ndarray]]:
        rows = self.full(np.atleast_2d(x))
        out = []
        for loop, scenario in zip(self.loops, self.spec.scenarios):
            self.check_budget()
            values, bad = loop.run_metrics(rows, [scenario] * len(rows))
            values = {k: np.where(np.isfinite(bad), np.nan, v) for k, v in values.items()}
            out.append(values)
        return out

    def cost(self, values: dict[str, np.ndarray], scenario: Scenario) -> np.ndarray:
        """The weighted metrics of runs (any shape); a diverged run costs `DIVERGED_COST`."""
        # a run that never settles counts as settling at its end, not as diverged
        unsettled = np.isfinite(values["itae"]) & np.isnan(values["convergence_time"])
        settle = np.where(unsettled, scenario.duration, values["convergence_time"])
        values = {**values, "convergence_time": settle}
        used = [k for k, w in self.spec.weights.items() if w]
        with np.errstate(over="ignore", invalid="ignore"):
            cost = sum(self.spec.weights[k] * values[k] for k in used)
        finite = np.all([np.isfinite(values[k]) for k in used], axis=0)
        if np.any(finite & ~np.isfinite(cost)):  # not a diverged run: the weights overflow
            largest = max(self.spec.weights[k] for k in used)
            raise DesignError(
                "tuning.weights",
                f"the weighted sum overflows for runs whose metrics are finite (weights up to"
                f" {largest:g}): scale the weights down",
            )
        return np.where(np.isfinite(cost), cost, DIVERGED_COST)

    def robust_metrics(self, x: np.ndarray) -> list[dict[str, np.ndarray]]:
        """Per scenario: metric -> (candidates, samples) over the uncertainty samples."""
        rows = self.full(np.atleast_2d(x))
        assert self.spec.robust is not None
        return [
            runner.evaluate(rows, self.seed, self.spec.robust.samples, between=self.check_budget)[0]
            for runner in self.runners
        ]

    def robust_figures(
        self, x: np.ndarray, count: int | None = None, stream: str = "tuning"
    ) -> list[dict[str, Any]]:
        """Per candidate: the risk of its cost and the share of the samples converged by the
        horizon (with its Clopper-Pearson interval), over every scenario's samples: the
        tuning's own, or ``count`` samples of another ``stream``."""
        assert self.spec.robust is not None
        x = np.atleast_2d(x)
        count = self.spec.robust.samples if count is None else count
        rows = self.full(x)
        risks, converged = [], []
        horizon = self.runners[0].uncertainty.horizon
        for runner, scenario in zip(self.runners, self.spec.scenarios):
            values, _ = runner.evaluate(rows, self.seed, count, stream=stream)
            risks.append(risk_measure(self.cost(values, scenario), self.spec.robust.risk))
            settle = np.nan_to_num(values["convergence_time"], nan=np.inf)
            converged.append(settle <= horizon + 1e-12)
        risk = np.mean(risks, axis=0)
        hits = np.concatenate(converged, axis=1)
        out = []
        for k in range(len(x)):
            low, high = clopper_pearson(int(hits[k].sum()), hits.shape[1], 0.95)
            out.append(
                {
                    "risk": float(risk[k]),
                    "p_converged": float(hits[k].mean()),
                    "p_converged_interval": [low, high],
                }
            )
        return out

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The objective of each row of ``x``. Under a `deadline`, in groups (`group_size`):
        `_BudgetSpentError` past the deadline, the best of the groups evaluated in full kept."""
        x = np.atleast_2d(x)
        if self.deadline is None:
            return self._evaluate(x)
        size = self.group_size()
        return np.concatenate([self._evaluate(x[lo : lo + size]) for lo in range(0, len(x), size)])

    def _evaluate(self, x: np.ndarray) -> np.ndarray:
        self.check_budget()
        total = np.zeros(len(x))
        if self.spec.robust is not None:
            for values, scenario in zip(self.robust_metrics(x), self.spec.scenarios):
                total += risk_measure(self.cost(values, scenario), self.spec.robust.risk)
            samples = self.spec.robust.samples
        else:
            for values, scenario in zip(self.metrics(x), self.spec.scenarios):
                total += self.cost(values, scenario)
            samples = 1
        total /= len(self.loops)
        self.evaluations += len(x) * len(self.loops) * samples
        k = int(np.argmin(total))
        if total[k] < self.best_value:
            self.best_value, self.best_x = float(total[k]), x[k].copy()
        return total


def _smoothed_law(law: Any) -> Any:
    """The law with |z| replaced by sqrt(z^2 + eps^2), so |s|^r has a bounded derivative."""
    import dataclasses

    import sympy

    def smooth(e: sympy.Expr) -> sympy.Expr:
        return e.replace(sympy.Abs, lambda z: sympy.sqrt(z**2 + ABS_SMOOTHING**2))

    return dataclasses.replace(
        law,
        inputs={n: smooth(e) for n, e in law.inputs.items()},
        controller_states={n: smooth(e) for n, e in law.controller_states.items()},
    )


def _gradient_objective(objective: _Objective, spec: TuningSpec) -> tuple[Any, Any]:
    """The objective as one CasADi expression of the tuned parameters scaled to [0, 1]: the
    folded RK4 rollout of every scenario, |s| smoothed. Scaling makes gains of 1 and of 500
    equally easy steps for the limited-memory Hessian."""
    import casadi

    law = _smoothed_law(objective.law)
    low, high = spec.box()
    z = casadi.MX.sym("z", len(objective.index))
    p = casadi.MX(objective.base)
    for k, i in enumerate(objective.index):
        p[i] = low[k] + (high[k] - low[k]) * z[k]
    total = 0
    plants = spec.plants or [objective.plant] * len(spec.scenarios)
    for scenario, plant in zip(spec.scenarios, plants):
        loop = ClosedLoop(law, scenario, False, plant, objective.tracking)
        samples = scenario.steps + 1
        final = loop.step_with_metrics().fold(samples)(
            casadi.DM(loop.metric_start(scenario)),
            casadi.DM(loop.time_grid()[None, :]),
            casadi.DM(loop.noise(scenario.noise_seed)),
            casadi.DM(loop.update_flags()[None, :]),
            casadi.repmat(p, 1, samples),
        )
        acc, layout = loop.accumulator(final), loop.accumulator_layout
        total += (
            spec.weights["itae"] * layout.part(acc, "itae")
            + spec.weights["effort"] * layout.part(acc, "effort")
            + spec.weights["chattering"] * layout.part(acc, "variation") / scenario.duration
        )
    return z, total / len(spec.scenarios)


MAX_GRADIENT_BYTES = 2 * 2**30  # what IPOPT's taped rollout may take in memory


def gradient_memory(design: Design, spec: TuningSpec) -> list[int]:
    """Bytes that the reverse-mode gradient of each scenario's rollout keeps: one copy of the
    step's inputs, outputs and every intermediate value per step (measured: 4.6 kB a step
    for paper_nsmc, estimated 4.5 kB)."""
    law = _smoothed_law(design.derive())
    sizes = []
    plants = spec.plants or [design.plant] * len(spec.scenarios)
    for scenario, plant in zip(spec.scenarios, plants):
        step = ClosedLoop(law, scenario, False, plant, design.tracking).step_with_metrics()
        per_step = 8 * (step.n_instructions() + step.nnz_in() + step.nnz_out())
        sizes.append(per_step * (scenario.steps + 1))
    return sizes


def _check_gradient_memory(design: Design, spec: TuningSpec) -> None:
    sizes = gradient_memory(design, spec)
    if sum(sizes) <= MAX_GRADIENT_BYTES:
        return
    i = int(np.argmax(sizes))
    overrides = design.document.get("tuning", {}).get("scenarios") or [{}]
    # the field that sets the duration: the tuning scenario's own, or the [scenario] it keeps
    own = isinstance(overrides[i], Mapping) and "duration" in overrides[i]
    where = f"tuning.scenarios[{i}]" if own else "scenario"
    steps = spec.scenarios[i].steps
    raise DesignError(
        f"{where}.duration",
        f"IPOPT keeps every step of the rollouts for its gradient: about"
        f" {sum(sizes) / 2**30:.1f} GB ({steps} steps here), at most"
        f" {MAX_GRADIENT_BYTES / 2**30:.0f} GB: shorten the scenario, raise dt, or tune with"
        " method='differential_evolution' (it keeps only metrics)",
    )


def _starting_points(
    objective: _Objective, start: np.ndarray, spec: TuningSpec, seed: int
) -> list[np.ndarray]:
    """Where the local method starts, best first (in the [0, 1] scaling): the design's own
    parameters and a scrambled Sobol sample over the bounds, ranked by the true objective on
    the compiled batch simulator (one batch: about a second). A local method started from
    the design alone ends in the nearest of the objective's several basins."""
    from scipy.stats import qmc

    low, high = spec.box()
    sample = qmc.Sobol(len(low), scramble=True, seed=seed).random(SCREENING_POINTS)
    points = np.vstack([np.clip((start - low) / (high - low), 0.0, 1.0), sample])
    values = objective(low + (high - low) * points)
    return [points[i] for i in np.argsort(values, kind="stable")]


@contextlib.contextmanager
def _noticing_ctrl_c() -> Iterator[list[bool]]:
    """CasADi turns a Ctrl-C inside IPOPT into a failed solve ("NonIpopt_Exception_Thrown")
    and returns: record the key press so that the caller can stop as the user asked."""
    pressed: list[bool] = []

    def press(count: int) -> None:
        pressed.append(True)
        raise KeyboardInterrupt

    with handling_ctrl_c(press):
        yield pressed


def _ipopt(
    objective: _Objective,
    spec: TuningSpec,
    start: np.ndarray,
    deadline: float,
    seed: int,
    starts: int | None,
    report: Callable[[], bool],
    completed: list[int],
) -> bool:
    """Gradient-based: IPOPT (limited-memory Hessian) on `_gradient_objective`, restarted from
    `_starting_points` until the deadline or ``starts`` starts; every solution is judged by
    the true (unsmoothed) objective, whatever the budget. Counts the starts done in
    ``completed``; returns whether the deadline ended the search."""
    import casadi

    z, total = _gradient_objective(objective, spec)
    low, high = spec.box()
    starting_points = _starting_points(objective, start, spec, seed)
    report()  # the screening is done: show its best before the first, longer, local solve
    for k, z0 in enumerate(starting_points):
        remaining = deadline - _clock()
        if starts is None and remaining <= 1.0:
            return True
        if starts is not None and k >= starts:
            return False
        options = {
            "ipopt.hessian_approximation": "limited-memory",
            "ipopt.print_level": 0,
            "ipopt.max_wall_time": max(remaining, 1.0) if starts is None else 1e6,
            "ipopt.tol": 1e-8,
            "ipopt.max_iter": ITERATIONS_PER_START,
            "print_time": False,
            "ipopt.sb": "yes",
        }
        solver = casadi.nlpsol("tune", "ipopt", {"x": z, "f": total}, options)
        with _noticing_ctrl_c() as pressed:
            found = solver(x0=z0, lbx=0.0, ubx=1.0)
        stats = solver.stats()
        objective.evaluations += (
            stats.get("n_call_nlp_f", 0) + stats.get("n_call_nlp_grad_f", 0)
        ) * len(spec.scenarios)
        solution = low + (high - low) * np.clip(np.asarray(found["x"]).ravel(), 0.0, 1.0)
        kept, objective.deadline = objective.deadline, None  # a solution is always judged
        objective(solution[None, :])
        objective.deadline = kept
        completed[0] += 1
        if pressed:
            raise KeyboardInterrupt
        if report():
            return True
    return False


def _scalar_metrics(objective: _Objective, x: np.ndarray) -> list[dict[str, float | None]]:
    return [
        {k: (None if not np.isfinite(v[0]) else float(v[0])) for k, v in m.items()}
        for m in objective.metrics(x)
    ]


def tune(
    design: Design | str,
    method: str = "differential_evolution",
    budget: float = 60.0,
    seed: int = 0,
    progress: Progress | None = None,
    generations: int | None = None,
) -> TuningResult:
    """Tune the design's parameters within its ``[tuning]`` bounds.

    Parameters
    ----------
    design
        A `Design`, a path or a built-in name, with a ``[tuning]`` table.
    method
        One of `METHODS`.
    budget
        Wall-clock seconds (compilation included).
    seed
        Makes the search reproducible.
    progress
        Called after each generation with (fraction of the work done: of the budget, or of
        the ``generations`` when given; best objective, runs).
    generations
        Stop after this many generations (differential evolution) or starts (IPOPT) instead
        of at the time budget: with the same seed the result is then identical from run to
        run (a time budget fits a machine-dependent number of them).

    Returns
    -------
    TuningResult
        ``interrupted`` is True when Ctrl-C stopped the search (the best so far is returned).

    Examples
    --------
    >>> tuning_spec(load_design("paper_nsmc")).bounds["k1"]  # what tune("paper_nsmc") may move
    (1.0, 50.0)
    """
    from scipy.optimize import differential_evolution

    start = _clock()
    design = as_design(design)
    if method not in METHODS:
        raise DesignError("method", f"unknown method {method!r} (one of: {', '.join(METHODS)})")
    budget, seed, generations = (plain_number(v) for v in (budget, seed, generations))
    if isinstance(budget, bool) or not (
        isinstance(budget, (int, float)) and math.isfinite(budget) and budget > 0
    ):
        raise DesignError("budget", f"must be a positive number of seconds, got {budget!r}")
    spec = tuning_spec(design)
    if method == "ipopt" and spec.robust is not None:
        raise DesignError(
            "tuning.robust",
            "robust tuning evaluates many samples per candidate: tune it with"
            " method='differential_evolution'",
        )
    if method == "ipopt":
        for key in WITHOUT_GRADIENT:
            if spec.weights[key]:
                raise DesignError(
                    f"tuning.weights.{key}",
                    "has no gradient (piecewise constant in the gains): tune it with"
                    " method='differential_evolution'",
                )
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        shown = repr(seed) if not isinstance(seed, int) or abs(seed) < 10**18 else "a huge number"
        raise DesignError("seed", f"expected an integer in [0, 2^32), got {shown}")
    if method == "ipopt":
        _check_gradient_memory(design, spec)
    objective = _Objective(design, spec, seed)
    before_x = objective.base[objective.index]
    before = float(objective(before_x[None, :])[0])
    bounds = list(spec.bounds.values())

    if generations is not None and (
        isinstance(generations, bool) or not isinstance(generations, int) or generations < 1
    ):
        raise DesignError("generations", f"must be a positive integer, got {generations!r}")

    completed = [0]  # generations finished (robust tuning's nominal comparison runs as many)
    ended = [False]  # the time budget ended the search

    def stop(intermediate_result: Any = None) -> bool:
        used = (_clock() - start) / budget
        if progress is not None:
            # under a generation count the work is counted in generations, not in seconds
            done = used if generations is None else completed[0] / generations
            progress(min(done, 1.0), objective.best_value, objective.evaluations)
        ended[0] = generations is None and used >= 1.0
        return ended[0]

    def counting(callback: Callable[..., bool]) -> Callable[..., bool]:
        def counted(intermediate_result: Any = None) -> bool:
            completed[0] += 1
            return callback(intermediate_result)

        return counted

    interrupted = False
    if generations is None:  # the budget is checked inside the generations too
        objective.deadline = start + budget
    try:
        if method == "ipopt":
            deadline = start + budget
            ended[0] = _ipopt(
                objective, spec, before_x, deadline, seed, generations, stop, completed
            )
        else:
            differential_evolution(
                lambda x: objective(np.atleast_2d(x.T)),  # scipy passes (n_parameters, candidates)
                bounds,
                callback=counting(stop),
                **_evolution_options(seed, generations, before_x, spec),
            )
    except KeyboardInterrupt:
        interrupted = True
        forget_signals()  # handled here: the best so far is the result, not an interruption
    except _BudgetSpentError:  # inside a generation: the best of what was evaluated in full
        ended[0] = True
    objective.deadline = None
    nominal = None
    best = objective.best_x if objective.best_x is not None else before_x
    try:
        if spec.robust is not None and not interrupted and completed[0]:
            nominal = _nominal_optimum(objective, completed[0], before_x)
        robust = _robust_report(objective, before_x, best, nominal)
    except KeyboardInterrupt:
        # after the search: its best is the result, without the comparison on fresh samples
        # (a Ctrl-C there had thrown the whole tuning away)
        interrupted = True
        forget_signals()
        robust = _robust_report(objective, before_x, best, None)
    after = dict(zip(spec.bounds, (float(v) for v in best)))
    at_bounds = _at_bounds(after, spec)
    found = objective.best_value if objective.best_x is not None else before
    if before == DIVERGED_COST and found == DIVERGED_COST:
        # a search that stopped on its own after a generation, "done", had found nothing
        warnings.warn(
            FlatObjectiveWarning(
                f"tuning: every candidate scored {DIVERGED_COST:g}, the cost of a diverged"
                f" run, over {objective.evaluations} runs: the search had nothing to follow"
                " and the gains are the design's. A run that fails whatever the gains"
                " (a fail_when that holds at the start, an [uncertainty] initial state beyond"
                " it) makes every candidate's cost the same: narrow the ranges, or the risk"
            ),
            stacklevel=caller_stacklevel(),
        )
    return TuningResult(
        method=method,
        objective_before=before,
        objective_after=objective.best_value if objective.best_x is not None else before,
        parameters_before={k: float(design.parameters[k]) for k in spec.bounds},
        parameters_after=after,
        evaluations=objective.evaluations,
        wall_s=_clock() - start,
        seed=seed,
        interrupted=interrupted,
        metrics_before=_scalar_metrics(objective, before_x[None, :]),
        metrics_after=_scalar_metrics(objective, best[None, :]),
        at_bounds=at_bounds,
        robust=robust,
        budget_ended=ended[0] and not interrupted,
        generations=completed[0],
    )


def _robust_report(
    objective: _Objective,
    before: np.ndarray,
    after: np.ndarray,
    nominal: np.ndarray | None,
) -> dict | None:
    """The robust tuning's figures on its own samples, and the comparison of the design's,
    the nominally tuned and the robustly tuned gains on fresh samples (`COMPARISON_SAMPLES`
    per scenario of the study stream)."""
    robust = objective.spec.robust
    if robust is None:
        return None
    if np.array_equal(before, after):  # nothing better found (a budget spent at once): once
        figures = objective.robust_figures(before[None, :])[0]
        own = [figures, dict(figures)]
    else:
        own = objective.robust_figures(np.vstack([before, after]))
    report: dict[str, Any] = {
        "samples": robust.samples,
        "risk": robust.risk,
        "seed": objective.seed,
        "before": own[0],
        "after": own[1],
        "comparison": None,
    }
    if nominal is None:
        return report
    names = list(objective.spec.bounds)
    fresh = objective.robust_figures(
        np.vstack([before, nominal, after]), COMPARISON_SAMPLES, stream="study"
    )
    report["comparison"] = {
        "samples": COMPARISON_SAMPLES,
        "stream": "study",
        "seed": objective.seed,
        "design": fresh[0],
        "nominal": {**fresh[1], "parameters": dict(zip(names, map(float, nominal)))},
        "robust": fresh[2],
    }
    return report


def _nominal_optimum(robust: _Objective, generations: int, start: np.ndarray) -> np.ndarray:
    """The gains a nominal tuning (no uncertainty samples) finds with the same search and
    number of generations: what robust tuning is compared with."""
    from scipy.optimize import differential_evolution

    objective, spec, seed = robust.nominal(), robust.spec, robust.seed
    differential_evolution(
        lambda x: objective(np.atleast_2d(x.T)),
        list(spec.bounds.values()),
        **_evolution_options(seed, generations, start, spec),
    )
    return objective.best_x if objective.best_x is not None else start


def _evolution_options(
    seed: int, generations: int | None, start: np.ndarray, spec: TuningSpec
) -> dict[str, Any]:
    return {
        "vectorized": True,
        "updating": "deferred",
        "seed": seed,
        "popsize": 12,
        "maxiter": generations or 100_000,
        "tol": 0,
        "atol": 0,
        "polish": False,
        "init": "sobol",
        "x0": np.clip(start, *spec.box()),
    }


def _at_bounds(values: dict[str, float], spec: TuningSpec) -> dict[str, str]:
    """The tuned parameters that ended on a bound: the optimum may lie beyond it."""
    out = {}
    for name, value in values.items():
        low, high = spec.bounds[name]
        margin = 1e-6 * (high - low)
        if value <= low + margin:
            out[name] = "lower"
        elif value >= high - margin:
            out[name] = "upper"
    return out


def tuned_design_text(
    design: Design, result: TuningResult, folder: str | os.PathLike[str] | None = None
) -> str:
    """The design file with the tuned values, edited in place.

    The user's text is kept (comments, order, inline tables, dotted and quoted keys): each
    tuned ``[parameters]`` value is replaced wherever it is written, with a comment
    ``tuned; was X`` where TOML allows one; ``[scenario]`` becomes the first tuning scenario
    (so that ``simulate`` of the file reproduces the reported figures); a relative
    ``[outer] design`` path is rewritten to name the same file from ``folder`` (absolute
    without one); a header comment says how the gains were tuned.

    Raises
    ------
    DesignError
        Naming ``parameters.<name>`` when the text would not read back (with tomllib) to
        exactly the reported gains.
    """
    source = _without_tuning_note(_source_text(design))
    plain = tomllib.loads(source)
    document = _parsed(source, design.source)
    own = plain.get("parameters") or {}
    _set_parameters(document, own, design, result)
    left = _set_scenario(document, plain.get("scenario"), design)
    outer_file = outer_design_file(plain, design.source)
    if outer_file is not None:
        document["outer"]["design"] = toml_item(_path_from(outer_file, folder))
    body = tomlkit.dumps(document)
    text = _tuning_note(result, left) + "\n" + body + ("" if body.endswith("\n") else "\n")
    inherited = {k: v for k, v in design.parameters.items() if k not in own}
    _check_tuned_values(text, result, inherited)
    return text


_NOTE_FIRST = "# Tuned by smc-design tune:"
_NOTE_LAST = "# [scenario] is the first tuning scenario, so `smc-design simulate` of this file"
# what an earlier tuning put before a user's own comment on a line it rewrote
_OUR_COMMENT = re.compile(
    r"^(?:tuned[;:] .*?|the first \[tuning\] scenario.*?|as this scenario ran: .*?)(?: -- |$)"
)
_SCENARIO_NOTE = "the first [tuning] scenario"
_KEPT_NOTE = "as this scenario ran: [scenario] is the first one's now"
_NOTE_KEPT = "# [scenario] is the design's own"


def _tuning_note(result: TuningResult, left: str | None = None) -> str:
    """The header comment: method, seed, runs, objective before -> after, robust figures,
    and whether ``[scenario]`` is the first tuning scenario (``left``: why it is not)."""
    last = f"{_NOTE_LAST} reproduces its figures."
    if left is not None:
        last = f"{_NOTE_KEPT}, not the first tuning scenario: {left}."
    return (
        f"{_NOTE_FIRST} method {result.method}, seed {result.seed},"
        f" {result.evaluations} closed-loop runs in {result.wall_s:.1f} s; objective"
        f" {result.objective_before:.6g} -> {result.objective_after:.6g}"
        f"{' (interrupted: best so far)' if result.interrupted else ''}.\n"
        + _robust_note(result)
        + last
    )


def _without_tuning_note(source: str) -> str:
    """``source`` without the header comment of an earlier tuning (a tuned file tuned again
    gets one header, this tuning's)."""
    lines = source.splitlines(keepends=True)
    if not lines or not lines[0].startswith(_NOTE_FIRST):
        return source
    for i, line in enumerate(lines):
        if not line.startswith("#"):
            return source
        if line.startswith((_NOTE_LAST, _NOTE_KEPT)):
            return "".join(lines[i + 1 :]).removeprefix("\n")
    return source


def _parsed(source: str, origin: str) -> tomlkit.TOMLDocument:
    """The design's text as a tomlkit document (its comments and layout kept)."""
    try:
        return tomlkit.parse(source)
    except ParseError as exc:  # tomllib read it: tomlkit should too
        raise DesignError("design", f"{origin}: cannot edit the file in place: {exc}") from exc


def _set_parameters(
    document: tomlkit.TOMLDocument,
    own: Mapping[str, Any],
    design: Design,
    result: TuningResult,
) -> None:
    """Set each tuned value in ``[parameters]``, however the table is written. A tuned
    parameter the file does not set (an outer design's) is added when its value changed."""
    changed = {
        name: value
        for name, value in result.parameters_after.items()
        if name in own or not _same_number(value, design.parameters.get(name))
    }
    if not changed:
        return
    if "parameters" not in document:
        document["parameters"] = tomlkit.table()
    table = document["parameters"]
    notes = {name: _parameter_note(name, design, result, name in own) for name in changed}
    for name, value in changed.items():
        _set_value(table, name, value, f"tuned; {notes[name]}")
    if isinstance(table, InlineTable):  # no comment inside an inline table: one for its line
        _comment_line(table, "tuned: " + ", ".join(f"{n} ({note})" for n, note in notes.items()))


def _parameter_note(name: str, design: Design, result: TuningResult, own: bool) -> str:
    """``was X`` (``; at its upper bound``): the comment of a tuned value, after ``tuned``."""
    was = f"was {design.parameters[name]!r}" + ("" if own else " in the outer design")
    bound = result.at_bounds.get(name)
    return was + (f"; at its {bound} bound" if bound else "")


_TUNING_ONLY = ("plant",)
"""Keys of a tuning scenario that ``[scenario]`` has no place for."""
_ABSENT = {"limits": {}, "disturbance": {}, "noise": {}}
"""A scenario key's absence written out, for a later tuning scenario that must not inherit
what the first one made ``[scenario]``'s (its limits, say)."""


def _set_scenario(
    document: tomlkit.TOMLDocument, written: Mapping[str, Any] | None, design: Design
) -> str | None:
    """Make ``[scenario]`` the first tuning scenario (the design's with its overrides, as the
    tuning ran it): changed and new keys are set in place, keys it drops are removed. Every
    later tuning scenario keeps what it ran: a key it took from the old ``[scenario]`` and
    the first one changed is written into it. Returns why ``[scenario]`` was left as it is
    (a first scenario's plant change, or a key a later one could not be kept without), else
    ``None``."""
    scenarios = list((design.tuning or {}).get("scenarios") or [{}])
    moved = [k for k in scenarios[0] if k in _TUNING_ONLY]
    if moved:
        return f"the first tuning scenario's {moved[0]} = {{ ... }} has no place in it"
    base = dict(design.document.get("scenario") or {})
    merged = merged_scenario(base, scenarios[0])
    kept: list[dict[str, Any]] = []
    for position, other in enumerate(scenarios[1:], start=1):
        keep = _keeping(base, merged, other)
        if isinstance(keep, str):
            return f"tuning scenario {position} would take the first one's {keep}"
        kept.append(keep)
    _rewrite_scenario(document, written or {}, merged)
    for position, keep in enumerate(kept, start=1):
        for key, value in keep.items():
            _set_value(document["tuning"]["scenarios"][position], key, value, _KEPT_NOTE)
    return None


def _keeping(
    base: Mapping[str, Any], merged: Mapping[str, Any], other: Mapping[str, Any]
) -> dict[str, Any] | str:
    """The keys to write into tuning scenario ``other`` so that it runs over ``merged`` what
    it ran over ``base``, or the key that cannot be kept that way (no TOML value means its
    absence: ``sample_time``, ``fail_when``)."""
    before = _present(merged_scenario(dict(base), dict(other)))
    after = _present(merged_scenario(dict(merged), dict(other)))
    keep: dict[str, Any] = {}
    for key in {**before, **after}:
        if key in before and key in after and _same(before[key], after[key]):
            continue
        if key in before:
            keep[key] = before[key]
        elif key in _ABSENT:
            keep[key] = _ABSENT[key]
        else:
            return key
    kept = _present(merged_scenario(dict(merged), {**other, **keep}))
    for key in {**before, **kept}:
        if key not in before or key not in kept or not _same(before[key], kept[key]):
            return key
    return keep


def _present(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """``scenario`` without the keys written as their absence (``limits = {}``)."""
    return {k: v for k, v in scenario.items() if not (k in _ABSENT and v == _ABSENT[k])}


def _rewrite_scenario(
    document: tomlkit.TOMLDocument, written: Mapping[str, Any], merged: Mapping[str, Any]
) -> None:
    """``[scenario]`` edited in place into ``merged``."""
    if "scenario" not in document:
        if not merged:
            return
        document["scenario"] = tomlkit.table()
    table = document["scenario"]
    for key in [k for k in written if k not in merged]:
        del table[key]
    changed = [k for k, v in merged.items() if k not in written or not _same(written[k], v)]
    for key in changed:
        _set_value(table, key, merged[key], _SCENARIO_NOTE)
    if isinstance(table, InlineTable) and changed:
        _comment_line(table, f"{_SCENARIO_NOTE}: {', '.join(changed)}")


def _same(a: Any, b: Any) -> bool:
    """The same TOML value: type and bits (1 is not 1.0, -0.0 is not 0.0)."""
    return repr(a) == repr(b)


def _same_number(a: Any, b: Any) -> bool:
    """Both numbers (not booleans) with the same bits as floats (1 is 1.0, -0.0 is not 0.0)."""
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in (a, b)):
        return False
    try:
        return _same(float(a), float(b))
    except OverflowError:  # an integer beyond the double range
        return False


def _set_value(table: MutableMapping[str, Any], key: str, value: Any, note: str) -> None:
    """Set ``table[key]`` (a table, an inline table or dotted keys) to ``value``, written as
    `toml_item` writes it, with ``# note`` on its line where TOML allows a comment."""
    item, old = toml_item(value), table.get(key)
    if not isinstance(table, InlineTable):
        _commented(item, old, note)
    elif old is None and table.as_string().endswith(" }"):
        item.trivia.trail = " "  # a new key of ``{ a = 1 }`` keeps the space before "}"
    table[key] = item


def _commented(item: Item, old: Any, note: str) -> None:
    """Give ``item`` (to replace ``old``, an item or None) ``# note`` as its line comment,
    the user's own comment of ``old`` kept after it, at the same column when it fits."""
    previous = _user_comment(old)
    item.trivia.comment = f"# {note}" + (f" -- {previous}" if previous else "")
    width = 2
    if isinstance(old, Item) and old.trivia.comment:
        width = len(old.trivia.comment_ws) + len(old.as_string()) - len(item.as_string())
    item.trivia.comment_ws = " " * max(2, width)


def _comment_line(item: Item, note: str) -> None:
    """Set ``# note`` as the line comment of ``item`` (an inline table), the user's kept."""
    previous = _user_comment(item)
    item.trivia.comment = f"# {note}" + (f" -- {previous}" if previous else "")
    item.trivia.comment_ws = item.trivia.comment_ws or "  "


def _user_comment(item: Any) -> str:
    """The comment of ``item``'s line without its ``#`` and an earlier tuning's note."""
    if not isinstance(item, Item) or not item.trivia.comment:
        return ""
    return _OUR_COMMENT.sub("", item.trivia.comment.lstrip("#").strip()).strip()


def _check_tuned_values(text: str, result: TuningResult, inherited: Mapping[str, float]) -> None:
    """Re-read ``text`` with tomllib and refuse it unless every tuned parameter reads back
    exactly as reported (``inherited``: the value of one the file does not set)."""
    try:
        written = tomllib.loads(text).get("parameters", {})
    except tomllib.TOMLDecodeError as exc:
        raise DesignError("tune", f"the tuned file would not be valid TOML: {exc}") from exc
    for name, value in result.parameters_after.items():
        found = written.get(name, inherited.get(name))
        if not _same_number(found, value):
            raise DesignError(
                f"parameters.{name}",
                f"the tuned file would read {found!r}, the tuning found {value!r}: not written",
            )


def _path_from(target: Path, folder: str | os.PathLike[str] | None) -> str:
    """``target`` as a path relative to ``folder`` (absolute without a folder, or across
    drives)."""
    if folder is None:
        return str(target)
    try:
        return os.path.relpath(target, Path(folder).resolve())
    except ValueError:
        return str(target)


def _relative_outer(document: Mapping[str, Any]) -> bool:
    """Whether the document names its outer design by a relative file path."""
    from ..schema.sources import BUILTIN_DESIGNS

    outer = document.get("outer")
    source = outer.get("design") if isinstance(outer, Mapping) else None
    return isinstance(source, str) and source not in BUILTIN_DESIGNS and not os.path.isabs(source)


def _robust_note(result: TuningResult) -> str:
    if not result.robust:
        return ""
    r = result.robust
    text = (
        f"# Robust: minimized the {r['risk']} of the cost over {r['samples']} [uncertainty]"
        f" samples per scenario (seed {r['seed']}); on them {r['risk']}"
        f" {r['before']['risk']:.6g} -> {r['after']['risk']:.6g}, converged"
        f" {100 * r['before']['p_converged']:.1f} % -> {100 * r['after']['p_converged']:.1f} %.\n"
    )
    return text + "".join(f"# {line}\n" for line in robust_comparison_lines(result))


def robust_comparison_lines(result: TuningResult) -> list[str]:
    """The comparison of robust tuning's report in words: the design's, the nominally tuned
    and the robustly tuned gains on fresh samples ([] without one)."""
    comparison = (result.robust or {}).get("comparison")
    if not comparison:
        return []
    risk = result.robust["risk"]  # type: ignore[index]
    lines = [
        f"On {comparison['samples']} fresh [uncertainty] samples per scenario (seed"
        f" {comparison['seed']}, not the tuning's):"
    ]
    for key, label in (
        ("design", "design's gains "),
        ("nominal", "tuned nominally"),
        ("robust", "tuned robustly "),
    ):
        row = comparison[key]
        low, high = row["p_converged_interval"]
        lines.append(
            f"  {label}  converged {100 * row['p_converged']:5.1f} %"
            f" [{100 * low:.1f}, {100 * high:.1f}], {risk} {row['risk']:.4g}"
        )
    return lines


def _source_text(design: Design) -> str:
    source = design.source
    if source.builtin_name is not None:
        return builtin_text(source.builtin_name)
    if source.path is None or not source.path.is_file():
        raise DesignError("design", "tuning writes a design file: load the design from a file")
    try:
        text = source.path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DesignError("design", f"{source.path}: cannot be read ({exc})") from None
    return text.removeprefix("\ufeff")  # as the loader reads it (a Windows editor's mark)


def check_tuned_design(design: Design) -> None:
    """Refuse now, before any budget is spent, a design whose tuned file could not be written
    (not loaded from a file) or would not load again."""
    before = dict(design.parameters)
    probe = TuningResult(
        method="check",
        objective_before=0.0,
        objective_after=0.0,
        parameters_before=before,
        parameters_after=before,
        evaluations=0,
        wall_s=0.0,
        seed=0,
    )
    load_design(tomllib.loads(tuned_design_text(design, probe)))


def write_tuned_design(
    design: Design, result: TuningResult, path: str | os.PathLike[str], force: bool = False
) -> Path:
    """Write the tuned design (`tuned_design_text`) atomically, once it has read back to the
    reported gains and loads.

    A file at ``path`` that the toolkit did not write is not replaced unless ``force`` (see
    `smc_design.output.OutputFolder`); call `smc_design.output.output_file` before tuning to
    refuse a bad path before the budget is spent.
    """
    folder, name = output_file(path, force=force)
    text = tuned_design_text(design, result, folder.path)
    document = tomllib.loads(text)
    outer_file = outer_design_file(document, DesignSource.file(folder.path / name))
    if outer_file is not None:  # check it as it will be read: from its own folder
        document["outer"]["design"] = str(outer_file)
    elif _relative_outer(document):
        raise DesignError(
            "outer.design",
            f"{document['outer']['design']}: the tuned file in {folder.path} would not find it;"
            " give the outer design as a built-in name or an absolute path",
        )
    load_design(document)  # refuse to write a file the toolkit would not read
    return folder.write_text(name, text)
