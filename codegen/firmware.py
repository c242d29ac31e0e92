"""The processor-in-the-loop firmware: the generated controller and the fixed `pil_main.c`,
built for a board, and the facts of each board as a row of `BOARDS`.

A board is a compiler and its flags, a port (its serial port and timer, `pil_port_*.c`), the
memory it has, the emulator that runs it and how its timer's ticks become instructions or
cycles. Under ``qemu-system-arm -icount shift=10`` virtual time advances 1024 ns per
instruction, so a timer of f Hz advances f * 1.024e-6 ticks per instruction (25.6 on the MPS2
SysTick at 25 MHz, 16.384 on the nRF51's TIMER0 at 16 MHz): the count is exact to the
instruction. simavr counts AVR cycles exactly; the bridge (`simavr_bridge.c`) hands them to
the firmware. Every tool runs within its time (`smc_design.core.tools.TIMEOUTS`).
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from smc_design.core import DesignError, ToolchainError, run_tool

from .package import CPackage, codegen_data
from .precision import precision_of
from .verify import strict_flags

__all__ = [
    "BOARDS",
    "BOARD_FILE_STEMS",
    "Board",
    "Firmware",
    "board_of",
    "build_firmware",
    "check_board_name",
    "refuse_precision",
    "simavr_program",
]

ICOUNT_SHIFT = 10
"""QEMU's ``-icount shift``: 2^10 ns of virtual time per instruction."""


def _data(name: str) -> str:
    return codegen_data("targets_data", name)


Runner = Callable[[Path, Path], list[str]]
"""``(elf, folder) -> command``: how a board runs a built firmware (serial port on stdin and
stdout); ``folder`` is the build's, for a runner that builds a program of its own."""


def _hosted(elf: Path, folder: Path) -> list[str]:
    """The host build is a program: it runs itself."""
    del folder
    return [str(elf)]


def _simavr(mcu: str, clock_hz: float) -> Runner:
    """The firmware in simavr, through smc-design's bridge (built here against libsimavr)."""

    def command(elf: Path, folder: Path) -> list[str]:
        bridge = simavr_program("simavr_bridge.c", folder, "bridge")
        return [str(bridge), str(elf), mcu, str(int(clock_hz))]

    return command


def simavr_program(source: str, folder: Path, what: str) -> Path:
    """One of smc-design's simavr drivers (``targets_data/<source>``, with its
    ``simavr_common.h``) built in ``folder`` against libsimavr; the program's path. ``what``
    names it in the error ("bridge", "driver")."""
    for name in (source, "simavr_common.h"):
        (folder / name).write_text(_data(name), encoding="utf-8")
    program = folder / Path(source).stem
    done = run_tool(["gcc", "-O2", "-o", str(program), str(folder / source), "-lsimavr"])
    if done.returncode != 0:
        raise ToolchainError(
            f"the simavr {what} does not build (install simavr and libsimavr-dev)", done.stderr
        )
    return program


def _qemu(machine: str) -> Runner:
    def command(elf: Path, folder: Path) -> list[str]:
        del folder
        return [
            "qemu-system-arm",
            "-M",
            machine,
            "-display",
            "none",
            "-monitor",
            "none",
            "-chardev",
            "stdio,id=pil,signal=off",
            "-serial",
            "chardev:pil",
            "-icount",
            f"shift={ICOUNT_SHIFT}",
            "-kernel",
            str(elf),
        ]

    return command


