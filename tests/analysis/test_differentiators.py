"""Levant's differentiator: its errors against the sample time and the noise amplitude.

Sampled at T without noise |z_i - f^(i)| = O(L T^(n+1-i)); with noise of amplitude eps
O(L^(i/(n+1)) eps^((n+1-i)/(n+1))). The Taylor update of Livne and Levant (2014) keeps the
orders, explicit Euler does not (its z_1 .. z_(n-1) are O(T)).
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

import smc_design
from analysis import differentiators
from analysis.differentiators import (
    closed_loop_accuracy,
    default_noise,
    differentiator_accuracy,
    levant_observers,
    signal_derivative,
)
from smc_design.cli import main
from smc_design.estimation import LEVANT_LAMBDAS

# a shorter run and a coarser noisy sweep than the defaults: the same verdicts in ~1.5 s
QUICK = {"duration": 30.0, "noise_period": 2e-4}


@pytest.fixture(scope="module")
def second_order():
    return differentiator_accuracy(2, **QUICK)


def _theory_t(n):
    return [n + 1 - i for i in range(n + 1)]


def _theory_eps(n):
    return [(n + 1 - i) / (n + 1) for i in range(n + 1)]


def test_the_taylor_update_meets_the_orders_of_the_theory(second_order):
    taylor = second_order.sampled["taylor"]
    assert taylor.theory == _theory_t(2)
    assert taylor.slopes == pytest.approx(_theory_t(2), abs=0.25)
    noisy = second_order.noisy["taylor"]
    assert noisy.theory == pytest.approx(_theory_eps(2))
    assert noisy.slopes == pytest.approx(_theory_eps(2), abs=0.25)
    assert taylor.meets_theory() and noisy.meets_theory()


def test_the_euler_update_falls_short_on_the_middle_derivative(second_order):
    """Without the T^2/2 z_2 term in z_0's update, z_1 absorbs it: an O(T) bias."""
    euler = second_order.sampled["euler"]
    assert euler.short_of_theory() == [1]
    assert euler.slopes[1] == pytest.approx(1.0, abs=0.25)
    assert euler.slopes[0] == pytest.approx(3.0, abs=0.25)  # z_0 and z_2 keep theirs
    assert euler.slopes[2] == pytest.approx(1.0, abs=0.25)
    # at every T its z_1 is worse than the Taylor update's
    assert all(e[1] > t[1] for e, t in zip(euler.errors, second_order.sampled["taylor"].errors))


def test_the_constants_and_the_json(second_order):
    mu = second_order.mu
    assert mu["sampled"] == second_order.sampled["taylor"].mu
    assert all(0.5 < m < 20 for m in mu["sampled"] + mu["noisy"])
    # mu is the largest error over the theory's scale
    taylor = second_order.sampled["taylor"]
    assert mu["sampled"][0] == pytest.approx(
        max(row[0] / period**3 for row, period in zip(taylor.errors, taylor.values))
    )
    payload = json.loads(json.dumps(second_order.to_dict(), allow_nan=False))
    assert payload["order"] == 2 and payload["L"] == 1.0
    assert payload["lambdas"] == [1.1, 1.5, 2.0]
    assert payload["sampled"]["euler"]["short_of_theory"] == [1]
    assert payload["noisy"]["taylor"]["short_of_theory"] == []
    assert payload["closed_loop"] is None
    table = second_order.table()
    assert "taylor z2" in table and "euler z0" in table
    assert "euler falls short of the sampled orders on z1" in table


def test_the_figure(second_order):
    figure = second_order.plot()
    assert len([ax for ax in figure.axes if ax.axison]) == 6  # z_0..z_2 against T and eps
    assert figure.axes[0].get_xscale() == "log"


def test_the_errors_scale_with_l():
    """The differentiator is homogeneous: z/L is the L = 1 differentiator on f/L."""
    options = {"periods": (0.004, 0.008), "noise": (1e-5, 1e-4), "duration": 15.0}
    one = differentiator_accuracy(2, 1.0, **options, noise_period=1e-3)
    hundred = differentiator_accuracy(
        2, 100.0, **{**options, "noise": (1e-3, 1e-2)}, noise_period=1e-3
    )
    for sweep in ("sampled", "noisy"):
        for name in ("taylor", "euler"):
            a = np.array(getattr(one, sweep)[name].errors)
            b = np.array(getattr(hundred, sweep)[name].errors)
            assert b == pytest.approx(100 * a, rel=1e-6)
            assert getattr(hundred, sweep)[name].mu == pytest.approx(
                getattr(one, sweep)[name].mu, rel=1e-6
            )


