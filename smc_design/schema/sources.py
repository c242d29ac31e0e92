"""Where a design comes from: the built-in design files shipped in ``smc_design/designs``
and design files on disk, read with a size limit."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Any

from ..core.errors import DesignError

__all__ = [
    "BUILTIN_DESIGNS",
    "MAX_FILE_BYTES",
    "DesignSource",
    "builtin_designs",
    "builtin_text",
    "read_source",
]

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


class DesignSource(str):
    """Where a design came from: a built-in (``builtin:<name>``), a file (its path) or a
    mapping given in Python (``<mapping>``). It is the string it has always been (what
    ``Design.source`` shows), with its kind as data, so that nothing parses the string.

    Examples
    --------
    >>> source = DesignSource.builtin("paper_nsmc")
    >>> source, source.kind, source.builtin_name, source.folder
    ('builtin:paper_nsmc', 'builtin', 'paper_nsmc', None)
    >>> DesignSource.file("designs/arm.toml").folder
    PosixPath('designs')
    """

    kind: str
    builtin_name: str | None
    path: Path | None

    @classmethod
    def _make(cls, text: str, kind: str, name: str | None, path: Path | None) -> DesignSource:
        source = super().__new__(cls, text)
        source.kind, source.builtin_name, source.path = kind, name, path
        return source

    @classmethod
    def builtin(cls, name: str) -> DesignSource:
        """The built-in design ``name``."""
        return cls._make(f"builtin:{name}", "builtin", name, None)

    @classmethod
    def file(cls, path: str | os.PathLike[str]) -> DesignSource:
        """A design file at ``path``."""
        return cls._make(str(path), "file", None, Path(path))

    @classmethod
    def mapping(cls) -> DesignSource:
        """A mapping given in Python: no file, no folder."""
        return cls._make("<mapping>", "mapping", None, None)

    @property
    def folder(self) -> Path | None:
        """The folder relative paths inside the design are read from (None: not a file)."""
        return self.path.parent if self.path is not None else None

    def __reduce__(self) -> tuple[Any, ...]:
        return (DesignSource._make, (str(self), self.kind, self.builtin_name, self.path))


def builtin_text(name: str) -> str:
    """The text of the built-in design ``name``.

    Examples
    --------
    >>> builtin_text("paper_nsmc").startswith("name = ")
    True
    """
    return (resources.files("smc_design") / "designs" / f"{name}.toml").read_text("utf-8")


def read_source(source: str | os.PathLike[str]) -> tuple[str, DesignSource]:
    """The text of a design and where it came from (``builtin:<name>`` or the path).

    Raises
    ------
    DesignError
        On ``design``: no such file or built-in, a file over `MAX_FILE_BYTES`, unreadable.
    """
    name = os.fspath(source)
    try:
        return _read_source(name)
    except OSError as exc:  # a name longer than the system allows, a folder without access
        shown = name if len(name) <= 60 else name[:57] + "..."
        raise DesignError("design", f"{shown}: cannot be read ({exc.strerror})") from None


def _read_source(name: str) -> tuple[str, DesignSource]:
    if not name.strip():  # Path("") is the working folder
        raise DesignError("design", "empty: name a design file or a built-in design")
    file = Path(name)
    if name in BUILTIN_DESIGNS:
        if file.is_file():  # the built-in was read in its place, silently
            raise DesignError(
                "design",
                f"{name!r} is a built-in design and a file here: write ./{name} for the file,"
                " or rename it",
            )
        return builtin_text(name), DesignSource.builtin(name)
    if not file.is_file():
        if file.is_dir():
            raise DesignError("design", f"{name} is a folder, not a design file")
        if file.exists():
            raise DesignError(
                "design", f"{name} is not a regular file (a FIFO, a device): not read"
            )
        builtins = ", ".join(BUILTIN_DESIGNS)
        raise DesignError(
            "design", f"no such file or built-in design {name!r} (built-ins: {builtins})"
        )
    if file.stat().st_size > MAX_FILE_BYTES:
        raise DesignError("design", f"{name}: larger than {MAX_FILE_BYTES} bytes")
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DesignError("design", f"{name}: cannot be read ({exc})") from None
    # a byte order mark (Windows editors write one): not part of the TOML
    return text.removeprefix("\ufeff"), DesignSource.file(file)
