"""Processor in the loop: the generated controller on its board, in closed loop with the plant
simulated here, over the framed serial link; and the faults of that link."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

import smc_design
from codegen.firmware import BOARDS, board_of, build_firmware
from codegen.link import Link, LinkError, crc16, frame
from codegen.package import generate
from codegen.pil import _controller, board_vectors, pil
from smc_design.core import DesignError, ToolchainError
from smc_design.studies import ControllerReply, run_external, sampled

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def _needs(target: str) -> None:
    missing = board_of(target).missing_tools()
    if missing:
        pytest.skip(f"{target} needs {', '.join(missing)} (CI installs them)")


def test_frames_carry_a_crc16_ccitt_false() -> None:
    assert crc16(b"123456789") == 0x29B1  # the standard check value
    data = frame("S", b"\x01\x02")
    assert data[:2] == b"\xa5\x5a" and data[2:3] == b"S"
    assert int.from_bytes(data[-2:], "little") == crc16(data[2:-2])


def test_the_python_law_outside_the_loop_is_the_simulation() -> None:
    """`run_external` with the law itself as the controller outside gives the design's own
    sampled simulation: the loop outside is the same loop."""
    design = smc_design.load_design("paper_nsmc")
    law = design.derive().vectorized()

    class Law:
        def start(self, reading: np.ndarray) -> np.ndarray:
            return np.zeros(0)

        def step(self, k, dt, reading, reference):  # type: ignore[no-untyped-def]
            return ControllerReply(0, law(reading[None, :], reference[None, :])[0], np.zeros(0))

    scenario = sampled(design.scenario).replace(duration=0.5)
    outside = run_external(design, Law(), scenario)
    simulated = smc_design.simulate(design, scenario)
    assert np.max(np.abs(outside.result.states - simulated.states)) < 1e-12
    assert np.max(np.abs(outside.result.inputs - simulated.inputs)) < 1e-9
    # A metric the short run never reaches (a convergence time) is None in both runs.
    assert outside.result.metrics.keys() == simulated.metrics.keys()
    for name, value in simulated.metrics.items():
        if value is None:
            assert outside.result.metrics[name] is None, name
        else:
            assert outside.result.metrics[name] == pytest.approx(value, rel=1e-9, abs=1e-12), name


@pytest.mark.parametrize("name", ["paper_nsmc", "paper_nsmc_sta", "pendulum_levant"])
def test_host_in_the_loop_matches_the_law_within_rounding(name: str) -> None:
    report = pil(name, "host", "double", duration=0.4)
    assert report.check["passed"], report.check["failures"]
    assert report.check["compared"] == report.check["steps"] == report.run.codes.size
    assert report.check["refused"] == 0
    assert report.metrics_agree and report.passed
    assert max(report.deviations["sil"].values()) == 0.0  # the same C, the same machine
    data = report.to_dict()
    json.dumps(data, allow_nan=False)
    assert data["cost"]["unit"] == "ns" and data["stack"]["frame"] > 0


@pytest.fixture(scope="module")
def host_firmware(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    design = smc_design.load_design("paper_nsmc_sta")
    package = generate(design.derive(), "double")
    folder = tmp_path_factory.mktemp("pil_host")
    return design, package, build_firmware(package, board_of("host"), folder)


def _short(design: smc_design.Design) -> smc_design.Scenario:
    return sampled(design.scenario).replace(duration=0.05)


def _run_with_fault(host_firmware, fault, timeout: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    """The host firmware in the loop with ``fault(link, k)`` done before each step's request."""
    design, package, firmware = host_firmware
    controller = _controller(package, firmware, name="host")
    controller.link.timeout = timeout

    def before_request(k: int, reading: np.ndarray) -> np.ndarray:
        fault(controller.link, k)
        return reading

    controller.fault = before_request
    try:
        run_external(design, controller, _short(design))
    finally:
        controller.link.close()


def test_a_corrupted_request_is_refused_by_the_target_and_named(host_firmware) -> None:  # type: ignore[no-untyped-def]
    def corrupt(link: Link, k: int) -> None:
        link.corrupt_next = k == 7

    with pytest.raises(
        LinkError, match=r"step 7 was refused by the target \(it failed its checksum"
    ):
        _run_with_fault(host_firmware, corrupt)


def test_a_lost_request_is_a_timeout_that_names_the_step(host_firmware) -> None:  # type: ignore[no-untyped-def]
    def drop(link: Link, k: int) -> None:
        link.drop_next = k == 4

    # nothing will ever come: the verdict does not depend on how long is waited
    with pytest.raises(LinkError, match=r"no answer to step 4 within 0.5 s"):
        _run_with_fault(host_firmware, drop, timeout=0.5)


