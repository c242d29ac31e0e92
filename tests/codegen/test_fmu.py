"""The controller as an FMI 2.0 co-simulation FMU: valid by FMPy, and simulated by FMPy on the
design's own trajectory it gives the law's commands."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

import smc_design
from codegen.build import build, write_build
from codegen.fmu import FMU_CODE, build_fmu, platform_folder
from codegen.package import generate
from smc_design.simulation import reference_values
from smc_design.studies import sampled

fmpy = pytest.importorskip("fmpy", reason="FMPy validates and simulates FMUs (pip install fmpy)")
validation = pytest.importorskip("fmpy.validation")
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

# a pendulum balanced by super-twisting: a custom model with the law's own states z1
CUSTOM_STA = {
    "name": "pendulum_sta",
    "model": {
        "states": ["e1", "e2"],
        "inputs": ["u"],
        "references": [],
        "dynamics": ["e2", "-g*sin(e1) + u"],
    },
    "parameters": {"g": 9.81, "c": 3.0, "k1": 8.0, "k2": 30.0},
    "surfaces": [
        {"expr": "e2 + c*e1", "reaching": {"law": "super_twisting", "k1": "k1", "k2": "k2"}}
    ],
    "scenario": {
        "initial_state": [0.4, 0.0],
        "duration": 2.0,
        "dt": 0.001,
        "sample_time": 0.002,
        "disturbance": {"u": "2*sin(2*t)"},
    },
}


def _fmu(design: smc_design.Design, real: str, tmp_path, sample_time: float):  # type: ignore[no-untyped-def]
    law = design.derive()
    built = build_fmu(generate(law, real), law, sample_time)
    path = tmp_path / built.name
    path.write_bytes(built.data)
    return law, path


def _trajectory(design: smc_design.Design, duration: float):  # type: ignore[no-untyped-def]
    """The design's own sampled run at its controller updates: the inputs the FMU is given and
    the commands the law computed."""
    law = design.derive()
    scenario = sampled(design.scenario).replace(duration=duration)
    result = smc_design.simulate(design, scenario)
    at = np.arange(0, result.t.size, scenario.hold_steps)
    read = result.measurements if result.measurements is not None else result.states
    r = reference_values(scenario, law, result.t[at])
    names = [*law.signal_names, *law.reference_names]
    signals = np.zeros(at.size, dtype=[("time", float)] + [(n, float) for n in names])
    signals["time"] = result.t[at]
    for i, n in enumerate(law.signal_names):
        signals[n] = read[at, i]
    for i, n in enumerate(law.reference_names):
        signals[n] = r[:, i]
    return scenario, signals, result.inputs[at]


def _simulated(path, law, scenario, signals, **options):  # type: ignore[no-untyped-def]
    outputs = [*law.model.input_names, FMU_CODE]
    out = fmpy.simulate_fmu(
        str(path),
        start_time=0.0,
        stop_time=float(signals["time"][-1]),
        output_interval=scenario.sample_time,
        input=signals,
        output=outputs,
        fmi_type="CoSimulation",
        **options,
    )
    return out, np.column_stack([out[n] for n in law.model.input_names])


@pytest.mark.parametrize(
    ("name", "real", "tolerance"),
    [
        ("paper_nsmc", "double", 1e-9),
        ("paper_nsmc_sta", "double", 1e-9),
        ("pendulum_levant", "double", 1e-9),
        ("custom_sta", "double", 1e-9),
        ("custom_sta", "float", 1e-4),
    ],
)
def test_the_fmu_is_valid_and_gives_the_laws_commands(name, real, tolerance, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """FMPy finds nothing wrong with it, and co-simulated on the design's own trajectory the
    FMU's output after the step from t_k is the law's command at t_k (a sample and hold)."""
    design = smc_design.load_design(CUSTOM_STA if name == "custom_sta" else name)
    scenario, signals, commands = _trajectory(design, 0.6)
    law, path = _fmu(design, real, tmp_path, scenario.sample_time)
    assert validation.validate_fmu(str(path)) == []
    out, u = _simulated(path, law, scenario, signals)
    assert out.size == commands.shape[0]
    assert np.all(out[FMU_CODE] == 0)
    error = np.abs(u[1:] - commands[:-1]) / np.maximum(np.abs(commands[:-1]), 1.0)
    assert error.max() < tolerance
    np.testing.assert_allclose(u[0], commands[0], rtol=tolerance)  # the outputs at the start


def test_every_variable_is_named_as_the_design_names_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    design = smc_design.load_design("paper_nsmc_sta")
    law, path = _fmu(design, "double", tmp_path, 1e-3)
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        root = ET.fromstring(archive.read("modelDescription.xml"))
    assert f"binaries/{platform_folder()}/paper_nsmc_sta.so" in names
    assert {
        "sources/paper_nsmc_sta.c",
        "sources/paper_nsmc_sta_fmu.c",
        "sources/smc_fmi2.h",
    } <= names
    variables = {v.get("name"): v for v in root.iter("ScalarVariable")}
    for name in ("x_e", "y_e", "theta_e", "v_r", "omega_r", "v_r_dot", "omega_r_dot"):
        assert variables[name].get("causality") == "input"
    assert variables["v"].get("causality") == variables["omega"].get("causality") == "output"
    assert variables["k1"].get("causality") == "parameter"
    assert variables["k1"].get("variability") == "tunable"
    assert variables["k1"].find("Real").get("start") == "10.0"
    assert variables["z1"].get("causality") == variables["z2"].get("causality") == "local"
    assert root.find("DefaultExperiment").get("stepSize") == "0.001"
    assert len(law.parameters) == 6


def test_a_tuned_parameter_changes_the_command(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Parameters are tunable: k1 set through FMPy gives the law's command at that k1."""
    design = smc_design.load_design("paper_nsmc")
    scenario, signals, _ = _trajectory(design, 0.05)
    law, path = _fmu(design, "double", tmp_path, scenario.sample_time)
    _, u = _simulated(path, law, scenario, signals, start_values={"k1": 20.0})
    x = np.column_stack([signals[n] for n in law.signal_names])
    r = np.column_stack([signals[n] for n in law.reference_names])
    expected = law.vectorized()(x, r, law.parameter_vector({"k1": 20.0}))
    np.testing.assert_allclose(u[1:], expected[:-1], rtol=1e-12, atol=1e-12)
    assert not np.allclose(expected, law.vectorized()(x, r))


