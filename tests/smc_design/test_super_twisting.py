"""Super-twisting laws: derived with their integral state, bounded, simulated, exported."""

from __future__ import annotations

import json
import math
import shutil
import warnings

import numpy as np
import pytest

import smc_design
from analysis.bounds import compute_bounds
from analysis.paper import DISTURBANCE
from analysis.reaching_time import (
    super_twisting_lyapunov_bound,
    super_twisting_optimized_bound,
    super_twisting_reaching_time,
)
from smc_design.cli import main
from smc_design.schema.design import GainConditionWarning
from tests import DOUBLE_INTEGRATOR_MODEL

PENDULUM_STA = {
    "name": "pendulum_sta",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "dynamics": ["e2", "-9.81/0.5*sin(e1) + u"],
    },
    "parameters": {"c": 3.0, "k1": 8.0, "k2": 30.0},
    "surfaces": [
        {"expr": "e2 + c*e1", "reaching": {"law": "super_twisting", "k1": "k1", "k2": "k2"}}
    ],
    "scenario": {
        "duration": 4.0,
        "dt": 0.001,
        "initial_state": [1.0, 0.0],
        "disturbance": {"u": "2*sin(2*t)"},
    },
}


def sta(**changes: object) -> smc_design.Design:
    return smc_design.load_design({**PENDULUM_STA, **changes})


def surface(law: str, **keys: object) -> list[dict]:
    return [{"expr": "e2 + c*e1", "reaching": {"law": law, **keys}}]


