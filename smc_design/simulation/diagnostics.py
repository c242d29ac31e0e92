"""What a run that went wrong says about itself: the first signal that blew up, and whether
the integrator's step, not the loop, is the reason."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import casadi
import numpy as np
import sympy

from ..core.integrators import ExplicitRungeKutta
from ..synthesis import zero_set
from .metrics import BLOW_UP, RECORD_BLOW_UP, blown_up, tracking_error
from .result import SimulationError, reference_vector

if TYPE_CHECKING:
    from .loop import ClosedLoop

__all__ = [
    "SINGULAR_SET",
    "ResolutionWarning",
    "check_finite",
    "error_did_not_fall",
    "integrator_hint",
    "singular_terms",
    "undefined_model",
    "undefined_references",
    "undefined_within_step",
    "unresolved_reaching",
]

SINGULAR_SET = "singular set"  # in a message: the divergence is the law's, not the step's
SINGULAR_VALUE = 1e-12  # a base this small of a negative power: the law is singular there
HINT_WINDOW = 50  # samples before a blow-up in which a step-size cause is looked for


def check_finite(loop: ClosedLoop, states: np.ndarray, record: np.ndarray) -> None:
    """Raise `SimulationError` naming the first time and signal that blew up (the
    criterion of `smc_design.simulation.metrics.blown_up`, the same as inside batches)."""
    bad = blown_up(states, BLOW_UP)
    bad_record = blown_up(record, RECORD_BLOW_UP)
    failed = loop.failed_conditions(states)
    if failed is not None:
        column, condition = failed
        first_bad = np.flatnonzero(bad.any(axis=0) | bad_record.any(axis=0))
        if not first_bad.size or column <= first_bad[0]:
            raise SimulationError(
                f"simulation of {loop.law.name} failed at t = {loop.time_grid()[column]:.4g} s:"
                f" {condition} ([scenario] fail_when)"
            )
    if not bad.any() and not bad_record.any():
        return
    column = min(
        np.argmax(bad.any(axis=0)) if bad.any() else states.shape[1],
        np.argmax(bad_record.any(axis=0)) if bad_record.any() else states.shape[1],
    )
    t = loop.time_grid()[column]
    if bad[:, column].any():
        row = int(np.argmax(bad[:, column]))
        what = f"{loop.state_layout.names[row]} = {states[row, column]:.3g}"
    else:
        row = int(np.argmax(bad_record[:, column]))
        what = f"{loop.record_layout.names[row]} = {record[row, column]:.3g}"
    references = undefined_references(loop, t)
    if references:
        raise SimulationError(
            f"simulation of {loop.law.name} diverged at t = {t:.4g} s, where a reference is"
            f" undefined: {references} ({what}); a reference and the rates the law uses must"
            " be finite over the run"
        )
    undefined = undefined_model(loop, _last_finite(states, column), t)
    if not undefined and column > 0:
        before = loop.time_grid()[column - 1]
        undefined = undefined_within_step(loop, states[:, column - 1], before)
        if undefined:
            raise SimulationError(
                f"simulation of {loop.law.name} diverged at t = {t:.4g} s ({what}): the model"
                f" is undefined at a stage of the integrator's step from t = {before:.4g} s:"
                f" {undefined}; the loop reaches the edge of where the model is defined, or"
                " the step overshoots it (a smaller dt tells which)"
            )
    if undefined and column == 0:
        raise SimulationError(
            f"simulation of {loop.law.name}: the model is undefined at the initial state"
            f" (scenario.initial_state): {undefined} ({what}); start the run where the model"
            " is defined"
        )
    if undefined:
        raise SimulationError(
            f"simulation of {loop.law.name} diverged at t = {t:.4g} s, where the model is"
            f" undefined: {undefined} ({what}); not a step-size problem"
        )
    vanishing = singular_terms(loop, states[:, max(column - 1, 0)], loop.time_grid()[column])
    if vanishing and column == 0:
        raise SimulationError(
            f"simulation of {loop.law.name}: the law is singular at the initial state:"
            f" {' and '.join(vanishing)} is in its {SINGULAR_SET} ({what}); start the run off"
            f" it{_remedy(loop, ', or ')}"
        )
    if vanishing:
        raise SimulationError(
            f"simulation of {loop.law.name} diverged at t = {t:.4g} s on the law's"
            f" {SINGULAR_SET}, {' and '.join(vanishing)} ({what}): not a step-size"
            f" problem{_remedy(loop, '; ')}"
        )
    raise SimulationError(f"simulation of {loop.law.name} diverged at t = {t:.4g} s: {what}")


JUMP_PROBE = 1e-9  # where R is read beside the surface, relative to |s0|
DRIFT = 1.0
"""How many times its initial size the tracking error must still be (its largest over the
second half, `max_error`) for `unresolved_reaching` to be asked: a loop whose error fell below
where it started converged as the law says, whatever the law's jump (a start near the
surface, 1e-3 from it, with a band of 0.01 in s, was warned about though its error had
fallen)."""


def error_did_not_fall(result: Any) -> bool:
    """Whether a run's error over its second half (`max_error`) is no smaller than `DRIFT`
    times its start, in the same measure (`tracking_error`): the law, which drives it down,
    visibly did not."""
    tracked = [result.state_names.index(n) for n in result.tracking.names]
    start = float(tracking_error(result.states[:1], tracked)[0])
    end = result.metrics.get("max_error")
    return end is not None and bool(np.isfinite(end)) and end > DRIFT * start


class ResolutionWarning(UserWarning):
    """A run whose step cannot resolve its reaching law: its numbers are the step's, not the
    loop's (one step at the start carries s past the surface)."""


