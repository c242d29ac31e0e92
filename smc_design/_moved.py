"""The module paths of the flat layout (before the subpackages), kept importable.

``import smc_design.tuning`` or ``from smc_design.files import OutputFolder`` in a user's
script still works: a finder on ``sys.meta_path`` answers each old path with the module that
now holds it (the same module object, so a patch of one is a patch of the other) and a
`DeprecationWarning` naming the new path.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from collections.abc import Sequence

__all__ = ["MOVED_MODULES", "install"]

MOVED_MODULES = {
    "angles": "core.angles",
    "backends": "core.backends",
    "batch": "simulation.batch",
    "cascade": "schema.cascade",
    "certificates": "studies.certificates",
    "cluster": "studies.cluster",
    "conditioning": "synthesis.conditioning",
    "derivation": "synthesis.derivation",
    "design": "schema.design",
    "diff_drive": "models.diff_drive",
    "errors": "core.errors",
    "expressions": "core.expressions",
    "files": "output.files",
    "integrators": "core.integrators",
    "interop": "synthesis.interop",
    "law": "synthesis.law",
    "layouts": "simulation.layouts",
    "metrics": "simulation.metrics",
    "names": "core.names",
    "native": "simulation.native",
    "numbers": "core.numbers",
    "plants": "models.plants",
    "plotting": "figures.trajectories",
    "reaching": "synthesis.reaching",
    "robustness": "studies.robustness",
    "robustness_plots": "figures.robustness",
    "scenario": "schema.scenario",
    "smoothing": "synthesis.smoothing",
    "toml_writer": "output.toml_writer",
    "tuning": "studies.tuning",
    "uncertainty": "schema.uncertainty",
}
"""Old module name below ``smc_design`` -> its module now (``smc_design.models`` and
``smc_design.simulation`` are subpackages of the same names whose faces export the same
names)."""


class _Alias(importlib.abc.Loader):
    def __init__(self, target: str) -> None:
        self.target = target
        self.spec: importlib.machinery.ModuleSpec | None = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        module = importlib.import_module(self.target)
        self.spec = module.__spec__
        return module

    def exec_module(self, module: types.ModuleType) -> None:
        """The module is the target, already executed; the import machinery has just set its
        ``__spec__`` to the alias's: give it back its own (its relative imports need it)."""
        module.__spec__ = self.spec


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: types.ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        package, _, name = fullname.rpartition(".")
        if package != "smc_design" or name not in MOVED_MODULES:
            return None
        new = f"smc_design.{MOVED_MODULES[name]}"
        warnings.warn(
            f"{fullname} is now {new}: import it from there (or from smc_design)",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.machinery.ModuleSpec(fullname, _Alias(new))


def install() -> None:
    """Put the finder of the old paths on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
