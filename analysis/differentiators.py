"""The accuracy of Levant's differentiator against the sample time and the noise amplitude.

Levant's recursive differentiator of order n (2003) on a signal f with |f^(n+1)| <= L has
the states z_0 .. z_n, z_i -> f^(i). Its accuracy, after the transient:

- sampled at period T without noise, |z_i - f^(i)| <= mu_i L T^(n+1-i);
- with measurement noise |eta| <= eps (and T small against the noise's own scale),
  |z_i - f^(i)| <= mu_i L^(i/(n+1)) eps^((n+1-i)/(n+1)).

The sampled orders hold for the discretization with Taylor terms of Livne and Levant (2014),
z_j(k+1) = z_j + T v_j + sum_(s=2..n-j) T^s/s! z_(j+s); explicit Euler, z + T v, loses them:
its z_1 .. z_(n-1) are only O(T) (measured here; z_0 and z_n keep theirs).

`differentiator_accuracy` measures both on a test signal (`signal_derivative`): for each
discretization, each sample period and each noise amplitude, the max error of every z_i after
the transient, the fitted slope of log(error) against log(T) or log(eps) next to the theory's
and the constants mu_i (max error over the theory's scale). The discrete differentiator is the
design toolkit's own, `smc_design.estimation.levant_rates` (the rates of a ``[[observers]]
kind = "levant"`` table, which the closed loop and the generated C step), run as one CasADi
fold over the samples (the noisy runs as one map of folds). `closed_loop_accuracy` measures
the slope against T of a design's estimation errors in its own closed loop, and
`design_differentiator_accuracy` does both for every Levant observer of a design
(``smc-design bounds --differentiator``).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import casadi
import numpy as np
import sympy

import smc_design
from smc_design.core import DesignError, sympy_to_casadi
from smc_design.estimation import DISCRETIZATIONS, LEVANT_LAMBDAS, levant_rates
from smc_design.schema import as_design
from smc_design.synthesis import SAMPLE_PERIOD

from .sampling import log_slope

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "DEFAULT_DURATION",
    "DEFAULT_NOISE_PERIOD",
    "DEFAULT_PERIODS",
    "DEFAULT_TRANSIENT",
    "DISCRETIZATIONS",
    "MAX_STEPS",
    "ORDERS",
    "SLOPE_TOLERANCE",
    "AccuracySweep",
    "ClosedLoopAccuracy",
    "ClosedLoopEstimate",
    "DifferentiatorAccuracy",
    "LevantObserver",
    "closed_loop_accuracy",
    "default_noise",
    "default_periods",
    "design_differentiator_accuracy",
    "differentiator_accuracy",
    "levant_observers",
    "signal_derivative",
]

ORDERS = (1, 2, 3, 4, 5)
"""The orders the standard gains are proven for."""

DEFAULT_PERIODS: Mapping[int, tuple[float, ...]] = {
    1: (0.001, 0.002, 0.004, 0.008, 0.016),
    2: (0.001, 0.002, 0.004, 0.008, 0.016),
    3: (0.001, 0.002, 0.004, 0.008, 0.016),
    4: (0.002, 0.004, 0.008, 0.016, 0.032),
    5: (0.004, 0.008, 0.016, 0.032, 0.064),
}
"""Order -> the sample periods (s) of the sampled sweep: measured to lie in the asymptotic
regime on the test signal (neighbouring local slopes within 0.1 of the theory for the Taylor
discretization), with z_0's error above the rounding floor of doubles (higher orders start at
a larger T: at n = 5, T = 1e-3 leaves z_0's error at 4e-15)."""

DEFAULT_DURATION = 60.0
"""The run length, s: the max error of the first-order differentiator settles only over
tens of seconds at some T (the worst sample phase is rare)."""

DEFAULT_TRANSIENT = 10.0
"""Errors are taken from this time on, s; the differentiator started at z = 0 converges in
about 4 s on the test signal (any L: the error scales with L)."""

DEFAULT_NOISE_PERIOD = 1e-4
"""The sample period of the noisy sweep, s: small against the noise's scale
(eps/L)^(1/(n+1)) >= 0.01 of the default amplitudes, so that the noise dominates the error."""

SLOPE_TOLERANCE = 0.25
"""How far a fitted slope may be below the theory's and still meet it (`short_of_theory`)."""

MAX_STEPS = 20_000_000
"""The most samples one run may take (duration / T)."""

_NOISE_SCALES = tuple(10.0 ** (-2 + k / 3) for k in range(4))  # (eps/L)^(1/(n+1)), 0.01 .. 0.1


# -- the test signal -------------------------------------------------------------------------


