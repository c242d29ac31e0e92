"""The controller as a Functional Mock-up Unit: FMI 2.0 co-simulation, for Simulink's FMU
block, OpenModelica, Dymola and any FMI master (``codegen --target fmu``).

The FMU holds the generated package's C, a fixed wrapper (`templates_fmu/fmu.c.j2`: layout
only, the design's checked names and numbers filled in), the FMI 2.0 declarations
(`templates_fmu/smc_fmi2.h`, written from the standard), ``modelDescription.xml`` and a binary
for this platform. Every variable is named as the design names it: the inputs are the
controller's x (the error state, or the measurements of an output-feedback law) and r (the
references and their derivatives), the outputs its commands and ``controller.code`` (the last
return code), the parameters are tunable, the controller's states are local variables. The
communication step is the sample time: a doStep from t to t + h calls ``<name>_step`` once with
the inputs set for t and holds the command.
"""

from __future__ import annotations

import hashlib
import io
import platform
import shutil
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import smc_design
from smc_design.core import DesignError, ToolchainError, run_tool

from .package import CPackage, codegen_data, template_environment
from .precision import precision_of

__all__ = [
    "FMU_CODE",
    "Fmu",
    "build_fmu",
    "describe_fmu",
    "fmu_check",
    "fmu_files",
    "fmu_names",
    "platform_folder",
]

FMU_CODE = "controller.code"
"""The integer output holding the last return code (a dotted name no design can use)."""
_SAMPLE_TIME = 1e-3  # s: the communication step of a design without a sampled scenario


_GLUE_HEADER = "smc_fmi2.h"  # the FMI 2.0 declarations every FMU's sources/ holds


def fmu_names(name: str) -> tuple[str, ...]:
    """The files ``codegen --target fmu`` writes beside the package of design ``name``.

    Raises
    ------
    DesignError
        Naming ``name``, when the design's header would be the FMU's ``sources/smc_fmi2.h``
        (on a case-insensitive file system too).

    Examples
    --------
    >>> fmu_names("paper_nsmc")
    ('paper_nsmc.fmu',)
    >>> fmu_names("smc_fmi2")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: name: 'smc_fmi2' cannot name an FMU: ...
    """
    if f"{name}.h".lower() == _GLUE_HEADER:
        raise DesignError(
            "name",
            f"{name!r} cannot name an FMU: its header would be the FMU's own"
            f" sources/{_GLUE_HEADER} (the FMI 2.0 declarations): rename the design",
        )
    return (f"{name}.fmu",)


def _template(name: str) -> str:
    return codegen_data("templates_fmu", name)


def platform_folder() -> str:
    """The FMI 2.0 name of this platform's binaries folder (``linux64``, ``darwin64``,
    ``win64``).

    Examples
    --------
    >>> platform_folder() in ("linux64", "linux32", "darwin64", "win64", "win32")
    True
    """
    bits = "64" if platform.architecture()[0] == "64bit" else "32"
    system = platform.system()
    return {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}.get(
        system, system.lower()
    ) + bits


def _library_suffix() -> str:
    return {"Darwin": ".dylib", "Windows": ".dll"}.get(platform.system(), ".so")


@dataclass(frozen=True)
class _Variable:
    name: str
    vr: int
    causality: str
    variability: str
    start: float | None = None
    description: str = ""


def _variables(package: CPackage) -> tuple[list[_Variable], dict[str, Any]]:
    """The model variables in value-reference order, and the numbers the wrapper needs."""
    m = package.manifest
    states, references, inputs = m["states"], m["references"], m["inputs"]
    parameters, controller = m["parameters"], m["controller_states"]
    variables: list[_Variable] = []
    for name in states:
        variables.append(_Variable(name, len(variables), "input", "continuous", 0.0, "x"))
    for name in references:
        variables.append(_Variable(name, len(variables), "input", "continuous", 0.0, "r"))
    for name in inputs:
        variables.append(_Variable(name, len(variables), "output", "discrete", None, "u"))
    members = m["c_members"]
    first_parameter = len(variables)
    for name, value in parameters.items():
        variables.append(_Variable(name, len(variables), "parameter", "tunable", float(value)))
    first_state = len(variables)
    for name in controller:
        variables.append(_Variable(name, len(variables), "local", "discrete", None))
    numbers = {
        "n_x": len(states),
        "n_r": len(references),
        "n_u": len(inputs),
        "n_c": len(controller),
        "vr_r": len(states),
        "vr_u": len(states) + len(references),
        "vr_p": first_parameter,
        "vr_c": first_state,
        "vr_end": len(variables),
        "parameters": [
            {"vr": first_parameter + i, "member": members[name]}
            for i, name in enumerate(parameters)
        ],
        "states": [
            {"vr": first_state + i, "member": members[name]} for i, name in enumerate(controller)
        ],
    }
    return variables, numbers


