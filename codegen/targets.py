"""Where generated C runs: one `Target` row each, with the check it runs on a verified
package and the line that reports it. A new target (an Arduino core, a processor in the loop)
is a module with its check and a row of `TARGETS`; the CLI's ``--target`` choices and `build`
take every row.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from typing import Any

import smc_design
from smc_design.core import DesignError

from .arduino import arduino, arduino_files, describe_arduino, library_names
from .cortex_m4 import (
    ARM_FLAGS,
    DOUBLE_ROUTINES,
    TOOLS,
    cortex_m4,
    describe_cortex_m4,
    host_outputs,
    tools_available,
)
from .firmware import BOARDS, check_board_name, refuse_precision
from .package import CPackage, package_files

__all__ = [
    "ARM_FLAGS",
    "DOUBLE_ROUTINES",
    "TARGETS",
    "TOOLS",
    "Target",
    "cortex_m4",
    "host_outputs",
    "target_of",
    "tools_available",
]

Check = Callable[[CPackage, smc_design.ControlLaw], dict[str, Any]]


def _later(module: str, name: str) -> Callable[..., Any]:
    """``codegen.<module>.<name>``, imported when first called: a target's machinery (the
    loop, FMPy's checks) only when that target is asked for."""

    def call(*args: Any) -> Any:
        return getattr(importlib.import_module(f".{module}", __package__), name)(*args)

    return call


@dataclass(frozen=True)
class Target:
    """A row of `TARGETS`.

    Attributes
    ----------
    name
        The ``--target`` value.
    meaning
        What the target is, in words (``--help``, the docs).
    check
        ``(package, law) -> report``: what the target runs on a package that passed the
        host verification (a dict with at least ``name``; ``available`` False with a
        ``reason`` when a tool is missing); ``None``: the host verification is all.
    describe
        The report in one line (``None``: nothing to add to the verification's line).
    timed
        Whether ``check`` takes the design's sample time too, ``(package, law, sample_time)``
        (``None`` for a design without a sampled scenario).
    outputs
        ``name -> file names``: the files the target writes beside the package for a design
        called ``name`` (checked in the output folder before any work).
    files
        ``(package, law, report) -> {file name: bytes}``: those files.
    reals
        The precisions the target offers (another is refused before any work).
    replaces_package
        Whether the target's files stand instead of the package's five (the Arduino library
        holds the package's C in a layout of its own, paths with sub-folders).
    board
        Whether the target builds the package beside a board's own files (`refuse` then
        refuses a design named like one of them).
    reserved_variables
        Names the target's variables may not take (the FMU's ``time``: FMI tools name the
        independent variable so).
    """

    name: str
    meaning: str
    check: Check | None = None
    describe: Callable[[dict[str, Any]], str] | None = None
    timed: bool = False
    outputs: Callable[[str], tuple[str, ...]] | None = None
    files: Callable[[CPackage, smc_design.ControlLaw, dict[str, Any]], dict[str, bytes]] | None = (
        None
    )
    reals: tuple[str, ...] = ("double", "float")
    replaces_package: bool = False
    board: bool = False
    reserved_variables: frozenset[str] = frozenset()

    def refuse(self, real: str, name: str, law: smc_design.ControlLaw | None = None) -> None:
        """Refuse, before any work, a precision the target does not offer (`DesignError`
        naming ``real``, the rule of `codegen.firmware.Board.check_real`), a design name
        its files cannot take (naming ``name``: for a board, one of its build's own files,
        `codegen.firmware.check_board_name`) or, given the ``law``, a signal or parameter
        named like one of `reserved_variables` (naming the field that declares it)."""
        refuse_precision(self.name, self.reals, real)
        if self.board:
            check_board_name(name)
        self.file_names(name)
        if law is not None and self.reserved_variables:
            model = law.model
            groups = {
                "model.states": law.signal_names,
                "model.references": model.reference_names,
                "model.inputs": model.input_names,
                "parameters": list(law.parameters),
            }
            for field, names in groups.items():
                taken = sorted(set(names) & self.reserved_variables)
                if taken:
                    raise DesignError(
                        field,
                        f"{taken[0]!r} cannot name a variable of the {self.name}: its tools"
                        f" take {taken[0]!r} for the independent variable (FMPy cannot feed"
                        " it): rename it",
                    )

    def output_names(self, name: str) -> list[str]:
        """Every path written for design ``name``, relative to ``--out``: the package's five
        (unless `replaces_package`) and the target's own."""
        own = list(self.file_names(name))
        return own if self.replaces_package else [*package_files(name), *own]

    def run(
        self, package: CPackage, law: smc_design.ControlLaw, sample_time: float | None = None
    ) -> dict[str, Any]:
        """The target's report on ``package`` (``{"name": ...}`` alone for the host)."""
        if self.check is None:
            return {"name": self.name}
        if self.timed:
            return self.check(package, law, sample_time)  # type: ignore[call-arg]
        return self.check(package, law)

    def file_names(self, name: str) -> tuple[str, ...]:
        """The files the target adds beside the package of design ``name``."""
        return () if self.outputs is None else self.outputs(name)

    def extra_files(
        self, package: CPackage, law: smc_design.ControlLaw, report: dict[str, Any]
    ) -> dict[str, bytes]:
        """The target's own files for a package (`files`), or none."""
        return {} if self.files is None else self.files(package, law, report)

    def line(self, report: dict[str, Any]) -> str:
        """The report in one line ('' when the target adds nothing)."""
        return "" if self.describe is None else self.describe(report)


