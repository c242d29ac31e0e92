"""Writing output files: nothing half-written is ever left on disk, nothing of the user's is
ever removed or replaced.

An output folder may be the user's own (a firmware tree, a results folder with notes in it).
`OutputFolder` writes each of its files atomically (a temporary file beside it, then a rename)
and keeps a record, ``.smc-design-files.json`` in the folder, of the files it wrote: for each
name its size and SHA-256. A file of the same name that is not in the record, or that was
edited since, is the user's: writing over it is refused with `OutputConflictError` unless
``force`` is given. A path that is not a regular file (a folder, a FIFO, a device, a symbolic
link) is never written over.

The rules in detail:

- Nothing inside the output folder is followed through a symbolic link: not a file, not a
  sub-folder (`OutputFolder.folder`), not the record. The folder the caller names may itself
  be a link (that is the caller's choice); below it every component is opened with
  ``O_NOFOLLOW``.
- The record is read only when it is a regular file of at most `RECORD_LIMIT` bytes, opened
  without following a link and without blocking; anything else at its name (a link, a
  folder, a FIFO, a device, a larger file) is ignored with a `RecordIgnoredWarning`, so that
  no file there is taken as the toolkit's. A file's size is compared with the recorded size
  before it is hashed; records of older versions (the digest alone) are still read, a file
  larger than 1 GiB recorded so being taken as the user's rather than hashed.
- A file is recorded before it is renamed into place, together with the entry it replaces,
  so that a failure or a kill at any moment leaves every file the toolkit put in place
  recorded as its own: the run after it is not refused.
- Temporaries are named ``.<name>.smc-tmp-<nonce><tag>`` (`is_temporary_name`: 8 hex digits
  each, the tag a hash of the name and the nonce, so that a user's file of that shape is not
  taken for one), held under an advisory lock while they are written and removed whatever
  fails. Those a killed run left behind (unlocked) are removed when the folder is opened
  next; nothing else is.
- A new file is renamed into place with a rename that refuses to replace
  (``renameat2(RENAME_NOREPLACE)``, else a hard link then an unlink), so a file the user
  saves under that name while the toolkit works is kept and the write refused. Where neither
  exists the name is checked again just before the rename. A file the toolkit does replace
  (its own, or the user's with ``force``) is checked again just before ``os.replace``: still
  the recorded content (its own) or still the same file (forced). A narrow window between
  that last check and the rename remains; no portable call closes it.
- A full disk (``ENOSPC``, ``EDQUOT``) or another failure of the system is an
  `OutputWriteError` (an `OSError`); a path that cannot be written at all (``/proc``, a name
  longer than the system allows, no permission) is a `DesignError`. Both are one line naming
  the field and the path.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import hashlib
import json
import os
import re
import secrets
import signal
import stat
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

from ..core.errors import DesignError, OutputWriteError, caller_stacklevel

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: temporaries are never taken as stale
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "RECORD_LIMIT",
    "RECORD_NAME",
    "REPORT_OWNER",
    "OutputConflictError",
    "OutputFolder",
    "OutputWriteError",
    "RecordIgnoredWarning",
    "atomic_path",
    "is_temporary_name",
    "output_file",
    "signals_held",
    "temporary_name",
    "write_text_atomic",
]

RECORD_NAME = ".smc-design-files.json"
RECORD_LIMIT = 1 << 20  # bytes: a record larger than 1 MiB is not read
REPORT_OWNER = ""  # the owner recorded for a command's results: no design name is empty
_OLD_RECORD_HASH_LIMIT = 1 << 30  # a file recorded by digest alone is hashed up to 1 GiB
_TEMPORARY_MARK = ".smc-tmp-"
_TEMPORARY_PATTERN = re.compile(r"\.(.+)\.smc-tmp-([0-9a-f]{8})([0-9a-f]{8})", re.DOTALL)
_NAME_MAX = 255  # bytes of one file name on every common filesystem

_O_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_READ_FLAGS = os.O_RDONLY | _O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0) | _O_CLOEXEC
_FOLDER_FLAGS = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | _O_CLOEXEC
_CREATE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | _O_NOFOLLOW | _O_CLOEXEC

_NO_SPACE = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})
# a path that cannot be written at all: the same call fails the same way on every run
_PATH_FAULTS = frozenset(
    {
        errno.EACCES,
        errno.EPERM,
        errno.EROFS,
        errno.ENAMETOOLONG,
        errno.ENOTDIR,
        errno.EISDIR,
        errno.ELOOP,
        errno.ENOENT,
        errno.EINVAL,
        errno.EEXIST,
        errno.ENXIO,
        errno.ENODEV,
        errno.EXDEV,
    }
)
_UNSUPPORTED = frozenset(
    {errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, getattr(errno, "ENOTSUP", errno.EOPNOTSUPP)}
)
_NO_HARD_LINKS = _UNSUPPORTED | {errno.EPERM, errno.EMLINK, errno.EXDEV}
_RENAME_NOREPLACE = 1  # linux/fs.h

_APPEARED = "appeared while smc-design was writing: not replaced"
_CHANGED = "changed while smc-design was writing: not replaced"


class OutputConflictError(DesignError):
    """A file of the user's stands where the toolkit would write; ``path`` names it.

    ``reason`` replaces the usual explanation (for a file that appeared or changed while the
    toolkit was writing).

    Examples
    --------
    >>> str(OutputConflictError("out", "/tmp/x/model.c"))  # doctest: +ELLIPSIS
    'out: /tmp/x/model.c exists and smc-design did not write it (or it was edited since)...'
    >>> str(OutputConflictError("out", "/tmp/x/a.png", "appeared while writing"))
    'out: /tmp/x/a.png appeared while writing'
    """

    def __init__(self, field: str, path: str | os.PathLike[str], reason: str | None = None) -> None:
        self.path = Path(path)
        super().__init__(
            field,
            f"{self.path} "
            + (
                reason
                or "exists and smc-design did not write it (or it was edited since):"
                " not replaced; force=True replaces it"
            ),
        )


class RecordIgnoredWarning(UserWarning):
    """A record that is not a small regular file of its folder (a symbolic link, a folder, a
    FIFO, a device, a file larger than `RECORD_LIMIT`) was ignored: no file in that folder is
    taken as the toolkit's own."""


