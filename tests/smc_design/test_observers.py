"""Output feedback: [measurements], [[observers]], the law on estimates, the loop with sensors."""

from __future__ import annotations

import copy
import json
import math
import warnings
from typing import Any

import numpy as np
import pytest
import sympy

import smc_design
from smc_design.core import symbol
from smc_design.estimation import OBSERVER_KINDS, levant_rates
from smc_design.schema.measurements import ObserverGainWarning
from smc_design.studies.robustness import robustness
from smc_design.synthesis import SAMPLE_PERIOD
from tests import DOUBLE_INTEGRATOR_MODEL

PENDULUM_MODEL = {
    "states": ["e1", "e2"],
    "inputs": ["u"],
    "dynamics": ["e2", "g/l*sin(e1) - c*e2 + u/(m*l**2)"],
}
PENDULUM_PARAMETERS = {"g": 9.81, "l": 0.5, "m": 0.2, "c": 0.1, "lam": 4.0, "k": 3.0, "q": 8.0}
SCENARIO = {"duration": 3.0, "dt": 0.0005, "sample_time": 0.001, "initial_state": [0.3, 0.0]}


def pendulum(observers: list[dict[str, Any]], **tables: Any) -> dict[str, Any]:
    """A pendulum balanced from its angle e1 (only) with the given observers."""
    document = {
        "name": "pend",
        "model": PENDULUM_MODEL,
        "parameters": dict(PENDULUM_PARAMETERS),
        "surfaces": [
            {"expr": "e2 + lam*e1", "reaching": {"law": "exponential", "k": "k", "q": "q"}}
        ],
        "smoothing": {"kind": "sigmoid", "epsilon": 0.05},
        "measurements": {"outputs": ["e1"]},
        "observers": observers,
        "scenario": dict(SCENARIO),
        "metrics": {"errors": ["e1"], "tolerance": 0.02},
    }
    document.update(copy.deepcopy(tables))
    return document


LEVANT = {
    "kind": "levant",
    "name": "d",
    "order": 2,
    "L": 100.0,
    "signal": "e1",
    "estimates": ["e1", "e2"],
}


def refusal(document: dict[str, Any]) -> smc_design.DesignError:
    with pytest.raises(smc_design.DesignError) as caught:
        smc_design.load_design(document).derive()
    return caught.value


# -- the tables -------------------------------------------------------------------------------


BAD_TABLES = [
    ({"order": 0}, "observers.d.order", "0 is not an order of levant"),
    ({"order": 9}, "observers.d.order", "9 is not an order of levant"),
    ({"order": "2"}, "observers.d.order", "is not an order of levant"),
    ({"L": 0}, "observers.d.L", "must be > 0, got 0"),
    ({"L": -3}, "observers.d.L", "must be > 0"),
    ({"L": "nope"}, "observers.d.L", "unknown name"),
    ({"lambda0": 0}, "observers.d.lambda0", "must be > 0"),
    ({"estimates": ["e1", "w"]}, "observers.d.estimates[1]", "'w' is not a state"),
    ({"estimates": ["e1", "e1"]}, "observers.d.estimates[1]", "listed twice"),
    ({"estimates": ["e1", "e2", "e2", "e1"]}, "observers.d.estimates", "4 names for 3"),
    ({"signal": "e2"}, "observers.d.signal", "'e2' is not a measured output"),
    ({"kind": "luenberger"}, "observers[0].kind", "unknown observer 'luenberger'"),
    ({"gain": 3}, "observers.d.gain", "unknown key"),
    ({"initial": [0, 0]}, "observers.d.initial", "expected a list of 3 numbers"),
    ({"discretization": "rk4"}, "observers.d.discretization", "unknown discretization"),
    ({"name": "int"}, "observers[0].name", "C keyword"),
]


