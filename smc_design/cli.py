"""The ``smc-design`` command line: the composition root of the three packages.

Exit codes: 0 ok, 2 for a bad design or bad arguments (one line on stderr, no traceback),
1 for anything else (an output the system would not let it write, a full disk, is one line
too). With ``--json`` stdout carries exactly one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, NoReturn

from .core.errors import (
    CheckFailedError,
    DesignError,
    OutputWriteError,
    Terminated,
    ToolchainError,
    forget_signals,
    note_signal,
    raise_if_signalled,
)
from .output.files import OutputConflictError, OutputFolder, signals_held
from .simulation.loop import SimulationError

__all__ = ["main"]

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2


class _UsageError(Exception):
    pass


ECHOED_CHARACTERS = 40
"""How much of a bad argument a usage error repeats (a 4,301-digit --seed was echoed whole)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, as for a bad design
        raise _UsageError(f"{self.prog}: {_shortened(message)}")


def _shortened(message: str) -> str:
    """``message`` with each quoted value past `ECHOED_CHARACTERS` cut, its length said.

    Examples
    --------
    >>> _shortened("--seed: invalid int value: '" + "1" * 100 + "'")[-24:]
    "1...' (100 characters)"
    """

    def cut(found: re.Match[str]) -> str:
        value = found.group(1)
        return f"'{value[:ECHOED_CHARACTERS]}...' ({len(value)} characters)"

    return re.sub(rf"'([^']{{{ECHOED_CHARACTERS + 1},}})'", cut, message)


def _print_json(payload: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(payload, indent=2, allow_nan=False) + "\n")


def _cmd_derive(args: argparse.Namespace) -> int:
    from .schema.design import load_design

    law = load_design(args.design).derive()
    if args.json:
        _print_json(law.to_dict())
    elif args.latex:
        print(law.latex())
    else:
        print(_describe_law(law))
    return EXIT_OK


def _describe_law(controller: Any) -> str:
    # an output-feedback law is shown as the law it derives from, then how it is run
    law = controller.on_true_state
    lines = [
        f"design {law.name} ({'derived exactly' if law.derived else 'explicit law'})",
        f"  states      {', '.join(law.state_names)}",
        f"  references  {', '.join(law.reference_names)}",
        "",
        "surfaces:",
    ]
    lines += [
        f"  s{i + 1} = {law.in_commands(s)}"
        f"    [{r.name if r is not None else 'no reaching law: explicit law'}]"
        for i, (s, r) in enumerate(zip(law.surfaces, law.reaching))
    ]
    smoothing = law.smoothing
    shown = smoothing.constant
    if shown is not None and shown.is_number:
        shown = f"{float(shown):g}"  # a number as the design wrote it, not 15 digits
    constant = "" if shown is None else f", epsilon = {shown}"
    if str(smoothing.constant) in law.parameters:
        constant += f" = {law.parameters[str(smoothing.constant)]:g}"
    lines += [f"  smoothing   {smoothing.kind.name}{constant} ({smoothing.kind.meaning})"]
    if law.commands:
        lines += ["", "outer commands (the outer design's law, differentiated exactly):"]
        lines += [f"  {n} = {e}" for n, e in law.commands.items()]
    lines += ["", "law, with s1, s2, ... standing for the surfaces:"]
    lines += [f"  {n} = {law.in_commands(e)}" for n, e in law.inputs_in_surfaces().items()]
    if law.controller_states:
        lines += ["", "controller states (each starts at 0):"]
        lines += [f"  d{n}/dt = {e}" for n, e in law.controller_states.items()]
    if law.partials:
        lines += ["", "partial derivatives of the surfaces:"]
        lines += [f"  {n} = {law.in_commands(e)}" for n, e in law.partials.items()]
    if law.decoupling_matrix is not None:
        lines += ["", "decoupling matrix G (sdot = a + G u):"]
        lines += [f"  [{', '.join(str(e) for e in row)}]" for row in law.decoupling_matrix.tolist()]
        lines += [f"  det G = {law.determinant}"]
        singular = " or ".join(f"{f} = 0" for f in law.singular_when) or (
            "nowhere (det G is free of signals)"
            if not law.determinant.free_symbols
            else "nowhere (det G cannot vanish)"
        )
        lines += [f"  singular where {singular}"]
    if law.verification is not None:
        v = law.verification
        lines += [
            "",
            f"verified: sdot = R(s) at {v.points} random points, max relative error "
            f"{v.max_relative_error:.2e} (tolerance {v.tolerance:.0e})",
        ]
    if controller.output_feedback:
        lines += _describe_output_feedback(controller)
    return "\n".join(lines)