def test_the_law_carries_its_integral_state(capsys):
    law = sta().derive()
    assert list(law.controller_states) == ["z1"]
    assert str(law.controller_states["z1"]) == "-k2*sign(c*e1 + e2)"
    assert "z1" in str(law.inputs["u"]) and "sqrt(Abs(" in str(law.inputs["u"])
    assert law.verification.max_relative_error < 1e-12
    assert main(["derive", "paper_nsmc_sta", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload["controller_states"]) == {"z1", "z2"}


def test_super_twisting_rejects_a_disturbance_that_first_order_smc_cannot():
    """The pendulum under d = 2 sin 2t: s is held at O(dt^2), with a continuous command."""
    result = smc_design.simulate(sta())
    late = result.t >= 2.0
    assert np.abs(result.surfaces[late]).max() < 1e-4
    # the integral state has learned the disturbance: z1 = -d(t) on s = 0
    assert np.abs(result.controller_states[late, 0] + 2 * np.sin(2 * result.t[late])).max() < 0.05
    first_order = sta(
        surfaces=surface("constant", k=3),
        smoothing={"kind": "tanh", "epsilon": 50},
    )
    floor = np.abs(smc_design.simulate(first_order).surfaces[late]).max()
    assert floor > 100 * np.abs(result.surfaces[late]).max()


def test_paper_nsmc_sta_beats_paper_nsmc_on_steady_error_under_d1_d2():
    metrics = {}
    for name in ("paper_nsmc", "paper_nsmc_sta"):
        design = smc_design.load_design(name)
        table = {**design.document["scenario"], "disturbance": DISTURBANCE}
        scenario = smc_design.parse_scenario(table, design.model)
        metrics[name] = smc_design.simulate(design, scenario).metrics
    assert metrics["paper_nsmc_sta"]["max_error"] < metrics["paper_nsmc"]["max_error"] / 20
    assert metrics["paper_nsmc_sta"]["chattering"] < metrics["paper_nsmc"]["chattering"]


def test_the_exact_reaching_time_is_additive_along_a_direct_simulation():
    """T(s0) = t + T(s(t), z(t)) along a fine RK4 run of the scalar loop."""

    def rates(s: float, z: float, k1: float, k2: float) -> tuple[float, float]:
        sign = math.copysign(1.0, s) if s else 0.0
        return -k1 * math.sqrt(abs(s)) * sign + z, -k2 * sign

    for k1, k2, s0 in ((6.0, 10.0, 2.0), (15.0, 10.0, -10.0)):
        s, z, dt = s0, 0.0, 1e-5
        for _ in range(10_000):  # 0.1 s
            a = rates(s, z, k1, k2)
            b = rates(s + dt / 2 * a[0], z + dt / 2 * a[1], k1, k2)
            c = rates(s + dt / 2 * b[0], z + dt / 2 * b[1], k1, k2)
            d = rates(s + dt * c[0], z + dt * c[1], k1, k2)
            s += dt / 6 * (a[0] + 2 * b[0] + 2 * c[0] + d[0])
            z += dt / 6 * (a[1] + 2 * b[1] + 2 * c[1] + d[1])
        whole = super_twisting_reaching_time(k1, k2, s0)
        assert 0.1 + super_twisting_reaching_time(k1, k2, s, z) == pytest.approx(whole, rel=1e-8)


@pytest.mark.parametrize(("k1", "k2", "s0"), [(15, 10, -10), (6, 10, 2), (2, 1, 0.3)])
def test_the_lyapunov_estimates_bound_the_exact_time(k1, k2, s0):
    exact = super_twisting_reaching_time(k1, k2, s0)
    optimized = super_twisting_optimized_bound(k1, k2, s0)
    moreno_osorio = super_twisting_lyapunov_bound(k1, k2, s0)
    assert exact < optimized <= moreno_osorio


def test_bounds_show_the_estimates_against_the_simulated_reaching():
    bounds = compute_bounds(sta(scenario={**PENDULUM_STA["scenario"], "disturbance": {}}))
    values = bounds.surfaces[0].values
    assert values["t_exact"] <= values["t_bound_optimized"] <= values["t_bound"]
    assert values["t_fixed"] is None and "no uniform bound" in bounds.surfaces[0].reasons["t_fixed"]
    # the plant's s obeys the ideal law exactly: the simulated entry into |s| <= delta comes
    # just before the exact time to s = 0
    assert values["t_sim"] == pytest.approx(values["t_exact"], abs=0.02)
    assert values["t_sim"] <= values["t_exact"]
    assert any("Moreno and Osorio" in note for note in bounds.to_dict()["notes"])
    assert not any("eq. 32" in note for note in bounds.to_dict()["notes"])


def test_a_perturbation_bound_the_gains_cannot_meet_is_a_warning_naming_the_condition():
    with pytest.warns(GainConditionWarning) as record:
        sta(surfaces=surface("super_twisting", k1=8, k2=3, L=4))
    messages = [str(w.message) for w in record]
    assert messages[0] == "surfaces[0].reaching: the gains do not meet k2 > L (3 > 4)"
    assert messages[1].startswith(
        "surfaces[0].reaching: the gains do not meet a quadratic Lyapunov certificate against L"
        " (V = zeta'P zeta, S-procedure: best rate found -"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sta(surfaces=surface("super_twisting", k1="k1", k2="k2", L=4))  # certified


def scaled_loop(c: float) -> smc_design.Design:
    """The same loop with s in a unit c times smaller: surface x c, k1 x c^(1/2), k2 and L x c
    (the loop of the issue: k1 = 8, k2 = 50 in metres)."""
    return smc_design.load_design(
        {
            "name": "scaled",
            "model": DOUBLE_INTEGRATOR_MODEL,
            "parameters": {"c": c},
            "surfaces": [
                {
                    "expr": "c*(e2 + 10*e1)",
                    "reaching": {
                        "law": "super_twisting",
                        "k1": 8 * math.sqrt(c),
                        "k2": 50 * c,
                        "L": 30 * c,
                    },
                }
            ],
            "scenario": {
                "duration": 0.5,
                "dt": 1e-4,
                "initial_state": [0.004, 0.0],
                "disturbance": {"u": "3*sin(10*t)"},
            },
        }
    )


def test_gain_verdict_and_bounds_do_not_depend_on_the_unit_of_s():
    """Scaling s by 10^k (k1 by 10^(k/2), k2 and L by 10^k) simulates the same loop: the gain
    conditions, every bound and the simulated reaching time must not move."""
    reference = None
    for power in (-3, 0, 3, 6):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            design = scaled_loop(10.0**power)
        verdict = sorted(str(w.message) for w in caught if w.category is GainConditionWarning)
        values = compute_bounds(design).surfaces[0].values
        keys = ("t_bound", "t_bound_optimized", "t_bound_perturbed", "t_exact", "t_sim")
        figures = [values[k] for k in keys]
        if reference is None:
            reference = (verdict, figures)
            assert verdict == [] and all(v is not None for v in figures)
            continue
        assert verdict == reference[0]
        assert figures == pytest.approx(reference[1], rel=1e-6)


def test_the_coordinate_free_bound_is_the_documented_one():
    """With Moreno and Osorio's P: 0.170 s for k1 = 8, k2 = 50, s0 = 0.04 (exact 0.0646 s) and
    7.88 s for k1 = 15, k2 = 10, s0 = -10 (exact 0.713 s; the README's figure)."""
    assert super_twisting_lyapunov_bound(8, 50, 0.04) == pytest.approx(0.170, abs=5e-4)
    assert super_twisting_lyapunov_bound(15, 10, -10) == pytest.approx(7.88, abs=5e-3)
    assert super_twisting_reaching_time(8, 50, 0.04) == pytest.approx(0.0646, abs=5e-5)
    metres = super_twisting_optimized_bound(8, 50, 0.04, big_l=5.0)
    millimetres = super_twisting_optimized_bound(8 * 1000**0.5, 50e3, 40.0, big_l=5e3)
    assert millimetres == pytest.approx(metres, rel=1e-9)


@pytest.mark.parametrize(
    ("keys", "field"),
    [
        ({"k1": 0, "k2": 1}, "surfaces[0].reaching.k1"),
        ({"k1": 1, "k2": -1}, "surfaces[0].reaching.k2"),
        ({"k1": 1}, "surfaces[0].reaching.k2"),
        ({"k1": 1, "k2": 1, "L": -1}, "surfaces[0].reaching.L"),
        ({"k1": 1, "k2": 1, "k3": 1}, "surfaces[0].reaching.k3"),
    ],
)
def test_bad_super_twisting_gains_name_the_field(keys, field):
    with pytest.raises(smc_design.DesignError) as err:
        sta(surfaces=surface("super_twisting", **keys))
    assert err.value.field == field


def test_the_generalized_law_derives_and_converges():
    design = sta(surfaces=surface("generalized_super_twisting", k1=8, k2=30, k3=2))
    law = design.derive()
    assert list(law.controller_states) == ["z1"]
    rate = str(law.controller_states["z1"])  # -k2 (sgn/2 + 3/2 k3 |s|^(1/2) sgn + k3^2 s)
    assert "- 15*sign(c*e1 + e2)" in rate and "90*sqrt(Abs(c*e1 + e2))" in rate
    assert "120*e2" in rate
    result = smc_design.simulate(design)
    assert np.abs(result.surfaces[result.t >= 2.0]).max() < 1e-4


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("backend", ["native", "casadi"])
def test_the_super_twisting_c_step_equals_the_python_law(real, backend):
    from codegen import verify

    report = verify(smc_design.load_design("paper_nsmc_sta").derive(), real, backend, samples=2000)
    assert report.passed, report.failures


# -- discretization ---------------------------------------------------------------------------

SAMPLED = {
    "name": "sampled_sta",
    "model": DOUBLE_INTEGRATOR_MODEL,
    "surfaces": [{"expr": "10*e1 + e2", "reaching": {"law": "super_twisting", "k1": 6, "k2": 20}}],
    "scenario": {
        "duration": 4.0,
        "dt": 0.001,
        "sample_time": 0.002,
        "initial_state": [0.1, 0.0],
        "disturbance": {"u": "0.8*sin(2*t)"},
    },
}


def sampled(discretization: str, **changes: object) -> smc_design.Design:
    return smc_design.load_design(
        {**SAMPLED, "controller": {"discretization": discretization}, **changes}
    )


def test_the_implicit_update_has_no_numerical_chattering():
    from analysis.sampling import sampled_band

    runs = {d: smc_design.simulate(sampled(d)) for d in ("explicit", "implicit")}
    late = runs["explicit"].t >= 2.0
    steps = {d: np.abs(np.diff(r.inputs[late, 0])).max() for d, r in runs.items()}
    assert steps["implicit"] < steps["explicit"] / 10  # no jump of T k2 per sample
    assert runs["implicit"].metrics["chattering"] < runs["explicit"].metrics["chattering"] / 3
    # the price: the band is O(T) (explicit: O(T^2))
    assert sampled_band(sampled("implicit")).slopes[0] == pytest.approx(1.0, abs=0.1)
    assert sampled_band(sampled("explicit")).slopes[0] == pytest.approx(2.0, abs=0.15)


def test_the_disturbance_estimate_restores_the_second_order_band_without_chattering():
    """The implicit update holds s near T d (band O(T)); with the one-step estimate the band
    is O(T^2) again and the command as smooth as the implicit law's."""
    from analysis.sampling import sampled_band

    band = sampled_band(sampled("implicit_estimate"), compare=True)
    measured = band.measured()
    assert list(measured) == ["explicit", "implicit", "implicit_estimate"]
    slopes = {name: b.slopes[0] for name, b in measured.items()}
    assert slopes["explicit"] == pytest.approx(2.0, abs=0.15)
    assert slopes["implicit"] == pytest.approx(1.0, abs=0.1)
    assert slopes["implicit_estimate"] == pytest.approx(2.0, abs=0.15)
    for k in range(len(band.periods)):
        assert measured["implicit_estimate"].band[k][0] < measured["implicit"].band[k][0] / 50
        assert measured["implicit_estimate"].band[k][0] < measured["explicit"].band[k][0] / 5
    runs = {d: smc_design.simulate(sampled(d)) for d in ("explicit", "implicit_estimate")}
    late = runs["explicit"].t >= 2.0
    steps = {d: np.abs(np.diff(r.inputs[late, 0])).max() for d, r in runs.items()}
    assert steps["implicit_estimate"] < steps["explicit"] / 10
    payload = band.to_dict()
    assert payload["discretization"] == "implicit_estimate"
    assert set(payload["discretizations"]) == set(measured)


def test_the_estimate_does_not_wind_up_while_the_actuator_saturates():
    """The prediction of s applies the [scenario] limits, so a saturated command's deficit
    is not taken for a perturbation: the loop converges as the implicit one does, to an
    O(T^2) band (without the limits in the prediction it diverged: |s| about 40)."""
    scenario = {**SAMPLED["scenario"], "initial_state": [1.0, 0.0], "limits": {"u": [-3, 3]}}
    runs = {
        d: smc_design.simulate(sampled(d, scenario=scenario))
        for d in ("implicit", "implicit_estimate")
    }
    late = runs["implicit"].t >= 3.0
    assert runs["implicit"].metrics["convergence_time"] is not None
    assert runs["implicit_estimate"].metrics["convergence_time"] is not None
    implicit, estimate = (np.abs(runs[d].surfaces[late]).max() for d in runs)
    assert estimate < implicit / 50
    rates = sampled("implicit_estimate", scenario=scenario).derive().controller_states
    assert {"s1_pred", "s1_primed"} <= set(rates)
    assert "Min(3.0" in str(rates["s1_pred"]) or "Max(-3.0" in str(rates["s1_pred"])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("discretization", ["explicit", "implicit", "implicit_estimate"])
def test_the_c_step_equals_the_sampled_simulation_over_a_sequence_of_steps(
    tmp_path, discretization
):
    """Run the generated C step after step on the simulated measurements, from its initial
    state: every command and every state update equals the simulation's."""
    from codegen import generate
    from codegen.verify import _build_library, _Compiled

    design = sampled(discretization)
    result = smc_design.simulate(design)
    package = generate(design.derive(), "double")
    compiled = _Compiled(_build_library(package, tmp_path), package)
    period = design.scenario.sample_time
    hold = round(period / design.scenario.dt)
    state = np.zeros(len(design.derive().controller_states))
    compared = 0
    for k in range(0, result.t.size - 1, hold):
        assert result.controller_states[k] == pytest.approx(state, rel=1e-9, abs=1e-12)
        code, u, state = compiled(result.states[k], np.zeros(0), state, period)
        assert code == 0
        assert u == pytest.approx(result.inputs[k], rel=1e-9, abs=1e-9)
        compared += 1
    assert compared == 2000  # 4 s at 2 ms


@pytest.mark.parametrize(
    ("changes", "field", "message"),
    [
        (
            {"controller": {"discretization": "tustin"}},
            "controller.discretization",
            "unknown discretization 'tustin' .one of: explicit, implicit, implicit_estimate.",
        ),
        (
            {"controller": {"discretization": "implicit_estimate"}, "parameters": {"s1_pred": 1}},
            "controller.discretization",
            "its controller state is named 's1_pred', already declared in parameters",
        ),
        (
            {
                "controller": {"discretization": "implicit_estimate"},
                "smoothing": {"kind": "sat", "epsilon": 0.1},
            },
            "controller.discretization",
            "implicit_estimate discretizes the ideal law: use sign, not sat",
        ),
        (
            {
                "controller": {"discretization": "implicit"},
                "smoothing": {"kind": "tanh", "epsilon": 9},
            },
            "controller.discretization",
            "use sign, not tanh",
        ),
        (
            {
                "controller": {"discretization": "implicit"},
                "surfaces": [{"expr": "10*e1 + e2", "reaching": {"law": "constant", "k": 2}}],
            },
            "surfaces[0].reaching.law",
            "constant has no implicit discretization",
        ),
    ],
)
def test_bad_discretizations_name_the_field(changes, field, message):
    with pytest.raises(smc_design.DesignError, match=message) as err:
        smc_design.load_design({**SAMPLED, **changes})
    assert err.value.field == field


def test_an_implicit_law_needs_a_sample_time_and_the_native_backend():
    from codegen import generate

    continuous = {k: v for k, v in SAMPLED["scenario"].items() if k != "sample_time"}
    design = sampled("implicit", scenario=continuous)
    with pytest.raises(smc_design.DesignError, match=r"^controller\.discretization: .*sample_time"):
        smc_design.simulate(design)
    with pytest.raises(smc_design.DesignError, match=r"^backend: .*native backend only"):
        generate(design.derive(), "double", "casadi")


def test_the_generalized_law_has_an_exact_reaching_time_additive_along_a_run():
    from analysis.reaching_time import generalized_super_twisting_reaching_time as exact

    def rates(s: float, z: float) -> tuple[float, float]:
        sign = math.copysign(1.0, s) if s else 0.0
        phi1 = math.sqrt(abs(s)) * sign + 2 * s
        phi2 = sign / 2 + 3 * math.sqrt(abs(s)) * sign + 4 * s
        return -8 * phi1 + z, -30 * phi2

    s, z, dt = 3.0, 0.0, 1e-5
    for _ in range(10_000):
        a = rates(s, z)
        b = rates(s + dt / 2 * a[0], z + dt / 2 * a[1])
        c = rates(s + dt / 2 * b[0], z + dt / 2 * b[1])
        d = rates(s + dt * c[0], z + dt * c[1])
        s += dt / 6 * (a[0] + 2 * b[0] + 2 * c[0] + d[0])
        z += dt / 6 * (a[1] + 2 * b[1] + 2 * c[1] + d[1])
    assert 0.1 + exact(8, 30, 2, s, z) == pytest.approx(exact(8, 30, 2, 3.0), rel=1e-5)
    bounds = compute_bounds(sta(surfaces=surface("generalized_super_twisting", k1=8, k2=30, k3=2)))
    values = bounds.surfaces[0].values
    assert values["t_exact"] == pytest.approx(exact(8, 30, 2, 3.0))
    assert values["t_bound"] > values["t_exact"]  # the Lyapunov estimate bounds it


@pytest.mark.parametrize(
    ("k1", "k2", "k3", "s0"),
    [
        (8, 30, 2, 3.0),
        (6, 20, 1e-9, 2.0),
        (15, 10, 0.5, -10.0),
        (8, 30, 0.0, 3.0),
    ],
)
def test_the_generalized_bound_bounds_the_exact_time_in_any_unit_of_s(k1, k2, k3, s0):
    """The generalized STA's Lyapunov bound is at least its exact time, and the same loop with
    s in other units (s -> c s, k1 -> c^(1/2) k1, k2 -> c k2, k3 -> c^(-1/2) k3) gets the same
    bound and the same exact time."""
    from analysis.reaching_time import generalized_super_twisting_lyapunov_bound as bound
    from analysis.reaching_time import generalized_super_twisting_reaching_time as exact

    t_bound, t_exact = bound(k1, k2, k3, s0), exact(k1, k2, k3, s0)
    assert t_exact < t_bound
    for c in (1e-3, 1e3, 1e6):
        scaled = (k1 * c**0.5, k2 * c, k3 / c**0.5, s0 * c)
        assert bound(*scaled) == pytest.approx(t_bound, rel=1e-7)
        assert exact(*scaled) == pytest.approx(t_exact, rel=1e-7)


@pytest.mark.parametrize(
    "reaching",
    [
        {"law": "super_twisting", "k1": 1, "k2": 1e150, "L": 1},
        {"law": "super_twisting", "k1": 1e-110, "k2": 1e-110, "L": 1},
        {"law": "super_twisting", "k1": 1e-75, "k2": 1e-150, "L": 1e-151},
        {"law": "generalized_super_twisting", "k1": 1e-200, "k2": 1e-300, "k3": 1e200, "L": 1e-300},
    ],
)
def test_gains_at_the_ends_of_the_float_range_derive_with_a_verdict(reaching):
    """The certificate's tau / c^3 in Python floats ended derive in an internal error
    (ZeroDivisionError for k2 = 1e150, OverflowError for 1e-110)."""
    from smc_design.synthesis import sta_certificate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a gain condition that fails is a warning
        design = smc_design.load_design(
            {
                "name": "extreme",
                "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u"]},
                "surfaces": [{"expr": "e2 + e1", "reaching": reaching}],
            }
        )
        verification = design.derive().verification
    assert verification.max_relative_error <= verification.tolerance
    if reaching["law"] == "super_twisting":
        certificate = sta_certificate(reaching["k1"], reaching["k2"], reaching["L"])
        assert not math.isnan(certificate.rate)


