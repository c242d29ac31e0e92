"""The Cortex-M4F target (``--target cortex-m4``, a row of `codegen.targets.TARGETS`):
cross-compile for a Cortex-M4F, report the controller's size, prove
the float build uses no double-precision routine, and run the test-vector program on QEMU.

Uses ``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard`` with
newlib's ``rdimon.specs`` (semihosting) and ``qemu-system-arm -M mps2-an386``, each within its
time limit (`smc_design.core.tools.TIMEOUTS`).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import smc_design
from smc_design.core import ToolchainError, run_tool

from .firmware import check_board_name
from .package import CPackage, codegen_data
from .verify import compile_test_vectors, strict_flags

__all__ = [
    "ARM_FLAGS",
    "DOUBLE_ROUTINES",
    "TOOLS",
    "cortex_m4",
    "describe_cortex_m4",
    "host_outputs",
    "tools_available",
]

ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "qemu-system-arm")
# double-precision soft-float helpers and libm entry points without the f suffix
DOUBLE_ROUTINES = re.compile(
    r"^(__aeabi_d\w+|__aeabi_[fi]2d|__aeabi_d2\w+|(sin|cos|tan|asin|acos|atan|atan2|sinh|cosh|"
    r"tanh|exp|log|pow|sqrt|fabs|fmin|fmax|floor|ceil)$)"
)


def tools_available() -> list[str]:
    """The cross tools that are missing (empty when all are installed)."""
    return [tool for tool in TOOLS if shutil.which(tool) is None]


def _data(name: str) -> str:
    return codegen_data("targets_data", name)


def _write(package: CPackage, folder: Path) -> None:
    for file_name, text in package.files.items():
        (folder / file_name).write_text(text, encoding="utf-8")
    (folder / "startup.c").write_text(_data("startup_cortex_m4.c"))
    (folder / "cortex_m_vectors.h").write_text(_data("cortex_m_vectors.h"))
    (folder / "link.ld").write_text(_data("cortex_m4.ld"))


def _run(command: list[str], tool: str | None = None) -> subprocess.CompletedProcess[str]:
    return run_tool(command, tool=tool)


def host_outputs(package: CPackage, folder: Path) -> np.ndarray:
    """Build and run the test-vector program on the host: rows (code, u...)."""
    program = folder / "host_vectors"
    built = compile_test_vectors(package, folder, program)
    if built.returncode != 0:
        raise ToolchainError("host test-vector build failed", built.stderr)
    return _parse(_run([str(program)], tool="program").stdout)


def _parse(text: str) -> np.ndarray:
    rows = [[float(v) for v in line.split()] for line in text.splitlines() if line.strip()]
    return np.array(rows)


def cortex_m4(package: CPackage, law: smc_design.ControlLaw) -> dict[str, Any]:
    """Cross-compile, size, check and run ``package`` for a Cortex-M4F.

    Returns
    -------
    dict
        ``{name, text_bytes, data_bytes, bss_bytes, double_routines, qemu: {ran, max_rel_err,
        vectors}}`` (``ran`` False with a ``reason`` when a tool is missing or QEMU fails).

    Raises
    ------
    DesignError
        Naming ``name`` for a design named like one of the build's own files
        (`codegen.firmware.check_board_name`).
    """
    check_board_name(package.name)
    missing = tools_available()
    if missing:
        return {
            "name": "cortex-m4",
            "available": False,
            "reason": f"missing tools: {', '.join(missing)}",
        }
    del law  # the package carries everything; kept in the signature for symmetry with host
    with tempfile.TemporaryDirectory(prefix="smc_design_m4_") as name:
        folder = Path(name)
        _write(package, folder)
        flags = [*ARM_FLAGS, *strict_flags(package.real)]
        objects = folder / f"{package.name}.o"
        built = _run(
            [
                "arm-none-eabi-gcc",
                *flags,
                "-c",
                "-o",
                str(objects),
                str(folder / f"{package.name}.c"),
            ]
        )
        if built.returncode != 0:
            raise ToolchainError("cross-compilation failed", built.stderr)
        size = _run(["arm-none-eabi-size", "-A", str(objects)]).stdout
        sections = dict(re.findall(r"^(\.\w+)\s+(\d+)", size, re.MULTILINE))
        text_bytes = sum(int(v) for k, v in sections.items() if k.startswith((".text", ".rodata")))
        data_bytes = int(sections.get(".data", 0))
        bss_bytes = int(sections.get(".bss", 0))
        undefined = _run(["arm-none-eabi-nm", "-u", str(objects)]).stdout.split()
        doubles = sorted({s for s in undefined if DOUBLE_ROUTINES.match(s)})
        report: dict[str, Any] = {
            "name": "cortex-m4",
            "available": True,
            "flags": ARM_FLAGS,
            "text_bytes": text_bytes,
            "data_bytes": data_bytes,
            "bss_bytes": bss_bytes,
            "double_routines": doubles,
        }
        report["qemu"] = _qemu(package, folder)
    return report


def _qemu(package: CPackage, folder: Path) -> dict[str, Any]:
    elf = folder / "test_vectors.elf"
    linked = _run(
        [
            "arm-none-eabi-gcc",
            *ARM_FLAGS,
            "-O2",
            "-std=c99",
            "--specs=rdimon.specs",
            "-T",
            str(folder / "link.ld"),
            "-o",
            str(elf),
            str(folder / "startup.c"),
            str(folder / f"{package.name}.c"),
            str(folder / f"{package.name}_test_vectors.c"),
            "-lm",
        ]
    )
    if linked.returncode != 0:
        return {"ran": False, "reason": f"link failed: {linked.stderr[:400]}"}
    try:
        run = _run(
            [
                "qemu-system-arm",
                "-M",
                "mps2-an386",
                "-nographic",
                "-semihosting",
                "-kernel",
                str(elf),
            ]
        )
    except ToolchainError as exc:  # did not finish in its time: information, as documented
        return {"ran": False, "reason": str(exc)}
    emulated = _parse(run.stdout)
    host = host_outputs(package, folder)
    if emulated.shape != host.shape:
        return {
            "ran": False,
            "reason": f"QEMU printed {emulated.shape[0]} rows, host"
            f" {host.shape[0]}: {run.stderr[:300]}",
        }
    codes_match = bool(np.array_equal(emulated[:, 0], host[:, 0]))
    ok = host[:, 0] == 0
    err = np.abs(emulated[ok, 1:] - host[ok, 1:]) / np.maximum(np.abs(host[ok, 1:]), 1.0)
    return {
        "ran": True,
        "vectors": int(host.shape[0]),
        "codes_match": codes_match,
        "max_rel_err": float(err.max()) if err.size else 0.0,
    }


def describe_cortex_m4(report: dict[str, Any]) -> str:
    """The report of `cortex_m4` in one line."""
    if not report.get("available"):
        return f"cortex-m4: not checked ({report.get('reason')})"
    doubles = ", ".join(report["double_routines"]) or "none"
    qemu = report["qemu"]
    ran = (
        f"QEMU mps2-an386 ran {qemu['vectors']} test vectors, max relative error"
        f" {qemu['max_rel_err']:.2e} against the host"
        if qemu.get("ran")
        else f"QEMU did not run ({qemu.get('reason')})"
    )
    return (
        f"cortex-m4: {report['text_bytes']} B code, {report['data_bytes']} B data,"
        f" {report['bss_bytes']} B bss; double-precision routines: {doubles}; {ran}"
    )
