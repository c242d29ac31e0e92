"""Figures of a robustness study (`smc_design.studies.robustness.RobustnessResult`), drawn with
matplotlib's object API (no display needed), in the style of `smc_design.figures.trajectories`.

Three figures, named in `ROBUSTNESS_FIGURES`:

- ``envelope``: the tracking error over time across the samples that did not diverge: the
  median, the band of the central 95 % (2.5-97.5 % quantiles), the full range up to the
  largest error, the tolerance and the horizon, on a log axis;
- ``convergence_cdf``: the empirical CDF of the convergence time over all samples (the ones
  that never converge, diverged ones included, keep it below 1), with P(converged by the
  horizon) and its exact Clopper-Pearson interval;
- ``failures``: the samples over the two uncertain quantities that best separate the failed
  samples from the converged ones (`separating_quantities`); without failures, the samples
  colored by their max error over the two quantities most rank-correlated with it.

Save a figure with `smc_design.figures.trajectories.save_figure`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from scipy.stats import rankdata

if TYPE_CHECKING:
    from ..studies.robustness import RobustnessResult

__all__ = [
    "ROBUSTNESS_FIGURES",
    "plot_robustness",
    "separating_quantities",
    "separation_scores",
]

ROBUSTNESS_FIGURES = ("envelope", "convergence_cdf", "failures")

_LOW, _HIGH = 2.5, 97.5  # % quantiles of the envelope's band


# -- choosing the quantities of the failures figure -------------------------------------------


def _varying(result: RobustnessResult) -> list[int]:
    """Columns of `values` that are not constant (fixed quantities tell nothing apart)."""
    out = []
    for k in range(len(result.names)):
        column = result.values[:, k]
        finite = column[np.isfinite(column)]
        if finite.size > 1 and finite.min() < finite.max():
            out.append(k)
    return out


def _separating(result: RobustnessResult) -> bool:
    """Whether there are failed and converged samples to separate."""
    return 0 < result.failures < result.completed


def _auc_distance(values: np.ndarray, failed: np.ndarray) -> float:
    """|AUC - 0.5|, AUC = P(a failed sample's value > a converged one's) (ties count half),
    from the mean rank of the failed samples (the Mann-Whitney U statistic)."""
    ranks = rankdata(values)
    bad, good = int(failed.sum()), int((~failed).sum())
    u = ranks[failed].sum() - bad * (bad + 1) / 2
    return abs(u / (bad * good) - 0.5)


def _rank_correlation(values: np.ndarray, target: np.ndarray) -> float:
    """|Spearman rho| of two samples (0 when either is constant)."""
    a, b = rankdata(values), rankdata(target)
    a, b = a - a.mean(), b - b.mean()
    scale = np.sqrt((a * a).sum() * (b * b).sum())
    return float(abs((a * b).sum()) / scale) if scale > 0 else 0.0


def separation_scores(result: RobustnessResult) -> dict[str, float]:
    """The score of each varying uncertain quantity that `separating_quantities` ranks by.

    Parameters
    ----------
    result
        A robustness study.

    Returns
    -------
    dict
        Quantity name -> score in [0, 0.5] (failed and converged samples both present:
        |AUC - 0.5|) or [0, 1] (otherwise: |Spearman rho| with the max error), in the order
        of ``result.names``; constant quantities are left out.

    Examples
    --------
    >>> from smc_design.studies.robustness import robustness
    >>> r = robustness("paper_nsmc", samples=8, compiled=False)
    >>> scores = separation_scores(r)
    >>> set(scores) <= set(r.names), all(0 <= s <= 1 for s in scores.values())
    (True, True)
    """
    columns = _varying(result)
    if _separating(result):
        failed = ~result.converged
        return {result.names[k]: float(_auc_distance(result.values[:, k], failed)) for k in columns}
    error = result.metrics["max_error"]
    rows = np.isfinite(error)
    if rows.sum() < 2:
        return {result.names[k]: 0.0 for k in columns}
    return {
        result.names[k]: _rank_correlation(result.values[rows, k], error[rows]) for k in columns
    }


def separating_quantities(result: RobustnessResult, count: int = 2) -> list[str]:
    """The uncertain quantities that best separate the failed samples from the converged ones.

    The score of a quantity is how far the AUC of its values is from 0.5, where AUC is the
    probability that a failed sample (not converged by the horizon, diverged included) has a
    larger value than a converged one, ties counting half: U / (n_failed n_converged) with
    the Mann-Whitney U = (sum of the failed samples' ranks) - n_failed (n_failed + 1) / 2.
    0.5 means the quantity does not tell them apart at all, 0 (failures at one end of its
    range) that it separates them perfectly. Without both failed and converged samples, the
    score is instead |Spearman rho| between the quantity and the max error (over the
    samples whose max error is finite). Constant quantities (fixed values) are skipped; ties
    in the score keep the order of ``result.names``.

    Parameters
    ----------
    result
        A robustness study.
    count
        How many quantities to return at most.

    Returns
    -------
    list of str
        Up to ``count`` names from ``result.names``, best first (fewer when fewer vary).

    See Also
    --------
    separation_scores : the scores themselves.

    Examples
    --------
    >>> from smc_design.studies.robustness import robustness
    >>> r = robustness("paper_nsmc", samples=8, compiled=False)
    >>> chosen = separating_quantities(r)
    >>> len(chosen), all(n in r.names for n in chosen)
    (2, True)
    """
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    scores = separation_scores(result)
    order = sorted(scores, key=lambda name: -scores[name])  # stable: ties keep the order
    return order[:count]


# -- the figures -------------------------------------------------------------------------------


def _error_label(result: RobustnessResult) -> tuple[float, str, str]:
    """(scale, unit, axis label) of the tracking error."""
    tracking = result.design.tracking
    scale, unit = tracking.display
    names = tracking.names
    error = f"|{names[0]}|" if len(names) == 1 else f"max({', '.join(f'|{n}|' for n in names)})"
    return scale, unit, f"tracking error {error}" + (f" [{unit}]" if unit else "")


def _quantiles(data: np.ndarray, levels: list[float]) -> np.ndarray:
    """(len(levels), columns) quantiles of the finite values of each column (NaN where a
    column has none), without warnings."""
    data = np.where(np.isfinite(data), data, np.nan)
    out = np.full((len(levels), data.shape[1]), np.nan)
    columns = ~np.all(np.isnan(data), axis=0)
    if columns.any():
        out[:, columns] = np.nanquantile(data[:, columns], levels, axis=0)
    return out


def _column_max(data: np.ndarray) -> np.ndarray:
    """The largest finite value of each column (NaN where a column has none)."""
    finite = np.isfinite(data)
    high = np.where(finite, data, -np.inf).max(axis=0, initial=-np.inf)
    return np.where(finite.any(axis=0), high, np.nan)


def _envelope(result: RobustnessResult) -> Figure:
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    scale, unit, label = _error_label(result)
    kept = ~result.diverged
    left_out = int(result.diverged.sum())
    title = f"Tracking error envelope ({result.design.name}): {int(kept.sum())} samples"
    if left_out:
        title += f", {left_out} diverged left out"
    ax.set(xlabel="t [s]", ylabel=label, title=title)
    data = np.asarray(result.envelope, dtype=float)[kept] * scale
    t = np.asarray(result.time, dtype=float)
    finite = data[np.isfinite(data)]
    if finite.size == 0 or t.size == 0:
        ax.text(
            0.5,
            0.5,
            "no sample to show (all diverged)",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
        return fig
    tolerance = result.design.tracking.tolerance * scale
    positive = finite[finite > 0]
    floor = positive.min() if positive.size else tolerance * 1e-3  # log axis: zeros clipped

    def clip(values: np.ndarray) -> np.ndarray:
        return np.where(np.isnan(values), np.nan, np.maximum(values, floor))

    median, low, high = _quantiles(data, [0.5, _LOW / 100, _HIGH / 100])
    largest = _column_max(data)
    ax.fill_between(
        t, clip(high), clip(largest), color="C0", alpha=0.12, lw=0, label=f"{_HIGH:g} % to max"
    )
    ax.fill_between(
        t,
        clip(low),
        clip(high),
        color="C0",
        alpha=0.35,
        lw=0,
        label=f"{_LOW:g}-{_HIGH:g} % of samples",
    )
    ax.plot(t, clip(largest), color="C0", lw=0.8, alpha=0.6, label="max over samples")
    ax.plot(t, clip(median), color="C0", lw=1.8, label="median")
    ax.axhline(
        tolerance,
        color="k",
        ls="--",
        lw=1.0,
        label=f"tolerance {tolerance:g}{' ' + unit if unit else ''}",
    )
    ax.axvline(result.horizon, color="k", ls=":", lw=1.2, label=f"horizon {result.horizon:g} s")
    ax.set_yscale("log")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def _probability_text(result: RobustnessResult) -> str:
    estimate, low, high = result.probability()
    return (
        f"P(converged by {result.horizon:g} s) = {estimate:.3f}, "
        f"{result.confidence:.0%} Clopper-Pearson [{low:.3f}, {high:.3f}]"
    )


def _convergence_cdf(result: RobustnessResult) -> Figure:
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    n = result.completed
    settle = np.asarray(result.metrics["convergence_time"], dtype=float)
    settle = np.where(result.diverged | ~np.isfinite(settle), np.inf, settle)
    times = np.sort(settle[np.isfinite(settle)])
    end = max(
        result.horizon,
        float(result.time[-1]) if np.size(result.time) else 0.0,
        float(times[-1]) if times.size else 0.0,
    )
    if result.design.scenario is not None:
        end = max(end, float(result.design.scenario.duration))
    x = np.concatenate([[0.0], times, [end]])
    y = np.concatenate([[0.0], np.arange(1, times.size + 1) / n, [times.size / n]])
    never = n - times.size
    diverged = int(result.diverged.sum())
    ax.step(
        x,
        y,
        where="post",
        color="C0",
        lw=1.6,
        label=f"empirical CDF ({never} never converged, {diverged} of them diverged)",
    )
    estimate, low, high = result.probability()
    ax.errorbar(
        [result.horizon],
        [estimate],
        yerr=[[estimate - low], [high - estimate]],
        fmt="o",
        color="C3",
        capsize=4,
        label=_probability_text(result),
    )
    ax.axvline(result.horizon, color="k", ls=":", lw=1.2, label=f"horizon {result.horizon:g} s")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set(
        xlabel="convergence time [s]",
        ylabel="fraction of samples converged",
        xlim=(0.0, 1.03 * end),  # room for the mark at a horizon at the end of the run
        ylim=(0.0, 1.04),
        title=f"Convergence time ({result.design.name}, {n} samples)\n" + _probability_text(result),
    )
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    return fig


def _failures(result: RobustnessResult) -> Figure:
    fig = Figure(figsize=(6.5, 5), layout="constrained")
    ax = fig.add_subplot()
    name = result.design.name
    chosen = separating_quantities(result, 2)
    if not chosen:
        ax.text(
            0.5,
            0.5,
            "nothing varies: every uncertain quantity is fixed",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
        ax.set_axis_off()
        ax.set_title(f"Failures ({name}, {result.completed} samples)")
        return fig
    if _separating(result):
        _draw_failures(result, ax, chosen)
    else:
        _draw_colored(result, fig, ax, chosen)
    ax.grid(True, alpha=0.3)
    return fig


def _columns(result: RobustnessResult, chosen: list[str]) -> list[np.ndarray]:
    return [result.values[:, result.names.index(n)] for n in chosen]


def _diverged_marks(ax: Any, x: np.ndarray, diverged: np.ndarray) -> None:
    """Diverged samples of a 1-D plot (no max error): marks along the top of the axes."""
    if diverged.any():
        ax.scatter(
            x[diverged],
            np.full(int(diverged.sum()), 0.96),
            marker="X",
            s=60,
            color="darkviolet",
            transform=ax.get_xaxis_transform(),
            zorder=4,
            label=f"diverged ({int(diverged.sum())}, max error undefined)",
        )


def _draw_failures(result: RobustnessResult, ax: Any, chosen: list[str]) -> None:
    """Failed and converged samples over the best separating quantities."""
    scores = separation_scores(result)
    diverged = result.diverged
    ok = result.converged
    late = ~ok & ~diverged  # not converged by the horizon, not diverged
    columns = _columns(result, chosen)
    if len(chosen) >= 2:
        x, y = columns[0], columns[1]
        ax.set_ylabel(f"{chosen[1]} (|AUC - 0.5| = {scores[chosen[1]]:.2f})")
    else:
        x = columns[0]
        scale, unit, _ = _error_label(result)
        y = result.metrics["max_error"] * scale
        ax.set_ylabel("max error" + (f" [{unit}]" if unit else ""))
        if np.all(y[np.isfinite(y)] > 0):
            ax.set_yscale("log")
    ax.set_xlabel(f"{chosen[0]} (|AUC - 0.5| = {scores[chosen[0]]:.2f})")
    ax.scatter(
        x[ok], y[ok], s=12, color="0.6", alpha=0.5, lw=0, label=f"converged ({int(ok.sum())})"
    )
    ax.scatter(
        x[late],
        y[late],
        s=60,
        marker="x",
        color="red",
        lw=2,
        zorder=3,
        label=f"not converged by {result.horizon:g} s ({int(late.sum())})",
    )
    if len(chosen) >= 2:
        _scatter_diverged(ax, x, y, diverged)
    else:
        _diverged_marks(ax, x, diverged)
    which = (
        "two quantities that best separate" if len(chosen) >= 2 else "quantity that best separates"
    )
    ax.set_title(
        f"Failures ({result.design.name}): {result.failures} of {result.completed} samples"
        f" failed, {int(diverged.sum())} diverged\nover the {which} failed from converged"
    )
    ax.legend(loc="best", fontsize=8)


def _scatter_diverged(ax: Any, x: np.ndarray, y: np.ndarray, diverged: np.ndarray) -> None:
    """The diverged samples of a two-quantity scatter: large violet crosses."""
    ax.scatter(
        x[diverged],
        y[diverged],
        s=70,
        marker="X",
        color="darkviolet",
        zorder=4,
        label=f"diverged ({int(diverged.sum())})",
    )


def _draw_colored(result: RobustnessResult, fig: Figure, ax: Any, chosen: list[str]) -> None:
    """No failures (or no converged sample): the samples colored by their max error."""
    scale, unit, _ = _error_label(result)
    error = result.metrics["max_error"] * scale
    known = np.isfinite(error)
    columns = _columns(result, chosen)
    scores = separation_scores(result)
    ax.set_xlabel(f"{chosen[0]} (|rho| = {scores[chosen[0]]:.2f} with max error)")
    unit_text = f" [{unit}]" if unit else ""
    if result.failures == 0:
        state = f"no failures: all {result.completed} samples converged by {result.horizon:g} s"
    else:
        state = f"all {result.completed} samples failed, {int(result.diverged.sum())} diverged"
    if len(chosen) >= 2:
        x, y = columns
        ax.set_ylabel(f"{chosen[1]} (|rho| = {scores[chosen[1]]:.2f} with max error)")
        if known.any():
            values = error[known]
            norm: Normalize = (
                LogNorm(values.min(), values.max())
                if values.min() > 0 and values.max() > values.min()
                else Normalize(values.min(), values.max())
            )
            points = ax.scatter(x[known], y[known], c=values, norm=norm, cmap="viridis", s=18)
            fig.colorbar(points, ax=ax, label=f"max error{unit_text}")
        gone = ~known
        if gone.any():
            _scatter_diverged(ax, x, y, gone)
            ax.legend(loc="best", fontsize=8)
    else:
        x = columns[0]
        ax.scatter(x[known], error[known], s=14, color="C0")
        ax.set_ylabel(f"max error{unit_text}")
        if known.any() and np.all(error[known] > 0):
            ax.set_yscale("log")
        _diverged_marks(ax, x, ~known)
        if (~known).any():
            ax.legend(loc="best", fontsize=8)
    ax.set_title(f"Max error ({result.design.name}): {state}")


def plot_robustness(result: RobustnessResult, which: str = "all") -> dict[str, Figure]:
    """The figures of a robustness study: envelope, convergence CDF and failures.

    Parameters
    ----------
    result
        A robustness study (`smc_design.studies.robustness.robustness`).
    which
        One of `ROBUSTNESS_FIGURES`, or ``"all"``.

    Returns
    -------
    dict
        Figure name -> ``matplotlib.figure.Figure`` (save one with
        `smc_design.figures.trajectories.save_figure`).

    Examples
    --------
    >>> from smc_design.studies.robustness import robustness
    >>> figures = plot_robustness(robustness("paper_nsmc", samples=8, compiled=False))
    >>> list(figures)
    ['envelope', 'convergence_cdf', 'failures']
    """
    if which != "all" and which not in ROBUSTNESS_FIGURES:
        raise ValueError(f"unknown figure {which!r} (one of: all, {', '.join(ROBUSTNESS_FIGURES)})")
    builders = {
        "envelope": _envelope,
        "convergence_cdf": _convergence_cdf,
        "failures": _failures,
    }
    names = ROBUSTNESS_FIGURES if which == "all" else (which,)
    return {name: builders[name](result) for name in names}