@np.errstate(all="ignore")
def unresolved_reaching(
    design: Any, law: Any, surfaces_at_start: np.ndarray, parameters: np.ndarray, period: float
) -> list[str]:
    """Per surface whose reaching law switches by more in one controller period than the
    surface's distance at the start, what that means in words. The jump of R at s = 0 (k of
    a constant or exponential law with sign; 0 where a boundary layer or a power of |s| makes
    R continuous there) moves a sampled s by about J T per period around the surface: with
    J T > |s0| the band is wider than the start, and the run resolves neither the reaching
    nor the sliding mode (a switching gain of 1e6 at 1 ms gave a max error 280 times the
    loop's, with no other sign). Empty when every surface is resolved.

    Examples
    --------
    >>> from smc_design import load_design
    >>> design = load_design("paper_nsmc")
    >>> law = design.derive()
    >>> unresolved_reaching(design, law, np.array([3.0, 7.2]), law.parameter_vector(), 1e-3)
    []
    """
    values = {sympy.Symbol(n, real=True): float(v) for n, v in zip(law.parameters, parameters)}
    s = sympy.Symbol("s", real=True)
    found = []
    for i, (surface, s0) in enumerate(zip(design.surfaces, surfaces_at_start)):
        if surface.reaching is None or not np.isfinite(s0) or s0 == 0:
            continue
        states = [0.0] * len(surface.reaching.kind.states)  # a law's own states start at 0
        rate = surface.reaching.rate(s, design.smoothing, states=states).xreplace(values)
        near = JUMP_PROBE * abs(float(s0))  # just beside the surface: R's jump there
        try:
            jump = (abs(float(rate.subs(s, near))) + abs(float(rate.subs(s, -near)))) / 2
        except (TypeError, ValueError):
            continue
        if math.isfinite(jump) and jump * period > abs(s0):
            found.append(
                f"surfaces[{i}].reaching: the law switches s{i + 1}'s rate by {jump:.3g} at the"
                f" surface, so one period of {period:g} s moves s{i + 1} by about"
                f" {jump * period:.3g} around it, more than its distance at the start"
                f" (|s0| = {abs(s0):.3g}): the run resolves neither the reaching nor the"
                " sliding mode, and its numbers are the step's; take a period below"
                f" {abs(s0) / jump:.3g} s, a smoothing with a boundary layer, or a smaller"
                " switching gain"
            )
    return found


def _remedy(loop: ClosedLoop, joint: str) -> str:
    """What to change in the design, after ``joint``: rsig for a surface's power (signed or
    plain, ``e1**(1/3)``) of another than a whole exponent (its derivative is unbounded, or
    vanishes, at 0); nothing more for a singular set that comes from the decoupling matrix
    or the model (``det G = x_e``), where rsig does not apply."""
    fractional = any(
        power.exp.is_number and not power.exp.is_integer and power.base.free_symbols
        for surface in loop.law.surfaces
        for power in sympy.preorder_traversal(surface)
        if isinstance(power, sympy.Pow)
    )
    if not fractional:
        return " (it comes from the decoupling matrix G or the model, not a surface's power)"
    return (
        f"{joint}regularize the singular term: rsig(x, p, width) in place of sig(x, p) or a"
        " fractional power x**p (docs/schema.md, expression language)"
    )