def signal_derivative(
    t: Any, i: int, order: int, big_l: float, sin: Callable[[Any], Any] = np.sin
) -> Any:
    """The i-th derivative of the test signal of a differentiator of ``order`` with bound L.

    f(t) = (L/2) (sin t + 2^-(n+1) sin(2 t + 1)): each term's (n+1)-th derivative is at most
    L/2, so |f^(n+1)| <= L; its frequencies (1 and 2 rad/s) keep it smooth against the sample
    periods and the noise scales of the sweeps.

    Parameters
    ----------
    t
        Times (a number, an array, or a CasADi expression with ``sin=casadi.sin``).
    i
        Which derivative (0: the signal).
    order, big_l
        The differentiator's order n and L.
    sin
        The sine of ``t``'s kind.

    Examples
    --------
    >>> round(float(signal_derivative(0.0, 3, 2, 1.0)), 6)  # f''' = (L/2)(-cos t - cos(2t + 1))
    -0.770151
    """
    n = order
    shift = i * math.pi / 2
    return 0.5 * big_l * (sin(t + shift) + 2.0 ** (i - n - 1) * sin(2 * t + 1 + shift))


def _signal_text(order: int) -> str:
    return f"f(t) = (L/2) (sin t + 2^-{order + 1} sin(2t + 1)), |f^({order + 1})| <= L"


# -- the theory ------------------------------------------------------------------------------


def _theory(sweep: str, order: int) -> list[float]:
    """The theory's slope of each z_i: n+1-i against T, (n+1-i)/(n+1) against eps."""
    n = order
    if sweep == "period":
        return [float(n + 1 - i) for i in range(n + 1)]
    return [(n + 1 - i) / (n + 1) for i in range(n + 1)]


def _scale(sweep: str, order: int, big_l: float, value: float) -> list[float]:
    """The theory's scale of each z_i's error: L T^(n+1-i), or L^(i/(n+1)) eps^((n+1-i)/(n+1))."""
    n = order
    if sweep == "period":
        return [big_l * value ** (n + 1 - i) for i in range(n + 1)]
    return [big_l ** (i / (n + 1)) * value ** ((n + 1 - i) / (n + 1)) for i in range(n + 1)]


def default_periods(order: int) -> tuple[float, ...]:
    """The sample periods of the sampled sweep at an order (`DEFAULT_PERIODS`).

    Examples
    --------
    >>> default_periods(2)
    (0.001, 0.002, 0.004, 0.008, 0.016)
    """
    return DEFAULT_PERIODS[_order(order)]


def default_noise(order: int, big_l: float) -> tuple[float, ...]:
    """The noise amplitudes of the noisy sweep: eps = L rho^(n+1) for the noise scales
    rho = 0.01 .. 0.1 (four, a third of a decade apart).

    Examples
    --------
    >>> [float(f"{e:.3g}") for e in default_noise(2, 1.0)]
    [1e-06, 1e-05, 0.0001, 0.001]
    """
    _order(order)
    return tuple(_positive(big_l, "L") * rho ** (order + 1) for rho in _NOISE_SCALES)


# -- results ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class AccuracySweep:
    """The max errors of one discretization over one sweep (sample periods or noise amplitudes).

    Attributes
    ----------
    discretization
        ``"taylor"`` or ``"euler"``.
    sweep
        ``"period"`` (no noise, T varies) or ``"noise"`` (fixed T, eps varies).
    values
        The T (s) or eps of the sweep.
    errors
        ``errors[k][i]``: max |z_i - f^(i)| after the transient at ``values[k]``.
    slopes
        Per z_i, the least-squares slope of log(error) against log(value); ``None`` where
        fewer than two errors are > 0.
    theory
        Per z_i, the theory's slope.
    mu
        Per z_i, the largest error over the theory's scale (L T^(n+1-i) or
        L^(i/(n+1)) eps^((n+1-i)/(n+1))) over the sweep: the measured accuracy constant.
    """

    discretization: str
    sweep: str
    values: tuple[float, ...]
    errors: list[list[float]]
    slopes: list[float | None]
    theory: list[float]
    mu: list[float]

    def short_of_theory(self, tolerance: float = SLOPE_TOLERANCE) -> list[int]:
        """The i whose slope is more than ``tolerance`` below the theory's (or missing)."""
        return [
            i
            for i, (slope, want) in enumerate(zip(self.slopes, self.theory))
            if slope is None or slope < want - tolerance
        ]

    def meets_theory(self, tolerance: float = SLOPE_TOLERANCE) -> bool:
        """Whether every slope is within ``tolerance`` of the theory's (either side)."""
        return all(
            slope is not None and abs(slope - want) <= tolerance
            for slope, want in zip(self.slopes, self.theory)
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "errors": self.errors,
            "slopes": self.slopes,
            "theory": self.theory,
            "mu": self.mu,
            "short_of_theory": self.short_of_theory(),
        }


