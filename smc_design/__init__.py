"""smc-design: sliding mode controllers derived exactly, verified, and shipped as C.

The design core: error models, sliding surfaces, reaching laws, exact law derivation and
design files. ``analysis`` and ``codegen`` build on it; this package imports neither.

Examples
--------
>>> import smc_design
>>> law = smc_design.load_design("paper_bsmc").derive()
>>> law.decoupling_matrix.shape
(2, 2)
"""

from .derivation import derive_law, singular_factors, surface_rates
from .design import BUILTIN_DESIGNS, Design, Surface, builtin_designs, load_design
from .errors import CheckFailedError, DesignError, ToolchainError
from .integrators import METHODS as INTEGRATORS
from .law import ControlLaw, VectorizedLaw, Verification
from .metrics import METRIC_NAMES, compute_metrics
from .models import ErrorModel, custom_model, unicycle
from .plants import Plant, Tracking
from .reaching import REACHING_LAWS, ReachingLaw
from .scenario import Scenario, parse_scenario
from .simulation import ClosedLoop, SimulationError, SimulationResult, simulate
from .smoothing import SMOOTHING_KINDS, Smoothing

# Imported on first use (PEP 562): `smc-design simulate` starts without the batch runners and
# the tuner.
_LAZY = {
    "Batch": "batch",
    "BatchResult": "batch",
    "simulate_batch": "batch",
    "TuningResult": "tuning",
    "tune": "tuning",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BUILTIN_DESIGNS",
    "INTEGRATORS",
    "METRIC_NAMES",
    "REACHING_LAWS",
    "SMOOTHING_KINDS",
    "Batch",
    "BatchResult",
    "CheckFailedError",
    "ClosedLoop",
    "ControlLaw",
    "Design",
    "DesignError",
    "ErrorModel",
    "Plant",
    "ReachingLaw",
    "Scenario",
    "SimulationError",
    "SimulationResult",
    "Smoothing",
    "Surface",
    "ToolchainError",
    "Tracking",
    "TuningResult",
    "VectorizedLaw",
    "Verification",
    "builtin_designs",
    "compute_metrics",
    "custom_model",
    "derive_law",
    "load_design",
    "parse_scenario",
    "simulate",
    "simulate_batch",
    "singular_factors",
    "surface_rates",
    "tune",
    "unicycle",
]

__version__ = "0.1.0"
