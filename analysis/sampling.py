"""The steady band of |s| against the controller's sample time, and its measured slope.

A sliding mode controller run at a sample period T with zero-order hold cannot keep s = 0:
first-order SMC keeps |s| = O(T), the super-twisting law O(T^2) (its command is continuous
and its integral state moves by T k2 per sample). `sampled_band` runs the design's scenario
with ``sample_time = T`` for each T (the controller's own states stepped like the generated
C: explicit Euler over T) and fits log(band) against log(T). For a design whose reaching laws
have an implicit update, ``compare=True`` measures the same under each discretization of
``[controller] discretization``: the explicit law (O(T^2) for super-twisting, with numerical
chattering), the implicit update (smooth, but s settles near T d: O(T)) and the implicit update
with the one-step perturbation estimate (smooth and O(T^2)).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import smc_design
from smc_design.schema import as_design
from smc_design.synthesis import LAW_DISCRETIZATIONS

__all__ = [
    "DEFAULT_PERIODS",
    "MIN_UPDATES",
    "SampledBand",
    "discretization_variants",
    "sampled_band",
]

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
        first-order SMC, 2 for super-twisting; None where fewer than two distinct sample
        times have a band > 0 (a logarithm needs it).
    fitted_on
        Per surface, the sample times its slope was fitted on (those with a band > 0); empty
        where the slope is None.
    discretization
        The design's ``[controller] discretization`` the band above was measured with.
    others
        The same measurement under each other discretization the design admits (name ->
        its band), when asked for (``compare``); empty otherwise.
    """

    periods: tuple[float, ...]
    band: list[list[float]]
    slopes: list[float | None]
    fitted_on: list[list[float]]
    discretization: str = "explicit"
    others: dict[str, SampledBand] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON form; ``discretizations`` holds every measured discretization, the design's
        own included, when others were measured."""
        out: dict[str, Any] = {
            "periods": list(self.periods),
            "band": self.band,
            "slopes": self.slopes,
            "fitted_on": self.fitted_on,
            "discretization": self.discretization,
        }
        if self.others:
            out["discretizations"] = {
                name: {"band": b.band, "slopes": b.slopes, "fitted_on": b.fitted_on}
                for name, b in self.measured().items()
            }
        return out

    def measured(self) -> dict[str, SampledBand]:
        """Every measured discretization, in the order of `LAW_DISCRETIZATIONS`."""
        bands = {self.discretization: self, **self.others}
        return {name: bands[name] for name in LAW_DISCRETIZATIONS if name in bands}

    def table(self) -> str:
        """The band and the slopes as text (one table per discretization measured)."""
        if not self.others:
            return self._own_table()
        return "\n\n".join(
            f"[controller] discretization = {name!r}"
            f"{' (the design)' if name == self.discretization else ''}:\n{band._own_table()}"
            for name, band in self.measured().items()
        )

    def _own_table(self) -> str:
        surfaces = len(self.slopes)
        lines = ["T [ms]  " + "  ".join(f"{f'max |s{i + 1}|':>12}" for i in range(surfaces))]
        for period, row in zip(self.periods, self.band):
            lines.append(f"{period * 1e3:6.3g}  " + "  ".join(f"{v:12.4g}" for v in row))
        shown = "  ".join(f"{'n/a' if s is None else f'{s:.2f}':>12}" for s in self.slopes)
        lines.append(f"slope   {shown}")
        for i, points in enumerate(self.fitted_on):
            if points and len(points) < len(self.periods):
                used = ", ".join(f"{p * 1e3:.3g}" for p in points)
                lines.append(f"slope of s{i + 1} fitted on T = {used} ms only (band 0 elsewhere)")
        return "\n".join(lines)


MIN_UPDATES = 20
"""The fewest controller updates a run of the band may have (its steady band is read over
the run's second half)."""


def _scenario_at(design: smc_design.Design, period: float) -> smc_design.Scenario:
    """The design's scenario with the controller sampled at ``period`` (dt divides it)."""
    table = dict(design.document["scenario"])
    dt = float(table.get("dt", 1e-3))
    dt = period / max(1, round(period / dt))
    table.update({"dt": dt, "sample_time": period})
    table.pop("integrator", None)  # a sampled loop steps with the fixed-step default
    table.pop("rtol", None)
    table.pop("atol", None)
    try:
        return smc_design.parse_scenario(table, design.model)
    except smc_design.DesignError as exc:  # the period made it: name the period, not the scenario
        raise smc_design.DesignError(
            "periods",
            f"the sample time {period:g} s does not fit the scenario (run at dt = {dt:g} s:"
            f" {exc.field}: {exc.reason}); choose sample times that divide its duration",
        ) from None


def sampled_band(
    design: smc_design.Design | str,
    periods: Sequence[float] = DEFAULT_PERIODS,
    compare: bool = False,
) -> SampledBand:
    """Run the design's scenario at each sample time and measure the steady band of |s|.

    Parameters
    ----------
    design
        A design with surfaces and a scenario.
    periods
        At least two distinct sample times, s, each > 0 (a repeated one is run once).
    compare
        Also measure the band under every other ``[controller] discretization`` the design
        admits (`discretization_variants`: a derived law whose reaching laws all have an
        implicit update, with the ideal sign), in `SampledBand.others`.

    Examples
    --------
    >>> band = sampled_band("paper_nsmc_sta")
    >>> [round(s) for s in band.slopes]
    [2, 2]
    """
    design = as_design(design)
    periods = _distinct_periods(periods)
    if not design.surfaces:
        raise smc_design.DesignError("surfaces", "the design has no sliding surfaces")
    duration = design.scenario.duration if design.scenario is not None else None
    for period in periods:  # the band is read over the run's second half
        if duration is not None and period > duration / MIN_UPDATES:
            raise smc_design.DesignError(
                "periods",
                f"the sample time {period:g} s leaves fewer than {MIN_UPDATES} controller"
                f" updates in the {duration:g} s run: no steady band to measure",
            )
    own = _band_of(design, periods)
    others = (
        {name: _band_of(d, periods) for name, d in discretization_variants(design).items()}
        if compare
        else {}
    )
    return dataclasses.replace(own, discretization=design.discretization, others=others)


def discretization_variants(design: smc_design.Design) -> dict[str, smc_design.Design]:
    """The design under each other ``[controller] discretization`` it admits, by name (empty
    for an explicit ``[law]``, a smoothed sign or a reaching law without implicit update: the
    schema refuses those, and its refusal is the test).

    Examples
    --------
    >>> sorted(discretization_variants(smc_design.load_design("paper_nsmc")))
    []
    """
    out = {}
    for name in LAW_DISCRETIZATIONS:
        if name == design.discretization:
            continue
        controller = dict(design.document.get("controller", {}), discretization=name)
        try:
            out[name] = smc_design.load_design({**design.document, "controller": controller})
        except smc_design.DesignError:
            return {}
    return out


def _band_of(design: smc_design.Design, periods: tuple[float, ...]) -> SampledBand:
    """The band of one design at each period and its slopes."""
    band = []
    for period in periods:
        result = smc_design.simulate(design, _scenario_at(design, period))
        late = result.t >= result.t[-1] / 2
        band.append([float(v) for v in np.abs(result.surfaces[late]).max(axis=0)])
    fits = [log_slope(periods, column) for column in np.array(band).T]
    return SampledBand(periods, band, [slope for slope, _ in fits], [points for _, points in fits])


def _distinct_periods(periods: Sequence[float]) -> tuple[float, ...]:
    """The sample times in the order given, each once; at least two, each finite and > 0."""
    values = tuple(float(p) for p in periods)
    distinct = tuple(dict.fromkeys(values))
    if len(distinct) < 2 or not all(p > 0 and math.isfinite(p) for p in values):
        raise smc_design.DesignError(
            "periods",
            "give at least two distinct sample times > 0 (a slope needs two points),"
            f" got {', '.join(map(repr, values)) or 'none'}",
        )
    return distinct


def log_slope(
    x: Sequence[float], y: Sequence[float] | np.ndarray
) -> tuple[float | None, list[float]]:
    """The least-squares slope of log(y) against log(x) over the points with y > 0, and the
    x it was fitted on; (None, []) where fewer than two distinct x remain.

    Examples
    --------
    >>> slope, fitted = log_slope([1e-3, 2e-3, 4e-3], [1e-6, 4e-6, 0.0])
    >>> round(slope, 12), fitted
    (2.0, [0.001, 0.002])
    """
    values = np.asarray(y, dtype=float)
    usable = values > 0
    fitted = np.asarray(x, dtype=float)[usable]
    if len(set(fitted.tolist())) < 2:
        return None, []
    slope = float(np.polyfit(np.log(fitted), np.log(values[usable]), 1)[0])
    return slope, [float(p) for p in fitted]
