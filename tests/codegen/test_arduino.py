"""The Arduino target: the verified float package as an Arduino library (1.5 format) whose
example sketch builds for the Uno against the Arduino AVR core and, in simavr, answers lines
over Serial with the host's commands."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

import smc_design
from codegen import arduino
from codegen.arduino import (
    C_FLAGS,
    CPP_FLAGS,
    SHADOWED_HEADERS,
    build_sketch,
    describe_arduino,
    library_names,
    library_package,
)
from codegen.build import build, check_output
from codegen.package import generate
from codegen.targets import TARGETS
from smc_design.cli import main
from smc_design.core import DesignError, ToolchainError
from smc_design.output import OutputFolder
from tests.codegen.test_pil import HOSTILE_PENDULUM

# a custom-model pendulum with a stateful integral surface and names that are C macros and
# keywords (INT_MAX, M_PI, new, BUFSIZ), sampled every 2 ms
PENDULUM = {**HOSTILE_PENDULUM, "name": "uno_pendulum"}
PROPERTIES = (
    "name",
    "version",
    "author",
    "maintainer",
    "sentence",
    "paragraph",
    "category",
    "url",
    "architectures",
)
"""The keys the Arduino library specification (1.5) requires in library.properties."""


def _needs_arduino() -> None:
    gone = arduino.missing()
    if gone or shutil.which("gcc") is None:
        pytest.skip(f"the Arduino target needs {', '.join(gone or ['gcc'])} (CI installs them)")


def _library(design: object, period: float | None = None):  # type: ignore[no-untyped-def]
    law = smc_design.load_design(design).derive()  # type: ignore[arg-type]
    return law, library_package(generate(law, "float"), period)


def _properties(text: str) -> dict[str, str]:
    pairs = [line.split("=", 1) for line in text.splitlines() if line and line[0] != "#"]
    return {key: value for key, value in pairs}


# --- the library, without tools -------------------------------------------------------------


def test_the_library_is_in_the_arduino_1_5_layout() -> None:
    law, library = _library("paper_nsmc")
    package = generate(law, "float")
    assert list(library.files) == library_names("paper_nsmc")
    assert library.files["src/paper_nsmc.h"] == package.files["paper_nsmc.h"]  # unchanged
    assert library.files["src/paper_nsmc.c"] == package.files["paper_nsmc.c"]
    assert not any(name.endswith("_test_vectors.c") for name in library.files)  # its main()
    properties = _properties(library.files["library.properties"])
    assert set(PROPERTIES) <= set(properties)
    assert properties["name"] == "paper_nsmc" and properties["author"] == "smc-design"
    assert properties["architectures"] == "*"
    assert properties["category"] in ("Signal Input/Output", "Other")
    assert re.fullmatch(r"\d+\.\d+\.\d+", properties["version"])
    assert properties["includes"] == "paper_nsmc.h"
    platformio = json.loads(library.files["library.json"])
    assert {"name", "version", "description", "frameworks", "platforms"} <= set(platformio)
    assert platformio["name"] == "paper_nsmc" and platformio["version"] == properties["version"]
    assert platformio["frameworks"] == "arduino" and platformio["platforms"] == "*"
    assert platformio["build"]["srcDir"] == "src"
    manifest = json.loads(library.files["extras/paper_nsmc.json"])
    assert manifest["sketch"] == {"sample_time": 0.001, "sample_us": 1000, "baud": 115200}


@pytest.mark.parametrize(
    ("design", "period", "us"),
    [("paper_nsmc", 0.001, 1000), (PENDULUM, 0.002, 2000), (PENDULUM, None, 1000)],
)
def test_the_sketch_runs_every_sample_time(design: object, period: float | None, us: int) -> None:
    """The design's sample time (1 ms without a scenario) schedules the sketch, in the
    microseconds of micros() with unsigned differences; a stateful law steps with it as dt."""
    law, library = _library(design, period)
    sketch = library.files[f"examples/{law.name}/{law.name}.ino"]
    assert f"static const unsigned long SAMPLE_US = {us}UL;" in sketch
    assert "if (now - last_sample < SAMPLE_US)" in sketch  # right across the wrap-around
    if law.controller_states:
        assert f"SAMPLE_TIME = {(period or 0.001)!r}F;" in sketch
        assert f"{law.name}_step(&params, &state, x_now, r_now, SAMPLE_TIME, u_now)" in sketch
        assert f"{law.name}_init_state(&state);" in sketch
    else:
        assert "SAMPLE_TIME" not in sketch
        assert f"{law.name}_step(&params, x_now, r_now, u_now)" in sketch
    assert f"{law.name}_default_params(&params);" in sketch


def test_an_observer_starts_from_the_first_reading() -> None:
    _, library = _library("pendulum_levant")
    sketch = library.files["examples/pendulum_levant/pendulum_levant.ino"]
    assert "pendulum_levant_start_state(&state, x_now);" in sketch
    assert "pendulum_levant_init_state" not in sketch  # _start_state does it


def test_the_serial_format_names_the_signals_and_the_other_input_is_a_define() -> None:
    _, library = _library("paper_nsmc")
    sketch = library.files["examples/paper_nsmc/paper_nsmc.ino"]
    assert "x_e,y_e,theta_e,v_r,omega_r,v_r_dot,omega_r_dot" in sketch
    assert "code,v,omega" in sketch
    assert "#define SMC_INPUTS_FROM_SERIAL 1" in sketch
    assert "bool read_inputs(paper_nsmc_real *x, paper_nsmc_real *r)" in sketch
    assert "void write_commands(const paper_nsmc_real *u)" in sketch


def test_double_is_refused_by_name() -> None:
    law = smc_design.load_design("paper_nsmc").derive()
    with pytest.raises(DesignError) as refused:
        build(law, "double", target="arduino")
    assert refused.value.field == "real" and "32 bits" in str(refused.value)
    with pytest.raises(DesignError) as refused:
        library_package(generate(law, "double"))
    assert refused.value.field == "real"


@pytest.mark.parametrize("real", [[], ["--real", "double"]])
def test_codegen_refuses_double_before_any_work(
    real: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lib"
    code = main(["codegen", "paper_nsmc", "--target", "arduino", *real, "--out", str(out)])
    assert code == 2
    assert "--real: arduino offers float only" in capsys.readouterr().err
    assert not out.exists()  # not even the folder


@pytest.mark.parametrize("name", ["math", "Servo", "arduino", "Stream", "stdint"])
def test_a_name_that_would_stand_for_a_header_is_refused(name: str) -> None:
    assert name.lower() in SHADOWED_HEADERS
    with pytest.raises(DesignError) as refused:
        library_names(name)
    assert refused.value.field == "name"
    with pytest.raises(DesignError) as refused:
        TARGETS["arduino"].refuse("float", name)
    assert refused.value.field == "name"


@pytest.mark.parametrize("period", [1.5e-7, 2.5e-6 + 1e-9, 3600.0, 0.0, float("nan")])
def test_a_period_the_sketch_cannot_keep_is_refused(period: float) -> None:
    with pytest.raises(DesignError) as refused:
        _library("paper_nsmc", period)
    assert refused.value.field == "scenario.sample_time"


def test_missing_tools_are_reported_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(arduino, "CORE_PATHS", ())
    monkeypatch.setattr(arduino.Path, "home", lambda: Path("/nonexistent"))
    law = smc_design.load_design("paper_nsmc").derive()
    report = arduino.arduino(generate(law, "float"), law, 0.002)
    assert report["available"] is False and "arduino-core-avr" in report["reason"]
    assert report["sample_time"] == 0.002  # the library is still written, at its period
    assert describe_arduino(report).startswith("arduino: not checked (missing:")


# --- the build for the Uno ------------------------------------------------------------------


def test_a_core_that_does_not_build_here_is_reported_not_raised(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The machine's fault (a core newer than its avr-gcc), not the library's: written anyway."""
    _needs_arduino()

    def broken(core: Path) -> Path:
        raise ToolchainError("WString.cpp does not build for the Arduino Uno")

    monkeypatch.setattr(arduino, "_core_archive", broken)
    law = smc_design.load_design("paper_nsmc").derive()
    report = arduino.arduino(generate(law, "float"), law)
    assert report["available"] is False and "does not build here" in report["reason"]
    assert report["sample_time"] == 0.001