@dataclass(frozen=True)
class Board:
    """A row of `BOARDS`: where the firmware runs and what its numbers mean.

    Attributes
    ----------
    name
        The ``--target`` value.
    chip
        The processor, in words, and the class of chips it stands for.
    clock_hz
        The clock the sample-rate statement assumes (the class's usual clock).
    counts
        What a step's count is: ``"cycles"`` (exact), ``"instructions"`` (exact; a cycle
        count is at least this), ``"ns"`` (the host's clock).
    ticks_per_count
        Timer ticks per counted unit.
    compiler, size_tool
        The cross tools.
    flags
        The processor's compiler flags.
    port
        The port file (`pil_port.h`'s functions on this board).
    startup
        Start-up sources (and their headers) beside the port (none for a hosted build).
    memory
        (flash, RAM) bytes of the emulated chip; ``None`` on the host.
    emulator
        How the built firmware runs, its serial port on stdin and stdout (`Runner`).
    reals
        The precisions the board offers (avr-gcc's ``double`` is 32 bits: float only).
    paint
        Bytes of stack painted below the caller of each step (0: not measured).
    tools
        The programs it needs.
    optimization
        The optimization flag of its builds.
    not_warned
        Warning flags of `codegen.verify.strict_flags` that mean nothing on the board.
    link_script
        The linker script of a board without a C runtime's own (its ``FLASH_SIZE`` and
        ``RAM_SIZE`` are the row's `memory`), linked with newlib-nano and no start files.
    """

    name: str
    chip: str
    clock_hz: float
    counts: str
    ticks_per_count: float
    compiler: str
    size_tool: str
    flags: tuple[str, ...]
    port: str
    startup: tuple[str, ...]
    memory: tuple[int, int] | None
    emulator: Runner
    reals: tuple[str, ...] = ("double", "float")
    paint: int = 0
    tools: tuple[str, ...] = ()
    optimization: str = "-O2"
    not_warned: tuple[str, ...] = ()
    link_script: str | None = None

    def missing_tools(self) -> list[str]:
        """The programs of `tools` that are not installed."""
        return [tool for tool in self.tools if shutil.which(tool) is None]

    def check_real(self, real: str) -> None:
        """Refuse a precision the board does not offer, naming ``real``."""
        refuse_precision(self.name, self.reals, real)


BOARD_FILE_STEMS = frozenset(
    # the fixed sources of every board build (targets_data/*.c, *.h), the generated
    # pil_config.h, and the name the Cortex-M4 check writes its start-up file under
    {
        Path(entry.name).stem
        for entry in (resources.files("codegen") / "targets_data").iterdir()
        if Path(entry.name).suffix in (".c", ".h")
    }
    | {"pil_config", "startup"}
)
"""Design names a board build cannot take: its ``<name>.c``, ``<name>.h`` and ``<name>.o``
would be one of the build's own files, in the same folder (a design named ``pil_port`` ended
in "unknown type name 'pil_port_real'" from the toolkit's own temporary files)."""


def check_board_name(name: str) -> None:
    """Refuse, before any work, a design name that is one of `BOARD_FILE_STEMS`
    (`DesignError` naming ``name``).

    Examples
    --------
    >>> check_board_name("pendulum")
    >>> check_board_name("pil_port")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: name: 'pil_port' cannot be built for a board: ...
    """
    if name in BOARD_FILE_STEMS:
        raise DesignError(
            "name",
            f"{name!r} cannot be built for a board: {name}.c and {name}.h would be files of"
            " the board build's own (pil_main, pil_port, pil_config, the ports and start-up"
            " files): rename the design",
        )


def refuse_precision(target: str, reals: tuple[str, ...], real: str) -> None:
    """`DesignError` naming ``real`` when ``target`` offers only ``reals`` (a compiler whose
    double is 32 bits offers float alone).

    Examples
    --------
    >>> refuse_precision("avr", ("float",), "float")
    """
    precision_of(real)
    if real not in reals:
        raise DesignError(
            "real",
            f"{target} offers {', '.join(reals)} only: its compiler's double is 32 bits, so a"
            " double build would not be double precision",
        )


_ARM_LINK = ("-nostartfiles", "--specs=nano.specs", "--specs=nosys.specs")


def _cortex_m(
    name: str,
    chip: str,
    clock_hz: float,
    timer_hz: float,
    flags: tuple[str, ...],
    port: str,
    memory: tuple[int, int],
    machine: str,
    paint: int,
) -> Board:
    """A Cortex-M board on QEMU: its timer of ``timer_hz`` counts instructions under
    ``-icount``."""
    return Board(
        name=name,
        chip=chip,
        clock_hz=clock_hz,
        counts="instructions",
        ticks_per_count=timer_hz * 2**ICOUNT_SHIFT * 1e-9,
        compiler="arm-none-eabi-gcc",
        size_tool="arm-none-eabi-size",
        flags=flags,
        port=port,
        startup=("pil_startup_arm.c", "cortex_m_vectors.h"),
        memory=memory,
        emulator=_qemu(machine),
        link_script="pil_arm.ld",
        paint=paint,
        tools=("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm"),
    )


