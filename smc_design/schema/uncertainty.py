"""The ``[uncertainty]`` table: what varies from run to run in a robustness study.

Each uncertain quantity has a distribution; sample ``i`` of a study with seed ``s`` draws all
of its values from its own generator, ``numpy.random.SeedSequence(s, spawn_key=(i,))``, so a
sample's values do not depend on how the samples are split between chunks, processes or
machines.

.. code-block:: toml

    [uncertainty]
    samples = 1000                      # default sample count of `smc-design robust`
    seed = 0
    horizon = 8.0                       # "converged" means converged by this time (s)
    initial = { x = { uniform = [0.5, 1.5] }, theta = { normal = [-1, 0.2] } }
    plant = { k_v = { uniform = [0.8, 1.2] } }       # [plant] parameters, or design parameters
    disturbance = { v = { uniform = [0, 1] } }       # scale of the scenario's disturbance
    noise = { x_e = 0.002, theta_e = { uniform = [0, 0.01] } }   # measurement-noise std
    sample_time = { uniform = [0.001, 0.004] }       # snapped to a multiple of dt
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import DesignError
from ..core.numbers import finite_number, shown_apart
from ..models import ModelParameter
from ..models.plants import Plant
from .scenario import Scenario

__all__ = [
    "DISTRIBUTIONS",
    "GROUPS",
    "MAX_SAMPLES",
    "MAX_SAMPLE_TIMES",
    "Distribution",
    "Draws",
    "Uncertainty",
    "parse_uncertainty",
    "plant_parameter_names",
]

STREAMS = {"study": (), "tuning": (1,)}  # the spawn key's tail after the sample number
MAX_SAMPLES = 100_000  # a study keeps ~3.4 kB per sample (its envelope): 340 MB at most
MAX_SAMPLE_TIMES = 64  # distinct sample times of one study: each compiles its own loop
DEFAULT_SAMPLES = 1000
GROUPS = ("initial", "plant", "disturbance", "noise", "quantization", "sample_time")
"""The kinds of uncertain quantity, in the order a sample draws them."""
UNCERTAINTY_KEYS = ("samples", "seed", "horizon", *GROUPS)


@dataclass(frozen=True)
class Distribution:
    """One uncertain quantity's distribution.

    Attributes
    ----------
    kind
        ``"uniform"`` ([low, high]), ``"normal"`` ([mean, std], truncated to `within` when
        given) or ``"fixed"`` (a plain number).
    values
        The two numbers of the kind (the value twice for ``"fixed"``).
    within
        Truncation [low, high] of a normal distribution, or ``None``.

    Examples
    --------
    >>> d = Distribution("uniform", (2.0, 4.0))
    >>> d.from_uniform(np.array([0.0, 0.5, 1.0])).tolist()
    [2.0, 3.0, 4.0]
    """

    kind: str
    values: tuple[float, float]
    within: tuple[float, float] | None = None

    def from_uniform(self, u: np.ndarray) -> np.ndarray:
        """The values whose cumulative probability is ``u`` (inverse transform sampling)."""
        a, b = self.values
        if self.kind == "fixed":
            return np.full(np.shape(u), a)
        if self.kind == "uniform":
            return a + (b - a) * u
        from scipy import special, stats  # here: every command loads designs, few draw

        if self.within is None:
            return a + b * special.ndtri(u)
        low, high = ((w - a) / b for w in self.within)
        return stats.truncnorm.ppf(u, low, high, loc=a, scale=b)

    @property
    def varies(self) -> bool:
        """Whether its draws differ: a uniform of some width, a normal of std > 0 (within a
        truncation of some width); not a plain number.

        Examples
        --------
        >>> Distribution("uniform", (0.3, 0.3)).varies, Distribution("normal", (1.0, 0.1)).varies
        (False, True)
        """
        low, high = self.support()
        if self.kind == "normal":
            return self.values[1] > 0 and low < high
        return self.kind == "uniform" and low < high

    def support(self) -> tuple[float, float]:
        """The smallest and the largest value it can take."""
        if self.kind in ("fixed", "uniform"):
            return self.values
        return self.within or (-math.inf, math.inf)

    def nominal(self) -> float:
        """Its centre: the midpoint of a uniform, the mean of a normal (clipped to `within`)."""
        a, b = self.values
        if self.kind == "uniform":
            return (a + b) / 2
        if self.within is not None:
            return min(max(a, self.within[0]), self.within[1])
        return a

    def describe(self) -> str:
        """Short text, e.g. ``uniform [0.8, 1.2]``."""
        a, b = self.values
        if self.kind == "fixed":
            return f"{a:g}"
        if self.kind == "uniform":
            return f"uniform [{a:g}, {b:g}]"
        cut = f" within [{self.within[0]:g}, {self.within[1]:g}]" if self.within else ""
        return f"normal mean {a:g} std {b:g}{cut}"


def _pair(value: Any, field: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise DesignError(field, "expected a list of two numbers")
    return finite_number(value[0], f"{field}[0]"), finite_number(value[1], f"{field}[1]")


def _uniform(table: Mapping[str, Any], field: str) -> Distribution:
    low, high = _pair(table["uniform"], f"{field}.uniform")
    if low > high:
        raise DesignError(f"{field}.uniform", f"lower {low:g} > upper {high:g}")
    if "within" in table:
        raise DesignError(f"{field}.within", "only a normal distribution is truncated")
    return Distribution("uniform", (low, high))


def _normal(table: Mapping[str, Any], field: str) -> Distribution:
    mean, std = _pair(table["normal"], f"{field}.normal")
    if std < 0:
        raise DesignError(f"{field}.normal", f"the standard deviation {std:g} is negative")
    within = None
    if "within" in table:
        within = _pair(table["within"], f"{field}.within")
        if not within[0] < within[1]:
            raise DesignError(f"{field}.within", f"lower {within[0]:g} >= upper {within[1]:g}")
        if std == 0 and not within[0] <= mean <= within[1]:
            raise DesignError(f"{field}.within", f"excludes the mean {mean:g} of a std 0")
    if std == 0:
        return Distribution("fixed", (mean, mean))
    return Distribution("normal", (mean, std), within)


DISTRIBUTIONS = {"uniform": _uniform, "normal": _normal}
"""Distribution key -> parser of its table (``{ uniform = [lo, hi] }``, ...)."""


def _distribution(value: Any, field: str) -> Distribution:
    if not isinstance(value, Mapping):
        number = finite_number(value, field)
        return Distribution("fixed", (number, number))
    kinds = [k for k in value if k in DISTRIBUTIONS]
    unknown = [k for k in value if k not in (*DISTRIBUTIONS, "within")]
    if unknown:
        raise DesignError(f"{field}.{unknown[0]}", "unknown key (allowed: normal, uniform, within)")
    if len(kinds) != 1:
        raise DesignError(
            field, "expected one of { uniform = [low, high] }, { normal = [mean, std] }"
        )
    return DISTRIBUTIONS[kinds[0]](value, field)


@dataclass(frozen=True)
class Draws:
    """The values of some samples of a study.

    Attributes
    ----------
    indices
        The sample numbers (0-based).
    values
        (samples, quantities): one column per entry of `Uncertainty.names`.
    noise_seeds
        The seed of each sample's measurement noise (``[scenario] noise.seed``).
    """

    indices: np.ndarray
    values: np.ndarray
    noise_seeds: np.ndarray

    def column(self, name: str, names: Sequence[str]) -> np.ndarray:
        """The values of quantity ``name``."""
        return self.values[:, list(names).index(name)]


@dataclass(frozen=True)
class Uncertainty:
    """A validated ``[uncertainty]`` table.

    Attributes
    ----------
    quantities
        ``"<group>.<name>"`` (``"sample_time"`` alone) -> its `Distribution`, in draw order.
    samples, seed
        The default sample count and seed of a study.
    horizon
        A sample has converged when its tracking error stays in the band from this time on.
    dt
        The scenario's step: sample times are snapped to its multiples.

    Examples
    --------
    >>> from smc_design.schema.design import load_design
    >>> u = load_design("paper_nsmc").uncertainty
    >>> u.names[:2]
    ['initial.x', 'initial.y']
    >>> d = u.draw(seed=1, indices=range(3))
    >>> d.values.shape == (3, len(u.names))
    True
    """

    quantities: dict[str, Distribution]
    samples: int
    seed: int
    horizon: float
    dt: float

    @property
    def names(self) -> list[str]:
        """The uncertain quantities in draw order."""
        return list(self.quantities)

    def group(self, group: str) -> list[str]:
        """The names (without prefix) of one group's quantities, e.g. the plant's."""
        prefix = f"{group}."
        return [n[len(prefix) :] for n in self.quantities if n.startswith(prefix)]

    def draw(self, seed: int, indices: Sequence[int] | np.ndarray, stream: str = "study") -> Draws:
        """The values of samples ``indices``: sample i's from its own generator.

        ``stream`` is ``"study"`` (``SeedSequence(seed, spawn_key=(i,))``) or ``"tuning"``
        (``spawn_key=(i, 1)``): robust tuning draws from a stream of its own, so a study
        with the tuning's seed meets samples the tuning never saw.
        """
        if stream not in STREAMS:
            raise DesignError("stream", f"unknown stream {stream!r} (one of: study, tuning)")
        indices = np.asarray(list(indices), dtype=np.int64)
        count = len(self.quantities)
        uniforms = np.empty((indices.size, count))
        seeds = np.empty(indices.size, dtype=np.int64)
        for row, index in enumerate(indices):
            key = (int(index), *STREAMS[stream])
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
            uniforms[row] = rng.random(count)
            seeds[row] = rng.integers(2**63 - 1)
        values = np.empty((indices.size, count))
        for k, distribution in enumerate(self.quantities.values()):
            values[:, k] = distribution.from_uniform(uniforms[:, k])
        if "sample_time" in self.quantities:
            k = self.names.index("sample_time")
            values[:, k] = np.maximum(np.round(values[:, k] / self.dt), 1) * self.dt
        return Draws(indices, values, seeds)

    def for_scenario(self, scenario: Scenario, study: bool = True) -> Uncertainty:
        """The same uncertainty on another scenario (a tuning scenario may change dt), checked
        against it: a horizon beyond the run, a sample time below its dt or beyond its
        duration or with too many values; in a ``study``, a disturbance scale on an input
        the scenario does not disturb. A design whose scenario was shortened still loads:
        only what runs the samples checks them."""
        if self.horizon > scenario.duration * (1 + 1e-12):
            horizon, duration = shown_apart(self.horizon, scenario.duration)
            raise DesignError(
                "uncertainty.horizon",
                f"{horizon} s is beyond the scenario's duration {duration} s",
            )
        if study:
            for name in self.group("disturbance"):
                if name not in scenario.disturbance:
                    raise DesignError(
                        f"uncertainty.disturbance.{name}",
                        f"the scenario has no disturbance on {name} to scale",
                    )
        other = dataclasses.replace(self, dt=scenario.dt)
        other.check_sample_time(scenario)
        return other

    def check_sample_time(self, scenario: Scenario) -> None:
        """Refuse a sample time that can fall below the scenario's dt, exceed its duration or
        take more than `MAX_SAMPLE_TIMES` values on its dt grid."""
        distribution = self.quantities.get("sample_time")
        if distribution is None:
            return
        field = "uncertainty.sample_time"
        low, high = distribution.support()
        if not low > 0 or low < scenario.dt * (1 - 1e-9):
            raise DesignError(
                field,
                f"can fall to {low:g} s, below dt = {scenario.dt:g} s (a sample time is a"
                " multiple of dt): bound it with uniform = [low, high] or within = [low, high],"
                " low >= dt",
            )
        if high > scenario.duration:
            raise DesignError(field, f"exceeds the duration {scenario.duration:g} s")
        count = self.sample_time_count()
        if count > MAX_SAMPLE_TIMES:
            raise DesignError(
                field,
                f"takes {count} values on the dt grid; each compiles its own loop: at most"
                f" {MAX_SAMPLE_TIMES} (narrow the range or raise dt)",
            )

    def sample_time_count(self) -> int:
        """How many sample times a draw can give (0 when it does not vary)."""
        if "sample_time" not in self.quantities:
            return 0
        low, high = self.quantities["sample_time"].support()
        return max(0, round(high / self.dt) - max(round(low / self.dt), 1) + 1)

    def sample_times(self) -> list[float]:
        """Every sample time a draw can give (multiples of dt), or [] when it does not vary."""
        if not self.sample_time_count():
            return []
        low, high = self.quantities["sample_time"].support()
        first, last = max(round(low / self.dt), 1), round(high / self.dt)
        return [k * self.dt for k in range(first, last + 1)]


def parse_uncertainty(
    table: Mapping[str, Any],
    plant: Plant,
    parameters: Mapping[str, float],
    state_names: Sequence[str],
    scenario: Scenario | None,
    constraints: Mapping[str, ModelParameter] | None = None,
    quantized: Sequence[str] = (),
) -> Uncertainty:
    """Validate an ``[uncertainty]`` table.

    Parameters
    ----------
    table
        The table as read.
    plant
        The simulated plant (its states, its own parameters and the parameters its rates use).
    parameters
        The design's parameter values.
    state_names
        What the controller reads (measurement noise is added to it): the error states, or
        the ``[measurements] outputs``.
    scenario
        The design's scenario (its initial blocks, dt and duration).
    constraints
        The model's physical constants (`smc_design.models.ModelParameter`): a plant value
        that can leave a constant's range (a negative mass) is refused.
    quantized
        The measured outputs whose resolution may vary (``[measurements] outputs``).

    Raises
    ------
    DesignError
        For an unknown key or name, a range whose lower end exceeds the upper, a negative
        std, draws that are not finite, a plant value outside its constant's range, a sample
        time that can fall below dt, a sample count outside [1, `MAX_SAMPLES`], a horizon
        <= 0 (one beyond the duration is refused by a study, `Uncertainty.for_scenario`).
    """
    if not isinstance(table, Mapping):
        raise DesignError("uncertainty", "expected a table")
    for key in table:
        if key not in UNCERTAINTY_KEYS:
            raise DesignError(
                f"uncertainty.{key}", f"unknown key (allowed: {', '.join(UNCERTAINTY_KEYS)})"
            )
    if scenario is None:
        raise DesignError("scenario", "missing: [uncertainty] varies the design's [scenario]")
    samples = _count(table.get("samples", DEFAULT_SAMPLES), "uncertainty.samples", minimum=1)
    if samples > MAX_SAMPLES:
        raise DesignError(
            "uncertainty.samples", f"{samples} samples: at most {MAX_SAMPLES} per study"
        )
    seed = _count(table.get("seed", 0), "uncertainty.seed", minimum=0)
    horizon = finite_number(table.get("horizon", scenario.duration), "uncertainty.horizon")
    if not horizon > 0:
        raise DesignError("uncertainty.horizon", f"must be > 0 s, got {horizon:g}")
    allowed = {
        "initial": _initial_names(plant, scenario),
        "plant": plant_parameter_names(plant, parameters),
        # any input: a scenario without a disturbance on it leaves the scale without effect,
        # which a study refuses (`Uncertainty.for_scenario`); tuning scenarios may have one
        "disturbance": [s.name for s in plant.inputs],
        "noise": list(state_names),
        "quantization": list(quantized),
    }
    quantities: dict[str, Distribution] = {}
    for group in GROUPS[:-1]:
        entries = table.get(group, {})
        if not isinstance(entries, Mapping):
            raise DesignError(f"uncertainty.{group}", "expected a table { name = distribution }")
        for name, value in entries.items():
            field = f"uncertainty.{group}.{name}"
            if name not in allowed[group]:
                raise DesignError(field, _unknown_name(group, allowed[group], bool(quantized)))
            quantities[f"{group}.{name}"] = _distribution(value, field)
    if "sample_time" in table:
        quantities["sample_time"] = _distribution(table["sample_time"], "uncertainty.sample_time")
    for name, distribution in quantities.items():
        _check_finite_draws(distribution, f"uncertainty.{name}")
    for name, distribution in quantities.items():
        if name.startswith("quantization.") and not distribution.support()[0] > 0:
            raise DesignError(
                f"uncertainty.{name}",
                f"can reach 0 or below ({distribution.describe()}): a sensor's resolution is"
                " > 0; bound it with uniform = [low, high] or within = [low, high], low > 0",
            )
    for name, low in _lower_limits(quantities).items():
        if quantities[name].support()[0] < low:
            raise DesignError(
                f"uncertainty.{name}",
                f"can fall below {low:g} ({quantities[name].describe()}): bound it with"
                " uniform = [low, high] or within = [low, high]",
            )
    for name in _plant_constants(quantities, constraints or {}):
        _check_constant(quantities[f"plant.{name}"], (constraints or {})[name], name)
    result = Uncertainty(quantities, samples, seed, horizon, scenario.dt)
    result.check_sample_time(scenario)
    return result


def _check_finite_draws(distribution: Distribution, field: str) -> None:
    """Every draw must be a finite number: try the extreme quantiles a sample can hit."""
    u = np.array([1e-16, 0.5, 1 - 1e-16])
    with np.errstate(all="ignore"):
        values = distribution.from_uniform(u)
    if not np.isfinite(values).all():
        raise DesignError(
            field,
            f"cannot be sampled in floating point ({distribution.describe()}): its draws are"
            " not all finite numbers",
        )


def _plant_constants(
    quantities: Mapping[str, Distribution], constraints: Mapping[str, ModelParameter]
) -> list[str]:
    return [n[6:] for n in quantities if n.startswith("plant.") and n[6:] in constraints]


def _check_constant(distribution: Distribution, constant: ModelParameter, name: str) -> None:
    low, high = distribution.support()
    field = f"uncertainty.plant.{name}"
    try:
        for end in (low, high):
            constant.check(end, field)
    except DesignError as exc:
        raise DesignError(
            field,
            f"can leave the range of the {constant.meaning} ({distribution.describe()}):"
            f" {exc.reason}; bound it with uniform = [low, high] or within = [low, high]",
        ) from None


def _count(value: Any, field: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise DesignError(field, f"expected an integer >= {minimum}, got {value!r}")
    return value


def _initial_names(plant: Plant, scenario: Scenario) -> list[str]:
    """The plant states a scenario's initial blocks give."""
    given = {**plant.initial_defaults, **scenario.initial_blocks()}
    return [n for key, names in plant.initial.items() if key in given for n in names]


