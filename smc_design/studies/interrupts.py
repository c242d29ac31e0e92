"""Ctrl-C during the many-run work: a study stops after the chunk that is running, tuning
stops its search; either keeps what it found so far."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["handling_ctrl_c"]


@contextlib.contextmanager
def handling_ctrl_c(on_press: Callable[[int], None]) -> Iterator[None]:
    """Call ``on_press(n)`` at the n-th Ctrl-C inside the block instead of raising
    `KeyboardInterrupt` there (``on_press`` may raise it itself).

    Off the main thread Python cannot set handlers, and an ignored SIGINT or a handler set
    from C (which Python could not put back) is left as it is: then nothing changes.

    Examples
    --------
    >>> import os, signal
    >>> presses = []
    >>> with handling_ctrl_c(presses.append):
    ...     os.kill(os.getpid(), signal.SIGINT)
    >>> presses
    [1]
    """
    current = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or not callable(current):
        yield
        return
    count = 0

    def record(signum: int, frame: Any) -> None:
        nonlocal count
        count += 1
        on_press(count)

    previous = signal.signal(signal.SIGINT, record)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