BOARDS: dict[str, Board] = {
    row.name: row
    for row in (
        Board(
            name="host",
            chip="this machine (the software in the loop)",
            clock_hz=0.0,
            counts="ns",
            ticks_per_count=1.0,
            compiler="gcc",
            size_tool="size",
            flags=(),
            port="pil_port_host.c",
            startup=(),
            memory=None,
            emulator=_hosted,
            tools=("gcc",),
        ),
        _cortex_m(
            "cortex-m4",
            "Cortex-M4F, hard float (STM32F4 class)",
            168e6,
            25e6,
            ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"),
            "pil_port_cmsdk.c",
            (4 << 20, 4 << 20),
            "mps2-an386",
            4096,
        ),
        _cortex_m(
            "cortex-m0",
            "Cortex-M0, no FPU: software float (RP2040, nRF51, STM32F0 class)",
            48e6,
            16e6,
            ("-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft"),
            "pil_port_nrf51.c",
            (256 << 10, 16 << 10),
            "microbit",
            2048,
        ),
        Board(
            name="avr",
            chip="ATmega328P, 8-bit (Arduino Uno class), float only",
            clock_hz=16e6,
            counts="cycles",
            ticks_per_count=1.0,
            compiler="avr-gcc",
            size_tool="avr-size",
            flags=("-mmcu=atmega328p",),
            port="pil_port_avr.c",
            startup=(),
            memory=(32 << 10, 2 << 10),
            emulator=_simavr("atmega328p", 16e6),
            reals=("float",),
            paint=640,
            tools=("avr-gcc", "avr-size", "gcc"),
            optimization="-Os",
            # double is float's 32 bits, and avr-libc's expf is a macro for exp: no promotion
            not_warned=("-Wdouble-promotion",),
        ),
    )
}


def board_of(name: str) -> Board:
    """The row of ``name``, or `DesignError` naming ``target``.

    Examples
    --------
    >>> board_of("avr").counts
    'cycles'
    """
    try:
        return BOARDS[name]
    except (KeyError, TypeError):
        raise DesignError(
            "target", f"unknown target {name!r} (one of: {', '.join(BOARDS)})"
        ) from None


@dataclass(frozen=True)
class Firmware:
    """A built firmware and what it costs.

    Attributes
    ----------
    command
        The command that runs it (its serial port on stdin and stdout).
    controller
        Bytes of the controller's object: ``{"flash": text + rodata + data, "ram": data + bss}``.
    firmware
        Bytes of the whole firmware (libm and the float routines included), same keys.
    stack_static
        The frame of ``<name>_step`` alone from ``-fstack-usage`` (callees not included), and
        the qualifier gcc gives it (``static``, ``dynamic``, ``bounded``).
    """

    command: list[str]
    controller: dict[str, int]
    firmware: dict[str, int]
    stack_static: tuple[int, str] | None


def _config(package: CPackage, board: Board) -> str:
    """pil_config.h: which controller the fixed firmware calls (a checked name and numbers)."""
    m, name = package.manifest, package.name
    n_x, n_r, n_u, n_c = package.lengths
    size = precision_of(package.real).numpy_dtype(0).itemsize
    payload = max(4 + (1 + n_x + n_r) * size, 12 + (n_u + n_c) * size, 16)
    lines = [
        "/* Written by smc-design: the controller the processor-in-the-loop firmware calls. */",
        f'#include "{name}.h"',
        f"#define PIL_REAL {name}_real",
        f"#define PIL_PARAMS {name}_params",
        f"#define PIL_DEFAULT_PARAMS {name}_default_params",
        f"#define PIL_N_X {n_x}u",
        f"#define PIL_N_R {n_r}u",
        f"#define PIL_N_U {n_u}u",
        f"#define PIL_N_C {n_c}u",
        f"#define PIL_MAX_PAYLOAD {payload}u",
        f"#define PIL_STACK_PAINT {board.paint}",
    ]
    if n_c:
        start = f"{name}_start_state(c, x)" if m.get("measured_starts") else f"{name}_init_state(c)"
        lines += [
            "#define PIL_HAS_STATE 1",
            f"#define PIL_STATE {name}_state",
            f"#define PIL_STEP_CALL(p, c, x, r, dt, u) {name}_step(p, c, x, r, dt, u)",
            f"#define PIL_START_STATE(c, x) {start}",
        ]
    else:
        lines += [
            "#define PIL_HAS_STATE 0",
            f"#define PIL_STEP_CALL(p, c, x, r, dt, u) {name}_step(p, x, r, u)",
        ]
    return "\n".join(lines) + "\n"


