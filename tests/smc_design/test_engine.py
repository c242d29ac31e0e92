"""The closed-loop engine: plants written once, plant mismatch, metrics that fit the design,
integrators as table rows, named layouts."""

from __future__ import annotations

import math

import casadi
import numpy as np
import pytest

import smc_design
from smc_design.cli import main
from smc_design.core.integrators import METHODS, ExplicitRungeKutta
from smc_design.simulation.batch import simulate_batch
from smc_design.simulation.loop import ClosedLoop
from smc_design.simulation.metrics import (
    accumulator_layout,
    accumulator_start,
    accumulator_step,
    blown_up,
    compute_metrics,
    metrics_from_accumulator,
)

PENDULUM = {
    "name": "pendulum",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "references": ["w"],
        "dynamics": ["e2", "-g/l*sin(e1) + u/(m*l**2)"],
        "units": {"e1": "rad", "e2": "rad/s", "u": "N m"},
    },
    "parameters": {"g": 9.81, "l": 0.5, "m": 1.0, "k": 4.0, "c": 3.0},
    "surfaces": [{"expr": "e2 + c*e1", "reaching": {"law": "exponential", "k": "k", "q": 2}}],
    "smoothing": {"kind": "tanh", "epsilon": 20},
    "scenario": {
        "duration": 4.0,
        "dt": 0.001,
        "initial_state": [1.0, 0.0],
        "references": {"w": "0"},
    },
    "metrics": {"errors": ["e1"], "tolerance": 0.01},
}


def pendulum(**changes: object) -> smc_design.Design:
    return smc_design.load_design({**PENDULUM, **changes})


# -- integrators ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "method", [m for m in METHODS.values() if isinstance(m, ExplicitRungeKutta)], ids=str
)
def test_every_explicit_method_has_its_order(method):
    """The contract of a tableau row: on z' = -z + sin t the global error falls as dt^order."""

    def rates(z, t):
        return -z + casadi.sin(t)

    def solve(steps: int) -> float:
        z, dt = 1.0, 1.0 / steps
        for k in range(steps):
            z = float(method.step(rates, casadi.DM(z), k * dt, dt))
        return z

    exact = 1.5 * math.exp(-1.0) + 0.5 * (math.sin(1.0) - math.cos(1.0))
    errors = [abs(solve(n) - exact) for n in (20, 40)]
    assert math.log2(errors[0] / errors[1]) == pytest.approx(method.order, abs=0.2)
    assert sum(method.b) == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["euler", "heun", "rk4"])
def test_the_integrator_is_chosen_by_name_and_converges_to_the_same_loop(name):
    base = smc_design.simulate(pendulum())
    other = pendulum(scenario={**PENDULUM["scenario"], "integrator": name, "dt": 0.0005})
    result = smc_design.simulate(other)
    tolerance = {"euler": 2e-3, "heun": 1e-5, "rk4": 1e-8}[name]
    assert np.abs(result.states[::2] - base.states).max() < tolerance


@pytest.mark.slow
def test_the_adaptive_method_gets_through_the_stiff_case_and_equals_radau():
    from scipy.integrate import solve_ivp

    design = smc_design.load_design("paper_nsmc")
    table = {**design.document["scenario"], "duration": 2.0, "robot_pose": [-8, 6, 2.5]}
    stiff = smc_design.parse_scenario(table, design.model)
    with pytest.raises(smc_design.SimulationError, match=r"numerical divergence.*cvodes"):
        smc_design.simulate(design, stiff)
    adaptive = smc_design.parse_scenario(
        {**table, "integrator": "cvodes", "rtol": 1e-10, "atol": 1e-12}, design.model
    )
    loop = ClosedLoop.of(design, adaptive)
    states, _ = loop.run()
    p = loop.law.parameter_vector()
    z, t = casadi.SX.sym("z", loop.n_state), casadi.SX.sym("t")
    jacobian = casadi.Function("J", [z, t], [casadi.jacobian(loop.rates(z, t, p), z)])
    reference = solve_ivp(
        lambda tt, zz: np.asarray(loop.rates(zz, tt, p)).ravel(),
        (0.0, 2.0),
        loop.initial_state(),
        method="Radau",
        t_eval=loop.time_grid(),
        rtol=1e-11,
        atol=1e-12,
        jac=lambda tt, zz: np.asarray(jacobian(zz, tt)),
    )
    assert reference.status == 0
    assert np.abs(reference.y - states).max() < 1e-6
    whole = smc_design.parse_scenario(
        {**table, "duration": 10.0, "integrator": "cvodes"}, design.model
    )
    assert smc_design.simulate(design, whole).metrics["convergence_time"] < 5