def _last_finite(states: np.ndarray, column: int) -> np.ndarray:
    """The loop state at ``column`` when it is finite (a command that blew up from a finite
    state), else the one before it."""
    z = states[:, column]
    return z if np.all(np.isfinite(z)) else states[:, max(column - 1, 0)]


@np.errstate(all="ignore")
def undefined_references(loop: ClosedLoop, t: float) -> str:
    """The references (and their rates) the law reads that are not finite at time ``t``,
    each with the scenario field that gives it (``sqrt(t)``: its rates are infinite at
    t = 0); empty when all are finite."""
    symbols = loop.law.reference_symbols
    if not symbols:
        return ""
    time = casadi.SX.sym("t")
    values = casadi.Function("r", [time], [reference_vector(loop.scenario, loop.law, time)])
    bad = [
        f"{s} = {v:.3g} (scenario.references.{_reference_of(str(s))})"
        for s, v in zip(symbols, np.asarray(values(t)).ravel())
        if not np.isfinite(v)
    ]
    return ", ".join(bad)


def _reference_of(name: str) -> str:
    """The reference a rate's symbol is of (``w_ddot`` -> ``w``)."""
    for suffix in ("_ddot", "_dot"):
        if name.endswith(suffix):
            return name.removesuffix(suffix)
    return name


@np.errstate(all="ignore")  # the model's values are looked at, not warned about
def undefined_model(loop: ClosedLoop, z: np.ndarray, t: float) -> str:
    """The first row of the model's own dynamics (its drift f0 or input matrix B, as the
    law uses them) that is not finite at the loop state ``z``, with the states' values
    there: a log of a number <= 0, a root of a negative, a division by 0 of the model, not of
    the law. Empty when the model is finite at ``z``.

    Examples
    --------
    >>> from smc_design import ClosedLoop, load_design
    >>> design = load_design("pendulum_levant")
    >>> loop = ClosedLoop(design.derive(), design.scenario, compiled=False)
    >>> undefined_model(loop, loop.initial_state(), 0.0)
    ''
    """
    model = loop.law.model
    if not np.all(np.isfinite(z)):
        return ""
    rows = [*model.drift, *model.input_matrix]
    terms = loop.model_terms([*rows, *model.states])(z, t, loop.parameter_vector())
    values = np.asarray(terms).ravel()
    width = len(model.drift)
    for k, value in enumerate(values[: len(rows)]):
        if not np.isfinite(value):
            i = k if k < width else (k - width) // len(model.inputs)
            at = ", ".join(f"{s} = {v:.6g}" for s, v in zip(model.states, values[len(rows) :]))
            return (
                f"model.dynamics[{i}] = {model.dynamics[i]} is {value:.3g} at {at} (a log of a"
                " number <= 0, a root of a negative, a division by 0)"
            )
    return ""


@np.errstate(all="ignore")
def undefined_within_step(loop: ClosedLoop, z: np.ndarray, t: float) -> str:
    """`undefined_model` at the stage states of the integrator's step from the finite loop
    state ``z`` at ``t`` (the continuous loop's rates, without noise): the first stage where
    the model is undefined (a root of a state that the step overshoots below 0), or empty.

    Examples
    --------
    >>> from smc_design import ClosedLoop, load_design
    >>> design = load_design("pendulum_levant")
    >>> loop = ClosedLoop(design.derive(), design.scenario, compiled=False)
    >>> undefined_within_step(loop, loop.initial_state(), 0.0)
    ''
    """
    method = loop.method
    if not isinstance(method, ExplicitRungeKutta) or not np.all(np.isfinite(z)):
        return ""
    p = loop.parameter_vector()
    found: list[str] = []

    def rates(stage: np.ndarray, at: float) -> np.ndarray:
        if not found:
            text = undefined_model(loop, stage, at)
            if text:
                found.append(text)
        return np.asarray(loop.rates(stage, at, p)).ravel()

    method.step(rates, np.asarray(z, float), t, loop.scenario.dt)
    return found[0] if found else ""


