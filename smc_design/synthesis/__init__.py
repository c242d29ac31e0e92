"""From surfaces to a law: the reaching-law table (`reaching`), the smoothing table
(`smoothing`), the exact derivation (`derivation`), the derived law (`law`), how close to
singular a point is (`conditioning`), every controller state as one kind (`states`) and
python-control systems of a law (`interop`).
"""

from __future__ import annotations

from .conditioning import ROW_PERCENTILE, determinant_scale, relative_determinant
from .derivation import (
    DerivationProblem,
    SurfaceRates,
    derive,
    derive_law,
    law_singularities,
    piecewise_derivative,
    singular_factors,
    surface_rates,
    zero_set,
)
from .interop import law_iosystem, plant_iosystem, unicycle_plant_iosystem
from .law import SAMPLE_PERIOD, ControlLaw, VectorizedLaw, Verification
from .lyapunov import Certificate, moreno_osorio_p, sta_certificate, sta_time_bound
from .reaching import (
    LAW_DISCRETIZATIONS,
    REACHING_LAWS,
    Discretization,
    GainCondition,
    KeySpec,
    ReachingLaw,
    ReachingLawKind,
    to_backend,
)
from .smoothing import SMOOTHING_KINDS, Smoothing, SmoothingKind
from .states import ORIGINS, ControllerState, Origin, rates_of, states_of

__all__ = [
    "LAW_DISCRETIZATIONS",
    "ORIGINS",
    "REACHING_LAWS",
    "ROW_PERCENTILE",
    "SAMPLE_PERIOD",
    "SMOOTHING_KINDS",
    "Certificate",
    "ControlLaw",
    "ControllerState",
    "DerivationProblem",
    "Discretization",
    "GainCondition",
    "KeySpec",
    "Origin",
    "ReachingLaw",
    "ReachingLawKind",
    "Smoothing",
    "SmoothingKind",
    "SurfaceRates",
    "VectorizedLaw",
    "Verification",
    "derive",
    "derive_law",
    "determinant_scale",
    "law_iosystem",
    "law_singularities",
    "moreno_osorio_p",
    "piecewise_derivative",
    "plant_iosystem",
    "rates_of",
    "relative_determinant",
    "singular_factors",
    "sta_certificate",
    "sta_time_bound",
    "states_of",
    "surface_rates",
    "to_backend",
    "unicycle_plant_iosystem",
    "zero_set",
]