def test_batch_and_tuning_support_a_method_or_refuse_it_by_name():
    table = {**PENDULUM["scenario"], "integrator": "cvodes"}
    design = pendulum(scenario=table)
    batch = simulate_batch(design, parameters=[{"k": 4.0}, {"k": 8.0}])
    single = smc_design.simulate(design, parameters={"k": 8.0})
    assert batch.metrics["itae"][1] == pytest.approx(single.metrics["itae"], rel=1e-12)
    with pytest.raises(smc_design.DesignError, match=r"scenario\.integrator: cvodes cannot be"):
        smc_design.tune(pendulum(scenario=table, tuning={"parameters": {"k": [1, 10]}}), budget=1)


# -- plants -----------------------------------------------------------------------------------


def test_the_unicycle_plant_is_the_one_definition_behind_the_error_model():
    """d/dt of the plant's error map along the plant's rates is the error model's dynamics."""
    model = smc_design.unicycle()
    plant = model.plant
    errors = plant.errors.subs({}, simultaneous=True)
    rng = np.random.default_rng(3)
    for _ in range(5):
        z = dict(zip(plant.states, rng.uniform(-2, 2, 6)))
        u = dict(zip(plant.inputs, rng.uniform(-2, 2, 2)))
        r = dict(zip(plant.references, [*rng.uniform(0.5, 2, 2), 0.0, 0.0]))
        point = {**z, **u, **r}
        rates = plant.rates.xreplace(point)
        derivative = [
            sum(
                float(e.diff(s).xreplace(point)) * float(rate)
                for s, rate in zip(plant.states, rates)
            )
            for e in errors
        ]
        e_values = dict(zip(model.states, (float(e.xreplace(point)) for e in errors)))
        expected = [float(f.xreplace({**e_values, **u, **r})) for f in model.dynamics]
        assert np.allclose(derivative, expected, atol=1e-9)


def test_a_custom_model_with_unicycle_names_runs_its_own_dynamics():
    lookalike = {
        "name": "lookalike",
        "model": {
            "states": ["x_e", "y_e", "theta_e"],
            "inputs": ["v", "omega"],
            "references": ["v_r", "omega_r"],
            "dynamics": ["-x_e + v", "-y_e", "omega - omega_r"],
        },
        "law": {"v": "0", "omega": "omega_r"},
        "scenario": {
            "duration": 1.0,
            "dt": 0.001,
            "initial_state": [1.0, 1.0, 0.5],
            "references": {"v_r": "2", "omega_r": "1"},
        },
    }
    result = smc_design.simulate(smc_design.load_design(lookalike))
    assert result.poses is None and result.plant_state_names == ["x_e", "y_e", "theta_e"]
    assert result.states[-1, 0] == pytest.approx(math.exp(-1.0), rel=1e-9)
    assert result.states[-1, 2] == pytest.approx(0.5, abs=1e-12)


def test_plant_mismatch_changes_the_plant_only():
    nominal = pendulum()
    heavier = pendulum(plant={"parameters": {"m": 1.3}})
    assert heavier.derive().inputs == nominal.derive().inputs  # the controller keeps m = 1
    a, b = smc_design.simulate(nominal), smc_design.simulate(heavier)
    assert not np.allclose(a.states, b.states)
    # the same loop written by hand: the plant with m = 1.3, the law with m = 1
    by_hand = pendulum(
        plant={"dynamics": ["e2", "-g/l*sin(e1) + u/(1.3*l**2)"]},
    )
    c = smc_design.simulate(by_hand)
    assert np.abs(b.states - c.states).max() < 1e-12


def test_plant_dynamics_may_add_an_unmodelled_effect_with_its_own_parameter():
    friction = pendulum(
        plant={"dynamics": ["e2", "-g/l*sin(e1) - b*e2 + u/(m*l**2)"], "parameters": {"b": 0.8}}
    )
    assert "b" not in friction.derive().parameters
    assert friction.plant.parameters == {"b": 0.8}
    assert smc_design.simulate(friction).metrics["convergence_time"] is not None
    tuned = {
        **PENDULUM,
        "plant": friction.document["plant"],
        "tuning": {"parameters": {"b": [0, 1]}},
    }
    with pytest.raises(smc_design.DesignError, match=r"^tuning\.parameters\.b: .*plant only"):
        smc_design.load_design(tuned)


