"""A Ctrl-C while the command line is still loading the toolkit: one line and code 130, as
one a moment later, not Python's traceback of the import it stopped."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

__all__ = ["interrupted_quietly"]


def _is_command_line() -> bool:
    """Whether this process is ``smc-design`` (the console script or ``python -m
    smc_design``), not a user's script or a test run that imports the package."""
    if os.path.basename(sys.argv[0]) in ("smc-design", "smc-design.exe"):
        return True
    argv = list(getattr(sys, "orig_argv", ()))
    return any(a == "-m" and argv[i + 1 : i + 2] == ["smc_design"] for i, a in enumerate(argv))


@contextlib.contextmanager
def interrupted_quietly() -> Iterator[None]:
    """Within the block (the package's imports), a Ctrl-C in the command line exits with
    ``smc-design: interrupted`` and code 130; elsewhere it is raised as it came.

    Examples
    --------
    >>> with interrupted_quietly():
    ...     pass
    """
    try:
        yield
    except KeyboardInterrupt:
        if not _is_command_line():
            raise
        sys.stderr.write("smc-design: interrupted\n")
        raise SystemExit(130) from None