def test_the_test_signal_meets_its_bound():
    t = np.linspace(0, 20, 20001)
    for n in (1, 2, 5):
        assert np.max(np.abs(signal_derivative(t, n + 1, n, 3.0))) <= 3.0
        # the derivatives are the derivatives (a finite difference of the one below)
        step = t[1] - t[0]
        below, above = signal_derivative(t, n, n, 3.0), signal_derivative(t, n + 1, n, 3.0)
        assert np.gradient(below, step)[1:-1] == pytest.approx(above[1:-1], abs=1e-5)


def test_the_default_noise_is_a_noise_scale_of_a_hundredth_to_a_tenth():
    assert default_noise(2, 1.0) == pytest.approx((1e-6, 1e-5, 1e-4, 1e-3))
    assert default_noise(1, 4.0) == pytest.approx(
        4 * np.array((1e-4, 10**-3.333, 10**-2.667, 1e-2)), rel=1e-3
    )


@pytest.mark.slow
def test_the_defaults_meet_the_theory_at_order_2():
    """The run `bounds --differentiator` makes (about 6 s): the accuracy table of a
    second-order differentiator, its Taylor slopes within 0.25 of the theory."""
    result = differentiator_accuracy(2)
    assert result.sampled["taylor"].slopes == pytest.approx(_theory_t(2), abs=0.25)
    assert result.noisy["taylor"].slopes == pytest.approx(_theory_eps(2), abs=0.25)
    assert result.sampled["euler"].short_of_theory() == [1]


@pytest.mark.slow
@pytest.mark.parametrize("order", [1, 3, 4, 5])
def test_the_taylor_update_meets_the_orders_at_every_order(order):
    result = differentiator_accuracy(order)
    assert result.sampled["taylor"].slopes == pytest.approx(_theory_t(order), abs=0.25)
    assert result.noisy["taylor"].slopes == pytest.approx(_theory_eps(order), abs=0.25)
    # Euler is the Taylor update at n = 1; above, z_1 .. z_(n-1) are only O(T)
    expected = list(range(1, order))
    assert result.sampled["euler"].short_of_theory() == expected


def test_the_closed_loop_estimate_has_the_order_of_z1():
    row = closed_loop_accuracy("pendulum_levant")
    assert row.periods == pytest.approx((0.00025, 0.0005, 0.001, 0.002))
    (estimate,) = row.estimates
    assert (estimate.name, estimate.state, estimate.index, estimate.theory) == (
        "e2",
        "diff_z1",
        1,
        2.0,
    )
    assert estimate.slope == pytest.approx(2.0, abs=0.25)
    assert estimate.max_errors == sorted(estimate.max_errors)
    assert "e2 (diff_z1)" in row.table()


def test_a_designs_levant_observers():
    (observer,) = levant_observers("pendulum_levant")
    assert (observer.name, observer.order, observer.big_l) == ("diff", 2, 100.0)
    assert observer.lambdas == LEVANT_LAMBDAS[:3]
    assert observer.estimates == {"e1": ("diff_z0", 0), "e2": ("diff_z1", 1)}
    with pytest.raises(smc_design.DesignError, match=r'^observers: paper_nsmc has no .* "levant"'):
        levant_observers("paper_nsmc")


@pytest.mark.parametrize(
    ("arguments", "field", "words"),
    [
        ({"order": 0}, "order", "must be one of 1, 2, 3, 4, 5"),
        ({"order": 9}, "order", "got 9"),
        ({"order": True}, "order", "got True"),
        ({"L": 0.0}, "L", "must be a finite number > 0"),
        ({"L": -1.0}, "L", "got -1.0"),
        ({"L": float("nan")}, "L", "> 0"),
        ({"periods": []}, "periods", "at least two distinct sample periods > 0"),
        ({"periods": [0.001, 0.001]}, "periods", "at least two distinct"),
        ({"periods": [0.001, -0.002]}, "periods", "> 0"),
        ({"periods": [0.001, 20.0]}, "periods", "fewer than 10 samples"),
        ({"noise": []}, "noise", "at least two distinct noise amplitudes"),
        ({"discretizations": ["rk4"]}, "discretizations", "expected some of taylor, euler"),
        ({"discretizations": []}, "discretizations", "got none"),
        ({"lambdas": [1.1, 1.5]}, "lambdas", "expected lambda_0 .. lambda_2 (3 values)"),
        ({"transient": 60.0}, "transient", "< duration"),
        ({"duration": 0.0}, "duration", "> 0"),
        ({"noise_period": 1e-9}, "noise_period", "at most"),
        ({"seed": -1}, "seed", "non-negative integer"),
    ],
)
def test_bad_arguments_are_one_line_errors_naming_them(arguments, field, words):
    with pytest.raises(smc_design.DesignError) as caught:
        differentiator_accuracy(**arguments)
    message = str(caught.value)
    assert message.startswith(f"{field}: ") and words in message
    assert "\n" not in message


