"""Quadratic Lyapunov certificates of the super-twisting algorithm, free of the units of s.

In zeta = (|s|^(1/2) sgn s, z) the loop s' = -k1 |s|^(1/2) sgn s + z, z' = -k2 sgn s + rho
reads zeta' = |zeta_1|^(-1) (A zeta + B w), A = [[-k1/2, 1/2], [-k2, 0]], B = (0, 1), with
w = |zeta_1| rho, so |rho| <= L is w^2 <= L^2 zeta_1^2. For V = zeta' P zeta (P > 0) and a
multiplier tau > 0 (the S-procedure),

    zeta'(A'P + PA) zeta + 2 zeta' P B w <= -zeta' Q zeta,
    Q = -(A'P + PA + tau L^2 e1 e1' + P B B' P / tau),

so V' <= -zeta' Q zeta / |zeta_1| for every admissible perturbation. With Q > 0,
zeta' Q zeta >= lambda V (lambda the least generalized eigenvalue of the pencil (Q, P)), and on
the level set V = c, zeta_1^2 <= c (P^-1)_11: V' <= -(lambda / (P^-1)_11^(1/2)) V^(1/2), so

    T <= 2 V0^(1/2) (P^-1)_11^(1/2) / lambda.

Every quantity here is invariant under a change of the unit of s (s -> c s, k1 -> c^(1/2) k1,
k2 and L -> c k2, c L): the certificate's verdict and the time bound do not depend on it.
At L = 0 the multiplier drops out (Q = -(A'P + PA)). docs/schema.md (reaching laws,
`super_twisting`) states the check and the bound.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Certificate", "moreno_osorio_p", "sta_certificate", "sta_time_bound"]


@dataclass(frozen=True)
class Certificate:
    """A quadratic Lyapunov certificate of a super-twisting loop.

    Attributes
    ----------
    p
        The Lyapunov matrix P (2 x 2, positive definite).
    tau
        The S-procedure multiplier (0 for the unperturbed loop).
    rate
        lambda_min(Q, P) / (P^-1)_11^(1/2): V'^(1/2) <= -rate / 2 along the loop; > 0 when the
        certificate holds.
    """

    p: np.ndarray
    tau: float
    rate: float

    @property
    def holds(self) -> bool:
        """Whether P proves finite-time convergence (Q > 0)."""
        return bool(self.rate > 0)

    def time(self, s0: float, z0: float = 0.0) -> float:
        """The time bound 2 V0^(1/2) / rate from (s0, z0) (inf when the certificate fails)."""
        if not self.holds:
            return math.inf
        zeta = np.array([math.copysign(math.sqrt(abs(s0)), s0), z0])
        return float(2 * math.sqrt(float(zeta @ self.p @ zeta)) / self.rate)


def moreno_osorio_p(k1: float, k2: float) -> np.ndarray:
    """The P of Moreno and Osorio (2012): [[2 k2 + k1^2/2, -k1/2], [-k1/2, 1]].

    Examples
    --------
    >>> moreno_osorio_p(8.0, 50.0)
    array([[132.,  -4.],
           [ -4.,   1.]])
    """
    return np.array([[2 * k2 + k1 * k1 / 2, -k1 / 2], [-k1 / 2, 1.0]])


def _rate(k1: float, k2: float, p: np.ndarray, big_l: float, tau: float) -> float:
    """lambda_min(Q, P) / (P^-1)_11^(1/2), or -inf where P is not positive definite."""
    if not (p[0, 0] > 0 and np.linalg.det(p) > 0):
        return -math.inf
    a = np.array([[-k1 / 2, 1 / 2], [-k2, 0.0]])
    q = -(a.T @ p + p @ a)
    if big_l > 0:
        if not tau > 0:
            return -math.inf
        pb = p[:, 1:2]
        q = q - tau * big_l**2 * np.array([[1.0, 0.0], [0.0, 0.0]]) - (pb @ pb.T) / tau
    # the pencil (Q, P): the eigenvalues of L^-1 Q L^-T with P = L L'
    lower = np.linalg.cholesky(p)
    inverse = np.linalg.inv(lower)
    least = float(np.linalg.eigvalsh(inverse @ q @ inverse.T)[0])
    return least / math.sqrt(float(np.linalg.inv(p)[0, 0]))


def _scaled(k1: float, k2: float, big_l: float) -> tuple[float, float, float, float]:
    """The gains in the unit of s that makes k2 = 1 (c = 1/k2), and c: the search runs there,
    so that it behaves the same whatever the design's unit."""
    c = 1.0 / k2
    return k1 * math.sqrt(c), 1.0, big_l * c, c


