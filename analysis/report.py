"""``smc-design run``: the whole pipeline and its report (``report.md`` and ``report.html``).

Steps: derive, bounds, simulate (nominal and with the paper's disturbances), tune (on request),
generate and verify the C controller. A step that fails is reported, in the report and in the
exit code; the steps before it keep their output. The law is shown as LaTeX in the Markdown
and as presentation MathML in the HTML (rendered offline by the browser: no network).
"""

from __future__ import annotations

import html
import json
import re
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sympy
from sympy.printing.mathml import MathMLPresentationPrinter

import smc_design
from smc_design.core import DesignError, raise_if_signalled
from smc_design.figures import FIGURES, save_figure
from smc_design.output import OutputFolder
from smc_design.schema import as_design, parse_scenario

from .bounds import compute_bounds
from .paper import DISTURBANCE as PAPER_DISTURBANCE
from .sampling import DEFAULT_PERIODS, MIN_UPDATES, sampled_band

__all__ = ["PipelineReport", "Step", "markdown_text", "plain_text", "run_pipeline"]

CodegenStep = Callable[[smc_design.Design, OutputFolder], dict[str, Any]]


@dataclass
class Step:
    """One step of the pipeline: its summary (JSON), its report section, its figures."""

    name: str
    ok: bool = True
    summary: dict[str, Any] = field(default_factory=dict)
    markdown: list[str] = field(default_factory=list)
    html: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    error: str = ""
    seconds: float = 0.0


@dataclass
class PipelineReport:
    """Every step, and where the report was written."""

    design: str
    steps: list[Step]
    files: list[str]

    @property
    def ok(self) -> bool:
        """True when every step succeeded."""
        return all(s.ok for s in self.steps)

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``smc-design run --json``: every step's summary."""
        return {
            "design": self.design,
            "ok": self.ok,
            "files": self.files,
            "steps": {
                s.name: {"ok": s.ok, "seconds": s.seconds, "error": s.error, **s.summary}
                for s in self.steps
            },
        }


class _Presentation(MathMLPresentationPrinter):
    """sympy's presentation MathML, with ``v_r_dot`` shown as v_r under a dot and ``w_ddot``
    under two (as the LaTeX of `ControlLaw.latex` does) instead of "v r dot"."""

    def _print_Symbol(self, sym: sympy.Symbol, style: str = "plain") -> Any:  # noqa: N802
        accents = {"_ddot": "\u00a8", "_dot": "\u02d9"}  # diaeresis, dot above
        suffix = next((s for s in accents if sym.name.endswith(s)), None)
        if suffix is None:
            return super()._print_Symbol(sym, style)
        plain = self._print_Symbol(sympy.Symbol(sym.name.removesuffix(suffix)), style)
        # the dot goes on the base letter: v_r -> (v dotted)_r
        base = plain.firstChild if plain.tagName in ("msub", "msubsup") else plain
        over = self.dom.createElement("mover")
        over.setAttribute("accent", "true")
        over.appendChild(base.cloneNode(True))
        dot = self.dom.createElement("mo")
        dot.appendChild(self.dom.createTextNode(accents[suffix]))
        over.appendChild(dot)
        if base is plain:
            return over
        plain.replaceChild(over, base)
        return plain


def _mathml(expr: sympy.Expr) -> str:
    return _Presentation().doprint(expr)


def _matrix_html(law: smc_design.ControlLaw) -> str:
    """G as an HTML table of MathML entries (MathML matrices render unevenly)."""
    rows = "".join(
        "<tr>" + "".join(f"<td><math>{_mathml(e)}</math></td>" for e in row) + "</tr>"
        for row in law.decoupling_matrix.tolist()
    )
    return f"<table class='matrix'>{rows}</table>"


def _singular_text(law: smc_design.ControlLaw, show: Callable[[sympy.Expr], str]) -> str:
    if not law.singular_when:
        return "never singular (no factor of det G can vanish)"
    return "singular where " + " or ".join(show(f) for f in law.singular_when)


