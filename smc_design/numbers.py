"""Numbers from design files: finite floats or a `DesignError` naming the field."""

from __future__ import annotations

import math
from typing import Any

from .errors import DesignError

__all__ = ["finite_number"]


def finite_number(value: Any, field: str) -> float:
    """``value`` as a float if it is a finite number (not a bool), else `DesignError`.

    Examples
    --------
    >>> finite_number(3, "parameters.k1")
    3.0
    >>> finite_number(float("inf"), "parameters.k1")
    Traceback (most recent call last):
    ...
    smc_design.errors.DesignError: parameters.k1: must be a finite number
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DesignError(field, f"expected a number, got {type(value).__name__}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the double range
        number = math.inf
    if not math.isfinite(number):
        raise DesignError(field, "must be a finite number")
    return number
