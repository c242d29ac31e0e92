"""The many-run work on a design: gain tuning (`tuning`), robustness studies (`robustness`),
their statistics (`certificates`), the Python law's and the generated C's studies compared
(`comparison`), the loop with a controller outside it (`external`: the C on a board, in the
loop), the Dask side (`cluster`) and what a study's compiled step spends in libm
(`libm_floor`, for the bench).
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
from .comparison import ControllerComparison, certificate_of
from .external import ControllerReply, ExternalController, ExternalRun, run_external, sampled
from .libm_floor import (
    LIBM_FUNCTIONS,
    LibmFloor,
    link_flags,
    recorder_source,
    replay,
    step_libm_floor,
)
from .robustness import (
    DEFAULT_CHUNK,
    ENVELOPE_POINTS,
    ROBUSTNESS_FILES,
    RobustnessResult,
    SampleRunner,
    check_worst,
    robustness,
    sampled_design,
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
    "LIBM_FUNCTIONS",
    "RISK_MEASURES",
    "ROBUSTNESS_FILES",
    "ControllerComparison",
    "ControllerReply",
    "ExternalController",
    "ExternalRun",
    "LibmFloor",
    "RobustSpec",
    "RobustnessResult",
    "SampleRunner",
    "TuningResult",
    "TuningSpec",
    "certificate_of",
    "check_probability",
    "check_tuned_design",
    "check_worst",
    "clopper_pearson",
    "connect",
    "each_completed",
    "failure_upper_bound",
    "link_flags",
    "recorder_source",
    "replay",
    "risk_measure",
    "robust_comparison_lines",
    "robustness",
    "run_external",
    "sampled",
    "sampled_design",
    "step_libm_floor",
    "tune",
    "tuning_spec",
    "write_tuned_design",
    "zero_failure_samples",
]
