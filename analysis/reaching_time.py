"""Reaching times of the reaching laws: the paper's t1 + t2 bound, the uniform bound, the exact
time of the ideal (sign) law, and the time to a boundary layer under a smoothed law.

For the double power law sdot = -a1 |s|^r1 sign(s) - a2 |s|^r2 sign(s), with u = |s|^(1-r1),
m = (r2 - r1)/(1 - r1) and c = a2/a1, the exact time from s0 is

    t_exact = U / (a1 (1 - r1)) * 2F1(1, 1/m; 1 + 1/m; -c U^m),   U = |s0|^(1 - r1),

evaluated with mpmath at 30 digits (closed form; the substitution also removes the
singularity of the integrand at s = 0, which the quadrature cross-check uses).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mpmath
import sympy
from scipy.integrate import quad

__all__ = [
    "Quantity",
    "double_power_bound_expressions",
    "exact_by_quadrature",
    "exact_reaching_time",
    "paper_bounds",
    "smoothed_reaching_time",
]


@dataclass(frozen=True)
class Quantity:
    """A number, or the reason it does not exist (then ``value`` is None)."""

    value: float | None
    reason: str = ""


def paper_bounds(a1: float, a2: float, r1: float, r2: float, s0: float) -> dict[str, float]:
    """t1, t2, t_bound = t1 + t2 and the uniform t_fixed of the double power law (sign).

    Section 3.3 of the paper with the sign of eq. 32 corrected, and t1 = 0 when |s0| <= 1.

    Examples
    --------
    >>> b = paper_bounds(15, 15, 5/9, 9/5, 3.0)
    >>> round(b["t1"], 6), round(b["t2"], 6), round(b["t_fixed"], 6)
    (0.04873, 0.15, 0.233333)
    """
    magnitude = abs(s0)
    if magnitude > 1:
        t1 = (1 - magnitude ** (1 - r2)) / (a2 * (r2 - 1))
        t2 = 1 / (a1 * (1 - r1))
    else:
        t1 = 0.0
        t2 = magnitude ** (1 - r1) / (a1 * (1 - r1))
    return {
        "t1": t1,
        "t2": t2,
        "t_bound": t1 + t2,
        "t_fixed": 1 / (a1 * (1 - r1)) + 1 / (a2 * (r2 - 1)),
    }


def double_power_bound_expressions() -> dict[str, sympy.Expr]:
    """The bounds as sympy expressions in a1, a2, r1, r2 and s0 (for |s0| > 1, and t2 for
    |s0| <= 1), for reports.

    Examples
    --------
    >>> sympy.latex(double_power_bound_expressions()["t2"])
    '\\\\frac{1}{a_{1} \\\\left(1 - r_{1}\\\\right)}'
    """
    a1, a2, r1, r2, s0 = sympy.symbols("a1 a2 r1 r2 s0", positive=True)
    return {
        "t1": (1 - s0 ** (1 - r2)) / (a2 * (r2 - 1)),
        "t2": 1 / (a1 * (1 - r1)),
        "t2_small": s0 ** (1 - r1) / (a1 * (1 - r1)),
        "t_fixed": 1 / (a1 * (1 - r1)) + 1 / (a2 * (r2 - 1)),
    }


def _double_power_exact(a1: float, a2: float, r1: float, r2: float, s0: float) -> float:
    with mpmath.workdps(30):
        m = (r2 - r1) / (1 - r1)
        u = mpmath.mpf(abs(s0)) ** (1 - r1)
        value = u / (a1 * (1 - r1)) * mpmath.hyp2f1(1, 1 / m, 1 + 1 / m, -(a2 / a1) * u**m)
        return float(value)


def exact_reaching_time(law: str, gains: dict[str, list[float]], s0: float) -> Quantity:
    """Time for the ideal (sign) law to bring s from s0 to exactly 0.

    Parameters
    ----------
    law
        Reaching-law name.
    gains
        ``{"k": [k]}``, ``{"k": [k], "q": [q]}``, ``{"k": [k], "power": [r]}`` or
        ``{"alpha": [a1, a2], "power": [r1, r2]}`` as numbers.
    s0
        Initial value of the surface.

    Examples
    --------
    >>> exact_reaching_time("constant", {"k": [2.0]}, -3.0).value
    1.5
    """
    s = abs(s0)
    if law == "constant":
        return Quantity(s / gains["k"][0])
    if law == "exponential":
        k, q = gains["k"][0], gains["q"][0]
        return Quantity(math.log1p(q * s / k) / q)
    if law == "power_rate":
        k, r = gains["k"][0], gains["power"][0]
        return Quantity(s ** (1 - r) / (k * (1 - r)))
    if law == "double_power":
        (a1, a2), (r1, r2) = gains["alpha"], gains["power"]
        return Quantity(_double_power_exact(a1, a2, r1, r2, s))
    return Quantity(None, f"no reaching-time formula for the law {law!r}")


def exact_by_quadrature(a1: float, a2: float, r1: float, r2: float, s0: float) -> float:
    """The double-power exact time by quadrature in u = |s|^(1-r1) (cross-check)."""
    m = (r2 - r1) / (1 - r1)
    c = a2 / a1
    upper = abs(s0) ** (1 - r1)
    value, _ = quad(lambda u: 1 / (1 + c * u**m), 0, upper, epsabs=0, epsrel=1e-13, limit=200)
    return value / (a1 * (1 - r1))


def smoothed_reaching_time(rate: Callable[[float], float], s0: float, delta: float) -> Quantity:
    """Time for sdot = rate(s) (smoothed, odd in s) to bring |s| from |s0| down to delta.

    Examples
    --------
    >>> t = smoothed_reaching_time(lambda s: -2 * math.tanh(10 * s), 1.0, 1e-3)
    >>> 0.5 < t.value < 1.0
    True
    """
    start = abs(s0)
    if start <= delta:
        return Quantity(0.0)
    sign = 1.0 if s0 > 0 else -1.0

    def inverse_speed(magnitude: float) -> float:
        speed = -sign * rate(sign * magnitude)
        return math.inf if speed <= 0 else 1.0 / speed

    if not math.isfinite(inverse_speed(delta)):
        return Quantity(None, f"the smoothed law does not move s at |s| = {delta:g}")
    breaks = [p for p in (2 * delta, 10 * delta, 1.0) if delta < p < start]
    value, _ = quad(
        inverse_speed, delta, start, points=breaks or None, epsabs=0, epsrel=1e-11, limit=400
    )
    return Quantity(float(value))