def test_the_python_control_plant_evaluates_the_one_definition():
    from smc_design.synthesis.interop import plant_iosystem

    design = pendulum(plant={"parameters": {"m": 2.0}})
    system = plant_iosystem(design.plant, design.parameters)
    z, u = np.array([0.3, -0.2]), 1.5
    rates = system.updfcn(0.0, z, np.array([u, 0.0, 0.0]), {})
    assert rates[1] == pytest.approx(-9.81 / 0.5 * math.sin(0.3) + u / (2.0 * 0.25))


# -- metrics ----------------------------------------------------------------------------------


PENDULUM_TOML = """
name = "pendulum"
[model]
states = ["e1", "e2"]
inputs = ["u"]
references = ["w"]
dynamics = ["e2", "-g/l*sin(e1) + u/(m*l**2)"]
units = { e1 = "rad", e2 = "rad/s", u = "N m" }
[parameters]
g = 9.81
l = 0.5
m = 1.0
k = 4.0
c = 3.0
[smoothing]
kind = "tanh"
epsilon = 20
[[surfaces]]
expr = "e2 + c*e1"
reaching = { law = "exponential", k = "k", q = 2 }
[scenario]
duration = 4.0
dt = 0.001
initial_state = [1.0, 0.0]
references = { w = "0" }
[metrics]
errors = ["e1"]
tolerance = 0.01
"""


def test_the_pendulum_gets_pendulum_metrics(tmp_path, capsys):
    result = smc_design.simulate(pendulum())
    assert result.tracking.names == ("e1",) and result.tracking.unit == "rad"
    error = np.abs(result.states[:, 0])
    inside = np.nonzero(error >= 0.01)[0][-1] + 1
    assert result.metrics["convergence_time"] == pytest.approx(result.t[inside])
    path = tmp_path / "pendulum.toml"
    path.write_text(PENDULUM_TOML)
    assert main(["simulate", str(path)]) == 0
    text = capsys.readouterr().out
    assert "|e1| < 0.01 rad" in text and "mm" not in text and "x_e" not in text
    assert f"{result.metrics['max_error']:.4g} rad" in text


def test_numpy_metrics_and_the_compiled_accumulator_agree():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 2.0, 401)
    errors = np.stack([np.exp(-3 * t) * rng.uniform(0.5, 2), 0.01 * np.sin(9 * t), t * 0], -1)
    commands = rng.normal(size=(t.size, 2))
    expected = compute_metrics(t, errors, commands, [0, 1], 0.02)
    layout = accumulator_layout(["a", "b"])
    acc_s = casadi.SX.sym("acc", layout.size)
    e_s, u_s, time = casadi.SX.sym("e", 3), casadi.SX.sym("u", 2), casadi.SX.sym("t")
    step = casadi.Function(
        "step",
        [acc_s, e_s, u_s, time],
        [accumulator_step(layout, acc_s, e_s, u_s, e_s, u_s, time, t[1], t[-1], [0, 1], 0.02)],
    )
    acc = accumulator_start(layout, t[1], t[-1])
    for k in range(t.size):
        acc = np.asarray(step(acc, errors[k], commands[k], t[k])).ravel()
    got, bad = metrics_from_accumulator(layout, acc[:, None], t)
    assert np.isinf(bad[0])
    for name, value in expected.items():
        assert got[name][0] == pytest.approx(float(value), rel=1e-9, abs=1e-12), name