def _describe_output_feedback(law: Any) -> list[str]:
    """What the controller reads, what stands for the rest, and each observer."""
    sensing = law.sensing
    read = []
    for name in law.signal_names:
        facts = (
            [f"quantization {sensing.quantization[name]:.4g}"]
            if name in sensing.quantization
            else []
        )
        facts += [f"noise std {sensing.noise[name]:.4g}"] if name in sensing.noise else []
        read.append(name + (f" ({', '.join(facts)})" if facts else ""))
    lines = ["", f"output feedback: the controller reads {', '.join(read)}; for the others:"]
    lines += [f"  {n} <- {e}" for n, e in law.estimates.items()]
    lines += ["the law it runs:"]
    lines += [f"  {n} = {law.in_commands(e)}" for n, e in law.inputs.items()]
    for observer in sensing.observers:
        start = ", ".join(
            f"{s} starts at the first reading of {y}" for s, y in observer.starts.items()
        )
        lines += [
            "",
            f"observer {observer.name} ({observer.kind}"
            + (f", signal {observer.signal}" if observer.signal else "")
            + (f"; {start}" if start else "")
            + "):",
        ]
        lines += [f"  d{n}/dt = {law.controller_states[n]}" for n in observer.states]
        lines += [
            f"  {'holds' if c.holds else 'DOES NOT HOLD'}: {c.text} ({c.source})"
            for c in observer.checks
        ]
    return lines


def _cmd_bounds(args: argparse.Namespace) -> int:
    from analysis.bounds import compute_bounds

    from .figures.trajectories import save_figure
    from .schema.design import load_design

    design = load_design(args.design)  # once, for every analysis below
    observers: list[str] = []
    if args.differentiator:  # a design without a Levant observer is refused before any work
        from analysis.differentiators import levant_observers

        observers = [o.name for o in levant_observers(design)]
    out = _output_folder(args, ["bounds.png", *(f"differentiator_{n}.png" for n in observers)])
    result = compute_bounds(design, delta=args.delta)
    band = None
    if args.band is not None:  # --band alone: the default periods
        from analysis.sampling import DEFAULT_PERIODS, sampled_band

        band = sampled_band(design, args.band or DEFAULT_PERIODS, compare=True)
    differentiators: list[Any] = []
    if args.differentiator:
        from analysis.differentiators import design_differentiator_accuracy

        differentiators = design_differentiator_accuracy(design)
    files: list[str] = []
    if out is not None:
        files.append(str(out.save("bounds.png", lambda path: save_figure(result.plot(), path))))
        for accuracy in differentiators:
            files.append(
                str(
                    out.save(
                        f"differentiator_{accuracy.observer}.png",
                        lambda path, a=accuracy: save_figure(a.plot(), path),
                    )
                )
            )
    if args.json:
        extra: dict[str, Any] = {} if band is None else {"sampled_band": band.to_dict()}
        if args.differentiator:
            extra["differentiators"] = [a.to_dict() for a in differentiators]
        _print_json({**result.to_dict(), **extra, "files": files})
    else:
        print(result.table())
        if band is not None:
            print("\nsteady band of |s| (second half of the run) against the sample time:")
            print(band.table())
        for accuracy in differentiators:
            print()
            print(accuracy.table())
        for path in files:
            print(f"wrote {path}")
    return EXIT_OK


def _cmd_codegen(args: argparse.Namespace) -> int:
    from codegen.build import build, check_output, write_build
    from codegen.targets import target_of
    from codegen.trajectory import checked_run

    from .schema.design import load_design

    design = load_design(args.design)
    row = target_of(args.target)
    row.refuse(args.real, design.name)  # a precision or name it cannot take: before any work
    law = design.derive()
    # a package per folder: another design's CMakeLists.txt is not replaced (owner)
    out = _output_folder(args, (), owner=law.name)
    check_output(out, row.output_names(law.name))  # sub-folders too (the Arduino library)
    scenario = design.scenario
    period = None if scenario is None else scenario.sample_time or scenario.dt
    try:
        built = build(
            law, args.real, args.backend, args.target, run=checked_run(design), sample_time=period
        )
    except DesignError as exc:
        if exc.field != "scenario.sample_time" or scenario is None or scenario.sample_time:
            raise
        # without a sample_time the target's period is the scenario's dt: name that
        raise DesignError("scenario.dt", f"{exc.reason} (no sample_time: the dt)") from None
    files = write_build(built, out)
    payload = {
        "files": files,
        "real": args.real,
        "backend": args.backend,
        "verification": built.verification.to_dict(),
        "target": built.report,
    }
    if args.json:
        _print_json(payload)
    else:
        print(
            f"{built.package.name}: {args.real}, {args.backend} backend, verified on the host:"
            f" {built.verification.summary()}; bad inputs refused"
        )
        line = built.target.line(built.report)
        if line:
            print(line)
        for path in files:
            print(f"wrote {path}")
    return EXIT_OK


def _cmd_pil(args: argparse.Namespace) -> int:
    from codegen.pil import PIL_FILES, pil, pil_scenario

    from .schema.design import load_design

    design = load_design(args.design)
    pil_scenario(design, args.target, args.real, args.duration, margin=args.margin)
    out = _output_folder(args, PIL_FILES)
    shown: dict[str, int] = {}

    def progress(what: str, done: int, total: int) -> None:
        percent = 100 * done // total
        if not args.json and shown.get(what, -1) // 10 != percent // 10:
            shown[what] = percent
            _progress(f"{what}: {done}/{total} steps")

    report = pil(design, args.target, args.real, args.duration, args.margin, progress)
    files = report.write(out) if out is not None else []
    if args.json:
        _print_json({**report.to_dict(), "files": [str(f) for f in files]})
    else:
        print(report.describe())
        for path in files:
            print(f"wrote {path}")
    return EXIT_OK if report.passed else EXIT_FAILURE