def is_temporary_name(name: str) -> bool:
    """Whether ``name`` is a temporary of the toolkit: ``.<name>.smc-tmp-<nonce><tag>``, 8
    hex digits each, the tag the first 8 of SHA-256 of the name and the nonce. A file of the
    user's that only looks like one (``.notes.smc-tmp-deadbeef``) is not taken for one, and
    so never removed: a name alone could not tell them apart.

    Examples
    --------
    >>> is_temporary_name(temporary_name("model.c"))
    True
    >>> is_temporary_name(".model.c.smc-tmp-0a1b2c3d")
    False
    >>> is_temporary_name(".notes.smc-tmp-" + "0" * 16)  # the shape, not the toolkit's tag
    False
    """
    match = _TEMPORARY_PATTERN.fullmatch(name)
    return match is not None and match.group(3) == _temporary_tag(*match.group(1, 2))


def _temporary_tag(stem: str, nonce: str) -> str:
    """The 8 hex digits that mark ``.<stem>.smc-tmp-<nonce>`` as the toolkit's."""
    text = f"smc-design temporary\0{stem}\0{nonce}".encode("utf-8", "surrogateescape")
    return hashlib.sha256(text).hexdigest()[:8]


def temporary_name(name: str) -> str:
    """A fresh temporary name for ``name`` (``name`` cut short if the result would be longer
    than a file name may be).

    Examples
    --------
    >>> is_temporary_name(temporary_name("model.c"))
    True
    >>> len(temporary_name("x" * 255).encode())
    255
    """
    nonce = secrets.token_hex(4)
    room = _NAME_MAX - 1 - len(_TEMPORARY_MARK) - 16
    stem = os.fsdecode(os.fsencode(name)[:room])
    return f".{stem}{_TEMPORARY_MARK}{nonce}{_temporary_tag(stem, nonce)}"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    The temporary is removed whatever fails; an `OSError` is raised as it came. For the
    user's own folders use `OutputFolder`, which refuses to replace their files.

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
    folder = os.open(target.parent, _FOLDER_FLAGS)
    try:
        with _temporary(folder, target.name, target.parent) as temporary:
            yield temporary.path
            os.replace(temporary.name, target.name, src_dir_fd=folder, dst_dir_fd=folder)
    finally:
        os.close(folder)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")
    return Path(path)


# --- temporaries --------------------------------------------------------------------------


class _Temporary:
    """A temporary file in a folder: its name, its path, and the descriptors that lock it."""

    __slots__ = ("fds", "name", "path")

    def __init__(self, name: str, path: Path, fd: int) -> None:
        self.name, self.path, self.fds = name, path, [fd]

    @property
    def fd(self) -> int:
        return self.fds[0]


@contextlib.contextmanager
def _temporary(folder: int, name: str, shown: Path) -> Iterator[_Temporary]:
    """A new temporary for ``name`` in the folder open as ``folder``, removed on the way out
    (it is gone already once renamed into place)."""
    held = _hold_signals()
    try:
        temporary_file, handle = _create_temporary(folder, name)
    except BaseException:
        _release_signals(held)
        raise
    temporary = _Temporary(temporary_file, shown / temporary_file, handle)
    try:
        # a Ctrl-C that came while the file was made is raised here, where it is removed
        _release_signals(held)
        yield temporary
    finally:
        with contextlib.suppress(OSError):
            os.unlink(temporary_file, dir_fd=folder)
        for fd in temporary.fds:
            os.close(fd)


_HELD_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM") if hasattr(signal, name)
)