def test_the_flags_are_platform_txt_s() -> None:
    _needs_arduino()
    core = arduino._core()
    assert core is not None
    text = (core / "platform.txt").read_text("utf-8")
    flags = dict(re.findall(r"^compiler\.(c|cpp)\.flags=(.*)$", text, re.MULTILINE))
    assert set(C_FLAGS) <= set(flags["c"].split())
    assert set(CPP_FLAGS) <= set(flags["cpp"].split())


# turtlebot3_nsmc: a line of 7 numbers longer than the Uno's 64-byte receive buffer, which
# reached the sketch garbled while its banner was still printing (0 of 16 lines answered)
@pytest.mark.parametrize(
    ("design", "period"),
    [("paper_nsmc", 0.001), (PENDULUM, 0.002), ("turtlebot3_nsmc", 0.001)],
)
def test_the_library_builds_for_the_uno_and_its_sketch_answers_like_the_host(
    design: object, period: float
) -> None:
    """The core, src/ and the sketch (as the builder makes it a .cpp) built with avr-gcc and
    avr-g++ for the Uno (the library's C and the sketch with -Wall -Wextra -Werror), and the
    sketch in simavr given 16 lines over Serial, one per sample, answers each with the
    commands of the host build of the same C stepped from the same start with the same dt."""
    _needs_arduino()
    law = smc_design.load_design(design).derive()  # type: ignore[arg-type]
    report = arduino.arduino(generate(law, "float"), law, period)
    assert report["available"] and report["built"] and report["fits"], report
    assert 0 < report["flash"] <= report["flash_max"] == 32_256
    assert 0 < report["ram"] <= report["ram_max"] == 2_048
    assert report["sample_time"] == period
    simulated = report["simavr"]
    assert simulated["ran"], simulated
    assert simulated["lines"] == 16 and simulated["codes_match"]
    assert simulated["max_rel_err"] < 1e-4  # float, printed with 6 decimals
    json.dumps(report, allow_nan=False)
    line = describe_arduino(report)
    assert "of 32,256 B flash" in line and "16 lines over Serial" in line