def _derive(design: smc_design.Design, out: OutputFolder, step: Step) -> None:
    law = design.derive()
    step.summary = law.to_dict()
    step.markdown += [
        "```",
        *(f"s{i + 1} = {s}" for i, s in enumerate(law.surfaces)),
        *(f"{n} = {e}" for n, e in law.inputs_in_surfaces().items()),
        "```",
        "",
        "$$",
        law.latex(),
        "$$",
        "",
    ]
    where = _singular_text(law, lambda f: f"`{f} = 0`")
    if law.decoupling_matrix is not None:
        step.markdown += [
            f"Decoupling matrix G = `{law.decoupling_matrix.tolist()}`, det G ="
            f" `{law.determinant}`; {where}.",
            "",
        ]
    rows = [
        f"<tr><td>s<sub>{i + 1}</sub></td><td><math display='block'>{_mathml(s)}</math></td></tr>"
        for i, s in enumerate(law.surfaces)
    ]
    rows += [
        f"<tr><td>{html.escape(n)}</td><td><math display='block'>{_mathml(e)}</math></td></tr>"
        for n, e in law.inputs_in_surfaces().items()
    ]
    step.html.append("<table class='law'>" + "".join(rows) + "</table>")
    if law.decoupling_matrix is not None:
        html_where = _singular_text(law, lambda f: f"<math>{_mathml(f)}</math> = 0")
        step.html.append("<p>Decoupling matrix G (sdot = a + G u):</p>" + _matrix_html(law))
        step.html.append(f"<p>det G = <math>{_mathml(law.determinant)}</math>; {html_where}.</p>")
    if law.verification is not None:
        line = (
            f"Verified: sdot = R(s) at {law.verification.points} random points, max relative"
            f" error {law.verification.max_relative_error:.2e}."
        )
        step.markdown.append(line)
        step.html.append(f"<p>{html.escape(line)}</p>")


def _bounds(design: smc_design.Design, out: OutputFolder, step: Step) -> None:
    result = compute_bounds(design)
    periods = _band_periods(design)
    band = sampled_band(design, periods) if len(periods) >= 2 else None
    step.summary = {
        **result.to_dict(),
        "sampled_band": None if band is None else band.to_dict(),
    }
    out.save("bounds.png", lambda path: save_figure(result.plot(), path))
    step.figures.append("bounds.png")
    if band is None:
        shown = ", ".join(f"{p * 1000:g}" for p in DEFAULT_PERIODS)
        duration = _duration(design)
        measured = (
            f"steady band of |s| not measured: the {duration:g} s run is too short for"
            f" {MIN_UPDATES} controller updates at two of the sample times {shown} ms"
        )
    else:
        measured = (
            "steady band of |s| (second half of the run) against the controller's sample"
            f" time:\n{band.table()}"
        )
    text = f"{result.table()}\n\n{measured}"
    step.markdown += ["```", text, "```"]
    step.html.append(f"<pre>{html.escape(text)}</pre>")