@dataclass(frozen=True)
class ClosedLoopEstimate:
    """One estimated state of a design's closed loop against its sample time.

    Attributes
    ----------
    name
        The estimated state (``e2``).
    observer, state, index
        The observer, its state that holds the estimate and that state's i (z_i).
    max_errors
        Per sample time, the max |estimation error| after the settling time.
    slope
        The least-squares slope of log(max error) against log(T) (``None``: fewer than two
        errors > 0).
    theory
        n + 1 - i.
    """

    name: str
    observer: str
    state: str
    index: int
    max_errors: list[float]
    slope: float | None
    theory: float

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "name": self.name,
            "observer": self.observer,
            "state": self.state,
            "index": self.index,
            "max_errors": self.max_errors,
            "slope": self.slope,
            "theory": self.theory,
        }


@dataclass(frozen=True)
class ClosedLoopAccuracy:
    """A design's estimation errors in its closed loop, run at several sample times.

    Each run is the design's scenario with ``sample_time = dt = T`` (the record then holds
    the estimate at the instants it is computed: between samples a held estimate also lags by
    T times the state's rate), without ``[measurements] noise``, ``quantization`` and
    ``[scenario] noise``.

    Attributes
    ----------
    design
        The design's name.
    periods
        The sample times T, s.
    estimates
        One row per state a Levant observer estimates.
    """

    design: str
    periods: tuple[float, ...]
    estimates: list[ClosedLoopEstimate]

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "design": self.design,
            "periods": list(self.periods),
            "estimates": [e.to_dict() for e in self.estimates],
        }

    def table(self) -> str:
        """The max errors and slopes as text."""
        heads = ["T [s]", *(f"{e.name} ({e.state})" for e in self.estimates)]
        rows = [
            [f"{period:.4g}", *(f"{e.max_errors[k]:.3e}" for e in self.estimates)]
            for k, period in enumerate(self.periods)
        ]
        rows.append(["slope", *(_slope_cell(e.slope, e.theory) for e in self.estimates)])
        return "\n".join(
            [
                f"closed loop of {self.design} at sample time T (dt = T; sensor noise and"
                " quantization removed): max |estimation error| after the settling time",
                *_aligned(heads, rows),
            ]
        )


