"""Figures of a robustness study: they exist, render, show the data and choose the quantities
that separate failures."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matplotlib.figure import Figure

from smc_design.figures.robustness import (
    ROBUSTNESS_FIGURES,
    plot_robustness,
    separating_quantities,
    separation_scores,
)
from smc_design.figures.trajectories import save_figure
from smc_design.studies.robustness import RobustnessResult, robustness


@pytest.fixture(scope="module")
def result() -> RobustnessResult:
    # seed 2: 2 of 120 samples fail, one of them diverged (both kinds of failure are drawn)
    return robustness("paper_nsmc", samples=120, seed=2)


def varying(result: RobustnessResult) -> list[str]:
    return [n for k, n in enumerate(result.names) if np.ptp(result.values[:, k]) > 0]


def all_converged(result: RobustnessResult, error: np.ndarray | None = None) -> RobustnessResult:
    """The study with every sample converged at half the horizon (finite max errors)."""
    n = result.completed
    metrics = dict(result.metrics)
    metrics["convergence_time"] = np.full(n, result.horizon / 2)
    metrics["max_error"] = (
        np.nan_to_num(result.metrics["max_error"], nan=0.01) if error is None else error
    )
    return dataclasses.replace(result, metrics=metrics, bad_time=np.full(n, np.inf))


def line(ax, label: str):
    return next(li for li in ax.get_lines() if li.get_label() == label)


def test_the_study_has_both_kinds_of_failure(result: RobustnessResult) -> None:
    late = ~result.converged & ~result.diverged
    assert result.diverged.any() and late.any() and result.converged.any()


def test_all_figures_render_to_png(result: RobustnessResult, tmp_path) -> None:
    figures = plot_robustness(result)
    assert tuple(figures) == ROBUSTNESS_FIGURES
    for name, figure in figures.items():
        assert isinstance(figure, Figure)
        path = save_figure(figure, tmp_path / f"{name}.png")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 1000


def test_one_figure_and_an_unknown_name(result: RobustnessResult) -> None:
    assert list(plot_robustness(result, "failures")) == ["failures"]
    with pytest.raises(ValueError, match="unknown figure"):
        plot_robustness(result, "nope")


def test_envelope_median_is_the_median_of_the_kept_samples(result: RobustnessResult) -> None:
    ax = plot_robustness(result, "envelope")["envelope"].axes[0]
    scale, _ = result.design.tracking.display
    kept = result.envelope[~result.diverged] * scale
    median = line(ax, "median")
    assert np.allclose(median.get_xdata(), result.time)
    for j in (0, len(result.time) // 3, len(result.time) - 1):
        assert median.get_ydata()[j] == pytest.approx(np.median(kept[:, j]), rel=1e-12)
    largest = line(ax, "max over samples").get_ydata()
    assert largest[5] == pytest.approx(kept[:, 5].max(), rel=1e-12)
    assert ax.get_yscale() == "log"
    title = ax.get_title()
    assert f"{kept.shape[0]} samples" in title and "1 diverged left out" in title
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    tolerance = result.design.tracking.tolerance * scale
    assert "2.5-97.5 % of samples" in labels and f"tolerance {tolerance:g} mm" in labels
    assert line(ax, f"tolerance {tolerance:g} mm").get_ydata()[0] == pytest.approx(tolerance)


def test_envelope_with_zero_errors_and_no_divergence(result: RobustnessResult) -> None:
    envelope = np.nan_to_num(result.envelope, nan=0.0)
    envelope[:, -10:] = 0.0  # exact zeros on a log axis: clipped, no warning
    clean = dataclasses.replace(
        result, envelope=envelope, bad_time=np.full(result.completed, np.inf)
    )
    ax = plot_robustness(clean, "envelope")["envelope"].axes[0]
    assert np.all(line(ax, "median").get_ydata() > 0)
    assert "diverged" not in ax.get_title()


def test_convergence_cdf_plateaus_below_one(result: RobustnessResult) -> None:
    ax = plot_robustness(result, "convergence_cdf")["convergence_cdf"].axes[0]
    cdf = ax.get_lines()[0].get_ydata()
    settle = result.metrics["convergence_time"]
    finite = np.isfinite(settle) & ~result.diverged
    assert cdf[0] == 0.0 and np.all(np.diff(cdf) >= 0)
    assert cdf[-1] == pytest.approx(finite.sum() / result.completed) and cdf[-1] < 1
    estimate, low, high = result.probability()
    steps = ax.get_lines()[0].get_xdata()
    at_horizon = cdf[np.searchsorted(steps, result.horizon + 1e-12) - 1]
    assert at_horizon == pytest.approx(estimate)  # the CDF at the horizon is P(converged)
    title = ax.get_title()
    assert f"{estimate:.3f}" in title and f"[{low:.3f}, {high:.3f}]" in title
    assert "95% Clopper-Pearson" in title


def test_a_planted_separating_quantity_is_chosen_first(result: RobustnessResult) -> None:
    k = result.names.index("plant.k_omega")
    values = result.values.copy()
    fails = values[:, k] > np.quantile(values[:, k], 0.8)
    metrics = dict(result.metrics)
    metrics["convergence_time"] = np.where(fails, np.nan, result.horizon / 2)
    planted = dataclasses.replace(
        result, values=values, metrics=metrics, bad_time=np.full(result.completed, np.inf)
    )
    assert planted.failures == fails.sum()
    chosen = separating_quantities(planted)
    assert chosen[0] == "plant.k_omega" and len(chosen) == 2
    assert separation_scores(planted)["plant.k_omega"] == pytest.approx(0.5)
    assert not any(n.startswith("noise.") for n in separation_scores(planted))  # fixed ones
    assert separating_quantities(planted, count=10) == sorted(
        varying(planted), key=lambda n: -separation_scores(planted)[n]
    )
    ax = plot_robustness(planted, "failures")["failures"].axes[0]
    assert ax.get_xlabel().startswith("plant.k_omega")


def test_no_failures_colors_by_max_error(result: RobustnessResult) -> None:
    x = result.values[:, result.names.index("initial.x")]
    calm = all_converged(result, error=0.001 + 0.01 * x**3)
    assert calm.failures == 0
    assert separating_quantities(calm)[0] == "initial.x"
    figure = plot_robustness(calm, "failures")["failures"]
    assert "no failures" in figure.axes[0].get_title()
    assert len(figure.axes) == 2  # the colorbar
    assert figure.axes[0].get_xlabel().startswith("initial.x")


def test_one_varying_quantity_is_a_one_d_plot(result: RobustnessResult, tmp_path) -> None:
    values = result.values.copy()
    values[:, 1:] = values[0, 1:]  # only initial.x varies
    single = dataclasses.replace(result, values=values)
    assert separating_quantities(single) == ["initial.x"]
    figure = plot_robustness(single, "failures")["failures"]
    ax = figure.axes[0]
    assert ax.get_xlabel().startswith("initial.x") and ax.get_ylabel().startswith("max error")
    save_figure(figure, tmp_path / "single.png")
    calm = dataclasses.replace(all_converged(result), values=values)
    save_figure(plot_robustness(calm, "failures")["failures"], tmp_path / "calm.png")


def test_nothing_varies_is_said(result: RobustnessResult, tmp_path) -> None:
    fixed = dataclasses.replace(result, values=np.tile(result.values[0], (result.completed, 1)))
    assert separating_quantities(fixed) == []
    figure = plot_robustness(fixed, "failures")["failures"]
    texts = [t.get_text() for t in figure.axes[0].texts]
    assert any("nothing varies" in t for t in texts)
    save_figure(figure, tmp_path / "fixed.png")


def test_all_failed_and_all_diverged_still_draw(result: RobustnessResult, tmp_path) -> None:
    n = result.completed
    metrics = {name: np.full(n, np.nan) for name in result.metrics}
    wrecked = dataclasses.replace(
        result,
        metrics=metrics,
        bad_time=np.full(n, 0.1),
        envelope=np.full_like(result.envelope, np.nan),
    )
    assert wrecked.failures == n
    for name, figure in plot_robustness(wrecked).items():
        save_figure(figure, tmp_path / f"{name}.png")
    assert (
        "all 120 samples failed"
        in plot_robustness(wrecked, "failures")["failures"].axes[0].get_title()
    )


def test_negative_count_is_refused(result: RobustnessResult) -> None:
    with pytest.raises(ValueError, match="count"):
        separating_quantities(result, count=-1)