def test_bounds_differentiator_prints_and_writes(tmp_path, capsys, monkeypatch):
    """The CLI's path with a shorter run (the full one is the slow test below)."""
    quick = functools.partial(
        differentiators.design_differentiator_accuracy,
        periods=(0.002, 0.004, 0.008),
        noise=(1e-3, 1e-2, 1e-1),
        duration=20.0,
        noise_period=1e-3,
    )
    monkeypatch.setattr(differentiators, "design_differentiator_accuracy", quick)
    out = tmp_path / "out"
    assert main(["bounds", "pendulum_levant", "--differentiator", "--out", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    (entry,) = payload["differentiators"]
    assert entry["observer"] == "diff" and entry["L"] == 100.0
    assert entry["sampled"]["taylor"]["slopes"] == pytest.approx([3, 2, 1], abs=0.25)
    assert entry["sampled"]["euler"]["short_of_theory"] == [1]
    assert entry["closed_loop"]["estimates"][0]["slope"] == pytest.approx(2.0, abs=0.25)
    assert payload["files"] == [str(out / "bounds.png"), str(out / "differentiator_diff.png")]
    assert (out / "differentiator_diff.png").stat().st_size > 0
    # a user's file of the figure's name is refused before any work, and kept
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "differentiator_diff.png").write_bytes(b"a user's figure")
    assert main(["bounds", "pendulum_levant", "--differentiator", "--out", str(mine)]) == 2
    assert (
        "differentiator_diff.png exists and smc-design did not write it" in capsys.readouterr().err
    )
    assert (mine / "differentiator_diff.png").read_bytes() == b"a user's figure"


def test_the_text_output(capsys, monkeypatch):
    fixed = differentiators.design_differentiator_accuracy(
        "pendulum_levant",
        closed_loop=False,
        periods=(0.004, 0.008),
        noise=(1e-2, 1e-1),
        duration=15.0,
        noise_period=1e-3,
    )
    monkeypatch.setattr(differentiators, "design_differentiator_accuracy", lambda design: fixed)
    assert main(["bounds", "pendulum_levant", "--differentiator"]) == 0
    text = capsys.readouterr().out
    assert "design pendulum_levant: reaching times" in text  # the bounds, then the table
    assert "Levant differentiator of order 2 (observer diff of pendulum_levant)" in text
    assert "euler falls short of the sampled orders on z1" in text
    assert "with noise |eta| <= eps at T = 0.001 s" in text


def test_bounds_differentiator_refuses_a_design_without_a_levant_observer(capsys):
    assert main(["bounds", "paper_nsmc", "--differentiator", "--json"]) == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out)["error"]["exit"] == 2  # --json: the error is stdout's object
    assert captured.err.startswith("smc-design: error: observers: paper_nsmc has no [[observers]]")
    assert captured.err.count("\n") == 1


def test_bounds_without_the_option_has_no_differentiators_key(capsys):
    assert main(["bounds", "pendulum_levant", "--json"]) == 0
    assert "differentiators" not in json.loads(capsys.readouterr().out)


@pytest.mark.slow
def test_bounds_differentiator_at_its_defaults(capsys):
    assert main(["bounds", "pendulum_levant", "--differentiator", "--json"]) == 0
    (entry,) = json.loads(capsys.readouterr().out)["differentiators"]
    assert entry["periods"] == [0.001, 0.002, 0.004, 0.008, 0.016]
    assert entry["noise"] == pytest.approx([1e-4, 1e-3, 1e-2, 1e-1])  # L = 100
    assert entry["sampled"]["taylor"]["short_of_theory"] == []
    assert entry["noisy"]["taylor"]["short_of_theory"] == []
    assert entry["sampled"]["euler"]["short_of_theory"] == [1]


def test_a_closed_loop_period_the_scenario_refuses_is_named():
    with pytest.raises(smc_design.DesignError) as caught:
        closed_loop_accuracy("pendulum_levant", periods=(10.0, 20.0))
    message = str(caught.value)
    assert message.startswith("closed_loop: pendulum_levant sampled at T = dt = 10 s: scenario.")
    assert "\n" not in message
    with pytest.raises(smc_design.DesignError, match=r"^periods: give at least two distinct"):
        closed_loop_accuracy("pendulum_levant", periods=())


def test_the_documented_constants_are_the_measured_ones(second_order) -> None:
    """smc_design.estimation.LEVANT_ACCURACY (what a simulation's estimation bound uses) is
    what this analysis measures for the second-order differentiator."""
    from smc_design.estimation import LEVANT_ACCURACY

    measured = second_order
    sampled, noisy = LEVANT_ACCURACY[2]
    got_sampled = measured.sampled["taylor"].mu
    got_noisy = measured.noisy["taylor"].mu
    assert np.allclose(got_sampled, sampled, rtol=0.1)
    assert np.allclose(got_noisy, noisy, rtol=0.1)
