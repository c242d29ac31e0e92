"""CasADi functions compiled by its JIT, with their files kept out of the user's folders, the
one content key of a compiled loop, and CasADi and SUNDIALS kept quiet on the terminal."""

from __future__ import annotations

import atexit
import contextlib
import functools
import gc
import hashlib
import json
import os
import sys
import tempfile
import threading
from collections.abc import Iterator, Mapping
from typing import Any

import casadi

__all__ = ["compiled_function", "loop_key", "quiet_casadi"]


def compiled_function(
    name: str, inputs: list[Any], outputs: list[Any], jit_options: Mapping[str, Any]
) -> casadi.Function:
    """A CasADi function, compiled by the JIT when ``jit_options`` are given; the JIT's files
    go to a private temporary folder, not the user's working directory."""
    if not jit_options:
        return casadi.Function(name, inputs, outputs)
    with _JIT_LOCK, _jit_work_directory():  # the work directory is CasADi's global setting
        return casadi.Function(name, inputs, outputs, dict(jit_options))


def loop_key(document: Mapping[str, Any], *structure: Any) -> str:
    """The content key of a compiled loop: the design's document and what else shapes the
    loop (a scenario, whether it is compiled). A design loaded again from the same file has
    the same key, so a process builds each loop once (`simulate`, a study's workers).

    Examples
    --------
    >>> loop_key({"name": "a"}, None) == loop_key({"name": "a"}, None)
    True
    >>> loop_key({"name": "a"}, None) == loop_key({"name": "a"}, True)
    False
    """
    text = json.dumps([document, [repr(s) for s in structure]], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


_JIT_LOCK = threading.Lock()


@contextlib.contextmanager
def _jit_work_directory() -> Iterator[None]:
    """CasADi's JIT writes its C file and library to a global work directory, the current one
    by default, and a killed process leaves them there: use one temporary folder per process
    and restore the caller's setting afterwards."""
    previous = casadi.GlobalOptions.getTempWorkDir()
    casadi.GlobalOptions.setTempWorkDir(_jit_directory() + os.sep)
    try:
        yield
    finally:
        casadi.GlobalOptions.setTempWorkDir(previous)


@functools.cache
def _jit_directory() -> str:
    path = tempfile.mkdtemp(prefix="smc_design_jit_")
    atexit.register(_remove_if_empty, path)
    return path


def _remove_if_empty(path: str) -> None:
    # CasADi deletes its files when its functions die, which can be after atexit: a
    # non-empty folder is left to them (removing it would make CasADi warn on stderr).
    gc.collect()  # functions held only by reference cycles die now, with their files
    with contextlib.suppress(OSError):
        os.rmdir(path)


@contextlib.contextmanager
def quiet_casadi() -> Iterator[None]:
    """SUNDIALS and CasADi print an integrator's failures on stdout and stderr, once per
    internal step; the failure is reported once, as a divergence: keep both streams clean."""
    saved = [os.dup(1), os.dup(2)]
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        with (
            open(os.devnull, "w") as sink,
            contextlib.redirect_stdout(sink),  # CasADi's Python layer writes to sys.stdout/err
            contextlib.redirect_stderr(sink),
        ):
            for fd in (1, 2):
                os.dup2(sink.fileno(), fd)
            yield
    finally:
        _flush_c_streams()  # what the C side buffered goes to the sink, not to the caller
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)


def _flush_c_streams() -> None:
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)