def test_the_certificate_is_free_of_the_unit_of_s_down_to_1e_minus_150():
    """k1 = 1, k2 = 1, L = 0.1 with s in units 1e150 times smaller: the same verdict."""
    from smc_design.synthesis import sta_certificate

    unit = sta_certificate(1.0, 1.0, 0.1)
    small = sta_certificate(1e-75, 1e-150, 1e-151)
    assert unit.holds == small.holds
    assert small.rate / unit.rate == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize(
    ("k1", "k2", "s0", "big_l"), [(15, 10, -10, 0), (15, 10, -10, 2), (8, 50, 0.04, 5)]
)
def test_the_optimized_bound_is_the_least_over_p_from_the_start(k1, k2, s0, big_l):
    """The search maximized the rate alone, whose V0 = zeta0'P zeta0 grows with P: 6.71 s for
    k1 = 15, k2 = 10, s0 = -10, where a P of the same form proves 5.13 s. Its bound is now
    the least a direct search over P (and tau) from many starts finds, and no higher than
    the largest rate's."""
    from scipy.optimize import minimize

    from smc_design.synthesis import Certificate, sta_certificate
    from smc_design.synthesis.lyapunov import _rate

    ours = super_twisting_optimized_bound(k1, k2, s0, big_l=big_l)

    def bound(x):
        p = np.array([[np.exp(x[0]), x[1]], [x[1], 1.0]])
        rate = _rate(k1, k2, p, big_l, float(np.exp(x[2])) if big_l else 0.0)
        return Certificate(p, 0.0, rate).time(s0) if rate > 0 else 1e300

    rng = np.random.default_rng(1)
    starts = np.column_stack(
        [rng.uniform(-2, 8, 40), rng.uniform(-20, 20, 40), rng.uniform(-8, 4, 40)]
    )
    direct = min(minimize(bound, x0, method="Nelder-Mead").fun for x0 in starts)
    assert ours <= direct * (1 + 1e-6)
    assert ours <= sta_certificate(k1, k2, big_l).time(s0)
    assert ours > super_twisting_reaching_time(k1, k2, s0)  # still a bound of the exact time
