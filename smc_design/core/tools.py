"""Every external program the toolkit runs (compilers, cppcheck, QEMU, cmake, the programs it
builds), with a time limit: the one place for both.

A compiler, cppcheck or QEMU that never returns (a wedged license server, a network file
system, a broken wrapper script) would otherwise hold ``smc-design codegen`` forever. `run`
starts the tool in a process group of its own, and when its time in `TIMEOUTS` runs out kills
the whole group (a compiler driver's cc1 and as, a wrapper script's children) and raises a
one-line `ToolchainError` naming the tool and the time. On Linux each tool is also killed when
the toolkit itself dies outright (SIGKILL, an out-of-memory kill), which no handler of the
toolkit sees: a cppcheck of a killed codegen ran on for 50 minutes.
"""

from __future__ import annotations

import ctypes
import functools
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from .errors import ToolchainError

__all__ = ["TIMEOUTS", "die_with_parent", "run", "timeout_for"]

# seconds each tool may take before it is killed (docs/c_abi.md, "Tool time limits"). The
# largest built-in law (48 kB of C) compiles in 0.2 s with gcc -O2, 0.5 s with the sanitizers,
# and cppcheck reads it in 1.2 s: 50 times that and more for a slow or loaded machine, and a
# hung tool ends `codegen` in about a minute. The keys are the programs' names ("program": one
# the toolkit built itself, the test-vector and benchmark programs).
TIMEOUTS: dict[str, float] = {
    "gcc": 60.0,
    "cc": 60.0,
    "cppcheck": 60.0,
    "arm-none-eabi-gcc": 60.0,
    "arm-none-eabi-size": 20.0,
    "arm-none-eabi-nm": 20.0,
    "qemu-system-arm": 60.0,
    "avr-gcc": 60.0,
    "avr-g++": 60.0,
    "avr-ar": 20.0,
    "avr-size": 20.0,
    "size": 20.0,
    "cmake": 120.0,
    "program": 60.0,
}
_KILL_WAIT_S = 5.0  # for the killed group's pipes to close


def timeout_for(tool: str) -> float:
    """The time limit of ``tool`` (a name or a path: its file name is looked up; a tool that
    is not in `TIMEOUTS` has the limit of a compiler).

    Examples
    --------
    >>> timeout_for("/usr/bin/cppcheck") == TIMEOUTS["cppcheck"]
    True
    """
    return TIMEOUTS.get(Path(tool).name, TIMEOUTS["gcc"])


_PR_SET_PDEATHSIG = 1


@functools.cache
def _prctl() -> Callable[..., int] | None:
    """libc's prctl, looked up in this process (so that the child of a fork only calls it)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that has the child killed (SIGKILL) when this process dies, or
    ``None`` where the system has no such request (not Linux)."""
    prctl = _prctl()
    if prctl is None:
        return None

    def request() -> None:  # in the child between fork and exec: one libc call
        prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)

    return request


def run(
    command: Sequence[str],
    tool: str | None = None,
    cwd: str | os.PathLike[str] | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run ``command`` (text output captured, never raising for an exit code) within the
    time of ``tool`` in `TIMEOUTS` (by default the command's own program; ``"program"`` for
    one the toolkit built).

    Raises
    ------
    ToolchainError
        The tool is missing, or did not finish in its time (then its process group was
        killed): ``"gcc did not finish in 60 s (killed; smc_design.core.tools.TIMEOUTS)"``.

    Examples
    --------
    >>> run(["true"]).returncode
    0
    """
    name = Path(command[0]).name
    limit = timeout_for(tool or name)
    try:
        process = subprocess.Popen(
            list(command),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            cwd=cwd,
            start_new_session=True,  # its own process group, killed as a whole
            preexec_fn=die_with_parent(),
        )
    except OSError as exc:
        raise ToolchainError(f"{name} could not be started: {exc}") from None
    try:
        stdout, stderr = process.communicate(timeout=limit)
    except subprocess.TimeoutExpired:
        _kill_group(process)
        raise ToolchainError(
            f"{name} did not finish in {limit:g} s (killed; smc_design.core.tools.TIMEOUTS)"
        ) from None
    except BaseException:  # KeyboardInterrupt: no tool outlives the toolkit
        _kill_group(process)
        raise
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def _kill_group(process: subprocess.Popen[str]) -> None:
    killpg = getattr(os, "killpg", None)  # POSIX; elsewhere the tool itself
    try:
        if killpg is None:
            raise ProcessLookupError
        killpg(process.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        process.kill()
    try:
        process.communicate(timeout=_KILL_WAIT_S)
    except subprocess.TimeoutExpired:  # a child that left the group still holds the pipes
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()
        process.wait(timeout=_KILL_WAIT_S)