def _hold_signals() -> tuple[dict[int, Any], list[int]] | None:
    """Hold Ctrl-C and SIGTERM: their handlers are replaced by one that notes them (the
    handlers before and the list of what came; None outside the main thread, where Python
    runs no handler). One that came between a temporary's creation and the block that
    removes it left the file behind (1 interrupted codegen in 10). A signal mask would not
    do: the process's other threads take the signal for it."""
    if threading.current_thread() is not threading.main_thread() or any(
        signal.getsignal(number) is None for number in _HELD_SIGNALS
    ):
        return None  # (a handler set outside Python could not be put back)
    came: list[int] = []
    before = {}
    try:
        for number in _HELD_SIGNALS:
            before[number] = signal.signal(number, lambda number, _: came.append(number))
    except (ValueError, OSError):  # pragma: no cover - an embedding that owns the signals
        _release_signals((before, []))
        return None
    return before, came


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Ctrl-C and SIGTERM wait for the block's end, then are raised: for writes that belong
    together (a package and the FMU built from it), so a signal does not leave one new
    beside the other old. Blocks nest.

    Examples
    --------
    >>> with signals_held():
    ...     pass
    """
    held = _hold_signals()
    try:
        yield
    finally:
        _release_signals(held)


def _release_signals(held: tuple[dict[int, Any], list[int]] | None) -> None:
    """Put back the handlers `_hold_signals` replaced and raise again what came meanwhile:
    its handler runs now (Ctrl-C's KeyboardInterrupt at the caller's next instruction)."""
    if held is None:
        return
    before, came = held
    for number, handler in before.items():
        signal.signal(number, handler)
    for number in dict.fromkeys(came):
        signal.raise_signal(number)


def _create_temporary(folder: int, name: str) -> tuple[str, int]:
    """Create and lock a temporary for ``name``; a temporary that a cleaner removed before
    the lock was taken is given up and another made."""
    for _ in range(64):
        candidate = temporary_name(name)
        try:
            handle = os.open(candidate, _CREATE_FLAGS, 0o666, dir_fd=folder)
        except FileExistsError:
            continue
        _lock(handle, wait=True)
        if os.fstat(handle).st_nlink > 0:
            return candidate, handle
        os.close(handle)
    raise FileExistsError(errno.EEXIST, "no free temporary name", name)


def _lock(handle: int, *, wait: bool) -> bool:
    """Take the advisory lock of an open file; False when it is held elsewhere or the
    filesystem has no locks."""
    if fcntl is None:  # pragma: no cover
        return False
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except OSError:
        return False
    return True


def _remove_abandoned_temporaries(folder: int) -> None:
    """Remove the temporaries of the toolkit that no process is writing (a killed run's)."""
    with os.scandir(folder) as entries:
        names = [e.name for e in entries if is_temporary_name(e.name)]
    for name in names:
        with contextlib.suppress(OSError):
            _remove_if_abandoned(folder, name)


def _remove_if_abandoned(folder: int, name: str) -> None:
    handle = os.open(name, _READ_FLAGS, dir_fd=folder)
    try:
        info = os.fstat(handle)
        if not stat.S_ISREG(info.st_mode) or not _lock(handle, wait=False):
            return  # not a file of ours, or being written now
        if _same_file(os.stat(name, dir_fd=folder, follow_symlinks=False), info):
            os.unlink(name, dir_fd=folder)
    finally:
        os.close(handle)


def _same_file(a: os.stat_result, b: os.stat_result) -> bool:
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _write_all(handle: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(handle, view) :]


# --- renames that do not replace ----------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _renameat2() -> Any:
    """The C library's ``renameat2``, or None where there is none."""
    try:
        function = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError, TypeError):
        return None
    function.argtypes = [
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_uint,
    ]
    function.restype = ctypes.c_int
    return function


def _renameat2_noreplace(folder: int, source: str, target: str) -> bool:
    """Rename unless ``target`` exists (`FileExistsError`); False where the system or the
    filesystem cannot."""
    function = _renameat2()
    if function is None:
        return False
    if function(folder, os.fsencode(source), folder, os.fsencode(target), _RENAME_NOREPLACE) == 0:
        return True
    code = ctypes.get_errno()
    if code in _UNSUPPORTED:
        return False
    raise OSError(code, os.strerror(code), target)


def _link_then_unlink(folder: int, source: str, target: str) -> bool:
    """Give ``source`` the name ``target`` unless it exists (`FileExistsError`); False on a
    filesystem without hard links."""
    try:
        os.link(source, target, src_dir_fd=folder, dst_dir_fd=folder, follow_symlinks=False)
    except OSError as exc:
        if exc.errno in _NO_HARD_LINKS:
            return False
        raise
    os.unlink(source, dir_fd=folder)
    return True


def _rename_noreplace(folder: int, source: str, target: str) -> None:
    """Rename ``source`` onto ``target``, raising `FileExistsError` if ``target`` exists."""
    if _renameat2_noreplace(folder, source, target) or _link_then_unlink(folder, source, target):
        return
    if _lstat(folder, target) is not None:  # neither works here: check, then rename
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), target)
    os.rename(source, target, src_dir_fd=folder, dst_dir_fd=folder)


