"""The closed loop: built and rolled out (`loop`), its named vector layouts (`layouts`), the
metrics (`metrics`), many runs at once (`batch`, imported on first use through
`smc_design.simulate_batch`) and the native C driver (`native`).
"""

from __future__ import annotations

from .layouts import Layout
from .loop import (
    BLOW_UP,
    ClosedLoop,
    LoopInputs,
    SimulationError,
    SimulationResult,
    reference_signals,
    simulate,
)
from .metrics import (
    CONVERGENCE_TOLERANCE,
    METRIC_NAMES,
    RECORD_BLOW_UP,
    accumulator_layout,
    accumulator_start,
    accumulator_step,
    blown_up,
    compute_metrics,
    metrics_from_accumulator,
    tracking_error,
)

__all__ = [
    "BLOW_UP",
    "CONVERGENCE_TOLERANCE",
    "METRIC_NAMES",
    "RECORD_BLOW_UP",
    "ClosedLoop",
    "Layout",
    "LoopInputs",
    "SimulationError",
    "SimulationResult",
    "accumulator_layout",
    "accumulator_start",
    "accumulator_step",
    "blown_up",
    "compute_metrics",
    "metrics_from_accumulator",
    "reference_signals",
    "simulate",
    "tracking_error",
]
