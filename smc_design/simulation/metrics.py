"""Closed-loop metrics, defined once: on recorded trajectories (numpy) and as an accumulator
updated inside the compiled loop (CasADi), with one named accumulator layout and one
divergence criterion for both.

- ``convergence_time``: the first time after which the tracking error stays below the
  tolerance to the end of the run (NaN when it does not);
- ``max_error``: the largest tracking error over the second half of the run (steady state);
- ``itae``: integral of t times the Euclidean norm of the tracked errors;
- ``effort``: integral of |u|^2 of the saturated command;
- ``chattering``: total variation of the saturated command per second.

The tracking error of a sample is max |e_i| over the tracked error states (`Tracking`:
x_e, y_e within 0.02 m for the unicycle; a design's ``[metrics]`` table chooses others).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi
import numpy as np

from ..models.plants import Tracking
from .layouts import Layout

__all__ = [
    "BLOW_UP",
    "CONVERGENCE_TOLERANCE",
    "METRIC_NAMES",
    "RECORD_BLOW_UP",
    "Tracking",
    "accumulator_layout",
    "accumulator_start",
    "accumulator_step",
    "blown_up",
    "compute_metrics",
    "metrics_from_accumulator",
    "tracking_error",
]

CONVERGENCE_TOLERANCE = 0.02  # m: the paper's "trajectory tracking error below 0.02 m"
METRIC_NAMES = ("convergence_time", "max_error", "itae", "effort", "chattering")
BLOW_UP = 1e8  # |loop state| beyond this is divergence, not a result
RECORD_BLOW_UP = 1e11  # the same for recorded signals (commands may be large and still finite)


def blown_up(values: np.ndarray, limit: float = BLOW_UP) -> np.ndarray:
    """Where a value is NaN, infinite or beyond ``limit`` in magnitude (numpy).

    Examples
    --------
    >>> blown_up(np.array([0.0, np.nan, 2e8, -np.inf])).tolist()
    [False, True, True, True]
    """
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(values) | (np.abs(values) > limit)


def _casadi_blown_up(values: Any, limit: float) -> Any:
    """1 when any entry is NaN, infinite or beyond ``limit``: `blown_up` in CasADi. NaN fails
    every comparison, so |z| <= limit is false exactly where `blown_up` is true. A chain of
    ands, not the min of 0/1 values: the same truth value without a call of fmin per entry."""
    within = casadi.fabs(values) <= limit
    held = within[0] if within.numel() else casadi.SX(1)
    for k in range(1, within.numel()):
        held = casadi.logic_and(held, within[k])
    return casadi.logic_not(held)


def tracking_error(errors: np.ndarray, tracked: Sequence[int]) -> np.ndarray:
    """max |e_i| over the tracked error states, per sample."""
    return np.abs(errors[..., list(tracked)]).max(axis=-1)


def _trapezoid(values: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.sum((values[..., 1:] + values[..., :-1]) * np.diff(t) / 2, axis=-1)


def compute_metrics(
    t: np.ndarray,
    errors: np.ndarray,
    commands: np.ndarray,
    tracked: Sequence[int],
    tolerance: float = CONVERGENCE_TOLERANCE,
) -> dict[str, np.ndarray]:
    """The five metrics of recorded runs (one or a batch).

    Parameters
    ----------
    t
        Sample times, shape (N,).
    errors
        Error states, shape (..., N, n_states).
    commands
        Saturated controller commands, shape (..., N, n_inputs).
    tracked
        Indices of the error states that make the tracking error.
    tolerance
        The convergence band on the tracking error.

    Examples
    --------
    >>> t = np.linspace(0, 1, 11)
    >>> x = np.stack([np.exp(-5 * t), 0 * t], axis=-1)
    >>> m = compute_metrics(t, x, np.zeros((11, 1)), [0, 1])
    >>> round(float(m["convergence_time"]), 1)
    0.8
    """
    error = tracking_error(errors, tracked)
    above = error >= tolerance
    # index of the first sample after the last one above tolerance
    last_above = np.where(
        above.any(axis=-1), above.shape[-1] - 1 - np.argmax(above[..., ::-1], axis=-1), -1
    )
    converged = ~above[..., -1]
    first_inside = np.minimum(last_above + 1, t.size - 1)
    convergence = np.where(converged, t[first_inside], np.nan)
    half = t >= t[-1] / 2
    norm = np.linalg.norm(errors[..., list(tracked)], axis=-1)
    duration = t[-1] - t[0]
    return {
        "convergence_time": convergence,
        "max_error": error[..., half].max(axis=-1),
        "itae": _trapezoid(t * norm, t),
        "effort": _trapezoid(np.sum(commands**2, axis=-1), t),
        "chattering": np.abs(np.diff(commands, axis=-2)).sum(axis=(-2, -1)) / duration,
    }


def accumulator_layout(inputs: Sequence[str]) -> Layout:
    """The metric accumulator: the running integrals and extrema, the previous sample's
    integrands and command (trapezoid rule, total variation), and the first time the loop
    blew up.

    Examples
    --------
    >>> accumulator_layout(["v", "omega"]).names[-3:]
    ('v_previous', 'omega_previous', 'first_bad_time')
    """
    return Layout.of(
        itae=["itae"],
        effort=["effort"],
        variation=["variation"],
        last_above=["last_time_above_tolerance"],
        max_error=["max_error_second_half"],
        itae_integrand=["previous_t_norm"],
        effort_integrand=["previous_u_squared"],
        previous_command=[f"{u}_previous" for u in inputs],
        first_bad=["first_bad_time"],
    )


def _norm_with_finite_gradient(v: Any) -> Any:
    """|v|, whose derivative at v = 0 is 0 rather than 0/0: the gradient method of `tune`
    differentiates the ITAE through runs that reach the reference to the last bit."""
    square = casadi.sumsqr(v)
    positive = square > 0
    return casadi.if_else(positive, casadi.sqrt(casadi.if_else(positive, square, 1.0)), 0.0)


def accumulator_step(
    layout: Layout,
    acc: Any,
    errors: Any,
    commands: Any,
    state: Any,
    record: Any,
    t: Any,
    dt: float,
    end: float,
    tracking: Sequence[int],
    tolerance: float,
    failing: Any = None,
) -> Any:
    """One sample's contribution to the accumulator (CasADi): the same definitions as
    `compute_metrics` and `blown_up`, so that batches and single runs cannot disagree.
    ``failing`` (> 0: a ``fail_when`` condition holds at this sample) stops the run here,
    as a single run reports it, not at the next sample, where its state is not a number."""
    part = layout.part
    tracked = casadi.vertcat(*(errors[i] for i in tracking))
    error = casadi.mmax(casadi.fabs(tracked))
    itae_now = t * _norm_with_finite_gradient(tracked)
    effort_now = casadi.sumsqr(commands)
    later = t > 0
    bad = casadi.logic_or(
        _casadi_blown_up(state, BLOW_UP), _casadi_blown_up(record, RECORD_BLOW_UP)
    )
    if failing is not None:
        bad = casadi.logic_or(bad, failing > 0)
    first_bad = part(acc, "first_bad")
    pieces = {
        "itae": part(acc, "itae")
        + casadi.if_else(later, (part(acc, "itae_integrand") + itae_now) / 2 * dt, 0),
        "effort": part(acc, "effort")
        + casadi.if_else(later, (part(acc, "effort_integrand") + effort_now) / 2 * dt, 0),
        "variation": part(acc, "variation")
        + casadi.if_else(
            later, casadi.sum1(casadi.fabs(commands - part(acc, "previous_command"))), 0
        ),
        "last_above": casadi.if_else(error >= tolerance, t, part(acc, "last_above")),
        "max_error": casadi.if_else(
            t >= end / 2, casadi.fmax(part(acc, "max_error"), error), part(acc, "max_error")
        ),
        "itae_integrand": itae_now,
        "effort_integrand": effort_now,
        "previous_command": commands,
        "first_bad": casadi.if_else(casadi.logic_and(bad, first_bad > end + 1), t, first_bad),
    }
    return casadi.vertcat(*(pieces[name] for name, _ in layout.blocks))


def accumulator_start(layout: Layout, dt: float, end: float) -> np.ndarray:
    """The accumulator before the first sample."""
    start = np.zeros(layout.size)
    start[layout.slice("last_above")] = -dt  # "last time above tolerance": never yet
    start[layout.slice("first_bad")] = end + 2  # "first bad time": none yet (after the run)
    return start


def metrics_from_accumulator(
    layout: Layout, acc: np.ndarray, t: np.ndarray
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(metrics, first time the loop blew up or inf) from final accumulators, one column per
    run."""
    dt, last = t[1] - t[0], t[-1]
    row = {
        name: acc[layout.slice(name)][0] for name, _ in layout.blocks if name != "previous_command"
    }
    last_above = row["last_above"]
    convergence = np.where(
        last_above >= last - 1e-12 * max(last, 1), np.nan, np.maximum(last_above + dt, 0.0)
    )
    metrics = {
        "convergence_time": convergence,
        "max_error": row["max_error"],
        "itae": row["itae"],
        "effort": row["effort"],
        "chattering": row["variation"] / (last - t[0]),
    }
    bad_time = np.where(row["first_bad"] > last + 1, np.inf, row["first_bad"])
    return metrics, bad_time