def _lstat(folder: int, name: str) -> os.stat_result | None:
    try:
        return os.stat(name, dir_fd=folder, follow_symlinks=False)
    except FileNotFoundError:
        return None


# --- content stamps and the record ----------------------------------------------------------


@dataclass(frozen=True)
class _Stamp:
    """What the record keeps of a file: its size (None in records of older versions), its
    SHA-256, and the owner it was written for (None: any, or an older version's record)."""

    size: int | None
    sha256: str
    owner: str | None = None

    def to_json(self) -> Any:
        if self.size is None:
            return self.sha256
        entry: dict[str, Any] = {"size": self.size, "sha256": self.sha256}
        if self.owner is not None:
            entry["owner"] = self.owner
        return entry

    @staticmethod
    def of_bytes(data: bytes, owner: str | None = None) -> _Stamp:
        return _Stamp(len(data), hashlib.sha256(data).hexdigest(), owner)


def _stamps(value: Any) -> tuple[_Stamp, ...]:
    """The stamps of one record entry: a digest (older versions), ``{"size", "sha256"}``, or
    a list of them (a write in progress); anything malformed is dropped."""
    if isinstance(value, list):
        return tuple(s for item in value if not isinstance(item, list) for s in _stamps(item))
    if isinstance(value, str):
        return (_Stamp(None, value),)
    if isinstance(value, dict):
        size, digest, owner = value.get("size"), value.get("sha256"), value.get("owner")
        if type(size) is int and size >= 0 and isinstance(digest, str):
            return (_Stamp(size, digest, owner if isinstance(owner, str) else None),)
    return ()


def _parse_record(data: bytes) -> dict[str, tuple[_Stamp, ...]]:
    try:
        record = json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError):  # not JSON, not UTF-8, nested too deep:
        return {}  # nothing here is known to be ours
    if not isinstance(record, dict):
        return {}
    return {str(k): s for k, v in record.items() if (s := _stamps(v))}


def _record_json(record: Mapping[str, Sequence[_Stamp]]) -> bytes:
    entries = {
        name: stamps[0].to_json() if len(stamps) == 1 else [s.to_json() for s in stamps]
        for name, stamps in sorted(record.items())
        if stamps
    }
    return (json.dumps(entries, indent=1) + "\n").encode("utf-8")


def _record_problem(info: os.stat_result) -> str | None:
    """Why a record cannot be read, or None."""
    if stat.S_ISLNK(info.st_mode):
        return "is a symbolic link"
    if not stat.S_ISREG(info.st_mode):
        return "is not a regular file"
    if info.st_size > RECORD_LIMIT:
        return f"is larger than {RECORD_LIMIT} bytes"
    return None


def _read_record_file(folder: int) -> tuple[bytes | None, str | None]:
    """The record's bytes, or None and why it cannot be read (None: there is no record)."""
    info = _lstat(folder, RECORD_NAME)
    if info is None:
        return None, None
    problem = _record_problem(info)
    if problem is not None:
        return None, problem  # not opened: opening a device may do something
    handle = os.open(RECORD_NAME, _READ_FLAGS, dir_fd=folder)
    try:
        problem = _record_problem(os.fstat(handle))
        data = b"" if problem is not None else _read_at_most(handle, RECORD_LIMIT + 1)
    finally:
        os.close(handle)
    if problem is None and len(data) > RECORD_LIMIT:
        problem = f"is larger than {RECORD_LIMIT} bytes"
    return (data if problem is None else None), problem


def _read_at_most(handle: int, limit: int) -> bytes:
    blocks, size = [], 0
    while size < limit:
        block = os.read(handle, min(1 << 20, limit - size))
        if not block:
            break
        blocks.append(block)
        size += len(block)
    return b"".join(blocks)


def _digest(handle: int, limit: int) -> _Stamp:
    """Size and SHA-256 of an open file, reading at most ``limit + 1`` bytes."""
    digest, size = hashlib.sha256(), 0
    while size <= limit:
        block = os.read(handle, min(1 << 20, limit + 1 - size))
        if not block:
            break
        digest.update(block)
        size += len(block)
    return _Stamp(size, digest.hexdigest())


def _stamp_of(folder: int, name: str, limit: int) -> _Stamp | None:
    """The stamp of the regular file ``name`` (not followed through a link), or None."""
    handle = os.open(name, _READ_FLAGS, dir_fd=folder)
    try:
        if not stat.S_ISREG(os.fstat(handle).st_mode):
            return None
        return _digest(handle, limit)
    finally:
        os.close(handle)


