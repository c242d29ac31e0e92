"""Where a design comes from: the built-in design files shipped in ``smc_design/designs``
and design files on disk, read with a size limit."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from ..core.errors import DesignError

__all__ = ["BUILTIN_DESIGNS", "MAX_FILE_BYTES", "builtin_designs", "builtin_text", "read_source"]

MAX_FILE_BYTES = 1_000_000


def builtin_designs() -> list[str]:
    """Names of the designs shipped with the package.

    Examples
    --------
    >>> "paper_nsmc" in builtin_designs()
    True
    """
    folder = resources.files("smc_design") / "designs"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


BUILTIN_DESIGNS = tuple(builtin_designs())


def builtin_text(name: str) -> str:
    """The text of the built-in design ``name``.

    Examples
    --------
    >>> builtin_text("paper_nsmc").startswith("name = ")
    True
    """
    return (resources.files("smc_design") / "designs" / f"{name}.toml").read_text("utf-8")


def read_source(source: str | os.PathLike[str]) -> tuple[str, str]:
    """The text of a design and where it came from (``builtin:<name>`` or the path).

    Raises
    ------
    DesignError
        On ``design``: no such file or built-in, a file over `MAX_FILE_BYTES`, unreadable.
    """
    name = os.fspath(source)
    if name in BUILTIN_DESIGNS:
        return builtin_text(name), f"builtin:{name}"
    file = Path(name)
    if not file.is_file():
        builtins = ", ".join(BUILTIN_DESIGNS)
        raise DesignError(
            "design", f"no such file or built-in design {name!r} (built-ins: {builtins})"
        )
    if file.stat().st_size > MAX_FILE_BYTES:
        raise DesignError("design", f"{name}: larger than {MAX_FILE_BYTES} bytes")
    try:
        return file.read_text(encoding="utf-8"), str(file)
    except (OSError, UnicodeDecodeError) as exc:
        raise DesignError("design", f"{name}: cannot be read ({exc})") from None