_MARKDOWN_SPECIAL = re.compile(r"([\\`*_\[\]$|])")  # emphasis, code, links, math, tables
_BLOCK_MARK = re.compile(r"^(\s*)([#>+\-=])")  # a heading, a quote, a list, a rule
_NUMBERED = re.compile(r"^(\s*\d+)([.)])")  # a numbered list
# control characters (a line break among them) and the marks that turn text's direction
_CONTROL = re.compile(r"[\x00-\x1f\x7f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def plain_text(text: str) -> str:
    """A design's own text as one line of plain characters: line breaks and tabs as spaces,
    other control characters and direction overrides (U+202E) dropped.

    Examples
    --------
    >>> plain_text("one\\r\\n## two\\x00\\u202e")
    'one  ## two'
    """
    return _CONTROL.sub("", re.sub(r"[\t\n\r\v\f]", " ", text))


def markdown_text(text: str) -> str:
    """A design's own text as one Markdown paragraph of plain text: HTML shown as text,
    Markdown's and math's marks escaped, and no line of its own (a description's
    ``<script>``, ``$$...$$`` or a line ``## Heading`` was written into report.md as it came;
    report.html escapes it).

    Examples
    --------
    >>> print(markdown_text("gain <k> in $$x$$, *not* bold"))
    gain &lt;k&gt; in \\$\\$x\\$\\$, \\*not\\* bold
    >>> print(markdown_text("# one\\n## two"), markdown_text("1. first"))
    \\# one ## two 1\\. first
    """
    escaped = _MARKDOWN_SPECIAL.sub(r"\\\1", html.escape(plain_text(text), quote=False))
    escaped = _BLOCK_MARK.sub(r"\1\\\2", escaped, count=1)
    return _NUMBERED.sub(r"\1\\\2", escaped, count=1)


def _band_periods(design: smc_design.Design) -> tuple[float, ...]:
    """The default sample times of the steady band that leave the run `MIN_UPDATES`
    updates (a run of 1 ms has none: its report goes on without the band)."""
    return tuple(p for p in DEFAULT_PERIODS if p <= _duration(design) / MIN_UPDATES)


def _duration(design: smc_design.Design) -> float:
    return design.scenario.duration if design.scenario is not None else 0.0


def _simulate(design: smc_design.Design, out: OutputFolder, step: Step) -> None:
    runs = {"nominal": design.scenario}
    if set(PAPER_DISTURBANCE) <= set(design.model.input_names):  # the paper's D1, D2 on v, omega
        table = {**design.document["scenario"], "disturbance": PAPER_DISTURBANCE}
        runs["disturbed (D1 = 0.2 sin t, D2 = 0.1 sin t)"] = parse_scenario(table, design.model)
    scale, unit = design.tracking.display
    shown_unit = f" [{unit}]" if unit else ""
    header = f"| run | convergence [s] | max error{shown_unit} | ITAE | effort | chattering |"
    lines = [header, "|---|---|---|---|---|---|"]
    for label, scenario in runs.items():
        result = smc_design.simulate(design, scenario)
        key = label.split()[0]
        step.summary[key] = result.metrics
        m = result.metrics
        ct = "not converged" if m["convergence_time"] is None else f"{m['convergence_time']:.3f}"
        lines.append(
            f"| {label} | {ct} | {m['max_error'] * scale:.3g} | {m['itae']:.4g} |"
            f" {m['effort']:.4g} | {m['chattering']:.4g} |"
        )
        for name, figure in result.plot().items():
            file_name = f"{key}_{name}.png"
            out.save(file_name, lambda path, figure=figure: save_figure(figure, path))
            step.figures.append(file_name)
    step.markdown += lines
    step.html.append(_html_table(lines))


def _tune(design: smc_design.Design, out: OutputFolder, step: Step) -> smc_design.Design:
    """Tune, write the tuned design, and return it: the steps after this one (bounds, the
    simulations, the C package) use the tuned gains."""
    from smc_design.studies import (
        check_tuned_design,
        robust_comparison_lines,
        tune,
        write_tuned_design,
    )

    check_tuned_design(design)
    result = tune(design, budget=60.0, seed=0)
    path = write_tuned_design(design, result, out.path / _tuned_name(design), force=out.force)
    out.written.append(path)  # written through its own checked path: list it with the run's
    step.summary = {**result.to_dict(), "file": str(path)}
    ended = ""
    if result.budget_ended:  # the 60 s budget, inside a generation too (robust tuning)
        ended = f", the budget ended the search after {result.generations} generations"
    line = (
        f"Objective {result.objective_before:.4g} -> {result.objective_after:.4g} in"
        f" {result.evaluations} runs ({result.method}{ended}); tuned design: {path.name}. The"
        " steps below use the tuned parameters."
    )
    step.markdown.append(line)
    step.html.append(f"<p>{html.escape(line)}</p>")
    table = ["| parameter | before | after |", "|---|---|---|"]
    table += [
        f"| {name} | {result.parameters_before[name]:.6g} | {value:.6g} |"
        for name, value in result.parameters_after.items()
    ]
    table += ["", "| tuning scenario | convergence before [s] | after [s] |", "|---|---|---|"]
    for i, (a, b) in enumerate(zip(result.metrics_before, result.metrics_after)):
        table.append(
            f"| {i} | {_seconds(a['convergence_time'])} | {_seconds(b['convergence_time'])} |"
        )
    step.markdown += ["", *table]
    parameters, scenarios = table[: table.index("")], table[table.index("") + 1 :]
    step.html += [_html_table(parameters), _html_table(scenarios)]
    comparison = robust_comparison_lines(result)
    if comparison:  # robust tuning: the design's, nominal and robust gains on fresh samples
        step.markdown += ["", "```", *comparison, "```"]
        step.html.append(f"<pre>{html.escape(chr(10).join(comparison))}</pre>")
    return smc_design.load_design(str(path))


def _seconds(value: float | None) -> str:
    return "not converged" if value is None else f"{value:.3f}"


def _html_table(lines: list[str]) -> str:
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines if "---" not in line]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows[1:]
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def run_pipeline(
    design: smc_design.Design | str,
    out: str | Path | OutputFolder,
    tune: bool = False,
    codegen: CodegenStep | None = None,
    progress: Callable[[str], None] = lambda _: None,
    pil: CodegenStep | None = None,
) -> PipelineReport:
    """Run every step, write the report, and return what happened.

    Parameters
    ----------
    design
        A design, path or built-in name.
    out
        The output folder (an `OutputFolder` carries ``force``): only the toolkit's own files
        in it are written, every other file is left alone.
    tune
        Also tune the gains (the design needs a ``[tuning]`` table).
    codegen
        The C step (injected by the command line, which alone may combine ``analysis`` and
        ``codegen``): ``codegen(design, folder) -> summary`` with keys ``markdown`` and
        ``html``, ``folder`` being the `OutputFolder` ``c/``.
    progress
        Receives one line per step.
    pil
        The processor-in-the-loop step (injected by the command line too, for ``run
        --target``): ``pil(design, folder) -> summary`` with keys ``markdown``, ``html`` and
        ``figures`` (paths relative to ``folder``, the `OutputFolder` ``pil/``).
    """
    design = as_design(design)
    folder = out if isinstance(out, OutputFolder) else OutputFolder(out)
    folder.check(_report_files(design, tune))
    plan: list[tuple[str, Callable[[smc_design.Design, OutputFolder, Step], Any]]] = [
        ("derive", _derive)
    ]
    if tune:  # first: the bounds, the simulations and the C package are of the tuned design
        plan.append(("tune", _tune))
    if design.surfaces:
        plan.append(("bounds", _bounds))
    plan.append(("simulate", _simulate))
    if codegen is not None:
        plan.append(("codegen", lambda d, o, s: _codegen(codegen, d, o, s)))
    if pil is not None:
        plan.append(("pil", lambda d, o, s: _pil(pil, d, o, s)))
    steps = []
    for name, action in plan:
        step = Step(name)
        progress(f"run {design.name}: {name} ...")
        start = time.perf_counter()
        try:
            changed = action(design, folder, step)
            if isinstance(changed, smc_design.Design):
                design = changed
        except Exception as exc:  # a failing step is reported in the report, not fatal
            # unless it is a Ctrl-C or SIGTERM that CasADi turned into another exception
            raise_if_signalled()
            step.ok = False
            step.error = f"{type(exc).__name__}: {exc}"
            step.summary.setdefault("traceback", traceback.format_exc(limit=3))
        step.seconds = time.perf_counter() - start
        raise_if_signalled()  # one that CasADi swallowed: the run stops between its steps
        progress(
            f"run {design.name}: {name} {'done' if step.ok else 'FAILED: ' + step.error}"
            f" ({step.seconds:.1f} s)"
        )
        steps.append(step)
        if not step.ok:
            break
    report = PipelineReport(design.name, steps, [])
    report.files = _write_report(design, folder, report)
    return report