def _cmd_tune(args: argparse.Namespace) -> int:
    from .output.files import output_file
    from .schema.design import load_design
    from .studies.tuning import (
        check_tuned_design,
        robust_comparison_lines,
        tune,
        write_tuned_design,
    )

    design = load_design(args.design)
    output_file(args.out, force=args.force)  # a bad path is refused before the budget is spent
    check_tuned_design(design)  # and a file that could not be written back
    bar = None if args.json else _ProgressBar(args.budget, args.generations)
    result = tune(
        design,
        method=args.method,
        budget=args.budget,
        seed=args.seed,
        progress=None if bar is None else bar.update,
        generations=args.generations,
    )
    if bar is not None:
        bar.close()
    path = write_tuned_design(design, result, args.out, force=args.force)
    if args.json:
        _print_json({**result.to_dict(), "file": str(path)})
    else:
        state = "done"
        if result.interrupted:
            state = "interrupted; wrote the best design found so far"
        elif result.budget_ended:
            unit = "start" if result.method == "ipopt" else "generation"
            state = (
                f"the {args.budget:g} s budget ended the search after {result.generations}"
                f" {unit}{'' if result.generations == 1 else 's'}"
            )
        print(
            f"tune {design.name}: {state}: objective {result.objective_before:.6g} ->"
            f" {result.objective_after:.6g}"
            f" ({result.objective_after / result.objective_before:.2f}x)"
            f" in {result.evaluations} runs, {result.wall_s:.1f} s"
        )
        for name, value in result.parameters_after.items():
            side = result.at_bounds.get(name)
            note = f" (at its {side} bound: the optimum may lie beyond)" if side else ""
            print(f"  {name}: {result.parameters_before[name]:g} -> {value:.6g}{note}")
        for i, (a, b) in enumerate(zip(result.metrics_before, result.metrics_after)):
            print(f"  scenario {i}: convergence time {_settled(a)} -> {_settled(b)}")
        if result.robust:
            r = result.robust
            print(
                f"  robust: {r['risk']} over {r['samples']} [uncertainty] samples per scenario"
                f" {r['before']['risk']:.6g} -> {r['after']['risk']:.6g}; converged by the"
                f" horizon {100 * r['before']['p_converged']:.1f} % ->"
                f" {100 * r['after']['p_converged']:.1f} %"
            )
            for line in robust_comparison_lines(result):
                print(f"  {line}")
        print(f"wrote {path}")
    return EXIT_OK


def _cmd_robust(args: argparse.Namespace) -> int:
    from .schema.design import load_design
    from .studies.robustness import ROBUSTNESS_FILES, check_study_size, check_worst, robustness

    on_c = args.controller == "c"
    if args.real is not None and not on_c:
        raise DesignError("real", "the C's precision: only with --controller c")
    design = load_design(args.design)
    check_worst(args.worst)
    out = _output_folder(args, (*ROBUSTNESS_FILES, "comparison.json") if on_c else ROBUSTNESS_FILES)
    if out is not None and args.worst and os.path.lexists(out.path / "worst"):
        # checked where it stands (a link, a file, the user's own worst_01.toml); not made
        # before the study has something to write into it
        out.folder("worst").check(f"worst_{k:02d}.toml" for k in range(1, args.worst + 1))
    # a study past the work bound is refused before any work (before a C controller is made)
    check_study_size(design, args.samples, args.risk, args.confidence)
    bar = None if args.json else _ProgressBar()
    study = {
        "samples": args.samples,
        "seed": args.seed,
        "scheduler": args.scheduler,
        "risk": args.risk,
        "confidence": args.confidence,
        "progress": None if bar is None else bar.count,
    }
    comparison = None
    if on_c:
        from codegen.certify import compare_controllers

        comparison = compare_controllers(design, real=args.real or "double", **study)
        result = comparison.c
    else:
        result = robustness(design, **study)
    if bar is not None:
        bar.close()
    # the finished study is written and told whole: a Ctrl-C now waits for it, then ends
    with signals_held():
        _report_study(args, out, result, comparison)
    if result.interrupted:
        print(
            f"smc-design: interrupted: kept the {result.completed} of {result.asked} samples"
            " that finished",
            file=sys.stderr,
        )
        return 130
    return EXIT_OK


def _report_study(args: argparse.Namespace, out: Any, result: Any, comparison: Any) -> None:
    """The study's files and its report on stdout (the JSON object or the text)."""
    files = [] if out is None else [str(p) for p in result.write(out, worst=args.worst)]
    if comparison is not None and out is not None:
        text = json.dumps(comparison.summary(), indent=2, allow_nan=False) + "\n"
        files.append(str(out.write_text("comparison.json", text)))
    if args.json:
        extra = {} if comparison is None else {"comparison": comparison.summary()}
        _print_json({**result.summary(), **extra, "files": files})
    else:
        print(result.describe())
        for line in [] if comparison is None else comparison.describe():
            print(line)
        for path in files:
            print(f"wrote {path}")


