"""The paper reproduction writes Table 4 and Figs. 4-7, with the paper's numbers beside ours."""

from __future__ import annotations

import json

import pytest

from analysis.paper import CONTROLLERS, PAPER_TABLE4, run_paper, write_paper
from smc_design.cli import main
from smc_design.output.files import RECORD_NAME

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def comparison():
    return run_paper()


def test_every_controller_runs_with_and_without_disturbances(comparison):
    assert len(comparison.rows) == 2 * len(CONTROLLERS)
    for row in comparison.rows:
        assert row["max_error_mm"] >= 0 and row["itae"] > 0
        paper_row = next(c.paper_row for c in CONTROLLERS if c.design == row["design"])
        paper = (
            (None, None) if paper_row is None else PAPER_TABLE4[(paper_row, row["disturbances"])]
        )
        assert (row["paper_convergence_time_s"], row["paper_max_error_mm"]) == paper


def test_disturbances_raise_the_steady_state_error(comparison):
    by_key = {(r["design"], r["disturbances"]): r for r in comparison.rows}
    for controller in CONTROLLERS:
        nominal, disturbed = by_key[(controller.design, False)], by_key[(controller.design, True)]
        if controller.design == "paper_nsmc_sta":  # its integral state rejects D1, D2
            assert disturbed["max_error_mm"] < 2 * nominal["max_error_mm"]
        else:
            assert disturbed["max_error_mm"] > 10 * nominal["max_error_mm"]


def test_exact_and_printed_laws_differ(comparison):
    by_key = {(r["design"], r["disturbances"]): r for r in comparison.rows}
    for exact in ("paper_nsmc", "paper_bsmc"):
        a, b = by_key[(exact, False)], by_key[(f"{exact}_eq41", False)]
        assert abs(a["convergence_time_s"] - b["convergence_time_s"]) > 0.05


def test_files_are_written(comparison, tmp_path):
    files = write_paper(tmp_path, comparison)
    names = sorted(p.rsplit("/", 1)[-1] for p in files)
    assert names == ["fig4.png", "fig5.png", "fig6.png", "fig7.png", "table4.json", "table4.md"]
    for name in names:
        assert (tmp_path / name).stat().st_size > 1000
    table = json.loads((tmp_path / "table4.json").read_text())
    assert len(table["rows"]) == 12 and "circle" in table["scenario"]
    assert "| PID (our structure and gains) | with |" in (tmp_path / "table4.md").read_text()
    # no temporary file left behind, only the record of what the toolkit wrote
    assert [p.name for p in tmp_path.glob(".*")] == [RECORD_NAME]


def test_cli_paper_json(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert len(payload["rows"]) == 12 and len(payload["files"]) == 6