def test_a_corrupted_reply_is_an_error_not_a_held_command() -> None:
    """A reply whose bytes changed on the way fails its checksum: the host says so."""
    script = (
        "import sys\n"
        "from codegen.link import frame\n"
        "sys.stdin.buffer.read(7)\n"
        "bad = bytearray(frame('H', bytes(10)))\n"
        "bad[5] ^= 1\n"
        "sys.stdout.buffer.write(bytes(bad)); sys.stdout.flush()\n"
        "sys.stdin.buffer.read()\n"
    )
    with (
        Link([sys.executable, "-c", script], "<f8", 30.0, "fake") as link,
        pytest.raises(LinkError, match="the reply to the greeting failed its checksum"),
    ):
        link.hello()


def test_a_target_that_exits_is_named_with_its_step(host_firmware) -> None:  # type: ignore[no-untyped-def]
    def kill(link: Link, k: int) -> None:
        if k == 3:
            link.process.kill()
            link.process.wait()

    with pytest.raises(LinkError, match=r"host (exited with code -9|closed its output) at step 3"):
        _run_with_fault(host_firmware, kill)


def test_refused_steps_apply_zero_and_are_counted() -> None:
    """A failed sensor (NaN) at steps 10-12: the C refuses (code 1), the loop applies u = 0
    there as the ABI says, and the report counts the steps; the check calls them undefined."""

    def failed_sensor(k: int, reading: np.ndarray) -> np.ndarray:
        return np.full_like(reading, math.nan) if 10 <= k <= 12 else reading

    report = pil("paper_nsmc", "host", "double", duration=0.1, fault=failed_sensor)
    codes = report.run.codes
    assert codes[10:13].tolist() == [1, 1, 1] and np.count_nonzero(codes) == 3
    assert np.all(report.run.commands[10:13] == 0.0)
    assert report.check["refused"] == 3 and report.check["undefined"] == 3
    assert report.check["passed"]
    assert "3 steps refused (u = 0 applied)" in report.describe()


def test_a_missing_emulator_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    import codegen.firmware as firmware

    real_which = shutil.which
    monkeypatch.setattr(
        firmware.shutil,
        "which",
        lambda tool: None if tool == "qemu-system-arm" else real_which(tool),
    )
    with pytest.raises(ToolchainError, match="cortex-m0 needs qemu-system-arm"):
        pil("paper_nsmc", "cortex-m0", "float", duration=0.01)