@dataclass(frozen=True)
class DifferentiatorAccuracy:
    """The accuracy of a Levant differentiator against the sample time and the noise.

    Attributes
    ----------
    order, big_l, lambdas
        n, L and lambda_0 .. lambda_n.
    periods
        The sample periods of the sampled sweep, s.
    noise
        The noise amplitudes eps of the noisy sweep.
    noise_period
        The sample period of the noisy sweep, s.
    duration, transient
        The run length and the time errors are taken from, s.
    seed
        Of the noise (uniform in [-eps, eps], the same draws scaled for every eps).
    sampled
        Discretization -> its sweep over the periods, without noise.
    noisy
        Discretization -> its sweep over the noise amplitudes.
    observer, design
        The observer and design the gains came from (``None`` for a bare differentiator).
    closed_loop
        The design's closed-loop row (its estimates of this observer), when measured.
    """

    order: int
    big_l: float
    lambdas: tuple[float, ...]
    periods: tuple[float, ...]
    noise: tuple[float, ...]
    noise_period: float
    duration: float
    transient: float
    seed: int
    sampled: dict[str, AccuracySweep]
    noisy: dict[str, AccuracySweep]
    observer: str | None = None
    design: str | None = None
    closed_loop: ClosedLoopAccuracy | None = field(default=None)

    @property
    def mu(self) -> dict[str, list[float]]:
        """The measured accuracy constants mu_i of the Taylor discretization (else the first
        one run): ``{"sampled": [...], "noisy": [...]}``."""
        name = "taylor" if "taylor" in self.sampled else next(iter(self.sampled))
        return {"sampled": self.sampled[name].mu, "noisy": self.noisy[name].mu}

    def to_dict(self) -> dict[str, Any]:
        """JSON form (``smc-design bounds --differentiator --json``: each of
        ``differentiators``)."""
        return {
            "design": self.design,
            "observer": self.observer,
            "order": self.order,
            "L": self.big_l,
            "lambdas": list(self.lambdas),
            "signal": _signal_text(self.order),
            "duration": self.duration,
            "transient": self.transient,
            "seed": self.seed,
            "periods": list(self.periods),
            "noise": list(self.noise),
            "noise_period": self.noise_period,
            "sampled": {k: v.to_dict() for k, v in self.sampled.items()},
            "noisy": {k: v.to_dict() for k, v in self.noisy.items()},
            "mu": self.mu,
            "closed_loop": None if self.closed_loop is None else self.closed_loop.to_dict(),
        }

    def table(self) -> str:
        """Both sweeps, their slopes against the theory's and mu_i, as text."""
        n = self.order
        where = "" if self.observer is None else f" (observer {self.observer} of {self.design})"
        lambdas = ", ".join(f"{v:g}" for v in self.lambdas)
        lines = [
            f"Levant differentiator of order {n}{where}: L = {self.big_l:g},"
            f" lambda_0..{n} = {lambdas}",
            f"test signal {_signal_text(n)}; z(0) = 0; max |z_i - f^(i)| over"
            f" {self.transient:g} s <= t <= {self.duration:g} s",
            "",
            f"sampled at T, no noise (theory: mu_i L T^({n + 1}-i))",
            *_sweep_table("T [s]", self.periods, self.sampled, n),
            "",
            f"with noise |eta| <= eps at T = {self.noise_period:g} s"
            f" (theory: mu_i L^(i/{n + 1}) eps^(({n + 1}-i)/{n + 1}))",
            *_sweep_table("eps", self.noise, self.noisy, n),
        ]
        notes = []
        for label, sweeps in (("sampled", self.sampled), ("noisy", self.noisy)):
            for name, sweep in sweeps.items():
                short = sweep.short_of_theory()
                if short:
                    shown = ", ".join(
                        f"z{i} ({_number(sweep.slopes[i])} against {sweep.theory[i]:.3g})"
                        for i in short
                    )
                    notes.append(
                        f"{name} falls short of the {label} orders on {shown}; its mu there"
                        " grows as the sweep goes to 0 (no constant)"
                    )
                else:
                    notes.append(
                        f"{name} meets the {label} orders (no slope more than"
                        f" {SLOPE_TOLERANCE:g} below the theory's)"
                    )
        lines += ["", *(f"note: {note}" for note in notes)]
        if self.closed_loop is not None:
            lines += ["", self.closed_loop.table()]
        return "\n".join(lines)

    def plot(self) -> Figure:
        """Log-log max error of each z_i against T and against eps, Taylor and Euler, with the
        theory's slope through the Taylor points; the closed-loop row in a third column."""
        from matplotlib.figure import Figure
        from matplotlib.ticker import NullFormatter

        n = self.order
        loop = self.closed_loop if self.closed_loop and self.closed_loop.estimates else None
        columns = 2 if loop is None else 3
        fig = Figure(figsize=(4.2 * columns, 2.3 * (n + 1) + 0.8), layout="constrained")
        axes = fig.subplots(n + 1, columns, squeeze=False)
        _plot_sweeps(axes[:, 0], self.periods, self.sampled, "T [s]")
        axes[0, 0].set_title("sampled, no noise")
        _plot_sweeps(axes[:, 1], self.noise, self.noisy, "eps")
        axes[0, 1].set_title(f"noise |eta| <= eps, T = {self.noise_period:g} s")
        if loop is not None:
            _plot_closed_loop(axes[:, 2], loop)
        title = f"Levant differentiator of order {n}, L = {self.big_l:g}"
        if self.observer is not None:
            title += f" (observer {self.observer} of {self.design})"
        fig.suptitle(title)
        for ax in axes.ravel():
            ax.xaxis.set_minor_formatter(NullFormatter())  # 3x10^-4 and 4x10^-4 overlap
        return fig


def _plot_sweeps(
    axes: Sequence[Any], values: Sequence[float], sweeps: Mapping[str, AccuracySweep], label: str
) -> None:
    """One column: per z_i (a row) each discretization's errors and the theory's slope."""
    x = np.asarray(values)
    reference = sweeps.get("taylor") or next(iter(sweeps.values()))
    for i, ax in enumerate(axes):
        for k, (name, sweep) in enumerate(sweeps.items()):
            y = [row[i] for row in sweep.errors]
            style = "o-" if name == "taylor" else "s--"
            shown = f"{name}: slope {_number(sweep.slopes[i])}"
            ax.loglog(x, y, style, color=f"C{k}", ms=4, lw=1.3, label=shown)
        _theory_line(ax, x, [row[i] for row in reference.errors], reference.theory[i])
        _finish(ax, label, f"max |z{i} - f^({i})|")


def _plot_closed_loop(axes: Sequence[Any], loop: ClosedLoopAccuracy) -> None:
    """The third column: each closed-loop estimate in the row of its z_i; the rest blank."""
    x = np.asarray(loop.periods)
    used = set()
    for e in loop.estimates:
        ax = axes[e.index]
        used.add(e.index)
        shown = f"{e.name} ({e.state}): slope {_number(e.slope)}"
        ax.loglog(x, e.max_errors, "o-", color="C2", ms=4, lw=1.3, label=shown)
        _theory_line(ax, x, e.max_errors, e.theory)
        _finish(ax, "T [s]", f"max |{e.name} error|")
        ax.set_title(f"closed loop of {loop.design}")
    for i, ax in enumerate(axes):
        if i not in used:
            ax.set_axis_off()