def _tuned_name(design: smc_design.Design) -> str:
    return f"{design.name}_tuned.toml"


def _report_files(design: smc_design.Design, tune: bool) -> list[str]:
    """The files `run_pipeline` writes at the top of its folder (checked before any work)."""
    names = ["report.md", "report.html", "summary.json", "bounds.png"]
    names += [f"{run}_{figure}.png" for run in ("nominal", "disturbed") for figure in FIGURES]
    return names + ([_tuned_name(design)] if tune else [])


def _codegen(
    codegen: CodegenStep, design: smc_design.Design, out: OutputFolder, step: Step
) -> None:
    summary = _step_summary(codegen(design, out.folder("c")), "codegen", ("markdown", "html"))
    step.markdown += summary.pop("markdown")
    step.html += summary.pop("html")
    step.summary = summary


def _pil(pil: CodegenStep, design: smc_design.Design, out: OutputFolder, step: Step) -> None:
    keys = ("markdown", "html", "figures")
    summary = _step_summary(pil(design, out.folder("pil")), "pil", keys)
    step.markdown += summary.pop("markdown")
    step.html += summary.pop("html")
    step.figures += [f"pil/{name}" for name in summary.pop("figures")]
    step.summary = summary


def _step_summary(summary: Any, name: str, keys: tuple[str, ...]) -> dict[str, Any]:
    """An injected step's summary as the pipeline takes it: a dict whose ``keys`` are lists
    of lines (or figure names), or `DesignError` naming the step (a string summary ended
    in an AttributeError of the pipeline's own)."""
    lists = isinstance(summary, Mapping) and all(isinstance(summary.get(k), list) for k in keys)
    if not lists:
        raise DesignError(
            name,
            f"the step returned {type(summary).__name__}: expected a dict with the lists"
            f" {', '.join(keys)} (docs/api.md, run_pipeline)",
        )
    return dict(summary)