def singular_terms(loop: ClosedLoop, z: np.ndarray, t: float) -> list[str]:
    """The terms of the law that vanish at the loop state ``z`` where the law divides by them
    or raises them to a negative power (``e1 = 0`` for |e1|^(-2/5) of a terminal surface):
    the law's singular set there. Empty when there is none."""
    bases = _negative_power_bases(loop.law)
    if not bases or not np.all(np.isfinite(z)):
        return []
    values = np.asarray(loop.law_terms(bases)(z, t, loop.parameter_vector())).ravel()
    scale = max(1.0, float(np.max(np.abs(z))) if z.size else 1.0)
    return [
        f"{b} = 0"
        for b, v in zip(bases, values)
        if np.isfinite(v) and abs(v) <= SINGULAR_VALUE * scale
    ]


def _negative_power_bases(law: Any) -> list[Any]:
    """The distinct bases of negative powers in the law's commands and rates that hold a
    signal (not a parameter alone)."""
    parameters = set(law.parameter_symbols)
    found: list[Any] = []
    for expression in (*law.inputs.values(), *law.controller_states.values()):
        for node in sympy.preorder_traversal(expression):
            if node.is_Pow and node.exp.is_number and node.exp.is_negative:
                base = zero_set(node.base)
                if base.free_symbols - parameters and base not in found and not base.is_number:
                    found.append(base)
    return found


def integrator_hint(loop: ClosedLoop, states: np.ndarray, parameters: np.ndarray) -> str:
    """Why a run blew up, when the step size is the reason: the last sample, of the
    `HINT_WINDOW` before the blow-up, where the closed loop's fastest mode decays faster than
    the integrator can follow at this dt (dt |lambda| beyond its stability limit). '' when
    there is none (the loop itself runs away), for an adaptive method, or when the
    controller is sampled (its period, not dt, then shapes the loop). A stiff start long
    before the blow-up is not its cause: RK4 came through it (it was named, and its dt
    followed, when a reference's jump at t = 1 s made the loop run away)."""
    limit = loop.method.stability
    if loop.scenario.hold_steps or not math.isfinite(limit):
        return ""
    bad = blown_up(states).any(axis=0)
    last = int(np.argmax(bad)) - 1 if bad.any() else states.shape[1] - 1
    if last < 0:
        return ""
    modes = _linearized_modes(loop, parameters)
    dt = loop.scenario.dt
    for k in range(last, max(last - HINT_WINDOW, -1), -1):
        t = float(loop.time_grid()[k])
        eigenvalues = modes(states[:, k], t)
        if eigenvalues is None or not eigenvalues.size:
            continue
        fastest = eigenvalues[np.argmax(np.abs(eigenvalues))]
        if fastest.real < 0 and dt * abs(fastest) > limit:
            return (
                f"at t = {t:.4g} s the closed loop's fastest mode decays at |lambda| ="
                f" {abs(fastest):.3g} 1/s, beyond what {loop.method.name} follows at dt ="
                f" {dt:g} s (dt |lambda| < {limit:g}): a numerical divergence; use dt <"
                f" {limit / abs(fastest):.2g} s, or the adaptive integrator cvodes (for a"
                " continuous law)"
            )
    return ""


def _linearized_modes(
    loop: ClosedLoop, parameters: np.ndarray
) -> Callable[[np.ndarray, float], np.ndarray | None]:
    """(z, t) -> eigenvalues of d(dz/dt)/dz of the continuous closed loop (held command
    excluded)."""
    n = loop.state_layout.size - loop.state_layout.count("held")
    zs, ts = casadi.SX.sym("z", loop.n_state), casadi.SX.sym("t")
    rates = loop.rates(zs, ts, parameters)
    jacobian = casadi.Function("jacobian", [zs, ts], [casadi.jacobian(rates[:n], zs[:n])])

    def modes(z: np.ndarray, t: float) -> np.ndarray | None:
        with np.errstate(all="ignore"):
            a = np.asarray(jacobian(z, t))
            return np.linalg.eigvals(a) if np.isfinite(a).all() else None

    return modes
