"""Figures of one simulation run, drawn with matplotlib's object API (no display needed)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from matplotlib.figure import Figure

from ..core.errors import DesignError
from ..output.files import atomic_path

if TYPE_CHECKING:
    from ..simulation.loop import SimulationResult

__all__ = ["FIGURES", "plot_simulation", "save_figure"]

FIGURES = ("trajectory", "errors", "inputs", "surfaces", "estimates")
"""The figures of a run; ``estimates`` only for an output-feedback run."""


def _label(name: str, units: Mapping[str, str]) -> str:
    unit = units.get(name)
    return f"{name} [{unit}]" if unit else name


def _trajectory(result: SimulationResult) -> Figure:
    fig = Figure(figsize=(6, 5), layout="constrained")
    ax = fig.add_subplot()
    if result.poses is None:
        return _state_trajectory(result, fig, ax)
    robot, reference = result.poses["robot"], result.poses["reference"]
    ax.plot(reference[:, 0], reference[:, 1], "k--", lw=1.2, label="reference")
    ax.plot(robot[:, 0], robot[:, 1], "C0", lw=1.5, label=f"robot ({result.design})")
    ax.plot(*robot[0, :2], "C0o", label="robot start")
    ax.plot(*reference[0, :2], "ko", mfc="none", label="reference start")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Trajectory in the plane", aspect="equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def _state_trajectory(result: SimulationResult, fig: Figure, ax: Any) -> Figure:
    """A plant without a pose: its first two states against each other (the phase plane of
    a second-order plant), or its state against time."""
    names = result.plant_state_names or result.state_names
    states = result.plant_states if result.plant_states is not None else result.states
    if len(names) >= 2:
        ax.plot(states[:, 0], states[:, 1], "C0", lw=1.5, label=result.design)
        ax.plot(states[0, 0], states[0, 1], "C0o", label="start")
        ax.plot(0, 0, "k+", ms=12, label="origin")
        ax.set(
            xlabel=_label(names[0], result.units),
            ylabel=_label(names[1], result.units),
            title=f"State trajectory ({names[0]}, {names[1]})",
        )
        ax.legend(loc="best", fontsize=8)
    else:
        ax.plot(result.t, states[:, 0], "C0", lw=1.5)
        ax.set(xlabel="t [s]", ylabel=_label(names[0], result.units), title="State trajectory")
    ax.grid(True, alpha=0.3)
    return fig


def _stacked(result: SimulationResult, rows: list[tuple[str, Any]], title: str) -> Figure:
    fig = Figure(figsize=(7, 1.9 * len(rows) + 0.6), layout="constrained")
    axes = fig.subplots(len(rows), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (name, series) in zip(axes, rows):
        for label, values, style in series:
            ax.plot(result.t, values, style, lw=1.2, label=label)
        ax.set_ylabel(_label(name, result.units))
        ax.grid(True, alpha=0.3)
        if len(series) > 1:
            ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{title} ({result.design})")
    return fig


def _estimates(result: SimulationResult) -> Figure:
    """Each estimated state against its estimate, and the estimation error with its
    documented bound where there is one."""
    names = result.estimated_names
    fig = Figure(figsize=(10, 1.9 * len(names) + 0.6), layout="constrained")
    axes = fig.subplots(len(names), 2, sharex=True, squeeze=False)
    assert result.estimation_errors is not None
    for row, name in enumerate(names):
        truth = result.states[:, result.state_names.index(name)]
        left, right = axes[row]
        left.plot(result.t, truth, "C0", lw=1.2, label="true")
        left.plot(result.t, result.estimate(name), "C1--", lw=1.0, label="estimate")
        left.set_ylabel(_label(name, result.units))
        left.legend(loc="best", fontsize=8)
        right.plot(result.t, result.estimation_errors[:, row], "C3", lw=0.8)
        bound = result.estimation.get(name, {}).get("bound")
        if bound is not None:
            for sign in (1, -1):
                right.axhline(sign * bound, color="k", ls=":", lw=0.8)
            right.text(
                0.99,
                0.95,
                f"bound {bound:.3g}",
                transform=right.transAxes,
                ha="right",
                va="top",
                fontsize=8,
            )
        right.set_ylabel(f"{name} error")
        for ax in (left, right):
            ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Estimates against the truth ({result.design})")
    return fig


def plot_simulation(result: SimulationResult, which: str = "all") -> dict[str, Figure]:
    """The figures of a run: trajectory, errors, inputs, surfaces, and for an
    output-feedback run the estimates against the truth.

    Parameters
    ----------
    result
        A simulation result.
    which
        One of `FIGURES`, or ``"all"`` (every figure the run has).

    Returns
    -------
    dict
        Figure name -> ``matplotlib.figure.Figure``.

    Examples
    --------
    >>> import smc_design
    >>> figures = smc_design.simulate("paper_nsmc").plot()
    >>> sorted(figures)
    ['errors', 'inputs', 'surfaces', 'trajectory']
    """
    if which != "all" and which not in FIGURES:
        raise DesignError("which", f"unknown figure {which!r} (one of: all, {', '.join(FIGURES)})")
    builders = {
        "trajectory": lambda: _trajectory(result),
        "errors": lambda: _stacked(
            result,
            [(n, [(n, result.states[:, i], "C0")]) for i, n in enumerate(result.state_names)],
            "Tracking errors",
        ),
        "inputs": lambda: _stacked(
            result,
            [
                (
                    n,
                    [
                        ("command", result.inputs[:, i], "C0"),
                        ("applied", result.applied[:, i], "C1--"),
                    ],
                )
                for i, n in enumerate(result.input_names)
            ],
            "Control inputs",
        ),
        "surfaces": lambda: _stacked(
            result,
            [
                (f"s{i + 1}", [(f"s{i + 1}", result.surfaces[:, i], "C2")])
                for i in range(result.surfaces.shape[1])
            ]
            or [("s", [])],
            "Sliding surfaces",
        ),
        "estimates": lambda: _estimates(result),
    }
    if which == "estimates" and not result.estimated_names:
        raise DesignError("which", "the run estimates no state (a design without [measurements])")
    names = FIGURES if which == "all" else (which,)
    if which == "all" and not result.estimated_names:
        names = tuple(n for n in names if n != "estimates")
    return {name: builders[name]() for name in names}


def save_figure(figure: Figure, path: str | os.PathLike[str], dpi: int = 130) -> Path:
    """Write a figure as PNG atomically (temporary file, then rename)."""
    with atomic_path(path) as temporary:
        figure.savefig(temporary, dpi=dpi, format="png")
    return Path(path)
