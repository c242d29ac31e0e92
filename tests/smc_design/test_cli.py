"""The ``smc-design derive`` contract: JSON keys, expressions sympify reads back, exit codes."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
import sympy

import smc_design
from smc_design.cli import main
from smc_design.output.files import RECORD_NAME
from tests import STATELESS_BUILTINS

DERIVE_KEYS = {
    "name",
    "states",
    "inputs",
    "references",
    "parameters",
    "surfaces",
    "partials",
    "decoupling_matrix",
    "singular_when",
}


def derive_json(capsys, design: str) -> dict:
    assert main(["derive", design, "--json"]) == 0
    out = capsys.readouterr().out
    return json.loads(out)


@pytest.mark.parametrize(
    "argv",
    [
        ["robust", "paper_nsmc", "--seed", "1" * 4301],  # past Python's int digits
        ["tune", "paper_nsmc", "--budget", "x" * 5000, "--out", "t.toml"],
    ],
)
def test_a_huge_bad_argument_is_not_echoed_whole(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) < 200
    assert f"({len(argv[3])} characters)" in err and argv[2] in err


@pytest.mark.slow
@pytest.mark.parametrize(
    "design",
    list(STATELESS_BUILTINS),
)
def test_derive_json_has_the_contract_keys(capsys, design):
    payload = derive_json(capsys, design)
    law = smc_design.load_design(design).derive()
    assert payload.keys() >= DERIVE_KEYS
    assert payload["states"] == law.state_names
    assert list(payload["inputs"]) == list(law.inputs)
    assert payload["references"] == law.reference_names
    if law.model.name == "unicycle":
        assert payload["states"] == ["x_e", "y_e", "theta_e"]
        assert list(payload["inputs"]) == ["v", "omega"]
        assert payload["references"] == ["v_r", "omega_r", "v_r_dot", "omega_r_dot"]
    expressions = [
        *payload["inputs"].values(),
        *payload["surfaces"],
        *payload["partials"].values(),
        *(e for row in payload["decoupling_matrix"] for e in row),
        *payload["singular_when"],
    ]
    for text in expressions:
        assert isinstance(sympy.sympify(text), sympy.Expr)


def test_derive_json_shows_the_exact_bsmc_omega(capsys):
    payload = derive_json(capsys, "paper_bsmc")
    omega = sympy.sympify(payload["inputs"]["omega"])
    x_e, y_e, v_r = sympy.symbols("x_e y_e v_r")
    assert "/(v_r*x_e/(v_r**2*y_e**2 + 1) + 1)" in payload["inputs"]["omega"]
    printed = sympy.sympify(derive_json(capsys, "paper_bsmc_eq41")["inputs"]["omega"])
    assert sympy.simplify(omega * (1 + x_e * v_r / (1 + (v_r * y_e) ** 2)) - printed) == 0
    assert payload["singular_when"] == ["v_r**2*y_e**2 + v_r*x_e + 1"]
    assert payload["partials"]["ds2/dy_e"] == "v_r/(v_r**2*y_e**2 + 1)"


def test_derive_text_and_latex(capsys):
    assert main(["derive", "paper_bsmc"]) == 0
    text = capsys.readouterr().out
    assert "singular where v_r**2*y_e**2 + v_r*x_e + 1 = 0" in text and "verified" in text
    assert main(["derive", "paper_nsmc", "--latex"]) == 0
    assert capsys.readouterr().out.startswith("\\begin{aligned}")


@pytest.mark.parametrize(
    "argv",
    [
        ["derive"],
        ["derive", "nope"],
        ["frobnicate"],
        ["derive", "paper_nsmc", "--json", "--latex"],
        ["bench", "--only", "nope"],
        ["bench", "--cap", "0"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(capsys, argv):
    assert main(argv) == 2
    captured = capsys.readouterr()
    # stdout: nothing, or with --json the error as its one object
    assert captured.out == "" or json.loads(captured.out)["error"]["exit"] == 2
    assert captured.err.count("\n") == 1 and captured.err.startswith("smc-design: error: ")


@pytest.mark.slow
def test_console_script_runs_as_a_module():
    result = subprocess.run(
        [sys.executable, "-m", "smc_design", "derive", "paper_nsmc", "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["name"] == "paper_nsmc"


def test_simulate_json_and_files(tmp_path, capsys):
    assert main(["simulate", "paper_nsmc", "--out", str(tmp_path / "run"), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload["metrics"]) == {
        "convergence_time",
        "max_error",
        "itae",
        "effort",
        "chattering",
    }
    names = sorted(p.rsplit("/", 1)[-1] for p in payload["files"])
    assert names == ["errors.png", "inputs.png", "simulation.csv", "surfaces.png", "trajectory.png"]
    header = (tmp_path / "run" / "simulation.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["t", "x", "y", "theta", "x_r", "y_r", "theta_r"]
    assert {"x_e", "theta_e", "v_cmd", "omega_applied", "s1", "s2"} <= set(header)
    assert [p.name for p in (tmp_path / "run").glob(".*")] == [RECORD_NAME]


def test_simulate_divergence_exits_1_with_one_line(tmp_path, capsys):
    design = tmp_path / "runaway.toml"
    design.write_text(
        'name = "runaway"\n[model]\nstates = ["e"]\ninputs = ["u"]\n'
        'dynamics = ["e**2 + u"]\n[law]\nu = "0"\n'
        "[scenario]\nduration = 2.0\ndt = 0.001\ninitial_state = [1.0]\n"
    )
    assert main(["simulate", str(design), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "diverged at t = 1.00" in err
    assert not (tmp_path / "out" / "simulation.csv").exists()


def test_a_reader_that_stops_early_is_not_an_error():
    """`smc-design derive ... --latex | head -1`: the pipe closes while the tool still
    writes (64 kB, what a pipe holds), and the tool ends quietly."""
    process = subprocess.Popen(
        [sys.executable, "-m", "smc_design", "derive", "turtlebot3_nsmc_voltage", "--latex"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    first = process.stdout.readline()
    process.stdout.close()  # as head does once it has its line
    stderr = process.stderr.read().decode()
    process.stderr.close()
    assert process.wait(timeout=120) == 0, stderr
    assert first and stderr == ""


@pytest.mark.parametrize(
    ("argv", "code", "kind"),
    [
        (["codegen", "no_such_design", "--out", "x", "--json"], 2, "bad input"),
        (["derive", "paper_nsmc", "--json", "--no-such-flag"], 2, "bad input"),
        (["robust", "paper_nsmc", "--json", "--samples", "0"], 2, "bad input"),
    ],
)
def test_a_failure_with_json_is_the_one_json_object_on_stdout(argv, code, kind, capsys):
    """A script that parses stdout met an empty string when a --json command failed."""
    assert main(argv) == code
    out, err = capsys.readouterr()
    error = json.loads(out)["error"]
    assert error["exit"] == code and error["kind"] == kind
    assert err.strip() == f"smc-design: error: {error['message']}"


def test_tune_refuses_a_budget_with_a_number_of_generations(tmp_path, capsys):
    """--budget with --generations was accepted and the budget silently ignored (the docs
    say 'Not with --generations')."""
    out = tmp_path / "tuned.toml"
    assert (
        main(["tune", "paper_nsmc", "--out", str(out), "--budget", "0.3", "--generations", "5"])
        == 2
    )
    assert "argument --generations: not allowed with argument --budget" in capsys.readouterr().err
    assert not out.exists()


def test_tune_says_diverged_for_a_run_without_any_metric():
    """Every candidate diverging printed 'convergence time not converged -> not converged'."""
    from smc_design.cli import _settled

    diverged = dict.fromkeys(smc_design.METRIC_NAMES)
    ran = {**diverged, "itae": 1.0, "max_error": 0.1}
    assert _settled(diverged) == "diverged"
    assert _settled(ran) == "not converged"
    assert _settled({**ran, "convergence_time": 1.25}) == "1.250 s"


def _handler_that(monkeypatch, what):
    """Make `derive` do ``what`` (a callable of the parsed arguments) instead of its work."""
    from smc_design import cli

    build = cli._build_parser

    def parser():
        built = build()
        derive = built._subparsers._group_actions[0].choices["derive"]
        derive.set_defaults(handler=what)
        return built

    monkeypatch.setattr(cli, "_build_parser", parser)


@pytest.mark.parametrize(
    ("number", "code", "line"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
)
def test_a_signal_that_casadi_turned_into_another_error_is_the_signal(
    monkeypatch, capsys, number, code, line
):
    """SWIG's overload resolution took a Ctrl-C for a type mismatch: "internal error:
    NotImplementedError: Wrong number or type of arguments for function 'Function_call'",
    exit 1, or a run that went on and exited 0."""
    from smc_design.core import note_signal

    def swallowed_then_failed(args):
        note_signal(number)
        raise NotImplementedError("Wrong number or type of arguments for function 'Function_call'")

    _handler_that(monkeypatch, swallowed_then_failed)
    assert main(["derive", "paper_nsmc"]) == code
    assert capsys.readouterr().err.strip().endswith(f"smc-design: {line}")

    def swallowed(args):
        note_signal(number)
        return 0

    _handler_that(monkeypatch, swallowed)
    assert main(["derive", "paper_nsmc"]) == code
    assert main(["derive", "paper_nsmc", "--json"]) == code  # the next command starts afresh
    from smc_design.core import signalled

    _handler_that(monkeypatch, lambda args: 0)
    assert main(["derive", "paper_nsmc"]) == 0 and signalled() is None


def test_a_pipeline_step_failing_under_a_signal_stops_the_run_without_a_report(tmp_path):
    import smc_design
    from analysis.report import run_pipeline
    from smc_design.core import Terminated, forget_signals, note_signal

    def codegen(design, folder):
        note_signal(signal.SIGTERM)
        raise NotImplementedError("Wrong number or type of arguments")

    forget_signals()
    try:
        with pytest.raises(Terminated):
            run_pipeline(smc_design.load_design("paper_bsmc"), tmp_path / "out", codegen=codegen)
    finally:
        forget_signals()
    assert not (tmp_path / "out" / "report.md").exists()


def test_a_ctrl_c_while_the_command_line_loads_is_one_line(monkeypatch, capsys):
    """A Ctrl-C 0.7 s after `smc-design run` started printed Python's traceback of the
    import it stopped."""
    from smc_design._startup import interrupted_quietly

    monkeypatch.setattr(sys, "argv", ["/usr/local/bin/smc-design", "run", "paper_nsmc"])
    with pytest.raises(SystemExit) as caught, interrupted_quietly():
        raise KeyboardInterrupt
    assert caught.value.code == 130
    assert capsys.readouterr().err == "smc-design: interrupted\n"
    monkeypatch.setattr(sys, "argv", ["my_script.py"])  # a user's script: as it came
    monkeypatch.setattr(sys, "orig_argv", ["python", "my_script.py"], raising=False)
    with pytest.raises(KeyboardInterrupt), interrupted_quietly():
        raise KeyboardInterrupt


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["derive", ""], "design: empty: name a design file"),  # was "is a folder"
        (["robust", "paper_nsmc", "--scheduler", "", "--samples", "5"], "--scheduler: ''"),
        (
            ["pil", "paper_nsmc", "--target", "host", "--duration", "1e-9"],
            "--duration: 1e-09 s is not a whole number of dt",  # was scenario.duration
        ),
    ],
)
def test_arguments_are_blamed_by_their_own_names(argv, words, capsys):
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_a_literal_below_a_doubles_smallest_is_refused_not_read_as_zero():
    import smc_design
    from smc_design.core import DesignError

    design = {
        "name": "tiny",
        "model": {"builtin": "unicycle"},
        "surfaces": [
            {"expr": "theta_e + 1e-400*x_e", "reaching": {"law": "constant", "k": 1}},
            {"expr": "x_e", "reaching": {"law": "constant", "k": 1}},
        ],
    }
    with pytest.raises(DesignError, match="below a double's smallest"):
        smc_design.load_design(design)


def test_a_ctrl_c_that_tune_handles_ends_with_code_0(tmp_path, monkeypatch, capsys):
    """Tuning keeps the best design on Ctrl-C and exits 0, as documented; the noted signal
    made the command line raise it again (exit 130, a second 'interrupted' line)."""
    import os

    from smc_design import cli

    def press(self, fraction, best, runs):  # the event: the first generation reported
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(cli._ProgressBar, "update", press)
    out = tmp_path / "tuned.toml"
    assert main(["tune", "paper_nsmc", "--generations", "3", "--seed", "1", "--out", str(out)]) == 0
    shown = capsys.readouterr()
    assert "interrupted; wrote the best design found so far" in shown.out
    assert "smc-design: interrupted" not in shown.err and out.is_file()


def test_a_noted_signal_does_not_outlive_the_command(monkeypatch):
    """A notebook that ran one interrupted command had every later run_pipeline() raise
    KeyboardInterrupt, no key pressed."""
    from smc_design.core import note_signal, signalled

    def swallowed(args):
        note_signal(signal.SIGINT)
        return 0

    _handler_that(monkeypatch, swallowed)
    assert main(["derive", "paper_nsmc"]) == 130
    assert signalled() is None


def test_a_terminated_json_command_still_prints_its_one_object(monkeypatch, capsys):
    """Under SIGTERM, --json left stdout empty (exit 143), where it promises one object."""
    from smc_design.core import Terminated

    def terminated(args):
        raise Terminated

    _handler_that(monkeypatch, terminated)
    assert main(["derive", "paper_nsmc", "--json"]) == 143
    shown = capsys.readouterr()
    assert json.loads(shown.out)["error"]["kind"] == "terminated"
    assert shown.err.strip() == "smc-design: terminated"