def test_a_sampled_law_refuses_another_communication_step(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """pendulum_levant's differentiator has Taylor terms in its sample time: the FMU refuses a
    communication step that is not it, rather than run another controller."""
    design = smc_design.load_design("pendulum_levant")
    scenario, signals, _ = _trajectory(design, 0.02)
    law, path = _fmu(design, "double", tmp_path, scenario.sample_time)
    with pytest.raises(Exception, match=r"fmi2DoStep|Error|failed"):
        _simulated(path, law, scenario.replace(sample_time=0.002), signals)


def test_codegen_target_fmu_writes_the_fmu_beside_the_package(tmp_path) -> None:  # type: ignore[no-untyped-def]
    law = smc_design.load_design("paper_nsmc").derive()
    built = build(law, "double", target="fmu", samples=200, sample_time=1e-3)
    assert built.report["validated"], built.report["problems"]
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    files = write_build(built, out)
    assert any(f.endswith("paper_nsmc.fmu") for f in files)
    assert zipfile.is_zipfile(out / "paper_nsmc.fmu")
    assert (out / "notes.txt").read_text() == "mine"
    assert "valid by FMPy" in built.summary()


# a double integrator without [parameters]: the wrapper's set_parameter had nothing to set
# and its unused arguments stopped the build (-Werror)
NO_PARAMETERS = {
    "name": "no_parameters",
    "model": {"states": ["e1", "e2"], "inputs": ["u"], "dynamics": ["e2", "u"]},
    "surfaces": [{"expr": "e2 + 2*e1", "reaching": {"law": "exponential", "k": 1, "q": 2}}],
}


@pytest.mark.parametrize("name", ["no_parameters", "fmi2", "FMI2"])
def test_a_design_without_parameters_or_named_like_the_fmi_header_builds(name, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``fmi2`` gave the design's header the guard of the FMU's smc_fmi2.h (SMC_FMI2_H): the
    design's declarations vanished (unknown type name 'fmi2_params')."""
    design = smc_design.load_design({**NO_PARAMETERS, "name": name})
    law, path = _fmu(design, "double", tmp_path, 1e-3)
    assert not validation.validate_fmu(str(path))
    result = fmpy.simulate_fmu(
        str(path),
        stop_time=0.003,
        output_interval=1e-3,
        start_values={"e1": 0.5, "e2": 0.0},
        output=["u"],
    )
    expected = law.evaluate({"e1": 0.5, "e2": 0.0})["u"]
    assert result["u"][-1] == pytest.approx(expected, rel=1e-12)


def test_a_design_whose_header_would_be_the_fmi_header_is_refused_by_name() -> None:
    from codegen.targets import TARGETS

    for name in ("smc_fmi2", "SMC_FMI2"):
        with pytest.raises(smc_design.DesignError, match=r"name: .* cannot name an FMU"):
            TARGETS["fmu"].refuse("double", name)
    TARGETS["host"].refuse("double", "smc_fmi2")  # only the FMU has that header