def _guid(package: CPackage) -> str:
    digest = hashlib.sha256()
    for name in sorted(package.files):
        digest.update(name.encode() + b"\0" + package.files[name].encode())
    return "{" + str(uuid.UUID(bytes=digest.digest()[:16])) + "}"


def model_description(package: CPackage, law: smc_design.ControlLaw, sample_time: float) -> str:
    """``modelDescription.xml`` of the FMU of ``package``."""
    variables, _ = _variables(package)
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": package.name,
            "guid": _guid(package),
            "description": f"sliding mode controller {package.name} ({package.real})",
            "generationTool": f"smc-design {smc_design.__version__}",
            "variableNamingConvention": "structured",
            "numberOfEventIndicators": "0",
        },
    )
    cs = ET.SubElement(
        root,
        "CoSimulation",
        {
            "modelIdentifier": package.name,
            "canHandleVariableCommunicationStepSize": "false" if law.sampled else "true",
            "canBeInstantiatedOnlyOncePerProcess": "false",
            "canNotUseMemoryManagementFunctions": "true",
            "canGetAndSetFMUstate": "false",
            "canSerializeFMUstate": "false",
            "providesDirectionalDerivative": "false",
        },
    )
    sources = ET.SubElement(cs, "SourceFiles")
    for name in (f"{package.name}.c", f"{package.name}_fmu.c"):
        ET.SubElement(sources, "File", {"name": name})
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0", "stepSize": repr(sample_time)})
    model = ET.SubElement(root, "ModelVariables")
    for v in variables:
        attributes = {
            "name": v.name,
            "valueReference": str(v.vr),
            "causality": v.causality,
            "variability": v.variability,
        }
        if v.causality in ("output", "local"):
            attributes["initial"] = "calculated"
        if v.description:
            attributes["description"] = v.description
        element = ET.SubElement(model, "ScalarVariable", attributes)
        ET.SubElement(element, "Real", {} if v.start is None else {"start": repr(v.start)})
    code = ET.SubElement(
        model,
        "ScalarVariable",
        {
            "name": FMU_CODE,
            "valueReference": "0",
            "causality": "output",
            "variability": "discrete",
            "initial": "calculated",
            "description": "the last return code of the step (0: OK; else u = 0)",
        },
    )
    ET.SubElement(code, "Integer")
    structure = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    indices = [i + 1 for i, v in enumerate(variables) if v.causality == "output"]
    indices.append(len(variables) + 1)
    for index in indices:
        ET.SubElement(outputs, "Unknown", {"index": str(index)})
        ET.SubElement(initial, "Unknown", {"index": str(index)})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _wrapper(package: CPackage, law: smc_design.ControlLaw, sample_time: float) -> str:
    _, numbers = _variables(package)
    return (
        template_environment("templates_fmu")
        .get_template("fmu.c.j2")
        .render(
            name=package.name,
            version=smc_design.__version__,
            guid=_guid(package),
            sampled=law.sampled,
            period=repr(sample_time),
            first_dt=repr(sample_time),
            starts=bool(package.manifest.get("measured_starts")),
            **numbers,
        )
    )


@dataclass(frozen=True)
class Fmu:
    """A built FMU.

    Attributes
    ----------
    name
        ``<name>.fmu``.
    data
        The FMU archive's bytes.
    sample_time
        Its communication step (``DefaultExperiment stepSize``).
    files
        The archive's member names.
    """

    name: str
    data: bytes
    sample_time: float
    files: tuple[str, ...]


_BUILT: dict[tuple[str, float], Fmu] = {}


def _sample_time(design_sample_time: float | None) -> float:
    return float(design_sample_time) if design_sample_time else _SAMPLE_TIME


