"""The steady band of |s| against the controller's sample time, and its measured slope.

A sliding mode controller run at a sample period T with zero-order hold cannot keep s = 0:
first-order SMC keeps |s| = O(T), the super-twisting law O(T^2) (its command is continuous
and its integral state moves by T k2 per sample). `sampled_band` runs the design's scenario
with ``sample_time = T`` for each T (the controller's own states stepped like the generated
C: explicit Euler over T) and fits log(band) against log(T).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import smc_design

__all__ = ["DEFAULT_PERIODS", "SampledBand", "sampled_band"]

DEFAULT_PERIODS = (0.001, 0.002, 0.004)


@dataclass(frozen=True)
class SampledBand:
    """The steady band max |s_i| over the second half of each run, per sample time.

    Attributes
    ----------
    periods
        The sample times T, s.
    band
        ``band[k][i]``: max |s_i| over the second half of the run at ``periods[k]``.
    slopes
        Per surface, the least-squares slope of log(band) against log(T): about 1 for
        first-order SMC, 2 for super-twisting.
    """

    periods: tuple[float, ...]
    band: list[list[float]]
    slopes: list[float | None]

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"periods": list(self.periods), "band": self.band, "slopes": self.slopes}

    def table(self) -> str:
        """The band and the slopes as text."""
        surfaces = len(self.slopes)
        lines = ["T [ms]  " + "  ".join(f"{f'max |s{i + 1}|':>12}" for i in range(surfaces))]
        for period, row in zip(self.periods, self.band):
            lines.append(f"{period * 1e3:6.3g}  " + "  ".join(f"{v:12.4g}" for v in row))
        shown = "  ".join(f"{'n/a' if s is None else f'{s:.2f}':>12}" for s in self.slopes)
        lines.append(f"slope   {shown}")
        return "\n".join(lines)


def _scenario_at(design: smc_design.Design, period: float) -> smc_design.Scenario:
    """The design's scenario with the controller sampled at ``period`` (dt divides it)."""
    table = dict(design.document["scenario"])
    dt = float(table.get("dt", 1e-3))
    dt = period / max(1, round(period / dt))
    table.update({"dt": dt, "sample_time": period})
    table.pop("integrator", None)  # a sampled loop steps with the fixed-step default
    table.pop("rtol", None)
    table.pop("atol", None)
    return smc_design.parse_scenario(table, design.model)


def sampled_band(
    design: smc_design.Design | str, periods: Sequence[float] = DEFAULT_PERIODS
) -> SampledBand:
    """Run the design's scenario at each sample time and measure the steady band of |s|.

    Parameters
    ----------
    design
        A design with surfaces and a scenario.
    periods
        At least two sample times, s, each > 0.

    Examples
    --------
    >>> band = sampled_band("paper_nsmc_sta")
    >>> [round(s) for s in band.slopes]
    [2, 2]
    """
    design = design if isinstance(design, smc_design.Design) else smc_design.load_design(design)
    periods = tuple(float(p) for p in periods)
    if len(periods) < 2 or not all(p > 0 and math.isfinite(p) for p in periods):
        raise smc_design.DesignError("periods", "give at least two sample times > 0")
    if not design.surfaces:
        raise smc_design.DesignError("surfaces", "the design has no sliding surfaces")
    band = []
    for period in periods:
        result = smc_design.simulate(design, _scenario_at(design, period))
        late = result.t >= result.t[-1] / 2
        band.append([float(v) for v in np.abs(result.surfaces[late]).max(axis=0)])
    values = np.array(band)
    slopes: list[float | None] = []
    for i in range(values.shape[1]):
        column = values[:, i]
        if np.all(column > 0):
            slopes.append(float(np.polyfit(np.log(periods), np.log(column), 1)[0]))
        else:
            slopes.append(None)
    return SampledBand(periods, band, slopes)
