"""Reaching-time analysis: the bounds bound, the exact time is exact, the simulation agrees."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import smc_design
from analysis.bounds import SLIDING_MARGIN, compute_bounds
from analysis.reaching_time import (
    exact_by_quadrature,
    exact_reaching_time,
    paper_bounds,
    smoothed_reaching_time,
)
from smc_design.cli import main
from tests import DOUBLE_INTEGRATOR_MODEL, STATELESS_BUILTINS

gains = st.floats(0.5, 50)
low_power = st.floats(0.1, 0.95)
high_power = st.floats(1.05, 4.0)
start = st.one_of(st.floats(1e-3, 50), st.floats(-50, -1e-3))


def integrate_to_zero(a1: float, a2: float, r1: float, r2: float, s0: float) -> float:
    """Reaching time of sdot = R(s) (sign law) by a fine explicit integration.

    Euler, not RK4: near s = 0 the right-hand side is not Lipschitz and RK4's stages straddle
    zero and cancel, so RK4 stalls there. The step is 1e-5 of the bound, and small enough for
    the stiff |s|^r2 term; the zero crossing is interpolated.
    """

    def rate(s: float) -> float:
        m = abs(s)
        return -math.copysign(a1 * m**r1 + a2 * m**r2, s)

    ceiling = paper_bounds(a1, a2, r1, r2, s0)["t_bound"] * 1e-5
    t, s = 0.0, s0
    while True:
        dt = min(ceiling, 0.5 / (a2 * r2 * abs(s) ** (r2 - 1) + 1e-300))
        after = s + dt * rate(s)
        if after == 0 or (after > 0) != (s > 0):
            return t + dt * s / (s - after)
        t, s = t + dt, after


@settings(max_examples=150, deadline=None)
@given(a1=gains, a2=gains, r1=low_power, r2=high_power, s0=start)
def test_exact_time_is_below_the_bound_which_is_below_the_uniform_bound(a1, a2, r1, r2, s0):
    bounds = paper_bounds(a1, a2, r1, r2, s0)
    exact = exact_reaching_time("double_power", {"alpha": [a1, a2], "power": [r1, r2]}, s0).value
    assert exact <= bounds["t_bound"] * (1 + 1e-12)
    assert bounds["t_bound"] <= bounds["t_fixed"] * (1 + 1e-12)
    assert exact == pytest.approx(exact_by_quadrature(a1, a2, r1, r2, s0), rel=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    a1=gains,
    a2=gains,
    r1=st.floats(0.1, 0.9),
    r2=st.floats(1.1, 3.0),
    s0=st.one_of(st.floats(0.05, 20), st.floats(-20, -0.05)),
)
def test_fine_integration_reproduces_the_exact_time(a1, a2, r1, r2, s0):
    exact = exact_reaching_time("double_power", {"alpha": [a1, a2], "power": [r1, r2]}, s0).value
    assert integrate_to_zero(a1, a2, r1, r2, s0) == pytest.approx(exact, rel=5e-3)


@pytest.mark.parametrize(
    ("law", "values", "s0", "expected"),
    [
        ("constant", {"k": [2.0]}, 3.0, 1.5),
        ("exponential", {"k": [2.0], "q": [3.0]}, -1.0, math.log(1 + 3 / 2) / 3),
        ("power_rate", {"k": [2.0], "power": [0.5]}, 4.0, 2.0),
    ],
)
def test_closed_forms_of_the_other_laws(law, values, s0, expected):
    assert exact_reaching_time(law, values, s0).value == pytest.approx(expected, rel=1e-14)


def test_smoothed_time_matches_a_direct_integration():
    def rate(s: float) -> float:
        return -(3 * abs(s) ** 0.5 + 2 * abs(s) ** 2) * math.tanh(25 * s)

    t = smoothed_reaching_time(rate, -2.0, 1e-3).value
    sol = solve_ivp(
        lambda _, s: [rate(s[0])],
        (0, 10),
        [-2.0],
        rtol=1e-11,
        atol=1e-13,
        events=lambda _, s: s[0] + 1e-3,
    )
    assert t == pytest.approx(float(sol.t_events[0][0]), rel=1e-6)
    assert smoothed_reaching_time(rate, 1e-4, 1e-3).value == 0.0


@pytest.fixture(scope="module")
def paper_bounds_results():
    return {name: compute_bounds(name) for name in STATELESS_BUILTINS}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_nsmc", "paper_bsmc", "paper_bsmc_wrapped"])
def test_simulation_enters_the_layer_when_the_smoothed_law_says(paper_bounds_results, name):
    for surface in paper_bounds_results[name].surfaces:
        values = surface.values
        assert None not in values.values()
        assert values["t_exact"] <= values["t_bound"] <= values["t_fixed"]
        assert values["t_sim"] == pytest.approx(values["t_smoothed"], abs=2e-3, rel=1e-2)
        assert surface.reaching_residual < 1e-6


@pytest.mark.parametrize("name", ["paper_nsmc_eq41", "paper_bsmc_eq41"])
def test_printed_laws_are_flagged(paper_bounds_results, name):
    result = paper_bounds_results[name]
    assert max(s.reaching_residual for s in result.surfaces) > 0.1
    assert any("only approximately" in note for note in result.to_dict()["notes"])


def test_nsmc_sliding_phase_explains_the_convergence_time(paper_bounds_results):
    sliding = paper_bounds_results["paper_nsmc"].sliding
    assert sliding.slowest_pole == pytest.approx(-15 * 1**2 / 10, rel=1e-6)  # -k2 w_r^2 / k1
    assert sliding.margin < SLIDING_MARGIN
    assert sliding.predicted_convergence == pytest.approx(
        sliding.simulated_convergence, rel=SLIDING_MARGIN
    )


def test_bsmc_sliding_pole_and_dominant_reaching(paper_bounds_results):
    sliding = paper_bounds_results["paper_bsmc"].sliding
    assert sliding.slowest_pole == pytest.approx(-4.0, rel=1e-6)  # -v_r^2 on x_e = 0
    assert sliding.predicted_convergence is None and "reaching phase" in sliding.note
    assert sliding.simulated_convergence <= sliding.reaching_end


def test_other_laws_report_missing_quantities_with_reasons(tmp_path):
    design = tmp_path / "d.toml"
    design.write_text(
        'name = "expo"\n[model]\nbuiltin = "unicycle"\n[smoothing]\nkind = "tanh"\nepsilon = 20\n'
        '[[surfaces]]\nexpr = "theta_e"\nreaching = { law = "exponential", k = 2, q = 5 }\n'
        '[[surfaces]]\nexpr = "x_e - y_e"\n'
        'reaching = { law = "power_rate", k = 3, power = "1/2" }\n'
        "[scenario]\nduration = 3.0\ndt = 0.001\nrobot_pose = [1, 1, -1]\n"
        "reference_pose = [2, 1, 2]\n"
        'references = { v_r = "2", omega_r = "1" }\n'
    )
    result = compute_bounds(str(design)).to_dict()
    first = result["surfaces"][0]
    assert first["t_bound"] is None and "double power" in first["reasons"]["t_bound"]
    assert first["t_fixed"] is None and first["t_exact"] is not None


def test_cli_bounds_json(capsys, tmp_path):
    assert main(["bounds", "paper_bsmc", "--json", "--out", str(tmp_path)]) == 0
    payload = json.loads(capsys.readouterr().out)
    keys = {"expr", "law", "s0", "t1", "t2", "t_bound", "t_fixed", "t_exact", "t_smoothed", "t_sim"}
    assert all(keys <= set(s) for s in payload["surfaces"])
    assert (tmp_path / "bounds.png").stat().st_size > 1000
    assert main(["bounds", "paper_pid"]) == 2


def test_notes_say_what_the_simulation_adds_and_apply_only_where_they_hold():
    """The ideal sign law: no 'not finite-time' note, no eq. 32 note without the double power
    law; the disturbance t_sim is measured with is named; a null t_sim is explained."""
    document = {
        "name": "integrator",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "surfaces": [{"expr": "2*e1 + e2", "reaching": {"law": "exponential", "k": 2, "q": 3}}],
        "scenario": {"duration": 3.0, "dt": 0.001, "initial_state": [1.0, 0.0]},
    }
    plain = compute_bounds(smc_design.load_design(document)).to_dict()
    assert plain["surfaces"][0]["t_exact"] is not None
    assert not any("finite-time" in n or "eq. 32" in n for n in plain["notes"])
    assert not any("measured with" in n for n in plain["notes"])
    document["scenario"] = {
        **document["scenario"],
        "disturbance": {"u": "3*sin(40*t)"},  # beyond k = 2: |s| cannot stay in the layer
        "sample_time": 0.002,
    }
    disturbed = compute_bounds(smc_design.load_design(document)).to_dict()
    assert any(
        n.startswith("t_sim is measured with a disturbance on u and a sample time of 0.002 s")
        for n in disturbed["notes"]
    )
    assert disturbed["surfaces"][0]["t_sim"] is None
    assert any(n.startswith("t_sim of s1 is null") for n in disturbed["notes"])


@pytest.mark.parametrize(
    ("surface", "words", "start"),
    [
        # on s = 0, e1' = -2 |e1|^(5/3) sgn e1: it converges, slower than any exponential;
        # the zero pole was read as "not asymptotically stable"
        ("e2 + 2*sig(e1, 5/3)", "has a pole at 0: it does not tell whether", [0.5, 0.0]),
        ("e2 - e1", "unstable at the origin", [0.01, 0.0]),  # e1' = e1 on s = 0
    ],
)
def test_the_sliding_phase_tells_an_inconclusive_linearization_from_an_unstable_one(
    surface, words, start
):
    design = smc_design.load_design(
        {
            "name": "sliding",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "smoothing": {"kind": "sat", "epsilon": 0.05},
            "surfaces": [{"expr": surface, "reaching": {"law": "exponential", "k": 2, "q": 5}}],
            "scenario": {"duration": 2.0, "dt": 0.001, "initial_state": start},
        }
    )
    note = compute_bounds(design).sliding.note
    assert words in note
    assert "not asymptotically stable" not in note
