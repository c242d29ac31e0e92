"""The design file: its tables read and validated into a `Design` (`design`), `[scenario]`
(`scenario`), `[uncertainty]` (`uncertainty`), `[outer]`, a cascade's outer design
(`cascade`), `[tuning]`, checked once (`tuning_table`), and where a design comes from:
built-ins and files (`sources`).
"""

from __future__ import annotations

from .cascade import OUTER_STATE_PREFIX, Outer, command_name, load_outer, outer_design_file
from .design import Design, GainConditionWarning, Surface, as_design, load_design
from .scenario import INITIAL_KEYS, MAX_STEPS, SCENARIO_KEYS, TIME, Scenario, parse_scenario
from .sources import (
    BUILTIN_DESIGNS,
    MAX_FILE_BYTES,
    DesignSource,
    builtin_designs,
    builtin_text,
    read_source,
)
from .tuning_table import (
    DEFAULT_WEIGHTS,
    MAX_ROBUST_SAMPLES,
    ROBUST_KEYS,
    TUNING_KEYS,
    check_tuning_table,
    merged_scenario,
)
from .uncertainty import (
    DISTRIBUTIONS,
    GROUPS,
    MAX_SAMPLE_TIMES,
    Distribution,
    Draws,
    Uncertainty,
    parse_uncertainty,
)

__all__ = [
    "BUILTIN_DESIGNS",
    "DEFAULT_WEIGHTS",
    "DISTRIBUTIONS",
    "GROUPS",
    "INITIAL_KEYS",
    "MAX_FILE_BYTES",
    "MAX_ROBUST_SAMPLES",
    "MAX_SAMPLE_TIMES",
    "MAX_STEPS",
    "OUTER_STATE_PREFIX",
    "ROBUST_KEYS",
    "SCENARIO_KEYS",
    "TIME",
    "TUNING_KEYS",
    "Design",
    "DesignSource",
    "Distribution",
    "Draws",
    "GainConditionWarning",
    "Outer",
    "Scenario",
    "Surface",
    "Uncertainty",
    "as_design",
    "builtin_designs",
    "builtin_text",
    "check_tuning_table",
    "command_name",
    "load_design",
    "load_outer",
    "merged_scenario",
    "outer_design_file",
    "parse_scenario",
    "parse_uncertainty",
    "read_source",
]
