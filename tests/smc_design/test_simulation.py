"""Closed-loop invariants: what a user relies on when they read a simulation."""

from __future__ import annotations

import json
import math

import casadi
import numpy as np
import pytest
import sympy
from scipy.integrate import solve_ivp

import smc_design
from smc_design import DesignError, SimulationError, parse_scenario, simulate
from smc_design.core.backends import CASADI
from smc_design.core.names import symbol
from smc_design.models import unicycle
from tests import STATELESS_BUILTINS

PAPER = {
    "duration": 10.0,
    "dt": 0.001,
    "robot_pose": [1, 1, -1],
    "reference_pose": [2, 1, 2],
    "references": {"v_r": "2", "omega_r": "1"},
}


def plant_differs(design: smc_design.Design) -> bool:
    """Whether the simulated plant, its parameter values put in, differs from the model's."""
    plant = design.plant
    values = {symbol(k): v for k, v in {**plant.parameters, **plant.overrides}.items()}
    own = design.model.plant.rates
    own_values = {symbol(k): v for k, v in design.model.plant.parameters.items()}
    return any(
        sympy.simplify(a.xreplace(values) - b.xreplace(own_values)) != 0
        for a, b in zip(plant.rates, own)
    )


def scenario(**changes) -> smc_design.Scenario:
    return parse_scenario({**PAPER, **changes}, unicycle())


@pytest.mark.slow
@pytest.mark.parametrize("name", list(STATELESS_BUILTINS))
def test_zero_initial_error_stays_at_round_off(name):
    design = smc_design.load_design(name)
    own = design.scenario
    on_the_reference = {"robot_pose": own.reference_pose, "duration": 5.0}
    if design.model.name == "diff_drive":  # moving with the reference too
        on_the_reference["robot_velocity"] = tuple(
            float(own.references[n]) for n in ("v_r", "omega_r")
        )
    if plant_differs(design):
        pytest.skip("its simulated plant differs from the controller's model on purpose")
    result = simulate(design, own.replace(**on_the_reference))
    errors = [result.state_names.index(n) for n in ("x_e", "y_e", "theta_e")]
    assert np.abs(result.states[:, errors]).max() < 1e-9
    assert result.metrics["convergence_time"] == 0.0


@pytest.mark.parametrize(
    ("name", "surface"),
    [("paper_bsmc", 0), ("paper_bsmc", 1), ("paper_nsmc", 0), ("paper_nsmc", 1)],
)
def test_surfaces_follow_the_reaching_law_ode(name, surface):
    """Under the exact law each s_i obeys its own scalar ODE sdot = R(s), even with varying refs.

    dt = 0.1 ms: at s2(0) = -9.7 the paper gains make dR/ds about 1500/s, which RK4 at 1 ms does
    not resolve (that is the step size, not the law).
    """
    refs = {"v_r": "2 + 0.5*sin(t)", "omega_r": "1 + 0.2*cos(2*t)"}
    result = simulate(name, scenario(duration=0.5, dt=1e-4, references=refs))
    law = smc_design.load_design(name).derive()
    s = casadi.SX.sym("s")
    gains = {sym: law.parameters[sym.name] for sym in law.parameter_symbols}
    rate = law.reaching[surface].rate(s, law.smoothing, CASADI, gains)
    reaching = casadi.Function("R", [s], [rate])
    s0 = result.surfaces[0, surface]
    ode = solve_ivp(
        lambda t, y: [float(reaching(y[0]))],
        (0, 0.5),
        [s0],
        t_eval=result.t,
        method="LSODA",
        rtol=1e-10,
        atol=1e-12,
    )
    assert np.abs(ode.y[0] - result.surfaces[:, surface]).max() < 1e-5 * (1 + abs(s0))


def test_saturation_and_disturbance_reach_the_plant():
    limits = {"v": [-4, 4], "omega": [-6.2832, 6.2832]}
    disturbance = {"v": "0.2*sin(t)", "omega": "0.1*sin(t)"}
    result = simulate("paper_nsmc", scenario(limits=limits, disturbance=disturbance))
    assert result.commands[:, 0].min() >= -4 and result.commands[:, 0].max() <= 4
    assert np.abs(result.inputs[:, 0]).max() > 4  # the law asked for more
    assert np.allclose(
        result.applied - result.commands,
        np.column_stack([0.2 * np.sin(result.t), 0.1 * np.sin(result.t)]),
    )
    assert result.metrics["convergence_time"] is not None


def test_sampled_controller_holds_between_samples():
    result = simulate("paper_bsmc", scenario(duration=1.0, sample_time=0.01))
    commands = result.inputs[:, 0]
    for k in range(0, 1000, 10):
        assert np.all(commands[k : k + 10] == commands[k])
    assert commands[10] != commands[9]