def _write_report(
    design: smc_design.Design, out: OutputFolder, report: PipelineReport
) -> list[str]:
    md = [f"# {design.name}", "", markdown_text(design.description), ""]
    shown = html.escape(plain_text(design.description))
    body = [f"<h1>{html.escape(design.name)}</h1><p>{shown}</p>"]
    for step in report.steps:
        status = "" if step.ok else " (FAILED)"
        md += [f"## {step.name}{status}", ""]
        body.append(f"<h2>{html.escape(step.name)}{status}</h2>")
        if not step.ok:
            md += [f"Step failed: `{step.error}`", ""]
            body.append(f"<p class='fail'>Step failed: {html.escape(step.error)}</p>")
        md += [*step.markdown, ""] + [f"![{f}]({f})" for f in step.figures] + [""]
        body += step.html + [
            f"<img src='{html.escape(f)}' alt='{html.escape(f)}'>" for f in step.figures
        ]
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
        "padding:4px 8px}img{max-width:100%}.fail{color:#b00}pre{background:#f6f6f6;"
        "padding:1em;overflow-x:auto}"
    )
    page = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>"
        f"{html.escape(design.name)}</title><style>{style}</style></head><body>"
        + "\n".join(body)
        + "</body></html>"
    )
    out.write_text("report.md", "\n".join(md) + "\n")
    out.write_text("report.html", page)
    # the summary lists every file of the run, itself included
    report.files = [str(p) for p in out.written] + [str(out.path / "summary.json")]
    out.write_text("summary.json", json.dumps(report.to_dict(), indent=2, default=str) + "\n")
    return report.files
