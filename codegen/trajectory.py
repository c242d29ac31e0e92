"""The controller's inputs and outputs along a simulated run, for checking the C step by step.

At each controller update k of `smc_design.simulate`, the controller read x_k (the
measurements of an output-feedback law, noise and quantization included), r_k and its own state
c_k, and produced u_k and c_(k+1). `run_points` takes these from the design's own run, so that
`codegen.verify.verify` can give the C the same (x_k, r_k, c_k, dt) and compare what it
returns with what the simulation did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import smc_design
from smc_design.core import DesignError
from smc_design.simulation import reference_values

__all__ = ["RUN_POINTS", "RunPoints", "checked_run", "run_points"]

RUN_POINTS = 500
"""Controller updates of the run that are compared, evenly spread over it."""
SEQUENCE = 64
"""The first updates of the run, in a row: the test-vector program's inputs."""


@dataclass(frozen=True)
class RunPoints:
    """Controller updates of a simulated run.

    Attributes
    ----------
    inputs
        (K, n_x + n_r): x_k then r_k at each update.
    states
        (K, n_c): the controller state c_k before the update.
    commands
        (K, n_u): the command u_k the simulation computed.
    advanced
        (K, n_c): c_(k+1), the state after the update.
    dt
        The controller's sample period.
    times
        (K,): the time of each update.
    sequence
        (S, n_x + n_r): the first S updates in a row, from the start: what the test-vector
        program runs (the controller state from its initial value), on the host and on a
        target.
    """

    inputs: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    advanced: np.ndarray
    dt: float
    times: np.ndarray
    sequence: np.ndarray


def checked_run(design: smc_design.Design) -> RunPoints | None:
    """The run a design's C is checked along, step by step: `run_points` for an
    output-feedback design with a sampled scenario (its observers' C is checked where they
    run), else ``None`` (random points check the rest).

    Examples
    --------
    >>> checked_run(smc_design.load_design("paper_nsmc")) is None
    True
    """
    scenario = design.scenario
    if not design.derive().output_feedback or scenario is None or scenario.sample_time is None:
        return None
    return run_points(design)


def run_points(design: smc_design.Design, count: int = RUN_POINTS) -> RunPoints:
    """The controller's updates along the design's own simulated run.

    Parameters
    ----------
    design
        A design with a ``[scenario]`` whose controller is sampled (``sample_time``).
    count
        At most this many updates, evenly spread over the run.

    Examples
    --------
    >>> points = run_points(smc_design.load_design("pendulum_levant"), count=50)
    >>> points.inputs.shape, points.dt
    ((50, 1), 0.001)
    """
    scenario = design.scenario
    if scenario is None or scenario.sample_time is None:
        raise DesignError(
            "scenario.sample_time",
            "the C is checked along the run at the controller's samples: give [scenario]"
            " sample_time",
        )
    law = design.derive()
    result = smc_design.simulate(design)
    hold = scenario.hold_steps
    updates = np.arange(0, len(result.t) - hold, hold)
    chosen = updates[
        np.unique(np.linspace(0, len(updates) - 1, min(count, len(updates))).round().astype(int))
    ]
    read = result.measurements if result.measurements is not None else result.states
    references = reference_values(scenario, law, result.t)
    first = updates[:SEQUENCE]
    return RunPoints(
        inputs=np.hstack([read[chosen], references[chosen]]),
        states=result.controller_states[chosen],
        commands=result.inputs[chosen],
        advanced=result.controller_states[chosen + hold],
        dt=float(scenario.sample_time),
        times=result.t[chosen],
        sequence=np.hstack([read[first], references[first]]),
    )
