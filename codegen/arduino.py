"""The Arduino target (``--target arduino``, a row of `codegen.targets.TARGETS`): the verified
float package as an Arduino library (1.5 format) with an example sketch, built for the Uno
against the Arduino AVR core, sized, and its sketch run in simavr over Serial.

The library, at the top of ``--out DIR``::

    library.properties            the Arduino IDE's description of the library
    library.json                  PlatformIO's
    src/<name>.h, src/<name>.c    the package's C, unchanged
    examples/<name>/<name>.ino    the sketch: every sample time, x and r in, u out
    extras/<name>.json            the package's manifest (with the verification's figures)

Only validated identifiers (the design's names) and numbers (the sample time, the vector
lengths) reach the generated text. The check builds the core (its C, C++ and assembler files,
archived as the Arduino builder does), ``src/`` and the sketch (an ``.ino`` becomes a ``.cpp``
with ``#include <Arduino.h>`` first) with the flags of the core's ``platform.txt`` for the
Uno, links them with ``--gc-sections`` and reports the flash and RAM ``avr-size`` gives, as
the Arduino IDE does. Each tool runs within its time (`smc_design.core.tools.TIMEOUTS`).
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import json
import math
import re
import shutil
import tempfile
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import smc_design
from smc_design.core import DesignError, ToolchainError, run_tool

from .abi import literal, macro_prefix
from .package import CPackage, _vectors, package_files, template_environment
from .precision import precision_of

__all__ = [
    "BAUD",
    "CORE_PATHS",
    "CPP_FLAGS",
    "C_FLAGS",
    "DEFAULT_PERIOD",
    "SHADOWED_HEADERS",
    "TOOLS",
    "UNO",
    "arduino",
    "arduino_files",
    "build_sketch",
    "describe_arduino",
    "library_names",
    "library_package",
    "missing",
]

TOOLS = ("avr-gcc", "avr-g++", "avr-ar", "avr-size")
CORE_PATHS = (
    Path("/usr/share/arduino/hardware/arduino/avr"),  # Debian's arduino-core-avr
    Path("/usr/local/share/arduino/hardware/arduino/avr"),
)
"""Where the Arduino AVR core is looked for (and ``~/.arduino15/packages/arduino/hardware/
avr/<version>``, the IDE's own, newest first)."""
UNO = {
    "board": "uno",
    "chip": "Arduino Uno, ATmega328P at 16 MHz",
    "mcu": "atmega328p",
    "f_cpu": 16_000_000,
    "variant": "standard",
    "flash": 32_256,  # boards.txt uno.upload.maximum_size: 32 KiB less the bootloader
    "ram": 2_048,  # uno.upload.maximum_data_size
}
DEFINES = (
    f"-mmcu={UNO['mcu']}",
    f"-DF_CPU={UNO['f_cpu']}L",
    "-DARDUINO=10807",
    "-DARDUINO_AVR_UNO",
    "-DARDUINO_ARCH_AVR",
)
C_FLAGS = ("-Os", "-std=gnu11", "-ffunction-sections", "-fdata-sections")
"""platform.txt's ``compiler.c.flags`` (without ``-g``, ``-MMD`` and link-time optimization)."""
CPP_FLAGS = (
    "-Os",
    "-std=gnu++11",
    "-fpermissive",
    "-fno-exceptions",
    "-ffunction-sections",
    "-fdata-sections",
    "-fno-threadsafe-statics",
    "-Wno-error=narrowing",
)
"""platform.txt's ``compiler.cpp.flags`` (the same three left out)."""
S_FLAGS = ("-x", "assembler-with-cpp")
CORE_FLAGS = ("-w", "-DDECIMAL_DIG=__DECIMAL_DIG__")
"""The core is built without warnings, as the IDE's default; and with ``DECIMAL_DIG``, which
the core's ``WString.cpp`` (1.8.7) needs in C++11 and the ``<float.h>`` of avr-gcc before 7
defines for C only (gcc 7's defines it for C++11 too, as this)."""
OURS = ("-Wall", "-Wextra", "-Werror")
"""The library's C and the sketch are built with the IDE's "All" warnings, as errors."""
BAUD = 115_200
DEFAULT_PERIOD = 1e-3
"""The sketch's sample time, seconds, for a design without a scenario."""
SIM_LINES = 16
"""Lines of test inputs the sketch is given over Serial in simavr."""
SIM_SECONDS = 10
"""Simulated seconds the sketch may take to answer them all."""
SHADOWED_HEADERS = frozenset(
    # the C standard's, avr-libc's top-level, the AVR core's and its libraries', the IDE's
    # bundled libraries': the builder puts src/ on the -I path and picks a library by the name
    # of the header a sketch includes, case-insensitively on Windows and macOS
    "assert complex ctype errno fenv float inttypes iso646 limits locale math setjmp signal"
    " stdalign stdarg stdatomic stdbool stddef stdint stdio stdlib stdnoreturn string tgmath"
    " threads time uchar wchar wctype alloca fcntl unistd stdfix stdfix-avrlibc"
    " arduino client hardwareserial hardwareserial_private ipaddress pluggableusb print"
    " printable server stream usbapi usbcore usbdesc udp wcharacter wstring binary new"
    " wiring_private pins_arduino eeprom hid spi softwareserial wire servo stepper"
    " liquidcrystal ethernet sd keyboard mouse firmata".split()
)
"""Design names a library may not take: its ``src/<name>.h`` would stand for that header."""


# --- the library ---------------------------------------------------------------------------


def library_names(name: str) -> list[str]:
    """The paths, relative to ``--out``, of the library of design ``name``, in the order they
    are written (``library.properties`` last: a library only once it is whole).

    Raises
    ------
    DesignError
        Naming ``name``, when ``src/<name>.h`` would stand for a header of C, avr-libc or the
        Arduino core or libraries (`SHADOWED_HEADERS`).

    Examples
    --------
    >>> library_names("paper_nsmc")[:3]
    ['src/paper_nsmc.h', 'src/paper_nsmc.c', 'examples/paper_nsmc/paper_nsmc.ino']
    >>> library_names("Servo")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: name: 'Servo' cannot name an Arduino library: src/Servo.h would ...
    """
    if name.lower() in SHADOWED_HEADERS:
        raise DesignError(
            "name",
            f"{name!r} cannot name an Arduino library: src/{name}.h would stand for the"
            f" <{name}.h> of C, avr-libc or Arduino (the builder puts src/ on the -I path):"
            " rename the design",
        )
    header, source, _, _, manifest = package_files(name)
    return [
        f"src/{header}",
        f"src/{source}",
        f"examples/{name}/{name}.ino",
        f"extras/{manifest}",
        "library.json",
        "library.properties",
    ]


def library_package(package: CPackage, period: float | None = None) -> CPackage:
    """``package`` as an Arduino library: its files in the library's layout (`library_names`),
    its manifest with ``sketch``: ``{sample_time, sample_us, baud}``.

    Parameters
    ----------
    package
        A float package (`codegen.generate`).
    period
        The sketch's sample time, seconds (`DEFAULT_PERIOD` when ``None``): a whole number of
        microseconds, below 2^31 of them.

    Raises
    ------
    DesignError
        Naming ``real`` for a double package (avr-gcc's ``double`` is 32 bits),
        ``scenario.sample_time`` for a period the sketch cannot keep, ``name`` as
        `library_names`.

    Examples
    --------
    >>> from codegen import generate
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> library = library_package(generate(law, "float"), 0.002)
    >>> sorted(library.files)[:2]
    ['examples/paper_nsmc/paper_nsmc.ino', 'extras/paper_nsmc.json']
    >>> library.manifest["sketch"]
    {'sample_time': 0.002, 'sample_us': 2000, 'baud': 115200}
    """
    from .firmware import refuse_precision

    refuse_precision("arduino", ("float",), package.real)
    names = library_names(package.name)
    period = DEFAULT_PERIOD if period is None else period
    sketch = {"sample_time": float(period), "sample_us": _microseconds(period), "baud": BAUD}
    manifest = {**package.manifest, "sketch": sketch}
    header, source = package_files(package.name)[:2]
    texts = [
        package.files[header],
        package.files[source],
        _sketch(package, sketch),
        json.dumps(manifest, indent=2) + "\n",
        _library_json(package),
        _library_properties(package),
    ]
    return replace(package, files=dict(zip(names, texts)), manifest=manifest)


def _microseconds(period: float) -> int:
    """The period in whole microseconds, or `DesignError` naming ``scenario.sample_time``."""
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
        raise DesignError("scenario.sample_time", f"{period!r} must be a number of seconds > 0")
    us = round(period * 1e6)
    if not 1 <= us < 2**31 or abs(us - period * 1e6) > 1e-6 * us:
        raise DesignError(
            "scenario.sample_time",
            f"{period:g} s: the Arduino sketch keeps a whole number of microseconds (micros()),"
            " from 1 us to 2^31 us",
        )
    return us


def _version() -> str:
    """The library's version: the generator's, as x.y.z (the Library Manager's rule)."""
    match = re.match(r"\d+\.\d+\.\d+", smc_design.__version__)
    return match.group(0) if match else "0.0.0"


def _sentence(package: CPackage) -> tuple[str, str]:
    m = package.manifest
    sentence = (
        f"The {package.name} sliding mode controller, generated and verified by smc-design"
        f" ({package.real})."
    )
    paragraph = (
        f"{package.name}_step computes the commands {', '.join(m['inputs'])} from the state"
        f" {', '.join(m['states'])}"
        + (f" and the references {', '.join(m['references'])}" if m["references"] else "")
        + ". C99, no heap, reentrant; the example sketch runs it every sample time over Serial."
    )
    return sentence, paragraph


def _library_properties(package: CPackage) -> str:
    sentence, paragraph = _sentence(package)
    header = package_files(package.name)[0]
    lines = [
        f"name={package.name}",
        f"version={_version()}",
        "author=smc-design",
        "maintainer=smc-design",
        f"sentence={sentence}",
        f"paragraph={paragraph}",
        "category=Signal Input/Output",
        "url=",
        "architectures=*",
        f"includes={header}",
    ]
    return "\n".join(lines) + "\n"


def _library_json(package: CPackage) -> str:
    sentence, paragraph = _sentence(package)
    data = {
        "name": package.name,
        "version": _version(),
        "description": f"{sentence} {paragraph}",
        "keywords": ["control", "sliding mode", "smc-design"],
        "authors": [{"name": "smc-design"}],
        "frameworks": "arduino",
        "platforms": "*",
        "headers": package_files(package.name)[0],
        "build": {"srcDir": "src", "includeDir": "src"},
        "export": {"exclude": ["extras"]},
    }
    return json.dumps(data, indent=2) + "\n"


def _sketch(package: CPackage, sketch: dict[str, Any]) -> str:
    m, name = package.manifest, package.name
    n_x, n_r = len(m["states"]), len(m["references"])
    precision = precision_of(package.real)
    environment = template_environment("templates_arduino")
    prefix = macro_prefix(name)
    context = {
        "name": name,
        "PREFIX": prefix,
        "version": smc_design.__version__,
        "real": package.real,
        "states": m["states"],
        "references": m["references"],
        "inputs": m["inputs"],
        "stateful": bool(m["controller_states"]),
        "start": bool(m.get("measured_starts")),
        "n_values": n_x + n_r,
        "r_size": f"{prefix}_N_REFERENCES" if n_r else "1 /* no references */",
        "line_size": 17 * (n_x + n_r) + 2,  # "-1.23456789e-038," per number
        "sample_us": sketch["sample_us"],
        "sample_time": literal(sketch["sample_time"], precision, "sample_time"),
        "period_text": f"{sketch['sample_time']:g}",
        "baud": sketch["baud"],
        "input_fields": ",".join([*m["states"], *m["references"]]),
        "output_fields": ",".join(["code", *m["inputs"]]),
    }
    return environment.get_template("sketch.ino.j2").render(context)


# --- the build -----------------------------------------------------------------------------


def _core() -> Path | None:
    """The Arduino AVR core: the first of `CORE_PATHS` (or the IDE's newest) that has
    ``cores/arduino/Arduino.h`` and the Uno's variant."""
    home = sorted((Path.home() / ".arduino15/packages/arduino/hardware/avr").glob("*"))
    for root in (*CORE_PATHS, *reversed(home)):
        if (root / "cores/arduino/Arduino.h").is_file() and (
            root / "variants" / UNO["variant"] / "pins_arduino.h"
        ).is_file():
            return root
    return None


def missing() -> list[str]:
    """What the check needs and is not installed: the tools of `TOOLS`, and
    ``arduino-core-avr`` when no core is found (empty when all are there).

    Examples
    --------
    >>> all(isinstance(what, str) for what in missing())
    True
    """
    return _missing(_core())


def _missing(core: Path | None) -> list[str]:
    gone = [tool for tool in TOOLS if shutil.which(tool) is None]
    return gone + ([] if core is not None else ["arduino-core-avr (the Arduino AVR core)"])


def _core_version(core: Path) -> str:
    text = (core / "platform.txt").read_text("utf-8", errors="replace")
    match = re.search(r"^version=(\S+)", text, re.MULTILINE)
    return match.group(1) if match else "unknown"


def _includes(core: Path, *more: Path) -> list[str]:
    folders = (core / "cores/arduino", core / "variants" / UNO["variant"], *more)
    return [f"-I{folder}" for folder in folders]


def _compile(source: Path, target: Path, includes: Sequence[str], warnings: Sequence[str]) -> None:
    """Compile one file of C, C++ or assembler with the core's flags for the Uno."""
    if source.suffix == ".c":
        command = ["avr-gcc", *C_FLAGS]
    elif source.suffix == ".cpp":
        command = ["avr-g++", *CPP_FLAGS]
    else:
        command = ["avr-gcc", *S_FLAGS]
    command += [*warnings, *DEFINES, *includes, "-c", str(source), "-o", str(target)]
    done = run_tool(command)
    if done.returncode != 0:
        raise ToolchainError(f"{source.name} does not build for the Arduino Uno", done.stderr)


_CACHE: list[Path] = []


def _cache() -> Path:
    """A folder for this process's builds of the core and the simavr driver, removed at
    exit."""
    if not _CACHE:
        folder = Path(tempfile.mkdtemp(prefix="smc_design_arduino_"))
        atexit.register(shutil.rmtree, folder, True)
        _CACHE.append(folder)
    return _CACHE[0]


@functools.lru_cache(maxsize=4)
def _core_archive(core: Path) -> Path:
    """The core built for the Uno and archived (``core.a``, as the builder does: only what a
    sketch uses is linked), once per process."""
    folder = _cache() / f"core_{hashlib.sha256(str(core).encode()).hexdigest()[:12]}"
    folder.mkdir(exist_ok=True)
    sources = sorted(
        p for p in (core / "cores/arduino").iterdir() if p.suffix in (".c", ".cpp", ".S")
    )
    includes = _includes(core)
    objects = [folder / f"{p.name}.o" for p in sources]
    with ThreadPoolExecutor() as pool:
        list(pool.map(lambda p, o: _compile(p, o, includes, CORE_FLAGS), sources, objects))
    archive = folder / "core.a"
    done = run_tool(["avr-ar", "rcs", str(archive), *map(str, objects)])
    if done.returncode != 0:
        raise ToolchainError("the Arduino core does not archive", done.stderr)
    return archive


def _write_tree(files: dict[str, str], folder: Path) -> None:
    for name, text in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def _sizes(elf: Path) -> dict[str, int]:
    """The IDE's figures: flash = .text + .data, RAM = .data + .bss (bytes)."""
    done = run_tool(["avr-size", "-A", str(elf)])
    if done.returncode != 0:
        raise ToolchainError(f"avr-size failed on {elf.name}", done.stderr)
    sections = {k: int(v) for k, v in re.findall(r"^(\.\w+)\s+(\d+)", done.stdout, re.MULTILINE)}
    data = sections.get(".data", 0)
    return {"flash": sections.get(".text", 0) + data, "ram": data + sections.get(".bss", 0)}


def build_sketch(library: CPackage, folder: Path) -> Path:
    """Build the example sketch of ``library`` (`library_package`) for the Uno in ``folder``:
    the core, ``src/`` and the sketch, linked as the Arduino builder links them; returns the
    ELF.

    Raises
    ------
    ToolchainError
        A tool or the core is missing, or a file does not build.
    """
    core = _core()
    gone = _missing(core)
    if gone or core is None:
        raise ToolchainError(f"the Arduino build needs {', '.join(gone)} (not installed)")
    name = library.name
    root = folder / name
    _write_tree(library.files, root)
    sketch = folder / "sketch"
    sketch.mkdir()
    ino = root / "examples" / name / f"{name}.ino"
    source = sketch / f"{name}.ino.cpp"  # what the builder makes of an .ino
    source.write_text(
        f'#include <Arduino.h>\n#line 1 "{name}.ino"\n' + ino.read_text("utf-8"), encoding="utf-8"
    )
    includes = _includes(core, root / "src")
    objects = [sketch / f"{name}.ino.cpp.o", sketch / f"{name}.c.o"]
    _compile(source, objects[0], includes, OURS)
    _compile(root / "src" / f"{name}.c", objects[1], includes, OURS)
    elf = folder / f"{name}.ino.elf"
    done = run_tool(
        [
            "avr-gcc",
            "-Os",
            "-Wl,--gc-sections",
            f"-mmcu={UNO['mcu']}",
            "-o",
            str(elf),
            *map(str, objects),
            str(_core_archive(core)),
            "-lm",
        ]
    )
    if done.returncode != 0:
        raise ToolchainError(f"the {name} sketch does not link for the Arduino Uno", done.stderr)
    return elf


# --- the check -----------------------------------------------------------------------------


def arduino(
    package: CPackage, law: smc_design.ControlLaw, sample_time: float | None = None
) -> dict[str, Any]:
    """The check of ``codegen --target arduino`` on a verified float package: lay it out as a
    library (`library_package`), build its sketch for the Uno, size it, and run it in simavr
    over Serial against the host.

    Returns
    -------
    dict
        ``{name, available, sample_time, board, chip, core, compiler, built, flash, ram,
        flash_max, ram_max, fits, simavr}``; ``available`` False with a ``reason`` (and the
        ``sample_time``) when a tool or the core is missing, or the core does not build with
        the compiler installed. ``simavr`` is ``{ran, lines, codes_match, max_rel_err}``, or
        ``{ran: false, reason}``.

    Raises
    ------
    DesignError
        As `library_package`.
    ToolchainError
        When the library's C or its sketch does not build.
    """
    library = library_package(package, sample_time)
    period = library.manifest["sketch"]["sample_time"]
    core = _core()
    gone = _missing(core)
    reason = f"missing: {', '.join(gone)}"
    if not gone and core is not None:
        try:  # a core that does not build here is the machine's, not the library's
            _core_archive(core)
            reason = ""
        except ToolchainError as exc:
            reason = f"the Arduino core at {core} does not build here: {exc}"
    if reason or core is None:
        return {"name": "arduino", "available": False, "reason": reason, "sample_time": period}
    with tempfile.TemporaryDirectory(prefix="smc_design_arduino_") as name:
        folder = Path(name)
        elf = build_sketch(library, folder)
        sizes = _sizes(elf)
        simulated = _simulate(package, library, law, elf, folder)
    version = run_tool(["avr-gcc", "-dumpversion"]).stdout.strip()
    return {
        "name": "arduino",
        "available": True,
        "sample_time": period,
        "board": UNO["board"],
        "chip": UNO["chip"],
        "core": {"path": str(core), "version": _core_version(core)},
        "compiler": f"avr-gcc {version}",
        "built": True,
        **sizes,
        "flash_max": UNO["flash"],
        "ram_max": UNO["ram"],
        "fits": sizes["flash"] <= UNO["flash"] and sizes["ram"] <= UNO["ram"],
        "simavr": simulated,
    }


def arduino_files(
    package: CPackage, law: smc_design.ControlLaw, report: dict[str, Any]
) -> dict[str, bytes]:
    """The library's files (`library_package` at the report's ``sample_time``), path ->
    bytes: what ``codegen --target arduino`` writes instead of the package's five.

    Examples
    --------
    >>> from codegen import generate
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> files = arduino_files(generate(law, "float"), law, {"sample_time": 0.001})
    >>> files["library.properties"].splitlines()[0]
    b'name=paper_nsmc'
    """
    del law  # the package carries everything
    library = library_package(package, report.get("sample_time"))
    return {path: text.encode("utf-8") for path, text in library.files.items()}


@functools.lru_cache(maxsize=1)
def _driver() -> Path:
    """The simavr driver (`targets_data/simavr_sketch.c`), built once per process."""
    from .firmware import simavr_program

    return simavr_program("simavr_sketch.c", _cache(), "driver")


def _rows(law: smc_design.ControlLaw) -> np.ndarray:
    """`SIM_LINES` test inputs, each a multiple of 2^-10: exact in float and in a short
    decimal, so that the sketch's strtod and the host read the same numbers."""
    return np.round(_vectors(law, SIM_LINES) * 1024.0) / 1024.0


def _line(row: np.ndarray) -> str:
    return ",".join(f"{v:.10f}".rstrip("0").rstrip(".") for v in row)


def _answers(text: str) -> list[list[float]]:
    """The sketch's answer lines (not the '#' comments): code, u..."""
    rows = []
    for line in text.replace("\r", "").splitlines():
        if line and not line.startswith("#"):
            rows.append([float(v) for v in line.split(",")])
    return rows


def _simulate(
    package: CPackage, library: CPackage, law: smc_design.ControlLaw, elf: Path, folder: Path
) -> dict[str, Any]:
    """The sketch in simavr, fed `SIM_LINES` lines over Serial one at a time, and the same
    inputs stepped by the host build of the same C (`codegen.link`, from the same start and
    with dt the sample time)."""
    from .firmware import board_of, build_firmware
    from .pil import firmware_answers

    if shutil.which("gcc") is None:
        return {"ran": False, "reason": "missing: gcc (the simavr driver is built with it)"}
    rows = _rows(law)
    (folder / "lines.txt").write_text("".join(_line(r) + "\n" for r in rows), encoding="utf-8")
    try:
        done = run_tool(
            [
                str(_driver()),
                str(elf),
                UNO["mcu"],
                str(UNO["f_cpu"]),
                str(folder / "lines.txt"),
                str(SIM_SECONDS),
            ],
            tool="program",
        )
    except ToolchainError as exc:
        return {"ran": False, "reason": str(exc)}
    answers = _answers(done.stdout)
    if done.returncode != 0 or len(answers) != len(rows):
        reason = done.stderr.strip().splitlines()[-1:] or [f"exit {done.returncode}"]
        return {
            "ran": False,
            "reason": f"{len(answers)} of {len(rows)} lines answered: {reason[0]}",
        }
    host = folder / "host"
    host.mkdir()
    firmware = build_firmware(package, board_of("host"), host)
    replies = firmware_answers(
        package, firmware, rows, "host", library.manifest["sketch"]["sample_time"]
    )
    codes = [int(a[0]) for a in answers]
    codes_match = codes == [reply.code for reply in replies]
    errors = [
        float(np.max(np.abs(np.array(a[1:]) - b.command) / np.maximum(np.abs(b.command), 1.0)))
        for a, b in zip(answers, replies)
        if a[0] == 0 and b.code == 0
    ]
    return {
        "ran": True,
        "lines": len(rows),
        "codes_match": codes_match,
        "max_rel_err": max(errors, default=0.0),
    }


def describe_arduino(report: dict[str, Any]) -> str:
    """The report of `arduino` in one line.

    Examples
    --------
    >>> describe_arduino({"name": "arduino", "available": False, "reason": "missing: avr-g++"})
    'arduino: not checked (missing: avr-g++)'
    """
    if not report.get("available"):
        return f"arduino: not checked ({report.get('reason')})"
    sim = report["simavr"]
    ran = (
        f"simavr: {sim['lines']} lines over Serial answered, codes"
        f" {'match' if sim['codes_match'] else 'DIFFER'}, max relative error"
        f" {sim['max_rel_err']:.2e} against the host"
        if sim.get("ran")
        else f"simavr did not run ({sim.get('reason')})"
    )
    fits = "" if report["fits"] else " (does NOT fit the Uno)"
    return (
        f"arduino ({report['chip']}; Arduino AVR core {report['core']['version']},"
        f" {report['compiler']}): the library and its example sketch build,"
        f" {report['flash']:,} of {report['flash_max']:,} B flash, {report['ram']:,} of"
        f" {report['ram_max']:,} B RAM{fits}; {ran}"
    )