def _sizes(board: Board, path: Path) -> dict[str, int]:
    done = run_tool([board.size_tool, "-A", str(path)])
    if done.returncode != 0:
        raise ToolchainError(f"{board.size_tool} failed on {path.name}", done.stderr)
    sections = {k: int(v) for k, v in re.findall(r"^(\.\w+)\S*\s+(\d+)", done.stdout, re.M)}
    code = sum(v for k, v in sections.items() if k.startswith((".text", ".rodata", ".isr")))
    data = sections.get(".data", 0)
    bss = sections.get(".bss", 0)
    return {"flash": code + data, "ram": data + bss}


def _stack_usage(folder: Path, package: CPackage) -> tuple[int, str] | None:
    usage = folder / f"{package.name}.su"
    if not usage.exists():
        return None
    match = re.search(rf":{re.escape(package.name)}_step\s+(\d+)\s+(\w+)", usage.read_text("utf-8"))
    return (int(match.group(1)), match.group(2)) if match else None


def _compile(command: list[str], what: str) -> None:
    done = run_tool(command)
    if done.returncode != 0:
        raise ToolchainError(f"{what} does not build", done.stderr)


def build_firmware(package: CPackage, board: Board, folder: Path) -> Firmware:
    """Build the processor-in-the-loop firmware of ``package`` for ``board`` in ``folder``.

    Raises
    ------
    DesignError
        When the board does not offer the package's precision.
    ToolchainError
        When a tool is missing or a build fails.
    """
    board.check_real(package.real)
    check_board_name(package.name)
    missing = board.missing_tools()
    if missing:
        raise ToolchainError(f"{board.name} needs {', '.join(missing)} (not installed)")
    for file_name, text in package.files.items():
        (folder / file_name).write_text(text, encoding="utf-8")
    for file_name in ("pil_main.c", "pil_port.h", board.port, *board.startup):
        (folder / file_name).write_text(_data(file_name), encoding="utf-8")
    (folder / "pil_config.h").write_text(_config(package, board), encoding="utf-8")
    base = [board.compiler, *board.flags, "-std=c99", f"-I{folder}"]
    sections = ["-ffunction-sections", "-fdata-sections"]
    controller = folder / f"{package.name}.o"
    _compile(
        [
            *base,
            *(f for f in strict_flags(package.real) if f not in board.not_warned),
            board.optimization,
            *sections,
            "-fstack-usage",
            "-c",
            "-o",
            str(controller),
            str(folder / f"{package.name}.c"),
        ],
        f"the controller for {board.name}",
    )
    elf = folder / "pil_firmware.elf"
    link: list[str] = []
    if board.link_script is not None and board.memory is not None:
        script = _data(board.link_script)
        script = script.replace("FLASH_SIZE", str(board.memory[0])).replace(
            "RAM_SIZE", str(board.memory[1])
        )
        (folder / "pil.ld").write_text(script, encoding="utf-8")
        link = [*_ARM_LINK, "-T", str(folder / "pil.ld")]
    _compile(
        [
            *base,
            board.optimization,
            *sections,
            "-o",
            str(elf),
            *(
                str(folder / f)
                for f in (*board.startup, "pil_main.c", board.port)
                if f.endswith(".c")
            ),
            str(controller),
            *link,
            "-Wl,--gc-sections",
            "-lm",
        ],
        f"the processor-in-the-loop firmware for {board.name}",
    )
    command = board.emulator(elf, folder)
    sizes = _sizes(board, elf) if board.memory is not None else {}
    if board.memory is not None and (
        sizes["flash"] > board.memory[0] or sizes["ram"] + board.paint > board.memory[1]
    ):
        raise ToolchainError(
            f"the firmware does not fit the {board.chip}: {sizes['flash']} B of flash"
            f" (has {board.memory[0]}), {sizes['ram']} B of RAM and {board.paint} B of stack"
            f" (has {board.memory[1]})"
        )
    return Firmware(
        command=command,
        controller=_sizes(board, controller) if board.memory is not None else {},
        firmware=sizes,
        stack_static=_stack_usage(folder, package),
    )