def test_one_divergence_criterion_for_single_runs_and_batches():
    """A command that grows past the record limit while the state stays bounded."""
    design = smc_design.load_design(
        {
            "name": "loud",
            "model": {"states": ["e"], "inputs": ["u"], "dynamics": ["1 + 1e-20*u"]},
            "law": {"u": "exp(40*e)"},
            "scenario": {"duration": 1.0, "dt": 0.001, "initial_state": [0.0]},
        }
    )
    with pytest.raises(smc_design.SimulationError, match=r"diverged at t = 0\.63\d* s: u = "):
        smc_design.simulate(design)
    for keep in (True, False):
        batch = simulate_batch(design, keep=keep, compiled=False)
        assert batch.diverged.tolist() == [True]
    assert blown_up(np.array([1e12])).tolist() == [True]


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"scenario": {**PENDULUM["scenario"], "integrator": "rk45"}}, "scenario.integrator"),
        (
            {"scenario": {**PENDULUM["scenario"], "integrator": "cvodes", "rtol": 0}},
            "scenario.rtol",
        ),
        ({"scenario": {**PENDULUM["scenario"], "rtol": 1e-6}}, "scenario.rtol"),
        # rtol = 1e300 ran and reported a max error 40 times rk4's; 1e-300 stopped at once
        # with the loop blamed
        (
            {"scenario": {**PENDULUM["scenario"], "integrator": "cvodes", "rtol": 1e300}},
            "scenario.rtol",
        ),
        (
            {"scenario": {**PENDULUM["scenario"], "integrator": "cvodes", "rtol": 1e-300}},
            "scenario.rtol",
        ),
        (
            {"scenario": {**PENDULUM["scenario"], "integrator": "cvodes", "sample_time": 0.01}},
            "scenario.integrator",
        ),
        ({"metrics": {"errors": ["theta"]}}, "metrics.errors[0]"),
        ({"metrics": {"tolerance": 0}}, "metrics.tolerance"),
        ({"metrics": {"band": 1}}, "metrics.band"),
        ({"plant": {"parameters": {"mass": 2.0}}}, "plant.parameters.mass"),
        ({"plant": {"parameters": {"k": 2.0}}}, "plant.parameters.k"),
        ({"plant": {"dynamics": ["e2"]}}, "plant.dynamics"),
        ({"plant": {"dynamics": ["e2", "os.system(1)"]}}, "plant.dynamics[1]"),
        (
            {"scenario": {k: v for k, v in PENDULUM["scenario"].items() if k != "initial_state"}},
            "scenario.initial_state",
        ),
    ],
)
def test_bad_engine_tables_are_one_line_naming_the_field(changes, field):
    with pytest.raises(smc_design.DesignError) as err:
        pendulum(**changes)
    assert err.value.field == field and "\n" not in str(err.value)


# -- layouts ----------------------------------------------------------------------------------


def test_the_loop_names_its_vectors():
    loop = ClosedLoop.of(smc_design.load_design("paper_pid"))
    assert loop.state_layout.names[:6] == ("x", "y", "theta", "x_r", "y_r", "theta_r")
    assert loop.state_layout.count("controller") == len(loop.law.controller_states) > 0
    nsmc = ClosedLoop.of(smc_design.load_design("paper_nsmc"))
    assert nsmc.record_layout.names[-2:] == ("s1", "s2")
    assert loop.metric_layout.size == loop.n_state + loop.accumulator_layout.size
    start = loop.metric_start()
    assert start[loop.metric_layout.slice("first_bad")][0] > loop.scenario.duration


# -- reaching-law rows with controller states ----------------------------------------------


@pytest.fixture
def integral_row(monkeypatch):
    """A test row with a state of its own: sdot = -k sm(s) - q z, z' = s."""
    from smc_design.synthesis.reaching import REACHING_LAWS, KeySpec, ReachingLawKind

    row = ReachingLawKind(
        "test_integral",
        {"k": KeySpec("gain"), "q": KeySpec("gain")},
        lambda s, v, sm, ops, z: -v["k"][0] * sm - v["q"][0] * z,
        "-k sm(s) - q z, z' = s",
        states=("z",),
        state_rates=lambda s, v, sm, ops, z: (s,),
    )
    monkeypatch.setitem(REACHING_LAWS, row.name, row)
    return row


def test_a_row_with_controller_states_is_derived_simulated_bounded(integral_row):
    surfaces = [{"expr": "e2 + c*e1", "reaching": {"law": "test_integral", "k": 2, "q": 4}}]
    design = pendulum(surfaces=surfaces)
    law = design.derive()
    assert list(law.controller_states) == ["z1"]
    assert str(law.controller_states["z1"]) == "c*e1 + e2"
    assert law.verification.max_relative_error < 1e-9  # sampled over z1 too
    result = smc_design.simulate(design)
    assert result.controller_states.shape == (result.t.size, 1)
    assert result.metrics["convergence_time"] is not None
    from analysis.bounds import compute_bounds

    bounds = compute_bounds(design, delta=0.05)
    values, reasons = bounds.surfaces[0].values, bounds.surfaces[0].reasons
    assert values["t_sim"] is not None and values["t_smoothed"] is None
    assert "controller states" in reasons["t_smoothed"]