def _finish(ax: Any, xlabel: str, ylabel: str) -> None:
    ax.set(xlabel=xlabel, ylabel=ylabel)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="best")


def _theory_line(ax: Any, x: np.ndarray, y: Sequence[float], slope: float) -> None:
    """The theory's slope through the geometric mean of the positive points."""
    values = np.asarray(y, dtype=float)
    usable = values > 0
    if usable.sum() < 1:
        return
    x0 = math.exp(float(np.mean(np.log(x[usable]))))
    y0 = math.exp(float(np.mean(np.log(values[usable]))))
    ax.loglog(
        x, y0 * (x / x0) ** slope, ":", color="0.3", lw=1.2, label=f"theory: slope {slope:.3g}"
    )


def _sweep_table(
    label: str, values: Sequence[float], sweeps: Mapping[str, AccuracySweep], n: int
) -> list[str]:
    """Rows: the value, then each discretization's z_0..z_n; the slope (theory) and mu rows."""
    heads = [f"{name} z{i}" for name in sweeps for i in range(n + 1)]
    rows = [
        [f"{value:.4g}", *(f"{s.errors[k][i]:.3e}" for s in sweeps.values() for i in range(n + 1))]
        for k, value in enumerate(values)
    ]
    rows.append(
        [
            "slope",
            *(_slope_cell(s.slopes[i], s.theory[i]) for s in sweeps.values() for i in range(n + 1)),
        ]
    )
    rows.append(["mu", *(f"{s.mu[i]:.3g}" for s in sweeps.values() for i in range(n + 1))])
    return _aligned([label, *heads], rows)


