"""Output feedback: the observer and differentiator table (`observers`) and the law run on
measurements and estimates (`output_feedback`)."""

from __future__ import annotations

from .observers import (
    DISCRETIZATIONS,
    LEVANT_ACCURACY,
    LEVANT_LAMBDAS,
    OBSERVER_KINDS,
    GainCheck,
    Observer,
    ObserverKind,
    ObserverSpec,
    build_observer,
    kind_gains,
    levant_rates,
)
from .output_feedback import with_observers

__all__ = [
    "DISCRETIZATIONS",
    "LEVANT_ACCURACY",
    "LEVANT_LAMBDAS",
    "OBSERVER_KINDS",
    "GainCheck",
    "Observer",
    "ObserverKind",
    "ObserverSpec",
    "build_observer",
    "kind_gains",
    "levant_rates",
    "with_observers",
]
