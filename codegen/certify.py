"""Certify what ships: the robustness study run by the generated C controller, next to the
Python law's.

`generated_controller` generates the design's C package (`codegen.package.generate`, the
native backend: the files ``smc-design codegen`` writes) and hands its header and source to
the design core as data (`smc_design.simulation.GeneratedController`); the study
(`smc_design.studies.robustness` with ``controller``) compiles them on the host in the chosen
precision with a fixed native driver and runs every sample with the C computing the command
at each controller update. `controller_robustness` is that study (or the law's),
`compare_controllers` runs both on the same samples and sampling and compares them
(`smc_design.studies.ControllerComparison`).

Examples
--------
>>> controller = generated_controller("paper_nsmc", "float")
>>> controller.label, controller.inputs
('C float', ('v', 'omega'))
"""

from __future__ import annotations

from typing import Any

import smc_design
from smc_design.core import DesignError
from smc_design.schema import as_design
from smc_design.simulation import GeneratedController
from smc_design.studies import (
    DEFAULT_CHUNK,
    ControllerComparison,
    RobustnessResult,
    robustness,
    sampled_design,
)

from .package import generate
from .precision import PRECISIONS

__all__ = [
    "CONTROLLERS",
    "compare_controllers",
    "controller_robustness",
    "generated_controller",
]

CONTROLLERS = ("law", "c")
"""What computes a study's commands: the Python law, or the generated C (``--controller``)."""


def generated_controller(
    design: smc_design.Design | str, real: str = "double"
) -> GeneratedController:
    """The design's generated C controller (native backend) in precision ``real``.

    Parameters
    ----------
    design
        A `smc_design.Design`, a path or a built-in name.
    real
        ``"double"`` or ``"float"`` (`codegen.precision.PRECISIONS`).

    Examples
    --------
    >>> generated_controller("paper_nsmc_sta").controller_states
    ('z1', 'z2')
    """
    if real not in PRECISIONS:
        raise DesignError("real", f"expected one of {', '.join(PRECISIONS)}, got {real!r}")
    package = generate(as_design(design).derive(), real)
    return GeneratedController.of_package(package)


def controller_robustness(
    design: smc_design.Design | str,
    controller: str = "c",
    real: str | None = None,
    **study: Any,
) -> RobustnessResult:
    """A robustness study whose commands come from the Python law or the generated C.

    Parameters
    ----------
    design
        A `smc_design.Design`, a path or a built-in name, with an ``[uncertainty]`` table.
    controller
        ``"c"``: the generated C computes the command at each controller update (a
        continuous controller sampled every dt, `smc_design.studies.sampled_design`);
        ``"law"``: the Python law (`smc_design.studies.robustness` as it is).
    real
        The C's precision, ``"double"`` when ``None``; only with ``controller="c"``.
    **study
        The keyword arguments of `smc_design.studies.robustness` (``samples``, ``seed``,
        ``scheduler``, ``risk``, ``confidence``, ``chunk``, ``progress``).

    Examples
    --------
    >>> r = controller_robustness("paper_nsmc", "c", "float", samples=4)
    >>> r.controller, r.completed
    ('C float', 4)
    """
    if controller not in CONTROLLERS:
        raise DesignError(
            "controller", f"expected one of {', '.join(CONTROLLERS)}, got {controller!r}"
        )
    if controller == "law":
        if real is not None:
            raise DesignError("real", "only with the C controller (controller='c')")
        return robustness(design, **study)
    design = sampled_design(as_design(design))  # the study's own: its law derived once
    c = generated_controller(design, real or "double")
    return robustness(design, controller=c, **study)


def compare_controllers(
    design: smc_design.Design | str,
    real: str = "double",
    samples: int | None = None,
    seed: int | None = None,
    scheduler: str | None = None,
    risk: float | None = None,
    confidence: float = 0.95,
    chunk: int = DEFAULT_CHUNK,
    progress: Any = None,
) -> ControllerComparison:
    """The Python law's and the generated C's robustness studies on the same samples and
    sampling, compared sample by sample.

    Parameters
    ----------
    design
        A `smc_design.Design`, a path or a built-in name, with an ``[uncertainty]`` table.
    real
        The C's precision: ``"double"`` or ``"float"``.
    samples, seed, scheduler, risk, confidence, chunk
        As in `smc_design.studies.robustness`, for both studies.
    progress
        Called with (samples done, samples asked) over both studies (the law's first).

    Returns
    -------
    smc_design.studies.ControllerComparison
        Its ``law`` study runs the design sampled as the C is (every dt where the design's
        controller is continuous). A Ctrl-C during the law's study stops the comparison
        (``KeyboardInterrupt``); during the C's, the samples both finished are compared.

    Examples
    --------
    >>> comparison = compare_controllers("paper_nsmc", samples=4)
    >>> comparison.agree, comparison.c.controller
    (True, 'C double')
    """
    sampled = sampled_design(as_design(design))
    c = generated_controller(sampled, real)
    study = {
        "samples": samples,
        "seed": seed,
        "scheduler": scheduler,
        "risk": risk,
        "confidence": confidence,
        "chunk": chunk,
    }

    def halves(offset: int) -> Any:
        if progress is None:
            return None
        return lambda done, asked: progress(offset * asked + done, 2 * asked)

    law = robustness(sampled, progress=halves(0), **study)
    if law.interrupted:
        raise KeyboardInterrupt
    on_c = robustness(sampled, progress=halves(1), controller=c, **study)
    return ControllerComparison(law=law, c=on_c)
