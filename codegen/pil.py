"""Processor in the loop: the design's scenario in closed loop with its generated controller
running on a board (an emulated Cortex-M4F, Cortex-M0 or ATmega328P), the plant simulated on
this machine, and the same run with the same C built for this machine (software in the loop,
SIL) and with the design's own law.

Each sample the host sends the measurement and the reference over the board's serial port and
holds the command it answers (`codegen.link`, `smc_design.studies.external`). The report
judges the board's commands against the law at the very inputs the board was given, within the
rounding bound of the precision (`codegen.rounding`), sets the metrics of the three runs side by
side, and gives the cost of a step: instructions or cycles per call, the sample rate it fits at
the chip's clock, the stack it used, the flash and RAM of the controller.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import smc_design
from smc_design.core import DesignError
from smc_design.schema import Scenario, as_design
from smc_design.studies import ControllerReply, ExternalRun, run_external, sampled

from .firmware import Board, Firmware, board_of, build_firmware, check_board_name
from .link import Link
from .package import DEFAULT_VECTORS, CPackage, _vectors, generate
from .precision import precision_of
from .verify import check_recorded

__all__ = [
    "DEFAULT_MARGIN",
    "METRIC_TOLERANCE",
    "PIL_FILES",
    "PilResult",
    "StepCost",
    "board_vectors",
    "describe_board",
    "firmware_answers",
    "pil",
    "pil_scenario",
]

DEFAULT_MARGIN = 0.5
"""The share of the sample period kept free for the rest of the firmware (and, where the
board counts instructions, for the cycles an instruction may take beyond one)."""
METRIC_TOLERANCE = {"relative": 0.01, "periods": 2, "rounding_spread": 2}
"""How close the metrics of the board's run must be to the SIL run's: max error and effort
within 1 %, convergence time within 1 % or two sample periods, or, whichever is larger,
within twice the metric's own spread between the SIL run and the simulation (float C against
the double law): a chattering loop's largest steady-state error moves by a few percent when
one libm's last bits differ from another's (pendulum_levant: 3.5 % between SIL and the
simulation, 2.1 % between two float libms), while the commands stay within their rounding
bound at every step."""
PIL_FILES = ("pil.json", "pil.png", "pil_cost.png")
REPLY_TIMEOUT = 30.0
"""Seconds a reply may take (an emulated soft-float step takes milliseconds)."""


@dataclass(frozen=True)
class StepCost:
    """What one call of ``<name>_step`` cost on the board.

    Attributes
    ----------
    unit
        ``"cycles"``, ``"instructions"`` or ``"ns"``.
    per_step
        (K,) the cost of each update.
    clock_hz
        The chip's clock the rate statement uses (0 on the host).
    """

    unit: str
    per_step: np.ndarray
    clock_hz: float

    @property
    def low(self) -> float:
        return float(self.per_step.min())

    @property
    def mean(self) -> float:
        return float(self.per_step.mean())

    @property
    def high(self) -> float:
        return float(self.per_step.max())

    def seconds(self) -> float | None:
        """The longest step in seconds at the clock (at one cycle per instruction where the
        board counts instructions: a lower bound), ``None`` on the host."""
        if self.unit == "ns":
            return self.high * 1e-9
        return self.high / self.clock_hz if self.clock_hz else None

    def fits(self, period: float, margin: float) -> tuple[bool, float, float]:
        """(whether the longest step fits ``period`` with ``margin`` of it kept free, the share
        of the period it takes, the largest sample rate it fits with the margin)."""
        longest = self.seconds() or 0.0
        share = longest / period
        rate = (1.0 - margin) / longest if longest > 0 else math.inf
        return share <= 1.0 - margin, share, rate


@dataclass
class _OnBoard:
    """The board's controller, as `run_external` calls it; records each step's cost."""

    link: Link
    n_u: int
    n_c: int
    overhead: int
    ticks: list[int] = field(default_factory=list)
    stacks: list[int] = field(default_factory=list)
    after: list[np.ndarray] = field(default_factory=list)
    sent: list[np.ndarray] = field(default_factory=list)
    fault: Callable[[int, np.ndarray], np.ndarray] | None = None

    def start(self, reading: np.ndarray) -> np.ndarray:
        return self.link.start(reading, self.n_c)

    def step(
        self, k: int, dt: float, reading: np.ndarray, reference: np.ndarray
    ) -> ControllerReply:
        if self.fault is not None:
            reading = self.fault(k, reading)
        self.sent.append(reading)
        reply = self.link.step(k, dt, reading, reference, self.n_u, self.n_c)
        self.ticks.append(max(reply.ticks - self.overhead, 0))
        self.stacks.append(reply.stack)
        self.after.append(reply.state)
        return ControllerReply(reply.code, reply.command, reply.state)


@dataclass(frozen=True)
class PilResult:
    """A processor-in-the-loop run and its report.

    Attributes
    ----------
    design, target, real
        What ran where, in which precision.
    board
        The target's row (`codegen.firmware.BOARDS`).
    run, sil, simulation
        The board's run, the host C's run, and the design's own law, on the same sampled
        scenario.
    cost
        The cost of each step on the board.
    stack
        Bytes: ``painted`` (the most the step used, callees included, measured), ``frame``
        (its own frame, ``-fstack-usage``), ``frame_kind``.
    sizes
        Bytes: ``controller`` and ``firmware``, each ``{flash, ram}``.
    check
        The board's commands against the law at the board's own inputs, step by step and
    margin
        The share of the period kept free in the rate statement.
    """

    design: str
    target: str
    real: str
    board: Board
    run: ExternalRun
    sil: ExternalRun
    simulation: smc_design.SimulationResult
    cost: StepCost
    stack: dict[str, Any]
    sizes: dict[str, dict[str, int]]
    check: dict[str, Any]
    margin: float = DEFAULT_MARGIN

    @property
    def deviations(self) -> dict[str, dict[str, float]]:
        """Largest |board - SIL| and |board - simulation| of each state and command."""
        out: dict[str, dict[str, float]] = {}
        for label, other in (("sil", self.sil.result), ("simulation", self.simulation)):
            mine = self.run.result
            rows: dict[str, float] = {}
            for i, name in enumerate(mine.state_names):
                rows[name] = float(np.max(np.abs(mine.states[:, i] - other.states[:, i])))
            for i, name in enumerate(mine.input_names):
                rows[name] = float(np.max(np.abs(mine.inputs[:, i] - other.inputs[:, i])))
            out[label] = rows
        return out

    @property
    def metrics(self) -> dict[str, dict[str, float | None]]:
        """The metrics of the three runs: ``target``, ``sil``, ``simulation``."""
        return {
            "target": dict(self.run.result.metrics),
            "sil": dict(self.sil.result.metrics),
            "simulation": dict(self.simulation.metrics),
        }

    @property
    def metrics_agree(self) -> bool:
        """Whether the board's metrics are within `METRIC_TOLERANCE` of the SIL run's."""
        mine, other = self.run.result.metrics, self.sil.result.metrics
        relative = METRIC_TOLERANCE["relative"]
        for key in ("max_error", "effort", "convergence_time"):
            a, b = mine.get(key), other.get(key)
            if a is None or b is None:
                if (a is None) != (b is None):
                    return False
                continue
            allowed = max(relative * abs(b), self._rounding_spread(key))
            if key == "convergence_time":
                allowed = max(allowed, METRIC_TOLERANCE["periods"] * self.run.sample_time)
            if not abs(a - b) <= max(allowed, 1e-12 * relative):
                return False
        return True

    def _rounding_spread(self, key: str) -> float:
        """`METRIC_TOLERANCE`'s allowance from how far the metric moves between the SIL run
        and the simulation (0 where either has none)."""
        sil, law = self.sil.result.metrics.get(key), self.simulation.metrics.get(key)
        if sil is None or law is None:
            return 0.0
        return METRIC_TOLERANCE["rounding_spread"] * abs(sil - law)

    @property
    def passed(self) -> bool:
        """Every command within its rounding bound and the metrics within tolerance."""
        return bool(self.check["passed"]) and self.metrics_agree

    def fit(self) -> dict[str, Any]:
        """The rate statement: ``fits`` the design's rate, ``share`` of its period,
        ``max_rate_hz`` with the margin."""
        fits, share, rate = self.cost.fits(self.run.sample_time, self.margin)
        return {
            "rate_hz": 1.0 / self.run.sample_time,
            "fits": fits,
            "share": share,
            "max_rate_hz": rate,
            "margin": self.margin,
        }

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-ready data (the keys of ``smc-design pil --json``)."""
        fit = self.fit()
        return {
            "design": self.design,
            "target": self.target,
            "chip": self.board.chip,
            "real": self.real,
            "sample_time": self.run.sample_time,
            "steps": int(self.run.codes.size),
            "passed": self.passed,
            "check": self.check,
            "deviation": self.deviations,
            "metrics": _finite(self.metrics),
            "metrics_agree": self.metrics_agree,
            "cost": {
                "unit": self.cost.unit,
                "min": self.cost.low,
                "mean": self.cost.mean,
                "max": self.cost.high,
                "clock_hz": self.board.clock_hz or None,
            },
            "fit": _finite(fit),
            "stack": self.stack,
            "sizes": self.sizes,
        }

    def describe(self) -> str:
        """The report in a few lines."""
        c, fit, check = self.cost, self.fit(), self.check
        lines = [
            f"{self.design} in {self.real} on {self.target} ({self.board.chip}):"
            f" {check['steps']} steps of {self.run.sample_time * 1e3:g} ms in the loop",
            f"  commands: {check['compared']} of {check['steps']} compared with the law at the"
            f" target's own inputs: {'within' if check['passed'] else 'NOT within'} the"
            f" {self.real} rounding bound (largest error {_num(check['bound_ratio'])} of the"
            f" bound); {check['refused']} steps refused (u = 0 applied)",
        ]
        dev = self.deviations["sil"]
        worst = max(dev, key=lambda k: dev[k])
        lines.append(
            f"  against SIL ({self.real} C on this machine): largest deviation {worst}"
            f" {dev[worst]:.3g}; metrics {'agree' if self.metrics_agree else 'DIFFER'}"
            " (1 %, two periods)"
        )
        m = self.metrics
        for key in ("convergence_time", "max_error", "effort"):
            row = "  ".join(f"{who} {_num(m[who].get(key))}" for who in m)
            lines.append(f"  {key}: {row}")
        if c.unit == "ns":
            lines.append(f"  step: {c.low:.0f} / {c.mean:.0f} / {c.high:.0f} ns (min/mean/max)")
        else:
            clock = self.board.clock_hz / 1e6
            verdict = "fits" if fit["fits"] else "does NOT fit"
            lines.append(
                f"  step: {c.low:.0f} / {c.mean:.0f} / {c.high:.0f} {c.unit} (min/mean/max);"
                f" at {clock:g} MHz {verdict} {fit['rate_hz']:g} Hz with"
                f" {_percent(fit['share'])} of the period; fits up to"
                f" {fit['max_rate_hz']:.4g} Hz keeping {self.margin * 100:g} % free"
                + (
                    " (at one cycle per instruction: the rate is an upper bound)"
                    if c.unit == "instructions"
                    else ""
                )
            )
        stack = self.stack
        frame = (
            f"{stack['frame']} B own frame ({stack['frame_kind']})"
            if stack.get("frame") is not None
            else "own frame unknown"
        )
        painted = f"{stack['painted']} B measured" if stack.get("painted") else "not painted"
        lines.append(f"  stack of {self.design}_step: {painted}, {frame}")
        if self.sizes.get("controller"):
            ctl, fw = self.sizes["controller"], self.sizes["firmware"]
            lines.append(
                f"  controller: {ctl['flash']} B flash, {ctl['ram']} B RAM; whole firmware"
                f" (libm, float routines): {fw['flash']} B flash, {fw['ram']} B RAM"
            )
        return "\n".join(lines)

    def figures(self) -> dict[str, Any]:
        """``pil``: the three runs' states and commands, and the largest difference of the
        board's states from the others'; ``pil_cost``: the cost per step."""
        from matplotlib.figure import Figure

        mine, sil, sim = self.run.result, self.sil.result, self.simulation
        rows = len(mine.state_names) + len(mine.input_names) + 1
        fig = Figure(figsize=(8, 1.6 * rows + 1), constrained_layout=True)
        axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
        series = [(n, i, "states") for i, n in enumerate(mine.state_names)] + [
            (n, i, "inputs") for i, n in enumerate(mine.input_names)
        ]
        for ax, (name, i, kind) in zip(axes, series):
            ax.plot(sim.t, getattr(sim, kind)[:, i], lw=2.5, alpha=0.4, label="simulation")
            ax.plot(sil.t, getattr(sil, kind)[:, i], lw=1.5, label="SIL (host C)")
            ax.plot(mine.t, getattr(mine, kind)[:, i], "--", lw=1, label=self.target)
            ax.set_ylabel(name)
        # the three runs overlap to the eye: their differences say more
        gap = axes[-1]
        for label, other in (("SIL", sil), ("simulation", sim)):
            states = np.max(np.abs(mine.states - other.states), axis=1)
            gap.semilogy(
                mine.t, np.maximum(states, 1e-18), lw=1, label=f"|{self.target} - {label}|"
            )
        gap.set_ylabel("largest state\ndifference")
        gap.legend(loc="lower right", fontsize=8)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[0].set_title(f"{self.design} in {self.real}: {self.target} in the loop")
        axes[-1].set_xlabel("t [s]")
        cost = Figure(figsize=(8, 3.2), constrained_layout=True)
        ax = cost.subplots()
        ax.plot(self.run.times, self.cost.per_step, lw=0.8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{self.cost.unit} per step")
        ax.set_title(
            f"{self.design}_step on {self.target}: min {self.cost.low:.0f}, mean"
            f" {self.cost.mean:.0f}, max {self.cost.high:.0f} {self.cost.unit}"
        )
        return {"pil": fig, "pil_cost": cost}

    def write(self, out: Any) -> list[Path]:
        """Write `PIL_FILES` into ``out`` (a `smc_design.output.OutputFolder`)."""
        from smc_design.figures import save_figure

        out.check(PIL_FILES)
        files = [
            out.write_text("pil.json", json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        ]
        for name, figure in self.figures().items():
            files.append(out.save(f"{name}.png", lambda path, f=figure: save_figure(f, path)))
        return files


def _percent(share: float) -> str:
    return f"{100 * share:.0f} %" if share >= 0.1 else f"{100 * share:.2g} %"


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def _finite(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _finite(v) for k, v in data.items()}
    if isinstance(data, float) and not math.isfinite(data):
        return None
    return data


def _wire(package: CPackage) -> np.dtype:
    """The package's real type as its bytes cross the link (the boards are little-endian)."""
    return np.dtype(precision_of(package.real).numpy_dtype).newbyteorder("<")


def _controller(
    package: CPackage, firmware: Firmware, fault: Callable | None = None, name: str = ""
) -> _OnBoard:
    link = Link(firmware.command, _wire(package), REPLY_TIMEOUT, name)
    hello = link.hello()
    if (hello.n_x, hello.n_r, hello.n_u, hello.n_c) != package.lengths:
        link.close()
        raise DesignError("target", f"{name}: the firmware is not this design's controller")
    return _OnBoard(link, hello.n_u, hello.n_c, hello.overhead_ticks, fault=fault)


def _check(
    package: CPackage, law: smc_design.ControlLaw, run: ExternalRun, board: _OnBoard
) -> dict:
    """The board's answers against the law at the inputs it was sent (`verify.check_recorded`)."""
    answers = list(zip(run.codes.tolist(), run.commands, board.after))
    judged = check_recorded(
        law,
        package.real,
        np.hstack([np.array(board.sent), run.references]),
        run.states,
        answers,
        run.sample_time,
        package.singular_threshold,
    )
    refused = int(np.count_nonzero(run.codes))
    return {
        "steps": int(run.codes.size),
        "compared": judged.compared,
        "max_rel_err": _finite(judged.max_rel_err),
        "bound_ratio": _finite(judged.bound_ratio),
        "refused": refused,
        "undefined": judged.undefined,
        "failures": judged.failures[:5],
        "passed": not judged.failures,
    }


def pil_scenario(
    design: smc_design.Design,
    target: str,
    real: str,
    duration: float | None,
    field_name: str = "duration",
    margin: float = DEFAULT_MARGIN,
) -> Scenario:
    """The scenario `pil` runs ``design``'s controller in on ``target``, checked before any
    work: the target offers ``real``, the scenario can be sampled, ``duration`` (named
    ``field_name``) is a number of seconds > 0 no longer than the scenario, the ``margin``
    is in [0, 1).

    Examples
    --------
    >>> import smc_design
    >>> pil_scenario(smc_design.load_design("paper_nsmc"), "host", "double", 0.5).duration
    0.5
    >>> pil_scenario(smc_design.load_design("paper_nsmc"), "host", "double", 11.0)
    Traceback (most recent call last):
    smc_design.DesignError: duration: 11.0 s is longer than the scenario (scenario.duration = 10 s)
    """
    board_of(target).check_real(real)
    check_board_name(design.name)
    if not 0.0 <= margin < 1.0:
        raise DesignError("margin", f"{margin!r} must be in [0, 1)")
    if design.scenario is None:
        raise DesignError("scenario", "missing: processor in the loop runs the design's scenario")
    scenario = sampled(design.scenario)
    if duration is None:
        return scenario
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise DesignError(field_name, f"{duration!r} must be a number of seconds > 0")
    if duration > scenario.duration:
        raise DesignError(
            field_name,
            f"{duration!r} s is longer than the scenario (scenario.duration ="
            f" {scenario.duration:g} s)",
        )
    try:
        return scenario.replace(duration=float(duration))
    except DesignError as exc:  # a duration the scenario cannot take is the argument's fault
        raise DesignError(field_name, f"{exc.reason} (the scenario's)") from None


def pil(
    design: smc_design.Design | str,
    target: str = "cortex-m4",
    real: str = "float",
    duration: float | None = None,
    margin: float = DEFAULT_MARGIN,
    progress: Callable[[str, int, int], None] | None = None,
    fault: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> PilResult:
    """Run ``design``'s scenario with its generated controller on ``target`` in the loop.

    Parameters
    ----------
    design
        A design, a path or a built-in name; its ``[scenario]`` is what runs, sampled at its
        ``sample_time`` (at every step ``dt`` when it has none).
    target
        A row of `codegen.firmware.BOARDS` (``cortex-m4``, ``cortex-m0``, ``avr``, ``host``).
    real
        The controller's precision (``float`` or ``double``; ``avr`` offers float only).
    duration
        Seconds to run (the scenario's duration when ``None``).
    margin
        The share of the period kept free in the rate statement (`DEFAULT_MARGIN`).
    progress
        ``progress(what, done, total)`` as the runs go (``what``: ``"sil"``, the target).
    fault
        ``(k, reading) -> reading`` applied to what the board is sent (a test's failed sensor).

    Raises
    ------
    DesignError
        An unknown target, a precision it does not offer, a scenario that cannot be sampled.
    ToolchainError
        A missing tool or a failed build; `codegen.link.LinkError` when the link fails (a
        frame lost or corrupted, a target that stopped answering), naming the step.

    Examples
    --------
    >>> report = pil("paper_nsmc", target="host", real="double", duration=0.2)
    >>> report.check["passed"], report.check["refused"]
    (True, 0)
    """
    design = as_design(design)
    board = board_of(target)
    scenario = pil_scenario(design, target, real, duration, margin=margin)
    law = design.derive()
    package = generate(law, real)

    def reporter(what: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda done, total: progress(what, done, total))

    with tempfile.TemporaryDirectory(prefix="smc_design_pil_") as name:
        folder = Path(name)
        host_folder, board_folder = folder / "sil", folder / "target"
        host_folder.mkdir()
        board_folder.mkdir()
        host = build_firmware(package, board_of("host"), host_folder)
        built = build_firmware(package, board, board_folder)
        sil_controller = _controller(package, host, name="host")
        try:
            sil = run_external(design, sil_controller, scenario, reporter("sil"))
        finally:
            sil_controller.link.close()
        on_board = _controller(package, built, fault, name=target)
        try:
            run = run_external(design, on_board, scenario, reporter(target))
        finally:
            on_board.link.close()
    simulation = smc_design.simulate(design, scenario)
    ticks = np.array(on_board.ticks, dtype=float) / board.ticks_per_count
    cost = StepCost(board.counts, np.round(ticks), board.clock_hz)
    frame = built.stack_static
    stack = {
        "painted": max(on_board.stacks) if board.paint and on_board.stacks else None,
        "frame": frame[0] if frame else None,
        "frame_kind": frame[1] if frame else None,
    }
    return PilResult(
        design=law.name,
        target=target,
        real=real,
        board=board,
        run=run,
        sil=sil,
        simulation=simulation,
        cost=cost,
        stack=stack,
        sizes={"controller": built.controller, "firmware": built.firmware},
        check=_check(package, law, run, on_board),
        margin=margin,
    )


def board_vectors(target: str, package: CPackage, law: smc_design.ControlLaw) -> dict[str, Any]:
    """The check of ``codegen --target`` for a board of `codegen.firmware.BOARDS`: build the
    firmware, run the package's 64 test-vector inputs in a row on the board and on the host
    (the same C built here), and compare.

    Returns
    -------
    dict
        ``{name, available, flash, ram, controller, stack_frame, vectors, codes_match,
        max_rel_err}``; ``available`` False with a ``reason`` when a tool is missing.
    """
    board = board_of(target)
    missing = board.missing_tools()
    if missing:
        return {
            "name": target,
            "available": False,
            "reason": f"missing tools: {', '.join(missing)}",
        }
    board.check_real(package.real)
    rows = _vector_rows(law)
    with tempfile.TemporaryDirectory(prefix="smc_design_board_") as name:
        folder = Path(name)
        (folder / "host").mkdir()
        (folder / "board").mkdir()
        host_build = build_firmware(package, board_of("host"), folder / "host")
        built = build_firmware(package, board, folder / "board")
        host = firmware_answers(package, host_build, rows, "host")
        mine = firmware_answers(package, built, rows, target)
    codes_match = all(a.code == b.code for a, b in zip(host, mine))
    good = [(a, b) for a, b in zip(host, mine) if a.code == 0 and b.code == 0]
    errors = [
        float(np.max(np.abs(b.command - a.command) / np.maximum(np.abs(a.command), 1.0)))
        for a, b in good
    ]
    return {
        "name": target,
        "available": True,
        "chip": board.chip,
        "flash": built.firmware.get("flash"),
        "ram": built.firmware.get("ram"),
        "controller": built.controller,
        "stack_frame": built.stack_static[0] if built.stack_static else None,
        "vectors": len(rows),
        "codes_match": codes_match,
        "max_rel_err": max(errors, default=0.0),
    }


def firmware_answers(
    package: CPackage, firmware: Firmware, rows: np.ndarray, name: str, dt: float = 1e-3
) -> list[ControllerReply]:
    """A built firmware's answers to ``rows`` (x, r) in a row, from the state the first row
    starts, each step advanced by ``dt``.

    Examples
    --------
    >>> import tempfile, pathlib, smc_design
    >>> from codegen.firmware import board_of, build_firmware
    >>> from codegen.package import generate
    >>> package = generate(smc_design.load_design("paper_nsmc").derive())
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     host = build_firmware(package, board_of("host"), pathlib.Path(folder))
    ...     replies = firmware_answers(package, host, np.array([[0.1, 0, 0, 2, 1, 0, 0]]), "host")
    >>> replies[0].code
    0
    """
    on_board = _controller(package, firmware, name=name)
    n_x = package.lengths[0]
    try:
        on_board.start(rows[0, :n_x])
        return [on_board.step(k, dt, row[:n_x], row[n_x:]) for k, row in enumerate(rows)]
    finally:
        on_board.link.close()


def _vector_rows(law: smc_design.ControlLaw) -> np.ndarray:
    return _vectors(law, DEFAULT_VECTORS)


def describe_board(report: dict[str, Any]) -> str:
    """The report of `board_vectors` in one line."""
    name = report["name"]
    if not report.get("available"):
        return f"{name}: not checked ({report.get('reason')})"
    ctl = report["controller"]
    return (
        f"{name} ({report['chip']}): controller {ctl['flash']} B flash, {ctl['ram']} B RAM;"
        f" firmware {report['flash']} B flash, {report['ram']} B RAM; {report['vectors']} test"
        f" vectors on the board, codes {'match' if report['codes_match'] else 'DIFFER'}, max"
        f" relative error {report['max_rel_err']:.2e} against the host"
        " (`smc-design pil` for the loop, the cycles and the stack)"
    )
