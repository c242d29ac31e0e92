"""python-control interop: a loop closed with control.interconnect matches simulate()."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import smc_design
from smc_design.synthesis.interop import unicycle_plant_iosystem

pytestmark = pytest.mark.slow

SCENARIO = {
    "duration": 2.0,
    "dt": 1e-3,
    "robot_pose": [1, 1, -1],
    "reference_pose": [2, 1, 2],
    "references": {"v_r": "2", "omega_r": "1"},
}


@pytest.mark.parametrize("name", ["paper_bsmc", "paper_pid"])
def test_interconnected_loop_matches_simulate(name):
    law = smc_design.load_design(name).derive()
    closed = ct.interconnect(
        [unicycle_plant_iosystem(), law.to_iosystem()],
        inplist=["v_r", "omega_r", "v_r_dot", "omega_r_dot"],
        outlist=["x_e", "y_e", "theta_e", "v", "omega"],
    )
    t = np.arange(0, 2.0 + 1e-9, 1e-3)
    signals = np.vstack([2 * np.ones_like(t), np.ones_like(t), 0 * t, 0 * t])
    start = [1, 1, -1, 2, 1, 2] + [0] * len(law.controller_states)
    response = ct.input_output_response(
        closed,
        t,
        signals,
        X0=start,
        solve_ivp_method="RK45",
        solve_ivp_kwargs={"max_step": 1e-3, "rtol": 1e-9, "atol": 1e-11},
    )
    ours = smc_design.simulate(name, smc_design.parse_scenario(SCENARIO, law.model))
    assert np.abs(response.outputs[:3].T - ours.states).max() < 2e-3
    late = t > 0.5
    assert np.abs(response.outputs[3:].T[late] - ours.inputs[late]).max() < 2e-2


def test_law_iosystem_evaluates_the_law():
    law = smc_design.load_design("paper_nsmc").derive()
    system = law.to_iosystem()
    point = {"x_e": 0.2, "y_e": -0.1, "theta_e": 0.3, "v_r": 2.0, "omega_r": 1.0}
    signals = [point.get(n, 0.0) for n in system.input_labels]
    u = system.output(0.0, [], signals)
    assert list(u) == pytest.approx(list(law.evaluate(point).values()), rel=1e-12)


def test_an_implicit_law_is_refused_and_an_observers_law_runs_continuously():
    """to_iosystem() of an implicit super-twisting law or of a Levant output-feedback law
    raised 'ValueError: no CasADi symbol given for T_s'."""
    import json

    document = json.loads(json.dumps(smc_design.load_design("paper_nsmc_sta").document))
    document["controller"] = {"discretization": "implicit"}
    document["smoothing"] = {"kind": "sign"}
    implicit = smc_design.load_design(document).derive()
    with pytest.raises(smc_design.DesignError, match=r"^law: to_iosystem\(\) takes a continuous"):
        implicit.to_iosystem()
    law = smc_design.load_design("pendulum_levant").derive()
    system = law.to_iosystem()
    assert system.input_labels == ["e1"] and system.nstates == len(law.controller_states)
    state, reading = np.array([0.29, -0.1, 0.5]), np.array([0.3])
    function = law.to_casadi()
    expected = function(reading, [], law.parameter_vector(), state, 0.0)[0]
    assert np.allclose(system.output(0.0, state, reading), np.asarray(expected).ravel())
