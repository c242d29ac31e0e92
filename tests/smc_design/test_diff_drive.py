"""The torque-level differential-drive robot and cascade designs (issue 13)."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest
import sympy
from scipy.integrate import solve_ivp

import smc_design
from smc_design.core.angles import wrap
from smc_design.core.names import symbol
from smc_design.models.diff_drive import ReferenceEffortWarning, diff_drive
from smc_design.schema.design import tomllib

ROBOT = {"m": 1.0, "J": 2.394e-3, "r_w": 0.033, "b": 0.08}
MOTOR = {"k_t": 4.17e-3, "k_e": 7.19e-3, "R_a": 8.54, "n_g": 258.5}


def builtin(name: str) -> dict:
    text = (resources.files("smc_design") / "designs" / f"{name}.toml").read_text()
    return tomllib.loads(text)


@pytest.mark.parametrize("actuation", ["torque", "voltage"])
def test_error_model_is_the_plant_error_map_differentiated(actuation):
    parameters = {**ROBOT, **MOTOR, "d": 0.01, "c_v": 0.2, "c_omega": 0.01}
    model = diff_drive({"actuation": actuation}, parameters)
    plant = model.plant
    rates = plant.errors.xreplace({a: a.args[0] for a in plant.errors.atoms(wrap)})
    along = rates.jacobian(sympy.Matrix(plant.states)) * plant.rates
    rng = np.random.default_rng(3)
    values = {symbol(n): v for n, v in parameters.items()}
    for _ in range(5):
        z = dict(zip(plant.states, rng.uniform(-1, 1, len(plant.states))))
        signals = {**z, **dict(zip(plant.inputs, rng.uniform(-2, 2, 2)))}
        signals.update(dict(zip(plant.references, rng.uniform(0.2, 1, len(plant.references)))))
        errors = dict(zip(model.states, (float(e.xreplace({**signals, **values})) for e in rates)))
        expected = [float(e.xreplace({**signals, **values})) for e in along]
        derived = [float(e.xreplace({**signals, **errors, **values})) for e in model.dynamics]
        np.testing.assert_allclose(derived, expected, rtol=1e-12, atol=1e-12)


def test_plant_matches_an_independent_integration_of_the_recorded_torques():
    """Replay the applied wheel torques open loop through the equations written by hand."""
    document = builtin("turtlebot3_nsmc")
    true = {"m": 1.3, "J": 1.3 * 2.394e-3, "c_v": 0.05, "c_omega": 0.001, "d": 0.01}
    document["plant"] = {"parameters": true}
    document["scenario"].update(duration=3.0, sample_time=0.01)
    result = smc_design.simulate(smc_design.load_design(document))
    r_w, b = 0.033, 0.08
    m, inertia, c_v, c_w, d = (true[k] for k in ("m", "J", "c_v", "c_omega", "d"))

    def rates(_t, z, tau_r, tau_l):
        _, _, theta, v, w = z
        force = (tau_r + tau_l) / r_w + m * d * w**2 - c_v * v
        moment = b * (tau_r - tau_l) / r_w - m * d * w * v - c_w * w
        return [v * np.cos(theta), v * np.sin(theta), w, force / m, moment / inertia]

    names = result.plant_state_names
    columns = [names.index(n) for n in ("x", "y", "theta", "v", "omega")]
    z = result.plant_states[0, columns]
    hold = round(0.01 / result.scenario.dt)
    for k in range(0, len(result.t) - 1, hold):
        tau = result.applied[k]
        span = (result.t[k], result.t[k + hold])
        z = solve_ivp(rates, span, z, args=tuple(tau), rtol=1e-11, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(z, result.plant_states[-1, columns], rtol=0, atol=1e-7)


def test_motor_constants_reproduce_the_published_stall_torque_and_no_load_speed():
    """XL430-W250 at 11.1 V: 1.4 N m stall torque, 57 rpm without load (ROBOTIS e-manual)."""
    design = smc_design.load_design("turtlebot3_nsmc_voltage")
    p = design.parameters
    stall = p["n_g"] * p["k_t"] * 11.1 / p["R_a"]
    no_load = 11.1 / (p["n_g"] * p["k_e"])
    assert stall == pytest.approx(1.4, rel=0.01)
    assert no_load == pytest.approx(57 * 2 * np.pi / 60, rel=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["turtlebot3_nsmc", "pioneer3dx_nsmc"])
@pytest.mark.parametrize("scale", [0.7, 1.0, 1.3])
def test_the_cascade_tracks_with_mass_and_inertia_off_by_30_percent(name, scale):
    document = builtin(name)
    robot = document["parameters"]
    plant = document.setdefault("plant", {}).setdefault("parameters", {})
    plant.update(m=scale * robot["m"], J=scale * robot["J"])
    design = smc_design.load_design(document)
    result = smc_design.simulate(design)
    assert result.metrics["convergence_time"] is not None
    assert result.metrics["max_error"] < design.tracking.tolerance
    low, high = design.scenario.limits["tau_R"]
    assert low <= result.commands.min() and result.commands.max() <= high


@pytest.mark.slow
def test_the_cascade_tracks_under_torque_disturbances():
    document = builtin("turtlebot3_nsmc")
    document["scenario"]["disturbance"] = {"tau_R": "0.02*sin(t)", "tau_L": "0.01*sin(t)"}
    result = smc_design.simulate(smc_design.load_design(document))
    assert result.metrics["max_error"] < 0.025  # 1.4 % of the stall torque on a 1 kg robot


def test_the_inner_law_is_finite_where_an_outer_surface_is_exactly_zero():
    """|s|^(5/9) tanh(eps s / 2) differentiated is bounded; evaluated as written it is inf * 0."""
    law = smc_design.load_design("turtlebot3_nsmc").derive()
    point = {"x_e": 0.1, "y_e": 0.01, "v": 0.1, "omega": 0.1, "v_r": 0.15, "omega_r": 0.15}
    at_zero = law.evaluate({**point, "theta_e": 0.0})
    near_zero = law.evaluate({**point, "theta_e": 1e-12})
    assert all(np.isfinite(list(at_zero.values())))
    for name in at_zero:
        assert at_zero[name] == pytest.approx(near_zero[name], rel=1e-6)
    assert law.singular_when == ()


def test_an_outer_surface_with_a_power_of_a_base_of_either_sign_is_differentiated(tmp_path):
    """(x_e + 2)^1.01 is complex for x_e < -2: sympy differentiated |s| and sign(s) of it as of
    a complex s (re, im, an unevaluated d sign/dx), which ended in an internal error."""
    outer = tmp_path / "outer_power.toml"
    text = (resources.files("smc_design") / "designs" / "paper_nsmc.toml").read_text()
    surface = 'expr = "k1*x_e - k2*omega_r*y_e"'
    assert surface in text
    powered = 'expr = "k1*((x_e + 2)**1.01 - 2**1.01) - k2*omega_r*y_e"'
    outer.write_text(text.replace(surface, powered))
    document = edited(lambda d: d["outer"].update(design=str(outer)))
    document["scenario"]["duration"] = 10.0
    design = smc_design.load_design(document)
    law = design.derive()
    assert law.singular_when == (symbol("x_e") + 2,)  # (x_e + 2)^(-0.99) in the inner law
    result = smc_design.simulate(design)
    late = result.surfaces[len(result.t) // 2 :]
    assert np.abs(late).max() < 1e-8  # the inner surfaces reach zero as the law says
    assert result.metrics["max_error"] < 0.05


def test_a_smooth_root_in_an_outer_surface_keeps_the_law_finite_on_it(tmp_path):
    """sqrt(x_e^2 + 1) in s2: the |s2|^(-2/9) tanh(eps s2 / 2) of the differentiated outer law
    is bounded (the tanh's sqrt cannot vanish, so it is smooth); it was left unguarded, NaN
    at s2 = 0 exactly, and s2 = 0 reported as singular. x_e = 0 is (the outer law divides
    by ds2/dx_e there)."""
    outer = tmp_path / "outer_root.toml"
    text = (resources.files("smc_design") / "designs" / "paper_nsmc.toml").read_text()
    surface = 'expr = "k1*x_e - k2*omega_r*y_e"'
    outer.write_text(text.replace(surface, 'expr = "k1*(sqrt(x_e**2 + 1) - 1) - k2*omega_r*y_e"'))
    document = edited(lambda d: d["outer"].update(design=str(outer)))
    law = smc_design.load_design(document).derive()
    assert law.singular_when == (symbol("x_e"),)
    point = {"x_e": 0.05, "theta_e": 0.01, "v": 0.1, "omega": 0.1, "v_r": 0.15, "omega_r": 0.15}
    on_s2 = (np.sqrt(0.05**2 + 1) - 1) / (10 * 0.15)  # k1 = 1, k2 = 10 (turtlebot3_nsmc)
    at_zero = law.evaluate({**point, "y_e": on_s2})
    near_zero = law.evaluate({**point, "y_e": on_s2 + 1e-12})
    assert all(np.isfinite(list(at_zero.values())))
    for name in at_zero:
        assert at_zero[name] == pytest.approx(near_zero[name], rel=1e-6)


@pytest.mark.slow
def test_an_outer_law_with_states_brings_them_into_the_cascade():
    document = builtin("turtlebot3_nsmc")
    document["outer"] = {"design": "paper_nsmc_sta"}
    document["parameters"].update(beta11=1.0, beta12=1.0, beta21=1.0, beta22=1.0)
    law = smc_design.load_design(document).derive()
    assert set(law.controller_states) == {"outer_z1", "outer_z2"}
    # the super-twisting |s|^(1/2) sign(s) is continuous, its derivative is not bounded
    assert sympy.Symbol("theta_e", real=True) in law.singular_when


@pytest.mark.slow
def test_second_reference_derivatives_enter_r_when_the_outer_law_reads_the_first():
    law = smc_design.load_design("turtlebot3_nsmc").derive()
    assert law.reference_names[-2:] == ["v_r_ddot", "omega_r_ddot"]
    document = builtin("turtlebot3_nsmc")
    document["scenario"]["references"] = {"v_r": "0.15", "omega_r": "0.15 + 0.05*sin(t)"}
    result = smc_design.simulate(smc_design.load_design(document))
    assert result.metrics["max_error"] < 0.01


def edited(change) -> dict:
    document = builtin("turtlebot3_nsmc")  # a fresh parse: free to change
    change(document)
    return document


BAD = {
    "negative mass": (lambda d: d["parameters"].update(m=-1.0), r"^parameters\.m: the mass"),
    "zero inertia": (lambda d: d["parameters"].update(J=0), r"^parameters\.J: the yaw inertia"),
    "no wheel radius": (lambda d: d["parameters"].pop("r_w"), r"^parameters\.r_w: missing"),
    "zero track": (lambda d: d["parameters"].update(b=0.0), r"^parameters\.b: the half-track"),
    "negative friction": (
        lambda d: d["parameters"].update(c_v=-0.1),
        r"^parameters\.c_v: the viscous friction",
    ),
    "unknown actuation": (
        lambda d: d["model"].update(actuation="steam"),
        r"^model\.actuation: unknown",
    ),
    "voltage without motor": (
        lambda d: d["model"].update(actuation="voltage"),
        r"^parameters\.k_t: missing",
    ),
    "outer not a unicycle design": (
        lambda d: d["outer"].update(design="turtlebot3_nsmc"),
        r"^outer\.design: turtlebot3_nsmc: outer: a cascade cannot be the outer layer",
    ),
    "outer missing": (
        lambda d: d["outer"].update(design="no_such_design"),
        r"^outer\.design: no_such_design: design: no such file",
    ),
    "inner surface without the commands": (
        lambda d: d["surfaces"][1].update(expr="theta_e - omega"),
        r"^surfaces\[1\]\.expr: does not use the outer commands",
    ),
    "plant mass not positive": (
        lambda d: d.setdefault("plant", {}).update(parameters={"m": 0.0}),
        r"^plant\.parameters\.m: the mass must be > 0",
    ),
    "tuning the mass": (
        lambda d: d["tuning"].update(parameters={"m": [0.5, 2]}),
        r"^tuning\.parameters\.m: 'm' is the model's mass, not a gain",
    ),
    "outer limits reversed": (
        lambda d: d["outer"].update(limits={"v": [1, -1]}),
        r"^outer\.limits\.v: lower bound",
    ),
    "outer limits unknown input": (
        lambda d: d["outer"].update(limits={"tau_R": [-1, 1]}),
        r"^outer\.limits\.tau_R: not an input of the outer law",
    ),
    "unknown outer key": (lambda d: d["outer"].update(gains=1), r"^outer\.gains: unknown key"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_robot_or_cascade_is_refused_in_one_line_naming_the_field(case):
    change, message = BAD[case]
    with pytest.raises(smc_design.DesignError, match=message) as caught:
        smc_design.load_design(edited(change))
    assert "\n" not in str(caught.value)


def test_outer_design_of_another_model_is_refused(tmp_path):
    pendulum = tmp_path / "pendulum.toml"
    pendulum.write_text(
        'name = "pendulum"\n[model]\nstates = ["e1", "e2"]\ninputs = ["u"]\n'
        'dynamics = ["e2", "-sin(e1) + u"]\n[[surfaces]]\nexpr = "e2 + e1"\n'
        'reaching = { law = "exponential", k = 1, q = 1 }\n'
    )
    document = edited(lambda d: d["outer"].update(design=str(pendulum)))
    document["outer"].pop("limits")
    with pytest.raises(
        smc_design.DesignError, match=r"^outer\.design: .* is not a unicycle design"
    ):
        smc_design.load_design(document)


def test_a_discontinuous_outer_law_is_refused(tmp_path):
    outer = tmp_path / "outer_sign.toml"
    text = (resources.files("smc_design") / "designs" / "paper_nsmc.toml").read_text()
    text = text.replace('kind = "sigmoid"\nepsilon = "epsilon"', 'kind = "sign"')
    text = text.replace(
        'law = "double_power", alpha = ["alpha11", "alpha12"], power = ["5/9", "9/5"]',
        'law = "constant", k = "alpha11"',
    )
    outer.write_text(text)
    document = edited(lambda d: d["outer"].update(design=str(outer)))
    with pytest.raises(smc_design.DesignError, match=r"^outer\.design: .* is discontinuous"):
        smc_design.load_design(document)


def test_the_outer_layer_takes_no_outer_layer_of_a_unicycle_model():
    document = builtin("paper_nsmc")
    document["outer"] = {"design": "paper_bsmc"}
    with pytest.raises(smc_design.DesignError, match=r"^outer: the unicycle model takes no outer"):
        smc_design.load_design(document)


def test_limits_below_what_the_reference_needs_warn_with_the_number():
    document = builtin("turtlebot3_nsmc_voltage")
    document["scenario"]["limits"] = {"u_R": [-5, 5], "u_L": [-5, 5]}
    with pytest.warns(
        ReferenceEffortWarning,
        match=r"scenario\.limits\.u_[RL]: the reference itself needs \d+\.\d+ V at t = ",
    ):
        smc_design.load_design(document)


def test_an_asymmetric_limit_warns_on_the_side_the_reference_crosses():
    """The largest effort is inside [low, high]; the most negative one is below low."""
    document = builtin("turtlebot3_nsmc")
    document["parameters"]["c_v"] = 0.1
    document["scenario"]["references"] = {"v_r": "0.15 + 0.1*sin(t)", "omega_r": "0.15"}
    document["scenario"]["limits"] = {"tau_R": [-0.001, 1.4], "tau_L": [-1.4, 1.4]}
    with pytest.warns(
        ReferenceEffortWarning, match=r"scenario\.limits\.tau_R: .* needs -0\.001[1-9]"
    ):
        smc_design.load_design(document)


def test_a_design_warning_points_at_the_users_line():
    """The warning names the line that loaded the design, not the toolkit's internals
    (stacklevel=2 showed a line of smc_design/design.py)."""
    document = builtin("turtlebot3_nsmc_voltage")
    document["scenario"]["limits"] = {"u_R": [-5, 5], "u_L": [-5, 5]}
    with pytest.warns(ReferenceEffortWarning) as record:
        smc_design.load_design(document)  # the line the warning must show
    assert {w.filename for w in record} == {__file__}