def _settled(metrics: dict[str, float | None]) -> str:
    """A tuning scenario's convergence time in words: a run that diverged (or failed) has
    no metric at all, one that ran but did not settle has the others."""
    if all(value is None for value in metrics.values()):
        return "diverged"
    value = metrics["convergence_time"]
    return "not converged" if value is None else f"{value:.3f} s"


class _ProgressBar:
    """A one-line progress bar on stderr (a line every few seconds when not a terminal)."""

    def __init__(self, budget: float = 0.0, generations: int | None = None) -> None:
        self.budget = budget
        self.generations = generations
        self.tty = sys.stderr.isatty()
        self.last = -1.0

    def update(self, fraction: float, best: float, runs: int) -> None:
        done = (
            f"generation {round(fraction * self.generations)}/{self.generations}"
            if self.generations
            else f"{fraction * self.budget:5.1f}/{self.budget:g} s"
        )
        self.show("tune", fraction, f"{done}  best {best:.6g}  {runs} runs")

    def count(self, done: int, total: int) -> None:
        self.show("robust", done / total, f"{done}/{total} samples")

    def show(self, label: str, fraction: float, text: str) -> None:
        filled = int(30 * fraction)
        line = f"{label} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:3.0f}%  {text}"
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif fraction - self.last >= 0.1 or fraction >= 1.0:
            print(line, file=sys.stderr, flush=True)
            self.last = fraction

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def _codegen_step(design: Any, out: OutputFolder) -> dict[str, Any]:
    """The C step of `smc-design run`: double and float, host; Cortex-M4F when installed."""
    from codegen import generate, write_package
    from codegen.build import build, write_build
    from codegen.firmware import BOARD_FILE_STEMS
    from codegen.targets import tools_available
    from codegen.trajectory import checked_run

    law = design.derive()
    summary: dict[str, Any] = {"markdown": [], "html": [], "builds": {}}
    if shutil.which("gcc") is None:  # still ship the package; say what could not be checked
        for real in ("double", "float"):
            files = write_package(generate(law, real), out.folder(real))
            line = f"{real}: generated, NOT verified (no C compiler: install gcc)"
            summary["builds"][real] = {"files": files, "verified": False}
            summary["markdown"].append(f"- {line}")
            summary["html"].append(f"<p>{line}</p>")
        return summary
    run = checked_run(design)  # one simulated run checks both precisions' C
    # a design named like a board build's own file is built for the host only, and says so
    boardable = law.name not in BOARD_FILE_STEMS
    for real in ("double", "float"):
        # the float controller is the one for a microcontroller: on the Cortex-M4F as well
        on_board = real == "float" and not tools_available()
        target = "cortex-m4" if on_board and boardable else "host"
        built = build(law, real, target=target, what=f"{real} C", run=run)
        files = write_build(built, out.folder(real))
        line = f"{real}: {built.summary()}; files: {', '.join(Path(f).name for f in files)}"
        if on_board and not boardable:
            line += (
                f" (not built for the Cortex-M4F: {law.name}.c would be a file of the board"
                " build's own; rename the design for it)"
            )
        entry: dict[str, Any] = {"verification": built.verification.to_dict(), "files": files}
        if target != "host":
            entry["target"] = built.report
        summary["builds"][real] = entry
        summary["markdown"].append(f"- {line}")
        summary["html"].append(f"<p>{line}</p>")
    header = built.package.files[f"{law.name}.h"]  # the float package's, built last
    summary["markdown"] += ["", "```c", header, "```"]
    import html as _html

    summary["html"].append(f"<pre>{_html.escape(header)}</pre>")
    return summary


def _pil_step(
    target: str, duration: float | None, design: Any, out: OutputFolder
) -> dict[str, Any]:
    """The processor-in-the-loop step of `smc-design run --target`: the float controller (the
    one for a microcontroller) on the board, its report and figures in ``pil/``."""
    import html as _html

    from codegen.pil import PIL_FILES, pil

    out.check(PIL_FILES)
    report = pil(design, target, "float", duration)
    files = report.write(out)
    text = report.describe()
    return {
        "markdown": ["```", text, "```"],
        "html": [f"<pre>{_html.escape(text)}</pre>"],
        "figures": [Path(f).name for f in files if str(f).endswith(".png")],
        **report.to_dict(),
    }