@pytest.mark.parametrize(("change", "field", "words"), BAD_TABLES)
def test_a_bad_observer_table_is_one_line_naming_its_field(
    change: dict[str, Any], field: str, words: str | None
) -> None:
    exc = refusal(pendulum([{**LEVANT, **change}]))
    assert exc.field == field
    assert words is None or words in exc.reason
    assert "\n" not in str(exc)


def test_an_observer_state_may_not_take_a_declared_name() -> None:
    document = pendulum([LEVANT], parameters={**PENDULUM_PARAMETERS, "d_z1": 1.0})
    exc = refusal(document)
    assert exc.field == "observers.d.name" and "'d_z1' is already declared" in exc.reason


def test_two_observers_of_one_state_are_refused() -> None:
    second = {**LEVANT, "name": "d2", "order": 1}
    exc = refusal(pendulum([LEVANT, second]))
    assert (exc.field, exc.reason) == (
        "observers.d2.estimates",
        "'e2' is already estimated by observer 'd'",
    )


@pytest.mark.parametrize(
    ("measurements", "field"),
    [
        ({"outputs": []}, "measurements.outputs"),
        ({"outputs": ["x"]}, "measurements.outputs[0]"),
        ({"outputs": ["e1", "e1"]}, "measurements.outputs[1]"),
        ({"outputs": ["e1"], "noise": {"e2": 0.1}}, "measurements.noise.e2"),
        ({"outputs": ["e1"], "noise": {"e1": -1}}, "measurements.noise.e1"),
        ({"outputs": ["e1"], "quantization": {"e1": 0}}, "measurements.quantization.e1"),
        ({"outputs": ["e1"], "settling_time": -1}, "measurements.settling_time"),
        ({"outputs": ["e1"], "rate": 3}, "measurements.rate"),
    ],
)
def test_a_bad_measurements_table_names_its_field(measurements: dict[str, Any], field: str) -> None:
    assert refusal(pendulum([LEVANT], measurements=measurements)).field == field


def test_observers_need_measurements_and_the_law_needs_every_state() -> None:
    document = pendulum([LEVANT])
    del document["measurements"]
    assert refusal(document).reason == "observers need [measurements] outputs to read"
    exc = refusal(pendulum([]))
    assert exc.field == "law.u" and "uses e2, which is neither measured" in exc.reason


def test_scenario_noise_on_a_state_the_controller_does_not_read_is_refused() -> None:
    scenario = {**SCENARIO, "noise": {"std": {"e2": 0.01}}}
    design = smc_design.load_design(pendulum([LEVANT], scenario=scenario))
    with pytest.raises(smc_design.DesignError) as caught:
        smc_design.simulate(design)
    assert caught.value.field == "scenario.noise.std.e2"


# -- the equations ------------------------------------------------------------------------------


def test_levant_first_order_is_the_super_twisting_differentiator() -> None:
    f, z0, z1 = (symbol(n) for n in ("f", "z0", "z1"))
    big_l = sympy.Integer(4)
    rates = levant_rates(f, [z0, z1], big_l, [sympy.Float(1.1), sympy.Float(1.5)], taylor=True)
    e = z0 - f
    expected = [-1.5 * 2 * sympy.sqrt(sympy.Abs(e)) * sympy.sign(e) + z1, -1.1 * 4 * sympy.sign(e)]
    for point in np.random.default_rng(0).uniform(-2, 2, (50, 3)):
        values = dict(zip((f, z0, z1), point))
        got = [float(r.xreplace(values)) for r in rates]
        assert got == pytest.approx([float(x.xreplace(values)) for x in expected], rel=1e-12)
    assert all(SAMPLE_PERIOD not in r.free_symbols for r in rates)  # n = 1: nothing to add