def _matching(
    folder: int, name: str, info: os.stat_result, stamps: Sequence[_Stamp]
) -> list[_Stamp]:
    """The recorded stamps whose content the file ``name`` holds (none: it is not the
    toolkit's): sizes first, then (only for a size that fits) the digest."""
    fitting = [s for s in stamps if s.size in (None, info.st_size)]
    if not fitting or (
        all(s.size is None for s in fitting) and info.st_size > _OLD_RECORD_HASH_LIMIT
    ):
        return []
    actual = _stamp_of(folder, name, info.st_size)
    if actual is None:
        return []
    return [s for s in fitting if s.sha256 == actual.sha256 and s.size in (None, actual.size)]


def _matches(folder: int, name: str, info: os.stat_result, stamps: Sequence[_Stamp]) -> bool:
    """Whether the file ``name`` holds one of the recorded contents."""
    return bool(_matching(folder, name, info, stamps))


def _identity(info: os.stat_result) -> tuple[int, int, int, int]:
    return (info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns)


# --- errors -------------------------------------------------------------------------------


def _reason(exc: BaseException) -> str:
    return (exc.strerror if isinstance(exc, OSError) else None) or str(exc)


def _write_failure(
    field: str, folder: Path, name: str | None, exc: OSError
) -> DesignError | OutputWriteError:
    """The one-line error for an `OSError` while writing ``name`` (None: the folder)."""
    target = folder / name if name else folder
    reason = _reason(exc)
    if exc.errno in _NO_SPACE:
        what = f"{name} was not written" if name else "nothing was written"
        return OutputWriteError(
            field,
            target,
            f"no space left in {folder} ({reason}): {what}; free some space and run again",
            exc.errno,
        )
    shown = f"{target}" if name else f"in {folder}"
    if exc.errno in _PATH_FAULTS:
        return DesignError(field, f"cannot write {shown}: {reason}")
    return OutputWriteError(field, target, f"cannot write {shown}: {reason}", exc.errno)


def _is_working_folder_or_above(folder: Path) -> bool:
    try:
        here = Path.cwd().resolve()
    except OSError:  # the working folder was removed: nothing can be above it
        return False
    return here == folder or folder in here.parents


# --- the output folder ----------------------------------------------------------------------


class _State(Enum):
    ABSENT = "absent"  # no file of that name: a new file, put in place without replacing
    OURS = "ours"  # the toolkit's own file, as recorded
    FORCED = "forced"  # the user's file, replaced because force was given


@dataclass(frozen=True)
class _Checked:
    """A name that may be written, and what stood there when it was checked."""

    name: str
    state: _State
    stamps: tuple[_Stamp, ...] = ()  # OURS: the recorded contents
    identity: tuple[int, int, int, int] | None = None  # FORCED: the file that was there


@dataclass
class _Staged:
    """A file written to its temporary, waiting to be renamed into place."""

    checked: _Checked
    temporary: _Temporary
    stamp: _Stamp

    @property
    def name(self) -> str:
        return self.checked.name


