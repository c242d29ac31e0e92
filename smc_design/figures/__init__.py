"""Figures (matplotlib is imported here only): of a run (`trajectories`) and of a robustness
study (`robustness`). A result's ``.plot()`` imports them when a figure is asked for.
"""

from __future__ import annotations

from .robustness import (
    ROBUSTNESS_FIGURES,
    plot_robustness,
    separating_quantities,
    separation_scores,
)
from .trajectories import FIGURES, plot_simulation, save_figure

__all__ = [
    "FIGURES",
    "ROBUSTNESS_FIGURES",
    "plot_robustness",
    "plot_simulation",
    "save_figure",
    "separating_quantities",
    "separation_scores",
]
