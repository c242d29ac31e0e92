"""``smc-design run``: every step, the report files, and a failing step reported as such."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from analysis.report import run_pipeline
from smc_design.cli import main
from smc_design.output.files import RECORD_NAME

pytestmark = pytest.mark.slow


def test_run_writes_the_report_with_every_step(tmp_path, capsys):
    assert main(["run", "paper_bsmc", "--out", str(tmp_path), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["ok"] and list(payload["steps"]) == ["derive", "bounds", "simulate", "codegen"]
    assert payload["steps"]["simulate"]["nominal"]["convergence_time"] is not None
    markdown = (tmp_path / "report.md").read_text()
    page = (tmp_path / "report.html").read_text()
    assert "\\begin{aligned}" in markdown and "<math" in page
    assert "http" not in page  # renders offline
    for figure in ("bounds.png", "nominal_trajectory.png", "disturbed_errors.png"):
        assert (tmp_path / figure).stat().st_size > 1000
        assert figure in markdown and figure in page
    assert (tmp_path / "c" / "float" / "paper_bsmc.h").exists()
    listed = {str(Path(f).resolve().relative_to(tmp_path.resolve())) for f in payload["files"]}
    on_disk = {
        str(p.relative_to(tmp_path))
        for p in tmp_path.rglob("*")
        if p.is_file() and p.name != RECORD_NAME
    }
    assert listed == on_disk  # every file the run wrote, and nothing else
    assert payload["files"][-1].endswith("summary.json")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["files"] == payload["files"]


def test_a_failing_step_is_reported_and_stops_the_rest(tmp_path):
    def broken(design, out):
        raise RuntimeError("no compiler today")

    report = run_pipeline("paper_nsmc", tmp_path, codegen=broken)
    assert not report.ok
    assert [s.name for s in report.steps] == ["derive", "bounds", "simulate", "codegen"]
    assert report.steps[-1].error == "RuntimeError: no compiler today"
    assert "codegen (FAILED)" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "nominal_errors.png").exists()  # earlier steps keep their output


def test_reference_derivatives_render_with_a_dot_not_the_word():
    import sympy

    from analysis.report import _mathml

    text = _mathml(sympy.Symbol("v_r_dot", real=True) * sympy.Symbol("y_e", real=True))
    assert "dot" not in text
    assert '<msub><mover accent="true"><mi>v</mi><mo>&#729;</mo></mover><mi>r</mi></msub>' in text


def test_second_derivatives_of_references_render_with_two_dots():
    import sympy

    from analysis.report import _mathml

    text = _mathml(sympy.Symbol("w_ddot", real=True))
    assert "ddot" not in text and '<mover accent="true"><mi>w</mi><mo>&#168;</mo></mover>' in text
    law = sympy.Symbol("w_ddot", real=True)
    from smc_design.synthesis.law import _latex_symbol

    assert _latex_symbol(law.name) == r"\ddot{w}"  # was w_{\dot{d}}


def test_a_run_too_short_for_the_steady_band_reports_without_it(tmp_path):
    """A valid 1 ms scenario failed the bounds step on the band's sample times ('periods:
    ... fewer than 20 controller updates') and every later step was skipped."""
    import smc_design

    document = smc_design.load_design("pendulum_levant").document
    short = {
        **document,
        "name": "brief",
        "measurements": None,
        "observers": None,
        "scenario": {**document["scenario"], "duration": 0.001, "dt": 0.0005},
    }
    short = {k: v for k, v in short.items() if v is not None}
    short["scenario"].pop("sample_time")
    report = run_pipeline(smc_design.load_design(short), tmp_path, codegen=lambda d, o: {})
    assert [s.error for s in report.steps[:3]] == ["", "", ""]
    assert report.steps[1].summary["sampled_band"] is None
    text = (tmp_path / "report.md").read_text()
    assert "steady band of |s| not measured: the 0.001 s run is too short" in text


def test_run_with_tune_reports_and_exports_the_tuned_gains(tmp_path, monkeypatch):
    import smc_design
    import smc_design.studies.tuning as tuning

    real_tune = tuning.tune
    monkeypatch.setattr(
        tuning,
        "tune",
        lambda design, budget, seed: real_tune(design, budget=30, seed=seed, generations=2),
    )
    exported = []

    def codegen(design, folder):
        exported.append(dict(design.parameters))
        return {"markdown": [], "html": []}

    report = run_pipeline("paper_nsmc", tmp_path / "run", tune=True, codegen=codegen)
    assert [s.name for s in report.steps] == ["derive", "tune", "bounds", "simulate", "codegen"]
    tuned = report.steps[1].summary["parameters_after"]
    assert tuned != smc_design.load_design("paper_nsmc").parameters
    assert {k: exported[0][k] for k in tuned} == pytest.approx(tuned)
    tuned_design = smc_design.load_design(str(tmp_path / "run" / "paper_nsmc_tuned.toml"))
    nominal = smc_design.simulate(tuned_design).metrics
    assert report.steps[3].summary["nominal"]["itae"] == pytest.approx(nominal["itae"])
    text = (tmp_path / "run" / "report.md").read_text()
    assert "| parameter | before | after |" in text


def test_the_markdown_report_shows_a_designs_description_as_text(tmp_path):
    """A description's <script>, $$...$$ and a NUL byte went into report.md as they came."""
    import smc_design

    document = {
        **smc_design.load_design("paper_pid").document,
        "description": "PID <script>alert(1)</script> $$\\input{/etc/passwd}$$ *x*\x00",
    }
    run_pipeline(smc_design.load_design(document), tmp_path, codegen=lambda d, o: {})
    text = (tmp_path / "report.md").read_text()
    assert "<script>" not in text and "\x00" not in text and "$$\\input" not in text
    assert (
        "PID &lt;script&gt;alert(1)&lt;/script&gt; \\$\\$\\\\input{/etc/passwd}\\$\\$ \\*x\\*"
        in text
    )


def test_a_description_cannot_start_a_block_of_its_own_in_either_report(tmp_path):
    """Its line breaks passed, so '## Heading' became a heading of report.md; report.html
    kept a NUL, a CR and a right-to-left override."""
    import smc_design

    document = {
        **smc_design.load_design("paper_pid").document,
        "description": "# Title\r\n## Heading\n- item\u202e\x00",
    }
    run_pipeline(smc_design.load_design(document), tmp_path, codegen=lambda d, o: {})
    markdown = (tmp_path / "report.md").read_text()
    assert "\\# Title  ## Heading - item" in markdown
    assert not any(line.startswith("## Heading") for line in markdown.splitlines())
    page = (tmp_path / "report.html").read_text()
    assert not any(c in page for c in "\x00\r\u202e") and "# Title  ## Heading - item" in page