class OutputFolder:
    """A folder the toolkit writes its own files into, leaving every other file alone.

    Parameters
    ----------
    path
        The folder; created (with its parents) if missing. The working folder itself and the
        folders above it are refused: results go into a folder of their own. It may be a
        symbolic link; nothing inside it is followed through one.
    force
        Replace files of the same names that the toolkit did not write.
    field
        The parameter name used in error messages.
    working_folder
        Allow the working folder itself (for a single named file, such as a tuned design).
    owner
        Whom the files are written for (a C package's design name): a file the toolkit wrote
        here for another owner is not replaced unless ``force`` (two designs' packages in
        one folder would share ``CMakeLists.txt``; the record keeps each file's owner).
        ``None``: a command's own results (a report, a figure, a PIL report), recorded as
        such (`REPORT_OWNER`): they do not replace a package's file nor a package theirs
        (a design named ``pil`` has the manifest ``pil.json``, the name of the PIL
        report). A file recorded by an older version, without an owner, is replaced by
        either.

    Raises
    ------
    DesignError
        A folder that is refused or cannot be written (one line naming ``field`` and path).
    OutputWriteError
        A folder that cannot be created for want of space.

    Notes
    -----
    Opening the folder removes the temporaries that killed runs left in it (see
    `is_temporary_name`); temporaries that another run is writing are locked and kept.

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
        owner: str | None = None,
    ) -> None:
        self.field = field
        self.force = force
        self.owner = owner
        self.created: list[Path] = []  # the folders made for this one, outermost first
        self.path = self._prepare(Path(path), working_folder)
        self.written: list[Path] = []  # every file written here and in sub-folders, in order
        self._root = self.path
        self._parts: tuple[str, ...] = ()
        self._warned = False  # about an ignored record: once is enough
        self._open()

    # --- opening ------------------------------------------------------------------------

    def _prepare(self, folder: Path, working_folder: bool) -> Path:
        shown = str(folder)
        try:
            resolved = folder.resolve()
            info = _stat_or_none(folder)  # followed: the folder named may be a link
        except (OSError, RuntimeError, ValueError) as exc:
            raise DesignError(self.field, f"cannot use {shown}: {_reason(exc)}") from None
        if not working_folder and _is_working_folder_or_above(resolved):
            raise DesignError(
                self.field,
                f"{shown} is the working folder or one above it: name a folder for the results",
            )
        if info is not None and not stat.S_ISDIR(info.st_mode):
            raise DesignError(self.field, f"{shown} exists and is not a folder")
        if info is None:
            self._create(folder)
        return folder

    def _create(self, folder: Path) -> None:
        missing = [folder]
        while not missing[-1].parent.exists() and missing[-1].parent != missing[-1]:
            missing.append(missing[-1].parent)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            self.created = missing[::-1]
        except OSError as exc:
            if exc.errno in _NO_SPACE:
                raise _write_failure(self.field, folder, None, exc) from exc
            raise DesignError(self.field, f"cannot create {folder}: {_reason(exc)}") from None

    def remove_if_unused(self) -> None:
        """Remove the folders this one made (``--out`` and its missing parents) while they
        are empty, innermost first: a command refused after the check leaves no empty tree
        behind. A folder that holds anything, the user's or ours, stays.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> OutputFolder(root / "a" / "b").remove_if_unused()
        >>> sorted(p.name for p in root.iterdir())
        []
        """
        for folder in reversed(self.created):
            try:
                folder.rmdir()
            except OSError:  # not empty (or gone): leave it and everything above it
                return
        self.created = []

    def _open(self) -> None:
        """Refuse a folder that cannot be written, and remove abandoned temporaries."""
        with self._translated(), self._directory() as folder:
            if not os.access(self.path, os.W_OK | os.X_OK):
                raise DesignError(self.field, f"{self.path} is not writable")
            _remove_abandoned_temporaries(folder)
            with _temporary(folder, "write-check", self.path):
                pass  # /proc, a read-only filesystem: refused now, before any work

    @contextlib.contextmanager
    def _directory(self) -> Iterator[int]:
        """This folder, open: the folder named by the caller followed, every sub-folder
        below it opened without following a link."""
        handle = os.open(self._root, _FOLDER_FLAGS)
        try:
            for part in self._parts:
                below = self._open_part(handle, part)
                os.close(handle)
                handle = below
            yield handle
        finally:
            os.close(handle)

    def _open_part(self, folder: int, part: str) -> int:
        try:
            return os.open(part, _FOLDER_FLAGS | _O_NOFOLLOW, dir_fd=folder)
        except OSError as exc:
            if exc.errno not in (errno.ELOOP, errno.ENOTDIR):
                raise
        self._refuse_folder(folder, part)
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), part)

    def _refuse_folder(self, folder: int, name: str) -> None:
        """Refuse ``name`` as a sub-folder if it is a link or not a folder."""
        info = _lstat(folder, name)
        shown = self.path / name
        if info is not None and stat.S_ISLNK(info.st_mode):
            raise DesignError(
                self.field,
                f"{shown} is a symbolic link: smc-design does not follow links inside the"
                " output folder",
            )
        if info is not None and not stat.S_ISDIR(info.st_mode):
            raise DesignError(self.field, f"{shown} exists and is not a folder")

    def folder(self, name: str) -> OutputFolder:
        """The sub-folder ``name`` (created if missing; never a symbolic link), under the same
        rules; what it writes is listed in this folder's `written` too."""
        self._check_name(name)
        with self._translated(name), self._directory() as folder:
            with contextlib.suppress(FileExistsError):
                os.mkdir(name, 0o777, dir_fd=folder)
            self._refuse_folder(folder, name)
        child = object.__new__(OutputFolder)
        child.field, child.force, child.path = self.field, self.force, self.path / name
        child.owner = self.owner
        child.created = []  # only the folder the caller named removes what it made
        child.written = self.written
        child._root, child._parts = self._root, (*self._parts, name)
        child._warned = False
        child._open()
        return child

    @contextlib.contextmanager
    def _translated(self, name: str | None = None) -> Iterator[None]:
        """Turn an `OSError` into the one-line error naming the field and the path."""
        try:
            yield
        except (DesignError, OutputWriteError):
            raise
        except OSError as exc:
            raise _write_failure(self.field, self.path, name, exc) from exc

    # --- the record -----------------------------------------------------------------------

    def _read_record(self, folder: int) -> dict[str, tuple[_Stamp, ...]]:
        data = self._record_bytes(folder)
        return {} if data is None else _parse_record(data)

    def _record_bytes(self, folder: int) -> bytes | None:
        """The record, if it is a small regular file of this folder (else None, with a
        `RecordIgnoredWarning` when something else stands at its name); never blocks."""
        try:
            data, problem = _read_record_file(folder)
        except OSError as exc:
            data, problem = None, f"cannot be read ({_reason(exc)})"
        if problem is None or self._warned:
            return data
        self._warned = True
        warnings.warn(
            RecordIgnoredWarning(
                f"{self.path / RECORD_NAME} {problem}: ignored, so no file in {self.path} is"
                " taken as smc-design's own"
            ),
            stacklevel=caller_stacklevel(),
        )
        return None

    def _check_record_slot(self, folder: int) -> None:
        """Refuse now a folder at the record's name: the record could not be written."""
        info = _lstat(folder, RECORD_NAME)
        if info is not None and stat.S_ISDIR(info.st_mode):
            raise DesignError(
                self.field,
                f"{self.path / RECORD_NAME} is a folder: smc-design keeps its record of the"
                " files it wrote under that name; move it away",
            )

    def _write_record(self, folder: int, record: Mapping[str, Sequence[_Stamp]]) -> None:
        data = _record_json(record)
        if len(data) > RECORD_LIMIT:
            raise DesignError(
                self.field,
                f"{self.path / RECORD_NAME} would be larger than {RECORD_LIMIT} bytes:"
                f" too many files in {self.path}",
            )
        with self._translated(RECORD_NAME), _temporary(folder, RECORD_NAME, self.path) as tmp:
            _write_all(tmp.fd, data)
            os.replace(tmp.name, RECORD_NAME, src_dir_fd=folder, dst_dir_fd=folder)

    # --- checks ---------------------------------------------------------------------------

    def _check_name(self, name: str) -> None:
        if (
            not name
            or name != Path(name).name
            or name in (".", "..", RECORD_NAME)
            or "\0" in name
            or is_temporary_name(name)
        ):
            raise DesignError(self.field, f"{name!r} is not a plain file name")

    def check(self, names: Iterable[str]) -> None:
        """Refuse now, before any work, if any of ``names`` may not be written."""
        with self._translated(), self._directory() as folder:
            self._check_record_slot(folder)
            record = self._read_record(folder)
            for name in names:
                self._check_one(folder, name, record)

    def _check_one(
        self, folder: int, name: str, record: Mapping[str, tuple[_Stamp, ...]]
    ) -> _Checked:
        self._check_name(name)
        target = self.path / name
        try:
            info = _lstat(folder, name)
        except OSError as exc:
            raise DesignError(self.field, f"cannot inspect {target}: {_reason(exc)}") from None
        if info is None:
            return _Checked(name, _State.ABSENT)
        if not stat.S_ISREG(info.st_mode):
            raise DesignError(self.field, f"{target} exists and is not a regular file")
        stamps = record.get(name, ())
        matching = _matching(folder, name, info, stamps) if stamps else []
        other = self._other_owner(matching)
        if matching and other is None:
            return _Checked(name, _State.OURS, stamps=stamps)
        if self.force:
            return _Checked(name, _State.FORCED, identity=_identity(info))
        if other is not None:
            raise OutputConflictError(
                self.field,
                target,
                f"was written {_whose(other, self._stamp_owner)}: one package per folder,"
                " apart from the commands' reports (name another folder); force=True"
                " replaces it",
            )
        raise OutputConflictError(self.field, target)

    def _other_owner(self, matching: Sequence[_Stamp]) -> str | None:
        """The owner the file was written for, when it is another than this folder's (None:
        the same, no owner either side, or an older record that kept none)."""
        owners = {s.owner for s in matching}
        if not owners or None in owners or self._stamp_owner in owners:
            return None
        return sorted(o for o in owners if o is not None)[0]

    @property
    def _stamp_owner(self) -> str:
        """The owner recorded with the files written here (`REPORT_OWNER` without one)."""
        return REPORT_OWNER if self.owner is None else self.owner

    def _still_there(self, folder: int, checked: _Checked) -> bool:
        """Whether the file checked still stands at its name (False: none stands there);
        refuses a file that appeared or changed since the check."""
        info = _lstat(folder, checked.name)
        if info is None:
            return False
        target = self.path / checked.name
        if checked.state is _State.ABSENT:
            raise OutputConflictError(self.field, target, _APPEARED)
        if not stat.S_ISREG(info.st_mode):
            raise DesignError(self.field, f"{target} exists and is not a regular file")
        if checked.state is _State.OURS and _matches(folder, checked.name, info, checked.stamps):
            return True
        if checked.state is _State.FORCED and _identity(info) == checked.identity:
            return True
        raise OutputConflictError(self.field, target, _CHANGED)

    # --- writing --------------------------------------------------------------------------

    @contextlib.contextmanager
    def file(self, name: str) -> Iterator[Path]:
        """Yield a temporary path for ``name``; it becomes ``name`` when the block succeeds.

        The temporary is removed whatever fails; an `OSError` of the block becomes the
        one-line `OutputWriteError` or `DesignError` naming ``name``.
        """
        with self._translated(name), self._directory() as folder:
            self._check_record_slot(folder)
            checked = self._check_one(folder, name, self._read_record(folder))
            with _temporary(folder, name, self.path) as temporary:
                yield temporary.path
                stamp = replace(_seal(folder, temporary), owner=self._stamp_owner)
                staged = _Staged(checked, temporary, stamp)
                self._commit(folder, [staged])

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
        with self._translated(), self._directory() as folder, contextlib.ExitStack() as stack:
            self._check_record_slot(folder)
            record = self._read_record(folder)
            checked = [self._check_one(folder, name, record) for name in files]
            staged = [self._stage(folder, stack, c, files[c.name]) for c in checked]
            self._commit(folder, staged)
        return [self.path / name for name in files]

    def _stage(
        self, folder: int, stack: contextlib.ExitStack, checked: _Checked, text: str
    ) -> _Staged:
        with self._translated(checked.name):
            temporary = stack.enter_context(_temporary(folder, checked.name, self.path))
            data = text.encode("utf-8")
            _write_all(temporary.fd, data)
        return _Staged(checked, temporary, _Stamp.of_bytes(data, self._stamp_owner))

    def _commit(self, folder: int, staged: Sequence[_Staged]) -> None:
        """Put staged files in place. Each is recorded (beside the entry it replaces) before
        its rename, and the record is settled afterwards whatever happened.

        Ctrl-C and SIGTERM are held from the first rename to the settled record: one that
        came between two renames left a package half old, half new, and the file renamed
        just before it out of the record, so the next run refused it. A file whose rename
        failed keeps both stamps (it stands there old or new, as the failure left it)."""
        with _folder_locked(folder):
            for item in staged:  # all checked again before the first rename
                self._still_there(folder, item.checked)
            before = self._read_record(folder)
            pending = {i.name: (*before.get(i.name, ()), i.stamp) for i in staged}
            self._write_record(folder, {**before, **pending})
            done: dict[str, tuple[_Stamp, ...]] = {}
            held = _hold_signals()
            try:
                for item in staged:
                    with self._translated(item.name):
                        self._put(folder, item)
                    done[item.name] = (item.stamp,)
                    self._note_written(item.name)
            finally:
                with contextlib.suppress(OSError, DesignError):  # the pending record vouches
                    self._write_record(folder, {**before, **pending, **done})
                _release_signals(held)

    def _put(self, folder: int, item: _Staged) -> None:
        """Rename one staged file into place: over the file checked, or onto a free name."""
        if self._still_there(folder, item.checked):
            os.replace(item.temporary.name, item.name, src_dir_fd=folder, dst_dir_fd=folder)
            return
        try:
            _rename_noreplace(folder, item.temporary.name, item.name)
        except FileExistsError:
            raise OutputConflictError(self.field, self.path / item.name, _APPEARED) from None

    def _note_written(self, name: str) -> None:
        if self.path / name not in self.written:
            self.written.append(self.path / name)