def test_taylor_terms_are_livne_levant() -> None:
    """z_j(k+1) = z_j + T v_j + sum_{s=2}^{n-j} T^s/s! z_(j+s): the rate carries T^(s-1)/s!."""
    f = symbol("f")
    z = [symbol(f"z{i}") for i in range(4)]
    lambdas = [sympy.Float(v) for v in (1.1, 1.5, 2.0, 3.0)]
    taylor = levant_rates(f, z, sympy.Integer(1), lambdas, taylor=True)
    euler = levant_rates(f, z, sympy.Integer(1), lambdas, taylor=False)
    t = SAMPLE_PERIOD
    extra = [sympy.expand(a - b) for a, b in zip(taylor, euler)]
    assert extra == [
        sympy.expand(t / 2 * z[2] + t**2 / 6 * z[3]),
        sympy.expand(t / 2 * z[3]),
        0,
        0,
    ]


def test_every_kind_is_a_row_with_its_source() -> None:
    assert list(OBSERVER_KINDS) == ["levant", "sta_observer", "eso", "high_gain", "custom"]
    assert all(row.source and row.meaning for row in OBSERVER_KINDS.values())


def test_the_law_reads_only_the_measurements() -> None:
    law = smc_design.load_design(pendulum([LEVANT])).derive()
    assert law.signal_names == ["e1"]
    assert law.estimates == {"e2": symbol("d_z1")}
    used = set().union(*(e.free_symbols for e in law.inputs.values()))
    assert symbol("e2") not in used and symbol("d_z1") in used
    assert [s.origin for s in law.states] == ["observer"] * 3
    assert law.state_feedback is not None and law.state_feedback.signal_names == ["e1", "e2"]
    assert law.to_dict()["measurements"]["outputs"] == ["e1"]


# -- the loop --------------------------------------------------------------------------------------


def test_the_pendulum_balances_from_its_angle_alone() -> None:
    result = smc_design.simulate("pendulum_levant")
    assert result.metrics["convergence_time"] is not None
    assert result.metrics["convergence_time"] < 1.5
    assert result.estimated_names == ["e2"]
    # quantized to the encoder's counts, noise included
    q = 2 * math.pi / 16384
    counts = result.measurements[:, 0] / q
    assert np.allclose(counts, np.round(counts), atol=1e-6)
    # the rate estimate converges: far below the rate's own size after settling
    assert result.estimation["e2"]["max"] < 0.05
    assert np.abs(result.states[:, 1]).max() > 0.5
    columns = result.columns()
    for name in ("e1_measured", "e2_estimate", "e2_estimation_error", "diff_z0", "diff_z2"):
        assert name in columns
    assert np.allclose(columns["e2_estimate"], result.controller_states[:, 1])


def test_the_observer_starts_from_the_first_reading() -> None:
    loop = smc_design.ClosedLoop.of(smc_design.load_design(pendulum([LEVANT])))
    z0 = loop.initial_state()
    assert z0[loop.state_layout.index("d_z0")] == pytest.approx(0.3)
    given = smc_design.ClosedLoop.of(
        smc_design.load_design(pendulum([{**LEVANT, "initial": [0.1, 0.2, 0.0]}]))
    )
    z0 = given.initial_state()
    assert z0[given.state_layout.index("d_z0")] == 0.1
    assert z0[given.state_layout.index("d_z1")] == 0.2


def test_a_continuous_controller_runs_its_differentiator_without_taylor_terms() -> None:
    scenario = {k: v for k, v in SCENARIO.items() if k != "sample_time"}
    result = smc_design.simulate(smc_design.load_design(pendulum([LEVANT], scenario=scenario)))
    assert result.metrics["convergence_time"] is not None
    assert result.estimation["e2"]["max"] < 1e-2  # exact measurements, no sampling


STA = {"kind": "sta_observer", "name": "o", "L": 20.0, "signal": "e1", "estimates": ["e1", "e2"]}
HIGH_GAIN = {
    "kind": "high_gain",
    "name": "o",
    "epsilon": 0.01,
    "signal": "e1",
    "estimates": ["e1", "e2"],
}
CUSTOM = {
    "kind": "custom",
    "name": "o",
    "states": {
        "xh1": "xh2 + 60*(e1 - xh1)",
        "xh2": "g/l*sin(e1) - c*xh2 + u/(m*l**2) + 900*(e1 - xh1)",
    },
    "estimates": ["e1", "e2"],
    "initial": [0.3, 0.0],
}