def test_a_row_state_that_collides_with_a_declared_name_is_refused(integral_row):
    surfaces = [{"expr": "e2 + z1*e1", "reaching": {"law": "test_integral", "k": 2, "q": 4}}]
    with pytest.raises(smc_design.DesignError, match=r"^surfaces\[0\]\.reaching\.law: .*'z1'"):
        pendulum(surfaces=surfaces, parameters={**PENDULUM["parameters"], "z1": 1.0})


@pytest.mark.slow
@pytest.mark.skipif(not __import__("shutil").which("gcc"), reason="needs gcc")
@pytest.mark.parametrize("backend", ["native", "casadi"])
def test_a_row_with_controller_states_generates_verified_c(integral_row, backend):
    from codegen import verify

    surfaces = [{"expr": "e2 + c*e1", "reaching": {"law": "test_integral", "k": 2, "q": 4}}]
    report = verify(pendulum(surfaces=surfaces).derive(), "double", backend, samples=500)
    assert report.passed, report.failures


def test_an_explicit_law_needs_no_reaching_law():
    design = pendulum(
        surfaces=[{"expr": "e2 + c*e1"}],
        law={"u": "-m*l**2*(k*tanh(20*s1) + c*e2 - g/l*sin(e1))"},
    )
    assert design.surfaces[0].reaching is None
    result = smc_design.simulate(design)
    assert result.surfaces.shape[1] == 1
    from analysis.bounds import compute_bounds

    surface = compute_bounds(design).surfaces[0]
    assert surface.values["t_exact"] is None and "explicitly" in surface.reasons["t_exact"]
    assert surface.values["t_sim"] is not None
    with pytest.raises(smc_design.DesignError, match=r"surfaces\[0\]\.reaching"):
        pendulum(surfaces=[{"expr": "e2 + c*e1"}])


def test_simulate_json_does_not_import_what_it_does_not_use():
    """matplotlib (figures), tomlkit (tuned files), codegen, the tuner and Dask stay out of a
    simulate run's start-up."""
    import subprocess
    import sys

    unused = ["matplotlib", "tomlkit", "codegen", "smc_design.studies.tuning", "dask"]
    code = (
        "import contextlib, io, sys\n"
        "from smc_design.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    assert main(['simulate', 'paper_nsmc', '--json']) == 0\n"
        f"print([m for m in {unused!r} if m in sys.modules])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_a_repeated_simulate_reuses_the_compiled_loop(monkeypatch):
    import smc_design.simulation.loop as simulation

    smc_design.simulate("paper_nsmc")
    built = []
    original = simulation.ClosedLoop.of
    monkeypatch.setattr(
        simulation.ClosedLoop,
        "of",
        classmethod(lambda cls, *a, **k: built.append(a) or original(*a, **k)),
    )
    again = smc_design.simulate("paper_nsmc")  # loaded anew, same content
    assert built == [] and again.metrics["convergence_time"] is not None
    smc_design.simulate(pendulum(parameters={**PENDULUM["parameters"], "k": 4.0625}))
    assert len(built) == 1  # another design: its own loop


def test_the_adaptive_method_names_where_a_loop_escapes_and_stays_quiet(capfd):
    design = smc_design.load_design(
        {
            "name": "runaway",
            "model": {"states": ["e"], "inputs": ["u"], "dynamics": ["e**2 + u"]},
            "law": {"u": "0"},
            "scenario": {
                "duration": 2.0,
                "dt": 0.001,
                "initial_state": [1.0],
                "integrator": "cvodes",
            },
        }
    )
    with pytest.raises(smc_design.SimulationError, match=r"runaway diverged at t = 1 s: e = "):
        smc_design.simulate(design)
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""


@pytest.mark.slow
def test_an_adaptive_method_stopped_by_a_discontinuous_law_says_so():
    design = smc_design.load_design("paper_nsmc_sta")  # sign() on its surfaces
    table = {**design.document["scenario"], "integrator": "cvodes"}
    with pytest.raises(smc_design.SimulationError, match=r"cvodes could not continue past t ="):
        smc_design.simulate(design, smc_design.parse_scenario(table, design.model))
