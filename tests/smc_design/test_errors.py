"""The toolkit's exception types: library errors name Python parameters (the command line maps
them to its flags), a missing or failing tool chain is a `ToolchainError`, a failed check of
generated C a `CheckFailedError`; the command line prints each as one line."""

from __future__ import annotations

import importlib

import pytest

import codegen
import smc_design
import smc_design.studies.tuning
from smc_design.cli import EXIT_BAD_INPUT, EXIT_FAILURE, _as_flags, main

# the module: the attribute codegen.verify is the function re-exported by the package
verify_module = importlib.import_module("codegen.verify")
build_module = importlib.import_module("codegen.build")


@pytest.fixture
def no_gcc(tmp_path, monkeypatch):
    """No C compiler on the PATH (an empty folder)."""
    empty = tmp_path / "empty_path"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))


@pytest.fixture(scope="module")
def nsmc_law():
    return smc_design.load_design("paper_nsmc").derive()


def one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and captured.err.endswith("\n"), captured.err
    assert captured.err.startswith("smc-design: error: "), captured.err
    assert "internal error" not in captured.err and "Traceback" not in captured.err
    return captured.err.rstrip("\n")


def test_the_error_types_are_distinct():
    assert issubclass(smc_design.ToolchainError, RuntimeError)
    assert issubclass(smc_design.CheckFailedError, RuntimeError)
    assert issubclass(codegen.VerificationError, smc_design.CheckFailedError)
    assert verify_module.VerificationError is codegen.VerificationError
    for kind in (smc_design.ToolchainError, smc_design.CheckFailedError):
        assert not issubclass(kind, smc_design.DesignError)
    assert not issubclass(smc_design.ToolchainError, smc_design.CheckFailedError)
    assert not issubclass(smc_design.CheckFailedError, smc_design.ToolchainError)
    assert not issubclass(smc_design.SimulationError, smc_design.ToolchainError)
    assert {"ToolchainError", "CheckFailedError"} <= set(smc_design.__all__)
    assert "VerificationError" in codegen.__all__ and "VerificationError" in verify_module.__all__


def test_a_tool_error_is_one_line_and_keeps_the_tool_output():
    stderr = "x.c:3:1: error: expected ';'\n    3 | int x\n      | ^\n"
    err = smc_design.ToolchainError("generated C does not compile cleanly", stderr)
    assert "\n" not in str(err)
    assert str(err) == (
        "generated C does not compile cleanly: x.c:3:1: error: expected ';' (and 2 more lines)"
    )
    assert err.details == stderr
    assert str(smc_design.ToolchainError("no\ncompiler")) == "no compiler"


def test_verify_without_gcc_raises_a_toolchain_error(no_gcc, nsmc_law):
    with pytest.raises(smc_design.ToolchainError, match="gcc") as caught:
        verify_module.verify(nsmc_law, "double", samples=50)
    assert not isinstance(caught.value, smc_design.DesignError)
    assert "\n" not in str(caught.value)


def test_cli_without_gcc_prints_one_line_and_exits_1(no_gcc, tmp_path, capsys):
    assert main(["codegen", "paper_nsmc", "--out", str(tmp_path / "c")]) == EXIT_FAILURE
    line = one_error_line(capsys)
    assert line == "smc-design: error: gcc is needed to verify generated C (install gcc)"


def test_library_errors_name_python_parameters(nsmc_law):
    with pytest.raises(smc_design.DesignError) as caught:
        smc_design.studies.tuning.tune(smc_design.load_design("paper_nsmc"), budget=-1)
    assert caught.value.field == "budget"
    with pytest.raises(smc_design.DesignError) as caught:
        codegen.generate(nsmc_law, real="half")
    assert caught.value.field == "real"
    with pytest.raises(smc_design.DesignError) as caught:
        codegen.generate(nsmc_law, backend="acados")
    assert caught.value.field == "backend"
    for field, run in [
        ("method", lambda: smc_design.studies.tuning.tune("paper_nsmc", method="newton", budget=1)),
        (
            "generations",
            lambda: smc_design.studies.tuning.tune("paper_nsmc", budget=1, generations=0),
        ),
    ]:
        with pytest.raises(smc_design.DesignError) as caught:
            run()
        assert caught.value.field == field
        assert "--" not in str(caught.value)