def _cmd_run(args: argparse.Namespace) -> int:
    from analysis.report import run_pipeline
    from codegen.package import package_files

    from .schema.design import load_design

    design = load_design(args.design)
    if args.target is not None:  # the board's run comes last: its arguments checked first
        from codegen.pil import pil_scenario

        pil_scenario(design, args.target, "float", args.pil_duration, "pil_duration")
    out = _opened(OutputFolder(args.out, force=args.force))
    # the C packages of an earlier run, checked before work; and whatever stands at c/,
    # c/double, c/float, pil/ (a link, a file) refused now, not after the steps (lexists:
    # a link is there even when it leads nowhere)
    if os.path.lexists(out.path / "c"):
        c = out.folder("c")
        for real in ("double", "float"):
            if os.path.lexists(out.path / "c" / real):
                c.folder(real).check(package_files(design.name))
    if args.target is not None and os.path.lexists(out.path / "pil"):
        from codegen.pil import PIL_FILES

        out.folder("pil").check(PIL_FILES)
    report = run_pipeline(
        design,
        out,
        tune=args.tune or design.tuning.get("run") is True,
        codegen=_codegen_step,
        progress=lambda m: None if args.json else _progress(m),
        pil=None if args.target is None else partial(_pil_step, args.target, args.pil_duration),
    )
    if args.json:
        _print_json(json.loads(json.dumps(report.to_dict(), default=str)))
    else:
        for path in report.files:
            print(f"wrote {path}")
    return EXIT_OK if report.ok else EXIT_FAILURE


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .schema.design import load_design
    from .simulation.loop import simulate

    design = load_design(args.design)
    out = None
    if args.out:  # matplotlib is imported only when figures are asked for
        from .figures.trajectories import FIGURES, save_figure

        out = _output_folder(args, ["simulation.csv", *(f"{name}.png" for name in FIGURES)])
    result = simulate(design)
    files: list[str] = []
    if out is not None:
        files.append(str(out.save("simulation.csv", result.to_csv)))
        for name, figure in result.plot().items():
            files.append(str(out.save(f"{name}.png", lambda path, f=figure: save_figure(f, path))))
    payload = {
        "design": design.name,
        "metrics": result.metrics,
        "files": files,
        "scenario": _scenario_summary(result.scenario),
    }
    if result.estimation:
        payload["estimation"] = result.estimation
    if args.json:
        _print_json(payload)
    else:
        print(_describe_metrics(design.name, result.metrics, result.tracking))
        for line in _describe_estimation(result):
            print(line)
        for path in files:
            print(f"wrote {path}")
    return EXIT_OK


def _describe_estimation(result: Any) -> list[str]:
    """One line per estimated state: its max and RMS estimation error after settling, and
    the documented bound where there is one."""
    lines = []
    for name, figures in result.estimation.items():
        unit = result.units.get(name, "")
        if figures["max"] is None:
            lines.append(
                f"  estimate {name}: not measured (the settling time is beyond the run's end)"
            )
            continue
        bound = figures.get("bound")
        held = (
            ""
            if bound is None
            else (f" (bound {bound:.3g}: {'met' if figures['max'] <= bound else 'NOT met'})")
        )
        lines.append(
            f"  estimate {name}: max error {figures['max']:.3g}{' ' + unit if unit else ''},"
            f" RMS {figures['rms']:.3g} after settling{held}"
        )
    return lines


class _TargetNames:
    """The rows of `codegen.targets.TARGETS` as argparse choices, read when they are asked for
    (a command other than codegen does not import codegen)."""

    def _names(self) -> list[str]:
        from codegen.targets import TARGETS

        return list(TARGETS)

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __iter__(self) -> Any:
        return iter(self._names())


class _BoardNames(_TargetNames):
    """The boards of `codegen.firmware.BOARDS` (``pil --target``), read when asked for."""

    def _names(self) -> list[str]:
        from codegen.firmware import BOARDS

        return list(BOARDS)


