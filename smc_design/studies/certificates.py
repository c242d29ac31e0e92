"""Statistics of a Monte Carlo study: exact binomial intervals and zero-failure sample counts.

- `clopper_pearson`: the exact two-sided interval of a binomial proportion, from the beta
  distribution (it covers the true proportion with at least the stated confidence for every
  sample count);
- `failure_upper_bound`: the exact one-sided upper bound of a failure probability;
- `zero_failure_samples`: N >= ln(1/delta) / ln(1/(1 - eps)) runs without a failure certify
  P(fail) <= eps at confidence 1 - delta (459 for eps = delta = 1 %);
- `risk_measure`: the mean or the conditional value at risk of a cost (robust tuning).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from ..core.errors import DesignError

__all__ = [
    "RISK_MEASURES",
    "check_probability",
    "clopper_pearson",
    "failure_upper_bound",
    "risk_measure",
    "zero_failure_samples",
]


def check_probability(value: float, field: str) -> float:
    """``value`` as a float strictly between 0 and 1, or a `DesignError` naming ``field``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DesignError(field, f"expected a number in (0, 1), got {value!r}")
    if not 0 < value < 1:
        raise DesignError(field, f"must be in (0, 1), got {value!r}")
    return float(value)


def clopper_pearson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The exact two-sided interval of a binomial proportion.

    Examples
    --------
    >>> [round(x, 4) for x in clopper_pearson(7, 10, 0.95)]
    [0.3475, 0.9333]
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise DesignError("successes", "expected 0 <= successes <= trials, trials >= 1")
    alpha = 1 - check_probability(confidence, "confidence")
    low = 0.0 if successes == 0 else stats.beta.ppf(alpha / 2, successes, trials - successes + 1)
    high = (
        1.0
        if successes == trials
        else stats.beta.ppf(1 - alpha / 2, successes + 1, trials - successes)
    )
    return float(low), float(high)


def failure_upper_bound(failures: int, trials: int, confidence: float = 0.95) -> float:
    """The exact one-sided upper bound of P(fail) at ``confidence`` after ``failures`` in
    ``trials``; with no failure it is 1 - (1 - confidence)^(1/trials).

    Examples
    --------
    >>> round(failure_upper_bound(0, 459, 0.99), 5)  # just below the 1 % that 459 runs certify
    0.00998
    """
    if trials < 1 or not 0 <= failures <= trials:
        raise DesignError("failures", "expected 0 <= failures <= trials, trials >= 1")
    confidence = check_probability(confidence, "confidence")
    if failures == trials:
        return 1.0
    return float(stats.beta.ppf(confidence, failures + 1, trials - failures))


def zero_failure_samples(risk: float, confidence: float) -> int:
    """The fewest runs N whose zero failures certify P(fail) <= ``risk`` at ``confidence``:
    N = ceil(ln(1 / delta) / ln(1 / (1 - risk))), delta = 1 - confidence.

    Examples
    --------
    >>> zero_failure_samples(0.01, 0.99)
    459
    """
    risk = check_probability(risk, "risk")
    delta = 1 - check_probability(confidence, "confidence")
    # log1p: ln(1/(1 - risk)) stays exact for a risk far below the float epsilon
    exact = -math.log(delta) / -math.log1p(-risk)
    if not math.isfinite(exact):  # a denormal risk (1e-320): a count no float holds
        raise DesignError(
            "risk",
            f"{risk!r} would need more runs without a failure than a float can count:"
            " certify a larger risk",
        )
    # a float quotient a hair above an integer must not add a run
    return max(1, math.ceil(exact * (1 - 1e-12)))


RISK_MEASURES = ("mean", "cvar90")
"""What robust tuning minimizes over the uncertainty samples."""


def risk_measure(costs: np.ndarray, measure: str) -> np.ndarray:
    """The ``measure`` of costs over the last axis: their mean, or ``cvar90``, the mean of
    the worst 10 % (at least one sample).

    Examples
    --------
    >>> risk_measure(np.arange(1.0, 21.0), "cvar90").item()
    19.5
    """
    if measure == "mean":
        return costs.mean(axis=-1)
    if measure == "cvar90":
        worst = max(1, math.ceil(0.1 * costs.shape[-1]))
        return np.sort(costs, axis=-1)[..., -worst:].mean(axis=-1)
    raise DesignError("risk", f"unknown risk measure {measure!r} (one of: mean, cvar90)")