@contextlib.contextmanager
def _folder_locked(folder: int) -> Iterator[None]:
    """The folder open as ``folder`` locked (advisory ``flock``, exclusive) for one commit:
    two writers into one folder read, change and write its record in turn (one had written
    its own over the other's entries, and the next run refused a file the toolkit wrote).
    A system that cannot lock a folder commits unlocked, as before."""
    # a descriptor of its own: a lock belongs to an open file, which a dup would share
    handle = os.open(".", _FOLDER_FLAGS, dir_fd=folder)
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(handle, fcntl.LOCK_EX)
        yield
    finally:
        os.close(handle)  # and the lock with it


def _seal(folder: int, temporary: _Temporary) -> _Stamp:
    """The stamp of what a writer left at the temporary, locked until it is renamed (a
    writer may have put another file there, as `atomic_path` does)."""
    handle = os.open(temporary.name, _READ_FLAGS, dir_fd=folder)
    temporary.fds.append(handle)
    info = os.fstat(handle)
    if not _same_file(info, os.fstat(temporary.fd)):  # (else locked already)
        _lock(handle, wait=True)
        info = os.fstat(handle)
    now = _lstat(folder, temporary.name)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink == 0 or now is None:
        raise FileNotFoundError(errno.ENOENT, "the temporary was removed", str(temporary.path))
    if not _same_file(now, info):
        raise FileNotFoundError(errno.ENOENT, "the temporary was replaced", str(temporary.path))
    return _digest(handle, info.st_size)


def _whose(other: str, mine: str) -> str:
    """Whom a file was written for (``other``) and whom for it would be now (``mine``)."""
    if other == REPORT_OWNER:
        return f"as a command's report, not for {mine}'s C package"
    if mine == REPORT_OWNER:
        return f"for {other}'s C package, not as this command's report"
    return f"for {other}, not {mine}"


def _stat_or_none(path: Path) -> os.stat_result | None:
    """``os.stat(path)``, or None when nothing (or a file above it) stands there."""
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None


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
    try:
        is_folder = target.name in ("", ".", "..") or target.is_dir()
    except (OSError, ValueError) as exc:
        raise DesignError(field, f"cannot use {path}: {_reason(exc)}") from None
    if is_folder:
        raise DesignError(field, f"{path} is a folder, not a file name")
    folder = OutputFolder(target.parent, force=force, field=field, working_folder=True)
    folder.check([target.name])
    return folder, target.name
