"""Reaching times of the reaching laws: the paper's t1 + t2 bound, the uniform bound, the exact
time of the ideal (sign) law, and the time to a boundary layer under a smoothed law.

For the double power law sdot = -a1 |s|^r1 sign(s) - a2 |s|^r2 sign(s), with u = |s|^(1-r1),
m = (r2 - r1)/(1 - r1) and c = a2/a1, the exact time from s0 is

    t_exact = U / (a1 (1 - r1)) * 2F1(1, 1/m; 1 + 1/m; -c U^m),   U = |s0|^(1 - r1),

evaluated with mpmath at 30 digits (closed form; the substitution also removes the
singularity of the integrand at s = 0, which the quadrature cross-check uses).

For the super-twisting law s' = -k1 |s|^(1/2) sgn s + z, z' = -k2 sgn s, in the coordinates
zeta = (|s|^(1/2) sgn s, z) and the time tau with dt = 2 |zeta1| dtau, the loop is linear:
dzeta/dtau = [[-k1, 1], [-2 k2, 0]] zeta. The exact time to the origin is therefore
T = 2 * integral_0^inf |zeta1(tau)| dtau with zeta(tau) = expm(M tau) zeta0, a quadrature
of a closed form (`super_twisting_reaching_time`). The Lyapunov function of Moreno and Osorio
(2012), V = zeta' P zeta, P = [[2 k2 + k1^2/2, -k1/2], [-k1/2, 1]], with A'P + PA = -Q for
A = [[-k1/2, 1/2], [-k2, 0]], gives T <= 2 V0^(1/2) (P^-1)_11^(1/2) / lambda_min(Q, P), the
generalized eigenvalue of the pencil (Q, P): a bound free of the unit of s
(`super_twisting_lyapunov_bound`; the lambda_min(P)^(1/2) lambda_min(Q) / lambda_max(P) form
of earlier versions compared entries of different units, 266 s in m and 8.4e6 s in mm for
one loop). With P (and, against a perturbation, the S-procedure multiplier) chosen to
minimize the bound from the start it is tighter (`super_twisting_optimized_bound`,
`smc_design.synthesis.sta_certificate`).

The generalized law (phi1 = |s|^(1/2) sgn s + k3 s, z' = -k2 phi1' phi1) is linear in the same
way: with zeta = (phi1(s), z) and dtau = phi1'(s) dt, dzeta/dtau = [[-k1, 1], [-k2, 0]] zeta,
and T = integral_0^inf dtau / phi1'(s(tau)), s recovered from zeta1 = phi1(s)
(`generalized_super_twisting_reaching_time`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mpmath
import numpy as np
import sympy
from scipy.integrate import quad

from smc_design.synthesis import moreno_osorio_p, sta_certificate, sta_time_bound

__all__ = [
    "Quantity",
    "double_power_bound_expressions",
    "exact_by_quadrature",
    "exact_reaching_time",
    "generalized_super_twisting_lyapunov_bound",
    "generalized_super_twisting_reaching_time",
    "paper_bounds",
    "smoothed_reaching_time",
    "super_twisting_lyapunov_bound",
    "super_twisting_optimized_bound",
    "super_twisting_reaching_time",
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


def _exponential_time(gains: dict[str, list[float]], s: float) -> float:
    k, q = gains["k"][0], gains["q"][0]
    return math.log1p(q * s / k) / q


def _power_rate_time(gains: dict[str, list[float]], s: float) -> float:
    k, r = gains["k"][0], gains["power"][0]
    return s ** (1 - r) / (k * (1 - r))


def _double_power_time(gains: dict[str, list[float]], s: float) -> float:
    (a1, a2), (r1, r2) = gains["alpha"], gains["power"]
    return _double_power_exact(a1, a2, r1, r2, s)


EXACT_TIMES: dict[str, Callable[[dict[str, list[float]], float], float]] = {
    "constant": lambda gains, s: s / gains["k"][0],
    "exponential": _exponential_time,
    "power_rate": _power_rate_time,
    "double_power": _double_power_time,
}
"""Reaching law -> the time its ideal (sign) form takes from |s0| to 0, as a formula of its
gains."""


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
    formula = EXACT_TIMES.get(law)
    if formula is None:
        return Quantity(None, f"no reaching-time formula for the law {law!r}")
    return Quantity(formula(gains, abs(s0)))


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


def _zeta(s0: float, z0: float) -> np.ndarray:
    return np.array([math.copysign(math.sqrt(abs(s0)), s0), z0])


def super_twisting_lyapunov_bound(k1: float, k2: float, s0: float, z0: float = 0.0) -> float:
    """The reaching-time bound of the unperturbed STA from the Lyapunov function of Moreno and
    Osorio (2012), in the form free of the unit of s: T <= 2 V0^(1/2) (P^-1)_11^(1/2) /
    lambda_min(Q, P) (`smc_design.synthesis.lyapunov`).

    Examples
    --------
    >>> round(super_twisting_lyapunov_bound(15, 10, -10), 2)
    7.88
    """
    p = moreno_osorio_p(k1, k2)
    return sta_time_bound(k1, k2, s0, p, z0)


def super_twisting_optimized_bound(
    k1: float, k2: float, s0: float, z0: float = 0.0, big_l: float = 0.0
) -> float:
    """The same bound with the Lyapunov matrix P (and, for a perturbation with
    |d/dt| <= ``big_l``, the S-procedure multiplier) chosen to minimize it from (s0, z0)
    (`smc_design.synthesis.sta_certificate` with ``start``); inf where no certificate was
    found.

    Examples
    --------
    >>> t = super_twisting_optimized_bound(15, 10, -10)
    >>> exact = super_twisting_reaching_time(15, 10, -10)
    >>> bool(exact < t < super_twisting_lyapunov_bound(15, 10, -10)), round(t, 2)
    (True, 5.13)
    """
    if s0 == 0 and z0 == 0:
        return 0.0
    # the P of the least time from this start; the P of the largest rate where that search
    # found no certificate (the rate's search decides the verdict)
    return min(
        sta_certificate(k1, k2, big_l, (s0, z0)).time(s0, z0),
        sta_certificate(k1, k2, big_l).time(s0, z0),
    )


def super_twisting_reaching_time(k1: float, k2: float, s0: float, z0: float = 0.0) -> float:
    """The exact time of the unperturbed STA (sign, not smoothed) from (s0, z0) to the origin.

    Examples
    --------
    >>> round(super_twisting_reaching_time(1, 1, 0, 1), 6)  # z0 = 1 drives s away first
    1.87774
    >>> super_twisting_reaching_time(-3, 6, 1.0)  # gains that do not converge
    inf
    """
    if not _converging(k1, k2, s0, z0):
        return math.inf
    zeta0 = _zeta(s0, z0)
    if not np.any(zeta0):
        return 0.0
    return _linear_reaching_time(
        np.array([[-k1, 1.0], [-2 * k2, 0.0]]), zeta0, lambda zeta1: 2 * abs(zeta1)
    )


def _converging(k1: float, k2: float, s0: float, z0: float) -> bool:
    """Whether the gains make the loop converge (its linear form is Hurwitz: k1, k2 > 0) and
    the start is finite: otherwise the time is infinite (a negative gain gave -0.86 s)."""
    return k1 > 0 and k2 > 0 and all(map(math.isfinite, (k1, k2, s0, z0)))


def _linear_reaching_time(
    m: np.ndarray, zeta0: np.ndarray, dt_dtau: Callable[[float], float]
) -> float:
    """integral_0^inf dt/dtau (zeta1(tau)) dtau for dzeta/dtau = m zeta, zeta(0) = zeta0."""
    eigenvalues, vectors = np.linalg.eig(m)
    coefficients = np.linalg.solve(vectors, zeta0.astype(complex))

    def zeta1(tau: float) -> float:
        return float(np.real(vectors[0] @ (coefficients * np.exp(eigenvalues * tau))))

    decay = -max(float(e.real) for e in eigenvalues)
    end = 60.0 / decay  # |zeta| has fallen by e^-60 by then
    crossings = _sign_changes(zeta1, end)
    return sum(
        quad(lambda tau: dt_dtau(zeta1(tau)), a, b, limit=200, epsabs=0, epsrel=1e-12)[0]
        for a, b in zip([0.0, *crossings], [*crossings, end])
    )


def generalized_super_twisting_reaching_time(
    k1: float, k2: float, k3: float, s0: float, z0: float = 0.0
) -> float:
    """The exact time of the unperturbed generalized STA (sign) from (s0, z0) to the origin.

    Examples
    --------
    >>> g = generalized_super_twisting_reaching_time(6, 20, 1e-9, 2.0)
    >>> abs(g - super_twisting_reaching_time(6, 10, 2.0)) < 1e-6  # k3 -> 0: the STA, k2/2
    True
    """
    if not (_converging(k1, k2, s0, z0) and k3 >= 0 and math.isfinite(k3)):
        return math.inf
    root = math.sqrt(abs(s0))
    zeta0 = np.array([math.copysign(root + k3 * abs(s0), s0), z0])
    if not np.any(zeta0):
        return 0.0

    def dt_dtau(zeta1: float) -> float:
        # r = |s|^(1/2) from |zeta1| = r + k3 r^2; then 1/phi1'(s) = 2 r / (1 + 2 k3 r)
        magnitude = abs(zeta1)
        r = 2 * magnitude / (1 + math.sqrt(1 + 4 * k3 * magnitude))
        return 2 * r / (1 + 2 * k3 * r)

    return _linear_reaching_time(np.array([[-k1, 1.0], [-k2, 0.0]]), zeta0, dt_dtau)


def generalized_super_twisting_lyapunov_bound(
    k1: float, k2: float, k3: float, s0: float, z0: float = 0.0
) -> float:
    """A reaching-time bound of the unperturbed generalized STA, free of the unit of s.

    With zeta = (phi1(s), z), dzeta/dt = phi1'(s) A zeta, A = [[-k1, 1], [-k2, 0]], and
    V = zeta'P zeta (A'P + PA = -Q < 0): V' = -phi1' zeta'Q zeta <= -phi1' lambda_min(Q, P) V
    (the least generalized eigenvalue of the pencil). Two lower bounds of phi1' = 1/(2|s|^(1/2))
    + k3 hold: k3, and 1/(2|zeta1|) with |zeta1|^2 <= (P^-1)_11 V on the level set. So V decays
    at least exponentially (rate lambda k3) down to V* = 1/(4 (P^-1)_11 k3^2), and from there
    as V' <= -lambda V^(1/2)/(2 (P^-1)_11^(1/2)):

        T <= (ln(V0/V*) + 2)/(lambda k3)         where V0 > V*,
        T <= 4 ((P^-1)_11 V0)^(1/2)/lambda       otherwise (and for k3 = 0),

    with P = [[p1, p3], [p3, 1]] chosen to minimize it (Nelder-Mead over P > 0, Q > 0). Every
    term is invariant under a change of the unit of s (s -> c s, k1 -> c^(1/2) k1, k2 -> c k2,
    k3 -> c^(-1/2) k3): the same loop gets the same bound in any unit. (Earlier versions used
    lambda_max(P)^(1/2) V0^(1/2)/lambda_min(Q), which compares entries of different units:
    61.95 s for k1 = 8, k2 = 30, k3 = 2, s0 = 3, and 57,994 s for the same loop in
    thousandths; this form gives 0.60 s in both, exact 0.34 s.)

    Examples
    --------
    >>> t = generalized_super_twisting_lyapunov_bound(8, 30, 2, 3.0)
    >>> bool(generalized_super_twisting_reaching_time(8, 30, 2, 3.0) < t < 0.61)
    True
    >>> c = 1e3  # the same loop with s in thousandths
    >>> bool(abs(generalized_super_twisting_lyapunov_bound(8 * c**0.5, 30 * c, 2 / c**0.5,
    ...                                                    3.0 * c) - t) < 1e-9 * t)
    True
    """
    from scipy.linalg import eigh
    from scipy.optimize import minimize

    zeta0 = np.array([math.copysign(math.sqrt(abs(s0)) + k3 * abs(s0), s0), z0])
    if not np.any(zeta0):
        return 0.0
    a = np.array([[-k1, 1.0], [-k2, 0.0]])

    def estimate(x: np.ndarray) -> float:
        p = np.array([[x[0], x[1]], [x[1], 1.0]])
        q = -(a.T @ p + p @ a)
        if np.linalg.eigvalsh(p)[0] <= 0 or np.linalg.eigvalsh(q)[0] <= 0:
            return 1e300
        rate = float(eigh(q, p, eigvals_only=True)[0])
        spread = float(np.linalg.inv(p)[0, 0])
        v0 = float(zeta0 @ p @ zeta0)
        if k3 > 0 and v0 * 4 * spread * k3**2 > 1:
            return (math.log(v0 * 4 * spread * k3**2) + 2) / (rate * k3)
        return 4 * math.sqrt(spread * v0) / rate

    starts = (np.array([k2 + k1**2 / 2, -k1 / 2]), np.array([k2, 0.0]), np.array([2 * k2, -1.0]))
    found = [
        minimize(estimate, x0, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12})
        for x0 in starts
    ]
    return float(min(f.fun for f in found))


def _sign_changes(f: Callable[[float], float], end: float, samples: int = 4000) -> list[float]:
    """The zeros of f on (0, end), bracketed on a fine grid and refined by bisection."""
    from scipy.optimize import brentq

    grid = np.linspace(0.0, end, samples)
    values = np.array([f(t) for t in grid])
    roots = []
    for a, b, fa, fb in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if fa == 0:
            roots.append(float(a))
        elif fa * fb < 0:
            roots.append(brentq(f, a, b, xtol=1e-15))
    return roots