def plant_parameter_names(plant: Plant, parameters: Mapping[str, float]) -> list[str]:
    """The parameters the simulated plant's rates use (its own, then the design's): what a
    study or a tuning scenario may give the plant other values of.

    Examples
    --------
    >>> from smc_design.models import unicycle
    >>> plant_parameter_names(unicycle().plant, {"k1": 1.0})
    []
    """
    used = {s.name for s in plant.rates.free_symbols}
    return [n for n in (*plant.parameters, *parameters) if n in used]


def _unknown_name(group: str, allowed: Sequence[str], measured: bool = False) -> str:
    if not allowed:
        what = {
            "disturbance": "the scenario has no disturbance to scale",
            "plant": "the plant's rates use no parameter (give [plant] parameters and dynamics)",
            "quantization": "the design measures nothing ([measurements] outputs)",
        }.get(group, "nothing of this kind can vary")
        return f"unknown name: {what}"
    kind = {
        "initial": "plant state",
        "plant": "parameter of the plant's rates",
        "disturbance": "input",
        "noise": "measured output" if measured else "error state",
        "quantization": "measured output",
    }[group]
    return f"unknown {kind} (one of: {', '.join(allowed)})"


def _lower_limits(quantities: Mapping[str, Distribution]) -> dict[str, float]:
    """Quantities that must stay at or above a value: a noise std and a scale are >= 0."""
    return {n: 0.0 for n in quantities if n.startswith(("noise.", "disturbance."))}