@pytest.mark.parametrize(
    ("observer", "largest"),
    [
        (LEVANT, 0.05),
        ({**LEVANT, "order": 1, "L": 20.0}, 0.1),  # L bounds e1'' now
        ({**LEVANT, "discretization": "euler"}, 0.05),
        (STA, 0.05),
        (HIGH_GAIN, 0.05),
        (CUSTOM, 0.05),
    ],
    ids=["levant2", "levant1", "levant2-euler", "sta_observer", "high_gain", "custom"],
)
def test_every_kind_closes_the_loop(observer: dict[str, Any], largest: float) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", ObserverGainWarning)
        design = smc_design.load_design(pendulum([observer]))
    result = smc_design.simulate(design)
    assert result.metrics["convergence_time"] is not None
    assert result.estimation["e2"]["max"] < largest


def gain_warnings(observer: dict[str, Any]) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        smc_design.load_design(pendulum([observer]))
    return [str(w.message) for w in caught if w.category is ObserverGainWarning]


def test_the_super_twisting_observer_checks_its_gains() -> None:
    assert gain_warnings(STA) == []  # the defaults k1 = 5 sqrt(L), k2 = 2 L meet them
    (low_k1,) = gain_warnings({**STA, "k1": 1.0})
    assert low_k1.startswith("observers.o: k1 > sqrt(2/(k2 - L)) (k2 + L) (1 > 18.97)")
    low_k2 = gain_warnings({**STA, "k2": 10.0})
    assert [w.split(" does")[0] for w in low_k2] == [
        "observers.o: k2 > L (10 > 20)",
        "observers.o: k1 > sqrt(2/(k2 - L)) (k2 + L) (22.36 > inf)",
    ]


