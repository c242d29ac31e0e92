"""The PID baseline's gains: tuned once, by a stated criterion, on the paper scenario.

The paper compares against a PID but gives neither its structure nor its gains. ``paper_pid``
fixes a structure (PID with reference feedforward, see its design file); this module holds the
one procedure that chose its gains, so that anyone can rerun it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

import smc_design
from smc_design.schema import parse_scenario
from smc_design.simulation import ClosedLoop, SimulationError

from .paper import DISTURBANCE as PAPER_DISTURBANCE

__all__ = ["PID_CRITERION", "PidTuning", "tune_pid_baseline"]

PID_CRITERION = (
    "sum over the paper scenario without and with D1 = 0.2 sin t, D2 = 0.1 sin t of"
    " ITAE + 1e-3 * effort; gains in [0, 60]; tau fixed; Nelder-Mead"
)
GAINS = ("kp_x", "ki_x", "kd_x", "kp_y", "ki_y", "kp_theta", "kd_theta")
BOUNDS = (0.0, 60.0)


@dataclass(frozen=True)
class PidTuning:
    """Outcome of `tune_pid_baseline`.

    Attributes
    ----------
    gains
        Gain name -> tuned value.
    objective_before, objective_after
        The criterion at the design's gains and at the tuned ones.
    evaluations
        Closed-loop simulations run.
    """

    gains: dict[str, float]
    objective_before: float
    objective_after: float
    evaluations: int


def pid_objective(
    loops: list[ClosedLoop], base: np.ndarray, index: list[int]
) -> Callable[[np.ndarray], float]:
    """The criterion as a function of the gain vector (inf where a loop diverges)."""

    def objective(gains: np.ndarray) -> float:
        p = base.copy()
        p[index] = np.clip(gains, *BOUNDS)
        total = 0.0
        for loop in loops:
            try:
                metrics = loop.result(*loop.run(p)).metrics
            except SimulationError:
                return float("inf")
            total += metrics["itae"] + 1e-3 * metrics["effort"]
        return float(total)

    return objective


def tune_pid_baseline(design: str = "paper_pid", max_evaluations: int = 600) -> PidTuning:
    """Tune the PID gains by Nelder-Mead on `PID_CRITERION`.

    Examples
    --------
    >>> "ITAE" in PID_CRITERION  # the criterion; a full run takes about 30 s
    True
    """
    d = smc_design.load_design(design)
    law = d.derive()
    disturbed = parse_scenario(
        {**d.document["scenario"], "disturbance": PAPER_DISTURBANCE}, law.model
    )
    loops = [ClosedLoop(law, d.scenario), ClosedLoop(law, disturbed)]
    names = list(law.parameters)
    index = [names.index(g) for g in GAINS]
    base = law.parameter_vector()
    objective = pid_objective(loops, base, index)
    start = base[index]
    before = objective(start)
    found = minimize(
        objective,
        start,
        method="Nelder-Mead",
        bounds=[BOUNDS] * len(GAINS),
        options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-6},
    )
    gains = dict(zip(GAINS, (round(float(g), 4) for g in np.clip(found.x, *BOUNDS))))
    return PidTuning(gains, before, float(found.fun), int(found.nfev))
