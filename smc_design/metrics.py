"""Closed-loop metrics of DESIGN.md section 5, vectorized over a batch of runs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .models import ErrorModel

__all__ = [
    "CONVERGENCE_TOLERANCE",
    "METRIC_NAMES",
    "compute_metrics",
    "position_indices",
    "tracking_error",
]

CONVERGENCE_TOLERANCE = 0.02  # m: the paper's "trajectory tracking error below 0.02 m"
METRIC_NAMES = ("convergence_time", "max_error", "itae", "effort", "chattering")


def position_indices(model: ErrorModel) -> list[int]:
    """The states whose magnitude is the tracking error: x_e, y_e for the unicycle, every
    state of a custom model."""
    return [0, 1] if model.geometry is not None else list(range(len(model.states)))


def tracking_error(states: np.ndarray, position: Sequence[int]) -> np.ndarray:
    """max(|e_i|) over the position states (x_e, y_e for the unicycle), per sample."""
    return np.abs(states[..., list(position)]).max(axis=-1)


def _trapezoid(values: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.sum((values[..., 1:] + values[..., :-1]) * np.diff(t) / 2, axis=-1)


def compute_metrics(
    t: np.ndarray,
    states: np.ndarray,
    commands: np.ndarray,
    position: Sequence[int],
    tolerance: float = CONVERGENCE_TOLERANCE,
) -> dict[str, np.ndarray]:
    """The five metrics for one run or a batch.

    Parameters
    ----------
    t
        Sample times, shape (N,).
    states
        Error states, shape (..., N, n_states).
    commands
        Saturated controller commands, shape (..., N, n_inputs).
    position
        Indices of the states that make the tracking error.
    tolerance
        Convergence threshold on the tracking error.

    Returns
    -------
    dict
        ``convergence_time``: first time after which the tracking error stays below
        ``tolerance`` to the end (NaN if it does not); ``max_error``: the largest tracking error
        over the second half of the run; ``itae``: integral of t times the position-error norm;
        ``effort``: integral of |u|^2; ``chattering``: total variation of u per second.

    Examples
    --------
    >>> t = np.linspace(0, 1, 11)
    >>> x = np.stack([np.exp(-5 * t), 0 * t], axis=-1)
    >>> m = compute_metrics(t, x, np.zeros((11, 1)), [0, 1])
    >>> round(float(m["convergence_time"]), 1)
    0.8
    """
    error = tracking_error(states, position)
    above = error >= tolerance
    # index of the first sample after the last one above tolerance
    last_above = np.where(
        above.any(axis=-1), above.shape[-1] - 1 - np.argmax(above[..., ::-1], axis=-1), -1
    )
    converged = ~above[..., -1]
    first_inside = np.minimum(last_above + 1, t.size - 1)
    convergence = np.where(converged, t[first_inside], np.nan)
    half = t >= t[-1] / 2
    norm = np.linalg.norm(states[..., list(position)], axis=-1)
    duration = t[-1] - t[0]
    return {
        "convergence_time": convergence,
        "max_error": error[..., half].max(axis=-1),
        "itae": _trapezoid(t * norm, t),
        "effort": _trapezoid(np.sum(commands**2, axis=-1), t),
        "chattering": np.abs(np.diff(commands, axis=-2)).sum(axis=(-2, -1)) / duration,
    }