def test_sampled_controller_states_step_like_the_generated_c():
    # the C _step: u from the current states, then c += dt * rate, once per call
    result = simulate("paper_pid", scenario(duration=1.0, sample_time=0.01))
    names = list(smc_design.load_design("paper_pid").derive().controller_states)
    ix = result.controller_states[:, names.index("ix")]
    x_e = result.states[:, 0]
    for k in range(0, 990, 10):
        assert np.all(ix[k + 1 : k + 11] == ix[k + 1])
        assert ix[k + 1] - ix[k] == pytest.approx(0.01 * x_e[k], rel=1e-12, abs=1e-15)


def test_measurement_noise_is_reproducible():
    noisy = {"std": {"x_e": 0.01, "theta_e": 0.02}, "seed": 4}
    a = simulate("paper_nsmc", scenario(duration=1.0, noise=noisy))
    b = simulate("paper_nsmc", scenario(duration=1.0, noise=noisy))
    c = simulate("paper_nsmc", scenario(duration=1.0, noise={**noisy, "seed": 5}))
    assert np.array_equal(a.inputs, b.inputs) and not np.array_equal(a.inputs, c.inputs)


def test_heading_error_is_wrapped():
    result = simulate("paper_nsmc", scenario(duration=0.5, robot_pose=[1, 1, -4]))
    assert result.states[0, 2] == pytest.approx(6 - 2 * math.pi)
    assert np.all(np.abs(result.states[:, 2]) <= math.pi)


def test_divergence_names_the_time_and_the_state():
    design = smc_design.load_design(
        {
            "name": "runaway",
            "model": {"states": ["e"], "inputs": ["u"], "dynamics": ["e**2 + u"]},
            "law": {"u": "0"},
            "scenario": {"duration": 2.0, "dt": 0.001, "initial_state": [1.0]},
        }
    )
    with pytest.raises(SimulationError, match=r"runaway diverged at t = 1\.00\d* s: e = ") as err:
        simulate(design)
    assert "numerical" not in str(err.value)  # e' = e^2 escapes by itself: no dt advice


def test_a_step_too_large_for_the_loop_is_named_with_a_step_that_works():
    far = scenario(robot_pose=[-8, 6, 2.5], duration=0.05)
    with pytest.raises(SimulationError, match=r"numerical divergence; use dt < ") as err:
        simulate("paper_nsmc", far)
    suggested = float(str(err.value).rsplit("dt < ", 1)[1].split(" s")[0])
    dt = 2.0 ** -math.ceil(math.log2(1 / suggested))  # below it, and divides 1/16 s exactly
    result = simulate("paper_nsmc", scenario(robot_pose=[-8, 6, 2.5], duration=0.0625, dt=dt))
    assert np.isfinite(result.states).all()


def test_a_sampled_loop_that_blows_up_gets_no_dt_advice():
    # the controller period, not the RK4 step, shapes a sampled loop
    far = scenario(robot_pose=[-8, 6, 2.5], duration=0.05, sample_time=0.01)
    with pytest.raises(SimulationError, match=r"diverged at t = ") as err:
        simulate("paper_nsmc", far)
    assert "numerical" not in str(err.value)


def test_custom_model_with_references_tracks():
    design = smc_design.load_design(
        {
            "name": "pendulum",
            "model": {
                "states": ["e1", "e2"],
                "inputs": ["u"],
                "references": ["w"],
                "dynamics": ["e2", "-w**2*sin(e1) + u"],
            },
            "smoothing": {"kind": "tanh", "epsilon": 20},
            "surfaces": [{"expr": "e2 + 2*e1", "reaching": {"law": "exponential", "k": 1, "q": 3}}],
            "scenario": {
                "duration": 6.0,
                "dt": 0.001,
                "initial_state": [1.0, 0.0],
                "references": {"w": "1 + 0.5*sin(t)"},
            },
        }
    )
    result = simulate(design)
    assert np.abs(result.states[-1]).max() < 1e-3
    assert result.poses is None


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"dt": 0}, "scenario.dt"),
        ({"dt": -1e-3}, "scenario.dt"),
        ({"duration": float("inf")}, "scenario.duration"),
        ({"duration": 10.0005}, "scenario.duration"),
        ({"dt": 1e-9}, "scenario.dt"),
        ({"sample_time": 0.0015}, "scenario.sample_time"),
        ({"sample_time": -0.01}, "scenario.sample_time"),
        ({"robot_pose": [1, 2]}, "scenario.robot_pose"),
        ({"reference_pose": [1, 2, "a"]}, "scenario.reference_pose[2]"),
        ({"references": {"v_r": "2"}}, "scenario.references.omega_r"),
        ({"references": {"v_r": "2", "omega_r": "x_e"}}, "scenario.references.omega_r"),
        ({"disturbance": {"vv": "1"}}, "scenario.disturbance.vv"),
        ({"limits": {"v": [4, -4]}}, "scenario.limits.v"),
        ({"limits": {"v": [-4, float("nan")]}}, "scenario.limits.v[1]"),
        ({"noise": {"std": {"x_e": -1}}}, "scenario.noise.std.x_e"),
        ({"noise": {"seed": 1.5}}, "scenario.noise.seed"),
        ({"initial_state": [0, 0, 0]}, "scenario.initial_state"),
        ({"speed": 3}, "scenario.speed"),
    ],
)
def test_bad_scenarios_name_the_field(changes, field):
    with pytest.raises(DesignError) as caught:
        scenario(**changes)
    assert str(caught.value).startswith(f"{field}: ")


