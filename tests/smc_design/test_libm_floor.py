"""The libm floor counts the calls a compiled step makes and replays them (no timing asserted:
only that every call is seen, once, and that the replay covers all of them)."""

from __future__ import annotations

import shutil

import casadi
import numpy as np
import pytest

from smc_design.studies import LIBM_FUNCTIONS, LibmFloor, step_libm_floor

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")


def _step() -> casadi.Function:
    """A step of NativeBatch's form with one pow, one tanh and one sin per step."""
    z, t, w, update, p = (casadi.SX.sym(n) for n in ("z", "t", "w", "update", "p"))
    rate = casadi.sin(z + t) * casadi.fabs(z) ** p + casadi.tanh(w)
    return casadi.Function(
        "step_metrics", [z, t, w, update, p], [z + 1e-3 * rate * update, casadi.fabs(z)]
    )


def test_every_call_of_a_run_is_counted_and_replayed():
    steps = 250
    floor = step_libm_floor(
        _step(), np.array([0.4]), np.array([1.5]), np.ones(steps), 1e-3, np.zeros((steps, 1))
    )
    assert floor.steps == steps
    assert floor.calls == {"pow": steps, "sin": steps, "tanh": steps}
    assert floor.calls_per_step == {"pow": 1.0, "sin": 1.0, "tanh": 1.0}
    assert set(floor.seconds) == set(floor.calls)
    assert all(s > 0 for s in floor.seconds.values())
    assert floor.step_s == pytest.approx(sum(floor.seconds.values()) / steps)


def test_a_run_without_noise_and_a_second_floor_start_from_nothing():
    """The record is emptied after each floor: a second library's counts are its own."""
    first = step_libm_floor(_step(), np.array([0.1]), np.array([2.0]), np.ones(10), 1e-3)
    second = step_libm_floor(_step(), np.array([0.1]), np.array([2.0]), np.ones(30), 1e-3)
    assert first.calls["pow"] == 10 and second.calls["pow"] == 30


def test_a_step_without_libm_calls_has_a_floor_of_zero():
    z, t, w, update, p = (casadi.SX.sym(n) for n in ("z", "t", "w", "update", "p"))
    step = casadi.Function("step_metrics", [z, t, w, update, p], [z * p + w, z])
    floor = step_libm_floor(step, np.array([1.0]), np.array([0.5]), np.ones(5), 1e-3)
    assert floor.calls == {} and floor.step_s == 0.0 and floor.summary() == ""


def test_the_table_names_each_form_of_call():
    assert set(LIBM_FUNCTIONS.values()) == {"unary", "binary", "sincos"}
    assert LibmFloor(4, {"sin": 4, "pow": 8}).summary() == "2 pow, 1 sin"