def test_the_super_twisting_observer_needs_a_mechanical_pair() -> None:
    model = {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2 + e1", "u"]}
    exc = refusal(pendulum([STA], model=model, parameters={"lam": 4.0, "k": 3.0, "q": 8.0}))
    assert exc.field == "observers.o.estimates" and "does not have e1' = e2" in exc.reason


def test_gain_conditions_do_not_depend_on_units() -> None:
    """Scaling the position by c scales L and k2 by c and k1 by c^(1/2): the same verdict."""
    for factor, holds in ((4.0, False), (4.5, True)):  # the condition needs 3 sqrt(2) = 4.24
        verdicts = set()
        for scale in (1e-6, 1e-3, 1.0, 1e3, 1e6):
            big_l = 20.0 * scale
            observer = {**STA, "L": big_l, "k1": factor * math.sqrt(big_l), "k2": 2 * big_l}
            verdicts.add(not gain_warnings(observer))
        assert verdicts == {holds}


def test_an_extended_state_observer_rejects_the_disturbance() -> None:
    """Active disturbance rejection: u = (-kp e1 - kd z1 - disturbance_estimate)/b0 on a double
    integrator with a constant disturbance; z2 estimates it."""
    document = {
        "name": "adrc",
        "model": DOUBLE_INTEGRATOR_MODEL,
        "parameters": {"kp": 25.0, "kd": 10.0},
        "law": {"u": "-kp*e1 - kd*eso_z1 - disturbance_estimate"},
        "measurements": {"outputs": ["e1"]},
        "observers": [
            {
                "kind": "eso",
                "name": "eso",
                "order": 2,
                "omega": 40.0,
                "b0": 1.0,
                "signal": "e1",
                "estimates": ["e1", "e2"],
            }
        ],
        "scenario": {**SCENARIO, "initial_state": [1.0, 0.0], "disturbance": {"u": "0.5"}},
        "metrics": {"errors": ["e1"], "tolerance": 0.01},
    }
    result = smc_design.simulate(smc_design.load_design(document))
    assert abs(result.states[-1, 0]) < 1e-3  # no steady error: the disturbance is cancelled
    assert result.controller_states[-1, 2] == pytest.approx(0.5, abs=1e-3)


def test_a_super_twisting_law_with_a_differentiator() -> None:
    """Two kinds of controller state in one law: the reaching law's z and the observer's."""
    surfaces = [
        {"expr": "e2 + lam*e1", "reaching": {"law": "super_twisting", "k1": 6, "k2": 20, "L": 2}}
    ]
    design = smc_design.load_design(pendulum([LEVANT], surfaces=surfaces, smoothing={}))
    law = design.derive()
    assert [s.origin for s in law.states] == ["reaching", "observer", "observer", "observer"]
    result = smc_design.simulate(design)
    assert result.metrics["convergence_time"] is not None


# -- studies --------------------------------------------------------------------------------------


def test_a_robustness_study_draws_sensor_noise_and_restarts_the_observer() -> None:
    document = pendulum(
        [LEVANT],
        measurements={"outputs": ["e1"], "noise": {"e1": 1e-4}},
        uncertainty={
            "samples": 12,
            "horizon": 2.5,
            "initial": {"e1": {"uniform": [-0.4, 0.4]}},
            "noise": {"e1": {"uniform": [0.0, 2e-4]}},
        },
    )
    study = robustness(smc_design.load_design(document), samples=12, compiled=False)
    assert study.failures == 0


def test_the_estimation_error_meets_its_documented_bound() -> None:
    """|z1 - e2| <= mu_1 L T^2 + mu_1' L^(1/3) eps^(2/3), eps = q/2 + 3 sigma (LEVANT_ACCURACY)."""
    result = smc_design.simulate("pendulum_levant")
    q, sigma, big_l, period = 2 * math.pi / 16384, 1e-4, 100.0, 1e-3
    eps = q / 2 + 3 * sigma
    bound = 6.92 * big_l * period**2 + 1.91 * big_l ** (1 / 3) * eps ** (2 / 3)
    assert result.estimation["e2"]["bound"] == pytest.approx(bound)
    assert result.estimation["e2"]["max"] <= bound
    euler = pendulum([{**LEVANT, "discretization": "euler"}])
    assert smc_design.simulate(smc_design.load_design(euler)).estimation["e2"]["bound"] is None


def test_the_robot_tracks_the_paper_reference_from_its_encoders_alone() -> None:
    design = smc_design.load_design("turtlebot3_encoders")
    law = design.derive()
    assert law.signal_names == ["phi_R", "phi_L"]
    used = set().union(*(e.free_symbols for e in law.inputs.values()))
    assert not used & set(law.model.states)  # no state but through the encoders
    result = smc_design.simulate(design)
    assert result.metrics["convergence_time"] is not None
    assert result.metrics["max_error"] < 0.01  # m, after converging
    counts = result.measurements / (2 * math.pi / 4096)
    assert np.allclose(counts, np.round(counts), atol=1e-6)
    assert result.estimation["v"]["rms"] < 0.01


def test_a_study_varies_the_sensor_resolution_and_each_sample_replays() -> None:
    """quantization.<output> is an uncertain quantity, and the design file of a sample (its
    noise and resolution written into [measurements]) reproduces the study's metrics."""
    document = pendulum(
        [LEVANT],
        measurements={"outputs": ["e1"], "noise": {"e1": 1e-4}, "quantization": {"e1": 1e-3}},
        uncertainty={
            "samples": 6,
            "horizon": 2.5,
            "noise": {"e1": {"uniform": [0.0, 2e-4]}},
            "quantization": {"e1": {"uniform": [1e-4, 4e-3]}},
        },
    )
    design = smc_design.load_design(document)
    study = robustness(design, samples=6, compiled=False)
    assert study.names == ["noise.e1", "quantization.e1"]
    for k in range(6):
        replayed = smc_design.load_design(study.worst_design(k))
        assert replayed.sensing.quantization["e1"] == study.values[k, 1]
        metrics = smc_design.simulate(replayed).metrics
        assert metrics["itae"] == pytest.approx(study.metrics["itae"][k], rel=1e-9)


@pytest.mark.parametrize(
    ("quantization", "field", "words"),
    [
        ({"e1": {"uniform": [0.0, 1e-3]}}, "uncertainty.quantization.e1", "can reach 0 or below"),
        (
            {"e2": {"uniform": [1e-4, 1e-3]}},
            "uncertainty.quantization.e2",
            "unknown measured output",
        ),
    ],
)
def test_a_bad_uncertain_resolution_names_its_field(
    quantization: dict[str, Any], field: str, words: str
) -> None:
    document = pendulum([LEVANT], uncertainty={"samples": 4, "quantization": quantization})
    exc = refusal(document)
    assert exc.field == field and words in exc.reason


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5])
def test_the_rates_are_levants_recursion(order: int) -> None:
    """The closed form (every correction a power of z0 - f) against the recursion written
    out: v_(-1) = f,
    v_i = -lambda_(n-i) L^(1/(n+1-i)) sig(z_i - v_(i-1), (n-i)/(n+1-i)) + z_(i+1)."""
    lambdas = [1.1, 1.5, 2.0, 3.0, 5.0, 8.0][: order + 1]
    big_l = 3.7
    f = symbol("f")
    z = [symbol(f"z{i}") for i in range(order + 1)]
    rates = levant_rates(f, z, sympy.Float(big_l), [sympy.Float(v) for v in lambdas], False)
    functions = sympy.lambdify([f, *z], rates, "math")
    rng = np.random.default_rng(order)
    for point in rng.uniform(-2, 2, (200, order + 2)):
        fv, zv = point[0], point[1:]
        recursion, previous = [], fv
        for i in range(order + 1):
            k = order - i
            error = zv[i] - previous
            power = k / (k + 1)
            v = (
                -lambdas[k]
                * big_l ** (1 / (k + 1))
                * (
                    abs(error) ** power * math.copysign(1.0, error)
                    if k
                    else math.copysign(1.0, error)
                )
            )
            v += zv[i + 1] if i < order else 0.0
            recursion.append(v)
            previous = v
        assert functions(fv, *zv) == pytest.approx(recursion, rel=1e-9, abs=1e-12)


