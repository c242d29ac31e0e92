"""Models: what a controller is designed on and what the loop integrates.

`plants` (the `Plant` a loop integrates, written once in sympy), `base` (the control-affine
`ErrorModel` and the row type of built-in models), `unicycle` (the paper's kinematic robot),
`diff_drive` (the torque- and voltage-level differential drive) and `custom` (a ``[model]``
table). The registry of built-in models, `BUILTIN_MODELS`, is here: a new plant is one module
and its row below.
"""

from __future__ import annotations

from collections.abc import Mapping

from .base import BuiltinModel, ErrorModel, ModelParameter, affine_split, reference_rates
from .custom import MAX_SIGNALS, custom_model
from .diff_drive import ReferenceEffortWarning, diff_drive, warn_reference_effort
from .plants import Plant, Tracking, identity_plant
from .unicycle import unicycle

__all__ = [
    "BUILTIN_MODELS",
    "MAX_SIGNALS",
    "BuiltinModel",
    "ErrorModel",
    "ModelParameter",
    "Plant",
    "ReferenceEffortWarning",
    "Tracking",
    "affine_split",
    "custom_model",
    "diff_drive",
    "identity_plant",
    "reference_rates",
    "unicycle",
]


BUILTIN_MODELS: Mapping[str, BuiltinModel] = {
    "unicycle": BuiltinModel(lambda table, parameters: unicycle(), frozenset({"builtin"})),
    "diff_drive": BuiltinModel(
        diff_drive, frozenset({"builtin", "actuation"}), "unicycle", warn_reference_effort
    ),
}