def build_fmu(
    package: CPackage, law: smc_design.ControlLaw, sample_time: float | None = None
) -> Fmu:
    """The FMU of ``package``: sources, ``modelDescription.xml`` and this platform's binary
    (built with gcc).

    Parameters
    ----------
    sample_time
        The communication step (the law's sample time; 1 ms when ``None``).

    Raises
    ------
    ToolchainError
        No C compiler, or the wrapper does not build.
    """
    period = _sample_time(sample_time)
    key = (_guid(package) + package.real, period)
    if key in _BUILT:
        return _BUILT[key]
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        raise ToolchainError("gcc is needed to build the FMU's binary (install gcc)")
    members: dict[str, bytes] = {
        "modelDescription.xml": model_description(package, law, period).encode(),
        f"sources/{package.name}.c": package.files[f"{package.name}.c"].encode(),
        f"sources/{package.name}.h": package.files[f"{package.name}.h"].encode(),
        f"sources/{package.name}_fmu.c": _wrapper(package, law, period).encode(),
        f"sources/{_GLUE_HEADER}": _template(_GLUE_HEADER).encode(),
        f"documentation/{package.name}.json": package.files[f"{package.name}.json"].encode(),
    }
    with tempfile.TemporaryDirectory(prefix="smc_design_fmu_") as name:
        folder = Path(name)
        for member, data in members.items():
            if member.startswith("sources/"):
                (folder / member.removeprefix("sources/")).write_bytes(data)
        library = folder / f"{package.name}{_library_suffix()}"
        done = run_tool(
            [
                compiler,
                "-std=c99",
                "-O2",
                "-ffp-contract=off",
                "-fPIC",
                "-shared",
                "-Wall",
                "-Wextra",
                "-Werror",
                *precision_of(package.real).warning_flags,
                "-o",
                str(library),
                str(folder / f"{package.name}_fmu.c"),
                str(folder / f"{package.name}.c"),
                "-lm",
            ]
        )
        if done.returncode != 0:
            raise ToolchainError("the FMU's binary does not build", done.stderr)
        members[f"binaries/{platform_folder()}/{library.name}"] = library.read_bytes()
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for member, data in members.items():
            archive.writestr(member, data)
    built = Fmu(f"{package.name}.fmu", buffer.getvalue(), period, tuple(members))
    _BUILT.clear()  # one at a time: the check and the files of one codegen run share it
    _BUILT[key] = built
    return built


def fmu_files(
    package: CPackage, law: smc_design.ControlLaw, report: dict[str, Any]
) -> dict[str, bytes]:
    """The files ``codegen --target fmu`` writes beside the package: ``<name>.fmu``."""
    built = build_fmu(package, law, report.get("sample_time"))
    return {built.name: built.data}


def fmu_check(
    package: CPackage, law: smc_design.ControlLaw, sample_time: float | None = None
) -> dict[str, Any]:
    """Build the FMU (communication step ``sample_time``, 1 ms when ``None``) and validate it
    with FMPy where FMPy is installed.

    Returns
    -------
    dict
        ``{name, available, file, bytes, platform, sample_time, variables, validated,
        problems}``.
    """
    built = build_fmu(package, law, sample_time)
    variables, _ = _variables(package)
    report: dict[str, Any] = {
        "name": "fmu",
        "available": True,
        "file": built.name,
        "bytes": len(built.data),
        "platform": platform_folder(),
        "sample_time": built.sample_time,
        "variables": len(variables) + 1,
        "fmi_version": "2.0",
    }
    report.update(_validated(built))
    return report


def _validated(built: Fmu) -> dict[str, Any]:
    try:
        from fmpy.validation import validate_fmu
    except ImportError:
        return {"validated": False, "problems": ["FMPy is not installed (pip install fmpy)"]}
    with tempfile.TemporaryDirectory(prefix="smc_design_fmu_check_") as name:
        path = Path(name) / built.name
        path.write_bytes(built.data)
        problems = [str(p) for p in validate_fmu(str(path))]
    return {"validated": not problems, "problems": problems}


def describe_fmu(report: dict[str, Any]) -> str:
    """The report of `fmu_check` in one line."""
    checked = (
        "valid by FMPy"
        if report.get("validated")
        else f"NOT validated ({'; '.join(report.get('problems', []))[:200]})"
    )
    return (
        f"fmu: {report['file']}, FMI {report['fmi_version']} co-simulation,"
        f" {report['variables']} variables, a {report['platform']} binary,"
        f" communication step {report['sample_time']:g} s, {report['bytes']} B; {checked}"
    )
