"""``smc-design bounds``: reaching-time bounds per surface, checked against the simulation, and
the sliding phase that follows.

For every surface, with s0 its value at the scenario's initial condition: the paper's t1, t2 and
t_bound = t1 + t2 (double power law, eq. 32 sign corrected), the uniform t_fixed, the exact
time t_exact of the ideal (sign) law, t_smoothed, the time to enter the boundary layer
|s| <= delta under the design's smoothing (with smoothing the reaching is no longer
finite-time), and t_sim, when the closed-loop simulation first has |s| <= delta. Then the
sliding phase: on s = 0 the remaining dynamics, linearized at the origin with python-control,
and the time they need to bring the tracking error under the 0.02 m tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi
import control
import numpy as np
import sympy
from matplotlib.figure import Figure
from scipy.linalg import null_space

import smc_design
from smc_design.core import CASADI, DesignError, is_real, sympy_to_casadi
from smc_design.schema import TIME, Scenario, as_design
from smc_design.simulation import (
    SimulationResult,
    reference_signals,
    reference_values,
    tracking_error,
)
from smc_design.synthesis import SurfaceRates, piecewise_derivative, surface_rates, to_backend

from .reaching_time import (
    Quantity,
    double_power_bound_expressions,
    exact_reaching_time,
    generalized_super_twisting_lyapunov_bound,
    generalized_super_twisting_reaching_time,
    paper_bounds,
    smoothed_reaching_time,
    super_twisting_lyapunov_bound,
    super_twisting_optimized_bound,
    super_twisting_reaching_time,
)

__all__ = [
    "DEFAULT_DELTA",
    "RELATIVE_DELTA",
    "Bounds",
    "SlidingPhase",
    "SurfaceBounds",
    "compute_bounds",
]

DEFAULT_DELTA = 1e-3
"""The band D of a surface that starts at s0 = 0 (no scale to be relative to)."""
RELATIVE_DELTA = 1e-3
"""By default the band is D = RELATIVE_DELTA |s0| per surface: the same band whatever the unit
of s (an absolute 0.001 gave t_sim = 0.064 s with s in m and 0.076 s in mm for one loop)."""


def band(delta: float | None, s0: float) -> float:
    """The boundary layer D of a surface starting at ``s0``: ``delta`` when given (in the
    surface's units), else `RELATIVE_DELTA` |s0| (`DEFAULT_DELTA` at s0 = 0).

    Examples
    --------
    >>> band(None, -2.5), band(None, 0.0), band(0.01, -2.5)
    (0.0025, 0.001, 0.01)
    """
    if delta is not None:
        return delta
    return RELATIVE_DELTA * abs(s0) if s0 != 0 else DEFAULT_DELTA


SLIDING_MARGIN = 0.15  # the sliding-phase estimate must explain the simulation within 15 %


@dataclass(frozen=True)
class SurfaceBounds:
    """The reaching-time quantities of one surface (``None`` where one does not exist)."""

    expr: str
    law: str
    s0: float
    delta: float
    values: dict[str, float | None]
    reasons: dict[str, str]
    reaching_residual: float | None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of one surface (the keys of docs/cli.md, plus reasons)."""
        return {
            "expr": self.expr,
            "law": self.law,
            "s0": self.s0,
            "delta": self.delta,
            **self.values,
            "reasons": self.reasons,
            "reaching_residual": self.reaching_residual,
        }


@dataclass(frozen=True, kw_only=True)
class SlidingPhase:
    """The dynamics left on s = 0, and how they explain the simulated convergence time."""

    poles: list[complex]
    slowest_pole: float | None
    reaching_end: float | None
    error_at_reaching_end: float | None
    predicted_convergence: float | None
    simulated_convergence: float | None
    margin: float | None
    note: str

    @classmethod
    def unavailable(
        cls,
        note: str,
        poles: list[complex] | None = None,
        slowest: float | None = None,
        simulated: float | None = None,
    ) -> SlidingPhase:
        """A sliding phase that cannot be predicted, and why."""
        return cls(
            poles=poles or [],
            slowest_pole=slowest,
            reaching_end=None,
            error_at_reaching_end=None,
            predicted_convergence=None,
            simulated_convergence=simulated,
            margin=None,
            note=note,
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON form."""
        return {
            "poles": [[p.real, p.imag] for p in self.poles],
            "slowest_pole": self.slowest_pole,
            "reaching_end": self.reaching_end,
            "error_at_reaching_end": self.error_at_reaching_end,
            "predicted_convergence_time": self.predicted_convergence,
            "simulated_convergence_time": self.simulated_convergence,
            "relative_margin": self.margin,
            "note": self.note,
        }


@dataclass(frozen=True, eq=False, kw_only=True)
class Bounds:
    """All bounds of a design, with the simulation they were checked against."""

    design: str
    smoothing: str
    delta: float | None  # None: the band is relative, RELATIVE_DELTA |s0| per surface
    surfaces: list[SurfaceBounds]
    sliding: SlidingPhase
    simulation: SimulationResult = field(repr=False)
    perturbations: tuple[str, ...] = ()  # what the simulated run has that the ideal law lacks

    def band_text(self) -> str:
        """The boundary layer in words: ``0.001`` given, or ``1e-3 |s0| (0.0025, 0.04)``."""
        if self.delta is not None:
            return f"{self.delta:g}"
        each = ", ".join(f"{s.delta:g}" for s in self.surfaces)
        return f"{RELATIVE_DELTA:g} |s0| ({each})"

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``smc-design bounds --json``."""
        return {
            "design": self.design,
            "smoothing": self.smoothing,
            "delta": self.delta,
            "delta_relative": RELATIVE_DELTA if self.delta is None else None,
            "surfaces": [s.to_dict() for s in self.surfaces],
            "sliding_phase": self.sliding.to_dict(),
            # the double power law's closed forms, where a surface has that law
            "formulas": {k: sympy.latex(v) for k, v in double_power_bound_expressions().items()}
            if any(s.law == "double_power" for s in self.surfaces)
            else {},
            "notes": _notes(self),
        }

    def table(self) -> str:
        """A short text table."""
        keys = ("t1", "t2", "t_bound", "t_fixed", "t_exact", "t_smoothed", "t_sim")
        width = max(13, *(len(s.law) for s in self.surfaces))
        for key in ("t_bound_perturbed", "t_bound_optimized"):
            if any(s.values.get(key) is not None for s in self.surfaces):
                keys = (*keys[:3], key, *keys[3:])
        lines = [
            f"design {self.design}: reaching times in s (smoothing {self.smoothing},"
            f" boundary layer |s| <= {self.band_text()})",
            "",
            f"{'surface':<28} {'law':<{width}} {'s0':>9} "
            + " ".join(
                f"{k.replace('_optimized', '_opt').replace('_perturbed', '_L'):>10}" for k in keys
            ),
        ]
        for s in self.surfaces:
            shown = " ".join(f"{_fmt(s.values.get(k)):>10}" for k in keys)
            lines.append(f"{s.expr[:28]:<28} {s.law:<{width}} {s.s0:>9.4g} {shown}")
        lines += [""] + [f"note: {n}" for n in _notes(self)]
        sp = self.sliding
        lines += ["", f"sliding phase: {sp.note}"]
        if sp.predicted_convergence is not None and sp.simulated_convergence is None:
            lines.append(
                f"  predicted convergence {sp.predicted_convergence:.3f} s; the simulated run"
                " did not converge to the tolerance within the scenario"
            )
        elif sp.predicted_convergence is not None:
            lines.append(
                f"  predicted convergence {sp.predicted_convergence:.3f} s, simulated"
                f" {_fmt(sp.simulated_convergence)} s (relative margin {_fmt(sp.margin)})"
            )
        elif sp.reaching_end is not None:
            lines.append(f"  simulated convergence {_fmt(sp.simulated_convergence)} s")
        return "\n".join(lines)

    def plot(self) -> Figure:
        """|s_i(t)| on a log scale with t1, t_bound, t_exact and t_smoothed marked."""
        result = self.simulation
        fig = Figure(figsize=(8, 2.8 * len(self.surfaces) + 0.6), layout="constrained")
        axes = fig.subplots(len(self.surfaces), 1, squeeze=False)[:, 0]
        for i, (ax, sb) in enumerate(zip(axes, self.surfaces)):
            magnitude = np.maximum(np.abs(result.surfaces[:, i]), 1e-12)
            ax.semilogy(result.t, magnitude, color="C0", lw=1.5, label=f"|s{i + 1}(t)| simulated")
            ax.axhline(sb.delta, color="0.4", ls=":", lw=1, label=f"delta = {sb.delta:g}")
            marks = [
                ("t1", "C1", "--"),
                ("t_bound", "C3", "--"),
                ("t_bound_optimized", "C5", "--"),
                ("t_bound_perturbed", "C6", "--"),
                ("t_exact", "C2", "-"),
                ("t_smoothed", "C4", "-."),
            ]
            seen = [sb.values.get(k) for k in ("t_exact", "t_smoothed", "t_sim")]
            horizon = max(v for v in (*seen, 0.05) if v is not None)
            if sb.values.get("t_bound") is not None and sb.values["t_bound"] < 20 * horizon:
                horizon = max(horizon, sb.values["t_bound"])
            for key, color, style in marks:
                value = sb.values.get(key)
                if value is None:
                    continue
                if value > 1.6 * horizon:  # a conservative estimate: named, off the axis
                    ax.plot(
                        [], [], color=color, ls=style, label=f"{key} = {value:.3g} s (off scale)"
                    )
                else:
                    ax.axvline(value, color=color, ls=style, lw=1.2, label=f"{key} = {value:.3g} s")
            ax.set(
                xlim=(0, 1.6 * horizon),
                ylim=(min(sb.delta / 10, magnitude.min() * 0.5), max(abs(sb.s0), 1) * 2),
                xlabel="t [s]",
                ylabel=f"|s{i + 1}|",
                title=f"s{i + 1} = {sb.expr} ({sb.law})",
            )
            ax.grid(True, which="both", alpha=0.25)
            ax.legend(fontsize=7, loc="upper right")
        fig.suptitle(f"Reaching phase of {self.design}")
        return fig


def _fmt(value: float | None) -> str:
    return "null" if value is None else f"{value:.4g}"


def _joined(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _notes(b: Bounds) -> list[str]:
    laws = {s.law for s in b.surfaces}
    notes = []
    if "double_power" in laws:
        notes.append(
            "t1, t2, t_bound and t_fixed are for the ideal law with sign(s); eq. 32 of the paper"
            " has a sign error (negative as printed), corrected here; for |s0| <= 1, t1 = 0."
        )
    if "super_twisting" in laws:
        notes.append(
            "super_twisting: t_bound is the Lyapunov bound with the P of Moreno and Osorio"
            " (2012) in the form free of the unit of s, T <= 2 V(zeta0)^(1/2)"
            " (P^-1)_11^(1/2)/lambda_min(Q, P); t_bound_optimized the same with P chosen to"
            " minimize it from (s0, z = 0); t_bound_perturbed (t_L) the bound of the perturbed"
            " loop, every perturbation with |d/dt| <= the design's L (P and the S-procedure"
            " multiplier optimized); t_exact the exact time of the unperturbed law with sign"
            " from (s0, z = 0) to the origin (linear in the time tau, dt = 2 |zeta1| dtau)."
        )
    if "generalized_super_twisting" in laws:
        notes.append(
            "generalized_super_twisting: t_bound is a quadratic Lyapunov bound in"
            " zeta = (phi1(s), z) free of the unit of s (lambda_min(Q, P), exponential decay at"
            " rate lambda k3 while V is large, then the V^(1/2) phase), P chosen to minimize it;"
            " t_exact the exact time of the unperturbed law (dtau = phi1'(s) dt makes the loop"
            " linear)."
        )
    if b.smoothing.split()[0] != "sign":
        notes.append(
            f"with {b.smoothing} smoothing the reaching is not finite-time: t_smoothed is the"
            f" time to enter |s| <= {b.band_text()}, t_sim the time after which the simulated |s|"
            " stays there."
        )
    else:
        notes.append(
            f"t_sim is the time after which the simulated |s| stays within {b.band_text()} to the"
            " end of the run."
        )
    if b.perturbations:
        notes.append(
            f"t_sim is measured with {_joined(b.perturbations)}, which t_exact, t_smoothed and"
            " the bounds leave out: t_sim may exceed them."
        )
    never = [f"s{i + 1}" for i, s in enumerate(b.surfaces) if s.values.get("t_sim") is None]
    if never:
        notes.append(
            f"t_sim of {', '.join(never)} is null: the simulated |s| does not stay within"
            f" {b.band_text()} to the end of the run."
        )
    for i, s in enumerate(b.surfaces):
        if s.reaching_residual is not None and s.reaching_residual > 1e-6:
            notes.append(
                f"s{i + 1}: the law enforces its reaching law only approximately: along the"
                f" simulated run |sdot - R(s)| reaches {s.reaching_residual:.3g} of max |R(s)|,"
                " so t_sim need not match t_smoothed."
            )
    return notes


def _rate_function(law: smc_design.ControlLaw, index: int) -> casadi.Function:
    """R(s, c) of surface ``index`` as a function of s and the row's controller states."""
    reaching = law.reaching[index]
    s = casadi.SX.sym("s")
    c = casadi.SX.sym("c", len(reaching.state_names(index)))
    values = {sympy.Symbol(n, real=True): v for n, v in law.parameters.items()}
    states = [c[i] for i in range(c.shape[0])]
    rate = reaching.rate(s, law.smoothing, CASADI, values, states)
    return casadi.Function("R", [s, c], [rate])


def _row_states(law: smc_design.ControlLaw, index: int, result: SimulationResult) -> np.ndarray:
    """The recorded values of surface ``index``'s row states, (n_row_states, samples)."""
    names = list(law.controller_states)
    columns = [names.index(n) for n in law.reaching[index].state_names(index)]
    return result.controller_states[:, columns].T


def _not_applicable(law: smc_design.ControlLaw, index: int) -> str:
    """Why the reaching analysis of surface ``index`` does not apply ('' when it does)."""
    reaching = law.reaching[index]
    if reaching is None:
        return "the design gives its law explicitly: no reaching law, no reaching analysis"
    return ""


def _settling_time(t: np.ndarray, magnitude: np.ndarray, delta: float) -> float | None:
    """The time after which |s| stays within delta to the end of the run (interpolated at the
    last exit), None if it ends outside: a super-twisting s crosses zero several times before
    it stays, so the first entry would not be its reaching time."""
    outside = np.flatnonzero(magnitude > delta)
    if outside.size == 0:
        return 0.0
    k = int(outside[-1])
    if k == magnitude.size - 1:
        return None
    a, b = magnitude[k], magnitude[k + 1]
    return float(t[k] + (t[k + 1] - t[k]) * (a - delta) / (a - b))


Gains = dict[str, list[float]]  # a reaching law's gains as numbers (`ReachingLaw.numbers`)


def _double_power_times(name: str, gains: Gains, s0: float) -> dict[str, Quantity]:
    (a1, a2), (r1, r2) = gains["alpha"], gains["power"]
    times = {key: Quantity(value) for key, value in paper_bounds(a1, a2, r1, r2, s0).items()}
    return {**times, "t_exact": exact_reaching_time(name, gains, s0)}


def _super_twisting_times(name: str, gains: Gains, s0: float) -> dict[str, Quantity]:
    k1, k2 = gains["k1"][0], gains["k2"][0]
    why = "t1 and t2 are the double power law's; super_twisting has a Lyapunov bound"
    return {
        "t1": Quantity(None, why),
        "t2": Quantity(None, why),
        "t_bound": Quantity(super_twisting_lyapunov_bound(k1, k2, s0)),
        "t_bound_optimized": Quantity(super_twisting_optimized_bound(k1, k2, s0)),
        "t_bound_perturbed": _perturbed_bound(k1, k2, s0, gains),
        "t_fixed": Quantity(
            None, "super_twisting: the time grows with |s0|^(1/2): no uniform bound"
        ),
        "t_exact": Quantity(super_twisting_reaching_time(k1, k2, s0)),
    }


def _perturbed_bound(k1: float, k2: float, s0: float, gains: Gains) -> Quantity:
    """The bound against the design's L (every perturbation with |d/dt| <= L), or why none."""
    if "L" not in gains:
        return Quantity(None, "the design states no perturbation bound L")
    value = super_twisting_optimized_bound(k1, k2, s0, big_l=gains["L"][0])
    if not math.isfinite(value):
        return Quantity(None, "no quadratic Lyapunov certificate found against L")
    return Quantity(value)


def _generalized_super_twisting_times(name: str, gains: Gains, s0: float) -> dict[str, Quantity]:
    k1, k2, k3 = (gains[k][0] for k in ("k1", "k2", "k3"))
    why = "t1 and t2 are the double power law's; this law has a Lyapunov bound"
    return {
        "t1": Quantity(None, why),
        "t2": Quantity(None, why),
        "t_bound": Quantity(generalized_super_twisting_lyapunov_bound(k1, k2, k3, s0)),
        "t_fixed": Quantity(None, f"{name}: the time grows with |s0|: no uniform bound"),
        "t_exact": Quantity(generalized_super_twisting_reaching_time(k1, k2, k3, s0)),
    }


def _exact_time_only(name: str, gains: Gains, s0: float) -> dict[str, Quantity]:
    why = f"t1 + t2 is the double power law's bound; {name} has its exact time only"
    return {
        "t1": Quantity(None, why),
        "t2": Quantity(None, why),
        "t_bound": Quantity(None, why),
        "t_fixed": Quantity(
            None,
            f"{name}: the reaching time grows without bound with |s0|: there is no uniform"
            " (fixed-time) bound",
        ),
        "t_exact": exact_reaching_time(name, gains, s0),
    }


TimesOfLaw = Callable[[str, Gains, float], dict[str, Quantity]]

REACHING_TIMES: dict[str, TimesOfLaw] = {
    "double_power": _double_power_times,
    "super_twisting": _super_twisting_times,
    "generalized_super_twisting": _generalized_super_twisting_times,
}
"""Reaching law -> its bounds and exact reaching time from s0 (``t1``, ``t2``, ``t_bound``,
``t_bound_optimized``, ``t_fixed``, ``t_exact``); a law without a row has its exact time only
(`exact_reaching_time`). A new reaching law with a bound of its own is a row here."""


def _surface_bounds(
    law: smc_design.ControlLaw,
    index: int,
    result: SimulationResult,
    delta: float | None,
    residual: float | None,
) -> SurfaceBounds:
    reaching = law.reaching[index]
    s0 = float(result.surfaces[0, index])
    values: dict[str, float | None] = {}
    reasons: dict[str, str] = {}

    def put(key: str, quantity: Quantity) -> None:
        values[key] = quantity.value
        if quantity.value is None:
            reasons[key] = quantity.reason

    delta = band(delta, s0)
    crossing = _settling_time(result.t, np.abs(result.surfaces[:, index]), delta)
    simulated = Quantity(
        crossing,
        "" if crossing is not None else f"the simulated |s| does not stay within {delta:g}",
    )
    why = _not_applicable(law, index)
    if why:
        for key in ("t1", "t2", "t_bound", "t_fixed", "t_exact"):
            put(key, Quantity(None, why))
        put("t_smoothed", Quantity(None, why))
        put("t_sim", simulated)
        return SurfaceBounds(
            str(law.in_commands(law.surfaces[index])), "none", s0, delta, values, reasons, None
        )
    gains = reaching.numbers(law.parameters)
    times = REACHING_TIMES.get(reaching.name, _exact_time_only)
    for key, quantity in times(reaching.name, gains, s0).items():
        put(key, quantity)
    if reaching.state_names(index):
        put(
            "t_smoothed",
            Quantity(None, f"{reaching.name} has controller states: its reaching loop is (s, c)"),
        )
    else:
        rate = _rate_function(law, index)
        put("t_smoothed", smoothed_reaching_time(lambda s: float(rate(s, [])), s0, delta))
    put("t_sim", simulated)
    return SurfaceBounds(
        str(law.in_commands(law.surfaces[index])),
        reaching.name,
        s0,
        delta,
        values,
        reasons,
        residual,
    )


def _reaching_residuals(
    law: smc_design.ControlLaw, result: SimulationResult, split: SurfaceRates
) -> list[float | None]:
    """max |sdot - R(s)| / max |R(s)| per surface along the run, sdot from the model (None
    for an implicitly discretized law: it imposes its discrete update, not R(s))."""
    if law.sampled:
        return [None] * len(law.surfaces)
    model = law.model
    x = casadi.SX.sym("x", len(model.states))
    r = casadi.SX.sym("r", len(law.reference_names))
    u = casadi.SX.sym("u", len(model.inputs))
    c = casadi.SX.sym("c", len(law.controller_states))
    mapping = law.casadi_symbols(x, r, law.parameter_vector(), u=u, c=c)
    rates = casadi.vertcat(*(sympy_to_casadi(e, mapping) for e in split.rates))
    sdot = casadi.Function("sdot", [x, r, u, c], [rates]).map(result.t.size)
    references = reference_values(result.scenario, law, result.t).T
    measured = np.asarray(
        # the law's own states: an output-feedback run records its observers' after them
        sdot(
            result.states.T,
            references,
            result.inputs.T,
            result.controller_states[:, : len(law.controller_states)].T,
        )
    )
    out: list[float | None] = []
    for i in range(len(law.surfaces)):
        if _not_applicable(law, i):
            out.append(None)
            continue
        rate = _rate_function(law, i).map(result.t.size)
        target = np.asarray(rate(result.surfaces[:, i][None, :], _row_states(law, i, result)))
        target = target.ravel()
        scale = max(np.abs(target).max(), 1e-300)
        out.append(float(np.abs(measured[i] - target).max() / scale))
    return out


def _outer_phase(
    design: smc_design.Design,
    result: SimulationResult,
    surfaces: list[SurfaceBounds],
    delta: float | None,
) -> SlidingPhase:
    """A cascade's sliding phase is its outer closed loop: on s = 0 the robot follows v_c,
    omega_c exactly, which is what the outer design's own bounds assume; here its surfaces
    are read from the cascade's run, from the time the inner surfaces reached."""
    outer = design.outer
    law = outer.law
    reach = [s.values.get("t_sim") for s in surfaces]
    simulated = result.metrics["convergence_time"]
    assumption = (
        f"a cascade: on s = 0 the robot follows the outer commands exactly, the outer design"
        f" {outer.design.name}'s closed loop; its bounds (smc-design bounds"
        f" {outer.design.name}) assume that"
    )
    if any(t is None for t in reach) or not law.surfaces:
        return SlidingPhase.unavailable(
            f"{assumption}, which this run never reaches (an inner surface stays outside its"
            " boundary layer)",
            simulated=simulated,
        )
    start = max(reach)
    after = result.t >= start
    s = _outer_surfaces(law, result, design.parameters)[after]
    parts = []
    for i, expression in enumerate(law.surfaces):
        layer = band(delta, float(s[0, i]))
        settled = _settling_time(result.t[after], np.abs(s[:, i]), layer)
        parts.append(
            f"outer s{i + 1} = {expression}: {abs(s[0, i]):.3g} at {start:.3f} s,"
            + (
                f" inside |s| <= {layer:g} from {settled:.3f} s"
                if settled is not None
                else f" not within {layer:g} by the end"
            )
        )
    return SlidingPhase(
        poles=[],
        slowest_pole=None,
        reaching_end=start,
        error_at_reaching_end=None,
        predicted_convergence=None,
        simulated_convergence=simulated,
        margin=None,
        note=f"{assumption}, from {start:.3f} s here (the inner surfaces' t_sim); "
        + "; ".join(parts),
    )


def _outer_surfaces(
    law: smc_design.ControlLaw, result: SimulationResult, parameters: Mapping[str, float]
) -> np.ndarray:
    """The outer law's surfaces along a cascade's run, at the cascade's parameter values
    (which replace the outer design's): (samples, surfaces)."""
    x = casadi.SX.sym("x", len(result.state_names))
    t = casadi.SX.sym("t")
    values = {sympy.Symbol(n, real=True): x[i] for i, n in enumerate(result.state_names)}
    values.update(
        {
            sympy.Symbol(n, real=True): sympy_to_casadi(e, {TIME: t})
            for n, e in zip(law.reference_names, reference_signals(result.scenario, law))
        }
    )
    values.update({sympy.Symbol(n, real=True): parameters[n] for n in law.parameters})
    surfaces = casadi.Function(
        "s", [x, t], [casadi.vertcat(*(sympy_to_casadi(e, values) for e in law.surfaces))]
    )
    return np.asarray(surfaces.map(len(result.t))(result.states.T, result.t[None, :])).T


def _references_at_start(scenario: Scenario, law: smc_design.ControlLaw) -> tuple[list[float], str]:
    """The law's ``r`` at t = 0, and ``""``; or, where a signal is not a finite real number
    there (the rate 1/(2 sqrt(t)) of 2 + sqrt(t)), what it is.

    Examples
    --------
    >>> design = smc_design.load_design("paper_nsmc")
    >>> _references_at_start(design.scenario, design.derive())
    ([2.0, 1.0, 0.0, 0.0], '')
    """
    values = []
    for name, signal in zip(law.reference_names, reference_signals(scenario, law)):
        value = sympy.sympify(signal).subs(TIME, 0)
        try:
            number = complex(value)
        except (TypeError, ValueError):  # zoo, a symbol left over
            number = complex(math.nan)
        if not (math.isfinite(number.real) and number.imag == 0):
            return [], f"{name} = {signal} is not a finite real number"
        values.append(number.real)
    return values, ""


ZERO_POLE = 1e-9
"""A pole of the sliding dynamics' linearization this close to 0 (relative to the largest, or
1 1/s) is a pole at 0: inconclusive, not unstable."""


def _sliding_phase(
    law: smc_design.ControlLaw,
    result: SimulationResult,
    surfaces: list[SurfaceBounds],
    split: SurfaceRates,
) -> SlidingPhase:
    """Equivalent-control dynamics on s = 0, linearized at the origin with python-control."""
    model = law.model
    inside = {sympy.Symbol(name, real=True) for name in law.controller_states}
    if any(surface.free_symbols & inside for surface in law.surfaces):
        return SlidingPhase.unavailable(
            "a surface holds a controller state (integral(...)): the sliding dynamics are"
            " not a function of the error state alone",
            simulated=result.metrics["convergence_time"],
        )
    n, m = len(model.states), len(model.inputs)
    x = casadi.SX.sym("x", n)
    r = casadi.SX.sym("r", len(law.reference_names))
    u = casadi.SX.sym("u", m)
    mapping = law.casadi_symbols(x, r, law.parameter_vector(), u=u)

    def function(exprs: Any) -> casadi.Function:
        return casadi.Function(
            "f", [x, r, u], [casadi.vertcat(*(sympy_to_casadi(e, mapping) for e in exprs))]
        )

    gain, drift = function(list(split.decoupling_matrix)), function(list(split.drift))
    dynamics = function(list(model.dynamics))
    surface_jacobian = function(
        list(piecewise_derivative(sympy.Matrix(law.surfaces).jacobian(sympy.Matrix(model.states))))
    )

    def update(t: float, state: np.ndarray, signals: np.ndarray, params: Any) -> np.ndarray:
        zero = np.zeros(m)
        g = np.asarray(gain(state, signals, zero)).reshape(m, m)  # sympy lists row by row
        equivalent = np.linalg.solve(g, -np.asarray(drift(state, signals, zero)).ravel())
        return np.asarray(dynamics(state, signals, equivalent)).ravel()

    scenario = result.scenario
    r0, undefined = _references_at_start(scenario, law)
    if undefined:
        return SlidingPhase.unavailable(
            f"not linearized at t = 0, where {undefined}",
            simulated=result.metrics["convergence_time"],
        )
    system = control.nlsys(
        update, None, inputs=law.reference_names, states=law.state_names, outputs=law.state_names
    )
    try:
        linear = control.linearize(system, np.zeros(n), r0)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return SlidingPhase.unavailable(f"not defined at the origin ({exc}): G is singular there")
    jac = np.asarray(surface_jacobian(np.zeros(n), r0, np.zeros(m))).reshape(m, n)
    if not (np.isfinite(jac).all() and np.isfinite(linear.A).all()):
        return SlidingPhase.unavailable(
            "the surface or the law is not differentiable at the origin (a terminal surface):"
            " no linearization there",
            simulated=result.metrics["convergence_time"],
        )
    tangent = null_space(jac)
    if tangent.shape[1] == 0:
        return SlidingPhase.unavailable(
            "s = 0 is the origin itself: no sliding phase, convergence is reaching"
        )
    restricted = control.ss(
        tangent.T @ linear.A @ tangent, np.zeros((tangent.shape[1], 1)), np.eye(tangent.shape[1]), 0
    )
    poles = [complex(p) for p in restricted.poles()]
    slowest = max(p.real for p in poles)
    reach = [s.values.get("t_sim") for s in surfaces]
    simulated = result.metrics["convergence_time"]
    scale = max([1.0, *(abs(p) for p in poles)])
    if abs(slowest) <= ZERO_POLE * scale:
        # Lyapunov's first method says nothing here: e1' = -2 |e1|^(5/3) sgn e1 on a surface
        # with sig(e1, 5/3) converges, slower than any exponential
        return SlidingPhase.unavailable(
            "the linearization at the origin has a pole at 0: it does not tell whether the"
            " sliding dynamics converge (a power of the state above 1 on the surface, such as"
            " sig(e1, 5/3), converges slower than any exponential); no prediction of the"
            " sliding phase",
            poles,
            slowest,
            simulated,
        )
    if slowest > 0:
        return SlidingPhase.unavailable(
            "the sliding dynamics are unstable at the origin (a pole of the linearization in"
            " the right half-plane)",
            poles,
            slowest,
            simulated,
        )
    if any(t is None for t in reach):
        return SlidingPhase.unavailable(
            "a surface never entered its boundary layer in the run", poles, slowest, simulated
        )
    reaching_end = max(reach)
    tracking = result.tracking
    tracked = [result.state_names.index(n) for n in tracking.names]
    error = float(np.interp(reaching_end, result.t, tracking_error(result.states, tracked)))
    poles_text = ", ".join(f"{p.real:.4g}" for p in poles)
    unit = f" {tracking.unit}" if tracking.unit else ""
    if error <= tracking.tolerance:
        note = (
            f"poles {poles_text} 1/s on s = 0 (linearized at the origin); the tracking error"
            f" is already {error:.3g}{unit} < {tracking.tolerance:g}{unit} when the surfaces enter"
            f" the boundary layer at {reaching_end:.3f} s: convergence happens during the"
            " reaching phase, which dominates; the sliding phase does not limit it"
        )
        return SlidingPhase(
            poles=poles,
            slowest_pole=slowest,
            reaching_end=reaching_end,
            error_at_reaching_end=error,
            predicted_convergence=None,
            simulated_convergence=simulated,
            margin=None,
            note=note,
        )
    sliding_time = math.log(error / tracking.tolerance) / -slowest
    predicted = reaching_end + sliding_time
    margin = None if simulated is None else abs(predicted - simulated) / simulated
    dominant = "sliding" if sliding_time > reaching_end else "reaching"
    note = (
        f"poles {poles_text} 1/s on s = 0 (linearized at the origin); reaching"
        f" {reaching_end:.3f} s + sliding {sliding_time:.3f} s (error {error:.3g}{unit} decaying at"
        f" the slowest pole): the {dominant} phase dominates"
    )
    return SlidingPhase(
        poles=poles,
        slowest_pole=slowest,
        reaching_end=reaching_end,
        error_at_reaching_end=error,
        predicted_convergence=predicted,
        simulated_convergence=simulated,
        margin=margin,
        note=note,
    )


def compute_bounds(design: smc_design.Design | str, delta: float | None = None) -> Bounds:
    """Reaching-time bounds of every surface of ``design``, checked against its simulation.

    Parameters
    ----------
    design
        A design with surfaces and a scenario (path, built-in name or `Design`).
    delta
        Boundary-layer half width D for t_smoothed and t_sim, in the surfaces' units; by
        default `RELATIVE_DELTA` |s0| per surface (`band`), which does not depend on the
        unit of s.

    Examples
    --------
    >>> b = compute_bounds("paper_nsmc")
    >>> s = b.surfaces[0].values
    >>> s["t_exact"] <= s["t_bound"] <= s["t_fixed"]
    True
    """
    if delta is not None and (not is_real(delta) or not delta > 0 or not math.isfinite(delta)):
        raise DesignError("delta", f"must be a positive number, got {delta!r}")
    design = as_design(design)
    # the surfaces on the true state: an output-feedback law's own are on its estimates
    law = design.derive().on_true_state
    if not law.surfaces:
        raise DesignError("surfaces", "the design has no sliding surfaces: nothing to bound")
    result = smc_design.simulate(design)
    # sdot = a + G u, derived once here (through the integral states a surface may hold)
    split = surface_rates(law.model, law.surfaces, law.controller_states)
    residuals = _reaching_residuals(law, result, split)
    surfaces = [
        _surface_bounds(law, i, result, delta, residuals[i]) for i in range(len(law.surfaces))
    ]
    smoothing = law.smoothing.kind.name
    if law.smoothing.constant is not None:
        values = {sympy.Symbol(k, real=True): v for k, v in law.parameters.items()}
        constant = float(to_backend(law.smoothing.constant, values))
        if law.smoothing.constant.is_number:
            smoothing += f" ({constant:g})"
        else:
            smoothing += f" ({law.smoothing.constant} = {constant:g})"
    return Bounds(
        design=design.name,
        smoothing=smoothing,
        delta=delta,
        surfaces=surfaces,
        sliding=_outer_phase(design, result, surfaces, delta)
        if design.outer is not None
        else _sliding_phase(law, result, surfaces, split),
        simulation=result,
        perturbations=_perturbations(design.scenario)
        + (("a law on the observers' estimates",) if design.sensing is not None else ()),
    )


def _perturbations(scenario: Scenario | None) -> tuple[str, ...]:
    """The parts of the simulated scenario that the reaching-time formulas leave out."""
    if scenario is None:
        return ()
    found = []
    if scenario.disturbance:
        found.append(f"a disturbance on {', '.join(scenario.disturbance)}")
    if scenario.limits:
        found.append(f"actuator limits on {', '.join(scenario.limits)}")
    if scenario.sample_time is not None:
        found.append(f"a sample time of {scenario.sample_time:g} s")
    if scenario.noise:
        found.append(f"measurement noise on {', '.join(scenario.noise)}")
    return tuple(found)