def test_simulate_needs_a_scenario():
    design = smc_design.load_design(
        {
            "name": "no_scenario",
            "model": {"builtin": "unicycle"},
            "surfaces": [
                {"expr": "theta_e", "reaching": {"law": "constant", "k": 1}},
                {"expr": "x_e", "reaching": {"law": "constant", "k": 1}},
            ],
        }
    )
    with pytest.raises(DesignError, match=r"^scenario: missing"):
        simulate(design)


def test_a_run_too_long_to_keep_is_refused_before_it_starts(tmp_path, capsys):
    """10^7 steps of paper_nsmc would keep about 4.5 GB of trajectories (it took 15 GB and
    ended in std::bad_alloc): one line naming the duration; a batch that keeps only metrics
    is not limited by it."""
    from smc_design.cli import main
    from smc_design.output.toml_writer import toml_document

    design = smc_design.load_design("paper_nsmc")
    with pytest.raises(DesignError, match=r"^scenario.duration: 10000000 steps .* 4.5 GB"):
        simulate(design, design.scenario.replace(duration=10_000.0))
    document = dict(design.document)
    document["scenario"] = {**document["scenario"], "duration": 10_000.0}
    path = tmp_path / "long.toml"
    path.write_text(toml_document(document))
    assert main(["simulate", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scenario.duration: 10000000 steps" in err[0]
    three_thousand = design.scenario.replace(duration=3000.0)  # 1.3 GB a run
    with pytest.raises(DesignError, match=r"^keep: 2 runs of 3000000 steps"):
        smc_design.simulate_batch(design, [three_thousand] * 2, keep=True)


def test_the_step_size_hint_is_taken_just_before_the_blow_up():
    """omega_r jumping from -1 to 1 at t = 1 s makes paper_nsmc run away at 1.001 s; the hint
    named the stiff start at t = 0 s, which RK4 had come through."""
    document = json.loads(json.dumps(smc_design.load_design("paper_nsmc").document))
    document["scenario"].update(
        {"duration": 1.2, "references": {"v_r": "2", "omega_r": "sign(t - 1)"}}
    )
    with pytest.raises(smc_design.SimulationError) as caught:
        smc_design.simulate(smc_design.load_design(document))
    message = str(caught.value)
    assert "diverged at t = 1.001 s" in message
    assert "at t = 1 s the closed loop's fastest mode" in message


@pytest.mark.parametrize(
    ("states", "words"),
    [
        (
            ["u_applied", "e2"],
            "'u_applied' would be both the state u_applied and input u's applied",
        ),
        (["u_cmd", "e2"], "'u_cmd' would be both the state u_cmd and input u's command"),
    ],
)
def test_a_state_named_like_a_csv_column_is_refused_by_its_field(states, words):
    """A state named u_applied beside input u: its CSV column held the applied command,
    silently (the columns were a dict by name)."""
    first, second = states
    design = smc_design.load_design(
        {
            "name": "clash",
            "model": {"states": states, "inputs": ["u"], "dynamics": [second, "u"]},
            "parameters": {"lam": 2.0},
            "surfaces": [
                {
                    "expr": f"{second} + lam*{first}",
                    "reaching": {"law": "exponential", "k": 2, "q": 3},
                }
            ],
            "scenario": {"duration": 0.1, "dt": 0.001, "initial_state": [0.5, 0.0]},
        }
    )
    with pytest.raises(smc_design.DesignError, match=words) as caught:
        smc_design.simulate(design)
    assert caught.value.field == "model.states"


def test_the_csv_has_one_column_per_signal_with_its_values(tmp_path):
    result = smc_design.simulate(smc_design.load_design("pendulum_levant"))
    path = result.to_csv(tmp_path / "run.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert len(header) == len(set(header)) == len(result.columns())
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    assert np.allclose(table[:, header.index("e1")], result.states[:, 0], rtol=1e-9, atol=1e-12)
    assert np.allclose(table[:, header.index("u_applied")], result.applied[:, 0], rtol=1e-9)
    assert np.allclose(
        table[:, header.index("e2_estimate")], result.estimate("e2"), rtol=1e-9, atol=1e-12
    )


@pytest.mark.parametrize("name", ["pendulum_levant", "paper_pid"])
def test_simulate_from_several_threads_gives_the_sequential_results(name):
    """The cached loop's CasADi buffers were bound to one run's memory at a time, but shared
    by every thread: 16-25 of 120 concurrent runs differed, some 'diverged at t = 0 s', and
    the process sometimes aborted (munmap_chunk)."""
    from concurrent.futures import ThreadPoolExecutor

    design = smc_design.load_design(name)
    design = smc_design.load_design(
        {**design.document, "scenario": {**design.document["scenario"], "duration": 0.5}}
    )
    expected = simulate(design).states
    with ThreadPoolExecutor(4) as pool:
        runs = list(pool.map(lambda _: simulate(design).states, range(16)))
    assert all(np.array_equal(states, expected) for states in runs)


def test_a_figure_the_run_does_not_have_is_a_design_error_naming_which():
    """plot('nope') and plot('estimates') of a state-feedback run raised a bare ValueError."""
    result = simulate(
        smc_design.load_design(
            {
                **smc_design.load_design("paper_pid").document,
                "scenario": {
                    **smc_design.load_design("paper_pid").document["scenario"],
                    "duration": 0.2,
                },
            }
        )
    )
    for which in ("nope", "estimates"):
        with pytest.raises(DesignError) as caught:
            result.plot(which)
        assert caught.value.field == "which"


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"dt": 0}, "scenario.dt"),
        ({"dt": float("nan")}, "scenario.dt"),
        ({"duration": -1.0}, "scenario.duration"),
        ({"dt": 0.003}, "scenario.duration"),  # 10 s is not a whole number of 3 ms
        ({"sample_time": 0.0015}, "scenario.sample_time"),
        ({"robot_pose": (1.0, 2.0)}, "scenario.robot_pose"),
        ({"robot_pose": (1.0, float("inf"), 0.0)}, "scenario.robot_pose[1]"),
        ({"limits": {"v": (1.0, -1.0)}}, "scenario.limits.v"),
        ({"noise": {"x_e": -0.1}}, "scenario.noise.std.x_e"),
        ({"noise_seed": -1}, "scenario.noise.seed"),
        ({"integrator": "euler2"}, "scenario.integrator"),
        ({"references": {"v_r": "2"}}, "scenario.references.v_r"),
    ],
)
def test_a_replaced_scenario_is_checked_as_a_parsed_one(changes, field):
    """Scenario.replace(dt=0) gave a scenario whose first use ended in ZeroDivisionError."""
    scenario = smc_design.load_design("paper_nsmc").scenario
    with pytest.raises(DesignError) as caught:
        scenario.replace(**changes)
    assert caught.value.field == field