def test_analysis_errors_name_python_parameters():
    from analysis.bench import run_benchmarks
    from analysis.bounds import compute_bounds

    with pytest.raises(smc_design.DesignError) as caught:
        compute_bounds("paper_nsmc", delta=-1.0)
    assert caught.value.field == "delta"
    with pytest.raises(smc_design.DesignError) as caught:
        run_benchmarks(cap_s=0)
    assert caught.value.field == "cap_s"
    with pytest.raises(smc_design.DesignError) as caught:
        run_benchmarks(only=["nope"])
    assert caught.value.field == "only"


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (
            ["tune", "paper_nsmc", "--budget", "-1"],
            "smc-design: error: --budget: must be a positive number of seconds, got -1.0",
        ),
        (
            ["tune", "paper_nsmc", "--generations", "0"],
            "smc-design: error: --generations: must be a positive integer, got 0",
        ),
        (
            ["bounds", "paper_nsmc", "--delta", "-1"],
            "smc-design: error: --delta: must be a positive number, got -1.0",
        ),
        (["bench", "--cap", "0"], "smc-design: error: --cap: must be > 0 seconds"),
        (["bench", "--only", "nope"], "smc-design: error: --only: unknown benchmark 'nope'"),
        (["codegen", "paper_nsmc", "--real", "half"], "argument --real: invalid choice: 'half'"),
    ],
)
def test_cli_still_speaks_of_flags(argv, expected, tmp_path, capsys):
    if argv[0] in ("tune", "codegen"):
        argv = [*argv, "--out", str(tmp_path / "out")]
    assert main(argv) == EXIT_BAD_INPUT
    line = one_error_line(capsys)
    assert expected in line


def test_the_cli_maps_python_names_and_phrases_to_flags():
    err = smc_design.DesignError("real", "unknown precision 'half' (one of: double, float)")
    assert _as_flags(err) == "--real: unknown precision 'half' (one of: double, float)"
    err = smc_design.DesignError(
        "tuning.weights.max_error",
        "has no gradient (piecewise constant in the gains): tune it with"
        " method='differential_evolution'",
    )
    assert _as_flags(err).endswith("tune it with --method differential_evolution")
    assert _as_flags(smc_design.DesignError("cap_s", "must be > 0 seconds")).startswith("--cap: ")


def failed_verification(law, real="double", backend="native", **_):
    failures = ["max relative error 0.5 > 1e-12", "code 1 at a regular point\n[0.1, 0.2]"]
    return codegen.Verification(law.name, real, backend, failures=failures)


def test_a_failed_verification_raises_a_check_failed_error():
    report = failed_verification(smc_design.load_design("paper_pid").derive())
    with pytest.raises(codegen.VerificationError) as caught:
        report.raise_if_failed()
    err = caught.value
    assert isinstance(err, smc_design.CheckFailedError)
    assert not isinstance(err, (smc_design.ToolchainError, smc_design.DesignError))
    assert err.verification is report
    assert str(err) == (
        "generated C failed verification: max relative error 0.5 > 1e-12;"
        " code 1 at a regular point [0.1, 0.2]"
    )
    many = codegen.Verification("x", "float", "native", failures=[f"f{i}" for i in range(10)])
    with pytest.raises(codegen.VerificationError, match=r"^float C failed .*; and 7 more$"):
        many.raise_if_failed("float C")
    codegen.Verification("x", "double", "native", passed=True).raise_if_failed()


def test_cli_prints_a_failed_verification_as_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(build_module, "verify", failed_verification)  # what codegen builds with
    assert main(["codegen", "paper_nsmc", "--out", str(tmp_path / "c")]) == EXIT_FAILURE
    line = one_error_line(capsys)
    assert line.startswith("smc-design: error: generated C failed verification: max relative")
    assert not (tmp_path / "c" / "paper_nsmc.c").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["tune", "paper_nsmc", "--out", "{tmp}/t.toml", "--seed", "-1", "--budget", "1"],
            "smc-design: error: --seed: expected an integer in [0, 2^32), got -1",
        ),
        (
            ["tune", "paper_nsmc", "--out", "{tmp}/t.toml", "--seed", "4294967296"],
            "smc-design: error: --seed: expected an integer in [0, 2^32), got 4294967296",
        ),
        (
            ["robust", "paper_nsmc", "--risk", "1e-320"],
            "smc-design: error: --risk: 1e-320 would need",
        ),
    ],
)
def test_a_seed_or_risk_out_of_range_is_one_line(argv, message, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    assert one_error_line(capsys).startswith(message)
