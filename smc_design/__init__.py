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
from .errors import DesignError
from .law import ControlLaw, VectorizedLaw, Verification
from .models import ErrorModel, custom_model, unicycle
from .reaching import REACHING_LAWS, ReachingLaw
from .smoothing import SMOOTHING_KINDS, Smoothing

__all__ = [
    "BUILTIN_DESIGNS",
    "REACHING_LAWS",
    "SMOOTHING_KINDS",
    "ControlLaw",
    "Design",
    "DesignError",
    "ErrorModel",
    "ReachingLaw",
    "Smoothing",
    "Surface",
    "VectorizedLaw",
    "Verification",
    "builtin_designs",
    "custom_model",
    "derive_law",
    "load_design",
    "singular_factors",
    "surface_rates",
    "unicycle",
]

__version__ = "0.1.0"
