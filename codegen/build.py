"""The one way a package is built: generate the C, verify it against the Python law, record
the verification's figures in the manifest, and run the target's check. ``smc-design
codegen``, ``smc-design run`` and the notebooks go through `build`; `write_build` writes it."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import smc_design
from smc_design.output import OutputFolder

from .firmware import BOARDS
from .package import CPackage, generate, with_verification, write_package
from .targets import Target, target_of
from .trajectory import RunPoints
from .verify import SAMPLES, Verification, verify

__all__ = ["Build", "build", "write_build"]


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
        The target's own files beside the package (the FMU), name -> bytes.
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
    (``None``: not sampled), for a target that needs it (the FMU's communication step).

    Raises
    ------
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
    if target in BOARDS:  # a precision the board does not offer is refused before any work
        BOARDS[target].check_real(real)
    if run is None:
        package = generate(law, real, backend)
    else:  # the test vectors (and a target's run) follow the simulated run from its start
        package = generate(law, real, backend, vectors=run.sequence, dt=run.dt)
    verification = verify(law, real, backend, samples=samples, package=package, run=run)
    verification.raise_if_failed(what)
    package = with_verification(package, verification.figures())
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
    replaced) and the target's own files beside it."""
    folder = out if isinstance(out, OutputFolder) else OutputFolder(out, force=force)
    folder.check(built.files)
    written = write_package(built.package, folder, force=force)
    for name, data in built.files.items():
        written.append(str(folder.save(name, lambda path, d=data: path.write_bytes(d))))
    return written
