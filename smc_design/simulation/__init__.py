"""The closed loop: built and rolled out (`loop`), its result (`result`), compiled functions and
their cache key (`compiled`), what a failed run says (`diagnostics`), its named vector layouts
(`layouts`), the metrics (`metrics`), many runs at once (`batch`, imported on first use through
`smc_design.simulate_batch`) and the native C driver (`native`), which also runs the loop with
a generated C controller (`GeneratedController`).
"""

from __future__ import annotations

from .compiled import compiled_function, loop_key, quiet_casadi
from .diagnostics import ResolutionWarning, check_finite, integrator_hint
from .layouts import Layout
from .loop import (
    BLOW_UP,
    ClosedLoop,
    LoopInputs,
    SimulationError,
    SimulationResult,
    cached_loop,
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
from .native import PORTABLE_FLAGS, GeneratedController, NativeBatch
from .result import reference_values

__all__ = [
    "BLOW_UP",
    "CONVERGENCE_TOLERANCE",
    "METRIC_NAMES",
    "PORTABLE_FLAGS",
    "RECORD_BLOW_UP",
    "ClosedLoop",
    "GeneratedController",
    "Layout",
    "LoopInputs",
    "NativeBatch",
    "ResolutionWarning",
    "SimulationError",
    "SimulationResult",
    "accumulator_layout",
    "accumulator_start",
    "accumulator_step",
    "blown_up",
    "cached_loop",
    "check_finite",
    "compiled_function",
    "compute_metrics",
    "integrator_hint",
    "loop_key",
    "metrics_from_accumulator",
    "quiet_casadi",
    "reference_signals",
    "reference_values",
    "simulate",
    "tracking_error",
]
