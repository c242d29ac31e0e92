"""The many-run work on a design: gain tuning (`tuning`), robustness studies (`robustness`),
their statistics (`certificates`) and the Dask side (`cluster`).
"""

from __future__ import annotations

from .certificates import (
    RISK_MEASURES,
    check_probability,
    clopper_pearson,
    failure_upper_bound,
    risk_measure,
    zero_failure_samples,
)
from .cluster import CONNECT_TIMEOUT_S, connect, each_completed
from .robustness import (
    DEFAULT_CHUNK,
    ENVELOPE_POINTS,
    ROBUSTNESS_FILES,
    RobustnessResult,
    SampleRunner,
    check_worst,
    robustness,
)
from .tuning import (
    COMPARISON_SAMPLES,
    RobustSpec,
    TuningResult,
    TuningSpec,
    check_tuned_design,
    robust_comparison_lines,
    tune,
    tuning_spec,
    write_tuned_design,
)

__all__ = [
    "COMPARISON_SAMPLES",
    "CONNECT_TIMEOUT_S",
    "DEFAULT_CHUNK",
    "ENVELOPE_POINTS",
    "RISK_MEASURES",
    "ROBUSTNESS_FILES",
    "RobustSpec",
    "RobustnessResult",
    "SampleRunner",
    "TuningResult",
    "TuningSpec",
    "check_probability",
    "check_tuned_design",
    "check_worst",
    "clopper_pearson",
    "connect",
    "each_completed",
    "failure_upper_bound",
    "risk_measure",
    "robust_comparison_lines",
    "robustness",
    "tune",
    "tuning_spec",
    "write_tuned_design",
    "zero_failure_samples",
]
