"""Two robustness studies of one design compared sample by sample: the Python law's and the
generated C controller's (`ControllerComparison`).

Both studies run the same samples (the same seed: the same values and noise of sample ``i``)
with the same sampling, so each sample's metrics can be set side by side: the certificates
(failures, the failure bound, certified or not), the largest difference of each metric over
the samples, and the samples whose verdict (converged by the horizon or not) differs.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import DesignError
from ..simulation.metrics import METRIC_NAMES
from .robustness import RobustnessResult, _finite_or_none

__all__ = ["ControllerComparison", "certificate_of"]


def certificate_of(result: RobustnessResult) -> dict[str, Any]:
    """The certificate of one study as plain data: ``controller``, ``completed``,
    ``converged``, ``diverged``, ``failures``, ``failure_upper_bound``, ``confidence`` and
    ``certified`` (``None`` without a risk).

    Examples
    --------
    >>> from smc_design.studies import robustness
    >>> certificate_of(robustness("paper_nsmc", samples=2, compiled=False))["failures"]
    0
    """
    return {
        "controller": result.controller,
        "completed": result.completed,
        "converged": int(result.converged.sum()),
        "diverged": int(result.diverged.sum()),
        "failures": result.failures,
        "failure_upper_bound": result.failure_bound(),
        "confidence": result.confidence,
        "certified": result.certified(),
    }


@dataclass(frozen=True, eq=False)
class ControllerComparison:
    """The Python law's study and the generated C's study of one design, compared.

    Attributes
    ----------
    law
        The study run by the Python law.
    c
        The study run by the generated C controller, on the same samples.

    Raises
    ------
    DesignError
        When the two studies are not of one design, seed, confidence and risk (naming it).

    Examples
    --------
    >>> from smc_design.studies import robustness
    >>> r = robustness("paper_nsmc", samples=2, compiled=False)
    >>> same = ControllerComparison(law=r, c=r)
    >>> same.agree, same.verdicts_differ, same.difference("max_error")
    (True, [], 0.0)
    """

    law: RobustnessResult
    c: RobustnessResult

    def __post_init__(self) -> None:
        for name in ("seed", "confidence", "risk"):
            mine, theirs = getattr(self.law, name), getattr(self.c, name)
            if mine != theirs:
                raise DesignError(name, f"the studies differ: {mine!r} and {theirs!r}")
        if self.law.design.name != self.c.design.name:
            raise DesignError(
                "design", f"the studies differ: {self.law.design.name} and {self.c.design.name}"
            )

    @functools.cached_property
    def samples(self) -> np.ndarray:
        """The sample numbers both studies ran (all of them unless one was interrupted)."""
        return np.intersect1d(self.law.indices, self.c.indices)

    def _pair(self, values_of: Any) -> tuple[np.ndarray, np.ndarray]:
        """``values_of(result)`` of both studies at `samples`, in that order."""
        common = self.samples
        out = []
        for result in (self.law, self.c):
            positions = np.searchsorted(result.indices, common)
            out.append(np.asarray(values_of(result))[positions])
        return out[0], out[1]

    def difference(self, metric: str) -> float:
        """The largest |law - C| of a metric over the samples where both are defined (NaN:
        at none); see `undefined_in_one` for the others.

        Parameters
        ----------
        metric
            One of `smc_design.simulation.METRIC_NAMES`.
        """
        if metric not in METRIC_NAMES:
            raise DesignError(
                "metric", f"expected one of {', '.join(METRIC_NAMES)}, got {metric!r}"
            )
        law, c = self._pair(lambda r: r.metrics[metric])
        both = np.isfinite(law) & np.isfinite(c)
        return float(np.max(np.abs(law[both] - c[both]))) if both.any() else math.nan

    def undefined_in_one(self, metric: str) -> list[int]:
        """The samples where a metric is defined in one study and not in the other (NaN:
        diverged, or for ``convergence_time`` not converged by the end of the run)."""
        law, c = self._pair(lambda r: r.metrics[metric])
        return [int(i) for i in self.samples[np.isfinite(law) != np.isfinite(c)]]

    @property
    def verdicts_differ(self) -> list[int]:
        """The samples converged by the horizon in one study and not in the other."""
        law, c = self._pair(lambda r: r.converged)
        return [int(i) for i in self.samples[law != c]]

    @property
    def agree(self) -> bool:
        """Whether both studies give every sample the same verdict (and so the same
        certificate)."""
        law, c = self.common
        return not self.verdicts_differ and law.failures == c.failures

    @functools.cached_property
    def common(self) -> tuple[RobustnessResult, RobustnessResult]:
        """The two studies on the samples both finished (`samples`): themselves unless one
        was interrupted. A Ctrl-C in the C's study compared the law's failures over all its
        samples with the C's over fewer: 'DIFFERENT verdict on 13250 of 13250 samples'."""
        return _restricted(self.law, self.samples), _restricted(self.c, self.samples)

    def summary(self) -> dict[str, Any]:
        """The comparison as plain data (``smc-design robust --controller c --json``, key
        ``comparison``): ``law`` and ``c`` (`certificate_of` each), ``samples`` compared,
        ``max_difference`` (metric -> the largest |law - C|, ``None`` where not defined),
        ``undefined_in_one`` (metric -> samples), ``verdicts_differ`` and ``agree``; ``c``
        also has the C's refusals (`RobustnessResult.controller_summary`)."""
        refusals = {k: v for k, v in self.c.controller_summary().items() if k != "kind"}
        law, c = self.common
        return {
            "law": certificate_of(law),
            "c": {**certificate_of(c), **refusals},
            "samples": int(self.samples.size),
            "max_difference": {n: _finite_or_none(self.difference(n)) for n in METRIC_NAMES},
            "undefined_in_one": {n: self.undefined_in_one(n) for n in METRIC_NAMES},
            "verdicts_differ": self.verdicts_differ,
            "agree": self.agree,
        }

    def describe(self) -> list[str]:
        """The lines ``smc-design robust --controller c`` prints after the C's study: the
        law's certificate, and how far the two are apart."""
        law, percent = self.common[0], 100 * self.law.confidence
        scale, unit = law.design.tracking.display
        certified = law.certified()
        verdict = "" if certified is None else ("; certified" if certified else "; NOT certified")
        differ = self.verdicts_differ
        shown = ", ".join(str(i) for i in differ[:10]) + (", ..." if len(differ) > 10 else "")
        settle, error = self.difference("convergence_time"), self.difference("max_error")
        settled = f"{settle:.3g} s" if math.isfinite(settle) else "undefined (none converged)"
        errors = f"{error * scale:.3g} {unit}".rstrip() if math.isfinite(error) else "undefined"
        return [
            f"  law           failures {law.failures} ({int(law.diverged.sum())} diverged):"
            f" P(fail) <= {100 * law.failure_bound():.3g} % at {percent:g} % confidence"
            f"{verdict} (the Python law, the same samples and sampling)",
            f"  C vs law      {'the same' if self.agree else 'DIFFERENT'} verdict on"
            f" {self.samples.size - len(differ)} of {self.samples.size} samples"
            + (f" (differs: {shown})" if differ else "")
            + f"; max |convergence time difference| {settled}, max |max error difference|"
            f" {errors}",
        ]


def _restricted(result: RobustnessResult, samples: np.ndarray) -> RobustnessResult:
    """``result`` on the sample numbers ``samples`` only (for its certificate: the
    per-sample arrays cut to them; its envelope, of all its samples, is kept)."""
    if np.array_equal(result.indices, samples):
        return result
    rows = np.searchsorted(result.indices, samples)
    kept = set(samples.tolist())

    def cut(values: np.ndarray | None) -> np.ndarray | None:
        return None if values is None else np.asarray(values)[rows]

    return dataclasses.replace(
        result,
        indices=result.indices[rows],
        values=result.values[rows],
        noise_seeds=result.noise_seeds[rows],
        metrics={name: values[rows] for name, values in result.metrics.items()},
        bad_time=result.bad_time[rows],
        divergences={k: v for k, v in result.divergences.items() if k in kept},
        refused=cut(result.refused),
        failed_by=cut(result.failed_by),
    )
