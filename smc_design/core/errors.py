"""The exception types a user of the toolkit has to know about.

`DesignError` for input the toolkit refuses, `ToolchainError` for a tool it needs that is
missing or failed, `CheckFailedError` for a check of its own output that failed,
`OutputWriteError` for an output file the system would not let it write (a full disk).
Anything else is an internal error. And `Terminated`, SIGTERM raised as Ctrl-C raises
`KeyboardInterrupt`, with the signals a command was sent noted (`note_signal`), so that one
a C extension swallowed or turned into another exception is still taken for what it was
(`raise_if_signalled`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "CheckFailedError",
    "DesignError",
    "OutputWriteError",
    "Terminated",
    "ToolchainError",
    "caller_stacklevel",
    "forget_signals",
    "note_signal",
    "raise_if_signalled",
    "reject_unknown_keys",
    "signalled",
]


class Terminated(BaseException):
    """SIGTERM (``timeout``, a job scheduler, ``kill``), raised where Python noticed it: a
    `BaseException`, as `KeyboardInterrupt`, so that no handler of errors takes it."""


_NOTED: list[int] = []


def note_signal(number: int) -> None:
    """Note that the process was sent signal ``number`` (a signal handler's first act)."""
    _NOTED.append(number)


def signalled() -> int | None:
    """The first signal noted since `forget_signals`, or None.

    Examples
    --------
    >>> forget_signals(); signalled() is None
    True
    """
    return _NOTED[0] if _NOTED else None


def forget_signals() -> None:
    """Forget the noted signals (a command's start)."""
    _NOTED.clear()


def raise_if_signalled() -> None:
    """Raise `Terminated` (SIGTERM) or `KeyboardInterrupt` (another signal) if one was noted:
    the interrupt that a C extension caught (CasADi's overload resolution took it for a type
    mismatch and went on, or raised NotImplementedError or ImportError in its place).

    Examples
    --------
    >>> forget_signals(); note_signal(signal.SIGTERM)
    >>> try:
    ...     raise_if_signalled()
    ... except Terminated:
    ...     print("terminated")
    terminated
    >>> forget_signals()
    """
    number = signalled()
    if number == signal.SIGTERM:
        raise Terminated
    if number is not None:
        raise KeyboardInterrupt


class DesignError(ValueError):
    """A design file, expression or argument that the toolkit refuses.

    The message is one line that starts with the offending field, for example
    ``surfaces[1].reaching.power[0]: 9/5 must be in (0, 1)``.

    Parameters
    ----------
    field
        Dotted path of the offending field (``""`` when the whole input is at fault).
    message
        What is wrong, in one line.

    Examples
    --------
    >>> err = DesignError("parameters.k1", "must be a finite number")
    >>> str(err)
    'parameters.k1: must be a finite number'
    >>> err.field
    'parameters.k1'
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = _printable(str(field))
        self.reason = _printable(" ".join(str(message).split()))
        super().__init__(f"{self.field}: {self.reason}" if self.field else self.reason)


def _printable(text: str) -> str:
    r"""``text`` with every character that is not printable escaped (a key of a design file
    may hold a newline or a terminal escape: the message stays one line, and inert).

    Examples
    --------
    >>> _printable("tuning.a\nb")
    'tuning.a\\nb'
    """
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _one_line(message: str, details: str) -> str:
    """``message``, then the first line of ``details`` and how many more there are."""
    text = " ".join(str(message).split())
    lines = [" ".join(line.split()) for line in str(details).splitlines() if line.strip()]
    if lines:
        text += f": {lines[0]}"
        if len(lines) > 1:
            text += f" (and {len(lines) - 1} more lines)"
    return text


class ToolchainError(RuntimeError):
    r"""A tool the toolkit needs (a C compiler, cppcheck, the ARM cross-compiler, QEMU) is
    missing or failed.

    Not a fault of the design (that is `DesignError`) nor of the toolkit: install or repair
    the tool. The message is one line; a tool's full output (a compiler's stderr, say) is
    kept in `details`, and its first line ends the message.

    Parameters
    ----------
    message
        What is missing or what failed, in one line.
    details
        The tool's own output, any number of lines (``""`` when there is none).

    Examples
    --------
    >>> err = ToolchainError("gcc is needed to verify generated C (install gcc)")
    >>> str(err)
    'gcc is needed to verify generated C (install gcc)'
    >>> err = ToolchainError("generated C does not compile", "x.c:3: error: oops\n  3 | oops")
    >>> str(err)
    'generated C does not compile: x.c:3: error: oops (and 1 more lines)'
    >>> err.details.splitlines()[1]
    '  3 | oops'
    """

    def __init__(self, message: str, details: str = "") -> None:
        self.reason = " ".join(str(message).split())
        self.details = str(details)
        super().__init__(_one_line(message, details))


class CheckFailedError(RuntimeError):
    """A check the toolkit runs on its own output failed: generated C not equal to the Python
    law, say.

    The tools worked and the input was accepted, yet the result is wrong: the output must not
    be used. The message is one line; the full account is kept in `details`.

    Parameters
    ----------
    message
        What failed, in one line.
    details
        More, any number of lines (``""`` when there is none).

    Examples
    --------
    >>> err = CheckFailedError("generated C failed verification: max relative error 0.1 > 1e-12")
    >>> str(err)
    'generated C failed verification: max relative error 0.1 > 1e-12'
    >>> isinstance(err, ToolchainError)
    False
    """

    def __init__(self, message: str, details: str = "") -> None:
        self.reason = " ".join(str(message).split())
        self.details = str(details)
        super().__init__(_one_line(message, details))


class OutputWriteError(OSError):
    """An output file or folder that the system would not let the toolkit write: no space
    left on the device, a quota, an input/output error.

    Not a fault of the design (a path that cannot be written at all, such as one in
    ``/proc``, is a `DesignError`): free some space, or repair the device, and run again.
    Nothing half-written is left behind and no file is replaced by a partial one. An
    `OSError`, so ``except OSError`` still catches it; the message is one line that starts
    with the field, as that of a `DesignError`.

    Parameters
    ----------
    field
        The parameter that named the folder (``"out"``).
    path
        The file or folder that could not be written.
    message
        What went wrong, in one line.
    code
        The ``errno`` of the failure (``None`` when unknown).

    Examples
    --------
    >>> import errno
    >>> err = OutputWriteError("out", "/tmp/x/a.c", "no space left on device in /tmp/x",
    ...                        errno.ENOSPC)
    >>> str(err)
    'out: no space left on device in /tmp/x'
    >>> err.errno == errno.ENOSPC, err.path.name
    (True, 'a.c')
    """

    def __init__(self, field: str, path: str | Path, message: str, code: int | None = None) -> None:
        super().__init__(code, " ".join(str(message).split()), str(path))
        self.field = _printable(str(field))
        self.path = Path(path)
        self.reason = _printable(" ".join(str(message).split()))

    def __str__(self) -> str:
        return f"{self.field}: {self.reason}" if self.field else self.reason

    def __reduce__(self) -> tuple[type, tuple[str, str, str, int | None]]:
        return type(self), (self.field, str(self.path), self.reason, self.errno)


# shown by their public names (smc_design.DesignError) wherever a traceback or a pickle
# names them, whichever module defines them
for _error in (DesignError, ToolchainError, CheckFailedError):
    _error.__module__ = "smc_design"


_PACKAGES = (
    *(
        str(Path(__file__).resolve().parents[2] / n) + os.sep
        for n in ("smc_design", "analysis", "codegen")
    ),
    contextlib.__file__,  # a `with` of the toolkit's is not the user's line either
)


def caller_stacklevel() -> int:
    """The ``stacklevel`` for `warnings.warn` that points at the first frame outside the
    toolkit's packages (and `contextlib`, through which its context managers run): a warning
    about a design shows the user's line (their ``load_design(...)``), not the toolkit's
    internals that noticed it.

    Examples
    --------
    >>> caller_stacklevel() >= 1
    True
    """
    level, frame = 1, sys._getframe(1)  # level 1: the frame that calls warnings.warn
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGES):
        level, frame = level + 1, frame.f_back
    return level if frame is not None else 1


def reject_unknown_keys(table: Mapping[str, Any], allowed: Iterable[str], where: str) -> None:
    """Refuse the first key of ``table`` that is not in ``allowed``, naming it under
    ``where`` (the top level when ``where`` is ``""``) and listing the allowed keys, sorted.

    Examples
    --------
    >>> reject_unknown_keys({"k": 1, "q": 2}, {"k"}, "smoothing")
    Traceback (most recent call last):
    ...
    smc_design.DesignError: smoothing.q: unknown key (allowed: k)
    """
    known = set(allowed)
    for key in table:
        if key not in known:
            prefix = f"{where}." if where else ""
            raise DesignError(
                f"{prefix}{key}", f"unknown key (allowed: {', '.join(sorted(known))})"
            )