def _path_text(text: str) -> str:
    """An ``--out`` path as typed: refused when empty (or blank), which no command can write
    to (``--out ""`` ended in an internal error, or wrote nothing, or the working folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty: name a folder (or a file for tune)")
    return text


def _output_folder(
    args: argparse.Namespace, names: Any, owner: str | None = None
) -> OutputFolder | None:
    """The ``--out`` folder, with the files a command will write there checked before work
    (``owner``: see `OutputFolder`)."""
    if not args.out:
        return None
    out = _opened(OutputFolder(args.out, force=args.force, owner=owner))
    out.check(names)
    return out


_OPENED: list[OutputFolder] = []


def _opened(folder: OutputFolder) -> OutputFolder:
    """``folder``, kept so that a command that fails removes the empty folders it made."""
    _OPENED.append(folder)
    return folder


def _remove_unused_folders() -> None:
    while _OPENED:
        _OPENED.pop().remove_if_unused()


def _scenario_summary(scenario: Any) -> dict[str, Any]:
    return {
        "duration": scenario.duration,
        "dt": scenario.dt,
        "sample_time": scenario.sample_time,
        "references": {k: str(v) for k, v in scenario.references.items()},
        "disturbance": {k: str(v) for k, v in scenario.disturbance.items()},
        "limits": {k: list(v) for k, v in scenario.limits.items()},
    }


def _describe_metrics(name: str, metrics: dict[str, Any], tracking: Any) -> str:
    convergence = metrics["convergence_time"]
    shown = "not converged" if convergence is None else f"{convergence:.3f} s"
    return "\n".join(
        [
            f"design {name}",
            f"  convergence time  {shown}  ({tracking.describe()} to the end)",
            f"  max error         {tracking.show(metrics['max_error'])}  (second half of the run)",
            f"  ITAE              {metrics['itae']:.4g}",
            f"  effort            {metrics['effort']:.4g}  (integral of |u|^2)",
            f"  chattering        {metrics['chattering']:.4g}  (total variation of u per second)",
        ]
    )


def _cmd_paper(args: argparse.Namespace) -> int:
    from analysis.paper import PAPER_FILES, run_paper, table_markdown, write_paper

    out = _output_folder(args, PAPER_FILES)
    comparison = run_paper(progress=lambda m: None if args.json else _progress(m))
    files = write_paper(out, comparison)
    if args.json:
        _print_json({**comparison.to_dict(), "files": files})
    else:
        print(table_markdown(comparison.rows))
        for path in files:
            print(f"wrote {path}")
    return EXIT_OK


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _cmd_bench(args: argparse.Namespace) -> int:
    from analysis.bench import format_table, run_benchmarks

    def progress(message: str) -> None:
        if not args.json:
            print(message, file=sys.stderr, flush=True)

    from codegen.bench import bench_c_step

    results = run_benchmarks(
        only=args.only, cap_s=args.cap, progress=progress, extra={"c_step": bench_c_step}
    )
    if args.json:
        _print_json(results)
    else:
        print(format_table(results))
    return EXIT_OK


_FORCE_HELP = "replace files of the output's names that smc-design did not write"


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="smc-design", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=_version())
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True

    derive = commands.add_parser("derive", help="derive and print the control law")
    derive.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    output = derive.add_mutually_exclusive_group()
    output.add_argument("--json", action="store_true", help="one JSON object on stdout")
    output.add_argument("--latex", action="store_true", help="the surfaces and law as LaTeX")
    derive.set_defaults(handler=_cmd_derive)

    bounds = commands.add_parser("bounds", help="reaching-time bounds per surface")
    bounds.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    bounds.add_argument(
        "--delta",
        type=float,
        default=None,
        metavar="D",
        help="boundary layer |s| <= D for t_smoothed and t_sim, in the surfaces' units"
        " (default 1e-3 |s0| per surface: the same whatever the unit of s)",
    )
    bounds.add_argument(
        "--band",
        nargs="*",
        type=float,
        metavar="T",
        help="also measure the steady band of |s| at these sample times in s"
        " (default 0.001 0.002 0.004) and its slope",
    )
    bounds.add_argument(
        "--differentiator",
        action="store_true",
        help="also measure the accuracy of each of the design's Levant differentiators against"
        " the sample time and the noise amplitude (Taylor and Euler updates, on a test signal at"
        " its order and L) and in the design's closed loop, with the fitted slopes and theory's",
    )
    bounds.add_argument(
        "--out",
        type=_path_text,
        metavar="DIR",
        help="write the figure bounds.png here (and differentiator_<observer>.png)",
    )
    bounds.add_argument("--json", action="store_true", help="one JSON object on stdout")
    bounds.add_argument("--force", action="store_true", help=_FORCE_HELP)
    bounds.set_defaults(handler=_cmd_bounds)

    gen = commands.add_parser("codegen", help="generate, compile and verify the C controller")
    gen.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    gen.add_argument(
        "--out", type=_path_text, metavar="DIR", required=True, help="the C package directory"
    )
    gen.add_argument("--real", choices=["double", "float"], default="double")
    gen.add_argument("--backend", choices=["native", "casadi"], default="native")
    gen.add_argument(
        "--target",
        choices=_TargetNames(),
        default="host",
        metavar="TARGET",
        help="where the C runs, a row of codegen.targets.TARGETS: %(choices)s (default: host)",
    )
    gen.add_argument("--json", action="store_true", help="one JSON object on stdout")
    gen.add_argument("--force", action="store_true", help=_FORCE_HELP)
    gen.set_defaults(handler=_cmd_codegen)

    pil = commands.add_parser(
        "pil", help="the controller on its chip in the loop: emulated, timed, sized"
    )
    pil.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    pil.add_argument(
        "--target",
        choices=_BoardNames(),
        default="cortex-m4",
        metavar="TARGET",
        help="the board, a row of codegen.firmware.BOARDS: %(choices)s (default: cortex-m4)",
    )
    pil.add_argument(
        "--real",
        choices=["float", "double"],
        default="float",
        help="the controller's precision (default float; avr offers float only)",
    )
    pil.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="seconds of the scenario to run (default: all of it)",
    )
    pil.add_argument(
        "--margin",
        type=float,
        default=0.5,
        metavar="SHARE",
        help="share of the sample period kept free in the rate statement (default 0.5)",
    )
    pil.add_argument(
        "--out",
        type=_path_text,
        metavar="DIR",
        help="write pil.json, pil.png and pil_cost.png here",
    )
    pil.add_argument("--json", action="store_true", help="one JSON object on stdout")
    pil.add_argument("--force", action="store_true", help=_FORCE_HELP)
    pil.set_defaults(handler=_cmd_pil)

    tune = commands.add_parser("tune", help="tune the gains by optimization")
    tune.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    tune.add_argument(
        "--out", type=_path_text, metavar="FILE", required=True, help="the tuned design file"
    )
    tune.add_argument(
        "--method", default="differential_evolution", choices=["differential_evolution", "ipopt"]
    )
    limit = tune.add_mutually_exclusive_group()  # the search ends at one or the other
    limit.add_argument("--budget", type=float, default=60.0, metavar="SECONDS")
    tune.add_argument("--seed", type=int, default=0, metavar="N")
    limit.add_argument(
        "--generations",
        type=int,
        metavar="N",
        help="stop after N generations (differential evolution) or N starts (ipopt) instead"
        " of at the budget: reproducible",
    )
    tune.add_argument("--json", action="store_true", help="one JSON object on stdout")
    tune.add_argument("--force", action="store_true", help=_FORCE_HELP)
    tune.set_defaults(handler=_cmd_tune)

    robust = commands.add_parser(
        "robust", help="Monte Carlo robustness study over the design's [uncertainty]"
    )
    robust.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    count = robust.add_mutually_exclusive_group()
    count.add_argument(
        "--samples", type=int, metavar="N", help="samples ([uncertainty] samples by default)"
    )
    count.add_argument(
        "--risk",
        type=float,
        metavar="EPS",
        help="certify P(fail) <= EPS: runs N = ceil(ln(1/(1-C)) / ln(1/(1-EPS))) samples,"
        " whose zero failures prove it at confidence C",
    )
    robust.add_argument(
        "--confidence",
        type=float,
        default=0.95,
        metavar="C",
        help="of the Clopper-Pearson interval and the certificate (default 0.95)",
    )
    robust.add_argument("--seed", type=int, metavar="N", help="([uncertainty] seed by default)")
    robust.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on the Dask scheduler at ADDRESS (default: $DASK_SCHEDULER_ADDRESS, or this"
        " machine)",
    )
    robust.add_argument(
        "--worst", type=int, default=5, metavar="K", help="write the K worst samples (default 5)"
    )
    robust.add_argument(
        "--out", type=_path_text, metavar="DIR", help="summary, samples.csv, figures, worst cases"
    )
    robust.add_argument(
        "--controller",
        choices=("law", "c"),
        default="law",
        help="what computes the commands: the Python law (default), or the generated C"
        " compiled on this machine (then the law's study runs too, with the same sampling,"
        " and the two are compared)",
    )
    robust.add_argument(
        "--real",
        choices=("double", "float"),
        help="the C's precision (default double); only with --controller c",
    )
    robust.add_argument("--json", action="store_true", help="one JSON object on stdout")
    robust.add_argument("--force", action="store_true", help=_FORCE_HELP)
    robust.set_defaults(handler=_cmd_robust)

    run = commands.add_parser("run", help="the whole pipeline and its report")
    run.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    run.add_argument(
        "--out", type=_path_text, metavar="DIR", required=True, help="report, figures, C package"
    )
    run.add_argument(
        "--tune",
        action="store_true",
        help="also tune the gains (60 s); [tuning] run = true asks for it too",
    )
    run.add_argument(
        "--target",
        choices=_BoardNames(),
        metavar="TARGET",
        help="also run the float controller on this board in the loop (`pil`) and write its"
        " report into pil/ and the run report: %(choices)s",
    )
    run.add_argument(
        "--pil-duration",
        type=float,
        metavar="S",
        help="seconds of the scenario the board runs (default: all of it)",
    )
    run.add_argument("--json", action="store_true", help="one JSON object on stdout")
    run.add_argument("--force", action="store_true", help=_FORCE_HELP)
    run.set_defaults(handler=_cmd_run)

    sim = commands.add_parser("simulate", help="closed-loop simulation of the design's scenario")
    sim.add_argument("design", metavar="DESIGN", help="design file or built-in name")
    sim.add_argument("--out", type=_path_text, metavar="DIR", help="write CSV and PNG figures here")
    sim.add_argument("--json", action="store_true", help="one JSON object on stdout")
    sim.add_argument("--force", action="store_true", help=_FORCE_HELP)
    sim.set_defaults(handler=_cmd_simulate)

    paper = commands.add_parser("paper", help="the paper's Table 4 and Figs. 4-7")
    paper.add_argument(
        "--out", type=_path_text, metavar="DIR", required=True, help="write table4.* and fig*.png"
    )
    paper.add_argument("--json", action="store_true", help="one JSON object on stdout")
    paper.add_argument("--force", action="store_true", help=_FORCE_HELP)
    paper.set_defaults(handler=_cmd_paper)

    bench = commands.add_parser("bench", help="benchmarks against the baselines")
    bench.add_argument("--json", action="store_true", help="one JSON object on stdout")
    bench.add_argument("--only", action="append", metavar="NAME", help="run only this entry")
    bench.add_argument(
        "--cap",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="time cap of a baseline (default 60)",
    )
    bench.set_defaults(handler=_cmd_bench)
    return parser


def _version() -> str:
    from . import __version__

    return f"smc-design {__version__}"


def _one_line_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    print(f"smc-design: warning: {message}", file=sys.stderr)


# Python parameter names of the library -> the command line's flags.
_FLAGS = {
    "periods": "--band",
    "out": "--out",
    "force": "--force",
    "real": "--real",
    "backend": "--backend",
    "method": "--method",
    "budget": "--budget",
    "generations": "--generations",
    "delta": "--delta",
    "only": "--only",
    "cap_s": "--cap",
    "samples": "--samples",
    "seed": "--seed",
    "risk": "--risk",
    "confidence": "--confidence",
    "scheduler": "--scheduler",
    "worst": "--worst",
    "target": "--target",
    "duration": "--duration",
    "pil_duration": "--pil-duration",
    "margin": "--margin",
}
# Python phrases of library messages -> the command line's words.
_PHRASES = {"method='differential_evolution'": "--method differential_evolution"}


def _as_flags(exc: DesignError | OutputWriteError) -> str:
    """The message of a library error in the command line's words."""
    field = _FLAGS.get(exc.field, exc.field)
    reason = exc.reason
    if isinstance(exc, OutputConflictError):
        reason = reason.replace("force=True replaces it", "--force replaces it")
    for phrase, words in _PHRASES.items():
        reason = reason.replace(phrase, words)
    return f"{field}: {reason}" if field else reason