def test_a_valid_replacement_keeps_every_other_field():
    scenario = smc_design.load_design("paper_nsmc").scenario
    changed = scenario.replace(dt=0.002, robot_pose=(0.5, 0.5, 0.0), sample_time=0.004)
    assert (changed.dt, changed.robot_pose, changed.sample_time) == (0.002, (0.5, 0.5, 0.0), 0.004)
    assert changed.references == scenario.references and changed.steps == 5000


def test_a_step_that_cannot_resolve_the_reaching_law_is_warned_about():
    """k = 1e6 with sign at dt = 1 ms: one step moves s by 1000 from |s0| = 3.5, and the run
    reported a max error 280 times the loop's with exit code 0 and no word."""
    from smc_design.simulation import ResolutionWarning

    def pendulum(k: float) -> smc_design.Design:
        return smc_design.load_design(
            {
                "name": "stiff",
                "model": {
                    "states": ["e1", "e2"],
                    "inputs": ["u"],
                    "dynamics": ["e2", "-9.81/0.5*sin(e1) + u/(2*0.25)"],
                },
                "parameters": {"c": 3.0, "k": k},
                "surfaces": [
                    {"expr": "e2 + c*e1", "reaching": {"law": "exponential", "k": "k", "q": 5}}
                ],
                "scenario": {"duration": 0.2, "dt": 0.001, "initial_state": [1.0, 0.5]},
            }
        )

    with pytest.warns(ResolutionWarning, match=r"moves s1 by about 1e\+03 around it"):
        smc_design.simulate(pendulum(1e6))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", ResolutionWarning)
        smc_design.simulate(pendulum(10.0))  # 0.01 per step: resolved
