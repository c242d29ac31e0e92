"""Writing output files: nothing half-written is ever left on disk, nothing of the user's is
ever removed or replaced.

An output folder may be the user's own (a firmware tree, a results folder with notes in it).
`OutputFolder` writes each of its files atomically (a temporary file beside it, then a rename)
and keeps a record, ``.smc-design-files.json`` in the folder, of the files it wrote and their
SHA-256. A file of the same name that is not in the record, or that was edited since, is the
user's: writing over it is refused with `OutputConflictError` unless ``force`` is given. A path that
is not a regular file (a folder, a FIFO, a device, a symbolic link) is never written over.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

from ..core.errors import DesignError

__all__ = [
    "RECORD_NAME",
    "OutputConflictError",
    "OutputFolder",
    "atomic_path",
    "output_file",
    "write_text_atomic",
]

RECORD_NAME = ".smc-design-files.json"


class OutputConflictError(DesignError):
    """A file of the user's stands where the toolkit would write; ``path`` names it.

    Examples
    --------
    >>> str(OutputConflictError("out", "/tmp/x/model.c"))  # doctest: +ELLIPSIS
    'out: /tmp/x/model.c exists and smc-design did not write it (or it was edited since)...'
    """

    def __init__(self, field: str, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        super().__init__(
            field,
            f"{self.path} exists and smc-design did not write it (or it was edited since):"
            " not replaced; force=True replaces it",
        )


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
    >>> with atomic_path(target) as tmp:
    ...     _ = tmp.write_text("done")
    >>> target.read_text()
    'done'
    """
    target = Path(path)
    handle, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(handle)
    os.chmod(name, 0o666 & ~_umask())  # mkstemp makes 0600; the result is an ordinary file
    temporary = Path(name)
    try:
        yield temporary
        os.replace(temporary, target)
    finally:
        temporary.unlink(missing_ok=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")
    return Path(path)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _is_working_folder_or_above(folder: Path) -> bool:
    here = Path.cwd().resolve()
    return here == folder or folder in here.parents


class OutputFolder:
    """A folder the toolkit writes its own files into, leaving every other file alone.

    Parameters
    ----------
    path
        The folder; created (with its parents) if missing. The working folder itself and the
        folders above it are refused: results go into a folder of their own.
    force
        Replace files of the same names that the toolkit did not write.
    field
        The parameter name used in error messages.
    working_folder
        Allow the working folder itself (for a single named file, such as a tuned design).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> root = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (root / "notes.txt").write_text("mine")
    >>> folder = OutputFolder(root)
    >>> folder.write_text("law.txt", "u = -k*s").name
    'law.txt'
    >>> sorted(p.name for p in root.iterdir())
    ['.smc-design-files.json', 'law.txt', 'notes.txt']
    >>> folder.write_text("notes.txt", "theirs")
    Traceback (most recent call last):
    ...
    smc_design.output.files.OutputConflictError: out: ... not replaced; force=True replaces it
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        force: bool = False,
        field: str = "out",
        working_folder: bool = False,
    ) -> None:
        self.field = field
        self.force = force
        self.path = self._prepare(Path(path), working_folder)
        self.written: list[Path] = []  # every file written here and in sub-folders, in order

    def _prepare(self, folder: Path, working_folder: bool) -> Path:
        shown = str(folder)
        resolved = folder.resolve()
        if not working_folder and _is_working_folder_or_above(resolved):
            raise DesignError(
                self.field,
                f"{shown} is the working folder or one above it: name a folder for the results",
            )
        if folder.exists() and not folder.is_dir():
            raise DesignError(self.field, f"{shown} exists and is not a folder")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DesignError(self.field, f"cannot create {shown}: {exc.strerror}") from None
        if not os.access(folder, os.W_OK | os.X_OK):
            raise DesignError(self.field, f"{shown} is not writable")
        return folder

    def folder(self, name: str) -> OutputFolder:
        """The sub-folder ``name``, under the same rules; what it writes is listed in this
        folder's `written` too."""
        child = OutputFolder(self.path / name, force=self.force, field=self.field)
        child.written = self.written
        return child

    def _record(self) -> dict[str, str]:
        try:
            record = json.loads((self.path / RECORD_NAME).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}  # no record, or one we cannot read: nothing here is known to be ours
        if not isinstance(record, dict):
            return {}
        return {str(k): str(v) for k, v in record.items()}

    def check(self, names: Iterable[str]) -> None:
        """Refuse now, before any work, if any of ``names`` may not be written."""
        record = self._record()
        for name in names:
            self._check_one(name, record)

    def _check_one(self, name: str, record: Mapping[str, str]) -> Path:
        if not name or name != Path(name).name or name in (".", "..", RECORD_NAME):
            raise DesignError(self.field, f"{name!r} is not a plain file name")
        target = self.path / name
        try:
            mode = target.lstat().st_mode
        except FileNotFoundError:
            return target
        except OSError as exc:
            raise DesignError(self.field, f"cannot inspect {target}: {exc.strerror}") from None
        if not stat.S_ISREG(mode):
            raise DesignError(self.field, f"{target} exists and is not a regular file")
        if self.force or record.get(name) == _sha256(target):
            return target
        raise OutputConflictError(self.field, target)

    @contextlib.contextmanager
    def file(self, name: str) -> Iterator[Path]:
        """Yield a temporary path for ``name``; it becomes ``name`` when the block succeeds."""
        target = self._check_one(name, self._record())
        try:
            with atomic_path(target) as temporary:
                yield temporary
        except PermissionError as exc:
            raise DesignError(self.field, f"cannot write {target}: {exc.strerror}") from None
        self._remember({name: _sha256(target)})

    def write_text(self, name: str, text: str) -> Path:
        """Write ``text`` as the file ``name``; returns its path."""
        with self.file(name) as temporary:
            temporary.write_text(text, encoding="utf-8")
        return self.path / name

    def save(self, name: str, writer: Callable[[Path], object]) -> Path:
        """Let ``writer(path)`` write the file ``name`` (through a temporary path)."""
        with self.file(name) as temporary:
            writer(temporary)
        return self.path / name

    def write_files(self, files: Mapping[str, str]) -> list[Path]:
        """Write several text files: all are checked and staged before the first is renamed
        into place, so a refusal or a failure leaves none of them half-written."""
        record = self._record()
        targets = {name: self._check_one(name, record) for name in files}
        staged: dict[str, Path] = {}
        try:
            for name, text in files.items():
                handle, temporary = tempfile.mkstemp(dir=self.path, prefix=f".{name}.")
                with os.fdopen(handle, "w", encoding="utf-8") as stream:
                    stream.write(text)
                os.chmod(temporary, 0o666 & ~_umask())
                staged[name] = Path(temporary)
            for name, temporary in staged.items():
                os.replace(temporary, targets[name])
        except PermissionError as exc:
            raise DesignError(self.field, f"cannot write in {self.path}: {exc.strerror}") from None
        finally:
            for temporary in staged.values():
                temporary.unlink(missing_ok=True)
        self._remember({name: _sha256(path) for name, path in targets.items()})
        return list(targets.values())

    def _remember(self, written: Mapping[str, str]) -> None:
        self.written += [
            self.path / name for name in written if self.path / name not in self.written
        ]
        record = {**self._record(), **written}
        text = json.dumps(dict(sorted(record.items())), indent=1) + "\n"
        write_text_atomic(self.path / RECORD_NAME, text)


def output_file(
    path: str | os.PathLike[str], *, force: bool = False, field: str = "out"
) -> tuple[OutputFolder, str]:
    """The folder and name of a single output file, checked now (before any long work).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> folder, name = output_file(pathlib.Path(tempfile.mkdtemp()) / "tuned.toml")
    >>> name
    'tuned.toml'
    """
    target = Path(path)
    if target.name in ("", ".", "..") or (target.exists() and target.is_dir()):
        raise DesignError(field, f"{path} is a folder, not a file name")
    folder = OutputFolder(target.parent, force=force, field=field, working_folder=True)
    folder.check([target.name])
    return folder, target.name
