"""The one way a package is built: generate the C, verify it against the Python law, record
the verification's figures in the manifest, and run the target's check. ``smc-design
codegen``, ``smc-design run`` and the notebooks go through `build`; `write_build` writes it."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import smc_design
from smc_design.output import OutputFolder, signals_held

from .package import CPackage, generate, with_verification, write_package
from .targets import Target, target_of
from .trajectory import RunPoints
from .verify import SAMPLES, Verification, verify

__all__ = ["Build", "build", "check_output", "write_build"]


@dataclass(frozen=True, kw_only=True)
class Build:
    """A verified package and what its target found.

    Attributes
    ----------
    package
        The package, its manifest holding the verification's figures.
    verification
        The host verification (passed: `build` raises otherwise).
    target
        The target row, and ``report`` its check's report.
    files
        The target's own files beside the package (the FMU), or instead of it (the Arduino
        library: paths with sub-folders), path -> bytes.
    """

    package: CPackage
    verification: Verification
    target: Target
    report: dict[str, Any]
    files: dict[str, bytes] = field(default_factory=dict)

    def summary(self) -> str:
        """The build in one line: the verification's summary and the target's line."""
        line = self.target.line(self.report)
        return self.verification.summary() + (f"; {line}" if line else "")


def build(
    law: smc_design.ControlLaw,
    real: str = "double",
    backend: str = "native",
    target: str = "host",
    samples: int = SAMPLES,
    what: str = "generated C",
    run: RunPoints | None = None,
    sample_time: float | None = None,
) -> Build:
    """Generate, verify and check the C package of ``law``.

    ``what`` names the C in the message of a failed verification; ``run`` are the
    controller's updates along a simulated run, checked step by step too
    (`codegen.trajectory.run_points`). ``sample_time`` is the design's controller period
    (``None``: not sampled), for a target that needs it (the FMU's communication step, the
    Arduino sketch's sample time).

    Raises
    ------
    DesignError
        Before any work, for a precision the target does not offer or a name its files
        cannot take (`codegen.targets.Target.refuse`).
    VerificationError
        When the C differs from the Python law (the message names the output and the point).
    ToolchainError
        When a tool is missing or fails, or runs past its time.

    Examples
    --------
    >>> law = smc_design.load_design("paper_nsmc").derive()
    >>> built = build(law, "double", samples=200)
    >>> built.verification.passed, built.report
    (True, {'name': 'host'})
    """
    row = target_of(target)
    row.refuse(real, law.name, law)
    if run is None:
        package = generate(law, real, backend)
    else:  # the test vectors (and a target's run) follow the simulated run from its start
        package = generate(law, real, backend, vectors=run.sequence, dt=run.dt)
    verification = verify(law, real, backend, samples=samples, package=package, run=run)
    verification.raise_if_failed(what)
    package = with_verification(package, verification.figures(), verification.misra)
    report = row.run(package, law, sample_time)
    return Build(
        package=package,
        verification=verification,
        target=row,
        report=report,
        files=row.extra_files(package, law, report),
    )


def write_build(
    built: Build, out: str | os.PathLike[str] | OutputFolder, force: bool = False
) -> list[str]:
    """Write the package of ``built`` (`write_package`: atomic, nothing of the user's
    replaced) and the target's own files beside it (or instead of it: the target's
    ``replaces_package``), each atomically, all checked before the first is written; Ctrl-C
    and SIGTERM wait for the last (`smc_design.output.files.signals_held`)."""
    folder = (
        out
        if isinstance(out, OutputFolder)
        else OutputFolder(out, force=force, owner=built.package.name)
    )
    check_output(folder, built.files)
    replaced = built.target.replaces_package
    with signals_held():  # the package and its target's files are new together, or not
        written = [] if replaced else write_package(built.package, folder, force=force)
        for path, data in built.files.items():
            *parts, name = path.split("/")
            where = folder
            for part in parts:  # created where missing; never a link
                where = where.folder(part)
            written.append(str(where.save(name, lambda p, d=data: p.write_bytes(d))))
    return written


def check_output(out: OutputFolder | None, paths: Iterable[str]) -> None:
    """Refuse now, before any work, a path of ``paths`` (relative to ``out``, ``/`` between
    sub-folders) that may not be written: a file of the user's there, a link or a file where
    a sub-folder goes (`OutputFolder.check` in each sub-folder that exists; none is created).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> root = pathlib.Path(tempfile.mkdtemp())
    >>> (root / "src").mkdir()
    >>> _ = (root / "src" / "law.h").write_text("mine")
    >>> check_output(OutputFolder(root), ["library.properties", "src/law.h"])
    Traceback (most recent call last):
    ...
    smc_design.output.files.OutputConflictError: out: ... not replaced; force=True replaces it
    """
    if out is None:
        return
    groups: dict[str, list[str]] = {}
    for path in paths:
        folder, _, name = path.rpartition("/")
        groups.setdefault(folder, []).append(name)
    for folder, names in groups.items():
        where = _existing(out, folder)
        if where is not None:
            where.check(names)


def _existing(out: OutputFolder, folder: str) -> OutputFolder | None:
    """The sub-folder ``folder`` of ``out`` (``a/b``; ``""``: ``out``), or ``None`` when it
    does not exist yet (refused when a link or a file stands there)."""
    for part in folder.split("/") if folder else ():
        if not os.path.lexists(out.path / part):
            return None
        out = out.folder(part)
    return out