TARGETS: Mapping[str, Target] = {
    row.name: row
    for row in (
        Target("host", "this machine's C compiler: the verification against the Python law"),
        Target(
            "cortex-m4",
            "a Cortex-M4F: cross-compiled, sized, checked for double-precision routines, and"
            " the test vectors run on QEMU (mps2-an386)",
            cortex_m4,
            describe_cortex_m4,
            board=True,
        ),
        Target(
            "cortex-m0",
            "a Cortex-M0 without FPU (software float): the processor-in-the-loop firmware"
            " built, sized, and the test vectors run on QEMU (microbit) over its serial port",
            partial(_later("pil", "board_vectors"), "cortex-m0"),
            _later("pil", "describe_board"),
            board=True,
        ),
        Target(
            "avr",
            "an ATmega328P (Arduino Uno class), float only: the firmware built with avr-gcc,"
            " sized, and the test vectors run in simavr over its serial port",
            partial(_later("pil", "board_vectors"), "avr"),
            _later("pil", "describe_board"),
            reals=BOARDS["avr"].reals,
            board=True,
        ),
        Target(
            "fmu",
            "an FMI 2.0 co-simulation FMU of the controller (<name>.fmu beside the package:"
            " sources, modelDescription.xml, this platform's binary), validated with FMPy where"
            " it is installed",
            _later("fmu", "fmu_check"),
            _later("fmu", "describe_fmu"),
            timed=True,
            outputs=_later("fmu", "fmu_names"),
            files=_later("fmu", "fmu_files"),
            reserved_variables=frozenset({"time"}),
        ),
        Target(
            "arduino",
            "an Arduino library (float only) with an example sketch, instead of the package's"
            " files: built for the Uno against the Arduino AVR core, sized, and the sketch run"
            " in simavr over Serial",
            arduino,  # type: ignore[arg-type]
            describe_arduino,
            timed=True,
            outputs=lambda name: tuple(library_names(name)),
            files=arduino_files,
            reals=("float",),  # avr-gcc's double is 32 bits: the avr board's rule
            replaces_package=True,
        ),
    )
}


def target_of(name: str) -> Target:
    """The row of ``name``, or `DesignError` naming ``target``.

    Examples
    --------
    >>> target_of("cortex-m4").name
    'cortex-m4'
    """
    try:
        return TARGETS[name]
    except (KeyError, TypeError):
        raise DesignError(
            "target", f"unknown target {name!r} (one of: {', '.join(TARGETS)})"
        ) from None