def _aligned(heads: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """Right-aligned columns, each as wide as its widest cell plus two spaces."""
    widths = [max(len(r[j]) for r in [heads, *rows]) + 2 for j in range(len(heads))]
    return ["".join(f"{c:>{w}}" for c, w in zip(row, widths)) for row in [heads, *rows]]


def _slope_cell(slope: float | None, theory: float) -> str:
    return f"{_number(slope)} ({theory:.3g})"


def _number(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


# -- validation ------------------------------------------------------------------------------


def _order(order: Any) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order not in ORDERS:
        raise DesignError(
            "order",
            f"must be one of {', '.join(map(str, ORDERS))} (the orders the standard"
            f" gains are proven for), got {order!r}",
        )
    return int(order)


def _positive(value: Any, name: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise DesignError(name, f"expected a number, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(number) and number > 0):
        raise DesignError(name, f"must be a finite number > 0, got {value!r}")
    return number


def _distinct(values: Sequence[float] | None, name: str, what: str) -> tuple[float, ...]:
    """The values in the order given, each once; at least two, each finite and > 0."""
    if values is None:
        values = ()
    try:
        numbers = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise DesignError(name, f"expected a list of numbers, got {values!r}") from None
    distinct = tuple(dict.fromkeys(numbers))
    if len(distinct) < 2 or not all(math.isfinite(v) and v > 0 for v in numbers):
        raise DesignError(
            name,
            f"give at least two distinct {what} > 0 (a slope needs two points), got"
            f" {', '.join(map(repr, numbers)) or 'none'}",
        )
    return distinct


def _discretizations(names: Sequence[str]) -> tuple[str, ...]:
    chosen = tuple(dict.fromkeys(names)) if not isinstance(names, str) else (names,)
    if not chosen or any(n not in DISCRETIZATIONS for n in chosen):
        raise DesignError(
            "discretizations",
            f"expected some of {', '.join(DISCRETIZATIONS)},"
            f" got {', '.join(map(repr, names)) or 'none'}",
        )
    return chosen


def _lambdas(values: Sequence[float] | None, order: int) -> tuple[float, ...]:
    if values is None:
        return LEVANT_LAMBDAS[: order + 1]
    numbers = tuple(_positive(v, "lambdas") for v in values)
    if len(numbers) != order + 1:
        raise DesignError(
            "lambdas",
            f"expected lambda_0 .. lambda_{order} ({order + 1} values), got {len(numbers)}",
        )
    return numbers


def _steps(duration: float, period: float, name: str) -> int:
    steps = round(duration / period)
    if steps > MAX_STEPS:
        raise DesignError(
            name, f"T = {period:g} s over {duration:g} s is {steps} samples: at most {MAX_STEPS}"
        )
    return steps


# -- the discrete differentiator ---------------------------------------------------------------


def _step_function(
    order: int, big_l: float, lambdas: Sequence[float], discretization: str
) -> casadi.Function:
    """One sample of Levant's differentiator (`smc_design.estimation.levant_rates`, the rates
    of a ``levant`` observer) on the noisy test signal, with the running max of each
    |z_i - f^(i)| from the transient on.

    The accumulator is (z_0..z_n, max error_0..n, k, T, eps, t_0); the input is the noise
    draw in [-1, 1]. z(k+1) = z(k) + T rate(z(k), f(t_k) + eps u_k, T_s = T) is compared with
    f^(i)(t_(k+1)).
    """
    n = order
    f = sympy.Symbol("f", real=True)
    z = [sympy.Symbol(f"z{i}", real=True) for i in range(n + 1)]
    rates = levant_rates(
        f, z, sympy.Float(big_l), [sympy.Float(v) for v in lambdas], discretization == "taylor"
    )
    acc = casadi.SX.sym("acc", 2 * (n + 1) + 4)
    noise = casadi.SX.sym("u")
    state, worst = acc[: n + 1], acc[n + 1 : 2 * (n + 1)]
    k, period, eps, start = (acc[2 * (n + 1) + j] for j in range(4))
    measured = signal_derivative(k * period, 0, n, big_l, casadi.sin) + eps * noise
    mapping = {f: measured, SAMPLE_PERIOD: period, **{z[i]: state[i] for i in range(n + 1)}}
    following = state + period * casadi.vertcat(*(sympy_to_casadi(r, mapping) for r in rates))
    t_next = (k + 1) * period
    truth = casadi.vertcat(
        *(signal_derivative(t_next, i, n, big_l, casadi.sin) for i in range(n + 1))
    )
    error = casadi.fabs(following - truth)
    worst_next = casadi.if_else(t_next >= start, casadi.fmax(worst, error), worst)
    out = casadi.vertcat(following, worst_next, k + 1, period, eps, start)
    return casadi.Function(f"levant{n}_{discretization}", [acc, noise], [out])


_BLOCK = 16  # samples per iteration of the fold: fewer calls, the same arithmetic


def _rollout(step: casadi.Function, count: int) -> casadi.Function:
    """``count`` samples of ``step`` as one function (accumulator, draws[1 x count]) -> the
    final accumulator: a CasADi fold over blocks of `_BLOCK` samples, then the remainder."""
    acc = casadi.SX.sym("acc", step.size1_in(0))
    draws = casadi.SX.sym("u", _BLOCK)
    state = acc
    for j in range(_BLOCK):
        state = step(state, draws[j])
    block = casadi.Function("block", [acc, draws], [state])
    blocks, rest = divmod(count, _BLOCK)
    start = casadi.MX.sym("acc", step.size1_in(0))
    noise = casadi.MX.sym("u", 1, count)
    state = start
    if blocks:
        state = block.fold(blocks)(
            state, casadi.reshape(noise[:, : blocks * _BLOCK], _BLOCK, blocks)
        )
    if rest:
        state = step.fold(rest)(state, noise[:, blocks * _BLOCK :])
    return casadi.Function("rollout", [start, noise], [state])


def _start(order: int, period: float, eps: float, transient: float) -> np.ndarray:
    n = order
    return np.concatenate([np.zeros(2 * (n + 1)), [0.0, period, eps, transient]])


def _worst(final: Any, order: int, what: str) -> list[float]:
    values = np.asarray(final, dtype=float).ravel()[order + 1 : 2 * (order + 1)]
    if not np.all(np.isfinite(values)):
        raise smc_design.SimulationError(f"the differentiator diverged ({what})")
    return [float(v) for v in values]


def _sweep(
    discretization: str,
    sweep: str,
    values: Sequence[float],
    errors: list[list[float]],
    order: int,
    big_l: float,
) -> AccuracySweep:
    columns = np.array(errors).T
    slopes = [log_slope(values, column)[0] for column in columns]
    ratios = np.array(
        [np.divide(row, _scale(sweep, order, big_l, v)) for v, row in zip(values, errors)]
    )
    return AccuracySweep(
        discretization=discretization,
        sweep=sweep,
        values=tuple(values),
        errors=errors,
        slopes=slopes,
        theory=_theory(sweep, order),
        mu=[float(m) for m in ratios.max(axis=0)],
    )


def differentiator_accuracy(
    order: int = 2,
    L: float = 1.0,  # noqa: N803 (the theory's name)
    periods: Sequence[float] | None = None,
    noise: Sequence[float] | None = None,
    discretizations: Sequence[str] = DISCRETIZATIONS,
    duration: float = DEFAULT_DURATION,
    transient: float = DEFAULT_TRANSIENT,
    noise_period: float = DEFAULT_NOISE_PERIOD,
    seed: int = 0,
    lambdas: Sequence[float] | None = None,
) -> DifferentiatorAccuracy:
    """Measure a Levant differentiator's max errors against the sample time and the noise.

    Parameters
    ----------
    order
        n, 1 to 5.
    L
        The bound of |f^(n+1)| the gains use; the test signal (`signal_derivative`) meets it.
    periods
        The sample periods of the noiseless sweep, s: at least two distinct, each > 0
        (default `default_periods`).
    noise
        The noise amplitudes eps of the noisy sweep: at least two distinct, each > 0 (default
        `default_noise`: L times 1e-6 .. 1e-3 at n = 2).
    discretizations
        Some of ``"taylor"``, ``"euler"``.
    duration, transient
        The run length and the time from which errors count, s (0 <= transient < duration).
    noise_period
        The sample period of the noisy sweep, s.
    seed
        Of the noise draws (uniform in [-1, 1], scaled by each eps).
    lambdas
        lambda_0 .. lambda_n (default the standard gains `LEVANT_LAMBDAS`).

    Returns
    -------
    DifferentiatorAccuracy

    Raises
    ------
    DesignError
        Naming the argument that is out of range.

    Examples
    --------
    >>> result = differentiator_accuracy(2, periods=(0.002, 0.004, 0.008), noise=(1e-5, 1e-4),
    ...                                  duration=20.0)
    >>> [round(s) for s in result.sampled["taylor"].slopes]
    [3, 2, 1]
    >>> result.sampled["euler"].short_of_theory()
    [1]
    """
    order = _order(order)
    big_l = _positive(L, "L")
    lambdas = _lambdas(lambdas, order)
    periods = _distinct(
        default_periods(order) if periods is None else periods, "periods", "sample periods"
    )
    noise = _distinct(
        default_noise(order, big_l) if noise is None else noise, "noise", "noise amplitudes"
    )
    discretizations = _discretizations(discretizations)
    duration = _positive(duration, "duration")
    transient = float(transient)
    if not (math.isfinite(transient) and 0 <= transient < duration):
        raise DesignError(
            "transient", f"must be >= 0 and < duration = {duration:g} s, got {transient!r}"
        )
    noise_period = _positive(noise_period, "noise_period")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise DesignError("seed", f"expected a non-negative integer, got {seed!r}")
    for period in periods:
        _steps(duration, period, "periods")
        if period * 10 > duration - transient:
            raise DesignError(
                "periods", f"T = {period:g} s: fewer than 10 samples after the transient"
            )
    steps = _steps(duration, noise_period, "noise_period")
    draws = np.random.default_rng(seed).uniform(-1.0, 1.0, (1, steps))
    sampled: dict[str, AccuracySweep] = {}
    noisy: dict[str, AccuracySweep] = {}
    for name in discretizations:
        step = _step_function(order, big_l, lambdas, name)
        errors = []
        for period in periods:
            count = _steps(duration, period, "periods")
            final = _rollout(step, count)(
                _start(order, period, 0.0, transient), np.zeros((1, count))
            )
            errors.append(_worst(final, order, f"{name}, T = {period:g} s"))
        sampled[name] = _sweep(name, "period", periods, errors, order, big_l)
        runs = _rollout(step, steps).map(len(noise))
        starts = np.column_stack([_start(order, noise_period, eps, transient) for eps in noise])
        finals = np.asarray(runs(starts, draws))
        errors = [
            _worst(finals[:, j], order, f"{name}, eps = {eps:g}") for j, eps in enumerate(noise)
        ]
        noisy[name] = _sweep(name, "noise", noise, errors, order, big_l)
    return DifferentiatorAccuracy(
        order=order,
        big_l=big_l,
        lambdas=lambdas,
        periods=periods,
        noise=noise,
        noise_period=noise_period,
        duration=duration,
        transient=transient,
        seed=int(seed),
        sampled=sampled,
        noisy=noisy,
    )


# -- a design's Levant observers and its closed loop -------------------------------------------


@dataclass(frozen=True)
class LevantObserver:
    """A design's ``levant`` observer, as the accuracy study needs it.

    Attributes
    ----------
    name, order, big_l, lambdas, discretization
        Its table's values (gains evaluated at the design's parameters).
    estimates
        Estimated name -> (its state, that state's i).
    """

    name: str
    order: int
    big_l: float
    lambdas: tuple[float, ...]
    discretization: str
    estimates: dict[str, tuple[str, int]]


def levant_observers(design: smc_design.Design | str) -> list[LevantObserver]:
    """The design's ``[[observers]]`` of kind ``levant``, in file order.

    Raises
    ------
    DesignError
        ``observers`` when the design has none.

    Examples
    --------
    >>> [(o.name, o.order, o.big_l) for o in levant_observers("pendulum_levant")]
    [('diff', 2, 100.0)]
    """
    design = as_design(design)
    sensing = design.sensing
    found = []
    for observer in sensing.observers if sensing else ():
        if observer.kind != "levant" or observer.order is None:
            continue
        # the observer row holds its gains evaluated at the design's parameters already
        found.append(
            LevantObserver(
                name=observer.name,
                order=observer.order,
                big_l=observer.values["L"],
                lambdas=tuple(observer.values[f"lambda{k}"] for k in range(observer.order + 1)),
                discretization=observer.discretization or "taylor",
                estimates={
                    name: (state, observer.states.index(state))
                    for name, state in observer.estimates.items()
                },
            )
        )
    if not found:
        raise DesignError(
            "observers",
            f'{design.name} has no [[observers]] of kind "levant" (the differentiator\'s'
            " accuracy is measured on one; pendulum_levant has one)",
        )
    return found


def _closed_loop_document(document: Mapping[str, Any], period: float) -> dict[str, Any]:
    """The design's document sampled at ``period`` with dt = period, sensors without noise."""
    changed = copy.deepcopy(dict(document))
    scenario = changed.setdefault("scenario", {})
    scenario.update({"sample_time": period, "dt": period})
    scenario.pop("noise", None)
    method = smc_design.INTEGRATORS.get(str(scenario.get("integrator", "rk4")))
    if method is not None and method.adaptive:  # a sampled loop steps with a fixed step
        for key in ("integrator", "rtol", "atol"):
            scenario.pop(key, None)
    measurements = changed.get("measurements", {})
    measurements.pop("noise", None)
    measurements.pop("quantization", None)
    return changed


def closed_loop_accuracy(
    design: smc_design.Design | str, periods: Sequence[float] | None = None
) -> ClosedLoopAccuracy:
    """Run the design's closed loop at each sample time and fit the slope of each Levant
    estimate's max error against T.

    Parameters
    ----------
    design
        A design with a ``levant`` observer and a ``[scenario]``.
    periods
        The sample times, s: at least two distinct, each > 0 (default T0/4, T0/2, T0, 2 T0 with
        T0 the scenario's ``sample_time``, else its ``dt``).

    Examples
    --------
    >>> row = closed_loop_accuracy("pendulum_levant", periods=(0.0005, 0.001, 0.002))
    >>> [(e.name, round(e.slope), e.theory) for e in row.estimates]
    [('e2', 2, 2.0)]
    """
    design = as_design(design)
    observers = levant_observers(design)
    if periods is None:
        base = design.scenario.sample_time or design.scenario.dt
        periods = tuple(base * f for f in (0.25, 0.5, 1.0, 2.0))
    periods = _distinct(periods, "periods", "sample times")
    errors: dict[str, list[float]] = {}
    for period in periods:
        try:
            sampled = smc_design.load_design(_closed_loop_document(design.document, period))
        except DesignError as exc:  # the design's own field, in a scenario it did not ask for
            raise DesignError(
                "closed_loop", f"{design.name} sampled at T = dt = {period:g} s: {exc}"
            ) from None
        result = smc_design.simulate(sampled)
        for name, values in result.estimation.items():
            errors.setdefault(name, []).append(math.nan if values["max"] is None else values["max"])
    rows = []
    for observer in observers:
        for name, (state, index) in observer.estimates.items():
            if name not in errors:  # the measured signal itself: no estimation error
                continue
            rows.append(
                ClosedLoopEstimate(
                    name=name,
                    observer=observer.name,
                    state=state,
                    index=index,
                    max_errors=errors[name],
                    slope=log_slope(periods, errors[name])[0],
                    theory=float(observer.order + 1 - index),
                )
            )
    return ClosedLoopAccuracy(design.name, periods, rows)


def design_differentiator_accuracy(
    design: smc_design.Design | str, closed_loop: bool = True, **options: Any
) -> list[DifferentiatorAccuracy]:
    """`differentiator_accuracy` at the order, L and gains of each Levant observer of a design,
    each with the design's closed-loop row for its estimates.

    Parameters
    ----------
    design
        A design with at least one ``levant`` observer.
    closed_loop
        Also run `closed_loop_accuracy` (at its default periods).
    **options
        Passed to `differentiator_accuracy` (``periods``, ``noise``, ``duration``, ...).

    Examples
    --------
    >>> [r.closed_loop.estimates[0].name for r in design_differentiator_accuracy(
    ...     "pendulum_levant", periods=(0.002, 0.004), noise=(1e-3, 1e-2), duration=20.0)]
    ['e2']
    """
    design = as_design(design)
    observers = levant_observers(design)
    loop = closed_loop_accuracy(design) if closed_loop else None
    out = []
    for observer in observers:
        result = differentiator_accuracy(
            observer.order, observer.big_l, lambdas=observer.lambdas, **options
        )
        row = None
        if loop is not None:
            row = replace(
                loop, estimates=[e for e in loop.estimates if e.observer == observer.name]
            )
        out.append(replace(result, observer=observer.name, design=design.name, closed_loop=row))
    return out
