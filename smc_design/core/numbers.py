"""Numbers from design files: finite floats or a `DesignError` naming the field."""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Collection, Mapping
from typing import Any

import numpy as np

from .errors import DesignError

__all__ = [
    "finite_interval",
    "finite_number",
    "is_real",
    "named_intervals",
    "plain_number",
    "sampling_range",
    "shown_apart",
    "whole_number",
]


def finite_number(value: Any, field: str) -> float:
    """``value`` as a float if it is a finite number (not a bool), else `DesignError`.

    Examples
    --------
    >>> finite_number(3, "parameters.k1")
    3.0
    >>> finite_number(float("inf"), "parameters.k1")
    Traceback (most recent call last):
    ...
    smc_design.DesignError: parameters.k1: must be a finite number
    """
    if not is_real(value):
        raise DesignError(field, f"expected a number, got {type(value).__name__}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the double range
        number = math.inf
    if not math.isfinite(number):
        raise DesignError(field, "must be a finite number")
    return number


def finite_interval(value: Any, field: str) -> tuple[float, float]:
    """``[low, high]`` of finite numbers with low < high, else `DesignError` naming the field.

    Examples
    --------
    >>> finite_interval([-1, 2], "tuning.parameters.k1")
    (-1.0, 2.0)
    >>> finite_interval([2, 1], "outer.limits.v")
    Traceback (most recent call last):
    ...
    smc_design.DesignError: outer.limits.v: lower bound 2 is not below upper bound 1
    """
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise DesignError(field, "expected [low, high]")
    low, high = (finite_number(v, f"{field}[{i}]") for i, v in enumerate(value))
    if not low < high:
        raise DesignError(field, f"lower bound {low:g} is not below upper bound {high:g}")
    return low, high


def sampling_range(value: Any, field: str) -> tuple[float, float]:
    """``[low, high]`` to draw uniformly from: finite, low <= high (a point is a range too), and
    a width that is a finite number.

    Examples
    --------
    >>> sampling_range([0, 0], "codegen.ranges.w_dot")
    (0.0, 0.0)
    >>> sampling_range([-1e308, 1e308], "codegen.ranges.e1")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: codegen.ranges.e1: the width 1e+308 - (-1e+308) = inf is...
    """
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise DesignError(field, "expected [low, high]")
    low, high = (finite_number(v, f"{field}[{i}]") for i, v in enumerate(value))
    if not low <= high:
        raise DesignError(field, f"lower bound {low:g} is above upper bound {high:g}")
    if not math.isfinite(high - low):
        raise DesignError(
            field, f"the width {high:g} - ({low:g}) = {high - low:g} is beyond a double's range"
        )
    return low, high


def named_intervals(
    raw: Any,
    known: Collection[str],
    field: str,
    what: str,
    interval: Callable[[Any, str], tuple[float, float]] = finite_interval,
) -> dict[str, tuple[float, float]]:
    """A table ``{name = [low, high]}`` whose names are among ``known``, each interval checked
    by ``interval`` (`finite_interval`, or `sampling_range`); a `DesignError` names the field
    otherwise.

    Examples
    --------
    >>> named_intervals({"v": [-4, 4]}, ["v", "omega"], "outer.limits", "an input")
    {'v': (-4.0, 4.0)}
    >>> named_intervals({"u": [0, 1]}, ["v"], "outer.limits", "an input")
    Traceback (most recent call last):
    ...
    smc_design.DesignError: outer.limits.u: not an input (one of: v)
    """
    if not isinstance(raw, Mapping):
        raise DesignError(field, "expected a table {name = [low, high]}")
    intervals = {}
    for name, pair in raw.items():
        where = f"{field}.{name}"
        if name not in known:
            raise DesignError(where, f"not {what} (one of: {', '.join(known)})")
        intervals[name] = interval(pair, where)
    return intervals


def shown_apart(a: float, b: float) -> tuple[str, str]:
    """Two different numbers printed with as many digits as it takes to tell them apart (a
    message "4 s is beyond the duration 4 s" hid 4.0000001).

    Examples
    --------
    >>> shown_apart(4.0000001, 4.0)
    ('4.0000001', '4')
    >>> shown_apart(2.5, 3.0)
    ('2.5', '3')
    """
    for digits in range(6, 18):
        left, right = f"{a:.{digits}g}", f"{b:.{digits}g}"
        if left != right or a == b:
            return left, right
    return repr(a), repr(b)


def plain_number(value: Any) -> Any:
    """A numpy number as the Python number it holds (np.int64(3) -> 3, np.float32(0.5) ->
    0.5), anything else as it is: the checks of an argument (an integer >= 1, a number of
    seconds) then take numpy's numbers as they take Python's, and what is kept is plain.

    Examples
    --------
    >>> plain_number(np.int64(3)), plain_number("3")
    (3, '3')
    """
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    return value


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real number, Python's or numpy's (a bool is not).

    Examples
    --------
    >>> is_real(np.float32(0.5)), is_real(True), is_real("1")
    (True, False, False)
    """
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def whole_number(value: Any, field: str, low: int) -> int:
    """``value`` as a Python int if it is a whole number >= ``low`` (numpy's too), else
    `DesignError` naming ``field``.

    Examples
    --------
    >>> whole_number(np.int64(3), "samples", 1)
    3
    >>> whole_number(0, "samples", 1)
    Traceback (most recent call last):
    ...
    smc_design.DesignError: samples: expected an integer >= 1, got 0
    """
    value = plain_number(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise DesignError(field, f"expected an integer >= {low}, got {value!r}")
    return value