@functools.lru_cache(maxsize=256)
def sta_certificate(
    k1: float, k2: float, big_l: float = 0.0, start: tuple[float, float] | None = None
) -> Certificate:
    """The best quadratic certificate found for gains k1, k2 against |rho| <= L (searched
    from Moreno and Osorio's P). Without ``start``: P and tau that maximize the rate (the
    verdict: whether any certificate holds). With ``start`` = (s0, z0): those that minimize
    the time bound from it, 2 V0^(1/2) / rate, whose V0 = zeta0'P zeta0 depends on P too (the
    P of the largest rate gave a bound about 30 % above the least, 6.71 s against 5.13 s for
    k1 = 15, k2 = 10, s0 = -10). A certificate that fails (``holds`` false) means none was
    found, not that the loop diverges.

    Examples
    --------
    >>> sta_certificate(8.0, 50.0).holds, sta_certificate(1.0, 1.0, 2.0).holds
    (True, False)
    >>> metres = sta_certificate(8.0, 50.0, 5.0).time(0.04)
    >>> millimetres = sta_certificate(8.0 * 1000**0.5, 50e3, 5e3).time(40.0)
    >>> round(metres, 4), abs(millimetres / metres - 1) < 1e-9
    (0.1263, True)
    >>> round(sta_certificate(15.0, 10.0, start=(-10.0, 0.0)).time(-10.0), 3)
    5.133
    """
    if not (k1 > 0 and k2 > 0 and big_l >= 0) or not all(map(math.isfinite, (k1, k2, big_l))):
        return Certificate(np.eye(2), 0.0, -math.inf)
    from scipy.optimize import minimize

    g1, g2, gl, c = _scaled(k1, k2, big_l)
    # back in the design's unit: zeta = D zeta_scaled, D = diag(c^-1/2, c^-1); in numpy
    # floats, so that gains at the ends of the float range give 0 or inf entries (tau / c^3
    # in Python floats raised ZeroDivisionError for k2 = 1e150, OverflowError for 1e-110)
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        scale = np.float64(c)
        d = np.diag([np.sqrt(scale), scale])
    direction = None if start is None else _direction(d, *start)
    initial = moreno_osorio_p(g1, g2)
    initial = initial / initial[1, 1]

    def unpack(x: np.ndarray) -> tuple[np.ndarray, float]:
        p = np.array([[float(np.exp(x[0])), x[1]], [x[1], 1.0]])
        return p, float(np.exp(x[2])) if gl > 0 else 0.0

    def objective(x: np.ndarray) -> float:
        p, tau = unpack(x)
        with np.errstate(all="ignore"):  # a gain near the float range overflows: no verdict
            try:
                value = _rate(g1, g2, p, gl, tau)
                if direction is not None and value > 0:
                    value /= math.sqrt(float(direction @ p @ direction))
            except (np.linalg.LinAlgError, OverflowError, ValueError):
                value = -math.inf
        return -value if math.isfinite(value) else 1e300

    first = initial[0, 0] if math.isfinite(initial[0, 0]) and initial[0, 0] > 0 else 1.0
    starts = [np.array([math.log(first), initial[0, 1], 0.0]), np.zeros(3)]
    options = {"xatol": 1e-9, "fatol": 1e-12, "maxiter": 1500}
    best = min(
        (minimize(objective, x0, method="Nelder-Mead", options=options) for x0 in starts),
        key=lambda found: found.fun,
    )
    p, tau = unpack(best.x)
    rate = _rate(g1, g2, p, gl, tau) if best.fun < 1e299 else -math.inf
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        tau_design = float(np.float64(tau) / scale**3) if gl > 0 else 0.0
        return Certificate(d @ p @ d, tau_design, rate)


def _direction(d: np.ndarray, s0: float, z0: float) -> np.ndarray | None:
    """The unit vector of zeta0 = (|s0|^(1/2) sgn s0, z0) in the search's unit (D zeta0), or
    None at the origin."""
    zeta = d @ np.array([math.copysign(math.sqrt(abs(s0)), s0), z0])
    norm = float(np.linalg.norm(zeta))
    return zeta / norm if norm > 0 and math.isfinite(norm) else None


def sta_time_bound(
    k1: float, k2: float, s0: float, p: np.ndarray | None = None, z0: float = 0.0
) -> float:
    """The coordinate-free time bound of the unperturbed loop with a given P (Moreno and
    Osorio's by default): 2 V0^(1/2) (P^-1)_11^(1/2) / lambda_min(Q, P).

    Examples
    --------
    >>> round(sta_time_bound(8.0, 50.0, 0.04), 3), round(sta_time_bound(15.0, 10.0, -10.0), 2)
    (0.17, 7.88)
    """
    p = moreno_osorio_p(k1, k2) if p is None else p
    return Certificate(p, 0.0, _rate(k1, k2, p, 0.0, 0.0)).time(s0, z0)