def test_bad_requests_are_refused_by_name() -> None:
    with pytest.raises(DesignError, match=r"^real: avr offers float only"):
        pil("paper_nsmc", "avr", "double")
    with pytest.raises(DesignError, match=r"^target: unknown target 'pic16'"):
        pil("paper_nsmc", "pic16")
    with pytest.raises(DesignError, match=r"^duration: "):
        pil("paper_nsmc", "host", "double", duration=-1.0)
    with pytest.raises(DesignError, match=r"^margin: "):
        pil("paper_nsmc", "host", "double", margin=1.5)
    longer = r"^duration: 10.5 s is longer than the scenario \(scenario.duration = 10 s\)"
    with pytest.raises(DesignError, match=longer):
        pil("paper_nsmc", "host", "double", duration=10.5)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["pil", "paper_nsmc", "--target", "host", "--duration", "20"], "--duration: 20.0 s is"),
        (["run", "paper_nsmc", "--target", "host", "--pil-duration", "20"], "--pil-duration: 20.0"),
        (["run", "paper_nsmc", "--target", "host", "--pil-duration", "-1"], "--pil-duration: -1.0"),
        (["pil", "paper_nsmc", "--target", "host", "--margin", "1.5"], "--margin: 1.5 must be"),
    ],
)
def test_a_board_run_longer_than_the_scenario_is_refused_before_any_work(
    tmp_path, capsys, arguments, message
) -> None:  # type: ignore[no-untyped-def]
    from smc_design.cli import main

    out = tmp_path / "out"
    assert main([*arguments, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # refused before the run made its folder


def test_cli_pil_json_and_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("the user's")
    done = subprocess.run(
        [sys.executable, "-m", "smc_design.cli", "pil", "paper_nsmc", "--target", "host",
         "--real", "double", "--duration", "0.2", "--out", str(out), "--json"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    for key in ("check", "deviation", "metrics", "cost", "fit", "stack", "sizes", "passed"):
        assert key in data
    names = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert names == ["mine.txt", "pil.json", "pil.png", "pil_cost.png"]
    assert (out / "mine.txt").read_text() == "the user's"
    refused = subprocess.run(
        [sys.executable, "-m", "smc_design.cli", "pil", "paper_nsmc", "--target", "avr",
         "--real", "double"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert refused.returncode == 2 and "--real: avr offers float only" in refused.stderr
    for flag, value, said in (("--duration", "0", "> 0"), ("--margin", "1", "[0, 1)")):
        bad = subprocess.run(
            [sys.executable, "-m", "smc_design.cli", "pil", "paper_nsmc", "--target", "host",
             flag, value],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert bad.returncode == 2 and f"error: {flag}: " in bad.stderr and said in bad.stderr


BOARD_RUNS = [
    (target, name)
    for target in ("cortex-m4", "cortex-m0", "avr")
    for name in ("paper_nsmc", "paper_nsmc_sta", "pendulum_levant")
]


@pytest.mark.slow
@pytest.mark.parametrize(("target", "name"), BOARD_RUNS)
def test_on_the_board_in_the_loop(target: str, name: str) -> None:
    """The done-when of processor in the loop: on each board the commands are the law's within
    the rounding bound at the board's own inputs, the metrics agree with SIL, and the cost,
    the rate it fits, the stack and the sizes are reported."""
    _needs(target)
    report = pil(name, target, "float", duration=0.3)
    assert report.check["passed"], report.check["failures"]
    assert report.check["refused"] == 0
    assert report.metrics_agree
    cost = report.cost
    assert cost.unit == BOARDS[target].counts
    assert 0 < cost.low <= cost.mean <= cost.high
    fit = report.fit()
    assert fit["max_rate_hz"] == pytest.approx(
        (1 - report.margin) * BOARDS[target].clock_hz / cost.high
    )
    assert report.stack["painted"] >= report.stack["frame"] > 0
    controller, firmware = report.sizes["controller"], report.sizes["firmware"]
    assert 0 < controller["flash"] < firmware["flash"] <= BOARDS[target].memory[0]
    assert f"{cost.unit} (min/mean/max)" in report.describe()


@pytest.mark.slow
def test_cycle_counts_of_the_avr_are_exact_and_repeatable() -> None:
    """simavr counts cycles: the same run twice gives the same count at every step."""
    _needs("avr")
    first = pil("paper_nsmc", "avr", "float", duration=0.05)
    again = pil("paper_nsmc", "avr", "float", duration=0.05)
    assert np.array_equal(first.cost.per_step, again.cost.per_step)


@pytest.mark.slow
@pytest.mark.parametrize("target", ["cortex-m0", "avr"])
def test_codegen_target_runs_the_test_vectors_on_the_board(target: str) -> None:
    _needs(target)
    law = smc_design.load_design("paper_nsmc_sta").derive()
    report = board_vectors(target, generate(law, "float"), law)
    assert report["available"] and report["codes_match"]
    assert report["vectors"] == 64 and report["max_rel_err"] < 1e-4


# a pendulum whose design name and gains meet the firmware's and the headers' names: the
# firmware's own identifiers are pil_* and never <name>_step, <name>_state, ...
HOSTILE_PENDULUM = {
    "name": "pil_last",
    "description": "a pendulum with names that are C macros and keywords",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "references": [],
        "dynamics": ["e2", "-INT_MAX*sin(e1) + u"],
    },
    "parameters": {"INT_MAX": 9.81, "M_PI": 4.0, "new": 8.0, "BUFSIZ": 0.05},
    "surfaces": [
        {
            "expr": "e2 + M_PI*e1 + integral(e1)",
            "reaching": {"law": "exponential", "k": "new", "q": 2.0},
        }
    ],
    "smoothing": {"kind": "tanh", "epsilon": "BUFSIZ"},
    "scenario": {
        "initial_state": [0.6, 0.0],
        "duration": 2.0,
        "dt": 0.001,
        "sample_time": 0.002,
        "limits": {"u": [-40, 40]},
    },
}


@pytest.mark.parametrize("target", ["host", pytest.param("avr", marks=pytest.mark.slow)])
def test_a_pendulum_with_hostile_names_runs_in_the_loop(target: str) -> None:
    _needs(target)
    design = smc_design.load_design(HOSTILE_PENDULUM)
    report = pil(design, target, "float", duration=1.0)
    assert report.check["passed"], report.check["failures"]
    assert report.metrics_agree
    assert report.run.result.metrics["max_error"] == pytest.approx(
        report.simulation.metrics["max_error"], rel=1e-3
    )
    assert report.run.sample_time == 0.002 and report.run.codes.size == 501


def test_the_record_of_a_held_stateful_controller_is_the_laws() -> None:
    """Sampled every second step, with an integral state: the C outside the loop gives the
    record of the law's own loop (surfaces and controller states at every step, the held
    steps included)."""
    design = smc_design.load_design(HOSTILE_PENDULUM)
    report = pil(design, "host", "double", duration=0.5)
    mine, law = report.run.result, report.simulation
    assert np.max(np.abs(mine.controller_states - law.controller_states)) < 1e-12
    assert np.max(np.abs(mine.surfaces - law.surfaces)) < 1e-9