def _stdout_to_devnull() -> None:
    """Point stdout at /dev/null, so that flushing it at exit does not fail again."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


@contextlib.contextmanager
def _terminated_as_exception() -> Any:
    """Within the block, SIGTERM (``timeout``, a job scheduler, ``kill``) raises `Terminated`
    and Ctrl-C `KeyboardInterrupt`, each noted first (`note_signal`): unwound alike, so a tool
    the toolkit runs in its own process group is killed with it and temporaries are removed,
    and one that a C extension swallowed or turned into another exception is still known
    (only in the main thread, where Python runs signal handlers; the previous handlers come
    back after)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum: int, frame: Any) -> None:
        note_signal(signum)
        raise Terminated

    def interrupt(signum: int, frame: Any) -> None:
        note_signal(signum)
        raise KeyboardInterrupt

    forget_signals()
    previous = signal.signal(signal.SIGTERM, terminate)
    before = signal.getsignal(signal.SIGINT)
    if before is signal.default_int_handler:  # an ignored SIGINT (a background job) stays so
        signal.signal(signal.SIGINT, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        if before is signal.default_int_handler:
            signal.signal(signal.SIGINT, before)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code.

    Examples
    --------
    >>> main(["derive", "no_such_design"])
    2
    """
    _OPENED.clear()
    code = 128 + signal.SIGTERM
    try:
        with _terminated_as_exception():
            code = _dispatch(argv)
            return code
    except Terminated:
        print("smc-design: terminated", file=sys.stderr)
        return code
    finally:
        if code != EXIT_OK:
            _remove_unused_folders()
        _OPENED.clear()
        forget_signals()  # a later call in this process (a notebook's) starts afresh


def _dispatch(argv: Sequence[str] | None) -> int:
    """Parse and run one command; every failure one line and its exit code (and, with
    ``--json``, the error as the one JSON object on stdout)."""
    words = list(sys.argv[1:] if argv is None else argv)
    fail = partial(_failed, "--json" in words)
    try:
        args = _build_parser().parse_args(words)
        fail = partial(_failed, bool(getattr(args, "json", False)))
        handler: Callable[[argparse.Namespace], int] = args.handler
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            # numpy's overflow/invalid notes on a run that diverged say nothing the one-line
            # error does not: only the toolkit's own warnings reach the user
            warnings.filterwarnings("ignore", category=RuntimeWarning)
            try:
                code = handler(args)
            except Exception:
                # a Ctrl-C or SIGTERM that CasADi turned into NotImplementedError or
                # ImportError (its overload resolution, an import it was in) is the signal
                raise_if_signalled()
                raise
            raise_if_signalled()  # one it swallowed: the command went on; it is still one
            return code
    except DesignError as exc:
        return fail(EXIT_BAD_INPUT, _as_flags(exc))
    except OutputWriteError as exc:  # a full disk: nothing half-written, run again later
        return fail(EXIT_FAILURE, _as_flags(exc))
    except _UsageError as exc:
        return fail(EXIT_BAD_INPUT, str(exc))
    except SimulationError as exc:
        return fail(EXIT_FAILURE, str(exc))
    except (ToolchainError, CheckFailedError) as exc:  # a tool, or the C it made, failed
        return fail(EXIT_FAILURE, " ".join(str(exc).split()))
    except KeyboardInterrupt:
        return fail(130, "interrupted", line="smc-design: interrupted")
    except Terminated:  # with --json, the one JSON object says so too
        return fail(128 + signal.SIGTERM, "terminated", line="smc-design: terminated")
    except BrokenPipeError:  # the reader stopped (`| head`): what it took is what it wanted
        _stdout_to_devnull()
        return EXIT_OK
    except Exception as exc:
        if os.environ.get("SMC_DESIGN_DEBUG"):
            raise
        message = f"{type(exc).__name__}: {exc} (set SMC_DESIGN_DEBUG=1 for a traceback)"
        message = " ".join(message.split())  # one line (CasADi's errors hold several)
        line = f"smc-design: internal error: {message}"
        return fail(EXIT_FAILURE, message, line=line, kind="internal error")


_KINDS = {
    EXIT_BAD_INPUT: "bad input",
    EXIT_FAILURE: "failure",
    130: "interrupted",
    128 + signal.SIGTERM: "terminated",
}


def _failed(
    as_json: bool, code: int, message: str, *, line: str | None = None, kind: str | None = None
) -> int:
    """Report a failure: its line on stderr (``smc-design: error: <message>`` unless
    ``line``), and with ``as_json`` the error as stdout's one JSON object (``kind`` by the
    exit code unless given); returns ``code``."""
    print(line or f"smc-design: error: {message}", file=sys.stderr)
    if as_json:
        error = {"exit": code, "kind": kind or _KINDS[code], "message": message}
        with contextlib.suppress(BrokenPipeError):
            _print_json({"error": error})
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
