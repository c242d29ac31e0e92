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

from ._startup import interrupted_quietly

with interrupted_quietly():  # smc-design's own start: a Ctrl-C in it is one line
    from . import _moved
    from .core.errors import CheckFailedError, DesignError, ToolchainError
    from .core.integrators import METHODS as INTEGRATORS
    from .models import ErrorModel, custom_model, unicycle
    from .models.plants import Plant, Tracking
    from .schema.design import Design, Surface, load_design
    from .schema.scenario import Scenario, parse_scenario
    from .schema.sources import BUILTIN_DESIGNS, builtin_designs
    from .simulation.loop import ClosedLoop, SimulationError, SimulationResult, simulate
    from .simulation.metrics import METRIC_NAMES, compute_metrics
    from .synthesis.derivation import derive_law, singular_factors, surface_rates
    from .synthesis.law import ControlLaw, VectorizedLaw, Verification
    from .synthesis.reaching import REACHING_LAWS, ReachingLaw
    from .synthesis.smoothing import SMOOTHING_KINDS, Smoothing
    from .synthesis.states import ControllerState

# Imported on first use (PEP 562): `smc-design simulate` starts without the batch runners and
# the tuner.
_LAZY = {
    "Batch": "simulation.batch",
    "BatchResult": "simulation.batch",
    "simulate_batch": "simulation.batch",
    "TuningResult": "studies.tuning",
    "tune": "studies.tuning",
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
    "ControllerState",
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

_moved.install()  # the flat layout's module paths still import