def test_the_command_line_shows_the_sensors_and_the_estimates(capsys, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from smc_design.cli import main

    assert main(["derive", "pendulum_levant"]) == 0
    text = capsys.readouterr().out
    assert (
        "output feedback: the controller reads e1 (quantization 0.0003835, noise std 0.0001)"
        in text
    )
    assert "  e2 <- diff_z1" in text and "observer diff (levant, signal e1;" in text
    assert main(["simulate", "pendulum_levant", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload["estimation"]["e2"]) == {"max", "rms", "bound"}
    assert main(["simulate", "pendulum_levant", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "estimate e2: max error" in text and "(bound 0.0559: met)" in text
    assert (tmp_path / "estimates.png").stat().st_size > 0
    header = (tmp_path / "simulation.csv").read_text().splitlines()[0].split(",")
    assert header[-5:] == [
        "diff_z1",
        "diff_z2",
        "e1_measured",
        "e2_estimate",
        "e2_estimation_error",
    ]


def test_a_custom_rate_may_name_a_state_for_its_estimate() -> None:
    """In a custom observer's rates a model state stands for what the controller has of it:
    here e2 is the observer's own estimate xh2 (a Luenberger observer written with the model)."""
    observer = {
        **CUSTOM,
        "states": {
            "xh1": "e2 + 60*(e1 - xh1)",
            "xh2": "g/l*sin(e1) - c*e2 + u/(m*l**2) + 900*(e1 - xh1)",
        },
    }
    law = smc_design.load_design(pendulum([observer])).derive()
    rates = dict(law.controller_states)
    assert symbol("e2") not in rates["xh1"].free_symbols
    assert symbol("xh2") in rates["xh1"].free_symbols
    result = smc_design.simulate(smc_design.load_design(pendulum([observer])))
    assert result.metrics["convergence_time"] is not None


@pytest.mark.parametrize("big_l", [50.0, 400.0, 7.0])
def test_a_levant_observer_of_any_l_derives_with_numeric_gains(big_l: float) -> None:
    """L = 50 or 400 (pendulum_levant's 100 otherwise) left L^(1/3) a radical whose powers
    sympy expanded over the levels for minutes: derive never ended. The gains are numbers."""
    from importlib import resources

    from smc_design.schema.design import tomllib

    text = (resources.files("smc_design") / "designs" / "pendulum_levant.toml").read_text()
    document = tomllib.loads(text)
    document["observers"][0]["L"] = big_l
    law = smc_design.load_design(document).derive()
    rates = [law.controller_states[n] for n in law.controller_states if n.startswith("diff_z")]
    radicals = [
        a for r in rates for a in sympy.preorder_traversal(r) if a.is_Pow and a.base.is_number
    ]
    assert radicals == []
    last = rates[-1]  # z_2' = -lambda_0 L sign(z_0 - e1) (+ its Taylor terms: none)
    assert float(last.coeff(sympy.sign(symbol("diff_z0") - symbol("e1")))) == pytest.approx(
        -1.1 * big_l, rel=1e-15
    )


ESO = {"kind": "eso", "name": "o", "omega": 1e200, "b0": 20.0, "signal": "e1"}


@pytest.mark.parametrize(
    ("observer", "parameters"),
    [
        ({**ESO, "estimates": ["e1", "e2"]}, {}),  # omega^3 = 1e600
        ({**HIGH_GAIN, "epsilon": 1e-200}, {}),  # alpha_2 / epsilon^2
        ({**HIGH_GAIN, "epsilon": "eps"}, {"eps": 1e-200}),  # a gain named by a parameter
        ({**LEVANT, "name": "o", "L": 1.7e308}, {}),  # lambda_0 L
    ],
    ids=["eso", "high_gain", "high_gain-parameter", "levant"],
)
def test_gains_beyond_a_double_are_refused_by_the_observers_name(
    observer: dict[str, Any], parameters: dict[str, float]
) -> None:
    """An ESO of omega = 1e200 ran, filled its states with nan and the run 'diverged at
    t = 0.001 s'. Its gains are beyond a double at the design's values: refused by name."""
    document = pendulum([observer], parameters={**PENDULUM_PARAMETERS, **parameters})
    error = refusal(document)
    assert error.field == "observers.o"
    assert "are beyond a double" in error.reason


def test_large_gains_a_double_holds_are_not_refused() -> None:
    document = pendulum([{**ESO, "omega": 1e100, "estimates": ["e1", "e2"]}])
    smc_design.load_design(document).derive()  # 3e300: held (how well it runs is the step's)


def test_a_settling_time_beyond_the_run_measures_nothing_and_says_so() -> None:
    """A settling time of 5 s in a 2 s run gave max and RMS of nan, and `simulate --json`
    ended in an internal error (NaN is not JSON). A shortened run (pil --duration, a test)
    may end before the settling time: nothing is measured, None, null in JSON."""
    import json as _json

    document = pendulum([LEVANT])
    document["measurements"] = {**document["measurements"], "settling_time": 5.0}
    result = smc_design.simulate(smc_design.load_design(document))
    assert result.estimation["e2"]["max"] is None and result.estimation["e2"]["rms"] is None
    assert _json.dumps(result.estimation, allow_nan=False)