def test_a_refused_step_writes_zeros_and_reports_its_code(tmp_path: Path) -> None:
    """A NaN in the line is code 1 with u all zeros, the next line is stepped, and a line that
    is not the signals' numbers is answered by a comment, not a step (so the driver, waiting
    for its answer, ends when its simulated time is out: exit 4)."""
    _needs_arduino()
    _, library = _library("paper_nsmc")
    elf = build_sketch(library, tmp_path)
    lines = tmp_path / "lines.txt"
    lines.write_text("nan,0,0,1,1,0,0\n0.5 0.25 0 1 1 0 0\n1,2\n", encoding="utf-8")
    driver = arduino._driver()
    done = subprocess.run(
        [str(driver), str(elf), "atmega328p", "16000000", str(lines), "2"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    printed = done.stdout.replace("\r", "").splitlines()
    answers = [line for line in printed if line and not line.startswith("#")]
    assert done.returncode == 4, done.stderr
    assert answers[0] == "1,0.000000,0.000000"  # ERR_NONFINITE_INPUT, u = 0
    assert answers[1].startswith("0,") and len(answers) == 2
    assert any(line.startswith("# not 7 numbers (x_e,y_e,") for line in printed)
    assert printed[0] == "# paper_nsmc: smc-design 0.1.0, float, every 0.001 s"


def test_codegen_writes_the_library_and_leaves_the_users_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The library's paths (sub-folders created), nothing of the user's replaced; a file of
    the user's where the library goes is refused before any work, nothing written."""
    out = tmp_path / "paper_nsmc"
    (out / "examples" / "mine").mkdir(parents=True)
    (out / "examples" / "mine" / "mine.ino").write_text("void setup() {}\n", encoding="utf-8")
    (out / "notes.txt").write_text("mine\n", encoding="utf-8")
    args = ["codegen", "paper_nsmc", "--target", "arduino", "--real", "float", "--out", str(out)]
    assert main([*args, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["files"] == [str(out / path) for path in library_names("paper_nsmc")]
    assert payload["target"]["name"] == "arduino"
    assert payload["target"]["sample_time"] == 0.001  # paper_nsmc's dt: it has no sample_time
    assert (out / "notes.txt").read_text(encoding="utf-8") == "mine\n"
    assert (out / "examples" / "mine" / "mine.ino").read_text(encoding="utf-8").startswith("void")
    assert not (out / "paper_nsmc.c").exists()  # the library instead of the package's five
    assert main(args) == 0  # its own files: written again
    capsys.readouterr()

    fresh = tmp_path / "fresh"
    (fresh / "src").mkdir(parents=True)
    (fresh / "src" / "paper_nsmc.h").write_text("/* mine */\n", encoding="utf-8")
    assert main([*args[:-1], str(fresh)]) == 2
    assert "src/paper_nsmc.h exists and smc-design did not write it" in capsys.readouterr().err
    assert sorted(p.name for p in fresh.rglob("*")) == ["paper_nsmc.h", "src"]


def test_a_file_or_a_link_where_a_sub_folder_goes_is_refused(tmp_path: Path) -> None:
    """Before any work, and nothing created: a file named src, a link named examples."""
    names = library_names("paper_nsmc")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "src").write_text("mine\n", encoding="utf-8")
    with pytest.raises(DesignError, match="src exists and is not a folder"):
        check_output(OutputFolder(tmp_path / "a"), names)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "examples").symlink_to(tmp_path / "a")
    with pytest.raises(DesignError, match="symbolic link"):
        check_output(OutputFolder(tmp_path / "b"), names)
    assert [p.name for p in (tmp_path / "a").iterdir()] == ["src"]
    check_output(OutputFolder(tmp_path / "c"), names)  # a new folder: nothing to refuse
    assert [p.name for p in (tmp_path / "c").iterdir()] == []


def test_a_period_from_dt_that_the_sketch_cannot_keep_names_dt(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """Without a sample_time the sketch runs at the scenario's dt; the refusal named
    scenario.sample_time, which the design does not have."""
    import tomlkit

    from smc_design.cli import main

    _needs_arduino()
    document = json.loads(json.dumps(smc_design.load_design("paper_nsmc").document))
    document["scenario"].update({"dt": 5e-7, "duration": 0.01})
    source = tmp_path / "fast.toml"
    source.write_text(tomlkit.dumps(document))
    out = str(tmp_path / "out")
    assert (
        main(["codegen", str(source), "--target", "arduino", "--real", "float", "--out", out]) == 2
    )
    assert "error: scenario.dt: 5e-07 s: the Arduino sketch keeps a whole number" in (
        capsys.readouterr().err
    )
